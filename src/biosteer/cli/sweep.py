"""``biosteer sweep SWEEP.toml``: many runs as Dask tasks, summarised into one Zarr store."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from biosteer.cli.common import check_toml_file, console, progress_bar, require, user_errors

INTERRUPTED = 130


@click.command("sweep")
@click.argument("sweep_file", metavar="SWEEP.toml",
                type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--scheduler", default=None, metavar="ADDR",
              help="A running Dask scheduler, e.g. tcp://127.0.0.1:8786 "
                   "(default: a local cluster on 127.0.0.1).")
@click.option("--workers", default=2, show_default=True, type=click.IntRange(min=0),
              help="Worker processes of the local cluster; 0 runs in this process.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output folder (default: results/sweeps/<sweep name>).")
@click.option("--dashboard", default=None, metavar="HOST:PORT",
              help="Serve the local cluster's dashboard there, e.g. 127.0.0.1:8787 (needs "
                   "bokeh and --workers >= 1; its URL is printed on stderr).")
@click.option("--no-figures", is_flag=True, help="Do not draw the sweep's figures.")
def sweep_cmd(sweep_file: Path, scheduler: str | None, workers: int, out: Path | None,
              dashboard: str | None, no_figures: bool) -> None:
    """Run every run of SWEEP.toml not already in OUT/results.zarr.

    Re-running the same command resumes: finished runs are skipped. Ctrl-C keeps every
    finished run (exit code 130). When all runs are done, draws OUT/figures/*.png.
    """
    require("sweep", "zarr", "dask", "distributed")
    if dashboard is not None:
        require("--dashboard", "bokeh")
    from biosteer.sweeps.figures import save_sweep_figures
    from biosteer.sweeps.runner import check_dashboard, is_loopback, run_sweep
    from biosteer.sweeps.spec import load_sweep
    from biosteer.sweeps.store import open_results

    with user_errors():
        check_toml_file(sweep_file, "sweep")
        host = check_dashboard(dashboard, scheduler, workers)
        sweep = load_sweep(sweep_file)
    if host is not None and not is_loopback(host):
        click.echo(f"warning: --dashboard {dashboard} is reachable from the network, not only "
                   f"this machine; use 127.0.0.1:PORT to keep it local", err=True)
    if sweep.scenarios and sweep.scenarios[0].testbed is not None:
        click.echo(f"{sweep.name}: runs the ideal simulation of {sweep.base}; its "
                   f"[testbed] table (robots) is not used", err=True)
    folder = out if out is not None else Path("results") / "sweeps" / sweep.name
    where = scheduler or ("this process" if workers == 0 else f"{workers} local workers")
    console.print(f"{sweep.name}: {sweep.n_runs} runs over "
                  f"{', '.join(p.key for p in sweep.parameters)} on {where} -> {folder}")
    with user_errors(), progress_bar(sweep.name, sweep.n_runs, unit="runs") as update:
        report = run_sweep(sweep, folder, scheduler=scheduler, workers=workers,
                           dashboard=dashboard, progress=update,
                           on_dashboard=lambda url: click.echo(f"dashboard: {url}", err=True))
    console.print(f"{report.done} of {report.total} runs done "
                  f"({report.written} now, {report.done_before} before)")
    for index, error in list(report.failed.items())[:5]:
        console.print(f"run {index} failed: {error}")
    click.echo(str(folder / "results.zarr"))
    if report.interrupted:
        console.print("interrupted: finished runs are kept; run the same command to resume")
        sys.exit(INTERRUPTED)
    if report.failed:
        raise click.ClickException(f"{len(report.failed)} runs failed; run again to retry them")
    if not no_figures:
        for path in save_sweep_figures(open_results(folder), folder / "figures",
                                       sweep.figures.x or None, sweep.figures.y or None):
            click.echo(str(path))
