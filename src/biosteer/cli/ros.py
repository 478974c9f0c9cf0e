"""``biosteer deploy``, ``biosteer testbed`` and ``biosteer log2nc``: robots over ROS 2."""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

import click

from biosteer.cli.common import (
    check_toml_file,
    exit_past_native_threads,
    require,
    user_errors,
)

DEPLOY_NODE, TESTBED_NODE, ESTOP_NODE = "biosteer_deploy", "biosteer_testbed", "biosteer_estop"
"""The ROS 2 node names of the three commands' participants (``ros2 node list``)."""

_SET = click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
                    help="Override a LAB.toml value, e.g. --set dds.domain_id=7.")
_VIEW = click.option("--view", is_flag=True,
                     help="Serve the live Rerun web viewer on 127.0.0.1 and print its URL.")
_RRD = click.option("--rrd", type=click.Path(dir_okay=False, path_type=Path), default=None,
                    help="Also record the viewer stream to this .rrd file.")


def _writable(option: str, path: Path | None) -> None:
    """Refuse, before any robot moves, an output file that could not be written at the end."""
    if path is None:
        return
    folder = path.expanduser().resolve().parent
    if not folder.is_dir():
        raise ValueError(f"{option}: no folder {str(folder)!r} to write {path.name!r} into")
    if not os.access(folder, os.W_OK):
        raise ValueError(f"{option}: cannot write into {str(folder)!r}")


def _duration(value: str | None, option: str = "--duration") -> float | None:
    from biosteer.units import TIME, to_si

    if value is None:
        return None
    seconds = to_si(value, TIME, option)
    if not seconds >= 0:
        raise ValueError(f"{option}: must be >= 0 s (0 = until stopped), got {value}")
    return seconds


def _viewer(names: Any, view: bool, rrd: Path | None) -> Any:
    if not view and rrd is None:
        return None
    from biosteer.runtime.viewer import RerunViewer

    viewer = RerunViewer(names, serve=view, rrd=rrd)
    if view:
        click.echo(f"viewer: {viewer.url}", err=True)
    return viewer


@click.command("deploy")
@click.argument("lab", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@_SET
@click.option("--duration", default=None, metavar="TIME",
              help="How long to run, e.g. 90, '90 s', '2 min' (default: the lab's); 0 runs "
                   "until Ctrl-C / SIGTERM.")
@click.option("--wait", "wait_s", default="30 s", show_default=True, metavar="TIME",
              help="How long to wait for every robot's first pose.")
@click.option("--lost-timeout", "lost_s", default="2 s", show_default=True, metavar="TIME",
              help="A robot without a fresh pose this long is reported (its watchdog has "
                   "long stopped it); every robot without one this long ends the run (exit 3).")
@click.option("--log", "log_path", type=click.Path(path_type=Path), default=None,
              help="MCAP log of every tick: FILE.mcap, or a rosbag2 folder (a name without "
                   ".mcap: DIR/DIR_0.mcap + metadata.yaml for `ros2 bag play`); never over an "
                   "earlier log, and {time} in it is the start time. Default: [log] path of the "
                   "lab file; \"\" for none.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also save the run as a NetCDF results file (never over an earlier one; "
                   "{time} in it is the start time).")
@_VIEW
@_RRD
def deploy_cmd(lab: Path, overrides: tuple[str, ...], duration: str | None, wait_s: str,
               lost_s: str, log_path: Path | None, out: Path | None, view: bool,
               rrd: Path | None) -> None:
    """Run the law of LAB (a LAB.toml) on its robots over ROS 2 / DDS.

    Every robot gets a zero command when the run ends, on Ctrl-C, SIGTERM or any error.
    A run with a duration that is interrupted exits with 130 (SIGINT) or 143 (SIGTERM); a run
    until stopped (duration 0) ends cleanly on the first Ctrl-C, with its summary, --out file
    and log (0 also when stopped before the first poses). Exit code 3: every pose was lost
    (e.g. the motion capture or test-bed died); 4: DDS failed mid-run (every robot still
    reachable was sent zero).
    """
    require("deploy", "cyclonedds", "mcap", "mcap_ros2")
    if view or rrd is not None:
        require("--view / --rrd", "rerun")
    from biosteer.robots.safety import Shutdown
    from biosteer.runtime import dds
    from biosteer.runtime.bag import TIME_FIELD, run_log_path, with_start_time
    from biosteer.runtime.deploy import LostPoses, StoppedBeforeStart, deploy
    from biosteer.runtime.lab import load_lab
    from biosteer.runtime.lab_checks import check_lab
    from biosteer.runtime.ros2_backend import EXIT_DDS_FAILURE, DdsFailure
    from biosteer.units import TIME, to_si

    with user_errors():
        check_toml_file(lab, "lab")
        spec = load_lab(lab, overrides)
        check_lab(spec)
        if spec.pose_source.kind != "ros2":
            require(f"pose_source.kind = {spec.pose_source.kind!r}", "motioncapture")
            exit_past_native_threads()  # its C++ client threads would abort a normal exit
        run_for = _duration(duration)
        wait = to_si(wait_s, TIME, "--wait")
        lost = to_si(lost_s, TIME, "--lost-timeout")
        if not 0 < lost <= 600:
            raise ValueError(f"--lost-timeout: must be in (0, 600] s, got {lost_s}")
        if not wait > 0:
            raise ValueError(f"--wait: must be > 0 s, got {wait_s}")
        started = time.time()  # {time} in --out and --log: one stamp for both
        if out is not None:  # a robot run's results, which no rerun gives again
            out = with_start_time(out, started)
            if out.exists():
                raise ValueError(f"--out: {str(out)!r} holds an earlier run's results, which "
                                 f"would be lost; give another path, or put {TIME_FIELD} in it")
        _writable("--out", out)
        mcap = run_log_path(spec.log.path, log_path, "--log", started)  # --log "": None
        _writable("--log", mcap)
    until_stopped = (spec.duration if run_for is None else run_for) == 0
    dds.set_node(DEPLOY_NODE)
    viewer = _viewer(spec.names, view, rrd)
    click.echo(f"deploy: waiting up to {wait:g} s for the first pose of {len(spec.names)} "
               f"robots ({', '.join(spec.names)}) on DDS domain {spec.dds.domain_id}"
               + ("; then running until Ctrl-C" if until_stopped else ""), err=True)
    from biosteer.cli.status import StatusLine

    status = StatusLine(spec.names)
    try:
        with user_errors():
            try:
                ds = deploy(spec, duration=run_for, log_path=mcap or "", viewer=viewer,
                            start_timeout=wait, lost_timeout=lost, on_tick=status)
            finally:
                status.close()
        if ds.attrs.get("stopped_by"):
            click.echo(f"deploy: {ds.attrs['stopped_by']} after "
                       f"{float(ds['time'].values[-1]):.2f} s; every robot stopped", err=True)
        _summarise(ds)
        if out is not None:
            from biosteer.io.netcdf import save_result

            click.echo(str(save_result(ds, out)))
        if mcap is not None:
            click.echo(f"log: {mcap}")
        if view:
            _serve_until_interrupted()
    except LostPoses as err:
        click.echo(f"deploy: {err}", err=True)
        if err.dataset is not None:
            _summarise(err.dataset)
        if out is not None and err.dataset is not None:
            from biosteer.io.netcdf import save_result

            click.echo(f"the run up to then: {save_result(err.dataset, out)}")
        sys.exit(3)
    except StoppedBeforeStart as err:
        click.echo(f"deploy: {err}", err=True)
        sys.exit(0)
    except DdsFailure as err:
        click.echo(str(err), err=True)
        sys.exit(EXIT_DDS_FAILURE)
    except Shutdown as err:
        click.echo(f"deploy: {err}; every robot stopped", err=True)
        sys.exit(130 if err.signum == signal.SIGINT else 143)
    except RuntimeError as err:
        raise click.ClickException(str(err)) from None
    finally:
        if viewer is not None:
            viewer.close()


def _summarise(ds: Any) -> None:
    from biosteer.runtime.deploy import TimingSummary

    for line in TimingSummary.of(ds).lines():
        click.echo(line)
    final = [f"polarization {float(ds['polarization'].values[-1]):.4f}"]
    if "flock_contrast" in ds:
        final.append(f"Theta {float(ds['flock_contrast'].values[-1]):.4g}")
    if "n_groups" in ds:
        final.append(f"groups {int(ds['n_groups'].values[-1])}")
    click.echo("final " + ", ".join(final))
    if "watchdog_ticks" in ds:
        names = str(ds.attrs.get("robots", "")).split(",")
        stopped = [f"{n} {int(k)}" for n, k in zip(names, ds["watchdog_ticks"].values,
                                                      strict=False) if k]
        click.echo(f"stopped by watchdog (ticks)  {', '.join(stopped) or 'none'}")
        if "sonar_held_ticks" in ds:
            held = [f"{n} {int(k)}" for n, k in zip(names, ds["sonar_held_ticks"].values,
                                                      strict=False) if k]
            click.echo(f"held, no sonar (ticks)       {', '.join(held) or 'none'}")
        click.echo(f"stopped by e-stop (ticks)    {int(ds.attrs.get('estop_ticks', 0))}")
    if "pose_rejections" in ds:
        causes = [str(c) for c in ds["rejection_cause"].values]
        names = str(ds.attrs.get("robots", "")).split(",")
        rows = []
        for name, counts in zip(names, ds["pose_rejections"].values, strict=False):
            parts = [f"{c} {int(k)}" for c, k in zip(causes, counts, strict=True) if k]
            if parts:
                rows.append(f"  {name}: {', '.join(parts)}")
        click.echo("pose samples rejected" + ("" if rows else "  none"))
        for row in rows:
            click.echo(row)


def _serve_until_interrupted() -> None:
    """Keep the viewer up until SIGINT or SIGTERM."""
    import time

    def handler(_signum: int, _frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    click.echo("viewer: still serving, Ctrl-C to stop", err=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)


@click.command("testbed")
@click.argument("lab", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@_SET
@click.option("--duration", default=None, metavar="TIME",
              help="How long to run, e.g. 60, '60 s', '2 min' (default or 0: until SIGINT / "
                   "SIGTERM).")
@_VIEW
@_RRD
def testbed_cmd(lab: Path, overrides: tuple[str, ...], duration: str | None, view: bool,
                rrd: Path | None) -> None:
    """The virtual test-bed of LAB as a ROS 2 node: poses, sonar, obeys cmd_vel."""
    require("testbed", "cyclonedds")
    if view or rrd is not None:
        require("--view / --rrd", "rerun")
    from biosteer.runtime import dds
    from biosteer.runtime.lab import load_lab
    from biosteer.runtime.lab_checks import check_lab
    from biosteer.runtime.testbed_node import TestbedNode

    with user_errors():
        check_toml_file(lab, "lab")
        spec = load_lab(lab, overrides)
        check_lab(spec)
        run_for = _duration(duration) or math.inf
        dds.configure(spec.dds)
        dds.set_node(TESTBED_NODE)
        node = TestbedNode(spec)
    stop = threading.Event()

    def handler(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    viewer = _viewer(spec.names, view, rrd)
    every = max(1, round(spec.testbed.pose_rate / spec.rate))

    def on_step(n: TestbedNode, t: float) -> None:
        if viewer is not None and n.steps % every == 0:
            truth = n.true_poses()
            viewer.log_state(t, truth.position, truth.heading)

    click.echo(f"testbed: {len(spec.robots)} robots on DDS domain {spec.dds.domain_id}, "
               f"poses at {spec.testbed.pose_rate:g} Hz", err=True)
    try:
        node.run(run_for, stop, on_step)
    finally:
        if viewer is not None:
            viewer.close()
    click.echo(f"testbed: stopped after {node.steps} steps; pose samples dropped by fault "
               f"injection: {node.faults.dropped}", err=True)


@click.command("log2nc")
@click.argument("log", type=click.Path(exists=True, path_type=Path))
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="NetCDF file, new (default: LOG with .nc).")
def log2nc_cmd(log: Path, out: Path | None) -> None:
    """Convert an MCAP log of `biosteer deploy` (complete or cut short; a file or a rosbag2
    folder) to a results file. An existing file is never replaced: `deploy --log run.mcap
    --out run.nc` writes the default name itself, with what the log lacks (the safety audit)."""
    require("log2nc", "mcap", "mcap_ros2")
    from biosteer.io.netcdf import save_result
    from biosteer.runtime.mcap_log import log_to_dataset

    target = out if out is not None else log.with_suffix(".nc")
    with user_errors():
        if target.exists():
            raise ValueError(f"--out: {str(target)!r} exists (deploy's own results of this run, "
                             "perhaps), which would be lost; give another path with --out")
        ds = log_to_dataset(log)
    path = save_result(ds, target)
    click.echo(f"{ds.sizes['time']} ticks, {ds.sizes['agent']} robots -> {path}")


def replay(ds: Any, view: bool, rrd: Path | None) -> None:
    """Stream a results Dataset to the viewer (``biosteer run --view``); with ``view``, keep
    serving on 127.0.0.1 until Ctrl-C."""
    names = [f"a{i}" for i in range(ds.sizes["agent"])]
    viewer = _viewer(names, view, rrd)
    if viewer is None:
        return
    try:
        viewer.log_dataset(ds)
        if view:
            _serve_until_interrupted()
    finally:
        viewer.close()


@click.command("estop")
@click.argument("action", type=click.Choice(["engage", "release"]))
@click.argument("lab", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@_SET
@click.option("--wait", "wait_s", default="3 s", show_default=True, metavar="TIME",
              help="release: how long to wait for the controllers to be discovered.")
def estop_cmd(action: str, lab: Path, overrides: tuple[str, ...], wait_s: str) -> None:
    """Engage or release the latched e-stop of LAB's controllers.

    engage: publishes true on the [estop] topic (reliable, transient local): every running
    controller stops every robot at once and stays stopped; a controller started later while
    this command runs sees it too. It holds until a release, then exits (Ctrl-C stops holding
    for controllers started later; running ones stay stopped).
    release: publishes the release on TOPIC/release; a false on the e-stop topic alone never
    releases.
    """
    import time

    require("estop", "cyclonedds")
    from biosteer.runtime import dds
    from biosteer.runtime.lab import load_lab
    from biosteer.runtime.lab_checks import check_lab
    from biosteer.runtime.messages import Bool
    from biosteer.runtime.ros2_backend import release_topic
    from biosteer.units import TIME, to_si

    with user_errors():
        check_toml_file(lab, "lab")
        spec = load_lab(lab, overrides)
        check_lab(spec)
        wait = to_si(wait_s, TIME, "--wait")
        dds.configure(spec.dds)
        dds.set_node(ESTOP_NODE)
        topic = spec.estop.topic
        if action == "engage":
            out = dds.writer(spec.dds, topic, Bool, dds.latched_qos())
            releases = dds.reader(spec.dds, release_topic(topic), Bool, dds.reliable_qos())
        else:
            out = dds.writer(spec.dds, release_topic(topic), Bool, dds.reliable_qos())
    stop = threading.Event()

    def handler(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    if action == "engage":
        out.write(Bool(True))
        click.echo(f"estop: engaged on {topic} (DDS domain {spec.dds.domain_id}); holding it "
                   f"for controllers started later until `biosteer estop release`", err=True)
        while not stop.is_set():
            if any(getattr(s.sample_info, "valid_data", True) and s.data
                   for s in releases.take(N=16)):
                out.write(Bool(False))  # controllers started from now on are not engaged
                time.sleep(0.3)
                click.echo("estop: released; no longer held", err=True)
                return
            stop.wait(0.05)
        click.echo("estop: no longer held for controllers started later; running ones stay "
                   "stopped until released", err=True)
        return
    end = time.monotonic() + wait
    while time.monotonic() < end and not out.get_matched_subscriptions() and not stop.is_set():
        time.sleep(0.05)
    time.sleep(min(0.5, wait))  # let the other controllers match too
    readers = len(out.get_matched_subscriptions())
    for _ in range(3):
        out.write(Bool(True))
        time.sleep(0.1)
    time.sleep(0.3)
    click.echo(f"estop: release sent on {release_topic(topic)} to {readers} reader(s)", err=True)
