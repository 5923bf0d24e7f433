"""The terminal summary of `certify run`: rows read from certificate.json, nothing recomputed."""

from __future__ import annotations

from certify.report.summary import format_summary
from tests.certify.report_fixtures import make_certificate


def _row(text: str, label: str) -> str:
    line = next(ln for ln in text.splitlines() if ln.startswith(label))
    return line[len(label):].strip()


def test_summary_shows_the_gain_floor_or_why_there_is_none() -> None:
    cert = make_certificate()[0]
    cert["gain"]["floor"] = {"applicable": True, "alpha_floor": 1.2106, "min_alpha_floor": 0.9394,
                             "argmin_lambda": 1.583}
    text = format_summary(cert)
    assert "1.211, 0.9394 (at lambda 1.583)" in _row(text, "gain floor at equilibrium: lambda*, best")
    cert["gain"]["floor"] = {"applicable": False, "reason": "no hover in the domain"}
    assert _row(format_summary(cert), "gain floor at equilibrium: lambda*, best") == \
        "n/a (no hover in the domain)"
    cert["gain"]["floor"] = None
    assert _row(format_summary(cert), "gain floor at equilibrium: lambda*, best") == "n/a"


def test_summary_never_rounds_an_incomplete_gridding_to_100_percent() -> None:
    cert = make_certificate()[0]
    cert["c1_grid"]["certified_volume_fraction"] = 1 - 4e-9
    assert _row(format_summary(cert), "C1 gridding").startswith("> 99.999 % of the volume")
    cert["c1_grid"]["certified_volume_fraction"] = 1.0
    assert _row(format_summary(cert), "C1 gridding").startswith("100.000 % of the volume")


def test_summary_states_the_share_proved_outside_the_domain() -> None:
    cert = make_certificate()[0]
    assert "outside" not in _row(format_summary(cert), "C1 gridding")  # no test ran: silent
    cert["c1_grid"]["outside_volume_fraction"] = 0.123456
    assert _row(format_summary(cert), "C1 gridding").endswith(
        "12.346 % proved outside the domain's states")
