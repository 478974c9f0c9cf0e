"""Large-flock inertial spin model: ns per agent-step of ``LargeISM`` against ``LargeTVA``.

Usage::

    python benchmarks/ism_large.py                 # n = 1e5 and 1e6, 2D, K = 7
    python benchmarks/ism_large.py --sizes 1e5 --steps 40

The same flock (n agents uniform in a square of density 1 per m^2, random headings,
0.06 m/s, dt = 0.04 s) is stepped by three engines in the same run, their steps interleaved
so that they share the machine's load: ``tva`` (``LargeTVA.step``: neighbours and TVA fused,
no diagnostics kept), ``tva keep`` (``compute_controls(keep=True)`` then ``advance``: what
``LargeISM`` asks of it every step, the K nearest written out) and ``ism`` (``LargeISM.step``:
that, plus the spin kernel; J = 1/s^2, chi = 1, eta = 0.5/s, no noise) and ``ism noisy``
(temperature 0.1/s^2: the spin noise drawn on the cores). ``wall ns`` is wall time per
agent-step (median over the timed steps), ``cpu ns`` the CPU time of all threads per
agent-step (robust when other work shares the cores), ``rebuilds`` the list rebuilds during
the timed steps; ``load`` is the 1-minute load average before and after each size.
This is a benchmark, not a test: it prints figures and asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np


def make_flock(n: int, seed: int = 0):
    from biosteer.geometry import AgentState, random_frames

    rng = np.random.default_rng(seed)
    side = n ** 0.5
    return AgentState(rng.uniform(0, side, (n, 2)), random_frames(n, 2, rng),
                      np.full(n, 0.06))


def run_size(n: int, k: int, steps: int) -> None:
    from biosteer.laws.ism import ISMParams
    from biosteer.laws.tva import TVAParams
    from biosteer.simulate.large import LargeISM, LargeTVA

    dt = 0.04
    initial = make_flock(n)
    engines: dict[str, Any] = {
        "tva": LargeTVA(initial, TVAParams(k=k), dt),
        "tva keep": LargeTVA(initial, TVAParams(k=k), dt),
        "ism": LargeISM(initial, ISMParams(k=k, coupling=1.0, friction=0.5), dt),
        "ism noisy": LargeISM(initial, ISMParams(k=k, coupling=1.0, friction=0.5,
                                                 temperature=0.1), dt),
    }

    def one(name: str) -> None:
        engine = engines[name]
        if name == "tva keep":
            engine.compute_controls(keep=True)
            engine.advance()
        else:
            engine.step()

    for name in engines:  # the first step builds the lists from scratch: not timed
        one(name)
    rebuilds0 = {name: _rebuilds(e) for name, e in engines.items()}
    wall: dict[str, list[float]] = {name: [] for name in engines}
    cpu = dict.fromkeys(engines, 0.0)
    load0 = os.getloadavg()[0]
    for _ in range(steps):
        for name in engines:
            w0, c0 = time.perf_counter(), time.process_time()
            one(name)
            wall[name].append(time.perf_counter() - w0)
            cpu[name] += time.process_time() - c0
    load1 = os.getloadavg()[0]
    print(f"n = {n:.0e}, 2D, K = {k}, {steps} timed steps, load {load0:.2f} -> {load1:.2f}")
    base = float(np.median(wall["tva"]))
    for name, engine in engines.items():
        w = float(np.median(wall[name]))
        print(f"  {name:10s} wall {w / n * 1e9:7.1f} ns  cpu {cpu[name] / steps / n * 1e9:7.1f} "
              f"ns  ({w / base:4.2f}x tva)  rebuilds {_rebuilds(engine) - rebuilds0[name]}")


def _rebuilds(engine) -> int:
    inner = getattr(engine, "tva", engine)
    return int(inner.rebuilds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1e5,1e6", help="flock sizes (comma-separated)")
    parser.add_argument("--k", type=int, default=7)
    parser.add_argument("--steps", type=int, default=0,
                        help="timed steps per engine (default 100 at 1e5, 20 at 1e6)")
    args = parser.parse_args()
    from biosteer.simulate.large import prepare_kernels

    took = prepare_kernels(2, noise=True, ism=True, groups=False)
    print(f"kernels loaded in {took:.1f} s; numba threads {_threads()}, cores "
          f"{os.cpu_count()}")
    for size in args.sizes.split(","):
        n = int(float(size))
        run_size(n, args.k, args.steps or (100 if n <= 200_000 else 20))


def _threads() -> int:
    import numba

    return int(numba.get_num_threads())


if __name__ == "__main__":
    main()
