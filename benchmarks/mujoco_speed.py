"""Real-time factor of the MuJoCo test-bed: 8 Pioneer 3-DX robots with 8 sonars each, 25 Hz.

Prints simulated seconds per wall second (best of ``--repeat`` runs) for:

- ``mj_step only``: the physics alone (500 Hz with the default 2 ms step), a rigid formation
  on parallel circles (60 mm/s, 0.05 rad/s, no contacts), no Python per step;
- ``backend``: ``MujocoBackend`` driven at 25 Hz with the same commands: wheel ramp, contact
  scan and motion-capture frames at every physics step, sonars cast and poses read per tick;
- ``loop + TVA``: ``run_control_loop`` with the TVA law (K = 3, mu = 1 Hz, 60 mm/s) from
  random headings (sonar avoidance, a few contacts), what
  ``biosteer run --backend mujoco`` spends;
- the same loop on the kinematic backend, for comparison;

and the cost of one sonar sweep (8 robots x 8 rays with ``mj_multiRay``).

Run it with ``nice .venv/bin/python benchmarks/mujoco_speed.py`` (``--seconds`` of simulated
time per run, default 60).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable

import numpy as np

from biosteer.laws.tva import TVAParams, make_tva
from biosteer.robots.controller import ControllerConfig
from biosteer.robots.loop import run_control_loop
from biosteer.robots.protocol import Command
from biosteer.testbed.config import TestbedConfig
from biosteer.testbed.kinematic import KinematicBackend, wheel_setpoints
from biosteer.testbed.mujoco_backend import MujocoBackend


def start(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2) m grid starts 0.8 m apart and (n,) rad random headings."""
    rng = np.random.default_rng(seed)
    cols = int(np.ceil(n / 2))
    grid = np.stack(np.meshgrid(np.arange(cols) * 0.8, np.arange(2) * 0.8), -1).reshape(-1, 2)
    return grid[:n], rng.uniform(-np.pi, np.pi, n)


def best(run: Callable[[], object], repeat: int) -> float:
    """Shortest wall time (s) of ``repeat`` calls."""
    times = []
    for _ in range(repeat):
        tic = time.perf_counter()
        run()
        times.append(time.perf_counter() - tic)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=8)
    parser.add_argument("--k", type=int, default=None,
                        help="TVA's K nearest (default: 3, or robots - 1 if fewer robots)")
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated s per run")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    if args.robots < 2:
        parser.error(f"--robots: must be >= 2 (TVA steers by the others), got {args.robots}")
    k = min(3, args.robots - 1) if args.k is None else args.k
    if not 1 <= k <= args.robots - 1:
        parser.error(f"--k: must be between 1 and robots - 1 = {args.robots - 1}, got {k}")
    import mujoco

    config = TestbedConfig(backend="mujoco")
    position, heading = start(args.robots, 1)
    ticks = round(args.seconds * config.rate_hz)
    law = make_tva(TVAParams(k=k, mu=1.0))
    controller = ControllerConfig(speed=0.06)

    # a rigid formation on parallel 1.2 m circles: no contacts, the steady cost
    forward, turn = np.full(args.robots, 0.06), np.full(args.robots, 0.05)  # m/s, rad/s
    aligned = np.zeros(args.robots)

    def physics_only() -> None:
        backend = MujocoBackend(position, aligned, config)
        wheels = wheel_setpoints(forward, turn, backend.spec) / backend.spec.wheel_radius
        backend.data.ctrl[backend.index.actuator] = wheels
        mujoco.mj_step(backend.model, backend.data, nstep=ticks * backend.substeps)

    def backend_only() -> None:
        backend = MujocoBackend(position, aligned, config)
        command = Command(forward, turn)
        for k in range(1, ticks + 1):
            backend.read_poses()
            backend.read_ranges()
            backend.send(command)
            backend.wait_until(k * config.period)

    def loop(backend_class: type) -> Callable[[], None]:
        def run() -> None:
            backend = backend_class(position, heading, config)
            run_control_loop(backend, law, controller, duration=args.seconds)

        return run

    sweep = MujocoBackend(position, heading, config)
    sweep_s = best(lambda: [sweep.read_ranges() for _ in range(1000)], args.repeat) / 1000

    rows = [
        ("mj_step only", best(physics_only, args.repeat)),
        ("backend (25 Hz, sonars)", best(backend_only, args.repeat)),
        ("loop + TVA, MuJoCo", best(loop(MujocoBackend), args.repeat)),
        ("loop + TVA, kinematic", best(loop(KinematicBackend), args.repeat)),
    ]
    print(f"MuJoCo {mujoco.__version__}, Python {platform.python_version()}, "
          f"{platform.machine()}, one core; load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores (other work slows every row alike)")  # fmt: skip
    print(
        f"{args.robots} robots x {len(sweep.spec.sonar_angles)} sonars, "
        f"{config.rate_hz:g} Hz control, physics step {config.mujoco.timestep * 1e3:g} ms "
        f"({sweep.substeps} per tick), {args.seconds:g} s simulated, best of {args.repeat}, "
        f"TVA K = {k}"
    )
    print(f"{'run':<28}{'wall s':>10}{'real-time factor':>20}")
    for name, wall in rows:
        print(f"{name:<28}{wall:>10.3f}{args.seconds / wall:>19.1f}x")
    print(
        f"one sonar sweep ({args.robots} x 8 rays): {sweep_s * 1e6:.0f} us, "
        f"{100 * sweep_s * config.rate_hz:.2f} % of a real-time second at 25 Hz"
    )


if __name__ == "__main__":
    main()
