"""Figures of a sweep: the probability of splitting over two parameters (a phase diagram) and
the time to align against one parameter.

All functions take the results Dataset of ``biosteer.sweeps.store.open_results`` and use only
runs flagged ``done``. Parameters are named by their dotted keys (``"law.k"``); every swept
parameter not on an axis is pooled with the replicates.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr

from biosteer.viz.style import agent_colours, pyplot


def parameter_keys(ds: xr.Dataset) -> list[str]:
    """The swept parameters' dotted keys, in store order."""
    return [str(k) for k in ds.attrs["parameter_keys"]]


def _column(key: str) -> str:
    return key.replace(".", "_")


def _label(ds: xr.Dataset, key: str) -> str:
    units = ds[_column(key)].attrs.get("units", "")
    return f"{key} [{units}]" if units else key


def _log_axes(ds: xr.Dataset, ax: Any, x: str, y: str | None = None) -> None:
    """Log axes for parameters drawn log-uniformly."""
    if ds[_column(x)].attrs.get("scale") == "log":
        ax.set_xscale("log")
    if y is not None and ds[_column(y)].attrs.get("scale") == "log":
        ax.set_yscale("log")


def run_table(ds: xr.Dataset, metric: str) -> pd.DataFrame:
    """One row per finished run: a column per swept parameter (named like the store's
    coordinates, ``law_k``) and the column ``metric``."""
    if metric not in ds:
        raise KeyError(f"{metric}: not among the sweep's metrics")
    names = [_column(k) for k in parameter_keys(ds)]
    frame = ds[[metric, "done"]].to_dataframe().reset_index()
    frame = frame[frame["done"].astype(bool)]
    return frame[[*names, metric]]


def _check_axes(ds: xr.Dataset, *keys: str | None) -> None:
    known = parameter_keys(ds)
    for key in keys:
        if key is not None and key not in known:
            raise ValueError(f"{key}: not a swept parameter; choose from {', '.join(known)}")


def plot_split_probability(ds: xr.Dataset, x: str, y: str | None = None, ax: Any = None
                           ) -> Any:
    """P(more than one group at the end) over ``x`` (and ``y``): a heatmap for grid sweeps,
    coloured points for random ones, a line when ``y`` is None. Returns the Axes."""
    _check_axes(ds, x, y)
    plt = pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4.5))
    frame = run_table(ds, "split")
    frame["split"] = frame["split"].astype(float)
    cx = _column(x)
    if y is None:
        grouped = frame.groupby(cx)["split"].agg(["mean", "count"])
        ax.plot(grouped.index.to_numpy(), grouped["mean"].to_numpy(), "o-")
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel("P(split)")
    elif ds.attrs.get("sample") == "grid":
        cy = _column(y)
        table = frame.pivot_table(index=cy, columns=cx, values="split", aggfunc="mean")
        count = frame.pivot_table(index=cy, columns=cx, values="split", aggfunc="count")
        mesh = ax.imshow(table.to_numpy(), origin="lower", aspect="auto", vmin=0.0, vmax=1.0,
                         cmap="viridis")
        ax.set_xticks(range(table.shape[1]), [f"{v:g}" if isinstance(v, float) else str(v)
                                              for v in table.columns])
        ax.set_yticks(range(table.shape[0]), [f"{v:g}" if isinstance(v, float) else str(v)
                                              for v in table.index])
        for (i, j), value in np.ndenumerate(table.to_numpy()):
            if np.isfinite(value):
                ax.text(j, i, f"{value:.2f}\n({int(count.to_numpy()[i, j])})", ha="center",
                        va="center", fontsize=7, color="w" if value < 0.6 else "k")
        plt.colorbar(mesh, ax=ax, label="P(split)")
        ax.set_ylabel(_label(ds, y))
    else:
        cy = _column(y)
        points = ds["split"].where(ds["done"]).mean("replicate")
        mesh = ax.scatter(ds[cx].values, ds[cy].values, c=points.values, vmin=0.0, vmax=1.0,
                          cmap="viridis")
        plt.colorbar(mesh, ax=ax, label="P(split)")
        ax.set_ylabel(_label(ds, y))
    if ds.attrs.get("sample") == "random":
        _log_axes(ds, ax, x, y)
    ax.set_xlabel(_label(ds, x))
    ax.set_title(f"{ds.attrs.get('sweep_name', 'sweep')}: probability of splitting "
                 f"({len(frame)} runs)")
    return ax


def _grid_positions(ds: xr.Dataset, values: np.ndarray) -> np.ndarray | None:
    """Evenly spaced x positions for grid values that are not (0, 0.01, 0.05, 1 would
    crowd on a linear axis); None where the values' own axis is fine (evenly spaced, a log
    axis, a random sweep, or too many values)."""
    if ds.attrs.get("sample") == "random" or values.size < 3 or values.size > 12:
        return None
    steps = np.diff(values)
    if np.allclose(steps, steps[0], rtol=0.05):
        return None
    return np.arange(values.size, dtype=float)


def plot_time_to_align(ds: xr.Dataset, x: str, hue: str | None = None, ax: Any = None) -> Any:
    """Median time to align (s) against ``x``, one line per value of ``hue``, with the
    inter-quartile range; runs that never aligned are left out (their count is in the
    legend) and a grid value at which no run of a line aligned is marked x at the top.
    Unevenly spaced grid values are drawn evenly spaced, labelled with their values. Random
    sweeps show every run as a point. Returns the Axes."""
    _check_axes(ds, x, hue)
    plt = pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4.5))
    frame = run_table(ds, "time_to_align")
    cx = _column(x)
    values = np.unique(frame[cx].to_numpy(dtype=float))
    log = ds[cx].attrs.get("scale") == "log"
    positions = None if log else _grid_positions(ds, values)

    def where(v: Any) -> Any:
        if positions is None:
            return v
        return np.interp(np.asarray(v, dtype=float), values, positions)

    groups = [(None, frame)] if hue is None else list(frame.groupby(_column(hue)))
    unaligned: list[tuple[float, Any, int]] = []
    for j, ((value, part), colour) in enumerate(zip(groups, agent_colours(len(groups)),
                                                    strict=True)):
        never = int(part["time_to_align"].isna().sum())
        label = "" if hue is None else f"{hue} = {value}"
        label = f"{label} ({never} of {len(part)} never aligned)".strip()
        if ds.attrs.get("sample") == "random":
            ax.plot(part[cx], part["time_to_align"], "o", color=colour, ms=4, label=label)
            continue
        none = part.groupby(cx)["time_to_align"].apply(lambda t: bool(t.isna().all()))
        unaligned += [(float(v), colour, j) for v, flag in none.items() if flag]
        stats = part.groupby(cx)["time_to_align"].quantile([0.25, 0.5, 0.75]).unstack()
        xs = where(stats.index.to_numpy())
        ax.plot(xs, stats[0.5].to_numpy(), "o-", color=colour, label=label)
        ax.fill_between(xs, stats[0.25].to_numpy(), stats[0.75].to_numpy(), color=colour,
                        alpha=0.2)
    if unaligned:
        top = ax.get_ylim()[1]
        shift = 0.06 * (1.0 if positions is not None else 0.0)
        for v, colour, j in unaligned:
            ax.plot([where(v) + shift * (j - (len(groups) - 1) / 2)], [top], "x", color=colour,
                    ms=9, mew=2, clip_on=False)
        ax.plot([], [], "x", color="0.3", ms=9, mew=2, label="no run aligned")
    _log_axes(ds, ax, x)
    if positions is not None:
        ax.set_xticks(positions, [f"{v:g}" for v in values])
    elif ds.attrs.get("sample") != "random" and values.size <= 12 and not log:
        ax.set_xticks(values)
    ax.set_xlabel(_label(ds, x) + (" (grid values, evenly spaced)" if positions is not None
                                   else ""))
    ax.set_ylabel("time to align [s]")
    threshold = ds.attrs.get("align_threshold")
    on = "Theta/n" if ds.attrs.get("align_on") == "mean" else "Theta"
    ax.set_title(f"{ds.attrs.get('sweep_name', 'sweep')}: time until {on} <= {threshold}")
    ax.legend(fontsize=8)
    return ax


def save_sweep_figures(ds: xr.Dataset, out: str | Path, x: str | None = None,
                       y: str | None = None) -> list[Path]:
    """Write ``split_probability.png`` and ``time_to_align.png`` (those whose metric the
    sweep kept) into ``out``; ``x``/``y`` default to the first and second swept parameters.
    Returns the paths written."""
    keys = parameter_keys(ds)
    x = x or keys[0]
    y = y or (next((k for k in keys if k != x), None))
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    plt = pyplot()
    written = []
    for metric, draw in (("split", plot_split_probability), ("time_to_align",
                                                             plot_time_to_align)):
        if metric not in ds:
            continue
        fig, ax = plt.subplots(figsize=(6.5, 4.8))
        draw(ds, x, y, ax=ax)
        fig.tight_layout()
        written.append(folder / f"{'split_probability' if metric == 'split' else metric}.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    return written
