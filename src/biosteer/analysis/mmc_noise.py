"""MMC under sensor noise: does E drift, and does the dissipative term still hold the orbit?

The paper's future work, along the lines of Galloway, Justh and Krishnaprasad (CDC 2007,
"Motion camouflage in a stochastic setting"): each agent's measured position and velocity
carry white Gaussian noise (``biosteer.simulate.noise.with_sensor_noise``), at a relative
level ``epsilon``: ``sigma_position = epsilon / mu`` (m, of the circling radius) and
``sigma_velocity = epsilon nu`` (m/s, of the speed), per axis and step. E is computed from the
true state (``true_energy``), not from what the law saw.

Per run, with ``E_ref`` = ``E_d`` for the dissipative law (the result's ``law_e_d``, else
``E(0)``):

- ``drift_rate`` (1/s): slope of ``E / E_ref`` against time (least squares);
- ``spread``: standard deviation of ``E / E_ref`` over the second half of the run;
- ``final_error``: ``|mean(E / E_ref) - 1|`` over the last ``TAIL`` of the run.

The dissipative term holds the orbit at a noise level when the mean ``final_error`` over
seeds is below ``HOLD``; ``holding_threshold`` is the largest level tested where it does
(levels above it included none that hold).

Each run is the scenario with ``[noise] sensor_position`` and ``sensor_velocity`` set, run by
the ``run`` it is given (``biosteer.runs.run``: the same metadata as every other run).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from biosteer.laws.mmc import energy_from_lambda, shape_variables
from biosteer.scenarios.run import build_initial
from biosteer.scenarios.spec import Scenario

FloatArray = NDArray[np.float64]

TAIL = 0.1
HOLD = 0.05
"""The dissipative law holds the orbit while E ends within 5 % of E_d."""


def true_energy(ds: xr.Dataset, mu: float) -> FloatArray:
    """(time,) m^4 s^-2: E of the true recorded state (positions, headings, speeds)."""
    velocity = ds["speed"].values[..., None] * ds["tangent"].values
    sv = shape_variables(ds["position"].values, velocity)
    return np.asarray(energy_from_lambda(sv.rho, sv.lambda_, mu), dtype=float)


def energy_metrics(ds: xr.Dataset, mu: float, e_ref: float | None = None) -> dict[str, float]:
    """``drift_rate`` (1/s), ``spread``, ``final_error`` of E / E_ref (see the module
    docstring); ``e_ref`` default: the result's ``law_e_d`` if any, else E(0)."""
    e = true_energy(ds, mu)
    ref = float(ds.attrs.get("law_e_d", e[0]) if e_ref is None else e_ref)
    rel = e / ref
    t = ds["time"].values
    half = t.size // 2
    tail = max(1, round(TAIL * t.size))
    return {"drift_rate": float(np.polyfit(t, rel, 1)[0]), "spread": float(rel[half:].std()),
            "final_error": float(abs(rel[-tail:].mean() - 1.0))}


def run_with_sensor_noise(sc: Scenario, epsilon: float, seed: int,
                          run: Callable[..., xr.Dataset]) -> xr.Dataset:
    """``sc`` (an MMC scenario) with seed ``seed`` and sensor noise of relative level
    ``epsilon`` (``[noise] sensor_position`` and ``sensor_velocity``), run by ``run``
    (``biosteer.runs.run``); the result's attributes also carry ``law_e_d`` (resolved),
    ``epsilon``, ``sigma_position`` (m) and ``sigma_velocity`` (m/s)."""
    seeded = replace(sc, seed=int(seed))
    initial = build_initial(seeded)  # the run's own: its speed scales sigma_velocity
    sigma_p = epsilon / float(sc.law_params.mu)
    sigma_v = epsilon * float(np.mean(initial.speed))
    noisy = replace(seeded, noise=replace(sc.noise, sensor_position=sigma_p,
                                          sensor_velocity=sigma_v))
    resolve = sc.law_spec.resolve
    params = resolve(sc.law_params, initial) if resolve is not None else sc.law_params
    return run(noisy, attrs={"law_e_d": float(params.e_d), "epsilon": epsilon,
                             "sigma_position": sigma_p, "sigma_velocity": sigma_v})


def sensor_noise_study(scenarios: Sequence[Scenario], levels: Sequence[float],
                       seeds: Sequence[int], run: Callable[..., xr.Dataset]) -> xr.Dataset:
    """E's drift rate, spread and final error against the noise level, for each MMC scenario
    (e.g. ``mmc-pure`` and ``mmc-dissipative``) and seed, each run by ``run``
    (``biosteer.runs.run``).

    Returns a Dataset over ``(scenario, epsilon, seed)`` with ``drift_rate`` (1/s),
    ``spread``, ``final_error`` and, per scenario, ``holds`` (epsilon,) and the attribute
    ``holding_threshold_<scenario>`` (see the module docstring; NaN if none holds).
    """
    names = ("drift_rate", "spread", "final_error")
    data = {k: np.full((len(scenarios), len(levels), len(seeds)), np.nan) for k in names}
    for a, sc in enumerate(scenarios):
        for b, eps in enumerate(levels):
            for c, seed in enumerate(seeds):
                ds = run_with_sensor_noise(sc, float(eps), int(seed), run)
                m = energy_metrics(ds, ds.attrs["law_mu"], ds.attrs["law_e_d"])
                for k in names:
                    data[k][a, b, c] = m[k]
    dims = ("scenario", "epsilon", "seed")
    out = xr.Dataset({k: (dims, v, {"units": "1/s"} if k == "drift_rate" else {})
                      for k, v in data.items()},
                     coords={"scenario": [s.name for s in scenarios], "epsilon": list(levels),
                             "seed": list(seeds)})
    holds = out["final_error"].mean("seed") < HOLD
    out["holds"] = holds
    for name in out["scenario"].values:
        ok = holds.sel(scenario=name).values
        fails = np.nonzero(~ok)[0]
        top = fails[0] if fails.size else len(levels)
        out.attrs[f"holding_threshold_{name}"] = float(levels[top - 1]) if top else math.nan
    out.attrs["hold"] = HOLD
    return out
