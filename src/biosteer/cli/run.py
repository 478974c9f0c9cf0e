"""``biosteer run``, ``biosteer scenarios`` and ``biosteer plot``."""

from __future__ import annotations

import time
from pathlib import Path

import click

from biosteer.cli.common import (
    check_toml_file,
    console,
    progress_bar,
    reads_in_this_thread,
    require,
    stdout,
    summary_table,
    user_errors,
)

RUN_FLAGS = {"engine": "--engine", "backend": "--backend", "store": "--store",
             "decimate": "--decimate", "groups": "--no-groups"}
"""The flags of ``run``'s options, for the checks ``biosteer.runs`` owns."""


def figures_folder(store: Path) -> Path:
    """Where the figures of the Zarr store ``X.zarr`` go: ``X-figures/`` beside it."""
    return store.with_name(store.name.removesuffix(".zarr") + "-figures")


def default_folder(name: str, store: Path | None) -> Path:
    """The one rule for outputs: a run writes into ``results/<name>/`` (``--out`` changes
    it), with its figures beside its ``result.nc``; a run streamed to ``--store X.zarr``
    writes its figures and ``scenario.toml`` into ``X-figures/`` beside the store, as
    ``plot X.zarr`` does."""
    return figures_folder(store) if store is not None else Path("results") / name


@click.command("run")
@click.argument("scenario")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a scenario value, e.g. --set law.k=1 --set 'speed.value=\"80 mm/s\"'.")
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output folder (default: results/<scenario name>; with --store X.zarr: "
                   "X-figures/ beside the store).")
@click.option("--no-figures", is_flag=True, help="Only write result.nc.")
@click.option("--view", is_flag=True,
              help="Replay the run in the Rerun web viewer on 127.0.0.1 (Ctrl-C ends).")
@click.option("--rrd", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Save the viewer recording to this .rrd file.")
@click.option("--backend", type=click.Choice(["ideal", "kinematic", "mujoco"]), default=None,
              help="ideal: the exact simulation; kinematic / mujoco: simulated robots. "
                   "Default: the scenario's [testbed] backend if it has one, else ideal.")
@click.option("--engine", type=click.Choice(["exact", "large"]), default="exact",
              show_default=True,
              help="large: the numba grid engine for big TVA and ISM flocks (same results to "
                   "round-off); always ideal agents, even for a scenario with a [testbed] table.")
@click.option("--store", type=click.Path(path_type=Path), default=None,
              help="With --engine large: stream the history to this Zarr store (a folder "
                   "X.zarr, replaced if it holds a run's store; anything else there is "
                   "refused) instead of OUT/result.nc.")
@click.option("--decimate", type=click.IntRange(min=1), default=1, show_default=True,
              help="With --store: keep every N-th agent's trajectory (Theta and polarization "
                   "stay per step for the whole flock).")
@click.option("--no-groups", is_flag=True,
              help="With --engine large: skip labelling communication groups at each recorded "
                   "step (for 1e6 agents 40-80 ms per record on 2 cores); no group / "
                   "n_groups then.")
def run_cmd(scenario: str, overrides: tuple[str, ...], out: Path | None, no_figures: bool,
            view: bool, rrd: Path | None, backend: str | None, engine: str,
            store: Path | None, decimate: int, no_groups: bool) -> None:
    """Run SCENARIO (a built-in name, see `biosteer scenarios`, or a TOML file).

    Writes OUT/result.nc (NetCDF, labelled arrays), OUT/scenario.toml and paper-style figures
    (trajectories with initial/final heading arrows and final-position dots, Theta(t)).
    """
    from biosteer.io.netcdf import save_result
    from biosteer.runs import execute, plan_run
    from biosteer.runs.entry import check_run_options
    from biosteer.scenarios.spec import load_scenario
    from biosteer.viz.trajectories import save_run_figures

    with user_errors():  # before the optional dependencies are asked for
        check_run_options(engine, backend or "ideal", store, decimate, not no_groups,
                          names=RUN_FLAGS)
    if engine == "large":
        require("--engine large", "numba")
    if store is not None:
        require("--store", "zarr")
    if backend == "mujoco":
        require("--backend mujoco", "mujoco")
    if view or rrd is not None:
        require("--view / --rrd", "rerun")
    with user_errors():
        if Path(scenario).is_file():
            check_toml_file(scenario, "scenario")
        sc = load_scenario(scenario, overrides)
        plan = plan_run(sc, engine=engine, backend=backend or "scenario", store=store,
                        decimate=decimate, groups=not no_groups)
    steps = plan.steps
    folder = out if out is not None else default_folder(sc.name, store)
    start = time.perf_counter()
    with user_errors(), progress_bar(f"{sc.name}: {plan.label}", steps) as update:
        ds = execute(plan, progress=update)
    elapsed = time.perf_counter() - start
    folder.mkdir(parents=True, exist_ok=True)  # only for a run that ran: none left if refused
    path = store if store is not None else save_result(ds, folder / "result.nc")
    (folder / "scenario.toml").write_text(sc.to_toml())
    with reads_in_this_thread():
        written = [] if no_figures else save_run_figures(ds, folder)
        console.print(summary_table(ds, f"{sc.name} ({steps} steps in {elapsed:.2f} s)"))
    for item in [path, *written]:
        click.echo(str(item))
    if view or rrd is not None:
        from biosteer.cli.ros import replay

        replay(ds, view, rrd)


@click.command("scenarios")
@click.option("--show", metavar="NAME", default=None, help="Print the TOML of one scenario.")
def scenarios_cmd(show: str | None) -> None:
    """List the built-in scenarios (or print one with --show NAME)."""
    from rich.table import Table

    from biosteer.scenarios.registry import builtin_names, builtin_text
    from biosteer.scenarios.spec import loads_scenario

    if show is not None:
        with user_errors():
            click.echo(builtin_text(show).strip())
        return
    table = Table(title="built-in scenarios")
    for column in ("name", "law", "agents", "dim", "description"):
        table.add_column(column)
    for name in builtin_names():
        sc = loads_scenario(builtin_text(name))
        table.add_row(name, sc.law, str(sc.n_agents), str(sc.dimension), sc.description)
    stdout.print(table)


@click.command("plot")
@click.argument("result", type=click.Path(exists=True, path_type=Path))
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder for the figures (default: RESULT's folder for a .nc file, "
                   "X-figures/ beside a store X.zarr).")
def plot_cmd(result: Path, out: Path | None) -> None:
    """Redraw the figures of a saved RESULT: a result.nc file or a .zarr store written by
    `biosteer run --engine large --store PATH.zarr`."""
    from biosteer.io.netcdf import load_result
    from biosteer.viz.trajectories import save_run_figures

    with user_errors():
        if result.is_dir():
            from biosteer.io.zarr_store import open_result_zarr

            try:
                ds = open_result_zarr(result)
            except (OSError, ValueError, KeyError) as err:
                raise ValueError(f"RESULT: {result} is a folder but not a result Zarr store "
                                 f"(from run --engine large --store); expected a .nc file or "
                                 f".zarr store ({err})") from None
        else:
            ds = load_result(result)
    folder = out if out is not None else (
        figures_folder(result) if result.is_dir() else result.parent)
    with reads_in_this_thread():
        written = save_run_figures(ds, folder)
    for item in written:
        click.echo(str(item))
