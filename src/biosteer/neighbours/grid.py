"""Fast exact K nearest neighbours on a uniform grid (cell list), compiled with numba.

``grid_knn(position, k)`` returns exactly what the reference ``biosteer.neighbours.knn.knn``
returns: the same (n, k) indices sorted by (distance, index) and the same distances, bit for
bit (the squared distance is summed over the axes in order and its square root ranks the
candidates, as in the reference). Passing last step's ``previous`` neighbours starts every
agent's search from them: their new distances bound the K-th distance, so only the cells
within that bound are scanned; the bound is an upper bound whatever the motion was, so the
answer stays exact however far the agents moved.

The cell size follows the flock: about ``cell_scale`` times the mean K-th neighbour distance
(estimated from ``previous``, else from the bounding box and refined from the occupancy of
the first binning, which keeps clustered flocks fast), capped at ``max_cells_per_agent * n``
cells. A flock that stays crowded under that cap (tight clusters far apart) falls back to the
reference KD-tree search, which is exact by definition. numba is imported on first use, and
kernels are cached on disk (see ``biosteer.neighbours.numba_cache``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from biosteer.neighbours.knn import check_k, knn
from biosteer.neighbours.numba_cache import kernel_threads

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]

#: default cell side relative to the mean K-th neighbour distance
CELL_SCALE = 0.7
#: default cap on the number of cells per agent
MAX_CELLS_PER_AGENT = 2.0
#: mean number of agents sharing an agent's cell beyond which the KD-tree is used instead
CROWDED_OCCUPANCY = 32.0


@dataclass(frozen=True)
class GridSpec:
    """A uniform grid over a flock (always 3 axes; a 2D flock has ``dims[2] == 1``).

    Attributes
    ----------
    origin : (3,) float, metres, corner of cell (0, 0, 0).
    inv_h : float, 1/m, inverse cell side.
    dims : (3,) int, cells per axis.
    margin : float, cell units, bound on the rounding error of a cell coordinate.
    """

    origin: FloatArray
    inv_h: float
    dims: IntArray
    margin: float

    def __post_init__(self) -> None:
        if self.origin.shape != (3,) or self.dims.shape != (3,):
            raise ValueError("origin, dims: expected shape (3,)")
        if not (self.inv_h > 0 and math.isfinite(self.inv_h)):
            raise ValueError(f"inv_h: must be finite and > 0, got {self.inv_h}")
        if np.any(self.dims < 1):
            raise ValueError(f"dims: every axis needs >= 1 cell, got {self.dims}")

    @property
    def n_cells(self) -> int:
        return int(np.prod(self.dims))


def _unit_ball(d: int) -> float:
    return math.pi ** (d / 2) / math.gamma(d / 2 + 1)


def grid_for(position: FloatArray, cell: float, max_cells: int) -> GridSpec:
    """The grid of side ``cell`` (m) over the bounding box of ``position`` (n, d), with the
    side enlarged until it has at most ``max_cells`` cells."""
    d = position.shape[1]
    lo = np.zeros(3)
    ext = np.zeros(3)
    lo[:d] = position.min(axis=0)
    ext[:d] = position.max(axis=0) - lo[:d]
    h = cell if cell > 0 and math.isfinite(cell) else max(float(ext.max()), 1.0)
    h = max(h, float(ext.max()) * 1e-9, 1e-300)
    while True:
        dims = (np.floor(ext / h) + 1).astype(np.int64)
        dims[d:] = 1
        total = float(np.prod(dims.astype(float)))
        if total <= max(max_cells, 1):
            break
        d_eff = max(int(np.count_nonzero(dims > 1)), 1)
        h *= 1.01 * (total / max(max_cells, 1)) ** (1.0 / d_eff)
    inv_h = 1.0 / h
    reach = float(np.max(np.abs(lo) + ext)) * inv_h
    margin = 1e-13 * (float(dims.max()) + reach + 1.0)
    return GridSpec(lo, inv_h, dims, margin)


def estimate_cell(position: FloatArray, k: int, cell_scale: float) -> float:
    """Cell side (m) for a uniform flock: ``cell_scale`` times the mean K-th distance of a
    uniform flock filling the bounding box (degenerate axes left out)."""
    n = position.shape[0]
    ext = position.max(axis=0) - position.min(axis=0)
    tol = 1e-12 * float(ext.max()) if ext.size else 0.0
    live = ext[ext > tol]
    if live.size == 0:
        return 1.0
    volume = float(np.prod(live))
    d_eff = int(live.size)
    kth = (k * volume / (n * _unit_ball(d_eff))) ** (1.0 / d_eff)
    return cell_scale * kth


def bin_flock(position: FloatArray, spec: GridSpec) -> tuple[IntArray, IntArray, float]:
    """Counting sort of ``position`` (n, d) into ``spec``'s cells.

    Returns
    -------
    cell_start : (n_cells + 1,) int, cell ``c`` holds ``cell_items[cell_start[c]:cell_start[c+1]]``.
    cell_items : (n,) int, agent slots, in cell order (increasing slot within a cell).
    occupancy : float, mean over agents of the number of agents in their cell.
    """
    from biosteer.neighbours import grid_kernels as gk

    n = position.shape[0]
    cell_start = np.empty(spec.n_cells + 1, dtype=np.int64)
    cell_items = np.empty(n, dtype=np.int64)
    seen = gk.bin_agents(position, spec.origin, spec.inv_h, spec.dims, cell_start, cell_items,
                         np.empty(n, dtype=np.int32 if spec.n_cells < 2**31 else np.int64))
    return cell_start, cell_items, float(seen) / max(n, 1)


@dataclass(frozen=True)
class Grid:
    """A binned flock: ``spec``, the counting sort (see ``bin_flock``) and its occupancy.

    ``crowded`` is True when agents still share their cell with many others after the
    refinement (a flock whose clusters are far smaller than its extent, with the number of
    cells capped): a cell search would then cost more than a KD-tree, which callers use.
    """

    spec: GridSpec
    cell_start: IntArray
    cell_items: IntArray
    occupancy: float
    crowded: bool


def adaptive_grid(
    position: FloatArray, k: int, kth_mean: float | None = None, *,
    cell_scale: float = CELL_SCALE, max_cells_per_agent: float = MAX_CELLS_PER_AGENT,
) -> Grid:
    """Choose a cell size for ``position`` (n, d) and bin the flock.

    ``kth_mean`` (m), when known (e.g. from the last step), sets the side to ``cell_scale *
    kth_mean``; otherwise a uniform estimate is refined (up to three times) while agents see
    far more companions in their cell than a uniform flock would (clustered flocks).
    """
    n, d = position.shape
    max_cells = max(int(max_cells_per_agent * n), 1)
    known = kth_mean is not None and kth_mean > 0 and math.isfinite(kth_mean)
    if kth_mean is not None and known:
        cell = cell_scale * kth_mean
    else:
        cell = estimate_cell(position, k, cell_scale)
    target = k * cell_scale**d / _unit_ball(d)
    spec = grid_for(position, cell, max_cells)
    cell_start, cell_items, occupancy = bin_flock(position, spec)
    for _ in range(0 if known else 3):
        if occupancy <= 4.0 * target + 4.0 or spec.n_cells >= max_cells:
            break
        cell = (1.0 / spec.inv_h) * (target / occupancy) ** (1.0 / d)
        spec = grid_for(position, cell, max_cells)
        cell_start, cell_items, occupancy = bin_flock(position, spec)
    crowded = occupancy > CROWDED_OCCUPANCY + 8.0 * target
    return Grid(spec, cell_start, cell_items, occupancy, crowded)


def _check_previous(previous: Any, n: int, k: int) -> IntArray:
    prev = np.asarray(previous)
    if prev.ndim != 2 or prev.shape[0] != n or prev.shape[1] < k:
        raise ValueError(f"previous: expected shape ({n}, >= {k}), got {prev.shape}")
    if not np.issubdtype(prev.dtype, np.integer):
        raise ValueError(f"previous: expected integer indices, got dtype {prev.dtype}")
    if prev.size and (prev.min() < 0 or prev.max() >= n):
        raise ValueError(f"previous: indices must lie in [0, {n}), got [{prev.min()}, "
                         f"{prev.max()}]")
    return prev.astype(np.int64, copy=False)


def grid_knn(
    position: FloatArray, k: int, previous: IntArray | None = None, *,
    cell_scale: float = CELL_SCALE,
) -> tuple[IntArray, FloatArray]:
    """The ``k`` nearest other agents of every agent, exactly as ``knn`` returns them.

    Parameters
    ----------
    position : (n, d) float, metres, d in {2, 3}.
    k : int, ``1 <= k <= n - 1``.
    previous : (n, >= k) int, optional: neighbours from the previous step (any valid indices
        other than the agent itself; only a starting bound, never trusted).
    cell_scale : float, cell side over the mean K-th distance.

    Returns
    -------
    index : (n, k) int, neighbour indices sorted by (distance, index).
    distance : (n, k) float, metres.

    >>> idx, _ = grid_knn(np.array([[0.0, 0], [1, 0], [-1, 0], [3, 0]]), 2)
    >>> idx
    array([[1, 2],
           [0, 2],
           [0, 1],
           [1, 0]])
    """
    from biosteer.neighbours import grid_kernels as gk

    pos = np.ascontiguousarray(position, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] not in (2, 3):
        raise ValueError(f"position: expected shape (n, 2) or (n, 3), got {pos.shape}")
    n = pos.shape[0]
    check_k(k, n)
    if not np.all(np.isfinite(pos)):
        raise ValueError("position: every coordinate must be finite")
    if not cell_scale > 0:
        raise ValueError(f"cell_scale: must be > 0, got {cell_scale}")
    prev = None if previous is None else _check_previous(previous, n, k)
    kth_mean = None
    if prev is not None:
        kth_mean = float(np.linalg.norm(pos[prev[:, k - 1]] - pos, axis=1).mean())
    grid = adaptive_grid(pos, k, kth_mean, cell_scale=cell_scale)
    if grid.crowded:
        return knn(pos, k)
    spec, cell_start, order = grid.spec, grid.cell_start, grid.cell_items
    # work in cell order: agents that are near in space are near in memory
    spos = np.ascontiguousarray(pos[order])
    slots = np.arange(n, dtype=np.int64)
    if prev is None:
        warm = np.empty((0, k), dtype=np.int64)
    else:
        inverse = np.empty(n, dtype=np.int64)
        inverse[order] = slots
        warm = np.ascontiguousarray(inverse[prev[order]])
        # a row is a valid bound only if it names k distinct agents other than itself
        ranked = np.sort(warm, axis=1)
        bad = np.any(ranked[:, 1:] == ranked[:, :-1], axis=1) | np.any(warm == slots[:, None],
                                                                        axis=1)
        warm[bad] = -1
    out_slot = np.empty((n, k), dtype=np.int64)
    out_dist = np.empty((n, k))
    with kernel_threads(n):
        gk.knn_all(spos, order, cell_start, slots, spec.origin, spec.dims, spec.inv_h,
                   spec.margin, k, warm, out_slot, out_dist, gk.n_chunks(n))
    index = np.empty((n, k), dtype=np.int64)
    distance = np.empty((n, k))
    index[order] = order[out_slot]
    distance[order] = out_dist
    return index, distance
