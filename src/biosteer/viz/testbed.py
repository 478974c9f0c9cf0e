"""Paper-style figures of test-bed runs and of the two-agent TVA analysis.

- ``plot_testbed_trajectories``: footprints dashed before the first perturbation and solid
  after (paper Fig. tva (e)), initial and final heading arrows, final positions as dots; the
  predator's path is not drawn, as in the paper, unless asked for.
- ``plot_contrast_events``: Theta(t) with the K switches and the first perturbation marked.
- ``plot_phase_portrait``: the restricted two-agent dynamics on the TVA manifold in
  (rho, psi), with simulated trajectories over the flow.
- ``plot_theta_closed_form``: simulated against closed-form Theta(t) of two agents.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import xarray as xr

from biosteer.viz.style import agent_colours, pyplot
from biosteer.viz.trajectories import heading_arrows


def k_switch_times(ds: xr.Dataset) -> list[float]:
    """Times (s) at which the recorded ``k_used`` changes."""
    if "k_used" not in ds:
        return []
    k = ds["k_used"].values
    idx = np.nonzero(np.diff(k) != 0)[0] + 1
    return [float(ds["time"].values[i]) for i in idx]


def plot_testbed_trajectories(ds: xr.Dataset, ax: Any = None, *, show_predator: bool = False,
                              arrow_length: float = 0.25) -> Any:
    """Robot footprints in the x-y plane (m), dashed before ``attrs['first_perturbation']``.

    Parameters
    ----------
    ds : a test-bed result (``position``, ``tangent``; ``true_position`` preferred).
    ax : matplotlib Axes (a new figure if None).
    show_predator : also draw the predator's path (grey).
    arrow_length : m, heading arrows.
    """
    plt = pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(5.5, 5))
    pos = (ds["true_position"] if "true_position" in ds else ds["position"]).values
    tan = ds["tangent"].values
    t = ds["time"].values
    split = float(ds.attrs.get("first_perturbation", -1.0))
    cut = int(np.searchsorted(t, split)) if split >= 0 else 0
    colours = agent_colours(pos.shape[1])
    for j, colour in enumerate(colours):
        if cut > 0:
            ax.plot(pos[: cut + 1, j, 0], pos[: cut + 1, j, 1], "--", color=colour, lw=1.0)
        ax.plot(pos[cut:, j, 0], pos[cut:, j, 1], "-", color=colour, lw=1.2)
        ax.plot(pos[-1, j, 0], pos[-1, j, 1], "o", color=colour, ms=4)
    heading_arrows(ax, pos, tan, arrow_length, colours)
    if show_predator and "predator_position" in ds:
        pp = ds["predator_position"].values
        ax.plot(pp[:, 0], pp[:, 1], ":", color="0.4", lw=1.0, label="predator")
        ax.legend(loc="best", fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(str(ds.attrs.get("scenario_name", "test-bed run")))
    return ax


def plot_contrast_events(ds: xr.Dataset, ax: Any = None) -> Any:
    """Theta(t) (s) with K switches (dotted) and the first perturbation (dashed) marked."""
    plt = pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(5.5, 3.2))
    t = ds["time"].values
    ax.plot(t, ds["flock_contrast"].values, "-", color="k", lw=1.3)
    for s in k_switch_times(ds):
        ax.axvline(s, color="tab:blue", ls=":", lw=1.0, label=f"K switch ({s:.1f} s)")
    attack = float(ds.attrs.get("first_perturbation", -1.0))
    if attack >= 0:
        ax.axvline(attack, color="tab:red", ls="--", lw=1.0, label=f"attack ({attack:.1f} s)")
    if k_switch_times(ds) or attack >= 0:
        ax.legend(fontsize=8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(r"$\Theta(t)$")
    ax.grid(alpha=0.3)
    return ax


def plot_phase_portrait(runs: Sequence[xr.Dataset], ax: Any = None) -> Any:
    """The restricted dynamics ``rho' = dnu cos psi``, ``psi' = -dnu sin psi / rho`` in
    (rho m, psi rad), as the paper's Fig. Scalar_Shapes_PP, for the speeds of ``runs[0]``,
    with every run's (rho, psi) on top."""
    from biosteer.analysis.tva import dataset_shape, restricted_flow

    plt = pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(5.5, 4.2))
    nu1, nu2 = (float(v) for v in runs[0]["speed"].values[0])
    shapes = [dataset_shape(r) for r in runs]
    rho_max = max(float(s["rho"].max()) for s in shapes) * 1.1
    rho, psi = np.meshgrid(np.linspace(0.05, rho_max, 31), np.linspace(-np.pi, np.pi, 41))
    d_rho, d_psi = restricted_flow(rho, psi, nu1, nu2)
    ax.streamplot(rho, psi, d_rho, d_psi, color="0.75", density=1.0, linewidth=0.7)
    for s, colour in zip(shapes, agent_colours(len(shapes)), strict=True):
        ax.plot(s["rho"], s["psi"], "-", color=colour, lw=1.6)
        ax.plot(s["rho"][0], s["psi"][0], "o", color=colour, ms=4)
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_xlim(0, rho_max)
    ax.set_ylim(-np.pi, np.pi)
    ax.set_xlabel(r"$\rho$ [m]")
    ax.set_ylabel(r"$\psi$ [rad]")
    ax.set_title(rf"restricted TVA dynamics, $\nu_1$ = {1000 * nu1:.0f}, "
                 rf"$\nu_2$ = {1000 * nu2:.0f} mm/s")
    return ax


def plot_theta_closed_form(ds: xr.Dataset, closed_form: np.ndarray, ax: Any = None) -> Any:
    """Simulated ``Theta_1(t) = 1 - cos(phi)`` of two agents (s) against its closed form."""
    plt = pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(5.5, 3.5))
    t = ds["time"].values
    theta = ds["contrast"].values[:, 0]
    ax.plot(t, theta, "-", color="k", lw=1.5, label="simulation")
    ax.plot(t, closed_form, "--", color="tab:red", lw=1.2, label="closed form")
    ax.legend()
    ax.set_xlabel("time [s]")
    ax.set_ylabel(r"$\Theta_1(t)$")
    ax.grid(alpha=0.3)
    err = np.abs(theta - closed_form).max()
    mu = ds.attrs.get("law_mu")
    gain = "?" if mu is None else f"{float(mu):g} Hz"
    ax.set_title(f"two agents, mu = {gain}: max |error| = {err:.1e}")
    return ax
