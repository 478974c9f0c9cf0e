"""Numba kernel of a flock's bounding box, in one parallel pass.

numpy's ``position.min(axis=0)`` on an (n, 2) or (n, 3) array walks it with a stride and
takes ~20 ms per million agents (a rebuild of the large engine asked for four: ~80 ms of
~370); this kernel reads the array once, on every thread. Imported lazily, as the grid's
other kernels.
"""

from __future__ import annotations

import math

import numpy as np

from biosteer.neighbours.numba_cache import configure_cache

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def bounding_box(position, nchunk):
    """(2, d) float: per axis, the smallest and the largest coordinate of ``position``
    (n >= 1, d), as ``min(axis=0)`` and ``max(axis=0)`` give them (an axis with a NaN is
    NaN in both rows). ``nchunk``: work units."""
    n, d = position.shape
    nchunk = max(min(n, nchunk), 1)
    per = (n + nchunk - 1) // nchunk
    part = np.empty((nchunk, 3, d))
    for ch in nb.prange(nchunk):
        i0 = ch * per
        i1 = min(n, i0 + per)
        for a in range(d):
            lo = math.inf
            hi = -math.inf
            nan = 0.0
            for i in range(i0, i1):
                v = position[i, a]
                lo = min(lo, v)
                hi = max(hi, v)
                nan += 1.0 if v != v else 0.0
            part[ch, 0, a] = lo
            part[ch, 1, a] = hi
            part[ch, 2, a] = nan
    box = np.empty((2, d))
    for a in range(d):
        lo = math.inf
        hi = -math.inf
        nan = 0.0
        for ch in range(nchunk):
            lo = min(lo, part[ch, 0, a])
            hi = max(hi, part[ch, 1, a])
            nan += part[ch, 2, a]
        box[0, a] = lo if nan == 0.0 else math.nan
        box[1, a] = hi if nan == 0.0 else math.nan
    return box
