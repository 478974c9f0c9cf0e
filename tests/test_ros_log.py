"""MCAP tick logs: ROS 2 schemas, reading a file cut at any byte, ``biosteer log2nc``."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from biosteer.laws.base import Diagnostic
from biosteer.robots.protocol import Command, PoseBatch
from biosteer.runtime.mcap_log import McapLogger, log_to_dataset, read_ticks

NAMES = ("p1", "p2", "p3")


def _write(path: Path, ticks: int, flush_interval: float = 0.5, close: bool = True) -> int:
    """Log ``ticks`` ticks; returns the file size after the last flush."""
    log = McapLogger(path, NAMES, flush_interval, metadata={"lab": "name = 'x'", "law": "tva"})
    start = 1.8e9
    for k in range(ticks):
        t = 0.04 * k
        heading = np.array([0.1, 0.2, 0.3]) + 0.01 * k
        poses = PoseBatch(np.column_stack([0.06 * t + np.arange(3.0), np.zeros(3)]), heading,
                          np.full(3, start + t - 0.02), np.array([True, True, k % 10 != 0]))
        diag = {"contrast": Diagnostic(("agent",), np.full(3, 0.01 * k)),
                "flock_contrast": Diagnostic((), 0.03 * k),
                "group": Diagnostic(("agent",), np.array([0, 0, 1])),
                "n_groups": Diagnostic((), 2), "k_used": Diagnostic((), 1)}
        log.log_tick(start + t, t, poses, Command(np.full(3, 0.06), -0.1 * heading), diag,
                     2e-4, 1e-4)
    log.flush()
    size = log.path.stat().st_size
    if close:
        log.close()
    return size


def test_log_round_trips_to_the_results_layout(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _write(path, 100)
    ds = log_to_dataset(path)
    assert ds.sizes == {"time": 100, "agent": 3, "axis": 2}
    np.testing.assert_allclose(ds["time"].values, 0.04 * np.arange(100), atol=1e-9)
    np.testing.assert_allclose(ds["pose_age"].values, 0.02, atol=1e-6)
    np.testing.assert_allclose(ds["flock_contrast"].values, 0.03 * np.arange(100))
    np.testing.assert_allclose(np.linalg.norm(ds["tangent"].values, axis=-1), 1.0)
    assert ds["group"].values[0].tolist() == [0, 0, 1]
    assert ds["pose_valid"].values[:, 2].sum() == 90
    np.testing.assert_allclose(ds["curvature"].values * ds["speed"].values,
                               ds["turn_rate"].values)
    assert ds.attrs["lab"] == "name = 'x'" and ds.attrs["robots"] == "p1,p2,p3"


def test_a_file_cut_anywhere_reads_up_to_its_last_chunk(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    size = _write(path, 60, flush_interval=1e-9)  # a chunk per tick
    data = path.read_bytes()[:size]
    counts = []
    for cut in range(200, size, max(1, size // 97)):
        part = tmp_path / "part.mcap"
        part.write_bytes(data[:cut])
        counts.append(len(read_ticks(part)[1]))
    assert counts == sorted(counts) and counts[-1] >= 58


def test_a_file_read_while_a_chunk_is_being_written_reads_up_to_the_chunk_before(
        tmp_path: Path) -> None:
    """A reader of a live log (a test polling deploy's, a viewer) can see the last chunk
    whole in length but not yet in content: here its last 64 bytes are zeros. It reads what
    a cut before them gives, and raises nothing (a zstd error did, in a clean-clone CI run)."""
    path = tmp_path / "full.mcap"
    size = _write(path, 60, flush_interval=1e-9)  # a chunk per tick
    data = path.read_bytes()[:size]
    part = tmp_path / "part.mcap"

    def ticks(head: bytes) -> int:
        part.write_bytes(head)
        return len(read_ticks(part)[1])

    # from the first chunk on (the header, schemas and metadata are written at the start)
    first = next(cut for cut in range(64, size, 8) if ticks(data[:cut]) > 0)
    torn = 0
    for cut in range(first, size, max(1, size // 97)):
        expected = ticks(data[:cut - 64])
        assert ticks(data[:cut - 64] + bytes(64)) == expected, cut
        torn += expected < ticks(data[:cut])
    assert torn > 0  # some cuts tore a chunk that the intact file reads (9 of 97)


def test_chunks_reach_the_file_every_flush_interval(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    log = McapLogger(path, NAMES, flush_interval=0.2)
    poses = PoseBatch(np.zeros((3, 2)), np.zeros(3), np.zeros(3), np.ones(3, dtype=bool))
    seen = []
    for k in range(30):
        log.log_tick(1.8e9 + 0.04 * k, 0.04 * k, poses, Command(np.zeros(3), np.zeros(3)), {},
                     0.0, 0.0)
        time.sleep(0.04)
        seen.append(len(read_ticks(path)[1]))  # what a crash right now would leave
    lag = np.arange(1, 31) - np.asarray(seen)
    assert lag.max() <= 0.2 / 0.04 + 2  # never more than one flush interval behind
    log.close()


def test_log2nc_command(tmp_path: Path) -> None:
    from biosteer.cli import main
    from biosteer.io.netcdf import load_result

    path = tmp_path / "run.mcap"
    _write(path, 25)
    result = CliRunner().invoke(main, ["log2nc", str(path)])
    assert result.exit_code == 0, result.output
    assert "25 ticks, 3 robots" in result.output
    ds = load_result(tmp_path / "run.nc")
    assert ds.sizes["time"] == 25
    bad = CliRunner().invoke(main, ["log2nc", str(tmp_path / "run.nc"), "--out",
                                    str(tmp_path / "other.nc")])
    assert bad.exit_code != 0 and "no biosteer ticks" in bad.output


def test_log2nc_never_replaces_a_file(tmp_path: Path) -> None:
    """``deploy --log run.mcap --out run.nc`` then ``log2nc run.mcap``: deploy's results
    (with the safety audit the log lacks) stay as they were."""
    from biosteer.cli import main

    path, results = tmp_path / "run.mcap", tmp_path / "run.nc"
    _write(path, 25)
    results.write_bytes(b"deploy's results")
    for argv in (["log2nc", str(path)], ["log2nc", str(path), "--out", str(results)]):
        result = CliRunner().invoke(main, argv)
        assert result.exit_code != 0
        assert result.output.strip().splitlines()[-1].startswith("Error: --out: "), result.output
        assert "would be lost" in result.output
    assert results.read_bytes() == b"deploy's results"
    again = CliRunner().invoke(main, ["log2nc", str(path), "--out", str(tmp_path / "b.nc")])
    assert again.exit_code == 0, again.output
