"""Numba kernels of the large-flock TVA engine: neighbours + TVA law, then the exact step.

Imported lazily by ``biosteer.simulate.large``. All arrays are in the engine's slot order
(cell order); ``ids`` maps a slot to its agent index, which breaks distance ties. The law and
the step repeat, per agent, the formulas of ``biosteer.laws.tva`` and
``biosteer.geometry.exact_step`` in the same order of operations, so results agree with the
array engine to round-off.
"""

from __future__ import annotations

import math

import numpy as np

from biosteer.neighbours.grid_kernels import knn_range
from biosteer.neighbours.numba_cache import configure_cache

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)

#: per-chunk sums returned by ``tva_controls``: contrast, K-th distance, fallbacks, tangent
N_SUMS = 6


@nb.njit(cache=True)
def _mean_velocity(i, width, slots, frame, speed, v):
    """``v`` (d,) = mean of ``nu_j x_j`` over ``slots[i, :width]``; returns (norm, scale)."""
    d = v.shape[0]
    for a in range(d):
        v[a] = 0.0
    scale = 0.0
    for t in range(width):
        j = slots[i, t]
        for a in range(d):
            v[a] += speed[j] * frame[j, 0, a]
        scale += speed[j]
    sq = 0.0
    for a in range(d):
        v[a] = v[a] / width
        sq += v[a] * v[a]
    return math.sqrt(sq), scale / width


@nb.njit(cache=True, parallel=True)
def tva_controls(position, frame, speed, ids, nbr, warm, k, mu, tol, cell_start, cell_items,
                 origin, dims, inv_h, margin, given_extra, curvature, keep, theta, fallback,
                 defined, extra, nchunk):
    """Neighbour search and the TVA law (Algorithm 1) for every slot.

    Parameters
    ----------
    position : (n, d) float, m; frame : (n, d, d) float, rows x, y[, z]; speed : (n,), m/s.
    ids : (n,) int agent indices; nbr : (n, k) int slots, written (the K nearest).
    warm : nbr itself (last step's neighbours, a bound) or an empty (0, k) array (cold).
    k : int, K; mu : float, 1/s; tol : float, Algorithm 1's relative tolerance.
    cell_start, cell_items, origin, dims, inv_h, margin : the grid.
    given_extra : (n,) int or empty: when given, ``nbr`` already holds the K nearest (from a
        KD-tree) and ``given_extra`` the (K+1)-th, and the grid is not searched.
    curvature : (n, d - 1) float, 1/m, written.
    keep : bool, also write the per-agent diagnostics ``theta`` (n,) (contrast),
        ``fallback`` (n,), ``defined`` (n,) and ``extra`` (n,) (the (K+1)-th slot or -1).
    nchunk : int, work units.

    Returns
    -------
    (nchunk, N_SUMS) float : per chunk: sum of Theta_i, sum of K-th distances, number of
    fallbacks, sum of the tangents (d columns).
    """
    n, d = position.shape
    nchunk = max(min(n, nchunk), 1)
    per = (n + nchunk - 1) // nchunk
    sums = np.zeros((nchunk, N_SUMS))
    can_widen = k + 1 <= n - 1
    search = given_extra.shape[0] != n
    for ch in nb.prange(nchunk):
        i0 = ch * per
        i1 = min(n, i0 + per)
        if search:
            sums[ch, 1] = knn_range(i0, i1, k, warm, position, ids, cell_start, cell_items,
                                    origin, dims, inv_h, margin, nbr, np.empty((0, k)), 0)
        v = np.empty(d)
        wide = np.empty((1, k + 1), dtype=nbr.dtype)
        no_key = np.empty((0, k + 1))
        empty = np.empty((0, k + 1), dtype=nbr.dtype)
        for i in range(i0, i1):
            norm, scale = _mean_velocity(i, k, nbr, frame, speed, v)
            fell_back = norm <= tol * scale
            slot_extra = -1
            if fell_back and can_widen:
                if search:
                    knn_range(i, i + 1, k + 1, empty, position, ids, cell_start, cell_items,
                              origin, dims, inv_h, margin, wide, no_key, i)
                else:
                    for t in range(k):
                        wide[0, t] = nbr[i, t]
                    wide[0, k] = given_extra[i]
                norm, scale = _mean_velocity(0, k + 1, wide, frame, speed, v)
                slot_extra = wide[0, k]
            ok = norm > tol * scale
            dot = 0.0
            for a in range(d):
                v[a] = v[a] / norm if ok else 0.0
                dot += frame[i, 0, a] * v[a]
            for b in range(d - 1):
                tr = 0.0
                for a in range(d):
                    tr += frame[i, 1 + b, a] * v[a]
                curvature[i, b] = mu * tr / speed[i]
            contrast = 1.0 - dot
            sums[ch, 0] += contrast
            sums[ch, 2] += 1.0 if fell_back else 0.0
            for a in range(d):
                sums[ch, 3 + a] += frame[i, 0, a]
            if keep:
                theta[i] = contrast
                fallback[i] = fell_back
                defined[i] = ok
                extra[i] = slot_extra
    return sums


@nb.njit(cache=True)
def _sinc(a):
    return math.sin(a) / a if a != 0.0 else 1.0


@nb.njit(cache=True, parallel=True)
def exact_step_inplace(position, frame, speed, curvature, dt):
    """``biosteer.geometry.exact_step`` for every slot, updating ``position`` and ``frame``."""
    n, d = position.shape
    for i in nb.prange(n):
        length = speed[i] * dt
        u = curvature[i, 0]
        v = curvature[i, 1] if d == 3 else 0.0
        a = math.sqrt(u * u + v * v) * length if d == 3 else u * length
        c = math.cos(a)
        ls = length * _sinc(a)
        half = _sinc(0.5 * a)
        lf = length * length * 0.5 * half * half
        if d == 2:
            x0, x1 = frame[i, 0, 0], frame[i, 0, 1]
            y0, y1 = frame[i, 1, 0], frame[i, 1, 1]
            position[i, 0] += ls * x0 + (lf * u) * y0
            position[i, 1] += ls * x1 + (lf * u) * y1
            s = u * ls
            frame[i, 0, 0] = c * x0 + s * y0
            frame[i, 0, 1] = c * x1 + s * y1
            frame[i, 1, 0] = -s * x0 + c * y0
            frame[i, 1, 1] = -s * x1 + c * y1
        else:
            m00, m01, m02 = c, u * ls, v * ls
            m10, m11, m12 = -u * ls, 1.0 - u * u * lf, -u * v * lf
            m20, m21, m22 = -v * ls, -u * v * lf, 1.0 - v * v * lf
            for a_ in range(3):
                x = frame[i, 0, a_]
                y = frame[i, 1, a_]
                z = frame[i, 2, a_]
                position[i, a_] += ls * x + lf * (u * y + v * z)
                frame[i, 0, a_] = m00 * x + m01 * y + m02 * z
                frame[i, 1, a_] = m10 * x + m11 * y + m12 * z
                frame[i, 2, a_] = m20 * x + m21 * y + m22 * z
