"""MMC under sensor noise (Galloway, Justh and Krishnaprasad, CDC 2007): the measurement model,
and the dissipative term holding E where the pure law lets it wander."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from biosteer.analysis.mmc_noise import energy_metrics, run_with_sensor_noise, true_energy
from biosteer.cli import main
from biosteer.config.errors import ConfigError
from biosteer.geometry.frames import frames_from_headings
from biosteer.geometry.state import AgentState
from biosteer.laws.tva import TVAParams, make_tva
from biosteer.runs import plan_run, run
from biosteer.scenarios.spec import load_scenario
from biosteer.simulate.noise import noisy_measurement, with_sensor_noise


def test_the_measurement_noise_has_the_stated_spread():
    n = 20000
    state = AgentState(np.zeros((n, 2)), frames_from_headings(np.zeros(n)), np.full(n, 0.2))
    seen = noisy_measurement(state, 0.01, 0.005, np.random.default_rng(0))
    assert seen.position.std(axis=0) == pytest.approx([0.01, 0.01], rel=0.03)
    assert (seen.velocity - state.velocity).std(axis=0) == pytest.approx([0.005, 0.005],
                                                                         rel=0.03)
    frame = seen.frame
    assert np.allclose(frame @ frame.transpose(0, 2, 1), np.eye(2), atol=1e-12)


def test_no_noise_is_the_law_itself_and_noise_is_keyed_on_the_seed():
    law = make_tva(TVAParams(k=1))
    assert with_sensor_noise(law, 0.0, 0.0, 0.04, 1) is law
    state = AgentState(np.array([[0.0, 0], [1, 0]]), frames_from_headings(np.array([0.0, 1])),
                       np.full(2, 0.06))
    a = with_sensor_noise(law, 0.05, 0.01, 0.04, 1)(state).curvature
    b = with_sensor_noise(law, 0.05, 0.01, 0.04, 1)(state).curvature
    c = with_sensor_noise(law, 0.05, 0.01, 0.04, 2)(state).curvature
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_without_noise_e_is_conserved_and_the_study_reads_the_true_state():
    ds = run_with_sensor_noise(load_scenario("mmc-pure", ['duration="20 s"']), 0.0, 0, run)
    m = energy_metrics(ds, ds.attrs["law_mu"], ds.attrs["law_e_d"])
    assert m["final_error"] < 1e-3 and abs(m["drift_rate"]) < 1e-4
    assert true_energy(ds, 1.0)[0] == pytest.approx(ds.attrs["law_e_d"], rel=1e-12)


def test_the_dissipative_term_holds_e_that_the_pure_law_lets_wander():
    errors = {}
    for name in ("mmc-pure", "mmc-dissipative"):
        runs = [run_with_sensor_noise(load_scenario(name, ['duration="80 s"']), 0.01, s, run)
                for s in range(2)]
        errors[name] = np.mean([energy_metrics(d, d.attrs["law_mu"],
                                               d.attrs["law_e_d"])["final_error"]
                                for d in runs])
    assert errors["mmc-dissipative"] < 0.5 * errors["mmc-pure"], errors


def test_sensor_noise_is_a_scenario_key_of_the_exact_engine():
    """``[noise] sensor_position`` / ``sensor_velocity`` in a scenario: what the study sets,
    kept in the result's scenario text; the large engine refuses them, naming the key."""
    keys = ['duration="8 s"', 'noise.sensor_position="5 mm"', 'noise.sensor_velocity="1 mm/s"']
    sc = load_scenario("mmc-pure", keys)
    assert (sc.noise.sensor_position, sc.noise.sensor_velocity) == pytest.approx((0.005, 0.001))
    noisy, quiet = run(sc), run(load_scenario("mmc-pure", keys[:1]))
    assert not np.array_equal(noisy["position"].values, quiet["position"].values)
    assert "sensor_position = 0.005\n" in noisy.attrs["scenario"], noisy.attrs["scenario"]
    assert np.array_equal(run(load_scenario("mmc-pure", keys))["position"].values,
                          noisy["position"].values)  # keyed on (seed, step)
    tva = load_scenario("tva-flocking", ['duration="1 s"', 'noise.sensor_velocity="1 mm/s"'])
    with pytest.raises(ConfigError, match=r"^noise\.sensor_velocity: the large engine has no "
                                          r"sensor noise; use engine exact"):
        plan_run(tva, engine="large")
    with pytest.raises(ValueError, match=r"sensor_position: must be >= 0 m"):
        load_scenario("mmc-pure", ['noise.sensor_position="-1 mm"'])


def test_the_mmc_noise_command(tmp_path):
    out = tmp_path / "n"
    result = CliRunner().invoke(main, ["mmc-noise", "--levels", "0,0.01", "--seeds", "1",
                                       "--set", 'duration="8 s"', "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert (out / "mmc_noise.nc").exists() and (out / "mmc_noise.png").exists()
    assert "held within 5%" in result.output
