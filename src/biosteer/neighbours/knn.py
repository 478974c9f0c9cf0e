"""Exact K nearest OTHER agents by Euclidean distance, ties broken by agent index.

This is the reference search: any faster engine (see ``biosteer.neighbours.grid`` when present)
must return exactly these index sets in exactly this order.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


def check_k(k: int, n: int, field: str = "k") -> None:
    """Raise ``ValueError`` naming ``field`` unless ``1 <= k <= n - 1`` and ``n >= 2``."""
    if n < 2:
        raise ValueError(f"n_agents: need at least 2 agents for neighbours, got {n}")
    if not isinstance(k, int | np.integer) or isinstance(k, bool):
        raise ValueError(f"{field}: must be a whole number, got {k!r}")
    if k < 1 or k > n - 1:
        raise ValueError(f"{field}: must be between 1 and n_agents - 1 = {n - 1}, got {k}")


def knn(position: FloatArray, k: int, workers: int = 1) -> tuple[IntArray, FloatArray]:
    """The ``k`` nearest other agents of every agent.

    Parameters
    ----------
    position : (n, d) float, metres.
    k : int, ``1 <= k <= n - 1``.
    workers : int, threads for the KD-tree query (-1: all cores).

    Returns
    -------
    index : (n, k) int, neighbour indices sorted by (distance, index).
    distance : (n, k) float, metres.

    >>> idx, _ = knn(np.array([[0.0, 0], [1, 0], [-1, 0], [3, 0]]), 2)
    >>> idx  # agent 0 has 1 and 2 tied at distance 1: the lower index comes first
    array([[1, 2],
           [0, 2],
           [0, 1],
           [1, 0]])
    """
    pos = np.asarray(position, dtype=float)
    n = pos.shape[0]
    check_k(k, n)
    if not np.all(np.isfinite(pos)):
        raise ValueError("position: every coordinate must be finite")
    return knn_rows(cKDTree(pos), pos, np.arange(n), k, workers)


def knn_rows(tree: cKDTree, pos: FloatArray, rows: IntArray, k: int,
             workers: int = 1) -> tuple[IntArray, FloatArray]:
    """``knn``'s answer for the agents ``rows`` only, from ``tree``, the KD-tree of all of
    ``pos`` (n, d) (finite, ``1 <= k <= n - 1``): a large flock's rows in blocks, so that
    only a block's candidates are held at a time."""
    n = pos.shape[0]
    rows = np.asarray(rows, dtype=np.int64)
    # one spare beyond self + k, so that a tie at the boundary is visible
    m = min(k + 2, n)
    dist, idx = tree.query(pos[rows], k=m, workers=workers)
    dist = np.asarray(dist, dtype=float).reshape(rows.size, m)
    idx = np.asarray(idx, dtype=np.int64).reshape(rows.size, m)
    out_idx = np.empty((rows.size, k), dtype=np.int64)
    out_dist = np.empty((rows.size, k))
    # rows whose k-th other neighbour ties with the last one returned may hide tied agents
    _select(idx, dist, k, out_idx, out_dist, rows)
    if m < n:
        kth = out_dist[:, -1]
        suspicious = np.nonzero(dist[:, -1] <= kth)[0]
        for r in suspicious:
            i = rows[r]
            ball = np.asarray(tree.query_ball_point(pos[i], kth[r] * (1 + 1e-12) + 1e-300))
            d_ball = np.linalg.norm(pos[ball] - pos[i], axis=1)
            _select(ball[None, :], d_ball[None, :], k, out_idx[r : r + 1], out_dist[r : r + 1],
                    np.array([i]))
    return out_idx, out_dist


def _select(
    idx: IntArray, dist: FloatArray, k: int, out_idx: IntArray, out_dist: FloatArray,
    owner: IntArray,
) -> None:
    """Drop each row's own index, sort by (distance, index), keep the first k."""
    rows = idx.shape[0]
    is_self = idx == owner[:, None]
    big = np.where(is_self, np.inf, dist)
    order = np.lexsort((np.where(is_self, np.iinfo(np.int64).max, idx), big), axis=1)
    sel = np.take_along_axis(idx, order, axis=1)[:, :k]
    out_idx[:rows] = sel
    out_dist[:rows] = np.take_along_axis(big, order, axis=1)[:, :k]
