"""The planar quadrotor's tracking study: a flat reference (`reference`), the closed-loop
simulator on R^4 x SO(2) x R (`simulation`), the study against the certified tube
(`case_study`) and its plug-in for `certify run --simulate` (`plugin`)."""
