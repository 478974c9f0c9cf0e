"""The ``[testbed]`` table of a scenario: which backend, the loop rate, the motion capture,
actuation, arena, sonar, predator and physics settings.

Every field has a documented default, so a scenario without a ``[testbed]`` table runs on the
test-bed as the paper's laboratory: the scenario's ``dt`` as the control period (25 Hz for
0.04 s; a ``rate_hz`` here must agree with it), a Vicon-like motion capture (sub-millimetre noise,
10 ms latency, occasional dropouts), 30 ms actuation latency, 50 deg/s saturation, sonar
avoidance under 300 mm. Example::

    [testbed]
    backend = "kinematic"
    actuation_latency = "30 ms"
    arena = ["8 m", "8 m"]

    [testbed.mocap]
    position_noise = "0.3 mm"

    [testbed.predator]
    enabled = true
    mode = "pursue"
    start = ["0 m", "-2.5 m"]
    start_time = "14 s"
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from biosteer.config.loader import load_dataclass
from biosteer.robots.model import PIONEER_3DX
from biosteer.testbed.mujoco_model import MujocoModelParams
from biosteer.units import ANGLE, FREQUENCY, LENGTH, SPEED, TIME, TURN_RATE

BACKENDS = ("kinematic", "mujoco")
PREDATOR_MODES = ("path", "pursue", "keyboard")
START_MARGIN = 1.0
"""m: the arena always holds the start positions with this much room to every wall."""


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def whole_steps(period: float, step: Any, name: str) -> int:
    """Physics steps of ``step`` s in one control ``period``: the one rule for the kinematic
    ``physics_dt`` and MuJoCo's ``mujoco.timestep``. ``ValueError`` naming ``name`` unless
    ``step`` is in (0, period] and divides it into whole steps.

    >>> whole_steps(0.04, 0.002, "mujoco.timestep")
    20
    """
    if not (_finite(step) and 0 < step <= period):
        raise ValueError(f"{name}: must be in (0, {period:g}] s, got {step!r}")
    ratio = period / step
    whole = round(ratio)
    if abs(ratio - whole) > 1e-9 * ratio:
        raise ValueError(f"{name}: {step:g} s does not divide the control period {period:g} s "
                         f"into whole steps ({ratio:.6g}); use period / k for a whole k, e.g. "
                         f"{period / math.ceil(ratio):.6g} s")
    return int(whole)


@dataclass(frozen=True)
class MocapConfig:
    """``[testbed.mocap]``: the motion-capture model (a Vicon system, paper section 5).

    Attributes
    ----------
    rate_hz : Hz, frame rate (100).
    position_noise : m, standard deviation per axis of each position (0.3 mm: "sub-millimetre").
    heading_noise : rad, standard deviation of each heading (0.1 deg).
    latency : s, capture-to-delivery delay (10 ms).
    dropout_probability : per robot and frame, chance that a dropout starts (0.002: a robot
        loses tracking about every 5 s, about 1 % of frames). No published rate of whole
        rigid-body losses was found for Vicon or OptiTrack: the performance studies (Merriaux
        et al., "A study of Vicon system positioning performance", Sensors 17, 1591, 2017)
        measure accuracy, and the vendors document that a rigid body stays solved while 3 of
        its markers are seen (OptiTrack Motive), which makes whole-body losses rare in a
        well-covered volume. The default is kept as a deliberately pessimistic one for robots
        on the floor that occlude each other's markers; the reproduction report shows what it
        does to the claims (the error sources table: motion capture alone).
    dropout_frames : mean length of a dropout, frames (5; lengths are geometric: 7 % of them
        outlast the safety layer's 3-period, 120 ms watchdog).
    """

    rate_hz: float = field(default=100.0, metadata={"unit": FREQUENCY})
    position_noise: float = field(default=0.0003, metadata={"unit": LENGTH})
    heading_noise: float = field(default=math.radians(0.1), metadata={"unit": ANGLE})
    latency: float = field(default=0.010, metadata={"unit": TIME})
    dropout_probability: float = 0.002
    dropout_frames: float = 5.0

    def __post_init__(self) -> None:
        _check(_finite(self.rate_hz) and self.rate_hz > 0,
               f"rate_hz: must be > 0 Hz, got {self.rate_hz!r}")
        for name in ("position_noise", "heading_noise", "latency"):
            value = getattr(self, name)
            _check(_finite(value) and value >= 0, f"{name}: must be >= 0, got {value!r}")
        _check(_finite(self.dropout_probability) and 0 <= self.dropout_probability < 1,
               f"dropout_probability: must be in [0, 1), got {self.dropout_probability!r}")
        _check(_finite(self.dropout_frames) and self.dropout_frames >= 1,
               f"dropout_frames: must be >= 1, got {self.dropout_frames!r}")


@dataclass(frozen=True)
class RobotErrorConfig:
    """``[testbed.errors]``: what real Pioneer 3-DX robots get wrong (``testbed.robot_errors``
    has the model and its sources). Each robot's ratios are drawn from the run's seed.

    Attributes
    ----------
    wheel_diameter_ratio : standard deviation of ``E_d - 1``, ``E_d = D_R / D_L`` (0.002:
        the order of the ratios that UMBmark, Borenstein and Feng 1996, corrects on
        uncalibrated robots).
    wheelbase : standard deviation of ``E_b - 1``, effective over nominal wheelbase (0.01:
        the tyres' contact width leaves the contact line uncertain by millimetres, 3 mm is
        1 % of the P3-DX's wheelbase).
    wheel_scale : standard deviation of ``E_s - 1``, mean over nominal wheel diameter (0.005:
        wear and load; ARIA's ``TicksMM`` calibrates it).
    command_period : s, the firmware takes the newest command once per period (0.1 s: ARIA's
        default ``ArRobot`` cycle and the P3's 100 ms server information packet); 0: at once.
    speed_step : m/s, resolution of the forward-speed command (1 mm/s: ``VEL`` is in mm/s).
    turn_rate_step : rad/s, resolution of the turning-rate command (1 deg/s: ``RVEL`` is in
        deg/s).
    """

    wheel_diameter_ratio: float = 0.002
    wheelbase: float = 0.01
    wheel_scale: float = 0.005
    command_period: float = field(default=0.1, metadata={"unit": TIME})
    speed_step: float = field(default=0.001, metadata={"unit": SPEED})
    turn_rate_step: float = field(default=math.radians(1.0), metadata={"unit": TURN_RATE})

    def __post_init__(self) -> None:
        for name in ("wheel_diameter_ratio", "wheelbase", "wheel_scale"):
            value = getattr(self, name)
            _check(_finite(value) and 0 <= value <= 0.1,
                   f"{name}: must be a standard deviation in [0, 0.1], got {value!r}")
        for name in ("command_period", "speed_step", "turn_rate_step"):
            value = getattr(self, name)
            _check(_finite(value) and value >= 0, f"{name}: must be >= 0, got {value!r}")

    @classmethod
    def ideal(cls) -> RobotErrorConfig:
        """No systematic error, exact commands taken at once."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SonarConfig:
    """``[testbed.sonar]``: the eight P3-DX rangefinders (angles and range in ``PIONEER_3DX``).

    Attributes
    ----------
    noise : m, standard deviation of each reading (5 mm).
    max_range : m, readings beyond it are ``inf`` (5 m, the data sheet).
    """

    noise: float = field(default=0.005, metadata={"unit": LENGTH})
    max_range: float = field(default=PIONEER_3DX.sonar_range[1], metadata={"unit": LENGTH})

    def __post_init__(self) -> None:
        _check(_finite(self.noise) and self.noise >= 0,
               f"noise: must be >= 0 m, got {self.noise!r}")
        _check(_finite(self.max_range) and self.max_range > 0,
               f"max_range: must be > 0 m, got {self.max_range!r}")


@dataclass(frozen=True)
class PredatorConfig:
    """``[testbed.predator]``: an extra robot outside the flock's control (Experiment 3).

    Attributes
    ----------
    enabled : bool, whether there is a predator (false).
    mode : "path" (drive through ``waypoints``), "pursue" (from ``start_time``, head for the
        flock's centre, then carry straight on once within ``pass_radius`` of it) or
        "keyboard" (driven live from the terminal).
    start : (x, y) m, start position (world frame).
    heading : rad, start heading.
    speed : m/s, forward speed while moving (0.1 m/s).
    start_time : s, the predator waits until then (0).
    waypoints : ((x, y), ...) m, the path of mode "path".
    pass_radius : m, see mode "pursue" (0.3 m).
    standoff : m, the scripted predator waits while a flock robot's centre is closer than
        this in front of it (within 90 deg of its heading): the person driving it did not ram
        robots (0.7 m).
    visible_to_flock : bool, whether the flock's law counts the predator as a neighbour
        (false: it is seen by the sonars only).
    """

    enabled: bool = False
    mode: str = field(default="path", metadata={"choices": PREDATOR_MODES})
    start: tuple[float, float] = field(default=(0.0, -3.0), metadata={"unit": LENGTH})
    heading: float = field(default=math.pi / 2, metadata={"unit": ANGLE})
    speed: float = field(default=0.10, metadata={"unit": SPEED})
    start_time: float = field(default=0.0, metadata={"unit": TIME})
    waypoints: tuple[tuple[float, float], ...] = field(default=(), metadata={"unit": LENGTH})
    pass_radius: float = field(default=0.3, metadata={"unit": LENGTH})
    standoff: float = field(default=0.7, metadata={"unit": LENGTH})
    visible_to_flock: bool = False

    def __post_init__(self) -> None:
        _check(isinstance(self.enabled, bool),
               f"enabled: must be true or false, got {self.enabled!r}")
        _check(self.mode in PREDATOR_MODES,
               f"mode: must be one of {', '.join(PREDATOR_MODES)}, got {self.mode!r}")
        _check(len(self.start) == 2 and all(_finite(v) for v in self.start),
               f"start: expected (x, y) in metres, got {self.start!r}")
        _check(_finite(self.heading), f"heading: must be a finite angle, got {self.heading!r}")
        _check(_finite(self.speed) and 0 < self.speed <= PIONEER_3DX.max_speed,
               f"speed: must be in (0, {PIONEER_3DX.max_speed}] m/s, got {self.speed!r}")
        _check(_finite(self.start_time) and self.start_time >= 0,
               f"start_time: must be >= 0 s, got {self.start_time!r}")
        _check(all(len(w) == 2 and all(_finite(v) for v in w) for w in self.waypoints),
               f"waypoints: expected a list of (x, y) points in metres, got {self.waypoints!r}")
        _check(not (self.enabled and self.mode == "path" and not self.waypoints),
               "waypoints: mode 'path' needs at least one waypoint")
        _check(_finite(self.pass_radius) and self.pass_radius > 0,
               f"pass_radius: must be > 0 m, got {self.pass_radius!r}")
        _check(_finite(self.standoff) and self.standoff >= 0,
               f"standoff: must be >= 0 m, got {self.standoff!r}")
        _check(isinstance(self.visible_to_flock, bool),
               f"visible_to_flock: must be true or false, got {self.visible_to_flock!r}")


@dataclass(frozen=True)
class TestbedConfig:
    """``[testbed]``: everything the test-bed adds to a scenario.

    Attributes
    ----------
    backend : "kinematic" or "mujoco".
    rate_hz : Hz, control-loop rate, ``1 / dt`` of the scenario (set by
        ``biosteer.testbed.run.testbed_for``; the lab's test-bed sets its ``pose_rate``).
    physics_dt : s, the kinematic backend's integration step; must divide ``1 / rate_hz``
        (8 ms). The MuJoCo backend uses ``mujoco.timestep``.
    actuation_latency : s, from ``send`` to the wheels' new set-points (30 ms: a WiFi hop and
        one ARIA command cycle).
    wheel_noise : m/s, standard deviation of a random error of each wheel's rim speed, drawn
        anew every control period: wheel slip and floor irregularities that a real robot has
        and a perfect kinematic model lacks (5 mm/s).
    arena : (width, height) m, inner size of the walled arena (8 m x 8 m).
    arena_centre : (x, y) m, or omitted: the centre of the robots' start positions.
    body_radius : m, each robot is a disc of this radius for contacts and sonar echoes in the
        kinematic backend (the P3-DX swing radius, 0.26 m).
    min_separation : m, randomised starts are redrawn until every pair of robots is at least
        this far apart (0.6 m: discs of the swing radius do not touch).
    turn_rate_max : rad/s, ``omega_sat`` (default the robot model's, 50 deg/s).
    sonar_trigger : m, avoidance threshold (0.30 m).
    sonar_avoid : bool, sonar avoidance on (true).
    errors : the robots' systematic errors and command path (``RobotErrorConfig``).
    mocap, sonar, predator : sub-tables, see their classes.
    mujoco : physics settings of the MuJoCo backend (``MujocoModelParams``).
    """

    __test__ = False  # not a pytest test class, despite its name

    backend: str = field(default="kinematic", metadata={"choices": BACKENDS})
    rate_hz: float = field(default=25.0, metadata={"unit": FREQUENCY})
    physics_dt: float = field(default=0.008, metadata={"unit": TIME})
    actuation_latency: float = field(default=0.030, metadata={"unit": TIME})
    wheel_noise: float = field(default=0.005, metadata={"unit": SPEED})
    arena: tuple[float, float] = field(default=(8.0, 8.0), metadata={"unit": LENGTH})
    arena_centre: tuple[float, float] | None = field(default=None, metadata={"unit": LENGTH})
    body_radius: float = field(default=PIONEER_3DX.swing_radius, metadata={"unit": LENGTH})
    min_separation: float = field(default=0.6, metadata={"unit": LENGTH})
    turn_rate_max: float = field(default=PIONEER_3DX.omega_sat, metadata={"unit": TURN_RATE})
    sonar_trigger: float = field(default=0.30, metadata={"unit": LENGTH})
    sonar_avoid: bool = True
    errors: RobotErrorConfig = field(default_factory=RobotErrorConfig)
    mocap: MocapConfig = field(default_factory=MocapConfig)
    sonar: SonarConfig = field(default_factory=SonarConfig)
    predator: PredatorConfig = field(default_factory=PredatorConfig)
    mujoco: MujocoModelParams = field(default_factory=MujocoModelParams)

    def __post_init__(self) -> None:
        _check(self.backend in BACKENDS,
               f"backend: must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        _check(_finite(self.rate_hz) and self.rate_hz > 0,
               f"rate_hz: must be > 0 Hz, got {self.rate_hz!r}")
        period = 1.0 / self.rate_hz
        whole_steps(period, self.physics_dt, "physics_dt")
        if self.backend == "mujoco":  # refused on load, not when the model is built
            whole_steps(period, self.mujoco.timestep, "mujoco.timestep")
        _check(_finite(self.actuation_latency) and self.actuation_latency >= 0,
               f"actuation_latency: must be >= 0 s, got {self.actuation_latency!r}")
        _check(_finite(self.wheel_noise) and self.wheel_noise >= 0,
               f"wheel_noise: must be >= 0 m/s, got {self.wheel_noise!r}")
        _check(len(self.arena) == 2 and all(_finite(v) and v > 0 for v in self.arena),
               f"arena: expected (width, height) > 0 in metres, got {self.arena!r}")
        _check(self.arena_centre is None or (len(self.arena_centre) == 2 and all(
            _finite(v) for v in self.arena_centre)),
            f"arena_centre: expected (x, y) in metres, got {self.arena_centre!r}")
        _check(_finite(self.body_radius) and self.body_radius > 0,
               f"body_radius: must be > 0 m, got {self.body_radius!r}")
        _check(_finite(self.min_separation) and self.min_separation >= 0,
               f"min_separation: must be >= 0 m, got {self.min_separation!r}")
        _check(_finite(self.turn_rate_max) and self.turn_rate_max > 0,
               f"turn_rate_max: must be > 0 rad/s, got {self.turn_rate_max!r}")
        _check(_finite(self.sonar_trigger) and self.sonar_trigger >= 0,
               f"sonar_trigger: must be >= 0 m, got {self.sonar_trigger!r}")
        _check(isinstance(self.sonar_avoid, bool),
               f"sonar_avoid: must be true or false, got {self.sonar_avoid!r}")

    @property
    def period(self) -> float:
        """s, the control period ``1 / rate_hz``."""
        return 1.0 / self.rate_hz

    @property
    def substeps(self) -> int:
        """Kinematic integration steps per control period."""
        return whole_steps(self.period, self.physics_dt, "physics_dt")

    def bounds(self, start: Any = None) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max), m: the inner faces of the walls.

        ``start`` ((n, 2) m) centres the arena on the start positions when ``arena_centre``
        is omitted; the arena grows, if needed, to hold them with ``START_MARGIN`` to spare.
        """
        w, h = self.arena
        if start is not None and len(start):
            import numpy as np

            pts = np.asarray(start, dtype=float).reshape(-1, 2)
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            if self.arena_centre is None:
                cx, cy = (0.5 * (lo + hi)).tolist()
            else:
                cx, cy = self.arena_centre
            w = float(max(w, 2 * max(hi[0] - cx, cx - lo[0]) + 2 * START_MARGIN))
            h = float(max(h, 2 * max(hi[1] - cy, cy - lo[1]) + 2 * START_MARGIN))
        elif self.arena_centre is not None:
            cx, cy = self.arena_centre
        else:
            cx, cy = 0.0, 0.0
        return (cx - 0.5 * w, cx + 0.5 * w, cy - 0.5 * h, cy + 0.5 * h)


def testbed_config(table: Mapping[str, Any] | None, path: str = "testbed") -> TestbedConfig:
    """Validate a scenario's raw ``[testbed]`` table (``None``: every default).

    Raises ``ConfigError`` naming the dotted key (``testbed.mocap.latency: ...``).
    """
    return load_dataclass(TestbedConfig, table, path)
