"""Helpers to run ``biosteer`` ROS 2 processes in tests (and a test of their cleanup).

Every process runs on the loopback-only DDS configuration with the test's own domain id, in its
own session, and is killed (whole process group) when the ``with`` block ends, even on failure.
Domain ids are claimed with a lock file (``dds_domain`` fixture), so that test runs going on
at the same time on one machine (two checkouts, a CI job) never share a domain.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from biosteer.runtime.dds import DdsConfig

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "examples" / "lab" / "loopback.toml"
BIOSTEER = str(Path(sys.executable).with_name("biosteer"))
CYCLONEDDS = str(Path(sys.executable).with_name("cyclonedds"))


DOMAINS = range(100, 233)
"""DDS domain ids the tests may claim."""


@contextlib.contextmanager
def claim_domain() -> Iterator[int]:
    """A DDS domain id no other process on this machine holds, for the ``with`` block."""
    lock_dir = Path(os.environ.get("TMPDIR", "/tmp"))
    for domain in DOMAINS:
        handle = (lock_dir / f"biosteer-dds-domain-{domain}.lock").open("a")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        try:
            yield domain
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
            handle.close()
        return
    raise RuntimeError(f"no free DDS domain id in {DOMAINS}")


@pytest.fixture(name="domain")
def domain_fixture() -> Iterator[int]:
    """``domain``: a DDS domain id for one test, held until it ends (import this name into a
    test module to use the fixture)."""
    with claim_domain() as domain:
        yield domain


def dds_env(domain: int) -> dict[str, str]:
    """The environment of a child process on the loopback configuration of ``domain``."""
    env = dict(os.environ)
    env.update(DdsConfig.loopback(domain).environment())
    env["PYTHONUNBUFFERED"] = "1"
    return env


def lab_args(domain: int, *overrides: str) -> list[str]:
    args = [str(LAB), "--set", f"dds.domain_id={domain}"]
    for item in overrides:
        args += ["--set", item]
    return args


def stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGTERM, timeout: float = 10) -> int:
    """Signal ``proc``'s process group and reap it (SIGKILL if it will not go)."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout)
    return int(proc.returncode)


@contextlib.contextmanager
def running(argv: Sequence[str], domain: int, log: Path) -> Iterator[subprocess.Popen[bytes]]:
    """Start ``argv`` (stdout and stderr to ``log``); always stopped on exit."""
    with log.open("wb") as out:
        proc = subprocess.Popen(list(argv), env=dds_env(domain), stdout=out,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, cwd=ROOT)
        try:
            yield proc
        finally:
            stop(proc)


def wait_for(predicate: object, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if callable(predicate) and predicate():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def test_running_cleans_up_its_process_group(tmp_path: Path) -> None:
    with running([sys.executable, "-c", "import time; time.sleep(60)"], 200,
                 tmp_path / "sleep.log") as proc:
        assert proc.poll() is None
    assert proc.poll() is not None


def test_claimed_domains_are_exclusive() -> None:
    with claim_domain() as first, claim_domain() as second:
        assert first != second


POSE_PROBE = """
import json, sys, time
from biosteer.runtime import dds
from biosteer.runtime.lab import load_lab
from biosteer.runtime.ros2_backend import DdsPoseSource
lab = load_lab(sys.argv[1], ["dds.domain_id=" + sys.argv[2]])
dds.configure(lab.dds)
source = DdsPoseSource(lab.dds, [r.pose for r in lab.robots])
end = time.time() + float(sys.argv[3])
while time.time() < end:
    p = source.latest()
    print(json.dumps({"t": time.time(), "x": p.position.tolist(), "seen": p.valid.tolist()}),
          flush=True)
    time.sleep(0.1)
"""
"""A separate process printing every robot's pose (JSON lines) from the DDS pose topics."""


def probe_poses(domain: int, seconds: float) -> list[dict[str, object]]:
    """Run ``POSE_PROBE`` for ``seconds``; its samples (t UNIX s, x (n, 2) m, seen (n,))."""
    import json

    done = subprocess.run([sys.executable, "-c", POSE_PROBE, str(LAB), str(domain),
                           str(seconds)], env=dds_env(domain), capture_output=True, text=True,
                          timeout=seconds + 30, cwd=ROOT)
    return [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
