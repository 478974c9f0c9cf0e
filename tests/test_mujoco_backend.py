"""The MuJoCo test-bed, with real MuJoCo: kinematic agreement, turning rates, sonars, contacts.

Stated tolerances (10 s runs, noise-free motion capture, the default 30 ms actuation latency):
- straight 0.2 m/s: position within 1 cm of the kinematic backend, heading within 1e-6 rad;
- constant-turn arcs (0.5 to 1 rad/s, up to 0.2 m/s): positions within 3 cm, headings
  within 0.15 rad, steady achieved turning rate within 2 % of the commanded one;
- sonar ranges to walls within 1 mm of the kinematic ray casts and of the closed form.
"""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from biosteer.config.errors import ConfigError
from biosteer.geometry.frames import wrap_angle as wrap
from biosteer.laws.base import Controls
from biosteer.laws.tva import TVAParams, make_tva
from biosteer.robots.controller import ControllerConfig
from biosteer.robots.loop import run_control_loop
from biosteer.robots.model import PIONEER_3DX
from biosteer.robots.protocol import Command
from biosteer.runs import run
from biosteer.scenarios.registry import builtin_names, builtin_text
from biosteer.scenarios.spec import load_scenario, loads_scenario
from biosteer.testbed import backend as testbed_backend
from biosteer.testbed.config import (
    MocapConfig,
    PredatorConfig,
    RobotErrorConfig,
    SonarConfig,
    TestbedConfig,
)
from biosteer.testbed.config import testbed_config as load_testbed_table
from biosteer.testbed.contacts import WALL
from biosteer.testbed.kinematic import KinematicBackend
from biosteer.testbed.mujoco_backend import MujocoBackend, steps_per_period
from biosteer.testbed.mujoco_model import MujocoModelParams, build_mjcf, chassis_outline
from biosteer.testbed.sonar import sonar_ranges

PERIOD = 0.04
EXACT = TestbedConfig(
    arena=(20.0, 20.0),
    arena_centre=(0.0, 0.0),
    wheel_noise=0.0,
    errors=RobotErrorConfig.ideal(),
    mocap=MocapConfig(position_noise=0.0, heading_noise=0.0, dropout_probability=0.0),
    sonar=SonarConfig(noise=0.0),
)
HALF_LENGTH = 0.5 * PIONEER_3DX.body_length
HALF_WIDTH = 0.5 * PIONEER_3DX.body_width


def drive(backend, forward, turn, seconds):
    """Hold one command for ``seconds``; returns true (ticks, n, 2) positions, (ticks, n)
    unwrapped headings and the achieved turning rate of every period."""
    n = len(backend.names)
    positions, headings, rates = [], [], []
    start = round(backend.now() / PERIOD)
    for k in range(start + 1, start + round(seconds / PERIOD) + 1):
        backend.send(Command(np.broadcast_to(forward, n).copy(), np.broadcast_to(turn, n).copy()))
        backend.wait_until(k * PERIOD)
        pose = backend.true_poses()
        positions.append(pose.position)
        headings.append(pose.heading)
        rates.append(getattr(backend, "achieved_turn_rate", np.zeros(n)).copy())
    return np.array(positions), np.unwrap(np.array(headings), axis=0), np.array(rates)


def tilt(backend):
    """(m,) rad: how far each chassis leans from upright (roll and pitch together)."""
    q = backend.data.qpos
    a = backend.index.qpos
    return np.arccos(np.clip(1.0 - 2.0 * (q[a + 4] ** 2 + q[a + 5] ** 2), -1.0, 1.0))


def test_timestep_that_does_not_divide_the_period_is_refused():
    assert steps_per_period(0.04, 0.002) == 20
    with pytest.raises(ValueError, match="does not divide the control period"):
        steps_per_period(0.04, 0.003)
    config = replace(EXACT, mujoco=MujocoModelParams(timestep=0.003))
    with pytest.raises(ValueError, match=r"mujoco.timestep: 0.003 s does not divide"):
        MujocoBackend(np.zeros((1, 2)), np.zeros(1), config)
    # the configuration of a MuJoCo test-bed refuses it on load, with the kinematic
    # physics_dt's rule and words (testbed.config.whole_steps)
    with pytest.raises(ValueError, match=r"^mujoco.timestep: 0.003 s does not divide the "
                       r"control period 0.04 s into whole steps \(13.3333\); use period / k "
                       r"for a whole k, e.g. 0.00285714 s$"):
        replace(EXACT, backend="mujoco", mujoco=MujocoModelParams(timestep=0.003))
    with pytest.raises(ValueError, match=r"^physics_dt: 0.003 s does not divide the control "
                       r"period 0.04 s into whole steps"):
        replace(EXACT, physics_dt=0.003)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [("timestep", 0.0, "timestep: must be"), ("integrator", "Verlet", "integrator: must be one"),
     ("sonar_height", 0.5, "sonar_height: must lie on the chassis"),
     ("body_friction", -1.0, "body_friction: must be")],
)  # fmt: skip
def test_model_params_name_the_bad_field(field, value, message):
    with pytest.raises(ValueError, match=message):
        MujocoModelParams(**{field: value})


def test_model_has_sphere_wheel_contacts_cylinder_visuals_and_a_predator():
    import mujoco

    xml = build_mjcf(np.array([[0.0, 0.0], [1.0, 0.0]]), np.zeros(2), (-2, 2, -2, 2),
                     predator=(np.array([0.0, 1.0]), 0.0))  # fmt: skip
    model = mujoco.MjModel.from_xml_string(xml)
    geoms = [model.geom(i) for i in range(model.ngeom)]
    wheel = model.geom("r1_left_contact")
    assert wheel.type[0] == mujoco.mjtGeom.mjGEOM_SPHERE
    assert wheel.size[0] == pytest.approx(PIONEER_3DX.wheel_radius)
    cylinders = [g for g in geoms if g.type[0] == mujoco.mjtGeom.mjGEOM_CYLINDER]
    assert len(cylinders) == 6 and all(g.contype[0] == g.conaffinity[0] == 0 for g in cylinders)
    assert model.nu == 6  # two velocity actuators per robot, predator included
    assert model.body("predator").id > 0 and model.geom("wall_north").id > 0
    mass = sum(model.body_mass[model.body_rootid == model.body("r0").id])
    assert mass == pytest.approx(PIONEER_3DX.mass)
    # the chassis: the 455 x 381 mm footprint with its corners cut at the 260 mm swing radius
    outline = chassis_outline()
    reach = np.linalg.norm(outline, axis=1)
    assert outline.shape == (8, 2) and reach.max() == pytest.approx(PIONEER_3DX.swing_radius)
    assert np.abs(outline).max(axis=0) == pytest.approx([HALF_LENGTH, HALF_WIDTH])
    assert model.geom("r0_chassis").type[0] == mujoco.mjtGeom.mjGEOM_MESH
    assert model.mesh_vertnum[0] == 16


def test_straight_runs_and_arcs_agree_with_the_kinematic_backend():
    # four robots far apart, one command each: straight, slow arc, fast arc, the 50 deg/s turn
    position = np.array([[-6.0, 0.0], [0.0, 5.0], [0.0, -5.0], [5.0, 0.0]])
    forward = np.array([0.2, 0.06, 0.2, 0.06])
    turn = np.array([0.0, 0.5, -1.0, math.radians(50.0)])
    kin = drive(KinematicBackend(position, np.zeros(4), EXACT), forward, turn, 10.0)
    phys = MujocoBackend(position, np.zeros(4), EXACT)
    mj = drive(phys, forward, turn, 10.0)
    assert phys.take_contacts() == ()
    error = np.linalg.norm(kin[0] - mj[0], axis=2).max(axis=0)
    assert error[0] < 0.01 and np.all(error[1:] < 0.03), error
    heading_error = np.abs(kin[1] - mj[1]).max(axis=0)
    assert heading_error[0] < 1e-6 and np.all(heading_error[1:] < 0.15), heading_error
    # the commanded rate (after the wheel limits) is what the robots achieve once settled
    np.testing.assert_allclose(phys.commanded_turn_rate, turn)
    steady = mj[2][-125:].mean(axis=0)
    np.testing.assert_allclose(steady[1:], turn[1:], rtol=0.02)
    assert abs(steady[0]) < 1e-6
    # closed form of the straight run: 10 s at 0.2 m/s, less the 0.67 s ramp at 0.3 m/s^2,
    # the 30 ms latency and the 50 ms wheel lag
    spec, latency = PIONEER_3DX, EXACT.actuation_latency
    ideal = 0.2 * (10.0 - latency - spec.wheel_time_constant) - 0.5 * 0.2**2 / spec.max_accel
    assert mj[0][-1, 0, 0] - position[0, 0] == pytest.approx(ideal, abs=0.01)


def test_poses_come_through_the_motion_capture_model():
    backend = MujocoBackend(np.zeros((1, 2)), np.zeros(1), EXACT, names=["alpha"])
    assert backend.names == ("alpha",)
    assert not backend.read_poses().valid[0]  # the first frame is still 10 ms in flight
    drive(backend, 0.2, 0.0, 4.0)
    seen, truth = backend.read_poses(), backend.true_poses()
    assert seen.valid[0] and truth.stamp[0] - seen.stamp[0] == pytest.approx(0.01)
    # at 0.2 m/s the 10 ms old frame lags the truth by 2 mm
    lag = truth.position[0, 0] - seen.position[0, 0]
    assert lag == pytest.approx(0.2 * EXACT.mocap.latency, rel=0.05)
    noisy = MujocoBackend(np.zeros((1, 2)), np.zeros(1), replace(EXACT, mocap=MocapConfig()))
    noisy.wait_until(0.04)
    error = noisy.read_poses().position - noisy.true_poses().position
    assert 0 < np.abs(error).max() < 0.003


def test_closed_backend_refuses_to_step_and_scenario_tables_convert_units():
    backend = MujocoBackend(np.zeros((1, 2)), np.zeros(1), EXACT)
    backend.close()
    with pytest.raises(RuntimeError, match="closed"):
        backend.wait_until(0.04)
    config = load_testbed_table({"mujoco": {"timestep": "4 ms", "sonar_height": "150 mm"}})
    assert config.mujoco.timestep == pytest.approx(0.004)
    assert config.mujoco.sonar_height == pytest.approx(0.15)
    with pytest.raises(ConfigError, match=r"testbed\.mujoco\.time_step"):
        load_testbed_table({"mujoco": {"time_step": 0.004}})


def test_wheel_limits_bound_the_commanded_turn_rate():
    backend = MujocoBackend(np.zeros((1, 2)), np.zeros(1), EXACT)
    backend.send(Command(np.array([1.2]), np.array([10.0])))
    assert backend.commanded_turn_rate[0] == pytest.approx(PIONEER_3DX.max_turn_rate)
    wheel = 0.5 * PIONEER_3DX.axle_track * PIONEER_3DX.max_turn_rate
    assert backend.commanded_forward_speed[0] == pytest.approx(PIONEER_3DX.max_wheel_speed - wheel)


def test_wheel_noise_is_seeded_and_runs_repeat_exactly():
    noisy = replace(EXACT, wheel_noise=0.005)

    def heading_after(config, seed):
        backend = MujocoBackend(np.zeros((1, 2)), np.zeros(1), config, seed=seed)
        return drive(backend, 0.2, 0.0, 3.0)[1][-1, 0]

    assert heading_after(EXACT, 1) == heading_after(EXACT, 2) == pytest.approx(0.0, abs=1e-9)
    assert heading_after(noisy, 1) == heading_after(noisy, 1)
    assert abs(heading_after(noisy, 1) - heading_after(noisy, 2)) > 1e-4


def test_sonar_sees_walls_at_the_kinematic_ranges_and_the_closed_form():
    position = np.array([[1.0, -2.0]])
    for heading in (0.0, 0.7, -2.4):
        phys = MujocoBackend(position, np.array([heading]), replace(EXACT, arena=(6.0, 5.0)))
        ranges = phys.read_ranges()
        expected = sonar_ranges(position, np.array([heading]), position, np.array([0.01]),
                                np.array([0]), phys.bounds)  # fmt: skip
        np.testing.assert_allclose(ranges, expected, atol=1e-3)
        assert np.isfinite(ranges).sum() >= 6  # most within the 5 m range: a real comparison
    # heading 0: the -90 deg sonar looks straight at the south wall
    phys = MujocoBackend(position, np.zeros(1), replace(EXACT, arena=(6.0, 5.0)))
    south = phys.read_ranges()[0, PIONEER_3DX.sonar_angles.index(-90.0)]
    wall = position[0, 1] - phys.bounds[2]
    assert south == pytest.approx(wall - PIONEER_3DX.sonar_offset, abs=1e-6)


def test_sonar_sees_robot_chassis_and_not_its_own_wheels():
    # robot 0 at the origin; robot 1 beside it (broadside), robot 2 ahead (turned 90 deg)
    position = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    heading = np.array([0.0, 0.0, math.pi / 2])
    ranges = MujocoBackend(position, heading, EXACT).read_ranges()
    angles = list(PIONEER_3DX.sonar_angles)
    offset = PIONEER_3DX.sonar_offset
    assert ranges[0, angles.index(90.0)] == pytest.approx(1.0 - HALF_WIDTH - offset, abs=1e-6)
    ahead = (1.0 - HALF_WIDTH) / math.cos(math.radians(10.0)) - offset
    assert ranges[0, angles.index(10.0)] == pytest.approx(ahead, abs=1e-6)
    assert ranges[0, angles.index(-10.0)] == pytest.approx(ahead, abs=1e-6)
    # nothing but walls 10 m away elsewhere: beyond the 5 m maximum range
    assert np.isinf(ranges[0, angles.index(-90.0)]) and np.isinf(ranges[0, angles.index(50.0)])
    # robot 1's -90 deg sonar sees robot 0's flank; no robot reads its own wheels (~0 m)
    assert ranges[1, angles.index(-90.0)] == pytest.approx(1.0 - HALF_WIDTH - offset, abs=1e-6)
    assert np.all(ranges > PIONEER_3DX.sonar_range[0])


def test_sonar_clips_near_echoes_to_the_minimum_range_and_adds_noise():
    # robot 1 beside robot 0, their flanks 6 cm apart: closer than the 0.15 m minimum range
    position = np.array([[0.0, 0.0], [0.0, 2 * HALF_WIDTH + 0.06]])
    exact = replace(EXACT, arena=(6.0, 6.0))  # walls within the sonars' range
    noisy = replace(exact, sonar=SonarConfig(noise=0.005))
    ranges = MujocoBackend(position, np.zeros(2), noisy, seed=3).read_ranges()
    assert ranges[0, 0] == PIONEER_3DX.sonar_range[0]
    clean = MujocoBackend(position, np.zeros(2), exact).read_ranges()
    assert clean[0, 0] == PIONEER_3DX.sonar_range[0]
    seen = np.isfinite(clean) & (clean > PIONEER_3DX.sonar_range[0])
    noise = ranges[seen] - clean[seen]
    assert noise.size and 0 < np.abs(noise).max() < 0.03


def test_robots_do_not_pass_through_walls():
    backend = MujocoBackend(np.array([[0.0, 0.0]]), np.zeros(1), replace(EXACT, arena=(3.0, 3.0)))
    positions, _, _ = drive(backend, 1.2, 0.0, 4.0)
    # the front of the chassis stops at the east wall (x = 1.5), a few mm of soft contact at most
    assert positions[:, 0, 0].max() + HALF_LENGTH < 1.5 + 0.005
    assert tilt(backend).max() < math.radians(5.0)  # pushing at full speed, still upright
    assert positions[-1, 0, 0] + HALF_LENGTH > 1.5 - 0.01
    contacts = backend.take_contacts()
    assert contacts and {(c.robot, c.other) for c in contacts} == {(0, WALL)}
    times = [c.time for c in contacts]
    assert len(set(np.floor(np.array(times) / PERIOD + 1e-9))) == len(times)  # once per period


def test_robots_do_not_pass_through_each_other():
    position = np.array([[-1.0, 0.0], [1.0, 0.02]])
    backend = MujocoBackend(position, np.array([0.0, math.pi]), EXACT)
    positions, _, _ = drive(backend, 0.5, 0.0, 6.0)
    gap = np.linalg.norm(positions[:, 0] - positions[:, 1], axis=1)
    assert gap.min() > 2 * HALF_LENGTH - 0.01
    assert positions[-1, 0, 0] < positions[-1, 1, 0]  # still on their own sides
    assert tilt(backend).max() < math.radians(5.0)
    pairs = {(c.robot, c.other) for c in backend.take_contacts()}
    assert pairs == {(0, 1)}


def test_sonar_avoidance_turns_a_robot_away_from_a_wall_before_it_touches():
    def straight_on(state):
        return Controls(np.zeros((state.n, 1)))

    config = replace(EXACT, arena=(2.4, 2.4))
    # the east wall 1 m ahead, the robot heading 17 deg left of it: its right sonars see it first
    backend = MujocoBackend(np.array([[0.2, 0.0]]), np.array([0.3]), config)
    touched = []
    ds = run_control_loop(backend, straight_on, ControllerConfig(speed=0.06), duration=16.0,
                          on_tick=lambda _: touched.extend(backend.take_contacts()))  # fmt: skip
    fired = ds["sonar_triggered"].values[:, 0]
    assert fired.any() and not fired[:25].any()
    first = int(np.argmax(fired))
    # so it turns left, away from the wall, at omega_sat
    assert ds["commanded_turn_rate"].values[first, 0] == pytest.approx(math.radians(50.0))
    heading = backend.true_poses().heading[0]
    assert abs(wrap(heading)) > math.radians(90.0)
    assert touched == []
    assert backend.true_poses().position[0, 0] + HALF_LENGTH < backend.bounds[1]


def test_tva_flock_aligns_through_the_control_loop_and_turns_as_the_wheel_model_predicts():
    rng = np.random.default_rng(3)
    position = np.stack(np.meshgrid(np.arange(4) * 0.8, np.arange(2) * 0.8), -1).reshape(-1, 2)
    heading = rng.uniform(-np.pi, np.pi, 8)
    config = TestbedConfig(wheel_noise=0.0)  # the replay below must see the same wheels
    backend = MujocoBackend(position, heading, config, seed=1)
    assert isinstance(backend, testbed_backend.TestbedBackend)
    commands, truth, clock = [], [], []

    def on_tick(record):
        commands.append(record.command)
        truth.append(backend.true_poses().heading)
        clock.append(backend.now())

    ds = run_control_loop(backend, make_tva(TVAParams(k=3, mu=1.0)), ControllerConfig(speed=0.06),
                          duration=20.0, on_tick=on_tick)  # fmt: skip
    assert ds["flock_contrast"].values[0] > 1.0
    assert ds["flock_contrast"].values[-1] < 1e-2
    assert int(ds["n_groups"].values[-1]) == 1
    assert ds.attrs["missed_ticks"] == 0
    assert {"commanded_turn_rate", "achieved_turn_rate"} <= set(ds.data_vars)
    # replay the same commands through the kinematic wheel model (same limits, latency, ramp,
    # wheel lag): MuJoCo's achieved turning rates follow it, transients included
    replay = KinematicBackend(position, heading, config, seed=1)
    replayed = []
    for command, tick, after in zip(commands, clock, [*clock[1:], clock[-1] + PERIOD], strict=True):
        replay.wait_until(tick)
        replayed.append(replay.true_poses().heading)
        replay.send(command)
        replay.wait_until(after)
    rate_mj = np.diff(np.unwrap(np.array(truth), axis=0), axis=0) / PERIOD
    rate_kin = np.diff(np.unwrap(np.array(replayed), axis=0), axis=0) / PERIOD
    commanded = np.array([c.turn_rate for c in commands])[:-1]
    assert np.abs(commanded).max() > 0.5  # the run did turn hard
    rms = np.sqrt(np.mean((rate_mj - rate_kin) ** 2))
    assert rms < 0.015, rms  # measured 0.005 rad/s (largest single period 0.025)


def test_predator_is_driven_by_its_script_and_seen_by_the_sonars():
    predator = PredatorConfig(enabled=True, mode="path", start=(0.0, -2.0), heading=math.pi / 2,
                              speed=0.3, waypoints=((0.0, -1.2),))  # fmt: skip
    config = replace(EXACT, predator=predator)
    backend = testbed_backend.make_backend(
        "mujoco", np.array([[0.0, 0.0]]), np.array([0.0]), config
    )
    assert isinstance(backend, MujocoBackend) and backend.names == ("r0",)
    start = backend.predator_true_position()
    drive(backend, 0.0, 0.0, 8.0)
    end = backend.predator_true_position()
    assert start is not None and end is not None
    assert end[1] > start[1] + 0.6 and np.linalg.norm(end - [0.0, -1.2]) < 0.15
    pose = backend.predator_pose()
    assert pose is not None and pose.position.shape == (1, 2)
    # the robot's -90 deg sonar sees the predator's front face
    right = backend.read_ranges()[0, PIONEER_3DX.sonar_angles.index(-90.0)]
    face = -end[1] - HALF_LENGTH - PIONEER_3DX.sonar_offset
    assert right == pytest.approx(face, abs=0.02)


def scenarios_with_a_testbed_table():
    return [name for name in builtin_names() if loads_scenario(builtin_text(name)).testbed]


@pytest.mark.parametrize("name", scenarios_with_a_testbed_table())
def test_every_testbed_scenario_runs_on_mujoco(name):
    ds = run(load_scenario(name, ["duration=2.0"]), backend="mujoco")
    assert ds.attrs["backend"] == "mujoco"
    assert ds.sizes["time"] == 51 and np.isfinite(ds["true_position"].values).all()
    moved = np.linalg.norm(ds["true_position"].values[-1] - ds["true_position"].values[0], axis=1)
    assert np.all(moved > 0.02)  # every robot drove (at 60 or 200 mm/s less the ramp)


def test_importing_the_testbed_does_not_import_mujoco():
    code = ("import sys, biosteer.testbed, biosteer.testbed.mujoco_model, "
            "biosteer.testbed.config; print('mujoco' in sys.modules)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_systematic_errors_move_both_backends_alike():
    # the same seed draws the same imperfect robots in both backends
    position = np.array([[-6.0, 0.0], [0.0, 5.0]])
    cfg = replace(EXACT, errors=RobotErrorConfig())
    forward, turn = np.array([0.2, 0.2]), np.array([0.0, 0.3])
    kin_backend = KinematicBackend(position, np.zeros(2), cfg, seed=3)
    phys = MujocoBackend(position, np.zeros(2), cfg, seed=3)
    np.testing.assert_array_equal(kin_backend.errors.wheelbase, phys.errors.wheelbase)
    kin, mj = drive(kin_backend, forward, turn, 10.0), drive(phys, forward, turn, 10.0)
    ideal = drive(MujocoBackend(position, np.zeros(2), EXACT, seed=3), forward, turn, 10.0)
    error = np.linalg.norm(kin[0] - mj[0], axis=2).max(axis=0)
    drift = np.linalg.norm(ideal[0] - mj[0], axis=2).max(axis=0)
    # the straight run curves by the wheels' errors in both, alike (the arc agrees as the
    # error-free backends do, to 3 cm)
    assert error[0] < 0.01 and drift[0] > 2 * error[0] and error[1] < 0.03, (error, drift)
