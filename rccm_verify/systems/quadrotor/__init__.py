"""The quadrotor on R^6 x SO(3): dynamics, sampling domain, the state box its gridding
covers, the flat planner, the geometric controller, the disturbance estimator and the
closed-loop simulator.
"""
