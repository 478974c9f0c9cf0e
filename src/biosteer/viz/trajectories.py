"""Paper-style figures of a flock run: trajectories with heading arrows, and Theta(t)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from biosteer.viz.style import agent_colours, pyplot


def include_arrow_tips(ax: Any, pos: Any, tan: Any, length: float) -> None:
    """Grow the Axes' data limits to the tips of the initial and final heading arrows
    (annotations do not count towards autoscaling, so an arrow at the edge was cut off)."""
    tips = np.concatenate([pos[0] + length * tan[0], pos[-1] + length * tan[-1]])[:, :2]
    ax.update_datalim(tips)
    ax.autoscale_view()


def heading_arrows(ax: Any, pos: Any, tan: Any, length: float, colours: list[Any]) -> None:
    """Initial and final heading arrows (``length`` m) of every agent of ``pos`` / ``tan``
    (time, agent, >= 2), coloured as ``colours``, as one artist (a quiver): 120 arrow
    annotations took 1.4 s of the 2.0 s that drawing the README's million-agent figures
    took."""
    ends = np.concatenate([pos[0], pos[-1]])[:, :2]
    heads = length * np.concatenate([tan[0], tan[-1]])[:, :2]
    ax.quiver(ends[:, 0], ends[:, 1], heads[:, 0], heads[:, 1], color=list(colours) * 2,
              angles="xy", scale_units="xy", scale=1.0, width=0.004, headwidth=4.0,
              headlength=5.0, headaxislength=4.5, zorder=3)
    include_arrow_tips(ax, pos, tan, length)


def plot_trajectories(ds: xr.Dataset, ax: Any = None, max_agents: int = 60,
                      arrow_fraction: float = 0.06) -> Any:
    """Trajectories in the x-y plane (metres): initial and final heading arrows, final dots.

    Parameters
    ----------
    ds : a result Dataset (``position``, ``tangent``).
    ax : matplotlib Axes to draw on (a new figure if None).
    max_agents : draw at most this many agents (evenly chosen) so big flocks stay readable.
    arrow_fraction : arrow length as a fraction of the plotted extent.
    """
    plt = pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 5))
    n = ds.sizes["agent"]
    chosen = np.unique(np.linspace(0, n - 1, min(n, max_agents)).astype(int))
    # select before loading: a streamed result may hold millions of agents
    pos = ds["position"].isel(agent=chosen).values[..., :2]
    tan = ds["tangent"].isel(agent=chosen).values[..., :2]
    extent = float(np.ptp(pos.reshape(-1, 2), axis=0).max()) or 1.0
    length = arrow_fraction * extent
    colours = agent_colours(len(chosen))
    # one artist for each kind (lines, arrows, dots), not three per agent
    from matplotlib.collections import LineCollection

    ax.add_collection(LineCollection(list(np.moveaxis(pos, 1, 0)), colors=colours, lw=1.0))
    ax.scatter(pos[-1, :, 0], pos[-1, :, 1], s=16, c=colours, zorder=4)
    heading_arrows(ax, pos, tan, length, colours)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    title = str(ds.attrs.get("scenario_name", "trajectories"))
    if ds.sizes.get("axis", 2) == 3:
        title += " (x-y projection)"
    ax.set_title(title)
    return ax


def plot_trajectories_3d(ds: xr.Dataset, max_agents: int = 60) -> Any:
    """A 3D view of a 3D run's trajectories (metres) with final-position dots; returns the
    figure."""
    plt = pyplot()
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    n = ds.sizes["agent"]
    chosen = np.unique(np.linspace(0, n - 1, min(n, max_agents)).astype(int))
    pos = ds["position"].isel(agent=chosen).values
    colours = agent_colours(len(chosen))
    # one artist for the lines and one for the dots, as in plot_trajectories
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    ax.add_collection(Line3DCollection(list(np.moveaxis(pos, 1, 0)), colors=colours, lw=0.8))
    ax.scatter(pos[-1, :, 0], pos[-1, :, 1], pos[-1, :, 2], c=colours, s=8, depthshade=False)
    flat = pos.reshape(-1, 3)
    ax.auto_scale_xyz(flat[:, 0], flat[:, 1], flat[:, 2], had_data=True)  # as plot would
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(str(ds.attrs.get("scenario_name", "trajectories")))
    return fig


def plot_contrast(ds: xr.Dataset, ax: Any = None, closed_form: Any = None) -> Any:
    """Theta(t) = sum_i Theta_i(t) against time (s); optional closed form overlaid."""
    plt = pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.5))
    t = ds["time"].values
    ax.plot(t, ds["flock_contrast"].values, "-", color="k", lw=1.5, label="simulation")
    if closed_form is not None:
        ax.plot(t, closed_form, "--", color="tab:red", lw=1.2, label="closed form")
        ax.legend()
    ax.set_xlabel("time [s]")
    ax.set_ylabel(r"$\Theta(t)$")
    ax.grid(alpha=0.3)
    return ax


def _two_agent_closed_form(ds: xr.Dataset) -> Any:
    """Theta(t) of the paper's closed form for a two-agent planar TVA run, else None."""
    from biosteer.analysis.tva import two_agent_contrast

    if ds.sizes.get("agent") != 2 or ds.sizes.get("axis") != 2:
        return None
    if ds.attrs.get("law") != "tva" or "law_mu" not in ds.attrs:
        return None
    theta0 = float(np.clip(ds["contrast"].values[0, 0], 0.0, 2.0))
    t = ds["time"].values - ds["time"].values[0]
    # Theta = sum over both agents = 2 Theta_1
    return 2.0 * two_agent_contrast(theta0, float(ds.attrs["law_mu"]), t)


def save_figure(fig: Any, path: Path) -> Path:
    """Save ``fig`` as a PNG at ``path`` (tight layout, 120 dpi) and close it."""
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    pyplot().close(fig)
    return path


def save_run_figures(ds: xr.Dataset, out: str | Path) -> list[Path]:
    """Write ``trajectories.png`` (plus ``trajectories_3d.png`` in 3D) and, for laws that
    record the contrast, ``contrast.png``; returns the paths."""
    plt = pyplot()
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 5))
    plot_trajectories(ds, ax)
    written = [save_figure(fig, folder / "trajectories.png")]
    if ds.sizes.get("axis", 2) == 3:
        written.append(save_figure(plot_trajectories_3d(ds), folder / "trajectories_3d.png"))
    if "flock_contrast" in ds:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        plot_contrast(ds, ax, closed_form=_two_agent_closed_form(ds))
        written.append(save_figure(fig, folder / "contrast.png"))
    return written
