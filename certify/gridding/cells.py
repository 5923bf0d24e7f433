"""Bookkeeping of the gridding refinement (`certify.gridding.run`): cell queues, halving, Ctrl-C.

Cells are `(c, h) (N, 6)` centres and half-widths in `xi` (`certify.gridding.box`); `_Tally`
collects leaves (centre, extent, `CellStatus`, value, bound), counterexamples and statistics.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
from collections import deque
from typing import Any, Callable, Iterator

import torch
from torch import Tensor

from certify.gridding.box import XI_WEIGHTS
from certify.gridding.outside import OutsideTest
from certify.gridding.result import CellStatus

_DT = torch.float64


@contextlib.contextmanager
def _sigint_flag() -> Iterator[Callable[[], bool]]:
    """First Ctrl-C sets a flag (the loop stops after its batch); a second one interrupts."""
    hit = [False]
    if threading.current_thread() is not threading.main_thread():
        yield lambda: hit[0]
        return
    previous = signal.getsignal(signal.SIGINT)

    def handler(signum: int, frame: Any) -> None:
        hit[0] = True
        signal.signal(signal.SIGINT, previous)

    signal.signal(signal.SIGINT, handler)
    try:
        yield lambda: hit[0]
    finally:
        signal.signal(signal.SIGINT, previous)


def _take(pending: deque, k: int) -> tuple[Tensor, Tensor]:
    """Pop up to `k` cells `(c, h)` from the front of a deque of `(c (N, 6), h (N, 6))` chunks."""
    cs, hs, count = [], [], 0
    while pending and count < k:
        c, h = pending.popleft()
        if count + len(c) > k:
            cut = k - count
            pending.appendleft((c[cut:], h[cut:]))
            c, h = c[:cut], h[:cut]
        cs.append(c), hs.append(h)
        count += len(c)
    return torch.cat(cs), torch.cat(hs)


def _split(c: Tensor, h: Tensor, out: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Halve each cell along its longest `w`-scaled side: `2N` children (a child of a cell
    without domain states, `out`, has none either)."""
    dim = (h * torch.tensor(XI_WEIGHTS, dtype=_DT)).argmax(dim=1)
    rows = torch.arange(len(c))
    h = h.clone()
    h[rows, dim] *= 0.5
    left, right = c.clone(), c.clone()
    left[rows, dim] -= h[rows, dim]
    right[rows, dim] += h[rows, dim]
    return torch.cat([left, right]), torch.cat([h, h]), torch.cat([out, out])


class _Tally:
    """Accumulates leaves, counterexamples and bound statistics over batches.

    Cells are refined with zero width in the coordinates the condition does not read
    (`active` False); a recorded leaf gets the box's full half-width `h0` there instead, since its
    bound holds along that whole range. Volumes are shares of the box (degenerate sides count 1).
    """

    def __init__(self, h0: Tensor, active: Tensor) -> None:
        self.active, self.h_full = active, h0
        self.h0 = torch.where(h0 > 0, h0, torch.ones_like(h0))
        self.leaves: list[tuple[Tensor, ...]] = []
        self.cex: list[tuple[Tensor, Tensor]] = []
        self.bounds: list[Tensor] = []
        self.lips: list[Tensor] = []
        self.won = self.evaluated = self.outside_violated = 0
        self.certified_volume = 0.0
        self.max_upper = -math.inf
        self.max_value = -math.inf

    def volume(self, h: Tensor) -> Tensor:
        """Share of the box volume of recorded cells `h (N, 6)` (full width where inactive)."""
        share = torch.where(self.h_full > 0, h / self.h0, torch.ones_like(h))
        return torch.prod(share, dim=1)

    def extent(self, h: Tensor) -> Tensor:
        """Half-widths `(N, 6)` of what cells `h` stand for: the box's full one where inactive."""
        return torch.where(self.active, h, self.h_full.expand_as(h))

    def leaf(self, c: Tensor, h: Tensor, status: Tensor, value: Tensor, bound: Tensor) -> None:
        h = self.extent(h)
        self.leaves.append((c, h, status.to(torch.int8), value, bound))
        self.certified_volume += float(self.volume(h[status == CellStatus.CERTIFIED]).sum())


def _leave_pending(tally: _Tally, pending: deque, pending_out: deque,
                   outside: OutsideTest | None) -> None:
    """Record the cells left when the budget ran out: `OUTSIDE_DOMAIN` where proved free of
    domain states, `UNCERTIFIED` otherwise (NaN value and bound: never evaluated)."""
    for queue, known in ((pending, False), (pending_out, True)):
        for c, h in queue:
            out = torch.full((len(c),), known, dtype=torch.bool)
            if not known and outside is not None:
                out = outside(c, tally.extent(h))
            status = torch.where(out, int(CellStatus.OUTSIDE_DOMAIN), int(CellStatus.UNCERTIFIED))
            nan = torch.full((len(c),), math.nan, dtype=_DT)
            tally.leaf(c, h, status, nan, nan)
