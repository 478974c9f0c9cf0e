"""``biosteer propagation``, ``leaders`` and ``mmc-noise``: the experiments beyond the paper,
run over seeds."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import click

from biosteer.cli.common import console, stdout, user_errors
from biosteer.cli.study_runs import study_runs

PROPAGATION = ("tva-turn-propagation", "ism-turn-propagation")


def scaled_overrides(table_size: float | None, n0: int, n: int | None) -> list[str]:
    """``--set`` items for ``n`` agents at the density of ``n0`` agents in a box of side
    ``table_size`` m (the side grows as sqrt(n) in 2D)."""
    if n is None:
        return []
    out = [f"n_agents={n}"]
    if table_size is not None:
        out.append(f"initial.size={table_size * math.sqrt(n / n0)}")
    return out


@click.command("propagation")
@click.argument("scenarios", nargs=-1)
@click.option("--seeds", type=click.IntRange(min=1), default=5, show_default=True,
              help="Runs per scenario (seeds 0 .. N-1): alpha and speed are given as mean ± "
                   "std over them.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a value of every scenario, e.g. --set law.k=3.")
@click.option("--n", "n_agents", type=click.IntRange(min=10), default=None,
              help="Number of agents, at the scenario's density (the box grows as sqrt(n)).")
@click.option("--engine", type=click.Choice(["exact", "large"]), default="exact",
              show_default=True,
              help="Where the runs are made: the exact engine, or the large-flock engine "
                   "(numba; the same results to round-off, for 10^4-10^6 agents).")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path),
              default=Path("results") / "propagation", show_default=True,
              help="Folder for <scenario>.nc (per seed and agent: arrival_time, hops, "
                   "distance, amplitude) and propagation.png.")
def propagation_cmd(scenarios: tuple[str, ...], seeds: int, overrides: tuple[str, ...],
                    n_agents: int | None, engine: str, out: Path) -> None:
    """Measure how a turn travels through a flock (default: tva-turn-propagation and
    ism-turn-propagation).

    At t0 the initiators (the scenario's first [[informed]] table) turn by Delta; for every
    agent the time its heading has turned by Delta / 2, its hops from the initiators on the
    K-NN graph at t0 and its distance; the median delay per hop is fitted as t ~ hops^alpha
    (1: linear, wave-like; 2: diffusive) and the speed (hops/s, m/s) by a line. The runs are
    measured as they go (no trajectory is kept), so --engine large --n 100000 fits in memory.
    """
    from rich.table import Table

    from biosteer.analysis.propagation import propagation_study
    from biosteer.io.netcdf import save_result
    from biosteer.runs import run
    from biosteer.scenarios.spec import load_scenario, read_table
    from biosteer.units import LENGTH, to_si
    from biosteer.viz.propagation import save_propagation_figure

    def one(case: Any, recorder: Any) -> Any:
        # the large engine skips the group labels: the measurement does not use them
        if engine == "large":
            return run(case, engine="large", groups=False, recorder=recorder)
        return run(case, recorder=recorder)

    names = scenarios or PROPAGATION
    out.mkdir(parents=True, exist_ok=True)
    studies = []
    for name in names:
        with user_errors():
            table = read_table(name)
            initial = table.get("initial", {})
            size = initial.get("size") if initial.get("placement", "box") == "box" else None
            side = None if size is None else to_si(size, LENGTH, "initial.size")
            items = [*overrides, *scaled_overrides(side, int(table.get("n_agents", 8)),
                                                   n_agents)]
            sc = load_scenario(name, items)
            console.print(f"{sc.name}: {sc.n_agents} agents, {seeds} seeds")
            # each run returns its measurement (the recorder's), which is what is saved
            with study_runs(sc.name, seeds, out, f"propagation engine={engine}") as runs:
                study = propagation_study(sc, range(seeds), runs.wrap(one))
        studies.append(study)
        save_result(study, out / f"{sc.name}.nc")
        runs.finish()
    table_out = Table(title="turn propagation (mean ± std over the seeds with a fit)")
    for column in ("scenario", "K", "n", "alpha", "hops/s", "m/s", "alpha, metric",
                   "reached"):
        table_out.add_column(column, overflow="fold")
    for s in studies:
        a = s.attrs
        table_out.add_row(a["scenario_name"], str(a["k"]), str(a["n_agents"]),
                          f"{a['alpha']:.2f} ± {a['alpha_std']:.2f} "
                          f"({a['alpha_seeds']}/{a['seeds']})",
                          f"{a['speed_hops']:.2f} ± {a['speed_hops_std']:.2f}",
                          f"{a['speed']:.3f} ± {a['speed_std']:.3f}",
                          f"{a['alpha_metric']:.2f} ± {a['alpha_metric_std']:.2f}",
                          f"{100 * a['reached_fraction']:.0f} %")
    stdout.print(table_out)
    click.echo(str(save_propagation_figure(studies, out / "propagation.png")))


def _numbers(text: str, kind: type, name: str) -> list[Any]:
    """Comma-separated numbers > 0 of ``kind`` from option ``name``."""
    try:
        values = [kind(item) for item in text.split(",") if item.strip()]
    except ValueError:
        raise click.BadParameter(f"expected comma-separated numbers, got {text!r}",
                                 param_hint=name) from None
    if not values or any(v <= 0 for v in values):
        raise click.BadParameter(f"expected numbers > 0, got {text!r}", param_hint=name)
    return values


@click.command("leaders")
@click.argument("scenario", default="tva-informed-leaders")
@click.option("--fractions", default="0.02,0.05,0.1,0.2,0.4", show_default=True,
              help="Informed fractions (comma-separated); at least one informed agent.")
@click.option("--n", "sizes", default="20,50,200", show_default=True,
              help="Flock sizes (comma-separated), at the scenario's density.")
@click.option("--seeds", type=click.IntRange(min=1), default=5, show_default=True)
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a scenario value, e.g. --set law.k=3.")
@click.option("--backend", type=click.Choice(["ideal", "kinematic", "mujoco"]),
              default="ideal", show_default=True, help="Where the runs are made.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path),
              default=Path("results") / "leaders", show_default=True,
              help="Folder for leaders.nc and leaders.png.")
def leaders_cmd(scenario: str, fractions: str, sizes: str, seeds: int,
                overrides: tuple[str, ...], backend: str, out: Path) -> None:
    """Covert leaders: the accuracy of the flock's direction against the informed fraction
    and n (Couzin et al. 2005). SCENARIO's first [[informed]] table gives g, w and the mode;
    its agents are redrawn at random for each fraction."""
    from rich.table import Table

    from biosteer.analysis.leaders import leadership_study
    from biosteer.io.netcdf import save_result
    from biosteer.runs import run
    from biosteer.scenarios.spec import load_scenario
    from biosteer.viz.leaders import save_leadership_figure

    f = _numbers(fractions, float, "--fractions")
    n = _numbers(sizes, int, "--n")
    if any(v > 1 for v in f):
        raise click.BadParameter("fractions are at most 1", param_hint="--fractions")
    with user_errors():
        sc = load_scenario(scenario, overrides)
        console.print(f"{sc.name}: {len(f)} fractions x {len(n)} sizes x {seeds} seeds")
        with study_runs(sc.name, len(f) * len(n) * seeds, out, f"leaders {backend}") as runs:
            study = leadership_study(sc, f, n, range(seeds),
                                     runs.wrap(lambda case: run(case, backend=backend)))
    save_result(study, out / "leaders.nc")
    runs.finish()
    table = Table(title="accuracy cos(angle to g), mean ± std over seeds")
    table.add_column("fraction")
    for size in n:
        table.add_column(f"n = {size}")
    for fraction in f:
        acc = study["accuracy"].sel(fraction=fraction).values
        table.add_row(f"{fraction:g}", *(f"{a.mean():.3f} ± {a.std():.3f}" for a in acc))
    stdout.print(table)
    click.echo(str(save_leadership_figure(study, out / "leaders.png")))


@click.command("mmc-noise")
@click.option("--levels", default="0,0.001,0.003,0.01,0.03,0.1", show_default=True,
              help="Relative sensor-noise levels epsilon (comma-separated): sigma_r = "
                   "epsilon / mu, sigma_v = epsilon nu per axis and step.")
@click.option("--seeds", type=click.IntRange(min=1), default=3, show_default=True)
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a value of both scenarios, e.g. --set duration=\"600 s\".")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path),
              default=Path("results") / "mmc-noise", show_default=True,
              help="Folder for mmc_noise.nc and mmc_noise.png.")
def mmc_noise_cmd(levels: str, seeds: int, overrides: tuple[str, ...], out: Path) -> None:
    """MMC with noisy measured positions and velocities (mmc-pure and mmc-dissipative): E's
    drift rate and spread against the noise level, and up to which level the dissipative term
    holds the orbit (E within 5 % of E_d at the end)."""
    from rich.table import Table

    from biosteer.analysis.mmc_noise import sensor_noise_study
    from biosteer.io.netcdf import save_result
    from biosteer.runs import run
    from biosteer.scenarios.spec import load_scenario
    from biosteer.viz.mmc_noise import save_sensor_noise_figure

    try:
        eps = [float(v) for v in levels.split(",") if v.strip()]
    except ValueError:
        raise click.BadParameter(f"expected comma-separated numbers, got {levels!r}",
                                 param_hint="--levels") from None
    if not eps or any(not e >= 0 for e in eps):
        raise click.BadParameter("levels must be >= 0", param_hint="--levels")
    with user_errors():
        scenarios = [load_scenario(name, overrides) for name in ("mmc-pure", "mmc-dissipative")]
        console.print(f"MMC sensor noise: {len(eps)} levels x 2 laws x {seeds} seeds")
        with study_runs("mmc-noise", len(eps) * 2 * seeds, out, "mmc-noise") as runs:
            study = sensor_noise_study(scenarios, eps, range(seeds), runs.wrap(run))
    save_result(study, out / "mmc_noise.nc")
    runs.finish()
    table = Table(title="final |E / E_ref - 1| and drift rate (1/s), mean over seeds")
    table.add_column("epsilon")
    for name in study["scenario"].values:
        table.add_column(f"{name}: error")
        table.add_column(f"{name}: drift")
    for e in eps:
        row = [f"{e:g}"]
        for name in study["scenario"].values:
            cell = study.sel(scenario=name, epsilon=e).mean("seed")
            row += [f"{float(cell['final_error']):.2e}", f"{float(cell['drift_rate']):.1e}"]
        table.add_row(*row)
    stdout.print(table)
    for name in study["scenario"].values:
        click.echo(f"{name}: E held within {study.attrs['hold']:.0%} up to epsilon = "
                   f"{study.attrs[f'holding_threshold_{name}']:g}")
    click.echo(str(save_sensor_noise_figure(study, out / "mmc_noise.png")))


@click.command("order")
@click.argument("scenario", default="tva-flocking")
@click.option("--noise", "noises", default="0.01,0.03,0.1,0.3,1", show_default=True,
              help="Rotational diffusion D_r values, rad^2/s (comma-separated).")
@click.option("--k", "ks", default="3,7", show_default=True, help="K values.")
@click.option("--n", "sizes", default="100,1000,10000,100000", show_default=True,
              help="Flock sizes, at the scenario's density.")
@click.option("--seeds", type=click.IntRange(min=1), default=2, show_default=True)
@click.option("--large-from", type=click.IntRange(min=2), default=5000, show_default=True,
              help="Flocks of at least this many agents run on the large engine (its noise "
                   "is the exact engine's, bit for bit).")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a scenario value, e.g. --set duration=\"40 s\".")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path),
              default=Path("results") / "order", show_default=True,
              help="Folder for order.nc and order.png.")
def order_cmd(scenario: str, noises: str, ks: str, sizes: str, seeds: int, large_from: int,
              overrides: tuple[str, ...], out: Path) -> None:
    """TVA's order-disorder picture: steady polarization (second half of the run, from an
    ordered start) against turning noise D_r and K, for flock sizes up to 10^5."""
    import xarray as xr
    from rich.table import Table

    from biosteer.analysis.order import critical_noise, order_study
    from biosteer.io.netcdf import save_result
    from biosteer.runs import run
    from biosteer.scenarios.spec import Scenario, load_scenario
    from biosteer.sweeps.runner import SummaryRecorder
    from biosteer.viz.order import save_order_figure

    d_r = [float(v) for v in noises.split(",") if v.strip()]
    k_values, n_values = _numbers(ks, int, "--k"), _numbers(sizes, int, "--n")
    if not d_r or any(not v >= 0 for v in d_r):
        raise click.BadParameter("noise values must be >= 0 rad^2/s", param_hint="--noise")

    def one(case: Scenario) -> xr.Dataset:
        if case.n_agents >= large_from:
            return run(case, engine="large", groups=False, recorder=SummaryRecorder())
        return run(case, recorder=SummaryRecorder())

    with user_errors():
        sc = load_scenario(scenario, overrides)
        if sc.law != "tva":
            raise ValueError(f"law.name: the order study is for TVA, got {sc.law!r}")
        total = len(k_values) * len(d_r) * len(n_values) * seeds
        with study_runs(sc.name, total, out, f"order large_from={large_from}") as runs:
            study = order_study(sc, k_values, d_r, n_values, range(seeds), runs.wrap(one))
    save_result(study, out / "order.nc")
    runs.finish()
    table = Table(title="steady polarization, mean over seeds")
    table.add_column("K")
    table.add_column("D_r (rad^2/s)")
    for n in n_values:
        table.add_column(f"n = {n}")
    for k in k_values:
        for noise in d_r:
            p = study["polarization"].sel(k=k, noise=noise).mean("seed").values
            table.add_row(str(k), f"{noise:g}", *(f"{v:.3f}" for v in p))
    stdout.print(table)
    crit = critical_noise(study)
    for k in k_values:
        values = ", ".join(f"n = {n}: {float(crit.sel(k=k, n=n)):g}" for n in n_values)
        click.echo(f"K = {k}: first D_r with polarization < 0.5: {values}")
    click.echo(str(save_order_figure(study, out / "order.png")))
