"""The gain stage: the gain problem, closed form, lambda search, SDPs, corrected metric,
hover floor and scenario bound.
"""
