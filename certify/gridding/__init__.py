"""Rigorous gridding of C1 and of the metric bound over a plant's state box, on interval
enclosures of the networks.
"""
