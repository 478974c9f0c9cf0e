"""Outcomes of TVA Experiments 1-3 over many randomised starts on a test-bed backend.

For each seed the start positions and headings are redrawn (``--set seed=S``) and the run's
final state is classified: communication groups (symmetrised K-NN graph), spatial clusters
(gaps under 1 m), final Theta. Prints, per experiment, the fraction of seeds that end as the
paper reports (Experiment 1: one group with Theta < 0.01; Experiment 2: three groups;
Experiment 3: two or more groups) and the wall time.

    nice .venv/bin/python benchmarks/testbed_seeds.py --seeds 20 [--backend mujoco]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from biosteer.analysis.claims import THETA_ZERO, final_groups
from biosteer.runs import run
from biosteer.scenarios.spec import load_scenario

EXPERIMENTS = {
    "tva-experiment-1": ("one group, Theta < 0.01", lambda g, c, th: g == 1 and th < THETA_ZERO),
    "tva-experiment-2": ("three groups", lambda g, c, th: g == 3),
    "tva-experiment-3": ("two or more groups", lambda g, c, th: g >= 2),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--backend", default="kinematic", choices=("kinematic", "mujoco"))
    args = parser.parse_args()
    for name, (label, ok) in EXPERIMENTS.items():
        start = time.perf_counter()
        rows = []
        for seed in range(args.seeds):
            ds = run(load_scenario(name, [f"seed={seed}"]), backend=args.backend)
            groups, clusters = final_groups(ds)
            theta = float(ds["flock_contrast"].values[-1])
            rows.append((seed, groups, clusters, theta, ds.attrs["first_perturbation"],
                         ds.attrs["contacts_robot"], ds.attrs["contacts_predator"]))
        wall = time.perf_counter() - start
        hits = [ok(g, c, th) for _, g, c, th, *_ in rows]
        n_groups = np.array([r[1] for r in rows])
        n_clusters = np.array([r[2] for r in rows])
        print(f"\n{name} on {args.backend}: {args.seeds} seeds in {wall:.1f} s")
        print(f"  ends as the paper says ({label}): {np.mean(hits):.2f}")
        for k in range(1, 5):
            print(f"  {k} group(s): {np.mean(n_groups == k):.2f}   "
                  f"{k} spatial cluster(s): {np.mean(n_clusters == k):.2f}")
        print(f"  >= 2 groups: {np.mean(n_groups >= 2):.2f}   "
              f">= 2 spatial clusters: {np.mean(n_clusters >= 2):.2f}   "
              f"final Theta < {THETA_ZERO}: {np.mean([r[3] < THETA_ZERO for r in rows]):.2f}")
        print("  seed groups clusters Theta_end attack_s contacts(robot,predator)")
        for seed, g, c, th, attack, cr, cp in rows:
            print(f"  {seed:4d} {g:6d} {c:8d} {th:9.2e} {attack:8.1f} ({cr}, {cp})")


if __name__ == "__main__":
    main()
