"""Certification of trained RCCM checkpoints: sampling, SDPs, gridding, geodesics, reports."""

__all__: list[str] = []
