"""Numba kernels of the large engine's refresh (see ``biosteer.simulate.large_refresh``)."""

from __future__ import annotations

import math

import numpy as np

from biosteer.neighbours.grid_kernels import dist2
from biosteer.neighbours.numba_cache import configure_cache
from biosteer.simulate.large_list_kernels import DOWN32, decode, row_bounds, spill_row

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def shrink_bounds(position, ref, centre, shift, cut, lists, spill, spilled, rel, bound, kq,
                  apply, stale, nchunk):
    """The rows a refresh should search again, and (``apply``) every other row's bounds
    moved to the positions now.

    Every agent outside row ``i``'s list (its first ``tier``) was at least ``bound[i]`` from
    it at the rebuild positions ``centre + ref`` (see ``large_kernels.tva_controls``); each
    has strayed by at most ``cut`` (m: the others' bound ``dmax`` plus the rounding ``slop``)
    and ``i`` by ``delta_i``, so each is now at least ``bound[i] - delta_i - cut`` away:
    the bounds once ``position`` are the rebuild positions. A row is *stale* when the room
    this leaves it (from the distance of its entry ``kq - 1``, its (K+1)-th as last ranked,
    to its new ``bound[i, 1]``) is less than it has just lost (``delta_i + cut``): at the
    same pace it would run out before the next refresh. ``inf`` bounds (a list of everyone)
    stay.

    ``stale`` (n,) bool, written with ``apply`` (else may be empty). Returns the number of
    stale rows.
    """
    n, d = position.shape
    nchunk = max(min(n, nchunk), 1)
    per = (n + nchunk - 1) // nchunk
    count = np.zeros(nchunk, dtype=np.int64)
    for ch in nb.prange(nchunk):
        row = np.empty((1, kq), dtype=np.int64)
        for i in range(ch * per, min(n, (ch + 1) * per)):
            x0 = position[i, 0]
            x1 = position[i, 1]
            x2 = position[i, 2] if d == 3 else 0.0
            e0 = x0 - centre[0] - ref[i, 0] - shift[0]
            e1 = x1 - centre[1] - ref[i, 1] - shift[1]
            e2 = x2 - centre[2] - ref[i, 2] - shift[2] if d == 3 else 0.0
            less = (math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) + cut) * (1.0 + 1e-12)
            outer = bound[i, 1]
            old = False
            if outer != math.inf:
                decode(lists, spill, spilled, rel, i, row, 0)
                j = row[0, kq - 1]
                # outer - less - r < less: the room left is less than the room lost
                old = j < 0 or 0.5 * (outer - math.sqrt(dist2(position, j, x0, x1, x2))) < less
            if apply:
                for col in range(2):
                    b = bound[i, col]
                    if b != math.inf:
                        # float64, less its rounding, then rounded down to float32
                        moved = b - less - 1e-15 * (b + less)
                        bound[i, col] = moved * DOWN32 if moved > 0.0 else 0.0
                stale[i] = old
            count[ch] += 1 if old else 0
    return count.sum()


@nb.njit(cache=True, parallel=True, error_model="numpy")
def store_refreshed(rows, found, position, lists, spill, spilled, rel, span, tier, bound,
                    expire, nchunk):
    """``found[b]`` (the ``m`` nearest slots of slot ``rows[b]`` now, sorted by (distance,
    id)) as that slot's list and bounds, where it fits the row's form (a spilled row, slots,
    or offsets within ``span``; a row whose new offsets do not fit keeps its list and the
    bounds ``shrink_bounds`` gave it), and its promise ``expire`` cleared (it is ranked whole
    next). Returns the number of rows stored."""
    n = position.shape[0]
    m = lists.shape[1]
    count = rows.shape[0]
    everyone = m >= n - 1
    nchunk = max(min(count, nchunk), 1)
    per = (count + nchunk - 1) // nchunk
    stored = np.zeros(nchunk, dtype=np.int64)
    for ch in nb.prange(nchunk):
        for b in range(ch * per, min(count, (ch + 1) * per)):
            i = rows[b]
            q = spill_row(lists, spilled, rel, i)
            fits = q != -2
            if q == -1 and rel:
                for t in range(m):
                    fits &= abs(found[b, t] - i) <= span
            if not fits:
                continue
            for t in range(m):
                if q >= 0:
                    spill[q, t] = found[b, t]
                else:
                    lists[i, t] = found[b, t] - i if rel else found[b, t]
            row_bounds(position, found, b, i, m, tier, bound, everyone)
            if expire.shape[0] == n:
                expire[i] = 0.0
            stored[ch] += 1
    return stored.sum()
