"""The LAB.toml schema: which robots, which topics, which law, how fast, how safe.

One file describes a lab session; ``biosteer deploy`` and ``biosteer testbed`` read the same
file, so the virtual test-bed speaks exactly the topics the controller expects::

    name = "tva-flocking-loopback"
    rate = "25 Hz"              # control rate
    duration = "30 s"           # 0 or absent: run until stopped

    [dds]                       # DdsConfig: domain_id, interface, allow_multicast, peers
    domain_id = 42

    [law]                       # any registered law and its parameters
    name = "tva"
    k = 3
    mu = "1 Hz"

    [controller]                # ControllerConfig: speed, turn_rate_max, sonar_trigger, ...
    speed = "60 mm/s"

    [limits]                    # SafetyLimits: max_speed, max_turn_rate, stale_periods
    [arena]                     # Arena: x_min, x_max, y_min, y_max
    [pose_source]               # PoseSourceSpec: kind = "ros2" | vicon | optitrack | ...
    [estop]                     # topic of the std_msgs/Bool e-stop
    [log]                       # MCAP log: path, flush_interval
    [testbed]                   # TestbedSpec (only read by ``biosteer testbed``)

    [[robots]]                  # RobotSpec, one table per robot, in array order
    name = "p1"                 # topics default to /p1/pose, /p1/cmd_vel, /p1/sonar

Every table is validated on load; unknown keys are errors naming the key and the allowed keys.
"""

from __future__ import annotations

import functools
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from biosteer.config.errors import ConfigError
from biosteer.config.loader import apply_overrides, load_dataclass
from biosteer.laws.base import Law
from biosteer.laws.registry import get_law
from biosteer.robots.controller import ControllerConfig
from biosteer.robots.safety import Arena, SafetyLimits
from biosteer.runtime.dds import DdsConfig
from biosteer.runtime.lab_checks import check_lab
from biosteer.scenarios.run import law_attrs, make_law
from biosteer.scenarios.spec import Scenario, check_law_run, load_law
from biosteer.testbed.config import TestbedConfig, testbed_config
from biosteer.units import FREQUENCY, TIME, to_si

MOCAP_KINDS = ("vicon", "optitrack", "qualisys", "vrpn")
POSE_KINDS = ("ros2", *MOCAP_KINDS)


@dataclass(frozen=True)
class RobotSpec:
    """One robot and its ROS 2 topics (empty topic = the default under ``/<name>/``).

    Attributes
    ----------
    name : str, robot name (also the default motion-capture rigid-body name).
    pose_topic : geometry_msgs/PoseStamped in (default ``/<name>/pose``).
    cmd_vel_topic : geometry_msgs/Twist out (default ``/<name>/cmd_vel``).
    sonar_topic : sensor_msgs/Range in, ``frame_id = "<name>/sonar_<k>"`` (default
        ``/<name>/sonar``).
    rigid_body : motion-capture body name (default ``name``).
    """

    name: str
    pose_topic: str = ""
    cmd_vel_topic: str = ""
    sonar_topic: str = ""
    rigid_body: str = ""

    def __post_init__(self) -> None:
        if not self.name or not self.name.replace("_", "").isalnum() or self.name[0].isdigit():
            raise ValueError(f"name: must be a ROS 2 name (letters, digits, _; not starting "
                             f"with a digit), got {self.name!r}")
        for key in ("pose_topic", "cmd_vel_topic", "sonar_topic"):
            value = getattr(self, key)
            if value and not value.startswith("/"):
                raise ValueError(f"{key}: must be an absolute ROS 2 topic like '/{value}', "
                                 f"got {value!r}")

    @property
    def pose(self) -> str:
        return self.pose_topic or f"/{self.name}/pose"

    @property
    def cmd_vel(self) -> str:
        return self.cmd_vel_topic or f"/{self.name}/cmd_vel"

    @property
    def sonar(self) -> str:
        return self.sonar_topic or f"/{self.name}/sonar"

    @property
    def body(self) -> str:
        return self.rigid_body or self.name


@dataclass(frozen=True)
class PoseSourceSpec:
    """Where poses come from.

    Attributes
    ----------
    kind : "ros2" (PoseStamped topics) or a motion-capture system read directly through the
        ``motioncapture`` package: vicon, optitrack, qualisys, vrpn.
    hostname : str, the motion-capture server (not used for ros2).
    timeout : s, a frame not delivered within it counts as a dropout (and the first frame must
        arrive within ``10 * timeout``).
    stamp : how a ros2 pose's age is judged: "header" (its ``header.stamp``; needs the
        motion-capture and control computers' clocks synchronised, e.g. chrony or PTP) or
        "arrival" (when the controller took it off the wire, at the tick: ages then read ~0
        and the watchdog counts periods without any new sample).
    """

    kind: str = field(default="ros2", metadata={"choices": POSE_KINDS})
    hostname: str = ""
    timeout: float = field(default=0.5, metadata={"unit": TIME})
    stamp: str = field(default="header", metadata={"choices": ("header", "arrival")})

    def __post_init__(self) -> None:
        if self.kind in MOCAP_KINDS and not self.hostname:
            raise ValueError(f"hostname: required for the motion-capture source {self.kind!r}")
        if not self.timeout > 0:
            raise ValueError(f"timeout: must be > 0 s, got {self.timeout!r}")


@dataclass(frozen=True)
class EstopSpec:
    """The latched e-stop: ``std_msgs/Bool`` on ``topic``; ``true`` from any source stops every
    robot until an operator's ``true`` on ``<topic>/release`` (``biosteer estop release``).
    ``heartbeat`` > 0 s makes it a dead man's switch: robots move only while a ``false`` has
    arrived on ``topic`` within that many seconds (0, the default: off)."""

    topic: str = "/estop"
    heartbeat: float = field(default=0.0, metadata={"unit": TIME})

    def __post_init__(self) -> None:
        if not self.topic.startswith("/"):
            raise ValueError(f"topic: must be an absolute ROS 2 topic, got {self.topic!r}")
        if not (isinstance(self.heartbeat, int | float) and 0 <= self.heartbeat <= 10):
            raise ValueError(f"heartbeat: must be in [0, 10] s (0 = off), got "
                             f"{self.heartbeat!r}")


@dataclass(frozen=True)
class LogSpec:
    """The MCAP log of ``deploy``: ``path`` ("" = no log; never written over, ``{time}`` the
    run's start, see ``runtime.bag.new_log_path``), chunks flushed every ``flush_interval`` s
    (what a crash can lose)."""

    path: str = ""
    flush_interval: float = field(default=0.5, metadata={"unit": TIME})

    def __post_init__(self) -> None:
        if not 0 < self.flush_interval <= 10:
            raise ValueError(f"flush_interval: must be in (0, 10] s, got {self.flush_interval!r}")


@dataclass(frozen=True)
class FaultSpec:
    """Faults the virtual test-bed injects into its pose stream (for tests of the safety layer).

    Attributes
    ----------
    drop : probability that a pose sample is dropped.
    duplicate : probability that a sample is sent twice.
    reorder : probability that a sample is held back and sent after the next one.
    delay : s, extra latency drawn uniformly in [0, delay] per sample.
    nan : probability that a sample carries NaN coordinates.
    blackout : ((robot, start s, stop s), ...): no pose at all for that robot in the window.
    """

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay: float = field(default=0.0, metadata={"unit": TIME})
    nan: float = 0.0
    blackout: tuple[tuple[Any, ...], ...] = field(default=(),
                                                  metadata={"unit_items": (None, TIME, TIME)})

    def __post_init__(self) -> None:
        for key in ("drop", "duplicate", "reorder", "nan"):
            value = getattr(self, key)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{key}: must be a probability in [0, 1], got {value!r}")
        if not self.delay >= 0:
            raise ValueError(f"delay: must be >= 0 s, got {self.delay!r}")
        for row in self.blackout:
            if not (isinstance(row[0], str) and row[1] < row[2]):
                raise ValueError(f"blackout: rows are [robot, start, stop] with start < stop, "
                                 f"got {list(row)!r}")


@dataclass(frozen=True)
class TestbedSpec:
    """The virtual test-bed process (``biosteer testbed``).

    Attributes
    ----------
    initial : scenario (built-in name or TOML path) whose initial state places the robots
        (its ``n_agents`` is set to the number of robots; random starts keep the test-bed's
        ``min_separation``); its own ``[testbed]`` table is the base of ``sim``.
    pose_rate : Hz, motion-capture rate: the simulation steps and poses are published at it
        (it overrides ``sim.rate_hz`` and ``sim.mocap.rate_hz``).
    sonar_rate : Hz, rate of the sonar ring (a whole divisor of ``pose_rate`` is used).
    cmd_timeout : s, a robot whose last cmd_vel is older than this stops (driver watchdog).
    seed : int, random seed of the simulation's noise and of the injected faults (default:
        the scenario's seed, as the in-process test-bed uses).
    faults : FaultSpec, faults injected into the published pose stream.
    sim : the simulated robots, a ``biosteer.testbed`` ``[testbed]`` table (backend
        "kinematic" or "mujoco", actuation_latency, arena, mocap noise / latency / dropouts,
        sonar noise, predator, ...), laid over the ``initial`` scenario's ``[testbed]`` table.
    """

    __test__ = False  # not a pytest test class

    initial: str = "tva-flocking"
    pose_rate: float = field(default=100.0, metadata={"unit": FREQUENCY})
    sonar_rate: float = field(default=10.0, metadata={"unit": FREQUENCY})
    cmd_timeout: float = field(default=0.5, metadata={"unit": TIME})
    seed: int | None = None
    faults: FaultSpec = field(default_factory=FaultSpec)
    sim: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key in ("pose_rate", "sonar_rate", "cmd_timeout"):
            if not getattr(self, key) > 0:
                raise ValueError(f"{key}: must be > 0, got {getattr(self, key)!r}")
        if self.sonar_rate > self.pose_rate:
            raise ValueError(f"sonar_rate: must not exceed pose_rate = {self.pose_rate:g} Hz, "
                             f"got {self.sonar_rate:g}")
        if not isinstance(self.sim, Mapping):
            raise ValueError("sim: expected a table")

    def sim_config(self, base: Mapping[str, Any] | None = None) -> TestbedConfig:
        """The ``TestbedConfig`` of the simulated robots: ``sim`` over ``base`` (a scenario's
        ``[testbed]`` table; sub-tables merged key by key), stepping and publishing at
        ``pose_rate``. The simulated lab has one clock, ``pose_rate``: a ``sim.rate_hz`` or
        ``sim.mocap.rate_hz`` that disagrees with it is an error naming both keys (the base
        scenario's own control rate is the controller's business, the lab's ``rate``)."""
        for key, value in (("rate_hz", self.sim.get("rate_hz")),
                           ("mocap.rate_hz", (self.sim.get("mocap") or {}).get("rate_hz"))):
            if value is not None and abs(to_si(value, FREQUENCY, f"testbed.sim.{key}")
                                         - self.pose_rate) > 1e-9 * self.pose_rate:
                raise ConfigError(f"testbed.sim.{key}: {value} disagrees with "
                                  f"testbed.pose_rate = {self.pose_rate:g} Hz, the simulated "
                                  f"lab's one clock; drop testbed.sim.{key}")
        table = dict(base or {})
        for key, value in self.sim.items():
            if isinstance(value, Mapping) and isinstance(table.get(key), Mapping):
                table[key] = {**table[key], **value}
            else:
                table[key] = value
        table["rate_hz"] = self.pose_rate
        period = 1.0 / self.pose_rate
        # the simulation's own default step (4 ms) need not divide the mocap period
        table.setdefault("physics_dt", period / max(1, round(period / 0.004)))
        table["mocap"] = {**dict(table.get("mocap") or {}), "rate_hz": self.pose_rate}
        return testbed_config(table, "testbed.sim")


@dataclass(frozen=True)
class Lab:
    """A validated LAB.toml (see the module docstring): the same checks whether it is loaded
    from a file or built in Python."""

    robots: tuple[RobotSpec, ...]
    law_name: str = field(metadata={"toml": False})
    law_params: Any = field(metadata={"toml": False})
    name: str = "lab"
    rate: float = field(default=25.0, metadata={"unit": FREQUENCY})
    duration: float = field(default=0.0, metadata={"unit": TIME})
    dds: DdsConfig = field(default_factory=DdsConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    arena: Arena = field(default_factory=Arena)
    pose_source: PoseSourceSpec = field(default_factory=PoseSourceSpec)
    estop: EstopSpec = field(default_factory=EstopSpec)
    log: LogSpec = field(default_factory=LogSpec)
    testbed: TestbedSpec = field(default_factory=TestbedSpec)
    text: str = field(default="", metadata={"toml": False})

    def __post_init__(self) -> None:
        robots, names = self.robots, self.names
        if len(robots) < 2:
            raise ValueError("robots: need at least two [[robots]] tables")
        if len(set(names)) != len(names):
            raise ValueError(f"robots: names must be unique, got {list(names)}")
        topics = [t for r in robots for t in (r.pose, r.cmd_vel, r.sonar)]
        clash = sorted({t for t in topics if topics.count(t) > 1})
        if clash:
            raise ValueError(f"robots: topics must differ between robots and roles, got "
                             f"{clash} more than once")
        spec = get_law(self.law_name)
        if 2 not in spec.dimensions:
            raise ValueError(f"law.name: {spec.name!r} has no planar form")
        if spec.n_agents is not None and len(robots) != spec.n_agents:
            raise ValueError(f"robots: law {spec.name!r} couples exactly {spec.n_agents} "
                             f"robots, got {len(robots)} ({', '.join(names)})")
        if not 0 < self.rate <= 1000:
            raise ValueError(f"rate: must be in (0, 1000] Hz, got {self.rate}")
        if not self.duration >= 0:
            raise ValueError(f"duration: must be >= 0 s (0 = until stopped), got "
                             f"{self.duration}")
        # K and its schedule against the robots (duration 0: until stopped)
        check_law_run(self.law_params, len(robots),
                      self.duration if self.duration > 0 else math.inf, "n_robots")
        for row in self.testbed.faults.blackout:
            if row[0] not in names:
                raise ValueError(f"testbed.faults.blackout: unknown robot {row[0]!r}; robots: "
                                 f"{', '.join(names)}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self.robots)

    @property
    def period(self) -> float:
        return 1.0 / self.rate

    @functools.cached_property
    def testbed_world(self) -> tuple[Scenario, TestbedConfig]:
        """What ``biosteer testbed`` simulates, validated once: the ``testbed.initial``
        scenario for this lab's robots and the simulation's ``TestbedConfig``."""
        from biosteer.scenarios.spec import load_scenario

        scenario = load_scenario(self.testbed.initial, [f"n_agents={len(self.robots)}"])
        return scenario, self.testbed.sim_config(scenario.testbed)

    def build_law(self) -> Law:
        """The law named in ``[law]``; parameters that depend on the initial state (MMC's
        ``E_d``) are resolved from the first state it sees: the robots' real start."""
        return make_law(get_law(self.law_name), self.law_params)


def lab_attrs(lab: Lab) -> dict[str, Any]:
    """The metadata of a lab session, made once for ``deploy``'s result and its MCAP log:
    ``lab`` (the TOML that ran), ``law``, ``law_<field>`` for each law parameter (SI),
    ``rate_hz``, ``controller_speed`` (m/s, one value or one per robot), ``biosteer_version``.
    Analysis reads these (``mu_of``, ``nominal_speed_of``), never the TOML text."""
    from biosteer import __version__

    speeds = [float(v) for v in lab.controller.speeds(len(lab.robots))]
    return {"lab": lab.text, "law": lab.law_name, **law_attrs(lab.law_params),
            "rate_hz": lab.rate,
            "controller_speed": speeds[0] if len(set(speeds)) == 1 else speeds,
            "biosteer_version": __version__}


def lab_from_table(table: Mapping[str, Any], text: str = "") -> Lab:
    """Validate a LAB table with the dataclass loader; errors are ``ConfigError`` naming the
    dotted key. The control period is given once: ``rate`` ("25 Hz") or ``dt`` ("0.04 s")."""
    rest = {k: v for k, v in table.items() if k != "law"}
    if "dt" in rest:
        if "rate" in rest:
            raise ConfigError("dt: the control period is given once, as rate (\"25 Hz\") or "
                              "as dt (\"0.04 s\"), not both")
        try:
            rest["rate"] = 1.0 / to_si(rest.pop("dt"), TIME, "dt")
        except (ValueError, ZeroDivisionError) as err:
            raise ConfigError(f"dt: must be a time > 0 s ({err})") from None
    spec, params = load_law(table.get("law"))
    lab = load_dataclass(Lab, rest, given={"law_name": spec.name, "law_params": params,
                                           "text": text})
    check_lab(lab)  # what the safety layer bounds: robot count, watchdog, driver timeout
    if "testbed" in table:
        _ = lab.testbed_world  # validated now, with its path, and kept
    return lab


def load_lab(path: str | Path, overrides: Sequence[str] = ()) -> Lab:
    """Read and validate a LAB.toml file, with ``key=value`` overrides (``dds.domain_id=7``)."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"lab: no such file {str(p)!r}")
    text = p.read_text()
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{p}: not valid TOML: {err}") from None
    table = apply_overrides(table, overrides)
    if overrides:
        # what runs is the file with the overrides: record that, not the file alone
        import tomli_w

        text = (f"# {p.name} with --set {' --set '.join(overrides)}\n"
                + tomli_w.dumps(table))
    return lab_from_table(table, text)
