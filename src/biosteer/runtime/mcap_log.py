"""MCAP logs of control runs, with ROS 2 message schemas, and their conversion to Datasets.

Every tick writes, with ``log_time`` = the tick's UNIX time:

- ``/<robot>/pose``: ``geometry_msgs/PoseStamped``, the pose the law used (world ENU);
- ``/<robot>/cmd_vel``: ``geometry_msgs/Twist``, the command sent (after the safety layer);
- ``/biosteer/tick``: ``biosteer_msgs/Tick``, everything of the tick in arrays over robots
  (poses, validity, commands, polarization, timing) and one array per diagnostic the law and
  the control loop declare (``biosteer.runtime.tick_schema``): the law's ``LawSpec.diagnostics``
  (TVA's Theta_i, Theta, groups, ...; MMC's shape variables and E), so a new law is logged
  without a change here.

Foxglove and ``ros2 bag`` tools read all three (the tick's definition is ROS 2 ``.msg`` text);
``log_to_dataset`` reads the ticks back into the results Dataset layout of
``run_control_loop``, each diagnostic with its declared dims, dtype and units, so the analyses
run on robot logs.
Chunks are closed and flushed to the file every ``flush_interval`` s (0.5 s): a process killed
with SIGKILL loses at most that much, and ``read_ticks`` reads a file without its summary
section (truncated at any byte) up to its last complete chunk.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import struct
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np
import xarray as xr

from biosteer.laws.base import DiagnosticSpec
from biosteer.robots.protocol import Command, PoseBatch
from biosteer.runtime.cdr import checked_seconds
from biosteer.runtime.qos import DEFAULT, SENSOR_DATA, TopicQos, offered_qos_profiles
from biosteer.runtime.tick_schema import (
    FIXED_SIZES,
    LAYOUT_RECORD,
    SIZES_RECORD,
    TICK_TYPE,
    TickLayout,
)

TICK_TOPIC = "/biosteer/tick"


def _ns(t: float) -> int:
    return round(t * 1e9)


def _offered(qos: TopicQos) -> dict[str, str]:
    return {"offered_qos_profiles": offered_qos_profiles(qos)}


class McapLogger:
    """Writes ticks of a control run to an MCAP file.

    Parameters
    ----------
    path : output file (``.mcap``), or a rosbag2 directory for a path without that suffix
        (``<path>/<name>_0.mcap`` and, on ``close``, ``metadata.yaml``; ``runtime.bag``); an
        existing file is refused, never overwritten.
    names : robot names, in array order.
    flush_interval : s, chunks are closed and flushed at least this often.
    metadata : str -> str, stored as the ``biosteer`` metadata record (the LAB.toml text, ...).
    diagnostics : the law's diagnostic declarations; default: those of the registered law
        named by ``metadata["law"]`` (``LawSpec.diagnostics``), none when it names no law. The
        control loop's (``CONTROL_DIAGNOSTICS``) are always logged.
    """

    def __init__(self, path: str | Path, names: Sequence[str], flush_interval: float = 0.5,
                 metadata: Mapping[str, str] | None = None,
                 diagnostics: Sequence[DiagnosticSpec] | None = None) -> None:
        from mcap.writer import CompressionType, Writer

        from biosteer.runtime.messages import MSG_DEFINITIONS, PoseStamped, Twist

        if diagnostics is None:
            diagnostics = _declared((metadata or {}).get("law"))
        self.layout = TickLayout.of(diagnostics)
        self._encode = self.layout.encoder()
        from biosteer.runtime.bag import is_bag_directory, storage_file

        self.bag = Path(path) if is_bag_directory(path) else None
        """The rosbag2 directory when ``path`` has no ``.mcap`` suffix (``runtime.bag``)."""
        self.path = storage_file(path) if self.bag is not None else Path(path)
        self._made = self.bag if self.bag is not None and not self.bag.exists() else None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:  # never over an earlier log (see ``runtime.bag.new_log_path``)
            self._file: IO[bytes] = self.path.open("xb")
        except FileExistsError:
            raise ValueError(f"path: {str(self.path)!r} holds a log already, which would be "
                             f"lost") from None
        fcntl.flock(self._file.fileno(), fcntl.LOCK_EX)  # a live log (``never_started``)
        self._writer = Writer(self._file, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="biosteer")
        self.names = tuple(names)
        meta = {"names": json.dumps(self.names), **(metadata or {})}
        self._writer.add_metadata("biosteer", dict(meta))
        self._writer.add_metadata(LAYOUT_RECORD, {"diagnostics": self.layout.to_json()})
        self._sizes: dict[str, int] = {"agent": len(self.names), **FIXED_SIZES}
        self._channels: dict[str, int] = {}
        # each channel says what its topic offers live (the MCAP ros2 profile asks for it;
        # rosbag2 plays a log back with it)
        for cls, topic_fmt, qos in ((PoseStamped, "/{}/pose", SENSOR_DATA),
                                    (Twist, "/{}/cmd_vel", DEFAULT)):
            schema = self._schema(cls, MSG_DEFINITIONS)
            for name in self.names:
                self._channels[topic_fmt.format(name)] = self._writer.register_channel(
                    topic_fmt.format(name), "cdr", schema, _offered(qos))
        tick_schema = self._writer.register_schema(TICK_TYPE, "ros2msg",
                                                   self.layout.definition().encode())
        self._channels[TICK_TOPIC] = self._writer.register_channel(TICK_TOPIC, "cdr",
                                                                   tick_schema, _offered(DEFAULT))
        self.flush_interval = float(flush_interval)
        self._last_flush = time.monotonic()
        self._sequence = 0
        self._writer.flush()

    def _schema(self, cls: type, definitions: Mapping[str, str]) -> int:
        from biosteer.runtime.messages import ROS_TYPES

        ros_type = ROS_TYPES[cls]
        return int(self._writer.register_schema(ros_type, "ros2msg",
                                                definitions[ros_type].encode()))

    def _write(self, topic: str, payload: bytes, stamp: float) -> None:
        self._writer.add_message(self._channels[topic], log_time=_ns(stamp), data=payload,
                                 publish_time=_ns(stamp), sequence=self._sequence)

    def log_tick(self, stamp: float, t: float, poses: PoseBatch, command: Command,
                 diagnostics: Mapping[str, Any], compute_time: float, lateness: float) -> None:
        """Write one tick.

        Parameters
        ----------
        stamp : UNIX time of the tick, s.
        t : s since the run started.
        poses : PoseBatch the law used (stamps in UNIX time).
        command : Command sent (after the safety layer).
        diagnostics : name -> Diagnostic, as ``control_step`` returns them; each must be
            declared (``self.layout``) and match its declaration, else ``ValueError`` names it.
            A declared one left out is logged as an empty array (not computed).
        compute_time, lateness : s.
        """
        from biosteer.runtime.messages import (
            Header,
            Point,
            Pose,
            PoseStamped,
            Time,
            Twist,
            Vector3,
            yaw_quaternion,
        )

        diagnostic_fields = self._diagnostic_fields(diagnostics)  # refused before any write
        pos = np.asarray(poses.position, dtype=float)
        head = np.asarray(poses.heading, dtype=float)
        v = np.asarray(command.forward_speed, dtype=float)
        w = np.asarray(command.turn_rate, dtype=float)
        for i, name in enumerate(self.names):
            msg = PoseStamped(Header(Time.from_seconds(float(poses.stamp[i])), "world"),
                              Pose(Point(float(pos[i, 0]), float(pos[i, 1]), 0.0),
                                   yaw_quaternion(float(head[i]))))
            self._write(f"/{name}/pose", msg.serialize(), stamp)
            twist = Twist(Vector3(float(v[i]), 0.0, 0.0), Vector3(0.0, 0.0, float(w[i])))
            self._write(f"/{name}/cmd_vel", twist.serialize(), stamp)

        tangent = np.column_stack([np.cos(head), np.sin(head)])
        time_msg = Time.from_seconds(stamp)
        fields: dict[str, Any] = {
            "stamp": {"sec": time_msg.sec, "nanosec": time_msg.nanosec}, "t": float(t),
            "x": pos[:, 0].tolist(), "y": pos[:, 1].tolist(), "heading": head.tolist(),
            "pose_stamp": np.asarray(poses.stamp, dtype=float).tolist(),
            "pose_valid": np.asarray(poses.valid, dtype=np.uint8).tolist(),
            "forward_speed": v.tolist(), "turn_rate": w.tolist(),
            "polarization": float(np.linalg.norm(tangent.mean(axis=0))),
            "compute_time": float(compute_time), "lateness": float(lateness),
            "pose_age": (stamp - np.asarray(poses.stamp, dtype=float)).tolist(),
        }
        fields.update(diagnostic_fields)
        self._write(TICK_TOPIC, self._encode(fields), stamp)
        self._sequence += 1
        if time.monotonic() - self._last_flush >= self.flush_interval:
            self.flush()

    def _diagnostic_fields(self, diagnostics: Mapping[str, Any]) -> dict[str, list[Any]]:
        """Each declared diagnostic's field: its values flattened, ``[]`` where left out."""
        undeclared = sorted(set(diagnostics) - set(self.layout.keys))
        if undeclared:
            raise ValueError(f"diagnostics {undeclared} are not declared: add a DiagnosticSpec "
                             "for each to the law's LawSpec.diagnostics (or pass diagnostics= "
                             "to McapLogger)")
        fields: dict[str, list[Any]] = {}
        new_sizes: dict[str, int] = {}
        for key, spec in zip(self.layout.keys, self.layout.diagnostics, strict=True):
            d = diagnostics.get(key)
            if d is None:
                fields[spec.name] = []
                continue
            values = spec.check(d)
            for dim, size in zip(spec.dims, values.shape, strict=True):
                known = self._sizes.get(dim, new_sizes.get(dim))
                if known is None:
                    new_sizes[dim] = size
                elif known != size:
                    raise ValueError(f"{key}: dimension {dim!r} has {size} entries at this tick,"
                                     f" {known} before; a log holds one size per run")
            fields[spec.name] = values.ravel().tolist()
        if new_sizes:
            # a metadata record lands before the open chunk: a reader sees it before the tick
            self._writer.add_metadata(SIZES_RECORD, {k: str(v) for k, v in new_sizes.items()})
            self._sizes.update(new_sizes)
        return fields

    def flush(self) -> None:
        """Close the open chunk and push everything to the operating system."""
        self._writer.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the summary section and close the file. A log of no tick (a run that never
        started: no poses within the wait, a failed connection, a stop before the first poses)
        is removed instead: it records nothing, and would refuse the same command again (an
        earlier log is never written over)."""
        if not self._file.closed:
            self._writer.finish()
            self._file.close()
            if self._sequence == 0:
                self.path.unlink(missing_ok=True)
                if self._made is not None:
                    with contextlib.suppress(OSError):  # only the folder made for it, emptied
                        self._made.rmdir()
                return
            if self.bag is not None:
                from biosteer.runtime.bag import write_metadata

                write_metadata(self.bag, self.path)


def _records(path: str | Path) -> Iterator[Any]:
    """MCAP records of ``path`` in file order, stopping quietly at a truncated end, or at a
    chunk whose bytes are not all there yet (a live file, read while a chunk is written:
    its compressed data does not decompress)."""
    import zstandard
    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader

    with Path(path).open("rb") as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=False)
        try:
            yield from reader.records
        except (McapError, EOFError, ValueError, OSError, struct.error, zstandard.ZstdError):
            return


MCAP_MAGIC = b"\x89MCAP"


def check_mcap(path: str | Path) -> None:
    """Raise ``ValueError`` naming ``path`` unless it starts with the MCAP magic bytes."""
    with Path(path).open("rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise ValueError(f"{path}: not an MCAP file (it does not start with the MCAP magic "
                         "bytes), so no biosteer ticks to read; pass the .mcap log written by "
                         "`biosteer deploy --log`")


class Stamp(NamedTuple):
    """A logged ``builtin_interfaces/Time``: seconds and nanoseconds since the UNIX epoch."""

    sec: int
    nanosec: int

    def to_seconds(self) -> float:
        """The time in s (UNIX)."""
        return checked_seconds(self.sec, self.nanosec)


class TickLog(NamedTuple):
    """Everything ``log_to_dataset`` needs from a log.

    meta : the ``biosteer`` metadata record (str -> str).
    layout : the ticks' diagnostic declarations (empty for a log without them).
    sizes : dimension name -> size (``agent``, ``axis`` and those the ticks recorded).
    ticks : decoded ``biosteer_msgs/msg/Tick`` messages, in file order; attributes are the
        message's fields (``stamp`` as a ``Stamp``).
    """

    meta: dict[str, str]
    layout: TickLayout
    sizes: dict[str, int]
    ticks: list[Any]


def read_log(path: str | Path) -> TickLog:
    """Read a log, complete or truncated, decoding the ticks with the ROS 2 schema in the file
    (mcap-ros2-support's decoder)."""
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap_ros2.decoder import DecoderFactory

    meta: dict[str, str] = {}
    layout = TickLayout((), ())
    sizes: dict[str, int] = dict(FIXED_SIZES)
    schemas: dict[int, Any] = {}
    decoders: dict[int, Any] = {}
    factory = DecoderFactory()
    ticks: list[Any] = []
    for record in _records(path):
        if isinstance(record, Message) and record.channel_id in decoders:
            tick = decoders[record.channel_id](record.data)
            tick.stamp = Stamp(int(tick.stamp.sec), int(tick.stamp.nanosec))
            ticks.append(tick)
        elif isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel) and record.topic == TICK_TOPIC:
            decoder = factory.decoder_for(record.message_encoding, schemas.get(record.schema_id))
            if decoder is None:
                raise ValueError(f"{path}: {TICK_TOPIC} has no ROS 2 schema to decode it with")
            decoders[record.id] = decoder
        elif isinstance(record, Metadata) and record.name == "biosteer":
            meta.update(record.metadata)
        elif isinstance(record, Metadata) and record.name == LAYOUT_RECORD:
            layout = TickLayout.from_json(record.metadata["diagnostics"])
        elif isinstance(record, Metadata) and record.name == SIZES_RECORD:
            sizes.update({k: int(v) for k, v in record.metadata.items()})
    if "names" in meta:
        sizes["agent"] = len(json.loads(meta["names"]))
    return TickLog(meta, layout, sizes, ticks)


def never_started(path: str | Path) -> bool:
    """Whether ``path`` is a biosteer log that no process writes (its writer's lock is free)
    and that holds no message: all a deploy killed (SIGKILL, power) before its first tick
    leaves, which records nothing (or an empty file: killed before the log's first bytes).
    False for anything else: a log with a tick, a live one, another MCAP file, a file that is
    not MCAP."""
    from mcap.records import Message, Metadata

    try:
        with Path(path).open("rb") as handle:
            try:
                fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                return False  # a live McapLogger holds it
            ours = Path(path).stat().st_size == 0
            for record in _records(path):
                if isinstance(record, Message):
                    return False
                ours = ours or (isinstance(record, Metadata) and record.name == "biosteer")
            return ours
    except Exception:
        return False


def read_ticks(path: str | Path) -> tuple[dict[str, str], list[Any]]:
    """The ``biosteer`` metadata and every decoded tick of a log (complete or truncated); see
    ``read_log``."""
    log = read_log(path)
    return log.meta, log.ticks


_FILL = {"f": math.nan, "i": -1, "u": 0, "b": False}


def _diagnostic_variable(spec: DiagnosticSpec, ticks: Sequence[Any],
                         sizes: Mapping[str, int]) -> tuple[Any, ...] | None:
    """``(dims, values, attrs)`` of a logged diagnostic; None when no tick has it."""
    flat = [getattr(tk, spec.name) for tk in ticks]
    if not any(len(f) for f in flat):
        return None
    missing = [d for d in spec.dims if d not in sizes]
    if missing:
        raise ValueError(f"{spec.name}: the log records no size for dimension {missing[0]!r}")
    shape = tuple(sizes[d] for d in spec.dims)
    dtype = np.dtype(spec.dtype)
    values = np.full((len(ticks), *shape), _FILL[dtype.kind], dtype=dtype)
    for i, f in enumerate(flat):
        if len(f):
            if len(f) != math.prod(shape):
                raise ValueError(f"{spec.name}: {len(f)} values at tick {i}, expected "
                                 f"{math.prod(shape)} for dims {spec.dims} = {shape}")
            values[i] = np.asarray(list(f), dtype=dtype).reshape(shape)
    return ("time", *spec.dims), values, spec.attrs()


def log_to_dataset(path: str | Path) -> xr.Dataset:
    """A log's ticks as the results Dataset (the layout of ``run_control_loop``).

    Variables: ``position (time, agent, axis)`` m, ``tangent``, ``normal``, ``speed`` m/s and
    ``turn_rate`` rad/s as sent, ``curvature`` 1/m (``turn_rate / speed``), ``polarization``,
    ``pose_valid``, ``pose_age`` s, ``compute_time`` s, ``lateness`` s, and every declared
    diagnostic that the ticks carry, with its declared dims, dtype, ``units`` and ``long_name``:
    the control loop's (``law_curvature``, ``law_turn_rate``, ``sonar_triggered``,
    ``saturated``, ``commanded_turn_rate``) and the law's (TVA: ``contrast``,
    ``flock_contrast``, ``group``, ``neighbours (time, agent, k)``, ...). A tick without an
    optional diagnostic holds NaN (float), -1 (int), 0 (uint8) or False there. ``time`` is s
    since the first logged tick. Raises ``ValueError`` naming ``path`` when it is not an MCAP
    file.
    """
    from biosteer.runtime.bag import find_mcap

    path = find_mcap(path)  # a file, or a rosbag2 directory holding one
    check_mcap(path)
    meta, layout, sizes, ticks = read_log(path)
    if not ticks:
        raise ValueError(f"{path}: no biosteer ticks in this MCAP file")
    names = json.loads(meta.get("names", "[]")) or [f"r{i}" for i in range(len(ticks[0].x))]

    def col(attr: str, dtype: Any = float) -> np.ndarray:
        return np.asarray([list(getattr(tk, attr)) for tk in ticks], dtype=dtype)

    def scalar(attr: str, dtype: Any = float) -> np.ndarray:
        return np.asarray([getattr(tk, attr) for tk in ticks], dtype=dtype)

    heading = col("heading")
    tangent = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    normal = np.stack([-np.sin(heading), np.cos(heading)], axis=-1)
    speed = col("forward_speed")
    rate = col("turn_rate")
    with np.errstate(divide="ignore", invalid="ignore"):
        curvature = np.where(speed != 0, rate / np.where(speed != 0, speed, 1.0), 0.0)
    t = scalar("t")
    a = ("time", "agent")
    data: dict[str, tuple[Any, ...]] = {
        "position": (("time", "agent", "axis"), np.stack([col("x"), col("y")], axis=-1),
                     {"units": "m", "long_name": "position r_i, world frame"}),
        "tangent": (("time", "agent", "axis"), tangent, {"units": "1"}),
        "normal": (("time", "agent", "axis"), normal, {"units": "1"}),
        "speed": (a, speed, {"units": "m/s", "long_name": "forward speed sent"}),
        "turn_rate": (a, rate, {"units": "rad/s", "long_name": "turning rate sent"}),
        "curvature": (a, curvature, {"units": "1/m"}),
        "polarization": (("time",), scalar("polarization"), {"units": "1"}),
        "pose_valid": (a, col("pose_valid", np.uint8).astype(bool), {}),
        "pose_age": (a, col("pose_age"), {"units": "s"}),
        "compute_time": (("time",), scalar("compute_time"), {"units": "s"}),
        "lateness": (("time",), scalar("lateness"), {"units": "s",
                                                     "long_name": "tick start - deadline"}),
    }
    sizes = {**sizes, "agent": len(names)}
    for spec in layout.diagnostics:
        variable = _diagnostic_variable(spec, ticks, sizes)
        if variable is not None:  # what no tick computed is left out, as the loop's Dataset does
            data[spec.name] = variable
    coords = {"time": ("time", t - t[0], {"units": "s"}), "agent": np.arange(len(names)),
              "axis": ["x", "y"]}
    attrs = {"robots": ",".join(names), "source": str(path), "dimension": 2,
             "dt": float(np.median(np.diff(t))) if t.size > 1 else 0.0, **meta}
    attrs.pop("names", None)
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _declared(law: str | None) -> tuple[DiagnosticSpec, ...]:
    """The diagnostics declared by the registered law called ``law`` (none for None)."""
    if law is None:
        return ()
    from biosteer.laws.registry import get_law

    return get_law(law).diagnostics
