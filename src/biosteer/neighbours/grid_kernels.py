"""Numba kernels of the exact uniform-grid K-nearest-neighbour search.

Imported lazily (by ``biosteer.neighbours.grid`` and the large-flock engine), never at
``import biosteer``. The grid is stored as a counting sort: cell ``c`` holds the agents
``cell_items[cell_start[c]:cell_start[c + 1]]`` (increasing agent slot). Cell coordinates are
``q_a = floor((r_a - origin_a) * inv_h)`` clipped to ``[0, dims_a)``; a 2D grid is a 3D grid
with ``dims[2] = 1``. A sparse grid (``table`` non-empty) stores only the occupied cells: the
occupied cell ``o`` has the linear key ``cell_key[o] = (q_0 * dims_1 + q_1) * dims_2 + q_2``
(increasing in ``o``) and holds ``cell_items[cell_start[o]:cell_start[o + 1]]``; ``table`` is an
open-addressing hash table (linear probing, a power of two long) of occupied-cell numbers, -1
where empty. A dense grid passes empty ``cell_key`` and ``table``: cell ``c`` is its key.

Exactness. Candidates are ranked by ``(sqrt(d2), id)`` with ``d2`` summed over the axes in order,
exactly as the reference (scipy's cKDTree, then a lexicographic sort by distance and index) ranks
them. Squared distances order the candidates; square roots are taken only where two squared
distances are within 1e-15 of each other (only then can their roots tie, see ``before``). numba is
compiled without fastmath, so no fused multiply-add changes ``d2``. A cell is skipped only when a
lower bound on the distance of every agent it can hold (its gap to the query point, less a rounding
margin) exceeds the current K-th distance by a relative 1e-12, so pruning never changes the result.
"""

from __future__ import annotations

import math

import numpy as np

from biosteer.neighbours.numba_cache import configure_cache

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)

#: relative slack on the K-th distance when a cell is pruned
PRUNE_SLACK = 1e-12


@nb.njit(cache=True, error_model="numpy")
def _counting_sort(cell_of, cell_start, cell_items, ncells):
    """Given per-cell counts in ``cell_start[:ncells]``, turn them into start offsets and fill
    ``cell_items`` with agent indices in cell order (stable: ascending index within a cell).
    Returns the sum of squared occupancies (the pair-work estimate)."""
    n = cell_of.shape[0]
    seen = np.int64(0)
    for c in range(ncells):
        count = np.int64(cell_start[c])  # int32 counts: their square in int64
        seen += count * count
    for c in range(1, ncells):
        cell_start[c] += cell_start[c - 1]
    for i in range(n - 1, -1, -1):
        c = cell_of[i]
        cell_start[c] -= 1
        cell_items[cell_start[c]] = i
    cell_start[ncells] = n
    return seen


@nb.njit(cache=True, error_model="numpy")
def cell_key_of(position, i, origin, inv_h, dims):
    """Linear key of the cell of agent ``i``."""
    d = position.shape[1]
    c = 0
    for a in range(3):
        q = 0
        if a < d:
            f = math.floor((position[i, a] - origin[a]) * inv_h)
            q = int(min(max(f, 0.0), dims[a] - 1.0))
        c = c * dims[a] + q
    return c


@nb.njit(cache=True, error_model="numpy")
def bin_agents(position, origin, inv_h, dims, cell_start, cell_items, cell_of):
    """Counting sort of the agents into cells; returns ``sum_c count_c^2`` (occupancy seen).

    position : (n, d) float; origin : (3,) float; inv_h : float, 1/m; dims : (3,) int;
    cell_start : (prod(dims) + 1,) int, written; cell_items : (n,) int, written;
    cell_of : (n,) int, scratch (allocated by the caller, so that memory is accounted for).
    """
    n = position.shape[0]
    ncells = cell_start.shape[0] - 1
    cell_start[:] = 0
    for i in range(n):
        c = cell_key_of(position, i, origin, inv_h, dims)
        cell_of[i] = c
        cell_start[c] += 1
    return _counting_sort(cell_of, cell_start, cell_items, ncells)


#: odd multiplier of the cell-key hash (2^64 / golden ratio, as a signed 64-bit integer)
HASH_MULTIPLIER = -7046029254386353131


@nb.njit(cache=True, error_model="numpy")
def hash_slot(key, mask):
    """First probe of ``key`` in a table of ``mask + 1`` slots."""
    h = key * HASH_MULTIPLIER
    h ^= h >> 31
    return h & mask


@nb.njit(cache=True, error_model="numpy")
def hash_cells(position, origin, inv_h, dims, table, cell_key, cell_of):
    """Occupied cells of the agents, numbered in order of first appearance; returns their
    number ``n_occ``.

    table : (T,) int, T a power of two >= 2 n, scratch (written); cell_key : (n,) int,
    ``cell_key[:n_occ]`` receives the keys; cell_of : (n,) int, each agent's cell number.
    """
    n = position.shape[0]
    mask = table.shape[0] - 1
    table[:] = -1
    nocc = 0
    for i in range(n):
        c = cell_key_of(position, i, origin, inv_h, dims)
        h = hash_slot(c, mask)
        while True:
            o = table[h]
            if o < 0:
                table[h] = nocc
                cell_key[nocc] = c
                o = nocc
                nocc += 1
                break
            if cell_key[o] == c:
                break
            h = (h + 1) & mask
        cell_of[i] = o
    return nocc


@nb.njit(cache=True, error_model="numpy")
def sort_cells(cell_of, rank, cell_start, cell_items):
    """Counting sort of the agents by ``rank[cell_of[i]]`` (the cell's place in key order);
    returns ``sum_c count_c^2``. cell_start : (n_occ + 1,), cell_items : (n,), written."""
    n = cell_of.shape[0]
    nocc = cell_start.shape[0] - 1
    cell_start[:] = 0
    for i in range(n):
        cell_of[i] = rank[cell_of[i]]
        cell_start[cell_of[i]] += 1
    return _counting_sort(cell_of, cell_start, cell_items, nocc)


@nb.njit(cache=True, error_model="numpy")
def fill_table(cell_key, table):
    """The hash table of the (distinct) keys ``cell_key``: slot -> cell number, -1 empty."""
    mask = table.shape[0] - 1
    table[:] = -1
    for o in range(cell_key.shape[0]):
        h = hash_slot(cell_key[o], mask)
        while table[h] >= 0:
            h = (h + 1) & mask
        table[h] = o


@nb.njit(cache=True, error_model="numpy")
def before(d2a, ida, d2b, idb):
    """``(sqrt(d2a), ida) < (sqrt(d2b), idb)``, taking square roots only for near ties (two
    squared distances can only share a root when they are within 1e-15 of each other)."""
    if d2a == d2b:
        return ida < idb
    if abs(d2a - d2b) <= 1e-15 * max(d2a, d2b):
        sa = math.sqrt(d2a)
        sb = math.sqrt(d2b)
        if sa == sb:
            return ida < idb
        return sa < sb
    return d2a < d2b


@nb.njit(cache=True, error_model="numpy")
def cell_gap(q, f):
    """Distance (cell units) from coordinate ``f`` to cell ``q``, 0 inside."""
    if f < q:
        return q - f
    if f > q + 1.0:
        return f - (q + 1.0)
    return 0.0


@nb.njit(cache=True, error_model="numpy")
def cell_coord(f, dim):
    return int(min(max(math.floor(f), 0.0), dim - 1.0))


@nb.njit(cache=True, error_model="numpy", inline="always")
def dist2(position, j, x0, x1, x2):
    """Squared distance from (x0, x1[, x2]) to ``position[j]`` (2D or 3D), summed in the
    order x, y, z. Inlined (numba IR): no call. ``_take`` and ``knn_range`` spell it out:
    through this helper a rebuild of 10^6 lists (2D, one thread) took 1.22-1.39 s instead
    of 0.81-0.90 s, measured."""
    dx = x0 - position[j, 0]
    dy = x1 - position[j, 1]
    d2 = dx * dx + dy * dy
    if position.shape[1] == 3:
        dz = x2 - position[j, 2]
        d2 += dz * dz
    return d2


@nb.njit(cache=True, error_model="numpy", inline="always")
def _take(s0, s1, i, x0, x1, x2, position, ids, cell_items, kk, bd2, bslot, cnt, lim, bound,
          stamp):
    """Offer the agents ``cell_items[s0:s1]`` to slot ``i``'s list ``bd2``, ``bslot`` (its
    first ``cnt`` entries, sorted); returns the new ``cnt``, ``lim`` and ``bound``. Inlined
    (numba IR), so that no call counts references. An empty ``cell_items`` is the identity
    (cells that hold consecutive slots). Agents with ``stamp[j] == i`` are in the list
    already and skipped (an empty ``stamp``: none is). The insertion is
    ``ball_kernels.insert_sorted``'s, spelled out: through that inlined helper a rebuild
    of 10^6 lists on this search (2D, one thread) took 1.62-1.67 s instead of 1.09-1.13 s,
    measured."""
    d = position.shape[1]
    listed = cell_items.shape[0] > 0
    stamped = stamp.shape[0] > 0
    for t in range(s0, s1):
        j = cell_items[t] if listed else t
        if j == i or (stamped and stamp[j] == i):
            continue
        dx = x0 - position[j, 0]
        dy = x1 - position[j, 1]
        d2 = dx * dx + dy * dy
        if d == 3:
            dz = x2 - position[j, 2]
            d2 += dz * dz
        if d2 > lim:
            continue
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
            continue
        for u in range(cnt if cnt < kk else kk - 1, p, -1):
            bd2[u] = bd2[u - 1]
            bslot[u] = bslot[u - 1]
        bd2[p] = d2
        bslot[p] = j
        if cnt < kk:
            cnt += 1
        if cnt == kk:
            lim = bd2[kk - 1] * (1.0 + 1e-14)
            bound = math.sqrt(bd2[kk - 1])
    return cnt, lim, bound


@nb.njit(cache=True, error_model="numpy")
def knn_range(i0, i1, kk, warm, position, ids, cell_start, cell_items, cell_key, table, origin,
              dims, inv_h, margin, shift, slop, out_slot, out_key, row0, stamp):
    """Top ``kk`` (by ``(distance, id)``) of the slots ``i0 <= i < i1``.

    Parameters
    ----------
    warm : (rows, m) int slots to start from, row ``i - row0`` for slot ``i`` (as
        ``out_slot``), or an empty (0, m) array: a cold search. A row must hold m >= kk
        distinct other agents, or a -1 (that row is searched cold). It may be the array
        ``out_slot`` itself (a row is read before it is written).
    position : (n, d) float, metres; ids : (n,) int, agent index used to break ties.
    cell_start, cell_items, cell_key, table, origin, dims, inv_h, margin : the grid (dense
        or sparse, see the module notes and ``bin_agents``); an empty ``cell_items``: cell
        ``c`` holds the slots ``cell_start[c] <= s < cell_start[c + 1]``.
    shift : (3,) float, m; slop : float, m. The grid may index other positions ``g`` of the
        same slots (e.g. those of an earlier step) provided ``|position_j - shift - g_j| <=
        slop`` for every slot: the query point is then ``position_i - shift`` and every bound
        is widened by ``slop``. Zeros when the grid indexes ``position`` itself.
    out_slot : (rows, kk) int, row ``i - row0`` receives slot ``i``'s neighbours.
    out_key : (rows, kk) float, their distances (m), or an empty (0, kk) array (not kept).
    row0 : int, first row (0 when the outputs cover every slot).
    stamp : (n,) int scratch of values that are no slot (e.g. -1), or an empty array. With
        it, a warm row's agents are put in the list first and marked ``stamp[j] = i``, and
        the cells skip them: no distance, no insertion for the agents most likely to stay
        (a rebuild of 10^6 lists: see ``build_lists``). Rows handled at the same time by
        other threads may overwrite a mark: the agent is then offered again and found in
        the list, as without marks.

    Returns
    -------
    float : sum of the K-th distances of the rows (m).

    On a sparse grid, once the blocks walked add up to more cells than are occupied (an
    isolated agent), the occupied cells are scanned instead: those within the bound given by
    the kk + 1 nearest of them.
    Every candidate is handled inline: numba would count references on every call that
    passes arrays, which costs more than the distance itself.
    """
    d = position.shape[1]
    bd2 = np.empty(kk)
    bslot = np.empty(kk, dtype=np.int64)
    no_stamp = stamp[:0]
    have_warm = warm.shape[0] > 0 and warm.shape[1] >= kk
    slack = (1.0 + PRUNE_SLACK) * inv_h
    sparse = table.shape[0] > 0
    mask = table.shape[0] - 1
    nocc = cell_key.shape[0]
    budget = nocc + 64.0
    total = 0.0
    for i in range(i0, i1):
        x0 = position[i, 0]
        x1 = position[i, 1]
        x2 = position[i, 2] if d == 3 else 0.0
        f0 = (x0 - shift[0] - origin[0]) * inv_h
        f1 = (x1 - shift[1] - origin[1]) * inv_h
        f2 = (x2 - shift[2] - origin[2]) * inv_h if d == 3 else 0.5
        # a warm row of kk distinct other agents bounds the K-th distance: candidates beyond
        # it cannot enter the list, and one block of cells covers the bound
        lim = math.inf
        cnt = 0
        seeded = False
        w = i - row0
        if have_warm:
            for t in range(warm.shape[1]):
                j = warm[w, t]
                if j < 0:
                    lim = math.inf
                    break
                dx = x0 - position[j, 0]
                dy = x1 - position[j, 1]
                d2 = dx * dx + dy * dy
                if d == 3:
                    dz = x2 - position[j, 2]
                    d2 += dz * dz
                lim = d2 if t == 0 else max(lim, d2)
            lim *= 1.0 + 1e-14
            seeded = lim < math.inf and stamp.shape[0] > 0
        bound = math.sqrt(lim)
        if seeded:
            # the warm row first (nearly in order: cheap insertions), then marked
            lim = math.inf
            cnt, lim, bound = _take(0, warm.shape[1], i, x0, x1, x2, position, ids, warm[w],
                                    kk, bd2, bslot, cnt, lim, bound, no_stamp)
            for t in range(warm.shape[1]):
                stamp[warm[w, t]] = i
        c0 = cell_coord(f0, dims[0])
        c1 = cell_coord(f1, dims[1])
        c2 = cell_coord(f2, dims[2])
        ring = -1 if lim < math.inf else 0
        walked = 0.0
        while True:
            if ring < 0:
                reach = (bound + slop) * slack + 2.0 * margin + 1e-300
                lo0 = cell_coord(f0 - reach, dims[0])
                hi0 = cell_coord(f0 + reach, dims[0])
                lo1 = cell_coord(f1 - reach, dims[1])
                hi1 = cell_coord(f1 + reach, dims[1])
                lo2 = cell_coord(f2 - reach, dims[2])
                hi2 = cell_coord(f2 + reach, dims[2])
            else:
                lo0 = max(c0 - ring, 0)
                hi0 = min(c0 + ring, dims[0] - 1)
                lo1 = max(c1 - ring, 0)
                hi1 = min(c1 + ring, dims[1] - 1)
                lo2 = max(c2 - ring, 0)
                hi2 = min(c2 + ring, dims[2] - 1)
            walked += (hi0 - lo0 + 1.0) * (hi1 - lo1 + 1.0) * (hi2 - lo2 + 1.0)
            if sparse and walked > budget:
                # more cells to walk than are occupied: scan the occupied ones instead
                gaps = np.empty(nocc)
                for o in range(nocc):
                    key = cell_key[o]
                    rest = key // dims[2]
                    g0 = cell_gap(rest // dims[1], f0)
                    g1 = cell_gap(rest % dims[1], f1)
                    g2 = cell_gap(key % dims[2], f2)
                    gaps[o] = g0 * g0 + g1 * g1 + g2 * g2
                first = -1.0
                if lim == math.inf:
                    # the kk + 1 nearest cells hold kk other agents at least: a bound
                    q = min(kk, nocc - 1)
                    first = np.partition(gaps.copy(), q)[q]
                    for o in range(nocc):
                        if gaps[o] <= first:
                            cnt, lim, bound = _take(cell_start[o], cell_start[o + 1], i, x0, x1,
                                                    x2, position, ids, cell_items, kk, bd2,
                                                    bslot, cnt, lim, bound, stamp)
                for o in range(nocc):
                    thr = (bound + slop) * slack + 2.0 * margin + 1e-300
                    if gaps[o] <= first or gaps[o] > thr * thr:
                        continue
                    cnt, lim, bound = _take(cell_start[o], cell_start[o + 1], i, x0, x1, x2,
                                            position, ids, cell_items, kk, bd2, bslot, cnt,
                                            lim, bound, stamp)
                break
            for q0 in range(lo0, hi0 + 1):
                g0 = cell_gap(q0, f0)
                e0 = abs(q0 - c0)
                for q1 in range(lo1, hi1 + 1):
                    g1 = cell_gap(q1, f1)
                    e1 = max(e0, abs(q1 - c1))
                    for q2 in range(lo2, hi2 + 1):
                        if ring > 0 and max(e1, abs(q2 - c2)) < ring:
                            continue
                        if lim < math.inf:
                            g2 = cell_gap(q2, f2)
                            thr = (bound + slop) * slack + 2.0 * margin + 1e-300
                            if g0 * g0 + g1 * g1 + g2 * g2 > thr * thr:
                                continue
                        c = (q0 * dims[1] + q1) * dims[2] + q2
                        if sparse:
                            h = hash_slot(c, mask)
                            while True:
                                o = table[h]
                                if o < 0 or cell_key[o] == c:
                                    break
                                h = (h + 1) & mask
                            if o < 0:
                                continue
                            c = o
                        cnt, lim, bound = _take(cell_start[c], cell_start[c + 1], i, x0, x1, x2,
                                                position, ids, cell_items, kk, bd2, bslot, cnt,
                                                lim, bound, stamp)
            if ring < 0:
                break
            # stop once every cell beyond the visited block is farther than the K-th
            gap = math.inf
            if c0 - ring > 0:
                gap = min(gap, f0 - (c0 - ring))
            if c0 + ring < dims[0] - 1:
                gap = min(gap, (c0 + ring + 1.0) - f0)
            if c1 - ring > 0:
                gap = min(gap, f1 - (c1 - ring))
            if c1 + ring < dims[1] - 1:
                gap = min(gap, (c1 + ring + 1.0) - f1)
            if c2 - ring > 0:
                gap = min(gap, f2 - (c2 - ring))
            if c2 + ring < dims[2] - 1:
                gap = min(gap, (c2 + ring + 1.0) - f2)
            if gap == math.inf:
                break
            if cnt == kk and gap - 2.0 * margin > (bound + slop) * slack:
                break
            ring += 1
        for t in range(kk):
            out_slot[w, t] = bslot[t] if t < cnt else -1
        if out_key.shape[0] > 0:
            for t in range(kk):
                out_key[w, t] = math.sqrt(bd2[t]) if t < cnt else math.inf
        total += math.sqrt(bd2[kk - 1]) if cnt == kk else 0.0
    return total


@nb.njit(cache=True, parallel=True, error_model="numpy")
def knn_all(position, ids, cell_start, cell_items, cell_key, table, origin, dims, inv_h, margin,
            kk, warm, out_slot, out_key, nchunk):
    """``knn_range`` over all slots, ``nchunk`` work units shared among the threads.

    Returns the sum over agents of the K-th distance (m), for choosing the next cell size.
    """
    n = position.shape[0]
    nchunk = max(min(n, nchunk), 1)
    per = (n + nchunk - 1) // nchunk
    kth = np.zeros(nchunk)
    for ch in nb.prange(nchunk):
        kth[ch] = knn_range(ch * per, min(n, (ch + 1) * per), kk, warm, position, ids,
                            cell_start, cell_items, cell_key, table, origin, dims, inv_h,
                            margin, np.zeros(3), 0.0, out_slot, out_key, 0,
                            np.empty(0, dtype=np.int64))
    return kth.sum()


def n_chunks(n: int) -> int:
    """Work units for ``n`` agents: many per thread, so that uneven cells balance out."""
    return max(min(n, 64 * nb.get_num_threads()), 1)


def n_threads() -> int:
    """numba's threads now (``kernel_threads`` may have lowered it)."""
    return int(nb.get_num_threads())
