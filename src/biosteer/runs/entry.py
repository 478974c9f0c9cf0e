"""``run(scenario, *, engine, backend)``: the one way a scenario becomes a result.

Engines and backends:

- ``engine="exact"``, ``backend=None`` (or ``"ideal"``): ideal agents, the exact zero-order-hold
  step (``biosteer.simulate.simulate``), any law, turning noise included.
- ``engine="large"``: the numba large-flock engine (``biosteer.simulate.large``): TVA and the
  inertial spin model, informed agents, turning noise, ideal agents, the same results to
  round-off; it can stream to a Zarr store (``store``, every ``decimate``-th agent).
- ``backend="kinematic" | "mujoco"``: simulated Pioneer 3-DX robots under the control loop and
  the safety layer that real robots run under (``biosteer.testbed``), at the scenario's ``dt``.
- ``backend="scenario"``: the scenario's ``[testbed] backend`` if it has a ``[testbed]`` table,
  else ideal agents (what ``biosteer run`` does by default).

Every result carries the same metadata, made here once (``run_attrs``): the scenario's TOML and
name, the law's name and each of its parameters as a plain attribute ``law_<field>`` (SI), the
seed, the engine, the backend and the biosteer version. Analysis reads those attributes; it never
re-parses the TOML text.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import xarray as xr

from biosteer import __version__
from biosteer.config.errors import ConfigError
from biosteer.io.zarr_store import check_store
from biosteer.laws.ism import ISMParams
from biosteer.laws.tva import TVAParams
from biosteer.robots.loop import TickRecord
from biosteer.scenarios.run import build_initial, build_speed, law_attrs, simulate_scenario
from biosteer.scenarios.spec import Scenario
from biosteer.simulate.engine import ProgressFn, n_steps_for
from biosteer.simulate.record import Recorder
from biosteer.testbed.config import BACKENDS as ROBOT_BACKENDS
from biosteer.testbed.config import TestbedConfig
from biosteer.testbed.run import run_on_testbed, testbed_for

ENGINES = ("exact", "large")
BACKENDS = ("ideal", *ROBOT_BACKENDS)


@dataclass(frozen=True)
class RunPlan:
    """A scenario checked for where it will run.

    Attributes
    ----------
    scenario : the Scenario.
    engine : "exact" or "large".
    backend : "ideal" or a test-bed backend ("kinematic", "mujoco").
    testbed : the validated ``[testbed]`` table (robot runs only), parsed once.
    steps : int, control steps (ticks on robots) the run takes.
    store : Zarr store of a large run, or None (in memory).
    decimate : int, every ``decimate``-th agent kept in the store.
    groups : bool, label communication groups at each record (large engine).
    """

    scenario: Scenario
    engine: str = "exact"
    backend: str = "ideal"
    testbed: TestbedConfig | None = None
    steps: int = 0
    store: str | os.PathLike[str] | None = None
    decimate: int = 1
    groups: bool = True

    @property
    def on_robots(self) -> bool:
        """Whether the run drives (simulated) robots."""
        return self.testbed is not None

    @property
    def label(self) -> str:
        """``"8 agents"``, ``"8 robots (kinematic)"``, ``"10^6 agents (large)"``-style."""
        sc = self.scenario
        if self.on_robots:
            return f"{sc.n_agents} robots ({self.backend})"
        return f"{sc.n_agents} agents" + (" (large)" if self.engine == "large" else "")


LARGE_LAWS = (TVAParams, ISMParams)
"""The laws' parameter classes the large engine runs (TVA and the inertial spin model)."""


def check_large(sc: Scenario) -> None:
    """Refuse (``ConfigError`` naming the key) a scenario the large engine cannot run."""
    if not isinstance(sc.law_params, LARGE_LAWS):
        raise ConfigError(f"law.name: the large engine runs the TVA law only (or ism, the "
                          f"inertial spin model), got {sc.law!r}; use engine exact")
    if sc.noise.sensed:
        key = "sensor_position" if sc.noise.sensor_position > 0 else "sensor_velocity"
        raise ConfigError(f"noise.{key}: the large engine has no sensor noise; use engine "
                          "exact")


OPTION_NAMES = {"engine": "engine", "backend": "backend", "store": "store",
                "decimate": "decimate", "groups": "groups"}
"""How ``check_run_options`` names the options: ``plan_run``'s keywords (the CLI passes its
flags)."""


def check_run_options(engine: str, backend: str, store: str | os.PathLike[str] | None,
                      decimate: int, groups: bool,
                      names: Mapping[str, str] = OPTION_NAMES) -> None:
    """Refuse run options that are unknown or do not go together, whatever the scenario, and
    a store the run must not write (``biosteer.io.zarr_store.check_store``): ``ConfigError``
    naming the option as ``names`` spells it. ``backend`` is the one chosen (``"ideal"`` for
    none), ``store`` None for none."""
    e, b, s, d, g = (names[key] for key in ("engine", "backend", "store", "decimate", "groups"))
    if engine not in ENGINES:
        raise ConfigError(f"{e}: must be one of {', '.join(ENGINES)}, got {engine!r}")
    if backend not in BACKENDS:
        raise ConfigError(f"{b}: must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if decimate < 1:
        raise ConfigError(f"{d}: must be >= 1, got {decimate}")
    if engine != "large":
        if store is not None:
            raise ConfigError(f"{s}: streaming to Zarr is for {e} large")
        if not groups:
            raise ConfigError(f"{g}: skipping the group labels is for {e} large only")
    elif backend != "ideal":
        raise ConfigError(f"{b}: the large engine simulates ideal agents; drop {b}")
    if decimate != 1 and store is None:
        raise ConfigError(f"{d}: agent decimation needs a {s} ({e} large)")
    if store is not None:
        check_store(store, s)


def plan_run(sc: Scenario, *, engine: str = "exact", backend: str | None = None,
             store: str | os.PathLike[str] | None = None, decimate: int = 1,
             groups: bool = True) -> RunPlan:
    """Check that ``sc`` can run on ``engine`` / ``backend`` and return the plan.

    Everything that can be refused is refused here, before a folder is made, a physics model
    is built or an engine compiles: ``ConfigError`` naming the key or option.
    """
    if backend == "scenario":
        backend = None if sc.testbed is None else str(sc.testbed.get("backend", "kinematic"))
        if engine == "large":
            backend = None  # the large engine simulates ideal agents, whatever [testbed] says
    chosen = backend or "ideal"
    check_run_options(engine, chosen, store, decimate, groups)
    steps = n_steps_for(sc.duration, sc.dt)
    if engine == "large":
        check_large(sc)
    cfg = None if chosen == "ideal" else testbed_for(sc, chosen)
    return RunPlan(sc, engine, chosen, cfg, steps, store, decimate, groups)


def run_attrs(sc: Scenario, engine: str = "exact", backend: str = "ideal") -> dict[str, Any]:
    """The metadata of a run of ``sc``: ``scenario`` (TOML), ``scenario_name``, ``law``,
    ``law_<field>`` for each law parameter (SI), ``seed``, ``engine``, ``backend``,
    ``biosteer_version``."""
    return {"scenario": sc.to_toml(), "scenario_name": sc.name, "law": sc.law,
            **law_attrs(sc.law_params), "seed": sc.seed, "engine": engine, "backend": backend,
            "biosteer_version": __version__}


def execute(plan: RunPlan, *, recorder: Recorder | None = None,
            progress: ProgressFn | None = None,
            on_tick: Callable[[TickRecord], None] | None = None,
            attrs: Mapping[str, Any] | None = None) -> xr.Dataset:
    """Run a checked plan (see ``plan_run``); ``attrs`` are added to the result's metadata."""
    sc = plan.scenario
    meta = {**run_attrs(sc, plan.engine, plan.backend), **(attrs or {})}
    if plan.testbed is not None:
        if recorder is not None:
            raise ConfigError("recorder: robot runs record through the control loop")
        ds = run_on_testbed(sc, plan.testbed, progress=progress, on_tick=on_tick)
        ds.attrs.update(meta)
        return ds
    if on_tick is not None:
        raise ConfigError("on_tick: ideal agents have no control loop; use progress")
    if plan.engine == "large":
        return _run_large(plan, recorder, progress, meta)
    return simulate_scenario(sc, progress=progress, recorder=recorder, attrs=meta)


def _run_large(plan: RunPlan, recorder: Recorder | None, progress: ProgressFn | None,
               meta: Mapping[str, Any]) -> xr.Dataset:
    import sys

    from biosteer.simulate.large import prepare_kernels, run_large_ism, run_large_tva

    sc = plan.scenario
    ism = isinstance(sc.law_params, ISMParams)

    def notify(line: str) -> None:
        print(f"biosteer: {line}", file=sys.stderr, flush=True)

    noisy = sc.noise.rotational_diffusion > 0 or (ism and sc.law_params.temperature > 0)
    prepare_kernels(sc.dimension, noise=noisy, groups=plan.groups and not ism, ism=ism,
                    notify=notify)
    if plan.store is not None:
        if recorder is not None:
            raise ConfigError("recorder: give a store or a recorder, not both")
        from biosteer.io.zarr_store import ZarrRecorder

        recorder = ZarrRecorder(plan.store, agent_stride=plan.decimate)
    common: dict[str, Any] = {
        "dt": sc.dt, "steps": plan.steps, "speed": build_speed(sc),
        "record_every": sc.record_every, "recorder": recorder, "progress": progress,
        "attrs": meta, "noise": sc.noise.rotational_diffusion, "seed": sc.seed,
        "informed": sc.informed}
    if ism:
        return run_large_ism(build_initial(sc), sc.law_params, **common)
    return run_large_tva(build_initial(sc), sc.law_params, groups=plan.groups, **common)


def run(sc: Scenario, *, engine: str = "exact", backend: str | None = None,
        recorder: Recorder | None = None, progress: ProgressFn | None = None,
        store: str | os.PathLike[str] | None = None, decimate: int = 1, groups: bool = True,
        on_tick: Callable[[TickRecord], None] | None = None,
        attrs: Mapping[str, Any] | None = None) -> xr.Dataset:
    """Run ``sc`` and return its labelled result (see the module docstring).

    Parameters
    ----------
    sc : a Scenario.
    engine : "exact" or "large".
    backend : None / "ideal" (ideal agents), "kinematic", "mujoco" (simulated robots) or
        "scenario" (the scenario's ``[testbed] backend`` if it has one, else ideal).
    recorder : where snapshots go (ideal agents; default in memory).
    progress : ``progress(done, total)`` after each step or tick.
    store, decimate, groups : the large engine's Zarr store, agent decimation, group labels.
    on_tick : robot runs: called with each tick's ``TickRecord``.
    attrs : extra metadata.
    """
    plan = plan_run(sc, engine=engine, backend=backend, store=store, decimate=decimate,
                    groups=groups)
    return execute(plan, recorder=recorder, progress=progress, on_tick=on_tick, attrs=attrs)
