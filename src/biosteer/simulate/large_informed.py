"""Informed agents on a large flock: ``biosteer.laws.informed`` around a large engine.

``LargeInformed`` wraps a ``LargeTVA`` or a ``LargeISM``: after the engine's controls it
steers the informed agents toward their preferred direction ``g`` exactly as
``InformedLaw`` does (``mode = "drive"``: the curvature replaced by ``gain (g . y_i, g . z_i)
/ nu_i``; ``mode = "bias"``: that times ``weight`` added), ``relative`` directions fixed from
each agent's heading at ``start``, and the ``informed`` diagnostic. The informed agents are
few: their rows are gathered and written back with numpy, the same expressions as the exact
engine's, so the two agree to round-off. Turning noise is added after the drive, as
``with_turning_noise`` adds it after ``InformedLaw``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from biosteer.geometry.state import AgentState
from biosteer.laws.base import Controls
from biosteer.laws.informed import INFORMED_DIAGNOSTIC, InformedSpec, _turned
from biosteer.simulate.large_engine import LargeTVA
from biosteer.simulate.large_ism import LargeISM

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class LargeInformed:
    """``engine`` (a ``LargeTVA`` or ``LargeISM``) with informed agents; the same interface
    (``compute_controls``, ``advance``, ``snapshot``, ``n``, ``t0``).

    Parameters
    ----------
    engine : the large engine, before its first step.
    specs : the ``[[informed]]`` tables.
    agents : per table, its agents (sorted indices, ``biosteer.laws.informed.choose_agents``
        at the initial state).
    """

    def __init__(self, engine: LargeTVA | LargeISM, specs: Sequence[InformedSpec],
                 agents: Sequence[IntArray]) -> None:
        self.engine = engine
        self.tva = engine.tva if isinstance(engine, LargeISM) else engine
        self.specs = tuple(specs)
        self.agents = tuple(np.asarray(a, dtype=np.int64) for a in agents)
        if len(self.agents) != len(self.specs):
            raise ValueError("agents: one array of agents per [[informed]] table")
        for idx in self.agents:
            if idx.size and (idx.min() < 0 or idx.max() >= engine.n):
                raise ValueError(f"agents: indices must be below n_agents = {engine.n}")
        d = self.tva.dim
        self.goals: list[FloatArray | None] = []
        for spec, idx in zip(self.specs, self.agents, strict=True):
            if spec.relative:
                self.goals.append(None)
            else:
                g = np.zeros((idx.size, d))
                g[:, 0], g[:, 1] = math.cos(spec.direction), math.sin(spec.direction)
                self.goals.append(g)
        self.informed = np.zeros(engine.n, dtype=bool)
        self._ids: Any = None
        self._slot_of: Any = None

    @property
    def n(self) -> int:
        """Number of agents."""
        return self.engine.n

    @property
    def t0(self) -> float:
        """Start time, s."""
        return self.engine.t0

    def _slots(self, idx: IntArray) -> Any:
        ids = self.tva.ids
        if self._ids is None or not np.array_equal(ids, self._ids):
            self._slot_of = np.empty(ids.size, dtype=np.int64)
            self._slot_of[ids] = np.arange(ids.size)
            self._ids = ids.copy()
        return self._slot_of[idx]

    def compute_controls(self, keep: bool = False, agents: IntArray | None = None
                         ) -> dict[str, float]:
        """The engine's controls, then the informed agents' steering (see the module)."""
        summary = self.engine.compute_controls(keep=keep, agents=agents)
        tva = self.tva
        time = tva.time
        curvature = tva.curvature
        for i, (spec, idx) in enumerate(zip(self.specs, self.agents, strict=True)):
            if time < spec.start - 1e-9 or idx.size == 0:
                continue
            slots = self._slots(idx)
            frame = tva.frames(slots)
            if self.goals[i] is None:
                self.goals[i] = _turned(frame[:, 0], spec.direction)
            g = self.goals[i]
            assert g is not None
            speed = tva.speed[slots]
            pull = spec.gain * np.einsum("ijk,ik->ij", frame[:, 1:], g)
            pull = pull / speed[:, None]
            rates = tva.turning_rates(slots)
            if spec.mode == "drive":
                rows = pull if rates is None else pull + rates / speed[:, None]
            else:
                rows = curvature[slots] + spec.weight * pull
            curvature[slots] = rows
            self.informed[idx] = True
        return summary

    def advance(self) -> None:
        """The engine's step."""
        self.engine.advance()

    def step(self) -> dict[str, float]:
        """``compute_controls`` then ``advance``; returns the summaries of the old state."""
        summary = self.compute_controls()
        self.advance()
        return summary

    def snapshot(self, groups: bool = True, agents: IntArray | None = None
                 ) -> tuple[AgentState, Controls]:
        """The engine's snapshot with the ``informed`` diagnostic (agent,) bool."""
        state, controls = self.engine.snapshot(groups=groups, agents=agents)
        informed = self.informed.copy() if agents is None else self.informed[agents]
        diagnostics = dict(controls.diagnostics)
        diagnostics["informed"] = INFORMED_DIAGNOSTIC.of(informed)
        return state, Controls(controls.curvature, diagnostics)
