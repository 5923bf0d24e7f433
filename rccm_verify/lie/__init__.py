"""Lie groups: SO(3) (`so3`), batched, with property-tested exp/log.
"""
