"""Numba kernels of an exact K-nearest-neighbour search on a KD-tree, for any density.

Imported lazily (by the large-flock engine), never at ``import biosteer``. A grid's cost
follows how well one cell side suits the flock; the tree's does not: every agent's search
walks about the same number of leaves in a flock whose densities span decades (clusters of
very different widths) as in a uniform one.

The tree is implicit and balanced: node ``u``'s children are ``2u + 1`` and ``2u + 2``; the
root holds every agent and a node's ``start[u]:stop[u]`` (tree order) is split at its middle,
on the axis along which its agents spread widest, down to leaves of at most ``leaf`` agents.
``order[t]`` is the slot at tree position ``t``; the tree keeps its own copy of the positions
in tree order (``tpos``) and of the agent ids (``tids``), so that a leaf is read contiguously.
Every node has the tight bounding box ``low[u]``, ``high[u]`` of its agents.

Exactness. Candidates are offered to the list as ``grid_kernels`` offers them (``_take``:
ranked by ``(sqrt(d2), id)``, ``d2`` summed over the axes in order, the reference's ranking).
A node is skipped only when the squared distance from the query to its box exceeds the list's
limit; that box distance is summed from the gaps to the box's faces in the same order and with
the same operations as a distance to an agent, and rounding is monotone, so it is never larger
than the computed ``d2`` of any agent inside: pruning skips only agents ``_take`` would skip.
"""

from __future__ import annotations

import math

import numpy as np

from biosteer.neighbours.numba_cache import configure_cache

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)

from biosteer.neighbours.grid_kernels import _take  # noqa: E402

#: agents per leaf at most (8, 16 and 32 measured on 10^6 agents in clustered flocks of
#: mixed densities, 2D and 3D: see the commit that set it)
LEAF = 16


def depth_for(n: int, leaf: int = LEAF) -> int:
    """Levels below the root: the fewest that leave at most ``leaf`` agents a leaf."""
    levels = 0
    while (n + (1 << levels) - 1) >> levels > leaf:
        levels += 1
    return levels


@nb.njit(cache=True, error_model="numpy")
def _swap(order, tpos, a, b):
    t = order[a]
    order[a] = order[b]
    order[b] = t
    for c in range(tpos.shape[1]):
        x = tpos[a, c]
        tpos[a, c] = tpos[b, c]
        tpos[b, c] = x


@nb.njit(cache=True, error_model="numpy")
def _select(order, tpos, lo, hi, kth, axis):
    """Hoare's selection on ``tpos[lo:hi, axis]`` (``order`` moved along): afterwards every
    coordinate before ``kth`` is <= and every one from it on is >= ``tpos[kth, axis]``.
    Equal keys stop both scans, so many equal coordinates (lattices) still split evenly."""
    left = lo
    right = hi - 1
    while right > left:
        a = tpos[left, axis]
        b = tpos[(left + right) >> 1, axis]
        c = tpos[right, axis]
        pivot = max(min(a, b), min(max(a, b), c))  # the median of the three
        i = left
        j = right
        while i <= j:
            while tpos[i, axis] < pivot:
                i += 1
            while tpos[j, axis] > pivot:
                j -= 1
            if i <= j:
                _swap(order, tpos, i, j)
                i += 1
                j -= 1
        if kth <= j:
            right = j
        elif kth >= i:
            left = i
        else:
            break


@nb.njit(cache=True, error_model="numpy")
def _box(tpos, lo, hi, low, high, u):
    d = tpos.shape[1]
    for c in range(d):
        low[u, c] = tpos[lo, c]
        high[u, c] = tpos[lo, c]
    for t in range(lo + 1, hi):
        for c in range(d):
            x = tpos[t, c]
            if x < low[u, c]:
                low[u, c] = x
            elif x > high[u, c]:
                high[u, c] = x


@nb.njit(cache=True, parallel=True, error_model="numpy")
def build(position, ids, levels, order, tpos, tids, start, stop, low, high):
    """Fill the tree of ``position`` (n, d) (slot order; ``ids`` their agent indices) with
    ``levels`` levels below the root: ``order``, ``tpos``, ``tids`` (n,), (n, d), (n,) and
    the nodes' ``start``, ``stop`` (2^(levels+1) - 1,) and boxes ``low``, ``high``
    (nodes, d). The nodes of a level are split in parallel."""
    n = position.shape[0]
    d = position.shape[1]
    for t in nb.prange(n):
        order[t] = t
        for c in range(d):
            tpos[t, c] = position[t, c]
    start[0] = 0
    stop[0] = n
    for level in range(levels):
        first = (1 << level) - 1
        for u in nb.prange(first, 2 * first + 1):
            lo = start[u]
            hi = stop[u]
            _box(tpos, lo, hi, low, high, u)
            axis = 0
            for c in range(1, d):
                if high[u, c] - low[u, c] > high[u, axis] - low[u, axis]:
                    axis = c
            mid = lo + (hi - lo) // 2
            _select(order, tpos, lo, hi, mid, axis)
            start[2 * u + 1] = lo
            stop[2 * u + 1] = mid
            start[2 * u + 2] = mid
            stop[2 * u + 2] = hi
    # an inner node's box was taken before its split (the split moves agents only within
    # it); the leaves' now
    first = (1 << levels) - 1
    for u in nb.prange(first, 2 * first + 1):
        _box(tpos, start[u], stop[u], low, high, u)
    for t in nb.prange(n):
        tids[t] = ids[order[t]]


@nb.njit(cache=True, parallel=True, error_model="numpy")
def refit(position, levels, order, tpos, start, stop, low, high):
    """The tree ``build`` made, moved to the positions ``position`` (n, d) of the same slots:
    ``tpos`` taken again, every box made tight around its agents' new positions, leaves
    first (each agent stays in its leaf, so boxes may overlap more as agents move, and a
    search then walks more leaves; its results are exact all the same)."""
    n = position.shape[0]
    d = position.shape[1]
    for t in nb.prange(n):
        s = order[t]
        for c in range(d):
            tpos[t, c] = position[s, c]
    first = (1 << levels) - 1
    for u in nb.prange(first, 2 * first + 1):
        _box(tpos, start[u], stop[u], low, high, u)
    for level in range(levels - 1, -1, -1):
        first = (1 << level) - 1
        for u in nb.prange(first, 2 * first + 1):
            for c in range(d):
                low[u, c] = min(low[2 * u + 1, c], low[2 * u + 2, c])
                high[u, c] = max(high[2 * u + 1, c], high[2 * u + 2, c])


@nb.njit(cache=True, error_model="numpy", inline="always")
def _box_d2(low, high, u, x0, x1, x2, d):
    """Squared distance from the point to node ``u``'s box, summed as ``dist2`` sums (the gap
    to a face is ``-(x - face)``, exactly, so it is never more than ``|x - p|`` for an agent
    ``p`` beyond that face). Without branches: they were mispredicted at every node."""
    g = max(max(low[u, 0] - x0, x0 - high[u, 0]), 0.0)
    d2 = g * g
    g = max(max(low[u, 1] - x1, x1 - high[u, 1]), 0.0)
    d2 += g * g
    if d == 3:
        g = max(max(low[u, 2] - x2, x2 - high[u, 2]), 0.0)
        d2 += g * g
    return d2


@nb.njit(cache=True, error_model="numpy", inline="always")
def _nearest(at, kk, limit, levels, tpos, tids, start, stop, low, high, bd2, bslot, stack,
             sd2, no_items, no_stamp):
    """The ``kk`` nearest of tree position ``at`` into ``bd2``, ``bslot`` (tree positions,
    sorted by (distance, id)): nearer halves first, boxes beyond the limit skipped. No agent
    with a squared distance beyond ``limit`` is among them (``inf``: nothing known)."""
    d = tpos.shape[1]
    x0 = tpos[at, 0]
    x1 = tpos[at, 1]
    x2 = tpos[at, 2] if d == 3 else 0.0
    first_leaf = (1 << levels) - 1
    cnt = 0
    lim = limit
    bound = math.inf
    stack[0] = 0
    sd2[0] = 0.0
    top = 1
    while top > 0:
        top -= 1
        u = stack[top]
        if sd2[top] > lim:
            continue
        if u >= first_leaf:
            cnt, lim, bound = _take(start[u], stop[u], at, x0, x1, x2, tpos, tids, no_items,
                                    kk, bd2, bslot, cnt, lim, bound, no_stamp)
            continue
        a = 2 * u + 1
        b = a + 1
        ga = _box_d2(low, high, a, x0, x1, x2, d)
        gb = _box_d2(low, high, b, x0, x1, x2, d)
        if gb < ga:
            a, b = b, a
            ga, gb = gb, ga
        # the farther half below the nearer one on the stack (at most one per level waits)
        if gb <= lim:
            stack[top] = b
            sd2[top] = gb
            top += 1
        if ga <= lim:
            stack[top] = a
            sd2[top] = ga
            top += 1
    return cnt


@nb.njit(cache=True, parallel=True, error_model="numpy")
def nearest_rows(ats, kk, limits, levels, order, tpos, tids, start, stop, low, high, out,
                 nchunk):
    """``out[b]``: the ``kk`` nearest slots (``kk <= n - 1``), sorted by (distance, id), of
    the agent at tree position ``ats[b]`` (queries in tree order share the cache best).
    ``limits[b]``, if given (else empty), bounds the ``kk``-th's squared distance from above
    (e.g. ``large_list_kernels.seed_limits``: the last lists): the search starts narrow."""
    count = ats.shape[0]
    nchunk = max(min(count, nchunk), 1)
    per = (count + nchunk - 1) // nchunk
    for ch in nb.prange(nchunk):
        bd2 = np.empty(kk)
        bslot = np.empty(kk, dtype=np.int64)
        stack = np.empty(levels + 2, dtype=np.int64)
        sd2 = np.empty(levels + 2)
        no_items = tids[:0]
        no_stamp = np.empty(0, dtype=np.int32)
        for b in range(ch * per, min(count, (ch + 1) * per)):
            limit = limits[b] if limits.shape[0] > 0 else math.inf
            cnt = _nearest(ats[b], kk, limit, levels, tpos, tids, start, stop, low, high,
                           bd2, bslot, stack, sd2, no_items, no_stamp)
            if cnt < kk:  # a limit too tight (fewer than kk within it): search unbounded
                _nearest(ats[b], kk, math.inf, levels, tpos, tids, start, stop, low, high,
                         bd2, bslot, stack, sd2, no_items, no_stamp)
            for t in range(kk):
                out[b, t] = order[bslot[t]]

