"""``deploy`` with duration 0: runs until the first SIGINT / SIGTERM, then ends cleanly.

In process on the kinematic test-bed (its clock is simulated, so the run is fast), and as two
processes over real DDS on loopback (``biosteer testbed`` + ``biosteer deploy --duration 0``).
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from biosteer.robots.safety import Shutdown
from biosteer.runtime.deploy import deploy
from biosteer.runtime.lab import load_lab
from biosteer.runtime.mcap_log import log_to_dataset, read_ticks
from biosteer.scenarios.spec import load_scenario
from biosteer.simulate.record import MemoryRecorder
from biosteer.testbed.backend import make_backend
from biosteer.testbed.run import start_poses
from test_ros_procs import (  # noqa: F401 - domain_fixture is the `domain` fixture
    BIOSTEER,
    LAB,
    domain_fixture,
    lab_args,
    running,
    stop,
    wait_for,
)


def _kinematic(lab):
    scenario = load_scenario(lab.testbed.initial, [f"n_agents={len(lab.robots)}"])
    config = lab.testbed.sim_config(scenario.testbed)
    position, heading = start_poses(scenario, config)
    return make_backend("kinematic", position, heading, config, seed=1, names=lab.names)


def _signal_at(tick: int, sig: int = signal.SIGINT, again: bool = False):
    seen: list[float] = []

    def on_tick(rec) -> None:
        seen.append(rec.t)
        if len(seen) == tick:
            os.kill(os.getpid(), sig)
            if again:  # a second Ctrl-C before the loop has come round to stop
                os.kill(os.getpid(), sig)

    return on_tick, seen


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_first_signal_ends_a_run_until_stopped_with_everything_recorded(tmp_path, sig):
    lab = load_lab(LAB, ["duration=0"])
    backend = _kinematic(lab)
    on_tick, seen = _signal_at(600, sig)  # past the recorder's first 256 slots: it grows
    ds = deploy(lab, backend=backend, log_path=tmp_path / "run.mcap", on_tick=on_tick)
    assert ds.attrs["stopped_by"] == signal.Signals(sig).name
    # the signal lands inside tick 600's callback: the loop stops before tick 601
    assert ds.sizes["time"] == len(seen) == 600
    np.testing.assert_allclose(ds["time"].values, np.arange(600) / lab.rate, atol=1e-9)
    assert np.isfinite(ds["position"].values).all()
    assert ds["polarization"].values[-1] > ds["polarization"].values[0]
    log = log_to_dataset(tmp_path / "run.mcap")
    assert log.sizes["time"] == 600
    np.testing.assert_allclose(log["position"].values, ds["position"].values, atol=1e-9)
    # every robot was stopped at the end: after braking (wheel lag, ~1 cm) they stand still
    backend.wait_until(backend.now() + 1.0)
    before = backend.true_poses().position.copy()
    backend.wait_until(backend.now() + 1.0)
    assert np.abs(backend.true_poses().position - before).max() < 1e-6
    # and the handlers are restored
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_second_signal_aborts_a_run_until_stopped() -> None:
    lab = load_lab(LAB, ["duration=0"])
    on_tick, seen = _signal_at(30, again=True)
    with pytest.raises(Shutdown, match="SIGINT"):
        deploy(lab, backend=_kinematic(lab), log_path="", on_tick=on_tick)
    assert len(seen) == 30


def test_a_run_with_a_duration_is_still_cut_short_by_sigint() -> None:
    lab = load_lab(LAB, ["duration=10 s"])
    on_tick, seen = _signal_at(30)
    with pytest.raises(Shutdown, match="SIGINT"):
        deploy(lab, backend=_kinematic(lab), log_path="", on_tick=on_tick)
    assert len(seen) == 30


def test_growable_recorder_keeps_every_slot_in_order() -> None:
    from biosteer.geometry.frames import frames_from_headings
    from biosteer.geometry.state import AgentState
    from biosteer.laws.base import Controls

    rec = MemoryRecorder(None)
    for k in range(1000):
        state = AgentState(np.full((3, 2), float(k)), frames_from_headings(np.zeros(3)),
                           np.ones(3), k * 0.5)
        rec.record(k, state, Controls(np.full((3, 1), -float(k))))
    ds = rec.finish({})
    assert ds.sizes["time"] == 1000 and rec.n_records == 1024
    np.testing.assert_array_equal(ds["time"].values, np.arange(1000) * 0.5)
    np.testing.assert_array_equal(ds["position"].values[:, 0, 0], np.arange(1000))
    np.testing.assert_array_equal(ds["curvature"].values[:, 2], -np.arange(1000))


def test_deploy_cli_rejects_bad_durations(tmp_path) -> None:
    from click.testing import CliRunner

    from biosteer.cli import main

    for bad, field in [("-3 s", "--duration"), ("3 m", "--duration"), ("soon", "--duration")]:
        result = CliRunner().invoke(main, ["deploy", str(LAB), "--duration", bad])
        assert result.exit_code == 2 or result.exit_code == 1, result.output
        assert field in result.output, result.output
    result = CliRunner().invoke(main, ["deploy", str(LAB), "--wait", "0"])
    assert "--wait" in result.output


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_deploy_until_ctrl_c_against_the_testbed_over_dds(tmp_path: Path, domain: int) -> None:
    mcap, out = tmp_path / "run.mcap", tmp_path / "run.nc"
    with running([BIOSTEER, "testbed", *lab_args(domain), "--duration", "60"], domain,
                 tmp_path / "testbed.log"), \
            running([BIOSTEER, "deploy", *lab_args(domain), "--duration", "0", "--wait", "20 s",
                     "--log", str(mcap), "--out", str(out)], domain,
                    tmp_path / "deploy.log") as dep:
        wait_for(lambda: mcap.exists() and mcap.stat().st_size > 20_000, 60, "the first ticks")
        time.sleep(2.0)
        code = stop(dep, signal.SIGINT, timeout=30)
    text = (tmp_path / "deploy.log").read_text()
    assert code == 0, text
    assert "running until Ctrl-C" in text and "SIGINT after" in text
    ds = xr.load_dataset(out)
    assert ds.sizes["time"] > 50
    assert ds.attrs["stopped_by"] == "SIGINT"
    assert log_to_dataset(mcap).sizes["time"] == ds.sizes["time"]


def test_a_simulated_run_logs_the_backend_clock_whatever_the_law_costs(tmp_path):
    """On a simulated backend the clock stands still while the law computes: the log's tick
    stamps are the backend's time of each tick, not that less the wall-clock compute time
    (which put a slow first tick's stamps before 0, and MCAP's unsigned times then failed the
    log's close in a clean-clone CI run)."""
    lab = load_lab(LAB, ["duration=0.4"])
    backend = _kinematic(lab)
    clock: list[float] = []
    deploy(lab, backend=backend, log_path=tmp_path / "run.mcap",
           on_tick=lambda rec: clock.append(backend.now()))
    _, ticks = read_ticks(tmp_path / "run.mcap")
    stamps = [tk.stamp.sec + 1e-9 * tk.stamp.nanosec for tk in ticks]
    assert len(stamps) == len(clock) >= 10
    np.testing.assert_allclose(stamps, clock, atol=2e-9)
