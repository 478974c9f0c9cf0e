"""Numba kernels of the large engine's candidate lists, stored as offsets (2 B an entry).

After the re-sort into cell order an agent's candidates lie a few thousand slots from its
own (10^6 agents, 2D, uniform: 5,174 at most, measured), so a list entry is kept as the
candidate's slot minus the row's slot, int16 (``rel``), instead of the slot, int32: 36 B per
agent less in 2D (m = 18), 44 B in 3D (m = 22). A row with an offset beyond ``span`` is
*spilled*: its first entry is 0 (no agent lists itself) and its slots are row ``q`` of
``spill`` (s, m) (slots, of the agent ids' dtype), where ``spilled`` (s,) (sorted) holds the
rows' slots. A row whose first entry is 0 and that is not spilled is *cold* (not known: only
between a re-sort that could not renumber it and the rebuild after it). With ``rel`` false the
entries are the slots themselves and nothing is spilled (the KD-tree mode, and flocks that
spill much).
"""

from __future__ import annotations

import math

import numpy as np

from biosteer.neighbours.grid_kernels import dist2, knn_range
from biosteer.neighbours.numba_cache import configure_cache

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)

#: work units of ``seed_limits`` (each holds one decoded row)
SEED_CHUNKS = 256
#: factor that makes float32 rounding (to nearest) of a non-negative bound land below it:
#: ``float32(x (1 - 2^-23)) <= x (1 - 2^-23)(1 + 2^-24) < x``
DOWN32 = 1.0 - 2.0**-23


@nb.njit(cache=True, error_model="numpy", inline="always")
def spill_row(lists, spilled, rel, i):
    """Where row ``i``'s slots are: -1 in ``lists``, ``q >= 0`` in ``spill[q]``, -2 cold."""
    if not rel or lists[i, 0] != 0:
        return -1
    q = np.searchsorted(spilled, i)
    if q < spilled.shape[0] and spilled[q] == i:
        return q
    return -2


@nb.njit(cache=True, error_model="numpy", inline="always")
def decode(lists, spill, spilled, rel, i, out, r):
    """The first ``out.shape[1]`` slots of row ``i`` into ``out[r]`` (-1s for a cold row,
    which ``knn_range`` then searches cold)."""
    q = spill_row(lists, spilled, rel, i)
    base = i if rel else 0
    for t in range(out.shape[1]):
        if q == -1:
            out[r, t] = lists[i, t] + base
        elif q >= 0:
            out[r, t] = spill[q, t]
        else:
            out[r, t] = -1


@nb.njit(cache=True, error_model="numpy", inline="always")
def encode(lists, rel, span, i, slots, r):
    """Store the slots ``slots[r]`` as row ``i``; False (the row marked for spilling, first
    entry 0) when an offset exceeds ``span``."""
    m = lists.shape[1]
    if not rel:
        for t in range(m):
            lists[i, t] = slots[r, t]
        return True
    for t in range(m):
        if abs(slots[r, t] - i) > span:
            lists[i, 0] = 0
            return False
    for t in range(m):
        lists[i, t] = slots[r, t] - i
    return True


@nb.njit(cache=True, error_model="numpy", inline="always")
def store_row(position, found, r, i, lists, rel, span, tier, bound, everyone):
    """Row ``r`` of ``found`` (the ``m`` nearest slots of slot ``i``, sorted) as ``i``'s list
    and ``bound[i]`` (see ``build_lists``); False when it is marked for spilling."""
    stored = encode(lists, rel, span, i, found, r)
    row_bounds(position, found, r, i, lists.shape[1], tier, bound, everyone)
    return stored


@nb.njit(cache=True, error_model="numpy", inline="always")
def row_bounds(position, found, r, i, m, tier, bound, everyone):
    """``bound[i]`` of the list ``found[r]`` (the ``m`` nearest of slot ``i``, sorted): the
    distances of its ``tier``-th and its m-th, rounded down (see ``build_lists``)."""
    d = position.shape[1]
    for col in range(2):
        j = found[r, tier - 1] if col == 0 else found[r, m - 1]
        d2 = 0.0
        for a in range(d):
            dx = position[i, a] - position[j, a]
            d2 += dx * dx
        last = col == 1 or tier == m
        # rounded down, so that a float32 ``bound`` still bounds (see ``DOWN32``)
        bound[i, col] = math.inf if everyone and last else math.sqrt(d2) * DOWN32


@nb.njit(cache=True, parallel=True, error_model="numpy")
def store_lists(rows, found, position, lists, rel, span, tier, bound, nchunk):
    """``found[b]`` (the ``m`` nearest slots of slot ``rows[b]``, sorted by (distance, id),
    e.g. from the KD-tree) as that slot's list and bounds, as ``build_lists`` stores its
    own; returns the number of rows marked for spilling."""
    n = position.shape[0]
    count = rows.shape[0]
    everyone = lists.shape[1] >= n - 1
    nchunk = max(min(count, nchunk), 1)
    per = (count + nchunk - 1) // nchunk
    marked = np.zeros(nchunk, dtype=np.int64)
    for ch in nb.prange(nchunk):
        for b in range(ch * per, min(count, (ch + 1) * per)):
            if not store_row(position, found, b, rows[b], lists, rel, span, tier, bound,
                              everyone):
                marked[ch] += 1
    return marked.sum()


@nb.njit(cache=True, parallel=True, error_model="numpy")
def seed_limits(rows, position, lists, spill, spilled, rel, out):
    """``out[b]``: the largest squared distance from slot ``rows[b]`` to the agents of its
    list (``m`` distinct others, so its ``m``-th nearest is no farther), widened by the
    relative 1e-14 that ``grid_kernels._take`` allows near ties; ``inf`` for a cold row."""
    count = rows.shape[0]
    nchunk = max(min(count, SEED_CHUNKS), 1)
    per = (count + nchunk - 1) // nchunk
    for ch in nb.prange(nchunk):
        row = np.empty((1, lists.shape[1]), dtype=np.int64)
        for b in range(ch * per, min(count, (ch + 1) * per)):
            i = rows[b]
            decode(lists, spill, spilled, rel, i, row, 0)
            x2 = position[i, 2] if position.shape[1] == 3 else 0.0
            far = 0.0
            for j in row[0]:
                if j < 0:
                    far = np.inf
                    break
                far = max(far, dist2(position, j, position[i, 0], position[i, 1], x2))
            out[b] = far * (1.0 + 1e-14)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def spill_lists(rows, position, ids, cell_start, cell_items, cell_key, table, origin, dims,
                inv_h, margin, spill):
    """The lists of the slots ``rows`` (s,) (those ``build_lists`` marked), searched cold
    on the grid, into ``spill`` (s, m)."""
    m = spill.shape[1]
    for q in nb.prange(rows.shape[0]):
        i = rows[q]
        found = np.empty((1, m), dtype=np.int64)
        cold = np.empty((0, m), dtype=np.int64)
        knn_range(i, i + 1, m, cold, position, ids, cell_start, cell_items, cell_key, table,
                  origin, dims, inv_h, margin, np.zeros(3), 0.0, found, np.empty((0, m)), i,
                  np.empty(0, dtype=np.int32))
        for t in range(m):
            spill[q, t] = found[0, t]


@nb.njit(cache=True, parallel=True, error_model="numpy")
def renumber(lists, order, inverse, rel, span, spill, spilled):
    """Slots in the lists renumbered after the permutation ``order`` of their rows (new s =
    old ``order[s]``; the rows of ``lists`` are permuted already, ``spill`` and ``spilled``
    not: their slots are renumbered here, and the caller re-sorts them by ``spilled``).
    ``inverse`` (n,) is scratch of ``order``'s dtype. An offset row whose new offsets exceed
    ``span`` is left cold."""
    n, m = lists.shape
    for s in nb.prange(n):
        inverse[order[s]] = s
    for q in nb.prange(spilled.shape[0]):
        spilled[q] = inverse[spilled[q]]
        for t in range(m):
            spill[q, t] = inverse[spill[q, t]]
    for s in nb.prange(n):
        if not rel:
            for t in range(m):
                lists[s, t] = inverse[lists[s, t]]
            continue
        if lists[s, 0] == 0:
            continue  # spilled (moved with its row) or cold
        src = order[s]
        fits = True
        for t in range(m):
            v = inverse[src + lists[s, t]] - s
            fits &= abs(v) <= span
            lists[s, t] = v
        if not fits:
            lists[s, 0] = 0
