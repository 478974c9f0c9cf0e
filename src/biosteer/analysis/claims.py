"""The paper's quantitative statements, measured on our runs: the claims table.

Every row states what the paper says, how we measure it (a threshold fixed here, in the open),
the value measured from the given runs and whether the statement holds. Nothing is typed in:
change a run and the table changes.

Thresholds (SI):

- ``THETA_ZERO`` = 0.01: "Theta -> 0" means the flock contrast ends below it;
- ``QUICK`` = 20 s: "quickly" means Theta stays below ``THETA_ZERO`` from before then on;
- ``CLUSTER_RADIUS`` = 1.0 m: robots chained by gaps under it form one spatial cluster;
- ``ROBOT_SIZE`` = 0.4 m: the paper's robot size, the bound on the dissipative error;
- ``E_ZERO`` = 2 %: "the cumulative average E error goes to ~0 %" means it ends below it;
- ``GROWTH`` = 1.5: "the error keeps increasing" means the mean error of the last quarter of
  the run exceeds that of the first quarter by this factor (same for |% error of E|).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import xarray as xr

from biosteer.neighbours.graph import spatial_clusters

THETA_ZERO = 0.01
QUICK = 20.0
CLUSTER_RADIUS = 1.0
ROBOT_SIZE = 0.4
E_ZERO = 2.0
GROWTH = 1.5
SWITCH_WINDOW = 2.0
"""s: the jump at the K switch is looked for this long after it."""


@dataclass(frozen=True)
class Claim:
    """One row of the claims table.

    Attributes
    ----------
    key : short identifier (``tva1-aligns``).
    source : where the paper says it (figure or section).
    statement : what the paper says.
    criterion : how we decide, with its threshold.
    measured : the measured value(s), formatted with units.
    holds : whether the criterion is met.
    """

    key: str
    source: str
    statement: str
    criterion: str
    measured: str
    holds: bool


def _quarters(values: np.ndarray) -> tuple[float, float]:
    q = max(1, len(values) // 4)
    return float(np.nanmean(values[:q])), float(np.nanmean(values[-q:]))


def settling_time(ds: xr.Dataset, level: float = THETA_ZERO) -> float:
    """s: first time from which Theta(t) stays below ``level`` (inf if it never does)."""
    theta = ds["flock_contrast"].values
    t = ds["time"].values
    above = np.nonzero(theta >= level)[0]
    if above.size == 0:
        return float(t[0])
    if above[-1] == len(theta) - 1:
        return float("inf")
    return float(t[above[-1] + 1])


def final_groups(ds: xr.Dataset) -> tuple[int, int]:
    """(communication groups, spatial clusters) at the last recorded time."""
    position = ds["true_position"] if "true_position" in ds else ds["position"]
    clusters = int(spatial_clusters(position.values[-1], CLUSTER_RADIUS).max()) + 1
    return int(ds["n_groups"].values[-1]), clusters


def mmc_claims(pure: tuple[xr.Dataset, xr.Dataset],
               dissipative: tuple[xr.Dataset, xr.Dataset]) -> list[Claim]:
    """Claims of the MMC experiments from (run, ideal) pairs (ideal = ``ideal_for(run)``)."""
    from biosteer.analysis.mmc_metrics import (
        cumulative_average,
        energy_percent_error,
        position_error,
    )

    out = []
    run, ideal = pure
    err = np.nanmax(position_error(run, ideal).values, axis=1)
    e0, e1 = _quarters(err)
    out.append(Claim(
        "mmc-pure-error-grows", "Fig. mmc_traj (e)",
        "pure MMC: the trajectories diverge from the ideal; the error keeps increasing",
        f"mean error, last quarter / first quarter > {GROWTH}",
        f"{1000 * e0:.0f} mm -> {1000 * e1:.0f} mm (x{e1 / max(e0, 1e-12):.2f})",
        e1 > GROWTH * e0))
    pct = np.abs(energy_percent_error(run, ideal).values)
    p0, p1 = _quarters(pct)
    out.append(Claim(
        "mmc-pure-E-spirals", "Fig. mmc_traj (c), (f)",
        "pure MMC: E is not kept, the phase plot spirals out",
        f"mean |% error of E|, last quarter / first quarter > {GROWTH}",
        f"{p0:.2f} % -> {p1:.2f} % (x{p1 / max(p0, 1e-12):.2f})",
        p1 > GROWTH * p0))
    run, ideal = dissipative
    err = np.nanmax(position_error(run, ideal).values, axis=1)
    out.append(Claim(
        "mmc-dissipative-error-bounded", "Fig. mmc_dis (e)",
        "dissipative MMC: the error stays bounded (~250 mm), within the robot size (~400 mm)",
        f"max error over the run < {1000 * ROBOT_SIZE:.0f} mm",
        f"max {1000 * np.nanmax(err):.0f} mm (paper ~250 mm)",
        bool(np.nanmax(err) < ROBOT_SIZE)))
    cum = cumulative_average(energy_percent_error(run, ideal)).values
    out.append(Claim(
        "mmc-dissipative-E-average", "Fig. mmc_dis (f)",
        "dissipative MMC: the cumulative average of the E error converges to almost 0 %",
        f"|final cumulative average| < {E_ZERO} %",
        f"{cum[-1]:+.2f} %", bool(abs(cum[-1]) < E_ZERO)))
    return out


def tva_claims(exp1: xr.Dataset, exp2: xr.Dataset, exp3: xr.Dataset,
               switch_time: float = 20.0) -> list[Claim]:
    """Claims of TVA Experiments 1-3 (test-bed runs)."""
    out = []
    settle = settling_time(exp1)
    theta1 = float(exp1["flock_contrast"].values[-1])
    groups, clusters = final_groups(exp1)
    out.append(Claim(
        "tva1-aligns-quickly", "Fig. tva (b)",
        "Experiment 1 (8 robots, K = 3): Theta(t) decays to zero very quickly",
        f"Theta < {THETA_ZERO} from t < {QUICK:.0f} s on",
        f"below from t = {settle:.1f} s; final Theta = {theta1:.2g}", settle < QUICK))
    out.append(Claim(
        "tva1-one-group", "Fig. tva (a)",
        "Experiment 1: the robots flock in one group with one common heading",
        "1 communication group at the end, polarisation > 0.99",
        f"{groups} group(s), {clusters} spatial cluster(s), polarisation "
        f"{float(exp1['polarization'].values[-1]):.4f}",
        groups == 1 and float(exp1["polarization"].values[-1]) > 0.99))
    groups, clusters = final_groups(exp2)
    theta2 = float(exp2["flock_contrast"].values[-1])
    pol2 = float(exp2["polarization"].values[-1])
    out.append(Claim(
        "tva2-three-groups", "Fig. tva (c)",
        "Experiment 2 (8 robots, K = 1): the swarm splits into three clusters",
        "3 communication groups at the end",
        f"{groups} group(s), {clusters} spatial cluster(s) ({CLUSTER_RADIUS:g} m)",
        groups == 3))
    out.append(Claim(
        "tva2-theta-zero", "Fig. tva (d)",
        "Experiment 2: Theta -> 0 although not all robots share a heading",
        f"final Theta < {THETA_ZERO} and polarisation < 0.99",
        f"final Theta = {theta2:.2g}, polarisation {pol2:.3f}",
        theta2 < THETA_ZERO and pol2 < 0.99))
    out.extend(_tva3_claims(exp3, switch_time))
    return out


def _tva3_claims(exp3: xr.Dataset, switch_time: float) -> list[Claim]:
    t = exp3["time"].values
    theta = exp3["flock_contrast"].values
    # compare with the largest value over an equal window BEFORE the switch, so that
    # motion-capture noise alone cannot pass for a jump
    before = theta[(t >= switch_time - SWITCH_WINDOW) & (t < switch_time)]
    window = theta[(t >= switch_time) & (t < switch_time + SWITCH_WINDOW)]
    jump = (float(window.max() - before.max()) if before.size and window.size
            else float("nan"))
    groups, clusters = final_groups(exp3)
    attack = float(exp3.attrs.get("first_perturbation", -1.0))
    after = theta[t >= attack] if attack >= 0 else np.array([np.nan])
    theta3 = float(theta[-1])
    return [
        Claim("tva3-switch-jump", "Fig. tva (f)",
              f"Experiment 3: a tiny jump in Theta when K switches 3 -> 1 (~{switch_time:g} s)",
              f"max Theta within {SWITCH_WINDOW:g} s after the switch exceeds its max over "
              f"the {SWITCH_WINDOW:g} s before (the noise level)",
              f"jump {jump:+.2g}", bool(jump > 0)),
        Claim("tva3-two-groups", "Fig. tva (e)",
              "Experiment 3: after the predator's attack the swarm is divided in two groups",
              "2 or more communication groups at the end",
              f"{groups} group(s), {clusters} spatial cluster(s); attack at "
              f"{attack:.1f} s" if attack >= 0 else f"{groups} group(s); no attack seen",
              groups >= 2 and attack >= 0),
        Claim("tva3-jumps-then-zero", "Fig. tva (f)",
              "Experiment 3: Theta jumps at the perturbations, then converges to zero",
              f"max Theta after the attack > 0.1 and final Theta < {THETA_ZERO}",
              f"max after attack {float(np.nanmax(after)):.2g}, final {theta3:.2g}",
              bool(np.nanmax(after) > 0.1 and theta3 < THETA_ZERO)),
    ]


def theory_claims(two_agent: xr.Dataset, closed_form: np.ndarray,
                  restricted: Sequence[xr.Dataset] = ()) -> list[Claim]:
    """Claims of the two-agent analysis (simulations against closed forms).

    Parameters
    ----------
    two_agent : a two-agent TVA simulation.
    closed_form : (time,) the closed form of ``Theta_1(t) = 1 - cos(phi(t))`` (each agent's
        contrast; the flock's sum is twice it) at the recorded times.
    restricted : two-agent runs on the TVA manifold (phi = 0) with unequal speeds.
    """
    theta = two_agent["contrast"].values[:, 0]  # Theta_1 = 1 - cos(phi), as the closed form
    error = float(np.abs(theta - closed_form).max())
    out = [Claim("tva-two-agent-closed-form", "section 4 (Theta(t))",
                 "two agents: Theta(t) = 2 exp(-4 mu t) / (C + exp(-4 mu t))",
                 "max |simulated - closed form| < 1e-2 (first order in dt)",
                 f"{error:.2g}", error < 1e-2)]
    if restricted:
        from biosteer.analysis.tva import dataset_shape

        drift, kept = 0.0, True
        for run in restricted:
            shape = dataset_shape(run)
            invariant = shape["rho"] * np.sin(shape["psi"])
            drift = max(drift, float(np.ptp(invariant) / max(abs(float(invariant[0])), 1e-12)))
            side = np.sign(shape["psi"])
            kept = kept and bool(np.all(side == side[0]))
        out.append(Claim("tva-restricted-invariant", "section 4, eq. phase_plane_SLOPE",
                         "on the TVA manifold with nu_1 != nu_2, rho sin(psi) is conserved",
                         "largest relative spread of rho sin(psi) over the runs < 1e-6",
                         f"{drift:.2g} ({len(restricted)} runs)", drift < 1e-6))
        out.append(Claim("tva-restricted-invariant-region", "section 4, Fig. Scalar_Shapes_PP",
                         "{rho > 0, 0 < psi < pi} and {rho > 0, -pi < psi < 0} are positively "
                         "invariant", "psi keeps its sign along every run",
                         "kept" if kept else "changed sign", kept))
    return out


def claims_rows(claims: Sequence[Claim]) -> list[Mapping[str, str]]:
    """The table as rows of strings (for HTML, Markdown or a terminal)."""
    return [{"claim": c.statement, "source": c.source, "criterion": c.criterion,
             "measured": c.measured, "holds": "yes" if c.holds else "no"} for c in claims]


def claims_markdown(claims: Sequence[Claim]) -> str:
    """The table in Markdown."""
    lines = ["| claim | criterion | measured | holds |", "|---|---|---|---|"]
    lines += [f"| {c.statement} | {c.criterion} | {c.measured} | "
              f"{'yes' if c.holds else 'no'} |" for c in claims]
    return "\n".join(lines)
