"""A fast TVA engine for large flocks (10^4 ... 10^6 agents), compiled with numba.

One step is a grid K-nearest-neighbour search warm-started from the last step's neighbours
(``biosteer.neighbours.grid``), the TVA law with Algorithm 1's K + 1 fallback
(``biosteer.laws.tva``) and the exact zero-order-hold step (``biosteer.geometry.exact_step``),
fused in parallel kernels. The state is kept in cell order (agents near in space are near in
memory) and re-sorted every ``resort_every`` steps. Results agree with
``simulate(make_tva(params), ...)`` to round-off; the record has the same variables, plus the
per-step traces ``flock_contrast_per_step``, ``polarization_per_step`` and
``fallbacks_per_step`` on the ``step`` dimension (kept even when snapshots are decimated).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from biosteer import __version__
from biosteer.geometry.state import AgentState
from biosteer.laws.base import Controls, Diagnostic
from biosteer.laws.tva import TVAParams
from biosteer.neighbours.graph import communication_groups
from biosteer.neighbours.grid import CELL_SCALE, adaptive_grid
from biosteer.neighbours.knn import check_k, knn
from biosteer.simulate.engine import ProgressFn
from biosteer.simulate.record import MemoryRecorder, Recorder
from biosteer.simulate.speed import SpeedFn, as_speed_fn

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class LargeTVA:
    """The state of a large TVA flock and its step (kept in cell order internally).

    Parameters
    ----------
    initial : AgentState, 2D or 3D.
    params : TVAParams (``k_schedule`` honoured).
    dt : float, s, control period.
    speed : None (keep ``initial.speed``) or anything ``simulate`` accepts, m/s.
    resort_every : int, steps between re-sorts of the state into cell order.
    cell_scale : float, grid cell side over the mean K-th neighbour distance.
    """

    def __init__(self, initial: AgentState, params: TVAParams, dt: float, speed: object = None,
                 *, resort_every: int = 16, cell_scale: float = CELL_SCALE) -> None:
        if not dt > 0:
            raise ValueError(f"dt: must be > 0, got {dt}")
        if resort_every < 1:
            raise ValueError(f"resort_every: must be >= 1, got {resort_every}")
        n = initial.n
        check_k(params.k_max, n, "k_schedule" if params.k_max != params.k else "k")
        self.params, self.dt, self.cell_scale = params, float(dt), float(cell_scale)
        self.resort_every = int(resort_every)
        self.n, self.dim = n, initial.dim
        self._speed_fn: SpeedFn | None = None if speed is None else as_speed_fn(speed, n, dt)
        self.t0 = float(initial.time)
        self.steps_done = 0
        self.position = np.ascontiguousarray(initial.position, dtype=np.float64).copy()
        self.frame = np.ascontiguousarray(initial.frame, dtype=np.float64).copy()
        self.ids = np.arange(n, dtype=np.int64)
        self.speed = np.ascontiguousarray(initial.speed, dtype=np.float64).copy()
        self.speed = self._speed_at(self.time)
        self.curvature = np.zeros((n, self.dim - 1))
        self.nbr = np.empty((0, params.k), dtype=np.int64)
        self._kth_mean: float | None = None
        self._arange = np.arange(n, dtype=np.int64)
        self.k = params.k_at(self.time)
        self._diag: dict[str, Any] = {}

    @property
    def time(self) -> float:
        """Time of the current state, s (``t0 + steps_done * dt``, as ``simulate`` counts)."""
        return self.t0 + self.steps_done * self.dt

    def _speed_at(self, t: float) -> FloatArray:
        if self._speed_fn is None:
            return self.speed
        return np.ascontiguousarray(np.asarray(self._speed_fn(t), dtype=float)[self.ids])

    def _resort(self, order: IntArray) -> None:
        """Permute the state so that slot ``s`` holds what slot ``order[s]`` held."""
        self.position = self.position[order]
        self.frame = self.frame[order]
        self.speed = self.speed[order]
        self.ids = self.ids[order]
        if self.nbr.shape[0] == self.n:
            inverse = np.empty(self.n, dtype=np.int64)
            inverse[order] = self._arange
            self.nbr = inverse[self.nbr[order]]

    def compute_controls(self, keep: bool = False) -> dict[str, float]:
        """Neighbours and TVA controls of the current state (sets ``curvature``).

        Returns the step's flock summaries: ``flock_contrast``, ``polarization``,
        ``fallbacks`` (count) and ``kth_mean`` (m). With ``keep`` the per-agent diagnostics
        are kept for ``snapshot``.
        """
        from biosteer.neighbours import grid_kernels as gk
        from biosteer.simulate import large_kernels as lk

        n, d = self.n, self.dim
        k = self.params.k_at(self.time)
        check_k(k, n)
        if k != self.k or self.nbr.shape[1] != k:
            self.k = k
            self.nbr = np.empty((0, k), dtype=np.int64)
        grid = adaptive_grid(self.position, k, self._kth_mean, cell_scale=self.cell_scale)
        spec, cell_start, cell_items = grid.spec, grid.cell_start, grid.cell_items
        if self.steps_done % self.resort_every == 0:
            self._resort(cell_items)
            cell_items = self._arange
        warm = self.nbr
        if warm.shape[0] != n:
            self.nbr = np.empty((n, k), dtype=np.int64)
        given_extra = np.empty(0, dtype=np.int64)
        kth_mean = 0.0
        if grid.crowded:
            given_extra, kth_mean = self._kd_tree_neighbours(k)
        size = n if keep else 0
        theta = np.empty(size)
        fallback = np.empty(size, dtype=np.bool_)
        defined = np.empty(size, dtype=np.bool_)
        extra = np.empty(size, dtype=np.int64)
        sums = lk.tva_controls(
            self.position, self.frame, self.speed, self.ids, self.nbr, warm, k,
            float(self.params.mu), float(self.params.fallback_tol), cell_start, cell_items,
            spec.origin, spec.dims, spec.inv_h, spec.margin, given_extra, self.curvature, keep,
            theta, fallback, defined, extra, gk.n_chunks(n),
        ).sum(axis=0)
        self._kth_mean = kth_mean if grid.crowded else float(sums[1]) / n
        summary = {
            "flock_contrast": float(sums[0]),
            "polarization": float(np.linalg.norm(sums[3:3 + d] / n)),
            "fallbacks": float(sums[2]),
            "kth_mean": self._kth_mean,
        }
        if keep:
            self._diag = {"theta": theta, "fallback": fallback, "defined": defined,
                          "extra": extra, "summary": summary}
        return summary

    def _kd_tree_neighbours(self, k: int) -> tuple[IntArray, float]:
        """Fill ``nbr`` from the reference KD-tree search (crowded flocks); returns the slots
        of the (K+1)-th neighbours (-1 when n - 1 == K) and the mean K-th distance."""
        n, ids = self.n, self.ids
        position = np.empty_like(self.position)
        position[ids] = self.position
        index, distance = knn(position, min(k + 1, n - 1))
        slot_of = np.empty(n, dtype=np.int64)
        slot_of[ids] = self._arange
        slots = slot_of[index[ids]]
        self.nbr[:] = slots[:, :k]
        extra = (np.ascontiguousarray(slots[:, k]) if slots.shape[1] > k
                 else np.full(n, -1, dtype=np.int64))
        return extra, float(distance[:, k - 1].mean())

    def advance(self) -> None:
        """Apply the current controls over one step of ``dt`` (exact step, in place)."""
        from biosteer.simulate import large_kernels as lk

        lk.exact_step_inplace(self.position, self.frame, self.speed, self.curvature, self.dt)
        self.steps_done += 1
        self.speed = self._speed_at(self.time)

    def step(self) -> dict[str, float]:
        """``compute_controls`` then ``advance``; returns the summaries of the old state."""
        summary = self.compute_controls()
        self.advance()
        return summary

    def snapshot(self, groups: bool = True) -> tuple[AgentState, Controls]:
        """The current state and controls in agent order, with ``tva_step_controls``'s
        diagnostics (needs ``compute_controls(keep=True)`` on this state first)."""
        if not self._diag:
            raise RuntimeError("snapshot: call compute_controls(keep=True) first")
        n, k, ids = self.n, self.k, self.ids
        position = np.empty_like(self.position)
        position[ids] = self.position
        frame = np.empty_like(self.frame)
        frame[ids] = self.frame
        speed = np.empty(n)
        speed[ids] = self.speed
        curvature = np.empty_like(self.curvature)
        curvature[ids] = self.curvature
        dg = self._diag
        used = np.full((n, self.params.k_max + 1), -1, dtype=np.int64)
        used[ids, :k] = ids[self.nbr]
        rows = np.nonzero(dg["extra"] >= 0)[0]
        used[ids[rows], k] = ids[dg["extra"][rows]]

        def unsort(values: NDArray[Any]) -> NDArray[Any]:
            out = np.empty_like(values)
            out[ids] = values
            return out

        theta = unsort(dg["theta"])
        diagnostics = {
            "neighbours": Diagnostic(("agent", "k"), used,
                                     {"long_name": "neighbours used (N_i), -1 = none"}),
            "fallback": Diagnostic(("agent",), unsort(dg["fallback"]),
                                   {"long_name": "Algorithm 1 used the K+1 neighbourhood"}),
            "heading_defined": Diagnostic(("agent",), unsort(dg["defined"]),
                                          {"long_name": "x_N defined (non-zero mean velocity)"}),
            "contrast": Diagnostic(("agent",), theta, {"long_name": "Theta_i = 1 - x_i . x_N"}),
            "flock_contrast": Diagnostic((), float(theta.sum()),
                                         {"long_name": "Theta(t) = sum_i Theta_i"}),
            "k_used": Diagnostic((), k, {"long_name": "neighbourhood size K in force"}),
        }
        if groups:
            group = communication_groups(used)
            diagnostics["group"] = Diagnostic(
                ("agent",), group,
                {"long_name": "connected component of the symmetrised K-NN graph"})
            diagnostics["n_groups"] = Diagnostic((), int(group.max()) + 1,
                                                 {"long_name": "number of groups"})
        return AgentState(position, frame, speed, self.time), Controls(curvature, diagnostics)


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
    resort_every: int = 16,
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
    attrs : extra Dataset attributes. resort_every : int, see ``LargeTVA``.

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
    engine = LargeTVA(initial, params, dt, speed, resort_every=resort_every)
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
