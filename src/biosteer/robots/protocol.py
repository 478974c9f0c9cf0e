"""The robot backend Protocol: poses in, commands out, range sensors, one clock.

Units and frames (REP 103): metres, seconds, radians, rad/s; world frame x east, y north,
heading counter-clockwise from x. Conversion to the paper's deg/s happens only at the edge that
needs it (``turn_rate_deg_s``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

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
        """(n, n_sonar) float, metres; ``inf`` where a sonar sees nothing in range."""
        ...

    def send(self, command: Command) -> None:
        """Hand each robot its command; it holds it until the next one (or its timeout)."""
        ...
