"""Drift of the MMC conserved quantity E: discrete gradient vs RK4 vs RK45, and wall times.

Paper parameters: mu = 0.001 /mm (1 /m), nu_1 = nu_2 = 200 mm/s, dt = 0.04 s (25 Hz); the
initial state rho0 = 1.5 m, gamma0 = 0.1 m/s, delta = 0.4 m/s is a representative orbit
(rho between ~0.58 and ~1.59 m). Prints, after ``--steps`` steps (default 1e5 = 4000 s,
~250 orbits), the final and the largest relative drift ``|E - E0| / E0`` of:

- the discrete-gradient method at dt;
- RK4 at the same dt (equal step), at the step that spends as many evaluations per unit time
  as the discrete gradient (equal cost, counting one DG Newton pass as one evaluation and its
  predictor as two) and at the step that takes the same wall time (equal wall time);
- scipy's RK45 with its default tolerances and with tight ones (rtol 1e-10, atol 1e-12).

Run it with ``nice .venv/bin/python benchmarks/mmc_energy.py``.
"""

from __future__ import annotations

import argparse
import platform

from biosteer.analysis.mmc_reduced import integrate_reduced


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--dt", type=float, default=0.04, help="s")
    parser.add_argument("--rho0", type=float, default=1.5, help="m")
    parser.add_argument("--gamma0", type=float, default=0.1, help="m/s")
    parser.add_argument("--delta", type=float, default=0.4, help="m/s")
    parser.add_argument("--mu", type=float, default=1.0, help="1/m")
    args = parser.parse_args()
    state = (args.rho0, args.gamma0, args.delta, args.mu)
    horizon = args.steps * args.dt

    dg = integrate_reduced(*state, args.dt, args.steps, "discrete-gradient")
    per_step = dg.evaluations / args.steps
    cost_steps = round(args.steps * per_step / 4.0)  # RK4: 4 evaluations per step
    rk4 = integrate_reduced(*state, args.dt, args.steps, "rk4")
    time_steps = round(args.steps * dg.wall_time / rk4.wall_time)  # RK4 as slow as the DG
    runs = [
        ("discrete gradient", f"dt = {args.dt:g} s", dg),
        ("RK4, equal step", f"dt = {args.dt:g} s", rk4),
        ("RK4, equal cost", f"dt = {horizon / cost_steps:.4g} s",
         integrate_reduced(*state, horizon / cost_steps, cost_steps, "rk4")),
        ("RK4, equal wall time", f"dt = {horizon / time_steps:.4g} s",
         integrate_reduced(*state, horizon / time_steps, time_steps, "rk4")),
        ("RK45, scipy defaults", "rtol 1e-3, atol 1e-6",
         integrate_reduced(*state, args.dt, args.steps, "rk45", rtol=1e-3, atol=1e-6)),
        ("RK45, tight", "rtol 1e-10, atol 1e-12",
         integrate_reduced(*state, args.dt, args.steps, "rk45", rtol=1e-10, atol=1e-12)),
    ]
    print(f"MMC reduced dynamics, rho0 = {args.rho0} m, gamma0 = {args.gamma0} m/s, "
          f"delta = {args.delta} m/s, mu = {args.mu} /m; {args.steps} steps of {args.dt} s "
          f"({horizon:g} s); python {platform.python_version()} on {platform.machine()}")
    print(f"discrete gradient: {dg.iterations.mean():.2f} Newton passes per step on average, "
          f"at most {dg.iterations.max()} (tol 1e-14 on the scaled state)")
    header = f"{'method':<22}{'setting':<24}{'final drift':>13}{'max drift':>13}"
    print(header + f"{'evaluations':>13}{'wall [s]':>10}")
    for name, setting, tr in runs:
        print(f"{name:<22}{setting:<24}{abs(tr.relative_drift[-1]):>13.3e}"
              f"{tr.max_relative_drift:>13.3e}{tr.evaluations:>13d}{tr.wall_time:>10.3f}")


if __name__ == "__main__":
    main()
