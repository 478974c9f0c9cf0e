"""The sweep's results: one Zarr store indexed by the swept parameters, written run by run.

Layout of ``OUT/results.zarr`` (readable with ``xarray.open_zarr``): dimensions
``sweep.dims`` (one per grid parameter, or ``sample`` for a random sweep, then
``replicate``); one variable per metric; ``done`` (bool), ``session`` (int, which invocation
of the sweep wrote the run, -1 = not yet), ``run_seconds`` (worker time of the run, s) and
``seed`` (the run's scenario seed). Every array is chunked one run per chunk, so a run's
write touches only its own chunk files, each written atomically by Zarr's local store, and
its ``done`` flag is written last: a run is either complete and flagged or absent. Not-done
runs read as NaN (floats), -1 (``n_groups``) or False (``split``).

Kept trajectories go to ``OUT/runs/run-<index>.nc`` (``biosteer.io.netcdf``) before the run
is flagged. Only the sweep's client writes, so no two processes touch one chunk.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np
import xarray as xr

from biosteer import __version__
from biosteer.config.errors import ConfigError
from biosteer.sweeps.metrics import METRICS
from biosteer.sweeps.spec import Sweep

STORE = "results.zarr"
RUNS = "runs"
_FILL: dict[type, Any] = {np.float64: np.nan, np.int64: -1, np.bool_: False}


def trajectory_path(out: Path, index: int) -> Path:
    """Where run ``index``'s full result is kept (``keep_trajectories = true``)."""
    return out / RUNS / f"run-{index:06d}.nc"


def _coord_array(values: tuple[Any, ...]) -> np.ndarray:
    if all(isinstance(v, str) for v in values):
        return np.array(values, dtype=object)
    return np.asarray(values)


def template(sweep: Sweep) -> xr.Dataset:
    """The empty store: every run not done, with the sweep's coordinates and attributes."""
    shape, dims = sweep.shape, sweep.dims
    data: dict[str, Any] = {}
    for name in sweep.metrics.selected:
        metric = METRICS[name]
        data[name] = (dims, np.full(shape, _FILL[metric.dtype], dtype=metric.dtype),
                      metric.attrs)
    data["done"] = (dims, np.zeros(shape, dtype=bool), {"long_name": "run finished"})
    data["session"] = (dims, np.full(shape, -1, dtype=np.int64),
                       {"long_name": "invocation of the sweep that wrote the run, -1 = none"})
    data["run_seconds"] = (dims, np.full(shape, np.nan),
                           {"units": "s", "long_name": "wall time of the run on its worker"})
    seeds = np.array([sc.seed for sc in sweep.scenarios], dtype=np.int64).reshape(shape)
    data["seed"] = (dims, seeds, {"long_name": "scenario seed of the run"})
    coords: dict[str, Any] = {"replicate": np.arange(sweep.replicates)}
    for p in sweep.parameters:
        coord_attrs = {"key": p.key, "units": p.units}
        if sweep.sample == "grid":
            coords[p.name] = (p.name, _coord_array(p.coords), coord_attrs)
        else:
            coords[p.name] = ("sample", _coord_array(p.coords), coord_attrs)
    if sweep.sample == "random":
        coords["sample"] = np.arange(sweep.shape[0])
    attrs: dict[str, Any] = {
        "sweep_name": sweep.name,
        "sweep": sweep.text,
        "sweep_fingerprint": sweep.fingerprint(),
        "sample": sweep.sample,
        "parameter_keys": [p.key for p in sweep.parameters],
        "align_threshold": sweep.metrics.align_threshold,
        "align_on": sweep.metrics.align_on,
        "biosteer_version": __version__,
        "sessions": 0,
    }
    return xr.Dataset(data, coords=coords, attrs=attrs)


class SweepStore:
    """The results of one sweep in ``out`` (created on first use, resumed afterwards).

    Opening it starts a new *session*: the runs written through this object are stamped with
    its number. Use one ``SweepStore`` per invocation, in the one process that writes.
    """

    def __init__(self, sweep: Sweep, out: str | os.PathLike[str]) -> None:
        import zarr

        self.sweep = sweep
        self.out = Path(out)
        self.path = self.out / STORE
        if not self.path.exists():
            self._create()
        self._root: Any = cast(Any, zarr.open_group(str(self.path), mode="r+"))
        found = self._root.attrs.get("sweep_fingerprint")
        if found != sweep.fingerprint():
            raise ConfigError(
                f"--out: {self.path} holds the results of another sweep "
                f"({self._root.attrs.get('sweep_name')!r}, other runs or metrics); "
                f"choose another output folder or remove it"
            )
        self.session = int(self._root.attrs.get("sessions") or 0)
        self._root.attrs["sessions"] = self.session + 1
        self._done = np.asarray(self._root["done"][...], dtype=bool).reshape(-1)

    def _create(self) -> None:
        """Write the template under a temporary name and rename it: a store that exists is
        complete."""
        self.out.mkdir(parents=True, exist_ok=True)
        tmp = self.out / f".{STORE}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        ds = template(self.sweep)
        chunks = (1,) * len(self.sweep.dims)
        encoding = {name: {"chunks": chunks} for name in ds.data_vars}
        ds.to_zarr(str(tmp), mode="w", encoding=encoding, consolidated=False)
        os.replace(tmp, self.path)

    @property
    def n_done(self) -> int:
        return int(self._done.sum())

    def pending(self) -> list[int]:
        """Flat indices of the runs not yet done, in order."""
        return [int(i) for i in np.nonzero(~self._done)[0]]

    def is_done(self, index: int) -> bool:
        return bool(self._done[index])

    def write(self, index: int, metrics: Mapping[str, Any], seconds: float,
              trajectory: xr.Dataset | None = None) -> None:
        """Record run ``index``: its trajectory file, its metrics, then its ``done`` flag.

        Raises
        ------
        ValueError if the run is already done (a run is written exactly once) or the metrics
        are not the sweep's.
        """
        from biosteer.io.netcdf import save_result

        if self._done[index]:
            raise ValueError(f"run {index}: already written")
        if set(metrics) != set(self.sweep.metrics.selected):
            raise ValueError(f"run {index}: metrics {sorted(metrics)} are not the sweep's")
        where = self.sweep.run(index).position
        if trajectory is not None:
            save_result(trajectory, trajectory_path(self.out, index))
        for name, value in metrics.items():
            self._root[name][where] = value
        self._root["run_seconds"][where] = seconds
        self._root["session"][where] = self.session
        self._root["done"][where] = True
        self._done[index] = True


def open_results(out: str | os.PathLike[str]) -> xr.Dataset:
    """The sweep results in ``out`` (the folder given to ``biosteer sweep --out``), loaded."""
    path = Path(out) / STORE
    if not path.exists():
        raise FileNotFoundError(f"{path}: no sweep results here")
    with xr.open_zarr(str(path), consolidated=False) as handle:
        return handle.load()
