"""Turning-rate noise: rotational diffusion of every agent's heading on top of a law.

``with_turning_noise(law, diffusion, dt, seed)`` adds, at every step, an independent Gaussian
turning rate to each agent and each steering component (``u``; ``u`` and ``v`` in 3D):
``xi ~ N(0, 2 D_r / dt)`` rad/s, held over the step like the law's own control, so the step is
still integrated exactly. A free agent's heading then diffuses with coefficient ``D_r``
(rad^2/s): ``var(phi(t)) = 2 D_r t`` in 2D and ``<x(t) . x(0)> = exp(-2 D_r t)`` in 3D.

The samples are ``biosteer.laws.keyed_normals``' normals of ``(seed, NOISE_STREAM, step)``,
``step = round(t / dt)``, one per agent and component (the large engine draws the same),
so the noisy law is still a function of the state alone: the same state at the same time
gives the same controls, a run is reproducible from its seed, and nothing is carried between
calls. A law with memory (``StatefulLaw``) stays one: the noise is added to the controls of
each of its steps, its law state passes through untouched.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from biosteer.geometry.state import AgentState
from biosteer.laws.base import AnyLaw, Controls, LawWithMemory, StatefulLaw, as_stateful, has_memory
from biosteer.laws.keyed_normals import standard_normals

NOISE_STREAM = 3
"""Generator stream of the turning noise (streams 1 and 2 place agents and phase speeds)."""

__all__ = ["NOISE_STREAM", "SENSOR_STREAM", "noisy_measurement", "with_sensor_noise",
           "with_turning_noise"]


def with_turning_noise(law: AnyLaw, diffusion: float, dt: float, seed: int) -> AnyLaw:
    """``law`` with white turning-rate noise of rotational diffusion ``diffusion`` (rad^2/s).

    Parameters
    ----------
    law : any law (2D or 3D).
    diffusion : D_r >= 0, rad^2/s; 0 returns ``law`` itself.
    dt : s, the step the controls are held over (the simulation's ``dt``).
    seed : the run's seed.
    """
    if not diffusion >= 0:
        raise ValueError(f"noise.rotational_diffusion: must be >= 0 rad^2/s, got {diffusion!r}")
    if not dt > 0:
        raise ValueError(f"dt: must be > 0, got {dt!r}")
    if diffusion == 0:
        return law
    sigma = math.sqrt(2.0 * diffusion / dt)

    def add_noise(state: AgentState, controls: Controls) -> Controls:
        step = round(float(state.time) / dt)
        rate = sigma * standard_normals(seed, NOISE_STREAM, step, controls.curvature.shape)
        curvature = controls.curvature + rate / np.asarray(state.speed, dtype=float)[:, None]
        return Controls(curvature, controls.diagnostics)

    if has_memory(law):
        return _NoisyStateful(as_stateful(law), add_noise)

    def noisy(state: AgentState) -> Controls:
        return add_noise(state, law(state))

    return noisy


class _NoisyStateful(LawWithMemory):
    """A ``StatefulLaw`` with turning noise added to the controls of each step."""

    def __init__(self, law: StatefulLaw, add_noise: Any) -> None:
        self.law, self.add_noise = law, add_noise

    def init(self, state: AgentState, dt: float) -> Any:
        return self.law.init(state, dt)

    def step(self, law_state: Any, state: AgentState) -> tuple[Any, Controls]:
        law_state, controls = self.law.step(law_state, state)
        return law_state, self.add_noise(state, controls)


SENSOR_STREAM = 7
"""Generator stream of the sensor noise (``with_sensor_noise``)."""


def noisy_measurement(state: AgentState, position_sigma: float, velocity_sigma: float,
                      rng: np.random.Generator) -> AgentState:
    """``state`` as a sensor sees it: each position plus ``N(0, position_sigma^2)`` per axis
    (m), each velocity ``nu_i x_i`` plus ``N(0, velocity_sigma^2)`` per axis (m/s), the frames
    and speeds those velocities give (planar: y = x rotated +90 degrees)."""
    from biosteer.geometry.frames import frames_from_headings, frames_from_tangents

    position = state.position + position_sigma * rng.standard_normal(state.position.shape)
    velocity = state.velocity + velocity_sigma * rng.standard_normal(state.position.shape)
    speed = np.linalg.norm(velocity, axis=1)
    speed = np.where(speed > 0, speed, state.speed)
    if state.dim == 2:
        frame = frames_from_headings(np.arctan2(velocity[:, 1], velocity[:, 0]))
    else:
        frame = frames_from_tangents(velocity)
    return AgentState(position, frame, speed, state.time)


def with_sensor_noise(law: AnyLaw, position_sigma: float, velocity_sigma: float, dt: float,
                      seed: int) -> AnyLaw:
    """``law`` computed from noisy measurements (``noisy_measurement``) of the state, along
    the lines of Galloway, Justh and Krishnaprasad (CDC 2007): the relative position and
    velocity of two agents then carry ``sqrt(2)`` times these standard deviations per axis.

    The law's turning rate ``nu_measured u`` is what each agent applies (its curvature is
    converted to its true speed); samples are keyed on ``(seed, step)`` like the turning
    noise. ``position_sigma`` (m) and ``velocity_sigma`` (m/s) >= 0; both 0 return ``law``.
    """
    if not (position_sigma >= 0 and velocity_sigma >= 0):
        raise ValueError(f"sensor noise: standard deviations must be >= 0, got "
                         f"{position_sigma!r} m, {velocity_sigma!r} m/s")
    if not dt > 0:
        raise ValueError(f"dt: must be > 0, got {dt!r}")
    if position_sigma == 0 and velocity_sigma == 0:
        return law
    runner = as_stateful(law)

    def measure(state: AgentState) -> AgentState:
        rng = np.random.default_rng([seed, SENSOR_STREAM, round(float(state.time) / dt)])
        return noisy_measurement(state, position_sigma, velocity_sigma, rng)

    return _Sensed(runner, measure)


class _Sensed(LawWithMemory):
    """A law fed noisy measurements; its turning rates applied at the true speeds."""

    def __init__(self, law: StatefulLaw, measure: Any) -> None:
        self.law, self.measure = law, measure

    def init(self, state: AgentState, dt: float) -> Any:
        return self.law.init(self.measure(state), dt)

    def step(self, law_state: Any, state: AgentState) -> tuple[Any, Controls]:
        seen = self.measure(state)
        law_state, controls = self.law.step(law_state, seen)
        curvature = controls.curvature * (seen.speed / state.speed)[:, None]
        return law_state, Controls(curvature, controls.diagnostics)
