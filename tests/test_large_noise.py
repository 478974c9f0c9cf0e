"""The large engine's parallel turning-noise draw is numpy's, bit for bit, and the noisy
large engine follows the noisy exact engine."""

from __future__ import annotations

import math

import numpy as np
import pytest

from biosteer.geometry import AgentState, random_frames
from biosteer.laws.tva import TVAParams, make_tva
from biosteer.simulate import large_noise, simulate
from biosteer.simulate.large import LargeTVA, run_large_tva
from biosteer.simulate.large_noise import TurningNormals, turning_normals
from biosteer.simulate.noise import NOISE_STREAM, with_turning_noise


def numpy_normals(seed: int, step: int, shape: tuple[int, ...]) -> np.ndarray:
    return np.random.default_rng([seed, NOISE_STREAM, step]).standard_normal(shape)


@pytest.mark.parametrize("shape, nchunk", [((10, 1), 8), ((20_000, 1), 2), ((54_321, 2), 7),
                                           ((300_000, 1), 64), ((1_000_000, 1), 1000)])
def test_parallel_draw_is_numpys(shape: tuple[int, ...], nchunk: int) -> None:
    # 1000 chunks of 10^6 samples: some chunk starts inside a rejected sample's draws
    for seed, step in [(0, 0), (11, 1), (3, 12_345)]:
        got = turning_normals(seed, step, shape, nchunk)
        np.testing.assert_array_equal(got, numpy_normals(seed, step, shape))


def test_reused_buffers_and_the_fallback(monkeypatch: pytest.MonkeyPatch) -> None:
    normals = TurningNormals(5, (40_000, 2), 16)
    for step in (0, 1, 2, 1):
        np.testing.assert_array_equal(normals.draw(step), numpy_normals(5, step, (40_000, 2)))
    assert normals.fallbacks == 0
    # no overlap between chunks: no common boundary to meet, numpy draws instead
    monkeypatch.setattr(large_noise, "OVERLAP", 0)
    starved = TurningNormals(5, (40_000, 2), 16)
    np.testing.assert_array_equal(starved.draw(3), numpy_normals(5, 3, (40_000, 2)))
    assert starved.fallbacks == 1


@pytest.mark.parametrize("shape", [(30_000, 1), (25_001, 2), (9_000, 3), (100, 2)])
def test_normals_scattered_into_slot_order(shape: tuple[int, ...],
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    # an engine's slots: a permutation of its agents; with the inverse (scattered as the
    # chunks merge), without it (gathered), and numpy's fallback with it; (100, 2): one chunk
    ids = np.random.default_rng(shape[0]).permutation(shape[0]).astype(np.int32)
    slot_of = np.empty_like(ids)
    slot_of[ids] = np.arange(ids.size, dtype=ids.dtype)
    want = numpy_normals(9, 4, shape)[ids]
    normals = TurningNormals(9, shape, 6)
    for inverse in (slot_of, None):
        out = np.full(shape, np.nan)
        assert normals.draw_rows(4, ids, out, inverse) is out
        np.testing.assert_array_equal(out, want)
    monkeypatch.setattr(large_noise, "OVERLAP", 0)
    starved, out = TurningNormals(9, shape, 6), np.full(shape, np.nan)
    np.testing.assert_array_equal(starved.draw_rows(4, ids, out, slot_of), want)
    assert starved.fallbacks == (starved.nchunk > 1)


@pytest.mark.parametrize("d, n", [(2, 60), (3, 60), (3, 10_000)])
def test_noisy_large_engine_agrees_with_simulate(d: int, n: int) -> None:
    rng = np.random.default_rng(d)
    side = 3.0 * (n / 60) ** (1 / d)
    initial = AgentState(rng.uniform(0, side, (n, d)), random_frames(n, d, rng),
                         rng.uniform(0.05, 0.1, n))
    params = TVAParams(k=4, mu=1.0)
    steps = 60 if n < 1000 else 4
    law = with_turning_noise(make_tva(params), 0.2, 0.04, seed=7)
    ref = simulate(law, initial, dt=0.04, steps=steps, record_every=steps // 4)
    out = run_large_tva(initial, params, dt=0.04, steps=steps, record_every=steps // 4,
                        noise=0.2, seed=7)
    for name in ("position", "tangent", "normal", "curvature", "contrast"):
        np.testing.assert_allclose(out[name].values, ref[name].values, rtol=0, atol=1e-10,
                                   err_msg=name)
    np.testing.assert_array_equal(out["neighbours"].values, ref["neighbours"].values)
    quiet = run_large_tva(initial, params, dt=0.04, steps=steps, record_every=steps // 4)
    assert np.abs(quiet["curvature"].values - out["curvature"].values).max() > 1e-3


def test_turning_rates_and_chosen_are_the_steps_own() -> None:
    # what engines built on LargeTVA read of it: the step's normals, their scale, the K nearest
    n, d, dt = 25_000, 2, 0.04
    rng = np.random.default_rng(4)
    initial = AgentState(rng.uniform(0, 3.0 * (n / 60) ** 0.5, (n, d)), random_frames(n, d, rng),
                         np.full(n, 0.08))
    engine = LargeTVA(initial, TVAParams(k=4), dt, noise=0.2, seed=7)
    for _ in range(3):
        engine.step()
    with pytest.raises(RuntimeError, match="chosen: call compute_controls"):
        _ = engine.chosen
    engine.compute_controls(keep=True)
    step = round(engine.time / dt)
    normals = numpy_normals(7, step, (n, d - 1))
    slots = np.arange(0, n, 97)
    rates = engine.turning_rates(slots)
    assert rates is not None
    np.testing.assert_array_equal(rates, math.sqrt(2 * 0.2 / dt) * normals[engine.ids[slots]])
    _, controls = engine.snapshot(groups=False)
    np.testing.assert_array_equal(engine.ids[engine.chosen],
                                  controls.diagnostics["neighbours"].values[engine.ids, :4])
    assert engine.kernel_speed.shape == (1,)
    assert LargeTVA(initial, TVAParams(k=4), dt).turning_rates(slots) is None
