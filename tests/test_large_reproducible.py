"""The large engine's trajectories and flock summaries are a function of the flock, the law and
the seed only: the same bits whatever keeps the candidate lists (their size, the search that
builds them, the refreshes or rebuilds chosen by the time they take) and however many threads
step them.

The neighbours are exact whatever the lists; what could differ is the order of the sums: a
row's over its neighbours' velocities (a held row keeps its last ranking's order, and when a
row was last ranked depends on the lists' upkeep), and the flock's over its slots (in chunks
per thread, in an order a re-sort changes). Both are exact (``large_sums.exact_grid``,
``exact_sums``), so the order does not matter (see ``biosteer.simulate.large_sums``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba
import numpy as np
import pytest

from biosteer.geometry import AgentState
from biosteer.laws.tva import TVAParams
from biosteer.neighbours.numba_cache import SERIAL_BELOW
from biosteer.simulate.large import LargeTVA
from biosteer.simulate.large_sums import exact_grid
from test_large_refresh import mixed

#: parallel kernels from this many agents (below it they run on one thread)
N = SERIAL_BELOW
STEPS = 90


def refreshing(always: bool) -> Callable[[LargeTVA], None]:
    """Make the engine refresh whenever its lists run out (``always``), or never."""
    def setup(engine: LargeTVA) -> None:
        refresh = engine._refresh
        refresh.worth = (  # type: ignore[method-assign]
            lambda n, stale: always and refresh.tree)
    return setup


def final(initial: AgentState, noise: float = 0.0, threads: int | None = None,
          setup: Callable[[LargeTVA], None] | None = None, **options: Any
          ) -> tuple[AgentState, np.ndarray, dict[str, float], LargeTVA]:
    """The state after ``STEPS`` steps, in agent order, and its curvatures and summaries."""
    before = numba.get_num_threads()
    numba.set_num_threads(threads or before)
    try:
        engine = LargeTVA(initial, TVAParams(k=7, mu=1.0), 0.04, noise=noise, seed=3,
                          **options)
        if setup is not None:
            setup(engine)
        for _ in range(STEPS):
            engine.step()
        summary = engine.compute_controls(keep=True)
        state, controls = engine.snapshot(groups=False)
    finally:
        numba.set_num_threads(before)
    return state, controls.curvature, summary, engine


def assert_same_bits(a: tuple[AgentState, np.ndarray, dict[str, float], Any],
                     b: tuple[AgentState, np.ndarray, dict[str, float], Any]) -> None:
    for x, y in ((a[0].position, b[0].position), (a[0].frame, b[0].frame), (a[1], b[1])):
        np.testing.assert_array_equal(x, y)
    for name in ("flock_contrast", "polarization"):
        assert a[2][name] == b[2][name], name


@pytest.mark.parametrize("d", [2, 3])
def test_the_lists_upkeep_and_the_threads_leave_the_same_bits(d: int) -> None:
    """A flock of very different densities (lists on the KD-tree, which refreshes), stepped
    with refreshes, with rebuilds only, with lists built on the grid, with longer lists, and
    on one thread: the same positions, frames, curvatures and flock summaries, bit for
    bit."""
    initial = mixed(N, d, seed=20 + d, speed=0.06)
    base = final(initial, list_search="tree", setup=refreshing(True))
    assert base[3]._refresh.count >= 3  # the upkeep differs below
    rebuilt = final(initial, list_search="tree", setup=refreshing(False))
    assert rebuilt[3]._refresh.count == 0 and rebuilt[3].rebuilds > base[3].rebuilds
    assert_same_bits(base, rebuilt)
    assert_same_bits(base, final(initial, list_search="grid"))
    longer = final(initial, list_search="tree", setup=refreshing(True), list_size=30)
    assert longer[3].store.lists.shape[1] == 30
    assert_same_bits(base, longer)
    if numba.config.NUMBA_NUM_THREADS > 1:
        assert_same_bits(base, final(initial, list_search="tree", setup=refreshing(True),
                                     threads=1))


def test_own_speeds_and_noise_leave_the_same_bits() -> None:
    """Each agent with its own speed (the sums weigh each neighbour by it) and turning noise:
    refreshes or rebuilds only, the same bits."""
    initial = mixed(N, 2, seed=7, speed=0.06)
    rng = np.random.default_rng(1)
    initial = AgentState(initial.position, initial.frame,
                         rng.uniform(0.03, 0.09, N), initial.time)
    base = final(initial, noise=0.05, list_search="tree", setup=refreshing(True))
    assert base[3]._refresh.count >= 3 and base[3].kernel_speed.shape == (N,)
    assert_same_bits(base, final(initial, noise=0.05, list_search="tree",
                                 setup=refreshing(False)))


@pytest.mark.parametrize("count, bound", [(8, 1.0), (8, 0.09), (9, 3.0), (1000, 1.0)])
def test_exact_grid_sums_are_exact_in_any_order(count: int, bound: float) -> None:
    """Terms rounded to ``exact_grid``'s grid add up to the same bits in any order, and
    each is within half a grid step (about ``count * bound * 2^-52``) of the term."""
    big = exact_grid(count, bound)
    rng = np.random.default_rng(count)
    terms = rng.uniform(-bound, bound, count) * (1 + 4e-16)
    on_grid = (terms + big) - big
    assert np.all(np.abs(on_grid - terms) <= count * bound * 2.0**-51)
    sums = set()
    for _ in range(20):
        total = 0.0
        for x in rng.permutation(on_grid):
            total += x
        sums.add(total)
    assert len(sums) == 1
    # and the unrounded terms do not (the test can fail)
    plain = {float(sum(rng.permutation(terms).tolist())) for _ in range(50)}
    assert count < 9 or len(plain) > 1


def test_the_ism_engine_leaves_the_same_bits_on_one_thread_or_two() -> None:
    """The inertial spin model in the large engine (its neighbours ranked every step, its
    contrast summed in chunks per thread): one thread or two, the same bits."""
    from biosteer.laws.ism import ISMParams
    from biosteer.simulate.large import LargeISM

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one thread only")
    initial = mixed(N, 2, seed=9, speed=0.06)
    runs = []
    for threads in (1, 2):
        before = numba.get_num_threads()
        numba.set_num_threads(threads)
        try:
            engine = LargeISM(initial, ISMParams(k=6, coupling=2.0, temperature=0.01, seed=4),
                              0.04)
            for _ in range(40):
                engine.step()
            summary = engine.compute_controls()
            state, controls = engine.snapshot(groups=False)
        finally:
            numba.set_num_threads(before)
        runs.append((state, controls.curvature, summary, engine))
    assert_same_bits(runs[0], runs[1])
