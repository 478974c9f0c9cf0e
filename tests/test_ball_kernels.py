"""The seeded ball search returns exactly the reference K nearest, whatever valid seed it gets."""

from __future__ import annotations

import numpy as np
import pytest

from biosteer.neighbours.grid import adaptive_grid
from biosteer.neighbours.knn import knn


def search_all(position: np.ndarray, kk: int, seeds: str, rng: np.random.Generator,
               cell_scale: float = 0.7) -> np.ndarray:
    """``knn_ball`` for every agent, on a dense grid with the agents re-sorted into cell
    order (as the large engine holds them); returns agent indices, (n, kk)."""
    from biosteer.neighbours.ball_kernels import BLOCK, knn_ball

    n = position.shape[0]
    grid = adaptive_grid(position, kk, cell_scale=cell_scale, sparse=False)
    order = np.asarray(grid.cell_items)
    sorted_position = np.ascontiguousarray(position[order])
    ids = order.astype(np.int64)
    spec = grid.spec
    stamp = np.full(n, -1, dtype=np.int32)
    bd2, bslot = np.empty(kk), np.empty(kk, dtype=np.int64)
    buf = np.empty(BLOCK, dtype=np.int64)
    out = np.empty((n, kk), dtype=np.int64)
    reference, _ = knn(position, kk)
    slot_of = np.empty(n, dtype=np.int64)
    slot_of[order] = np.arange(n)
    for i in range(n):
        others = np.delete(np.arange(n), i)
        if seeds == "random":  # any kk distinct others: a loose bound
            seed = rng.choice(others, kk, replace=False)
        elif seeds == "nearest":  # the answer itself, shuffled
            seed = rng.permutation(slot_of[reference[ids[i]]])
        else:  # the farthest agents: the whole flock is in the ball
            far = np.argsort(-np.sum((sorted_position - sorted_position[i]) ** 2, axis=1))
            seed = far[far != i][:kk]
        knn_ball(i, np.ascontiguousarray(seed, dtype=np.int64), sorted_position, ids,
                 grid.cell_start, spec.dims, spec.inv_h, spec.margin, spec.origin, stamp, bd2,
                 bslot, buf)
        out[ids[i]] = ids[bslot]
    return out


def lattice(d: int, side: int) -> np.ndarray:
    axes = [np.arange(side, dtype=float)] * d
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)
    return np.concatenate([grid, grid[:5]])  # ties everywhere, and five coincident pairs


def flocks(d: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    centres = rng.uniform(0, 40, (4, d))
    scales = np.array([0.05, 0.3, 1.0, 4.0])
    label = rng.integers(0, 4, 600)
    line = np.zeros((300, d))
    line[:, 0] = rng.uniform(0, 50, 300)
    return {
        "random": rng.uniform(0, 12, (700, d)),
        "clusters": centres[label] + rng.normal(size=(600, d)) * scales[label, None],
        "lattice": lattice(d, 20 if d == 2 else 8),
        "collinear": line,
    }


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("seeds", ["random", "nearest", "farthest"])
def test_ball_search_equals_the_reference(d: int, seeds: str) -> None:
    rng = np.random.default_rng(10 * d + len(seeds))
    for name, position in flocks(d, rng).items():
        for kk in (1, 8, 22):
            reference, _ = knn(position, kk)
            got = search_all(position, kk, seeds, rng)
            np.testing.assert_array_equal(got, reference, err_msg=f"{name}, kk={kk}")


def test_ball_search_on_large_and_small_cells() -> None:
    """Cells much larger and much smaller than the ball: long runs, many runs."""
    rng = np.random.default_rng(3)
    position = rng.uniform(0, 10, (800, 3))
    reference, _ = knn(position, 9)
    for scale in (0.2, 3.0):
        got = search_all(position, 9, "random", rng, cell_scale=scale)
        np.testing.assert_array_equal(got, reference, err_msg=f"cell_scale={scale}")
