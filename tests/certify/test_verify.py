"""`certify verify`: an untouched certificate verifies; an edit, a forgery with recomputed digests,
another checkpoint and unreadable files do not. Certificates come from real short runs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from certify.cli.main import main
from certify.verification.verify import PER_POINT_ATOL, verify_certificate
from tests.certify.certificate_fixtures import read, reseal


@pytest.fixture
def gain_copy(gain_run, tmp_path) -> tuple[Path, Path]:
    return Path(shutil.copytree(gain_run[0], tmp_path / "cert")), gain_run[1]


def _verify(capsys, folder: Path, ckpt: Path, *extra: str) -> tuple[int, str, str]:
    # The 600-point certificate's gain is refuted at fresh points (see the fresh-point test):
    # the other tests check steps (a) to (e) and skip (f) unless they ask for it.
    fresh = [] if "--fresh" in extra else ["--fresh", "0"]
    rc = main(["verify", str(folder), "--checkpoint", str(ckpt), "--no-progress", *fresh,
               *extra])
    out, err = capsys.readouterr()
    return rc, out.strip(), err.strip()


def _failed(capsys, folder: Path, ckpt: Path, step: str) -> str:
    rc, out, err = _verify(capsys, folder, ckpt)
    assert rc == 1, (out, err)
    assert len(out.splitlines()) == 1 and out.startswith(f"verification failed ({step})"), out
    return out


@pytest.mark.parametrize("which", ["gain_run", "violated_run"])
def test_untouched_certificate_verifies(request, capsys, which) -> None:
    folder, ckpt = request.getfixturevalue(which)
    rc, out, _ = _verify(capsys, folder, ckpt)
    assert rc == 0 and out.startswith("verified: ") and len(out.splitlines()) == 1
    # the certificate.json path works as well as its folder
    assert _verify(capsys, folder / "certificate.json", ckpt)[0] == 0


def test_recomputation_covers_the_subset_and_the_worst_points(gain_run) -> None:
    folder, ckpt = gain_run
    cert, _ = read(folder)
    res = verify_certificate(folder, ckpt, sample=50, seed=3, fresh=0, progress=False)
    assert res.ok and res.verdict == "INCOMPLETE" and res.n_points == cert["points"]["n"]
    # 50 drawn points plus the 10 worst ones (some may coincide)
    assert 50 <= res.n_recomputed <= 50 + len(cert["worst_points"])
    assert set(res.max_abs_diff) >= {"ccm_max_eig", "mu0", "alpha0", "c1_max_eig", "w_min_eig",
                                     "w_max_eig", "r1_max_eig", "r2_min_eig"}
    assert max(res.max_abs_diff.values()) <= PER_POINT_ATOL


@pytest.mark.parametrize("path, value", [
    (("gain", "alpha_star"), 1.0),
    (("points", "worst_ccm_eig"), -0.5),
    (("scenario", "eps"), 1e-9),
    (("gain", "floor", "curve", 3, 1), 0.5),  # deep in the gain floor's curve
    (("worst_points", 2, "x", 5), 0.0),
    (("verdict",), "CERTIFIED_ON_SAMPLES"),
])
def test_editing_one_value_of_the_json_fails_the_digest(capsys, gain_copy, path, value) -> None:
    folder, ckpt = gain_copy
    cert, _ = read(folder)
    target = cert
    for key in path[:-1]:
        target = target[key]
    assert target[path[-1]] != value
    target[path[-1]] = value
    (folder / "certificate.json").write_text(json.dumps(cert, indent=2))
    assert "content_sha256" in _failed(capsys, folder, ckpt, "digest")


def test_editing_the_npz_fails_its_digest(capsys, gain_copy) -> None:
    folder, ckpt = gain_copy
    _, arrays = read(folder)
    arrays["mu0"][7] *= 0.5
    np.savez_compressed(folder / "certificate_data.npz", **arrays)
    assert "data_sha256" in _failed(capsys, folder, ckpt, "digest")


def _floor_forgery(cert, arrays) -> None:
    alpha = 0.9 * cert["gain"]["floor"]["alpha_floor"]
    cert["gain"]["alpha_star"] = cert["gain"]["mu_star"] = alpha
    cert["certified_gain"].update(alpha=alpha, mu=alpha, radius=alpha * cert["certified_gain"]
                                  ["wbar"])


def _set(section: str, key: str, value) -> callable:
    def edit(cert, arrays) -> None:
        cert[section][key] = value
    return edit


@pytest.mark.parametrize("edit, step", [
    (_floor_forgery, "consistency"),
    (_set("points", "worst_ccm_eig", 0.5), "consistency"),
    (_set("points", "ccm_fraction_ok", 0.5), "consistency"),
    (_set("certified_gain", "alpha", 1.0), "consistency"),
    (lambda cert, arrays: cert.update(checkpoint_sha256="0" * 64), "checkpoint"),
])
def test_a_forger_who_recomputes_the_digests_is_caught(capsys, gain_copy, edit, step) -> None:
    folder, ckpt = gain_copy
    reseal(folder, edit)
    _failed(capsys, folder, ckpt, step)


def test_consistent_forgery_of_the_data_is_caught_by_the_recomputation(capsys, gain_copy) -> None:
    """Every Ccm eigenvalue made twice as negative, in the npz and in every summary number
    derived from it: the certificate is consistent with itself, but not with the checkpoint."""
    folder, ckpt = gain_copy

    def edit(cert, arrays) -> None:
        arrays["ccm_max_eig"] *= 2.0
        cert["points"]["worst_ccm_eig"] *= 2.0
        for row in cert["worst_points"]:
            row["value"] *= 2.0

    reseal(folder, edit)
    out = _failed(capsys, folder, ckpt, "recomputation")
    assert "ccm_max_eig" in out or "worst_points" in out


def test_forged_gain_data_is_caught_by_the_recomputation(capsys, gain_copy) -> None:
    folder, ckpt = gain_copy
    reseal(folder, lambda cert, arrays: arrays["alpha0"].__imul__(0.5))
    assert "alpha0" in _failed(capsys, folder, ckpt, "recomputation")


def test_certificate_of_another_checkpoint_fails(capsys, gain_run, violated_run) -> None:
    out = _failed(capsys, gain_run[0], violated_run[1], "checkpoint")
    assert "another checkpoint" in out


@pytest.mark.parametrize("damage, message", [
    ("no_json", "certificate not found"),
    ("bad_json", "cannot read certificate"),
    ("no_npz", "certificate_data.npz not found"),
    ("bad_npz", "not a readable .npz"),
    ("no_ckpt", "checkpoint not found"),
    ("bad_ckpt", "checkpoint"),
])
def test_missing_or_corrupt_files_exit_2_with_one_line(capsys, gain_copy, damage, message) -> None:
    folder, ckpt = gain_copy
    if damage == "no_json":
        (folder / "certificate.json").unlink()
    elif damage == "bad_json":
        (folder / "certificate.json").write_text('{"schema_version": 2,')
    elif damage == "no_npz":
        (folder / "certificate_data.npz").unlink()
    elif damage == "bad_npz":
        raw = (folder / "certificate_data.npz").read_bytes()
        (folder / "certificate_data.npz").write_bytes(raw[: len(raw) // 2])
    elif damage == "no_ckpt":
        ckpt = folder / "absent.pt"
    else:
        ckpt = folder / "broken.pt"
        ckpt.write_bytes(b"not a checkpoint")
    rc, out, err = _verify(capsys, folder, ckpt)
    assert rc == 2 and out == ""
    assert err.startswith("error: ") and len(err.splitlines()) == 1 and message in err, err
    assert "Traceback" not in err


def test_schema_1_certificate_is_refused_by_version(capsys, gain_copy) -> None:
    folder, ckpt = gain_copy
    reseal(folder, lambda cert, arrays: cert.update(schema_version=1))
    assert "schema_version is 1" in _failed(capsys, folder, ckpt, "schema")


def test_a_gain_from_few_samples_is_refuted_at_fresh_points(capsys, gain_run) -> None:
    """600 points give alpha* ~1.70 where 1e5 points give 2.11: fewer samples look better. The
    fresh points of step (f) find points where R1 or R2 fail at that gain: exit 1, naming the
    claim, the count and the seed."""
    rc, out, _ = _verify(capsys, *gain_run, "--fresh", "1000")
    assert rc == 1 and out.startswith("verification failed (fresh points): claim R1 fails at")
    assert "of 1000 fresh points (seed " in out and "at the certified gain alpha = " in out


def test_fresh_points_are_not_checked_for_a_violated_certificate(capsys, violated_run) -> None:
    rc, out, _ = _verify(capsys, *violated_run, "--fresh", "500")
    assert rc == 0 and "no fresh points (a VIOLATED certificate claims nothing to test)" in out


def test_fresh_seed_differs_from_every_seed_of_the_run() -> None:
    from certify.verification.fresh import fresh_seed

    cert = {"seed": 20261212}
    assert fresh_seed(cert, 0) not in {20261212, 20261213, 20261214}
    assert fresh_seed(cert, 1) != fresh_seed(cert, 0)
