"""Groups: connected components of communication and proximity graphs."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

IntArray = NDArray[np.int64]


def communication_groups(neighbours: IntArray) -> IntArray:
    """Group labels of the symmetrised neighbour graph (i ~ j if j in N_i or i in N_j).

    Parameters
    ----------
    neighbours : (n, k) int, neighbour indices; entries ``< 0`` are padding and ignored.

    Returns
    -------
    group : (n,) int, labels 0, 1, ... numbered in order of each group's lowest agent index.

    >>> communication_groups(np.array([[1], [0], [3], [2]]))
    array([0, 0, 1, 1])
    """
    nb = np.asarray(neighbours)
    n = nb.shape[0]
    if n <= _SMALL:
        return _union_find_groups(nb)
    rows = np.repeat(np.arange(n), nb.shape[1])
    cols = nb.ravel()
    keep = cols >= 0
    graph = coo_matrix((np.ones(int(keep.sum())), (rows[keep], cols[keep])), shape=(n, n))
    _, labels = connected_components(graph, directed=True, connection="weak")
    return _canonical(labels)


# Below this many agents a plain union-find beats scipy.sparse's fixed cost (~150 us for 8
# robots, half of a control tick); above it the compiled graph search wins.
_SMALL = 64


def _union_find_groups(nb: NDArray[np.int64]) -> IntArray:
    parent = list(range(nb.shape[0]))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, row in enumerate(nb.tolist()):
        for j in row:
            if j >= 0:
                a, b = root(i), root(j)
                if a != b:
                    parent[max(a, b)] = min(a, b)
    labels = np.array([root(i) for i in range(nb.shape[0])])
    return _canonical(labels)


def spatial_clusters(position: NDArray[np.float64], radius: float) -> IntArray:
    """Labels of clusters whose members are chained by distances ``<= radius`` (metres)."""
    pos = np.asarray(position, dtype=float)
    pairs = cKDTree(pos).query_pairs(radius, output_type="ndarray")
    n = pos.shape[0]
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return _canonical(labels)


def _canonical(labels: NDArray[np.int32]) -> IntArray:
    """Renumber labels so that group 0 holds agent 0 and numbers rise with first members."""
    _, first = np.unique(labels, return_index=True)
    order = np.argsort(first)
    remap = np.empty_like(order)
    remap[order] = np.arange(order.size)
    return remap[np.searchsorted(np.unique(labels), labels)].astype(np.int64)
