"""Turn a validated scenario into a law, an initial state and speeds, and run it."""

from __future__ import annotations

from typing import Any

import numpy as np
import xarray as xr

from biosteer.geometry.state import AgentState
from biosteer.laws.base import Law
from biosteer.scenarios.initial import orient, place
from biosteer.scenarios.spec import Scenario
from biosteer.simulate.engine import ProgressFn, n_steps_for, simulate
from biosteer.simulate.noise import with_turning_noise
from biosteer.simulate.record import Recorder
from biosteer.simulate.speed import ConstantSpeed, SinusoidSpeed, SpeedFn, TableSpeed


def rng_for(sc: Scenario, stream: int = 0) -> np.random.Generator:
    """The scenario's seeded generator; ``stream`` separates independent uses."""
    return np.random.default_rng([sc.seed, stream])


def _per_agent(value: tuple[float, ...] | float, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    return np.full(n, float(arr)) if arr.ndim == 0 else arr


def build_speed(sc: Scenario) -> SpeedFn:
    """The speed profile ``t -> (n,)`` m/s of ``sc``."""
    sp, n = sc.speed, sc.n_agents
    if sp.profile == "constant":
        return ConstantSpeed(_per_agent(sp.value, n))
    if sp.profile == "sinusoid":
        phase = (rng_for(sc, 2).uniform(0, 2 * np.pi, n) if sp.phase == "random"
                 else np.zeros(n))
        return SinusoidSpeed(_per_agent(sp.value, n), _per_agent(sp.amplitude, n), sp.period,
                             phase)
    values = np.array([_per_agent(row if len(row) > 1 else row[0], n) for row in sp.values])
    return TableSpeed(np.asarray(sp.times, dtype=float), values)


def build_initial(sc: Scenario) -> AgentState:
    """The initial AgentState (positions, frames, speeds at t = 0) of ``sc``."""
    rng = rng_for(sc, 1)
    position, label = place(sc.initial, sc.n_agents, sc.dimension, rng)
    frame = orient(sc.initial, position, label, rng)
    return AgentState(position, frame, build_speed(sc)(0.0), 0.0)


def build_law(sc: Scenario, initial: AgentState | None = None) -> Law:
    """The law of ``sc``, with its ``[noise]`` if any. Laws whose parameters depend on the
    initial state (MMC's E_d) resolve them here through an optional ``resolve(params,
    initial)`` hook of the law's module, so the law itself stays a pure function of the
    state."""
    spec = sc.law_spec
    params = sc.law_params
    resolve = getattr(spec, "resolve", None)
    if resolve is not None:
        params = resolve(params, initial if initial is not None else build_initial(sc))
    return with_turning_noise(spec.factory(params), sc.noise.rotational_diffusion, sc.dt,
                              sc.seed)


def run_scenario(
    sc: Scenario,
    progress: ProgressFn | None = None,
    recorder: Recorder | None = None,
    attrs: dict[str, Any] | None = None,
) -> xr.Dataset:
    """Simulate ``sc`` and return the labelled result (``attrs['scenario']`` = its TOML)."""
    initial = build_initial(sc)
    steps = n_steps_for(sc.duration, sc.dt)
    meta = {"scenario": sc.to_toml(), "scenario_name": sc.name, "law": sc.law}
    meta.update(attrs or {})
    return simulate(
        build_law(sc, initial),
        initial,
        dt=sc.dt,
        steps=steps,
        speed=build_speed(sc),
        record_every=sc.record_every,
        recorder=recorder,
        progress=progress,
        attrs=meta,
    )
