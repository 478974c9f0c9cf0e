# mypy: disable-error-code="type-arg,assignment,valid-type,arg-type"
# (cyclonedds spells IDL arrays and sequences ``array[uint8, 16]``, which its stubs do not type.)
"""biosteer in the ROS 2 graph: the ``ros_discovery_info`` topic.

DDS discovery tells a ROS 2 node which participants, readers and writers exist, but not which
ROS 2 *node* owns them: every rmw implementation (rmw_fastrtps, rmw_cyclonedds, rmw_connextdds)
learns that from the topic ``ros_discovery_info`` (no ``rt/`` prefix), type
``rmw_dds_common/msg/ParticipantEntitiesInfo``: for each participant its GID and, per node,
the node's namespace and name and the GIDs of its readers and writers. A GID is the 16-byte
DDS GUID (12-byte prefix, then the 4-byte entity id), as on the wire. The QoS is rmw's:
reliable, transient local, keep-last 1 (a node started later gets the last message of every
live participant). ``ros2 node list``, rqt_graph and rclpy's ``get_node_names()`` read it;
without it biosteer's topics show up with no node.

A biosteer process is one participant with one node (``biosteer_deploy``, ``biosteer_testbed``,
``biosteer_estop``; ``biosteer.runtime.dds.set_node``). ``GraphAnnouncer.publish`` is called by
``biosteer.runtime.dds`` whenever it creates a reader or a writer, so the message always lists
every endpoint alive. The participant also carries ``enclave=/;`` in its USER_DATA, as rmw's
do: rmw_fastrtps adds a participant to its graph only with it.
"""

# No ``from __future__ import annotations``: cyclonedds resolves the field annotations at
# run time.
import re
from dataclasses import dataclass, field
from typing import Any

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, bounded_str, sequence, uint8

DISCOVERY_TOPIC = "ros_discovery_info"
"""The DDS topic name (no ``rt/``: rmw publishes it with ``avoid_ros_namespace_conventions``)."""

ENCLAVE_USER_DATA = b"enclave=/;"
"""USER_DATA of a participant in the root security enclave, as rmw writes it."""

_NODE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


@dataclass
class Gid(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):
    """``rmw_dds_common/msg/Gid``: ``char[16] data``, the entity's DDS GUID."""

    data: array[uint8, 16] = field(default_factory=lambda: [0] * 16)


@dataclass
class NodeEntitiesInfo(IdlStruct, typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
    """``rmw_dds_common/msg/NodeEntitiesInfo``: one node and its endpoints."""

    node_namespace: bounded_str[256] = "/"
    node_name: bounded_str[256] = ""
    reader_gid_seq: sequence[Gid] = field(default_factory=list)
    writer_gid_seq: sequence[Gid] = field(default_factory=list)


@dataclass
class ParticipantEntitiesInfo(
        IdlStruct, typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"):
    """``rmw_dds_common/msg/ParticipantEntitiesInfo``: a participant's nodes."""

    gid: Gid = field(default_factory=Gid)
    node_entities_info_seq: sequence[NodeEntitiesInfo] = field(default_factory=list)


def gid(guid: bytes) -> Gid:
    """The GID of a DDS entity from its 16-byte GUID (``Entity.guid.bytes``)."""
    if len(guid) != 16:
        raise ValueError(f"a DDS GUID has 16 bytes, got {len(guid)}")
    return Gid(list(guid))


def check_node(name: str, namespace: str = "/") -> None:
    """ValueError unless ``name`` is a valid ROS 2 node name and ``namespace`` an absolute
    namespace (``/`` or ``/a/b``).

    >>> check_node("biosteer_deploy")
    >>> check_node("biosteer-deploy")
    Traceback (most recent call last):
    ...
    ValueError: node name: 'biosteer-deploy' is not a ROS 2 node name (letters, digits and _, \
not starting with a digit)
    """
    if not _NODE_NAME.fullmatch(name) or len(name) > 255:
        raise ValueError(f"node name: {name!r} is not a ROS 2 node name (letters, digits and _, "
                         "not starting with a digit)")
    parts = namespace.split("/")
    if not namespace.startswith("/") or (namespace != "/" and not all(
            _NODE_NAME.fullmatch(p) for p in parts[1:])):
        raise ValueError(f"node namespace: {namespace!r} is not an absolute ROS 2 namespace")


def entities_info(participant: bytes, name: str, namespace: str, readers: list[bytes],
                  writers: list[bytes]) -> ParticipantEntitiesInfo:
    """The ``ros_discovery_info`` message of a participant holding one node."""
    check_node(name, namespace)
    node = NodeEntitiesInfo(namespace, name, [gid(g) for g in readers],
                            [gid(g) for g in writers])
    return ParticipantEntitiesInfo(gid(participant), [node])


class GraphAnnouncer:
    """Publishes a participant's ``ros_discovery_info`` (rmw's QoS), again on every change.

    Parameters
    ----------
    dp : the ``DomainParticipant``.
    """

    def __init__(self, dp: Any) -> None:
        from cyclonedds.pub import DataWriter
        from cyclonedds.topic import Topic

        from biosteer.runtime.dds import latched_qos

        qos = latched_qos()  # as rmw_dds_common: reliable, transient local, keep-last 1
        self._participant = dp.guid.bytes
        self._writer = DataWriter(dp, Topic(dp, DISCOVERY_TOPIC, ParticipantEntitiesInfo,
                                            qos=qos), qos=qos)
        self.last: ParticipantEntitiesInfo | None = None
        """The last message published."""

    def publish(self, name: str, namespace: str, readers: list[bytes],
                writers: list[bytes]) -> None:
        """Announce node ``namespace/name`` with these reader and writer GUIDs."""
        msg = entities_info(self._participant, name, namespace, readers, writers)
        if msg != self.last:
            self._writer.write(msg)
            self.last = msg
