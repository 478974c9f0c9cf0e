"""The turning and spin noise: the keyed normals are standard normal and independent, the
large engine draws the exact engine's bit for bit, and the noisy large engine follows the
noisy exact engine."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from biosteer.geometry import AgentState, random_frames
from biosteer.laws import keyed_normals as kn
from biosteer.laws.ism import ISM_NOISE_STREAM
from biosteer.laws.keyed_normals import standard_normals, step_key
from biosteer.laws.tva import TVAParams, make_tva
from biosteer.simulate import simulate
from biosteer.simulate.large import LargeTVA, run_large_tva
from biosteer.simulate.large_noise import TurningNormals, turning_normals
from biosteer.simulate.noise import NOISE_STREAM, with_turning_noise


def test_the_ziggurat_tables_are_numpys() -> None:
    # numpy's own tables (numba ships them): the same layers, to float64 round-off
    from numba.np.random._constants import fi_double, ki_double, wi_double, ziggurat_nor_r

    assert ziggurat_nor_r == kn.R
    np.testing.assert_allclose(kn.WI, wi_double, rtol=1e-13)
    np.testing.assert_allclose(kn.FI, fi_double, rtol=1e-13)
    np.testing.assert_allclose(kn.KI.astype(float), ki_double.astype(float), rtol=1e-14)
    assert kn.KI.dtype == np.uint64 and kn.KI[1] == 0  # the top layer holds no full column


def _first_draw_rejected(key: int, size: int) -> np.ndarray:
    """Samples whose first draw falls outside its layer's column: a wedge or the tail."""
    r = kn._bits(np.uint64(key), np.arange(size, dtype=np.uint64))
    layer = (r & np.uint64(0xFF)).astype(np.intp)
    rabs = (r >> np.uint64(9)) & np.uint64((1 << 52) - 1)
    return np.asarray(rabs >= kn.KI[layer])


@pytest.mark.parametrize("shape", [(10, 1), (2_000, 1), (54_321, 2), (300_000, 1), (9_000, 3)])
def test_the_large_engines_draw_is_the_exact_engines(shape: tuple[int, int]) -> None:
    for seed, step, stream in [(0, 0, NOISE_STREAM), (11, 1, NOISE_STREAM), (3, 12_345, 5)]:
        want = standard_normals(seed, stream, step, shape)
        np.testing.assert_array_equal(turning_normals(seed, step, shape, stream), want)
    # the rare paths are in it: wedges (a second draw, ~1 %), finished one by one (below
    # SCALAR_BELOW of them) or in vectorised rounds, and the tail (beyond R)
    rejected = int(_first_draw_rejected(step_key(3, 5, 12_345), want.size).sum())
    if want.size == 2_000:
        assert 0 < rejected < kn.SCALAR_BELOW
    if want.size >= 100_000:
        assert rejected > max(0.005 * want.size, kn.SCALAR_BELOW)
        assert np.sum(np.abs(want) > kn.R) > 20


@pytest.mark.parametrize("shape", [(30_000, 1), (25_001, 2), (100, 2)])
def test_normals_drawn_into_slot_order(shape: tuple[int, int]) -> None:
    # an engine's slots: a permutation of its agents; each slot draws its agent's samples
    ids = np.random.default_rng(shape[0]).permutation(shape[0]).astype(np.int32)
    want = standard_normals(9, NOISE_STREAM, 4, shape)[ids]
    normals = TurningNormals(9, shape)
    out = np.full(shape, np.nan)
    assert normals.draw_rows(4, ids, out) is out
    np.testing.assert_array_equal(out, want)
    np.testing.assert_array_equal(normals.draw(4), standard_normals(9, NOISE_STREAM, 4, shape))


def test_the_keyed_normals_are_standard_normal_and_independent() -> None:
    n = 1_000_000
    x = standard_normals(1, NOISE_STREAM, 0, (n, 2))
    flat = x.ravel()
    m = flat.size
    se = 1 / math.sqrt(m)
    assert abs(flat.mean()) < 5 * se
    assert abs(flat.var() - 1) < 5 * math.sqrt(2) * se
    assert abs(stats.skew(flat)) < 5 * math.sqrt(6) * se
    assert abs(stats.kurtosis(flat)) < 5 * math.sqrt(24) * se
    # the whole shape: Kolmogorov-Smirnov, and a chi-square over 200 bins of equal probability
    assert stats.kstest(flat, "norm").pvalue > 1e-3
    counts = np.bincount(np.minimum((stats.norm.cdf(flat) * 200).astype(int), 199), minlength=200)
    assert stats.chisquare(counts).pvalue > 1e-3
    # the tail beyond R (drawn by its own method) holds what a normal holds there
    beyond = np.sum(np.abs(flat) > kn.R)
    expected = 2 * stats.norm.sf(kn.R) * m
    assert abs(beyond - expected) < 5 * math.sqrt(expected)
    # no correlation between an agent's two components, neighbouring samples, the next step
    # of the same agent, or another stream of the same step
    nxt = standard_normals(1, NOISE_STREAM, 1, (n, 2))
    other = standard_normals(1, ISM_NOISE_STREAM, 0, (n, 2))
    other_seed = standard_normals(2, NOISE_STREAM, 0, (n, 2))
    for a, b in [(x[:, 0], x[:, 1]), (flat[:-1], flat[1:]), (x, nxt), (x, other),
                 (x, other_seed), (flat[:-2:2] ** 2, flat[2::2] ** 2)]:
        r = np.corrcoef(np.ravel(a), np.ravel(b))[0, 1]
        assert abs(r) < 5 / math.sqrt(np.size(a)), r


def test_keys_differ_by_seed_stream_and_step() -> None:
    keys = {step_key(s, st, k) for s in range(3) for st in (3, 5, 7) for k in range(1000)}
    assert len(keys) == 3 * 3 * 1000
    with pytest.raises(ValueError, match="shape: at most"):
        standard_normals(0, NOISE_STREAM, 0, (kn.MAX_INDEX, 2))
    with pytest.raises(ValueError, match="shape: at most"):
        TurningNormals(0, (kn.MAX_INDEX, 2))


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
    normals = standard_normals(7, NOISE_STREAM, step, (n, d - 1))
    slots = np.arange(0, n, 97)
    rates = engine.turning_rates(slots)
    assert rates is not None
    np.testing.assert_array_equal(rates, math.sqrt(2 * 0.2 / dt) * normals[engine.ids[slots]])
    _, controls = engine.snapshot(groups=False)
    np.testing.assert_array_equal(engine.ids[engine.chosen],
                                  controls.diagnostics["neighbours"].values[engine.ids, :4])
    assert engine.kernel_speed.shape == (1,)
    assert LargeTVA(initial, TVAParams(k=4), dt).turning_rates(slots) is None
