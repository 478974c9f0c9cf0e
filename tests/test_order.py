"""TVA's order-disorder picture: the study's cases, its measures and the command."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr
from click.testing import CliRunner

from biosteer.analysis.order import critical_noise, order_study, ordered_case, steady_polarization
from biosteer.cli import main
from biosteer.runs import run
from biosteer.scenarios.spec import load_scenario


def test_an_ordered_case_scales_the_box_and_sets_the_noise():
    sc = load_scenario("tva-flocking")
    case = ordered_case(sc, 5, 0.2, 800, 3)
    assert case.n_agents == 800 and case.law_params.k == 5 and case.seed == 3
    assert case.noise.rotational_diffusion == 0.2
    assert case.initial.size == pytest.approx(1.5 * 10) and case.initial.heading == "aligned"


def test_steady_polarization_reads_the_second_half():
    ds = xr.Dataset({"polarization": ("time", np.r_[np.zeros(5), np.full(5, 0.8)])},
                    coords={"agent": np.arange(10)})
    assert steady_polarization(ds) == (pytest.approx(0.8), pytest.approx(0.0))


def test_noise_destroys_order_and_the_critical_noise_is_found():
    sc = load_scenario("tva-flocking", ['duration="20 s"'])
    study = order_study(sc, [3], [0.01, 3.0], [32], range(2), run)
    p = study["polarization"].sel(k=3, n=32).mean("seed").values
    assert p[0] > 0.95 and p[1] < 0.5
    assert float(critical_noise(study).sel(k=3, n=32)) == 3.0
    assert math.isnan(float(critical_noise(study, level=0.0).sel(k=3, n=32)))


def test_the_order_command_uses_the_large_engine_for_big_flocks(tmp_path):
    out = tmp_path / "o"
    result = CliRunner().invoke(main, ["order", "--noise", "0.1", "--k", "3", "--n", "16,64",
                                       "--seeds", "1", "--large-from", "64", "--set",
                                       'duration="4 s"', "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert (out / "order.nc").exists() and (out / "order.png").exists()
    bad = CliRunner().invoke(main, ["order", "mmc-pure"])
    assert bad.exit_code == 2 and "order study is for TVA" in bad.output


def test_the_order_disorder_sweep_file_loads():
    from pathlib import Path

    from biosteer.sweeps.spec import load_sweep

    path = Path(__file__).parents[1] / "examples" / "sweeps" / "tva-order-disorder.toml"
    sweep = load_sweep(path)
    assert len(sweep.scenarios) == 90
    assert {s.initial.heading for s in sweep.scenarios} == {"aligned"}


def test_an_interrupted_order_study_resumes_from_its_saved_runs(tmp_path):
    """``biosteer order`` in a process of its own, stopped with SIGINT once two of its eight
    runs are saved, then started again: it says it resumes, takes the saved runs, makes the
    rest, and its order.nc equals an uninterrupted study's bit for bit; the runs' folder is
    gone once the study is saved. A line per run reports the progress (stderr, not a tty)."""
    import os
    import signal
    import subprocess
    import time

    import numpy as np

    from biosteer.io.netcdf import load_result
    from test_ros_procs import BIOSTEER

    args = [BIOSTEER, "order", "--noise", "0.1,1", "--k", "3",
            "--n", "100,200", "--seeds", "2", "--set", 'duration="30 s"']
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cut, whole = tmp_path / "cut", tmp_path / "whole"
    first = subprocess.Popen([*args, "--out", str(cut)], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 120
    while time.monotonic() < end and first.poll() is None:
        if len(list((cut / "runs").glob("*.nc"))) >= 2:
            break
        time.sleep(0.05)
    first.send_signal(signal.SIGINT)
    _, err = first.communicate(timeout=60)
    saved = len(list((cut / "runs").glob("*.nc")))
    assert first.returncode != 0 and not (cut / "order.nc").exists(), err[-2000:]
    assert 2 <= saved < 8, (saved, err[-2000:])
    assert "tva-flocking: 1/8 runs (" in err, err[-2000:]
    again = subprocess.run([*args, "--out", str(cut)], env=env, capture_output=True,
                           text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert f"({saved} saved by an unfinished run: resuming)" in again.stderr, again.stderr
    assert "8/8 runs (" in again.stderr and f"{saved} from saved runs)" in again.stderr
    assert not (cut / "runs").exists()
    fresh = subprocess.run([*args, "--out", str(whole)], env=env, capture_output=True,
                           text=True, timeout=300)
    assert fresh.returncode == 0, fresh.stderr[-2000:]
    a, b = load_result(cut / "order.nc"), load_result(whole / "order.nc")
    for name in ("polarization", "susceptibility"):
        assert np.array_equal(a[name].values, b[name].values, equal_nan=True), name
