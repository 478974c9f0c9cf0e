"""Informed agents: covert leaders and turn initiators, on top of any law.

A scenario's ``[[informed]]`` tables (``InformedSpec``) each name a set of agents, a preferred
direction ``g``, a weight ``w`` and a start time; the other agents do not know who is informed
(Couzin, Krause, Franks and Levin, Nature 433, 513, 2005). From ``start`` on an informed agent

- ``mode = "bias"``: adds to its law's curvature ``w gain (g . y_i, g . z_i) / nu_i``. For TVA
  with ``gain = mu`` that is ``mu (x_N + w g) . y_i / nu_i``: the SPEC's rule
  ``normalise(x_N + w g)`` up to the positive factor ``|x_N + w g|`` (the same headings at
  rest, the turn rate scaled);
- ``mode = "drive"``: ignores its law and steers to ``g`` at ``gain``, ``theta' = gain
  sin(theta_g - theta)``: the initiators of a turn (SPEC section 6, turn propagation).

``g`` is a world heading (``direction``, 2D; in 3D a heading in the horizontal x-y plane) or,
with ``relative = true``, each informed agent's own heading at ``start`` turned by
``direction`` (about the world z axis in 3D): a startle of angle Delta. The wrapped law is a
``StatefulLaw`` whose law state holds the inner law's state and the directions fixed at start.

Which agents: ``agents`` (indices), or ``count`` of them chosen at the initial state by
``select``: ``"side"`` (the ``count`` agents furthest along the world direction ``side``: an
edge of the flock) or ``"random"`` (seeded by the scenario's seed).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from biosteer.geometry.state import AgentState
from biosteer.laws.base import AnyLaw, Controls, DiagnosticSpec, LawWithMemory, as_stateful
from biosteer.units import ANGLE, FREQUENCY, TIME

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

SELECT = ("agents", "side", "random")
MODES = ("bias", "drive")
INFORMED_STREAM = 6
"""Generator stream of a random choice of informed agents."""
INFORMED_DIAGNOSTIC = DiagnosticSpec("informed", ("agent",), "bool",
                                     long_name="steering toward a preferred g")
"""The diagnostic informed agents add to their law's (in either engine)."""


@dataclass(frozen=True)
class InformedSpec:
    """One ``[[informed]]`` table: which agents know a preferred direction, and from when.

    Attributes
    ----------
    agents : tuple of int, the informed agents (``select = "agents"``).
    count : int, how many to choose (``select = "side"`` or ``"random"``).
    select : "agents", "side" or "random".
    side : float, rad, world direction of the flock's edge the ``"side"`` choice takes.
    direction : float, rad, heading of g (world), or the turn from each agent's own heading
        at ``start`` when ``relative``.
    relative : bool, see ``direction``.
    weight : float, w >= 0 (``mode = "bias"``).
    gain : float, 1/s, > 0.
    mode : "bias" or "drive".
    start : float, s, when the agents become informed.
    """

    agents: tuple[int, ...] = ()
    count: int = 0
    select: str = field(default="agents", metadata={"choices": SELECT})
    side: float = field(default=0.0, metadata={"unit": ANGLE})
    direction: float = field(default=0.0, metadata={"unit": ANGLE})
    relative: bool = False
    weight: float = 1.0
    gain: float = field(default=1.0, metadata={"unit": FREQUENCY})
    mode: str = field(default="bias", metadata={"choices": MODES})
    start: float = field(default=0.0, metadata={"unit": TIME})

    def __post_init__(self) -> None:
        if self.select not in SELECT:
            raise ValueError(f"select: must be one of {', '.join(SELECT)}, got {self.select!r}")
        if self.mode not in MODES:
            raise ValueError(f"mode: must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.select == "agents":
            if not self.agents or any(isinstance(a, bool) or not isinstance(a, int) or a < 0
                                      for a in self.agents):
                raise ValueError(f"agents: select = 'agents' needs agent indices >= 0, got "
                                 f"{self.agents!r}")
            if self.count:
                raise ValueError("count: only with select = 'side' or 'random'")
        else:
            if self.agents:
                raise ValueError(f"agents: only with select = 'agents' (select = "
                                 f"{self.select!r} chooses them)")
            if isinstance(self.count, bool) or not isinstance(self.count, int) or self.count < 1:
                raise ValueError(f"count: must be a whole number >= 1, got {self.count!r}")
        if not (math.isfinite(self.weight) and self.weight >= 0):
            raise ValueError(f"weight: must be >= 0, got {self.weight!r}")
        if not (math.isfinite(self.gain) and self.gain > 0):
            raise ValueError(f"gain: must be > 0 1/s, got {self.gain!r}")
        if not (math.isfinite(self.start) and self.start >= 0):
            raise ValueError(f"start: must be >= 0 s, got {self.start!r}")

    def check_agents(self, n_agents: int) -> None:
        """Every index and the count must fit ``n_agents`` (``ValueError`` naming the key)."""
        if any(a >= n_agents for a in self.agents):
            raise ValueError(f"agents: indices must be below n_agents = {n_agents}, got "
                             f"{max(self.agents)}")
        if self.count > n_agents:
            raise ValueError(f"count: at most n_agents = {n_agents}, got {self.count}")


def choose_agents(spec: InformedSpec, initial: AgentState, seed: int = 0) -> IntArray:
    """The informed agents of ``spec`` (sorted indices), chosen at the initial state."""
    spec.check_agents(initial.n)
    if spec.select == "agents":
        return np.unique(np.asarray(spec.agents, dtype=np.int64))
    if spec.select == "random":
        rng = np.random.default_rng([seed, INFORMED_STREAM])
        return np.sort(rng.choice(initial.n, spec.count, replace=False)).astype(np.int64)
    axis = np.zeros(initial.dim)
    axis[:2] = math.cos(spec.side), math.sin(spec.side)
    along = initial.position @ axis
    order = np.lexsort((np.arange(initial.n), -along))  # furthest first, ties by index
    return np.sort(order[: spec.count]).astype(np.int64)


def _turned(tangent: FloatArray, angle: float) -> FloatArray:
    """``tangent`` (m, d) rotated by ``angle`` about the world z axis (the plane in 2D)."""
    c, s = math.cos(angle), math.sin(angle)
    out = tangent.copy()
    out[:, 0] = c * tangent[:, 0] - s * tangent[:, 1]
    out[:, 1] = s * tangent[:, 0] + c * tangent[:, 1]
    return out


class InformedState(NamedTuple):
    """Law state of ``InformedLaw``: the inner law's and, per group, the direction g of each
    of its agents ((m, d) unit vectors; None until ``start`` for relative directions)."""

    inner: Any
    goals: tuple[FloatArray | None, ...]


class InformedLaw(LawWithMemory):
    """``law`` with informed agents (see the module docstring); a ``StatefulLaw``."""

    def __init__(self, law: AnyLaw, specs: Sequence[InformedSpec],
                 agents: Sequence[IntArray]) -> None:
        self.law = as_stateful(law)
        self.specs = tuple(specs)
        self.agents = tuple(agents)

    def init(self, state: AgentState, dt: float) -> InformedState:
        """The inner law's state; absolute directions fixed now, relative ones at start."""
        goals: list[FloatArray | None] = []
        for spec, idx in zip(self.specs, self.agents, strict=True):
            if spec.relative:
                goals.append(None)
            else:
                g = np.zeros((idx.size, state.dim))
                g[:, 0], g[:, 1] = math.cos(spec.direction), math.sin(spec.direction)
                goals.append(g)
        return InformedState(self.law.init(state, dt), tuple(goals))

    def step(self, law_state: InformedState, state: AgentState
             ) -> tuple[InformedState, Controls]:
        """The inner law's step, then the informed agents' steering toward their g."""
        inner, controls = self.law.step(law_state.inner, state)
        curvature = np.array(controls.curvature, dtype=float, copy=True)
        informed = np.zeros(state.n, dtype=bool)
        goals = list(law_state.goals)
        for i, (spec, idx) in enumerate(zip(self.specs, self.agents, strict=True)):
            if state.time < spec.start - 1e-9:
                continue
            if goals[i] is None:
                goals[i] = _turned(state.tangent[idx], spec.direction)
            g = goals[i]
            assert g is not None
            pull = spec.gain * np.einsum("ijk,ik->ij", state.frame[idx, 1:], g)
            pull = pull / state.speed[idx, None]
            if spec.mode == "drive":
                curvature[idx] = pull
            else:
                curvature[idx] += spec.weight * pull
            informed[idx] = True
        diagnostics = dict(controls.diagnostics)
        diagnostics["informed"] = INFORMED_DIAGNOSTIC.of(informed)
        return InformedState(inner, tuple(goals)), Controls(curvature, diagnostics)


def with_informed(law: AnyLaw, specs: Sequence[InformedSpec], initial: AgentState,
                  seed: int = 0) -> AnyLaw:
    """``law`` with the informed agents of ``specs`` (chosen at ``initial``); ``law`` itself
    when ``specs`` is empty."""
    if not specs:
        return law
    return InformedLaw(law, specs, [choose_agents(s, initial, seed) for s in specs])
