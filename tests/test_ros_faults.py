"""Fault injection and process deaths, over real DDS on loopback between separate processes."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest

from biosteer.io.netcdf import load_result
from biosteer.runtime.mcap_log import log_to_dataset, read_ticks
from test_ros_procs import (  # noqa: F401 - domain_fixture is the `domain` fixture
    BIOSTEER,
    domain_fixture,
    lab_args,
    probe_poses,
    running,
    stop,
    wait_for,
)

PERIOD = 1.0 / 25.0
PATIENT = ["--lost-timeout", "30 s"]
"""A test-bed starved of CPU for 2 s by other jobs must not end a run whose assertions hold
through stale poses (the watchdog stops the robots meanwhile)."""


def longest_run(mask: np.ndarray) -> tuple[int, int]:
    """``(start, end)`` of the longest run of True in a 1-D mask (end exclusive; (0, 0) if none)."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    if len(starts) == 0:
        return 0, 0
    k = int(np.argmax(ends - starts))
    return int(starts[k]), int(ends[k])


def test_longest_run_finds_the_longest_stretch() -> None:
    mask = np.array([1, 0, 1, 1, 1, 0, 0, 1, 1, 0, 1], dtype=bool)
    assert longest_run(mask) == (2, 5)
    assert longest_run(np.ones(4, dtype=bool)) == (0, 4)
    assert longest_run(np.zeros(4, dtype=bool)) == (0, 0)


@pytest.mark.slow
@pytest.mark.timeout(150)
def test_faulty_pose_stream_never_yields_nan_and_stops_only_the_blind_robot(
        tmp_path: Path, domain: int) -> None:
    faults = ["testbed.faults.drop=0.3", "testbed.faults.delay=0.03",
              "testbed.faults.duplicate=0.1", "testbed.faults.reorder=0.1",
              "testbed.faults.nan=0.05", 'testbed.faults.blackout=[["p3", 5.0, 7.0]]']
    mcap = tmp_path / "faults.mcap"
    with running([BIOSTEER, "testbed", *lab_args(domain, *faults), "--duration", "40"], domain,
                 tmp_path / "testbed.log"), \
            running([BIOSTEER, "deploy", *lab_args(domain), "--duration", "12", *PATIENT,
                     "--log", str(mcap)], domain, tmp_path / "deploy.log") as dep:
        assert dep.wait(60) == 0, (tmp_path / "deploy.log").read_text()
    ds = log_to_dataset(mcap)
    v = ds["speed"].values
    w = ds["turn_rate"].values
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(w)) and np.all(np.isfinite(
        ds["position"].values))
    assert np.all(np.abs(w) <= np.radians(60) + 1e-12)
    age = ds["pose_age"].values
    valid = ds["pose_valid"].values
    p3 = 2
    # stopped within 3 periods: any tick whose newest pose is older than 3 periods (plus the
    # tick that notices it) sends zero
    blind = age[:, p3] > 4 * PERIOD
    assert np.all(v[blind, p3] == 0.0) and np.all(w[blind, p3] == 0.0)
    assert np.all(~valid[blind, p3])
    # the blackout is p3's longest blind stretch; with 30 % of its poses dropped, four in a row
    # (p = 0.008 a tick) blind it now and then too, before and after, even in the last ticks
    start, end = longest_run(blind)
    assert end - start >= 35, "the 2 s blackout of p3 should blind it for ~50 ticks"
    # and resumed after: p3 moves again, stopping afterwards only on the ticks where its own
    # watchdog finds the pose stale, like every robot (the blackout ends at 7 s of a 12 s run)
    after = slice(end + 5, None)
    assert len(v) - (end + 5) >= 50, f"the blackout ended {len(v) - end} ticks before the end"
    assert np.mean(v[after, p3] > 0) > 0.9
    np.testing.assert_array_equal(v[after, p3] == 0.0, ~valid[after, p3])
    # the other robots, with 30 % of their poses dropped, keep going nearly all the time and
    # stop exactly when their watchdog says their poses are stale (delays and holds under a
    # loaded CPU can push a pose past 3 periods now and then)
    others = np.delete(np.arange(8), p3)
    assert np.mean(v[:, others] == 0.0) < 0.10
    np.testing.assert_array_equal(v[:, others] == 0.0, ~valid[:, others])


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_killing_testbed_stops_the_loop_safely(tmp_path: Path, domain: int) -> None:
    mcap = tmp_path / "lost.mcap"
    with running([BIOSTEER, "testbed", *lab_args(domain), "--duration", "60"], domain,
                 tmp_path / "testbed.log") as testbed, \
            running([BIOSTEER, "deploy", *lab_args(domain), "--duration", "60", "--log",
                     str(mcap), "--out", str(tmp_path / "lost.nc")], domain,
                    tmp_path / "deploy.log") as dep:
        wait_for(lambda: mcap.exists() and len(read_ticks(mcap)[1]) > 50, 60, "ticks logged")
        stop(testbed, signal.SIGKILL)
        killed = time.time()
        code = dep.wait(30)
        exited = time.time()
    assert code == 3, (tmp_path / "deploy.log").read_text()
    assert "no fresh pose" in (tmp_path / "deploy.log").read_text()
    assert exited - killed < 8  # 2 s without poses, then stop and shut down
    _, ticks = read_ticks(mcap)
    last = ticks[-1]
    assert all(s == 0.0 for s in last.forward_speed) and all(r == 0.0 for r in last.turn_rate)
    assert not any(last.pose_valid)
    # the run up to the loss is kept as the results file, tick for tick as in the log
    import xarray as xr

    kept = xr.load_dataset(tmp_path / "lost.nc")
    assert kept.attrs["stopped_by"] == "lost poses"
    assert kept.sizes["time"] == len(ticks)


@pytest.mark.slow
@pytest.mark.timeout(150)
def test_sigkilled_deploy_leaves_robots_stopped_and_its_log_readable(
        tmp_path: Path, domain: int) -> None:
    mcap = tmp_path / "killed.mcap"
    with running([BIOSTEER, "testbed", *lab_args(domain), "--duration", "60"], domain,
                 tmp_path / "testbed.log"), \
            running([BIOSTEER, "deploy", *lab_args(domain), "--duration", "60", "--log",
                     str(mcap)], domain, tmp_path / "deploy.log") as dep:
        wait_for(lambda: mcap.exists() and len(read_ticks(mcap)[1]) > 100, 60, "ticks logged")
        time.sleep(1.3)
        stop(dep, signal.SIGKILL)
        killed = time.time()
        samples = probe_poses(domain, 4.0)
    # the log of the killed process reads up to its last second
    meta, ticks = read_ticks(mcap)
    assert "lab" in meta and len(ticks) > 100
    last_stamp = ticks[-1].stamp.to_seconds()
    assert killed - last_stamp < 1.0, f"lost {killed - last_stamp:.2f} s of log"
    ds = log_to_dataset(mcap)
    assert ds.sizes["time"] == len(ticks)
    # the test-bed's own command timeout (0.5 s) has stopped every robot: poses stand still
    late = [s for s in samples if s["t"] > killed + 1.0 and all(s["seen"])]
    assert len(late) >= 10
    first, final = np.asarray(late[0]["x"]), np.asarray(late[-1]["x"])
    moved = np.linalg.norm(final - first, axis=1)
    assert np.all(moved < 0.01), f"robots still moving after deploy died: {moved}"


FALSE = """
import sys, time
from biosteer.runtime import dds
from biosteer.runtime.messages import Bool
cfg = dds.DdsConfig.loopback(int(sys.argv[1]))
w = dds.writer(cfg, "/estop", Bool, dds.latched_qos())
time.sleep(1.0)  # discovery
for _ in range(10):
    w.write(Bool(False))
    time.sleep(0.05)
print("done", flush=True)
"""
"""Another participant publishing ``false`` on the e-stop topic (which must not release it)."""


def _ticks(mcap: Path) -> int:
    return len(read_ticks(mcap)[1]) if mcap.exists() else 0


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_estop_topic_stops_every_robot_until_released(tmp_path: Path, domain: int) -> None:
    """Engaged from its own process mid-run: every robot stops on the next tick and stays
    stopped (a ``false`` from another participant does not release it) until `biosteer estop
    release`. Waits are counted in logged ticks and the e-stop state is deploy's own record
    of each tick, so a stalled test-bed (every robot stale) is never taken for the e-stop."""
    import subprocess
    import sys

    from test_ros_procs import dds_env
    from test_safety_wire import estop_argv

    mcap, out = tmp_path / "estop.mcap", tmp_path / "estop.nc"
    with running([BIOSTEER, "testbed", *lab_args(domain), "--duration", "120"], domain,
                 tmp_path / "testbed.log"), \
            running([BIOSTEER, "deploy", *lab_args(domain), "--duration", "0", *PATIENT, "--log",
                     str(mcap), "--out", str(out)], domain, tmp_path / "deploy.log") as dep, \
            running(estop_argv("engage", domain), domain, tmp_path / "engage.log") as holder:
        wait_for(lambda: _ticks(mcap) > 25, 60, "ticks logged")
        # (the holder engaged before the first tick: see the late-start test; here it is
        # released first, then engaged again mid-run)
        release = subprocess.run(estop_argv("release", domain), env=dds_env(domain),
                                 capture_output=True, text=True, timeout=60)
        assert "release sent" in release.stderr, release.stderr
        holder.wait(30)
        start = _ticks(mcap)
        wait_for(lambda: _ticks(mcap) > start + 50, 60, "ticks after the release")
        with running(estop_argv("engage", domain), domain, tmp_path / "engage2.log"):
            wait_for(lambda: "engaged" in (tmp_path / "engage2.log").read_text(), 30,
                     "engaged")
            start = _ticks(mcap)
            false = subprocess.run([sys.executable, "-c", FALSE, str(domain)],
                                   env=dds_env(domain), capture_output=True, text=True,
                                   timeout=30)
            assert "done" in false.stdout, false.stderr
            wait_for(lambda: _ticks(mcap) > start + 50, 60, "ticks under the e-stop")
            release = subprocess.run(estop_argv("release", domain), env=dds_env(domain),
                                     capture_output=True, text=True, timeout=60)
            assert "release sent" in release.stderr, release.stderr
        start = _ticks(mcap)
        wait_for(lambda: _ticks(mcap) > start + 50, 60, "ticks after the release")
        stop(dep, signal.SIGINT)
        assert dep.returncode == 0, (tmp_path / "deploy.log").read_text()
    ds = load_result(out)
    engaged = ds["estop_engaged"].values
    v, w = ds["sent_forward_speed"].values, ds["sent_turn_rate"].values
    valid = ds["pose_valid"].values
    assert np.all(v[engaged] == 0.0) and np.all(w[engaged] == 0.0)
    # the held e-stop at the start, then one stretch of at least 50 ticks mid-run
    first_free = int(np.argmin(engaged))
    assert not engaged[first_free]
    later = np.nonzero(engaged[first_free:])[0] + first_free
    assert later.size >= 45, "50 logged ticks under the e-stop, a `false` among them"
    assert later[-1] - later[0] + 1 == later.size, "one stretch: a false does not release"
    # outside the e-stop a robot stops only when its watchdog (or its unheard sonar) says so
    free = ~engaged
    moving = (v > 0) | ~valid | ds["sonar_held"].values
    assert np.all(moving[free])
    after = slice(later[-1] + 1, None)
    assert np.mean(valid[after]) > 0.5, "the test-bed kept publishing"
    assert np.mean(v[after][valid[after]] > 0) > 0.9, "robots resume after the release"
    assert "e-stop engaged" in (tmp_path / "deploy.log").read_text()
    assert "e-stop released" in (tmp_path / "deploy.log").read_text()


PLAIN_TRUE = """
import sys, time
from biosteer.runtime import dds
from biosteer.runtime.messages import Bool
cfg = dds.DdsConfig.loopback(int(sys.argv[1]))
w = dds.writer(cfg, "/estop", Bool, dds.reliable_qos())  # ROS 2 default QoS: volatile
# as `ros2 topic pub` waits for a matching subscription: a volatile sample written before
# deploy's reader matched is lost (a fixed 1 s lost the one true among a flood of false once,
# on a loaded machine, where discovery took longer)
end = time.monotonic() + 20.0
while not w.get_matched_subscriptions() and time.monotonic() < end:
    time.sleep(0.02)
time.sleep(0.2)
for _ in range(int(sys.argv[2])):
    w.write(Bool(True))
    time.sleep(0.05)
print("done", flush=True)
"""
"""``ros2 topic pub [--once] /estop std_msgs/msg/Bool '{data: true}'`` as a ROS 2 node sends
it, once deploy's e-stop reader has matched (argv: domain, how many)."""

FALSE_FLOOD = """
import sys, time
from biosteer.runtime import dds
from biosteer.runtime.messages import Bool
cfg = dds.DdsConfig.loopback(int(sys.argv[1]))
w = dds.writer(cfg, "/estop", Bool, dds.reliable_qos())
time.sleep(1.0)  # discovery
start, sent = time.monotonic(), 0
while time.monotonic() - start < float(sys.argv[2]):
    for _ in range(100):
        w.write(Bool(False))
    sent += 100
    time.sleep(0.0005)
print(sent / (time.monotonic() - start), flush=True)
"""
"""``false`` on the e-stop topic as fast as one Python writer goes, for argv[2] s."""


@pytest.mark.slow
@pytest.mark.timeout(180)
@pytest.mark.parametrize("flood", [False, True], ids=["alone", "among-a-flood-of-false"])
def test_a_plain_ros2_publisher_engages_the_latched_estop(tmp_path: Path, domain: int,
                                                          flood: bool) -> None:
    """Three ``true`` from a volatile writer; or one among thousands of ``false`` a second
    from another (the e-stop's best-effort reader kept 16 samples: a ``true`` read at most
    1.6 ms after it arrived, at 10 k ``false``/s)."""
    import subprocess
    import sys

    from test_ros_procs import dds_env

    mcap, out = tmp_path / "plain.mcap", tmp_path / "plain.nc"
    with running([BIOSTEER, "testbed", *lab_args(domain), "--duration", "120"], domain,
                 tmp_path / "testbed.log"), \
            running([BIOSTEER, "deploy", *lab_args(domain), "--duration", "0", *PATIENT, "--log",
                     str(mcap), "--out", str(out)], domain, tmp_path / "deploy.log") as dep:
        wait_for(lambda: _ticks(mcap) > 25, 60, "ticks logged")
        falses = subprocess.Popen([sys.executable, "-c", FALSE_FLOOD, str(domain), "6"],
                                  env=dds_env(domain), stdout=subprocess.PIPE, text=True) \
            if flood else None
        if falses is not None:
            time.sleep(3.0)  # discovery, then 2 s of the flood
        done = subprocess.run([sys.executable, "-c", PLAIN_TRUE, str(domain),
                               "1" if flood else "3"],
                              env=dds_env(domain), capture_output=True, text=True, timeout=30)
        assert "done" in done.stdout, done.stderr
        if falses is not None:
            rate = float(falses.communicate(timeout=30)[0])
            assert rate > 2000, f"{rate:.0f} false/s: too few to flood a 16-sample history"
        start = _ticks(mcap)
        wait_for(lambda: _ticks(mcap) > start + 40, 60, "ticks after the e-stop")
        stop(dep, signal.SIGINT)
        assert dep.returncode == 0, (tmp_path / "deploy.log").read_text()
    ds = load_result(out)
    engaged = ds["estop_engaged"].values
    first = int(np.argmax(engaged))
    assert engaged[first] and np.all(engaged[first:]), "latched from the first true to the end"
    assert engaged[first:].size >= 35
    assert np.all(ds["sent_forward_speed"].values[first:] == 0.0)
    assert np.mean(ds["sent_forward_speed"].values[25:first] > 0) > 0.9


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_deploy_started_under_an_engaged_estop_moves_nothing(tmp_path: Path,
                                                                domain: int) -> None:
    from test_safety_wire import estop_argv

    out = tmp_path / "late.nc"
    with running([BIOSTEER, "testbed", *lab_args(domain), "--duration", "120"], domain,
                 tmp_path / "testbed.log"), \
            running(estop_argv("engage", domain), domain, tmp_path / "engage.log"):
        wait_for(lambda: "engaged" in (tmp_path / "engage.log").read_text(), 30, "engaged")
        with running([BIOSTEER, "deploy", *lab_args(domain), "--duration", "5", *PATIENT, "--out",
                      str(out), "--log", ""], domain, tmp_path / "deploy.log") as dep:
            assert dep.wait(90) == 0, (tmp_path / "deploy.log").read_text()
    ds = load_result(out)
    assert ds.sizes["time"] >= 100
    assert np.all(ds["estop_engaged"].values)
    assert np.all(ds["sent_forward_speed"].values == 0.0)
    assert np.all(ds["sent_turn_rate"].values == 0.0)
    assert int(ds.attrs["estop_ticks"]) == ds.sizes["time"]


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_sonar_ranges_over_dds_trigger_the_avoidance_turn(tmp_path: Path, domain: int) -> None:
    """Closely packed start (tva-flocking): the test-bed's Range messages reach the controller,
    which commands the avoidance turn at omega_sat = 50 deg/s."""
    mcap = tmp_path / "sonar.mcap"
    with running([BIOSTEER, "testbed", *lab_args(domain, 'testbed.initial="tva-flocking"'),
                  "--duration", "40"], domain, tmp_path / "testbed.log"), \
            running([BIOSTEER, "deploy", *lab_args(domain), "--duration", "6", *PATIENT,
                     "--log", str(mcap)], domain, tmp_path / "deploy.log") as dep:
        assert dep.wait(60) == 0, (tmp_path / "deploy.log").read_text()
    ds = log_to_dataset(mcap)
    triggered = ds["sonar_triggered"].values
    assert triggered.sum() >= 10
    valid = ds["pose_valid"].values
    commanded = ds["commanded_turn_rate"].values[triggered & valid]
    np.testing.assert_allclose(np.abs(commanded), np.radians(50.0), rtol=1e-12)
    # what is sent follows at the robot model's acceleration (0.3 m/s^2 per wheel on a
    # 0.33 m axle: 1.82 rad/s^2) and never beyond omega_sat
    sent = ds["turn_rate"].values
    assert np.all(np.abs(sent) <= np.radians(50.0) + 1e-12)
    step = np.abs(np.diff(sent, axis=0))[valid[1:] & valid[:-1]]
    assert step.max() <= 2 * 0.3 / 0.33 * PERIOD + 1e-9
    assert np.any(np.abs(sent[triggered & valid]) > np.radians(45.0)), "reaches omega_sat"


SONAR_WRITER = """
import sys, time
from biosteer.runtime import dds
from biosteer.runtime.messages import Header, Range, Time
cfg = dds.DdsConfig.loopback(int(sys.argv[1]))
genuine, junk = (dds.writer(cfg, "/p1/sonar", Range, dds.best_effort_qos()) for _ in "gj")
time.sleep(1.0)  # discovery
old = Range(Header(Time.from_seconds(time.time() - 100.0), "p1/sonar_0"), 0, 0.5, 0.1, 5.0,
            float("inf"))
start, sent, next_ring = time.monotonic(), 0, 0.0
while time.monotonic() - start < float(sys.argv[2]):
    if time.monotonic() - start >= next_ring:  # the ring at 10 Hz: 0.5 m on every sonar
        stamp = Time.from_seconds(time.time())
        for k in range(8):
            genuine.write(Range(Header(stamp, f"p1/sonar_{k}"), 0, 0.5, 0.1, 5.0, 0.5))
        next_ring += 0.1
    for _ in range(50):
        junk.write(old)
    sent += 50
print(sent / (time.monotonic() - start), flush=True)
"""
"""p1's sonar ring at 10 Hz (0.5 m) from one writer, and junk stamped 100 s ago (nothing
detected) as fast as Python writes from another, for argv[2] s."""

SONAR_READER = """
import json, sys, time
import numpy as np
from biosteer.runtime import dds
from biosteer.runtime.lab import load_lab
from biosteer.runtime.ros2_backend import Ros2Backend
lab = load_lab(sys.argv[1], ["dds.domain_id=" + sys.argv[2]])
dds.configure(lab.dds)
backend = Ros2Backend(lab.robots, lab.dds, n_sonar=8, estop_topic="")
print("ready", flush=True)
deadline = time.monotonic() + 20.0  # the writer's start, discovery and its first ring
while time.monotonic() < deadline and not np.any(backend.read_ranges()[0] == np.float32(0.5)):
    time.sleep(0.01)
seen = []
for _ in range(100):  # 4 s of ticks from the first ring heard, all within the flood
    seen.append(float(np.mean(backend.read_ranges()[0] == np.float32(0.5))))
    time.sleep(0.04)
print(json.dumps(seen), flush=True)
"""
"""A controller's sonar reading of p1, tick by tick from the first ring it heard: the fraction of
its 8 sonars at 0.5 m."""


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_flood_of_junk_on_a_robots_sonar_leaves_its_readings(domain: int) -> None:
    """Junk on one robot's sonar topic pushed its genuine readings out of a 16-sample history
    before they were read, and a sonar without a reading for 1 s reads as nothing detected:
    under 13-14 k junk/s 0 % of the ring's readings were seen (deserialized by cyclonedds) and
    39 % (read from their bytes); the readers keep ``DEPTH`` (1024) now: 100 % at 10-15 k/s."""
    import json
    import subprocess
    import sys

    from test_ros_procs import LAB, dds_env

    reader = subprocess.Popen([sys.executable, "-c", SONAR_READER, str(LAB), str(domain)],
                              env=dds_env(domain), stdout=subprocess.PIPE, text=True)
    try:
        assert reader.stdout is not None and reader.stdout.readline().strip() == "ready"
        rate = float(subprocess.run([sys.executable, "-c", SONAR_WRITER, str(domain), "9"],
                                    env=dds_env(domain), capture_output=True, text=True,
                                    timeout=60).stdout)
        seen = json.loads(reader.communicate(timeout=60)[0])
    finally:
        reader.kill()
        reader.wait()
    assert rate > 2000, f"{rate:.0f} junk/s: too few to flood a 16-sample history"
    assert np.mean(seen) > 0.9, (np.mean(seen), rate)
