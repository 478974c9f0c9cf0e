"""The large engine's refresh (``biosteer.simulate.large_refresh``): only the rows that ran out
are searched again, and every step's neighbours stay the reference's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from biosteer.geometry import AgentState, random_frames
from biosteer.laws.tva import TVAParams, make_tva
from biosteer.neighbours.knn import knn
from biosteer.simulate import simulate
from biosteer.simulate.large import LargeTVA, run_large_tva
from biosteer.simulate.large_refresh import REFRESH_RETRY, Refresh


def always_refresh(engine: LargeTVA, in_row: int = 1 << 30) -> LargeTVA:
    """``engine`` refreshes whenever its lists run out (up to ``in_row`` times in a row, then
    rebuilds): the choice is timed, and small flocks' rebuilds are cheap; it moves only which
    rows are searched when, never the lists."""
    refresh = engine._refresh
    refresh.worth = lambda n, stale: refresh.tree and refresh._in_row < in_row  # type: ignore[method-assign]
    return engine


def mixed(n: int, d: int, seed: int, offset: float = 0.0, speed: float = 0.3) -> AgentState:
    """Clusters whose widths span two decades (as ``benchmarks/scale.py --layout mixed``):
    the densest run their lists out many times sooner than the sparsest."""
    rng = np.random.default_rng(seed)
    side = n ** (1.0 / d)
    centres = rng.uniform(0, side, (8, d))
    width = side / 20 * 10 ** rng.uniform(-1, 1, 8)
    label = rng.integers(0, 8, n)
    position = centres[label] + rng.normal(size=(n, d)) * width[label, None] + offset
    return AgentState(position, random_frames(n, d, rng), np.full(n, speed))


def rows_of(engine: LargeTVA) -> list[np.ndarray]:
    """Every slot's list, as slots (decoded from offsets or the spill table)."""
    store = engine.store
    out = []
    for i in range(engine.n):
        row = store.lists[i].astype(np.int64)
        if store.rel and row[0] == 0:
            out.append(store.spill[np.searchsorted(store.spilled, i)].astype(np.int64))
        else:
            out.append(row + i if store.rel else row)
    return out


@pytest.mark.parametrize("offset", [0.0, 3e5])
@pytest.mark.parametrize("d", [2, 3])
def test_refreshes_keep_every_steps_neighbours_exact(d: int, offset: float) -> None:
    """Lists built on the KD-tree in a flock of very different densities: the lists that run
    out are refreshed (and after 4 in a row all rebuilt), and each step's K nearest are
    ``knn``'s. Far from the origin too (the rebuild positions are float32)."""
    n, k = 3000, 7
    engine = always_refresh(LargeTVA(mixed(n, d, seed=d, offset=offset),
                                     TVAParams(k=k, mu=0.2), 0.04, list_search="tree"), 4)
    unproven = 0.0
    for _ in range(120):
        unproven += engine.compute_controls(keep=True)["unproven"]
        state, controls = engine.snapshot(groups=False)
        index, _ = knn(state.position, k + 1)
        np.testing.assert_array_equal(controls.diagnostics["neighbours"].values[:, :k],
                                      index[:, :k])
        engine.advance()
    assert engine._refresh.count >= 5 and engine.rebuilds >= 2
    assert unproven > 0 and engine.strays.grid_slop > 0


@pytest.mark.parametrize("d", [2, 3])
def test_a_refresh_leaves_bounds_that_bound(d: int) -> None:
    """After a refresh every agent outside a row's list is at least ``bound[i, 1]`` from it
    at the new rebuild positions, and outside its first ``tier`` at least ``bound[i, 0]``;
    the refreshed rows' lists are their m nearest now, and not every row was refreshed."""
    n, k = 1500, 5
    engine = always_refresh(LargeTVA(mixed(n, d, seed=10 + d), TVAParams(k=k, mu=0.2), 0.04,
                                     list_search="tree"))
    while True:  # up to the refresh, before the step that follows it
        engine.compute_controls()
        if engine._refresh.count:
            break
        engine.advance()
    strays = engine.strays
    assert strays.shift.tolist() == [0.0, 0.0, 0.0] and strays.dmax == 0.0
    at = strays.ref.astype(np.float64) + strays.centre[:d]
    err = 1e-6 * (1.0 + np.abs(at).max())
    m, tier = engine.store.lists.shape[1], engine.tier
    nearest, far = knn(engine.position, m)
    # a refreshed row's bound is its m-th distance now (rounded down to float32); a kept
    # row's is less by its own stray and the farthest any other's
    renewed = np.abs(engine.bound[:, 1] - far[:, m - 1]) <= 1e-6 * far[:, m - 1]
    assert 0 < renewed.sum() < n
    for i, row in enumerate(rows_of(engine)):
        dist = np.linalg.norm(at - at[i], axis=1)
        dist[i] = np.inf
        outside = np.ones(n, dtype=bool)
        outside[row] = False
        outside[i] = False
        assert dist[outside].min() >= engine.bound[i, 1] - err, i
        beyond = outside.copy()
        beyond[row[tier:]] = True
        assert dist[beyond].min() >= engine.bound[i, 0] - err, i
        if renewed[i]:
            assert set(row.tolist()) == set(nearest[i].tolist()), i


def test_refreshed_run_agrees_with_simulate() -> None:
    """A run whose lists are refreshed is ``simulate``'s to round-off."""
    initial = mixed(800, 2, seed=5)
    params = TVAParams(k=4, mu=0.5)
    ref = simulate(make_tva(params), initial, dt=0.04, steps=100, record_every=10)
    out = run_large_tva(initial, params, dt=0.04, steps=100, record_every=10,
                        list_search="tree")
    for name in ("position", "flock_contrast", "polarization"):
        np.testing.assert_allclose(out[name].values, ref[name].values, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(out["neighbours"].values, ref["neighbours"].values)


def test_grid_built_lists_are_never_refreshed() -> None:
    """Where the grid suits the flock (its rebuild is cheaper than building the tree), the
    lists that run out are rebuilt, as before refreshes existed."""
    rng = np.random.default_rng(3)
    n = 2000
    initial = AgentState(rng.uniform(0, 45, (n, 2)), random_frames(n, 2, rng), np.full(n, 1.0))
    engine = LargeTVA(initial, TVAParams(k=5, mu=0.05), 0.04, list_search="grid")
    for _ in range(60):
        engine.step()
    assert engine.rebuilds >= 3 and engine._refresh.count == 0


def test_refresh_choice_follows_what_was_measured() -> None:
    choice = Refresh()
    assert not choice.worth(100, 1)  # no rebuild yet
    choice.rebuilt(1e-3, None)
    assert not choice.worth(100, 1)  # the grid's rebuild: no tree to refit, no refresh
    tree = object()  # the last rebuild's TreeSearch
    choice.rebuilt(1e-3, tree)
    # before any refresh: the rebuild's time a row, for each stale row, against half of it
    assert choice.worth(100, 50) and not choice.worth(100, 51)
    choice.base_ns, choice.row_ns = 2_000.0, 10_000.0  # 0.2 ms for the flock, 10 us a row
    assert choice.worth(100, 30) and not choice.worth(100, 31)
    # once a cycle of each was measured: the cheaper a step
    choice.rate = {"rebuild": 1e-4, "refresh": 2e-4}
    assert not choice.worth(100, 1)
    for _ in range(REFRESH_RETRY - 1):  # rebuilds in a row: a refresh is measured again
        choice.rebuilt(1e-3, tree)
    assert choice.worth(100, 1)
    choice._rebuilt_in_row = 0
    assert not choice.worth(100, 1)
    choice.rate = {"rebuild": 2e-4, "refresh": 1e-4}
    assert choice.worth(100, 90)
    choice._in_row = REFRESH_RETRY
    assert not choice.worth(100, 1)  # a rebuild after REFRESH_RETRY refreshes in a row
    choice.rebuilt(1e-3, tree)
    assert choice.worth(100, 1)
    choice.forget()  # a rebuild begins: its tree is let go
    assert not choice.worth(100, 1) and choice.search is None


def test_refresh_cycles_are_timed_per_step() -> None:
    choice = Refresh()
    choice.rebuilt(0.5, None)
    for seconds in (0.6, 0.1, 0.1, 0.2):
        choice.stepped(seconds)
    choice.rebuilt(0.5, None)
    assert choice.rate["rebuild"] == pytest.approx(0.25)
    assert math.isnan(choice.rate["refresh"])


def test_lists_that_ran_out_in_a_flock_gone_crowded_are_rebuilt_once() -> None:
    """Lists ran out and the rebuild found the flock too crowded for any grid (the KD-tree
    mode): that answers them; the grid is tried again only every KD_RETRY steps."""
    from biosteer.geometry.frames import frames_from_headings
    from biosteer.simulate.large_engine import KD_RETRY

    rng = np.random.default_rng(2)
    n = 400
    # two stacks of 150 agents at one point each, each stack heading one way: they stay
    # stacked (same neighbours, same turn), and no cell size splits them
    position = np.concatenate([np.repeat(np.array([[0.0, 0.0], [30.0, 5.0]]), 150, axis=0),
                               rng.uniform(-50, 50, (100, 2))])
    heading = np.concatenate([np.zeros(150), np.full(150, 1.0), rng.uniform(0, 6, 100)])
    engine = LargeTVA(AgentState(position, frames_from_headings(heading), np.full(n, 0.05)),
                      TVAParams(k=4, mu=1.0), 0.04)
    engine.step()
    assert engine._kd_tree and engine.rebuilds == 0
    engine._stale = True  # as the rescues of a step would set it
    for _ in range(KD_RETRY - 2):
        engine.step()
    assert engine.rebuilds == 0 and not engine._stale and engine._refresh.count == 0
