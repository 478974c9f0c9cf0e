"""CLI usability fixes found in QA: clear one-line errors, no silent ignoring, no tracebacks."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
import xarray as xr
from click.testing import CliRunner, Result

from biosteer.cli import main
from biosteer.io.netcdf import load_result, save_result

REPO = Path(__file__).resolve().parents[1]
LAB_MMC = REPO / "examples" / "lab" / "mmc-loopback.toml"
SHORT = ["--set", "duration=2.0", "--no-figures"]


def invoke(args: list[str]) -> Result:
    return CliRunner().invoke(main, args)


def one_line_error(res: Result) -> str:
    """The error line of a refused command; asserts it is one line without a traceback."""
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    errors = [line for line in res.output.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1, res.output
    return errors[0]


# --- 1. --decimate without --store -----------------------------------------------------------


@pytest.mark.parametrize("engine", ["exact", "large"])
def test_decimate_without_store_is_refused_on_both_engines(tmp_path: Path, engine: str):
    res = invoke(["run", "tva-flocking", "--decimate", "2", "--engine", engine,
                  "--out", str(tmp_path / "o"), *SHORT])
    line = one_line_error(res)
    assert "--decimate" in line and "--store" in line
    assert not (tmp_path / "o" / "result.nc").exists()


# --- 2. --engine large on a scenario with a [testbed] table ----------------------------------


def test_engine_large_runs_a_testbed_scenario_as_ideal_agents(tmp_path: Path):
    res = invoke(["run", "tva-experiment-1", "--engine", "large", "--out", str(tmp_path), *SHORT])
    assert res.exit_code == 0, res.output
    assert "drop --backend" not in res.output
    ds = load_result(tmp_path / "result.nc")
    assert ds.attrs["engine"] == "large"
    assert float(ds["time"][-1]) == pytest.approx(2.0)


def test_engine_large_with_an_explicit_robot_backend_is_still_refused(tmp_path: Path):
    res = invoke(["run", "tva-experiment-1", "--engine", "large", "--backend", "kinematic",
                  "--out", str(tmp_path), *SHORT])
    said = one_line_error(res)
    assert "--backend: the large engine simulates ideal agents; drop --backend" in said


# --- 3. large-engine refusals come before the progress bar -----------------------------------


@pytest.mark.parametrize(("args", "key"), [
    (["mmc-dissipative"], "law.name: the large engine runs the TVA law only"),
])
def test_large_engine_refusals_print_no_progress_bar(tmp_path: Path, args: list[str], key: str):
    res = invoke(["run", *args, "--engine", "large", "--out", str(tmp_path / "o"), *SHORT])
    assert key in one_line_error(res)
    assert "%" not in res.output  # no progress bar was drawn
    assert not (tmp_path / "o").exists()


# --- 4. plot a Zarr store --------------------------------------------------------------------


def test_plot_redraws_the_figures_of_a_large_engine_zarr_store(tmp_path: Path):
    store = tmp_path / "flock.zarr"
    res = invoke(["run", "tva-flocking", "--engine", "large", "--store", str(store),
                  "--out", str(tmp_path / "run"), *SHORT])
    assert res.exit_code == 0, res.output
    figures = tmp_path / "figures"
    res = invoke(["plot", str(store), "--out", str(figures)])
    assert res.exit_code == 0, res.output
    for name in ("trajectories.png", "contrast.png"):
        assert (figures / name).stat().st_size > 0, name
    assert ".zarr" in invoke(["plot", "--help"]).output


def test_plot_names_a_folder_that_is_not_a_result_store(tmp_path: Path):
    (tmp_path / "empty").mkdir()
    line = one_line_error(invoke(["plot", str(tmp_path / "empty")]))
    assert "not a result Zarr store" in line


# --- 5. mmc-ideal on a robot log ------------------------------------------------------------


@pytest.fixture(scope="module")
def robot_like_run() -> xr.Dataset:
    """An MMC run dressed as a converted robot log: no scenario, the lab's metadata instead
    (what deploy and log2nc record)."""
    from biosteer.runs import run as run_scenario
    from biosteer.runtime.lab import lab_attrs, load_lab
    from biosteer.scenarios.spec import load_scenario

    ds = run_scenario(load_scenario("mmc-dissipative", ["duration=4.0"]))
    ds.attrs = {"dt": ds.attrs["dt"], **lab_attrs(load_lab(LAB_MMC))}
    return ds


def test_mu_of_falls_back_to_the_lab_of_a_robot_log(robot_like_run: xr.Dataset):
    from biosteer.analysis.mmc_ideal import mu_of, nominal_speed_of

    assert mu_of(robot_like_run) == pytest.approx(1.0)  # 0.001 /mm
    assert nominal_speed_of(robot_like_run) == pytest.approx(0.2)  # [controller] 200 mm/s


def test_ideal_for_uses_the_lab_speed_when_the_logged_speeds_fluctuate(
        robot_like_run: xr.Dataset):
    from biosteer.analysis.mmc_ideal import ideal_for

    noisy = robot_like_run.copy(deep=True)
    noisy["speed"] = noisy["speed"] * (1.0 + 0.01 * (noisy["time"] % 0.2))
    ideal = ideal_for(noisy)
    assert float(ideal["speed"].min()) == pytest.approx(0.2)
    assert float(ideal["speed"].max()) == pytest.approx(0.2)


def test_mmc_ideal_cli_runs_on_a_robot_log(tmp_path: Path, robot_like_run: xr.Dataset):
    path = save_result(robot_like_run, tmp_path / "mmc.nc")
    res = invoke(["mmc-ideal", str(path), "--out", str(tmp_path), "--cell-size", "50 mm"])
    assert res.exit_code == 0, res.output
    ideal = load_result(tmp_path / "mmc_ideal.nc")
    assert ideal.attrs["mu"] == pytest.approx(1.0)


def test_mmc_ideal_without_any_law_record_names_the_mu_option(
        tmp_path: Path, robot_like_run: xr.Dataset):
    bare = robot_like_run.copy()
    bare.attrs = {k: v for k, v in bare.attrs.items() if not k.startswith("law")}
    path = save_result(bare, tmp_path / "bare.nc")
    line = one_line_error(invoke(["mmc-ideal", str(path), "--out", str(tmp_path)]))
    assert "records no law gain" in line and "--mu" in line


# --- 6. log2nc on a file that is not MCAP ----------------------------------------------------


def test_log2nc_says_a_text_file_is_not_an_mcap_file(tmp_path: Path):
    from biosteer.runtime.mcap_log import log_to_dataset

    text = tmp_path / "lab.toml"
    text.write_text(LAB_MMC.read_text())
    with pytest.raises(ValueError, match=r"lab\.toml: not an MCAP file"):
        log_to_dataset(text)
    line = one_line_error(invoke(["log2nc", str(text)]))
    assert "not an MCAP file" in line and "lab.toml" in line
    assert not text.with_suffix(".nc").exists()


# --- 7. --dashboard --------------------------------------------------------------------------


def write_sweep(tmp_path: Path, base: str = "tva-flocking") -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(f'name = "ux"\nbase = "{base}"\n[fixed]\nduration = "1 s"\n'
                    '[parameters]\n"law.k" = [1, 2]\n')
    return path


@pytest.mark.parametrize("address", ["nonsense", "127.0.0.1:0", "127.0.0.1:70000",
                                     "127.0.0.1:http", ":8787", "::1:8787"])
def test_a_bad_dashboard_address_is_one_line_naming_the_option(tmp_path: Path, address: str):
    res = invoke(["sweep", str(write_sweep(tmp_path)), "--dashboard", address,
                  "--out", str(tmp_path / "out"), "--no-figures"])
    line = one_line_error(res)
    assert "--dashboard" in line and "1..65535" in line
    assert not (tmp_path / "out").exists()


def test_a_dashboard_needs_a_local_cluster(tmp_path: Path):
    sweep = str(write_sweep(tmp_path))
    line = one_line_error(invoke(["sweep", sweep, "--workers", "0", "--dashboard",
                                  "127.0.0.1:8787", "--out", str(tmp_path / "out")]))
    assert "--dashboard" in line and "--workers 0" in line
    line = one_line_error(invoke(["sweep", sweep, "--scheduler", "tcp://127.0.0.1:1",
                                  "--dashboard", "127.0.0.1:8787"]))
    assert "--dashboard" in line and "--scheduler" in line


def test_a_dashboard_without_bokeh_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    from biosteer.sweeps import runner

    monkeypatch.setattr(runner, "have_bokeh", lambda: False)
    line = one_line_error(invoke(["sweep", str(write_sweep(tmp_path)), "--dashboard",
                                  "127.0.0.1:8787", "--out", str(tmp_path / "out")]))
    assert "--dashboard" in line and "bokeh" in line


def test_a_cluster_that_fails_to_start_is_one_line_naming_dashboard(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    import distributed

    from biosteer.sweeps import runner

    def refuse(*_args: object, **_kwargs: object) -> None:
        raise RuntimeError("Cluster failed to start") from OSError("cannot bind 10.9.9.9")

    monkeypatch.setattr(runner, "have_bokeh", lambda: True)
    monkeypatch.setattr(distributed, "LocalCluster", refuse)
    res = invoke(["sweep", str(write_sweep(tmp_path)), "--dashboard", "10.9.9.9:8787",
                  "--out", str(tmp_path / "out"), "--no-figures"])
    line = one_line_error(res)
    assert "--dashboard" in line and "cannot bind 10.9.9.9" in line
    assert "reachable from the network" in res.output  # a non-loopback host is warned about


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_served_dashboard_prints_its_url(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    from biosteer.sweeps import runner

    monkeypatch.setattr(runner, "have_bokeh", lambda: True)
    port = free_port()
    res = invoke(["sweep", str(write_sweep(tmp_path)), "--workers", "1", "--dashboard",
                  f"127.0.0.1:{port}", "--out", str(tmp_path / "out"), "--no-figures"])
    assert res.exit_code == 0, res.output
    assert f"dashboard: http://127.0.0.1:{port}/status" in res.stderr
    assert "reachable from the network" not in res.output


def test_loopback_hosts():
    from biosteer.sweeps.runner import is_loopback

    assert all(is_loopback(h) for h in ("127.0.0.1", "127.3.2.1", "localhost", "::1"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "192.168.1.4", "example.org", "::"))


# --- 8. a sweep over a robot scenario --------------------------------------------------------


def test_a_sweep_over_a_testbed_scenario_says_it_runs_the_ideal_simulation(tmp_path: Path):
    res = invoke(["sweep", str(write_sweep(tmp_path, "tva-experiment-1")), "--workers", "0",
                  "--out", str(tmp_path / "out"), "--no-figures"])
    assert res.exit_code == 0, res.output
    assert ("ux: runs the ideal simulation of tva-experiment-1; its [testbed] table (robots) "
            "is not used") in res.stderr
    plain = invoke(["sweep", str(write_sweep(tmp_path)), "--workers", "0",
                    "--out", str(tmp_path / "out2"), "--no-figures"])
    assert plain.exit_code == 0, plain.output
    assert "[testbed]" not in plain.output


# --- a store that is not one ----------------------------------------------------------------


def test_run_refuses_a_store_path_that_would_replace_other_files(tmp_path: Path):
    """--store names a folder the run replaces: a .nc name, a file, or a folder of other files
    is refused in one line before the run starts (a file was refused only after it), and
    nothing is touched."""
    folder = tmp_path / "papers.zarr"
    folder.mkdir()
    (folder / "draft.tex").write_text("precious")
    (tmp_path / "old.zarr").write_text("a file")
    for store, said in ((tmp_path / "flock.nc", "is a folder named *.zarr"),
                        (tmp_path / "old.zarr", "is a file, not a Zarr store"),
                        (folder, "is not a Zarr store; writing the store would delete")):
        line = one_line_error(invoke(["run", "tva-flocking", "--engine", "large", "--store",
                                      str(store), *SHORT]))
        assert line.startswith("Error: --store: ") and said in line, line
    assert (folder / "draft.tex").read_text() == "precious"
    assert (tmp_path / "old.zarr").read_text() == "a file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.zarr", "papers.zarr"]


def test_one_progress_bar_counts_runs_or_shows_a_percentage(monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    """``sweep`` and the study commands count runs ("3/8 runs done, 5 left"), ``run`` shows
    its steps as a percentage: both from ``common.progress_bar``."""
    import io
    import re

    from rich.console import Console

    from biosteer.cli import common

    for unit, total, done, shown in (("runs", 8, 3, "3/8 runs done, 5 left"),
                                     ("", 1000, 500, "50%")):
        buf = io.StringIO()
        monkeypatch.setattr(common, "console", Console(file=buf, force_terminal=True, width=120))
        with common.progress_bar("label", total, unit=unit) as update:
            update(done, total)
        text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", buf.getvalue())
        assert shown in text, text
        assert ("%" in text) != bool(unit), text
