"""Run a sweep's pending runs as Dask tasks and write each result as it arrives.

The client is the only writer of the store (``biosteer.sweeps.store``); workers only simulate
and summarise. Lossless by construction:

- a re-run skips every run flagged done in the store;
- a task on a worker that dies is rescheduled by the Dask scheduler on another worker; a task
  that raises is retried once, and runs that still fail are reported and stay pending;
- Ctrl-C stops the client after writing every result already back (a store write in progress
  finishes first: SIGINT is held back during writes), cancels the rest and closes the cluster.

Runs are batched into tasks of about ``TASK_SECONDS`` of estimated work, as Dask adds ~2 ms
per task and small flocks run in tens of milliseconds.
"""

from __future__ import annotations

import contextlib
import importlib.util
import ipaddress
import logging
import math
import signal
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from biosteer import __version__
from biosteer.config.errors import ConfigError
from biosteer.geometry.state import AgentState
from biosteer.laws.base import Controls, polarization
from biosteer.runs import run
from biosteer.scenarios.spec import Scenario, loads_scenario
from biosteer.simulate.engine import n_steps_for
from biosteer.sweeps.metrics import MetricSettings, summarise
from biosteer.sweeps.spec import Sweep
from biosteer.sweeps.store import RunResult, SweepStore

TASK_SECONDS = 0.25
"""Target work per Dask task, s (FIELD-NOTES: tasks should be >= ~100 ms)."""

DRAIN_SECONDS = 10.0
"""After Ctrl-C, how long to wait for each finished task's result to come back, s."""

CONNECT_SECONDS = 20.0
"""How long to try to reach a ``--scheduler``, s."""

WORKER_WAIT_SECONDS = 60.0
"""How long to wait for a ``--scheduler`` to have at least one worker, s."""

ProgressFn = Callable[[int, int], None]


class SummaryRecorder:
    """A ``Recorder`` that keeps only the flock's scalar series (``polarization`` and the
    law's scalar diagnostics, e.g. ``flock_contrast``, ``n_groups``): what the metrics need,
    in O(records) memory whatever the flock size."""

    def __init__(self) -> None:
        self._time: list[float] = []
        self._series: dict[str, list[Any]] = {}
        self._attrs: dict[str, Mapping[str, str]] = {}
        self._n = 0

    def record(self, slot: int, state: AgentState, controls: Controls) -> None:
        self._time.append(state.time)
        self._n = state.n
        self._series.setdefault("polarization", []).append(polarization(state.frame[:, 0]))
        for name, diag in controls.diagnostics.items():
            if diag.dims == ():
                self._series.setdefault(name, []).append(diag.values)
                self._attrs[name] = diag.attrs

    def finish(self, attrs: Mapping[str, Any]) -> xr.Dataset:
        data = {name: ("time", np.asarray(values), dict(self._attrs.get(name, {})))
                for name, values in self._series.items()}
        coords = {"time": ("time", np.asarray(self._time), {"units": "s"}),
                  "agent": np.arange(self._n)}
        return xr.Dataset(data, coords=coords, attrs=dict(attrs))


def run_one(index: int, scenario_toml: str, settings: MetricSettings, keep: bool
            ) -> RunResult:
    """Simulate one run and summarise it (pure apart from the clock read for ``seconds``)."""
    start = time.perf_counter()
    sc = loads_scenario(scenario_toml)
    ds = run(sc, recorder=None if keep else SummaryRecorder())
    metrics = summarise(ds, settings)
    return RunResult(index, metrics, time.perf_counter() - start, ds if keep else None)


def run_batch(batch: Sequence[tuple[int, str]], settings: MetricSettings, keep: bool
              ) -> list[RunResult]:
    """The Dask task: ``run_one`` for each ``(index, scenario TOML)`` of ``batch``."""
    return [run_one(index, text, settings, keep) for index, text in batch]


def estimated_seconds(sc: Scenario) -> float:
    """Rough single-core cost of a run, s: ~0.6 ms per step plus ~2 us per agent-step
    (the plain numpy engine on a 2-core machine)."""
    return n_steps_for(sc.duration, sc.dt) * (6e-4 + 2e-6 * sc.n_agents)


def plan_batches(sweep: Sweep, pending: Sequence[int], workers: int) -> list[list[int]]:
    """Group consecutive pending runs into tasks of about ``TASK_SECONDS`` (or exactly
    ``sweep.runs_per_task`` runs), keeping at least two tasks per worker where possible."""
    if sweep.runs_per_task is not None:
        size = sweep.runs_per_task
        return [list(pending[i:i + size]) for i in range(0, len(pending), size)]
    cap = max(1, math.ceil(len(pending) / (2 * max(workers, 1))))
    batches: list[list[int]] = []
    current: list[int] = []
    cost = 0.0
    for index in pending:
        current.append(index)
        cost += estimated_seconds(sweep.scenarios[index])
        if cost >= TASK_SECONDS or len(current) >= cap:
            batches.append(current)
            current, cost = [], 0.0
    if current:
        batches.append(current)
    return batches


@dataclass
class SweepReport:
    """How an invocation of a sweep ended."""

    total: int
    done_before: int
    written: int = 0
    failed: dict[int, str] = field(default_factory=dict)
    interrupted: bool = False

    @property
    def done(self) -> int:
        return self.done_before + self.written

    @property
    def complete(self) -> bool:
        return self.done == self.total


@contextlib.contextmanager
def _sigint_held() -> Iterator[None]:
    """Hold Ctrl-C back until the block ends (only possible in the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if caught:
            raise KeyboardInterrupt


@contextlib.contextmanager
def _children_ignore_sigint() -> Iterator[None]:
    """Ignore SIGINT while worker processes start, so that they inherit the ignored signal:
    a terminal's Ctrl-C (sent to the whole process group) then reaches only the client,
    which writes what is back and closes the cluster in order. A Ctrl-C in this short window
    is lost."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class _Writer:
    """Writes results into the store and keeps the report and the progress callback."""

    def __init__(self, store: SweepStore, report: SweepReport, progress: ProgressFn | None):
        self.store, self.report, self.progress = store, report, progress

    def results(self, results: Sequence[RunResult]) -> None:
        fresh = [r for r in results if not self.store.is_done(r.run_index)]
        with _sigint_held():
            self.store.write(fresh)
            self.report.written += len(fresh)
        if self.progress is not None:
            for done in range(self.report.done - len(fresh) + 1, self.report.done + 1):
                self.progress(done, self.report.total)

    def failure(self, batch: Sequence[int], error: BaseException) -> None:
        for index in batch:
            self.report.failed[index] = f"{type(error).__name__}: {error}"


DASHBOARD_EXAMPLE = "127.0.0.1:8787"


def check_dashboard(dashboard: str | None, scheduler: str | None = None,
                    workers: int = 2) -> str | None:
    """Validate ``--dashboard HOST:PORT`` (port 1..65535; IPv6 as ``[::1]:8787``) for a local
    cluster; returns its host (None without a dashboard). Raises ``ConfigError`` naming
    ``--dashboard``."""
    if dashboard is None:
        return None
    if scheduler is not None:
        raise ConfigError("--dashboard: serves the local cluster's dashboard; a --scheduler "
                          "serves its own: drop --dashboard")
    if workers == 0:
        raise ConfigError("--dashboard: --workers 0 runs in this process, with no cluster "
                          "and no dashboard: drop --dashboard or use --workers >= 1")
    if dashboard.startswith("["):
        host, sep, port_text = dashboard[1:].partition("]:")
    else:
        host, sep, port_text = dashboard.rpartition(":")
        if ":" in host:
            sep = ""  # a bare IPv6 address: needs brackets
    port = int(port_text) if sep and port_text.isdigit() else 0
    if not host or not 1 <= port <= 65535:
        raise ConfigError(f"--dashboard: expected HOST:PORT with PORT in 1..65535 (IPv6 as "
                          f"[::1]:8787), e.g. {DASHBOARD_EXAMPLE}, got {dashboard!r}")
    if not have_bokeh():
        raise ConfigError("--dashboard: the Dask dashboard needs bokeh (pip install "
                          "'bokeh>=3.1'); install it or drop --dashboard")
    return host


def have_bokeh() -> bool:
    """Whether bokeh, which the Dask dashboard needs, is installed."""
    return importlib.util.find_spec("bokeh") is not None


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an IP address) is this machine's loopback only."""
    if host.lower() in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def run_sweep(
    sweep: Sweep,
    out: str | Path,
    *,
    scheduler: str | None = None,
    workers: int = 2,
    dashboard: str | None = None,
    progress: ProgressFn | None = None,
    on_dashboard: Callable[[str], None] | None = None,
) -> SweepReport:
    """Run every pending run of ``sweep`` and write the results into ``out``.

    Parameters
    ----------
    sweep : the validated sweep.
    out : output folder (the store ``results.zarr`` and, if kept, ``runs/*.nc``).
    scheduler : address of a running Dask scheduler (``tcp://127.0.0.1:8786``); None starts a
        ``LocalCluster`` on 127.0.0.1 with ``workers`` single-threaded worker processes.
    workers : worker processes of the local cluster; 0 runs in this process, without Dask.
    dashboard : address for the local cluster's dashboard (``127.0.0.1:8787``); None: none.
        Checked by ``check_dashboard``.
    progress : called as ``progress(done, total)`` at the start and once per run written.
    on_dashboard : called with the dashboard's URL once the local cluster serves it.

    Returns
    -------
    SweepReport; ``interrupted`` is True after Ctrl-C (finished results are all kept).
    """
    if workers < 0:
        raise ValueError(f"workers: must be >= 0, got {workers}")
    check_dashboard(dashboard, scheduler, workers)
    with SweepStore(sweep, out) as store:
        report = SweepReport(sweep.n_runs, store.n_done)
        if progress is not None:
            progress(report.done, report.total)
        pending = store.pending()
        if not pending:
            return report
        writer = _Writer(store, report, progress)
        try:
            if scheduler is None and workers == 0:
                _run_here(sweep, pending, writer)
            else:
                _run_on_dask(sweep, pending, writer, scheduler, workers, dashboard,
                             on_dashboard)
        except KeyboardInterrupt:
            report.interrupted = True
    return report


def _run_here(sweep: Sweep, pending: Sequence[int], writer: _Writer) -> None:
    for batch in plan_batches(sweep, pending, 1):
        try:
            results = run_batch(_payload(sweep, batch), sweep.metrics, sweep.keep_trajectories)
        except Exception as err:
            writer.failure(batch, err)
            continue
        writer.results(results)


def _payload(sweep: Sweep, batch: Sequence[int]) -> list[tuple[int, str]]:
    return [(i, sweep.scenarios[i].to_toml()) for i in batch]


def _run_on_dask(sweep: Sweep, pending: Sequence[int], writer: _Writer, scheduler: str | None,
                 workers: int, dashboard: str | None,
                 on_dashboard: Callable[[str], None] | None = None) -> None:
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    client = None
    futures: list[Any] = []
    try:
        if scheduler is None:
            # the scheduler's HTTP server (health, metrics; the dashboard only if asked for)
            # gets a free port on 127.0.0.1 rather than the shared default 8787. Workers log
            # only CRITICAL: at shutdown a worker's heartbeat can race the scheduler closing
            # and log a CommClosedError traceback that means nothing; a failing run still
            # reaches the client as its exception and is reported per run.
            try:
                with _children_ignore_sigint():
                    cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                           processes=True, host="127.0.0.1",
                                           dashboard_address=dashboard or "127.0.0.1:0",
                                           scheduler_kwargs={"dashboard": dashboard is not None},
                                           silence_logs=logging.CRITICAL)
            except Exception as err:  # distributed wraps any start failure in RuntimeError
                cause = err.__cause__ or err
                detail = f"{type(cause).__name__}: {cause}"
                if dashboard is not None:
                    raise ConfigError(f"--dashboard: the local cluster could not start with "
                                      f"its dashboard on {dashboard} ({detail})") from None
                raise ConfigError(f"--workers: the local Dask cluster could not start "
                                  f"({detail})") from None
            client = Client(cluster)
            if dashboard is not None and on_dashboard is not None:
                on_dashboard(str(cluster.dashboard_link))
        else:
            client = _connect(Client, scheduler)
        n_workers = max(1, len(client.scheduler_info()["workers"]))
        batches = plan_batches(sweep, pending, n_workers)
        token = uuid.uuid4().hex[:8]
        members = {}
        for batch in batches:
            future = client.submit(run_batch, _payload(sweep, batch), sweep.metrics,
                                   sweep.keep_trajectories, pure=False, retries=1,
                                   key=f"biosteer-sweep-{token}-{batch[0]}-{batch[-1]}")
            futures.append(future)
            members[future.key] = batch
        seen: set[str] = set()
        try:
            for future in as_completed(futures):
                _collect(future, members[future.key], writer)
                seen.add(future.key)
        except KeyboardInterrupt:
            for future in futures:
                if future.key not in seen and future.status == "finished":
                    _collect(future, members[future.key], writer, timeout=DRAIN_SECONDS)
            raise
    finally:
        if client is not None and futures:
            client.cancel(futures)
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def _connect(client_cls: Any, address: str) -> Any:
    """A client of the scheduler at ``address`` once it has a worker; errors name the
    option."""
    try:
        client = client_cls(address, timeout=CONNECT_SECONDS)
    except (OSError, TimeoutError) as err:
        raise ConfigError(f"--scheduler: no Dask scheduler answers at {address} ({err})"
                          ) from None
    try:
        client.wait_for_workers(1, timeout=WORKER_WAIT_SECONDS)
    except TimeoutError:
        client.close()
        raise ConfigError(f"--scheduler: the scheduler at {address} has had no worker for "
                          f"{WORKER_WAIT_SECONDS:g} s; start one with "
                          f"`dask worker {address}`") from None
    try:
        versions = client.run(biosteer_version)
    except Exception as err:
        client.close()
        raise ConfigError(f"--scheduler: the workers at {address} cannot run biosteer "
                          f"({type(err).__name__}: {err}); start them from the same "
                          f"environment") from None
    wrong = {w: v for w, v in versions.items() if v != __version__}
    if wrong:
        client.close()
        worker, version = next(iter(wrong.items()))
        raise ConfigError(f"--scheduler: worker {worker} has biosteer {version}, this "
                          f"client {__version__}; start the workers from the same environment")
    return client


def biosteer_version() -> str:
    """The biosteer version importable where this runs (asked of each worker)."""
    return __version__


def _collect(future: Any, batch: Sequence[int], writer: _Writer,
             timeout: float | None = None) -> None:
    # "lost": the batch had finished on a worker that died before its result was fetched;
    # the scheduler computes it again while this client holds the future, so wait for it
    if future.status in ("finished", "lost"):
        try:
            results = future.result(timeout=timeout)
        except TimeoutError:
            return
        except Exception as err:  # the recomputation failed: the task's own error
            writer.failure(batch, err)
            future.release()
            return
        writer.results(results)
    elif future.status == "error":
        writer.failure(batch, future.exception())
    else:
        writer.failure(batch, RuntimeError(f"task {future.key} ended {future.status}"))
    future.release()
