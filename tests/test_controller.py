"""control_step: poses -> frames -> law -> nu u -> sonar override -> saturation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from biosteer.laws.base import Controls
from biosteer.laws.tva import TVAParams, make_tva
from biosteer.robots.controller import ControllerConfig, control_step, turn_rate_deg_s
from biosteer.robots.protocol import PoseBatch


def poses(position, heading) -> PoseBatch:
    position = np.asarray(position, dtype=float)
    n = position.shape[0]
    return PoseBatch(position, np.asarray(heading, dtype=float), np.zeros(n), np.ones(n, bool))


def constant_law(u):
    def law(state):
        return Controls(np.full((state.n, 1), u))
    return law


def no_ranges(n):
    return np.full((n, 8), np.inf)


def test_turn_rate_is_speed_times_curvature():
    cfg = ControllerConfig(speed=(0.06, 0.2), turn_rate_max=10.0)
    cmd, diag = control_step(constant_law(2.0), poses([[0, 0], [1, 0]], [0, 1]), no_ranges(2),
                             cfg, 0.0)
    np.testing.assert_allclose(cmd.forward_speed, [0.06, 0.2])
    np.testing.assert_allclose(cmd.turn_rate, [0.12, 0.4])
    np.testing.assert_allclose(diag["law_turn_rate"].values, [0.12, 0.4])
    # the paper's deg/s: (180/pi) nu u
    np.testing.assert_allclose(turn_rate_deg_s(cmd.turn_rate), np.array([0.12, 0.4]) * 180 / np.pi)


def test_saturation_clips_to_turn_rate_max():
    cfg = ControllerConfig(speed=0.1)
    cmd, diag = control_step(constant_law(-100.0), poses([[0, 0], [1, 0]], [0, 0]), no_ranges(2),
                             cfg, 0.0)
    np.testing.assert_allclose(cmd.turn_rate, -math.radians(50))
    assert diag["saturated"].values.all()


def test_tva_through_the_controller_is_mu_sin_heading_difference():
    # two robots: each one's only neighbour is the other, omega_i = mu sin(theta_j - theta_i)
    cfg = ControllerConfig(speed=0.06, turn_rate_max=100.0)
    law = make_tva(TVAParams(k=1, mu=1.0))
    th = np.array([0.3, -0.5])
    cmd, diag = control_step(law, poses([[0, 0], [2, 1]], th), no_ranges(2), cfg, 0.0)
    np.testing.assert_allclose(cmd.turn_rate, [math.sin(th[1] - th[0]), math.sin(th[0] - th[1])],
                               atol=1e-12)
    assert "contrast" in diag and "n_groups" in diag


@pytest.mark.parametrize(("column", "sign"), [(2, -1.0), (5, 1.0), (3, -1.0), (4, 1.0)])
def test_sonar_turns_away_from_the_near_side(column, sign):
    # columns follow the P3-DX order (+90, +50, +30, +10, -10, -30, -50, -90) deg
    cfg = ControllerConfig(speed=0.06)
    ranges = no_ranges(1)
    ranges[0, column] = 0.2
    cmd, diag = control_step(constant_law(1.0), poses([[0, 0]], [0]), ranges, cfg, 0.0)
    assert diag["sonar_triggered"].values[0]
    assert cmd.turn_rate[0] == pytest.approx(sign * math.radians(50))


def test_sonar_ignores_far_side_disabled_and_missing_readings():
    cfg = ControllerConfig(speed=0.06)
    law = constant_law(1.0)
    far = no_ranges(1)
    far[0, 2] = 0.31
    side = no_ranges(1)
    side[0, 0] = 0.05   # +90 deg: not in the direction of motion
    missing = np.full((1, 8), np.nan)
    for ranges in (far, side, missing):
        cmd, diag = control_step(law, poses([[0, 0]], [0]), ranges, cfg, 0.0)
        assert not diag["sonar_triggered"].values[0]
        assert cmd.turn_rate[0] == pytest.approx(0.06)
    near = no_ranges(1)
    near[0, 2] = 0.1
    off = ControllerConfig(speed=0.06, sonar_avoid=False)
    cmd, _ = control_step(law, poses([[0, 0]], [0]), near, off, 0.0)
    assert cmd.turn_rate[0] == pytest.approx(0.06)


def test_symmetric_obstacle_keeps_the_law_direction():
    cfg = ControllerConfig(speed=0.06)
    ranges = no_ranges(2)
    ranges[:, 3] = ranges[:, 4] = 0.1
    law_rates = constant_law(-1.0)
    cmd, _ = control_step(law_rates, poses([[0, 0], [5, 5]], [0, 0]), ranges, cfg, 0.0)
    np.testing.assert_allclose(cmd.turn_rate, -math.radians(50))


def test_the_law_sees_frames_from_headings_and_the_run_clock():
    seen = {}

    def law(state):
        seen["tangent"] = state.tangent.copy()
        seen["normal"] = state.frame[:, 1].copy()
        seen["time"] = state.time
        return Controls(np.zeros((state.n, 1)))

    control_step(law, poses([[0, 0], [1, 1]], [math.pi / 2, 0]), no_ranges(2),
                 ControllerConfig(), 12.5)
    np.testing.assert_allclose(seen["tangent"], [[0, 1], [1, 0]], atol=1e-15)
    np.testing.assert_allclose(seen["normal"], [[-1, 0], [0, 1]], atol=1e-15)
    assert seen["time"] == 12.5


def test_non_finite_pose_is_refused():
    with pytest.raises(ValueError, match=r"robots \[1\]"):
        control_step(constant_law(0.0), poses([[0, 0], [np.nan, 0]], [0, 0]), no_ranges(2),
                     ControllerConfig(), 0.0)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"speed": 0.0}, "speed"), ({"speed": (0.1, -1.0)}, "speed"),
    ({"turn_rate_max": 0.0}, "turn_rate_max"), ({"sonar_trigger": -1.0}, "sonar_trigger"),
    ({"sonar_avoid": 1}, "sonar_avoid"), ({"sonar_cone": 4.0}, "sonar_cone"),
])
def test_config_errors_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field}:"):
        ControllerConfig(**kwargs)


def test_per_robot_speeds_must_match_the_robot_count():
    with pytest.raises(ValueError, match="speed: expected 1 or 3"):
        ControllerConfig(speed=(0.1, 0.2)).speeds(3)
