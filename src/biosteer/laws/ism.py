"""The inertial spin model, ISM (Cavagna et al., J. Stat. Phys. 158, 601, 2015; Attanasi et al.,
Nature Physics 10, 691, 2014), in the natural frame of biosteer's agents.

In the ISM a bird's heading does not align with its neighbours' directly: the social force
builds up a spin (an internal angular momentum), and the spin turns the heading:

    dv_i/dt = (1/chi) s_i x v_i,
    ds_i/dt = v_i x (J/v0^2) sum_{j in N_i} v_j - (eta/chi) s_i + noise,

with ``N_i`` the K nearest other agents (topological, ties by index, as TVA's). Since ``s_i``
stays perpendicular to ``v_i`` and the natural (Bishop) frame has no twist, the spin's two
transverse components in that frame, ``w_i = (s_i . z_i, -s_i . y_i)`` (one component in 2D),
obey the plain linear equation

    dw_i/dt = J (x_N . y_i, x_N . z_i) K_i - gamma w_i + xi_i,    gamma = eta / chi,

where ``K_i x_N`` is the sum of the neighbours' headings, and the heading turns at
``(nu_i u_i, nu_i v_i) = w_i / chi``. In 2D that is ``chi theta_i'' + eta theta_i' =
J sum_j sin(theta_j - theta_i)``: a damped wave equation on the K-NN graph.

The spin ``w`` (``(n, d - 1)``, rad/s times ``chi``) is the law state. Over each step of ``dt``
the neighbour force is held (zero-order hold, as every control in biosteer) and the spin
equation is integrated exactly; the curvature held over the step is the step's mean turning
rate, so the heading follows the held-force solution exactly. Noise (``temperature`` T > 0)
is a Gaussian impulse of variance ``2 eta T dt`` per component at the start of each step,
``biosteer.laws.keyed_normals``' normals of ``(seed, ISM_NOISE_STREAM, step)`` (a pure
function of the law state).

Damping regimes: a single agent whose K neighbours hold still is a damped oscillator,
``chi phi'' + eta phi' + J K phi = 0``, with damping ratio ``zeta = eta / (2 sqrt(chi J K))``:
``zeta < 1`` under-damped (turns travel as waves: on a chain, at ``sqrt(J / chi)`` hops per
second, the largest group velocity of the lattice wave equation), ``zeta > 1`` over-damped. In
the over-damped limit ``chi -> 0`` at fixed ``eta`` the spin relaxes at once and the law
reduces to the first-order topological alignment law ``theta_i' = (J / eta) sum_{j in N_i}
sin(theta_j - theta_i)`` (the continuous-time Vicsek / Kuramoto form), which is TVA's
``mu sin(theta_N - theta_i)`` with ``mu = J K |m_i| / eta``, ``m_i`` the mean of the
neighbours' unit headings; for K = 1 (``|m_i| = 1``) exactly TVA with ``mu = J / eta``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from biosteer.geometry.state import AgentState
from biosteer.laws.base import (
    Controls,
    Diagnostic,
    DiagnosticSpec,
    LawWithMemory,
    declared_diagnostics,
)
from biosteer.laws.keyed_normals import standard_normals
from biosteer.neighbours.knn import check_k, knn
from biosteer.units import DIMENSIONLESS, FREQUENCY, Dimension

FloatArray = NDArray[np.float64]

COUPLING = Dimension(0, -2, "spin coupling")
"""Units of J and T: 1/s^2 (with chi dimensionless)."""

ISM_NOISE_STREAM = 5
"""Generator stream of the spin noise (3 is the turning noise, 1 and 2 the initial state)."""


@dataclass(frozen=True)
class ISMParams:
    """Parameters of the inertial spin model.

    Attributes
    ----------
    k : int, topological neighbours K >= 1 (n_c in the ISM papers).
    coupling : float, J > 0, 1/s^2 per neighbour: the social force on the spin.
    inertia : float, chi > 0, dimensionless: the spin is chi times the turning rate.
    friction : float, eta >= 0, 1/s (times chi): the spin decays at ``eta / chi``.
    temperature : float, T >= 0, 1/s^2: spin noise of intensity ``2 eta T``.
    seed : int, seed of the spin noise.
    """

    k: int = field(default=3, metadata={"doc": "topological neighbours K"})
    coupling: float = field(default=1.0, metadata={"unit": COUPLING,
                                                   "doc": "J, 1/s^2 per neighbour"})
    inertia: float = field(default=1.0, metadata={"unit": DIMENSIONLESS,
                                                  "doc": "chi, dimensionless"})
    friction: float = field(default=0.5, metadata={"unit": FREQUENCY, "doc": "eta, 1/s"})
    temperature: float = field(default=0.0, metadata={"unit": COUPLING,
                                                      "doc": "spin noise T, 1/s^2"})
    seed: int = field(default=0, metadata={"doc": "seed of the spin noise"})

    def __post_init__(self) -> None:
        if not isinstance(self.k, int | np.integer) or isinstance(self.k, bool) or self.k < 1:
            raise ValueError(f"k: must be a whole number >= 1, got {self.k!r}")
        for name, least, strict in (("coupling", 0.0, True), ("inertia", 0.0, True),
                                    ("friction", 0.0, False), ("temperature", 0.0, False)):
            value = getattr(self, name)
            ok = isinstance(value, int | float) and not isinstance(value, bool) and \
                math.isfinite(value) and (value > least if strict else value >= least)
            if not ok:
                raise ValueError(f"{name}: must be a finite number {'>' if strict else '>='} "
                                 f"{least:g}, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed: must be a whole number >= 0, got {self.seed!r}")

    def check_run(self, n_agents: int, duration: float, count_name: str = "n_agents") -> None:
        """K must be at most ``n_agents - 1`` (``ValueError`` starting with ``k``)."""
        if self.k > n_agents - 1:
            raise ValueError(f"k: must be between 1 and {count_name} - 1 = {n_agents - 1}, "
                             f"got {self.k}")

    @property
    def damping_ratio(self) -> float:
        """``zeta = eta / (2 sqrt(chi J K))``: < 1 under-damped, > 1 over-damped."""
        return self.friction / (2.0 * math.sqrt(self.inertia * self.coupling * self.k))

    @property
    def regime(self) -> str:
        """``"under-damped"``, ``"critical"`` or ``"over-damped"`` (by ``damping_ratio``)."""
        zeta = self.damping_ratio
        return "under-damped" if zeta < 1 - 1e-9 else (
            "over-damped" if zeta > 1 + 1e-9 else "critical")

    @property
    def chain_speed(self) -> float:
        """Hops per second of an under-damped turn on a chain: ``sqrt(J / chi)``."""
        return math.sqrt(self.coupling / self.inertia)

    @property
    def overdamped_gain(self) -> float:
        """``J / eta`` (1/s): the gain of the first-order law the over-damped limit gives."""
        return self.coupling / self.friction if self.friction > 0 else math.inf


class ISMState(NamedTuple):
    """Law state of the ISM: ``spin`` (n, d - 1), chi times rad/s, in each agent's natural
    frame; ``dt`` (s), the control period the engine holds each step over."""

    spin: FloatArray
    dt: float


ISM_DIAGNOSTICS: tuple[DiagnosticSpec, ...] = (
    DiagnosticSpec("spin", ("agent", "spin_axis"), "float64", "1/s",
                   "spin w_i in the natural frame (chi x turning rate)"),
    DiagnosticSpec("neighbours", ("agent", "k"), "int64", long_name="neighbours N_i"),
    DiagnosticSpec("contrast", ("agent",), "float64", long_name="Theta_i = 1 - x_i . x_N"),
    DiagnosticSpec("flock_contrast", (), "float64", long_name="Theta(t) = sum_i Theta_i"),
)
"""What the ISM returns in ``Controls.diagnostics`` (``spin_axis``: d - 1 entries)."""


def ism_diagnostics(spin: Any, neighbours: Any, theta: Any, flock: float
                    ) -> dict[str, Diagnostic]:
    """The ISM's diagnostics (``ISM_DIAGNOSTICS``, in agent order) from their values."""
    return declared_diagnostics(ISM_DIAGNOSTICS, {
        "spin": spin, "neighbours": neighbours, "contrast": theta, "flock_contrast": flock})


def _phi(x: FloatArray) -> FloatArray:
    """``(1 - e^-x) / x``, 1 at 0."""
    small = np.abs(x) < 1e-6
    safe = np.where(small, 1.0, x)
    return np.where(small, 1.0 - x / 2.0, -np.expm1(-safe) / safe)


def _psi(x: FloatArray) -> FloatArray:
    """``(x - 1 + e^-x) / x^2``, 1/2 at 0."""
    small = np.abs(x) < 1e-4
    safe = np.where(small, 1.0, x)
    return np.where(small, 0.5 - x / 6.0, (safe + np.expm1(-safe)) / safe**2)


def spin_step(spin: FloatArray, force: FloatArray, gamma: float, dt: float
              ) -> tuple[FloatArray, FloatArray]:
    """Exact step of ``w' = f - gamma w`` with ``f`` held over ``dt``.

    Returns ``(w(dt), mean of w over [0, dt])``, both shaped like ``spin``.
    """
    x = np.asarray(gamma * dt, dtype=float)
    new = spin * np.exp(-x) + force * dt * _phi(x)
    mean = spin * _phi(x) + force * dt * _psi(x)
    return new, mean


class InertialSpinLaw(LawWithMemory):
    """The ISM as a ``StatefulLaw`` (see the module docstring); built by ``make_ism``."""

    def __init__(self, params: ISMParams) -> None:
        self.params = params

    def init(self, state: AgentState, dt: float) -> ISMState:
        """Zero spin: the flock starts turning only when its neighbours pull."""
        return ISMState(np.zeros((state.n, state.dim - 1)), float(dt))

    def step(self, law_state: ISMState, state: AgentState) -> tuple[ISMState, Controls]:
        """Hold the neighbour force over the step, integrate the spin, turn at its mean."""
        p, n = self.params, state.n
        check_k(p.k, n)
        index, _ = knn(state.position, p.k)
        tangent = state.tangent
        total = tangent[index].sum(axis=1)                       # (n, d): sum_j x_j
        force = p.coupling * np.einsum("ijk,ik->ij", state.frame[:, 1:], total)
        spin = law_state.spin
        dt = law_state.dt
        if p.temperature > 0 and dt > 0:
            kicks = standard_normals(p.seed, ISM_NOISE_STREAM, round(state.time / dt), spin.shape)
            spin = spin + math.sqrt(2 * p.friction * p.temperature * dt) * kicks
        gamma = p.friction / p.inertia
        new, mean = spin_step(spin, force, gamma, dt)
        curvature = mean / (p.inertia * state.speed[:, None])
        norm = np.linalg.norm(total, axis=1)
        x_n = total / np.where(norm > 0, norm, 1.0)[:, None]
        theta = 1.0 - np.einsum("ij,ij->i", tangent, x_n)
        diagnostics = ism_diagnostics(spin, index.astype(np.int64), theta, float(theta.sum()))
        return ISMState(new, dt), Controls(curvature, diagnostics)


def make_ism(params: ISMParams) -> InertialSpinLaw:
    """The inertial spin model with ``params``, a ``StatefulLaw``."""
    return InertialSpinLaw(params)
