"""Large-flock TVA: ns per agent-step of the numba engine and of a numpy + cKDTree step.

Usage::

    python benchmarks/scale.py            # n = 1e3 ... 1e6, 2D and 3D, K = 3 and 7
    python benchmarks/scale.py --quick    # n = 1e3, 1e4 only
    python benchmarks/scale.py --layout clusters
    python benchmarks/scale.py --case 1000000 2 7   # one case, as JSON
    python benchmarks/scale.py --huge 1e8           # 10^8 agents streamed to Zarr: peak RSS
    python benchmarks/scale.py --sizes 1e6 --ks 7 --with-huge 1e8   # the table and 10^8
    python benchmarks/scale.py --all      # every figure of issue 14 and its target, one run

Every case runs in its own subprocess, so that its peak memory is its own: ``peak B/agent`` is the
peak of the memory allocated while the engine is created and stepped (tracemalloc, which sees
numpy's and the engine's buffers), divided by n; the initial state the caller holds and the recorded
history (none here) are not counted. ``engine ns`` is wall time per agent-step (``median step``:
the median of the timed steps' wall times, printed beside it because bursts of time stolen from
this VM move the mean by tens of percent between runs; the targets are checked on the mean),
``long`` is the mean over the first ``LONG_STEPS`` steps (10^5 agents and more), the timed
50 and the same engine on, so that a uniform flock's rebuilds (its first comes after ~65 steps)
are counted as a clustered flock's are; ``cpu ns`` the CPU
time of all threads (robust when other work shares the cores; on an idle 2-core machine wall is
about half of it); ``1st step`` is the cold first step (lists built from scratch); ``rebuilds``
counts list rebuilds during the timed steps. The flock: n agents uniform in a square / cube of
density 1 per m^2 / m^3 (``clusters``: 20 Gaussian clusters; ``mixed``: 20 whose widths are
log-uniform over two decades about those, densities over four (2D) and six (3D)), random
headings, 0.06 m/s, mu = 1/s, dt = 0.04 s. The reference step is ``knn`` (cKDTree, all cores)
for K + 1 neighbours, Algorithm 1's mean direction, the TVA curvature and ``exact_step`` in
numpy. ``groups ns`` is the labelling of the communication groups of one recorded step
(union-find over the K-NN edges; the median of five calls) per agent; ``noise``
the extra cost of a step with ``[noise] rotational_diffusion`` (blocks of 5 steps with and without
noise interleaved: the ratio of the sums, and the median of each noisy block over the quiet one
before it, which a rebuild in one block or a burst of load moves less); ``load`` the 1-minute
load average at the end of the case. ``--all`` runs n = 10^6, K = 7 in 2D and 3D, uniform and
clustered, then the README's million-agent command (wall time, kernels cached) and the 10^8 case,
and prints each figure beside its target; the mixed flocks' steps are timed alone (``run_steps``:
their other figures would take too long).
This is a benchmark, not a test: it prints figures and asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import tracemalloc

import numpy as np

#: the long run of a case of 10^5 agents or more: steps from the first, rebuilds included
LONG_STEPS = 200


def make_flock(n: int, d: int, layout: str, seed: int = 0):
    from biosteer.geometry import AgentState, random_frames

    rng = np.random.default_rng(seed)
    side = n ** (1.0 / d)
    if layout in ("clusters", "mixed"):
        centres = rng.uniform(0, side, (20, d))
        # mixed: the clusters' widths log-uniform over two decades about the clusters' one
        width = side / 40 * (10 ** rng.uniform(-1, 1, 20) if layout == "mixed" else np.ones(20))
        label = rng.integers(0, 20, n)
        position = centres[label] + rng.normal(size=(n, d)) * width[label, None]
    else:
        position = rng.uniform(0, side, (n, d))
    return AgentState(position, random_frames(n, d, rng), np.full(n, 0.06))


def reference_step(state, params, dt):
    """One TVA step with numpy and scipy's cKDTree (no diagnostics)."""
    from biosteer.geometry import AgentState, exact_step
    from biosteer.laws.tva import neighbourhood_direction, tva_curvature
    from biosteer.neighbours.knn import knn

    k = params.k
    index, _ = knn(state.position, min(k + 1, state.n - 1), workers=-1)
    x_n, _, _ = neighbourhood_direction(state.velocity, index, k, state.speed,
                                        params.fallback_tol)
    curvature = tva_curvature(state.frame, state.speed, x_n, params.mu)
    position, frame = exact_step(state.position, state.frame, state.speed, curvature, dt)
    return AgentState(position, frame, state.speed, state.time + dt)


def run_case(n: int, d: int, k: int, layout: str, steps: int, ref_steps: int,
             long_steps: int = 0) -> dict:
    from biosteer.laws.tva import TVAParams
    from biosteer.simulate.large import LargeTVA

    params = TVAParams(k=k, mu=1.0)
    dt = 0.04
    # load the cached kernels on a small flock first, so that timing excludes compilation
    warm = LargeTVA(make_flock(200, d, layout, seed=1), params, dt)
    warm.step()
    warm._rebuild(k)  # the re-sort kernels too
    warm.step()
    warm.compute_controls(keep=True)  # and the groups: a cold cache timed their compilation
    warm._add_groups({}, None)
    initial = make_flock(n, d, layout)
    engine = LargeTVA(initial, params, dt)
    t0 = time.perf_counter()
    engine.step()  # cold search (no previous neighbours)
    t_first = time.perf_counter() - t0
    engine.rebuilds = 0
    t0 = time.perf_counter()
    c0 = time.process_time()
    each = []
    for _ in range(steps):
        t1 = time.perf_counter()
        engine.step()
        each.append(time.perf_counter() - t1)
    t_engine = (time.perf_counter() - t0) / steps
    c_engine = (time.process_time() - c0) / steps
    rebuilds = engine.rebuilds
    # the long run: the same engine on to LONG_STEPS, so that a uniform flock's rebuilds
    # (its first comes after ~65 steps) are in its figure as a clustered flock's are
    t1 = time.perf_counter()
    for _ in range(long_steps - steps):
        engine.step()
    t_long = (t_engine * steps + time.perf_counter() - t1) / max(long_steps, steps)
    long_rebuilds = engine.rebuilds
    del engine
    # memory in a run of its own: tracemalloc slows every allocation down
    tracemalloc.start()
    engine = LargeTVA(initial, params, dt)
    for _ in range(3):
        engine.step()
    engine._rebuild(k)
    engine.step()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    del engine
    # groups: the union-find over the K-NN edges of one recorded step
    engine = LargeTVA(initial, params, dt)
    for _ in range(3):
        engine.step()
    engine.compute_controls(keep=True)
    labelled = []  # the median of five: one call is moved by tens of % by this VM's load
    for _ in range(5):
        t0 = time.perf_counter()
        engine._add_groups({}, None)
        labelled.append(time.perf_counter() - t0)
    t_groups = float(np.median(labelled))
    del engine
    # turning noise: the same steps with [noise] rotational_diffusion, and without, interleaved
    # so that both see the same load
    quiet = LargeTVA(initial, params, dt)
    noisy = LargeTVA(initial, params, dt, noise=0.05, seed=1)
    quiet.step()
    noisy.step()
    quiet.rebuilds = noisy.rebuilds = 0
    blocks: list[list[float]] = [[], []]
    for _ in range(max(steps // 5, 2)):
        for eng, acc in ((quiet, 0), (noisy, 1)):
            t0 = time.perf_counter()
            for _ in range(5):
                eng.step()
            blocks[acc].append(time.perf_counter() - t0)
    t_quiet, t_noisy = sum(blocks[0]), sum(blocks[1])
    # each noisy block over the quiet one just before it: robust to load that comes and
    # goes, and to a rebuild in one block (the median pair has none)
    paired = float(np.median(np.array(blocks[1]) / np.array(blocks[0]))) - 1
    # a rebuild costs ~20 steps: one more in either window moves the ratio by tens of %
    noise_rebuilds = [quiet.rebuilds, noisy.rebuilds]
    del quiet, noisy
    state = initial
    reference_step(state, params, dt)
    t0 = time.perf_counter()
    for _ in range(ref_steps):
        state = reference_step(state, params, dt)
    t_ref = (time.perf_counter() - t0) / ref_steps
    return {"n": n, "d": d, "k": k, "engine_ns": t_engine / n * 1e9,
            "engine_median_ns": float(np.median(each)) / n * 1e9,
            "engine_cpu_ns": c_engine / n * 1e9, "rebuilds": rebuilds,
            "first_step_ns": t_first / n * 1e9, "ref_ns": t_ref / n * 1e9,
            "peak_bytes_per_agent": peak / n, "steps": steps, "ref_steps": ref_steps,
            "long_ns": t_long / n * 1e9, "long_steps": long_steps,
            "long_rebuilds": long_rebuilds,
            "groups_ns_per_agent": t_groups / n * 1e9, "noise_overhead": t_noisy / t_quiet - 1,
            "noise_overhead_paired": paired,
            "noise_rebuilds": noise_rebuilds,
            "load": os.getloadavg()[0]}


def run_huge(n: int, steps: int, decimate: int) -> dict:
    """A 2D flock of ``n`` agents, K = 7, ``steps`` steps streamed to Zarr (every
    ``decimate``-th agent at steps 0 and ``steps``, Theta and polarization every step)."""
    import resource
    import tempfile

    from biosteer.geometry import AgentState
    from biosteer.io.zarr_store import ZarrRecorder
    from biosteer.laws.tva import TVAParams
    from biosteer.simulate.large import LargeTVA, run_large_tva

    params = TVAParams(k=7, mu=1.0)
    warm = LargeTVA(make_flock(200, 2, "uniform", seed=1), params, 0.04)
    warm.step()
    rng = np.random.default_rng(0)
    side = n ** 0.5
    position = rng.uniform(0, side, (n, 2))
    heading = rng.uniform(-np.pi, np.pi, n)
    frame = np.empty((n, 2, 2))
    np.cos(heading, out=frame[:, 0, 0])
    np.sin(heading, out=frame[:, 0, 1])
    np.negative(frame[:, 0, 1], out=frame[:, 1, 0])
    frame[:, 1, 1] = frame[:, 0, 0]
    del heading
    initial = AgentState(position, frame, np.full(n, 0.06))
    del position, frame
    marks: list[float] = []

    def progress(done: int, total: int) -> None:
        marks.append(time.perf_counter())

    with tempfile.TemporaryDirectory() as folder:
        rec = ZarrRecorder(f"{folder}/huge.zarr", agent_stride=decimate)
        t0 = time.perf_counter()
        out = run_large_tva(initial, params, dt=0.04, steps=steps, record_every=steps,
                            recorder=rec, groups=False, progress=progress, own=True,
                            list_size=12)
        wall = time.perf_counter() - t0
        theta = out["flock_contrast_per_step"].values
        kept = int(out.sizes["agent"])
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    per_step = (marks[-1] - marks[0]) / (len(marks) - 1)
    return {"n": n, "steps": steps, "wall_s": wall, "first_step_s": marks[0] - t0,
            "step_ns_per_agent": per_step / n * 1e9, "ns_per_agent_step": wall / (n * steps) * 1e9,
            "peak_rss_gib": rss / 2**30, "peak_rss_bytes_per_agent": rss / n,
            "agents_stored": kept, "theta_first_last": [float(theta[0]), float(theta[-1])],
            "load": os.getloadavg()[0]}


def run_steps(n: int, d: int, k: int, layout: str, steps: int, block: int = 5) -> dict:
    """The engine's steps alone (the first, cold one apart) on ``layout`` and on a uniform
    flock of the same n, in one process, stepped in turn in blocks of ``block`` steps, so that
    both see the same load: the ratio of clustered to uniform flocks, run in separate
    processes, read 1.81 and 1.34 in two runs of the same code (2D, 10^6). Which search built
    the lists too. A uniform ``layout`` is stepped alone."""
    from biosteer.laws.tva import TVAParams
    from biosteer.simulate.large import LargeTVA, prepare_kernels

    prepare_kernels(d)
    out: dict = {"n": n, "d": d, "k": k, "layout": layout, "steps": steps, "block": block}
    names = [layout] if layout == "uniform" else [layout, "uniform"]
    engines, on_tree = [], []
    for name in names:
        engine = LargeTVA(make_flock(n, d, name), TVAParams(k=k, mu=1.0), 0.04)
        t0 = time.perf_counter()
        engine.step()
        key = "" if name == layout else "uniform_"
        out[f"{key}first_step_ns"] = (time.perf_counter() - t0) / n * 1e9
        engine.rebuilds = 0
        engines.append(engine)
        on_tree.append(engine._search.tree_runs)
    spent: list[list[float]] = [[] for _ in names]
    for _ in range(max(steps // block, 1)):
        for engine, times in zip(engines, spent, strict=True):
            t0 = time.perf_counter()
            for _ in range(block):
                engine.step()
            times.append(time.perf_counter() - t0)
    done = max(steps // block, 1) * block
    for name, engine, times, tree0 in zip(names, engines, spent, on_tree, strict=True):
        key = "" if name == layout else "uniform_"
        search = engine._search
        out.update({f"{key}engine_ns": sum(times) / done / n * 1e9,
                    f"{key}rebuilds": engine.rebuilds,
                    f"{key}refreshes": engine._refresh.count,
                    f"{key}tree_rebuilds": search.tree_runs - tree0,
                    f"{key}grid_rebuild_ns": search.grid_ns,
                    f"{key}tree_rebuild_ns": search.tree_ns})
    if len(names) == 2:  # each block over the uniform one just after it
        out["block_ratio_median"] = float(np.median(np.array(spent[0]) / np.array(spent[1])))
    out["steps"] = done
    out["load"] = os.getloadavg()[0]
    return out


def run_subprocess_case(n: int, d: int, k: int, layout: str, threads: int | None = None,
                        steps_only: int = 0) -> dict | None:
    """``--case`` in a process of its own; ``steps_only``: that many steps of ``run_steps``."""
    env = dict(os.environ)
    if threads is not None:
        env["NUMBA_NUM_THREADS"] = str(threads)
    only = ["--steps-only", "--steps", str(steps_only)] if steps_only else []
    out = subprocess.run([sys.executable, __file__, "--layout", layout, "--case", str(n), str(d),
                          str(k), *only], capture_output=True, text=True, check=False, env=env)
    if out.returncode != 0:
        print(f"{n:>9} {d:>2} {k:>2} {layout} failed: {out.stderr.strip()[-300:]}", flush=True)
        return None
    result: dict = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def end_to_end() -> dict:
    """The README's million-agent command, timed as a user runs it (kernels cached)."""
    import tempfile

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with tempfile.TemporaryDirectory() as folder:
        command = [sys.executable, "-c", "from biosteer.cli import main; main()", "run",
                   os.path.join(root, "examples", "large", "million.toml"), "--engine", "large",
                   "--store", os.path.join(folder, "million.zarr"), "--decimate", "1000"]
        t0 = time.perf_counter()
        c0 = os.times()
        out = subprocess.run(command, capture_output=True, text=True, check=False)
        c1 = os.times()
        wall = time.perf_counter() - t0
    cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
    return {"wall_s": wall, "cpu_s": cpu, "ok": out.returncode == 0,
            "compiled": "compiling" in out.stderr, "error": out.stderr.strip()[-300:],
            "load": os.getloadavg()[0]}


def run_all() -> None:
    """Every figure of issue 14 beside its target, in one run."""
    import numba

    threads = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]
    print(f"threads={threads}, cpus={os.cpu_count()}, "
          f"load at start {os.getloadavg()[0]:.2f}", flush=True)
    cases: dict[tuple[str, int], dict] = {}
    for layout in ("uniform", "clusters"):
        for d in (2, 3):
            r = run_subprocess_case(1_000_000, d, 7, layout)
            if r is not None:
                cases[layout, d] = r
                print(f"{layout:>8} d={d}: {r['engine_ns']:.1f} ns per agent-step "
                      f"({r['engine_cpu_ns']:.1f} CPU, median step {r['engine_median_ns']:.1f}),"
                      f" reference {r['ref_ns']:.0f} ns, "
                      f"{r['ref_ns'] / r['engine_ns']:.1f}x, {r['peak_bytes_per_agent']:.0f} "
                      f"B/agent, groups {r['groups_ns_per_agent'] * r['n'] * 1e-6:.0f} ms, noise "
                      f"+{100 * r['noise_overhead']:.1f}% (paired blocks' median "
                      f"+{100 * r['noise_overhead_paired']:.1f}%; rebuilds without / with "
                      f"noise {r['noise_rebuilds'][0]} / {r['noise_rebuilds'][1]}), rebuilds "
                      f"{r['rebuilds']}; over {r['long_steps']} steps {r['long_ns']:.1f} ns "
                      f"({r['long_rebuilds']} rebuilds), load {r['load']:.2f}", flush=True)
    # the clustered flocks, and clusters of very different densities (widths over two
    # decades): the steps only, each paired with a uniform flock of the same n in the same
    # process (blocks of 5 steps in turn), over LONG_STEPS steps so that the uniform flock's
    # rebuilds (its first after ~50-65 steps) are in its figure
    for layout in ("clusters", "mixed"):
        for d in (2, 3):
            n = 1_000_000
            r = run_subprocess_case(n, d, 7, layout, steps_only=LONG_STEPS)
            if r is not None:
                cases[f"paired {layout}", d] = r
                print(f"{layout:>8} d={d}, paired: {r['engine_ns']:.1f} ns per agent-step over "
                      f"{r['steps']} steps, uniform {r['uniform_engine_ns']:.1f} in turn with "
                      f"it: {r['engine_ns'] / r['uniform_engine_ns']:.2f}x (blocks' median "
                      f"{r['block_ratio_median']:.2f}x), first step {r['first_step_ns']:.0f} "
                      f"ns, rebuilds {r['rebuilds']} / {r['uniform_rebuilds']} "
                      f"({r['tree_rebuilds']} on the KD-tree, and {r['refreshes']} refreshes "
                      f"of the lists that ran out; grid {r['grid_rebuild_ns']:.0f} "
                      f"ns per agent, tree {r['tree_rebuild_ns']:.0f}), load {r['load']:.2f}",
                      flush=True)
    # how the step scales with threads: the same cases on one thread
    for d in (2, 3):
        one = run_subprocess_case(1_000_000, d, 7, "uniform", threads=1)
        both = cases.get(("uniform", d))
        if one is not None and both is not None:
            threads = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]
            print(f"threads d={d}: {one['engine_ns']:.1f} ns on 1 thread, "
                  f"{both['engine_ns']:.1f} on {threads}: "
                  f"{one['engine_ns'] / both['engine_ns']:.2f}x (reference "
                  f"{one['ref_ns']:.0f} ns, its own threads), load {one['load']:.2f}",
                  flush=True)
    e2e = end_to_end()
    print(f"README million run: {e2e['wall_s']:.1f} s wall, {e2e['cpu_s']:.1f} s CPU, "
          f"load {e2e['load']:.2f}" + ("" if e2e["ok"] else f" FAILED: {e2e['error']}"),
          flush=True)
    out = subprocess.run([sys.executable, __file__, "--huge", "1e8"], capture_output=True,
                         text=True, check=False)
    huge = json.loads(out.stdout.strip().splitlines()[-1]) if out.returncode == 0 else None
    print("huge:", json.dumps(huge) if huge else out.stderr.strip()[-300:], flush=True)
    rows: list[tuple[str, str, str, bool | None]] = []

    def add(name: str, value: float | None, fmt: str, target: float | None,
            below: bool = True) -> None:
        aim = "" if target is None else f"{'<=' if below else '>='} {target:g}"
        if value is None or target is None:
            rows.append((name, "not measured" if value is None else format(value, fmt), aim,
                         None))
            return
        met = value <= target if below else value >= target
        rows.append((name, format(value, fmt), aim, met))

    for d, ns_target, ratio_target, mem_target in ((2, 35, 110, 120), (3, 70, 75, 160)):
        u = cases.get(("uniform", d))
        c = cases.get(("clusters", d))
        add(f"{d}D ns per agent-step", u["engine_ns"] if u else None, ".1f", ns_target)
        add(f"{d}D   (median step, for the spread)", u["engine_median_ns"] if u else None,
            ".1f", ns_target)
        add(f"{d}D ratio to the reference", u["ref_ns"] / u["engine_ns"] if u else None, ".1f",
            ratio_target, below=False)
        add(f"{d}D peak B per agent", u["peak_bytes_per_agent"] if u else None, ".0f",
            mem_target)
        add(f"{d}D   (clustered flock)", c["peak_bytes_per_agent"] if c else None, ".0f",
            mem_target)
        add(f"{d}D clustered / uniform", c["engine_ns"] / u["engine_ns"] if u and c else None,
            ".2f", 1.3)
        add(f"{d}D   (over {LONG_STEPS} steps)", c["long_ns"] / u["long_ns"] if u and c else None,
            ".2f", 1.3)
        for layout, name in (("clusters", "  (paired, same process)"),
                             ("mixed", "mixed densities / uniform")):
            x = cases.get((f"paired {layout}", d))
            add(f"{d}D {name}", x["engine_ns"] / x["uniform_engine_ns"] if x else None, ".2f",
                1.3)
        add(f"{d}D noise overhead %", 100 * u["noise_overhead"] if u else None, ".1f", 15)
        add(f"{d}D   (paired blocks' median)",
            100 * u["noise_overhead_paired"] if u else None, ".1f", 15)
    u2 = cases.get(("uniform", 2))
    groups_ms = u2["groups_ns_per_agent"] * u2["n"] * 1e-6 if u2 else None
    add("groups of 10^6, ms per record", groups_ms, ".0f", 100)
    add("README million run, s wall", e2e["wall_s"] if e2e["ok"] else None, ".1f", 20)
    add("10^8 agents, peak RSS GiB", huge["peak_rss_gib"] if huge else None, ".2f", 20)
    print(f"\n{'figure':<34} {'measured':>12} {'target':>10}  met")
    for name, value, target, met in rows:
        verdict = "-" if met is None else "yes" if met else "no"
        print(f"{name:<34} {value:>12} {target:>10}  {verdict}")
    print(f"load at end {os.getloadavg()[0]:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="n = 1e3 and 1e4 only")
    parser.add_argument("--layout", choices=("uniform", "clusters", "mixed"), default="uniform")
    parser.add_argument("--case", nargs=3, type=int, metavar=("N", "D", "K"),
                        help="run one case in this process and print it as JSON")
    parser.add_argument("--steps-only", action="store_true",
                        help="with --case: the engine's steps only, a clustered or mixed flock "
                             "paired with a uniform one (see run_steps)")
    parser.add_argument("--steps", type=int, default=50, metavar="S",
                        help="with --steps-only: steps of each flock (default 50)")
    parser.add_argument("--huge", type=float, metavar="N",
                        help="the streaming case: N agents (e.g. 1e8), 2D, K = 7, 10 steps")
    parser.add_argument("--sizes", type=float, nargs="+", metavar="N",
                        help="flock sizes of the table (default 1e3 ... 1e6)")
    parser.add_argument("--ks", type=int, nargs="+", default=[3, 7], metavar="K")
    parser.add_argument("--with-huge", type=float, metavar="N",
                        help="after the table, the streaming case of N agents (see --huge)")
    parser.add_argument("--all", action="store_true",
                        help="every figure of issue 14 beside its target (about 20 minutes)")
    args = parser.parse_args()
    if args.all:
        run_all()
        return
    if args.huge:
        print(json.dumps(run_huge(int(args.huge), 10, 1000)))
        return
    if args.case and args.steps_only:
        n, d, k = args.case
        print(json.dumps(run_steps(n, d, k, args.layout, args.steps)))
        return
    if args.case:
        n, d, k = args.case
        steps = 50
        ref_steps = int(min(20, max(2, 2e6 // n)))
        long_steps = LONG_STEPS if n >= 100_000 else steps
        print(json.dumps(run_case(n, d, k, args.layout, steps, ref_steps, long_steps)))
        return
    sizes = [1_000, 10_000] if args.quick else [1_000, 10_000, 100_000, 1_000_000]
    if args.sizes:
        sizes = [int(n) for n in args.sizes]
    import numba

    threads = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]
    print(f"layout={args.layout}, threads={threads}, "
          f"cpus={os.cpu_count()}")
    head = (f"{'n':>9} {'d':>2} {'K':>2} {'engine ns':>10} {'cpu ns':>7} {'1st step':>9} "
            f"{'cKDTree ns':>11} {'ratio':>6} {'peak B/agent':>13} {'rebuilds':>8} "
            f"{'groups ns':>9} {'noise':>6} {'load':>5}")
    print(head)
    print("-" * len(head))
    for d in (2, 3):
        for k in args.ks:
            for n in sizes:
                r = run_subprocess_case(n, d, k, args.layout)
                if r is None:
                    continue
                print(f"{n:>9} {d:>2} {k:>2} {r['engine_ns']:>10.1f} {r['engine_cpu_ns']:>7.1f} "
                      f"{r['first_step_ns']:>9.0f} {r['ref_ns']:>11.1f} "
                      f"{r['ref_ns'] / r['engine_ns']:>6.1f} {r['peak_bytes_per_agent']:>13.0f} "
                      f"{r['rebuilds']:>8} {r['groups_ns_per_agent']:>9.1f} "
                      f"{100 * r['noise_overhead']:>5.1f}% {r['load']:>5.2f}", flush=True)
    if args.with_huge:
        out = subprocess.run([sys.executable, __file__, "--huge", str(args.with_huge)],
                             capture_output=True, text=True, check=False)
        print("huge:", out.stdout.strip() or out.stderr.strip()[-300:], flush=True)


if __name__ == "__main__":
    main()
