"""Control-affine systems and their domains: the abstract system and its registry
(`base`), the Domain protocol and its registry (`domain`), optional per-plant hooks (`hooks`),
the linear test system with its box domain, and one sub-package per plant.
"""
