"""A fast engine for large flocks (10^4 ... 10^6 agents), compiled with numba: TVA and the
inertial spin model, with informed agents.

One step is an exact K-nearest-neighbour search (``biosteer.neighbours.grid``), the TVA law with
Algorithm 1's K + 1 fallback (``biosteer.laws.tva``), optionally the turning noise of
``biosteer.simulate.noise`` (the same numbers, see ``biosteer.simulate.large_noise``), and the
exact zero-order-hold step (``biosteer.geometry.exact_step``), fused in parallel kernels.
Neighbours come from candidate lists that stay provably exact while the agents move little
relative to the flock (see ``LargeTVA``); the state is kept in cell order (agents near in space
are near in memory) and re-sorted at each rebuild.
Results agree with ``simulate(make_tva(params), ...)`` to round-off; the record has the same
variables, plus the per-step traces ``flock_contrast_per_step``, ``polarization_per_step`` and
``fallbacks_per_step`` on the ``step`` dimension (kept even when snapshots are decimated).
The inertial spin model (``run_large_ism``, ``biosteer.simulate.large_ism``) reuses the same
neighbours; informed agents (``[[informed]]``, ``biosteer.simulate.large_informed``) run on
either law.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
import xarray as xr

from biosteer import __version__
from biosteer.geometry.state import AgentState
from biosteer.laws.informed import InformedSpec, choose_agents
from biosteer.laws.ism import ISMParams
from biosteer.laws.tva import TVAParams
from biosteer.simulate.engine import ProgressFn
from biosteer.simulate.large_engine import LargeTVA
from biosteer.simulate.large_informed import LargeInformed
from biosteer.simulate.large_ism import LargeISM
from biosteer.simulate.record import MemoryRecorder, Recorder

__all__ = ["TRACE_ATTRS", "LargeISM", "LargeInformed", "LargeTVA", "TraceRecorder",
           "prepare_kernels", "run_large_ism", "run_large_tva"]


TRACE_ATTRS = {
    "flock_contrast_per_step": {"units": "1", "long_name": "Theta(t) = sum_i Theta_i, every step"},
    "polarization_per_step": {"units": "1", "long_name": "|mean_i x_i|, every step"},
    "fallbacks_per_step": {"units": "1", "long_name": "agents using the K+1 neighbourhood"},
}


@runtime_checkable
class TraceRecorder(Recorder, Protocol):
    """A recorder that also stores variables on other dimensions (the per-step traces) in
    its result, e.g. ``biosteer.io.zarr_store.ZarrRecorder``."""

    def finish_with(self, attrs: Mapping[str, Any], extra: xr.Dataset) -> xr.Dataset: ...


def prepare_kernels(dim: int, *, noise: bool = False, groups: bool = True, ism: bool = False,
                    notify: Callable[[str], None] | None = None) -> float:
    """Load the engine's compiled kernels (compile them, the first time) on a small flock.

    Parameters
    ----------
    dim : 2 or 3; noise, groups : also the kernels of the noise (turning noise, the ISM's
        spin noise), of the groups; ism : also the inertial spin model's kernel.
    notify : called with a line before and after a compilation (not when the cache is warm).

    Returns
    -------
    float, s, the time it took.
    """
    import time

    from biosteer.geometry.frames import random_frames
    from biosteer.neighbours import extent_kernels as ek
    from biosteer.neighbours import groups_kernels as gr
    from biosteer.neighbours import tree_kernels as tk
    from biosteer.neighbours.numba_cache import cached
    from biosteer.simulate import large_frame_kernels as fk
    from biosteer.simulate import large_kernels as lk
    from biosteer.simulate import large_layout_kernels as lay
    from biosteer.simulate import large_list_kernels as ll
    from biosteer.simulate import large_refresh_kernels as rk
    from biosteer.simulate import large_step_kernels as sk
    from biosteer.simulate.large_refresh import Refresh

    kernels = [lk.tva_controls, lk.build_lists, ll.store_lists, sk.exact_step_inplace,
               lk.scatter_snapshot,
               lay.permute_columns, lay.permute_rows, lay.permute_rows_near, lay.reach_of,
               ll.renumber, ll.spill_lists, ll.seed_limits, lay.centred,
               fk.to_frames, ek.bounding_box, tk.build, tk.nearest_rows, rk.shrink_bounds,
               rk.store_refreshed, tk.refit]
    kernels += [fk.to_quaternions] if dim == 3 else []
    kernels += [gr.label_groups] if groups else []
    if noise:
        from biosteer.simulate import large_noise

        kernels += [large_noise._fill]
    if ism:
        from biosteer.simulate import large_ism_kernels as ik

        kernels += [ik.ism_controls, ik.scatter_ism]
    cold = cached(kernels) is False
    if cold and notify is not None:
        notify("compiling the large engine's kernels (first run only; numba caches them) ...")
    t0 = time.perf_counter()
    # the parallel noise draw starts at PARALLEL_FROM samples: a flock that reaches it
    n = 20_000 if noise else 64
    rng = np.random.default_rng(0)
    flock = AgentState(rng.uniform(0, n ** (1 / dim), (n, dim)), random_frames(n, dim, rng),
                       np.full(n, 0.05))
    # lists of 17 int16 (34 B): re-sorted row by row, as a real flock's (36-44 B)
    engine = LargeTVA(flock, TVAParams(k=3), 0.04, noise=0.1 if noise else 0.0, list_size=17)
    engine.compute_controls(keep=True)
    engine.snapshot(groups=groups)
    engine.frames(np.arange(3))
    engine.advance()
    # every row spilled: the spill table's kernel and paths too
    engine.store.span, engine.store.share = 1, 1.0
    engine._rebuild(3)
    engine.compute_controls()
    # lists of 16 int16 or fewer (K <= 6 in 2D) are re-sorted a column at a time; wider
    # ones by the cycle walk when a re-sort moves rows far, and held as slots (int32) when
    # they spill much
    order = np.arange(2, dtype=engine.ids.dtype)
    for dtype in (np.int16, np.int32):
        small = np.zeros((2, 2), dtype=dtype)
        if dtype == np.int16:
            lay.permute_columns(small, order, small[:, 0].copy())
        lay.permute_rows(small, order, np.empty(2, dtype=np.bool_))
        lay.permute_near(small, order, 0, 1)
    # lists from the KD-tree (mixed densities, see large_tree): as offsets, then as slots
    # (and their refresh's kernels, see large_refresh, on both: typed as a refresh's calls)
    tree = LargeTVA(flock, TVAParams(k=3), 0.04, list_size=17, list_search="tree")
    tree.step()
    for share in (None, 1.0, 0.0):  # offsets, every row spilled, slots
        if share is not None:
            tree.store.span, tree.store.share = 1, share
            tree._rebuild(3)
        Refresh.load_kernels(tree.position, tree.ids, tree.store, tree.bound, tree.expire,
                             tree.strays, tree.tier, 4)
    if ism:
        spins = LargeISM(flock, ISMParams(k=3, temperature=0.1 if noise else 0.0), 0.04)
        spins.compute_controls()
        spins.snapshot()
    took = time.perf_counter() - t0
    if cold and notify is not None:
        notify(f"compiled in {took:.0f} s")
    return took


def run_large_tva(
    initial: AgentState,
    params: TVAParams,
    *,
    dt: float,
    steps: int,
    speed: object = None,
    record_every: int = 1,
    recorder: Recorder | None = None,
    groups: bool = True,
    progress: ProgressFn | None = None,
    attrs: Mapping[str, Any] | None = None,
    list_size: int | None = None,
    noise: float = 0.0,
    seed: int = 0,
    informed: Sequence[InformedSpec] = (),
    own: bool = False,
    list_search: str = "auto",
) -> xr.Dataset:
    """Run TVA on a large flock; the fast counterpart of ``simulate(make_tva(params), ...)``.

    Parameters
    ----------
    initial : AgentState at ``t = initial.time``; params : TVAParams.
    dt : float, s; steps : int, number of steps; speed : as for ``simulate``, m/s.
    record_every : int, snapshot step 0, every m-th step and the last one.
    recorder : where snapshots go (default: in memory); a ``TraceRecorder`` (such as
        ``biosteer.io.zarr_store.ZarrRecorder``, which streams to a chunked Zarr store with
        optional decimation, see ``run_large_tva_to_zarr``) keeps the traces too.
    groups : bool, compute communication groups at snapshots (costly for huge flocks).
    progress : called as ``progress(done, total)`` after each step.
    attrs : extra Dataset attributes. list_size : int, see ``LargeTVA``.
    noise : float, rad^2/s, and seed : int: turning noise of rotational diffusion ``noise``
        keyed on ``seed``, the same as ``with_turning_noise(law, noise, dt, seed)``.
    informed : ``[[informed]]`` tables: their agents (chosen at ``initial`` with ``seed``)
        steer as ``biosteer.laws.informed.with_informed`` makes them.
    own : bool, the engine takes over (and overwrites) ``initial``'s arrays, see ``LargeTVA``.
    list_search : what searches the lists at a rebuild, see ``LargeTVA``.
    A recorder with a ``select_agents(n)`` method (``ZarrRecorder``) gets snapshots of the
    agents it keeps only.

    Returns
    -------
    xarray.Dataset with the variables of ``simulate`` at the snapshot times, plus the traces
    ``flock_contrast_per_step``, ``polarization_per_step``, ``fallbacks_per_step`` (dim
    ``step``, coordinate ``step_time`` in s) over every step.
    """
    _check_steps(steps, record_every)
    chosen = [choose_agents(s, initial, seed) for s in informed]
    engine: Any = LargeTVA(initial, params, dt, speed, list_size=list_size, noise=noise,
                           seed=seed, own=own, list_search=list_search)
    if informed:
        engine = LargeInformed(engine, informed, chosen)
    return drive_large(engine, steps=steps, record_every=record_every, recorder=recorder,
                       groups=groups, progress=progress, attrs=attrs,
                       dt=dt, dimension=initial.dim)


def run_large_ism(
    initial: AgentState,
    params: ISMParams,
    *,
    dt: float,
    steps: int,
    speed: object = None,
    record_every: int = 1,
    recorder: Recorder | None = None,
    progress: ProgressFn | None = None,
    attrs: Mapping[str, Any] | None = None,
    list_size: int | None = None,
    noise: float = 0.0,
    seed: int = 0,
    informed: Sequence[InformedSpec] = (),
    own: bool = False,
) -> xr.Dataset:
    """Run the inertial spin model on a large flock; the fast counterpart of
    ``simulate(make_ism(params), ...)`` (see ``LargeISM``).

    Parameters are those of ``run_large_tva`` (no groups: the exact engine's ISM records
    none); the spin noise is keyed on ``params.seed``, the turning noise on ``seed``.

    Returns
    -------
    xarray.Dataset with the variables of ``simulate`` at the snapshot times (the ISM's
    diagnostics ``spin``, ``neighbours``, ``contrast``, ``flock_contrast``), plus the traces
    ``flock_contrast_per_step`` and ``polarization_per_step`` over every step.
    """
    _check_steps(steps, record_every)
    chosen = [choose_agents(s, initial, seed) for s in informed]
    engine: Any = LargeISM(initial, params, dt, speed, list_size=list_size, noise=noise,
                           seed=seed, own=own)
    if informed:
        engine = LargeInformed(engine, informed, chosen)
    return drive_large(engine, steps=steps, record_every=record_every, recorder=recorder,
                       groups=False, progress=progress, attrs=attrs,
                       dt=dt, dimension=initial.dim,
                       traces=("flock_contrast_per_step", "polarization_per_step"))


def _check_steps(steps: int, record_every: int) -> None:
    if record_every < 1:
        raise ValueError(f"record_every: must be >= 1, got {record_every}")
    if steps < 1:
        raise ValueError(f"steps: must be >= 1, got {steps}")


def drive_large(engine: Any, *, steps: int, dt: float, dimension: int, record_every: int = 1,
                recorder: Recorder | None = None, groups: bool = True,
                progress: ProgressFn | None = None, attrs: Mapping[str, Any] | None = None,
                traces: Sequence[str] = tuple(TRACE_ATTRS)) -> xr.Dataset:
    """Step a large engine (``LargeTVA``, ``LargeISM`` or ``LargeInformed``) ``steps`` times,
    recording every ``record_every``-th state and the per-step ``traces`` (names of
    ``TRACE_ATTRS``); see ``run_large_tva``. ``dt`` (s) and ``dimension`` go in the result's
    attributes, with ``attrs``."""
    n_records = steps // record_every + 1 + (1 if steps % record_every else 0)
    rec = recorder if recorder is not None else MemoryRecorder(n_records)
    select = getattr(rec, "select_agents", None)
    agents = select(engine.n) if callable(select) else None
    if agents is not None and agents.size == engine.n:
        agents = None
    keys = [name.removesuffix("_per_step") for name in traces]
    trace = np.empty((steps + 1, len(keys)))
    slot = 0
    for k in range(steps + 1):
        keep = k % record_every == 0 or k == steps
        # without groups a decimated store needs the diagnostics of its agents only
        summary = engine.compute_controls(keep=keep, agents=None if groups else agents)
        trace[k] = [summary[key] for key in keys]
        if keep:
            rec.record(slot, *engine.snapshot(groups=groups, agents=agents))
            slot += 1
        if k == steps:
            break
        engine.advance()
        if progress is not None:
            progress(k + 1, steps)
    meta = {"biosteer_version": __version__, "dt": dt, "record_every": record_every,
            "steps": steps, "dimension": dimension, "engine": "large"}
    meta.update(attrs or {})
    step_time = engine.t0 + np.arange(steps + 1) * dt
    trace_ds = xr.Dataset(
        {name: ("step", trace[:, c], TRACE_ATTRS[name]) for c, name in enumerate(traces)},
        coords={"step_time": ("step", step_time, {"units": "s"})},
    )
    if isinstance(rec, TraceRecorder):
        return rec.finish_with(meta, trace_ds)
    return rec.finish(meta).merge(trace_ds)
