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
