"""Pose samples rejected by the safety layer, counted per robot and cause.

Both the safety layer (``biosteer.robots.safety.SafeBackend``) and the pose sources that see
every sample on the wire (``biosteer.runtime.ros2_backend``, ``biosteer.runtime.mocap``) count
into a ``PoseAudit``; ``SafeBackend.audit`` merges them for the run's summary and log.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

REJECTION_CAUSES = ("non_finite", "bad_stamp", "bad_quaternion", "tilted", "outside_arena",
                    "future_stamp", "reordered", "duplicate_stamp", "teleport", "foreign_writer",
                    "malformed")
"""Why a pose sample is rejected (the keys of ``PoseAudit.counts``)."""


class PoseAudit:
    """Pose samples rejected, per robot and cause, and notices to show the operator once.

    ``counts[cause]`` is an (n,) int array (causes: ``REJECTION_CAUSES``); ``notices`` grows
    with one line per event worth telling (a source clock offset, a re-acquired track).
    """

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.counts: dict[str, NDArray[np.int64]] = {}
        self.notices: list[str] = []
        self._told: set[str] = set()

    def reject(self, cause: str, robots: NDArray[np.bool_] | int) -> None:
        """Count one rejection of ``cause`` for a robot index or for each True of a mask."""
        if cause not in REJECTION_CAUSES:
            raise ValueError(f"cause: unknown rejection cause {cause!r}")
        row = self.counts.setdefault(cause, np.zeros(len(self.names), dtype=np.int64))
        if isinstance(robots, int | np.integer):
            row[int(robots)] += 1
        else:
            row += np.asarray(robots, dtype=np.int64)

    def notice(self, key: str, line: str) -> None:
        """Add ``line`` to ``notices`` unless a notice with ``key`` was already given."""
        if self.first(key):
            self.notices.append(line)

    def first(self, key: str) -> bool:
        """True the first time ``key`` is asked for, and marks it told: for a notice whose line
        costs more to build than the sample that prompts it (per sample of a flood: a sonar
        notice's line took a third of the sample's decoding), ``notices.append`` after it."""
        if key in self._told:
            return False
        self._told.add(key)
        return True

    def total(self) -> NDArray[np.int64]:
        """(n,) int, rejections of every cause."""
        out = np.zeros(len(self.names), dtype=np.int64)
        for row in self.counts.values():
            out += row
        return out

    def merged(self, other: PoseAudit | None) -> PoseAudit:
        """A new audit holding the counts and notices of both."""
        out = PoseAudit(self.names)
        for audit in (self, other):
            if audit is None:
                continue
            for cause, row in audit.counts.items():
                out.counts[cause] = out.counts.get(cause, 0) + row
            out.notices.extend(audit.notices)
        return out

    def lines(self) -> list[str]:
        """``"p1: future_stamp 3, teleport 1"`` per robot with rejections (or one "none")."""
        rows = []
        for i, name in enumerate(self.names):
            parts = [f"{c} {int(self.counts[c][i])}" for c in REJECTION_CAUSES
                     if c in self.counts and self.counts[c][i]]
            if parts:
                rows.append(f"{name}: {', '.join(parts)}")
        return rows or ["none"]
