"""The large engine's candidate lists as int16 offsets: spilled rows, cold rows, slots."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from biosteer.geometry import AgentState, random_frames
from biosteer.laws.tva import TVAParams
from biosteer.neighbours.knn import knn
from biosteer.simulate.large import LargeTVA
from biosteer.simulate.large_lists import CandidateLists


def count_cold(store: CandidateLists, colds: list[int]) -> None:
    """Record, after each re-sort, the rows it could not renumber (left cold)."""
    plain = store.renumber

    def renumber(order: Any) -> Any:
        run = plain(order)
        if run is None:
            return None

        def counted(inverse: Any) -> None:
            run(inverse)
            colds.append(int((store.lists[:, 0] == 0).sum()) - store.spilled.size)

        return counted

    store.renumber = renumber  # type: ignore[method-assign]


@pytest.mark.parametrize("d, span", [(2, 150), (3, 300)])
def test_spilled_and_cold_rows_and_slots_step_as_offsets_that_fit(d: int, span: int) -> None:
    """With a span small enough that a 2,000-agent flock spills part of its rows (2D: 187-560,
    3D: 942-1,591, measured) and a re-sort leaves some rows cold, the engine steps bit for
    bit as with offsets that all fit, its neighbours are the reference's, and rescues read
    spilled rows too; a flock that spills more than ``share`` of its rows holds slots."""
    rng = np.random.default_rng(d)
    n = 2000
    initial = AgentState(rng.uniform(0, n ** (1 / d), (n, d)), random_frames(n, d, rng),
                         np.full(n, 0.3))
    params = TVAParams(k=7, mu=1.0)
    plain, spilling, slots = (LargeTVA(initial, params, 0.04) for _ in range(3))
    spilling.store = CandidateLists(span=span, share=1.0)
    slots.store = CandidateLists(span=span, share=0.01)
    colds: list[int] = []
    count_cold(spilling.store, colds)
    spilled, unproven = [], 0.0
    for step in range(150):
        keep = step % 25 == 0
        for engine in (plain, spilling, slots):
            summary = engine.compute_controls(keep=keep)
        unproven += summary["unproven"]
        if keep:
            state, controls = spilling.snapshot(groups=False)
            index, _ = knn(state.position, 8)
            used = controls.diagnostics["neighbours"].values
            np.testing.assert_array_equal(used[:, :7], index[:, :7])
        for engine in (plain, spilling, slots):
            engine.advance()
        spilled.append(spilling.store.spilled.size)
        for engine in (spilling, slots):
            np.testing.assert_array_equal(engine.position, plain.position)
            np.testing.assert_array_equal(engine.frame, plain.frame)
    assert plain.store.rel and plain.store.lists.dtype == np.int16
    assert plain.store.spilled.size == 0
    assert spilling.store.rel and min(spilled) > 0 and max(spilled) < n
    assert sum(colds) > 0 and unproven > 0 and spilling.rebuilds >= 5
    assert not slots.store.rel and slots.store.lists.dtype == np.int32


def test_candidate_lists_validate() -> None:
    with pytest.raises(ValueError, match=r"span: must be in 1\.\.32767, got 0"):
        CandidateLists(span=0)
    with pytest.raises(ValueError, match=r"share: must be in 0\.\.1, got 2"):
        CandidateLists(share=2)


@pytest.mark.parametrize("spread", [0.0, 3.0, 300.0, 1e9])
@pytest.mark.parametrize("dtype", [np.int16, np.int32])
def test_resort_moves_wide_rows_as_fancy_indexing_does(spread: float, dtype: Any) -> None:
    """Lists re-sorted by an order that moves rows a few slots (the parallel pass, with 1-5
    chunks, rows crossing chunk ends both ways) or anywhere (the cycle walk): each row is
    the old row ``order[s]``, as ``lists[order]``."""
    from biosteer.simulate import large_layout_kernels as lay

    rng = np.random.default_rng(int(spread) % 97)
    # a shuffle of more rows than the parallel pass takes: the cycle walk
    n, w = (70_001 if spread > 1e6 else 5003), 18
    order = np.argsort(np.arange(n) + rng.normal(size=n) * spread, kind="stable")
    order = order.astype(np.int32)
    lists = rng.integers(-30000, 30000, (n, w)).astype(dtype)
    reach = int(lay.reach_of(order))
    assert reach == int(np.abs(order - np.arange(n)).max())
    assert (reach > lay.NEAR_REACH) == (spread > 1e6)
    if reach <= lay.NEAR_REACH:
        for chunks in range(1, 6):
            rows = lists.copy()
            lay.permute_near(rows, order, reach, chunks)
            np.testing.assert_array_equal(rows, lists[order])
    for spares in ([], [np.empty((n, 3), dtype=np.float32)]):  # scratch lent, or not
        rows = lists.copy()
        lay.resort([rows], order, spares)
        np.testing.assert_array_equal(rows, lists[order])
