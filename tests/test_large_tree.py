"""The large engine's lists from the KD-tree (flocks of very different densities): the same
lists as the grid's, the same runs as the exact engine, and the measured choice between them."""

from __future__ import annotations

import numpy as np
import pytest

from biosteer.geometry import AgentState, random_frames
from biosteer.laws.tva import TVAParams, make_tva
from biosteer.neighbours.knn import knn
from biosteer.simulate import simulate
from biosteer.simulate.large import LargeTVA, run_large_tva
from biosteer.simulate.large_tree import GRID_RETRY, TREE_PRIOR_NS, SearchChoice, TreeSearch
from test_large_engine import assert_agree


def mixed_flock(n: int, d: int, seed: int) -> AgentState:
    """Clusters whose widths span two decades (``benchmarks/scale.py --layout mixed``)."""
    rng = np.random.default_rng(seed)
    side = n ** (1.0 / d)
    centres = rng.uniform(0, side, (8, d))
    width = side / 40 * 10 ** np.linspace(-1, 1, 8)
    label = rng.integers(0, 8, n)
    position = centres[label] + rng.normal(size=(n, d)) * width[label, None]
    return AgentState(position, random_frames(n, d, rng), np.full(n, 0.06))


def hard_flocks(n: int, d: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Flocks that break careless pruning: ties everywhere (a lattice, coincident agents),
    no spread along some axes (collinear), densities six decades apart."""
    u = rng.uniform(0, 10, (n, d))
    return {"uniform": u, "lattice": np.floor(u),
            "collinear": np.c_[u[:, :1], np.zeros((n, d - 1))],
            "coincident": np.repeat(u[: n // 4], 4, axis=0)[:n],
            "mixed": np.where(rng.random((n, 1)) < 0.5, 5 + u * 1e-3, u * 1e3)}


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("leaf", [None, 400, 50])
def test_tree_finds_knns_neighbours(d: int, leaf: int | None) -> None:
    """The numba tree's m nearest of every slot are ``knn``'s, in its order (ties by agent
    index), whatever the leaf size (the default, one leaf, 8 leaves of 50 agents)."""
    rng = np.random.default_rng(40 + d)
    n, m = 400, 11
    for name, by_agent in hard_flocks(n, d, rng).items():
        for dtype in (np.int64, np.int32):
            ids = rng.permutation(n).astype(dtype)  # slot s holds agent ids[s]
            position = np.ascontiguousarray(by_agent[ids])
            search = TreeSearch(position, ids, leaf)
            rows = rng.permutation(n)[: n // 2]
            found = search.slots(rows, m)
            assert found.dtype == dtype
            expected, _ = knn(by_agent, m)
            np.testing.assert_array_equal(ids[found], expected[ids[rows]], err_msg=name)


@pytest.mark.parametrize("d", [2, 3])
def test_tree_lists_are_the_grids(d: int) -> None:
    initial = mixed_flock(4000, d, seed=d)
    params = TVAParams(k=5)
    grid = LargeTVA(initial, params, 0.04, list_search="grid")
    tree = LargeTVA(initial, params, 0.04, list_search="tree")
    # rebuilt when the grid's engine is, not refreshed (see large_refresh): the same slots
    tree._refresh.worth = lambda n, stale: False  # type: ignore[method-assign]
    for _ in range(12):
        grid.step()
        tree.step()
    # rebuilt on the same state: the same slots, lists, bounds
    grid._rebuild(5)
    tree._rebuild(5)
    assert grid._grid is not None and grid._grid.sparse  # the case the tree is for
    np.testing.assert_array_equal(tree.ids, grid.ids)
    np.testing.assert_array_equal(tree.store.lists, grid.store.lists)
    np.testing.assert_array_equal(tree.bound, grid.bound)
    np.testing.assert_array_equal(tree.position, grid.position)


@pytest.mark.parametrize("d", [2, 3])
def test_tree_rebuilt_runs_agree_with_simulate(d: int) -> None:
    initial = mixed_flock(600, d, seed=10 + d)
    params = TVAParams(k=4, mu=1.0)
    ref = simulate(make_tva(params), initial, dt=0.04, steps=60, record_every=10)
    # short lists: rebuilds every few steps, all of them on the tree
    out = run_large_tva(initial, params, dt=0.04, steps=60, record_every=10, list_size=6,
                        list_search="tree")
    assert_agree(ref, out)


def test_the_choice_follows_the_measured_times() -> None:
    choice = SearchChoice("auto")
    assert not choice.tree_next(sparse=True)  # nothing measured: the grid
    choice.measured(tree=False, ns_per_agent=TREE_PRIOR_NS / 2)
    assert not choice.tree_next(sparse=True)  # a cheap grid stays
    choice.measured(tree=False, ns_per_agent=TREE_PRIOR_NS * 4)
    assert not choice.tree_next(sparse=False)  # a dense grid's ball search stays
    assert choice.tree_next(sparse=True)  # a slow sparse grid tries the tree
    choice.measured(tree=True, ns_per_agent=TREE_PRIOR_NS * 8)
    assert not choice.tree_next(sparse=True)  # the tree was slower still: back to the grid
    choice.measured(tree=False, ns_per_agent=TREE_PRIOR_NS * 16)
    assert choice.tree_next(sparse=True)
    # the grid's sample is timed again every GRID_RETRY rebuilds on the tree, once each
    sampled: list[int] = []

    def sample() -> float:
        sampled.append(choice.tree_runs)
        return TREE_PRIOR_NS * 16

    for _ in range(3 * GRID_RETRY):
        assert choice.tree_next(sparse=True, sample=sample)
        assert choice.tree_next(sparse=True, sample=sample)  # asked twice: sampled once
        choice.measured(True, TREE_PRIOR_NS)
    assert sampled == [GRID_RETRY, 2 * GRID_RETRY, 3 * GRID_RETRY]
    # a sample that finds the grid cheap again hands the next rebuild back to it
    while choice.tree_runs % GRID_RETRY:
        choice.measured(True, TREE_PRIOR_NS)
    assert not choice.tree_next(sparse=True, sample=lambda: TREE_PRIOR_NS / 2)
    # before the grid's first rebuild a sample of rows is timed, once
    timed: list[float] = []
    fresh = SearchChoice("auto")
    assert fresh.tree_next(sparse=True, sample=lambda: timed.append(1.0) or 4 * TREE_PRIOR_NS)
    fresh.measured(tree=True, ns_per_agent=TREE_PRIOR_NS)
    assert fresh.tree_next(sparse=True, sample=lambda: timed.append(1.0) or 0.0)
    assert timed == [1.0]
    assert not SearchChoice("auto").tree_next(sparse=False, sample=lambda: 4 * TREE_PRIOR_NS)
    assert SearchChoice("tree").tree_next(sparse=False)
    assert not SearchChoice("grid").tree_next(sparse=True)
    with pytest.raises(ValueError, match="list_search: must be one of auto, grid, tree, got 'kd'"):
        LargeTVA(mixed_flock(20, 2, seed=0), TVAParams(k=3), 0.04, list_search="kd")


def test_the_grids_sample_spreads_its_batches_and_stops_at_its_cap(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """``grid_row_ns`` times up to ``SAMPLE_ROWS`` rows in batches each spread over the whole
    flock, and stops after the batch that passes ``SAMPLE_CAP`` (a grid that does not suit the
    flock cost ~0.9 s a sample in 3D)."""
    from biosteer.simulate import large_list_kernels as ll
    from biosteer.simulate import large_tree as lt

    rng = np.random.default_rng(3)
    uniform = AgentState(rng.uniform(0, 60, (4000, 2)), random_frames(4000, 2, rng),
                         np.full(4000, 0.06))
    engine = LargeTVA(uniform, TVAParams(k=5), 0.04, list_search="grid")
    engine.step()
    grid, n = engine._grid, engine.n
    assert grid is not None
    real, batches = ll.spill_lists, []

    def counted(rows: np.ndarray, *args: object) -> None:
        if rows.size:  # the untimed call that loads the kernel has none
            batches.append(rows.copy())
        real(rows, *args)

    monkeypatch.setattr(ll, "spill_lists", counted)
    # a cap no batch reaches (uniform rows take ~1.5 us: 20 ms only on a descheduled thread),
    # and one every batch passes
    for cap, expected in ((60.0, lt.SAMPLE_ROWS // lt.SAMPLE_BATCH), (0.0, 1)):
        batches.clear()
        monkeypatch.setattr(lt, "SAMPLE_CAP", cap)
        ns = lt.grid_row_ns(grid, engine.position, engine.ids, 12)
        assert np.isfinite(ns) and ns > 0
        assert len(batches) == expected
        for rows in batches:  # each batch spans the flock's slots
            assert rows.size == lt.SAMPLE_BATCH and rows.min() < n / 8 and rows.max() > n * 7 / 8
        if cap:  # every row once
            assert np.unique(np.concatenate(batches)).size == lt.SAMPLE_ROWS


@pytest.mark.parametrize("d", [2, 3])
def test_a_refitted_tree_finds_what_a_new_one_finds(d: int) -> None:
    """Agents moved far from where the tree was built (several leaves' widths): the refitted
    tree's boxes are tight around the new positions, and its nearest are a new tree's."""
    rng = np.random.default_rng(d)
    n, m = 5000, 12
    position = mixed_flock(n, d, seed=d).position.copy()
    ids = np.arange(n, dtype=np.int32)
    old = TreeSearch(position, ids)
    position += rng.normal(size=position.shape) * 0.5
    old.refit(position)
    fresh = TreeSearch(position, ids)
    rows = np.arange(0, n, 7)
    np.testing.assert_array_equal(old.slots(rows, m), fresh.slots(rows, m))
    leaf = (1 << old.levels) - 1
    for u in (0, 1, leaf, leaf + 3):
        inside = position[old.order[old.start[u]:old.stop[u]]]
        np.testing.assert_array_equal(old.low[u], inside.min(axis=0))
        np.testing.assert_array_equal(old.high[u], inside.max(axis=0))
    with pytest.raises(ValueError, match="position: expected shape"):
        old.refit(position[:10])
