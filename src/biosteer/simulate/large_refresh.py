"""The large engine's refresh: new lists for the rows that ran out, every other list kept.

A rebuild (``LargeTVA._rebuild``) gives every agent a new list. In a flock of very different
densities (``benchmarks/scale.py --layout mixed``: 20 clusters whose widths span two decades)
the densest clusters' lists run out within a few steps, the sparse ones' after a hundred, and
each rebuild was for everyone: 10^6 agents in 2D rebuilt every 5-6 steps at 1.0-1.2 us an
agent (a KD-tree's search: the grid does not suit the flock), 78 % of the run's time, though
at each 15 % of the rows had no room left once the others' strays were allowed for, and most
of the others plenty: a refresh there finds 15-22 % of the rows stale, every 5 steps.

A refresh moves the rebuild positions on to the positions now (``Strays.rebase(refresh=True)``;
the grid stays the last rebuild's, searched for rescues as far off as the strays have added up):
every list kept has its bounds moved with them (``shrink_bounds``: less its own stray and the
farthest any other agent's), and the *stale* rows, whose room left is less than they have just
lost (at that pace they would run out before the next refresh), are searched again, each
within its last list, and stored with fresh bounds (``store_refreshed``). They are searched on
the last rebuild's KD-tree, kept and refitted to the positions now (``tree_kernels.refit``:
every agent stays in its leaf, the boxes are made tight again; 9-17 ns an agent against 140-180
for a new tree, and a search 5-30 % slower 10-60 steps after the build, the same lists: 10^6
mixed agents, 2D). The lists are the same exact lists; only which rows are searched when
changes.

Only where the last rebuild searched the tree (the tree a refresh refits). A grid that suits
the flock rebuilds at 0.3-0.4 us an agent, about what building a tree and searching the 17-20 %
of stale rows (0.7-0.8 us a row) would take in the clustered flock of 10^6 (2D), and a tree
held between its rebuilds (~42 B an agent) would take it past its memory target (110 of 120 B
an agent). Then by what was measured (``Refresh``): the first refresh is made when its
estimate (the last rebuild's time per agent for each stale row) is at most half the rebuild's
time, so that it costs less than the rebuild it replaces even if the next comes twice as soon;
from then on, whichever of a refresh and a rebuild gave the cheaper steps from it to the next,
and a rebuild after ``REFRESH_RETRY`` refreshes in a row (it renews every list and the grid,
and is measured again), and a refresh after as many rebuilds in a row (measured again too).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from biosteer.simulate.large_tree import TreeSearch

#: before a refresh has been measured, one is made while its estimate is at most this share of
#: the last rebuild's time
REFRESH_SHARE = 0.5
#: refreshes in a row after which the lists are rebuilt (the grid's strays reset, the state
#: re-sorted, the rebuild's cost measured again), and rebuilds in a row on the tree after which
#: a refresh is tried again though its last cycle cost more (the flock may have changed)
REFRESH_RETRY = 8


class Refresh:
    """Whether the lists that ran out are refreshed or all rebuilt, and the refresh itself.

    The steps from one refresh or rebuild to the next are a *cycle*; its cost per step (wall
    time of ``compute_controls``, the refresh or rebuild included, see ``stepped``) is what
    chooses once a cycle of each kind has been measured: the kind whose last cycle cost less a
    step. ``count``: refreshes since the engine started."""

    def __init__(self) -> None:
        self.rebuild_s = math.nan
        self.search: TreeSearch | None = None  # the last rebuild's tree, refitted to refresh
        self.base_ns = math.nan  # per agent: the passes over the bounds and the tree's refit
        self.row_ns = math.nan  # per stale row: its search and storing it
        self.count = 0
        self.rate = {"rebuild": math.nan, "refresh": math.nan}  # s per step of the last cycle
        self._kind, self._spent, self._steps, self._in_row = "rebuild", 0.0, 0, 0
        self._rebuilt_in_row = 0

    @property
    def tree(self) -> bool:
        """Whether the last rebuild searched the tree (kept in ``search``)."""
        return self.search is not None

    def forget(self) -> None:
        """A rebuild begins: the last one's tree is let go (before the new one's memory)."""
        self.search = None

    def rebuilt(self, seconds: float, search: Any) -> None:
        """A rebuild took ``seconds`` (wall), and searched ``search`` (its ``TreeSearch``,
        kept to be refitted) or the grid (None): a new cycle."""
        self._cycle("rebuild")
        self.rebuild_s, self.search, self._in_row = seconds, search, 0
        self._rebuilt_in_row += 1

    def stepped(self, seconds: float) -> None:
        """A ``compute_controls`` took ``seconds`` (wall)."""
        self._spent += seconds
        self._steps += 1

    def _cycle(self, kind: str) -> None:
        if self._steps:
            self.rate[self._kind] = self._spent / self._steps
        self._kind, self._spent, self._steps = kind, 0.0, 0

    def worth(self, n: int, stale: int) -> bool:
        """Whether refreshing ``stale`` of ``n`` rows is expected to pay: the last cycles'
        cost a step once both kinds were measured, else the estimate (see the module)."""
        if not (self.tree and self.rebuild_s > 0) or self._in_row >= REFRESH_RETRY:
            return False
        if not math.isnan(self.rate["refresh"] + self.rate["rebuild"]):
            return (self.rate["refresh"] <= self.rate["rebuild"]
                    or self._rebuilt_in_row >= REFRESH_RETRY)
        per_row = self.rebuild_s / n * 1e9 if math.isnan(self.row_ns) else self.row_ns
        base = 0.0 if math.isnan(self.base_ns) else self.base_ns
        return (base * n + per_row * stale) * 1e-9 <= REFRESH_SHARE * self.rebuild_s

    def run(self, position: Any, ids: Any, store: Any, bound: Any, expire: Any, strays: Any,
            tier: int, kq: int, nchunk: int) -> bool:
        """Refresh the stale rows of the lists ``store`` (a ``CandidateLists``) with
        ``bound``, ``expire`` and ``strays`` (see ``LargeTVA``), if ``worth`` it; False
        (nothing changed) when a rebuild should be made instead."""
        from biosteer.simulate import large_refresh_kernels as rk

        n, m = store.lists.shape
        tree = self.search
        if tree is None or not n == position.shape[0] == strays.ref.shape[0] or m >= n - 1:
            return False
        self._cycle(self._kind)  # the cycle ends here: its cost a step is known
        if self.count == 0:  # the kernels' first calls load them (untimed: see grid_row_ns)
            self.load_kernels(position, ids, store, bound, expire, strays, tier, kq)
        started = time.perf_counter()
        # counted first, the bounds left as they are: a declined refresh changes nothing (a
        # rebuild's cell size follows the bounds)
        args = (position, strays.ref, strays.centre, strays.shift, strays.dmax + strays.slop(),
                store.lists, store.spill, store.spilled, store.rel, bound, kq)
        if not self.worth(n, int(rk.shrink_bounds(*args, False, np.empty(0, np.bool_),
                                                  nchunk))):
            return False
        stale = np.empty(n, dtype=np.bool_)
        rk.shrink_bounds(*args, True, stale, nchunk)
        strays.rebase(position, refresh=True)
        rows = np.flatnonzero(stale)
        del stale
        tree.refit(position)
        ats = np.sort(tree.at(rows))  # in the tree's order: each block's rows are near
        searched = time.perf_counter()
        for block, found in tree.warm_blocks(m, store, ats):
            rk.store_refreshed(block, found, position, store.lists, store.spill,
                               store.spilled, store.rel, store.span, tier, bound, expire,
                               nchunk)
        done = time.perf_counter()
        self.base_ns = (searched - started) / n * 1e9
        self.row_ns = (done - searched) / max(ats.size, 1) * 1e9
        self.count += 1
        self._in_row, self._rebuilt_in_row = self._in_row + 1, 0
        self._cycle("refresh")
        return True

    @staticmethod
    def load_kernels(position: Any, ids: Any, store: Any, bound: Any, expire: Any, strays: Any,
                     tier: int, kq: int) -> None:
        """The refresh's kernels called on no rows, and the tree's refit on a tree of one
        agent (they are loaded, or compiled, on their first call in a process: not a cost of
        the refresh)."""
        from biosteer.neighbours import tree_kernels as tk
        from biosteer.simulate import large_list_kernels as ll
        from biosteer.simulate import large_refresh_kernels as rk

        one, at = np.zeros((1, position.shape[1])), np.zeros(1, dtype=np.int64)
        tk.refit(one, 0, at, one.copy(), at, at + 1, one.copy(), one.copy())

        rk.shrink_bounds(position[:0], strays.ref[:0], strays.centre, strays.shift, 0.0,
                         store.lists[:0], store.spill, store.spilled, store.rel, bound[:0], kq,
                         True, np.empty(0, np.bool_), 1)
        rows = np.empty(0, dtype=np.int64)  # slots of the tree's order
        ll.seed_limits(rows, position, store.lists, store.spill, store.spilled, store.rel,
                       np.empty(0))
        rk.store_refreshed(rows, np.empty((0, store.lists.shape[1]), ids.dtype), position,
                           store.lists, store.spill, store.spilled, store.rel, store.span, tier,
                           bound, expire, 1)
