"""A ``RobotBackend`` over ROS 2 topics on DDS: poses and sonar in, ``cmd_vel`` out.

Per robot (topics from LAB.toml): ``geometry_msgs/PoseStamped`` in (best effort; or poses
straight from a motion-capture system, see ``biosteer.runtime.mocap``), ``sensor_msgs/Range``
in (best effort, one message per sonar, ``frame_id = "<robot>/sonar_<k>"``), and
``geometry_msgs/Twist`` out (reliable, keep-last 10, ROS 2's default). An e-stop
``std_msgs/Bool`` is read from one topic.

The clock is UNIX time (``time.time()``), the clock ROS 2 stamps messages with, so a pose's age
is ``now() - header.stamp``. Real robots: ``wait_until`` sleeps.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from biosteer.robots.protocol import Command, PoseBatch
from biosteer.runtime.dds import DdsConfig, best_effort_qos, reader, reliable_qos, writer
from biosteer.runtime.lab import Lab, RobotSpec

FloatArray = NDArray[np.float64]


class PoseSource(Protocol):
    """Anything that yields the newest pose of every robot (DDS topics, a mocap system)."""

    def latest(self) -> PoseBatch:
        """Newest pose of each robot; ``valid`` False where none has arrived yet."""
        ...

    def close(self) -> None:
        """Release the source (threads, sockets)."""
        ...


class DdsPoseSource:
    """Newest ``PoseStamped`` of each robot's pose topic (by header stamp: a sample older than
    the one held, i.e. reordered, is ignored; a NaN sample is passed on for the safety layer
    to reject). With ``arrival_stamps`` a pose is stamped when ``latest`` takes it instead
    (for motion-capture computers whose clock is not synchronised with this one)."""

    def __init__(self, config: DdsConfig, topics: Sequence[str], depth: int = 10,
                 arrival_stamps: bool = False) -> None:
        from biosteer.runtime.messages import PoseStamped

        self._arrival = arrival_stamps

        self._readers = [reader(config, t, PoseStamped, best_effort_qos(depth)) for t in topics]
        n = len(topics)
        self._position = np.zeros((n, 2))
        self._heading = np.zeros(n)
        self._stamp = np.full(n, -np.inf)
        self._seen = np.zeros(n, dtype=bool)

    def latest(self) -> PoseBatch:
        from biosteer.runtime.messages import quaternion_yaw

        arrived = time.time()
        for i, rd in enumerate(self._readers):
            for sample in rd.take(N=64):
                if not getattr(sample.sample_info, "valid_data", True):
                    continue
                stamp = arrived if self._arrival else sample.header.stamp.to_seconds()
                if stamp < self._stamp[i]:
                    continue
                p = sample.pose.position
                self._position[i] = (p.x, p.y)
                self._heading[i] = quaternion_yaw(sample.pose.orientation)
                self._stamp[i] = stamp
                self._seen[i] = True
        return PoseBatch(self._position.copy(), self._heading.copy(), self._stamp.copy(),
                         self._seen.copy())

    def close(self) -> None:
        self._readers = []


class Ros2Backend:
    """Robots driven through ROS 2 topics.

    Parameters
    ----------
    robots : RobotSpec per robot (names and topics).
    config : DdsConfig.
    n_sonar : int, sonars per robot (columns of ``read_ranges``).
    poses : PoseSource; default: the robots' PoseStamped topics over DDS.
    estop_topic : std_msgs/Bool topic ("" = none).
    sonar_max_age : s, a sonar reading older than this counts as no reading (``inf``).
    """

    def __init__(self, robots: Sequence[RobotSpec], config: DdsConfig, n_sonar: int = 8,
                 poses: PoseSource | None = None, estop_topic: str = "/estop",
                 sonar_max_age: float = 1.0) -> None:
        from biosteer.runtime.messages import Bool, Range, Twist

        self._names = tuple(r.name for r in robots)
        self._config = config
        self._poses = poses if poses is not None else DdsPoseSource(config,
                                                                    [r.pose for r in robots])
        self._cmd = [writer(config, r.cmd_vel, Twist, reliable_qos()) for r in robots]
        depth = max(10, 2 * n_sonar)
        self._sonar = [reader(config, r.sonar, Range, best_effort_qos(depth)) for r in robots]
        self._ranges = np.full((len(robots), n_sonar), np.inf)
        self._range_stamp = np.full((len(robots), n_sonar), -np.inf)
        self._sonar_max_age = sonar_max_age
        self._estop = (reader(config, estop_topic, Bool, reliable_qos()) if estop_topic
                       else None)
        self._estop_engaged = False
        self._twist = Twist

    @classmethod
    def from_lab(cls, lab: Lab, poses: PoseSource | None = None,
                 wait: float | None = None) -> Ros2Backend:
        """The backend a LAB.toml describes (poses from DDS or from its motion-capture system;
        ``wait`` s for the system to answer and show every body, see
        ``MocapPoseSource.connect``)."""
        if poses is None and lab.pose_source.kind != "ros2":
            from biosteer.runtime.mocap import MocapPoseSource

            poses = MocapPoseSource.connect(lab.pose_source, [r.body for r in lab.robots],
                                            wait=wait)
        elif poses is None:
            poses = DdsPoseSource(lab.dds, [r.pose for r in lab.robots],
                                  arrival_stamps=lab.pose_source.stamp == "arrival")
        return cls(lab.robots, lab.dds, n_sonar=len(lab.controller.sonar_angles), poses=poses,
                   estop_topic=lab.estop.topic)

    @property
    def names(self) -> tuple[str, ...]:
        return self._names

    def now(self) -> float:
        """UNIX time, s."""
        return time.time()

    def wait_until(self, t: float) -> None:
        """Sleep until the clock reads ``t``."""
        while True:
            left = t - time.time()
            if left <= 0:
                return
            time.sleep(left)

    def read_poses(self) -> PoseBatch:
        return self._poses.latest()

    def read_ranges(self) -> FloatArray:
        """(n, n_sonar) m: newest reading of each sonar; ``inf`` if none within
        ``sonar_max_age``."""
        n_sonar = self._ranges.shape[1]
        for i, rd in enumerate(self._sonar):
            for sample in rd.take(N=64):
                if not getattr(sample.sample_info, "valid_data", True):
                    continue
                k = _sonar_index(sample.header.frame_id)
                if k is None or not 0 <= k < n_sonar:
                    continue
                stamp = sample.header.stamp.to_seconds()
                if stamp >= self._range_stamp[i, k]:
                    value = float(sample.range)
                    self._ranges[i, k] = value if math.isfinite(value) else np.inf
                    self._range_stamp[i, k] = stamp
        old = self.now() - self._range_stamp > self._sonar_max_age
        return np.where(old, np.inf, self._ranges)

    def send(self, command: Command) -> None:
        """Publish one Twist per robot (``linear.x`` m/s, ``angular.z`` rad/s).

        Raises ``ValueError`` on a non-finite command: nothing non-finite is ever published.
        """
        from biosteer.runtime.messages import Vector3

        v = np.asarray(command.forward_speed, dtype=float)
        w = np.asarray(command.turn_rate, dtype=float)
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
            raise ValueError("command: refusing to publish a non-finite command")
        for i, wr in enumerate(self._cmd):
            wr.write(self._twist(Vector3(float(v[i]), 0.0, 0.0), Vector3(0.0, 0.0, float(w[i]))))

    def estop_engaged(self) -> bool:
        """The last value received on the e-stop topic (False before any)."""
        if self._estop is not None:
            for sample in self._estop.take(N=64):
                if getattr(sample.sample_info, "valid_data", True):
                    self._estop_engaged = bool(sample.data)
        return self._estop_engaged

    def close(self) -> None:
        self._poses.close()


def _sonar_index(frame_id: str) -> int | None:
    """``"p1/sonar_3"`` -> 3; None when the frame id does not name a sonar index."""
    _, sep, tail = frame_id.rpartition("_")
    if not sep or not tail.isdigit():
        return None
    return int(tail)

