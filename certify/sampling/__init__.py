"""Per-point data of the conditions: fresh samples, vertex data and user-given points.
"""
