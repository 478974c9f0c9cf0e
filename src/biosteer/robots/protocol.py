"""The robot backend Protocol: poses in, commands out, range sensors, one clock.

Units and frames (REP 103): metres, seconds, radians, rad/s; world frame x east, y north,
heading counter-clockwise from x. Conversion to the paper's deg/s happens only at the edge that
needs it (``turn_rate_deg_s``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from biosteer.robots.pose_audit import PoseAudit

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class PoseBatch:
    """The latest motion-capture poses of every controlled robot.

    Attributes
    ----------
    position : (n, 2) float, metres, world frame.
    heading : (n,) float, rad.
    stamp : (n,) float, s on the backend's clock, when each pose was captured.
    valid : (n,) bool, False where no pose has arrived (or it was rejected).
    """

    position: FloatArray
    heading: FloatArray
    stamp: FloatArray
    valid: BoolArray


@dataclass(frozen=True)
class Command:
    """What the loop sends each robot for the next period.

    Attributes
    ----------
    forward_speed : (n,) float, m/s.
    turn_rate : (n,) float, rad/s, counter-clockwise positive.
    """

    forward_speed: FloatArray
    turn_rate: FloatArray


@runtime_checkable
class RobotBackend(Protocol):
    """A set of differential-drive robots under one clock.

    Simulated backends advance their physics in ``wait_until``; real ones sleep.
    """

    @property
    def names(self) -> tuple[str, ...]:
        """Robot names, in the order of every array."""
        ...

    def now(self) -> float:
        """The backend's clock, s."""
        ...

    def wait_until(self, t: float) -> None:
        """Return once the clock reads ``t`` (simulations integrate up to ``t``)."""
        ...

    def read_poses(self) -> PoseBatch:
        """The newest pose of every robot."""
        ...

    def read_ranges(self) -> FloatArray:
        """(n, n_sonar) float, metres; ``inf`` where a sonar sees nothing in range, ``nan``
        where it was not heard from lately (a driver gone silent)."""
        ...

    def send(self, command: Command) -> None:
        """Hand each robot its command; it holds it until the next one (or its timeout)."""
        ...


# Optional capabilities of a backend: small Protocols, checked with ``isinstance``.


@runtime_checkable
class EstopBackend(Protocol):
    """A backend with an emergency stop: the safety layer stops every robot while it is
    engaged."""

    def estop_engaged(self) -> bool:
        """Whether the e-stop is engaged now."""
        ...

    def settle_estop(self) -> None:
        """Return once a held e-stop can have reached the backend (discovery), before the
        first command."""
        ...

    def estop_events(self) -> Sequence[str]:
        """Every e-stop event so far ("e-stop engaged", ...), oldest first."""
        ...


@runtime_checkable
class WallClockBackend(Protocol):
    """A backend whose ``now()`` is monotonic and that knows its offset to UNIX time (for log
    stamps)."""

    @property
    def wall_offset(self) -> float:
        """UNIX time minus the backend's clock, s."""
        ...


@runtime_checkable
class AuditedSource(Protocol):
    """A backend or pose source that counts the pose samples it rejected, per robot and
    cause."""

    @property
    def audit(self) -> PoseAudit:
        """The rejections so far."""
        ...
