# mypy: disable-error-code="type-arg,assignment"
# (cyclonedds spells IDL sequences ``sequence[float64]``, which its stubs do not type.)
"""ROS 2 standard messages as Cyclone DDS ``IdlStruct`` types.

ROS 2 puts a message ``pkg/msg/Type`` on the wire as the DDS type ``pkg::msg::dds_::Type_`` in
plain CDR (XCDR1), on the DDS topic ``rt/<ros topic without its leading slash>``. The classes
below reproduce exactly those layouts, so a ROS 2 node on any DDS middleware reads what we write
and the other way round. Their ``serialize()`` bytes are also valid MCAP ``cdr`` payloads for
the ROS 2 schemas in ``MSG_DEFINITIONS`` (``biosteer.runtime.mcap_log``; the log's own tick
message is generated from diagnostic declarations in ``biosteer.runtime.tick_schema``).

Units and frames follow REP 103: metres, seconds, radians, rad/s; world frame ENU (x east,
y north, z up); a planar heading is a rotation about z.

This module imports ``cyclonedds``: import it only where DDS or MCAP is needed.
"""

# No ``from __future__ import annotations``: cyclonedds resolves the field annotations at
# run time and cannot resolve strings such as "str".
import math
from dataclasses import dataclass, field
from typing import Any

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float32, float64, int32, uint8, uint32

from biosteer.runtime.cdr import checked_seconds


def ros_type_name(ros_type: str) -> str:
    """DDS type name of a ROS 2 message: ``"geometry_msgs/msg/Twist"`` ->
    ``"geometry_msgs::msg::dds_::Twist_"``.

    >>> ros_type_name("std_msgs/msg/Bool")
    'std_msgs::msg::dds_::Bool_'
    """
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def dds_topic(ros_topic: str) -> str:
    """DDS topic of a ROS 2 topic: ``"/robot1/cmd_vel"`` -> ``"rt/robot1/cmd_vel"``.

    >>> dds_topic("/robot1/cmd_vel")
    'rt/robot1/cmd_vel'
    """
    name = ros_topic.strip()
    if not name or name == "/":
        raise ValueError(f"topic: must be a non-empty ROS 2 name, got {ros_topic!r}")
    return "rt/" + name.lstrip("/")


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    """``builtin_interfaces/msg/Time``: seconds and nanoseconds since the UNIX epoch."""

    sec: int32 = 0
    nanosec: uint32 = 0

    @classmethod
    def from_seconds(cls, t: float) -> "Time":
        sec = math.floor(t)
        nanosec = min(round((t - sec) * 1e9), 999_999_999)
        return cls(int(sec), int(nanosec))

    def to_seconds(self) -> float:
        return checked_seconds(self.sec, self.nanosec)


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    """``std_msgs/msg/Header``: capture time and the frame the data is expressed in."""

    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    """``geometry_msgs/msg/Vector3``."""

    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    """``geometry_msgs/msg/Twist``, body frame: ``linear.x`` m/s forward, ``angular.z`` rad/s
    counter-clockwise (a differential drive ignores the other components)."""

    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    """``geometry_msgs/msg/Point``, m."""

    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    """``geometry_msgs/msg/Quaternion`` (x, y, z, w)."""

    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    """``geometry_msgs/msg/Pose``."""

    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    """``geometry_msgs/msg/PoseStamped``: a motion-capture pose in the world (ENU) frame."""

    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class Range(IdlStruct, typename="sensor_msgs::msg::dds_::Range_"):
    """``sensor_msgs/msg/Range`` (Humble/Jazzy layout): one sonar reading, m.

    ``header.frame_id`` names the sensor; biosteer's drivers use ``"<robot>/sonar_<k>"`` with
    ``k`` the index of the sonar in the robot's ring. ``range = +inf`` means nothing detected
    (REP 117).
    """

    header: Header = field(default_factory=Header)
    radiation_type: uint8 = 0
    field_of_view: float32 = 0.0
    min_range: float32 = 0.0
    max_range: float32 = 0.0
    range: float32 = 0.0


ULTRASOUND: int = 0


@dataclass
class Bool(IdlStruct, typename="std_msgs::msg::dds_::Bool_"):
    """``std_msgs/msg/Bool`` (the e-stop topic: ``True`` stops every robot)."""

    data: bool = False


def yaw_quaternion(heading: float) -> "Quaternion":
    """The rotation by ``heading`` (rad) about the world z axis."""
    return Quaternion(0.0, 0.0, math.sin(0.5 * heading), math.cos(0.5 * heading))


def quaternion_yaw(q: Any) -> float:
    """Heading (rad, in (-pi, pi]) of the body x axis projected on the ground plane, for any
    quaternion with attributes ``w, x, y, z`` (a ROS message, a motion-capture rotation).

    >>> round(quaternion_yaw(yaw_quaternion(1.0)), 12)
    1.0
    """
    w, x, y, z = float(q.w), float(q.x), float(q.y), float(q.z)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _definitions() -> dict[str, str]:
    time = "int32 sec\nuint32 nanosec\n"
    header = "builtin_interfaces/Time stamp\nstring frame_id\n"
    vec = "float64 x\nfloat64 y\nfloat64 z\n"
    quat = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
    sep = "=" * 80 + "\n"

    def nested(main: str, *parts: tuple[str, str]) -> str:
        return main + "".join(f"{sep}MSG: {name}\n{text}" for name, text in parts)

    pose = "Point position\nQuaternion orientation\n"
    return {
        "geometry_msgs/msg/Twist": nested(
            "Vector3 linear\nVector3 angular\n", ("geometry_msgs/Vector3", vec)),
        "geometry_msgs/msg/PoseStamped": nested(
            "std_msgs/Header header\nPose pose\n",
            ("std_msgs/Header", header), ("builtin_interfaces/Time", time),
            ("geometry_msgs/Pose", pose), ("geometry_msgs/Point", vec),
            ("geometry_msgs/Quaternion", quat)),
        "sensor_msgs/msg/Range": nested(
            "std_msgs/Header header\nuint8 ULTRASOUND=0\nuint8 INFRARED=1\n"
            "uint8 radiation_type\nfloat32 field_of_view\nfloat32 min_range\n"
            "float32 max_range\nfloat32 range\n",
            ("std_msgs/Header", header), ("builtin_interfaces/Time", time)),
        "std_msgs/msg/Bool": "bool data\n",
    }


MSG_DEFINITIONS: dict[str, str] = _definitions()
"""ROS 2 message definition text (nested types concatenated, as rosbag2 stores them)."""

@dataclass
class Log(IdlStruct, typename="rcl_interfaces::msg::dds_::Log_"):
    """``rcl_interfaces/msg/Log``: one line of a node's log, as published on ``/rosout``
    (``level``: 10 debug, 20 info, 30 warn, 40 error, 50 fatal; ``name``: the logger)."""

    stamp: Time = field(default_factory=Time)
    level: uint8 = 20
    name: str = ""
    msg: str = ""
    file: str = ""
    function: str = ""
    line: uint32 = 0


ROS_TYPES: dict[type[IdlStruct], str] = {
    Twist: "geometry_msgs/msg/Twist",
    PoseStamped: "geometry_msgs/msg/PoseStamped",
    Range: "sensor_msgs/msg/Range",
    Bool: "std_msgs/msg/Bool",
    Log: "rcl_interfaces/msg/Log",
}
"""The ROS 2 type name of each message class written by biosteer."""
