"""The HTML certificate in a real browser: headless Chromium renders it without console messages,
shows every figure and the verdict, prints to PDF; screenshots go to test-artifacts/.

Chromium is launched once per check with a fresh profile and every network feature off
(the page must need nothing from outside). Console messages are read from Chromium's own log
(`--enable-logging=stderr`): the report has no scripts, so any console line is a failure; a
control page with a script error shows that the scan does catch one. Skipped when Chromium is
not installed (.ci/run installs the Debian package `chromium`).
"""

from __future__ import annotations

import base64
import io
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from certify.report.figures import FIGURE_SPECS
from certify.report.render import render_report
from tests.certify.report_fixtures import make_certificate, write_certificate

pytestmark = [pytest.mark.browser, pytest.mark.slow]

ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"
_CHROMIUM = next((p for p in (shutil.which("chromium"), shutil.which("chromium-browser"),
                              "/usr/bin/chromium") if p and Path(p).is_file()), None)
_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
          "--disable-background-networking", "--disable-component-update", "--disable-sync",
          "--hide-scrollbars", "--enable-logging=stderr", "--v=0")
_CONSOLE = re.compile(r"CONSOLE|Uncaught|Failed to load resource|net::ERR_")
_WIDTH, _HEIGHT = 1280, 1600

needs_chromium = pytest.mark.skipif(
    _CHROMIUM is None, reason="headless Chromium not installed (apt-get install chromium)")


def _chromium(tmp: Path, page: Path, *args: str) -> subprocess.CompletedProcess[str]:
    profile = tmp / f"profile-{len(list(tmp.glob('profile-*')))}"  # fresh per launch
    return subprocess.run(
        [_CHROMIUM, *_FLAGS, f"--user-data-dir={profile}", *args, page.resolve().as_uri()],
        capture_output=True, text=True, timeout=120, check=False)


def _console_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if _CONSOLE.search(line)]


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = {}
    for verdict in ("CERTIFIED_ON_SAMPLES", "VIOLATED"):
        root = tmp_path_factory.mktemp(verdict.lower())
        write_certificate(root, *make_certificate(verdict))
        render_report(root)
        out[verdict] = root / "certificate.html"
    return out


def _banner_pixels(screenshot: Path, rgb: tuple[int, int, int]) -> int:
    """Pixels within 12 per channel of `rgb` in the top of the page (above the first figure)."""
    image = np.asarray(Image.open(screenshot).convert("RGB").crop((0, 0, _WIDTH, 450)), int)
    return int((np.abs(image - np.array(rgb)).max(axis=-1) <= 12).sum())


@needs_chromium
def test_console_scan_catches_a_script_error(tmp_path: Path) -> None:
    page = tmp_path / "broken.html"
    page.write_text('<!DOCTYPE html><p>x</p><script>throw new Error("boom")</script>', "utf-8")
    result = _chromium(tmp_path, page, "--dump-dom")
    assert any("Uncaught Error: boom" in line for line in _console_lines(result.stderr))


@needs_chromium
@pytest.mark.parametrize("verdict, colour, other", [
    ("CERTIFIED_ON_SAMPLES", (0x1a, 0x7f, 0x37), (0xcf, 0x22, 0x2e)),
    ("VIOLATED", (0xcf, 0x22, 0x2e), (0x1a, 0x7f, 0x37)),
])
def test_report_renders_in_chromium(reports: dict[str, Path], tmp_path: Path, verdict: str,
                                    colour: tuple[int, int, int],
                                    other: tuple[int, int, int]) -> None:
    page = reports[verdict]
    ARTIFACTS.mkdir(exist_ok=True)
    suffix = "" if verdict == "CERTIFIED_ON_SAMPLES" else "_violated"
    shot = ARTIFACTS / f"report_screenshot{suffix}.png"
    shot.unlink(missing_ok=True)
    result = _chromium(tmp_path, page, f"--window-size={_WIDTH},{_HEIGHT}", f"--screenshot={shot}")
    assert result.returncode == 0, result.stderr[-2000:]
    assert _console_lines(result.stderr) == []
    image = Image.open(shot)
    image.load()
    assert image.size == (_WIDTH, _HEIGHT)
    assert _banner_pixels(shot, colour) > 500  # the banner's 10 px wide border in its colour
    assert _banner_pixels(shot, other) == 0  # and nothing of the other verdict's colour

    dom = _chromium(tmp_path, page, "--dump-dom")
    assert dom.returncode == 0 and _console_lines(dom.stderr) == []
    banner = re.search(r'<div class="banner (\w+)" role="status">\s*<div class="status">(\w+)<',
                       dom.stdout)
    assert banner and banner.groups() == (
        "certified" if verdict == "CERTIFIED_ON_SAMPLES" else "violated", verdict)
    images = re.findall(r'<img src="data:image/png;base64,([^"]+)" alt="([^"]+)"', dom.stdout)
    expected = len(FIGURE_SPECS) - (verdict == "VIOLATED")  # no simulation in VIOLATED
    assert len(images) == expected == dom.stdout.count("<img ")
    for payload, alt in images:
        png = Image.open(io.BytesIO(base64.b64decode(payload, validate=True)))
        png.load()
        assert png.format == "PNG" and png.width > 0 and png.height > 0, alt


@needs_chromium
def test_report_prints_to_pdf(reports: dict[str, Path], tmp_path: Path) -> None:
    pdf = tmp_path / "certificate.pdf"
    result = _chromium(tmp_path, reports["VIOLATED"], "--no-pdf-header-footer",
                       f"--print-to-pdf={pdf}")
    assert result.returncode == 0 and _console_lines(result.stderr) == []
    data = pdf.read_bytes()
    pages = len(re.findall(rb"/Type\s*/Page[^s]", data))
    assert data.startswith(b"%PDF") and pages >= 3, pages
