"""Chunked worst-vertex search (`certify.sampling.evaluate.vertex_worst`): the same bits for any
chunk size, the same bits as one batch over every state, and a heap that does not grow with the
number of states.

Exact equality (`torch.equal`, NaN where the other has NaN) is asked, not a tolerance: the
chunks only cut the batch of states, and every operation acts on each state's `2^(m+p)`
vertices alone, so a state's numbers cannot depend on the other states of its chunk.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from certify.sampling.evaluate import VertexWorst, _mu0_fast, vertex_signs, vertex_worst
from rccm_verify.errors import InputError

FIELDS = ("max_eig", "argmax_eig", "mu0", "argmax_mu0")


def _vertex_problem(V: int, q: int = 5, n_in: int = 4, p: int = 2, seed: int = 0,
                    failing: tuple[int, ...] = (3,)):
    """Random `Ccm0 (V,q,q)` negative definite, slopes `dCcm (V,n_in,q,q)`, `M (V,q,q)`
    positive definite, `E_w (V,q,p)`; the states `failing` get slopes large enough for some
    vertex to have `Ccm >= 0` (mu0 NaN there)."""
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(V, q, q, generator=g, dtype=torch.float64)
    Ccm0 = -(A @ A.transpose(1, 2) + q * torch.eye(q, dtype=torch.float64))
    D = 0.3 * torch.randn(V, n_in, q, q, generator=g, dtype=torch.float64)
    dCcm = 0.5 * (D + D.transpose(-1, -2))
    for i in failing:
        dCcm[i] *= 200.0
    B = torch.randn(V, q, q, generator=g, dtype=torch.float64)
    M = B @ B.transpose(1, 2) + torch.eye(q, dtype=torch.float64)
    E_w = torch.randn(V, q, p, generator=g, dtype=torch.float64)
    return Ccm0, dCcm, M, E_w


def _same(a: VertexWorst, b: VertexWorst) -> bool:
    """Bit for bit, NaN where the other has NaN."""
    for k in FIELDS:
        x, y = getattr(a, k), getattr(b, k)
        if x.dtype != y.dtype or x.shape != y.shape:
            return False
        if x.is_floating_point():
            if not torch.equal(torch.isnan(x), torch.isnan(y)):
                return False
            x, y = torch.nan_to_num(x, nan=0.0), torch.nan_to_num(y, nan=0.0)
        if not torch.equal(x, y):
            return False
    return torch.equal(a.signs, b.signs)


def _one_batch(Ccm0, dCcm, M, E_w) -> VertexWorst:
    """Every vertex of every state in one batch `(V, 2^(m+p), q, q)`, written out here."""
    V, nv = Ccm0.shape[0], 2 ** dCcm.shape[1]
    signs = vertex_signs(dCcm.shape[1])
    Cv = Ccm0.unsqueeze(1) + torch.einsum("vk,bkij->bvij", signs, dCcm)
    Cv = 0.5 * (Cv + Cv.transpose(-1, -2))
    max_eig, argmax_eig = torch.linalg.eigvalsh(Cv)[..., -1].max(dim=1)
    ME = (M @ E_w).unsqueeze(1).expand(V, nv, *E_w.shape[1:]).reshape(-1, *E_w.shape[1:])
    mu = _mu0_fast(Cv.reshape(-1, *Cv.shape[2:]), ME).reshape(V, nv)
    mu0, argmax_mu0 = torch.nan_to_num(mu, nan=-torch.inf).max(dim=1)
    mu0 = torch.where(torch.isnan(mu).any(dim=1), torch.full_like(mu0, float("nan")), mu0)
    return VertexWorst(max_eig, argmax_eig, mu0, argmax_mu0, signs)


def test_chunked_vertex_worst_equals_one_batch_exactly():
    data = _vertex_problem(23)
    chunked = vertex_worst(*data, chunk=4)
    assert bool(torch.isnan(chunked.mu0[3])) and int(torch.isnan(chunked.mu0).sum()) == 1
    assert bool((chunked.max_eig[3] > 0)) and bool((chunked.max_eig[:3] < 0).all())
    assert _same(chunked, _one_batch(*data))


@pytest.mark.parametrize("chunk", [1, 2, 5, 22, 23, 64])
def test_vertex_worst_chunk_size_does_not_change_the_result(chunk):
    data = _vertex_problem(23, seed=1, failing=(0, 22))
    assert _same(vertex_worst(*data, chunk=chunk), vertex_worst(*data, chunk=7))


def test_vertex_worst_of_no_states_is_empty():
    vw = vertex_worst(*_vertex_problem(0, failing=()))
    assert all(getattr(vw, k).shape == (0,) for k in FIELDS)
    assert vw.argmax_eig.dtype == torch.long and vw.mu0.dtype == torch.float64


@pytest.mark.parametrize("chunk", [0, -1, 2.0, True])
def test_vertex_worst_refuses_a_bad_chunk(chunk):
    with pytest.raises(InputError, match="chunk must be a positive integer"):
        vertex_worst(*_vertex_problem(3, failing=()), chunk=chunk)


_HEAP_SCRIPT = textwrap.dedent("""
    from tests.certify.test_memory_chunks import _vertex_problem
    from certify.sampling.evaluate import vertex_worst

    def peak_kb():
        with open("/proc/self/status") as f:
            return next(int(l.split()[1]) for l in f if l.startswith("VmHWM"))

    small, large = (_vertex_problem(V, q=9, n_in=10, p=6, failing=()) for V in (96, 960))
    vertex_worst(*small)
    before = peak_kb()
    vertex_worst(*large)
    print((peak_kb() - before) // 1024)
""")


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="reads /proc/self/status")
def test_vertex_worst_peak_memory_does_not_grow_with_the_states():
    """Regression: 960 states at 2^10 vertices, in chunks of 32 as `certify run` does, must peak
    about where 96 states did (the chunk's temporaries, about 100 MB). With one result tensor
    kept per chunk the heap grew by tens of MB per chunk, about 1 GB here."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", _HEAP_SCRIPT], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).parents[2],
                         env=env | {"OMP_NUM_THREADS": "1"})
    grown_mb = int(out.stdout.strip().splitlines()[-1])
    assert grown_mb < 200, f"peak memory grew by {grown_mb} MB from 96 to 960 states"
