"""MCAP logs of control runs, with ROS 2 message schemas, and their conversion to Datasets.

Every tick writes, with ``log_time`` = the tick's UNIX time:

- ``/<robot>/pose``: ``geometry_msgs/PoseStamped``, the pose the law used (world ENU);
- ``/<robot>/cmd_vel``: ``geometry_msgs/Twist``, the command sent (after the safety layer);
- ``/biosteer/tick``: ``biosteer_msgs/Tick``, everything of the tick in arrays over robots
  (poses, validity, commands, Theta_i, Theta, polarization, groups, timing).

Foxglove and ``ros2 bag`` tools read the first two; ``log_to_dataset`` reads the ticks back
into the results Dataset layout of ``run_control_loop``, so the analyses run on robot logs.
Chunks are closed and flushed to the file every ``flush_interval`` s (0.5 s): a process killed
with SIGKILL loses at most that much, and ``read_ticks`` reads a file without its summary
section (truncated at any byte) up to its last complete chunk.
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
import xarray as xr

from biosteer.robots.protocol import Command, PoseBatch

TICK_TOPIC = "/biosteer/tick"


def _ns(t: float) -> int:
    return round(t * 1e9)


class McapLogger:
    """Writes ticks of a control run to an MCAP file.

    Parameters
    ----------
    path : output file (``.mcap``).
    names : robot names, in array order.
    flush_interval : s, chunks are closed and flushed at least this often.
    metadata : str -> str, stored as the ``biosteer`` metadata record (the LAB.toml text, ...).
    """

    def __init__(self, path: str | Path, names: Sequence[str], flush_interval: float = 0.5,
                 metadata: Mapping[str, str] | None = None) -> None:
        from mcap.writer import CompressionType, Writer

        from biosteer.runtime.messages import MSG_DEFINITIONS, PoseStamped, Tick, Twist

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = self.path.open("wb")
        self._writer = Writer(self._file, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="biosteer")
        self.names = tuple(names)
        meta = {"names": json.dumps(self.names), **(metadata or {})}
        self._writer.add_metadata("biosteer", dict(meta))
        self._channels: dict[str, int] = {}
        for cls, topic_fmt in ((PoseStamped, "/{}/pose"), (Twist, "/{}/cmd_vel")):
            schema = self._schema(cls, MSG_DEFINITIONS)
            for name in self.names:
                self._channels[topic_fmt.format(name)] = self._writer.register_channel(
                    topic_fmt.format(name), "cdr", schema)
        self._channels[TICK_TOPIC] = self._writer.register_channel(
            TICK_TOPIC, "cdr", self._schema(Tick, MSG_DEFINITIONS))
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
        diagnostics : name -> Diagnostic (``contrast``, ``flock_contrast``, ``group``, ...).
        compute_time, lateness : s.
        """
        from biosteer.runtime.messages import (
            Header,
            Point,
            Pose,
            PoseStamped,
            Tick,
            Time,
            Twist,
            Vector3,
            yaw_quaternion,
        )

        n = len(self.names)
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

        def diag(name: str, default: Any) -> Any:
            d = diagnostics.get(name)
            return default if d is None else getattr(d, "values", d)

        tangent = np.column_stack([np.cos(head), np.sin(head)])
        tick = Tick(
            stamp=Time.from_seconds(stamp), t=float(t),
            x=pos[:, 0].tolist(), y=pos[:, 1].tolist(), heading=head.tolist(),
            pose_stamp=np.asarray(poses.stamp, dtype=float).tolist(),
            pose_valid=np.asarray(poses.valid, dtype=np.uint8).tolist(),
            forward_speed=v.tolist(), turn_rate=w.tolist(),
            # a law without these diagnostics (MMC) logs NaN / -1 / 0: "not computed"
            contrast=np.asarray(diag("contrast", np.full(n, np.nan)), dtype=float).tolist(),
            flock_contrast=float(diag("flock_contrast", np.nan)),
            polarization=float(np.linalg.norm(tangent.mean(axis=0))),
            group=np.asarray(diag("group", np.full(n, -1)), dtype=np.int32).tolist(),
            n_groups=int(diag("n_groups", 0)), k_used=int(diag("k_used", 0)),
            compute_time=float(compute_time), lateness=float(lateness),
            pose_age=(stamp - np.asarray(poses.stamp, dtype=float)).tolist(),
            sonar_triggered=np.asarray(diag("sonar_triggered", np.zeros(n)),
                                       dtype=np.uint8).tolist(),
        )
        self._write(TICK_TOPIC, tick.serialize(), stamp)
        self._sequence += 1
        if time.monotonic() - self._last_flush >= self.flush_interval:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and push everything to the operating system."""
        self._writer.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the summary section and close the file."""
        if not self._file.closed:
            self._writer.finish()
            self._file.close()


def _records(path: str | Path) -> Iterator[Any]:
    """MCAP records of ``path`` in file order, stopping quietly at a truncated end."""
    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader

    with Path(path).open("rb") as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=False)
        try:
            yield from reader.records
        except (McapError, EOFError, ValueError, OSError, struct.error):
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


def read_ticks(path: str | Path) -> tuple[dict[str, str], list[Any]]:
    """The ``biosteer`` metadata and every decoded ``Tick`` of a log (complete or truncated)."""
    from mcap.records import Channel, Message, Metadata, Schema

    from biosteer.runtime.messages import Tick

    meta: dict[str, str] = {}
    tick_channels: set[int] = set()
    ticks: list[Any] = []
    for record in _records(path):
        if isinstance(record, Metadata) and record.name == "biosteer":
            meta.update(record.metadata)
        elif isinstance(record, Channel) and record.topic == TICK_TOPIC:
            tick_channels.add(record.id)
        elif isinstance(record, Message) and record.channel_id in tick_channels:
            ticks.append(Tick.deserialize(record.data))
        elif isinstance(record, Schema):
            continue
    return meta, ticks


def log_to_dataset(path: str | Path) -> xr.Dataset:
    """A log's ticks as the results Dataset (the layout of ``run_control_loop``).

    Variables: ``position (time, agent, axis)`` m, ``tangent``, ``normal``, ``speed`` m/s,
    ``turn_rate`` rad/s, ``curvature`` 1/m, ``polarization``, ``pose_valid``, ``pose_age`` s,
    ``sonar_triggered``,
    ``compute_time`` s, ``lateness`` s and, where the law computed them (TVA), ``contrast``,
    ``flock_contrast``, ``group``, ``n_groups``, ``k_used``; ``time`` is s since the first
    logged tick. Raises ``ValueError`` naming ``path`` when it is not an MCAP file.
    """
    check_mcap(path)
    meta, ticks = read_ticks(path)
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
        "contrast": (a, col("contrast"), {"long_name": "Theta_i = 1 - x_i . x_N"}),
        "flock_contrast": (("time",), scalar("flock_contrast"),
                           {"long_name": "Theta(t) = sum_i Theta_i"}),
        "group": (a, col("group", np.int64), {"long_name": "communication group"}),
        "n_groups": (("time",), scalar("n_groups", np.int64), {}),
        "k_used": (("time",), scalar("k_used", np.int64), {}),
        "pose_valid": (a, col("pose_valid", np.uint8).astype(bool), {}),
        "pose_age": (a, col("pose_age"), {"units": "s"}),
        "sonar_triggered": (a, col("sonar_triggered", np.uint8).astype(bool),
                            {"long_name": "sonar avoidance overrode the law"}),
        "compute_time": (("time",), scalar("compute_time"), {"units": "s"}),
        "lateness": (("time",), scalar("lateness"), {"units": "s",
                                                     "long_name": "tick start - deadline"}),
    }
    # what the law did not compute (see log_tick) is left out, as the loop's Dataset does
    if np.all(np.isnan(data["flock_contrast"][1])):
        for name in ("contrast", "flock_contrast"):
            del data[name]
    if np.all(data["n_groups"][1] == 0):
        for name in ("group", "n_groups"):
            del data[name]
    if np.all(data["k_used"][1] == 0):
        del data["k_used"]
    coords = {"time": ("time", t - t[0], {"units": "s"}), "agent": np.arange(len(names)),
              "axis": ["x", "y"]}
    attrs = {"robots": ",".join(names), "source": str(path), "dimension": 2,
             "dt": float(np.median(np.diff(t))) if t.size > 1 else 0.0, **meta}
    attrs.pop("names", None)
    return xr.Dataset(data, coords=coords, attrs=attrs)
