"""Topological Velocity Alignment (paper section 4, SPEC section 3).

Each agent steers its heading towards ``x_N``, the direction of the mean velocity of its K
nearest neighbours: ``u_i = mu (x_N . y_i) / nu_i``, ``v_i = mu (x_N . z_i) / nu_i``. When that
mean velocity vanishes (below ``fallback_tol`` times the mean neighbour speed), Algorithm 1
uses the K + 1 nearest neighbours instead.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from biosteer.geometry.state import AgentState
from biosteer.laws.base import Controls, Diagnostic, DiagnosticSpec, Law, declared_diagnostics
from biosteer.neighbours.graph import communication_groups
from biosteer.neighbours.knn import check_k, knn
from biosteer.units import FREQUENCY, TIME

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class TVAParams:
    """Parameters of the TVA law.

    Attributes
    ----------
    k : int, neighbourhood size K >= 1.
    mu : float, gain, 1/s (the paper uses 1 Hz).
    k_schedule : ((time s, K), ...), optional: from each time on, K takes the new value
        (Experiment 3 switches 3 -> 1 at about 20 s). Times must increase.
    fallback_tol : float, ``|v_COM|`` below ``fallback_tol * mean neighbour speed`` counts as 0.
    """

    k: int = field(default=3, metadata={"doc": "neighbourhood size K"})
    mu: float = field(default=1.0, metadata={"unit": FREQUENCY, "doc": "gain, 1/s"})
    k_schedule: tuple[tuple[float, int], ...] = field(
        default=(), metadata={"unit_items": (TIME, None), "columns": ("time", "K"),
                              "example": [["20 s", 1]], "doc": "[[time, K], ...]"}
    )
    fallback_tol: float = field(default=1e-9, metadata={"doc": "relative tolerance of |v_COM|"})

    def __post_init__(self) -> None:
        if not isinstance(self.k, int | np.integer) or isinstance(self.k, bool) or self.k < 1:
            raise ValueError(f"k: must be a whole number >= 1, got {self.k!r}")
        if not self.mu > 0:
            raise ValueError(f"mu: must be > 0, got {self.mu!r}")
        times = [t for t, _ in self.k_schedule]
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ValueError("k_schedule: times must be strictly increasing")
        for _, k in self.k_schedule:
            if not isinstance(k, int | np.integer) or isinstance(k, bool) or k < 1:
                raise ValueError(f"k_schedule: every K must be a whole number >= 1, got {k!r}")
        if not self.fallback_tol >= 0:
            raise ValueError(f"fallback_tol: must be >= 0, got {self.fallback_tol!r}")

    def k_at(self, time: float) -> int:
        """K in force at ``time`` (s)."""
        k = self.k
        for start, value in self.k_schedule:
            if time >= start - 1e-9:
                k = int(value)
        return int(k)

    @property
    def k_max(self) -> int:
        """The largest K in force at any time (``k`` or a ``k_schedule`` entry)."""
        return max([self.k, *[int(k) for _, k in self.k_schedule]])

    def check_run(self, n_agents: int, duration: float, count_name: str = "n_agents") -> None:
        """Check K and the schedule against a run of ``n_agents`` agents lasting ``duration`` s.

        Raises ``ValueError`` with a message that starts with the offending field (``k`` or
        ``k_schedule``): every K must be at most ``n_agents - 1``, and a change at or after the
        end of the run would never take effect. ``count_name`` is what the run calls its
        number of agents (``n_robots`` in a lab file).
        """
        top = n_agents - 1
        if self.k > top:
            raise ValueError(f"k: must be between 1 and {count_name} - 1 = {top}, got {self.k}")
        for start, k in self.k_schedule:
            if k > top:
                raise ValueError(f"k_schedule: every K must be between 1 and {count_name} - 1 "
                                 f"= {top}, got {k} at {start:g} s")
            if start >= duration:
                raise ValueError(f"k_schedule: the change to K = {k} at {start:g} s is not "
                                 f"before the end of the run (duration = {duration:g} s)")


def neighbourhood_direction(
    velocity: FloatArray, index: IntArray, k: int, speed: FloatArray, tol: float
) -> tuple[FloatArray, NDArray[np.bool_], NDArray[np.bool_]]:
    """Algorithm 1: the unit direction ``x_N`` of each neighbourhood's mean velocity.

    Parameters
    ----------
    velocity : (n, d) float, m/s, ``nu_j x_j``.
    index : (n, k or k + 1) int, neighbours sorted by distance; a (k + 1)-th column, when
        present, is used where the K neighbours' mean velocity vanishes.
    k : int, K.
    speed : (n,) float, m/s.
    tol : float, relative tolerance for "vanishes".

    Returns
    -------
    x_n : (n, d) float, unit vectors; zero rows where even the K + 1 mean vanishes.
    fallback : (n,) bool, where the K + 1 neighbourhood was used.
    defined : (n,) bool, False where ``x_N`` is undefined (its row in ``x_n`` is zero).
    """
    v_k = velocity[index[:, :k]].mean(axis=1)
    scale = speed[index[:, :k]].mean(axis=1)
    norm = np.linalg.norm(v_k, axis=1)
    fallback = norm <= tol * scale
    v_com = v_k
    if np.any(fallback) and index.shape[1] > k:
        rows = np.nonzero(fallback)[0]
        v_com = v_k.copy()
        v_com[rows] = velocity[index[rows, : k + 1]].mean(axis=1)
        norm = norm.copy()
        norm[rows] = np.linalg.norm(v_com[rows], axis=1)
        scale = scale.copy()
        scale[rows] = speed[index[rows, : k + 1]].mean(axis=1)
    defined = norm > tol * scale
    safe = np.where(defined, norm, 1.0)
    x_n = np.where(defined[:, None], v_com / safe[:, None], 0.0)
    return x_n, fallback, defined


def tva_curvature(
    frame: FloatArray, speed: FloatArray, x_n: FloatArray, mu: float
) -> FloatArray:
    """The TVA law (eq. TVA_Rule), (n, d - 1) curvatures ``mu (x_N . y_i, x_N . z_i) / nu_i``."""
    transverse = np.einsum("ijk,ik->ij", frame[:, 1:], x_n)
    return mu * transverse / speed[:, None]


def contrast(tangent: FloatArray, x_n: FloatArray) -> FloatArray:
    """``Theta_i = 1 - x_i . x_N`` (paper eq. CoSt), shape (n,)."""
    return 1.0 - np.einsum("ij,ij->i", tangent, x_n)


TVA_DIAGNOSTICS: tuple[DiagnosticSpec, ...] = (
    DiagnosticSpec("neighbours", ("agent", "k"), "int64",
                   long_name="neighbours used (N_i), -1 = none"),
    DiagnosticSpec("fallback", ("agent",), "bool",
                   long_name="Algorithm 1 used the K+1 neighbourhood"),
    DiagnosticSpec("heading_defined", ("agent",), "bool",
                   long_name="x_N defined (non-zero mean velocity)"),
    DiagnosticSpec("contrast", ("agent",), "float64", long_name="Theta_i = 1 - x_i . x_N"),
    DiagnosticSpec("flock_contrast", (), "float64", long_name="Theta(t) = sum_i Theta_i"),
    DiagnosticSpec("group", ("agent",), "int64",
                   long_name="connected component of the symmetrised K-NN graph"),
    DiagnosticSpec("n_groups", (), "int64", long_name="number of groups"),
    DiagnosticSpec("k_used", (), "int64", long_name="neighbourhood size K in force"),
)
"""What ``tva_step_controls`` returns in ``Controls.diagnostics`` (``k`` has K_max + 1 entries)."""

def tva_step_controls(state: AgentState, params: TVAParams) -> Controls:
    """Everything TVA computes for one step of ``state`` (pure)."""
    n = state.n
    k = params.k_at(state.time)
    check_k(k, n)
    width = params.k_max + 1
    query = min(k + 1, n - 1)
    index, _ = knn(state.position, query)
    x_n, fallback, defined = neighbourhood_direction(
        state.velocity, index, k, state.speed, params.fallback_tol
    )
    curvature = tva_curvature(state.frame, state.speed, x_n, params.mu)
    used = np.full((n, width), -1, dtype=np.int64)
    used[:, :k] = index[:, :k]
    if query > k:
        used[fallback, k] = index[fallback, k]
    theta = contrast(state.tangent, x_n)
    group = communication_groups(used)
    diagnostics = tva_diagnostics(used, fallback, defined, theta, float(theta.sum()), k,
                                  group)
    return Controls(curvature, diagnostics)


def tva_diagnostics(used: Any, fallback: Any, defined: Any, theta: Any, flock: float, k: int,
                    group: Any = None) -> dict[str, Diagnostic]:
    """The diagnostics of a TVA step (agent order): ``used`` (n, K_max + 1) neighbours (-1 =
    none), ``fallback``, ``defined``, ``theta`` (n,), ``flock`` = Theta(t), ``k`` in force, and
    the communication ``group`` (n,) labels when given (0, 1, ...)."""
    values = {"neighbours": used, "fallback": fallback, "heading_defined": defined,
              "contrast": theta, "flock_contrast": flock}
    diagnostics = declared_diagnostics(TVA_DIAGNOSTICS, values)
    if group is not None:
        diagnostics.update(group_diagnostics(group, int(group.max()) + 1))
    diagnostics.update(declared_diagnostics(TVA_DIAGNOSTICS, {"k_used": k}))
    return diagnostics


def group_diagnostics(group: Any, count: int) -> dict[str, Diagnostic]:
    """TVA's ``group`` (the labels, (n,) or the kept agents') and ``n_groups`` diagnostics."""
    return declared_diagnostics(TVA_DIAGNOSTICS, {"group": group, "n_groups": count})


def make_tva(params: TVAParams) -> Law:
    """The TVA law as a function ``state -> Controls``."""

    def law(state: AgentState) -> Controls:
        return tva_step_controls(state, params)

    return law
