"""The benchmark scripts' arguments: a flock the law cannot steer is a one-line error, and a
small one runs (``benchmarks/mujoco_speed.py`` took K = 3 whatever the robots, and two robots
ended in a traceback from ``check_k``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "mujoco_speed.py"


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True,
                          text=True, timeout=300)


@pytest.mark.parametrize("args, message", [
    (("--robots", "1"), "--robots: must be >= 2 (TVA steers by the others), got 1"),
    (("--robots", "4", "--k", "4"), "--k: must be between 1 and robots - 1 = 3, got 4"),
])
def test_mujoco_speed_says_what_is_wrong(args: tuple[str, ...], message: str) -> None:
    out = run(*args)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines()[-1].endswith(message)
    assert "Traceback" not in out.stderr


def test_mujoco_speed_runs_two_robots() -> None:
    pytest.importorskip("mujoco")
    out = run("--robots", "2", "--seconds", "0.4", "--repeat", "1")
    assert out.returncode == 0, out.stderr
    assert "2 robots x 8 sonars" in out.stdout and "TVA K = 1" in out.stdout
    assert "loop + TVA, MuJoCo" in out.stdout
