"""The safety layer's rules one by one, in process (the wire versions: test_safety_wire.py)."""

from __future__ import annotations

import math
import os
import signal
import threading

import numpy as np
import pytest

from biosteer.robots.model import PIONEER_3DX
from biosteer.robots.pose_audit import PoseAudit
from biosteer.robots.protocol import Command
from biosteer.robots.safety import (
    Arena,
    SafeBackend,
    SafetyLimits,
    limit_acceleration,
    quaternion_problem,
    sanitize,
)
from test_ros_procs import domain_fixture  # noqa: F401 - the `domain` fixture
from test_ros_units import FakeRobots

PERIOD = 0.04


def _tick(robots: FakeRobots, safe: SafeBackend, dt: float = PERIOD, go: float = 0.06
          ) -> np.ndarray:
    robots.t += dt
    robots.stamp[:] = robots.t
    poses = safe.read_poses()
    safe.send(Command(np.full(len(robots.heading), go), np.zeros(len(robots.heading))))
    return np.asarray(poses.valid)


def test_a_teleport_is_rejected_and_the_genuine_track_goes_on() -> None:
    robots = FakeRobots(2)
    safe = SafeBackend(robots, PERIOD, arena=Arena(-20, 20, -20, 20))
    _tick(robots, safe)
    robots.position[0] = (19.5, -19.5)
    assert _tick(robots, safe).tolist() == [False, True]
    assert safe.audit.counts["teleport"].tolist() == [1, 0]
    robots.position[0] = (0.002, 0.0)  # the genuine pose again, close to the last accepted
    assert _tick(robots, safe).tolist() == [True, True]
    assert safe.read_poses().position[0].tolist() == [0.002, 0.0]


def test_after_teleports_a_consistent_track_is_reacquired_with_the_robot_stopped() -> None:
    robots = FakeRobots(1)
    limits = SafetyLimits(reacquire_time=0.5)
    safe = SafeBackend(robots, PERIOD, limits=limits, arena=Arena(-20, 20, -20, 20))
    _tick(robots, safe)
    robots.position[0] = (5.0, 5.0)  # carried away by hand: a new, consistent track
    stopped = []
    for _ in range(int(0.5 / PERIOD) + 2):
        valid = _tick(robots, safe)
        stopped.append(robots.sent[-1].forward_speed[0] == 0.0)
        if valid[0]:
            break
    assert valid[0], "re-acquired"
    assert safe.read_poses().position[0].tolist() == [5.0, 5.0]
    assert all(stopped[3:-1]), "stopped by the watchdog while the new track builds"
    assert any("re-acquired" in line for line in safe.audit.notices)
    assert safe.audit.counts["teleport"][0] >= 0.5 / PERIOD - 1


def test_stamps_ahead_are_rejected_and_never_make_a_pose_fresher_than_now() -> None:
    robots = FakeRobots(2)
    safe = SafeBackend(robots, PERIOD)
    _tick(robots, safe)
    robots.t += PERIOD
    robots.stamp[:] = robots.t
    robots.stamp[0] = robots.t + 3600.0
    robots.stamp[1] = robots.t + 0.03  # within the 50 ms skew: counted as captured now
    poses = safe.read_poses()
    assert safe.audit.counts["future_stamp"].tolist() == [1, 0]
    assert poses.stamp[1] == robots.t
    # the genuine samples that follow are not blocked by the rejected one
    robots.position[0] += 0.001
    assert _tick(robots, safe).tolist() == [True, True]
    # and robot 0's watchdog runs on: without new samples it goes stale on time
    robots.stamp[0] = robots.t
    for k in range(1, 6):
        robots.t += PERIOD
        assert safe.read_poses().valid[0] == (k <= 3)


def test_duplicate_stamps_with_other_content_are_rejected() -> None:
    robots = FakeRobots(1)
    safe = SafeBackend(robots, PERIOD)
    _tick(robots, safe)
    assert safe.read_poses().valid[0], "the same sample again stays valid"
    robots.position[0] = (0.01, 0.0)  # same stamp, other content
    assert not safe.read_poses().valid[0]
    assert safe.audit.counts["duplicate_stamp"].tolist() == [1]


def test_valid_is_the_inner_valid_and_acceptance_and_only_the_watchdog_stops() -> None:
    robots = FakeRobots(2)
    safe = SafeBackend(robots, PERIOD)
    for _ in range(10):
        _tick(robots, safe)
    robots.valid[0] = False  # a dropout in the simulated motion capture
    robots.position[1] = (np.nan, 0.0)  # rejected
    valid = _tick(robots, safe)
    assert valid.tolist() == [False, False]
    assert robots.sent[-1].forward_speed.tolist() == [0.06, 0.06], "watchdog still fresh"


def test_commands_ramp_at_the_model_acceleration_and_stop_at_once() -> None:
    robots = FakeRobots(1)
    safe = SafeBackend(robots, PERIOD)
    speeds = []
    for _ in range(8):
        _tick(robots, safe, go=0.3)
        speeds.append(robots.sent[-1].forward_speed[0])
    np.testing.assert_allclose(np.diff([0.0, *speeds])[:7], PIONEER_3DX.max_accel * PERIOD)
    robots.stamp[0] = robots.t  # poses stop: stopped at once, not ramped down
    for _ in range(4):
        robots.t += PERIOD
        safe.read_poses()
        safe.send(Command(np.full(1, 0.3), np.zeros(1)))
    assert robots.sent[-1].forward_speed[0] == 0.0


def test_acceleration_limit_is_per_wheel_and_keeps_the_curvature() -> None:
    limits = SafetyLimits()
    out = limit_acceleration(Command(np.array([0.3]), np.array([1.0])),
                             Command(np.zeros(1), np.zeros(1)), limits, PERIOD)
    half = 0.5 * PIONEER_3DX.axle_track
    wheel = max(abs(out.forward_speed[0] - half * out.turn_rate[0]),
                abs(out.forward_speed[0] + half * out.turn_rate[0]))
    assert math.isclose(wheel, PIONEER_3DX.max_accel * PERIOD)
    assert math.isclose(out.turn_rate[0] / out.forward_speed[0], 1.0 / 0.3)


def test_wheel_speeds_stay_within_the_model() -> None:
    limits = SafetyLimits(max_speed=1.2, max_turn_rate=PIONEER_3DX.max_turn_rate)
    out = sanitize(Command(np.array([1.2]), np.array([5.0])), limits)
    half = 0.5 * PIONEER_3DX.axle_track
    assert abs(out.forward_speed[0]) + half * abs(out.turn_rate[0]) <= (
        PIONEER_3DX.max_wheel_speed + 1e-12)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"max_speed": 2.0}, "max_speed: 2 m/s exceeds the robot model's 1.2 m/s (Pioneer 3-DX)"),
    ({"max_turn_rate": 10.0}, "max_turn_rate: 572.958 deg/s exceeds the robot model's 300 deg/s"),
    ({"max_accel": 1.0}, "max_accel: 1 m/s^2 exceeds the robot model's 0.3 m/s^2"),
    ({"stale_periods": 10**9}, "stale_periods: must be a whole number in 1..50"),
    ({"max_speed": math.nan}, "max_speed: must be a finite number"),
    ({"allow_reverse": 1}, "allow_reverse: must be true or false"),
    ({"max_tilt": 4.0}, "max_tilt: must be in (0, 1.5708] rad"),
])
def test_limits_are_bounded_by_the_robot_model(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError) as info:
        SafetyLimits(**kwargs)  # type: ignore[arg-type]
    assert str(info.value).startswith(message.split(":")[0] + ":")
    assert message in str(info.value)


def test_quaternion_checks() -> None:
    limits = SafetyLimits()
    s45 = math.sqrt(0.5)
    assert quaternion_problem(1.0, 0.0, 0.0, 0.0, limits) is None
    assert quaternion_problem(math.cos(1.0), 0.0, 0.0, math.sin(1.0), limits) is None
    assert quaternion_problem(0.0, 0.0, math.inf, math.inf, limits) == "non_finite"
    assert quaternion_problem(0.0, 0.0, 0.0, 0.0, limits) == "bad_quaternion"
    assert quaternion_problem(2.0, 0.0, 0.0, 0.0, limits) == "bad_quaternion"
    assert quaternion_problem(s45, s45, 0.0, 0.0, limits) == "tilted"
    small = math.radians(5.0)  # a 5 deg tilt is a robot on a ramp: fine
    assert quaternion_problem(math.cos(small / 2), math.sin(small / 2), 0.0, 0.0, limits) is None


def test_pose_audit_counts_and_lines() -> None:
    audit = PoseAudit(("p1", "p2"))
    audit.reject("teleport", 0)
    audit.reject("future_stamp", np.array([True, True]))
    audit.notice("k", "once")
    audit.notice("k", "twice")
    assert audit.notices == ["once"]
    assert audit.lines() == ["p1: future_stamp 1, teleport 1", "p2: future_stamp 1"]
    both = audit.merged(audit)
    assert both.total().tolist() == [4, 2]
    with pytest.raises(ValueError, match="cause"):
        audit.reject("cosmic_rays", 0)


def test_an_unreadable_estop_counts_as_engaged() -> None:
    robots = FakeRobots(1)

    def broken() -> bool:
        raise RuntimeError("dds gone")

    safe = SafeBackend(robots, PERIOD, estop=broken)
    _tick(robots, safe)
    assert robots.sent[-1].forward_speed[0] == 0.0 and safe.estop_engaged


def test_losing_some_robots_is_reported_once_and_all_stops_the_run() -> None:
    from biosteer.runtime.deploy import DeployState

    robots = FakeRobots(2)
    safe = SafeBackend(robots, PERIOD)
    rosout: list[tuple[int, str]] = []
    state = DeployState(("r0", "r1"), 0.0, lost_timeout=0.2,
                        rosout=lambda level, line: rosout.append((level, line)))
    lines: list[str] = []
    for k in range(30):
        robots.t += PERIOD
        robots.stamp[1] = robots.t
        if k < 5 or k > 20:
            robots.stamp[0] = robots.t
        safe.read_poses()
        safe.send(Command(np.full(2, 0.06), np.zeros(2)))
        state.record(safe, robots.t, lines.append)
        assert not state.all_lost(robots.t)
    assert lines == ["deploy: r0: no fresh pose for 0.2 s; stopped until its poses return",
                     "deploy: r0: fresh poses again"]
    assert rosout == [(30, lines[0]), (20, lines[1])]  # WARN lost, INFO back (/rosout levels)
    assert state.watchdog_ticks[0] > 10 and state.watchdog_ticks[1] == 0
    for _ in range(10):
        robots.t += PERIOD
        safe.read_poses()
        state.record(safe, robots.t, lines.append)
    assert state.all_lost(robots.t) and "no fresh pose from any robot" in state.lost_all


def test_every_notice_of_the_merged_audit_is_reported_once() -> None:
    """The safety layer's audit merges its own notices with the pose source's (and the
    sonar's): each list grows on its own, so a notice added to the first after one of the
    second was reported is reported too, and a repeated line each time it is added (a count
    of lines shown, not an index into the merged list, which shifted)."""
    from biosteer.runtime.deploy import DeployState

    class Audited(FakeRobots):
        audit = PoseAudit(("r0",))

    robots = Audited(1)
    safe = SafeBackend(robots, PERIOD)
    state = DeployState(("r0",), 0.0, lost_timeout=10.0)
    lines: list[str] = []

    def tick() -> None:
        _tick(robots, safe)
        state.record(safe, robots.t, lines.append)

    robots.audit.notices.append("r0: from the source")
    tick()
    safe._audit.notices.append("r0: from the safety layer")
    tick()
    tick()
    robots.audit.notices.append("r0: from the source")
    tick()
    assert lines == ["deploy: r0: from the source", "deploy: r0: from the safety layer",
                     "deploy: r0: from the source"]


def test_a_dds_failure_mid_run_stops_every_reachable_robot() -> None:
    from cyclonedds.core import DDSException

    from biosteer.runtime.ros2_backend import ControllerClock, DdsFailure, Ros2Backend

    class Writer:
        def __init__(self, broken: bool) -> None:
            self.broken, self.sent = broken, []

        def write(self, msg: object) -> None:
            if self.broken:
                raise DDSException(-1, "writer gone")
            self.sent.append(msg)

    from biosteer.runtime.messages import Twist

    backend = Ros2Backend.__new__(Ros2Backend)
    backend._names = ("a", "b", "c")
    backend._cmd = [Writer(False), Writer(True), Writer(False)]
    backend._twist = Twist
    backend.clock = ControllerClock()
    backend.unreachable = set()
    with pytest.raises(DdsFailure) as info:
        backend.send(Command(np.full(3, 0.1), np.zeros(3)))
    assert "writing cmd_vel of b" in str(info.value)
    assert "zero sent to the 2 of 3 robots still reachable" in str(info.value)
    assert backend.unreachable == {"b"}
    for w in (backend._cmd[0], backend._cmd[2]):
        assert w.sent[-1].linear.x == 0.0


def test_a_run_until_stopped_signalled_before_its_first_poses_ends_cleanly() -> None:
    from biosteer.runtime.deploy import StoppedBeforeStart, deploy
    from biosteer.runtime.lab import load_lab
    from test_ros_procs import LAB

    robots = FakeRobots(8)
    robots.valid[:] = False  # no pose ever arrives

    def wait(t: float) -> None:
        robots.t = max(robots.t, t)
        threading.Event().wait(0.005)

    robots.wait_until = wait  # type: ignore[method-assign]
    timer = threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    with pytest.raises(StoppedBeforeStart, match="SIGINT before the first poses"):
        deploy(load_lab(LAB, ["duration=0"]), backend=robots, log_path="",
               report=lambda _line: None, start_timeout=1e6)
    assert robots.sent[-1].forward_speed.tolist() == [0.0] * 8


def test_the_mocap_source_rejects_bad_rotations_and_keeps_the_last_good_pose() -> None:
    import time

    from biosteer.runtime.mocap import MocapPoseSource, _Quaternion, _RigidBody

    class Rotten:
        """Two frames: a good one, then one with a zero quaternion and one on its side."""

        def __init__(self) -> None:
            self.k = 0
            self.rigidBodies: dict[str, _RigidBody] = {}

        def waitForNextFrame(self) -> None:  # the motioncapture spelling
            self.k += 1
            if self.k > 2:
                time.sleep(0.05)
                return
            s45 = math.sqrt(0.5)
            good, zero, side = (_Quaternion(1, 0, 0, 0), _Quaternion(0, 0, 0, 0),
                                _Quaternion(s45, s45, 0, 0))
            self.rigidBodies = {
                "a": _RigidBody("a", np.array([float(self.k), 0.0, 0.0]),
                                good if self.k == 1 else zero),
                "b": _RigidBody("b", np.array([0.0, float(self.k), 0.0]),
                                good if self.k == 1 else side)}

    source = MocapPoseSource(Rotten(), ["a", "b"], timeout=0.2)
    try:
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and source.frames < 2:
            time.sleep(0.01)
        poses = source.latest()
    finally:
        source.close()
    assert poses.position.tolist() == [[1.0, 0.0], [0.0, 1.0]], "the first frame's poses"
    assert source.audit.counts["bad_quaternion"].tolist() == [1, 0]
    assert source.audit.counts["tilted"].tolist() == [0, 1]


HEARTBEAT = r"""
import sys, time
from biosteer.runtime import dds
from biosteer.runtime.messages import Bool
from biosteer.runtime.ros2_backend import Estop, release_topic
cfg = dds.DdsConfig.loopback(int(sys.argv[1]))
estop = Estop(cfg, "/estop", settle=0.5, heartbeat=0.3)
beat = dds.writer(cfg, "/estop", Bool, dds.latched_qos())
release = dds.writer(cfg, release_topic("/estop"), Bool, dds.reliable_qos())
def state(seconds, write=None):
    end, seen = time.monotonic() + seconds, set()
    while time.monotonic() < end:
        if write is not None:
            write()
        seen.add(estop.engaged())
        time.sleep(0.05)
    return sorted(seen)
print("settling", state(0.4), flush=True)
time.sleep(0.3)
print("beating", state(1.0, lambda: beat.write(Bool(False))), flush=True)
print("silent", state(0.3), state(0.5), flush=True)
print("beating", state(1.0, lambda: beat.write(Bool(False))), flush=True)
beat.write(Bool(True))
print("engaged", state(0.6, lambda: beat.write(Bool(False))), flush=True)
release.write(Bool(True))
time.sleep(0.2)
print("released", state(0.6, lambda: beat.write(Bool(False))), estop.events, flush=True)
"""


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_estop_settling_heartbeat_latch_and_release(domain: int) -> None:
    """``Estop`` in a process of its own: engaged while settling, while the heartbeat is
    stale, and from a ``true`` until a release (``false`` heartbeats do not release it)."""
    import subprocess
    import sys

    from test_ros_procs import ROOT, dds_env

    done = subprocess.run([sys.executable, "-c", HEARTBEAT, str(domain)], env=dds_env(domain),
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    lines = done.stdout.splitlines()
    assert lines[0] == "settling [True]", done.stdout + done.stderr
    assert lines[1].startswith("beating [False"), lines  # True only until the first beat
    assert lines[2].endswith("[True]"), lines  # 0.3 s without a heartbeat: engaged
    assert lines[3].startswith("beating [False"), lines
    assert lines[4] == "engaged [True]", lines
    assert lines[5].startswith("released [False]"), lines
    assert "['e-stop engaged', 'e-stop released']" in lines[5]
