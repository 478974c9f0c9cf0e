"""Comparing a recorded MMC run ("experiment") with its ideal, and measuring coverage.

- ``position_error``: ``e_i^k = |r_i,expt^k - r_i,ideal^k|`` (paper section 5.2).
- ``energy_percent_error`` and ``cumulative_average``: the percentage error of E and its
  running mean (the paper's finding: with dissipation the running mean goes to ~0 %).
- ``curvature_comparison``: curvature over time, run and ideal side by side.
- ``coverage``: an occupancy grid at a stated cell size; the area covered over time, also as
  a fraction of the annulus the orbit fills.

All functions take and return xarray objects with a ``time`` dimension and are pure.

Runs recorded by the control loop (test-bed, robot logs) carry ``pose_valid`` (time, agent):
False where no fresh motion-capture pose arrived and the loop held the last one. Those ticks
are not measurements: the error of that agent and the E error of that tick are NaN, left out of
the running mean and the summary (a held pose would show as a spike).
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from biosteer.laws.mmc import energy_from_lambda

FloatArray = NDArray[np.float64]

__all__ = [
    "comparison_summary",
    "coverage",
    "cumulative_average",
    "curvature_comparison",
    "energy_percent_error",
    "fresh_poses",
    "position_error",
    "run_energy",
]


def _check_aligned(run: xr.Dataset, ideal: xr.Dataset) -> None:
    t_run, t_ideal = run["time"].values, ideal["time"].values
    if t_run.shape != t_ideal.shape or not np.allclose(t_run, t_ideal, rtol=0, atol=1e-9):
        raise ValueError("time: the run and the ideal must be sampled at the same times "
                         "(build the ideal with ideal_for(run))")
    if run.sizes.get("agent") != 2 or ideal.sizes.get("agent") != 2:
        raise ValueError("agent: MMC compares exactly two agents")


def fresh_poses(run: xr.Dataset) -> NDArray[np.bool_]:
    """(time, agent) bool: True where the run's pose is a measurement (``pose_valid``; all True
    for simulations, which have no such variable)."""
    shape = run["position"].shape[:2]
    if "pose_valid" not in run:
        return np.ones(shape, dtype=bool)
    return np.asarray(run["pose_valid"].values, dtype=bool).reshape(shape)


def position_error(run: xr.Dataset, ideal: xr.Dataset) -> xr.DataArray:
    """``e_i^k = |r_i,run^k - r_i,ideal^k|``, (time, agent) m; NaN where the pose was held."""
    _check_aligned(run, ideal)
    diff = run["position"].values - ideal["position"].values
    err = np.linalg.norm(diff, axis=-1)
    err[~fresh_poses(run)] = np.nan
    return xr.DataArray(
        err, dims=("time", "agent"),
        coords={"time": run["time"].values, "agent": run["agent"].values},
        name="position_error", attrs={"units": "m", "long_name": "e_i = |r_i,run - r_i,ideal|"},
    )


def run_energy(run: xr.Dataset, mu: float) -> xr.DataArray:
    """E along a run (time,) m^4 s^-2: its ``energy`` variable, or computed from positions and
    velocities (``rho^2 lambda^2 exp(-2 mu rho)``) for runs recorded without it."""
    if "energy" in run:
        return run["energy"]
    from biosteer.laws.mmc import shape_variables

    velocity = run["speed"].values[..., None] * run["tangent"].values
    sv = shape_variables(run["position"].values, velocity)
    return xr.DataArray(energy_from_lambda(sv.rho, sv.lambda_, mu), dims=("time",),
                        coords={"time": run["time"].values}, name="energy",
                        attrs={"units": "m^4 s^-2"})


def energy_percent_error(run: xr.Dataset, ideal: xr.Dataset) -> xr.DataArray:
    """Signed percentage error of E, ``100 (E_run - E_ideal) / E_ideal``, (time,) %; NaN at
    ticks where either pose was held.

    Raises ``ValueError`` where ``E_ideal = 0`` (``gamma = +-delta`` or ``delta = 0``: the
    edge of the domain, where a relative error is undefined).
    """
    _check_aligned(run, ideal)
    e_ideal = ideal["energy"].values
    if np.any(e_ideal <= 0):
        raise ValueError("energy: the ideal E is 0 (gamma = +-delta or delta = 0); a "
                         "percentage error is undefined there")
    e_run = run_energy(run, float(ideal.attrs["mu"])).values
    pct = 100.0 * (e_run - e_ideal) / e_ideal
    pct[~fresh_poses(run).all(axis=1)] = np.nan
    return xr.DataArray(pct, dims=("time",),
                        coords={"time": run["time"].values}, name="energy_percent_error",
                        attrs={"units": "%", "long_name": "100 (E - E_ideal) / E_ideal"})


def cumulative_average(values: xr.DataArray) -> xr.DataArray:
    """Running mean along ``time``: ``c_k = (1 / (k + 1)) sum_{j <= k} v_j``, over the
    samples that are not NaN (NaN until the first one)."""
    axis = values.get_axis_num("time")
    data = np.asarray(values.values, dtype=np.float64)
    known = ~np.isnan(data)
    count = np.cumsum(known, axis=axis)
    total = np.cumsum(np.where(known, data, 0.0), axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return values.copy(data=out).rename(f"{values.name or 'value'}_cumulative_average")


def curvature_comparison(run: xr.Dataset, ideal: xr.Dataset) -> xr.Dataset:
    """Curvature over time (time, agent) 1/m: ``run``, ``ideal`` and ``difference``."""
    _check_aligned(run, ideal)
    c_run = run["curvature"].values
    c_ideal = ideal["curvature"].values
    dims = ("time", "agent")
    coords = {"time": run["time"].values, "agent": run["agent"].values}
    unit = {"units": "1/m"}
    return xr.Dataset({"run": (dims, c_run, unit), "ideal": (dims, c_ideal, unit),
                       "difference": (dims, c_run - c_ideal, unit)}, coords=coords)


def comparison_summary(run: xr.Dataset, ideal: xr.Dataset) -> dict[str, float]:
    """The CLI's table: max error per agent (m), mean |% error of E|, final running mean (%),
    and the share of ticks with both poses fresh (the ones measured)."""
    err = position_error(run, ideal).values
    pct = energy_percent_error(run, ideal)
    return {
        "max_error_agent_0": float(np.nanmax(err[:, 0])),
        "max_error_agent_1": float(np.nanmax(err[:, 1])),
        "mean_abs_energy_percent_error": float(np.nanmean(np.abs(pct.values))),
        "final_cumulative_energy_percent_error": float(cumulative_average(pct).values[-1]),
        "measured_ticks": float(np.mean(~np.isnan(pct.values))),
    }


def _densify(position: FloatArray, spacing: float) -> tuple[FloatArray, FloatArray]:
    """Points along each agent's polyline no farther apart than ``spacing``.

    position : (T, n, 2). Returns points (P, n, 2) and the time index (P,) (as a float, the
    fractional record index) of each.
    """
    seg = np.linalg.norm(np.diff(position, axis=0), axis=-1)  # (T - 1, n)
    k = max(1, math.ceil(float(seg.max(initial=0.0)) / spacing))
    frac = np.arange(k) / k  # (k,)
    start, step = position[:-1], np.diff(position, axis=0)
    pts = start[:, None] + frac[None, :, None, None] * step[:, None]  # (T-1, k, n, 2)
    pts = np.concatenate([pts.reshape(-1, *position.shape[1:]), position[-1:]], axis=0)
    index = np.concatenate([(np.arange(position.shape[0] - 1)[:, None] + frac).ravel(),
                            [position.shape[0] - 1.0]])
    return pts, index


def coverage(
    run: xr.Dataset,
    cell_size: float = 0.1,
    center: tuple[float, float] | None = None,
) -> xr.Dataset:
    """Area swept by the agents over time, on an occupancy grid.

    Parameters
    ----------
    run : a result with ``position (time, agent, axis)``, planar.
    cell_size : float, m, side of a square grid cell (default 0.1 m, a quarter of a robot).
    center : (2,) m, centre of the annulus; default: the centre of the bounding box of every
        recorded position (for an orbit that has filled its annulus, its centre).

    Returns
    -------
    xarray.Dataset with ``covered_area (time)`` m^2 (cells visited by any agent so far times
    ``cell_size^2``), ``annulus_fraction (time)`` (visited cells whose centres lie in the
    annulus, over all such cells), ``first_visit (y_cell, x_cell)`` s (``inf`` if never
    visited); attrs ``cell_size``, ``center_x``, ``center_y``, ``inner_radius``,
    ``outer_radius`` (m, the extreme distances of the recorded positions from the centre).
    Paths between records are sampled every ``cell_size / 4``, so no visited cell is skipped.
    """
    if not (math.isfinite(cell_size) and cell_size > 0):
        raise ValueError(f"cell_size: must be > 0 (m), got {cell_size!r}")
    if run.sizes.get("axis") != 2:
        raise ValueError("run: coverage is planar; this result is not 2D")
    position = run["position"].values
    times = run["time"].values
    flat = position.reshape(-1, 2)
    lo, hi = flat.min(axis=0), flat.max(axis=0)
    c = 0.5 * (lo + hi) if center is None else np.asarray(center, dtype=np.float64)
    dist = np.linalg.norm(flat - c, axis=1)
    r_in, r_out = float(dist.min()), float(dist.max())
    pts, index = _densify(position, cell_size / 4.0)
    n_cells = math.ceil(r_out / cell_size) + 1
    origin = c - n_cells * cell_size
    size = 2 * n_cells
    cells = np.floor((pts - origin) / cell_size).astype(np.int64)
    cells = np.clip(cells, 0, size - 1)
    flat_id = (cells[..., 1] * size + cells[..., 0]).reshape(-1)
    point_index = np.repeat(index, pts.shape[1])
    first = np.full(size * size, np.inf)
    np.minimum.at(first, flat_id, point_index)
    record = np.ceil(first - 1e-9)  # the first record at or after the visit
    offsets = cell_size * (np.arange(size) + 0.5)
    x_centres, y_centres = origin[0] + offsets, origin[1] + offsets
    cx, cy = np.meshgrid(x_centres, y_centres)
    radius = np.hypot(cx - c[0], cy - c[1]).ravel()
    in_annulus = (radius >= r_in) & (radius <= r_out)
    visited = np.isfinite(record)
    by_record = np.zeros(times.size, dtype=np.int64)
    np.add.at(by_record, record[visited].astype(np.int64), 1)
    area = np.cumsum(by_record) * cell_size**2
    in_ann = np.zeros(times.size, dtype=np.int64)
    np.add.at(in_ann, record[visited & in_annulus].astype(np.int64), 1)
    n_annulus = max(int(in_annulus.sum()), 1)
    first_time = np.full(size * size, np.inf)
    first_time[visited] = times[record[visited].astype(np.int64)]
    return xr.Dataset(
        {
            "covered_area": ("time", area, {"units": "m^2", "long_name": "area visited so far"}),
            "annulus_fraction": ("time", np.cumsum(in_ann) / n_annulus,
                                 {"units": "1", "long_name": "fraction of the annulus visited"}),
            "first_visit": (("y_cell", "x_cell"), first_time.reshape(size, size),
                            {"units": "s", "long_name": "time of the first visit (inf: never)"}),
        },
        coords={"time": times, "x_cell": x_centres, "y_cell": y_centres},
        attrs={"cell_size": float(cell_size), "center_x": float(c[0]), "center_y": float(c[1]),
               "inner_radius": r_in, "outer_radius": r_out,
               "annulus_area": math.pi * (r_out**2 - r_in**2)},
    )
