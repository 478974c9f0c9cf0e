"""One owner for each fact: a scenario built in Python is validated like a file, one clock,
one law builder, Protocols instead of probing."""

from __future__ import annotations

from pathlib import Path

import pytest

from biosteer.config.errors import ConfigError
from biosteer.laws.mmc import MMCParams
from biosteer.laws.tva import TVAParams
from biosteer.runs import plan_run, run
from biosteer.runtime.lab import lab_attrs, load_lab
from biosteer.scenarios.spec import Scenario, load_scenario

LAB = Path(__file__).parents[1] / "examples" / "lab" / "loopback.toml"


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"n_agents": 2, "law_params": TVAParams(k=5)}, r"^law\.k: must be between 1 and n_agents"),
    ({"dt": -1.0}, r"^dt: must be > 0 s, got -1"),
    ({"dimension": 4}, r"^dimension: must be 2 or 3"),
    ({"law_params": MMCParams()}, r"^law_params: expected TVAParams"),
    ({"seed": 1.5}, r"^seed: expected a whole number"),
    ({"testbed": {"rate_hz": "30 Hz"}}, r"^testbed\.rate_hz: 30 Hz disagrees with dt"),
])
def test_a_scenario_built_in_python_is_validated_like_a_file(kwargs, message):
    args = {"name": "x", "law": "tva", "law_params": TVAParams(k=1), **kwargs}
    with pytest.raises(ValueError, match=message):
        Scenario(**args)


def test_set_dt_takes_effect_on_every_engine():
    sc = load_scenario("tva-experiment-1", ["dt=0.08", "duration=1.6"])
    assert run(sc).sizes["time"] == 21  # ideal agents, exact step
    assert plan_run(sc, backend="kinematic").testbed.rate_hz == pytest.approx(12.5)
    robots = run(sc, backend="kinematic")
    assert robots.sizes["time"] == 21 and robots.attrs["rate_hz"] == pytest.approx(12.5)
    large = run(sc, engine="large")
    assert large.sizes["time"] == 21


def test_every_result_carries_the_law_parameters_as_attributes():
    ds = run(load_scenario("tva-experiment-3", ["duration=1.0"]))
    assert ds.attrs["law"] == "tva" and ds.attrs["law_k"] == 3 and ds.attrs["law_mu"] == 1.0
    assert ds.attrs["engine"] == "exact" and ds.attrs["backend"] == "ideal"
    assert ds.attrs["seed"] == 1 and ds.attrs["scenario_name"] == "tva-experiment-3"
    robots = run(load_scenario("mmc-pure-robots", ["duration=1.0"]), backend="kinematic")
    assert robots.attrs["law_mu"] == 1.0 and robots.attrs["backend"] == "kinematic"


@pytest.mark.parametrize(("kwargs", "flags"), [
    ({"store": "x.zarr"}, ["--store", "x.zarr"]),
    ({"groups": False}, ["--no-groups"]),
    ({"decimate": 3}, ["--decimate", "3"]),
    ({"engine": "large", "backend": "mujoco"}, ["--engine", "large", "--backend", "mujoco"]),
    ({"engine": "large", "store": "x.nc"}, ["--engine", "large", "--store", "x.nc"]),
])
def test_the_cli_refuses_run_options_in_plan_runs_words(kwargs, flags, tmp_path):
    """One owner for the run options that do not go together (``check_run_options``): the
    CLI says what ``plan_run`` says, its flags in place of the keywords."""
    from click.testing import CliRunner

    from biosteer.cli import main
    from biosteer.cli.run import RUN_FLAGS
    from biosteer.runs.entry import check_run_options

    options = {"engine": "exact", "backend": "ideal", "store": None, "decimate": 1,
               "groups": True, **kwargs}
    sc = load_scenario("tva-flocking", ["duration=1.0"])
    said = {}
    for names in (None, RUN_FLAGS):
        with pytest.raises(ConfigError) as refused:
            check_run_options(**options, **({} if names is None else {"names": names}))
        said[names is None] = str(refused.value)
    with pytest.raises(ConfigError) as refused:
        plan_run(sc, **kwargs)
    assert str(refused.value) == said[True]
    res = CliRunner().invoke(main, ["run", "tva-flocking", "--out", str(tmp_path / "o"),
                                    *flags])
    assert res.exit_code == 2
    assert res.output.strip() == f"Error: {said[False]}"
    assert said[False] != said[True]  # the CLI's names its flags
    assert not (tmp_path / "o").exists()


def test_run_refuses_what_cannot_run_before_it_starts():
    sc = load_scenario("tva-flocking", ["duration=1.0"])
    with pytest.raises(ConfigError, match=r"^store: streaming to Zarr is for engine large"):
        plan_run(sc, store="x.zarr")
    with pytest.raises(ConfigError, match=r"^backend: the large engine simulates ideal"):
        plan_run(sc, engine="large", backend="kinematic")
    with pytest.raises(ConfigError, match=r"^backend: must be one of ideal, kinematic, mujoco"):
        plan_run(sc, backend="gazebo")
    with pytest.raises(ConfigError, match=r"^dimension: the robot test-bed is planar"):
        plan_run(load_scenario("tva-3d", ["duration=1.0"]), backend="kinematic")


def test_a_lab_gives_its_period_once():
    import tomllib

    from biosteer.runtime.lab import lab_from_table

    lab = load_lab(LAB)
    table = tomllib.loads(LAB.read_text())
    assert "rate" in table
    with pytest.raises(ConfigError, match=r"^dt: the control period is given once"):
        load_lab(LAB, ["dt=0.05"])
    del table["rate"]
    assert lab_from_table({**table, "dt": "50 ms"}).rate == pytest.approx(20.0)
    attrs = lab_attrs(lab)
    assert attrs["law"] == lab.law_name and attrs["rate_hz"] == lab.rate
    assert attrs["lab"] == lab.text


def test_the_simulated_lab_has_one_clock():
    with pytest.raises(ConfigError, match=r"^testbed\.sim\.rate_hz: .* disagrees with "
                                          r"testbed\.pose_rate = 100 Hz"):
        load_lab(LAB, ['testbed.sim.rate_hz="25 Hz"'])
    with pytest.raises(ConfigError, match=r"^testbed\.sim\.mocap\.rate_hz: "):
        load_lab(LAB, ['testbed.sim.mocap.rate_hz="50 Hz"'])
    lab = load_lab(LAB)
    _, config = lab.testbed_world
    assert config.rate_hz == lab.testbed.pose_rate == config.mocap.rate_hz


def test_a_lab_law_resolves_its_parameters_from_the_robots_first_state():
    from biosteer.scenarios.run import ResolvedOnFirstState

    lab = load_lab(Path(__file__).parents[1] / "examples" / "lab" / "mmc-loopback.toml")
    assert isinstance(lab.build_law(), ResolvedOnFirstState)
    assert not isinstance(load_lab(LAB).build_law(), ResolvedOnFirstState)


def test_what_an_engine_cannot_honour_is_refused_not_ignored():
    # the large engine runs TVA and the ISM (informed agents included), not the MMC
    mmc = load_scenario("mmc-pure", ["duration=1.0"])
    with pytest.raises(ConfigError, match=r"^law\.name: the large engine runs the TVA law"):
        plan_run(mmc, engine="large")
    ism = load_scenario("ism-turn-propagation", ["duration=1.0", "n_agents=6", "law.k=3",
                                                  "testbed.predator.enabled=true",
                                                  "testbed.predator.mode=\"pursue\"",
                                                  "testbed.predator.visible_to_flock=true"])
    with pytest.raises(ConfigError, match=r"^testbed\.predator\.visible_to_flock: a law with"):
        run(ism, backend="kinematic")
