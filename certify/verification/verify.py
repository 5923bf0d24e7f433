"""`certify verify` as a library function: is a certificate what `certify run` wrote for this
checkpoint, and do its numbers follow from the checkpoint?

Steps, in order, stopping at the first that disagrees: (a) schema, (b) digests of the JSON and
of the npz (`certify.report.digest`), (c) the checkpoint's SHA-256, (d) internal consistency
(`certify.verification.consistency`), (e) recomputation: the sample is re-drawn from the recorded domain,
seed and N exactly as `certify.pipeline` draws it, and K of its points (always including the
worst points) are evaluated again and compared with `certificate_data.npz`.

Tolerances of (e): the recomputation runs the pipeline's own float64 code (`evaluate_points`,
`closed_form_gain`, `check_gain`) on a subset, assembled at the certificate's rate, where the
pipeline assembled at the trained rate and shifted `Ccm` by `2 (lambda - lambda_0) M`; the two
differ by a few roundings of the block entries (~1e-15 of the block's norm) and the batched
linear algebra may round differently for another batch composition. An eigenvalue moves by at
most that perturbation's norm, and `mu0` by it times `||(-Ccm)^-1|| * mu0`, so `PER_POINT_ATOL`
+ `PER_POINT_RTOL` (1e-9 each) leave a margin of ~1e5 over blocks of norm ~1e2 and
`lambda_max(Ccm)` down to -1e-3, while any edit a reader could care about is far larger. The
re-drawn states must equal the recorded worst points to `STATE_TOL` (the same sampler; only a
different libm's last bit in sin/cos could move them).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from certify.verification.consistency import consistency_problems, data_problems, schema_problems
from certify.report.digest import content_digest, file_digest
from certify.sampling.evaluate import evaluate_points
from certify.verification.fresh import fresh_point_problem
from certify.gain.closed_form import check_gain, closed_form_gain
from certify.gain.problem import GainProblem
from certify.report.schema import certificate_domain
from certify.verification.falsifier_check import falsifier_recomputation_problem
from certify.verification.search_states_check import search_states_recomputation_problem
from rccm_verify.io.checkpoint import Checkpoint, load_checkpoint
from rccm_verify.systems.quadrotor.domain import Samples
from rccm_verify.errors import InputError

__all__ = ["PER_POINT_ATOL", "PER_POINT_RTOL", "STATE_TOL", "CertificateFiles",
           "CertificateRejected", "VerifyResult", "read_certificate", "integrity_problem",
           "certificate_for_use", "recomputation_problems", "verify_certificate"]

PER_POINT_ATOL = 1e-9
PER_POINT_RTOL = 1e-9
STATE_TOL = 1e-12  # absolute + relative, re-drawn sample rows against the recorded worst points
DATA_NAME = "certificate_data.npz"


class CertificateRejected(Exception):
    """A readable certificate that disagrees with itself, its data or its checkpoint (exit 1)."""


@dataclass(frozen=True)
class CertificateFiles:
    """`certificate.json` as a dict, the arrays of the npz beside it, and both paths."""

    json_path: Path
    data_path: Path
    cert: Any
    arrays: dict[str, np.ndarray]


def read_certificate(path: str | Path) -> CertificateFiles:
    """Read `path` (a certificate.json or its folder) and the npz beside it; `InputError` when a
    file is missing, unreadable or not JSON / not an npz."""
    path = Path(path)
    json_path = path / "certificate.json" if path.is_dir() else path
    data_path = json_path.parent / DATA_NAME
    if not json_path.is_file():
        raise InputError(f"certificate not found: {json_path}")
    try:
        cert = json.loads(json_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"cannot read certificate {json_path}: {exc}") from None
    if not data_path.is_file():
        raise InputError(f"{DATA_NAME} not found beside {json_path}")
    try:
        with np.load(data_path, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in data.files}
    except Exception as exc:  # zipfile, zlib, pickle and value errors of a damaged archive
        raise InputError(f"cannot read {data_path}: not a readable .npz ({exc})") from None
    return CertificateFiles(json_path, data_path, cert, arrays)


def integrity_problem(files: CertificateFiles) -> tuple[str, str] | None:
    """`(step, problem)` of the first failing step among schema, digest and consistency (the
    checks that need no checkpoint), or None when all agree."""
    cert = files.cert
    schema = schema_problems(cert)
    if schema:
        return "schema", "; ".join(schema)
    if cert["content_sha256"] != content_digest(cert):
        return "digest", ("content_sha256 does not match the certificate's content: "
                          "certificate.json was edited after it was written")
    if cert["data_sha256"] != file_digest(files.data_path):
        return "digest", f"data_sha256 does not match {DATA_NAME}: the data file was replaced"
    problems = consistency_problems(cert) + data_problems(cert, files.arrays)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        return "consistency", problems[0] + more
    return None


def _checkpoint_problem(cert: dict[str, Any], ckpt: Checkpoint) -> str | None:
    if cert["checkpoint_sha256"] != ckpt.sha256:
        return (f"the checkpoint's SHA-256 {ckpt.sha256[:12]}... is not the certificate's "
                f"checkpoint_sha256 {cert['checkpoint_sha256'][:12]}...: another checkpoint")
    if cert["checkpoint"]["robust"] is not ckpt.robust:
        return "checkpoint.robust does not match the checkpoint"
    return None


def certificate_for_use(path: str | Path, ckpt: Checkpoint,
                        warn: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The certificate at `path` for a verb that uses its gain (tube, simulate, points):
    integrity and consistency checked, `checkpoint_sha256` equal to `ckpt`'s, not VIOLATED and
    with a `certified_gain`; else `CertificateRejected`. INCOMPLETE is allowed with a warning."""
    files = read_certificate(path)
    failed = integrity_problem(files)
    if failed is not None:
        raise CertificateRejected(f"certificate {files.json_path} refused ({failed[0]}): "
                                  f"{failed[1]}")
    cert = files.cert
    problem = _checkpoint_problem(cert, ckpt)
    if problem is not None:
        raise CertificateRejected(f"certificate {files.json_path} refused: {problem}")
    if cert["verdict"] == "VIOLATED":
        raise CertificateRejected(f"certificate {files.json_path} is VIOLATED: it certifies no "
                                  f"gain ({'; '.join(cert['failures'][:1])})")
    if cert["certified_gain"] is None:
        raise CertificateRejected(f"certificate {files.json_path} certifies no gain "
                                  f"(scope: {cert['scope']})")
    if cert["verdict"] == "INCOMPLETE":
        (warn or _stderr)(f"warning: certificate {files.json_path} is INCOMPLETE, nothing is "
                          f"certified until it is rerun: {'; '.join(cert['incomplete'][:2])}")
    return cert


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


@dataclass(frozen=True)
class VerifyResult:
    """Outcome of `verify_certificate`: `ok`, the failing `step` and `problem` (None when ok),
    the certificate's verdict, how many points were recomputed, the largest per-point
    differences by array, the time taken and how many fresh points held every claim."""

    ok: bool
    step: str | None
    problem: str | None
    verdict: str | None
    n_points: int = 0
    n_recomputed: int = 0
    max_abs_diff: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0
    n_fresh: int = 0


def _subset(n: int, k: int, seed: int, forced: list[int]) -> torch.Tensor:
    """Sorted indices: `k` distinct draws from range(n) by `seed`, plus `forced`."""
    rng = np.random.default_rng(seed)
    pick = rng.choice(n, size=min(k, n), replace=False) if k > 0 else np.zeros(0, np.int64)
    return torch.as_tensor(np.union1d(pick, np.asarray(forced, dtype=np.int64)))


def _recomputed(cert: dict[str, Any], ckpt: Checkpoint, sub: Samples,
                progress: bool) -> dict[str, np.ndarray]:
    """Per-point values at the certificate's rate and gain, `(K,)` each, by the pipeline's code."""
    g = cert["gain"]
    lam = g["lambda"]
    pd = evaluate_points(ckpt, sub, lam, chunk=int(cert["settings"].get("chunk", 2048)),
                         progress=progress)
    problem = GainProblem(pd.Ccm, pd.M, pd.E_w, pd.Ccal, lam)
    closed = closed_form_gain(problem)
    out = {"ccm_max_eig": closed.ccm_max_eig, "mu0": closed.mu0, "alpha0": closed.alpha0,
           "c1_max_eig": torch.linalg.eigvalsh(pd.C1)[:, -1],
           "w_min_eig": pd.W_eig[:, 0], "w_max_eig": pd.W_eig[:, -1]}
    if g["alpha_star"] is not None and g["scale_c"] is not None and g["alpha_star"] > 0:
        chk = check_gain(problem, g["scale_c"], g["mu_star"], g["alpha_star"])
        out["r1_max_eig"], out["r2_min_eig"] = chk.max_eig_r1, chk.min_eig_r2
    return {k: v.detach().cpu().numpy().astype(np.float64) for k, v in out.items()}


def _compare(name: str, got: np.ndarray, rec: np.ndarray, idx: np.ndarray) -> tuple[float, str]:
    """Largest |difference| (NaN pairs agree) and a problem line ('' when within tolerance)."""
    both_nan = np.isnan(got) & np.isnan(rec)
    diff = np.where(both_nan, 0.0, np.abs(got - rec))
    diff = np.where(np.isnan(diff), np.inf, diff)  # NaN on one side only
    bad = diff > PER_POINT_ATOL + PER_POINT_RTOL * np.abs(np.nan_to_num(rec))
    worst = float(diff.max()) if diff.size else 0.0
    if not bad.any():
        return worst, ""
    j = int(np.argmax(np.where(bad, diff, -1.0)))
    return worst, (f"recomputed {name} at point {int(idx[j])} is {float(got[j])!r}, {DATA_NAME} "
                   f"has {float(rec[j])!r} ({int(bad.sum())} of {bad.size} points disagree beyond "
                   f"{PER_POINT_ATOL:g} + {PER_POINT_RTOL:g} relative)")


def _worst_point_problem(cert: dict[str, Any], samples: Samples) -> str | None:
    names = ("x", "x_star", "u_star", "w")
    for k, row in enumerate(cert["worst_points"]):
        i = row["index"]
        if not 0 <= i < samples.x.shape[0]:
            return f"worst_points[{k}].index {i} is outside the sample of {samples.x.shape[0]}"
        for name, drawn in zip(names, samples):
            rec = np.asarray(row[name], dtype=np.float64)
            now = drawn[i].numpy()
            if not np.all(np.abs(rec - now) <= STATE_TOL * (1 + np.abs(now))):
                return (f"worst_points[{k}].{name} is not row {i} of the sample re-drawn from "
                        f"the recorded domain, seed and N")
    return None


def recomputation_problems(cert: dict[str, Any], arrays: dict[str, np.ndarray],
                           ckpt: Checkpoint, *, sample: int = 2000, seed: int = 0,
                           progress: bool = True) -> tuple[str | None, int, dict[str, float]]:
    """Step (e): `(first problem or None, points recomputed, max |diff| by array)`."""
    domain = certificate_domain(cert)
    n, draw_seed = cert["points"]["n"], cert["points"]["seed"]
    samples = domain.sample(n, torch.Generator().manual_seed(draw_seed), torch.float64)
    problem = _worst_point_problem(cert, samples)
    if problem is not None:
        return problem + _versions_note(cert), 0, {}
    idx = _subset(n, sample, seed, [row["index"] for row in cert["worst_points"]])
    sub = Samples(*(t[idx] for t in samples))
    with torch.no_grad():
        got = _recomputed(cert, ckpt, sub, progress)
    diffs: dict[str, float] = {}
    first = None
    for name, values in got.items():
        if name not in arrays:
            continue  # data_problems has already required every array the JSON implies
        diffs[name], problem = _compare(name, values, np.asarray(arrays[name], np.float64)[idx],
                                        idx.numpy())
        first = first or problem or None
    pos = {int(i): j for j, i in enumerate(idx.tolist())}
    for k, row in enumerate(cert["worst_points"]):
        value = got["ccm_max_eig"][pos[row["index"]]]
        if first is None and not abs(value - row["value"]) <= PER_POINT_ATOL + \
                PER_POINT_RTOL * abs(row["value"]):
            first = f"worst_points[{k}].value {row['value']!r} but recomputed {float(value)!r}"
    return first, int(idx.numel()), diffs


def _versions_note(cert: dict[str, Any]) -> str:
    recorded = (cert.get("versions") or {}).get("torch")
    if recorded and recorded != torch.__version__:
        return f" (written with torch {recorded}, read with {torch.__version__})"
    return ""


def verify_certificate(path: str | Path, checkpoint: str | Path, *, sample: int = 2000,
                       seed: int = 0, fresh: int = 1000, progress: bool = True,
                       log: Callable[[str], None] | None = None) -> VerifyResult:
    """Run steps (a) to (f) on the certificate at `path` against the checkpoint file; (f)
    checks the claims at `fresh` new points (`certify.verification.fresh`).

    Unreadable or corrupt files raise `InputError` (exit 2); a disagreement is a result with
    `ok=False` (exit 1). `log` receives one progress line per step (default: stderr)."""
    if isinstance(sample, bool) or not isinstance(sample, int) or sample < 0:
        raise InputError(f"--sample must be a non-negative integer, got {sample!r}")
    if isinstance(fresh, bool) or not isinstance(fresh, int) or fresh < 0:
        raise InputError(f"--fresh must be a non-negative integer, got {fresh!r}")
    say = log or (_stderr if progress else (lambda line: None))
    t0 = time.perf_counter()
    files = read_certificate(path)
    ckpt = load_checkpoint(checkpoint, dtype=torch.float64)
    verdict = files.cert.get("verdict") if isinstance(files.cert, dict) else None

    def fail(step: str, problem: str) -> VerifyResult:
        return VerifyResult(False, step, problem, verdict, seconds=time.perf_counter() - t0)

    say("verify: schema, digests")
    failed = integrity_problem(files)
    if failed is not None and failed[0] != "consistency":
        return fail(*failed)
    say("verify: checkpoint hash")
    problem = _checkpoint_problem(files.cert, ckpt)
    if problem is not None:
        return fail("checkpoint", problem)
    say("verify: internal consistency")
    if failed is not None:
        return fail(*failed)
    n = files.cert["points"]["n"]
    say(f"verify: re-drawing {n} points, recomputing {min(sample, n)} of them")
    problem, k, diffs = recomputation_problems(files.cert, files.arrays, ckpt, sample=sample,
                                               seed=seed, progress=progress)
    if problem is None:
        problem = falsifier_recomputation_problem(files.cert, ckpt)
    if problem is None:
        problem = search_states_recomputation_problem(files.cert, ckpt,
                                                      certificate_domain(files.cert))
    if problem is not None:
        return fail("recomputation", problem)
    if fresh > 0 and verdict != "VIOLATED":
        say(f"verify: the claims at {fresh} fresh points")
        problem = fresh_point_problem(files.cert, ckpt, fresh, seed, progress=progress)
        if problem is not None:
            return fail("fresh points", problem)
    return VerifyResult(True, None, None, verdict, n, k, diffs, time.perf_counter() - t0,
                        n_fresh=fresh if verdict != "VIOLATED" else 0)
