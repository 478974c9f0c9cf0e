"""The ``biosteer_msgs/msg/Tick`` message of MCAP logs, built from diagnostic declarations.

A tick has fixed fields (``FIXED_FIELDS``: time, poses, commands, timing) and then one array
field per declared diagnostic, the control loop's (``CONTROL_DIAGNOSTICS``) and the law's
(``LawSpec.diagnostics``): ``T[] name``, ``T`` the ROS 2 type of the declared dtype, holding the
values flattened in C order over the diagnostic's dims (a scalar is one element). An empty
array means "not computed at this tick" (an optional diagnostic). The message definition
written to the file is the ROS 2 ``.msg`` text of these fields, with a comment line giving
each diagnostic's dims, dtype, units and meaning, so any ROS 2 MCAP reader decodes the ticks.

For programs, the declarations also travel as JSON in the ``biosteer.tick`` metadata record
(``TickLayout.to_json``), and the size of every dimension other than ``agent`` and ``axis``
(TVA's ``k``) in ``biosteer.dims`` records, written when a tick first shows it; from these a
reader rebuilds every diagnostic's variable, dims and attributes without knowing the law.

This module imports ``mcap_ros2`` only in ``TickLayout.encoder``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from biosteer.laws.base import DiagnosticSpec
from biosteer.robots.controller import CONTROL_DIAGNOSTICS

TICK_TYPE = "biosteer_msgs/msg/Tick"
LAYOUT_RECORD = "biosteer.tick"
"""Name of the metadata record holding the tick's diagnostic declarations (key ``diagnostics``)."""
SIZES_RECORD = "biosteer.dims"
"""Name of the metadata records holding dimension sizes (dimension name -> size, as text)."""

FIXED_FIELDS: tuple[tuple[str, str, str], ...] = (
    ("builtin_interfaces/Time", "stamp", "tick start on the controller's clock (UNIX time)"),
    ("float64", "t", "s since the run started"),
    ("float64[]", "x", "(n,) m, poses the law saw (world ENU)"),
    ("float64[]", "y", "(n,) m"),
    ("float64[]", "heading", "(n,) rad"),
    ("float64[]", "pose_stamp", "(n,) s, capture time of each pose (UNIX time)"),
    ("uint8[]", "pose_valid", "(n,) 0/1, pose fresh and accepted by the safety layer"),
    ("float64[]", "forward_speed", "(n,) m/s, sent (after the safety layer)"),
    ("float64[]", "turn_rate", "(n,) rad/s, sent (after the safety layer)"),
    ("float64", "polarization", "|mean_i x_i|"),
    ("float64", "compute_time", "s, the law's compute time"),
    ("float64", "lateness", "s, tick start minus its deadline"),
    ("float64[]", "pose_age", "(n,) s, tick start minus each pose's capture time"),
)
"""``(ROS 2 type, field, meaning)`` of the fields every tick has, whatever the law."""

# In the log, the control loop's ``curvature`` (see ``CONTROL_DIAGNOSTICS``) is
# ``law_curvature``: ``curvature`` there is the one sent.

_LOG_NAMES = {"curvature": "law_curvature"}

RESERVED = frozenset({f for _, f, _ in FIXED_FIELDS} | {
    "position", "tangent", "normal", "speed", "curvature", "time", "agent", "axis"})
"""Names of the log's own fields and variables, which a diagnostic may not take."""

FIXED_SIZES = {"axis": 2}
"""Dimension sizes known without a tick (``agent`` is the number of robots)."""

_ROS_TYPES = {"float64": "float64", "float32": "float32", "int64": "int64", "int32": "int32",
              "uint8": "uint8", "bool": "bool"}
_TIME_MSG = "int32 sec\nuint32 nanosec\n"


@dataclass(frozen=True)
class TickLayout:
    """The diagnostics a log's ticks carry, in field order.

    Attributes
    ----------
    diagnostics : their declarations, named as in the log.
    keys : for each, its key in the diagnostics handed to ``McapLogger.log_tick`` (its name,
        except the loop's ``curvature``, logged as ``law_curvature``).
    """

    diagnostics: tuple[DiagnosticSpec, ...]
    keys: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(self.keys) != len(self.diagnostics):
            raise ValueError("keys: need one key per diagnostic")
        seen: set[str] = set()
        for spec in self.diagnostics:
            if spec.name in RESERVED or spec.name in seen:
                what = "a field of every tick" if spec.name in RESERVED else "declared twice"
                raise ValueError(f"diagnostics: {spec.name!r} is {what}; rename the diagnostic")
            seen.add(spec.name)

    @classmethod
    def of(cls, law_diagnostics: Sequence[DiagnosticSpec]) -> TickLayout:
        """The control loop's diagnostics (``CONTROL_DIAGNOSTICS``), then the law's."""
        control = tuple(dataclasses.replace(s, name=_LOG_NAMES.get(s.name, s.name))
                        for s in CONTROL_DIAGNOSTICS)
        law = tuple(law_diagnostics)
        return cls(control + law,
                   tuple(s.name for s in CONTROL_DIAGNOSTICS) + tuple(s.name for s in law))

    def definition(self) -> str:
        """The ROS 2 message definition (``.msg`` text, nested ``Time`` appended as rosbag2
        does)."""
        lines = [f"{rtype} {name}  # {doc}" for rtype, name, doc in FIXED_FIELDS]
        for spec in self.diagnostics:
            dims = ", ".join(spec.dims)
            lines.append(f"# {spec.dtype} over ({dims}), flattened in C order; "
                         f"{spec.units or 'no units'}; {spec.long_name}".replace("\n", " "))
            lines.append(f"{_ROS_TYPES[spec.dtype]}[] {spec.name}")
        sep = "=" * 80
        return "\n".join([*lines, sep, "MSG: builtin_interfaces/Time", _TIME_MSG])

    def to_json(self) -> str:
        """The declarations as JSON: a list of ``DiagnosticSpec`` fields (plus ``key``)."""
        return json.dumps([{**dataclasses.asdict(s), "key": k}
                           for s, k in zip(self.diagnostics, self.keys, strict=True)])

    @classmethod
    def from_json(cls, text: str) -> TickLayout:
        """The layout written by ``to_json``."""
        items = json.loads(text)
        specs = tuple(DiagnosticSpec(**{k: v for k, v in item.items() if k != "key"})
                      for item in items)
        return cls(specs, tuple(str(item.get("key", item["name"])) for item in items))

    def encoder(self) -> Callable[[dict[str, Any]], bytes]:
        """``fields -> CDR bytes`` for this definition (mcap-ros2-support's encoder)."""
        from mcap_ros2._dynamic import serialize_dynamic

        encode = serialize_dynamic(TICK_TYPE, self.definition())[TICK_TYPE]
        return lambda fields: bytes(encode(fields))
