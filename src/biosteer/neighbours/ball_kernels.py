"""Numba kernel of the seeded K-nearest search on a grid of consecutive cells.

Imported lazily (by the large-flock engine). ``knn_ball`` finds the ``kk`` nearest of one slot
when ``kk`` distinct other agents are known already (last rebuild's list, or the list of the
slot before): their distances bound the ``kk``-th, so only the ball of that radius is searched.
It needs a dense grid whose cells hold consecutive slots (after the engine's re-sort into cell
order: an empty ``cell_items``), so that a row of cells along the last axis (``q1`` in 2D,
``q2`` in 3D) is one run of slots: the ball is cut into such runs, walked outward from the
agent's own cell (the nearest first shrink the bound, and with it the rest of the walk), and
each run is scanned in blocks without a branch per candidate.

Against ``grid_kernels.knn_range`` on the same rows (10^6 agents, one thread, the lists
of a second rebuild, alternated in one session; CPU ns per agent): 2D 751-761 -> 525-528,
2D clusters 813-820 -> 535-536, 3D 1,397-1,510 -> 1,018-1,021, 3D clusters 1,890-1,957 ->
1,588-1,601; a first (cold) build, each row seeded from the one before it, 2D 1,340-1,425 ->
1,109-1,297, 3D 3,872-4,111 -> 3,090-3,231. The lists are the same, bit for bit.

Exactness is ``grid_kernels``'s: candidates are ranked by ``(sqrt(d2), id)`` (see
``grid_kernels.before``), and a run is cut only where the cells beyond lie farther than the
current bound by the pruning slack (``PRUNE_SLACK``) and the rounding margin.
"""

from __future__ import annotations

import math

import numpy as np

from biosteer.neighbours.grid_kernels import (
    PRUNE_SLACK,
    before,
    cell_coord,
    cell_gap,
    dist2,
    knn_range,
)
from biosteer.neighbours.numba_cache import configure_cache

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)

#: candidates a run is scanned in at a time (distances first, into a buffer of this size)
BLOCK = 128


@nb.njit(cache=True, error_model="numpy", inline="always")
def insert_sorted(d2, j, ids, cnt, bd2, bslot, kk):
    """Insert slot ``j`` at squared distance ``d2`` into the list ``bd2``, ``bslot`` (its
    first ``cnt`` entries sorted by (distance, id), at most ``kk``); returns the new count.
    A candidate beyond a full list, or already in it, is refused. Inlined (numba IR)."""
    p = cnt
    while p > 0:
        e = bd2[p - 1]
        if d2 > e and d2 - e > 1e-15 * d2:
            break
        clearly = d2 < e and e - d2 > 1e-15 * e
        if not (clearly or before(d2, ids[j], e, ids[bslot[p - 1]])):
            break
        p -= 1
    if p >= kk or (p > 0 and bslot[p - 1] == j):
        return cnt
    for u in range(cnt if cnt < kk else kk - 1, p, -1):
        bd2[u] = bd2[u - 1]
        bslot[u] = bslot[u - 1]
    bd2[p] = d2
    bslot[p] = j
    return cnt + 1 if cnt < kk else cnt


@nb.njit(cache=True, error_model="numpy", inline="always")
def _scan(b0, b1, i, x0, x1, x2, position, ids, stamp, kk, bd2, bslot, lim, buf):
    """Offer the slots ``b0 <= j < b1`` (at most ``BLOCK``) to the full list ``bd2``,
    ``bslot``; returns the new ``lim``. The distances are compared first, without a branch:
    only the few within ``lim`` are looked at again (that first loop spells the distance
    out, as ``grid_kernels._take`` does, for the reason given there)."""
    d = position.shape[1]
    within = 0
    for j in range(b0, b1):
        dx = x0 - position[j, 0]
        dy = x1 - position[j, 1]
        d2 = dx * dx + dy * dy
        if d == 3:
            dz = x2 - position[j, 2]
            d2 += dz * dz
        buf[within] = j
        within += d2 <= lim
    for u in range(within):
        j = buf[u]
        if j == i or stamp[j] == i:
            continue
        d2 = dist2(position, j, x0, x1, x2)
        if d2 > lim:
            continue
        insert_sorted(d2, j, ids, kk, bd2, bslot, kk)
        lim = bd2[kk - 1] * (1.0 + 1e-14)
    return lim


@nb.njit(cache=True, error_model="numpy", inline="always")
def knn_ball(i, seed, position, ids, cell_start, dims, inv_h, margin, origin, stamp, bd2,
             bslot, buf):
    """The ``kk = seed.shape[0]`` nearest of slot ``i``, sorted by (distance, id), into
    ``bd2`` (squared distances) and ``bslot`` (slots), both (kk,).

    Parameters
    ----------
    seed : (kk,) int, kk distinct slots other than ``i``.
    position : (n, d) float, m; ids : (n,) int, agent indices (break ties).
    cell_start, dims, inv_h, margin, origin : a dense grid of ``position`` whose cells hold
        consecutive slots (cell ``c``: ``cell_start[c] <= s < cell_start[c + 1]``).
    stamp : (n,) int scratch holding no ``i`` on entry: the seed's slots are marked
        ``stamp[j] = i`` (they are ranked first, and the cells skip them). Marks left by
        other threads' rows only make an agent be offered twice, which the list refuses.
    buf : (BLOCK,) int scratch.

    Inlined (numba IR) into its caller: called per agent with its arrays (numba counts
    references on every such call), a rebuild of 10^6 lists (2D, one thread) took 1.36 s
    where ``knn_range`` took 0.76-0.79 s in the same run; inlined, 0.53 s against 0.75 s.
    """
    d = position.shape[1]
    kk = seed.shape[0]
    x0 = position[i, 0]
    x1 = position[i, 1]
    x2 = position[i, 2] if d == 3 else 0.0
    # the seed first (a last list is nearly in order: cheap insertions), then marked
    cnt = 0
    for t in range(kk):
        j = seed[t]
        cnt = insert_sorted(dist2(position, j, x0, x1, x2), j, ids, cnt, bd2, bslot, kk)
        stamp[j] = i
    lim = bd2[kk - 1] * (1.0 + 1e-14)
    slack = (1.0 + PRUNE_SLACK) * inv_h
    f0 = (x0 - origin[0]) * inv_h
    f1 = (x1 - origin[1]) * inv_h
    f2 = (x2 - origin[2]) * inv_h if d == 3 else 0.5
    c0 = cell_coord(f0, dims[0])
    c1 = cell_coord(f1, dims[1])
    # rows of cells outward from the agent's own, q0 = c0, c0 + 1, c0 - 1, ...; each side
    # stops at the first row beyond the bound (its gap only grows outward)
    for r0 in range(max(c0, dims[0] - 1 - c0) + 1):
        beyond0 = True
        for side0 in range(2 if r0 > 0 else 1):
            q0 = c0 + r0 if side0 == 0 else c0 - r0
            if q0 < 0 or q0 >= dims[0]:
                continue
            thr = math.sqrt(lim) * slack + 2.0 * margin + 1e-300
            g0 = cell_gap(q0, f0)
            if g0 > thr:
                continue
            beyond0 = False
            for r1 in range(max(c1, dims[1] - 1 - c1) + 1 if d == 3 else 1):
                beyond1 = True
                for side1 in range(2 if r1 > 0 else 1):
                    thr = math.sqrt(lim) * slack + 2.0 * margin + 1e-300
                    if d == 3:
                        q1 = c1 + r1 if side1 == 0 else c1 - r1
                        if q1 < 0 or q1 >= dims[1]:
                            continue
                        g1 = cell_gap(q1, f1)
                        rest = thr * thr - g0 * g0 - g1 * g1
                        if rest < 0.0:
                            continue
                        beyond1 = False
                        # the run: the cells of this row that the ball reaches
                        half = math.sqrt(rest) * (1.0 + 1e-12) + 1e-300
                        row = (q0 * dims[1] + q1) * dims[2]
                        s0 = cell_start[row + cell_coord(f2 - half, dims[2])]
                        s1 = cell_start[row + cell_coord(f2 + half, dims[2]) + 1]
                    else:
                        half = math.sqrt(thr * thr - g0 * g0) * (1.0 + 1e-12) + 1e-300
                        row = q0 * dims[1]
                        s0 = cell_start[row + cell_coord(f1 - half, dims[1])]
                        s1 = cell_start[row + cell_coord(f1 + half, dims[1]) + 1]
                    for b0 in range(s0, s1, BLOCK):
                        lim = _scan(b0, min(s1, b0 + BLOCK), i, x0, x1, x2, position, ids,
                                    stamp, kk, bd2, bslot, lim, buf)
                if beyond1:
                    break
        if beyond0:
            break


@nb.njit(cache=True, error_model="numpy", inline="always")
def knn_ball_rows(i0, i1, found, position, ids, cell_start, cell_items, cell_key, table,
                  origin, dims, inv_h, margin, stamp):
    """``knn_ball`` for the slots ``i0 <= i < i1`` (row ``i - i0`` of ``found``, seeds in,
    lists out); a cold row starts from the row before it, the first cold one is searched
    by ``knn_range``. Inlined (numba IR) too: as a call from ``build_lists``'s parallel loop,
    a rebuild of 10^6 lists (2D, one thread) took 1.00-1.02 s instead of 0.53 s."""
    m = found.shape[1]
    bd2 = np.empty(m)
    bslot = np.empty(m, dtype=np.int64)
    buf = np.empty(BLOCK, dtype=np.int64)
    for i in range(i0, i1):
        w = i - i0
        if found[w, 0] < 0 and w > 0:
            # a cold row starts from the row before: its list and that agent, less this
            # one (m distinct others)
            found[w, 0] = i - 1
            u = 1
            for t in range(m):
                if found[w - 1, t] != i and u < m:
                    found[w, u] = found[w - 1, t]
                    u += 1
        if found[w, 0] < 0:
            knn_range(i, i + 1, m, found, position, ids, cell_start, cell_items, cell_key,
                      table, origin, dims, inv_h, margin, np.zeros(3), 0.0, found,
                      np.empty((0, m)), i0, stamp)
            continue
        knn_ball(i, found[w], position, ids, cell_start, dims, inv_h, margin, origin,
                 stamp, bd2, bslot, buf)
        for t in range(m):
            found[w, t] = bslot[t]
