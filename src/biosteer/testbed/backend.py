"""What a test-bed backend offers beyond ``RobotBackend``, and the dispatch by name.

Both simulated backends are built the same way::

    KinematicBackend(position, heading, config, *, seed=0, names=None)
    MujocoBackend(position, heading, config, *, seed=0, names=None)

with ``position`` (n, 2) m and ``heading`` (n,) rad the start poses of the law-controlled
robots (world frame), ``config`` a ``TestbedConfig`` (its ``predator`` table adds the predator
robot) and ``seed`` the seed of every random draw (motion-capture noise and dropouts, sonar
noise). Besides the Protocol's methods they report ground truth, the predator and contacts,
which the test-bed runner records and the tests check.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from biosteer.robots.protocol import PoseBatch, RobotBackend
from biosteer.testbed.config import BACKENDS, TestbedConfig

FloatArray = NDArray[np.float64]


class ContactLike(Protocol):
    """A body touching something: ``robot`` index (``n`` = the predator), ``other`` robot
    index or -1 for a wall, ``time`` s on the backend's clock."""

    @property
    def robot(self) -> int: ...

    @property
    def other(self) -> int: ...

    @property
    def time(self) -> float: ...


@runtime_checkable
class TestbedBackend(RobotBackend, Protocol):
    """A simulated test-bed: a ``RobotBackend`` that also reports what really happened."""

    def true_poses(self) -> PoseBatch:
        """Ground-truth poses of the controlled robots (no noise, latency or dropouts)."""
        ...

    def predator_pose(self) -> PoseBatch | None:
        """The predator's motion-capture pose (one row), or None without a predator."""
        ...

    def take_contacts(self) -> tuple[ContactLike, ...]:
        """Contacts seen since the previous call (each pair once per control period)."""
        ...


def make_backend(
    name: str,
    position: FloatArray,
    heading: FloatArray,
    config: TestbedConfig,
    *,
    seed: int = 0,
    names: Sequence[str] | None = None,
) -> TestbedBackend:
    """Build the backend called ``name`` ("kinematic" or "mujoco")."""
    if name == "kinematic":
        from biosteer.testbed.kinematic import KinematicBackend

        return KinematicBackend(position, heading, config, seed=seed, names=names)
    if name == "mujoco":
        # imported here: mujoco is an optional, heavy dependency
        module = importlib.import_module("biosteer.testbed.mujoco_backend")
        backend: TestbedBackend = module.MujocoBackend(position, heading, config, seed=seed,
                                                       names=names)
        return backend
    raise ValueError(f"backend: must be one of {', '.join(BACKENDS)}, got {name!r}")
