"""biosteer's logs read by an independent ROS 2 bag reader (``rosbags``): every topic, every
message, the schema names as ROS 2 spells them; and the rosbag2 directory (``metadata.yaml``)
that ``deploy --log DIR`` writes for ``ros2 bag play``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mcap_ros2")
rosbags = pytest.importorskip("rosbags", reason="rosbags is in the [test] extra")

from biosteer.runtime.bag import METADATA, storage_file  # noqa: E402
from test_ros_log import NAMES, _write  # noqa: E402


def _expected() -> dict[str, str]:
    topics = {f"/{n}/pose": "geometry_msgs/msg/PoseStamped" for n in NAMES}
    topics.update({f"/{n}/cmd_vel": "geometry_msgs/msg/Twist" for n in NAMES})
    topics["/biosteer/tick"] = "biosteer_msgs/msg/Tick"
    return topics


def read_with_rosbags(path: Path) -> tuple[dict[str, str], dict[str, int], dict[str, object]]:
    """Topics -> types, topics -> messages decoded, and the last message of each topic, as
    rosbags reads ``path`` (an MCAP file or a rosbag2 directory)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    counts: dict[str, int] = {}
    last: dict[str, object] = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, _, raw in reader.messages():
            last[conn.topic] = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    return types, counts, last


@pytest.mark.parametrize("as_directory", [False, True], ids=["mcap-file", "rosbag2-dir"])
def test_rosbags_reads_every_topic_and_message(tmp_path: Path, as_directory: bool) -> None:
    path = tmp_path / ("run" if as_directory else "run.mcap")
    _write(path, 40)
    if as_directory:
        assert storage_file(path).is_file()
        meta = (path / METADATA).read_text()
        assert "storage_identifier: 'mcap'" in meta and "message_count: 280" in meta
    types, counts, last = read_with_rosbags(path)
    assert types == _expected()
    assert counts == {topic: 40 for topic in _expected()}
    pose = last["/p1/pose"]
    assert pose.header.frame_id == "world"  # type: ignore[attr-defined]
    assert np.isclose(pose.pose.position.x, 0.06 * 0.04 * 39)  # type: ignore[attr-defined]
    tick = last["/biosteer/tick"]
    assert list(tick.forward_speed) == [0.06] * 3  # type: ignore[attr-defined]


def test_log2nc_reads_a_bag_directory(tmp_path: Path) -> None:
    from biosteer.runtime.mcap_log import log_to_dataset

    _write(tmp_path / "run", 25)
    ds = log_to_dataset(tmp_path / "run")
    assert ds.sizes["time"] == 25 and ds.sizes["agent"] == 3
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match=r"without an \.mcap file"):
        log_to_dataset(empty)


@pytest.mark.parametrize("as_directory", [False, True], ids=["mcap-file", "rosbag2-dir"])
def test_each_topic_says_the_qos_it_offers_live(tmp_path: Path, as_directory: bool) -> None:
    """rosbags reads each topic's ``offered_qos_profiles`` (the MCAP channel's metadata, or
    metadata.yaml): poses best effort, commands and ticks reliable; what ``ros2 bag play``
    would offer on replay."""
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosDurability, QosHistory, QosReliability
    from rosbags.typesys import Stores, get_typestore

    path = tmp_path / ("run" if as_directory else "run.mcap")
    _write(path, 5)
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        offered = {c.topic: c.ext.offered_qos_profiles  # type: ignore[union-attr]
                   for c in reader.connections}
    assert set(offered) == set(_expected())
    for topic, profiles in offered.items():
        assert len(profiles) == 1, topic
        qos = profiles[0]
        want = QosReliability.BEST_EFFORT if topic.endswith("/pose") else QosReliability.RELIABLE
        assert qos.reliability == want, topic
        assert qos.history == QosHistory.KEEP_LAST and qos.depth == 10, topic
        assert qos.durability == QosDurability.VOLATILE, topic
        assert qos.deadline.sec == 9223372036 and qos.deadline.nsec == 854775807, topic
