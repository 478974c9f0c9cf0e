"""rosbag2 directories around biosteer's MCAP logs (``deploy --log DIR``).

``ros2 bag play`` and ``ros2 bag info`` open a bag *directory*: the storage files plus a
``metadata.yaml`` listing the storage plugin, every topic with its type, serialization format,
offered QoS (``runtime.qos``, as the MCAP channel records it) and message count, the start time
and duration, and the files. ``deploy --log run.mcap``
writes one MCAP file (Foxglove, rosbags and recent rosbag2 read it as it is);
``deploy --log run`` (a name without ``.mcap``) writes the rosbag2 directory ``run/`` with
``run/run_0.mcap`` and, when the log is closed, ``run/metadata.yaml`` (format version 5, which
rosbag2 from Humble on reads). A log cut short (SIGKILL) has no ``metadata.yaml``:
``ros2 bag reindex run`` rebuilds it, and ``log2nc`` reads the MCAP file either way.

A log is never written over: ``new_log_path`` refuses a log path that holds a log already
(before anything connects, so before any robot moves), and ``{time}`` in the path (the lab's
``[log] path`` or ``--log``) is the run's local start time, so that one lab file gives each run
a log of its own, as ``ros2 bag record`` names its bags.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

METADATA = "metadata.yaml"
BAG_VERSION = 5
#: in a log path: the run's local start time, ``YYYYmmdd-HHMMSS``
TIME_FIELD = "{time}"


def is_bag_directory(path: str | Path) -> bool:
    """True when a log path names a rosbag2 directory (no ``.mcap`` suffix)."""
    return Path(path).suffix.lower() != ".mcap"


def storage_file(directory: str | Path) -> Path:
    """The MCAP file inside the bag directory ``directory``: ``<dir>/<dir name>_0.mcap``."""
    folder = Path(directory)
    return folder / f"{folder.name}_0.mcap"


def with_start_time(template: str | Path, now: float | None = None) -> Path:
    """``template`` with ``{time}`` replaced by the local time ``now`` (default: now),
    ``YYYYmmdd-HHMMSS``."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
    return Path(str(template).replace(TIME_FIELD, stamp))


def new_log_path(template: str | Path, name: str, now: float | None = None) -> Path:
    """The log a run writes: ``template`` with ``{time}`` replaced by the local time ``now``
    (default: now), or ``ValueError`` naming ``name`` when a log is there already (an MCAP file,
    or a bag directory's storage file or ``metadata.yaml``): an earlier run's log, which would
    be lost. The one log replaced is a run's that never started and whose process is gone
    (``mcap_log.never_started``: metadata and no message), so a deploy killed before its
    first tick does not refuse the same command."""
    from biosteer.runtime.mcap_log import never_started

    path = with_start_time(template, now)
    held = ((storage_file(path), path / METADATA) if is_bag_directory(path) else (path,))
    if held[0].exists() and not any(p.exists() for p in held[1:]) and never_started(held[0]):
        held[0].unlink()
    if any(p.exists() for p in held):
        raise ValueError(f"{name}: {str(path)!r} holds a log already, which would be lost; give "
                         f"another path, or put {TIME_FIELD} in it for a new name each run")
    return path


def run_log_path(lab_path: str, given: str | Path | None, name: str,
                 now: float | None = None) -> Path | None:
    """The log a deploy writes: ``given`` (``name``: ``--log``, ``log_path``), else the lab's
    ``[log] path`` (``log.path``); None for "" (no log); refused as ``new_log_path`` refuses."""
    chosen = lab_path if given is None else str(given)
    if chosen in ("", "."):
        return None
    return new_log_path(chosen, "log.path" if given is None else name, now)


def find_mcap(path: str | Path) -> Path:
    """The MCAP file of a log given as a file or as a bag directory (ValueError naming the
    directory when it holds none)."""
    folder = Path(path)
    if not folder.is_dir():
        return folder
    files = sorted(folder.glob("*.mcap"))
    if not files:
        raise ValueError(f"{folder}: a folder without an .mcap file; pass the log written by "
                         "`biosteer deploy --log`")
    return files[0]


def _yaml(value: Any, indent: int = 0) -> list[str]:
    """A tiny YAML emitter for the nested dicts, lists, strings and ints of metadata.yaml."""
    pad = " " * indent
    lines: list[str] = []
    if not isinstance(value, dict | list):
        return [pad + _scalar(value)]
    if isinstance(value, dict):
        for key, item in value.items():
            if isinstance(item, dict | list) and item:
                lines.append(f"{pad}{key}:")
                lines += _yaml(item, indent + 2)
            else:
                lines.append(f"{pad}{key}: {_scalar(item)}")
    else:
        for item in value:
            sub = _yaml(item, indent + 2)
            lines.append(f"{pad}- {sub[0].lstrip()}")
            lines += sub[1:]
    return lines


def _scalar(value: Any) -> str:
    if isinstance(value, str) and "\n" in value:
        # a multi-line string (offered_qos_profiles), double-quoted with escapes as rosbag2
        # writes it (a single-quoted one would fold its line breaks into spaces)
        escaped = value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
        return f'"{escaped}"'
    if isinstance(value, str):
        return '""' if not value else "'" + value.replace("'", "''") + "'"
    if isinstance(value, list | dict):
        return "[]" if isinstance(value, list) else "{}"
    return str(int(value))


def write_metadata(directory: str | Path, mcap_file: str | Path) -> Path:
    """Write ``metadata.yaml`` of the bag ``directory`` from the summary of ``mcap_file``
    (topics, types and message counts, start time and duration)."""
    from mcap.reader import make_reader

    with Path(mcap_file).open("rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None or summary.statistics is None:
        raise ValueError(f"{mcap_file}: no summary section (a log cut short); run "
                         "`ros2 bag reindex` on the folder")
    stats = summary.statistics
    start = int(stats.message_start_time)
    duration = max(0, int(stats.message_end_time) - start)
    topics = []
    for channel_id, channel in sorted(summary.channels.items()):
        schema = summary.schemas.get(channel.schema_id)
        topics.append({
            "topic_metadata": {"name": channel.topic,
                               "type": schema.name if schema is not None else "",
                               "serialization_format": channel.message_encoding,
                               "offered_qos_profiles":
                                   channel.metadata.get("offered_qos_profiles", "")},
            "message_count": int(stats.channel_message_counts.get(channel_id, 0)),
        })
    name = Path(mcap_file).name
    info = {"rosbag2_bagfile_information": {
        "version": BAG_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": int(stats.message_count),
        "topics_with_message_count": topics,
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [name],
        "files": [{"path": name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration},
                   "message_count": int(stats.message_count)}],
    }}
    out = Path(directory) / METADATA
    out.write_text("\n".join(_yaml(info)) + "\n")
    return out
