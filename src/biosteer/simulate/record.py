"""Recording a run: every m-th step into labelled arrays."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from biosteer.geometry.state import AgentState
from biosteer.laws.base import Controls, polarization, turn_rate

AXES = ("x", "y", "z")

STANDARD_ATTRS: dict[str, dict[str, str]] = {
    "position": {"units": "m", "long_name": "position r_i, world frame"},
    "tangent": {"units": "1", "long_name": "unit heading x_i"},
    "normal": {"units": "1", "long_name": "frame vector y_i"},
    "binormal": {"units": "1", "long_name": "frame vector z_i"},
    "speed": {"units": "m/s", "long_name": "speed nu_i"},
    "curvature": {"units": "1/m", "long_name": "natural curvature u_i"},
    "torsion_control": {"units": "1/m", "long_name": "natural curvature v_i"},
    "turn_rate": {"units": "rad/s", "long_name": "turning rate (nu u in 2D, nu |(u, v)| in 3D)"},
    "polarization": {"units": "1", "long_name": "|mean_i x_i|"},
}


class Recorder(Protocol):
    """Where a simulation writes its recorded steps."""

    def record(self, slot: int, state: AgentState, controls: Controls) -> None: ...

    def finish(self, attrs: Mapping[str, Any]) -> xr.Dataset: ...


class MemoryRecorder:
    """Keeps ``n_records`` snapshots in preallocated arrays and builds a Dataset at the end.

    ``n_records=None`` records open-ended runs (a robot run until stopped): the arrays start
    small and double when full, and ``finish`` returns only the slots written.
    """

    def __init__(self, n_records: int | None) -> None:
        self.growable = n_records is None
        self.n_records = 256 if n_records is None else n_records
        self._arrays: dict[str, NDArray[Any]] = {}
        self._dims: dict[str, tuple[str, ...]] = {}
        self._attrs: dict[str, Mapping[str, str]] = {}
        self._time = np.empty(self.n_records)
        self._dim: int | None = None
        self._written = 0

    def _put(self, name: str, dims: tuple[str, ...], slot: int, value: Any,
             attrs: Mapping[str, str]) -> None:
        value = np.asarray(value)
        if name not in self._arrays:
            self._arrays[name] = np.empty((self.n_records, *value.shape), dtype=value.dtype)
            self._dims[name] = ("time", *dims)
            self._attrs[name] = attrs
        self._arrays[name][slot] = value

    def _grow(self, slot: int) -> None:
        size = self.n_records
        while size <= slot:
            size *= 2
        self._time = np.resize(self._time, size)
        for name, arr in self._arrays.items():
            grown = np.empty((size, *arr.shape[1:]), dtype=arr.dtype)
            grown[: self.n_records] = arr
            self._arrays[name] = grown
        self.n_records = size

    def record(self, slot: int, state: AgentState, controls: Controls) -> None:
        if slot >= self.n_records and self.growable:
            self._grow(slot)
        self._written = max(self._written, slot + 1)
        self._time[slot] = state.time
        d = state.dim
        self._dim = d
        a = STANDARD_ATTRS
        self._put("position", ("agent", "axis"), slot, state.position, a["position"])
        self._put("tangent", ("agent", "axis"), slot, state.frame[:, 0], a["tangent"])
        self._put("normal", ("agent", "axis"), slot, state.frame[:, 1], a["normal"])
        if d == 3:
            self._put("binormal", ("agent", "axis"), slot, state.frame[:, 2], a["binormal"])
        self._put("speed", ("agent",), slot, state.speed, a["speed"])
        self._put("curvature", ("agent",), slot, controls.curvature[:, 0], a["curvature"])
        if d == 3:
            self._put("torsion_control", ("agent",), slot, controls.curvature[:, 1],
                      a["torsion_control"])
        self._put("turn_rate", ("agent",), slot, turn_rate(state.speed, controls.curvature),
                  a["turn_rate"])
        self._put("polarization", (), slot, polarization(state.frame[:, 0]), a["polarization"])
        for name, diag in controls.diagnostics.items():
            self._put(name, diag.dims, slot, diag.values, diag.attrs)

    def finish(self, attrs: Mapping[str, Any]) -> xr.Dataset:
        if self._dim is None:
            raise RuntimeError("nothing was recorded")
        used = self._written if self.growable else self.n_records
        data_vars = {
            name: xr.Variable(self._dims[name], arr[:used], dict(self._attrs[name]))
            for name, arr in self._arrays.items()
        }
        n = self._arrays["position"].shape[1]
        coords = {
            "time": ("time", self._time[:used], {"units": "s"}),
            "agent": ("agent", np.arange(n)),
            "axis": ("axis", list(AXES[: self._dim])),
        }
        return xr.Dataset(data_vars, coords=coords, attrs=dict(attrs))
