"""Fault injection over real DDS between processes: bad stamps, clock steps, bad poses.

Helpers (also used by the other safety tests): ``inject(domain, plan)`` starts a process that
publishes crafted ``PoseStamped`` samples on the robots' pose topics (beside the test-bed's
genuine ones); ``cmd_probe`` records every ``cmd_vel`` of one robot with its arrival time;
``estop_argv`` runs ``biosteer estop``; ``final_stretch_moves`` counts the ticks a robot was
still driven on its last pose.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from biosteer.io.netcdf import load_result
from biosteer.runtime.mcap_log import read_ticks
from test_ros_procs import (  # noqa: F401 - domain_fixture is the `domain` fixture
    BIOSTEER,
    LAB,
    ROOT,
    dds_env,
    domain_fixture,
    lab_args,
    running,
    stop,
    wait_for,
)

STALE = 3  # examples/lab/loopback.toml: limits.stale_periods

INJECT = r"""
import json, math, sys, time
from biosteer.runtime import dds
from biosteer.runtime.messages import Header, Point, Pose, PoseStamped, Quaternion, Time
cfg = dds.DdsConfig.loopback(int(sys.argv[1]))
plan = json.loads(sys.argv[2])
topics = sorted({step["topic"] for step in plan})
out = {t: dds.writer(cfg, t, PoseStamped, dds.best_effort_qos()) for t in topics}
seen = {t: dds.reader(cfg, t, PoseStamped, dds.best_effort_qos()) for t in topics}
last = {}
def genuine(topic):
    # the newest genuine sample of the test-bed on this topic
    for s in seen[topic].take(N=256):
        if s.header.frame_id == "world":
            last[topic] = s
    return last.get(topic)
start = time.monotonic()
time.sleep(1.0)  # discovery
for step in sorted(plan, key=lambda s: s["at"]):
    while time.monotonic() - start < 1.0 + step["at"]:
        genuine(step["topic"])
        time.sleep(0.002)
    base = None
    while base is None:
        base = genuine(step["topic"])
        time.sleep(0.002)
    p, q = base.pose.position, base.pose.orientation
    dx, dy = step.get("dxy", (0.0, 0.0))
    x, y = step.get("xy", (p.x + dx, p.y + dy))
    qw, qx, qy, qz = step.get("q", (q.w, q.x, q.y, q.z))
    if step.get("same_stamp"):
        stamp = base.header.stamp
    else:
        t = time.time() + step.get("ahead", 0.0)
        stamp = Time(int(math.floor(t)), int(step.get("nanosec", round((t % 1) * 1e9) % 10**9)))
    msg = PoseStamped(Header(stamp, "injected"),
                      Pose(Point(float(x), float(y), 0.0), Quaternion(qx, qy, qz, qw)))
    out[step["topic"]].write(msg)
    print(json.dumps({"t": time.time(), **step}), flush=True)
time.sleep(0.5)
print("done", flush=True)
"""


def inject(domain: int, plan: list[dict[str, object]], timeout: float = 60.0
           ) -> subprocess.Popen[str]:
    """Start the injector: each step ``{"at": s after discovery, "topic": "/p1/pose", ...}``
    publishes one sample: the newest genuine one with ``xy`` (or moved by ``dxy``), ``q``
    (w, x, y, z), ``ahead`` (s ahead of now), ``nanosec`` or ``same_stamp`` (the genuine
    sample's stamp) replaced."""
    return subprocess.Popen([sys.executable, "-c", INJECT, str(domain), json.dumps(plan)],
                            env=dds_env(domain), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)


CMD_PROBE = r"""
import json, sys, time
from biosteer.runtime import dds
from biosteer.runtime.messages import Twist
cfg = dds.DdsConfig.loopback(int(sys.argv[1]))
rd = dds.reader(cfg, sys.argv[2], Twist, dds.reliable_qos(100))
print("ready", flush=True)
while True:
    for s in rd.take(N=100):
        print(json.dumps([time.monotonic(), s.linear.x, s.angular.z]), flush=True)
    time.sleep(0.002)
"""


def cmd_probe(domain: int, topic: str = "/p1/cmd_vel") -> list[str]:
    """argv of a probe printing ``[monotonic s, linear.x, angular.z]`` per cmd_vel of
    ``topic`` (run it with ``running``; read its log with ``read_probe``)."""
    return [sys.executable, "-c", CMD_PROBE, str(domain), topic]


def read_probe(log: Path) -> np.ndarray:
    """(m, 3) rows ``[monotonic s, v, w]`` written by a cmd probe."""
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.startswith("[")]
    return np.asarray(rows, dtype=float).reshape(-1, 3)


ESTOP = ("import sys; from biosteer.cli.ros import estop_cmd; "
         "estop_cmd(prog_name='biosteer estop')")


def estop_argv(action: str, domain: int) -> list[str]:
    """``biosteer estop ACTION LAB --set dds.domain_id=DOMAIN`` (through the click command
    itself, so the test does not depend on its registration under ``biosteer``)."""
    return [sys.executable, "-c", ESTOP, action, str(LAB), "--set", f"dds.domain_id={domain}"]


def final_stretch_moves(ds: object, robot: int) -> tuple[int, int]:
    """``(ticks on the robot's last accepted pose, of which with a non-zero command)``.

    The last pose is the one its position holds at the final tick; the stretch is the ticks
    since that pose was first used (poses of a moving robot differ from tick to tick).
    """
    pos = np.asarray(ds["position"].values)[:, robot]  # type: ignore[index]
    v = np.asarray(ds["sent_forward_speed"].values)[:, robot]  # type: ignore[index]
    w = np.asarray(ds["sent_turn_rate"].values)[:, robot]  # type: ignore[index]
    same = np.all(pos == pos[-1], axis=1)
    k = len(same)
    while k > 0 and same[k - 1]:
        k -= 1
    moving = (v[k:] != 0.0) | (w[k:] != 0.0)
    return len(same) - k, int(moving.sum())


def _ticks(mcap: Path) -> int:
    return len(read_ticks(mcap)[1]) if mcap.exists() else 0


def _check_stops(ds: xr.Dataset) -> None:
    """0 non-finite commands; every robot driven at most ``STALE + 1`` ticks on its last
    pose (counted in ticks, so a loaded machine cannot make it pass or fail by timing)."""
    v, w = ds["sent_forward_speed"].values, ds["sent_turn_rate"].values
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(w))
    for r in range(ds.sizes["agent"]):
        held, moved = final_stretch_moves(ds, r)
        assert held >= 20, f"robot {r}: the run should end ~5 s after the poses stopped"
        assert moved <= STALE + 1, f"robot {r} driven {moved} ticks on its last pose"


def _rejections(ds: xr.Dataset, robot: int) -> dict[str, int]:
    counts = ds["pose_rejections"].values[robot]
    return {str(c): int(k) for c, k in zip(ds["rejection_cause"].values, counts, strict=True)}


def _kill_testbed_run(tmp_path: Path, domain: int, plan: list[dict[str, object]],
                      deploy_env: dict[str, str] | None = None) -> tuple[xr.Dataset, str]:
    """Test-bed + deploy; the injector's plan once 25 ticks are logged; the test-bed
    SIGKILLed 60 ticks after the injector is done. Returns deploy's --out and its output."""
    mcap, out = tmp_path / "run.mcap", tmp_path / "run.nc"
    log = tmp_path / "deploy.log"
    argv = [BIOSTEER, "deploy", *lab_args(domain), "--duration", "120", "--lost-timeout", "5",
            "--log", str(mcap), "--out", str(out)]
    with running([BIOSTEER, "testbed", *lab_args(domain), "--duration", "120"], domain,
                 tmp_path / "testbed.log") as testbed, \
            _running_env(argv, domain, log, deploy_env) as dep:
        wait_for(lambda: _ticks(mcap) > 25, 60, "ticks logged")
        injector = inject(domain, plan)
        try:
            done, err = injector.communicate(timeout=90)
        finally:
            injector.kill()
            injector.wait()
        assert "done" in done, err
        after = _ticks(mcap)
        wait_for(lambda: _ticks(mcap) > after + 60, 60, "ticks after the injection")
        stop(testbed, signal.SIGKILL)
        code = dep.wait(60)
    text = log.read_text()
    assert code == 3, text
    return load_result(out), text


@contextlib.contextmanager
def _running_env(argv: list[str], domain: int, log: Path, extra: dict[str, str] | None
                 ) -> Iterator[subprocess.Popen[bytes]]:
    """``running`` with extra environment variables."""
    env = dds_env(domain)
    env.update(extra or {})
    with log.open("wb") as handle:
        proc = subprocess.Popen(argv, env=env, stdout=handle, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True, cwd=ROOT)
        try:
            yield proc
        finally:
            stop(proc)


def _kill_tick(ds: xr.Dataset) -> int:
    """The first tick on which some robot's last pose was already held (the kill)."""
    n = ds.sizes["time"]
    return min(n - final_stretch_moves(ds, r)[0] for r in range(ds.sizes["agent"]))


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_future_and_malformed_stamps_are_rejected_and_never_blind_the_watchdog(
        tmp_path: Path, domain: int) -> None:
    plan = [{"at": 0.0, "topic": "/p1/pose", "ahead": 3600.0},       # one hour ahead
            {"at": 0.1, "topic": "/p2/pose", "nanosec": 2**32 - 1},  # 4.3 s ahead, malformed
            {"at": 0.2, "topic": "/p3/pose", "ahead": 4.3},
            {"at": 0.3, "topic": "/p4/pose", "ahead": 0.5}]
    ds, text = _kill_testbed_run(tmp_path, domain, plan)
    assert _rejections(ds, 0)["future_stamp"] == 1
    assert _rejections(ds, 1)["bad_stamp"] == 1
    assert _rejections(ds, 2)["future_stamp"] == 1
    assert _rejections(ds, 3)["future_stamp"] == 1
    assert re.search(r"p1: pose stamps 3(599\.9|600\.0)\d* s ahead of this computer's clock",
                     text), text
    # the genuine samples after the bad one keep flowing: the robots stay fresh and driven, as
    # fresh as the four untouched ones in the same ticks (a test-bed starved of CPU makes every
    # robot's poses late alike; a sticky rejection would make one robot's stale for good)
    end = _kill_tick(ds)
    valid = np.asarray(ds["pose_valid"].values)[end - 50:end - 1]
    untouched = float(np.mean(valid[:, 4:]))
    assert untouched > 0.5, f"the untouched robots were fresh only {untouched:.0%} of the ticks"
    assert np.all(np.mean(valid[:, :4], axis=0) >= untouched - 0.1), (
        np.mean(valid, axis=0), untouched)
    _check_stops(ds)
    assert "p1: future_stamp 1" in text


@pytest.mark.slow
@pytest.mark.timeout(180)
@pytest.mark.parametrize("step", [-10.0, 10.0])
def test_a_wall_clock_step_changes_nothing_on_cmd_vel(tmp_path: Path, domain: int,
                                                      step: float) -> None:
    """time.time() of the deploy process jumps by ``step`` s mid-run (a sitecustomize on a
    test-only path, triggered by a file): cmd_vel keeps its 25 Hz without a gap, and the
    robots stop on the lost poses exactly as without the step."""
    hook = tmp_path / "clockstep"
    hook.mkdir()
    trigger = tmp_path / "step-now"
    (hook / "sitecustomize.py").write_text(
        "import os, time\n"
        "_real, _mono = time.time, time.monotonic\n"
        "_path, _step = os.environ['BIOSTEER_TEST_CLOCK_STEP'].rsplit(',', 1)\n"
        "_state = {'next': 0.0, 'on': False}\n"
        "def _time():\n"
        "    if not _state['on'] and _mono() > _state['next']:\n"
        "        _state['on'] = os.path.exists(_path)\n"
        "        _state['next'] = _mono() + 0.05\n"
        "    return _real() + (float(_step) if _state['on'] else 0.0)\n"
        "time.time = _time\n")
    env = {"PYTHONPATH": str(hook), "BIOSTEER_TEST_CLOCK_STEP": f"{trigger},{step}"}
    mcap, out, log = tmp_path / "run.mcap", tmp_path / "run.nc", tmp_path / "deploy.log"
    argv = [BIOSTEER, "deploy", *lab_args(domain), "--duration", "120", "--lost-timeout", "5",
            "--log", str(mcap), "--out", str(out)]
    with running([BIOSTEER, "testbed", *lab_args(domain), "--duration", "120"], domain,
                 tmp_path / "testbed.log") as testbed, \
            running(cmd_probe(domain), domain, tmp_path / "probe.log"), \
            _running_env(argv, domain, log, env) as dep:
        wait_for(lambda: _ticks(mcap) > 50, 60, "ticks logged")
        wait_for(lambda: np.any(read_probe(tmp_path / "probe.log")[:, 1] > 0), 30,
                 "a moving cmd_vel probed")
        trigger.touch()
        stepped_at = time.monotonic()
        started = _ticks(mcap)
        wait_for(lambda: _ticks(mcap) > started + 200, 90, "ticks past the clock step")
        stop(testbed, signal.SIGKILL)
        code = dep.wait(60)
    text = log.read_text()
    assert code == 3, text
    assert "no fresh pose from any robot for 5 s" in text
    ds = load_result(out)
    _check_stops(ds)
    # A schedule on the wall clock would skip 250 ticks at once on the +10 s step (and go
    # silent for 10 s on the -10 s one: the cmd_vel gap below). Load skips ticks too, a few
    # at a time, many in all on a busy machine (one skip of 10 and 20 in all beside a compile
    # in another worker), so only a skip of a second or more is the step's signature.
    skips = np.diff(np.rint(ds["time"].values / float(ds.attrs["dt"])).astype(int)) - 1
    assert int(ds.attrs["missed_ticks"]) == skips.sum()
    assert skips.max() < 25, f"a skip of {skips.max()} ticks: the schedule broke at the step"
    probe = read_probe(tmp_path / "probe.log")
    moving = probe[probe[:, 1] > 0]
    # the robots were driven across the step: from before it until the test-bed died, 200 ticks
    # (8 s on a monotonic schedule; skipped ticks only make it later) after it
    assert moving[0, 0] < stepped_at < moving[-1, 0] - 7.5, (moving[[0, -1], 0], stepped_at)
    # a wall-clock schedule went silent for 10 s (or quit at once): no gap of even 1 s between
    # cmd_vel of any value (a test-bed starved of CPU for 3 s stops the robots on stale poses,
    # zero at 25 Hz, which is the watchdog's work, not a gap: checked in the results)
    driven = probe[(probe[:, 0] >= moving[0, 0]) & (probe[:, 0] <= moving[-1, 0]), 0]
    assert np.diff(driven).max() < 1.0, f"cmd_vel gap of {np.diff(driven).max():.2f} s"
    # (and a test-bed starved for more than the sonar's 1 s holds a robot until its sonar is
    # heard again, up to a sonar period after its poses return: the sonar watch's work)
    stopped = ds["sent_forward_speed"].values == 0
    unexplained = stopped & ds["pose_valid"].values & ~ds["sonar_held"].values
    assert not np.any(unexplained), "a robot stopped on a fresh pose with its sonar heard"
    assert len(probe) >= 0.8 * 25 * (probe[-1, 0] - probe[0, 0])


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_bad_quaternions_teleports_and_duplicate_stamps_are_rejected(
        tmp_path: Path, domain: int) -> None:
    inf = float("inf")
    s45 = 0.7071067811865476
    plan: list[dict[str, object]] = []
    for k in range(3):
        t = 0.5 * k
        plan += [
            {"at": t, "topic": "/p1/pose", "q": [0.0, 0.0, inf, inf]},
            {"at": t + 0.05, "topic": "/p1/pose", "q": [0.0, 0.0, 0.0, 0.0]},
            {"at": t + 0.1, "topic": "/p1/pose", "q": [s45, s45, 0.0, 0.0]},  # on its side
            {"at": t + 0.15, "topic": "/p1/pose", "q": [0.5, 0.5, 0.5, 0.5]},  # unit, tilted
            {"at": t + 0.2, "topic": "/p1/pose", "xy": [19.5, -19.5]},  # in the arena
            {"at": t + 0.25, "topic": "/p2/pose", "same_stamp": True, "xy": [0.0, 0.0]},
            {"at": t + 0.3, "topic": "/p4/pose", "dxy": [0.03, 0.0]},  # plausible, spoofed
        ]
    ds, text = _kill_testbed_run(tmp_path, domain, plan)
    p1, p2 = _rejections(ds, 0), _rejections(ds, 1)
    assert 1 <= p1["non_finite"] <= 3
    assert 1 <= p1["bad_quaternion"] <= 3
    assert 2 <= p1["tilted"] <= 6
    assert 1 <= p1["teleport"] <= 3
    # the genuine sample's stamp again with other content: a duplicate stamp, or reordered
    # when a newer genuine sample got there first (the rule itself: test_safety_units.py)
    assert 1 <= p2["duplicate_stamp"] + p2["reordered"] <= 3
    assert 1 <= _rejections(ds, 3)["foreign_writer"] <= 3
    assert "p4: pose samples from a second writer on its topic are rejected" in text
    # nothing of them was used: no pose jump, no heading jump, every value finite
    pos = ds["position"].values
    assert np.all(np.isfinite(pos))
    assert np.abs(np.diff(pos[:, :2], axis=0)).max() < 0.05
    tangent = ds["tangent"].values[:, :2]
    heading = np.unwrap(np.arctan2(tangent[..., 1], tangent[..., 0]), axis=0)
    assert np.abs(np.diff(heading, axis=0)).max() < 0.1
    _check_stops(ds)
    assert "pose samples rejected" in text and "p1: non_finite" in text


FLOOD = r"""
import sys, time
from biosteer.runtime import dds
from biosteer.runtime.messages import Header, Point, Pose, PoseStamped, Time, yaw_quaternion
cfg = dds.DdsConfig.loopback(int(sys.argv[1]))
seconds, rate = float(sys.argv[2]), float(sys.argv[3])
out = [dds.writer(cfg, f"/p{i}/pose", PoseStamped, dds.best_effort_qos()) for i in range(1, 9)]
time.sleep(1.0)  # discovery
junk = PoseStamped(Header(Time.from_seconds(time.time() - 100.0), "junk"),
                   Pose(Point(1.0, 1.0, 0.0), yaw_quaternion(0.0)))
start, sent = time.monotonic(), 0
while (now := time.monotonic()) - start < seconds:
    # at most 500 before the clock is read again: where writes cannot keep up with the rate
    # (a slower machine) the flood still ends on time
    for _ in range(min(int((now - start) * rate) - sent, 500)):
        out[sent % 8].write(junk)
        sent += 1
    time.sleep(0.0005)
print("sent", sent, sent / (time.monotonic() - start), flush=True)
"""
"""Publishes samples stamped 100 s ago on every robot's pose topic at ``rate`` per second."""


@pytest.mark.slow
@pytest.mark.alone  # beside another test worker the floods reached 3.3 k/s of the 4 k/s needed
@pytest.mark.timeout(180)
def test_genuine_poses_keep_flowing_under_a_flood_of_junk(tmp_path: Path, domain: int) -> None:
    """Two processes publish up to 30 k junk samples/s (as fast as Python writes on 2 cores)
    on the pose topics; the readers' history (1024 per robot, drained every tick, each sample
    read from its CDR bytes) keeps the genuine samples: the fresh-pose fraction stays above
    80 % (measured 93-98 % on 2 shared cores at 4.6-7.5 k/s, where the missing part is the CPU
    the floods take from the test-bed), and 88-99 % of the junk is drained and counted.
    With cyclonedds' own deserializer (~130 us a sample) a drain took ~80-280 ms: 83-87 %
    fresh, 74 % in one CI run, half the junk lost to the full history, half the ticks missed."""
    mcap, out = tmp_path / "run.mcap", tmp_path / "run.nc"
    with running([BIOSTEER, "testbed", *lab_args(domain), "--duration", "120"], domain,
                 tmp_path / "testbed.log"), \
            running([BIOSTEER, "deploy", *lab_args(domain), "--duration", "0", "--lost-timeout",
                     "30", "--log", str(mcap), "--out", str(out)], domain,
                    tmp_path / "deploy.log") as dep:
        wait_for(lambda: _ticks(mcap) > 25, 60, "ticks logged")
        before = _ticks(mcap)
        floods = [subprocess.Popen([sys.executable, "-c", FLOOD, str(domain), "10", "15000"],
                                   env=dds_env(domain), stdout=subprocess.PIPE, text=True)
                  for _ in range(2)]
        try:
            sent = [f.communicate(timeout=90)[0] for f in floods]
        finally:
            for f in floods:
                f.kill()
                f.wait()
        during = _ticks(mcap)
        stop(dep, signal.SIGINT)
        assert dep.returncode == 0, (tmp_path / "deploy.log").read_text()
    rates = [float(line.split()[2]) for line in sent]
    # junk at 5x the genuine poses' rate at least (8 robots at up to 100 Hz): ~30 k/s on the
    # faster machine, ~7.7 k/s on 2026-12-23's slower VM, where the two floods, the test-bed
    # and the deploy share two cores (the 10 k/s asked for before was that machine's floor)
    assert sum(rates) > 4000, rates
    ds = load_result(out)
    valid = ds["pose_valid"].values
    flood = valid[before + 30:during]  # from ~1 s after the floods started
    assert flood.size
    if flood.mean() <= 0.8 and os.getloadavg()[0] > 2 * (os.cpu_count() or 1):
        pytest.skip(f"machine overloaded (load {os.getloadavg()[0]:.1f}): the test-bed itself "
                    f"stalled; fresh fraction {flood.mean():.3f}")
    assert flood.mean() > 0.8, f"fresh fraction {flood.mean():.3f}"
    rejected = _rejections(ds, 0)
    per_topic = sum(int(line.split()[1]) for line in sent) / 8
    # drained, not pushed out of the history unread (measured 88-99 %; 52-58 % before)
    assert rejected["reordered"] > 0.7 * per_topic, (rejected, per_topic)
    assert np.all(np.isfinite(ds["sent_forward_speed"].values))


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_losing_one_robots_poses_is_reported_and_stops_only_that_robot(
        tmp_path: Path, domain: int) -> None:
    out, log = tmp_path / "run.nc", tmp_path / "deploy.log"
    with running([BIOSTEER, "testbed", *lab_args(domain, 'testbed.faults.blackout=[["p3", 4.0, '
                                                         '8.0]]'), "--duration", "120"],
                 domain, tmp_path / "testbed.log"), \
            running([BIOSTEER, "deploy", *lab_args(domain), "--duration", "12", "--log", "",
                     "--out", str(out)], domain, log) as dep:
        assert dep.wait(90) == 0, log.read_text()
    text = log.read_text()
    assert "cmd_vel timeout" in text, "the start-up warning about the drivers"
    assert "deploy: p3: no fresh pose for 2 s; stopped until its poses return" in text
    assert "deploy: p3: fresh poses again" in text
    assert "no fresh pose from any robot" not in text
    ds = load_result(out)
    v = ds["sent_forward_speed"].values
    valid = ds["pose_valid"].values
    blind = ~valid[:, 2]
    assert blind.sum() >= 60, "4 s of blackout"
    assert np.all(v[blind, 2] == 0.0)
    assert int(ds["watchdog_ticks"].values[2]) >= 60
    others = np.delete(np.arange(8), 2)
    assert np.mean(v[:, others] > 0) > 0.9


MALFORMED = r"""
import sys, time
from cyclonedds._clayer import ddspy_write
from biosteer.runtime import dds
from biosteer.runtime.messages import Header, Pose, PoseStamped, Range, Time
cfg = dds.DdsConfig.loopback(int(sys.argv[1]))
pose = dds.writer(cfg, "/p1/pose", PoseStamped, dds.best_effort_qos())
sonar = dds.writer(cfg, "/p1/sonar", Range, dds.best_effort_qos())
time.sleep(1.0)  # discovery
for _ in range(3):
    header = Header(Time.from_seconds(time.time()), "p1/sonar_0")
    # valid CDR whose frame_id starts with 0xff, which is not UTF-8 (Cyclone passes it on)
    codes = [ddspy_write(w._ref, (lambda b: b[:16] + b"\xff" + b[17:])(msg.serialize()))
             for w, msg in ((pose, PoseStamped(header, Pose())), (sonar, Range(header)))]
    print(codes, flush=True)
    time.sleep(0.3)
print("done", flush=True)
"""
"""Writes three PoseStamped and three Range samples whose ``frame_id`` is not UTF-8."""


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_samples_that_hold_no_message_are_counted_and_stop_nothing(
        tmp_path: Path, domain: int) -> None:
    """A string that is not UTF-8 in a pose or sonar sample made cyclonedds' ``take`` raise
    for the whole batch, and deploy stopped on the first one: now each is ``malformed``."""
    mcap, out, log = tmp_path / "run.mcap", tmp_path / "run.nc", tmp_path / "deploy.log"
    with running([BIOSTEER, "testbed", *lab_args(domain), "--duration", "120"], domain,
                 tmp_path / "testbed.log"), \
            running([BIOSTEER, "deploy", *lab_args(domain), "--duration", "0", "--log",
                     str(mcap), "--out", str(out)], domain, log) as dep:
        wait_for(lambda: _ticks(mcap) > 25, 60, "ticks logged")
        writer = subprocess.run([sys.executable, "-c", MALFORMED, str(domain)],
                                env=dds_env(domain), capture_output=True, text=True, timeout=60)
        assert writer.stdout.count("[0, 0]") == 3 and "done" in writer.stdout, writer
        after = _ticks(mcap)
        wait_for(lambda: _ticks(mcap) > after + 25, 30, "ticks after the malformed samples")
        assert dep.poll() is None, log.read_text()
        stop(dep, signal.SIGINT)
        assert dep.returncode == 0, log.read_text()
    ds = load_result(out)
    counts = _rejections(ds, 0)
    assert counts["malformed"] == 3, counts
    assert sum(counts.values()) == 3, counts  # none of them became a pose
    assert ds["pose_rejections"].values[1:].sum() == 0
    assert "p1: pose samples that hold no PoseStamped are rejected" in log.read_text()
    assert ds["pose_valid"].values[-25:].mean() > 0.8


BEHIND = r"""
import json, sys, time
from biosteer.runtime import dds
from biosteer.runtime.messages import Header, Point, Pose, PoseStamped, Quaternion, Time
from biosteer.runtime.ros2_backend import DdsPoseSource
cfg = dds.DdsConfig.loopback(int(sys.argv[1]))
topics = ["/p1/pose", "/p2/pose"]
source = DdsPoseSource(cfg, topics, names=["p1", "p2"])
out = [dds.writer(cfg, t, PoseStamped, dds.best_effort_qos()) for t in topics]
time.sleep(1.0)  # discovery
def write(k):
    for wr, lag in zip(out, (0.0, 3.0)):  # p2's clock 3 s behind
        stamp = Time.from_seconds(time.time() - lag)
        wr.write(PoseStamped(Header(stamp, "world"),
                             Pose(Point(0.001 * k, 0.0, 0.0), Quaternion(0.0, 0.0, 0.0, 1.0))))
for k in range(75):  # 1.5 s of poses wait in the queue, as during deploy's e-stop settling
    write(k)
    time.sleep(0.02)
source.latest()
for k in range(75, 100):
    write(k)
    time.sleep(0.02)
    source.latest()
print(json.dumps({"notices": source.audit.notices, "seen": source.latest().valid.tolist()}))
"""


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_poses_that_waited_in_the_queue_are_not_taken_for_a_clock_behind(domain: int) -> None:
    """The "pose stamps behind this computer's clock" notice is judged on the newest sample
    a poll accepts: 1.5 s of genuine poses queued before the first poll (deploy's e-stop
    settling did this at every start against the test-bed: "1.03 s behind") say nothing,
    a source whose clock is 3 s behind is still told once."""
    done = subprocess.run([sys.executable, "-c", BEHIND, str(domain)], env=dds_env(domain),
                          capture_output=True, text=True, timeout=40, cwd=ROOT)
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
    assert lines, done.stderr[-2000:]
    got = json.loads(lines[-1])
    assert got["seen"] == [True, True], got
    behind = [n for n in got["notices"] if "behind this computer's clock" in n]
    assert len(behind) == 1 and behind[0].startswith("p2: pose stamps 3.0"), got["notices"]
