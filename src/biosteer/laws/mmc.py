"""Mutual Motion Camouflage, MMC (paper section 3, SPEC section 2).

Two planar agents, each pursuing the other, turn at one common rate ``u`` (rad/s), so agent
``i`` holds the natural curvature ``u_i = u / nu_i`` (symmetry ``u_1 nu_1 = u_2 nu_2 = u``).
With ``r = r_1 - r_2``, ``g = nu_1 x_1 - nu_2 x_2`` and ``h`` = ``g`` rotated by +90 degrees,
the shape variables are ``rho = |r|``, ``gamma = r.g / rho``, ``lambda = r.h / rho`` and
``delta = |g|`` (conserved while the speeds are constant); ``gamma^2 + lambda^2 = delta^2``.

- Pure law: ``u = -mu lambda``. It conserves
  ``E(rho, gamma) = rho^2 (delta^2 - gamma^2) exp(-2 mu rho) = rho^2 lambda^2 exp(-2 mu rho)``.
- Dissipative law: ``u = -mu lambda + k_d lambda gamma (E - E_d)``; along solutions
  ``E' = -2 k_d gamma^2 lambda^2 rho^2 exp(-2 mu rho) (E - E_d)``, so E returns to ``E_d``.

``E_d`` defaults to E at the initial state. The law itself stays a pure function of the state,
so that default is resolved once, explicitly, before the run: ``resolve_energy_target(params,
initial)`` returns the parameters with ``e_d`` filled in (the scenario layer calls it when it
builds the law; scripts call it themselves).

Documented results at the edge of the domain of attraction ``{rho > 0, |gamma| < delta,
(rho, gamma) != (1/mu, 0)}``, never NaN:

- collocated agents (``rho = 0``): the shape variables are undefined; the law raises
  ``ValueError``.
- ``gamma = +-delta`` (``lambda = 0``, ``E = 0``): ``u = 0`` and the dissipative term vanishes
  too; the pair moves in straight lines, apart (``+delta``) or towards collision (``-delta``).
- ``delta = 0`` (identical velocities): ``gamma = lambda = u = 0``, the pair translates rigidly.
- ``e_d`` above ``E_max = (delta / mu)^2 exp(-2)`` (the level of the equilibrium) is unreachable:
  the dissipative law then drives the pair towards the circling equilibrium ``(1/mu, 0)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from biosteer.geometry.state import AgentState
from biosteer.laws.base import Controls, DiagnosticSpec, Law, declared_diagnostics
from biosteer.units import DISSIPATION_GAIN, INVERSE_LENGTH, MMC_ENERGY

FloatArray = NDArray[np.float64]

__all__ = [
    "MMC_DIAGNOSTICS",
    "MMCParams",
    "ShapeVariables",
    "check_mmc_state",
    "dissipative_turn_rate",
    "energy",
    "energy_from_lambda",
    "make_mmc",
    "mmc_controls",
    "pure_turn_rate",
    "resolve_energy_target",
    "shape_variables",
]


@dataclass(frozen=True)
class MMCParams:
    """Parameters of the MMC law.

    Attributes
    ----------
    mu : float, 1/m, gain ``mu > 0`` (the paper: ``"0.001 /mm"`` = 1 /m); the circling
        equilibrium has ``rho = 1 / mu``.
    k_d : float, m^-6 s^3, dissipation gain ``>= 0``; 0 is the pure law (the paper's
        dissipative runs: ``"1e-15 mm^-6 s^3"`` = 1000 m^-6 s^3).
    e_d : float or None, m^4 s^-2, target level of E (``> 0``); None means "E at the initial
        state", filled in by ``resolve_energy_target`` before the run.
    """

    mu: float = field(default=1.0, metadata={"unit": INVERSE_LENGTH, "doc": "gain, 1/m"})
    k_d: float = field(
        default=0.0, metadata={"unit": DISSIPATION_GAIN, "doc": "dissipation gain, m^-6 s^3"}
    )
    e_d: float | None = field(
        default=None, metadata={"unit": MMC_ENERGY, "doc": "target E, m^4 s^-2 (default E_0)"}
    )

    def __post_init__(self) -> None:
        if not _is_real(self.mu) or not (math.isfinite(self.mu) and self.mu > 0):
            raise ValueError(f"mu: must be a finite number > 0 (1/m), got {self.mu!r}")
        if not _is_real(self.k_d) or not (math.isfinite(self.k_d) and self.k_d >= 0):
            raise ValueError(
                f"k_d: must be a finite number >= 0 (m^-6 s^3; 0 = pure law), got {self.k_d!r}"
            )
        if self.e_d is not None and (
            not _is_real(self.e_d) or not (math.isfinite(self.e_d) and self.e_d > 0)
        ):
            raise ValueError(
                "e_d: must be a finite number > 0 (m^4 s^-2; E = 0 is the edge of the domain "
                f"of attraction) or left out to use E at the initial state, got {self.e_d!r}"
            )

    @property
    def dissipative(self) -> bool:
        """Whether the dissipative term is on (``k_d > 0``)."""
        return self.k_d > 0


def _is_real(value: object) -> bool:
    return isinstance(value, int | float | np.floating | np.integer) and not isinstance(
        value, bool
    )


class ShapeVariables(NamedTuple):
    """Shape of a pair of planar agents; each field has the broadcast leading shape.

    rho : m, ``|r|``; gamma, lambda_, delta : m/s (``r.g / rho``, ``r.h / rho``, ``|g|``).
    """

    rho: FloatArray
    gamma: FloatArray
    lambda_: FloatArray
    delta: FloatArray


def shape_variables(position: FloatArray, velocity: FloatArray) -> ShapeVariables:
    """``(rho, gamma, lambda, delta)`` of two planar agents.

    Parameters
    ----------
    position : (..., 2, 2) float, m, rows ``r_1, r_2``.
    velocity : (..., 2, 2) float, m/s, rows ``nu_1 x_1, nu_2 x_2``.

    Returns
    -------
    ShapeVariables with arrays of shape ``(...)``. Where ``rho = 0`` (collocated agents)
    ``gamma`` and ``lambda_`` are undefined and returned as 0; callers that must refuse that
    case check ``rho`` (``check_mmc_state`` does).

    >>> sv = shape_variables(np.array([[1.0, 0.0], [-1.0, 0.0]]),
    ...                      np.array([[0.0, 1.0], [0.0, -1.0]]))
    >>> [float(v) for v in sv]
    [2.0, 0.0, -2.0, 2.0]
    """
    p = np.asarray(position, dtype=np.float64)
    v = np.asarray(velocity, dtype=np.float64)
    r = p[..., 0, :] - p[..., 1, :]
    g = v[..., 0, :] - v[..., 1, :]
    rho = np.hypot(r[..., 0], r[..., 1])
    delta = np.hypot(g[..., 0], g[..., 1])
    safe = np.where(rho > 0, rho, 1.0)
    r_dot_g = r[..., 0] * g[..., 0] + r[..., 1] * g[..., 1]
    # h = g rotated by +90 degrees = (-g_y, g_x)
    r_dot_h = -r[..., 0] * g[..., 1] + r[..., 1] * g[..., 0]
    gamma = np.where(rho > 0, r_dot_g / safe, 0.0)
    lam = np.where(rho > 0, r_dot_h / safe, 0.0)
    return ShapeVariables(rho, gamma, lam, delta)


def energy(
    rho: FloatArray, gamma: FloatArray, delta: FloatArray | float, mu: float
) -> FloatArray:
    """``E = rho^2 (delta^2 - gamma^2) exp(-2 mu rho)``, m^4 s^-2.

    ``delta^2 - gamma^2`` is evaluated as ``(delta - gamma)(delta + gamma)``, which keeps full
    relative accuracy as ``|gamma| -> delta`` (no cancellation). Arrays broadcast.
    """
    rho = np.asarray(rho, dtype=np.float64)
    gamma = np.asarray(gamma, dtype=np.float64)
    return rho * rho * ((delta - gamma) * (delta + gamma)) * np.exp(-2.0 * mu * rho)


def energy_from_lambda(rho: FloatArray, lambda_: FloatArray, mu: float) -> FloatArray:
    """``E = rho^2 lambda^2 exp(-2 mu rho)`` (m^4 s^-2), the same quantity from ``lambda``.

    Preferred for measured states: it needs no subtraction at all.
    """
    rho = np.asarray(rho, dtype=np.float64)
    lam = np.asarray(lambda_, dtype=np.float64)
    return (rho * lam) ** 2 * np.exp(-2.0 * mu * rho)


def pure_turn_rate(lambda_: FloatArray, mu: float) -> FloatArray:
    """The MMC law ``u = -mu lambda`` (rad/s), ``lambda_`` in m/s, ``mu`` in 1/m."""
    return -mu * np.asarray(lambda_, dtype=np.float64)


def dissipative_turn_rate(
    lambda_: FloatArray, gamma: FloatArray, e: FloatArray, params: MMCParams
) -> FloatArray:
    """``u = -mu lambda + k_d lambda gamma (E - E_d)`` (rad/s).

    Parameters
    ----------
    lambda_, gamma : m/s. e : m^4 s^-2, E of the current state.
    params : with ``e_d`` resolved when ``k_d > 0``.
    """
    u = pure_turn_rate(lambda_, params.mu)
    if not params.dissipative:
        return u
    if params.e_d is None:
        raise ValueError(_UNRESOLVED)
    return u + params.k_d * np.asarray(lambda_) * np.asarray(gamma) * (e - params.e_d)


_UNRESOLVED = (
    "e_d: unresolved (None means E at the initial state); call "
    "resolve_energy_target(params, initial_state) before building the dissipative law, "
    "or set e_d explicitly"
)


def check_mmc_state(state: AgentState) -> None:
    """Refuse states MMC is not defined for: not 2 agents, not planar, or collocated."""
    if state.dim != 2:
        raise ValueError(
            f"MMC is a planar law: got a {state.dim}D state; use dimension = 2"
        )
    if state.n != 2:
        raise ValueError(f"MMC couples exactly 2 agents, got n_agents = {state.n}")
    if np.array_equal(state.position[0], state.position[1]):
        raise ValueError(
            "MMC is undefined for collocated agents (rho = |r_1 - r_2| = 0): gamma and "
            "lambda have no direction; start the agents apart"
        )


def resolve_energy_target(params: MMCParams, initial: AgentState) -> MMCParams:
    """Fill in ``e_d`` (when None) with E at ``initial``, the paper's ``E_d = E(rho_0, gamma_0)``.

    Call this once when the run is set up; the returned parameters build a pure law. An
    explicit ``e_d`` is kept. Raises ``ValueError`` if the initial E is 0 to round-off
    (``E <= 1e-12 (delta / mu)^2``: ``gamma_0 = +-delta`` or ``delta = 0``), where no periodic
    orbit exists to return to.
    """
    if params.e_d is not None:
        return params
    check_mmc_state(initial)
    sv = shape_variables(initial.position, initial.velocity)
    e0 = float(energy_from_lambda(sv.rho, sv.lambda_, params.mu))
    # E in units of (delta / mu)^2 is at most exp(-2); below 1e-12 it is 0 up to round-off
    if not e0 > 1e-12 * (float(sv.delta) / params.mu) ** 2:
        raise ValueError(
            f"e_d: E at the initial state is 0 (E = {e0:.3g}: gamma_0 = +-delta or equal "
            "velocities), outside the domain of attraction; set e_d explicitly or change the "
            "initial state"
        )
    return replace(params, e_d=e0)


MMC_DIAGNOSTICS: tuple[DiagnosticSpec, ...] = (
    DiagnosticSpec("rho", (), "float64", "m", "rho = |r_1 - r_2|"),
    DiagnosticSpec("gamma", (), "float64", "m/s", "r.g / rho"),
    DiagnosticSpec("lambda", (), "float64", "m/s", "r.h / rho"),
    DiagnosticSpec("delta", (), "float64", "m/s", "|g|"),
    DiagnosticSpec("energy", (), "float64", "m^4 s^-2", "E = rho^2 lambda^2 exp(-2 mu rho)"),
    DiagnosticSpec("mmc_turn_rate", (), "float64", "rad/s", "common turning rate u = nu_i u_i"),
    DiagnosticSpec("energy_target", (), "float64", "m^4 s^-2", "E_d", optional=True),
)
"""What ``mmc_controls`` returns in ``Controls.diagnostics`` (``energy_target`` only when
``e_d`` is known)."""


def mmc_controls(state: AgentState, params: MMCParams) -> Controls:
    """Everything MMC computes for one step of a planar two-agent ``state`` (pure).

    Returns
    -------
    Controls with curvature (2, 1) ``u / nu_i`` (1/m) and scalar diagnostics ``rho`` (m),
    ``gamma``, ``lambda``, ``delta`` (m/s), ``energy`` (m^4 s^-2), ``mmc_turn_rate`` (the
    common ``u``, rad/s) and, when ``e_d`` is known, ``energy_target`` (m^4 s^-2).
    """
    check_mmc_state(state)
    sv = shape_variables(state.position, state.velocity)
    e = energy_from_lambda(sv.rho, sv.lambda_, params.mu)
    u = float(dissipative_turn_rate(sv.lambda_, sv.gamma, e, params))
    curvature = (u / state.speed)[:, None]
    values = {"rho": float(sv.rho), "gamma": float(sv.gamma), "lambda": float(sv.lambda_),
              "delta": float(sv.delta), "energy": float(e), "mmc_turn_rate": u}
    if params.e_d is not None:
        values["energy_target"] = float(params.e_d)
    return Controls(curvature, declared_diagnostics(MMC_DIAGNOSTICS, values))


def make_mmc(params: MMCParams) -> Law:
    """The MMC law (pure when ``k_d = 0``, dissipative otherwise) as ``state -> Controls``.

    The dissipative law needs ``e_d``: pass parameters from ``resolve_energy_target`` or set
    ``e_d``; otherwise this raises ``ValueError`` at once, not mid-run.

    >>> from biosteer.geometry import frames_from_headings
    >>> s = AgentState(np.array([[0.75, 0.0], [-0.75, 0.0]]),
    ...                frames_from_headings(np.array([np.pi / 2, -np.pi / 2])),
    ...                np.array([0.2, 0.2]))
    >>> c = make_mmc(MMCParams(mu=1.0))(s)
    >>> round(c.diagnostics["mmc_turn_rate"].values, 12)   # -mu lambda, lambda = -0.4 m/s
    0.4
    """
    if params.dissipative and params.e_d is None:
        raise ValueError(_UNRESOLVED)

    def law(state: AgentState) -> Controls:
        return mmc_controls(state, params)

    return law
