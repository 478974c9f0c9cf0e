"""A ``RobotBackend`` over ROS 2 topics on DDS: poses and sonar in, ``cmd_vel`` out.

Per robot (topics from LAB.toml): ``geometry_msgs/PoseStamped`` in (best effort; or poses
straight from a motion-capture system, see ``biosteer.runtime.mocap``), ``sensor_msgs/Range``
in (best effort, one message per sonar, ``frame_id = "<robot>/sonar_<k>"``, see
``biosteer.runtime.sonar``), and
``geometry_msgs/Twist`` out (reliable, keep-last 10, ROS 2's default). The e-stop is a latched
``std_msgs/Bool`` (reliable, transient local): see ``Estop``.

The clock is ``time.monotonic()`` (``ControllerClock``): scheduling, the watchdog, timeouts and
pose ages never see a step of the wall clock. A pose's ``header.stamp`` (UNIX time) is mapped
onto it through the offset between the two clocks taken once, when the backend starts; a stamp
can make a pose older than its arrival, never fresher, and one ahead of the arrival by more
than ``max_stamp_skew`` is rejected. Real robots: ``wait_until`` sleeps.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from biosteer.robots.pose_audit import PoseAudit
from biosteer.robots.protocol import AuditedSource, Command, PoseBatch
from biosteer.robots.safety import SafetyLimits, TeleportGate, quaternion_problem
from biosteer.runtime.cdr import PoseFields, boolean, pose_stamped, stamp_seconds
from biosteer.runtime.dds import (
    DdsConfig,
    best_effort_qos,
    latched_qos,
    reader,
    reliable_qos,
    take_serialized,
    writer,
)
from biosteer.runtime.lab import Lab, RobotSpec
from biosteer.runtime.sonar import SonarRings
from biosteer.runtime.writer_lock import LOCK_AGE, WriterLock

FloatArray = NDArray[np.float64]

DEPTH = 1024
"""Samples each pose, sonar and e-stop reader keeps between two polls: a tick's worth at 25 k
samples/s, so a flood on one topic does not push the genuine samples out before they are read
(read from their bytes, ``biosteer.runtime.cdr``, they cost ~0.4-9 us each)."""

ESTOP_POLL = 0.004
"""s between two takes of the e-stop's samples while the loop waits for its next tick: its
readers then drain DEPTH samples every 4 ms (256 k/s) instead of every 40 ms (25.6 k/s)."""

EXIT_DDS_FAILURE = 4
"""Exit code of ``biosteer deploy`` when DDS fails mid-run (``DdsFailure``)."""


class DdsFailure(RuntimeError):
    """DDS failed mid-run (a write or read raised); every robot that could still be reached
    was sent zero before this was raised."""


class ControllerClock:
    """``time.monotonic`` plus the UNIX time it corresponded to when this clock was made.

    ``offset`` (UNIX - monotonic) is read once, so a later step of the wall clock changes
    nothing: ``to_mono(header_stamp)`` and ``to_unix(now)`` keep using the same offset.
    """

    def __init__(self) -> None:
        self.offset = time.time() - time.monotonic()

    def now(self) -> float:
        """Monotonic seconds."""
        return time.monotonic()

    def to_mono(self, unix: float) -> float:
        """A UNIX time (a header stamp) on this clock."""
        return unix - self.offset

    def to_unix(self, mono: float) -> float:
        """A time on this clock as UNIX time (for logs and stamps)."""
        return mono + self.offset


class PoseSource(Protocol):
    """Anything that yields the newest pose of every robot (DDS topics, a mocap system)."""

    def latest(self) -> PoseBatch:
        """Newest pose of each robot (stamps on the monotonic clock); ``valid`` False where
        none has arrived yet."""
        ...

    def close(self) -> None:
        """Release the source (threads, sockets)."""
        ...


class DdsPoseSource:
    """Newest accepted ``PoseStamped`` of each robot's pose topic.

    Every sample taken off the wire is checked before it can become the newest: a malformed
    stamp (``nanosec >= 10^9``), a stamp ahead of this computer's clock by more than
    ``limits.max_stamp_skew`` (``future_stamp``: one notice per robot with the offset), an
    older stamp than the one held (``reordered``), the held stamp with other content
    (``duplicate_stamp``), a non-finite position, a quaternion off unit norm or tilted
    (``biosteer.robots.safety.quaternion_problem``), a teleport (``TeleportGate``, so a jump
    followed by a genuine sample within the same tick is counted too), a sample from another
    writer than the first one accepted, while that one is matched (``foreign_writer``: a
    second participant cannot steer a robot whose pose source runs): each is counted in
    ``audit`` and
    dropped, so it never blocks the genuine samples that follow. Samples are read from their
    CDR bytes (``biosteer.runtime.cdr``, 12-35x cheaper than cyclonedds' deserializer, so
    junk costs little CPU); bytes that hold no ``PoseStamped`` are ``malformed``. With
    ``arrival_stamps`` a pose is stamped when it is taken (for motion-capture computers whose
    clock is not synchronised with this one) and header stamps are not checked.
    """

    def __init__(self, config: DdsConfig, topics: Sequence[str], depth: int = DEPTH,
                 arrival_stamps: bool = False, names: Sequence[str] | None = None,
                 limits: SafetyLimits | None = None, clock: ControllerClock | None = None
                 ) -> None:
        from biosteer.runtime.messages import PoseStamped

        self._arrival = arrival_stamps
        self._limits = limits or SafetyLimits()
        self.clock = clock or ControllerClock()
        self._depth = depth
        self._readers = [reader(config, t, PoseStamped, best_effort_qos(depth)) for t in topics]
        n = len(topics)
        self.names = tuple(names) if names is not None else tuple(topics)
        self.audit = PoseAudit(self.names)
        """Samples rejected here, per robot and cause."""
        self._gate = TeleportGate(self._limits, self.audit)
        self._lock = WriterLock(self.names, self._readers, self.audit, "pose")
        self._position = np.zeros((n, 2))
        self._heading = np.zeros(n)
        self._stamp = np.full(n, -np.inf)
        self._raw = np.full(n, -np.inf)
        self._content: list[tuple[float, ...] | None] = [None] * n
        self._seen = np.zeros(n, dtype=bool)

    def latest(self) -> PoseBatch:
        """Take every waiting sample, check each, keep the newest accepted one per robot."""
        for i, rd in enumerate(self._readers):
            held = self._stamp[i]
            for data, info in take_serialized(rd, self._depth):
                if not info.valid_data:
                    continue
                fields = pose_stamped(data)
                if fields is None:
                    self.audit.reject("malformed", i)
                    self.audit.notice(f"malformed:{i}", f"{self.names[i]}: pose samples that "
                                      "hold no PoseStamped are rejected")
                    continue
                self._offer(i, fields, info, self.clock.now())
            # judged on the newest accepted sample: the first poll's older ones only waited
            # in the reader's queue (deploy's e-stop settling), their age says nothing of clocks
            behind = self.clock.now() - self._stamp[i]
            if not self._arrival and self._stamp[i] > held and behind > 1.0:
                self.audit.notice(f"behind:{i}", f"{self.names[i]}: pose stamps {behind:.3f} s "
                                  "behind this computer's clock (poses that old are stale)")
        return PoseBatch(self._position.copy(), self._heading.copy(), self._stamp.copy(),
                         self._seen.copy())

    def _offer(self, i: int, f: PoseFields, info: Any, arrived: float) -> None:
        content = (f.x, f.y, f.z, f.qw, f.qx, f.qy, f.qz)
        parsed = stamp_seconds(f.sec, f.nanosec)
        if self._arrival:
            stamp = raw = arrived
        else:
            if parsed is None:
                self.audit.reject("bad_stamp", i)
                return
            raw = parsed
            stamp = self.clock.to_mono(raw)
            ahead = stamp - arrived
            if ahead > self._limits.max_stamp_skew:
                self.audit.reject("future_stamp", i)
                if self.audit.first(f"future:{i}"):  # per sample of a flood of future stamps
                    self.audit.notices.append(
                        f"{self.names[i]}: pose stamps {ahead:.3f} s ahead of this computer's "
                        "clock are rejected; synchronise the clocks (chrony/PTP) or set "
                        "pose_source.stamp = \"arrival\"")
                return
            stamp = min(stamp, arrived)
            if raw < self._raw[i]:
                self.audit.reject("reordered", i)
                return
            if raw == self._raw[i]:
                if content != self._content[i]:
                    self.audit.reject("duplicate_stamp", i)
                return  # the same sample again
        if not all(math.isfinite(c) for c in content[:2]):
            self.audit.reject("non_finite", i)
            return
        problem = quaternion_problem(content[3], content[4], content[5], content[6],
                                     self._limits)
        if problem is None and self._seen[i]:
            problem = self._gate.check(i, np.asarray(content[:2]), self._position[i],
                                       float(self._stamp[i]), stamp)
        if problem is None:
            problem = self._lock.problem(i, info, fresh=arrived - stamp <= LOCK_AGE)
        if problem is not None:
            self.audit.reject(problem, i)
            return
        from biosteer.runtime.messages import quaternion_yaw

        self._position[i] = content[:2]
        self._heading[i] = quaternion_yaw(f.orientation)
        self._stamp[i] = stamp
        self._raw[i] = raw
        self._content[i] = content
        self._seen[i] = True

    def close(self) -> None:
        """Drop the readers."""
        self._readers = []


class Estop:
    """The latched e-stop of one controller.

    - ``true`` on ``topic`` (``std_msgs/Bool``) from any writer engages it at once: it is
      read reliable + transient local, so a controller started later sees the value a live
      writer holds (``biosteer estop engage`` holds it until released), best effort +
      volatile, which matches every writer, and reliable + volatile, which a reliable writer
      (``ros2 topic pub``'s default) retransmits to until its ``true`` has arrived (best
      effort alone can lose it in transit, among a flood); each keeps the last ``DEPTH``
      samples, read from their bytes, so a ``true`` is read even among thousands of
      ``false`` a second;
    - a ``false`` on ``topic`` does not release it; only ``true`` on ``topic + "/release"``
      (reliable, volatile: ``biosteer estop release``) does, and only an e-stop engaged by a
      sample written before that release;
    - until ``settle`` s after start (the time for DDS discovery to deliver a held e-stop) it
      reads as engaged;
    - with ``heartbeat`` > 0 s (a dead man's switch) it also reads as engaged while no
      ``false`` has arrived on ``topic`` for ``heartbeat`` s.
    """

    def __init__(self, config: DdsConfig, topic: str, settle: float = 1.0,
                 heartbeat: float = 0.0, clock: ControllerClock | None = None) -> None:
        from biosteer.runtime.messages import Bool

        self.clock = clock or ControllerClock()
        # transient local: the value a live writer holds; best effort + volatile: matches
        # every writer; reliable + volatile: a plain `ros2 topic pub /estop ...` (reliable and
        # volatile) retransmits to it, so its one `true` is not lost in transit
        self._engage = [reader(config, topic, Bool, latched_qos(DEPTH)),
                        reader(config, topic, Bool, best_effort_qos(DEPTH)),
                        reader(config, topic, Bool, reliable_qos(DEPTH))]
        self._release = reader(config, release_topic(topic), Bool, reliable_qos())
        self._ready = self.clock.now() + settle
        self._heartbeat = heartbeat
        self._last_false = -math.inf
        self._released = -math.inf  # the newest release's source stamp
        self.latched = False
        """Whether a ``true`` has engaged it and no release has come since."""
        self.events: list[str] = []
        """One line per engagement and release, for the operator."""

    def poll(self) -> None:
        """Take what the readers hold: a release, a ``true`` (latch), a ``false`` (the
        heartbeat). Called by ``engaged`` and, between ticks, by ``Ros2Backend.wait_until``
        every ``ESTOP_POLL`` s: a reader keeps ``DEPTH`` samples, so a flood of ``false``
        beyond ``DEPTH`` a tick would otherwise push a ``true`` out before the tick read it."""
        now = self.clock.now()
        for data, info in take_serialized(self._release, 64):
            if info.valid_data and boolean(data):
                stamp = float(info.source_timestamp)
                if stamp > self._released and self.latched:
                    self.latched = False
                    self.events.append("e-stop released")
                self._released = max(self._released, stamp)
        for data, info in [s for rd in self._engage for s in take_serialized(rd, DEPTH)]:
            value = boolean(data) if info.valid_data else None
            if value and float(info.source_timestamp) > self._released:
                if not self.latched:
                    self.events.append("e-stop engaged")
                self.latched = True
            elif value is False:
                self._last_false = now

    def engaged(self) -> bool:
        """Poll the topics; True while latched, settling, or (heartbeat mode) without a fresh
        heartbeat."""
        self.poll()
        now = self.clock.now()
        stale = self._heartbeat > 0 and now - self._last_false > self._heartbeat
        return self.latched or now < self._ready or stale

    def settle(self) -> None:
        """Wait until the start-up settling time has passed (polling meanwhile)."""
        while self.clock.now() < self._ready:
            self.engaged()
            time.sleep(0.02)
        self.engaged()


def release_topic(topic: str) -> str:
    """The topic releasing the e-stop on ``topic``: ``"/estop"`` -> ``"/estop/release"``."""
    return topic.rstrip("/") + "/release"


class Ros2Backend:
    """Robots driven through ROS 2 topics.

    Parameters
    ----------
    robots : RobotSpec per robot (names and topics).
    config : DdsConfig.
    n_sonar : int, sonars per robot (columns of ``read_ranges``).
    poses : PoseSource; default: the robots' PoseStamped topics over DDS.
    estop_topic : std_msgs/Bool topic of the latched e-stop ("" = none), see ``Estop``.
    sonar_max_age : s, a sonar reading older than this counts as no reading (``nan``).
    limits : SafetyLimits for the pose checks of the default pose source.
    estop_heartbeat : s, > 0: the e-stop's dead man's switch (see ``Estop``).
    arrival_stamps : the default pose source stamps poses on arrival (``stamp = "arrival"``).
    """

    def __init__(self, robots: Sequence[RobotSpec], config: DdsConfig, n_sonar: int = 8,
                 poses: PoseSource | None = None, estop_topic: str = "/estop",
                 sonar_max_age: float = 1.0, limits: SafetyLimits | None = None,
                 estop_heartbeat: float = 0.0, arrival_stamps: bool = False) -> None:
        from biosteer.runtime.messages import Twist

        self._names = tuple(r.name for r in robots)
        self._config = config
        self.clock = ControllerClock()
        self._poses = poses if poses is not None else DdsPoseSource(
            config, [r.pose for r in robots], names=self._names, limits=limits,
            clock=self.clock, arrival_stamps=arrival_stamps)
        self._cmd = [writer(config, r.cmd_vel, Twist, reliable_qos()) for r in robots]
        self._sonar = SonarRings(config, self._names, [r.sonar for r in robots], n_sonar,
                                 sonar_max_age, self.clock, DEPTH)
        self.estop = (Estop(config, estop_topic, heartbeat=estop_heartbeat, clock=self.clock)
                      if estop_topic else None)
        self._twist = Twist
        self.unreachable: set[str] = set()
        """Robots whose ``cmd_vel`` write failed."""

    @classmethod
    def from_lab(cls, lab: Lab, poses: PoseSource | None = None,
                 wait: float | None = None) -> Ros2Backend:
        """The backend a LAB.toml describes (poses from DDS or from its motion-capture system;
        ``wait`` s for the system to answer and show every body, see
        ``MocapPoseSource.connect``)."""
        if poses is None and lab.pose_source.kind != "ros2":
            from biosteer.runtime.mocap import MocapPoseSource

            poses = MocapPoseSource.connect(lab.pose_source, [r.body for r in lab.robots],
                                            wait=wait, limits=lab.limits)
        return cls(lab.robots, lab.dds, n_sonar=len(lab.controller.sonar_angles), poses=poses,
                   estop_topic=lab.estop.topic, limits=lab.limits,
                   arrival_stamps=lab.pose_source.stamp == "arrival",
                   estop_heartbeat=lab.estop.heartbeat)

    @property
    def names(self) -> tuple[str, ...]:
        """Robot names."""
        return self._names

    @property
    def audit(self) -> PoseAudit:
        """The pose source's rejections and the sonar topics' notices (``SafeBackend.audit``
        merges them)."""
        poses = self._poses.audit if isinstance(self._poses, AuditedSource) else None
        return self._sonar.audit.merged(poses)

    @property
    def wall_offset(self) -> float:
        """UNIX time minus this backend's clock (fixed at start): for log stamps."""
        return self.clock.offset

    def now(self) -> float:
        """Monotonic seconds (``time.monotonic``)."""
        return self.clock.now()

    def wait_until(self, t: float) -> None:
        """Sleep until the monotonic clock reads ``t``, taking the e-stop's samples every
        ``ESTOP_POLL`` s meanwhile (see ``Estop.poll``; a failing read is left to the next
        ``estop_engaged``, which counts it as engaged)."""
        while True:
            left = t - self.clock.now()
            if left <= 0:
                return
            if self.estop is not None:
                try:
                    self.estop.poll()
                except Exception as err:
                    if not _is_dds_error(err):
                        raise
            time.sleep(min(left, ESTOP_POLL))

    def read_poses(self) -> PoseBatch:
        """The pose source's newest accepted poses (stamps on the monotonic clock)."""
        try:
            return self._poses.latest()
        except Exception as err:
            if _is_dds_error(err):
                raise self._fail(f"reading poses failed ({err})") from None
            raise

    def read_ranges(self) -> FloatArray:
        """(n, n_sonar) m: newest reading of each sonar, ``inf`` where it sees nothing in
        range, ``nan`` where none came within ``sonar_max_age`` (judged on arrival, a stamp
        only making it older; see ``biosteer.runtime.sonar``)."""
        try:
            return self._sonar.read()
        except Exception as err:
            if _is_dds_error(err):
                raise self._fail(f"reading sonar failed ({err})") from None
            raise

    def send(self, command: Command) -> None:
        """Publish one Twist per robot (``linear.x`` m/s, ``angular.z`` rad/s).

        Raises ``ValueError`` on a non-finite command: nothing non-finite is ever published.
        A failing write raises ``DdsFailure`` after zero was sent to every other robot.
        """
        from biosteer.runtime.messages import Vector3

        v = np.asarray(command.forward_speed, dtype=float)
        w = np.asarray(command.turn_rate, dtype=float)
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
            raise ValueError("command: refusing to publish a non-finite command")
        failed: list[str] = []
        for i, wr in enumerate(self._cmd):
            try:
                wr.write(self._twist(Vector3(float(v[i]), 0.0, 0.0),
                                     Vector3(0.0, 0.0, float(w[i]))))
            except Exception as err:
                if not _is_dds_error(err):
                    raise
                failed.append(f"{self._names[i]} ({err})")
        if failed:
            raise self._fail(f"writing cmd_vel of {', '.join(failed[:3])}"
                             + (f" and {len(failed) - 3} more" if len(failed) > 3 else "")
                             + " failed")

    def _fail(self, what: str) -> DdsFailure:
        """Send zero to every robot still reachable; the ``DdsFailure`` to raise."""
        from biosteer.runtime.messages import Vector3

        for name, wr in zip(self._names, self._cmd, strict=True):
            try:
                wr.write(self._twist(Vector3(0.0, 0.0, 0.0), Vector3(0.0, 0.0, 0.0)))
            except Exception:
                self.unreachable.add(name)
        reached = len(self._names) - len(self.unreachable)
        return DdsFailure(f"dds: {what}; zero sent to the {reached} of {len(self._names)} "
                          "robots still reachable")

    def estop_engaged(self) -> bool:
        """Whether the latched e-stop is engaged (False without an e-stop topic)."""
        return self.estop.engaged() if self.estop is not None else False

    def settle_estop(self) -> None:
        """Wait until a held e-stop can have been discovered (nothing without a topic)."""
        if self.estop is not None:
            self.estop.settle()

    def estop_events(self) -> Sequence[str]:
        """The e-stop's events so far, oldest first."""
        return tuple(self.estop.events) if self.estop is not None else ()

    def close(self) -> None:
        """Release the pose source."""
        self._poses.close()


def _is_dds_error(err: BaseException) -> bool:
    from cyclonedds.core import DDSException

    return isinstance(err, DDSException)
