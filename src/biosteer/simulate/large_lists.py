"""How the large engine holds its candidate lists: int16 offsets with spilled rows, or slots.

The layout and its kernels are described in ``biosteer.simulate.large_list_kernels``; this
class owns the arrays and the choice between the two forms.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: a flock whose rebuild spills more than this share of its rows holds slots from then on
#: (at that point the spill table costs more than the int16 offsets save)
SPILL_SHARE = 1 / 8
#: the largest offset an int16 entry holds
SPAN = 2**15 - 1


class CandidateLists:
    """The lists (n, m) of the large engine, with their spilled rows.

    ``lists`` are int16 offsets (``rel``) or int32 slots; ``spill`` (s, m) and ``spilled``
    (s,) (slots, of the agent ids' dtype) hold the rows whose offsets do not fit ``span``.
    New lists are offsets while ``offsets`` holds (cleared for good by a rebuild that spills
    more than ``share`` of the rows); the KD-tree mode hands in slots. ``span`` and
    ``share`` below their defaults make small flocks spill (tests, the kernels' warm-up).
    """

    def __init__(self, span: int | None = None, share: float = SPILL_SHARE) -> None:
        self.span = SPAN if span is None else int(span)
        if not 0 < self.span <= SPAN:
            raise ValueError(f"span: must be in 1..{SPAN}, got {self.span}")
        if not 0 <= share <= 1:
            raise ValueError(f"share: must be in 0..1, got {share}")
        self.share = float(share)
        self.offsets = True
        self.rel = False
        self.lists: Any = np.empty((0, 1), dtype=np.int32)
        self._no_spill()

    def _no_spill(self) -> None:
        self.spill: Any = np.empty((0, max(self.lists.shape[1], 1)), dtype=np.int32)
        self.spilled: Any = np.empty(0, dtype=np.int32)

    def fits(self, n: int, m: int) -> bool:
        """Whether the rows held are (n, m) lists of the form new lists take (a warm start)."""
        return self.lists.shape == (n, m) and self.rel == self.offsets

    def allocate(self, n: int, m: int) -> None:
        """Room for new (n, m) lists, in the form ``offsets`` says."""
        self.lists = np.empty((0, 1), dtype=np.int32)  # freed before its successor
        self.rel = self.offsets
        self.lists = np.empty((n, m), dtype=np.int16 if self.rel else np.int32)
        self._no_spill()

    def hold_slots(self, lists: Any) -> None:
        """Take (n, m) int32 slots as they are (the KD-tree mode)."""
        self.lists, self.rel = lists, False
        self._no_spill()

    def clear(self) -> None:
        self.hold_slots(np.empty((0, 1), dtype=np.int32))

    def renumber(self, order: Any) -> Any:
        """The call that renumbers the lists after ``resort`` permuted their rows by
        ``order`` (given the scratch), or None when no lists are held."""
        from biosteer.simulate import large_list_kernels as ll

        if self.lists.shape[0] != order.shape[0]:
            return None

        def run(inverse: Any) -> None:
            ll.renumber(self.lists, order, inverse, self.rel, self.span, self.spill,
                        self.spilled)
            by_slot = np.argsort(self.spilled)
            self.spilled, self.spill = self.spilled[by_slot], self.spill[by_slot]

        return run

    def store_marked(self, marked: int, position: Any, ids: Any, grid: Any,
                     search: Any = None) -> bool:
        """After ``build_lists`` marked ``marked`` rows: search and keep them in the spill
        table (on ``grid``, or by ``search(rows, m)``, e.g. ``large_tree.TreeSearch.slots``).
        False when there are too many: ``offsets`` is cleared and the lists are
        re-allocated as slots, to be built again (cold)."""
        from biosteer.simulate import large_list_kernels as ll

        n, m = self.lists.shape
        if marked == 0:
            return True
        if marked > self.share * n:
            self.offsets = False
            self.allocate(n, m)
            return False
        # slots as wide as the agent ids (int64 from 2^31 agents)
        rows = np.flatnonzero(self.lists[:, 0] == 0).astype(ids.dtype)
        if search is not None:
            self.spill, self.spilled = np.ascontiguousarray(search(rows, m), ids.dtype), rows
            return True
        spill = np.empty((rows.size, m), dtype=ids.dtype)
        spec = grid.spec
        ll.spill_lists(rows, position, ids, grid.cell_start, grid.cell_items, grid.cell_key,
                       grid.table, spec.origin, spec.dims, spec.inv_h, spec.margin, spill)
        self.spill, self.spilled = spill, rows
        return True
