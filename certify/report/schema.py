"""The version of certificate.json's schema (docs/certificate.md), in one place for writers and
readers (readers refuse any other version with a one-line error), and how a reader rebuilds the
certificate's domain: through the domain registry of the certified system, never by naming one
plant's domain class."""

from __future__ import annotations

from typing import Any

import torch

from rccm_verify.systems.domain import domain_from_dict

__all__ = ["SCHEMA_VERSION", "certificate_domain", "sample_widths"]

SCHEMA_VERSION = 2


def certificate_domain(cert: dict[str, Any], where: str = "domain") -> Any:
    """The domain of `cert["domain"]` as the registered domain type of
    `cert["checkpoint"]["system"]` (`ConfigError`, a `UserError`, when it does not parse)."""
    return domain_from_dict(cert["domain"], system=cert["checkpoint"]["system"], where=where)


def sample_widths(domain: Any) -> dict[str, int]:
    """`{"x", "x_star", "u_star", "w"}` -> the width of each part of a sample of `domain`."""
    s = domain.sample(1, torch.Generator().manual_seed(0), torch.float64)
    return {"x": s.x.shape[-1], "x_star": s.x_star.shape[-1], "u_star": s.u_star.shape[-1],
            "w": s.w.shape[-1]}
