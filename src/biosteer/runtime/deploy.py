"""``biosteer deploy LAB.toml``: the control loop on robots over ROS 2, with safety and logs.

``deploy(lab)`` builds the ROS 2 backend (poses from DDS or straight from the motion-capture
system), wraps it in the safety layer, and runs ``biosteer.robots.loop.run_control_loop`` at
the lab's rate. Each tick's compute time, lateness (the jitter of the deadline schedule) and
pose ages are measured, logged to MCAP and summarised in ``TimingSummary``. Whatever ends the
run (its duration, SIGINT, SIGTERM, an exception, losing every pose for ``lost_timeout`` s),
every robot is sent a zero command before ``deploy`` returns or raises.
"""

from __future__ import annotations

import math
import sys
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from biosteer.robots.protocol import EstopBackend, PoseBatch, RobotBackend, WallClockBackend
from biosteer.robots.safety import SafeBackend
from biosteer.runtime.bag import run_log_path
from biosteer.runtime.lab import Lab, lab_attrs
from biosteer.runtime.rosout import INFO, WARN
from biosteer.simulate.engine import n_steps_for


@dataclass(frozen=True)
class TimingSummary:
    """Percentiles of a run's per-tick timing, s.

    Attributes
    ----------
    ticks : int, ticks run.
    compute_p50, compute_p99 : law + controller compute time.
    lateness_p50, lateness_p99 : tick start minus its deadline (jitter).
    pose_age_p50, pose_age_p99 : tick start minus capture time of the poses used.
    """

    ticks: int
    compute_p50: float
    compute_p99: float
    lateness_p50: float
    lateness_p99: float
    pose_age_p50: float
    pose_age_p99: float

    @classmethod
    def of(cls, ds: xr.Dataset) -> TimingSummary:
        def pct(name: str, q: float) -> float:
            values = np.asarray(ds[name].values, dtype=float).ravel()
            values = values[np.isfinite(values)]
            return float(np.percentile(values, q)) if values.size else math.nan

        return cls(int(ds.sizes["time"]), pct("compute_time", 50), pct("compute_time", 99),
                   pct("lateness", 50), pct("lateness", 99), pct("pose_age", 50),
                   pct("pose_age", 99))

    def lines(self) -> list[str]:
        ms = 1e3
        return [
            f"ticks             {self.ticks}",
            f"compute  p50/p99  {self.compute_p50 * ms:.3f} / {self.compute_p99 * ms:.3f} ms",
            f"lateness p50/p99  {self.lateness_p50 * ms:.3f} / {self.lateness_p99 * ms:.3f} ms",
            f"pose age p50/p99  {self.pose_age_p50 * ms:.3f} / {self.pose_age_p99 * ms:.3f} ms",
        ]


class LostPoses(RuntimeError):
    """Every robot's pose has been stale for longer than ``lost_timeout``; the robots are
    stopped and ``dataset`` holds the run up to then (as ``deploy`` would have returned it)."""

    def __init__(self, message: str, dataset: xr.Dataset | None = None) -> None:
        super().__init__(message)
        self.dataset = dataset


class StoppedBeforeStart(RuntimeError):
    """A run until stopped got its stop signal before the first poses arrived: nothing ran
    (every robot was sent zero)."""


DRIVER_WARNING = ("deploy: if this process dies (SIGKILL, power) only the robots' drivers can "
                  "stop them: each driver needs its own cmd_vel timeout (e.g. 0.5 s)")
"""Printed at the start of every deploy."""


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


@dataclass
class DeployState:
    """What ``deploy`` tracks from tick to tick (one object instead of closure dicts).

    Attributes
    ----------
    names : robot names.
    wall_offset : s, UNIX time minus the backend's clock (0 for simulated backends).
    lost_timeout : s, a robot without a fresh pose this long is reported (and stays stopped).
    t0 : backend-clock time of tick 0 (NaN before the first tick).
    last_fresh : (n,) backend-clock time each robot last had a fresh pose (NaN: never).
    lost : (n,) bool, robots reported lost and not yet back.
    sent_v, sent_w : per tick, the commands after the safety layer.
    watchdog_ticks : (n,) int, ticks a robot was stopped by its watchdog.
    sonar_held : per tick, (n,) bool, the robots held because none of their sonars was heard.
    estop_ticks : int, ticks with the e-stop engaged (every robot stopped).
    estop : per tick, whether the e-stop was engaged.
    lost_all : the message when every robot was lost ("" otherwise).
    shown : Counter, the safety layer's notices already reported (a multiset: the audit
        merges several sources' notices, each growing on its own).
    estop_shown : int, e-stop events already reported.
    rosout : called with (level, line) for each line reported, or None (``runtime.rosout``).
    """

    names: tuple[str, ...]
    wall_offset: float
    lost_timeout: float
    t0: float = math.nan
    last_fresh: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lost: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    sent_v: list[np.ndarray] = field(default_factory=list)
    sent_w: list[np.ndarray] = field(default_factory=list)
    watchdog_ticks: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    sonar_held: list[np.ndarray] = field(default_factory=list)
    estop_ticks: int = 0
    estop: list[bool] = field(default_factory=list)
    lost_all: str = ""
    shown: Counter[str] = field(default_factory=Counter)
    estop_shown: int = 0
    rosout: Callable[[int, str], None] | None = None

    def __post_init__(self) -> None:
        n = len(self.names)
        self.last_fresh = np.full(n, math.nan)
        self.lost = np.zeros(n, dtype=bool)
        self.watchdog_ticks = np.zeros(n, dtype=np.int64)

    def record(self, safe: SafeBackend, now: float, report: Callable[[str], None],
               estop_events: Sequence[str] = ()) -> None:
        """Book one tick: commands sent, freshness, robots lost or back, new notices."""
        cmd = safe.last_command
        self.sent_v.append(np.array(cmd.forward_speed, dtype=float))
        self.sent_w.append(np.array(cmd.turn_rate, dtype=float))
        fresh = safe.fresh
        self.estop_ticks += int(safe.estop_engaged)
        self.estop.append(bool(safe.estop_engaged))
        self.watchdog_ticks += (~fresh).astype(np.int64)
        self.sonar_held.append(safe.sonar.silent.copy())
        self.last_fresh = np.where(fresh | np.isnan(self.last_fresh), now, self.last_fresh)
        for i in np.nonzero(fresh & self.lost)[0]:
            self.say(report, INFO, f"deploy: {self.names[i]}: fresh poses again")
            self.lost[i] = False
        gone = ~fresh & ~self.lost & (now - self.last_fresh > self.lost_timeout)
        for i in np.nonzero(gone)[0]:
            self.say(report, WARN, f"deploy: {self.names[i]}: no fresh pose for "
                     f"{self.lost_timeout:g} s; stopped until its poses return")
            self.lost[i] = True
        notices = safe.audit.notices
        waiting = Counter(notices)
        for line in notices:
            if waiting[line] > self.shown[line]:
                self.say(report, WARN, f"deploy: {line}")
                self.shown[line] += 1
        for line in estop_events[self.estop_shown:]:
            self.say(report, WARN, f"deploy: {line}")
        self.estop_shown = len(estop_events)

    def say(self, report: Callable[[str], None], level: int, line: str) -> None:
        """``line`` to the operator, and to ``/rosout`` at ``level`` when it is on."""
        report(line)
        if self.rosout is not None:
            self.rosout(level, line)

    def all_lost(self, now: float) -> bool:
        """True (and ``lost_all`` set) once no robot has had a fresh pose for
        ``lost_timeout``."""
        last = np.nanmax(self.last_fresh) if np.any(np.isfinite(self.last_fresh)) else math.nan
        if not math.isnan(last) and now - last > self.lost_timeout:
            self.lost_all = f"no fresh pose from any robot for {self.lost_timeout:g} s: stopped"
            return True
        return False


def deploy(
    lab: Lab,
    *,
    duration: float | None = None,
    log_path: str | Path | None = None,
    backend: RobotBackend | None = None,
    viewer: Any = None,
    lost_timeout: float = 2.0,
    start_timeout: float = 30.0,
    on_tick: Callable[[Any], None] | None = None,
    report: Callable[[str], None] = _stderr,
) -> xr.Dataset:
    """Run the lab's law on its robots.

    Parameters
    ----------
    lab : Lab (robots, topics, law, rate, limits, arena, pose source, log settings); checked
        with ``check_lab`` before anything connects.
    duration : s, overrides ``lab.duration``; 0 or ``math.inf``: run until SIGINT / SIGTERM
        (the first signal ends the run after its tick and the run's Dataset is returned, its
        ``stopped_by`` attribute naming the signal; a second one raises ``Shutdown``; a first
        one before the first poses raises ``StoppedBeforeStart``).
    log_path : MCAP file or rosbag2 folder, refused if it holds a log already (``{time}``: the
        start time, see ``runtime.bag.new_log_path``); None: ``lab.log.path``; "": no log.
    backend : the robots; default ``Ros2Backend.from_lab(lab)`` (DDS configured from
        ``lab.dds``).
    viewer : optional ``RerunViewer`` that each tick is streamed to.
    lost_timeout : s, a robot without a fresh pose this long is reported (it is stopped by
        the watchdog); ``LostPoses`` is raised (after stopping every robot) when no robot has
        had a fresh pose for this long.
    start_timeout : s to wait for every robot's first pose.
    on_tick : called with each ``TickRecord`` after logging.
    report : called with each line for the operator (default: stderr): the driver warning,
        rejection notices, robots lost and back, e-stop events.

    Returns
    -------
    The loop's Dataset (see ``run_control_loop``) plus ``sent_forward_speed`` and
    ``sent_turn_rate`` (time, agent): the commands after the safety layer, ``estop_engaged``
    (time), ``pose_rejections`` (agent, cause), ``watchdog_ticks`` (agent),
    ``sonar_held`` (time, agent), ``sonar_held_ticks`` (agent) and the ``estop_ticks``
    attribute.
    Raises ``DdsFailure`` when DDS fails mid-run (every reachable robot sent zero first).
    """
    from biosteer.robots.loop import run_control_loop
    from biosteer.robots.pose_audit import REJECTION_CAUSES
    from biosteer.robots.safety import SafeBackend, StopRequest
    from biosteer.runtime.lab_checks import check_lab

    check_lab(lab)
    run_for = lab.duration if duration is None else duration
    if not run_for >= 0:
        raise ValueError(f"duration: must be >= 0 s (0 = until stopped), got {run_for}")
    stop = StopRequest() if run_for in (0.0, math.inf) else None
    if stop is None:
        # refused before connecting to anything: an uneven or too short duration
        if run_for < lab.period:
            raise ValueError(f"duration: {run_for:g} s is shorter than one control period "
                             f"({lab.period:g} s); 0 runs until stopped")
        n_steps_for(run_for, lab.period)
    path = run_log_path(lab.log.path, log_path, "log_path")
    logger = None
    if path is not None:
        from biosteer.runtime.mcap_log import McapLogger

        logger = McapLogger(path, lab.names, lab.log.flush_interval,
                            metadata={k: str(v) for k, v in lab_attrs(lab).items()})
    report(DRIVER_WARNING)
    rosout = None
    try:
        if backend is None:
            from biosteer.runtime import dds
            from biosteer.runtime.ros2_backend import Ros2Backend
            from biosteer.runtime.rosout import Rosout

            dds.configure(lab.dds)
            rosout = Rosout(lab.dds)
            rosout.log(WARN, DRIVER_WARNING)
            backend = Ros2Backend.from_lab(lab, wait=start_timeout)
        if isinstance(backend, EstopBackend):
            backend.settle_estop()  # a held e-stop reaches us before anything moves
        if lab.controller.sonar_avoid:
            from biosteer.robots.sonar_watch import wait_for_sonar

            wait_for_sonar(backend)  # the rings a tick would otherwise miss (at most 2 s)
    except BaseException:
        if logger is not None:
            logger.close()
        raise
    safe = SafeBackend(backend, lab.period, lab.limits, lab.arena,
                       estop=backend.estop_engaged if isinstance(backend, EstopBackend) else None,
                       sonar_required=lab.controller.sonar_avoid)
    wall = isinstance(backend, WallClockBackend)
    offset = backend.wall_offset if isinstance(backend, WallClockBackend) else 0.0
    state = DeployState(lab.names, float(offset), lost_timeout,
                        rosout=None if rosout is None else rosout.log)
    events: Callable[[], Sequence[str]] = (backend.estop_events
                                           if isinstance(backend, EstopBackend) else tuple)

    def tick(rec: Any) -> None:
        now = safe.now()
        if math.isnan(state.t0):
            # a simulated clock stands still while the law computes: only a wall clock ran on
            # (a slow first tick on a simulated one put the log's stamps before 0: MCAP's
            # unsigned times then failed the log's close)
            state.t0 = now - rec.t - rec.lateness_s - (rec.compute_time_s if wall else 0.0)
        state.record(safe, now, report, events())
        if logger is not None:
            poses = rec.poses
            unix = PoseBatch(poses.position, poses.heading, poses.stamp + state.wall_offset,
                             poses.valid)
            logger.log_tick(state.wall_offset + state.t0 + rec.t + rec.lateness_s, rec.t,
                            unix, safe.last_command, rec.diagnostics, rec.compute_time_s,
                            rec.lateness_s)
        if viewer is not None:
            viewer.log_tick(rec.t, rec.poses, rec.diagnostics)
        if on_tick is not None:
            on_tick(rec)

    def should_stop() -> bool:
        return state.all_lost(safe.now()) or (stop is not None and stop())

    try:
        with safe.guard(stop):
            try:
                ds = run_control_loop(safe, lab.build_law(), lab.controller, rate_hz=lab.rate,
                                      duration=math.inf if stop is not None else run_for,
                                      on_tick=tick, should_stop=should_stop,
                                      start_timeout=start_timeout,
                                      attrs={**lab_attrs(lab),
                                             "backend": type(backend).__name__})
            except RuntimeError as err:
                if stop is not None and stop() and "first poses" in str(err):
                    raise StoppedBeforeStart(f"{stop.name} before the first poses arrived: "
                                             "nothing ran; every robot stopped") from None
                raise
    finally:
        if logger is not None:
            logger.close()
    a = ("time", "agent")
    audit = safe.audit
    counts = np.array([audit.counts.get(c, np.zeros(len(lab.names), dtype=np.int64))
                       for c in REJECTION_CAUSES], dtype=np.int64).T
    ds = ds.assign(
        sent_forward_speed=(a, np.asarray(state.sent_v)[: ds.sizes["time"]], {"units": "m/s"}),
        sent_turn_rate=(a, np.asarray(state.sent_w)[: ds.sizes["time"]], {"units": "rad/s"}),
        pose_rejections=(("agent", "rejection_cause"), counts,
                         {"long_name": "pose samples rejected by the safety layer"}),
        watchdog_ticks=(("agent",), state.watchdog_ticks,
                        {"long_name": "ticks stopped by the pose watchdog"}),
        sonar_held=(a, np.asarray(state.sonar_held, dtype=bool)[: ds.sizes["time"]],
                    {"long_name": "held still: none of the robot's sonars was heard"}),
        sonar_held_ticks=(("agent",), _held_ticks(state.sonar_held, len(lab.names)),
                          {"long_name": "ticks held still because none of the robot's "
                                        "sonars was heard"}),
        estop_engaged=(("time",), np.asarray(state.estop, dtype=bool)[: ds.sizes["time"]],
                       {"long_name": "the e-stop was engaged (every robot sent zero)"}),
    ).assign_coords(rejection_cause=list(REJECTION_CAUSES))
    ds.attrs["estop_ticks"] = state.estop_ticks
    if stop is not None:
        ds.attrs["stopped_by"] = stop.name
    if state.lost_all:
        ds.attrs["stopped_by"] = "lost poses"
        raise LostPoses(state.lost_all, ds)
    return ds


def _held_ticks(held: Sequence[np.ndarray], n: int) -> np.ndarray:
    """(n,) int, ticks each robot was held for want of sonar (every recorded tick)."""
    if not held:
        return np.zeros(n, dtype=np.int64)
    return np.asarray(held, dtype=np.int64).sum(axis=0)
