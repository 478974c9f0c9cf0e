"""``biosteer reproduce``: the claims table is computed from runs; the report is complete."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import xarray as xr
from click.testing import CliRunner

from biosteer.analysis.claims import (
    THETA_ZERO,
    claims_markdown,
    final_groups,
    settling_time,
    theory_claims,
)
from biosteer.cli import main
from biosteer.io.netcdf import load_result
from biosteer.report.reproduce import ROBOT_RUNS, reproduce


def fake_flock(theta, groups, n=4):
    t = np.arange(len(theta)) * 0.04
    position = np.zeros((len(t), n, 2))
    position[:, :, 0] = np.arange(n) * 0.5
    return xr.Dataset(
        {"flock_contrast": (("time",), np.asarray(theta, dtype=float)),
         "n_groups": (("time",), np.asarray(groups)),
         "position": (("time", "agent", "axis"), position)},
        coords={"time": t})


def test_settling_time_of_an_exponential_is_log_100():
    t = np.arange(0, 20, 0.04)
    ds = fake_flock(np.exp(-t), np.ones(t.size, int))
    assert settling_time(ds) == pytest.approx(math.log(1 / THETA_ZERO), abs=0.04)
    never = fake_flock(np.full(t.size, 0.5), np.ones(t.size, int))
    assert settling_time(never) == math.inf


def test_final_groups_reads_the_run():
    ds = fake_flock(np.zeros(5), [1, 1, 2, 2, 3])
    assert final_groups(ds) == (3, 1)   # four agents 0.5 m apart: one spatial cluster
    ds["position"].values[:, 2:, 1] = 5.0
    assert final_groups(ds) == (3, 2)


def test_theory_claim_follows_the_numbers():
    t = np.arange(0, 4, 0.01)
    closed = 2 * np.exp(-4 * t) / (1 + np.exp(-4 * t))
    contrast = np.stack([closed, closed], axis=1)
    ds = xr.Dataset({"contrast": (("time", "agent"), contrast)}, coords={"time": t})
    assert theory_claims(ds, closed)[0].holds
    ds["contrast"].values[:, 0] += 0.05
    claim = theory_claims(ds, closed)[0]
    assert not claim.holds and claim.measured == "0.05"


@pytest.mark.slow
def test_reproduce_end_to_end_through_the_cli(tmp_path):
    out = tmp_path / "rep"
    result = CliRunner().invoke(main, ["reproduce", "--quick", "--out", str(out)])
    assert result.exit_code == 0, result.output
    page = (out / "report.html").read_text()
    assert re.search(r"Claims: \d+ of 14 hold", page)
    for figure in ("fig_mmc_pure.png", "fig_mmc_dissipative.png", "fig_tva.png",
                   "fig_two_agent.png"):
        assert (out / "figures" / figure).stat().st_size > 10_000
        assert f"figures/{figure}" in page
    for name in ROBOT_RUNS:
        video = out / "animations" / f"{name}.mp4"
        assert video.stat().st_size > 1_000 and f"animations/{name}.mp4" in page
    # the claims are computed from the saved runs: recompute one from the file
    exp1 = load_result(out / "runs" / "tva-experiment-1.nc")
    settle = settling_time(exp1)
    assert f"below from t = {settle:.1f} s" in page
    assert exp1.attrs["backend"] == "kinematic"


@pytest.mark.slow
def test_reproduce_runs_on_mujoco(tmp_path):
    result = reproduce(tmp_path, "mujoco", quick=True, animations=False)
    assert len(result.claims) == 14
    assert result.report.exists()
    assert load_result(tmp_path / "runs" / "tva-experiment-3.nc").attrs["backend"] == "mujoco"
    assert "| claim |" in claims_markdown(result.claims)


def test_report_page_escapes_text_and_links_media(tmp_path):
    from biosteer.analysis.claims import Claim
    from biosteer.report.html import Section, write_report

    claims = [Claim("k", "Fig. 1", "Theta < 1 & K -> 1", "x < 2", "1 <b>", True),
              Claim("j", "Fig. 2", "fails", "y", "3", False)]
    page = write_report(tmp_path / "r.html", "t", claims,
                        [Section("s", [("figures/a.png", "cap")], videos=[("v.mp4", "vid")])],
                        {"total": 1.5}, tables={"extra": [{"a": "1", "b": "<2>"}]}).read_text()
    assert "Theta &lt; 1 &amp; K -&gt; 1" in page and "1 &lt;b&gt;" in page
    assert "Claims: 1 of 2 hold" in page
    assert "<img src='figures/a.png'" in page and "<video src='v.mp4'" in page
    assert "<td>&lt;2&gt;</td>" in page and "<td>1.50</td>" in page
