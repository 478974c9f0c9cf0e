"""Helpers shared by CLI commands: error reporting, progress bars, summary tables."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import click
import xarray as xr
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from biosteer.config.errors import ConfigError

console = Console(stderr=True)  # progress and summaries: stdout stays for paths and data
stdout = Console()


class BiosteerClickError(click.ClickException):
    """A user-facing error: printed without a traceback, exit code 2."""

    exit_code = 2


@contextmanager
def user_errors() -> Iterator[None]:
    """Turn configuration and input errors into clean CLI errors."""
    try:
        yield
    except (ConfigError, ValueError, KeyError, FileNotFoundError) as err:
        if os.environ.get("BIOSTEER_DEBUG"):
            raise
        message = err.args[0] if isinstance(err, KeyError) and err.args else str(err)
        raise BiosteerClickError(str(message)) from None


@contextmanager
def progress_bar(description: str, total: int) -> Iterator[Callable[[int, int], None]]:
    """A rich progress bar on stderr; yields ``update(done, total)``."""
    columns = (TextColumn("{task.description}"), BarColumn(),
               TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*columns, console=console) as bar:
        task = bar.add_task(description, total=total)
        every = max(total // 200, 1)
        last = [0]

        def update(done: int, _total: int) -> None:
            # redraw about 200 times per run, whatever steps the caller's count takes
            if done - last[0] >= every or done >= _total:
                last[0] = done
                bar.update(task, completed=done)

        yield update


def summary_table(ds: xr.Dataset, title: str) -> Table:
    """Final Theta, polarization and number of groups (when recorded) of a result."""
    table = Table(title=title)
    table.add_column("quantity")
    table.add_column("final value", justify="right")
    rows: list[tuple[str, Any]] = [
        ("agents recorded", ds.sizes["agent"]),
        ("simulated time [s]", f"{float(ds['time'][-1]):.2f}"),
    ]
    if "flock_contrast" in ds:
        theta = float(ds["flock_contrast"][-1])
        # Theta >= 0; 1 - x_i . x_N of aligned agents can round to -1e-16 each
        shown = f"{0.0:.3e} (round-off {theta:.0e})" if -1e-9 < theta < 0 else f"{theta:.3e}"
        rows.append(("Theta = sum_i Theta_i", shown))
    rows.append(("polarization |mean x_i|", f"{float(ds['polarization'][-1]):.4f}"))
    if "n_groups" in ds:
        rows.append(("groups (K-NN graph)", int(ds["n_groups"][-1])))
    for name, value in rows:
        table.add_row(escape(name), str(value))
    return table
