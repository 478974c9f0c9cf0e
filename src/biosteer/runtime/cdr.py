"""Decoders of the messages a controller reads at rate, straight from their CDR bytes.

``geometry_msgs/PoseStamped`` (the motion-capture poses) and ``sensor_msgs/Range`` (the
sonars) arrive at hundreds to thousands of samples a second, and anyone on the DDS domain can
add more. cyclonedds' own ``DataReader.take`` runs every sample through its IDL deserializer
(50-140 us a sample on 2 shared cores), so a flood of junk that the pose checks reject on its
stamp alone first took the controller's CPU: draining 64 samples per robot of 8 robots
under 5-6 k junk samples/s took a median of 28-77 ms a tick, 190-280 ms at the 90th
percentile, longer than a pose stays fresh (3 periods, 120 ms). And ``take`` raised for the
whole batch on one sample whose ``frame_id`` is not UTF-8 (valid CDR otherwise, which Cyclone
passes on), which stopped ``deploy``. These decoders read the fixed layouts with ``struct``
(4-9 us, 12-35x faster in the same runs), never raise, and return None for bytes that do not
hold the message (a ``frame_id`` that is not UTF-8 included); the readers count those.
``std_msgs/Bool`` (the e-stop) too: a flood of ``false`` must neither cost the CPU nor push a
``true`` out of the e-stop readers' history before it is read.

The encodings read are the two a ROS 2 type can arrive in: plain CDR (XCDR1, encapsulation
``00 00`` big-endian / ``00 01`` little-endian, 8-byte types aligned to 8) and plain XCDR2
(``00 06`` / ``00 07``, aligned to 4; the ROS types are final, so there is no DHEADER).
Alignment counts from the first byte after the 4-byte encapsulation header. Bytes after the
message (a writer's padding to a multiple of 4) are allowed. ``tests/test_cdr.py`` checks
every field against cyclonedds' deserializer in all four encodings, and fuzzes both.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

_ENCAPSULATION = {0: (">", 8), 1: ("<", 8), 6: (">", 4), 7: ("<", 4)}
"""Second encapsulation byte -> (struct byte order, alignment of 8-byte types)."""
_HEAD = {o: struct.Struct(o + "iII") for o in "<>"}  # stamp.sec, stamp.nanosec, len(frame_id)
_POSE = {o: struct.Struct(o + "7d") for o in "<>"}  # position x, y, z; orientation x, y, z, w
_RANGE = {o: struct.Struct(o + "4f") for o in "<>"}  # field of view, min, max, range


NANOSEC_PER_SEC = 1_000_000_000
"""``builtin_interfaces/Time.nanosec`` is in [0, this)."""


def stamp_seconds(sec: int, nanosec: int) -> float | None:
    """A ``builtin_interfaces/Time`` in s since the UNIX epoch, or None for a malformed one
    (``nanosec`` outside [0, 10^9)): the one conversion of every stamp biosteer reads."""
    if not 0 <= nanosec < NANOSEC_PER_SEC:
        return None
    return sec + 1e-9 * nanosec


def checked_seconds(sec: int, nanosec: int) -> float:
    """``stamp_seconds`` for a stamp that must be well formed: raises ValueError otherwise."""
    seconds = stamp_seconds(sec, nanosec)
    if seconds is None:
        raise ValueError(f"stamp.nanosec = {nanosec}: must be in [0, 10^9)")
    return seconds


class Rotation(NamedTuple):
    """A quaternion's components (``x, y, z, w``, as ``geometry_msgs/Quaternion``)."""

    x: float
    y: float
    z: float
    w: float


class PoseFields(NamedTuple):
    """A ``PoseStamped`` as numbers (``frame_id`` is not used by the pose checks)."""

    sec: int
    nanosec: int
    x: float
    y: float
    z: float
    qx: float
    qy: float
    qz: float
    qw: float

    @property
    def orientation(self) -> Rotation:
        """The quaternion, with the attributes ``quaternion_yaw`` reads."""
        return Rotation(self.qx, self.qy, self.qz, self.qw)


class RangeFields(NamedTuple):
    """The parts of a ``sensor_msgs/Range`` a controller uses."""

    sec: int
    nanosec: int
    frame_id: str
    range: float


def _header(data: bytes) -> tuple[str, int, int, int, bytes, int] | None:
    """(byte order, alignment, sec, nanosec, frame_id bytes, offset after it from the start of
    the body) of a message that starts with a ``std_msgs/Header``; None if it does not."""
    if len(data) < 16 or data[0] != 0 or data[1] not in _ENCAPSULATION:
        return None
    order, align = _ENCAPSULATION[data[1]]
    sec, nanosec, length = _HEAD[order].unpack_from(data, 4)
    end = 12 + length  # body offset after the string, NUL included
    if length < 1 or len(data) < 4 + end or data[3 + end] != 0:
        return None
    return order, align, sec, nanosec, data[16:3 + end], end


def pose_stamped(data: bytes) -> PoseFields | None:
    """The fields of a serialized ``geometry_msgs/PoseStamped``; None where ``data`` does not
    hold one.

    >>> from biosteer.runtime.messages import Header, Point, Pose, PoseStamped, Time, Quaternion
    >>> msg = PoseStamped(Header(Time(7, 5), "world"), Pose(Point(1.0, 2.0, 0.0),
    ...                   Quaternion(0.0, 0.0, 0.0, 1.0)))
    >>> pose_stamped(msg.serialize())
    PoseFields(sec=7, nanosec=5, x=1.0, y=2.0, z=0.0, qx=0.0, qy=0.0, qz=0.0, qw=1.0)
    >>> pose_stamped(msg.serialize()[:40]) is None
    True
    """
    head = _header(data)
    if head is None:
        return None
    order, align, sec, nanosec, frame, end = head
    start = 4 + -(-end // align) * align
    if len(data) < start + 56 or not _text(frame):
        return None
    return PoseFields(sec, nanosec, *_POSE[order].unpack_from(data, start))


def range_reading(data: bytes) -> RangeFields | None:
    """The stamp, ``frame_id`` and ``range`` of a serialized ``sensor_msgs/Range`` (the
    Humble/Jazzy layout that ``biosteer.runtime.messages.Range`` writes); None where
    ``data`` does not hold one, ``frame_id`` included (not UTF-8)."""
    head = _header(data)
    if head is None:
        return None
    order, _, sec, nanosec, frame, end = head
    start = 4 + -(-(end + 1) // 4) * 4  # after radiation_type (uint8), float32 aligned to 4
    if len(data) < start + 16:
        return None
    if not _text(frame):
        return None
    return RangeFields(sec, nanosec, frame.decode("utf-8"),
                       _RANGE[order].unpack_from(data, start)[3])


def _text(raw: bytes) -> bool:
    """Whether ``raw`` is UTF-8 (a CDR string of a ROS message; rclpy refuses others)."""
    try:
        raw.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


def boolean(data: bytes) -> bool | None:
    """The ``data`` of a serialized ``std_msgs/Bool`` (a byte other than 0 reads True, as
    cyclonedds reads it); None where ``data`` holds none.

    >>> from biosteer.runtime.messages import Bool
    >>> boolean(Bool(True).serialize()), boolean(b"\\x00\\x01\\x00\\x00")
    (True, None)
    """
    if len(data) < 5 or data[0] != 0 or data[1] not in _ENCAPSULATION:
        return None
    return data[4] != 0
