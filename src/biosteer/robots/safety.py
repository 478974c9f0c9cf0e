"""The safety layer: a ``RobotBackend`` wrapped around any other one.

``SafeBackend(inner, ...)`` satisfies ``RobotBackend`` itself, so the control loop runs
unaware of it. It

- rejects pose samples that are NaN or infinite, outside the arena, stamped ahead of the
  controller's clock by more than ``max_stamp_skew``, older than the newest accepted one
  (reordered), carrying the accepted one's stamp with other content, or implying a speed the
  robot cannot drive (teleports; a new track is accepted after ``reacquire_time`` of
  consistent samples); every rejection is counted per robot and cause (``audit``);
- judges a pose's age on the inner backend's clock (monotonic for real robots): a stamp may
  make a pose older, never fresher than its arrival;
- runs a per-robot watchdog: a robot whose newest accepted pose is older than
  ``stale_periods`` control periods gets a zero command until fresh poses return; the batch
  handed on keeps its last good pose, so the law always sees finite numbers;
- replaces any non-finite command by zero, saturates speeds (forward only unless
  ``allow_reverse``) and turning rates, bounds each wheel's speed and acceleration by the robot
  model (``SafetyLimits`` itself may not exceed the model);
- with ``sonar_required``, holds still a robot none of whose sonars was heard lately
  (``SonarWatch``: its avoidance would be blind);
- stops every robot while the e-stop is engaged;
- inside ``guard()``, turns SIGINT and SIGTERM into an exception and sends zero to every robot
  whenever the block is left by an exception (or normally).
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from types import FrameType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from biosteer.robots.model import PIONEER_3DX, RobotModel
from biosteer.robots.pose_audit import PoseAudit
from biosteer.robots.protocol import AuditedSource, Command, PoseBatch, RobotBackend
from biosteer.robots.sonar_watch import SonarWatch
from biosteer.units import ANGLE, LENGTH, SPEED, TIME, TURN_RATE, Dimension

FloatArray = NDArray[np.float64]
ACCELERATION = Dimension(1, -2, "acceleration")


@dataclass(frozen=True)
class Arena:
    """The rectangle (world frame, m) outside which a pose is rejected as a tracking error."""

    x_min: float = field(default=-10.0, metadata={"unit": LENGTH})
    x_max: float = field(default=10.0, metadata={"unit": LENGTH})
    y_min: float = field(default=-10.0, metadata={"unit": LENGTH})
    y_max: float = field(default=10.0, metadata={"unit": LENGTH})

    def __post_init__(self) -> None:
        for name in ("x_min", "x_max", "y_min", "y_max"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
                value
            ):
                raise ValueError(f"{name}: must be a finite number of metres, got {value!r}")
        if not self.x_min < self.x_max:
            raise ValueError(f"x_max: must exceed x_min = {self.x_min}, got {self.x_max}")
        if not self.y_min < self.y_max:
            raise ValueError(f"y_max: must exceed y_min = {self.y_min}, got {self.y_max}")

    def contains(self, position: FloatArray) -> NDArray[np.bool_]:
        """(n,) bool for ``position`` (n, 2) m."""
        x, y = position[:, 0], position[:, 1]
        return (x >= self.x_min) & (x <= self.x_max) & (y >= self.y_min) & (y <= self.y_max)


def _number(name: str, value: Any, unit: str, lo: float, hi: float,
            lo_open: bool = True) -> float:
    """``value`` as a float in ``(lo, hi]`` (``[lo, hi]`` without ``lo_open``), or ValueError
    starting with ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name}: must be a finite number of {unit}, got {value!r}")
    if math.isinf(hi) and value <= lo:
        raise ValueError(f"{name}: must be a finite number > {lo:g} {unit}, got {value!r}")
    if (value <= lo if lo_open else value < lo) or value > hi:
        left = "(" if lo_open else "["
        raise ValueError(f"{name}: must be in {left}{lo:g}, {hi:g}] {unit}, got {value!r}")
    return float(value)


MAX_STALE_PERIODS = 50
"""Upper bound of ``stale_periods`` (a robot blind for 2 s at 25 Hz must have stopped)."""


@dataclass(frozen=True)
class SafetyLimits:
    """Command limits, the watchdog and the pose checks, all bounded by the robot model.

    Attributes
    ----------
    max_speed : m/s, forward speed is clipped to ``[0, max_speed]`` (``[-max_speed,
        max_speed]`` with ``allow_reverse``); at most the robot model's ``max_speed``.
    max_turn_rate : rad/s, ``|turning rate|`` is clipped to it; at most the model's.
    stale_periods : int, 1..50, a robot whose newest accepted pose is older than this many
        control periods is stopped (3).
    max_accel : m/s^2 per wheel, how fast a wheel's commanded speed may change between two
        ticks (a stop is never limited); at most the model's ``max_accel`` (its default).
    allow_reverse : bool, whether a negative forward speed may be sent (False).
    max_stamp_skew : s, a pose stamped further ahead of the controller's clock is rejected as
        from the future (0.05 s); one ahead by less counts as captured now.
    quaternion_tolerance : a pose whose quaternion norm differs from 1 by more is rejected.
    max_tilt : rad, a pose tilted further from upright is rejected (15 deg: ground robots).
    teleport_margin : m, a pose further from the last accepted one than the robot can drive
        in the time between their stamps (model ``max_speed``) plus this is a teleport.
    reacquire_time : s, after teleports a new track is accepted once it has been consistent
        (each sample reachable from the previous one) for this long, over at least 3 samples.
    robot : RobotModel bounding all of the above (not a lab-file key).
    """

    max_speed: float = field(default=0.3, metadata={"unit": SPEED})
    max_turn_rate: float = field(default=PIONEER_3DX.omega_sat, metadata={"unit": TURN_RATE})
    stale_periods: int = 3
    max_accel: float = field(default=PIONEER_3DX.max_accel, metadata={"unit": ACCELERATION})
    allow_reverse: bool = False
    max_stamp_skew: float = field(default=0.05, metadata={"unit": TIME})
    quaternion_tolerance: float = 0.01
    max_tilt: float = field(default=math.radians(15.0), metadata={"unit": ANGLE})
    teleport_margin: float = field(default=0.05, metadata={"unit": LENGTH})
    reacquire_time: float = field(default=0.5, metadata={"unit": TIME})
    robot: RobotModel = field(default=PIONEER_3DX, metadata={"toml": False})

    def __post_init__(self) -> None:
        model = self.robot
        if not isinstance(model, RobotModel):
            raise ValueError(f"robot: must be a RobotModel, got {model!r}")
        _number("max_speed", self.max_speed, "m/s", 0.0, math.inf)
        if self.max_speed > model.max_speed:
            raise ValueError(f"max_speed: {self.max_speed:g} m/s exceeds the robot model's "
                             f"{model.max_speed:g} m/s ({model.name})")
        _number("max_turn_rate", self.max_turn_rate, "rad/s", 0.0, math.inf)
        if self.max_turn_rate > model.max_turn_rate:
            raise ValueError(f"max_turn_rate: {math.degrees(self.max_turn_rate):g} deg/s exceeds "
                             f"the robot model's {math.degrees(model.max_turn_rate):g} deg/s "
                             f"({model.name})")
        _number("max_accel", self.max_accel, "m/s^2", 0.0, math.inf)
        if self.max_accel > model.max_accel:
            raise ValueError(f"max_accel: {self.max_accel:g} m/s^2 exceeds the robot model's "
                             f"{model.max_accel:g} m/s^2 ({model.name})")
        if isinstance(self.stale_periods, bool) or not isinstance(self.stale_periods, int) or (
            not 1 <= self.stale_periods <= MAX_STALE_PERIODS
        ):
            raise ValueError(f"stale_periods: must be a whole number in 1..{MAX_STALE_PERIODS}, "
                             f"got {self.stale_periods!r}")
        if not isinstance(self.allow_reverse, bool):
            raise ValueError(f"allow_reverse: must be true or false, got {self.allow_reverse!r}")
        _number("max_stamp_skew", self.max_stamp_skew, "s", 0.0, 1.0, lo_open=False)
        _number("quaternion_tolerance", self.quaternion_tolerance, "", 0.0, 0.5)
        _number("max_tilt", self.max_tilt, "rad", 0.0, 0.5 * math.pi)
        _number("teleport_margin", self.teleport_margin, "m", 0.0, 5.0, lo_open=False)
        _number("reacquire_time", self.reacquire_time, "s", 0.0, 10.0)

    @property
    def min_speed(self) -> float:
        """The lowest forward speed sent: 0, or ``-max_speed`` with ``allow_reverse``."""
        return -self.max_speed if self.allow_reverse else 0.0


def sanitize(command: Command, limits: SafetyLimits) -> Command:
    """Non-finite entries -> 0, then speeds and turning rates clipped to the limits (forward
    only unless ``allow_reverse``), then both scaled down together until neither wheel exceeds
    the robot model's ``max_wheel_speed``."""
    v = np.nan_to_num(np.asarray(command.forward_speed, dtype=float), nan=0.0, posinf=0.0,
                      neginf=0.0)
    w = np.nan_to_num(np.asarray(command.turn_rate, dtype=float), nan=0.0, posinf=0.0,
                      neginf=0.0)
    v = np.clip(v, limits.min_speed, limits.max_speed)
    w = np.clip(w, -limits.max_turn_rate, limits.max_turn_rate)
    half = 0.5 * limits.robot.axle_track
    wheel = np.abs(v) + np.abs(w) * half
    scale = np.minimum(1.0, limits.robot.max_wheel_speed / np.maximum(wheel, 1e-12))
    return Command(v * scale, w * scale)


def limit_acceleration(command: Command, previous: Command, limits: SafetyLimits,
                       dt: float) -> Command:
    """``command`` moved from ``previous`` by at most ``max_accel * dt`` per wheel: the change
    of (speed, turning rate) is scaled down as one, so the path's curvature is kept."""
    v0 = np.asarray(previous.forward_speed, dtype=float)
    w0 = np.asarray(previous.turn_rate, dtype=float)
    dv = np.asarray(command.forward_speed, dtype=float) - v0
    dw = np.asarray(command.turn_rate, dtype=float) - w0
    half = 0.5 * limits.robot.axle_track
    worst = np.maximum(np.abs(dv - dw * half), np.abs(dv + dw * half))
    scale = np.minimum(1.0, limits.max_accel * dt / np.maximum(worst, 1e-12))
    return Command(v0 + scale * dv, w0 + scale * dw)


def quaternion_problem(w: float, x: float, y: float, z: float,
                       limits: SafetyLimits) -> str | None:
    """Why a pose's orientation quaternion is unusable (a rejection cause), or None.

    ``"non_finite"``, ``"bad_quaternion"`` (norm off 1 by more than ``quaternion_tolerance``:
    the zero quaternion, garbage) or ``"tilted"`` (body z axis more than ``max_tilt`` from
    the world's: not a ground robot standing on the floor).
    """
    q = (w, x, y, z)
    if not all(math.isfinite(c) for c in q):
        return "non_finite"
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > limits.quaternion_tolerance:
        return "bad_quaternion"
    w, x, y, z = (c / norm for c in q)
    cos_tilt = 1.0 - 2.0 * (x * x + y * y)  # z component of the body's z axis
    if cos_tilt < math.cos(limits.max_tilt):
        return "tilted"
    return None


class Shutdown(Exception):
    """Raised inside ``SafeBackend.guard()`` when SIGINT or SIGTERM arrives."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"received {signal.Signals(signum).name}")
        self.signum = signum


@dataclass
class StopRequest:
    """Set by the first SIGINT / SIGTERM of a run until stopped (``SafeBackend.guard``)."""

    signum: int | None = None

    def __call__(self) -> bool:
        """True once a stop was asked for (usable as the loop's ``should_stop``)."""
        return self.signum is not None

    @property
    def name(self) -> str:
        """The signal's name, e.g. ``"SIGINT"`` ("" before any)."""
        return "" if self.signum is None else signal.Signals(self.signum).name


class TeleportGate:
    """The implied-speed check between accepted poses, with its way back.

    A sample further from the last accepted pose than the robot can drive in the time between
    their stamps (model ``max_speed``, plus ``teleport_margin``) is a ``"teleport"``. The
    rejected samples form a candidate track; once it has been consistent (each sample
    reachable from the one before) for ``reacquire_time`` over at least 3 samples, its newest
    sample is accepted (a notice goes to ``audit``). A genuine sample near the last accepted
    pose drops the candidate.
    """

    def __init__(self, limits: SafetyLimits, audit: PoseAudit) -> None:
        self.limits = limits
        self.audit = audit
        # per robot: candidate track after a teleport (x, y, t, t_start, count)
        self._track = np.full((len(audit.names), 5), np.nan)

    def reachable(self, start: FloatArray, t0: float, pos: FloatArray, t1: float) -> bool:
        """Whether the robot can drive from ``start`` at ``t0`` to ``pos`` at ``t1``."""
        reach = self.limits.robot.max_speed * (t1 - t0) + self.limits.teleport_margin
        return bool(math.hypot(pos[0] - start[0], pos[1] - start[1]) <= reach)

    def check(self, i: int, pos: FloatArray, last: FloatArray, last_t: float,
              t: float) -> str | None:
        """None to accept robot ``i``'s sample at ``pos``, ``t`` after ``last`` at ``last_t``
        (or to accept a re-acquired track), else ``"teleport"``."""
        if self.reachable(last, last_t, pos, t):
            self._track[i] = np.nan
            return None
        track = self._track[i]
        if math.isfinite(track[2]) and t > track[2] and self.reachable(track[:2], track[2],
                                                                       pos, t):
            self._track[i] = (pos[0], pos[1], t, track[3], track[4] + 1)
        else:
            self._track[i] = (pos[0], pos[1], t, t, 1)
        track = self._track[i]
        if track[4] >= 3 and track[2] - track[3] >= self.limits.reacquire_time:
            self._track[i] = np.nan
            self.audit.notices.append(
                f"{self.audit.names[i]}: pose re-acquired at ({pos[0]:.2f}, {pos[1]:.2f}) m "
                f"after teleports (a track consistent for {self.limits.reacquire_time:g} s)")
            return None
        return "teleport"


class SafeBackend:
    """``RobotBackend`` wrapper enforcing pose validation, the watchdog, limits and e-stop.

    Parameters
    ----------
    inner : the backend actually talking to the robots. Its ``now()`` must be a monotonic
        clock (``Ros2Backend``'s is ``time.monotonic``; a simulation's is its own time) and its
        pose stamps on that clock. An ``audit`` attribute (``PoseAudit``), where it has one,
        is merged into ``audit``.
    period : s, control period (watchdog unit).
    limits : SafetyLimits.
    arena : Arena.
    estop : optional ``() -> bool``, True while the emergency stop is engaged (an exception
        from it counts as engaged).
    sonar_required : hold still (send zero to) a robot whose every sonar went unheard at the
        last ``read_ranges`` (all ``nan``: its avoidance would be blind), see ``SonarWatch``.
    """

    def __init__(self, inner: RobotBackend, period: float, limits: SafetyLimits | None = None,
                 arena: Arena | None = None, estop: Callable[[], bool] | None = None,
                 sonar_required: bool = False) -> None:
        if not period > 0:
            raise ValueError(f"period: must be > 0 s, got {period!r}")
        self.inner = inner
        self.period = float(period)
        self.limits = limits or SafetyLimits()
        self.arena = arena or Arena()
        self.estop = estop
        n = len(inner.names)
        self._position = np.zeros((n, 2))
        self._heading = np.zeros(n)
        self._stamp = np.full(n, -np.inf)  # of the accepted pose, never after its arrival
        self._raw = np.full(n, -np.inf)  # its stamp as the inner backend gave it
        self._examined = np.full((n, 4), np.nan)  # (stamp, x, y, heading) last looked at
        self._fresh = np.zeros(n, dtype=bool)
        self._audit = PoseAudit(tuple(inner.names))
        self.gate = TeleportGate(self.limits, self._audit)
        """The implied-speed check and its re-acquisition rule."""
        self.sonar = SonarWatch(inner.names, sonar_required, self._audit)
        """The robots held for want of sonar (``sonar.silent``)."""
        self.estop_engaged = False
        """Whether the e-stop was engaged at the last ``send``."""
        self.last_command = Command(np.zeros(n), np.zeros(n))
        """The command last handed to ``inner`` (after the safety layer)."""
        self._lock = threading.Lock()

    @property
    def names(self) -> tuple[str, ...]:
        """The inner backend's robot names."""
        return self.inner.names

    def now(self) -> float:
        """The inner backend's (monotonic) clock, s."""
        return self.inner.now()

    def wait_until(self, t: float) -> None:
        """The inner backend's ``wait_until``."""
        self.inner.wait_until(t)

    def read_ranges(self) -> FloatArray:
        """The inner backend's sonar ranges (``sonar`` notes the robots none was heard of)."""
        ranges = np.asarray(self.inner.read_ranges(), dtype=float)
        self.sonar.observe(ranges, self.now())
        return ranges

    @property
    def fresh(self) -> NDArray[np.bool_]:
        """(n,) bool: robots whose pose passed the watchdog at the last ``read_poses``."""
        return self._fresh.copy()

    @property
    def audit(self) -> PoseAudit:
        """Rejections so far (this layer's and the inner backend's), per robot and cause."""
        inner = self.inner.audit if isinstance(self.inner, AuditedSource) else None
        return self._audit.merged(inner)

    @property
    def rejected(self) -> NDArray[np.int64]:
        """(n,) int, pose samples rejected so far (every cause), each counted once however
        many ticks it stays the newest."""
        return self.audit.total()

    def read_poses(self) -> PoseBatch:
        """The newest accepted pose of every robot.

        ``valid`` is True where the inner backend's pose is valid, was accepted (or is the
        accepted one again) and passes the watchdog; the positions and headings are always
        the last accepted ones (finite).
        """
        raw = self.inner.read_poses()
        now = self.now()
        pos = np.asarray(raw.position, dtype=float)
        head = np.asarray(raw.heading, dtype=float)
        stamp = np.asarray(raw.stamp, dtype=float)
        present = np.asarray(raw.valid, dtype=bool)
        sample = np.column_stack([stamp, pos, head])
        same = np.all((sample == self._examined) | (np.isnan(sample) & np.isnan(self._examined)),
                      axis=1)
        unseen = present & ~same
        self._examined = np.where(unseen[:, None], sample, self._examined)
        accepted = present & same & (stamp == self._raw)  # the held sample, again
        for i in np.nonzero(unseen)[0]:
            cause = self._check(int(i), pos[i], float(head[i]), float(stamp[i]), now)
            if cause is None:
                self._accept(int(i), pos[i], float(head[i]), float(stamp[i]), now)
                accepted[i] = True
            else:
                self._audit.reject(cause, int(i))
        age = now - self._stamp
        self._fresh = age <= self.limits.stale_periods * self.period + 1e-9  # round-off
        valid = present & accepted & self._fresh
        return PoseBatch(self._position.copy(), self._heading.copy(), self._stamp.copy(), valid)

    def _check(self, i: int, pos: FloatArray, head: float, stamp: float, now: float) -> str | None:
        """Why sample ``i`` is rejected, or None (a teleport may start a new track)."""
        if not (np.all(np.isfinite(pos)) and math.isfinite(head) and math.isfinite(stamp)):
            return "non_finite"
        if not self.arena.contains(pos[None, :])[0]:
            return "outside_arena"
        if stamp > now + self.limits.max_stamp_skew:
            return "future_stamp"
        held = self._raw[i]
        if stamp < held:
            return "reordered"
        if stamp == held:
            return "duplicate_stamp"  # same stamp, other content (same content is `same`)
        if not math.isfinite(held):
            return None  # the first pose
        return self.gate.check(i, pos, self._position[i], self._stamp[i], min(stamp, now))

    def _accept(self, i: int, pos: FloatArray, head: float, stamp: float, now: float) -> None:
        self._position[i] = pos
        self._heading[i] = head
        self._raw[i] = stamp
        self._stamp[i] = min(stamp, now)  # a stamp may make a pose older, never fresher

    def _estop(self) -> bool:
        if self.estop is None:
            return False
        try:
            return bool(self.estop())
        except Exception:  # an e-stop that cannot be read is engaged
            return True

    def send(self, command: Command) -> None:
        """Sanitize, saturate and acceleration-limit ``command``, zero stale robots and those
        held for want of sonar (all under e-stop), send it. Stops are immediate (not
        acceleration-limited)."""
        safe = limit_acceleration(sanitize(command, self.limits), self.last_command,
                                  self.limits, self.period)
        stop = ~self._fresh | self.sonar.silent
        self.estop_engaged = self._estop()
        if self.estop_engaged:
            stop = np.ones_like(stop)
        out = Command(np.where(stop, 0.0, safe.forward_speed), np.where(stop, 0.0, safe.turn_rate))
        with self._lock:
            self.last_command = out
            self.inner.send(out)

    def stop_all(self) -> None:
        """Send zero forward speed and turning rate to every robot."""
        n = len(self.names)
        zero = Command(np.zeros(n), np.zeros(n))
        with self._lock:
            self.last_command = zero
            self.inner.send(zero)

    @contextlib.contextmanager
    def guard(self, stop: StopRequest | None = None) -> Iterator[SafeBackend]:
        """Stop every robot when the block exits, however it exits.

        In the main thread SIGINT and SIGTERM raise ``Shutdown`` inside the block (previous
        handlers are restored afterwards). With ``stop`` (a run until stopped) the first
        signal only sets ``stop``, so the loop ends after its current tick and returns what
        it recorded; a second signal raises ``Shutdown``.
        """
        previous: dict[signal.Signals, Any] = {}
        if threading.current_thread() is threading.main_thread():
            def handler(signum: int, _frame: FrameType | None) -> None:
                if stop is not None and stop.signum is None:
                    stop.signum = signum
                    return
                raise Shutdown(signum)

            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, handler)
        try:
            yield self
        finally:
            # A second signal must not interrupt the stop itself.
            for sig in previous:
                signal.signal(sig, signal.SIG_IGN)
            try:
                self.stop_all()
            finally:
                for sig, old in previous.items():
                    signal.signal(sig, old)
