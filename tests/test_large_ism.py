"""The large engine's inertial spin model and informed agents agree with the exact engine.

``LargeISM`` (on ``LargeTVA``'s neighbours) against ``simulate(make_ism(...))`` in 2D and 3D,
with and without spin noise, through rebuilds and rescues; informed initiators (``drive``)
and covert leaders (``bias``) on both laws against ``with_informed``; the turn-propagation
scenarios through ``runs.run(engine="large")`` and the streamed measurement; the refusals.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr
from click.testing import CliRunner

from biosteer.analysis.propagation import TurnRecorder, measure_turn, turn_of
from biosteer.cli import main
from biosteer.config.errors import ConfigError
from biosteer.geometry import AgentState, orthonormality_error, random_frames
from biosteer.geometry.frames import frames_from_headings
from biosteer.laws.informed import InformedSpec, choose_agents, with_informed
from biosteer.laws.ism import ISMParams, make_ism
from biosteer.laws.tva import TVAParams, make_tva
from biosteer.runs import run
from biosteer.scenarios.spec import load_scenario
from biosteer.simulate import simulate
from biosteer.simulate.large import LargeISM, LargeTVA, run_large_ism, run_large_tva
from biosteer.simulate.large_informed import LargeInformed
from biosteer.simulate.noise import with_turning_noise
from test_large_engine import assert_agree

SMALL = ["n_agents=100", 'initial.size="5 m"', 'duration="8 s"']


def flock(n: int, d: int, seed: int, size: float = 3.0) -> AgentState:
    rng = np.random.default_rng(seed)
    return AgentState(rng.uniform(0, size, (n, d)), random_frames(n, d, rng),
                      rng.uniform(0.05, 0.1, n))


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("temperature", [0.0, 0.3])
def test_large_ism_agrees_with_simulate(d: int, temperature: float) -> None:
    initial = flock(60, d, seed=d)
    params = ISMParams(k=4, coupling=2.0, inertia=0.7, friction=0.5,
                       temperature=temperature, seed=3)
    ref = simulate(make_ism(params), initial, dt=0.04, steps=120, record_every=10)
    out = run_large_ism(initial, params, dt=0.04, steps=120, record_every=10)
    # curvature is a turning rate over a speed of ~0.05 m/s: 1e-11 1/m is round-off
    assert_agree(ref, out, atol=1e-11)
    # the shortest lists: rescues and rebuilds re-sort the agents, the spin follows them
    assert_agree(ref, run_large_ism(initial, params, dt=0.04, steps=120, record_every=10,
                                    list_size=5), atol=1e-11)
    np.testing.assert_allclose(out["flock_contrast_per_step"].values[::10],
                               ref["flock_contrast"].values, atol=1e-12)


def test_spin_follows_the_resorts_and_frames_stay_orthonormal() -> None:
    initial = flock(200, 2, seed=5)
    params = ISMParams(k=3, coupling=3.0, inertia=0.5, friction=0.2)
    engine = LargeISM(initial, params, 0.04, list_size=4)
    for _ in range(150):
        engine.step()
    assert engine.tva.rebuilds > 1
    engine.compute_controls(keep=True)
    state, controls = engine.snapshot()
    ref = simulate(make_ism(params), initial, dt=0.04, steps=150, record_every=150)
    np.testing.assert_allclose(state.position, ref["position"].values[-1], atol=1e-11)
    np.testing.assert_allclose(controls.diagnostics["spin"].values, ref["spin"].values[-1],
                               atol=1e-11)
    assert orthonormality_error(state.frame) < 1e-13


def test_parallel_spin_noise_is_the_exact_engines() -> None:
    # 10^4 agents in 3D: 2 x 10^4 normals a step, drawn in chunks on numba's threads
    initial = flock(10_000, 3, seed=1, size=3.0 * (10_000 / 60) ** (1 / 3))
    params = ISMParams(k=4, coupling=1.0, friction=0.5, temperature=0.5, seed=9)
    ref = simulate(make_ism(params), initial, dt=0.04, steps=3, record_every=3)
    out = run_large_ism(initial, params, dt=0.04, steps=3, record_every=3)
    for name in ("position", "tangent", "spin", "curvature", "contrast"):
        np.testing.assert_allclose(out[name].values, ref[name].values, rtol=0, atol=1e-10,
                                   err_msg=name)
    quiet = run_large_ism(initial, ISMParams(k=4, coupling=1.0, friction=0.5), dt=0.04,
                          steps=3, record_every=3)
    assert np.abs(quiet["spin"].values - out["spin"].values).max() > 1e-3


@pytest.mark.parametrize("law", ["tva", "ism"])
@pytest.mark.parametrize("d", [2, 3])
def test_informed_agents_agree_with_the_exact_engine(law: str, d: int) -> None:
    initial = flock(50, d, seed=7)
    drive = InformedSpec(count=3, select="side", direction=math.radians(60), relative=True,
                         mode="drive", gain=2.0, start=0.6)
    front = choose_agents(drive, initial)
    others = tuple(int(a) for a in np.setdiff1d(np.arange(50), front)[[4, 9]])
    specs = (drive, InformedSpec(agents=others, direction=1.0, weight=0.7, mode="bias",
                                 gain=1.5))
    chosen = [front, np.array(others)]
    if law == "tva":
        params: TVAParams | ISMParams = TVAParams(k=4, mu=1.0)
        exact = with_informed(make_tva(params), specs, initial)
        out = run_large_tva(initial, params, dt=0.04, steps=60, record_every=6,
                            informed=specs, noise=0.1, seed=2)
    else:
        params = ISMParams(k=4, coupling=2.0, friction=0.6, temperature=0.2)
        exact = with_informed(make_ism(params), specs, initial)
        out = run_large_ism(initial, params, dt=0.04, steps=60, record_every=6,
                            informed=specs, noise=0.1, seed=2)
    ref = simulate(with_turning_noise(exact, 0.1, 0.04, seed=2), initial, dt=0.04, steps=60,
                   record_every=6)
    assert_agree(ref, out, atol=1e-10)
    informed = out["informed"].values
    assert not informed[0, chosen[0]].any() and informed[-1, chosen[0]].all()
    assert informed[:, chosen[1]].all() and informed[-1].sum() == 5


@pytest.mark.parametrize("name", ["tva-turn-propagation", "ism-turn-propagation"])
def test_turn_propagation_scenarios_run_large_and_measure_alike(name: str) -> None:
    sc = load_scenario(name, SMALL)
    ref = run(sc)
    out = run(sc, engine="large")
    assert out.attrs["engine"] == "large"
    assert_agree(ref, out, atol=1e-10)
    t0, delta = turn_of(sc)
    measured = measure_turn(ref, t0, delta)
    streamed = run(sc, engine="large", groups=False, recorder=TurnRecorder(t0, delta))
    for key in ("hops", "initiator"):
        np.testing.assert_array_equal(streamed[key].values, measured[key].values)
    for key in ("arrival_time", "amplitude", "distance"):
        np.testing.assert_allclose(streamed[key].values, measured[key].values, atol=1e-9)
    # on the exact engine the streamed measurement is measure_turn's, bit for bit
    exact = run(sc, recorder=TurnRecorder(t0, delta))
    for key in measured.data_vars:
        np.testing.assert_array_equal(exact[key].values, measured[key].values)
    assert exact.attrs == measured.attrs


def test_turn_recorder_needs_the_turn_inside_the_run() -> None:
    sc = load_scenario("tva-turn-propagation", [*SMALL, 'duration="1 s"'])
    with pytest.raises(ValueError, match=r"^t0: 2 s is not before the end of the run"):
        run(sc, engine="large", groups=False, recorder=TurnRecorder(*turn_of(sc)))
    plain = load_scenario("tva-flocking", ['duration="3 s"'])
    with pytest.raises(ValueError, match=r"^informed: the run has no informed agents"):
        run(plain, engine="large", groups=False, recorder=TurnRecorder(1.0, 1.0))


def test_the_propagation_command_runs_on_the_large_engine(tmp_path) -> None:
    out = tmp_path / "prop"
    result = CliRunner().invoke(main, ["propagation", "ism-turn-propagation", "--seeds", "1",
                                       "--n", "100", "--engine", "large", "--set",
                                       'duration="8 s"', "--out", str(out)])
    assert result.exit_code == 0, result.output
    study = xr.open_dataset(out / "ism-turn-propagation.nc")
    assert study.sizes["agent"] == 100 and study["initiator"].values.sum() == 5
    assert (out / "propagation.png").stat().st_size > 0


def test_refusals_name_the_key() -> None:
    mmc = load_scenario("mmc-pure")
    with pytest.raises(ConfigError, match=r"^law\.name: the large engine runs the TVA law only "
                                          r"\(or ism"):
        run(mmc, engine="large")
    initial = flock(10, 2, seed=0)
    with pytest.raises(ValueError, match=r"^k: must be between 1 and n_agents - 1 = 9"):
        LargeISM(initial, ISMParams(k=10), 0.04)
    with pytest.raises(ValueError, match=r"^agents: indices must be below n_agents = 10"):
        LargeInformed(LargeTVA(initial, TVAParams(k=2), 0.04), [InformedSpec(agents=(12,))],
                      [np.array([12])])
    with pytest.raises(ValueError, match=r"^record_every: must be >= 1"):
        run_large_ism(initial, ISMParams(k=2), dt=0.04, steps=3, record_every=0)


@pytest.mark.parametrize("law", ["tva", "ism"])
def test_subnormal_curvatures_leave_the_state_finite(law: str) -> None:
    # an aligned lattice with one heading off by 1e-322 rad: the neighbours' curvatures are
    # subnormal, where half the large step's angle underflows (NaN before the step tested it)
    grid = np.stack(np.meshgrid(np.arange(6.0), np.arange(5.0)), -1).reshape(-1, 2) * 0.3
    heading = np.zeros(30)
    heading[7] = 1e-322
    initial = AgentState(grid, frames_from_headings(heading), np.full(30, 0.06))
    later = [InformedSpec(agents=(0,), start=100.0)]
    if law == "tva":
        engine: LargeInformed | LargeISM = LargeInformed(
            LargeTVA(initial, TVAParams(k=3), 0.04), later, [np.array([0])])
        ref = simulate(make_tva(TVAParams(k=3)), initial, dt=0.04, steps=3, record_every=3)
    else:
        params = ISMParams(k=3, coupling=50.0, friction=0.0)
        engine = LargeISM(initial, params, 0.04)
        ref = simulate(make_ism(params), initial, dt=0.04, steps=3, record_every=3)
    for _ in range(3):
        engine.step()
    engine.compute_controls(keep=True)
    state, _ = engine.snapshot(groups=False)
    np.testing.assert_allclose(state.position, ref["position"].values[-1], rtol=0, atol=1e-15)
    np.testing.assert_allclose(state.frame[:, 0], ref["tangent"].values[-1], rtol=0,
                               atol=1e-15)


def test_ism_streams_to_a_decimated_zarr_store(tmp_path) -> None:
    sc = load_scenario("ism-turn-propagation", [*SMALL, 'duration="4 s"',
                                                "law.temperature=0.01"])
    full = run(sc, engine="large")
    stored = run(sc, engine="large", store=tmp_path / "s.zarr", decimate=3)
    for name in ("position", "spin", "contrast", "neighbours", "informed", "curvature"):
        np.testing.assert_array_equal(stored[name].values, full[name].values[:, ::3],
                                      err_msg=name)
    np.testing.assert_array_equal(stored["flock_contrast_per_step"].values,
                                  full["flock_contrast_per_step"].values)
