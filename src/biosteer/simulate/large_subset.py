"""A few agents' snapshot of a large flock, without unsorting it (``LargeTVA.snapshot``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from biosteer.geometry.state import AgentState
from biosteer.laws.base import Controls
from biosteer.laws.tva import tva_diagnostics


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
