"""The planar quadrotor (PVTOL) on R^4 x SO(2) x R: its dynamics (`dynamics`, registered
"pvtol") and its sampling domain (`domain`, kind "pvtol").
"""
