"""The reduced MMC dynamics on the shape space ``(rho, gamma)`` and integrators for it.

``rho' = gamma``, ``gamma' = (1/rho - mu)(delta^2 - gamma^2)`` (SPEC section 2). It is a
Poisson system ``[rho', gamma'] = c(rho) J grad E`` with ``J = [[0, -1], [1, 0]]``,
``E = rho^2 (delta^2 - gamma^2) exp(-2 mu rho)`` and ``c(rho) = exp(2 mu rho) / (2 rho^2)``.

Everything is integrated in the scaled variables ``x = mu rho``, ``y = gamma / delta``,
``s = mu delta t``, in which ``x' = y``, ``y' = (1/x - 1)(1 - y^2)`` and
``E = (delta / mu)^2 A(x) B(y)`` with ``A(x) = x^2 exp(-2x)``, ``B(y) = (1 - y)(1 + y)``: no
units, values of order one, and ``B`` without cancellation near ``|y| = 1``.

Methods (one signature, ``integrate_reduced``):

``"discrete-gradient"`` (default)
    ``z' - z = h cbar J gradbar E(z, z')`` with the symmetrised Itoh-Abe discrete gradient
    ``gradbar = ((B + B')/2 (A' - A)/(x' - x), (A + A')/2 (B' - B)/(y' - y))`` (exact for the
    product ``A B``: ``gradbar . (z' - z) = E' - E``) and ``cbar = 1 / (A + A')``, the mean-value
    form of ``c = 1/(2A)``. ``J`` is skew, so ``E' = E`` exactly for any positive ``cbar``; the
    step is symmetric, hence second order. Written out::

        x' = x + h (y + y') / 2
        y' = y + h (B(y) + B(y')) / 2 * tanh(df / 2) / (x' - x),  df = log A(x') - log A(x)

    (``tanh(df/2)/(x' - x) -> 1/x - 1`` as ``x' -> x``; evaluated without cancellation). The
    implicit step is solved by simplified Newton iteration from an explicit-midpoint guess
    until the last update moves the scaled state by at most ``tol`` (default 1e-14); the
    iteration contracts by ``O(h^2)`` per pass, so the remaining solve error is far below
    ``tol``. Not converging in ``max_iter`` iterations raises ``ReducedDynamicsError``.

    Measured drift ``max |E - E_0| / E_0`` after 1e5 steps at the paper's dt = 0.04 s
    (``benchmarks/mmc_energy.py``): ~1e-14 on a typical orbit, 1e-13 to 2e-12 on orbits that
    pass within a few centimetres of collision, where ``|y| -> 1`` magnifies the round-off of
    the stored ``y`` in ``B(y)``: round-off, not truncation, in every case.
``"rk4"``
    classical fourth-order Runge-Kutta with the same step.
``"rk45"``
    ``scipy.integrate.solve_ivp(method="RK45")`` (adaptive Dormand-Prince) with ``rtol``,
    ``atol`` (on the scaled variables) and dense output at the same times.

Edges of the domain (documented results, never NaN): ``rho0 <= 0`` or ``|gamma0| > delta`` is
an error. ``gamma0 = +delta`` (``E = 0``) is a straight-line separation (``rho = rho0 + delta t``),
``gamma0 = -delta`` a straight-line approach that raises ``ReducedDynamicsError`` when rho would
reach 0 (collision). ``delta = 0`` is the rigid translation ``rho = rho0``, ``gamma = 0``.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

METHODS = ("discrete-gradient", "rk4", "rk45")

__all__ = [
    "METHODS",
    "ReducedDynamicsError",
    "ReducedTrajectory",
    "dg_step_scaled",
    "integrate_reduced",
    "integrate_scaled",
    "poisson_factor",
    "reduced_rhs",
    "scaled_energy",
]


class ReducedDynamicsError(ValueError):
    """The reduced dynamics left their domain (collision) or a solve failed to converge."""


@dataclass(frozen=True)
class ReducedTrajectory:
    """A solution of the reduced dynamics sampled every ``dt``.

    Attributes
    ----------
    time : (steps + 1,) float, s, from 0.
    rho : (steps + 1,) float, m. gamma : (steps + 1,) float, m/s.
    energy : (steps + 1,) float, m^4 s^-2, E at each sample.
    relative_drift : (steps + 1,) float, ``(E_k - E_0) / E_0`` computed in the scaled form
        (zeros when ``E_0 = 0``).
    delta : float, m/s. mu : float, 1/m. method : str.
    evaluations : int, right-hand-side evaluations (RK), or Newton passes plus 2 per step for
        the explicit-midpoint predictor (DG).
    iterations : (steps,) int, fixed-point iterations per step (DG only, else empty).
    wall_time : float, s, time spent integrating.
    """

    time: FloatArray
    rho: FloatArray
    gamma: FloatArray
    energy: FloatArray
    relative_drift: FloatArray
    delta: float
    mu: float
    method: str
    evaluations: int
    iterations: IntArray
    wall_time: float

    @property
    def max_relative_drift(self) -> float:
        """``max_k |E_k - E_0| / E_0`` (0 when ``E_0 = 0``)."""
        return float(np.max(np.abs(self.relative_drift)))


def scaled_energy(x: FloatArray, y: FloatArray) -> FloatArray:
    """``A(x) B(y) = x^2 exp(-2x) (1 - y)(1 + y)``, E in units of ``(delta / mu)^2``."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return x * x * np.exp(-2.0 * x) * ((1.0 - y) * (1.0 + y))


def reduced_rhs(
    rho: FloatArray, gamma: FloatArray, delta: float, mu: float
) -> tuple[FloatArray, FloatArray]:
    """``(rho', gamma') = (gamma, (1/rho - mu)(delta - gamma)(delta + gamma))``, m/s and m/s^2.

    Arrays broadcast; ``rho`` must be > 0.
    """
    rho = np.asarray(rho, dtype=np.float64)
    gamma = np.asarray(gamma, dtype=np.float64)
    return gamma, (1.0 / rho - mu) * ((delta - gamma) * (delta + gamma))


def poisson_factor(rho: FloatArray, mu: float) -> FloatArray:
    """``c(rho) = exp(2 mu rho) / (2 rho^2)``, m^-2: the factor in ``[rho', gamma'] =
    c(rho) J grad E`` (Poisson structure of the reduced dynamics)."""
    rho = np.asarray(rho, dtype=np.float64)
    return np.exp(2.0 * mu * rho) / (2.0 * rho * rho)


def _b(y: float) -> float:
    return (1.0 - y) * (1.0 + y)


def _tanh_ratio(x: float, x_new: float) -> float:
    """``tanh(df/2) / (x_new - x)`` with ``df = 2 log(x_new/x) - 2 (x_new - x)``, stably."""
    d = x_new - x
    if d == 0.0:
        return 1.0 / x - 1.0
    w = d / x
    half_df_over_d = math.log1p(w) / d - 1.0  # (df / 2) / d; log1p(w)/d -> 1/x as d -> 0
    z = half_df_over_d * d
    ratio = math.tanh(z) / z if z != 0.0 else 1.0
    return ratio * half_df_over_d


_COLLISION = ("rho reached 0: the agents collide (gamma near -delta lies outside the domain "
              "of attraction)")


def dg_step_scaled(
    x: float, y: float, h: float, tol: float = 1e-14, max_iter: int = 60
) -> tuple[float, float, int]:
    """One discrete-gradient step of the scaled reduced dynamics (see the module docstring).

    Parameters
    ----------
    x, y : scaled state ``mu rho`` (> 0) and ``gamma / delta`` (in [-1, 1]).
    h : scaled step ``mu delta dt``.
    tol : stop when a Newton update moves ``(x', y')`` by at most ``tol * max(1, |x'|)``.
    max_iter : iterations allowed before ``ReducedDynamicsError``.

    Returns
    -------
    x_new, y_new, iterations.
    """
    # explicit-midpoint predictor (local error O(h^3)), then simplified Newton on
    # F(x', y') = (x' - x - h (y + y')/2, y' - y - h Bbar T(x, x')) with dT/dx' taken from
    # T ~ 1/x_mid - 1; the approximate Jacobian keeps the contraction at O(h^2).
    bx = _b(y)
    xm = x + 0.5 * h * y
    if xm <= 0.0:
        xm = x
    ym = y + 0.5 * h * (1.0 / x - 1.0) * bx
    x_new = x + h * ym
    y_new = y + h * (1.0 / xm - 1.0) * _b(ym)
    for it in range(1, max_iter + 1):
        if not x_new > 0.0:
            raise ReducedDynamicsError(_COLLISION)
        t = _tanh_ratio(x, x_new)
        b_bar = 0.5 * (bx + _b(y_new))
        f1 = x_new - x - 0.5 * h * (y + y_new)
        f2 = y_new - y - h * b_bar * t
        x_mid = 0.5 * (x + x_new)
        a21 = h * b_bar / (2.0 * x_mid * x_mid)
        a22 = 1.0 + h * y_new * t
        det = a22 + 0.5 * h * a21
        dx = (a22 * f1 + 0.5 * h * f2) / det
        dy = (f2 - a21 * f1) / det
        x_new -= dx
        y_new -= dy
        if max(abs(dx) / max(1.0, abs(x_new)), abs(dy)) <= tol and x_new > 0.0:
            return x_new, y_new, it
    raise ReducedDynamicsError(
        f"discrete-gradient solve did not converge to tol = {tol:g} in {max_iter} iterations "
        f"(scaled step h = {h:g}, x = {x:.6g}, y = {y:.6g}); reduce dt"
    )


def _f(x: float, y: float) -> tuple[float, float]:
    return y, (1.0 / x - 1.0) * _b(y)


def _rk4_step(x: float, y: float, h: float) -> tuple[float, float]:
    k1x, k1y = _f(x, y)
    k2x, k2y = _f(x + 0.5 * h * k1x, y + 0.5 * h * k1y)
    k3x, k3y = _f(x + 0.5 * h * k2x, y + 0.5 * h * k2y)
    k4x, k4y = _f(x + h * k3x, y + h * k3y)
    return (
        x + h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x),
        y + h / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y),
    )


def _check_inputs(rho0: float, gamma0: float, delta: float, mu: float, dt: float,
                  steps: int, method: str) -> None:
    if method not in METHODS:
        raise ValueError(f"method: must be one of {', '.join(METHODS)}, got {method!r}")
    if not (math.isfinite(mu) and mu > 0):
        raise ValueError(f"mu: must be a finite number > 0 (1/m), got {mu!r}")
    if not (math.isfinite(delta) and delta >= 0):
        raise ValueError(f"delta: must be a finite number >= 0 (m/s), got {delta!r}")
    if not (math.isfinite(rho0) and rho0 > 0):
        raise ValueError(
            f"rho0: must be > 0 (m); rho = 0 means collocated agents, got {rho0!r}"
        )
    if not (math.isfinite(gamma0) and abs(gamma0) <= delta):
        raise ValueError(
            f"gamma0: must satisfy |gamma0| <= delta = {delta!r} (gamma^2 + lambda^2 = "
            f"delta^2), got {gamma0!r}"
        )
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be > 0 (s), got {dt!r}")
    if not (isinstance(steps, int | np.integer) and steps >= 1):
        raise ValueError(f"steps: must be a whole number >= 1, got {steps!r}")


def integrate_scaled(
    x0: float, y0: float, h: float, steps: int, method: str = "discrete-gradient", *,
    tol: float = 1e-14, max_iter: int = 60, rtol: float = 1e-10, atol: float = 1e-12,
) -> tuple[FloatArray, FloatArray, int, IntArray]:
    """Integrate the scaled system; returns ``x (steps+1,), y (steps+1,), evaluations,
    iterations``. Arguments as in ``integrate_reduced`` (``h`` is the scaled step)."""
    x = np.empty(steps + 1)
    y = np.empty(steps + 1)
    x[0], y[0] = x0, y0
    iterations = np.zeros(0, dtype=np.int64)
    if method == "discrete-gradient":
        iterations = np.empty(steps, dtype=np.int64)
        xi, yi = float(x0), float(y0)
        for k in range(steps):
            xi, yi, iterations[k] = dg_step_scaled(xi, yi, h, tol, max_iter)
            x[k + 1], y[k + 1] = xi, yi
        return x, y, int(iterations.sum()) + 2 * steps, iterations
    if method == "rk4":
        xi, yi = float(x0), float(y0)
        for k in range(steps):
            xi, yi = _rk4_step(xi, yi, h)
            if not xi > 0.0:
                raise ReducedDynamicsError(_COLLISION)
            x[k + 1], y[k + 1] = xi, yi
        return x, y, 4 * steps, iterations
    from scipy.integrate import solve_ivp

    def rhs(_s: float, z: FloatArray) -> list[float]:
        return [z[1], (1.0 / z[0] - 1.0) * (1.0 - z[1]) * (1.0 + z[1])]

    def collision(_s: float, z: FloatArray) -> float:
        return float(z[0]) - 1e-9 * x0

    collision.terminal = True  # type: ignore[attr-defined]
    grid = np.arange(steps + 1) * h
    sol = solve_ivp(rhs, (0.0, grid[-1]), [x0, y0], method="RK45", t_eval=grid,
                    rtol=rtol, atol=atol, events=collision)
    if sol.status == 1 or sol.y.shape[1] != steps + 1:
        raise ReducedDynamicsError(_COLLISION)
    if sol.status != 0:
        raise ReducedDynamicsError(f"RK45 failed: {sol.message}")
    return sol.y[0].copy(), sol.y[1].copy(), int(sol.nfev), iterations


def integrate_reduced(
    rho0: float,
    gamma0: float,
    delta: float,
    mu: float,
    dt: float,
    steps: int,
    method: str = "discrete-gradient",
    *,
    tol: float = 1e-14,
    max_iter: int = 60,
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> ReducedTrajectory:
    """Integrate the reduced MMC dynamics from ``(rho0, gamma0)`` for ``steps`` steps of ``dt``.

    Parameters
    ----------
    rho0 : float, m, > 0. gamma0 : float, m/s, ``|gamma0| <= delta``.
    delta : float, m/s, ``|g|`` (conserved). mu : float, 1/m.
    dt : float, s, step (DG, RK4) or output spacing (RK45). steps : int.
    method : ``"discrete-gradient"``, ``"rk4"`` or ``"rk45"`` (module docstring).
    tol, max_iter : the DG solve's tolerance on the scaled state and iteration limit.
    rtol, atol : RK45's tolerances (on the scaled variables).

    Returns
    -------
    ReducedTrajectory.

    >>> tr = integrate_reduced(1.5, 0.1, 0.4, 1.0, 0.04, 1000)
    >>> bool(tr.max_relative_drift < 1e-13)
    True
    """
    _check_inputs(rho0, gamma0, delta, mu, dt, steps, method)
    start = _time.perf_counter()
    times: FloatArray = np.arange(steps + 1, dtype=np.float64) * dt
    if delta == 0.0:
        rho = np.full(steps + 1, float(rho0))
        gamma = np.zeros(steps + 1)
        zeros = np.zeros(steps + 1)
        return ReducedTrajectory(times, rho, gamma, zeros, zeros.copy(), 0.0, mu, method, 0,
                                 np.zeros(0, dtype=np.int64), _time.perf_counter() - start)
    x, y, evaluations, iterations = integrate_scaled(
        mu * rho0, gamma0 / delta, mu * delta * dt, steps, method,
        tol=tol, max_iter=max_iter, rtol=rtol, atol=atol,
    )
    wall = _time.perf_counter() - start
    e_scaled = scaled_energy(x, y)
    drift = (e_scaled - e_scaled[0]) / e_scaled[0] if e_scaled[0] > 0 else np.zeros_like(x)
    return ReducedTrajectory(
        time=times,
        rho=x / mu,
        gamma=y * delta,
        energy=(delta / mu) ** 2 * e_scaled,
        relative_drift=drift,
        delta=float(delta),
        mu=float(mu),
        method=method,
        evaluations=evaluations,
        iterations=iterations,
        wall_time=wall,
    )
