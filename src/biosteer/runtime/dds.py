"""DDS plumbing: Cyclone configuration, one participant per process, ROS 2 QoS profiles.

Cyclone DDS reads its configuration (``CYCLONEDDS_URI``) when the first domain is created in a
process, so ``configure`` must run before ``participant``; ``participant`` refuses a second,
different configuration instead of silently keeping the first.

Two configurations:

- ``DdsConfig.loopback(domain_id)``: the loopback interface only, no multicast, unicast
  discovery through 127.0.0.1. The default for tests, the virtual test-bed and the viewer: no
  packet leaves the machine and tests on other domain ids never hear each other.
- A lab configuration, e.g. ``DdsConfig(domain_id=0, interface="eth0",
  peers=("192.168.1.10", "192.168.1.11"))``: the interface facing the robots; with peers listed,
  discovery is unicast to them (for networks that drop multicast, e.g. Wi-Fi); with
  ``allow_multicast=True`` and no peers, standard SPDP multicast discovery. The ROS 2 nodes on the
  robots must use the same ``ROS_DOMAIN_ID`` (here ``domain_id``).

Every reader and writer made here is announced on ``ros_discovery_info`` as an endpoint of the
process's ROS 2 node (``set_node``; ``biosteer.runtime.graph``), so ``ros2 node list`` and
rqt_graph show biosteer's nodes and topics.
"""

from __future__ import annotations

import functools
import ipaddress
import os
import socket
import weakref
from dataclasses import dataclass, replace
from typing import Any
from xml.sax.saxutils import quoteattr

from biosteer.config.errors import ConfigError
from biosteer.runtime.qos import DEFAULT, LATCHED, SENSOR_DATA, TopicQos

# DDS allows domain ids 0..232 with the default port mapping (7400 + 250 * id must fit in 16 bits).
MAX_DOMAIN_ID = 232


@dataclass(frozen=True)
class DdsConfig:
    """Where and how this process talks DDS.

    Attributes
    ----------
    domain_id : int, 0..232, the ROS 2 ``ROS_DOMAIN_ID``.
    interface : str, network interface name or address ("lo", "eth0", "192.168.1.5").
    allow_multicast : bool, multicast discovery and data; False for loopback and most Wi-Fi.
    peers : tuple of str, addresses contacted by unicast discovery.
    max_participants : int, participant indices probed per machine (unicast discovery).
    """

    domain_id: int = 0
    interface: str = "lo"
    allow_multicast: bool = False
    peers: tuple[str, ...] = ("127.0.0.1",)
    max_participants: int = 32

    def __post_init__(self) -> None:
        if isinstance(self.domain_id, bool) or not isinstance(self.domain_id, int) or not (
            0 <= self.domain_id <= MAX_DOMAIN_ID
        ):
            raise ValueError(
                f"domain_id: must be a whole number in 0..{MAX_DOMAIN_ID}, got {self.domain_id!r}"
            )
        if not isinstance(self.interface, str) or not self.interface or len(
                self.interface) > 64 or not self.interface.isprintable():
            raise ValueError(f"interface: must be an interface name or address, got "
                             f"{_short(self.interface)}")
        if not isinstance(self.allow_multicast, bool):
            raise ValueError(f"allow_multicast: must be true or false, got "
                             f"{self.allow_multicast!r}")
        if not isinstance(self.peers, tuple | list):
            raise ValueError(f"peers: must be a list of addresses like [\"127.0.0.1\"], got "
                             f"{_short(self.peers)}")
        if self.peers and all(isinstance(p, str) and len(p) == 1 for p in self.peers):
            raise ValueError(f"peers: must be a list of addresses like [\"127.0.0.1\"], got the "
                             f"characters of a string {_short(''.join(self.peers))}")
        if len(self.peers) > MAX_PEERS:
            raise ValueError(f"peers: at most {MAX_PEERS} addresses, got {len(self.peers)}")
        for k, peer in enumerate(self.peers):
            resolve_peer(peer, f"peers[{k}]")
        if not self.allow_multicast and not self.peers:
            raise ValueError("peers: without multicast at least one peer address is needed "
                             "(e.g. '127.0.0.1'), or set allow_multicast = true")
        if isinstance(self.max_participants, bool) or not isinstance(
                self.max_participants, int) or not 1 <= self.max_participants <= 120:
            raise ValueError(f"max_participants: must be in 1..120, got "
                             f"{_short(self.max_participants)}")

    @classmethod
    def loopback(cls, domain_id: int = 0) -> DdsConfig:
        """Loopback-only configuration on ``domain_id``."""
        return cls(domain_id=domain_id)

    def to_xml(self) -> str:
        """The Cyclone DDS XML configuration (the value of ``CYCLONEDDS_URI``)."""
        peers = "".join(f"<Peer Address={quoteattr(resolve_peer(p))}/>" for p in self.peers)
        multicast = "true" if self.allow_multicast else "false"
        discovery = (
            f"<ParticipantIndex>auto</ParticipantIndex>"
            f"<MaxAutoParticipantIndex>{self.max_participants}</MaxAutoParticipantIndex>"
        )
        if peers:
            discovery += f"<Peers>{peers}</Peers>"
        return (
            '<CycloneDDS xmlns="https://cdds.io/config"><Domain Id="any"><General>'
            f"<Interfaces><NetworkInterface name={quoteattr(self.interface)}/></Interfaces>"
            f"<AllowMulticast>{multicast}</AllowMulticast></General>"
            f"<Discovery>{discovery}</Discovery>"
            # match Fast DDS's endpoints by type name, as ROS 2 does: Cyclone cannot resolve
            # the XTypes type objects that Fast DDS 3 (rmw_fastrtps) announces for nested
            # sequences (rmw_dds_common/ParticipantEntitiesInfo) and would never match them
            f"<Compatibility><IgnoreTypeInformation>{FASTDDS_VENDOR}</IgnoreTypeInformation>"
            "</Compatibility>"
            # a writer being deleted waits this long for acks from readers that may be dead
            "<Internal><WriterLingerDuration>200 ms</WriterLingerDuration></Internal>"
            "</Domain></CycloneDDS>"
        )

    def environment(self) -> dict[str, str]:
        """Environment variables giving a child process (or the ``cyclonedds`` CLI) this
        configuration."""
        return {"CYCLONEDDS_URI": self.to_xml(), "ROS_DOMAIN_ID": str(self.domain_id)}


FASTDDS_VENDOR = "1.15"
"""RTPS vendor id of eProsima Fast DDS, whose type information Cyclone is told to ignore."""

MAX_PEERS = 256
"""Most peer addresses a lab file may list."""


def _short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters (error lines stay short)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


@functools.lru_cache(maxsize=512)
def resolve_peer(peer: Any, where: str = "peers") -> str:
    """The IPv4 address of a peer (an address literal, or a host name resolved now), or
    ValueError starting with ``where``: Cyclone aborts the process (SIGABRT) on an address it
    cannot use (unresolvable, invalid, IPv6 on its IPv4 transport), so none may reach it."""
    if not isinstance(peer, str) or not peer or len(peer) > 253 or not peer.isprintable():
        raise ValueError(f"{where}: must be an IP address or host name, got {_short(peer)}")
    try:
        address = ipaddress.ip_address(peer)
    except ValueError:
        address = None
    if address is not None:
        if address.version != 4:
            raise ValueError(f"{where}: {_short(peer)} is IPv6; biosteer's DDS configuration "
                             "speaks UDP over IPv4")
        if address.is_unspecified:  # Cyclone crashes (SIGSEGV) on 0.0.0.0
            raise ValueError(f"{where}: {_short(peer)} is no peer's address")
        return str(address)
    if all(c.isdigit() or c in ".:" for c in peer) or ":" in peer:
        raise ValueError(f"{where}: {_short(peer)} is not a valid IPv4 address")
    try:
        infos = socket.getaddrinfo(peer, None, family=socket.AF_INET, proto=socket.IPPROTO_UDP)
    except (OSError, UnicodeError) as err:
        raise ValueError(f"{where}: cannot resolve host {_short(peer)} ({err})") from None
    return str(infos[0][4][0])


def check_interface(config: DdsConfig) -> None:
    """ConfigError unless ``config.interface`` names a network interface of this machine or
    one of its IPv4 addresses (Cyclone would abort or fail later)."""
    name = config.interface
    names = {n for _, n in socket.if_nameindex()}
    if name in names:
        return
    try:
        address = ipaddress.ip_address(name)
    except ValueError:
        raise ConfigError(f"dds.interface: no interface {_short(name)} on this machine; "
                          f"interfaces: {', '.join(sorted(names))}") from None
    if address.version != 4:
        raise ConfigError(f"dds.interface: {name} is IPv6; name the interface or its IPv4 "
                          "address")
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind((str(address), 0))
    except OSError:
        raise ConfigError(f"dds.interface: {address} is not an address of this "
                          "machine") from None


_active: DdsConfig | None = None
_participant: Any = None


def configure(config: DdsConfig) -> None:
    """Make ``config`` this process's DDS configuration (sets ``CYCLONEDDS_URI``).

    Raises
    ------
    RuntimeError
        if a participant already exists with a different configuration.
    """
    global _active
    if _participant is not None and _active != config:
        raise RuntimeError(
            "dds: a participant already exists with another configuration; configure DDS "
            "before the first participant"
        )
    os.environ["CYCLONEDDS_URI"] = config.to_xml()
    _active = config


def participant(config: DdsConfig) -> Any:
    """The process's ``DomainParticipant`` for ``config`` (created on first use)."""
    global _participant
    from cyclonedds.domain import DomainParticipant

    configure(config)
    if _participant is None:
        from cyclonedds.core import DDSException, Policy, Qos

        from biosteer.runtime.graph import ENCLAVE_USER_DATA

        check_interface(config)
        try:
            _participant = DomainParticipant(config.domain_id,
                                             qos=Qos(Policy.Userdata(ENCLAVE_USER_DATA)))
        except DDSException as err:
            raise ConfigError(
                f"dds: Cyclone DDS could not start a participant on interface "
                f"{config.interface!r}, domain {config.domain_id} ({err}); check dds.interface "
                "against `ip link` and dds.domain_id (0-232)"
            ) from None
        _announce()
    return _participant


_node: tuple[str, str] | None = ("biosteer", "/")
_announcer: Any = None
_endpoints: list[tuple[str, bytes, Any]] = []


def set_node(name: str | None, namespace: str = "/") -> None:
    """The ROS 2 node this process's participant announces (``ros_discovery_info``), e.g.
    ``biosteer_deploy``; None announces none. Default ``biosteer``. Call it before the first
    participant, or at any time to rename the node."""
    global _node
    if name is not None:
        from biosteer.runtime.graph import check_node

        check_node(name, namespace)
    _node = None if name is None else (name, namespace)
    if _participant is not None:
        _announce()


def node_name() -> str | None:
    """The ROS 2 node this process announces (``set_node``), as rcl names its logger:
    ``name``, or ``ns.name`` under a namespace; None when it announces none."""
    if _node is None:
        return None
    name, namespace = _node
    return ".".join([*namespace.strip("/").split("/"), name]).lstrip(".")


def _register(kind: str, entity: Any) -> Any:
    """Remember a new reader or writer (by GUID, without keeping it alive) and re-announce."""
    _endpoints.append((kind, entity.guid.bytes, weakref.ref(entity)))
    _announce()
    return entity


def _announce() -> None:
    """Publish ``ros_discovery_info`` with the node's live readers and writers."""
    global _announcer
    if _node is None or _participant is None:
        return
    if _announcer is None:
        from biosteer.runtime.graph import GraphAnnouncer

        _announcer = GraphAnnouncer(_participant)
    _endpoints[:] = [e for e in _endpoints if e[2]() is not None]
    _announcer.publish(_node[0], _node[1], [g for k, g, _ in _endpoints if k == "reader"],
                       [g for k, g, _ in _endpoints if k == "writer"])


def dds_qos(profile: TopicQos) -> Any:
    """Cyclone's QoS for ``profile`` (``biosteer.runtime.qos``, where the profiles live)."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.util import duration

    reliability = (Policy.Reliability.Reliable(duration(milliseconds=100)) if profile.reliable
                   else Policy.Reliability.BestEffort)
    durability = (Policy.Durability.TransientLocal if profile.transient_local
                  else Policy.Durability.Volatile)
    policies = [reliability, Policy.History.KeepLast(profile.depth), durability]
    if profile.transient_local:
        # what a late reader gets follows Cyclone's durability-service history (default
        # keep-last 1), not the writer's: without this a reader joining after two lines on
        # /rosout got only the last (tests/test_ros_rosout.py)
        policies.append(Policy.DurabilityService(0, Policy.History.KeepLast(profile.depth),
                                                 -1, -1, -1))
    if profile.lifespan is not None:
        policies.append(Policy.Lifespan(duration(seconds=profile.lifespan)))
    return Qos(*policies)


def reliable_qos(depth: int = DEFAULT.depth) -> Any:
    """ROS 2 default QoS (``qos.DEFAULT``): reliable, keep-last ``depth`` (10), volatile."""
    return dds_qos(replace(DEFAULT, depth=depth))


def latched_qos(depth: int = LATCHED.depth) -> Any:
    """The e-stop's QoS (``qos.LATCHED``): reliable, transient local, keep-last ``depth`` (1:
    a reader created later gets the last value of every live writer)."""
    return dds_qos(replace(LATCHED, depth=depth))


def best_effort_qos(depth: int = SENSOR_DATA.depth) -> Any:
    """Sensor-data QoS (``qos.SENSOR_DATA``; motion-capture poses, sonar): best effort,
    keep-last ``depth``."""
    return dds_qos(replace(SENSOR_DATA, depth=depth))


def writer(config: DdsConfig, ros_topic: str, msg_type: type, qos: Any) -> Any:
    """A ``DataWriter`` of ``msg_type`` on the ROS 2 topic ``ros_topic``."""
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from biosteer.runtime.messages import dds_topic

    dp = participant(config)
    return _register("writer", DataWriter(dp, _topic(dp, dds_topic(ros_topic), msg_type, qos,
                                                    Topic), qos=qos))


def reader(config: DdsConfig, ros_topic: str, msg_type: type, qos: Any) -> Any:
    """A ``DataReader`` of ``msg_type`` on the ROS 2 topic ``ros_topic`` (poll with
    ``take(N)``)."""
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    from biosteer.runtime.messages import dds_topic

    dp = participant(config)
    return _register("reader", DataReader(dp, _topic(dp, dds_topic(ros_topic), msg_type, qos,
                                                    Topic), qos=qos))


def take_serialized(rd: Any, n: int) -> list[tuple[bytes, Any]]:
    """Take up to ``n`` samples of the reader ``rd`` as (CDR bytes, ``SampleInfo``) pairs,
    oldest first, without deserializing them (``biosteer.runtime.cdr`` reads the ones a
    controller polls at rate). It is the call ``DataReader.take`` makes before it
    deserializes every sample; ``tests/test_cdr.py`` checks it against ``take``."""
    from cyclonedds._clayer import ddspy_take
    from cyclonedds.core import DDSException, InstanceState, SampleState, ViewState

    got = ddspy_take(rd._ref, SampleState.Any | ViewState.Any | InstanceState.Any, n)
    if isinstance(got, int):
        raise DDSException(got, f"Occurred while taking data in {rd!r}")
    return list(got)


_topics: dict[tuple[str, type], Any] = {}


def _topic(dp: Any, name: str, msg_type: type, qos: Any, make: Any) -> Any:
    """One ``Topic`` per name and type in the process (Cyclone refuses a second one with other
    QoS); readers and writers carry their own QoS."""
    key = (name, msg_type)
    if key not in _topics:
        _topics[key] = make(dp, name, msg_type, qos=qos)
    return _topics[key]
