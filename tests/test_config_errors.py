"""User mistakes in scenario and lab tables: one line naming the key, no traceback."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from click.testing import CliRunner

from biosteer.cli import main
from biosteer.config.errors import ConfigError
from biosteer.config.loader import load_dataclass
from biosteer.scenarios.registry import builtin_text
from biosteer.scenarios.spec import NoiseSpec, load_scenario
from biosteer.units import FREQUENCY, ROTATIONAL_DIFFUSION, TURN_RATE, UnitError, to_si

ROOT = Path(__file__).resolve().parents[1]


def run_cli(args: list[str]) -> tuple[int, str]:
    result = CliRunner().invoke(main, args)
    return result.exit_code, result.output


def assert_one_line_error(args: list[str], *needles: str) -> str:
    code, output = run_cli(args)
    assert code == 2, output
    assert "Traceback" not in output
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1, output
    for needle in needles:
        assert needle in lines[0], output
    return lines[0]


# 1. a table-valued key given a plain value

@pytest.mark.parametrize("override, key", [
    ("noise=3", "noise"), ("initial=3", "initial"), ('noise="0.05 rad^2/s"', "noise"),
    ('speed="60 mm/s"', "speed"), ('speed="x"', "speed"), ("noise=0", "noise"),
    ("speed=[1, 2]", "speed"),
])
def test_a_plain_value_for_a_table_names_the_key_and_its_fields(override, key):
    with pytest.raises(ConfigError) as info:
        load_scenario("tva-flocking", [override])
    message = str(info.value)
    assert message.startswith(f"{key}: expected a table of ")
    assert "got " in message and f"e.g. [{key}] " in message


def test_the_noise_table_message_shows_a_working_example():
    with pytest.raises(ConfigError) as info:
        load_scenario("tva-flocking", ["noise=3"])
    assert str(info.value) == ('noise: expected a table of rotational_diffusion, sensor_position, '
                               'sensor_velocity, got int 3; e.g. [noise] rotational_diffusion = '
                               '"0.05 rad^2/s"')


def test_load_dataclass_refuses_any_non_table_and_keeps_none_as_defaults():
    assert load_dataclass(NoiseSpec, None, "noise") == NoiseSpec()
    for bad in (0, 0.05, "", False, [], "0.05 rad^2/s"):
        with pytest.raises(ConfigError, match=r"^noise: expected a table of rotational_diffusion"):
            load_dataclass(NoiseSpec, bad, "noise")  # type: ignore[arg-type]


def test_a_top_level_noise_value_in_a_scenario_file_is_a_clean_cli_error(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("noise = 0.05\n" + builtin_text("tva-flocking"))
    assert_one_line_error(["run", str(path), "--out", str(tmp_path / "out")],
                          "noise: expected a table of rotational_diffusion, sensor_position, "
                          "sensor_velocity, got float 0.05")


@pytest.mark.parametrize("override, key", [
    ("noise=3", "noise:"), ("initial=3", "initial:"), ('speed="x"', "speed:"),
    ("law=3", "law:"),
])
def test_cli_set_of_a_plain_value_for_a_table_is_one_line_exit_2(tmp_path, override, key):
    assert_one_line_error(["run", "tva-flocking", "--set", override,
                           "--out", str(tmp_path / "out")], key, "expected a table")


def test_lab_tables_given_plain_values_are_clean_cli_errors(tmp_path):
    lab = str(ROOT / "examples/lab/loopback.toml")
    for key in ("controller", "limits", "arena", "dds"):
        assert_one_line_error(["deploy", lab, "--set", f"{key}=5", "--duration", "1",
                               "--wait", "1 s"], f"{key}: expected a table")


# 2. k_schedule

def test_a_k_schedule_that_is_not_a_list_describes_rows_without_internal_reprs():
    with pytest.raises(ConfigError) as info:
        load_scenario("tva-flocking", ['law.k_schedule="x"'])
    message = str(info.value)
    assert message.startswith("law.k_schedule: expected a list of [time, K] rows")
    assert "a time like '1.5 s'" in message and 'e.g. [["20 s", 1]]' in message
    assert "Dimension" not in message


def test_a_short_k_schedule_row_names_its_index():
    with pytest.raises(ConfigError, match=r"^law\.k_schedule\[0\]: expected a \[time, K\] row"):
        load_scenario("tva-flocking", ['law.k_schedule=[["20 s"]]'])
    with pytest.raises(ConfigError, match=r"^law\.k_schedule\[0\]\[0\]: cannot read a number"):
        load_scenario("tva-flocking", ['law.k_schedule=[["x", 1]]'])


def test_a_too_large_k_in_the_schedule_names_k_schedule_not_k():
    with pytest.raises(ConfigError) as info:
        load_scenario("tva-flocking", ['law.k_schedule=[["20 s", 9]]'])
    assert str(info.value).startswith("law.k_schedule: ")
    assert "n_agents - 1 = 7" in str(info.value) and "9" in str(info.value)
    with pytest.raises(ConfigError, match=r"^law\.k: must be between 1 and n_agents - 1 = 7"):
        load_scenario("tva-flocking", ["law.k=9"])


def test_a_k_schedule_change_after_the_run_is_an_error_naming_the_duration():
    for when in ("50 s", "40 s"):
        with pytest.raises(ConfigError) as info:
            load_scenario("tva-flocking", [f'law.k_schedule=[["{when}", 1]]'])
        assert str(info.value).startswith("law.k_schedule: ")
        assert "duration = 40 s" in str(info.value)
    # a longer run takes the same schedule
    sc = load_scenario("tva-flocking", ['law.k_schedule=[["50 s", 1]]', 'duration="60 s"'])
    assert sc.law_params.k_schedule == ((50.0, 1),)
    assert sc.law_params.k_at(55.0) == 1


def test_shortening_a_scheduled_base_drops_its_late_changes_but_a_new_schedule_is_checked():
    base = load_scenario("tva-experiment-3")
    assert any(t >= 10.0 for t, _ in base.law_params.k_schedule)
    short = load_scenario("tva-experiment-3", ['duration="10 s"'])
    assert all(t < 10.0 for t, _ in short.law_params.k_schedule)
    assert short.law_params.k_at(9.9) == base.law_params.k_at(9.9)
    with pytest.raises(ConfigError, match=r"^law\.k_schedule: .*duration = 10 s"):
        load_scenario("tva-experiment-3", ['duration="10 s"', 'law.k_schedule=[["20 s", 1]]'])


def test_a_boolean_k_in_the_schedule_is_refused():
    with pytest.raises(ConfigError, match=r"^law\.k_schedule: every K must be a whole number"):
        load_scenario("tva-flocking", ['law.k_schedule=[["20 s", true]]'])


def test_k_schedule_errors_on_the_cli_are_one_line(tmp_path):
    out = str(tmp_path / "out")
    assert_one_line_error(["run", "tva-flocking", "--set", 'law.k_schedule="x"', "--out", out],
                          "law.k_schedule:", "[time, K]")
    assert_one_line_error(["run", "tva-flocking", "--set", 'law.k_schedule=[["50 s", 1]]',
                           "--out", out], "law.k_schedule:", "duration")


# 3. dt and duration

@pytest.mark.parametrize("override, expected", [
    ('dt="-0.04 s"', "dt: must be > 0 s, got -0.04"),
    ('duration="0 s"', "duration: must be > 0 s, got 0"),
])
def test_a_non_positive_time_step_or_duration_names_which(override, expected):
    with pytest.raises(ConfigError) as info:
        load_scenario("tva-flocking", [override])
    assert str(info.value) == expected


# 4. rotational diffusion units

def test_a_turning_rate_is_not_a_rotational_diffusion():
    for text in ("0.05 rad/s", "0.05 deg/s"):
        with pytest.raises(ConfigError) as info:
            load_scenario("tva-flocking", [f'noise.rotational_diffusion="{text}"'])
        assert str(info.value) == (f"noise.rotational_diffusion: '{text}' is a turning rate; a "
                                   "rotational diffusion is in rad^2/s (or deg^2/s, 1/s)")
    with pytest.raises(UnitError, match=r"'0.05 rad\^3/s' has angle units to the power 3"):
        to_si("0.05 rad^3/s", ROTATIONAL_DIFFUSION, "noise.rotational_diffusion")


@pytest.mark.parametrize("text, value", [
    ("0.05 1/s", 0.05), ("0.05 /s", 0.05), ("0.05 Hz", 0.05), ("0.05 rad^2/s", 0.05),
    ("3 deg^2/s", 3 * (math.pi / 180) ** 2), ("0.05 deg^2 /s", 0.05 * (math.pi / 180) ** 2),
    ("0.05", 0.05), (0.05, 0.05),
])
def test_rates_without_an_angle_and_squared_angles_stay_accepted(text, value):
    assert to_si(text, ROTATIONAL_DIFFUSION) == pytest.approx(value)


def test_one_over_s_is_accepted_from_a_scenario():
    sc = load_scenario("tva-flocking", ['noise.rotational_diffusion="0.02 /s"'])
    assert sc.noise.rotational_diffusion == pytest.approx(0.02)


def test_wrong_dimension_message_shows_rad2_per_s_and_other_dimensions_are_unchanged():
    with pytest.raises(UnitError) as info:
        to_si("0.05 m", ROTATIONAL_DIFFUSION, "noise.rotational_diffusion")
    assert str(info.value) == ("noise.rotational_diffusion: '0.05 m' is not a rotational "
                               "diffusion (expected units of rad^2/s)")
    assert ROTATIONAL_DIFFUSION.describe() == "rad^2/s"
    assert FREQUENCY.describe() == TURN_RATE.describe() == "s^-1"
    assert to_si("50 deg/s", TURN_RATE) == pytest.approx(math.radians(50))
    with pytest.raises(UnitError, match=r"expected units of s\^-1\)$"):
        to_si("1 m", FREQUENCY, "law.mu")
