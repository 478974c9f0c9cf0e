"""The state of a large TVA flock and its fused step (see ``biosteer.simulate.large``).

``LargeTVA`` keeps positions, frames and speeds in cell order, with the candidate lists that
give every agent its exact K nearest neighbours, and steps them with the numba kernels of
``biosteer.simulate.large_kernels``.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from biosteer.geometry.state import AgentState
from biosteer.laws.base import Controls, Diagnostic
from biosteer.laws.keyed_normals import step_key
from biosteer.laws.tva import TVAParams, group_diagnostics
from biosteer.neighbours.grid import CELL_SCALE, Grid, adaptive_grid
from biosteer.neighbours.knn import check_k
from biosteer.neighbours.numba_cache import kernel_threads
from biosteer.simulate.large_lists import CandidateLists
from biosteer.simulate.large_refresh import Refresh
from biosteer.simulate.large_strays import Strays
from biosteer.simulate.large_tree import SearchChoice, TreeSearch, grid_row_ns, nearest_slots
from biosteer.simulate.noise import NOISE_STREAM
from biosteer.simulate.speed import ConstantSpeed, SpeedFn, as_speed_fn

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: steps between attempts to leave the KD-tree mode of a crowded flock
KD_RETRY = 16
#: the lists are rebuilt (or refreshed) when one step rescues n / REBUILD_STEP rows, or the
#: rescues since the last rebuild or refresh reach n / REBUILD_TOTAL (see ``_compute_controls``)
REBUILD_STEP = 256
REBUILD_TOTAL = 8
#: cell side over the mean m-th distance of a dense grid in 3D: larger cells make the list
#: rebuilds of clustered flocks cheaper (10^6 agents, 20 clusters, same run: 455 -> 359 CPU
#: ns per agent-step; uniform flocks unchanged; 2D gains nothing, keeps ``CELL_SCALE``).
#: Sparse grids (tight clusters far apart) keep ``CELL_SCALE``.
CELL_SCALE_3D = 1.0


class LargeTVA:
    """The state of a large TVA flock and its step (kept in cell order internally).

    Neighbours come from candidate lists (Verlet lists): at a rebuild every agent gets its ``m``
    nearest (``m = 2K + 4`` in 2D, ``3K + 1`` in 3D) and the distance ``bound_i`` of the m-th, and
    the state is re-sorted into the cells of the grid. Each step re-ranks the lists by the new
    distances; a list is trusted only while its (K+1)-th distance is below ``bound_i - delta_i -
    delta_max``, where ``delta_j`` is how far agent j strayed from its rebuild position moved with
    the flock's mean drift: then no outsider can be nearer (the rebuild positions are kept in
    float32 about the flock's centre and the bounds rounded down to float32; the rounding is
    added to every allowance). A row that cannot be proven is searched
    exactly on the rebuild grid (a rescue); the lists are rebuilt when one step needs rescues for
    1/256 of the rows or the rescues since the last rebuild reach n/8 (or, in flocks the grid
    does not suit, only the rows that ran out are searched again: a refresh, see
    ``biosteer.simulate.large_refresh``). Clustered flocks use a sparse
    grid (see ``biosteer.neighbours.grid``); a flock too crowded even for it uses the KD-tree.
    The lists are held as int16 offsets from the row's slot, with the few rows that do not
    fit kept whole (``store``, see ``biosteer.simulate.large_lists``).

    Parameters
    ----------
    initial : AgentState, 2D or 3D.
    params : TVAParams (``k_schedule`` honoured).
    dt : float, s, control period.
    speed : None (keep ``initial.speed``) or anything ``simulate`` accepts, m/s.
    list_size : int, optional, candidates per agent ``m`` (>= K + 1).
    cell_scale : float, grid cell side over the mean m-th neighbour distance (default
        ``CELL_SCALE`` in 2D, ``CELL_SCALE_3D`` in 3D).
    noise : float, rad^2/s, rotational diffusion ``D_r`` of the turning noise, drawn as
        ``biosteer.simulate.noise.with_turning_noise`` draws it (keyed on ``seed`` and the
        step ``round(t / dt)``; the same numbers, see ``biosteer.simulate.large_noise``).
    seed : int, the run's seed (for the noise).
    list_search : ``"auto"`` (measured), ``"grid"`` or ``"tree"``: what searches the lists at
        a rebuild (see ``biosteer.simulate.large_tree``; the lists are the same).
    own : bool, take over ``initial``'s arrays (float64, contiguous) instead of copying them:
        they are then overwritten, and a huge flock is not held twice (in 3D the frames are
        not: they are held as quaternions).

    State (slot order): ``position`` (n, d); ``frame`` what is kept of the frames, (n, 1, 2)
    in 2D (the tangent; the normal is (-x1, x0)) or (n, 1, 4) in 3D (the unit quaternion,
    see ``biosteer.simulate.large_frame_kernels``: 32 B per agent instead of 72; the rows
    agree with ``simulate``'s to round-off, no longer bit for bit); ``frames`` gives whole
    frames; ``speed`` (n,). With noise, ``turning_rates``: what the last ``compute_controls``
    added (the slots' agents' keyed normals, drawn in the kernel, times ``turning_sigma``)."""

    def __init__(self, initial: AgentState, params: TVAParams, dt: float, speed: object = None,
                 *, list_size: int | None = None, cell_scale: float | None = None,
                 noise: float = 0.0, seed: int = 0, own: bool = False,
                 list_search: str = "auto") -> None:
        if not dt > 0:
            raise ValueError(f"dt: must be > 0, got {dt}")
        if not noise >= 0:
            raise ValueError(f"noise.rotational_diffusion: must be >= 0 rad^2/s, got {noise!r}")
        n = initial.n
        check_k(params.k_max, n, "k_schedule" if params.k_max != params.k else "k")
        if list_size is not None and list_size < params.k_max + 1:
            raise ValueError(f"list_size: must be >= K + 1 = {params.k_max + 1}, got {list_size}")
        if cell_scale is None:
            cell_scale = CELL_SCALE if initial.dim == 2 else CELL_SCALE_3D
        self.params, self.dt, self.cell_scale = params, float(dt), float(cell_scale)
        self.list_size, self._search = list_size, SearchChoice(list_search)
        self.n, self.dim = n, initial.dim
        self._speed_fn: SpeedFn | None = None if speed is None else as_speed_fn(speed, n, dt)
        self._vmax: tuple[int, float] | None = None  # (step, the fastest speed then)
        self.t0, self.steps_done = float(initial.time), 0
        def take(values: Any) -> FloatArray:
            array = np.ascontiguousarray(values, dtype=np.float64)
            return array if own and array is values else array.copy()

        self.position = take(initial.position)
        # 2D keeps the tangent: the step turns the normal into exactly (-x1, x0) of the turned
        # tangent, so it is rebuilt bit for bit (16 B per agent less). Taken over (``own``),
        # the caller's (n, 2, 2) array is used as it is, and its normal row goes stale.
        if self.dim == 3:
            from biosteer.simulate.large_frame_kernels import quaternions

            self.frame = quaternions(initial.frame)
        elif not own:
            self.frame = np.array(initial.frame[:, :1], dtype=np.float64, order="C")
        else:
            self.frame = take(initial.frame)
        self.ids: IntArray = np.arange(n, dtype=np.int32 if n < 2**31 else np.int64)
        self._speed = take(initial.speed)
        self._speed = self._speed_at(self.time)
        if isinstance(self._speed_fn, ConstantSpeed):
            # constant speeds are re-sorted with the state: no call and no gather a step
            # (a million agents: 11 ms a step)
            self._speed_fn = None
        if self._speed_fn is None and n > 1 and np.all(self._speed == self._speed[0]):
            # one speed for all: held once, (1,), as the kernels read it (8 B per agent less,
            # and no neighbour's speed to fetch)
            self._speed = self._speed[:1].copy()
        self.curvature = np.zeros((n, self.dim - 1))
        # after a re-sort the cells hold consecutive slots: an empty cell_items says so
        self._consecutive: Any = np.empty(0, dtype=self.ids.dtype)
        self.k = params.k_at(self.time)
        self.store = CandidateLists()
        self.bound, self.tier = np.empty((0, 2), dtype=np.float32), 1
        self.expire = np.empty(0, dtype=np.float32)
        self.strays = Strays(self.dim)
        self._grid: Grid | None = None
        self._kd_tree = False  # the KD-tree mode (crowded flocks), not large_tree's rebuilds
        self._rebuild_due, self._rescued, self.rebuilds = True, 0.0, 0
        self._stale, self._refresh = False, Refresh()  # lists ran out: refresh or rebuild
        self._diag: dict[str, Any] = {}
        self.noise, self.seed = float(noise), int(seed)
        self.turning_sigma = math.sqrt(2.0 * self.noise / self.dt)
        self._normals: Any = None
        self._noise_step = 0  # the step whose noise the last compute_controls added
        self._slot_of: IntArray | None = None  # the inverse of ids, until the next re-sort
        self.turning_normals = np.empty((0, self.dim - 1))  # see draw_turning_normals

    @property
    def time(self) -> float:
        """Time of the current state, s (``t0 + steps_done * dt``, as ``simulate`` counts)."""
        return self.t0 + self.steps_done * self.dt

    @property
    def speed(self) -> FloatArray:
        """(n,) float, m/s, slot order (a read-only broadcast of one value when all agents
        share it)."""
        if self._speed.shape[0] == self.n:
            return self._speed
        common: FloatArray = np.broadcast_to(self._speed, (self.n,))
        return common

    @property
    def kernel_speed(self) -> FloatArray:
        """(n,) float, m/s, slot order, or (1,) when all agents share one speed: as the
        kernels read it (for engines built on this one, e.g. ``LargeISM``)."""
        return self._speed

    @property
    def chosen(self) -> IntArray:
        """(n, K) int: the K nearest slots of every slot, by (distance, id), from the last
        ``compute_controls(keep=True)`` of the whole flock."""
        if not self._diag or self._diag["agents"] is not None:
            raise RuntimeError("chosen: call compute_controls(keep=True) on the whole flock")
        chosen: IntArray = self._diag["chosen"]
        return chosen

    def draw_turning_normals(self, step: int, slots: Any = None) -> FloatArray:
        """The turning noise's standard normals of step ``step`` in slot order: every slot's
        into ``turning_normals``, or ``slots``' rows (a fresh array). With noise only;
        ``compute_controls`` draws each slot's itself."""
        from biosteer.simulate.large_noise import TurningNormals

        if self._normals is None:
            self._normals = TurningNormals(self.seed, (self.n, self.dim - 1))
            self.turning_normals = np.empty((self.n, self.dim - 1))
        ids = self.ids if slots is None else np.atleast_1d(self.ids[slots])
        out = self.turning_normals if slots is None else np.empty((len(ids), self.dim - 1))
        with kernel_threads(len(ids)):
            return self._normals.draw_rows(step, ids, out)

    def turning_rates(self, slots: Any = None) -> FloatArray | None:
        """(n, d - 1) (or ``slots``' rows) rad/s: the turning noise the last
        ``compute_controls`` added to the curvature, ``sigma`` times the step's normals;
        None without turning noise."""
        if self.noise <= 0:
            return None
        return self.turning_sigma * self.draw_turning_normals(self._noise_step, slots)

    def frames(self, slots: Any = None) -> FloatArray:
        """(n, d, d) float, rows x, y[, z], of every slot (or of ``slots``): in 2D the
        normal is made from the kept tangent, ``(-x1, x0)``; in 3D the rows from the
        quaternion."""
        from biosteer.simulate.large_frame_kernels import whole_frames

        return whole_frames(self.frame, self.dim, slots)

    def _speed_at(self, t: float) -> FloatArray:
        if self._speed_fn is None:
            return self._speed
        return np.ascontiguousarray(np.asarray(self._speed_fn(t), dtype=float)[self.ids])

    def _width(self, k: int) -> int:
        default = 2 * k + 4 if self.dim == 2 else 3 * k + 1  # measured on 10^6 agents
        m = self.list_size if self.list_size is not None else default
        return int(min(max(m, k + 1), self.n - 1))

    def _tier(self, k: int, m: int) -> int:
        """Entries re-ranked every step: halfway between K + 1 and m (the rest of the list
        is read only when these cannot be proven)."""
        kq = min(k + 1, self.n - 1)
        return int(min(m, max(kq, (m + k + 1) // 2)))

    def _resort(self, order: IntArray) -> None:
        """Permute the state so that slot ``s`` holds what slot ``order[s]`` held (in place:
        a re-sort must not double the memory of a million-agent flock). The old bounds,
        rebuild positions and promises lend their memory as scratch (not ``order``'s)."""
        from biosteer.simulate import large_layout_kernels as lay

        n, self._slot_of = self.n, None
        spares = [a for a in (self.bound, self.expire, self.strays.ref)
                  if not np.may_share_memory(a, order)]
        lay.resort((self.position, self.frame.reshape(n, -1), self._speed.reshape(-1, 1),
                    self.ids.reshape(n, 1), self.store.lists), order, spares,
                   self.store.renumber(order))

    def _rebuild(self, k: int) -> None:
        """New candidate lists on a grid of the current positions (or the KD-tree mode)."""
        from biosteer.neighbours import grid_kernels as gk
        from biosteer.simulate import large_kernels as lk

        n, m = self.n, self._width(k)
        store, began = self.store, time.perf_counter()
        self._refresh.forget()
        same = store.fits(n, m)
        # the cell size follows the lists' radius (a sample is enough, and allocates little)
        estimate = None
        outer = self.bound[::64, 1] if same else self.bound[:0, 1]
        outer = outer[np.isfinite(outer)]
        if outer.size:
            estimate = float(outer.mean())
        self._grid = None
        # the old bounds and promises lend the binning their memory: 8 B per agent at the peak
        grid = adaptive_grid(self.position, m, estimate, cell_scale=self.cell_scale,
                             sparse_scale=min(self.cell_scale, CELL_SCALE),
                             spare=(self.bound.reshape(-1).view(np.int32)[:n],
                                    self.expire.view(np.int32)))
        self._kd_tree = grid.crowded
        if grid.crowded:
            self._grid = grid
            store.clear()
            self._rebuild_due = self._stale = False
            return
        self._resort(grid.cell_items)
        # after the re-sort the cells hold consecutive slots: keep the grid without its items
        grid = replace(grid, cell_items=self._consecutive)
        self._grid = grid
        if not same:
            store.allocate(n, m)
        self.bound = np.empty((0, 2), dtype=np.float32)  # freed before its successor
        self.bound = np.empty((n, 2), dtype=np.float32)
        self.tier, spec = self._tier(k, m), grid.spec
        # the promises are rebuilt below: their memory marks each row's seed (see build_lists)
        self.expire = self.expire if self.expire.shape[0] == n else np.empty(n, np.float32)
        tree = m < n - 1 and self._search.tree_next(
            grid.sparse, lambda: grid_row_ns(grid, self.position, self.ids, m))
        started = time.perf_counter()  # the rebuild's search, not the sample's
        search = TreeSearch(self.position, self.ids) if tree else None
        while True:
            if search is not None:
                marked = search.store(store, self.tier, self.bound, gk.n_chunks(n), same)
            else:
                stamp = self.expire.view(np.int32) if n < 2**31 else np.empty(0, np.int32)
                stamp.fill(-1)
                marked = lk.build_lists(
                    self.position, self.ids, grid.cell_start, grid.cell_items, grid.cell_key,
                    grid.table, spec.origin, spec.dims, spec.inv_h, spec.margin, same,
                    store.lists, store.spill, store.spilled, store.rel, store.span, self.tier,
                    self.bound, stamp, gk.n_chunks(n))
            # the rows whose offsets do not fit are kept whole; too many: slots, cold
            if store.store_marked(int(marked), self.position, self.ids, grid,
                                  search and search.slots):
                break
            same = False
        self._search.measured(tree, (time.perf_counter() - started) / n * 1e9)
        self.strays.rebase(self.position)
        self.expire.fill(0.0)
        self._rebuild_due = self._stale = False
        self._rescued = 0.0
        self.rebuilds += 1
        self._refresh.rebuilt(time.perf_counter() - began, search)

    def _kd_tree_lists(self, k: int) -> None:
        """Lists of the K + 1 nearest from the reference KD-tree search (crowded flocks)."""
        self.store.hold_slots(nearest_slots(self.position, self.ids, min(k + 1, self.n - 1)))
        self.tier = self.store.lists.shape[1]
        self.bound = np.full((self.n, 2), np.inf, dtype=np.float32)
        self.expire = np.empty(0, dtype=np.float32)
        self.strays.clear()

    def compute_controls(self, keep: bool = False, agents: IntArray | None = None
                         ) -> dict[str, float]:
        """Neighbours and TVA controls of the current state (sets ``curvature``).

        Returns the step's flock summaries: ``flock_contrast``, ``polarization``,
        ``fallbacks`` and ``unproven`` (rows searched on the grid) counts. With ``keep`` the
        per-agent diagnostics are kept for ``snapshot``; with ``agents`` (m,) (increasing
        indices) too, only those agents' (``snapshot(groups=False, agents=agents)`` then).
        """
        with kernel_threads(self.n):
            started = time.perf_counter()
            out = self._compute_controls(keep, agents)
            self._refresh.stepped(time.perf_counter() - started)
            return out

    def _compute_controls(self, keep: bool, agents: IntArray | None = None
                          ) -> dict[str, float]:
        from biosteer.neighbours import grid_kernels as gk
        from biosteer.simulate import large_kernels as lk
        from biosteer.simulate import large_sums as ls

        n, d = self.n, self.dim
        k = self.params.k_at(self.time)
        check_k(k, n)
        if k != self.k:
            self.k = k
            self._rebuild_due = True
        # a crowded flock (KD-tree mode) tries the grid again every KD_RETRY steps
        if self._rebuild_due or (self._kd_tree and self.steps_done % KD_RETRY == 0):
            self._rebuild(k)
        elif self._stale:
            if self._refresh.run(self.position, self.ids, self.store, self.bound, self.expire,
                                 self.strays, self.tier, min(k + 1, n - 1), gk.n_chunks(n)):
                self._stale, self._rescued = False, 0.0
            else:
                self._rebuild(k)
        if self._kd_tree:
            self._kd_tree_lists(k)
        grid = self._grid
        assert grid is not None
        size = n if keep else 0
        rows = np.empty(0, dtype=self.ids.dtype)
        if keep and agents is not None:
            agents = self._check_agents(agents)
            size = agents.size
            rows = np.full(n, -1, dtype=self.ids.dtype)
            rows[self.slot_of()[agents]] = np.arange(size, dtype=self.ids.dtype)
        theta = np.empty(size)
        fallback = np.empty(size, dtype=np.bool_)
        defined = np.empty(size, dtype=np.bool_)
        extra = np.empty(size, dtype=self.ids.dtype)
        chosen = np.empty((size, k), dtype=self.ids.dtype)
        strays = self.strays
        slop = strays.slop()
        noise_key = np.uint64(0)
        if self.noise > 0:
            self._noise_step = round(self.time / self.dt)
            noise_key = np.uint64(step_key(self.seed, NOISE_STREAM, self._noise_step))
        spec = grid.spec
        chunks = lk.tva_controls(
            self.position, self.frame, self._speed, self.ids, self.store.lists,
            self.store.spill, self.store.spilled, self.store.rel, self.tier, self.bound,
            strays.ref, strays.centre, strays.shift, strays.dmax, slop,
            strays.grid_shift + strays.shift, strays.grid_slop, self.expire, strays.travel,
            k, float(self.params.mu), float(self.params.fallback_tol), grid.cell_start,
            grid.cell_items, grid.cell_key, grid.table, spec.origin, spec.dims, spec.inv_h,
            spec.margin, self.curvature, keep, rows, chosen, theta, fallback, defined, extra,
            noise_key, self.turning_sigma, ls.exact_grid(min(k + 1, n - 1), self._top_speed()),
            ls.exact_sums(n), gk.n_chunks(n))
        sums = chunks.sum(axis=0)  # and the farthest stray, measured on this state
        strays.measured(self.steps_done, float(chunks[:, lk.STRAYED].max()))
        contrast, tangents, velocity = ls.flock_sums(chunks, d, self._speed)
        # rescues are the visible part of lists running out: rebuild at n/256 in one step or
        # n/8 since the last rebuild (measured against n/32, n/2 and n/1024, n/32 on 10^6
        # agents, 2D/3D, uniform/clusters, 200 steps: see the commit that set them)
        self._rescued += float(sums[1])
        if sums[1] * REBUILD_STEP > n or self._rescued * REBUILD_TOTAL > n:
            self._stale = True
        strays.drift[:d] = velocity / n
        summary = {
            "flock_contrast": contrast,
            "polarization": float(np.linalg.norm(tangents / n)),
            "fallbacks": float(sums[2]),
            "unproven": float(sums[1]),
        }
        if keep:
            self._diag = {"chosen": chosen, "theta": theta, "fallback": fallback,
                          "defined": defined, "extra": extra, "summary": summary,
                          "agents": agents}
        return summary

    def _top_speed(self) -> float:
        """The law's terms' bound: the fastest speed, or 1 (one speed for all: a common
        factor the kernel leaves out of its sums)."""
        return 1.0 if self._speed.shape[0] != self.n else self._fastest()

    def _fastest(self) -> float:
        """The fastest agent's speed now, m/s (taken again when a speed function moves it)."""
        if self._vmax is None or (self._speed_fn is not None and self._vmax[0] != self.steps_done):
            self._vmax = (self.steps_done, float(self._speed.max()))
        return self._vmax[1]

    def advance(self) -> None:
        """Apply the current controls over one step of ``dt`` (exact step, in place)."""
        with kernel_threads(self.n):
            self._advance()

    def _advance(self) -> None:
        from biosteer.neighbours import grid_kernels as gk
        from biosteer.simulate import large_step_kernels as sk

        self.strays.advance(self.steps_done, self._fastest(), self.dt)
        sk.exact_step_inplace(self.position, self.frame, self._speed, self.curvature, self.dt,
                              gk.n_chunks(self.n))
        self.steps_done += 1
        self._speed = self._speed_at(self.time)

    def step(self) -> dict[str, float]:
        """``compute_controls`` then ``advance``; returns the summaries of the old state."""
        summary = self.compute_controls()
        self.advance()
        return summary

    def snapshot(self, groups: bool = True, agents: IntArray | None = None
                 ) -> tuple[AgentState, Controls]:
        """The current state and controls in agent order, with ``tva_step_controls``'s
        diagnostics (needs ``compute_controls(keep=True)`` on this state first).

        ``agents`` (m,) int, optional: only these agents (increasing indices); the groups
        are still those of the whole flock.
        """
        if not self._diag:
            raise RuntimeError("snapshot: call compute_controls(keep=True) first")
        from biosteer.simulate import large_subset as sub

        if agents is not None:
            return sub.subset_snapshot(self, groups, self._check_agents(agents))
        if self._diag["agents"] is not None:
            raise RuntimeError("snapshot: compute_controls kept only some agents")
        return sub.flock_snapshot(self, groups)

    def _add_groups(self, diagnostics: dict[str, Diagnostic], agents: IntArray | None) -> None:
        from biosteer.neighbours import grid_kernels as gk
        from biosteer.neighbours import groups_kernels as gr

        dg, group = self._diag, np.empty(self.n, dtype=np.int64)
        with kernel_threads(self.n):  # a block of slots on each thread
            count = gr.label_groups(dg["chosen"], dg["extra"], self.ids, group, gk.n_threads())
        diagnostics.update(group_diagnostics(group if agents is None else group[agents], count))

    def _check_agents(self, agents: Any) -> IntArray:
        chosen = np.asarray(agents, dtype=np.int64)
        inside = chosen.size == 0 or (chosen[0] >= 0 and chosen[-1] < self.n)
        if chosen.ndim != 1 or np.any(np.diff(chosen) <= 0) or not inside:
            raise ValueError(f"agents: expected increasing indices in [0, {self.n})")
        return chosen

    def slot_of(self) -> IntArray:
        """(n,) the slot of every agent: the inverse of ``ids`` (kept until a re-sort)."""
        if self._slot_of is None:
            self._slot_of = np.empty(self.n, dtype=self.ids.dtype)
            self._slot_of[self.ids] = np.arange(self.n, dtype=self.ids.dtype)
        return self._slot_of
