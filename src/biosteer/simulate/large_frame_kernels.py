"""3D frames as unit quaternions, for the large-flock engines (see ``biosteer.simulate.large``).

A 3D frame (rows x, y, z: the tangent and the two normals, right-handed) is kept as the unit
quaternion ``(w, x, y, z)`` of the rotation whose columns are those rows: 32 B per agent
instead of 72. The rows are polynomials in the quaternion (no trigonometry), equal to the
frame's to round-off; ``exact_step``'s turn is a product with the quaternion of the body
rotation, normalised again after every step (see ``large_step_kernels.exact_step_inplace``).
Arrays are (n, 1, 4), so that the kernels index a 2D tangent row (n, 1, 2) and a quaternion
alike.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from biosteer.neighbours.numba_cache import configure_cache

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)

#: largest entry of ``|frame - frame(quaternion)|`` a 3D initial frame may have (frames
#: orthonormal to round-off are within 1e-15)
FRAME_TOLERANCE = 1e-9


#: |half turning angle| (rad) up to which ``half_angle`` sums Taylor series: their first
#: omitted terms, ``x^10 / 11!`` (sinc) and ``x^10 / 10!`` (cos), are below 3e-17 there,
#: a quarter of an ulp of 1 (a step of the TVA law turns by at most mu dt, 0.04 rad at the
#: paper's mu = 1/s and 25 Hz; turning noise past the limit takes the library's sine)
SERIES_LIMIT = 0.1


@nb.njit(cache=True, error_model="numpy", inline="always")
def half_angle_series(ha):
    """``half_angle`` from the Taylor polynomials (for ``|ha| <= SERIES_LIMIT``): no
    branch and no call, so that a loop of them is vectorised."""
    h2 = ha * ha
    sinc = 1.0 - h2 * (1.0 / 6.0) * (1.0 - h2 * (1.0 / 20.0) * (
        1.0 - h2 * (1.0 / 42.0) * (1.0 - h2 * (1.0 / 72.0))))
    ch = 1.0 - h2 * 0.5 * (1.0 - h2 * (1.0 / 12.0) * (
        1.0 - h2 * (1.0 / 30.0) * (1.0 - h2 * (1.0 / 56.0))))
    return ha * sinc, ch, sinc


@nb.njit(cache=True, error_model="numpy", inline="always")
def half_angle(ha):
    """``sin(ha)``, ``cos(ha)`` and ``sin(ha) / ha`` (1 at 0) of a half turning angle,
    to round-off: below ``SERIES_LIMIT`` from their Taylor polynomials (a step of 10^6
    agents spent 2-4 of its 8-11 ns per agent in the library's sine and cosine), else
    from the library."""
    if abs(ha) <= SERIES_LIMIT:
        return half_angle_series(ha)
    sh = math.sin(ha)
    return sh, math.cos(ha), sh / ha


@nb.njit(cache=True, inline="always")
def tangent_of(w, x, y, z):
    """Row x (the tangent) of the frame of the unit quaternion (w, x, y, z)."""
    return 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)


@nb.njit(cache=True, inline="always")
def normals_of(w, x, y, z):
    """Rows y and z (the two normals) of the frame of (w, x, y, z), six numbers."""
    return (2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x),
            2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


@nb.njit(cache=True, inline="always")
def turned_of(w, x, y, z, ch, py, pz):
    """(w, x, y, z) times ``(ch, 0, py, pz)`` (a turn about the body's x = 0 plane's
    axis), normalised again (first order: ``|q|^2 - 1`` is a few ulps): four numbers."""
    nw = w * ch - y * py - z * pz
    nx = x * ch + y * pz - z * py
    ny = y * ch + w * py - x * pz
    nz = z * ch + w * pz + x * py
    r = 1.5 - 0.5 * (nw * nw + nx * nx + ny * ny + nz * nz)
    return nw * r, nx * r, ny * r, nz * r


@nb.njit(cache=True, inline="always")
def tangent(quat, j):
    """Row x (the tangent) of slot ``j``'s frame."""
    return tangent_of(quat[j, 0, 0], quat[j, 0, 1], quat[j, 0, 2], quat[j, 0, 3])


@nb.njit(cache=True, inline="always")
def normals(quat, i):
    """Rows y and z (the two normals) of slot ``i``'s frame, six numbers."""
    return normals_of(quat[i, 0, 0], quat[i, 0, 1], quat[i, 0, 2], quat[i, 0, 3])


@nb.njit(cache=True, inline="always")
def write_frame(frame, s, out, a):
    """Slot ``s``'s whole frame (rows x, y[, z]) into ``out[a]``, (2, 2) or (3, 3): in 2D
    ``frame`` holds the tangent and the normal is ``(-x1, x0)``, in 3D the quaternion."""
    if out.shape[1] == 2:
        x0 = frame[s, 0, 0]
        x1 = frame[s, 0, 1]
        out[a, 0, 0] = x0
        out[a, 0, 1] = x1
        out[a, 1, 0] = -x1
        out[a, 1, 1] = x0
        return
    t0, t1, t2 = tangent(frame, s)
    y0, y1, y2, z0, z1, z2 = normals(frame, s)
    out[a, 0, 0], out[a, 0, 1], out[a, 0, 2] = t0, t1, t2
    out[a, 1, 0], out[a, 1, 1], out[a, 1, 2] = y0, y1, y2
    out[a, 2, 0], out[a, 2, 1], out[a, 2, 2] = z0, z1, z2


@nb.njit(cache=True, parallel=True, error_model="numpy")
def to_quaternions(frame, quat):
    """Quaternions (n, 1, 4) of the frames (n, 3, 3) (Shepperd's method, from the largest of
    the trace and the diagonal), written into ``quat``.

    Returns the largest entry of ``|frame(quat) - frame|``: round-off for right-handed
    orthonormal frames, order 1 (or inf) for anything else.
    """
    n = frame.shape[0]
    worst = 0.0
    for i in nb.prange(n):
        r00, r01, r02 = frame[i, 0, 0], frame[i, 0, 1], frame[i, 0, 2]
        r10, r11, r12 = frame[i, 1, 0], frame[i, 1, 1], frame[i, 1, 2]
        r20, r21, r22 = frame[i, 2, 0], frame[i, 2, 1], frame[i, 2, 2]
        trace = r00 + r11 + r22
        if trace > 0.0 and trace >= r00 and trace >= r11 and trace >= r22:
            s = 2.0 * math.sqrt(1.0 + trace)
            w, x, y, z = 0.25 * s, (r12 - r21) / s, (r20 - r02) / s, (r01 - r10) / s
        elif r00 >= r11 and r00 >= r22:
            s = 2.0 * math.sqrt(max(1.0 + r00 - r11 - r22, 1e-300))
            w, x, y, z = (r12 - r21) / s, 0.25 * s, (r10 + r01) / s, (r20 + r02) / s
        elif r11 >= r22:
            s = 2.0 * math.sqrt(max(1.0 + r11 - r00 - r22, 1e-300))
            w, x, y, z = (r20 - r02) / s, (r10 + r01) / s, 0.25 * s, (r21 + r12) / s
        else:
            s = 2.0 * math.sqrt(max(1.0 + r22 - r00 - r11, 1e-300))
            w, x, y, z = (r01 - r10) / s, (r20 + r02) / s, (r21 + r12) / s, 0.25 * s
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        quat[i, 0, 0], quat[i, 0, 1] = w / norm, x / norm
        quat[i, 0, 2], quat[i, 0, 3] = y / norm, z / norm
        t0, t1, t2 = tangent(quat, i)
        y0, y1, y2, z0, z1, z2 = normals(quat, i)
        err = max(abs(t0 - r00), abs(t1 - r01), abs(t2 - r02), abs(y0 - r10), abs(y1 - r11),
                  abs(y2 - r12), abs(z0 - r20), abs(z1 - r21), abs(z2 - r22))
        if err != err:  # NaN
            err = math.inf
        worst = max(worst, err)
    return worst


@nb.njit(cache=True, parallel=True, error_model="numpy")
def to_frames(frame, slots, out):
    """The whole frames (m, d, d) of the slots ``slots`` (m,), written into ``out``."""
    for a in nb.prange(slots.shape[0]):
        write_frame(frame, slots[a], out, a)


def quaternions(frame: Any) -> NDArray[np.float64]:
    """(n, 1, 4) unit quaternions of right-handed orthonormal frames (n, 3, 3); a frame
    farther than ``FRAME_TOLERANCE`` from a rotation is refused."""
    quat = np.empty((frame.shape[0], 1, 4))
    error = float(to_quaternions(np.ascontiguousarray(frame, dtype=np.float64), quat))
    if not error <= FRAME_TOLERANCE:
        raise ValueError(f"initial.frame: expected right-handed orthonormal frames (rows x, "
                         f"y, z), but one is {error:.3g} from the nearest rotation's rows "
                         f"(allowed {FRAME_TOLERANCE:g})")
    return quat


def whole_frames(frame: Any, dim: int, slots: Any = None) -> NDArray[np.float64]:
    """(m, d, d) whole frames of a large engine's kept ``frame``, of every slot or of the
    slots ``slots`` (integers, or a mask); called every step for informed agents, so only
    the slots asked for are touched."""
    if slots is None:
        chosen = np.arange(frame.shape[0])
    else:
        given = np.asarray(slots)
        chosen = np.flatnonzero(given) if given.dtype == np.bool_ else given.reshape(-1)
        chosen = chosen.astype(np.int64, copy=False)
    out = np.empty((chosen.shape[0], dim, dim))
    to_frames(frame, chosen, out)
    return out
