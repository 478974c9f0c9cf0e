"""The large-flock TVA engine agrees with ``simulate``; Zarr streaming round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from biosteer.geometry import AgentState, orthonormality_error, random_frames
from biosteer.geometry.frames import frames_from_headings
from biosteer.io.zarr_store import (
    ZarrRecorder,
    open_result_zarr,
    run_large_tva_to_zarr,
)
from biosteer.laws.tva import TVAParams, make_tva
from biosteer.neighbours.knn import knn
from biosteer.simulate import SinusoidSpeed, simulate
from biosteer.simulate.large import LargeTVA, TraceRecorder, run_large_tva


def flock(n: int, d: int, seed: int, size: float = 3.0) -> AgentState:
    rng = np.random.default_rng(seed)
    return AgentState(rng.uniform(0, size, (n, d)), random_frames(n, d, rng),
                      rng.uniform(0.05, 0.1, n))


def assert_agree(a: xr.Dataset, b: xr.Dataset, atol: float = 1e-11) -> None:
    """Every variable of ``a`` is in ``b``: floats to round-off, the rest exactly."""
    np.testing.assert_array_equal(a["time"].values, b["time"].values)
    for name, var in a.data_vars.items():
        assert name in b, name
        x, y = var.values, b[name].values
        assert x.shape == y.shape, name
        if x.dtype.kind == "f":
            np.testing.assert_allclose(y, x, rtol=0, atol=atol, err_msg=name)
        else:
            np.testing.assert_array_equal(y, x, err_msg=name)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("k", [1, 3, 6])
def test_agrees_with_simulate(d: int, k: int) -> None:
    initial = flock(40, d, seed=d + 10 * k)
    params = TVAParams(k=k, mu=1.0)
    ref = simulate(make_tva(params), initial, dt=0.04, steps=150, record_every=10)
    out = run_large_tva(initial, params, dt=0.04, steps=150, record_every=10)
    assert_agree(ref, out)
    # the shortest lists fail often: rescues and rebuilds give the same run
    assert_agree(ref, run_large_tva(initial, params, dt=0.04, steps=150, record_every=10,
                                    list_size=k + 1))
    np.testing.assert_allclose(out["flock_contrast_per_step"].values[::10],
                               ref["flock_contrast"].values, atol=1e-12)
    np.testing.assert_allclose(out["polarization_per_step"].values[::10],
                               ref["polarization"].values, atol=1e-14)
    np.testing.assert_allclose(out["step_time"].values, 0.04 * np.arange(151), atol=1e-12)


def test_agrees_with_k_schedule_and_speed_profile() -> None:
    initial = flock(30, 2, seed=5)
    params = TVAParams(k=3, mu=1.0, k_schedule=((2.0, 1), (4.0, 2)))
    speed = SinusoidSpeed(np.full(30, 0.08), np.full(30, 0.02), 3.0, np.linspace(0, 6, 30))
    ref = simulate(make_tva(params), initial, dt=0.04, steps=150, speed=speed, record_every=5)
    out = run_large_tva(initial, params, dt=0.04, steps=150, speed=speed, record_every=5)
    assert_agree(ref, out)
    assert set(out["k_used"].values) == {1, 2, 3}


def test_constant_speed_array_is_used_once_and_left_untouched() -> None:
    """A constant per-agent speed is taken once and re-sorted with the state (the caller's
    array is not permuted by the rebuilds), and the run is simulate's."""
    initial = flock(60, 2, seed=8)
    speed = np.linspace(0.04, 0.12, 60)
    given = speed.copy()
    params = TVAParams(k=3, mu=1.0)
    ref = simulate(make_tva(params), initial, dt=0.04, steps=120, speed=speed, record_every=20)
    out = run_large_tva(initial, params, dt=0.04, steps=120, speed=speed, record_every=20,
                        list_size=4)
    assert_agree(ref, out)
    np.testing.assert_array_equal(speed, given)
    np.testing.assert_array_equal(out["speed"].values[-1], given)


@pytest.mark.parametrize("d", [2, 3])
def test_one_speed_for_all_is_held_once_and_2d_keeps_the_tangent(d: int) -> None:
    """A speed shared by every agent is held once (no (n,) array), a 2D flock keeps only
    its tangents (the normal is rebuilt as (-x1, x0)), and the run is still simulate's."""
    rng = np.random.default_rng(d)
    initial = AgentState(rng.uniform(0, 3, (50, d)), random_frames(50, d, rng),
                         np.full(50, 0.07))
    params = TVAParams(k=3, mu=1.0)
    engine = LargeTVA(initial, params, 0.04)
    assert engine._speed.shape == (1,)
    assert engine.frame.shape == ((50, 1, 2) if d == 2 else (50, 1, 4))
    np.testing.assert_array_equal(engine.speed, initial.speed)
    ref = simulate(make_tva(params), initial, dt=0.04, steps=120, record_every=20)
    out = run_large_tva(initial, params, dt=0.04, steps=120, record_every=20, list_size=4)
    assert_agree(ref, out)
    for _ in range(30):
        engine.step()
    engine.compute_controls(keep=True)
    state, _ = engine.snapshot(groups=False)
    if d == 2:
        np.testing.assert_array_equal(state.frame[:, 1, 0], -state.frame[:, 0, 1])
        np.testing.assert_array_equal(state.frame[:, 1, 1], state.frame[:, 0, 0])
    slots = np.arange(0, 50, 7)
    np.testing.assert_array_equal(engine.frames(slots), engine.frames()[slots])
    np.testing.assert_array_equal(state.speed, initial.speed)
    assert orthonormality_error(state.frame) < 1e-13


def test_subnormal_turn_is_a_straight_step() -> None:
    """A turning angle so small that its half underflows to 0 (the smallest subnormal) is a
    straight step, not 0 / 0 (a 10^5-agent run went NaN at step 205 and hung the rebuild)."""
    from biosteer.simulate import large_frame_kernels as fk
    from biosteer.simulate import large_step_kernels as sk

    for d in (2, 3):
        position = np.zeros((1, d))
        # as the engine keeps it: the tangent in 2D, the quaternion in 3D
        frame = np.eye(d)[None, :1].copy() if d == 2 else fk.quaternions(np.eye(3)[None])
        curvature = np.full((1, d - 1), 5e-324)
        sk.exact_step_inplace(position, frame, np.ones(1), curvature, 1.0, 1)
        np.testing.assert_allclose(position[0], np.eye(d)[0], atol=1e-15)
        np.testing.assert_allclose(fk.whole_frames(frame, d)[0], np.eye(d), atol=1e-15)


def test_3d_frames_are_held_as_quaternions_and_other_frames_are_refused() -> None:
    """A 3D frame is held as its unit quaternion (32 B, not 72): the frames come back to
    round-off, the step equals ``exact_step``'s to round-off (a few ulps a step), and a frame
    that is no rotation (left-handed, sheared) is refused by name."""
    from biosteer.geometry import exact_step

    rng = np.random.default_rng(11)
    n = 400
    frame = random_frames(n, 3, rng)
    # near the four branches of the conversion: turns by about pi about x, y and z, and none
    for a, axis in enumerate(np.eye(3)):
        turned = np.eye(3) - 2.0 * (np.eye(3) - np.outer(axis, axis))
        frame[a] = turned @ (np.eye(3) + 1e-9 * np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 0]]))
    frame[3] = np.eye(3)
    initial = AgentState(rng.uniform(0, 5, (n, 3)), frame, rng.uniform(0.02, 0.1, n))
    engine = LargeTVA(initial, TVAParams(k=4, mu=1.0), 0.04)
    slot_of = np.argsort(engine.ids)
    assert np.abs(engine.frames()[slot_of] - frame).max() < 1e-15
    engine.compute_controls()  # re-sorts the slots
    slot_of = np.argsort(engine.ids)
    curvature = engine.curvature[slot_of].copy()
    engine.advance()
    position, expected = exact_step(initial.position, frame, initial.speed, curvature, 0.04)
    assert np.abs(engine.frames()[slot_of] - expected).max() < 4e-15
    assert np.abs(engine.position[slot_of] - position).max() < 4e-15
    left = frame.copy()
    left[:, 2] *= -1.0
    sheared = frame.copy()
    sheared[7, 0] *= 1.001
    for bad in (left, sheared):
        with pytest.raises(ValueError, match=r"initial\.frame: expected right-handed"):
            LargeTVA(AgentState(initial.position, bad, initial.speed), TVAParams(k=4), 0.04)


def test_algorithm_1_fallback_matches() -> None:
    """Agent 0's two nearest move in opposite directions: their mean velocity vanishes and
    Algorithm 1 takes the third nearest."""
    position = np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 3.0], [9.0, 9.0]])
    frame = frames_from_headings(np.array([0.5, 0.0, np.pi, 1.0, -2.0]))
    initial = AgentState(position, frame, np.full(5, 0.1))
    params = TVAParams(k=2, mu=1.0)
    ref = simulate(make_tva(params), initial, dt=0.04, steps=3)
    out = run_large_tva(initial, params, dt=0.04, steps=3)
    assert bool(ref["fallback"].values[0, 0])
    assert out["neighbours"].values[0, 0].tolist() == [1, 2, 3]
    assert out["fallbacks_per_step"].values[0] >= 1
    assert_agree(ref, out)


@pytest.mark.parametrize("d", [2, 3])
def test_clustered_flock_uses_sparse_grid_and_agrees(d: int) -> None:
    """Tight clusters far apart overflow the dense grid's cell cap: the sparse grid (not the
    KD-tree) gives the same run, and the same neighbours every step."""
    rng = np.random.default_rng(2)
    n = 400
    position = np.concatenate([rng.normal(size=(150, d)) * 0.01,
                               20.0 + rng.normal(size=(150, d)) * 0.02,
                               rng.uniform(-50, 50, (100, d))])
    initial = AgentState(position, random_frames(n, d, rng), np.full(n, 0.05))
    params = TVAParams(k=4, mu=1.0)
    ref = simulate(make_tva(params), initial, dt=0.04, steps=20, record_every=4)
    out = run_large_tva(initial, params, dt=0.04, steps=20, record_every=4)
    assert_agree(ref, out)
    engine = LargeTVA(initial, params, 0.04, list_size=6)
    for _ in range(30):
        engine.compute_controls(keep=True)
        assert engine._grid is not None and engine._grid.sparse
        assert not engine._kd_tree
        state, controls = engine.snapshot(groups=False)
        index, _ = knn(state.position, 4)
        np.testing.assert_array_equal(controls.diagnostics["neighbours"].values[:, :4], index)
        engine.advance()


def test_crowded_flock_uses_kd_tree_and_agrees() -> None:
    """Many agents at the very same points: no cell size splits them, the KD-tree path gives
    the same run."""
    rng = np.random.default_rng(2)
    n = 400
    position = np.concatenate([np.repeat(np.array([[0.0, 0.0], [30.0, 5.0]]), 150, axis=0),
                               rng.uniform(-50, 50, (100, 2))])
    initial = AgentState(position, random_frames(n, 2, rng), np.full(n, 0.05))
    params = TVAParams(k=4, mu=1.0)
    engine = LargeTVA(initial, params, 0.04)
    engine.compute_controls()
    assert engine._kd_tree
    ref = simulate(make_tva(params), initial, dt=0.04, steps=20, record_every=4)
    out = run_large_tva(initial, params, dt=0.04, steps=20, record_every=4)
    assert_agree(ref, out)


def test_engine_validates() -> None:
    initial = flock(5, 2, seed=0)
    with pytest.raises(ValueError, match="k: must be between 1 and n_agents - 1 = 4"):
        LargeTVA(initial, TVAParams(k=5), 0.04)
    with pytest.raises(ValueError, match="k_schedule: must be between"):
        LargeTVA(initial, TVAParams(k=2, k_schedule=((1.0, 7),)), 0.04)
    with pytest.raises(ValueError, match="dt: must be > 0"):
        LargeTVA(initial, TVAParams(k=2), 0.0)
    with pytest.raises(RuntimeError, match="snapshot: call compute_controls"):
        LargeTVA(initial, TVAParams(k=2), 0.04).snapshot()


def test_zarr_store_round_trip(tmp_path: Path) -> None:
    initial = flock(60, 3, seed=4)
    params = TVAParams(k=4, mu=1.0)
    memory = run_large_tva(initial, params, dt=0.04, steps=50, record_every=5,
                           attrs={"scenario": "name = 'x'"})
    store = tmp_path / "run.zarr"
    # a one-byte buffer appends every snapshot separately: many appends
    rec = ZarrRecorder(store, buffer_bytes=1)
    assert isinstance(rec, TraceRecorder)
    streamed = run_large_tva(initial, params, dt=0.04, steps=50, record_every=5, recorder=rec,
                             attrs={"scenario": "name = 'x'"})
    assert sorted(memory.data_vars) == sorted(streamed.data_vars)
    xr.testing.assert_identical(memory.load(), open_result_zarr(store).load())
    assert streamed.attrs["scenario"] == "name = 'x'"


def test_zarr_decimation(tmp_path: Path) -> None:
    initial = flock(50, 2, seed=6)
    params = TVAParams(k=3, mu=1.0)
    full = run_large_tva(initial, params, dt=0.04, steps=40, record_every=4)
    by_agent = run_large_tva_to_zarr(initial, params, tmp_path / "a.zarr", dt=0.04, steps=40,
                                     record_every=4, decimate=3)
    assert by_agent["agent"].values.tolist() == list(range(0, 50, 3))
    np.testing.assert_array_equal(by_agent["position"].values,
                                  full["position"].values[:, ::3])
    np.testing.assert_array_equal(by_agent["neighbours"].values,
                                  full["neighbours"].values[:, ::3])
    # every step's traces survive the decimation
    np.testing.assert_array_equal(by_agent["flock_contrast_per_step"].values,
                                  full["flock_contrast_per_step"].values)
    rec = ZarrRecorder(tmp_path / "t.zarr", agents=np.array([1, 7, 8]), time_stride=2)
    by_time = run_large_tva(initial, params, dt=0.04, steps=40, record_every=4, recorder=rec)
    np.testing.assert_array_equal(by_time["time"].values, full["time"].values[::2])
    np.testing.assert_array_equal(by_time["tangent"].values,
                                  full["tangent"].values[::2][:, [1, 7, 8]])


def test_zarr_recorder_validates(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="agent_stride: must be >= 1"):
        ZarrRecorder(tmp_path / "x.zarr", agent_stride=0)
    with pytest.raises(ValueError, match="agents: expected a non-empty, strictly increasing"):
        ZarrRecorder(tmp_path / "x.zarr", agents=np.array([3, 1]))
    with pytest.raises(RuntimeError, match="nothing was recorded"):
        ZarrRecorder(tmp_path / "x.zarr").finish({})


def test_a_store_replaces_only_a_runs_store(tmp_path: Path) -> None:
    """Writing a store replaces its folder: a run's store (finished or cut short) may be
    replaced, nothing else is; refused at once, before a step is taken."""
    from biosteer.config.errors import ConfigError

    initial = flock(40, 2, seed=5)
    params = TVAParams(k=3, mu=1.0)
    with pytest.raises(ConfigError, match=r"^path: a Zarr store is a folder named \*\.zarr"):
        ZarrRecorder(tmp_path / "run.nc")
    (tmp_path / "file.zarr").write_text("not a store")
    with pytest.raises(ConfigError, match="is a file, not a Zarr store"):
        ZarrRecorder(tmp_path / "file.zarr")
    notes = tmp_path / "notes.zarr"
    notes.mkdir()
    (notes / "keep.txt").write_text("precious")
    with pytest.raises(ConfigError, match="is not a Zarr store; writing the store would delete"):
        ZarrRecorder(notes)
    # another kind of store: a sweep's results (no position array)
    sweep = tmp_path / "sweep.zarr"
    xr.Dataset({"done": ("run", np.zeros(3, dtype=bool))}).to_zarr(sweep, zarr_format=2)
    with pytest.raises(ConfigError, match="is a Zarr store but not a run's"):
        run_large_tva_to_zarr(initial, params, sweep, dt=0.04, steps=5)
    assert (notes / "keep.txt").read_text() == "precious"
    assert "done" in xr.open_zarr(sweep) and (tmp_path / "file.zarr").read_text() == "not a store"
    # a run's store, and an empty folder, are replaced
    store = tmp_path / "run.zarr"
    first = run_large_tva_to_zarr(initial, params, store, dt=0.04, steps=5)
    again = run_large_tva_to_zarr(flock(40, 2, seed=6), params, store, dt=0.04, steps=3)
    assert first.sizes["time"] == 6 and again.sizes["time"] == 4
    (tmp_path / "empty.zarr").mkdir()
    assert run_large_tva_to_zarr(initial, params, tmp_path / "empty.zarr", dt=0.04,
                                 steps=3).sizes["time"] == 4


def test_hundred_thousand_agents(tmp_path: Path) -> None:
    """A 10^5-agent flock runs 20 steps, streams to Zarr, and its last neighbours are the
    reference's."""
    n = 100_000
    rng = np.random.default_rng(0)
    initial = AgentState(rng.uniform(0, 300, (n, 2)), random_frames(n, 2, rng),
                         np.full(n, 0.06))
    params = TVAParams(k=7, mu=1.0)
    out = run_large_tva_to_zarr(initial, params, tmp_path / "big.zarr", dt=0.04, steps=20,
                                record_every=20, groups=False)
    assert out.sizes["time"] == 2
    assert out.sizes["step"] == 21
    last = out.isel(time=-1)
    position = last["position"].values
    index, _ = knn(position, 7)
    np.testing.assert_array_equal(last["neighbours"].values[:, :7], index)
    frame = np.stack([last["tangent"].values, last["normal"].values], axis=1)
    assert orthonormality_error(frame) < 1e-12
    theta = out["flock_contrast_per_step"].values
    assert theta[-1] < theta[0]  # alignment under way


def test_large_scenario_matches_run_scenario(tmp_path: Path) -> None:
    from biosteer.runs import run as run_scenario
    from biosteer.scenarios.registry import builtin_text
    from biosteer.scenarios.spec import loads_scenario

    sc = loads_scenario(builtin_text("tva-flocking"))
    ref = run_scenario(sc)
    out = run_scenario(sc, engine="large")
    assert_agree(ref, out, atol=1e-10)
    assert out.attrs["scenario"] == ref.attrs["scenario"]
    stored = run_scenario(sc, engine="large", store=tmp_path / "s.zarr", decimate=2)
    np.testing.assert_array_equal(stored["position"].values, out["position"].values[:, ::2])
    assert stored.attrs["scenario_name"] == "tva-flocking"
    mmc = loads_scenario(builtin_text("mmc-pure"))
    with pytest.raises(ValueError, match=r"law\.name: the large engine runs the TVA law only"):
        run_scenario(mmc, engine="large")
    with pytest.raises(ValueError, match="decimate: agent decimation needs a store"):
        run_scenario(sc, engine="large", decimate=2)


@pytest.mark.parametrize("offset", [0.0, 3e5])
@pytest.mark.parametrize("d", [2, 3])
def test_rescues_and_rebuilds_stay_exact(d: int, offset: float) -> None:
    """Fast, barely aligning agents outrun their candidate lists: rows that cannot be proven
    are rescued and the lists rebuilt, and every step's neighbours are still the reference's.
    Far from the origin too (the rebuild positions are kept in float32 about the flock's
    centre, and the rounding is allowed for)."""
    rng = np.random.default_rng(d)
    n, k = 300, 5
    initial = AgentState(rng.uniform(0, 8, (n, d)) + offset, random_frames(n, d, rng),
                         rng.uniform(0.5, 1.5, n))
    engine = LargeTVA(initial, TVAParams(k=k, mu=0.05), 0.04, list_size=k + 2)
    unproven = 0.0
    for _ in range(80):
        unproven += engine.compute_controls(keep=True)["unproven"]
        state, controls = engine.snapshot(groups=False)
        index, _ = knn(state.position, k + 1)
        used = controls.diagnostics["neighbours"].values
        np.testing.assert_array_equal(used[:, :k], index[:, :k])
        engine.advance()
    assert unproven > 0
    assert engine.rebuilds >= 3


@pytest.mark.parametrize("d", [2, 3])
def test_held_rows_keep_their_nearest_while_agents_pass_each_other(d: int) -> None:
    """A row ranked whole is then trusted to hold its K nearest in its first K entries,
    unranked, until the agents could have closed the gap after the K-th: fast agents in
    random directions (each step 0.4-1.6 % of the spacing) make those promises expire all
    the time, and every step's neighbours are still the reference's (the record ranks a
    held row's K for itself)."""
    rng = np.random.default_rng(10 + d)
    n, k = 400, 4
    initial = AgentState(rng.uniform(0, 8, (n, d)), random_frames(n, d, rng),
                         rng.uniform(0.1, 0.4, n))
    engine = LargeTVA(initial, TVAParams(k=k, mu=0.05), 0.04)
    held = expired = 0
    for _ in range(60):
        before = engine.expire > engine.strays.travel
        engine.compute_controls(keep=True)
        state, controls = engine.snapshot(groups=False)
        index, _ = knn(state.position, k + 1)
        used = controls.diagnostics["neighbours"].values
        np.testing.assert_array_equal(used[:, :k], index[:, :k])
        engine.advance()
        if before.shape == (n,):
            held += int(before.sum())
            expired += int((~before).sum())
    assert held > 3 * n and expired > 5 * n  # both paths taken, many times


def test_a_held_row_that_falls_back_takes_its_k_plus_1_th_now() -> None:
    """A held row is only promised its K nearest, not its (K+1)-th. Agent 0 (K = 2) sits
    between two clusters that are each other's images under a half turn about it, so its two
    nearest (A, A') have opposite velocities, bit for bit, and Algorithm 1 falls back, every
    step, to the third. That one is c' (by index) while agent 0 is on the clusters' axis and c
    once it has moved off it, while the gap after its second nearest (0.3 m) holds the row
    for ~18 steps: the third must be taken from the row ranked now, not from its entry K."""
    cluster = np.array([[2.0, 0.0], [2.3, 0.1], [2.8, -0.15]])
    rng = np.random.default_rng(5)
    far = rng.uniform(40.0, 50.0, (200, 2))  # a flock of its own: the grid and its promises
    # 0: agent 0; 1, 2: c', A'; 3, 4: A, c; 5, 6: e, e'
    position = np.vstack([[0.0, 0.0], -cluster[1], -cluster[0], cluster[0], cluster[1],
                          cluster[2], -cluster[2], far])
    heading = np.concatenate([[np.pi / 2, 0.1 + np.pi, np.pi, 0.0, 0.1, -0.2, -0.2 + np.pi],
                              rng.uniform(-np.pi, np.pi, 200)])
    speed = np.concatenate([[0.05], np.full(6, 0.1), np.full(200, 0.1)])
    initial = AgentState(position, frames_from_headings(heading), speed)
    params = TVAParams(k=2, mu=1.0)
    engine = LargeTVA(initial, params, 0.04)
    held, thirds = 0, set()
    for _ in range(40):
        before = engine.expire > engine.strays.travel
        engine.compute_controls(keep=True)
        state, controls = engine.snapshot(groups=False)
        used = controls.diagnostics["neighbours"].values[0]
        index, _ = knn(state.position, 3)
        assert used.tolist() == index[0].tolist()  # A, A' (either order), then the third
        if before.shape == (engine.n,) and before[engine.slot_of()[0]]:
            held += 1  # and fell back: used holds a third
        thirds.add(int(used[2]))
        engine.advance()
    assert thirds == {1, 4} and held > 20
    ref = simulate(make_tva(params), initial, dt=0.04, steps=40, record_every=4)
    assert_agree(ref, run_large_tva(initial, params, dt=0.04, steps=40, record_every=4))


@pytest.mark.parametrize("d", [2, 3])
def test_what_is_recorded_does_not_change_the_run(d: int) -> None:
    """A held row sums its neighbours in the order of their last ranking; a recorded step
    ranks them for the record only, so recording every step or every 9th gives the same run,
    bit for bit."""
    initial = flock(2000, d, seed=20 + d, size=2000 ** (1 / d))
    params = TVAParams(k=7, mu=1.0)
    every = run_large_tva(initial, params, dt=0.04, steps=45, record_every=1, groups=False)
    some = run_large_tva(initial, params, dt=0.04, steps=45, record_every=9, groups=False)
    for name in ("position", "tangent", "neighbours"):
        np.testing.assert_array_equal(some[name].values, every[name].values[::9],
                                      err_msg=name)


@pytest.mark.parametrize("d", [2, 3])
def test_lattice_flock_with_ties_agrees(d: int) -> None:
    """A lattice flock: most neighbour distances tie, and ties must break by index as in the
    reference, step after step."""
    side = 7 if d == 2 else 4
    axes = [np.arange(side) * 0.5] * d
    position = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, d)
    n = len(position)
    rng = np.random.default_rng(d)
    tangent = np.tile(np.eye(d)[0], (n, 1)) + 0.3 * rng.normal(size=(n, d))
    from biosteer.geometry.frames import frames_from_tangents

    initial = AgentState(position, frames_from_tangents(tangent), np.full(n, 0.1))
    params = TVAParams(k=4, mu=1.0)
    ref = simulate(make_tva(params), initial, dt=0.04, steps=60, record_every=6)
    out = run_large_tva(initial, params, dt=0.04, steps=60, record_every=6)
    assert_agree(ref, out)


def test_decimated_snapshots_skip_unsorting_and_own_takes_over(tmp_path: Path) -> None:
    """A store that keeps every 7th agent gets snapshots of those agents only (groups of the
    whole flock), equal to the full run's; ``own`` runs on the caller's arrays."""
    initial = flock(300, 2, seed=8, size=6.0)
    params = TVAParams(k=3, mu=1.0)
    full = run_large_tva(initial, params, dt=0.04, steps=30, record_every=10)
    rec = ZarrRecorder(tmp_path / "d.zarr", agent_stride=7)
    mine = AgentState(initial.position.copy(), initial.frame.copy(), initial.speed.copy())
    part = run_large_tva(mine, params, dt=0.04, steps=30, record_every=10, recorder=rec,
                         own=True)
    for name in ("position", "tangent", "curvature", "neighbours", "group", "fallback",
                 "contrast"):
        np.testing.assert_array_equal(part[name].values, full[name].values[:, ::7],
                                      err_msg=name)
    np.testing.assert_allclose(part["flock_contrast"].values, full["flock_contrast"].values,
                               rtol=1e-12)
    assert not np.array_equal(mine.position, initial.position)  # taken over and moved
    # without groups only the kept agents' diagnostics are made at all
    lean = run_large_tva(initial, params, dt=0.04, steps=30, record_every=10, groups=False,
                         recorder=ZarrRecorder(tmp_path / "e.zarr", agent_stride=7))
    for name in ("position", "neighbours", "fallback", "contrast", "heading_defined"):
        np.testing.assert_array_equal(lean[name].values, full[name].values[:, ::7],
                                      err_msg=name)
    assert "group" not in lean
    with pytest.raises(ValueError, match="agents: expected increasing"):
        engine = LargeTVA(initial, params, 0.04)
        engine.compute_controls(keep=True)
        engine.snapshot(agents=np.array([3, 1]))


_NOTHING_LEFT_TO_COMPILE = """
import numpy as np
from biosteer.geometry import AgentState, random_frames
from biosteer.laws.tva import TVAParams
from biosteer.neighbours import groups_kernels, grid_kernels, ball_kernels, extent_kernels
from biosteer.simulate import large_frame_kernels, large_kernels, large_layout_kernels
from biosteer.simulate import large_list_kernels, large_noise, large_refresh_kernels
from biosteer.simulate.large import LargeTVA, prepare_kernels

modules = [groups_kernels, grid_kernels, ball_kernels, extent_kernels, large_frame_kernels,
           large_kernels, large_layout_kernels, large_list_kernels, large_noise,
           large_refresh_kernels]
def versions():
    return {m.__name__ + "." + name: len(f.signatures) for m in modules
            for name, f in vars(m).items() if hasattr(f, "signatures")}
d = DIM
prepare_kernels(d, noise=True)
before = versions()
rng = np.random.default_rng(0)
for k in (1, 3, 7, 12):
    n = 25_000
    flock = AgentState(rng.uniform(0, n ** (1 / d), (n, d)), random_frames(n, d, rng),
                       np.full(n, 0.05))
    for search in ("auto", "tree"):
        engine = LargeTVA(flock, TVAParams(k=k), 0.04, noise=0.1, seed=1, list_search=search)
        engine.step()
        engine._rebuild(k)
        engine._stale = True  # lists ran out: on the tree, refreshed (large_refresh)
        engine.compute_controls(keep=True)
        assert engine._refresh.count == (search == "tree"), (search, engine._refresh.count)
        engine.snapshot()
        engine.advance()
after = versions()
print({name: (before.get(name, 0), count) for name, count in after.items()
       if count != before.get(name, 0)})
"""


@pytest.mark.slow
@pytest.mark.parametrize("dim", [2, 3])
def test_prepare_kernels_leaves_nothing_to_compile(dim: int) -> None:
    """A run after ``prepare_kernels`` (in a fresh process) makes no kernel version of its
    own, for small and large K: a cold cache's compilation is all in the time it reports."""
    import subprocess
    import sys

    script = _NOTHING_LEFT_TO_COMPILE.replace("DIM", str(dim))
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=600, check=True)
    assert done.stdout.strip().splitlines()[-1] == "{}"


def test_prepare_kernels_says_when_it_compiles(monkeypatch: pytest.MonkeyPatch) -> None:
    from biosteer.neighbours import numba_cache
    from biosteer.simulate.large import prepare_kernels
    from biosteer.simulate.large_kernels import tva_controls

    lines: list[str] = []
    prepare_kernels(2, notify=lines.append)
    assert numba_cache.cached([tva_controls]) is True
    assert lines == []  # a warm cache loads silently
    monkeypatch.setattr(numba_cache, "cached", lambda kernels: False)
    took = prepare_kernels(3, noise=True, notify=lines.append)
    assert lines[0].startswith("compiling the large engine's kernels")
    assert lines[1] == f"compiled in {took:.0f} s"


def test_half_angle_series_agree_with_the_sine_to_an_ulp() -> None:
    """The step's sine, cosine and sinc of the half turning angle are within one ulp of
    the extended-precision values, on both sides of the series' limit and down to
    subnormal angles (a series one term short is ~250 ulps off at the limit)."""
    import numba as nb

    from biosteer.simulate.large_frame_kernels import SERIES_LIMIT, half_angle

    if np.finfo(np.longdouble).nmant < 60:
        pytest.skip("no extended precision to compare with on this platform")

    @nb.njit
    def evaluate(x: np.ndarray) -> np.ndarray:
        out = np.empty((x.size, 3))
        for i in range(x.size):
            out[i, 0], out[i, 1], out[i, 2] = half_angle(x[i])
        return out

    tiny = np.geomspace(5e-324, SERIES_LIMIT, 4000)
    x = np.concatenate([np.linspace(-SERIES_LIMIT, SERIES_LIMIT, 40001), tiny, -tiny,
                        [0.0, np.nextafter(SERIES_LIMIT, 1.0), 0.25, -1.5]])
    got = evaluate(x)
    wide = x.astype(np.longdouble)
    safe = np.where(wide != 0, wide, 1)
    exact = [np.sin(wide), np.cos(wide), np.where(wide != 0, np.sin(wide) / safe, 1)]
    for c, name in enumerate(("sin", "cos", "sinc")):
        ulp = np.spacing(np.abs(exact[c].astype(np.float64)))
        err = np.abs(got[:, c].astype(np.longdouble) - exact[c]) / ulp
        assert float(err.max()) <= 1.5, name  # the library's sinc, sin / x: up to 1.47


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("per_agent", [False, True])
def test_vectorised_step_is_each_rows_own_and_exact_steps(d: int, per_agent: bool) -> None:
    """The exact step of a chunk (vectorised, rows beyond the series' limit stepped after)
    gives every row what it gets stepped alone, bit for bit, whatever its neighbours in the
    chunk, and agrees with ``exact_step`` on whole frames to round-off, with half angles on
    both sides of ``SERIES_LIMIT`` (and exactly on it) and a NaN curvature kept to its row."""
    from biosteer.geometry import exact_step
    from biosteer.simulate import large_frame_kernels as fk
    from biosteer.simulate import large_step_kernels as sk

    rng = np.random.default_rng(11)
    n, dt = 2_003, 0.04  # not a multiple of the vector width
    speed = rng.uniform(0.03, 0.09, n) if per_agent else np.full(1, 0.06)
    length = (speed if per_agent else np.full(n, speed[0])) * dt
    frames = random_frames(n, d, rng)
    # half angles from 0 to 3 SERIES_LIMIT, a quarter of them beyond the limit
    half = rng.uniform(0, 1.33 * fk.SERIES_LIMIT, n) * rng.choice([-1, 1], n)
    half[::97] = fk.SERIES_LIMIT
    half[1::97] = np.nextafter(fk.SERIES_LIMIT, 1.0)
    if d == 2:
        curvature = (2 * half / length)[:, None]
    else:
        phi = rng.uniform(0, 2 * np.pi, n)
        curvature = (2 * np.abs(half) / length)[:, None] * np.stack([np.cos(phi), np.sin(phi)], 1)
    curvature[500] = np.nan
    position = rng.uniform(-50, 50, (n, d))
    held = frames[:, :1].copy() if d == 2 else fk.quaternions(frames)
    together = (position.copy(), held.copy())
    sk.exact_step_inplace(together[0], together[1], speed, curvature, dt, 3)
    for i in range(n):
        one = (position[i:i + 1].copy(), held[i:i + 1].copy())
        sk.exact_step_inplace(one[0], one[1], speed[i:i + 1] if per_agent else speed,
                              curvature[i:i + 1], dt, 1)
        assert np.array_equal(one[0], together[0][i:i + 1], equal_nan=True), i
        assert np.array_equal(one[1], together[1][i:i + 1], equal_nan=True), i
    if d == 2:
        # a frame taken over with ``own`` stays (n, 2, 2): its tangents step alike
        whole = (position.copy(), frames.copy())
        sk.exact_step_inplace(whole[0], whole[1], speed, curvature, dt, 3)
        assert np.array_equal(whole[0], together[0], equal_nan=True)
        assert np.array_equal(whole[1][:, :1], together[1], equal_nan=True)
    ok = np.isfinite(curvature).all(axis=1)
    assert np.isnan(together[0][500]).all() and ok.sum() == n - 1
    want_p, want_f = exact_step(position, frames, length / dt, curvature, dt)
    np.testing.assert_allclose(together[0][ok], want_p[ok], rtol=0, atol=1e-13)
    np.testing.assert_allclose(fk.whole_frames(together[1], d)[ok], want_f[ok], rtol=0,
                               atol=1e-13)
