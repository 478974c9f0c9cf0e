"""Which DDS writer a robot's samples on one topic are taken from: the first, while it lasts.

A robot's pose topic and its sonar topic are each meant to have one writer (the motion-capture
bridge, the robot's driver). Any participant on the domain can add a second: its poses would
steer the robot, its ``+inf`` ranges would blind the sonar avoidance to a wall the real sonar
sees. ``WriterLock`` makes the first writer whose fresh sample was accepted the robot's source;
samples from any other writer are rejected while that one is still matched, and once it has
left, the next writer's fresh sample takes over (a restarted driver is a new writer).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from biosteer.robots.pose_audit import PoseAudit

LOCK_AGE = 0.5
"""s, a sample older than this on arrival does not make its writer a robot's source (a
stale sample from a new writer is not taken as the robot's driver having restarted)."""


class WriterLock:
    """The source writer of each robot's samples on one kind of topic.

    Parameters
    ----------
    names : robot names (for the notices).
    readers : each robot's DDS reader of that topic (their matched publications are read).
    audit : where the operator's notices go (one per robot and event).
    what : the samples' name in the notices (``"pose"``, ``"sonar"``).
    """

    def __init__(self, names: Sequence[str], readers: Sequence[Any], audit: PoseAudit,
                 what: str) -> None:
        self.names = tuple(names)
        self._readers = readers
        self.audit = audit
        self.what = what
        self._writer: list[int | None] = [None] * len(self.names)

    def problem(self, i: int, info: Any, fresh: bool) -> str | None:
        """``"foreign_writer"`` for a sample of robot ``i`` from another writer than its
        source while that one is still matched; None otherwise. Only a ``fresh`` sample (the
        caller's judgement of its age on arrival) makes its writer the source."""
        handle = getattr(info, "publication_handle", None)
        if handle is None:
            return None
        handle = int(handle) % 2**64
        held = self._writer[i]
        if handle == held:
            return None
        if held is None:
            if fresh:
                self._writer[i] = handle
            return None
        matched = {int(h) % 2**64 for h in self._readers[i].get_matched_publications()}
        if held not in matched:
            self._writer[i] = handle if fresh else None
            self.audit.notices.append(f"{self.names[i]}: its {self.what} writer has left; "
                                      f"{self.what} samples now come from the next writer")
            return None
        if self.audit.first(f"foreign:{self.what}:{i}"):  # per sample of the second writer
            self.audit.notices.append(f"{self.names[i]}: {self.what} samples from a second "
                                      "writer on its topic are rejected (only the first "
                                      "writer's are used)")
        return "foreign_writer"
