"""The sonar rings of robots on ROS 2: the newest ``sensor_msgs/Range`` of every sonar.

Each robot's driver publishes one ``Range`` per sonar on the robot's sonar topic (best effort,
``frame_id = "<robot>/sonar_<k>"``). ``SonarRings.read`` keeps, per sonar, the reading with the
newest stamp (a stamp is clamped to its arrival: it can make a reading older, never fresher)
and tells two things apart that the avoidance must not confuse: ``inf``, a sonar that answered
and sees nothing in range (REP 117's ``+inf``; its ``-inf``, an object too near to measure,
reads 0 m), and ``nan``, a sonar not heard from within ``max_age`` (its driver
dead, stalled or not started). The safety layer holds a robot whose whole ring is ``nan``
(``biosteer.robots.sonar_watch``). Only the first writer of a robot's topic is read while it
is matched (``WriterLock``): a second participant's ``+inf`` cannot blind the avoidance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from biosteer.robots.pose_audit import PoseAudit
from biosteer.runtime.cdr import range_reading, stamp_seconds
from biosteer.runtime.dds import DdsConfig, best_effort_qos, reader, take_serialized
from biosteer.runtime.writer_lock import LOCK_AGE, WriterLock

FloatArray = NDArray[np.float64]

class SonarRings:
    """The newest reading of each of ``n_sonar`` sonars of every robot.

    Parameters
    ----------
    config : DdsConfig.
    names, topics : robot names and their sonar topics.
    n_sonar : sonars per robot (columns of ``read``).
    max_age : s, a sonar not heard from for this long reads ``nan``.
    clock : the backend's ``ControllerClock`` (``now``, ``to_mono``).
    depth : samples each reader keeps between two reads.
    """

    def __init__(self, config: DdsConfig, names: Sequence[str], topics: Sequence[str],
                 n_sonar: int, max_age: float, clock: Any, depth: int) -> None:
        from biosteer.runtime.messages import Range

        self.clock = clock
        self._depth = depth
        self._readers = [reader(config, t, Range, best_effort_qos(depth)) for t in topics]
        self.audit = PoseAudit(tuple(names))
        """The operator's notices about the sonar topics, one per robot and kind: a second
        writer, malformed stamps, frame ids that name no sonar, erroneous ranges (nothing is
        counted here)."""
        self._lock = WriterLock(names, self._readers, self.audit, "sonar")
        self.foreign = np.zeros(len(topics), dtype=np.int64)
        """(n,) int, readings dropped because a second writer sent them."""
        self._ranges = np.full((len(topics), n_sonar), np.inf)
        self._stamp = np.full((len(topics), n_sonar), -np.inf)
        self.max_age = float(max_age)

    def read(self) -> FloatArray:
        """(n, n_sonar) m: each sonar's newest reading, ``inf`` where it sees nothing in
        range, ``nan`` where it was not heard from within ``max_age``."""
        n_sonar = self._ranges.shape[1]
        now = self.clock.now()
        for i, rd in enumerate(self._readers):
            name = self.audit.names[i]
            for data, info in take_serialized(rd, self._depth):
                sample = range_reading(data) if info.valid_data else None
                if sample is None:
                    continue  # no Range in the bytes
                sent = stamp_seconds(sample.sec, sample.nanosec)
                if sent is None:
                    if self.audit.first(f"stamp:{i}"):
                        self.audit.notices.append(f"{name}: sonar readings whose stamp is "
                                                  "malformed (nanosec >= 10^9) are dropped")
                    continue
                k = sonar_index(sample.frame_id)
                if k is None or not 0 <= k < n_sonar:
                    if self.audit.first(f"frame:{i}"):
                        self.audit.notices.append(
                            f"{name}: sonar readings whose frame_id names no sonar "
                            f"0..{n_sonar - 1} are dropped (got {sample.frame_id[:40]!r}; the "
                            f"index is read from the frame id's last '_<k>', e.g. "
                            f"'{name}/sonar_3')")
                    continue
                value = reading_value(sample.range)
                if value is None:  # no reading: nor does its writer become the source
                    if self.audit.first(f"erroneous:{i}"):
                        self.audit.notices.append(f"{name}: sonar readings of {sample.range!r} "
                                                  "(REP 117: erroneous) are no reading")
                    continue
                stamp = min(now, self.clock.to_mono(sent))
                if self._lock.problem(i, info, fresh=now - stamp <= LOCK_AGE) is not None:
                    self.foreign[i] += 1
                    continue
                if stamp >= self._stamp[i, k]:
                    self._ranges[i, k] = value
                    self._stamp[i, k] = stamp
        old = now - self._stamp > self.max_age
        return np.where(old, np.nan, self._ranges)


def reading_value(value: float) -> float | None:
    """A ``Range.range`` as the avoidance reads it, after REP 117: ``+inf`` (nothing within
    range) stays, ``-inf`` (something nearer than the sonar can measure) is 0 m; ``nan``
    (an erroneous reading) and a negative range are no reading (None)."""
    if math.isnan(value) or (math.isfinite(value) and value < 0.0):
        return None
    return 0.0 if value == -math.inf else value


def sonar_index(frame_id: str) -> int | None:
    """``"p1/sonar_3"`` -> 3; None when the frame id does not name a sonar index."""
    _, sep, tail = frame_id.rpartition("_")
    if not sep or not tail.isdigit():
        return None
    return int(tail)
