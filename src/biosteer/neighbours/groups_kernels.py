"""Numba union-find over K-NN edges: the communication groups of a large flock.

Imported lazily (by the large-flock engine), never at ``import biosteer``. The labels are those
of ``biosteer.neighbours.graph.communication_groups`` (connected components of the symmetrised
neighbour graph, numbered in order of each group's lowest agent index), computed in the
engine's slot order: neighbours of a slot are near it in memory, so the finds stay in cache,
and blocks of consecutive slots are joined on threads of their own (see ``label_groups``).
"""

from __future__ import annotations

import numpy as np

from biosteer.neighbours.numba_cache import configure_cache

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _find(parent, s):
    """Root of ``s``, halving the path on the way (each node skips to its grandparent)."""
    while parent[s] != s:
        up = parent[parent[s]]
        parent[s] = up
        s = up
    return s


@nb.njit(cache=True, error_model="numpy", inline="always")
def _union(parent, s, j):
    """Join the sets of ``s`` and ``j`` under the lower root (so ``parent[x] <= x``)."""
    a = _find(parent, s)
    b = _find(parent, j)
    if a < b:
        parent[b] = a
    elif b < a:
        parent[a] = b


@nb.njit(cache=True, error_model="numpy", inline="always")
def _union_block(chosen, extra, parent, lo, hi, cross):
    """The edges of the slots ``lo <= s < hi`` that end inside them; ``cross[s]`` = 1 marks
    a slot with an edge that leaves them (joined by ``label_groups`` after all blocks)."""
    k = chosen.shape[1]
    has_extra = extra.shape[0] == chosen.shape[0]
    for s in range(lo, hi):
        for t in range(k + 1):
            if t < k:
                j = chosen[s, t]
            elif has_extra:
                j = extra[s]
            else:
                break
            if j < 0:
                continue
            if j < lo or j >= hi:
                cross[s] = 1
            else:
                _union(parent, s, j)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def label_groups(chosen, extra, ids, group, nblock=1):
    """Group labels from slot-space neighbour lists.

    Parameters
    ----------
    chosen : (n, k) int, neighbour slots of every slot (entries < 0 ignored).
    extra : (n,) int, one more neighbour slot per slot (Algorithm 1's K + 1-th), or -1;
        may be empty (0,).
    ids : (n,) int, the agent index of every slot.
    group : (n,) int, written: the label of every agent (agent order), 0 for agent 0's group,
        rising with each group's lowest agent index.
    nblock : int, blocks of consecutive slots joined in parallel (the engine: its threads;
        ``numba.get_num_threads()`` inside would keep the kernel out of the cache).

    Returns
    -------
    int, the number of groups.

    Each block's edges that stay inside it are joined on a thread of its own (each writes
    only its own slots' parents), then the few slots with an edge out of their block are
    joined on one (their slot-order neighbours are near, so few leave a block of n / 2).
    10^6 agents, 2D, two threads: the union 100 -> 56-62 ms.
    """
    n, k = chosen.shape
    has_extra = extra.shape[0] == n
    parent = np.arange(n).astype(ids.dtype)
    cross = np.zeros(n, dtype=np.uint8)
    nblock = max(min(nblock, n), 1)
    per = (n + nblock - 1) // nblock
    for c in nb.prange(nblock):
        _union_block(chosen, extra, parent, min(n, c * per), min(n, (c + 1) * per), cross)
    for s in range(n):
        if not cross[s]:
            continue
        for t in range(k + 1):
            j = chosen[s, t] if t < k else (extra[s] if has_extra else -1)
            if j >= 0:
                _union(parent, s, j)
    # parent[s] <= s: in slot order every parent is a root before its children are read
    root_of = np.empty(n, dtype=ids.dtype)
    for s in range(n):
        parent[s] = parent[parent[s]]
    for s in nb.prange(n):
        root_of[ids[s]] = parent[s]
    # each agent's root slot, in agent order; a root's label is given at its lowest agent
    label = parent  # reused as root slot -> label
    label[:] = -1
    count = 0
    for a in range(n):
        r = root_of[a]
        if label[r] < 0:
            label[r] = count
            count += 1
        group[a] = label[r]
    return count
