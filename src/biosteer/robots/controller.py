"""One control step of the robot test-bed (paper section 5, SPEC section 4).

``poses -> AgentState (frames from headings) -> law -> omega_i = nu_i u_i -> sonar override ->
saturation``. The paper states ``omega_i = (180/pi) nu_i u_i`` in deg/s; inside biosteer turning
rates are rad/s and the conversion happens only where a robot driver needs degrees.

Sonar avoidance: when a sonar looking in the direction of motion (``|angle| <= sonar_cone``)
reads closer than ``sonar_trigger``, the robot turns at ``turn_rate_max`` away from the side
of the nearest such reading (left reading -> turn right). A reading straight ahead on both
sides equally keeps the law's turning direction (left when the law asks for none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from biosteer.geometry.frames import frames_from_headings
from biosteer.geometry.state import AgentState
from biosteer.laws.base import (
    Controls,
    Diagnostic,
    DiagnosticSpec,
    Law,
    StatefulLaw,
    declared_diagnostics,
)
from biosteer.robots.model import PIONEER_3DX
from biosteer.robots.protocol import Command, PoseBatch
from biosteer.units import ANGLE, LENGTH, SPEED, TURN_RATE

FloatArray = NDArray[np.float64]

CONTROL_DIAGNOSTICS: tuple[DiagnosticSpec, ...] = (
    DiagnosticSpec("curvature", ("agent",), "float64", "1/m", "law's u_i"),
    DiagnosticSpec("law_turn_rate", ("agent",), "float64", "rad/s", "nu_i u_i from the law"),
    DiagnosticSpec("sonar_triggered", ("agent",), "bool",
                   long_name="sonar avoidance overrode the law"),
    DiagnosticSpec("saturated", ("agent",), "bool",
                   long_name="|turn rate| clipped to turn_rate_max"),
    DiagnosticSpec("commanded_turn_rate", ("agent",), "float64", "rad/s", "turning rate sent"),
)
"""What ``control_step`` adds to the law's diagnostics (a robot log calls the
loop's ``curvature`` ``law_curvature``: its ``curvature`` is the one sent)."""


@dataclass(frozen=True)
class ControllerConfig:
    """Settings of the per-robot controller.

    Attributes
    ----------
    speed : float or tuple of float, m/s, forward speed of every robot (or one per robot);
        the paper's TVA runs use 60 mm/s, MMC 200 mm/s.
    turn_rate_max : float, rad/s, ``omega_sat``: saturation and the avoidance turn (default
        the robot model's, ``PIONEER_3DX.omega_sat``).
    sonar_trigger : float, m, a reading closer than this triggers avoidance (0.30 m).
    sonar_avoid : bool, whether sonar avoidance is active.
    sonar_angles : tuple of float, deg, the direction of each sonar column of ``ranges``
        (default the robot model's ring).
    sonar_cone : float, rad, sonars with ``|angle| <= sonar_cone`` look "in the direction of
        motion" (50 deg: the six front sonars, not the two side ones at +-90 deg).
    """

    speed: float | tuple[float, ...] = field(default=0.06, metadata={"unit": SPEED})
    turn_rate_max: float = field(default=PIONEER_3DX.omega_sat, metadata={"unit": TURN_RATE})
    sonar_trigger: float = field(default=0.30, metadata={"unit": LENGTH})
    sonar_avoid: bool = True
    sonar_angles: tuple[float, ...] = PIONEER_3DX.sonar_angles
    sonar_cone: float = field(default=PIONEER_3DX.sonar_cone, metadata={"unit": ANGLE})

    def __post_init__(self) -> None:
        speeds = self.speed if isinstance(self.speed, tuple) else (self.speed,)
        if not speeds or not all(_is_number(s) and s > 0 for s in speeds):
            raise ValueError(f"speed: every speed must be a number > 0 m/s, got {self.speed!r}")
        if not (_is_number(self.turn_rate_max) and self.turn_rate_max > 0):
            raise ValueError(f"turn_rate_max: must be > 0 rad/s, got {self.turn_rate_max!r}")
        if not (_is_number(self.sonar_trigger) and self.sonar_trigger >= 0):
            raise ValueError(f"sonar_trigger: must be >= 0 m, got {self.sonar_trigger!r}")
        if not isinstance(self.sonar_avoid, bool):
            raise ValueError(f"sonar_avoid: must be true or false, got {self.sonar_avoid!r}")
        if not all(_is_number(a) and -180.0 <= a <= 180.0 for a in self.sonar_angles):
            raise ValueError("sonar_angles: every angle must be a number of degrees in "
                             f"[-180, 180], got {self.sonar_angles!r}")
        if not (_is_number(self.sonar_cone) and 0 <= self.sonar_cone <= math.pi):
            raise ValueError(f"sonar_cone: must be between 0 and pi rad, got {self.sonar_cone!r}")

    def speeds(self, n: int) -> FloatArray:
        """(n,) float, m/s: the forward speed of each of ``n`` robots."""
        if isinstance(self.speed, tuple):
            if len(self.speed) == 1:
                return np.full(n, float(self.speed[0]))
            if len(self.speed) != n:
                raise ValueError(f"speed: expected 1 or {n} speeds, got {len(self.speed)}")
            return np.asarray(self.speed, dtype=float)
        return np.full(n, float(self.speed))


def _is_number(value: object) -> bool:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        return False
    return math.isfinite(float(value))


def sonar_override(
    ranges: FloatArray, law_turn_rate: FloatArray, config: ControllerConfig
) -> tuple[NDArray[np.bool_], FloatArray]:
    """Which robots avoid an obstacle, and the turning rate they apply.

    Parameters
    ----------
    ranges : (n, n_sonar) float, m; ``inf`` (nothing in range) or ``nan`` (no reading) ignored.
    law_turn_rate : (n,) float, rad/s, what the law asked for (breaks left/right ties).
    config : ControllerConfig.

    Returns
    -------
    triggered : (n,) bool.
    turn_rate : (n,) float, rad/s, ``+-turn_rate_max`` where triggered, 0 elsewhere.
    """
    n = law_turn_rate.shape[0]
    if not config.sonar_avoid or ranges.size == 0:
        return np.zeros(n, dtype=bool), np.zeros(n)
    if ranges.shape != (n, len(config.sonar_angles)):
        raise ValueError(f"ranges: expected shape {(n, len(config.sonar_angles))}, "
                         f"got {ranges.shape}")
    angles = np.radians(np.asarray(config.sonar_angles, dtype=float))
    front = np.abs(angles) <= config.sonar_cone + 1e-12
    r = np.where(np.isfinite(ranges), ranges, np.inf)
    close = (r < config.sonar_trigger) & front[None, :]
    triggered = close.any(axis=1)
    left = np.where(close & (angles > 0)[None, :], r, np.inf).min(axis=1)
    right = np.where(close & (angles < 0)[None, :], r, np.inf).min(axis=1)
    ahead = np.where(close & (angles == 0)[None, :], r, np.inf).min(axis=1)
    left = np.minimum(left, ahead)
    right = np.minimum(right, ahead)
    tie_sign = np.where(law_turn_rate < 0, -1.0, 1.0)
    sign = np.where(left < right, -1.0, np.where(right < left, 1.0, tie_sign))
    return triggered, np.where(triggered, sign * config.turn_rate_max, 0.0)


def control_step(
    law: Law, poses: PoseBatch, ranges: FloatArray, config: ControllerConfig, t: float,
    speed: FloatArray | None = None,
) -> tuple[Command, dict[str, Diagnostic]]:
    """Compute every robot's command from the latest poses and sonar ranges.

    Parameters
    ----------
    law : ``AgentState -> Controls`` (planar).
    poses : PoseBatch of ``n`` robots; positions and headings must be finite (the loop holds
        the last good pose of a robot whose motion-capture frame dropped out).
    ranges : (n, n_sonar) float, m, or an empty array when the backend has no sonars.
    config : ControllerConfig.
    t : float, s, time since the start of the run (the law's clock, e.g. for a K schedule).
    speed : (n,) float, m/s, optional: this tick's forward speeds (time-varying speed
        profiles); default ``config.speed``.

    Returns
    -------
    command : Command, forward speeds (n,) m/s and turning rates (n,) rad/s.
    diagnostics : the law's diagnostics plus ``curvature`` (n,) 1/m, ``law_turn_rate``
        (n,) rad/s (``nu_i u_i`` before override and saturation), ``sonar_triggered`` (n,) bool,
        ``saturated`` (n,) bool and ``commanded_turn_rate`` (n,) rad/s.
    """
    state = robot_state(poses, config, t, speed)
    return command_for(state, law(state), ranges, config)


def stateful_control_step(
    law: StatefulLaw, law_state: Any, poses: PoseBatch, ranges: FloatArray,
    config: ControllerConfig, t: float, speed: FloatArray | None = None,
) -> tuple[Any, Command, dict[str, Diagnostic]]:
    """``control_step`` for a law with memory: ``(next law state, command, diagnostics)``.

    ``law_state`` is what ``law.init`` or the previous tick returned; the arguments and the
    command are those of ``control_step``.
    """
    state = robot_state(poses, config, t, speed)
    law_state, controls = law.step(law_state, state)
    return (law_state, *command_for(state, controls, ranges, config))


def robot_state(poses: PoseBatch, config: ControllerConfig, t: float,
                speed: FloatArray | None = None) -> AgentState:
    """The planar ``AgentState`` a law sees: frames from the poses' headings, the tick's
    speeds (default ``config.speed``), time ``t`` (s since the start of the run). Refuses
    non-finite poses and non-positive speeds, naming the robots."""
    position = np.asarray(poses.position, dtype=float)
    heading = np.asarray(poses.heading, dtype=float)
    n = heading.shape[0]
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(heading))):
        bad = sorted(set(np.nonzero(~np.isfinite(heading))[0].tolist())
                     | set(np.nonzero(~np.all(np.isfinite(position), axis=1))[0].tolist()))
        raise ValueError(f"poses: robots {bad} have no finite pose")
    speed = config.speeds(n) if speed is None else np.asarray(speed, dtype=float)
    if speed.shape != (n,) or not np.all(speed > 0):
        raise ValueError(f"speed: expected {n} speeds > 0 m/s, got {speed!r}")
    return AgentState(position, frames_from_headings(heading), speed, float(t))


def command_for(state: AgentState, controls: Controls, ranges: FloatArray,
                config: ControllerConfig) -> tuple[Command, dict[str, Diagnostic]]:
    """The command for the law's ``controls`` at ``state``: ``omega_i = nu_i u_i``, the sonar
    override and saturation; returns it with the diagnostics ``control_step`` documents."""
    n = state.n
    speed = state.speed
    if controls.curvature.shape != (n, 1):
        raise ValueError(f"law: expected planar curvatures of shape {(n, 1)}, "
                         f"got {controls.curvature.shape}")
    u = controls.curvature[:, 0]
    law_rate = speed * u
    triggered, avoid_rate = sonar_override(np.asarray(ranges, dtype=float), law_rate, config)
    wanted = np.where(triggered, avoid_rate, law_rate)
    limit = config.turn_rate_max
    commanded = np.clip(wanted, -limit, limit)
    saturated = np.abs(wanted) > limit
    diagnostics = dict(controls.diagnostics)
    diagnostics.update(declared_diagnostics(CONTROL_DIAGNOSTICS, {
        "curvature": u, "law_turn_rate": law_rate, "sonar_triggered": triggered,
        "saturated": saturated, "commanded_turn_rate": commanded}))
    return Command(forward_speed=speed, turn_rate=commanded), diagnostics


def turn_rate_deg_s(turn_rate: FloatArray) -> FloatArray:
    """The paper's ``omega_i = (180/pi) nu_i u_i``: rad/s -> deg/s, for drivers that want it."""
    return np.degrees(turn_rate)
