"""Exact zero-order-hold step of the natural Frenet frame equations.

With speed ``nu`` and natural curvatures ``(u, v)`` held constant over a step of length ``dt``,
the motion is the group exponential: on SE(2) a circular arc, on SE(3) a circular arc in the
plane of ``x`` and the curvature vector ``u y + v z``, the frame rotating about
``Omega = nu (u z - v y)`` (no twist about ``x``). With arc length ``L = nu dt``,
``kappa = sqrt(u^2 + v^2)`` and turning angle ``a = kappa L``::

    r+ = r + L sinc(a) x + L^2 f(a) (u y + v z),        f(a) = (1 - cos a) / a^2
    [x+, y+, z+]^T = A [x, y, z]^T,
    A = [[ cos a,      u L sinc a,        v L sinc a      ],
         [-u L sinc a, 1 - u^2 L^2 f(a), -u v L^2 f(a)    ],
         [-v L sinc a, -u v L^2 f(a),     1 - v^2 L^2 f(a)]]

``sinc`` and ``f`` are evaluated in forms that stay accurate as ``a -> 0``, so straight motion is
exact too. ``A`` is orthogonal to round-off, and frames stay orthonormal to ~1e-13 after 1e5
steps without re-normalisation. The planar case is the upper-left 2x2 block with ``v = 0``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def _sinc(a: FloatArray) -> FloatArray:
    # numpy's sinc is the normalised sin(pi x)/(pi x)
    return np.sinc(a / np.pi)


def exact_step(
    position: FloatArray,
    frame: FloatArray,
    speed: FloatArray,
    curvature: FloatArray,
    dt: float,
) -> tuple[FloatArray, FloatArray]:
    """Advance every agent by one exact step of constant speed and curvature.

    Parameters
    ----------
    position : (n, d) float, metres, world frame.
    frame : (n, d, d) float, rows ``x, y[, z]``.
    speed : (n,) float, m/s, held over the step.
    curvature : (n, d - 1) float, 1/m: ``u`` in 2D, ``(u, v)`` in 3D, held over the step.
    dt : float, seconds.

    Returns
    -------
    position, frame : the new arrays (inputs are not modified).

    >>> from biosteer.geometry import frames_from_headings
    >>> p, f = exact_step(np.zeros((1, 2)), frames_from_headings(np.zeros(1)),
    ...                   np.array([1.0]), np.array([[np.pi / 2]]), 1.0)
    >>> np.round(p, 12)   # quarter circle of radius 2/pi
    array([[0.63661977, 0.63661977]])
    """
    n, d = position.shape
    length = np.asarray(speed, dtype=float) * dt
    u = curvature[:, 0]
    if d == 2:
        a = u * length
        c = np.cos(a)
        ls = length * _sinc(a)
        lf = length * length * 0.5 * _sinc(0.5 * a) ** 2
        x, y = frame[:, 0], frame[:, 1]
        new_position = position + ls[:, None] * x + (lf * u)[:, None] * y
        s = u * ls
        new_frame = np.empty_like(frame)
        new_frame[:, 0] = c[:, None] * x + s[:, None] * y
        new_frame[:, 1] = -s[:, None] * x + c[:, None] * y
        return new_position, new_frame
    if d != 3:
        raise ValueError(f"position: dimension must be 2 or 3, got {d}")
    v = curvature[:, 1]
    a = np.sqrt(u * u + v * v) * length
    c = np.cos(a)
    ls = length * _sinc(a)
    lf = length * length * 0.5 * _sinc(0.5 * a) ** 2
    x, y, z = frame[:, 0], frame[:, 1], frame[:, 2]
    new_position = position + ls[:, None] * x + lf[:, None] * (u[:, None] * y + v[:, None] * z)
    a_mat = np.empty((n, 3, 3))
    a_mat[:, 0, 0] = c
    a_mat[:, 0, 1] = u * ls
    a_mat[:, 0, 2] = v * ls
    a_mat[:, 1, 0] = -u * ls
    a_mat[:, 1, 1] = 1.0 - u * u * lf
    a_mat[:, 1, 2] = -u * v * lf
    a_mat[:, 2, 0] = -v * ls
    a_mat[:, 2, 1] = -u * v * lf
    a_mat[:, 2, 2] = 1.0 - v * v * lf
    return new_position, a_mat @ frame
