"""The numba grid search returns exactly the reference K nearest neighbours."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from biosteer.neighbours.grid import (
    adaptive_grid,
    bounding_box,
    estimate_cell,
    grid_for,
    grid_knn,
)
from biosteer.neighbours.knn import knn


def assert_same(position: np.ndarray, k: int, previous: np.ndarray | None = None) -> np.ndarray:
    """The grid search (chosen grid, and forced onto a sparse grid) equals the reference."""
    ref_idx, ref_dist = knn(position, k)
    for sparse in (None, True):
        idx, dist = grid_knn(position, k, previous, sparse=sparse)
        np.testing.assert_array_equal(idx, ref_idx)
        np.testing.assert_array_equal(dist, ref_dist)
    return idx


def clustered(rng: np.random.Generator, n: int, d: int, loners: bool = True) -> np.ndarray:
    """Clusters of very different sizes and densities, far apart, plus a few loners."""
    centres = rng.uniform(-1e3, 1e3, (5, d))
    scales = np.array([1e-3, 1e-2, 0.3, 5.0, 40.0])
    label = rng.integers(0, 5, n)
    pos = centres[label] + rng.normal(size=(n, d)) * scales[label, None]
    if loners:
        pos[:3] = rng.uniform(-5e3, 5e3, (3, d))
    return pos


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("k", [1, 3, 7])
def test_random_flock(d: int, k: int) -> None:
    rng = np.random.default_rng(10 * d + k)
    assert_same(rng.uniform(0, 20, (1500, d)), k)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("k", [1, 4, 8])
def test_clustered_flock(d: int, k: int) -> None:
    assert_same(clustered(np.random.default_rng(d + k), 2000, d), k)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("k", [1, 3, 7, 12])
def test_lattice_with_ties_and_duplicates(d: int, k: int) -> None:
    axes = [np.arange(9.0)] * d
    lattice = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, d) * 0.25
    rng = np.random.default_rng(k)
    pos = np.concatenate([lattice, lattice[rng.integers(0, len(lattice), 40)]])
    assert_same(pos[rng.permutation(len(pos))], k)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("k", [1, 2, 5])
def test_collinear_flocks(d: int, k: int) -> None:
    rng = np.random.default_rng(k)
    t = rng.uniform(-10, 10, 600)
    axis_aligned = np.zeros((600, d))
    axis_aligned[:, 0] = t
    direction = np.ones(d) / np.sqrt(d)
    diagonal = t[:, None] * direction
    evenly = np.zeros((300, d))
    evenly[:, d - 1] = np.arange(300) * 0.5  # equal spacing: every inner agent has ties
    for pos in (axis_aligned, diagonal, evenly):
        assert_same(pos, k)


def test_all_agents_at_one_point() -> None:
    assert_same(np.full((50, 2), 3.0), 6)
    assert_same(np.zeros((20, 3)), 19)


def test_square_roots_that_tie_rank_by_index() -> None:
    """Two squared distances one ulp apart with the same square root: the reference ranks
    by the root, so the lower index wins although its squared distance is larger."""
    a = 1.2345
    ulp = np.spacing(a * a)
    for factor in np.linspace(0.8, 3.0, 200):
        e = np.sqrt(ulp * factor)
        d2 = a * a + e * e
        if d2 != a * a and np.sqrt(d2) == np.sqrt(a * a):
            break
    else:  # pragma: no cover - the search always succeeds for this a
        pytest.fail("no tie found")
    pos = np.array([[0.0, 0.0], [a, e], [a, 0.0], [0.0, 5.0], [7.0, 7.0]])
    idx = assert_same(pos, 1)
    assert idx[0, 0] == 1  # farther by one ulp of d2, but index 1 < 2


@pytest.mark.parametrize("d", [2, 3])
def test_warm_start_over_many_steps_of_motion(d: int) -> None:
    """Reusing the last step's neighbours stays exact while the flock moves and deforms."""
    rng = np.random.default_rng(d)
    n, k = 400, 7
    pos = rng.uniform(0, 6, (n, d))
    velocity = rng.normal(size=(n, d))
    previous = None
    for step in range(60):
        previous = assert_same(pos, k, previous)
        pos = pos + 0.02 * velocity + (0.3 if step == 30 else 0.0) * rng.normal(size=(n, d))
        velocity += 0.1 * rng.normal(size=(n, d))


def test_any_previous_neighbours_are_only_a_hint() -> None:
    rng = np.random.default_rng(3)
    pos = rng.uniform(0, 5, (300, 2))
    k = 4
    garbage = rng.integers(0, 300, (300, k))  # may name the agent itself or repeat agents
    assert_same(pos, k, garbage)
    assert_same(pos, k, np.tile(np.arange(k + 1), (300, 1))[:, 1:])


@settings(max_examples=40, deadline=None)
@given(
    points=st.lists(st.tuples(st.integers(-4, 4), st.integers(-4, 4), st.integers(-2, 2)),
                    min_size=2, max_size=60),
    k=st.integers(1, 6),
    d=st.sampled_from([2, 3]),
)
def test_small_integer_flocks(points: list[tuple[int, int, int]], k: int, d: int) -> None:
    pos = np.array(points, dtype=float)[:, :d] * 0.5
    k = min(k, len(pos) - 1)
    assert_same(pos, k)


def test_clustered_flock_gets_smaller_cells() -> None:
    """The occupancy refinement shrinks the cells of a clustered flock (within the cap)."""
    rng = np.random.default_rng(0)
    pos = np.concatenate([rng.normal(size=(3000, 2)) * 5.0, rng.uniform(-50, 50, (1000, 2))])
    grid = adaptive_grid(pos, 7, max_cells_per_agent=50)
    first = grid_for(pos, estimate_cell(pos, 7, 0.7), 200_000)
    counts = np.diff(grid.cell_start).astype(float)
    assert grid.spec.inv_h > 4 * first.inv_h
    assert (counts**2).sum() / len(pos) == pytest.approx(grid.occupancy)
    assert grid.occupancy < 4
    assert not grid.crowded


def test_tight_clusters_far_apart_take_the_sparse_grid() -> None:
    """Two cells per agent cannot resolve a 0.1 m cluster in a 100 m flock: the dense grid
    is crowded, the sparse grid is not (and the search stays exact)."""
    rng = np.random.default_rng(1)
    pos = np.concatenate([rng.normal(size=(3000, 2)) * 0.1, rng.uniform(-50, 50, (1000, 2))])
    assert adaptive_grid(pos, 7, sparse=False).crowded
    grid = adaptive_grid(pos, 7)
    assert grid.sparse and not grid.crowded
    assert grid.spec.n_cells > 2 * len(pos)
    assert len(grid.cell_start) - 1 <= len(pos)
    assert_same(pos, 7)


@pytest.mark.parametrize("k", [3, 7])
def test_tight_3d_clusters_take_the_grid_path(k: int) -> None:
    """20 tight Gaussian clusters in a cube (the layout of ``benchmarks/scale.py``): the
    sparse grid, not the KD-tree fallback, and exact, cold and warm."""
    rng = np.random.default_rng(k)
    n = 20_000
    side = n ** (1 / 3)
    centres = rng.uniform(0, side, (20, 3))
    pos = centres[rng.integers(0, 20, n)] + rng.normal(size=(n, 3)) * side / 40
    assert adaptive_grid(pos, k, sparse=False).crowded
    grid = adaptive_grid(pos, k)
    assert grid.sparse and not grid.crowded
    assert grid.occupancy < 16
    assert len(grid.table) >= 2 * (len(grid.cell_start) - 1)
    previous = assert_same(pos, k)
    assert_same(pos + 0.01 * rng.normal(size=pos.shape), k, previous)


def test_isolated_agents_on_a_sparse_grid() -> None:
    """Loners far from tiny clusters need more cells than are occupied: they scan the
    occupied cells nearest first, and stay exact."""
    rng = np.random.default_rng(4)
    pos = np.concatenate([rng.normal(size=(500, 3)) * 1e-3, 1e3 + rng.normal(size=(500, 3)),
                          rng.uniform(-1e4, 1e4, (5, 3))])
    assert adaptive_grid(pos, 5).sparse
    assert_same(pos, 5)
    assert_same(pos, 5, np.tile(np.arange(1, 6), (len(pos), 1)))


def test_agents_at_a_few_points_are_crowded() -> None:
    """Many agents at the very same points cannot be split by any cell size: KD-tree."""
    pos = np.repeat(np.array([[0.0, 0, 0], [100, 0, 0], [0, 100, 0]]), 200, axis=0)
    assert adaptive_grid(pos, 7).crowded
    assert_same(pos, 7)


def test_grid_cap_limits_cells() -> None:
    pos = np.array([[0.0, 0.0], [1e9, 1e9], [1.0, 0.0]])
    spec = grid_for(pos, 1e-3, 100)
    assert spec.n_cells <= 100


@pytest.mark.parametrize(
    ("position", "k", "message"),
    [
        (np.zeros((5, 2)), 5, "k: must be between 1 and n_agents - 1 = 4"),
        (np.zeros((5, 4)), 1, "position: expected shape"),
        (np.array([[0.0, np.nan], [1.0, 1.0]]), 1, "position: every coordinate"),
    ],
)
def test_errors_name_the_field(position: np.ndarray, k: int, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        grid_knn(position, k)


def test_previous_is_validated() -> None:
    pos = np.random.default_rng(0).uniform(size=(10, 2))
    with pytest.raises(ValueError, match="previous: expected shape"):
        grid_knn(pos, 3, np.zeros((10, 2), dtype=np.int64))
    with pytest.raises(ValueError, match="previous: indices must lie in"):
        grid_knn(pos, 3, np.full((10, 3), 10))


@pytest.mark.parametrize("shape", [(1, 2), (3, 3), (1000, 2), (200_003, 3), (17, 1)])
def test_bounding_box_is_numpys(shape: tuple[int, int]) -> None:
    """The parallel bounding box is exactly ``min(axis=0)``, ``max(axis=0)`` (chunks of
    every size, a NaN on one axis included), and no agents are refused."""
    rng = np.random.default_rng(shape[0])
    position = rng.normal(size=shape) * 1e3 - 7.0
    for values in (position, position[::-1]):
        low, high = bounding_box(values)
        np.testing.assert_array_equal(low, values.min(axis=0))
        np.testing.assert_array_equal(high, values.max(axis=0))
    position[shape[0] // 2, 0] = np.nan
    low, high = bounding_box(position)
    np.testing.assert_array_equal(low, position.min(axis=0))
    np.testing.assert_array_equal(high, position.max(axis=0))
    with pytest.raises(ValueError, match="position: the bounding box of no agents"):
        bounding_box(np.empty((0, 2)))
