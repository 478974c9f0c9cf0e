"""Streaming a long run of a large flock to a chunked Zarr store.

``ZarrRecorder`` implements ``biosteer.simulate.record.Recorder``: snapshots are gathered in
a bounded in-memory buffer (``buffer_bytes``) and appended to the store along ``time`` one
buffer at a time, so the history never has to fit in memory. Optional decimation keeps every
``agent_stride``-th agent (or the agents listed in ``agents``) and every ``time_stride``-th
snapshot. The store reads back with ``open_result_zarr`` (or ``xarray.open_zarr``) as a Dataset
with the variable names, dimensions and attributes of an in-memory result; the ``agent``
coordinate holds the indices of the agents kept. ``run_large_tva_to_zarr`` runs the large-flock
engine into such a store (a scenario does through ``biosteer.runs.run(..., engine="large",
store=...)``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from biosteer.config.errors import ConfigError
from biosteer.geometry.state import AgentState
from biosteer.laws.base import Controls, Diagnostic
from biosteer.laws.tva import TVAParams
from biosteer.simulate.record import MemoryRecorder

#: agents per chunk along the ``agent`` dimension
AGENT_CHUNK = 1 << 18
#: Zarr format 2: its fixed-width strings (the ``axis`` labels) and consolidated metadata
#: are settled, where format 3 still marks both as unstable
ZARR_FORMAT = 2


def _jsonable(value: Any) -> Any:
    """Attribute values as plain JSON types (numpy scalars and arrays converted)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    json.dumps(value)  # raises TypeError for anything else
    return value


def check_store(path: str | os.PathLike[str], name: str = "path") -> Path:
    """``path`` as the Zarr store a run may write, or ``ConfigError`` naming ``name``.

    A run's store is a folder named ``*.zarr`` (so that no one takes it for the NetCDF file a
    run without one writes, ``result.nc``), and writing it replaces that folder. So it must not
    exist yet, or be empty, or hold a run's store already (a ``position`` array: a finished
    run's, or one a crash cut short); never a file, another store (a sweep's results) or a
    folder of other files, which the run would delete (and a file only after the whole run).
    """
    store = Path(path)
    if store.suffix.lower() != ".zarr":
        raise ConfigError(f"{name}: a Zarr store is a folder named *.zarr "
                          f"(e.g. results/million.zarr), got {str(store)!r}")
    if store.exists() and not store.is_dir():
        raise ConfigError(f"{name}: {str(store)!r} is a file, not a Zarr store")
    if store.is_dir() and any(store.iterdir()):
        marked = (store / ".zgroup").is_file() or (store / "zarr.json").is_file()
        if not (marked and (store / "position").is_dir()):
            what = "a Zarr store but not a run's" if marked else "not a Zarr store"
            raise ConfigError(f"{name}: {str(store)!r} is a folder that is {what}; writing "
                              f"the store would delete what it holds: give a new path")
    return store


class ZarrRecorder:
    """Append snapshots of a run to the Zarr store ``path`` (replaced if it holds one; see
    ``check_store`` for what it refuses).

    Parameters
    ----------
    path : folder of the store.
    agent_stride : int, keep agents ``0, s, 2s, ...`` (ignored when ``agents`` is given).
    agents : (m,) int, optional, the agent indices to keep (increasing).
    time_stride : int, keep every ``time_stride``-th snapshot handed to ``record``.
    buffer_bytes : int, snapshots held in memory before they are appended to the store.
    """

    def __init__(self, path: str | os.PathLike[str], *, agent_stride: int = 1,
                 agents: NDArray[np.int64] | None = None, time_stride: int = 1,
                 buffer_bytes: int = 64 << 20) -> None:
        if agent_stride < 1:
            raise ValueError(f"agent_stride: must be >= 1, got {agent_stride}")
        if time_stride < 1:
            raise ValueError(f"time_stride: must be >= 1, got {time_stride}")
        if buffer_bytes < 1:
            raise ValueError(f"buffer_bytes: must be >= 1, got {buffer_bytes}")
        if agents is not None:
            agents = np.asarray(agents, dtype=np.int64)
            if agents.ndim != 1 or agents.size == 0 or np.any(np.diff(agents) <= 0):
                raise ValueError("agents: expected a non-empty, strictly increasing index list")
        self.path = check_store(path)
        self.agent_stride, self.time_stride = int(agent_stride), int(time_stride)
        self.buffer_bytes = int(buffer_bytes)
        self._agents = agents
        self._given: NDArray[np.int64] | None = None
        self._buffer: MemoryRecorder | None = None
        self._filled = 0
        self._calls = 0
        self._written = 0

    def _select(self, n: int) -> NDArray[np.int64]:
        if self._agents is None:
            return np.arange(0, n, self.agent_stride, dtype=np.int64)
        if self._agents[-1] >= n:
            raise ValueError(f"agents: index {self._agents[-1]} out of range for {n} agents")
        return self._agents

    def select_agents(self, n: int) -> NDArray[np.int64]:
        """The agents kept of a flock of ``n``. From this call on, ``record`` takes
        snapshots of those agents only (the caller restricts them: a flock of 10^8 agents is
        never unsorted whole)."""
        self._given = self._select(n)
        return self._given

    def record(self, slot: int, state: AgentState, controls: Controls) -> None:
        """Keep ``state`` and ``controls`` (decimated) for the store; ``slot`` is ignored
        beyond its order (snapshots are appended in the order they come)."""
        call = self._calls
        self._calls += 1
        if call % self.time_stride:
            return
        if self._given is not None:
            keep, sub_state, sub = self._given, state, controls
        else:
            keep = self._select(state.n)
            sub_state = AgentState(state.position[keep], state.frame[keep], state.speed[keep],
                                   state.time)
            diagnostics = {
                name: Diagnostic(diag.dims, _take_agents(diag, keep), diag.attrs)
                for name, diag in controls.diagnostics.items()
            }
            sub = Controls(controls.curvature[keep], diagnostics)
        if self._buffer is None:
            d = state.dim
            per_record = keep.size * 8 * (3 * d * d + 8 + 2 * d)
            self._capacity = int(min(max(self.buffer_bytes // max(per_record, 1), 1), 4096))
            self._buffer = MemoryRecorder(self._capacity)
        self._buffer.record(self._filled, sub_state, sub)
        self._filled += 1
        self._keep = keep
        if self._filled == self._capacity:
            self._flush()

    def _flush(self) -> None:
        if self._buffer is None or self._filled == 0:
            return
        chunk = self._buffer.finish({}).isel(time=slice(0, self._filled))
        chunk = chunk.assign_coords(agent=("agent", self._keep))
        if self._written == 0:
            encoding = {}
            for name, var in chunk.data_vars.items():
                sizes = [self._capacity if dim == "time" else
                         min(AGENT_CHUNK, var.sizes[dim]) if dim == "agent" else var.sizes[dim]
                         for dim in var.dims]
                encoding[name] = {"chunks": tuple(sizes)}
            chunk.to_zarr(self.path, mode="w", encoding=encoding, consolidated=False,
                          zarr_format=ZARR_FORMAT)
        else:
            chunk.to_zarr(self.path, append_dim="time", consolidated=False,
                          zarr_format=ZARR_FORMAT)
        self._written += self._filled
        self._filled = 0

    def finish(self, attrs: Mapping[str, Any]) -> xr.Dataset:
        """Flush and add ``attrs``; return the store opened lazily."""
        return self.finish_with(attrs, None)

    def finish_with(self, attrs: Mapping[str, Any], extra: xr.Dataset | None) -> xr.Dataset:
        """Flush, add ``extra`` variables (e.g. per-step traces) and ``attrs``; return the
        store opened lazily."""
        import zarr

        self._flush()
        if self._written == 0:
            raise RuntimeError("nothing was recorded")
        if extra is not None:
            extra.to_zarr(self.path, mode="a", consolidated=False, zarr_format=ZARR_FORMAT)
        group = zarr.open_group(str(self.path), mode="r+")
        group.attrs.update(_jsonable(dict(attrs)))
        zarr.consolidate_metadata(str(self.path))
        return open_result_zarr(self.path)


def _take_agents(diag: Diagnostic, keep: NDArray[np.int64]) -> Any:
    """The values of ``diag`` restricted to the agents ``keep`` (every ``agent`` axis)."""
    values = diag.values
    if "agent" not in diag.dims:
        return values
    arr = np.asarray(values)
    for axis, dim in enumerate(diag.dims):
        if dim == "agent":
            arr = np.take(arr, keep, axis=axis)
    return arr


def open_result_zarr(path: str | os.PathLike[str]) -> xr.Dataset:
    """A result store written by ``ZarrRecorder``, opened lazily (arrays load on access)."""
    return xr.open_zarr(str(path), consolidated=True)


def run_large_tva_to_zarr(
    initial: AgentState, params: TVAParams, store: str | os.PathLike[str], *, dt: float,
    steps: int, decimate: int = 1, time_stride: int = 1, **options: Any,
) -> xr.Dataset:
    """``biosteer.simulate.large.run_large_tva`` streaming its snapshots to the Zarr store
    ``store``: every ``decimate``-th agent, every ``time_stride``-th snapshot (the per-step
    traces are kept whole). ``options``: the other keywords of ``run_large_tva``."""
    from biosteer.simulate.large import run_large_tva

    rec = ZarrRecorder(store, agent_stride=decimate, time_stride=time_stride)
    return run_large_tva(initial, params, dt=dt, steps=steps, recorder=rec, **options)
