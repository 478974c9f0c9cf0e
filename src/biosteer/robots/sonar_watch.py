"""Robots whose sonar ring has gone unheard: held still while their avoidance would be blind.

A backend's ``read_ranges`` gives ``inf`` for a sonar that sees nothing in range and ``nan``
for one it has not heard from lately (``biosteer.runtime.sonar``). A robot whose every sonar
reads ``nan`` has a dead, stalled or never started sonar driver: sonar avoidance would steer it
into the wall it cannot see, without a word. ``SonarWatch`` marks such robots; the safety layer
(``SafeBackend``) sends them zero until their sonar is heard again, and the operator is told
once per episode (never heard since the start, or gone silent, and heard again).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from biosteer.robots.pose_audit import PoseAudit
from biosteer.robots.protocol import RobotBackend

START_GRACE = 2.0
"""s from the first look before a robot never heard from is reported (DDS discovery of a
driver that is running takes up to ~1 s); it is held meanwhile all the same."""


def unheard(ranges: NDArray[np.float64]) -> NDArray[np.bool_]:
    """(n,) bool: the robots of ``ranges`` (n, n_sonar) none of whose sonars was heard (all
    ``nan``); none for robots without sonars (no columns)."""
    if ranges.ndim != 2 or ranges.shape[1] == 0:
        return np.zeros(ranges.shape[0] if ranges.ndim else 0, dtype=bool)
    return np.all(np.isnan(ranges), axis=1)


class SonarWatch:
    """Which robots are held for want of sonar.

    Parameters
    ----------
    names : robot names.
    required : whether a robot needs its sonar to move (sonar avoidance on); False: never held.
    audit : where the operator's notices go.
    """

    def __init__(self, names: Sequence[str], required: bool, audit: PoseAudit) -> None:
        n = len(names)
        self.names = tuple(names)
        self.required = bool(required)
        self.audit = audit
        self.silent = np.zeros(n, dtype=bool)
        """(n,) bool: robots held at the last ``observe``."""
        self.heard = np.zeros(n, dtype=bool)  # once heard from since the start
        self._told = np.zeros(n, dtype=bool)  # this episode was reported
        self._start = np.nan

    def observe(self, ranges: NDArray[np.float64], now: float) -> None:
        """Read one tick's ``ranges`` (n, n_sonar) at time ``now`` (s); a robot without
        sonars (no columns) is never held."""
        if not self.required:
            self.silent[:] = False
            return
        if np.isnan(self._start):
            self._start = now
        silent = unheard(ranges)
        for i in np.nonzero(~silent & self.silent)[0]:
            if self._told[i]:
                self.audit.notices.append(f"{self.names[i]}: sonar heard again")
            self._told[i] = False
        self.heard |= ~silent
        for i in np.nonzero(silent & ~self._told)[0]:
            if self.heard[i]:
                line = "its sonar went silent"
            elif now - self._start >= START_GRACE:
                line = f"no sonar reading in {now - self._start:.1f} s since the start"
            else:
                continue
            self._told[i] = True
            self.audit.notices.append(
                f"{self.names[i]}: {line}; held still until its sonar is heard (sonar "
                "avoidance would be blind; controller.sonar_avoid = false for robots without "
                "sonar)")
        self.silent = silent


def wait_for_sonar(backend: RobotBackend, timeout: float = START_GRACE,
                   poll: float = 0.02) -> bool:
    """Poll ``backend.read_ranges`` until every robot's ring has been heard (no row all
    ``nan``) or ``timeout`` s have passed on the backend's clock; True if every ring was.
    Before a run's first tick: a driver discovered after the poses would otherwise hold its
    robot for a tick or two for want of sonar; one that is not heard by then is held."""
    end = backend.now() + timeout
    while True:
        if not unheard(np.asarray(backend.read_ranges(), dtype=float)).any():
            return True
        now = backend.now()
        if now >= end:
            return False
        backend.wait_until(min(end, now + poll))
