"""Helpers shared by CLI commands: error reporting, progress bars, summary tables."""

from __future__ import annotations

import importlib.util
import os
import tomllib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import click
import xarray as xr
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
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
def reads_in_this_thread() -> Iterator[None]:
    """dask's synchronous scheduler while the CLI reads a result store back (opened lazily, on
    dask): a few small slices need no thread pool, and dask first imports ``distributed`` to
    look for a client, which alone takes longer than the reads. Given as the function, not
    as ``"synchronous"``: dask looks for a client for any scheduler named by a string."""
    if importlib.util.find_spec("dask") is None:
        yield
        return
    import dask
    from dask.local import get_sync

    with dask.config.set(scheduler=get_sync):
        yield


@contextmanager
def progress_bar(description: str, total: int, unit: str = ""
                 ) -> Iterator[Callable[[int, int], None]]:
    """A rich progress bar on stderr; yields ``update(done, total)``. With a ``unit``
    ("runs") it counts them, "3/8 runs done, 5 left", instead of a percentage."""
    count = (MofNCompleteColumn(), TextColumn(f"{unit} done, {{task.fields[left]}} left")) \
        if unit else (TextColumn("{task.percentage:>3.0f}%"),)
    columns = (TextColumn("{task.description}"), BarColumn(), *count, TimeElapsedColumn(),
               TimeRemainingColumn())
    with Progress(*columns, console=console) as bar:
        task = bar.add_task(description, total=total, left=total)
        every = max(total // 200, 1)
        last = [0]

        def update(done: int, _total: int) -> None:
            # redraw about 200 times per run, whatever steps the caller's count takes
            if done - last[0] >= every or done >= _total:
                last[0] = done
                bar.update(task, completed=done, left=_total - done)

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


EXTRAS: dict[str, str] = {
    "zarr": "sweeps", "dask": "sweeps", "distributed": "sweeps", "bokeh": "sweeps",
    "cyclonedds": "ros", "mcap": "ros", "mcap_ros2": "ros", "motioncapture": "ros",
    "numba": "scale", "mujoco": "physics", "rerun": "viewer", "imageio_ffmpeg": "video",
}
"""Optional module -> the extra of ``pyproject.toml`` that installs it."""


def missing_extra(module: str) -> str | None:
    """The one-line message for an optional module that is not installed (None if it is)."""
    top = module.split(".")[0]
    if importlib.util.find_spec(top) is not None:
        return None
    extra = EXTRAS.get(top, "all")
    return (f"needs the optional package {top!r} (the [{extra}] extra): "
            f"pip install 'biosteer[{extra}]'")


def require(what: str, *modules: str) -> None:
    """Refuse, before any work starts, ``what`` when one of ``modules`` is missing: one line
    naming the extra to install (``BiosteerClickError``)."""
    for module in modules:
        message = missing_extra(module)
        if message is not None:
            raise BiosteerClickError(f"{what} {message}")


_KINDS = {
    "lab": ("a lab file (LAB.toml: [dds], [[robots]])", "biosteer deploy LAB.toml"),
    "sweep": ("a sweep file (SWEEP.toml: base, [parameters])", "biosteer sweep SWEEP.toml"),
    "scenario": ("a scenario file", "biosteer run SCENARIO.toml"),
}


def toml_kind(table: dict[str, Any]) -> str | None:
    """Which biosteer file a parsed TOML table looks like: lab, sweep, scenario or None."""
    if "robots" in table or "dds" in table:
        return "lab"
    if "base" in table or "parameters" in table:
        return "sweep"
    if any(k in table for k in ("extends", "dimension", "n_agents", "initial", "law")):
        return "scenario"
    return None


def check_toml_file(path: str | os.PathLike[str], expected: str) -> None:
    """ValueError (one line naming ``path``) unless ``path`` is UTF-8 TOML and does not look
    like another kind of biosteer file than ``expected`` (lab, sweep or scenario)."""
    where = os.fspath(path)
    data = Path(where).read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"{where}: not a TOML {expected} file (not UTF-8 text: byte "
                         f"0x{data[err.start]:02x} at offset {err.start})") from None
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{where}: not valid TOML ({err})") from None
    kind = toml_kind(table)
    if kind is not None and kind != expected:
        found, command = _KINDS[kind]
        raise ValueError(f"{where}: this is {found}, not {_KINDS[expected][0]}; use "
                         f"`{command.replace(command.split()[-1], where)}`")


_exit_hard = False


def exit_past_native_threads() -> None:
    """End this process with ``os._exit`` once the command is done (its output flushed): the
    motion-capture clients of ``motioncapture`` run C++ threads that a normal interpreter exit
    would destroy unjoined (``terminate called without an active exception``, SIGABRT, exit
    134, after the command's one-line error). ``biosteer.cli.main`` honours it."""
    global _exit_hard
    _exit_hard = True


def exits_hard() -> bool:
    """Whether ``exit_past_native_threads`` was called in this process."""
    return _exit_hard
