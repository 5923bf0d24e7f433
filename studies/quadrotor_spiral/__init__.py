"""The quadrotor spiral case study: the four-case closed-loop simulation on the spiral (neural
RCCM, RCCM + UDE, geometric controller, neural CCM), the emulation of the public reference
implementation's estimator and planner, its figures, the `simulate` command, and the importer of
the reference implementation's checkpoints (formats `cdc2026-rccm`, `cdc2026-ccm`)."""
