"""Bookkeeping of the gridding refinement (`certify.gridding.run`): cell queues, halving, Ctrl-C.

Cells are `(c, h) (N, 6)` centres and half-widths in `xi` (`certify.gridding.box`); `_Tally`
collects leaves (centre, extent, `CellStatus`, value, bound), counterexamples and statistics
of the batches the work units (`certify.gridding.units`) evaluated.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
from collections import deque
from typing import TYPE_CHECKING, Any, Callable, Iterator

import torch
from torch import Tensor

from certify.gridding.box import XI_WEIGHTS
from certify.gridding.outside import OutsideTest
from certify.gridding.result import CellStatus

if TYPE_CHECKING:
    from certify.gridding.units import BatchOutcome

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


class _Queues:
    """The cells still to evaluate, in two queues of `(c, h)` chunks: `pending` (may hold
    domain states) before `pending_out` (proved free of them), and the current round.

    A round is the cells one queue holds when the round starts (`pending` while it has any);
    `take` hands them out in order and never past the round's end, and the children of a
    round's cells wait for the next one. So the batches, cut from the start of each round,
    are the same whether they are taken one at a time or many in one go."""

    def __init__(self, c: Tensor, h: Tensor) -> None:
        self.pending: deque = deque([(c, h)])
        self.pending_out: deque = deque()
        self._left, self._out = 0, False  # cells left in the round; its queue

    @classmethod
    def resumed(cls, pending: deque, pending_out: deque, left: int, out: bool) -> _Queues:
        """The queues as a stopped run left them: its two deques and its `round`."""
        queues = cls.__new__(cls)
        queues.pending, queues.pending_out = pending, pending_out
        queues._left, queues._out = left, out
        return queues

    @property
    def round(self) -> tuple[int, bool]:
        """The current round: how many of its cells are left, and whether it is `pending_out`'s."""
        return self._left, self._out

    def __bool__(self) -> bool:
        return bool(self.pending or self.pending_out)

    def _queue(self) -> deque:
        return self.pending_out if self._out else self.pending

    def take(self, k: int) -> tuple[Tensor, Tensor, Tensor]:
        """Up to `k >= 1` cells `(c, h) (N, 6)` of the current round (a new one if it is over)
        and whether each is known to be free of domain states `(N,) bool`."""
        if self._left == 0:
            self._out = not self.pending
            self._left = sum(len(c) for c, _ in self._queue())
        c, h = _take(self._queue(), min(k, self._left))
        self._left -= len(c)
        return c, h, torch.full((len(c),), self._out, dtype=torch.bool)

    def put_back(self, c: Tensor, h: Tensor) -> None:
        """Return the cells last taken, unevaluated, to the front of their round."""
        self._queue().appendleft((c, h))
        self._left += len(c)

    def add(self, c: Tensor, h: Tensor, out: Tensor) -> None:
        """Queue cells `(c, h)` for the next rounds, by whether each is free of domain states."""
        for target, rows in ((self.pending, ~out), (self.pending_out, out)):
            if bool(rows.any()):
                target.append((c[rows], h[rows]))


def _split(c: Tensor, h: Tensor, out: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Halve each cell along its longest `w`-scaled side: `2N` children, the two of each cell
    next to each other in the cells' order (so the queue's order, breadth first, does not
    depend on how the cells were batched); a child of a cell without domain states, `out`,
    has none either."""
    dim = (h * torch.tensor(XI_WEIGHTS, dtype=_DT)).argmax(dim=1)
    rows = torch.arange(len(c))
    h = h.clone()
    h[rows, dim] *= 0.5
    left, right = c.clone(), c.clone()
    left[rows, dim] -= h[rows, dim]
    right[rows, dim] += h[rows, dim]
    pair = lambda a, b: torch.stack([a, b], dim=1).reshape(-1, *a.shape[1:])  # noqa: E731
    return pair(left, right), pair(h, h), pair(out, out)


class _Tally:
    """Accumulates leaves, counterexamples and bound statistics over batches.

    Cells are refined with zero width in the coordinates the condition does not read
    (`active` False); a recorded leaf gets the box's full half-width `h0` there instead, since its
    bound holds along that whole range. Volumes are shares of the box (degenerate sides count 1);
    `certified_volume` is a running sum for the progress bar (the result sums its leaves once).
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

    def record(self, batch: BatchOutcome) -> None:
        """Add one evaluated batch (`certify.gridding.units.BatchOutcome`)."""
        self.leaf(*batch.leaves)
        self.cex.append(batch.cex)
        self.bounds.append(batch.bounds)
        self.lips.append(batch.lips)
        self.won += batch.won
        self.evaluated += batch.evaluated
        self.outside_violated += batch.outside_violated
        self.max_upper = max(self.max_upper, batch.max_upper)
        self.max_value = max(self.max_value, batch.max_value)


def _leave_pending(tally: _Tally, queues: _Queues, outside: OutsideTest | None) -> None:
    """Record the cells left when the budget ran out: `OUTSIDE_DOMAIN` where proved free of
    domain states, `UNCERTIFIED` otherwise (NaN value and bound: never evaluated)."""
    for queue, known in ((queues.pending, False), (queues.pending_out, True)):
        for c, h in queue:
            out = torch.full((len(c),), known, dtype=torch.bool)
            if not known and outside is not None:
                out = outside(c, tally.extent(h))
            status = torch.where(out, int(CellStatus.OUTSIDE_DOMAIN), int(CellStatus.UNCERTIFIED))
            nan = torch.full((len(c),), math.nan, dtype=_DT)
            tally.leaf(c, h, status, nan, nan)
