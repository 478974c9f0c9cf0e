"""The QoS biosteer's topics offer, as plain data (no DDS import).

``runtime.dds`` makes its readers' and writers' QoS from these profiles, and the MCAP log
records the profile of each logged topic as rosbag2 does (``offered_qos_profiles``, in each
channel's metadata and in a bag directory's ``metadata.yaml``), so that ``ros2 bag play``
publishes a replay with what the live system offered: motion-capture poses best effort,
commands reliable.

The text is rosbag2's for bag format versions below 9 (Humble's 5 included): a YAML list of
one profile, each policy as its ``rmw`` enum number, unset durations as
``RMW_DURATION_INFINITE``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TopicQos:
    """A topic's QoS: reliability, keep-last ``depth`` history, durability.

    Attributes
    ----------
    reliable : bool, reliable (True) or best effort.
    depth : int, keep-last history depth, >= 1.
    transient_local : bool, a reader created later gets the last sample of each live writer
        (else volatile).
    lifespan : float, s, how long a sample stays deliverable; None: for ever.
    """

    reliable: bool
    depth: int
    transient_local: bool = False
    lifespan: float | None = None

    def __post_init__(self) -> None:
        if not self.depth >= 1:
            raise ValueError(f"depth: must be >= 1, got {self.depth!r}")
        if self.lifespan is not None and not self.lifespan > 0:
            raise ValueError(f"lifespan: must be > 0 s or None, got {self.lifespan!r}")


DEFAULT = TopicQos(reliable=True, depth=10)
"""ROS 2's default (``rclcpp::QoS(10)``): commands, requests, the log's tick topic."""
SENSOR_DATA = TopicQos(reliable=False, depth=10)
"""Sensor data (motion-capture poses, sonar): best effort, keep-last 10."""
LATCHED = TopicQos(reliable=True, depth=1, transient_local=True)
"""The e-stop: reliable, transient local, keep-last 1."""
ROSOUT = TopicQos(reliable=True, depth=1000, transient_local=True, lifespan=10.0)
"""``/rosout``, as rcl offers it (``rmw_qos_profile_rosout_default``): a console started a
little later still gets the last 10 s."""

# rmw/types.h
_KEEP_LAST = 1
_RELIABLE, _BEST_EFFORT = 1, 2
_TRANSIENT_LOCAL, _VOLATILE = 1, 2
_AUTOMATIC = 1
_INFINITE = (9223372036, 854775807)  # RMW_DURATION_INFINITE, sec and nsec


def offered_qos_profiles(qos: TopicQos) -> str:
    """``offered_qos_profiles`` of a topic offered with ``qos``, as rosbag2 writes it.

    >>> print(offered_qos_profiles(SENSOR_DATA).splitlines()[:4])
    ['- history: 1', '  depth: 10', '  reliability: 2', '  durability: 2']
    """
    def duration(policy: str, seconds: float | None) -> list[str]:
        sec, nsec = _INFINITE if seconds is None else divmod(round(seconds * 1e9), 10**9)
        return [f"  {policy}:", f"    sec: {sec}", f"    nsec: {nsec}"]

    return "\n".join([
        f"- history: {_KEEP_LAST}",
        f"  depth: {qos.depth}",
        f"  reliability: {_RELIABLE if qos.reliable else _BEST_EFFORT}",
        f"  durability: {_TRANSIENT_LOCAL if qos.transient_local else _VOLATILE}",
        *duration("deadline", None),
        *duration("lifespan", qos.lifespan),
        f"  liveliness: {_AUTOMATIC}",
        *duration("liveliness_lease_duration", None),
        "  avoid_ros_namespace_conventions: false",
    ])
