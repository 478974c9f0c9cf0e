"""Numba kernel of the large engines' exact step, vectorised (see ``biosteer.simulate.large``).

``exact_step_inplace`` applies ``biosteer.geometry.exact_step`` to every slot in place, in the
same order of operations (results agree with it to round-off; the 3D frame is its quaternion,
see ``large_frame_kernels``). Each chunk of slots is stepped twice over: first every row whose
half turning angle is within ``SERIES_LIMIT`` (nearly all: a TVA step turns by at most mu dt),
with the half angle's sine and cosine from their Taylor series and the others left as they
are, in a loop without branches or calls that LLVM vectorises; then, only when the chunk has
any, the rows beyond the limit, with the library's sine and cosine. The first loop runs over
views of the chunk indexed from 0: over ``range(i0, i1)`` of the whole arrays numba's
wraparound of negative indices keeps LLVM from vectorising it, and so does a stride known only
at run time. 10^6 agents in the engine, two threads, alternated with the scalar loop that
took the library's branch per row: 2D 6.1-7.2 -> 2.1-2.3 ms a step, 3D 13.0-13.5 -> 5.9-6.2
ms, the same numbers bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from biosteer.neighbours.numba_cache import configure_cache
from biosteer.simulate.large_frame_kernels import (
    SERIES_LIMIT,
    half_angle,
    half_angle_series,
    normals_of,
    tangent_of,
    turned_of,
)

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _step_2d(p0, p1, x0, x1, u, length, sh, ch, half):
    """``exact_step`` of one planar agent (position, tangent; the normal is (-x1, x0)) at
    curvature ``u`` over ``length``, given the half angle's sine, cosine and sinc: the new
    position and tangent."""
    ls = length * half * ch
    lf = length * length * 0.5 * half * half
    c = 1.0 - 2.0 * sh * sh
    y0, y1 = -x1, x0
    s = u * ls
    return (p0 + (ls * x0 + (lf * u) * y0), p1 + (ls * x1 + (lf * u) * y1),
            c * x0 + s * y0, c * x1 + s * y1)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _step_3d(p0, p1, p2, w, x, y, z, u, v, length, ch, half):
    """``exact_step`` of one agent in space (position, frame quaternion) at curvatures
    ``(u, v)``: the new position and quaternion. The body turns by a about (0, -v, u) /
    |(u, v)|: the quaternion (cos a/2, 0, -v, u) sin(a/2) / |(u, v)|, and sin(a/2) /
    |(u, v)| = length half / 2."""
    ls = length * half * ch
    lf = length * length * 0.5 * half * half
    t0, t1, t2 = tangent_of(w, x, y, z)
    y0, y1, y2, z0, z1, z2 = normals_of(w, x, y, z)
    g = 0.5 * length * half
    nw, nx, ny, nz = turned_of(w, x, y, z, ch, -v * g, u * g)
    return (p0 + (ls * t0 + lf * (u * y0 + v * z0)), p1 + (ls * t1 + lf * (u * y1 + v * z1)),
            p2 + (ls * t2 + lf * (u * y2 + v * z2)), nw, nx, ny, nz)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _half(u, v, length, d):
    """Half the turning angle of curvatures (u[, v]) over ``length``."""
    return 0.5 * (math.sqrt(u * u + v * v) * length if d == 3 else u * length)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _row_2d(pos, fr, curv, i, length, fs):
    """Row ``i`` of the chunk's flat views (positions, frames ``fs`` numbers a row with the
    tangent first, curvatures) stepped by ``length`` from the series, or left as it is
    beyond ``SERIES_LIMIT``; returns 1 then, else 0."""
    u = curv[i]
    ha = _half(u, 0.0, length, 2)
    sh, ch, half = half_angle_series(ha)
    near = abs(ha) <= SERIES_LIMIT
    p0, p1, x0, x1 = pos[2 * i], pos[2 * i + 1], fr[fs * i], fr[fs * i + 1]
    q0, q1, n0, n1 = _step_2d(p0, p1, x0, x1, u, length, sh, ch, half)
    pos[2 * i] = q0 if near else p0
    pos[2 * i + 1] = q1 if near else p1
    fr[fs * i] = n0 if near else x0
    fr[fs * i + 1] = n1 if near else x1
    return 0 if near else 1


@nb.njit(cache=True, error_model="numpy", inline="always")
def _row_3d(pos, fr, curv, i, length):
    """``_row_2d`` in space: positions, quaternions, curvatures (2 a row)."""
    u = curv[2 * i]
    v = curv[2 * i + 1]
    ha = _half(u, v, length, 3)
    _, ch, half = half_angle_series(ha)
    near = abs(ha) <= SERIES_LIMIT
    p0, p1, p2 = pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]
    w, x, y, z = fr[4 * i], fr[4 * i + 1], fr[4 * i + 2], fr[4 * i + 3]
    q0, q1, q2, nw, nx, ny, nz = _step_3d(p0, p1, p2, w, x, y, z, u, v, length, ch, half)
    pos[3 * i] = q0 if near else p0
    pos[3 * i + 1] = q1 if near else p1
    pos[3 * i + 2] = q2 if near else p2
    fr[4 * i] = nw if near else w
    fr[4 * i + 1] = nx if near else x
    fr[4 * i + 2] = ny if near else y
    fr[4 * i + 3] = nz if near else z
    return 0 if near else 1


@nb.njit(cache=True, error_model="numpy", inline="always")
def _loop(pos, fr, curv, spd, length, dt, m, d, fs, beyond):
    """``_row_2d`` / ``_row_3d`` over the ``m`` rows of the views, each at ``spd[i] dt``
    (``spd`` (m,)) or all at ``length``; ``beyond[i]`` marks the rows left. ``d`` and ``fs``
    are constants where it is called: a stride known only at run time is not vectorised."""
    far = 0
    if spd.shape[0] == m:
        for i in range(m):
            f = (_row_2d(pos, fr, curv, i, spd[i] * dt, fs) if d == 2
                 else _row_3d(pos, fr, curv, i, spd[i] * dt))
            beyond[i] = f
            far += f
    else:
        for i in range(m):
            f = (_row_2d(pos, fr, curv, i, length, fs) if d == 2
                 else _row_3d(pos, fr, curv, i, length))
            beyond[i] = f
            far += f
    return far


@nb.njit(cache=True, error_model="numpy", inline="always")
def _near_rows(position, frame, speed, curvature, dt, i0, i1, beyond):
    """The rows ``i0 <= i < i1`` within the series' limit, stepped; returns how many are
    beyond it (left for ``_far_rows``, marked in ``beyond`` (i1 - i0,))."""
    n, d = position.shape
    # a frame row is (1, 2) (the tangent), (2, 2) (a 2D frame taken over with ``own``:
    # the normal row is not read) or (1, 4) (a quaternion)
    fs = frame.shape[1] * frame.shape[2]
    pos = position.reshape(-1)[d * i0:d * i1]
    fr = frame.reshape(-1)[fs * i0:fs * i1]
    curv = curvature.reshape(-1)[(d - 1) * i0:(d - 1) * i1]
    spd = speed[i0:i1] if speed.shape[0] == n else speed[:0]
    length = speed[0] * dt
    m = i1 - i0
    if d == 3:
        return _loop(pos, fr, curv, spd, length, dt, m, 3, 4, beyond)
    if fs == 2:
        return _loop(pos, fr, curv, spd, length, dt, m, 2, 2, beyond)
    return _loop(pos, fr, curv, spd, length, dt, m, 2, 4, beyond)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _far_rows(position, frame, speed, curvature, dt, i0, beyond):
    """The rows ``i0 + t`` marked ``beyond[t]``, past the series' limit, with the library's
    sine (half the smallest subnormal angle is 0: its sinc is 1, not 0 / 0). Reading the
    marks, not the curvatures again: with turning noise nearly every chunk has such a row
    (10^6 agents, 2D: 0.9 ms a step for a second pass over the curvatures)."""
    n, d = position.shape
    sp = 1 if speed.shape[0] == n else 0
    for t in range(beyond.shape[0]):
        if not beyond[t]:
            continue  # stepped by _near_rows
        i = i0 + t
        length = speed[i * sp] * dt
        u = curvature[i, 0]
        v = curvature[i, 1] if d == 3 else 0.0
        sh, ch, half = half_angle(_half(u, v, length, d))
        if d == 2:
            (position[i, 0], position[i, 1], frame[i, 0, 0], frame[i, 0, 1]) = _step_2d(
                position[i, 0], position[i, 1], frame[i, 0, 0], frame[i, 0, 1], u, length,
                sh, ch, half)
        else:
            (position[i, 0], position[i, 1], position[i, 2], frame[i, 0, 0], frame[i, 0, 1],
             frame[i, 0, 2], frame[i, 0, 3]) = _step_3d(
                position[i, 0], position[i, 1], position[i, 2], frame[i, 0, 0],
                frame[i, 0, 1], frame[i, 0, 2], frame[i, 0, 3], u, v, length, ch, half)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def exact_step_inplace(position, frame, speed, curvature, dt, nchunk):
    """``biosteer.geometry.exact_step`` for every slot, updating ``position`` and ``frame`` in
    place (``frame`` as ``tva_controls`` takes it: the tangent in 2D, the normal being
    (-x1, x0); the quaternion in 3D, turned by the body rotation's; ``speed`` (1,): one speed
    for all). ``cos a``, ``sinc a`` and ``(1 - cos a) / a^2`` come from the half angle's sine
    and cosine (``large_frame_kernels.half_angle``), equal to ``exact_step``'s values to
    round-off. All arrays C-contiguous.

    The strays from the rebuild positions are measured by ``tva_controls``, where every
    row's is computed anyway (here they read 8-12 B per agent more: a 2D step of 10^6 agents
    took 6.1 instead of 4.6 ns per agent, before the step was vectorised).
    """
    n = position.shape[0]
    nchunk = max(min(n, nchunk), 1)
    per = (n + nchunk - 1) // nchunk
    for chunk in nb.prange(nchunk):
        i0 = min(n, chunk * per)
        i1 = min(n, i0 + per)
        beyond = np.empty(i1 - i0, dtype=np.uint8)
        if _near_rows(position, frame, speed, curvature, dt, i0, i1, beyond):
            _far_rows(position, frame, speed, curvature, dt, i0, beyond)
