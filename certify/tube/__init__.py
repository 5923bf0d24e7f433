"""Geodesic energies (CasADi) and the tracking tube they bound.
"""
