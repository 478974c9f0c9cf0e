"""The state of n self-steering agents."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class AgentState:
    """Positions, frames and speeds of ``n`` agents at one instant.

    Attributes
    ----------
    position : (n, d) float, metres, world frame.
    frame : (n, d, d) float, rows ``x_i, y_i[, z_i]`` (see ``biosteer.geometry.frames``).
    speed : (n,) float, m/s, strictly positive.
    time : float, seconds.
    """

    position: FloatArray
    frame: FloatArray
    speed: FloatArray
    time: float = 0.0

    def __post_init__(self) -> None:
        p, f, s = self.position, self.frame, self.speed
        if p.ndim != 2 or p.shape[1] not in (2, 3):
            raise ValueError(f"position: expected shape (n, 2) or (n, 3), got {p.shape}")
        n, d = p.shape
        if f.shape != (n, d, d):
            raise ValueError(f"frame: expected shape {(n, d, d)}, got {f.shape}")
        if s.shape != (n,):
            raise ValueError(f"speed: expected shape {(n,)}, got {s.shape}")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(f))):
            raise ValueError("position/frame: every entry must be finite")
        if not np.all(s > 0):
            raise ValueError("speed: every speed must be > 0 (self-steering agents never stop)")

    @property
    def n(self) -> int:
        return int(self.position.shape[0])

    @property
    def dim(self) -> int:
        return int(self.position.shape[1])

    @property
    def tangent(self) -> FloatArray:
        """(n, d) unit headings ``x_i``."""
        return self.frame[:, 0]

    @property
    def velocity(self) -> FloatArray:
        """(n, d) velocities ``nu_i x_i``, m/s."""
        return self.speed[:, None] * self.frame[:, 0]

    def transformed(self, rotation: FloatArray, translation: FloatArray) -> AgentState:
        """The same flock moved rigidly: ``r -> R r + b`` and frame rows ``-> R row``."""
        return AgentState(
            self.position @ rotation.T + translation,
            self.frame @ rotation.T,
            self.speed,
            self.time,
        )

    def permuted(self, order: NDArray[np.int64]) -> AgentState:
        """Agents relabelled: new agent ``i`` is old agent ``order[i]``."""
        return AgentState(self.position[order], self.frame[order], self.speed[order], self.time)
