"""The command line end to end in a temporary folder."""

from pathlib import Path

import pytest
from click.testing import CliRunner

from biosteer.cli import main
from biosteer.io import load_result


def test_run_writes_result_and_figures_then_plot_redraws(tmp_path: Path):
    runner = CliRunner()
    out = tmp_path / "flock"
    res = runner.invoke(main, ["run", "tva-flocking", "--set", "duration=8.0", "--out", str(out)])
    assert res.exit_code == 0, res.output
    for name in ("result.nc", "scenario.toml", "trajectories.png", "contrast.png"):
        assert (out / name).stat().st_size > 0, name
    ds = load_result(out / "result.nc")
    assert float(ds.time[-1]) == pytest.approx(8.0)
    assert "Theta" in res.output and "groups" in res.output
    (out / "trajectories.png").unlink()
    res = runner.invoke(main, ["plot", str(out / "result.nc")])
    assert res.exit_code == 0, res.output
    assert (out / "trajectories.png").exists()
    # a saved scenario file runs again and gives the same result
    res = runner.invoke(main, ["run", str(out / "scenario.toml"), "--out", str(tmp_path / "b"),
                               "--no-figures"])
    assert res.exit_code == 0, res.output
    again = load_result(tmp_path / "b" / "result.nc")
    assert (again["position"].values == ds["position"].values).all()


def test_scenarios_lists_the_registry():
    res = CliRunner().invoke(main, ["scenarios"])
    assert res.exit_code == 0
    for name in ("tva-flocking", "tva-splitting", "tva-two-agent", "tva-heterogeneous", "tva-3d"):
        assert name in res.output
    res = CliRunner().invoke(main, ["scenarios", "--show", "tva-splitting"])
    assert "k = 1" in res.output


@pytest.mark.parametrize(
    ("args", "message"),
    [(["run", "tva-flocking", "--set", "law.k=8"], "law.k: must be between 1 and"),
     (["run", "tva-flocking", "--set", "law.mu=1 m"], "law.mu: '1 m' is not a frequency"),
     (["run", "nope"], "neither a built-in scenario nor a file"),
     (["plot", "README.md"], "not a NetCDF result file")],
)
def test_bad_input_exits_2_with_a_message(args, message, tmp_path):
    res = CliRunner().invoke(main, [*args, "--out", str(tmp_path)])
    assert res.exit_code == 2
    assert message in res.output


@pytest.mark.parametrize("command", [[], ["run"], ["scenarios"], ["plot"]])
def test_help_everywhere(command):
    res = CliRunner().invoke(main, [*command, "--help"])
    assert res.exit_code == 0 and "Usage" in res.output


def test_scenarios_table_goes_to_stdout(capfd):
    from biosteer.cli import main as entry

    with pytest.raises(SystemExit) as done:
        entry(["scenarios"])
    assert done.value.code == 0
    assert "tva-flocking" in capfd.readouterr().out


def test_unexpected_value_errors_are_one_line_unless_debugging(tmp_path, monkeypatch):
    bad = tmp_path / "bad.nc"
    bad.write_text("not netcdf")
    res = CliRunner().invoke(main, ["plot", str(bad)])
    assert res.exit_code == 2 and "Traceback" not in res.output
    monkeypatch.setenv("BIOSTEER_DEBUG", "1")
    res = CliRunner().invoke(main, ["plot", str(bad)])
    assert isinstance(res.exception, ValueError)


def test_figures_and_summary_of_a_store_are_read_without_distributed(tmp_path: Path):
    # the CLI reads a few small slices of the store back; dask's default scheduler would
    # import `distributed` (to look for a client) before the first of them
    import subprocess
    import sys

    script = (
        "import sys\n"
        "from biosteer.cli import main\n"
        "for args in sys.argv[1:3]:\n"
        "    try:\n"
        "        main(args.split())\n"
        "    except SystemExit as done:\n"
        "        assert done.code == 0, done.code\n"
        "print('distributed' in sys.modules, 'dask' in sys.modules)\n"
    )
    store = tmp_path / "s.zarr"
    run = f"run tva-flocking --set duration=1.0 --engine large --store {store}"
    res = subprocess.run([sys.executable, "-c", script, run, f"plot {store}"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "s-figures" / "trajectories.png").stat().st_size > 0
    # the store was read through dask (so the check means something), without distributed
    assert res.stdout.splitlines()[-1] == "False True", res.stdout


def test_the_large_engine_from_the_cli_matches_the_exact_one(tmp_path):
    import numpy as np

    from biosteer.io.zarr_store import open_result_zarr

    runner = CliRunner()
    args = ["run", "tva-flocking", "--set", "duration=2.0", "--no-figures"]
    res = runner.invoke(main, [*args, "--out", str(tmp_path / "a")])
    assert res.exit_code == 0, res.output
    store = tmp_path / "b.zarr"
    res = runner.invoke(main, [*args, "--out", str(tmp_path / "b"), "--engine", "large",
                               "--store", str(store)])
    assert res.exit_code == 0, res.output
    assert not (tmp_path / "b" / "result.nc").exists()
    exact = load_result(tmp_path / "a" / "result.nc")
    large = open_result_zarr(store)
    np.testing.assert_allclose(large["position"].values, exact["position"].values, atol=1e-11)
    res = runner.invoke(main, [*args, "--store", str(store)])
    assert res.exit_code == 2 and "--engine large" in res.output
    assert "group" in large and "n_groups" in large
    # --no-groups: the same run without the per-record group labelling
    res = runner.invoke(main, [*args, "--out", str(tmp_path / "c"), "--engine", "large",
                               "--no-groups"])
    assert res.exit_code == 0, res.output
    bare = load_result(tmp_path / "c" / "result.nc")
    assert "group" not in bare and "n_groups" not in bare
    np.testing.assert_allclose(bare["position"].values, exact["position"].values, atol=1e-11)
    res = runner.invoke(main, [*args, "--no-groups"])
    assert res.exit_code == 2 and "--engine large" in res.output
