"""The large engine's candidate lists from a KD-tree, for flocks no one grid cell suits.

A grid's cell side follows the flock's density; where densities differ by orders of magnitude
(clusters of very different widths) the cell that keeps the dense clusters' cells small makes
a sparse cluster's agent walk thousands of empty cells of the sparse (hashed) grid for each
list: 10^5 agents in 20 clusters whose widths span two decades (``benchmarks/scale.py
--layout mixed``, 2D) took 985 ms a rebuild on the grid, 10 us per agent against 0.36 us for
the same number in equal clusters, and 10^6 of them 25 s. The KD-tree's search does not depend
on the density (``biosteer.neighbours.tree_kernels``, in numba: 1.7-3.6 us per agent for 10^5
and 10^6 agents, 2D and 3D, uniform or mixed, against 4.1-8.6 us for scipy's cKDTree through
``knn_rows``, which it replaced; same lists, same run, 2 threads; a rebuild's search starts
within each row's last list, which takes it from 1.5-1.6 to 1.0-1.2 us in 2D and from 2.9-3.0
to 1.9-2.0 us in 3D, 10^6 mixed agents): its lists are ``knn``'s,
the same agents in the same order (ties by index), stored and bounded as ``build_lists``
stores its own (``large_list_kernels.store_lists``), and the rows that spill are taken from it too.

Which search builds the lists is measured, per engine (``SearchChoice``): a sparse grid whose
rebuild took more than ``TREE_PRIOR_NS`` per agent (before its first, a cold search of a few
rows is timed), or more than the tree took the last time, hands the next rebuild to the tree,
and every ``GRID_RETRY``-th tree rebuild the grid's few rows are timed again (the flock may
have spread out). The lists are the same either way, so the choice moves only the time a
rebuild takes, never the run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: the searches ``LargeTVA(list_search=...)`` accepts: measured, always the grid, always the tree
LIST_SEARCHES = ("auto", "grid", "tree")
#: wall ns per agent above which a sparse grid's rebuild hands over to the tree: above the
#: slowest the tree took (1.7-3.6 us per agent for 10^5 and 10^6 agents, 2D and 3D, uniform
#: and mixed, 2 threads; the grid 0.27-0.36 on uniform and equal clusters, 10 on mixed ones)
TREE_PRIOR_NS = 4000.0
#: tree rebuilds between two timings of the grid's sample
GRID_RETRY = 8
#: agents whose lists (m slots each) are held at a time before they are stored
TREE_BLOCK = 1 << 16
#: rows ``grid_row_ns`` times the grid's search on, in batches of ``SAMPLE_BATCH`` rows each
#: spread over the whole flock
SAMPLE_ROWS = 256
SAMPLE_BATCH = 8
#: s after which ``grid_row_ns`` stops at the end of a batch: a grid that does not suit the flock
#: took 1.7-3.5 ms a row (10^6 mixed agents in 3D), 0.44-0.9 s for 256 rows, at each sample;
#: rows on a grid that suits it take 0.3-10 us (256 in 3 ms at most), so its sample never stops
#: early
SAMPLE_CAP = 0.02


class SearchChoice:
    """The search of the next rebuild (``tree_next``), from the times measured so far."""

    def __init__(self, mode: str) -> None:
        if mode not in LIST_SEARCHES:
            raise ValueError(f"list_search: must be one of {', '.join(LIST_SEARCHES)}, "
                             f"got {mode!r}")
        self.mode = mode
        self.grid_ns = math.nan
        self.tree_ns = math.nan
        self.tree_runs = 0
        self._sampled_at = -1

    def tree_next(self, sparse: bool, sample: Callable[[], float] | None = None) -> bool:
        """Whether the next rebuild (on a sparse grid or not) should search the tree.

        ``sample`` times the grid's search on a few rows (``grid_row_ns``): before the grid's
        first rebuild, and again every ``GRID_RETRY`` rebuilds on the tree, in place of a
        rebuild on the grid (a grid that does not suit the flock took ten minutes for one,
        10^6 agents in 3D)."""
        if self.mode != "auto" or not sparse:
            return self.mode == "tree"
        due = math.isnan(self.grid_ns) or (self.tree_runs % GRID_RETRY == 0
                                          and self._sampled_at != self.tree_runs)
        if due and sample is not None:
            self.grid_ns, self._sampled_at = sample(), self.tree_runs
        return self.grid_ns > TREE_PRIOR_NS and not self.grid_ns <= self.tree_ns

    def measured(self, tree: bool, ns_per_agent: float) -> None:
        """A rebuild's wall time per agent, on the tree or the grid."""
        if tree:
            self.tree_ns = ns_per_agent
            self.tree_runs += 1
        else:
            self.grid_ns = ns_per_agent


def grid_row_ns(grid: Any, position: NDArray[np.float64], ids: Any, m: int) -> float:
    """Wall ns per row of a cold search of the ``m`` nearest on ``grid`` (the engine's, after
    the re-sort), timed on up to ``SAMPLE_ROWS`` slots spread over the flock: batch b holds
    every ``SAMPLE_ROWS / SAMPLE_BATCH``-th of them from the b-th, and the sample stops after
    the batch that passes ``SAMPLE_CAP``. The kernel's first call in a process, which loads it,
    is not timed: it read 5.2 ms a row on a grid whose rows take 1.6 us (4,000 agents), which
    sent the first rebuilds of any sparse grid to the tree."""
    from biosteer.simulate import large_list_kernels as ll

    spread = np.linspace(0, position.shape[0] - 1, SAMPLE_ROWS).astype(ids.dtype)
    stride = SAMPLE_ROWS // SAMPLE_BATCH
    out = np.empty((SAMPLE_BATCH, m), dtype=ids.dtype)
    spec = grid.spec
    cells = (position, ids, grid.cell_start, grid.cell_items, grid.cell_key, grid.table,
             spec.origin, spec.dims, spec.inv_h, spec.margin)
    ll.spill_lists(spread[:0], *cells, out[:0])  # no rows: loads the kernel (~40 ms), untimed
    done, spent = 0, 0.0
    for b in range(stride):
        rows = np.ascontiguousarray(spread[b::stride])
        started = time.perf_counter()
        ll.spill_lists(rows, *cells, out[:rows.size])
        spent += time.perf_counter() - started
        done += rows.size
        if spent > SAMPLE_CAP:
            break
    return spent / done * 1e9


class TreeSearch:
    """The ``m`` nearest of slots, from a KD-tree of the flock (``position`` (n, d), slot
    order; ``ids`` its agent indices, which break ties, as ``knn`` breaks them): the numba
    tree of ``biosteer.neighbours.tree_kernels``, with at most ``leaf`` agents a leaf
    (default ``tree_kernels.LEAF``)."""

    def __init__(self, position: NDArray[np.float64], ids: Any, leaf: int | None = None
                 ) -> None:
        from biosteer.neighbours import tree_kernels as tk

        n, d = position.shape
        self.ids, self.position = ids, position
        self.levels = tk.depth_for(n, tk.LEAF if leaf is None else leaf)
        nodes = (1 << (self.levels + 1)) - 1
        self.order = np.empty(n, dtype=np.int64)
        self.tpos = np.empty_like(position)
        self.tids = np.empty(n, dtype=ids.dtype)
        self.start = np.empty(nodes, dtype=np.int64)
        self.stop = np.empty(nodes, dtype=np.int64)
        self.low = np.empty((nodes, d))
        self.high = np.empty((nodes, d))
        tk.build(position, ids, self.levels, self.order, self.tpos, self.tids, self.start,
                 self.stop, self.low, self.high)
        self._at: Any = None

    def refit(self, position: NDArray[np.float64]) -> None:
        """The tree moved to ``position`` (n, d), the positions its slots hold now (the same
        slots: no re-sort since it was built), by ``tree_kernels.refit``."""
        from biosteer.neighbours import tree_kernels as tk

        if position.shape != self.tpos.shape:
            raise ValueError(f"position: expected shape {self.tpos.shape}, got {position.shape}")
        self.position = position
        tk.refit(position, self.levels, self.order, self.tpos, self.start, self.stop, self.low,
                 self.high)

    def nearest(self, ats: Any, m: int, limits: Any = None) -> Any:
        """(r, m) the ``m`` nearest slots of the tree positions ``ats`` (r,), sorted by
        (distance, agent index); ``limits`` (r,), or None: squared distances within which
        each row's ``m`` nearest are known to lie (``large_list_kernels.seed_limits``)."""
        from biosteer.neighbours import grid_kernels as gk
        from biosteer.neighbours import tree_kernels as tk

        out = np.empty((ats.size, m), dtype=self.ids.dtype)
        limits = np.empty(0) if limits is None else limits
        tk.nearest_rows(ats, m, limits, self.levels, self.order, self.tpos, self.tids, self.start,
                        self.stop, self.low, self.high, out, gk.n_chunks(ats.size))
        return out

    def at(self, rows: Any) -> Any:
        """(r,) the tree positions of the slots ``rows`` (``order`` inverted)."""
        if self._at is None:  # each slot's tree position, once asked for
            self._at = np.empty(self.order.size, dtype=np.int64)
            self._at[self.order] = np.arange(self.order.size)
        return self._at[np.asarray(rows)]

    def slots(self, rows: Any, m: int) -> Any:
        """(r, m) the ``m`` nearest slots of the slots ``rows`` (r,), sorted by (distance,
        agent index); the type of ``CandidateLists.store_marked``'s ``search``."""
        return self.nearest(self.at(rows), m)

    def store(self, store: Any, tier: int, bound: Any, nchunk: int, warm: bool) -> int:
        """Every slot's list of the ``m`` nearest (``m <= n - 1``) into ``store`` (a
        ``CandidateLists``) and its bounds, searched in blocks of consecutive tree positions
        (neighbours in space); returns the number of rows marked for spilling, as
        ``large_kernels.build_lists`` does. ``warm``: the store holds the last lists
        (renumbered to these slots): each row's search starts within the farthest agent of
        its last list (a rebuild of 10^6 mixed agents: see the commit that added it)."""
        from biosteer.simulate import large_list_kernels as ll

        marked = 0
        for rows, found in self.warm_blocks(store.lists.shape[1], store, warm=warm):
            marked += int(ll.store_lists(rows, found, self.position, store.lists, store.rel,
                                         store.span, tier, bound, nchunk))
        return marked

    def warm_blocks(self, m: int, store: Any, ats: Any = None, warm: bool = True
                    ) -> Iterator[tuple[Any, Any]]:
        """Blocks of ``TREE_BLOCK`` tree positions (of ``ats``, sorted, or of every one) as
        (their slots, the ``m`` nearest of each); with ``warm`` each row's search starts within
        its list in ``store`` (a ``CandidateLists``), read when the block is reached, so the
        caller may write a block's rows before it asks for the next."""
        from biosteer.simulate import large_list_kernels as ll

        total = self.order.size if ats is None else ats.size
        for t0 in range(0, total, TREE_BLOCK):
            at = (np.arange(t0, min(total, t0 + TREE_BLOCK)) if ats is None
                  else ats[t0:t0 + TREE_BLOCK])
            rows = self.order[at]
            limits = None
            if warm:
                limits = np.empty(at.size)
                ll.seed_limits(rows, self.position, store.lists, store.spill, store.spilled,
                               store.rel, limits)
            yield rows, self.nearest(at, m, limits)


def nearest_slots(position: NDArray[np.float64], ids: Any, k: int) -> Any:
    """(n, k) the ``k`` nearest slots of every slot, ``knn``'s (ties by the agent indices
    ``ids``): the lists of the KD-tree mode (a flock too crowded for any grid)."""
    return np.ascontiguousarray(TreeSearch(position, ids).slots(np.arange(len(ids)), k))
