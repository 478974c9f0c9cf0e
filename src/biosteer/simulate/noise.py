"""Turning-rate noise: rotational diffusion of every agent's heading on top of a law.

``with_turning_noise(law, diffusion, dt, seed)`` adds, at every step, an independent Gaussian
turning rate to each agent and each steering component (``u``; ``u`` and ``v`` in 3D):
``xi ~ N(0, 2 D_r / dt)`` rad/s, held over the step like the law's own control, so the step is
still integrated exactly. A free agent's heading then diffuses with coefficient ``D_r``
(rad^2/s): ``var(phi(t)) = 2 D_r t`` in 2D and ``<x(t) . x(0)> = exp(-2 D_r t)`` in 3D.

The samples are drawn from a generator keyed on ``(seed, step)``, ``step = round(t / dt)``,
so the noisy law is still a function of the state alone: the same state at the same time
gives the same controls, a run is reproducible from its seed, and nothing is carried between
calls.
"""

from __future__ import annotations

import math

import numpy as np

from biosteer.geometry.state import AgentState
from biosteer.laws.base import Controls, Law

NOISE_STREAM = 3
"""Generator stream of the turning noise (streams 1 and 2 place agents and phase speeds)."""

__all__ = ["NOISE_STREAM", "with_turning_noise"]


def with_turning_noise(law: Law, diffusion: float, dt: float, seed: int) -> Law:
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

    def noisy(state: AgentState) -> Controls:
        controls = law(state)
        step = round(float(state.time) / dt)
        rng = np.random.default_rng([seed, NOISE_STREAM, step])
        rate = sigma * rng.standard_normal(controls.curvature.shape)
        curvature = controls.curvature + rate / np.asarray(state.speed, dtype=float)[:, None]
        return Controls(curvature, controls.diagnostics)

    return noisy
