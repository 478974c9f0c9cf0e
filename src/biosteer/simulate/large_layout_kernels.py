"""Numba kernels that lay out the large engine's state: the re-sort into cell order, the
gather of agent-order rows into slot order, the rebuild positions about the flock's centre.

Imported lazily by ``biosteer.simulate.large_engine`` (moved here from
``biosteer.simulate.large_kernels``, which keeps the neighbours, the law and the step).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from biosteer.neighbours.numba_cache import configure_cache

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)

#: the farthest a re-sort may move a row for ``permute_rows_near`` (its scratch: a few
#: times this many rows per thread)
NEAR_REACH = 2**16


@nb.njit(cache=True, error_model="numpy")
def permute_rows(rows, order, visited):
    """Row ``s`` of ``rows`` (n, w) becomes old row ``order[s]``, in place, cycle by cycle:
    no second copy of the array (``visited`` (n,) bool is scratch)."""
    n, w = rows.shape
    visited[:] = False
    held = np.empty(w, dtype=rows.dtype)
    for start in range(n):
        if visited[start]:
            continue
        held[:] = rows[start]
        s = start
        while True:
            visited[s] = True
            src = order[s]
            if src == start:
                rows[s, :] = held
                break
            rows[s, :] = rows[src, :]
            s = src


@nb.njit(cache=True, parallel=True, error_model="numpy")
def reach_of(order):
    """``max |order[s] - s|``: how far the permutation moves a row."""
    n = order.shape[0]
    nchunk = max(min(n, 64), 1)
    per = (n + nchunk - 1) // nchunk
    far = np.zeros(nchunk, dtype=np.int64)
    for c in nb.prange(nchunk):
        for s in range(c * per, min(n, (c + 1) * per)):
            far[c] = max(far[c], abs(np.int64(order[s]) - s))
    return far.max()


@nb.njit(cache=True, parallel=True, error_model="numpy")
def permute_rows_near(rows, order, reach, halo, ring):
    """``permute_rows`` for an ``order`` that moves no row more than ``reach`` slots (a
    re-sort after a few steps: agents that changed cells shift the slots after them by a
    few, ~2,000 for 10^6 agents in 2D), in one pass per chunk and in parallel. Each chunk
    first copies the ``reach`` rows on either side of it into ``halo`` (c, 2 reach, w), the
    rows it may read from its neighbours' ranges; then it walks its rows in order, keeping
    each old row in ``ring`` (c, b, w) (b > reach, a power of two) before it is
    overwritten, where the later rows that want it find it."""
    n, w = rows.shape
    nchunk = halo.shape[0]
    per = (n + nchunk - 1) // nchunk
    mask = ring.shape[1] - 1
    for c in nb.prange(nchunk):
        c0 = c * per
        c1 = min(n, c0 + per)
        for u in range(2 * reach):
            r = c0 - reach + u if u < reach else c1 + u - reach
            if 0 <= r < n:
                for t in range(w):
                    halo[c, u, t] = rows[r, t]
    for c in nb.prange(nchunk):
        c0 = c * per
        c1 = min(n, c0 + per)
        for s in range(c0, c1):
            r = np.int64(order[s])
            slot = s & mask
            for t in range(w):
                ring[c, slot, t] = rows[s, t]
            if r < c0:
                for t in range(w):
                    rows[s, t] = halo[c, r - c0 + reach, t]
            elif r >= c1:
                for t in range(w):
                    rows[s, t] = halo[c, reach + r - c1, t]
            elif r < s:
                for t in range(w):
                    rows[s, t] = ring[c, r & mask, t]
            else:
                for t in range(w):
                    rows[s, t] = rows[r, t]


@nb.njit(cache=True, parallel=True, error_model="numpy")
def centred(position, centre, out):
    """``out = position - centre``, subtracted in float64 and stored in ``out``'s dtype
    (float32: no float64 temporary of the whole flock)."""
    n, d = position.shape
    for i in nb.prange(n):
        for a in range(d):
            out[i, a] = position[i, a] - centre[a]


@nb.njit(cache=True, parallel=True, error_model="numpy")
def permute_columns(rows, order, scratch):
    """``permute_rows`` one column at a time through ``scratch`` (n,) (of ``rows``' dtype):
    the same result, but the reads are independent, so both threads and the memory system
    work in parallel (the cycle walk is one chain of dependent cache misses)."""
    n, w = rows.shape
    for c in range(w):
        for s in nb.prange(n):
            scratch[s] = rows[order[s], c]
        for s in nb.prange(n):
            rows[s, c] = scratch[s]


def permute_near(rows: Any, order: Any, reach: int, chunks: int,
                 scratch: Any = None) -> None:
    """``permute_rows_near`` on ``chunks`` work units, with its halo and window (a few rows
    either side of each unit's range, and a window behind it) taken from ``scratch(dtype,
    count)`` (default: new memory)."""
    w = rows.shape[1]
    window = 1 << max(int(reach).bit_length(), 1)
    count = chunks * (2 * reach + window) * w
    flat = np.empty(count, rows.dtype) if scratch is None else scratch(rows.dtype, count)
    cut = chunks * 2 * reach * w
    permute_rows_near(rows, order, reach, flat[:cut].reshape(chunks, 2 * reach, w),
                      flat[cut:].reshape(chunks, window, w))


def resort(tables: Any, order: Any, spares: Any, renumber: Any = None) -> None:
    """Permute every (n, w) array of ``tables`` in place so that row ``s`` holds old row
    ``order[s]`` (skipped, as any table, when it has not n rows), then call ``renumber``
    with an (n,) scratch of ``order``'s dtype (the lists' slots to renumber, see
    ``large_list_kernels.renumber``). ``spares``: arrays whose contents may be destroyed;
    their memory is the scratch, when big enough (no 13 B per agent on top of a huge
    flock). Wide rows (the lists) move in one parallel pass when ``order`` moves none
    farther than ``NEAR_REACH`` slots (``permute_rows_near``; a rebuild's re-sort of 10^6
    clustered agents on two threads: 2D 48-50 -> 29-30 ms, 3D 100-101 -> 47-52 ms), else by
    the cycle walk (the first sort, from agent order)."""
    n = order.shape[0]

    def scratch(dtype: Any, count: int = n) -> Any:
        size = count * np.dtype(dtype).itemsize
        for spare in spares:
            if spare.shape[0] == n and spare.nbytes >= size:
                return spare.reshape(-1).view(np.uint8)[:size].view(dtype)
        return np.empty(count, dtype=dtype)

    reach = None
    for rows in tables:
        if rows.shape[0] != n:
            continue
        # narrow rows: a column at a time, in parallel (one column of scratch); wide rows
        # (the lists): one pass, or the cycle walk, which reads each row once
        if rows.shape[1] * rows.itemsize <= 32:
            permute_columns(rows, order, scratch(rows.dtype))
            continue
        if reach is None:
            reach = int(reach_of(order))
        if reach <= NEAR_REACH:
            # in a spare's memory (3D clusters: ~8 MB for 10^6 agents)
            permute_near(rows, order, reach, max(min(nb.get_num_threads(), n), 1), scratch)
        else:
            permute_rows(rows, order, scratch(np.bool_))
    if renumber is not None:
        renumber(scratch(order.dtype))
