"""The physics test-bed: Pioneer 3-DX robots as MuJoCo rigid bodies behind ``RobotBackend``.

Each control period the loop reads poses and sonar ranges and sends (forward speed, turning
rate) per robot; ``wait_until`` integrates the physics up to the next period with a timestep
that divides the period exactly (a period that is not a whole number of physics steps is
refused, as dm_control refuses it). Commands are rounded to the protocol's steps and become
wheel-speed set-points within the P3-DX limits; they reach the robot after the actuation
latency, its firmware takes the newest once per ``command_period`` (``[testbed.errors]``, as in
the kinematic backend), they ramp at the wheel acceleration limit and are tracked by the
velocity actuators (first order, ``wheel_time_constant``). Each robot's systematic wheel errors
(unequal diameters, effective wheelbase, diameter scale; ``biosteer.testbed.robot_errors``,
drawn from the seed as in the kinematic backend) scale the actuators' targets: MuJoCo's wheels
keep their nominal geometry and are driven so that the robot moves as the imperfect one does.
As in the kinematic backend, each moving wheel's set-point carries a random error (``wheel_noise``,
redrawn every control period) for the floor irregularities a flat MuJoCo floor lacks.

Poses go through the shared motion-capture model (noise, latency, dropouts); sonars are cast
with ``mj_multiRay`` at the control rate (``cast_sonars``); chassis contacts with
chassis and walls are collected at every physics step. MuJoCo is imported when a backend is
built, never at package import.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from biosteer.robots.model import PIONEER_3DX, RobotModel
from biosteer.robots.protocol import Command, PoseBatch
from biosteer.testbed.config import TestbedConfig, whole_steps
from biosteer.testbed.contacts import Contact
from biosteer.testbed.kinematic import wheel_setpoints
from biosteer.testbed.mocap import MotionCapture
from biosteer.testbed.mujoco_model import (
    SONAR_GROUPS,
    ModelIndex,
    MujocoModelParams,
    build_mjcf,
    compile_model,
    index_model,
)
from biosteer.testbed.predator import PredatorDriver
from biosteer.testbed.robot_errors import (
    CommandCycle,
    actual_rims,
    draw_robot_errors,
    quantise_command,
)

FloatArray = NDArray[np.float64]


def steps_per_period(period: float, timestep: float) -> int:
    """Physics steps in one control period; refuses a timestep that does not divide it
    (``config.whole_steps``, the rule the configuration checks on load).

    >>> steps_per_period(0.04, 0.002)
    20
    """
    return whole_steps(period, timestep, "mujoco.timestep")


def cast_sonars(
    model: Any,
    data: Any,
    index: ModelIndex,
    position: FloatArray,
    heading: FloatArray,
    *,
    spec: RobotModel = PIONEER_3DX,
    params: MujocoModelParams | None = None,
    max_range: float | None = None,
) -> FloatArray:
    """Distances from every robot's sonar ring to the first chassis or wall, ``mj_multiRay``.

    The rays start at the robot's centre at sonar height (a sonar sits on the same ray,
    ``spec.sonar_offset`` further out) and skip the robot's own chassis body; wheels and
    casters are in groups the mask ``SONAR_GROUPS`` leaves out, so no robot sees its own
    wheels and the flock's chassis hide theirs.

    Parameters
    ----------
    model, data : the compiled model and its current state.
    index : ``index_model`` of the model.
    position : (m, 2) float, m, centres of the bodies in ``index`` (current ground truth).
    heading : (m,) float, rad.
    spec : sonar angles, ring offset and range.
    params : sonar height (``MujocoModelParams()`` by default).
    max_range : m, farther echoes are ``inf`` (default ``spec.sonar_range[1]``).

    Returns
    -------
    (m, n_sonar) float, m, from the sonar ring, in the order of ``spec.sonar_angles``; ``inf``
    where nothing is hit within ``max_range`` (no minimum clipping here).
    """
    import mujoco

    p = MujocoModelParams() if params is None else params
    far = spec.sonar_range[1] if max_range is None else float(max_range)
    angles = np.radians(np.asarray(spec.sonar_angles, dtype=float))
    n_sonar = angles.shape[0]
    geom = np.zeros(n_sonar, dtype=np.int32)
    dist = np.zeros(n_sonar)
    out = np.full((index.body.shape[0], n_sonar), np.inf)
    for i, body in enumerate(index.body):
        a = heading[i] + angles
        vec = np.stack([np.cos(a), np.sin(a), np.zeros(n_sonar)], axis=-1).ravel()
        pnt = np.array([position[i, 0], position[i, 1], p.sonar_height])
        mujoco.mj_multiRay(model, data, pnt, vec, SONAR_GROUPS, 1, int(body), geom, dist, None,
                           n_sonar, far + spec.sonar_offset)  # fmt: skip
        reading = dist - spec.sonar_offset
        out[i] = np.where((geom >= 0) & (reading <= far), reading, np.inf)
    return out


def chassis_contacts(data: Any, index: ModelIndex) -> list[tuple[int, int]]:
    """Pairs touching in ``data``: ``(i, j)`` with ``j > i`` for two robots, ``(i, -1)`` for a
    robot and a wall (the convention of ``biosteer.testbed.contacts``). Only chassis boxes and walls
    count (wheels and casters touch nothing but the floor). Called at every physics step, so
    the common case (ground contacts only) returns after one table look-up.
    """
    ncon = int(data.ncon)
    if ncon == 0:
        return []
    geoms = data.contact.geom[:ncon]
    solid = index.solid[geoms]
    candidates = np.nonzero(solid[:, 0] & solid[:, 1])[0]  # usually empty: wheels on the floor
    if candidates.size == 0:
        return []
    touching = candidates[data.contact.dist[candidates] <= 0.0]
    own = index.owner[geoms[touching]]
    low, high = own.min(axis=1), own.max(axis=1)
    first = np.where(low < 0, high, low)  # a wall (-1) goes second
    second = np.where(low < 0, -1, high)
    return sorted(set(zip(first.tolist(), second.tolist(), strict=True)))


class MujocoBackend:
    """Pioneer 3-DX robots (and the predator) simulated in MuJoCo; a ``TestbedBackend``.

    Parameters
    ----------
    position : (n, 2) float, m, world frame: start positions (axle midpoints) of the
        law-controlled robots.
    heading : (n,) float, rad, counter-clockwise from world x.
    config : TestbedConfig: rate, latencies, arena, motion capture, sonar, predator and the
        physics settings ``config.mujoco`` (whose ``timestep`` must divide ``config.period``).
    seed : int, seeds every random draw (motion-capture noise and dropouts, sonar noise, wheel
        noise), with the kinematic backend's streams.
    names : n robot names (default ``r0 .. r{n-1}``).
    spec : robot geometry and limits.

    Attributes
    ----------
    commanded_turn_rate, commanded_forward_speed : (n,) float, rad/s and m/s, the last command
        after the wheel limits.
    achieved_turn_rate, achieved_forward_speed : (n,) float, rad/s and m/s, ground truth over
        the last ``wait_until``.
    """

    def __init__(
        self,
        position: FloatArray,
        heading: FloatArray,
        config: TestbedConfig,
        *,
        seed: int = 0,
        names: Sequence[str] | None = None,
        spec: RobotModel = PIONEER_3DX,
    ) -> None:
        import mujoco

        self._mj = mujoco
        pos = np.asarray(position, dtype=float)
        head = np.asarray(heading, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1:
            raise ValueError(f"position: expected shape (n, 2) with n >= 1, got {pos.shape}")
        if head.shape != (pos.shape[0],):
            raise ValueError(f"heading: expected shape {(pos.shape[0],)}, got {head.shape}")
        n = pos.shape[0]
        self._names = tuple(names) if names is not None else tuple(f"r{i}" for i in range(n))
        if len(self._names) != n:
            raise ValueError(f"names: expected {n} names, got {len(self._names)}")
        self.config = config
        self.spec = spec
        self.params = config.mujoco
        self.substeps = steps_per_period(config.period, self.params.timestep)
        self.bounds = config.bounds(pos)
        prey = config.predator
        self._driver = PredatorDriver(prey) if prey.enabled else None
        self.xml = build_mjcf(
            pos, head, self.bounds, spec=spec, params=self.params,
            predator=(np.asarray(prey.start, dtype=float), prey.heading) if prey.enabled else None,
        )  # fmt: skip
        self.model = compile_model(self.xml)
        self.data = mujoco.MjData(self.model)
        self.index = index_model(self.model, n, prey.enabled)
        mujoco.mj_forward(self.model, self.data)
        m = self.index.body.shape[0]
        # the kinematic backend's streams: the same seed draws the same noise in both
        self._sonar_rng = np.random.default_rng([seed, 8])
        self._wheel_rng = np.random.default_rng([seed, 9])
        self._slip = np.zeros((m, 2))  # m/s, this period's rim-speed error (wheel_noise)
        self._mocap = MotionCapture(config.mocap, m, np.random.default_rng([seed, 7]))
        self._step = 0
        self._next_capture = 0.0
        self._latency_steps = round(config.actuation_latency / self.params.timestep)
        self._target = np.zeros((m, 2))  # m/s, set-points that have reached the wheels
        self._received = np.zeros((n, 2))  # m/s, the newest set-points the robots received
        self.errors = draw_robot_errors(config.errors, n, seed, m)
        self._cycle = CommandCycle(config.errors.command_period, self.errors.cycle_phase[:n])
        self._ramp = np.zeros((m, 2))  # m/s, the same after the acceleration limit
        self._settled = True
        self._closed = False
        # (physics step at which it reaches the wheels, rows of bodies, (rows, 2) m/s set-points)
        self._pending: deque[tuple[int, slice, FloatArray]] = deque()
        self._contacts: dict[tuple[int, int, int], float] = {}
        self.commanded_forward_speed = np.zeros(n)
        self.commanded_turn_rate = np.zeros(n)
        self.achieved_forward_speed = np.zeros(n)
        self.achieved_turn_rate = np.zeros(n)
        self._capture()

    # -- RobotBackend -------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """Robot names, in the order of every array (the predator is not among them)."""
        return self._names

    def now(self) -> float:
        """s, physics time: a whole number of physics steps."""
        return self._step * self.params.timestep

    def wait_until(self, t: float) -> None:
        """Integrate the physics up to ``t`` (s, rounded to the nearest physics step)."""
        if self._closed:
            raise RuntimeError("MujocoBackend: closed, it cannot step any more")
        mj, model, data = self._mj, self.model, self.data
        last = round(t / self.params.timestep)
        if last <= self._step:
            return
        start_t, start_pos, start_head = self.now(), *self._truth()
        dv = self.spec.max_accel * self.params.timestep
        actuators = self.index.actuator
        radius = self.spec.wheel_radius
        while self._step < last:
            if self._step % self.substeps == 0:
                self._start_period()
            while self._pending and self._pending[0][0] <= self._step:
                _, rows, wheels = self._pending.popleft()
                if rows.start == 0:
                    self._received = wheels
                else:
                    self._target[rows] = wheels
                    self._settled = False
            due = self._cycle.due(self.now())
            if np.any(due):
                self._target[: len(self._names)][due] = self._received[due]
                self._settled = False
            if not self._settled:  # the acceleration limit, until the set-points are reached
                gap = self._target - self._ramp
                self._ramp = np.where(
                    np.abs(gap) <= dv, self._target, self._ramp + np.sign(gap) * dv
                )
                rims = actual_rims(self._ramp + self._slip * (self._ramp != 0), self.errors,
                                   self.spec.axle_track)
                data.ctrl[actuators] = rims / radius
                self._settled = bool(np.all(self._ramp == self._target))
            mj.mj_step(model, data)
            self._step += 1
            if data.ncon:
                period = (self._step - 1) // self.substeps
                for i, j in chassis_contacts(data, self.index):
                    self._contacts.setdefault((period, i, j), self.now())
            if self.now() + 1e-12 >= self._next_capture:
                self._capture()
        pos, head = self._truth()
        elapsed = self.now() - start_t
        n = len(self._names)
        turned = np.angle(np.exp(1j * (head - start_head)))[:n]
        mid = start_head[:n] + 0.5 * turned
        moved = (pos - start_pos)[:n]
        self.achieved_turn_rate = turned / elapsed
        self.achieved_forward_speed = (
            moved[:, 0] * np.cos(mid) + moved[:, 1] * np.sin(mid)
        ) / elapsed

    def read_poses(self) -> PoseBatch:
        """The newest motion-capture poses of the law-controlled robots."""
        return self._robot_rows(self._mocap.read(self.now()), slice(0, len(self._names)))

    def read_ranges(self) -> FloatArray:
        """(n, 8) float, m, every sonar now (noise from ``config.sonar``); ``inf``: no echo."""
        position, heading = self._truth()
        ranges = cast_sonars(self.model, self.data, self.index, position, heading,
                             spec=self.spec, params=self.params,
                             max_range=np.inf)[: len(self._names)]  # fmt: skip
        sonar = self.config.sonar
        if sonar.noise > 0:
            ranges = ranges + self._sonar_rng.normal(0.0, sonar.noise, ranges.shape)
        ranges = np.maximum(ranges, self.spec.sonar_range[0])
        return np.where(ranges <= sonar.max_range, ranges, np.inf)

    def send(self, command: Command) -> None:
        """Queue every robot's command; the wheels get it after the actuation latency."""
        n = len(self._names)
        v = np.asarray(command.forward_speed, dtype=float)
        w = np.asarray(command.turn_rate, dtype=float)
        if v.shape != (n,) or w.shape != (n,):
            raise ValueError(f"command: expected forward_speed and turn_rate of shape {(n,)}, "
                             f"got {v.shape} and {w.shape}")  # fmt: skip
        self.commanded_forward_speed, self.commanded_turn_rate = self._queue(slice(0, n), v, w)

    # -- TestbedBackend extras ------------------------------------------------------------
    def true_poses(self) -> PoseBatch:
        """Ground-truth poses of the law-controlled robots (no noise, latency or dropouts)."""
        position, heading = self._truth()
        n = len(self._names)
        return PoseBatch(position[:n], heading[:n], np.full(n, self.now()), np.ones(n, bool))

    def predator_pose(self) -> PoseBatch | None:
        """The predator's motion-capture pose (one row), or None without a predator."""
        if self._driver is None:
            return None
        n = len(self._names)
        return self._robot_rows(self._mocap.read(self.now()), slice(n, n + 1))

    def predator_true_position(self) -> FloatArray | None:
        """(2,) m, the predator's true position, or None without a predator."""
        if self._driver is None:
            return None
        return self._truth()[0][len(self._names)].copy()

    def take_contacts(self) -> tuple[Contact, ...]:
        """Contacts seen since the previous call: each pair ``(i, j > i)`` or ``(i, WALL)``
        once per control period, stamped with the first physics step that saw it."""
        found = sorted((t, i, j) for (_, i, j), t in self._contacts.items())
        self._contacts = {}
        return tuple(Contact(i, j, t) for t, i, j in found)

    def close(self) -> None:
        """Release the MuJoCo model and data (the backend cannot step afterwards)."""
        self._closed = True
        del self.data, self.model

    def info(self) -> dict[str, Any]:
        """Physics settings, for a run's attributes."""
        return {"backend": "mujoco", "mujoco_version": self._mj.__version__,
                "physics_timestep": self.params.timestep, "physics_substeps": self.substeps,
                "physics_integrator": self.params.integrator}  # fmt: skip

    # -- internals ------------------------------------------------------------------------
    def _truth(self) -> tuple[FloatArray, FloatArray]:
        """Ground truth of every body: positions (m, 2) m and yaw (m,) rad."""
        q = self.data.qpos
        a = self.index.qpos
        w, x, y, z = q[a + 3], q[a + 4], q[a + 5], q[a + 6]
        heading = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        return np.stack([q[a], q[a + 1]], axis=-1), heading

    def _capture(self) -> None:
        position, heading = self._truth()
        self._mocap.observe(self.now(), position, heading)
        period = 1.0 / self.config.mocap.rate_hz
        while self._next_capture <= self.now() + 1e-12:
            self._next_capture += period

    def _queue(self, rows: slice, v: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Queue commands of bodies ``rows`` (rounded to the protocol's steps); returns the
        (v, w) the wheel limits allow."""
        v, w = quantise_command(v, w, self.config.errors)
        wheels = wheel_setpoints(v, w, self.spec)
        self._pending.append((self._step + self._latency_steps, rows, wheels))
        return wheels.mean(axis=1), (wheels[:, 1] - wheels[:, 0]) / self.spec.axle_track

    def _start_period(self) -> None:
        """A new control period: redraw the rim-speed errors, let the predator's pilot act."""
        if self.config.wheel_noise > 0:
            self._slip = self._wheel_rng.normal(0.0, self.config.wheel_noise, self._slip.shape)
            self._settled = False  # rewrite the wheels' set-points with the new errors
        if self._driver is not None:
            self._drive_predator()

    def _drive_predator(self) -> None:
        """The predator's pilot sets its wheels (as in the kinematic backend: it sits on the
        robot, so no radio latency)."""
        assert self._driver is not None
        position, heading = self._truth()
        n = len(self._names)
        v, w = self._driver.command(self.now(), position[n], float(heading[n]), position[:n])
        self._target[n] = wheel_setpoints(np.array([v]), np.array([w]), self.spec)[0]
        self._settled = False

    @staticmethod
    def _robot_rows(batch: PoseBatch, rows: slice) -> PoseBatch:
        return PoseBatch(batch.position[rows], batch.heading[rows], batch.stamp[rows],
                         batch.valid[rows])  # fmt: skip
