"""Turn a validated scenario into a law, an initial state and speeds, and run it."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np
import xarray as xr

from biosteer.geometry.state import AgentState
from biosteer.laws.base import (
    AnyLaw,
    Controls,
    LawWithMemory,
    StatefulLaw,
    as_stateful,
    has_memory,
)
from biosteer.laws.informed import with_informed
from biosteer.laws.registry import LawSpec
from biosteer.scenarios.initial import orient, place
from biosteer.scenarios.spec import Scenario
from biosteer.simulate.engine import ProgressFn, n_steps_for, simulate
from biosteer.simulate.noise import with_sensor_noise, with_turning_noise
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


class ResolvedOnFirstState(LawWithMemory):
    """A law whose parameters depend on the initial state (MMC's ``E_d`` defaults to E at
    t = 0), resolved from the first state an engine starts it with (a lab: the robots' real
    start) and fixed from then on: a ``StatefulLaw`` whose law state is the resolved law and
    its own law state, so nothing is cached in the object."""

    def __init__(self, spec: LawSpec, params: Any) -> None:
        self.spec, self.params = spec, params

    def init(self, state: AgentState, dt: float) -> tuple[StatefulLaw, Any]:
        """Resolve the parameters against ``state`` and start the resolved law."""
        resolve = self.spec.resolve
        params = self.params if resolve is None else resolve(self.params, state)
        inner = as_stateful(self.spec.factory(params))
        return inner, inner.init(state, dt)

    def step(self, law_state: tuple[StatefulLaw, Any], state: AgentState
             ) -> tuple[tuple[StatefulLaw, Any], Controls]:
        """One step of the resolved law."""
        inner, inner_state = law_state
        inner_state, controls = inner.step(inner_state, state)
        return (inner, inner_state), controls


def make_law(spec: LawSpec, params: Any, initial: AgentState | None = None) -> AnyLaw:
    """The law ``spec`` with ``params``: the one law builder of scenarios and labs.

    A law whose parameters depend on the initial state resolves them through the spec's
    ``resolve(params, initial)`` hook, from ``initial`` when given, else from the first state
    the law sees; the law itself stays a pure function of the state.
    """
    if spec.resolve is None:
        law = spec.factory(params)
    elif initial is not None:
        law = spec.factory(spec.resolve(params, initial))
    else:
        return ResolvedOnFirstState(spec, params)
    # a law with memory comes back as a StatefulLaw (a user's without __call__ made callable)
    return as_stateful(law) if has_memory(law) else law


def build_law(sc: Scenario, initial: AgentState | None = None) -> AnyLaw:
    """The law of ``sc`` (resolved against ``initial``, default its own initial state), with
    its ``[[informed]]`` agents (chosen at ``initial``) and its ``[noise]``, if any: the
    sensor noise wraps the law itself, the informed agents' steering that, the turning
    noise everything."""
    start = initial if initial is not None else build_initial(sc)
    noise = sc.noise
    law = with_sensor_noise(make_law(sc.law_spec, sc.law_params, start), noise.sensor_position,
                            noise.sensor_velocity, sc.dt, sc.seed)
    law = with_informed(law, sc.informed, start, sc.seed)
    return with_turning_noise(law, noise.rotational_diffusion, sc.dt, sc.seed)


def law_attrs(params: Any) -> dict[str, Any]:
    """Law parameters as plain result attributes ``law_<field>`` (SI numbers, strings; a
    table of rows, such as a K schedule, flattened row by row; None left out)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        if value is None:
            continue
        if isinstance(value, bool):
            value = int(value)
        elif isinstance(value, tuple):
            value = [float(v) for row in value for v in (row if isinstance(row, tuple)
                                                          else (row,))]
            if not value:
                continue
        out[f"law_{f.name}"] = value
    return out


def simulate_scenario(
    sc: Scenario,
    *,
    progress: ProgressFn | None = None,
    recorder: Recorder | None = None,
    attrs: Mapping[str, Any] | None = None,
) -> xr.Dataset:
    """The exact engine: simulate ``sc`` with ideal agents. Callers go through
    ``biosteer.runs.run``, which makes the run's metadata (``attrs``)."""
    initial = build_initial(sc)
    return simulate(
        build_law(sc, initial),
        initial,
        dt=sc.dt,
        steps=n_steps_for(sc.duration, sc.dt),
        speed=build_speed(sc),
        record_every=sc.record_every,
        recorder=recorder,
        progress=progress,
        attrs=attrs,
    )
