"""Sonar the avoidance can trust: a silent ring holds its robot, a second writer is not read.

``SonarRings`` (``biosteer.runtime.sonar``) tells a sonar that sees nothing (``inf``) from one
not heard from (``nan``) and reads each robot's topic from its first writer only;
``SonarWatch`` (``biosteer.robots.sonar_watch``) makes ``SafeBackend`` hold a robot whose whole
ring is unheard. The wire test runs real processes on a DDS domain of their own: a driver
killed with SIGKILL and a hostile participant flooding ``+inf``; ``biosteer deploy`` driving
the test-bed while an rclpy sonar driver of one robot dies is in ``test_ros_rclpy``.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest

from biosteer.robots.pose_audit import PoseAudit
from biosteer.robots.sonar_watch import START_GRACE, SonarWatch, wait_for_sonar
from biosteer.runtime.sonar import reading_value, sonar_index
from test_ros_procs import ROOT, dds_env, domain_fixture  # noqa: F401 - the `domain` fixture

NAN, INF = math.nan, math.inf


def test_rep117_readings_and_frame_ids() -> None:
    """+inf is nothing in range, -inf something too near to measure (0 m: the avoidance
    turns), nan and negative ranges are no reading at all."""
    assert reading_value(INF) == INF
    assert reading_value(-INF) == 0.0
    assert reading_value(0.42) == 0.42
    assert reading_value(NAN) is None
    assert reading_value(-0.1) is None
    assert sonar_index("p1/sonar_3") == 3
    assert sonar_index("p1/sonar_x") is None and sonar_index("sonar") is None


def test_a_silent_ring_is_held_and_reported_once_per_episode() -> None:
    """A robot is held while every sonar reads nan (one nan among readings is not silence);
    a robot never heard is reported after the start's grace, a robot that went silent at
    once, and each is told when it is heard again."""
    audit = PoseAudit(("p1", "p2"))
    watch = SonarWatch(("p1", "p2"), required=True, audit=audit)
    heard = np.array([[0.5, INF], [NAN, NAN]])
    watch.observe(heard, 0.0)
    assert watch.silent.tolist() == [False, True] and audit.notices == []  # grace
    watch.observe(heard, START_GRACE + 0.1)
    assert watch.silent.tolist() == [False, True]
    assert len(audit.notices) == 1 and audit.notices[0].startswith(
        "p2: no sonar reading in 2.1 s since the start; held still")
    watch.observe(np.array([[NAN, INF], [NAN, NAN]]), 3.0)  # p1's one sonar unheard: moves
    assert watch.silent.tolist() == [False, True] and len(audit.notices) == 1
    watch.observe(np.array([[NAN, NAN], [0.3, NAN]]), 4.0)
    assert watch.silent.tolist() == [True, False]
    assert audit.notices[1:] == [
        "p2: sonar heard again",
        "p1: its sonar went silent; held still until its sonar is heard (sonar avoidance "
        "would be blind; controller.sonar_avoid = false for robots without sonar)"]
    watch.observe(np.array([[NAN, NAN], [0.3, NAN]]), 5.0)
    assert len(audit.notices) == 3  # told once
    watch.observe(np.array([[1.0, NAN], [NAN, NAN]]), 6.0)
    assert audit.notices[3:] == ["p1: sonar heard again",
                                 audit.notices[2].replace("p1:", "p2:")]


def test_without_avoidance_or_sonars_nothing_is_held() -> None:
    audit = PoseAudit(("p1",))
    off = SonarWatch(("p1",), required=False, audit=audit)
    off.observe(np.array([[NAN, NAN]]), 10.0)
    none = SonarWatch(("p1",), required=True, audit=audit)
    none.observe(np.empty((1, 0)), 10.0)
    assert not off.silent.any() and not none.silent.any() and audit.notices == []


def test_safe_backend_sends_zero_to_a_robot_without_sonar() -> None:
    """The held robot gets exactly zero while the other gets what the limits let through of
    the law's command (the first step of an acceleration ramp)."""
    from biosteer.robots.protocol import Command
    from biosteer.robots.safety import SafeBackend
    from biosteer.testbed.config import TestbedConfig
    from biosteer.testbed.kinematic import KinematicBackend

    class DeadSonar(KinematicBackend):
        def read_ranges(self):  # type: ignore[no-untyped-def]
            ranges = super().read_ranges()
            ranges[0] = np.nan  # robot 0's driver is gone
            return ranges

    inner = DeadSonar(np.array([[0.0, 0.0], [3.0, 0.0]]), np.zeros(2), TestbedConfig())
    inner.wait_until(0.2)  # the motion capture's first frames
    sent = {}
    for required in (True, False):
        safe = SafeBackend(inner, 0.04, sonar_required=required)
        safe.read_poses()
        safe.read_ranges()
        safe.send(Command(np.full(2, 0.1), np.zeros(2)))
        sent[required] = safe.last_command.forward_speed.tolist()
    ramp = sent[False][0]
    assert ramp > 0 and sent[False] == [ramp, ramp]
    assert sent[True] == [0.0, ramp]


def test_a_run_waits_for_the_rings_before_its_first_tick_at_most_the_grace() -> None:
    """``wait_for_sonar`` returns at once when every ring is heard, when a ring is heard
    part way (the driver found after the poses), and gives up after ``START_GRACE`` on the
    backend's clock when one never is."""
    from biosteer.testbed.config import TestbedConfig
    from biosteer.testbed.kinematic import KinematicBackend

    class LateSonar(KinematicBackend):
        heard_at = 0.5

        def read_ranges(self):  # type: ignore[no-untyped-def]
            ranges = super().read_ranges()
            if self.now() < self.heard_at:
                ranges[1] = np.nan
            return ranges

    def backend(heard_at: float) -> LateSonar:
        robots = LateSonar(np.array([[0.0, 0.0], [3.0, 0.0]]), np.zeros(2), TestbedConfig())
        robots.heard_at = heard_at
        return robots

    now = backend(0.0)
    assert wait_for_sonar(now) and now.now() == 0.0
    late = backend(0.5)
    assert wait_for_sonar(late) and 0.5 <= late.now() < 0.6
    never = backend(math.inf)
    assert not wait_for_sonar(never) and START_GRACE <= never.now() < START_GRACE + 0.1


WRITER = r"""
import math, sys, time
from biosteer.runtime import dds
from biosteer.runtime.messages import ULTRASOUND, Header, Range, Time
cfg = dds.DdsConfig.loopback(int(sys.argv[1]))
topic, name, value, rate = sys.argv[2], sys.argv[3], float(sys.argv[4]), float(sys.argv[5])
fault = sys.argv[6] if len(sys.argv) > 6 else ""
bad = fault == "bad-stamp"  # nanosec >= 10^9
sonar = "sonar" if fault == "bad-frame" else "sonar_"  # "p1/sonar3" names no sonar
out = dds.writer(cfg, topic, Range, dds.best_effort_qos())
print("writing", flush=True)
while True:
    stamp = Time.from_seconds(time.time())
    if bad:
        stamp = Time(stamp.sec, 2_000_000_000)
    for k in range(8):
        out.write(Range(Header(stamp, f"{name}/{sonar}{k}"), ULTRASOUND, 0.26, 0.1, 5.0, value))
    time.sleep(1.0 / rate)
"""

READER = r"""
import json, math, sys, time
from biosteer.runtime import dds
from biosteer.runtime.ros2_backend import ControllerClock, DEPTH
from biosteer.runtime.sonar import SonarRings
cfg = dds.DdsConfig.loopback(int(sys.argv[1]))
rings = SonarRings(cfg, ["p1"], ["/p1/sonar"], 8, 1.0, ControllerClock(), DEPTH)
print("reading", flush=True)
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    row = rings.read()[0]
    left = any("writer has left" in line for line in rings.audit.notices)
    cells = ["nan" if math.isnan(v) else v for v in row.tolist()]
    print(json.dumps([time.monotonic(), cells, left, int(rings.foreign[0])]), flush=True)
    time.sleep(0.02)
print(json.dumps({"notices": rings.audit.notices}), flush=True)
"""


def _start(script: str, domain: int, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", script, str(domain), *args],
                            env=dds_env(domain), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=ROOT,
                            start_new_session=True)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_flood_of_inf_from_a_second_writer_and_a_killed_driver_over_dds(domain: int) -> None:
    """Over real DDS between processes: writers of malformed stamps (``nanosec >= 10^9``), of
    ``nan`` ranges and of frame ids that name no sonar, first on the topic, are never read, do
    not keep the genuine driver out and are told once each; while the driver (0.2 m on every
    sonar) runs, a second participant's 200 rings/s of ``+inf`` never show; once the driver is
    killed (SIGKILL: no goodbye on the wire) the ring reads ``nan`` (unheard, which holds the
    robot) within ``max_age``, never ``inf`` (clear), until DDS reports the driver gone."""
    reader = _start(READER, domain, "16")
    genuine = hostile = junk = erroneous = unnamed = None
    try:
        assert reader.stdout is not None and reader.stdout.readline().strip() == "reading"
        # first on the topic, but malformed stamps, nan (REP 117: an erroneous reading) or
        # frame ids that name no sonar:
        # never read, never the source
        junk = _start(WRITER, domain, "/p1/sonar", "p1", "0.7", "20", "bad-stamp")
        erroneous = _start(WRITER, domain, "/p1/sonar", "p1", "nan", "20")
        unnamed = _start(WRITER, domain, "/p1/sonar", "p1", "0.6", "20", "bad-frame")
        time.sleep(1.5)
        genuine = _start(WRITER, domain, "/p1/sonar", "p1", "0.2", "20")
        time.sleep(3.0)
        hostile = _start(WRITER, domain, "/p1/sonar", "p1", "inf", "200")
        time.sleep(4.0)
        killed = time.monotonic()
        genuine.kill()
        out, _ = reader.communicate(timeout=60)
    finally:
        for proc in (junk, erroneous, unnamed, genuine, hostile, reader):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(10)
    lines = out.strip().splitlines()
    polls = [json.loads(ln) for ln in lines if ln.startswith("[")]
    notices = json.loads(lines[-1])["notices"]
    t = np.array([p[0] for p in polls])
    row = [p[1] for p in polls]
    left = np.array([p[2] for p in polls])
    assert len(polls) > 300, lines[-5:]
    ok = [r == [0.2] * 8 or r == [float(np.float32(0.2))] * 8 for r in row]
    unheard = np.array([r == ["nan"] * 8 for r in row])
    first = int(np.argmax(ok))
    assert any(ok) and t[first] < killed - 3.0, "the genuine driver was read"
    # nothing but the genuine ring's readings, or silence, on every sonar until the driver has
    # been reported gone (a poll may fall within a ring: some sonars heard, the rest not yet)
    genuine_or_unheard = {"nan", 0.2, float(np.float32(0.2))}
    before_left = ~left
    assert all(set(row[i]) <= genuine_or_unheard for i in range(len(row)) if before_left[i]), \
        [r for i, r in enumerate(row) if before_left[i] and not set(r) <= genuine_or_unheard][:3]
    alive = (t >= t[first]) & (t < killed)
    assert np.mean(np.array(ok)[alive]) > 0.97
    after = (t > killed + 1.0 + 0.3) & before_left
    assert after.sum() > 20 and unheard[after].all(), "a dead driver reads nan, not inf"
    assert polls[-1][3] > 1000, "the flood was received and rejected"
    assert any("p1: sonar samples from a second writer" in n for n in notices), notices
    # the first writers' faults, told once each
    for told in ("p1: sonar readings whose stamp is malformed (nanosec >= 10^9) are dropped",
                 "p1: sonar readings whose frame_id names no sonar 0..7 are dropped (got "
                 "'p1/sonar", "p1: sonar readings of nan (REP 117: erroneous) are no reading"):
        assert sum(n.startswith(told) for n in notices) == 1, (told, notices)
