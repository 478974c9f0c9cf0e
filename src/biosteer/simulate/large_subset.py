"""Snapshots of a large flock (``LargeTVA.snapshot``): the whole flock's, in agent order, and
a few agents', without unsorting it."""

from __future__ import annotations

from typing import Any

import numpy as np

from biosteer.geometry.state import AgentState
from biosteer.laws.base import Controls
from biosteer.laws.tva import tva_diagnostics
from biosteer.neighbours.numba_cache import kernel_threads


def flock_snapshot(engine: Any, groups: bool) -> tuple[AgentState, Controls]:
    """``engine.snapshot`` (a ``LargeTVA``) of the whole flock, in agent order."""
    from biosteer.simulate import large_kernels as lk

    n, k, ids, dg = engine.n, engine.k, engine.ids, engine._diag
    position = np.empty_like(engine.position)
    frame = np.empty((n, engine.dim, engine.dim))
    speed = np.empty(n)
    curvature = np.empty_like(engine.curvature)
    used = np.empty((n, engine.params.k_max + 1), dtype=np.int64)
    theta = np.empty(n)
    fallback = np.empty(n, dtype=np.bool_)
    defined = np.empty(n, dtype=np.bool_)
    with kernel_threads(n):
        lk.scatter_snapshot(ids, engine.position, engine.frame, engine.kernel_speed,
                            engine.curvature, dg["chosen"], dg["extra"], dg["theta"],
                            dg["fallback"], dg["defined"], position, frame, speed, curvature,
                            used, theta, fallback, defined)
    # the flock's contrast as the step summed it (exact: see ``large_sums``)
    diagnostics = tva_diagnostics(used, fallback, defined, theta,
                                  float(dg["summary"]["flock_contrast"]), k)
    if groups:
        engine._add_groups(diagnostics, None)
    return AgentState(position, frame, speed, engine.time), Controls(curvature, diagnostics)


def subset_snapshot(engine: Any, groups: bool, agents: Any) -> tuple[AgentState, Controls]:
    """``engine.snapshot`` (a ``LargeTVA``) of the agents ``agents`` (checked, increasing)
    only: the flock is not unsorted."""
    k, ids, dg = engine.k, engine.ids, engine._diag
    slots = engine.slot_of()[agents]
    kept = dg["agents"]
    if kept is None:
        rows: Any = slots
    elif np.array_equal(kept, agents) and not groups:
        rows = np.arange(agents.size)
    else:
        raise RuntimeError("snapshot: compute_controls kept other agents (or groups "
                           "were asked of a partial keep)")
    used = np.full((agents.size, engine.params.k_max + 1), -1, dtype=np.int64)
    used[:, :k] = ids[dg["chosen"][rows]]
    extra = dg["extra"][rows]
    used[extra >= 0, k] = ids[extra[extra >= 0]]
    diagnostics = tva_diagnostics(used, dg["fallback"][rows], dg["defined"][rows],
                                  dg["theta"][rows], float(dg["summary"]["flock_contrast"]), k)
    if groups:
        engine._add_groups(diagnostics, agents)
    state = AgentState(engine.position[slots], engine.frames(slots), engine.speed[slots],
                       engine.time)
    return state, Controls(engine.curvature[slots], diagnostics)
