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
cells. A flock that stays crowded under that cap (tight clusters far apart) is binned on a
sparse grid instead, which stores only the occupied cells (sorted by key, found through a hash
table about twice their number), so its cells can be as small as the clusters need; only a flock
crowded even there (many agents at a few points) falls back to the reference KD-tree search,
which is exact by definition. numba is imported on first use, and
kernels are cached on disk (see ``biosteer.neighbours.numba_cache``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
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
#: cap on the cells of a sparse grid's bounding box (keys stay exact integers)
SPARSE_MAX_CELLS = 2**52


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


def bounding_box(position: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(d,) and (d,) float: the smallest and largest coordinates of ``position`` (n >= 1,
    d) on each axis, exactly ``min(axis=0)`` and ``max(axis=0)``, in one parallel pass (see
    ``biosteer.neighbours.extent_kernels``)."""
    from biosteer.neighbours import extent_kernels as ek
    from biosteer.neighbours import grid_kernels as gk

    if position.shape[0] == 0:
        raise ValueError("position: the bounding box of no agents")
    box = ek.bounding_box(np.ascontiguousarray(position, dtype=np.float64),
                          gk.n_chunks(position.shape[0]))
    return box[0], box[1]


def grid_for(position: FloatArray, cell: float, max_cells: int) -> GridSpec:
    """The grid of side ``cell`` (m) over the bounding box of ``position`` (n, d), with the
    side enlarged until it has at most ``max_cells`` cells."""
    d = position.shape[1]
    lo = np.zeros(3)
    ext = np.zeros(3)
    low, high = bounding_box(position)
    lo[:d] = low
    ext[:d] = high - lo[:d]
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
    low, high = bounding_box(position)
    ext = high - low
    tol = 1e-12 * float(ext.max()) if ext.size else 0.0
    live = ext[ext > tol]
    if live.size == 0:
        return 1.0
    volume = float(np.prod(live))
    d_eff = int(live.size)
    kth = (k * volume / (n * _unit_ball(d_eff))) ** (1.0 / d_eff)
    return cell_scale * kth


def _empty() -> IntArray:
    return np.empty(0, dtype=np.int64)


def _no_table() -> NDArray[np.int32]:
    return np.empty(0, dtype=np.int32)


def bin_sparse(position: FloatArray, spec: GridSpec
               ) -> tuple[IntArray, IntArray, IntArray, NDArray[np.integer[Any]], float]:
    """Sort of ``position`` (n, d) into the occupied cells of ``spec``.

    Returns
    -------
    cell_start : (n_occ + 1,) int, occupied cell ``o`` holds
        ``cell_items[cell_start[o]:cell_start[o+1]]``.
    cell_items : (n,) int (int32 below 2^31 agents), agent slots, in cell order (increasing
        slot within a cell).
    cell_key : (n_occ,) int, increasing linear keys of the occupied cells.
    table : (T,) int (int32 below 2^31 agents), hash table key -> occupied cell (-1 empty),
        T a power of two >= 2 n_occ.
    occupancy : float, mean over agents of the number of agents in their cell.
    """
    from biosteer.neighbours import grid_kernels as gk

    n = position.shape[0]
    small: type[np.integer[Any]] = np.int32 if n < 2**31 else np.int64
    cell_of = np.empty(n, dtype=small)
    keys = np.empty(n, dtype=np.int64)
    scratch = np.empty(1 << max(2 * n - 1, 3).bit_length(), dtype=small)
    nocc = int(gk.hash_cells(position, spec.origin, spec.inv_h, spec.dims, scratch, keys,
                             cell_of))
    del scratch
    by_key = np.argsort(keys[:nocc])
    cell_key = keys[by_key]
    del keys
    rank = np.empty(nocc, dtype=np.int64)
    rank[by_key] = np.arange(nocc, dtype=np.int64)
    del by_key
    cell_start = np.empty(nocc + 1, dtype=small)  # offsets <= n, like the slots
    cell_items = np.empty(n, dtype=small)
    seen = gk.sort_cells(cell_of, rank, cell_start, cell_items)
    del cell_of, rank
    table = np.empty(1 << max(2 * nocc - 1, 3).bit_length(), dtype=small)
    gk.fill_table(cell_key, table)
    return cell_start, cell_items, cell_key, table, float(seen) / max(n, 1)


def bin_flock(position: FloatArray, spec: GridSpec, spare: Any = None
              ) -> tuple[IntArray, IntArray, float]:
    """Counting sort of ``position`` (n, d) into ``spec``'s cells (``spare``: optional pair
    of (n,) arrays lent for ``cell_items`` and the cells' scratch, used where their dtype fits).

    Returns
    -------
    cell_start : (n_cells + 1,) int (as cell_items), cell ``c`` holds
        ``cell_items[cell_start[c]:cell_start[c+1]]``.
    cell_items : (n,) int (int32 below 2^31 agents), agent slots, in cell order (increasing
        slot within a cell).
    occupancy : float, mean over agents of the number of agents in their cell.
    """
    from biosteer.neighbours import grid_kernels as gk

    n = position.shape[0]
    # agent slots fit int32 below 2^31 agents: 4 B less per agent while the flock is binned,
    # and as much per cell (offsets into the slots: a dense grid of clusters has two cells
    # per agent, 8 B per agent less)
    small: type[np.integer[Any]] = np.int32 if n < 2**31 else np.int64
    cell_start = np.empty(spec.n_cells + 1, dtype=small)

    def lent(which: int, dtype: Any) -> Any:
        given = None if spare is None else spare[which]
        fits = given is not None and given.shape == (n,) and given.dtype == dtype
        return given if fits else np.empty(n, dtype=dtype)

    cell_items: Any = lent(0, small)
    seen = gk.bin_agents(position, spec.origin, spec.inv_h, spec.dims, cell_start, cell_items,
                         lent(1, np.int32 if spec.n_cells < 2**31 else np.int64))
    return cell_start, cell_items, float(seen) / max(n, 1)


@dataclass(frozen=True)
class Grid:
    """A binned flock: ``spec``, the counting sort (see ``bin_flock``) and its occupancy.

    ``crowded`` is True when agents still share their cell with many others after the
    refinement (many agents at a few points): a cell search would then cost more than a
    KD-tree, which callers use. A sparse grid (``sparse``) also has ``cell_key`` and ``table``
    (see ``bin_sparse``); a dense one has them empty, and its cell_start covers every cell.
    """

    spec: GridSpec
    cell_start: IntArray
    cell_items: IntArray
    occupancy: float
    crowded: bool
    cell_key: IntArray = field(default_factory=_empty)
    table: NDArray[np.integer[Any]] = field(default_factory=_no_table)

    @property
    def sparse(self) -> bool:
        return self.table.size > 0


def adaptive_grid(
    position: FloatArray, k: int, kth_mean: float | None = None, *,
    cell_scale: float = CELL_SCALE, max_cells_per_agent: float = MAX_CELLS_PER_AGENT,
    sparse: bool | None = None, sparse_scale: float | None = None, spare: Any = None,
) -> Grid:
    """Choose a cell size for ``position`` (n, d) and bin the flock.

    ``kth_mean`` (m), when known (e.g. from the last step), sets the side to ``cell_scale *
    kth_mean``; otherwise a uniform estimate is refined (up to three times) while agents see
    far more companions in their cell than a uniform flock would (clustered flocks). A flock
    still crowded under the cap of ``max_cells_per_agent`` cells per agent is binned on a
    sparse grid (refined the same way, without the cap, even from a known ``kth_mean``:
    a mean over clusters and loners alike suits neither). ``sparse``: None chooses so, True
    always bins sparse, False never does. ``sparse_scale``: the ``cell_scale`` of a sparse
    grid (default ``cell_scale``). ``spare``: memory lent to a dense grid (see ``bin_flock``).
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
    cell_start, cell_items, occupancy = bin_flock(position, spec, spare)
    for _ in range(0 if known else 3):
        if occupancy <= 4.0 * target + 4.0 or spec.n_cells >= max_cells:
            break
        cell = (1.0 / spec.inv_h) * (target / occupancy) ** (1.0 / d)
        spec = grid_for(position, cell, max_cells)
        cell_start, cell_items, occupancy = bin_flock(position, spec, spare)
    crowded = occupancy > CROWDED_OCCUPANCY + 8.0 * target
    if sparse is False or not (crowded or sparse):
        return Grid(spec, cell_start, cell_items, occupancy, crowded)
    del cell_start, cell_items
    if sparse_scale is not None and sparse_scale != cell_scale:
        ratio = sparse_scale / cell_scale
        cell, target = cell * ratio, target * ratio**d
    if not known and crowded:
        cell = (1.0 / spec.inv_h) * (target / occupancy) ** (1.0 / d)
    for _ in range(4):
        spec = grid_for(position, cell, SPARSE_MAX_CELLS)
        cell_start, cell_items, cell_key, table, occupancy = bin_sparse(position, spec)
        if occupancy <= 4.0 * target + 4.0:
            break
        cell = (1.0 / spec.inv_h) * (target / occupancy) ** (1.0 / d)
    crowded = occupancy > CROWDED_OCCUPANCY + 8.0 * target
    return Grid(spec, cell_start, cell_items, occupancy, crowded, cell_key, table)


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
    cell_scale: float = CELL_SCALE, sparse: bool | None = None,
) -> tuple[IntArray, FloatArray]:
    """The ``k`` nearest other agents of every agent, exactly as ``knn`` returns them.

    Parameters
    ----------
    position : (n, d) float, metres, d in {2, 3}.
    k : int, ``1 <= k <= n - 1``.
    previous : (n, >= k) int, optional: neighbours from the previous step (any valid indices
        other than the agent itself; only a starting bound, never trusted).
    cell_scale : float, cell side over the mean K-th distance.
    sparse : bool, optional, see ``adaptive_grid``.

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
    grid = adaptive_grid(pos, k, kth_mean, cell_scale=cell_scale, sparse=sparse)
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
        gk.knn_all(spos, order, cell_start, slots, grid.cell_key, grid.table, spec.origin,
                   spec.dims, spec.inv_h, spec.margin, k, warm, out_slot, out_dist,
                   gk.n_chunks(n))
    index = np.empty((n, k), dtype=np.int64)
    distance = np.empty((n, k))
    index[order] = order[out_slot]
    distance[order] = out_dist
    return index, distance
