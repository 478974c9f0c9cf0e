"""run_control_loop: deadline scheduling, pose holding, and equivalence with ``simulate``."""

from __future__ import annotations

import numpy as np
import pytest

from biosteer.geometry.exact_step import exact_step
from biosteer.geometry.frames import frames_from_headings, headings_from_frames
from biosteer.geometry.state import AgentState
from biosteer.laws.tva import TVAParams, make_tva
from biosteer.robots.controller import ControllerConfig
from biosteer.robots.loop import TickRecord, run_control_loop
from biosteer.robots.protocol import Command, PoseBatch, RobotBackend
from biosteer.simulate.engine import simulate


class IdealUnicycles:
    """Robots that follow each command exactly (no latency, no noise): an ideal backend.

    ``read_cost`` s pass on the clock at every pose read (a slow computer); ``dropped``
    maps a read index to robots whose pose is missing (NaN, invalid) in that read.
    """

    def __init__(self, position, heading, read_cost=0.0, dropped=None, start_invalid=0):
        self.position = np.array(position, dtype=float)
        self.frame = frames_from_headings(np.asarray(heading, dtype=float))
        self.t = 0.0
        self.v = np.full(len(self.position), 1e-9)
        self.w = np.zeros(len(self.position))
        self.read_cost = read_cost
        self.dropped = dropped or {}
        self.reads = 0
        self.start_invalid = start_invalid
        self.sent: list[Command] = []

    @property
    def names(self):
        return tuple(f"r{i}" for i in range(len(self.position)))

    def now(self):
        return self.t

    def _advance(self, dt):
        if dt > 0:
            self.position, self.frame = exact_step(self.position, self.frame, self.v,
                                                   (self.w / self.v)[:, None], dt)
            self.t += dt

    def wait_until(self, t):
        self._advance(t - self.t)

    def read_poses(self):
        n = len(self.position)
        valid = np.ones(n, bool)
        position = self.position.copy()
        heading = headings_from_frames(self.frame)
        if self.reads < self.start_invalid:
            valid[:] = False
        for i in self.dropped.get(self.reads, ()):
            valid[i] = False
            position[i] = np.nan
            heading[i] = np.nan
        self.reads += 1
        batch = PoseBatch(position, heading, np.full(n, self.t), valid)
        self._advance(self.read_cost)
        return batch

    def read_ranges(self):
        return np.empty((len(self.position), 0))

    def send(self, command):
        self.sent.append(command)
        self.v = np.maximum(command.forward_speed, 1e-9)
        self.w = command.turn_rate.copy()


def flock(n=6, seed=1):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (n, 2)), rng.uniform(-np.pi, np.pi, n)


def test_ideal_backend_satisfies_the_protocol():
    assert isinstance(IdealUnicycles(*flock()), RobotBackend)


def test_loop_on_ideal_robots_reproduces_the_simulation():
    position, heading = flock()
    law = make_tva(TVAParams(k=2, mu=1.0))
    cfg = ControllerConfig(speed=0.06, turn_rate_max=1e3, sonar_avoid=False)
    ds = run_control_loop(IdealUnicycles(position, heading), law, cfg, rate_hz=25.0,
                          duration=4.0)
    sim = simulate(law, AgentState(position, frames_from_headings(heading), np.full(6, 0.06)),
                   dt=0.04, steps=100)
    np.testing.assert_allclose(ds["time"].values, sim["time"].values, atol=1e-12)
    np.testing.assert_allclose(ds["position"].values, sim["position"].values, atol=1e-12)
    np.testing.assert_allclose(ds["turn_rate"].values, sim["turn_rate"].values, atol=1e-12)
    np.testing.assert_allclose(ds["commanded_turn_rate"].values, sim["turn_rate"].values,
                               atol=1e-12)
    np.testing.assert_allclose(ds["flock_contrast"].values, sim["flock_contrast"].values,
                               atol=1e-12)
    # measured heading rate over each tick equals the command (ideal robots)
    np.testing.assert_allclose(ds["achieved_turn_rate"].values[:-1],
                               ds["commanded_turn_rate"].values[:-1], atol=1e-9)
    for name in ("sonar_triggered", "pose_valid", "compute_time", "saturated", "pose_age"):
        assert name in ds
    assert ds.attrs["robots"] == "r0,r1,r2,r3,r4,r5"


def test_ticks_follow_deadlines_without_drift_and_late_ones_are_skipped():
    position, heading = flock(3)
    law = make_tva(TVAParams(k=1))
    cfg = ControllerConfig(sonar_avoid=False)
    # 10 ms per read: late but within the period, so every tick still runs on its deadline
    ds = run_control_loop(IdealUnicycles(position, heading, read_cost=0.01), law, cfg,
                          rate_hz=25.0, duration=2.0)
    np.testing.assert_allclose(ds["time"].values, np.arange(51) * 0.04, atol=1e-12)
    assert ds.attrs["missed_ticks"] == 0
    # 100 ms per read: ticks that start over a period late are skipped, never bunched
    ds = run_control_loop(IdealUnicycles(position, heading, read_cost=0.1), law, cfg,
                          rate_hz=25.0, duration=2.0)
    ticks = ds["time"].values / 0.04
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-9)
    assert ds.attrs["missed_ticks"] > 0
    assert ds.sizes["time"] + ds.attrs["missed_ticks"] == 51
    assert np.all(np.diff(ticks) >= 2.0 - 1e-9)


def test_dropped_poses_are_held_and_flagged():
    position, heading = flock(3)
    backend = IdealUnicycles(position, heading, dropped={r: (0,) for r in range(6, 11)})
    ds = run_control_loop(backend, make_tva(TVAParams(k=1)), ControllerConfig(sonar_avoid=False),
                          duration=1.0)
    valid = ds["pose_valid"].values
    # read 0 is the start check; tick k reads index k + 1
    assert not valid[5:10, 0].any() and valid[:5, 0].all() and valid[10:, 0].all()
    assert valid[:, 1:].all()
    held = ds["position"].values[4:10, 0]
    np.testing.assert_array_equal(held, np.repeat(held[:1], 6, axis=0))
    assert np.isnan(ds["achieved_turn_rate"].values[4:10, 0]).all()
    np.testing.assert_allclose(ds["pose_age"].values[9, 0], 0.2, atol=1e-9)


def test_waits_for_first_poses_and_names_missing_robots():
    position, heading = flock(2)
    ds = run_control_loop(IdealUnicycles(position, heading, start_invalid=3),
                          make_tva(TVAParams(k=1)), ControllerConfig(), duration=0.4)
    assert ds.sizes["time"] == 11
    with pytest.raises(RuntimeError, match=r"no pose from robots \['r0', 'r1'\]"):
        run_control_loop(IdealUnicycles(position, heading, start_invalid=10**6),
                         make_tva(TVAParams(k=1)), ControllerConfig(), duration=0.4,
                         start_timeout=1.0)


def test_on_tick_should_stop_and_final_stop_command():
    position, heading = flock(3)
    backend = IdealUnicycles(position, heading)
    ticks: list[TickRecord] = []
    ds = run_control_loop(backend, make_tva(TVAParams(k=1)), ControllerConfig(), duration=2.0,
                          on_tick=ticks.append, should_stop=lambda: len(ticks) >= 10)
    assert ds.sizes["time"] == 10 and len(ticks) == 10
    assert [t.k for t in ticks] == list(range(10))
    assert all(t.compute_time_s >= 0 for t in ticks)
    np.testing.assert_array_equal(backend.sent[-1].forward_speed, 0.0)
    np.testing.assert_array_equal(backend.sent[-1].turn_rate, 0.0)


def test_duration_must_be_a_whole_number_of_periods():
    with pytest.raises(ValueError, match="duration"):
        run_control_loop(IdealUnicycles(*flock(2)), make_tva(TVAParams(k=1)),
                         ControllerConfig(), rate_hz=25.0, duration=1.01)


def test_time_varying_speeds_match_the_simulation():
    from biosteer.simulate.speed import SinusoidSpeed

    position, heading = flock(4, seed=3)
    law = make_tva(TVAParams(k=2))
    profile = SinusoidSpeed(np.full(4, 0.06), np.full(4, 0.02), 4.0, np.arange(4.0))
    cfg = ControllerConfig(turn_rate_max=1e3, sonar_avoid=False)
    ds = run_control_loop(IdealUnicycles(position, heading), law, cfg, duration=2.0,
                          speed=profile)
    sim = simulate(law, AgentState(position, frames_from_headings(heading), profile(0.0)),
                   dt=0.04, steps=50, speed=profile)
    np.testing.assert_allclose(ds["speed"].values, sim["speed"].values, atol=1e-15)
    np.testing.assert_allclose(ds["position"].values, sim["position"].values, atol=1e-12)
