"""``deploy`` refuses what would fail later before it connects, and records what it ran."""

from __future__ import annotations

import time
import tomllib
from pathlib import Path

import pytest
from click.testing import CliRunner

from biosteer.cli import main
from biosteer.config.errors import ConfigError
from biosteer.runtime.deploy import deploy
from biosteer.runtime.lab import load_lab
from test_deploy_until_stopped import _kinematic, _signal_at
from test_ros_procs import (  # noqa: F401 - domain_fixture is the `domain` fixture
    BIOSTEER,
    LAB,
    dds_env,
    domain_fixture,
)

MMC_LAB = LAB.with_name("mmc-loopback.toml")


def test_the_recorded_lab_is_the_file_with_its_overrides(tmp_path: Path) -> None:
    plain = load_lab(LAB)
    assert plain.text == LAB.read_text()
    lab = load_lab(LAB, ["duration=0", "law.k=1", "dds.domain_id=63"])
    table = tomllib.loads(lab.text)
    assert table["law"]["k"] == 1 and table["dds"]["domain_id"] == 63
    assert lab.text.startswith("# loopback.toml with --set duration=0 --set law.k=1")
    on_tick, _ = _signal_at(25)
    ds = deploy(lab, backend=_kinematic(lab), log_path=tmp_path / "run.mcap", on_tick=on_tick)
    assert tomllib.loads(ds.attrs["lab"])["law"]["k"] == 1
    assert int(ds["k_used"].values[-1]) == 1
    from biosteer.runtime.mcap_log import log_to_dataset

    assert tomllib.loads(log_to_dataset(tmp_path / "run.mcap").attrs["lab"])["law"]["k"] == 1


def test_lab_tables_that_are_not_tables_and_mmc_with_three_robots_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"^dds: expected a table"):
        load_lab(LAB, ["dds=5"])
    three = 'robots=[{name="p1"}, {name="p2"}, {name="p3"}]'
    with pytest.raises(ConfigError, match=r"^robots: law 'mmc' couples exactly 2 robots, got 3"):
        load_lab(MMC_LAB, [three])


@pytest.mark.parametrize("duration, match", [
    (1.02, "not a whole multiple"), (0.01, "shorter than one control period")])
def test_a_bad_duration_is_refused_before_connecting(duration: float, match: str) -> None:
    start = time.monotonic()
    with pytest.raises(ValueError, match=match):
        deploy(load_lab(LAB), duration=duration)  # no backend given: it would connect to DDS
    assert time.monotonic() - start < 1.0


def test_unwritable_outputs_are_refused_before_any_robot_moves(tmp_path: Path) -> None:
    runner = CliRunner()
    for option, where in (("--out", "/nonexistent-biosteer/run.nc"),
                          ("--log", str(tmp_path / "missing" / "run.mcap"))):
        start = time.monotonic()
        result = runner.invoke(main, ["deploy", str(LAB), "--duration", "2", option, where,
                                      "--wait", "20 s"])
        assert result.exit_code == 2, result.output
        assert option in result.output and "Traceback" not in result.output
        assert time.monotonic() - start < 5.0  # not after the 20 s wait for poses


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_wait_bounds_the_wait_for_a_motion_capture_system(domain: int) -> None:
    """Poses straight from a (here absent) VRPN server: --wait, not a fixed timeout."""
    import subprocess

    args = [BIOSTEER, "deploy", str(LAB), "--set", 'pose_source.kind="vrpn"',
            "--set", 'pose_source.hostname="127.0.0.1"', "--set", f"dds.domain_id={domain}",
            "--duration", "2", "--log", ""]
    spent = {}
    for wait in (1.0, 8.0):
        start = time.monotonic()
        done = subprocess.run([*args, "--wait", f"{wait} s"], capture_output=True, text=True,
                              timeout=40, env=dds_env(domain), stdin=subprocess.DEVNULL)
        spent[wait] = time.monotonic() - start
        assert done.returncode != 0
        assert "pose_source" in done.stderr and f"within {wait:g} s" in done.stderr, done.stderr
    # each run also pays deploy's start-up (imports, DDS), seconds on a loaded machine: the
    # 8 s wait lasts at least 8 s, and 7 s (here at least 4) longer than the 1 s one, which a
    # fixed timeout, or one not bounded by --wait, would not
    assert spent[8.0] > 8.0 and spent[8.0] - spent[1.0] > 4.0, spent



def test_an_earlier_log_is_never_written_over(tmp_path: Path) -> None:
    """A log path that holds a log (an MCAP file, a bag folder's storage file or metadata) is
    refused before anything connects or moves, by the CLI (naming --log) and by ``deploy``
    (naming log_path, or the lab's log.path), and so is an --out file that exists; ``{time}``
    gives each run a new name."""
    import re

    from biosteer.runtime.bag import new_log_path
    from biosteer.runtime.mcap_log import McapLogger, log_to_dataset

    lab = load_lab(LAB, ["duration=0.4"])
    first = deploy(lab, backend=_kinematic(lab), log_path=tmp_path / "run.mcap")
    kept = (tmp_path / "run.mcap").read_bytes()
    bag = tmp_path / "bag"
    deploy(lab, backend=_kinematic(lab), log_path=bag)
    assert (bag / "bag_0.mcap").is_file() and (bag / "metadata.yaml").is_file()
    for path in (tmp_path / "run.mcap", bag):
        robots = _kinematic(lab)
        with pytest.raises(ValueError, match=r"^log_path: .* holds a log already, which would"):
            deploy(lab, backend=robots, log_path=path)
        assert robots.now() == 0.0  # the simulated robots' clock never ran: nothing moved
    with pytest.raises(ValueError, match=r"^log\.path: .* holds a log already"):
        deploy(load_lab(LAB, ["duration=0.4", f'log.path="{tmp_path / "run.mcap"}"']),
               backend=_kinematic(lab))
    with pytest.raises(ValueError, match="holds a log already"):
        McapLogger(tmp_path / "run.mcap", lab.names)  # the writer's own guard
    start = time.monotonic()
    result = CliRunner().invoke(main, ["deploy", str(LAB), "--duration", "2", "--log",
                                       str(tmp_path / "run.mcap"), "--wait", "20 s"])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert "Error: --log: " in result.output and "holds a log already" in result.output
    assert time.monotonic() - start < 5.0  # refused before the 20 s wait for poses
    assert (tmp_path / "run.mcap").read_bytes() == kept
    (tmp_path / "old.nc").write_text("an earlier run's results")
    result = CliRunner().invoke(main, ["deploy", str(LAB), "--duration", "2", "--log", "",
                                       "--out", str(tmp_path / "old.nc"), "--wait", "20 s"])
    assert result.exit_code == 2 and "Error: --out: " in result.output, result.output
    assert "holds an earlier run's results" in result.output
    assert (tmp_path / "old.nc").read_text() == "an earlier run's results"
    assert log_to_dataset(tmp_path / "run.mcap").sizes["time"] == first.sizes["time"]
    # a log of no tick (a run that never started) is removed: it would refuse the same command
    empty = McapLogger(tmp_path / "empty.mcap", lab.names)
    empty.close()
    folder = McapLogger(tmp_path / "empty-bag", lab.names)
    folder.close()
    assert not (tmp_path / "empty.mcap").exists() and not (tmp_path / "empty-bag").exists()
    # {time}: the run's local start time, a log of its own for each run
    named = new_log_path(tmp_path / "run-{time}.mcap", "log", now=0.0)
    assert named.name == time.strftime("run-%Y%m%d-%H%M%S.mcap", time.localtime(0.0))
    deploy(lab, backend=_kinematic(lab), log_path=tmp_path / "lab-{time}.mcap")
    made = [p.name for p in tmp_path.iterdir() if p.name.startswith("lab-")]
    assert len(made) == 1 and re.fullmatch(r"lab-\d{8}-\d{6}\.mcap", made[0]), made


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_a_run_that_never_started_leaves_no_log_in_the_way(domain: int, tmp_path: Path) -> None:
    """No poses within --wait (no test-bed on this domain): deploy fails and removes its log of
    no tick, so the same command, once the poses come, is not refused for it."""
    import subprocess

    log = tmp_path / "run.mcap"
    args = [BIOSTEER, "deploy", str(LAB), "--set", f"dds.domain_id={domain}", "--duration", "2",
            "--wait", "1 s", "--log", str(log)]
    for _ in range(2):
        done = subprocess.run(args, capture_output=True, text=True, timeout=40,
                              env=dds_env(domain), stdin=subprocess.DEVNULL)
        assert done.returncode != 0 and "no pose from robots" in done.stderr, done.stderr
        assert "holds a log already" not in done.stderr, done.stderr
        assert not log.exists()


KILLED = """
import os, sys, time
from biosteer.runtime.mcap_log import McapLogger
from biosteer.robots.protocol import Command, PoseBatch
import numpy as np
log = McapLogger(sys.argv[1], ["p1", "p2"], metadata={"lab": "x"})
if sys.argv[2] == "tick":
    poses = PoseBatch(np.zeros((2, 2)), np.zeros(2), np.zeros(2), np.ones(2, dtype=bool))
    log.log_tick(time.time(), 0.0, poses, Command(np.zeros(2), np.zeros(2)), {}, 0.0, 0.0)
    log.flush()
print("open", flush=True)
if sys.argv[3] == "kill":
    os.kill(os.getpid(), 9)
time.sleep(60)
"""
"""A process that opens a log (and logs one tick), then dies by SIGKILL or stays alive."""


def test_only_the_log_of_a_dead_run_that_never_ticked_is_replaced(tmp_path: Path) -> None:
    """SIGKILL before the first tick leaves the lab's metadata and no tick: the same --log is
    then taken, not refused. Refused still: that log while its process lives (a deploy
    waiting for poses), a log with a tick, an MCAP file of something else, a text file."""
    import subprocess
    import sys

    from mcap.writer import Writer

    from biosteer.runtime.bag import new_log_path
    from biosteer.runtime.mcap_log import read_ticks

    def opened(path: Path, tick: str, end: str) -> subprocess.Popen[str]:
        proc = subprocess.Popen([sys.executable, "-c", KILLED, str(path), tick, end],
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None and proc.stdout.readline().strip() == "open"
        return proc

    dead = tmp_path / "dead.mcap"
    opened(dead, "none", "kill").wait(10)
    assert dead.stat().st_size > 0
    assert new_log_path(dead, "--log") == dead and not dead.exists()
    bag = tmp_path / "bag"
    opened(bag, "none", "kill").wait(10)
    assert new_log_path(bag, "--log") == bag and not (bag / "bag_0.mcap").exists()
    live = opened(tmp_path / "live.mcap", "none", "sleep")
    try:
        with pytest.raises(ValueError, match=r"^--log: .* holds a log already"):
            new_log_path(tmp_path / "live.mcap", "--log")
    finally:
        live.kill()
        live.wait(10)
    opened(tmp_path / "ticked.mcap", "tick", "kill").wait(10)
    assert len(read_ticks(tmp_path / "ticked.mcap")[1]) == 1
    with Path(tmp_path / "other.mcap").open("wb") as f:
        other = Writer(f)
        other.start(profile="ros2", library="someone else")
        other.finish()
    (tmp_path / "text.mcap").write_text("not a log")
    for name in ("ticked.mcap", "other.mcap", "text.mcap"):
        kept = (tmp_path / name).read_bytes()
        with pytest.raises(ValueError, match=r"^--log: .* holds a log already"):
            new_log_path(tmp_path / name, "--log")
        assert (tmp_path / name).read_bytes() == kept
