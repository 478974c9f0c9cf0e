"""A fast TVA engine for large flocks (10^4 ... 10^6 agents), compiled with numba.

One step is an exact K-nearest-neighbour search (``biosteer.neighbours.grid``), the TVA law with
Algorithm 1's K + 1 fallback (``biosteer.laws.tva``) and the exact zero-order-hold step
(``biosteer.geometry.exact_step``), fused in parallel kernels. Neighbours come from candidate lists
that stay provably exact while the agents move little relative to the flock (see ``LargeTVA``); the
state is kept in cell order (agents near in space are near in memory) and re-sorted at each rebuild.
Results agree with ``simulate(make_tva(params), ...)`` to round-off; the record has the same
variables, plus the per-step traces ``flock_contrast_per_step``, ``polarization_per_step`` and
``fallbacks_per_step`` on the ``step`` dimension (kept even when snapshots are decimated).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from biosteer import __version__
from biosteer.geometry.state import AgentState
from biosteer.laws.tva import TVAParams
from biosteer.simulate.engine import ProgressFn
from biosteer.simulate.large_engine import LargeTVA
from biosteer.simulate.record import MemoryRecorder, Recorder

__all__ = ["TRACE_ATTRS", "LargeTVA", "run_large_scenario", "run_large_tva"]


TRACE_ATTRS = {
    "flock_contrast_per_step": {"units": "1", "long_name": "Theta(t) = sum_i Theta_i, every step"},
    "polarization_per_step": {"units": "1", "long_name": "|mean_i x_i|, every step"},
    "fallbacks_per_step": {"units": "1", "long_name": "agents using the K+1 neighbourhood"},
}


def run_large_tva(
    initial: AgentState,
    params: TVAParams,
    *,
    dt: float,
    steps: int,
    speed: object = None,
    record_every: int = 1,
    store: str | Path | None = None,
    decimate: int = 1,
    recorder: Recorder | None = None,
    groups: bool = True,
    progress: ProgressFn | None = None,
    attrs: Mapping[str, Any] | None = None,
    list_size: int | None = None,
) -> xr.Dataset:
    """Run TVA on a large flock; the fast counterpart of ``simulate(make_tva(params), ...)``.

    Parameters
    ----------
    initial : AgentState at ``t = initial.time``; params : TVAParams.
    dt : float, s; steps : int, number of steps; speed : as for ``simulate``, m/s.
    record_every : int, snapshot step 0, every m-th step and the last one.
    store : path of a Zarr store to stream snapshots to (chunked), instead of memory.
    decimate : int, with ``store``: keep every ``decimate``-th agent in the snapshots.
    recorder : any ``Recorder`` (overrides ``store``).
    groups : bool, compute communication groups at snapshots (costly for huge flocks).
    progress : called as ``progress(done, total)`` after each step.
    attrs : extra Dataset attributes. list_size : int, see ``LargeTVA``.

    Returns
    -------
    xarray.Dataset with the variables of ``simulate`` at the snapshot times, plus the traces
    ``flock_contrast_per_step``, ``polarization_per_step``, ``fallbacks_per_step`` (dim
    ``step``, coordinate ``step_time`` in s) over every step. Zarr-backed when ``store``.
    """
    if record_every < 1:
        raise ValueError(f"record_every: must be >= 1, got {record_every}")
    if steps < 1:
        raise ValueError(f"steps: must be >= 1, got {steps}")
    engine = LargeTVA(initial, params, dt, speed, list_size=list_size)
    n_records = steps // record_every + 1 + (1 if steps % record_every else 0)
    rec: Recorder
    if recorder is not None:
        rec = recorder
    elif store is not None:
        from biosteer.io.zarr_store import ZarrRecorder

        rec = ZarrRecorder(store, agent_stride=decimate)
    else:
        if decimate != 1:
            raise ValueError("decimate: agent decimation needs a store (or a recorder)")
        rec = MemoryRecorder(n_records)
    trace = np.empty((steps + 1, 3))
    slot = 0
    for k in range(steps + 1):
        keep = k % record_every == 0 or k == steps
        summary = engine.compute_controls(keep=keep)
        trace[k] = (summary["flock_contrast"], summary["polarization"], summary["fallbacks"])
        if keep:
            rec.record(slot, *engine.snapshot(groups=groups))
            slot += 1
        if k == steps:
            break
        engine.advance()
        if progress is not None:
            progress(k + 1, steps)
    meta = {"biosteer_version": __version__, "dt": dt, "record_every": record_every,
            "steps": steps, "dimension": initial.dim, "engine": "large"}
    meta.update(attrs or {})
    step_time = engine.t0 + np.arange(steps + 1) * dt
    traces = xr.Dataset(
        {name: ("step", trace[:, c], TRACE_ATTRS[name]) for c, name in enumerate(TRACE_ATTRS)},
        coords={"step_time": ("step", step_time, {"units": "s"})},
    )
    from biosteer.io.zarr_store import ZarrRecorder as _Zarr

    if isinstance(rec, _Zarr):
        return rec.finish(meta, extra=traces)
    return rec.finish(meta).merge(traces)


def run_large_scenario(
    sc: Any,
    *,
    progress: ProgressFn | None = None,
    store: str | Path | None = None,
    decimate: int = 1,
    groups: bool = True,
    attrs: Mapping[str, Any] | None = None,
) -> xr.Dataset:
    """Run a TVA ``biosteer.scenarios.spec.Scenario`` on the large-flock engine.

    The counterpart of ``biosteer.scenarios.run.run_scenario`` (same initial state, speeds,
    time grid and attributes) for ``biosteer run --engine large``. The scenario layer is
    imported here, lazily: ``run_scenario`` cannot import this engine's numba kernels eagerly.
    """
    from biosteer.scenarios.run import build_initial, build_speed
    from biosteer.simulate.engine import n_steps_for

    if not isinstance(sc.law_params, TVAParams):
        raise ValueError(f"law: the large engine runs the TVA law only, got {sc.law!r}")
    initial = build_initial(sc)
    meta = {"scenario": sc.to_toml(), "scenario_name": sc.name, "law": sc.law}
    meta.update(attrs or {})
    return run_large_tva(
        initial, sc.law_params, dt=sc.dt, steps=n_steps_for(sc.duration, sc.dt),
        speed=build_speed(sc), record_every=sc.record_every, store=store, decimate=decimate,
        groups=groups, progress=progress, attrs=meta,
    )
