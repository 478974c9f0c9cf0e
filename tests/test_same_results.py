"""Every built-in scenario gives the results it gave before the one-owner refactor, bit for bit.

``data/main_digests.json`` holds, for every built-in run for 4 s (ideal agents, and the
kinematic test-bed where the scenario has a ``[testbed]`` table), a SHA-256 prefix of each
numeric variable, saved from main at 7c68b7b (before ``biosteer.runs`` existed). Robot runs
are compared with the safety layer replaced by a pass-through, because wrapping the simulated
robots in ``SafeBackend`` (the guard real robots run under, with its acceleration limit) is an
intended change; ``test_the_guard_is_the_only_change_on_robots`` measures what it changes.
Regenerate the file only where a change of results is meant, and say why in the commit.

The digests are those of the machine that made them: numpy and OpenBLAS pick their kernels by
CPU, and a last bit that differs grows over a run (on 2026-12-23's AMD EPYC VM 17 of the 22
runs differed from them at ``REFERENCE`` as at its successors). Where a run's digests differ
from the saved ones, the same run of ``REFERENCE``'s code on this machine is the reference
(``git archive`` of the commit, run in a subprocess); a clone without that commit fails as
before.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np
import pytest

from biosteer.runs import run
from biosteer.scenarios.registry import builtin_names
from biosteer.scenarios.spec import load_scenario

SAVED = json.loads((Path(__file__).parent / "data" / "main_digests.json").read_text())
RUNS = sorted(SAVED)
#: the last main whose CI passed against the saved digests (on the machine that made them)
REFERENCE = "274f3c21b6278ded9530dc4caf6860ab604a26ec"
ROOT = Path(__file__).resolve().parents[1]

# run in a subprocess on REFERENCE's source: this module's own runs, every saved one's digests
_REFERENCE_RUNS = """
import json, sys
sys.path.insert(0, sys.argv[1])
import test_same_results as same
print(json.dumps({key: same.run_digests(key) for key in json.loads(sys.argv[2])}))
"""


@functools.lru_cache(maxsize=1)
def reference_here() -> dict[str, dict[str, str]] | None:
    """Every saved run's digests from ``REFERENCE``'s code on this machine; None when this
    clone lacks the commit."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", REFERENCE, "src"],
                             capture_output=True, timeout=120)
    if archive.returncode != 0:
        return None
    with tempfile.TemporaryDirectory(prefix="biosteer-reference-") as tmp:
        folder = Path(tmp)
        (folder / "src.tar").write_bytes(archive.stdout)
        with tarfile.open(folder / "src.tar") as tar:
            tar.extractall(folder, filter="data")
        env = {**os.environ, "PYTHONPATH": str(folder / "src")}
        done = subprocess.run([sys.executable, "-c", _REFERENCE_RUNS, str(Path(__file__).parent),
                               json.dumps(RUNS)], env=env, capture_output=True, text=True,
                              timeout=900, check=True)
    found: dict[str, dict[str, str]] = json.loads(done.stdout.strip().splitlines()[-1])
    return found


def digest(ds) -> dict[str, str]:
    return {name: hashlib.sha256(np.ascontiguousarray(ds[name].values).tobytes()).hexdigest()[:16]
            for name in sorted(ds.data_vars) if ds[name].values.dtype.kind in "fiub"}


class _PassThrough:
    """The simulated robots without the safety layer (as the test-bed ran before)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.rejected = np.zeros(len(inner.names), dtype=np.int64)

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def guard(self, stop=None):
        return contextlib.nullcontext(self)


def run_digests(key: str) -> dict[str, str]:
    """The digests of the saved run ``key`` (robots without the safety layer)."""
    import biosteer.testbed.run as testbed_run

    name, backend = key.split("/")
    guarded = testbed_run.safety_for
    testbed_run.safety_for = lambda cfg, start, device: _PassThrough(device)
    try:
        ds = run(load_scenario(name, ['duration="4 s"']),
                 backend=None if backend == "ideal" else backend)
    finally:
        testbed_run.safety_for = guarded
    return digest(ds.drop_vars([v for v in ("compute_time", "lateness") if v in ds]))


def test_every_builtin_has_a_saved_reference():
    assert {key.split("/")[0] for key in RUNS} == set(builtin_names())


@pytest.mark.parametrize("key", RUNS)
def test_results_are_bit_for_bit_those_of_the_previous_main(key):
    now = run_digests(key)
    changed = sorted(v for v in SAVED[key] if now.get(v) != SAVED[key][v])
    if changed:  # another machine's digests, or a change: the previous main, run here, says
        here = reference_here()
        assert here is not None, f"{key}: {changed} differ from the saved digests ({REFERENCE} " \
            "is not in this clone to run here)"
        changed = sorted(v for v in SAVED[key] if now.get(v) != here[key].get(v))
    assert not changed, f"{key}: {changed} differ from the previous main"


def test_the_guard_is_the_only_change_on_robots():
    # with the real safety layer the robots ramp up under its acceleration limit: the first
    # ticks differ, the run ends where the same law takes it (no robot stopped, no rejection)
    ds = run(load_scenario("tva-experiment-1", ['duration="4 s"']), backend="kinematic")
    assert ds.attrs["pose_rejected"] == 0
    assert np.all(np.isfinite(ds["commanded_turn_rate"].values))
    moved = np.linalg.norm(ds["true_position"].values[-1] - ds["true_position"].values[0], axis=1)
    assert np.all(moved > 0.15)  # 60 mm/s for 4 s, less the ramp: every robot drove
