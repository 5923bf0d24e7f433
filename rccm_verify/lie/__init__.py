"""Lie groups: SO(3) (`so3`) and SO(2) (`so2`), batched, with property-tested exp/log.
"""
