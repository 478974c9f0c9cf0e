"""The inertial spin model on a large flock: ``LargeTVA``'s exact neighbours, the ISM's law.

``LargeISM`` holds a ``LargeTVA`` (by composition) for what the two laws share: the state in
cell order, the candidate lists that give every agent its exact K nearest (ties by index),
the rebuilds and the exact zero-order-hold step. Each step asks it for the K nearest
(``compute_controls(keep=True)``; the TVA curvature it computes on the way is overwritten),
then ``biosteer.simulate.large_ism_kernels.ism_controls`` steps the spin and writes the ISM's
curvature in its place. The spin is law state: it is kept in slot order and re-permuted when
the engine re-sorts its agents. Results agree with
``simulate(make_ism(params), ...)`` to round-off; the spin noise (``temperature > 0``) is the
exact engine's, drawn as ``biosteer.simulate.large_noise.TurningNormals`` draws the turning
noise, on the stream ``ISM_NOISE_STREAM``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from biosteer.geometry.state import AgentState
from biosteer.laws.base import Controls
from biosteer.laws.ism import ISM_NOISE_STREAM, ISMParams, _phi, _psi, ism_diagnostics
from biosteer.laws.tva import TVAParams
from biosteer.neighbours.numba_cache import kernel_threads
from biosteer.simulate.large_engine import LargeTVA

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class LargeISM:
    """A large ISM flock and its step (the state kept in cell order by ``LargeTVA``).

    Parameters
    ----------
    initial : AgentState, 2D or 3D (spin starts at zero, as ``InertialSpinLaw.init``).
    params : ISMParams.
    dt : float, s, control period (the spin is integrated exactly over it).
    speed : None (keep ``initial.speed``) or anything ``simulate`` accepts, m/s.
    list_size, cell_scale, own : see ``LargeTVA``.
    noise : float, rad^2/s, turning noise on top of the law (``with_turning_noise``).
    seed : int, the run's seed (for the turning noise; the spin noise uses ``params.seed``).
    """

    def __init__(self, initial: AgentState, params: ISMParams, dt: float, speed: object = None,
                 *, list_size: int | None = None, cell_scale: float | None = None,
                 noise: float = 0.0, seed: int = 0, own: bool = False) -> None:
        params.check_run(initial.n, 0.0)
        self.params = params
        self.tva = LargeTVA(initial, TVAParams(k=params.k, mu=1.0), dt, speed,
                            list_size=list_size, cell_scale=cell_scale, noise=noise,
                            seed=seed, own=own)
        n, d = self.tva.n, self.tva.dim
        self.spin = np.zeros((n, d - 1))
        self._held = np.zeros((n, d - 1))
        self._theta = np.zeros(n)
        self._ids = self.tva.ids.copy()
        x = np.asarray(params.friction / params.inertia * self.tva.dt, dtype=float)
        self._decay = float(np.exp(-x))
        self._phi, self._psi = float(_phi(x)), float(_psi(x))
        self._kick = math.sqrt(2 * params.friction * params.temperature * self.tva.dt)
        self._kicks: Any = None
        self._slot_kicks = np.empty((0, d - 1))
        self._kept = False
        self._summary: dict[str, float] = {}

    # the state, read through the TVA engine (slot order)
    @property
    def n(self) -> int:
        """Number of agents."""
        return self.tva.n

    @property
    def dim(self) -> int:
        """2 or 3."""
        return self.tva.dim

    @property
    def dt(self) -> float:
        """Control period, s."""
        return self.tva.dt

    @property
    def t0(self) -> float:
        """Start time, s."""
        return self.tva.t0

    @property
    def time(self) -> float:
        """Time of the current state, s."""
        return self.tva.time

    @property
    def ids(self) -> Any:
        """(n,) int: the agent index of each slot."""
        return self.tva.ids

    @property
    def position(self) -> FloatArray:
        """(n, d) float, m, slot order."""
        return self.tva.position

    @property
    def frame(self) -> FloatArray:
        """The kept frames in slot order (see ``LargeTVA.frame``: (n, 1, 2), the tangent,
        in 2D; (n, 1, 4), the quaternion, in 3D); ``frames()`` gives whole frames."""
        return self.tva.frame

    def frames(self, slots: Any = None) -> FloatArray:
        """(n, d, d) float, rows x, y[, z], slot order (see ``LargeTVA.frames``)."""
        return self.tva.frames(slots)

    @property
    def speed(self) -> FloatArray:
        """(n,) float, m/s, slot order."""
        return self.tva.speed

    @property
    def curvature(self) -> FloatArray:
        """(n, d - 1) float, 1/m, slot order: the controls ``advance`` applies."""
        return self.tva.curvature

    def _follow_resort(self) -> None:
        """Re-permute the spin after the TVA engine re-sorted its agents."""
        ids = self.tva.ids
        if np.array_equal(ids, self._ids):
            return
        by_agent = np.empty_like(self.spin)
        by_agent[self._ids] = self.spin
        self.spin = np.ascontiguousarray(by_agent[ids])
        self._ids = ids.copy()

    def compute_controls(self, keep: bool = False, agents: IntArray | None = None
                         ) -> dict[str, float]:
        """The K nearest, the spin step and the ISM's curvature of the current state.

        Returns the step's summaries ``flock_contrast``, ``polarization`` and ``unproven``.
        ``keep`` and ``agents``: see ``LargeTVA.compute_controls`` (the diagnostics are kept
        every step; ``agents`` only restricts ``snapshot``).
        """
        from biosteer.neighbours import grid_kernels as gk
        from biosteer.simulate import large_ism_kernels as ik
        from biosteer.simulate import large_sums as ls

        tva, p = self.tva, self.params
        inner = tva.compute_controls(keep=True)
        self._follow_resort()
        n, d = self.n, self.dim
        kicks = np.empty((0, d - 1))
        if p.temperature > 0:
            if self._kicks is None:
                from biosteer.simulate.large_noise import TurningNormals

                self._kicks = TurningNormals(p.seed, (n, d - 1), ISM_NOISE_STREAM)
                self._slot_kicks = np.empty((n, d - 1))
            kicks = self._slot_kicks
            with kernel_threads(n):
                self._kicks.draw_rows(round(self.time / self.dt), tva.ids, kicks)
        turning = np.empty((0, d - 1))
        if tva.noise > 0:  # the turning noise's normals of the step tva added
            turning = tva.draw_turning_normals(round(self.time / self.dt))
        with kernel_threads(n):
            contrast = ik.ism_controls(
                tva.frame, tva.kernel_speed, tva.chosen, self.spin, kicks, self._kick,
                float(p.coupling), self._decay, self._phi, self._psi, self.dt,
                float(p.inertia), turning, tva.turning_sigma, tva.curvature, self._held,
                self._theta, ls.exact_sums(n), gk.n_chunks(n)).sum(axis=0)
        self._summary = {"flock_contrast": float(contrast[0] + contrast[1]),
                         "polarization": inner["polarization"],
                         "unproven": inner["unproven"]}
        self._kept = True
        return self._summary

    def advance(self) -> None:
        """Apply the current controls over one step of ``dt`` (exact step, in place)."""
        self._kept = False
        self.tva.advance()

    def step(self) -> dict[str, float]:
        """``compute_controls`` then ``advance``; returns the summaries of the old state."""
        summary = self.compute_controls()
        self.advance()
        return summary

    def snapshot(self, groups: bool = False, agents: IntArray | None = None
                 ) -> tuple[AgentState, Controls]:
        """The current state and controls in agent order with the ISM's diagnostics
        (``spin``, ``neighbours``, ``contrast``, ``flock_contrast``; no groups, as the exact
        engine's ISM). Needs ``compute_controls`` on this state first.

        ``agents`` (m,) int, optional: only these agents (increasing indices).
        """
        if not self._kept:
            raise RuntimeError("snapshot: call compute_controls first")
        if agents is None:
            state, curvature, neighbours, spin, theta = self._scatter()
        else:
            state, tva_controls = self.tva.snapshot(groups=False, agents=agents)
            curvature = tva_controls.curvature
            used: Any = tva_controls.diagnostics["neighbours"].values
            neighbours = used[:, :self.params.k].astype(np.int64)
            slot_of = np.empty(self.n, dtype=np.int64)
            slot_of[self.tva.ids] = np.arange(self.n)
            slots = slot_of[np.asarray(agents, dtype=np.int64)]
            spin, theta = self._held[slots], self._theta[slots]
        diagnostics = ism_diagnostics(spin, neighbours, theta, self._summary["flock_contrast"])
        return state, Controls(curvature, diagnostics)

    def _scatter(self) -> tuple[AgentState, FloatArray, Any, FloatArray, FloatArray]:
        """The whole flock in agent order, in one parallel pass (a snapshot a step is a
        third of a propagation run otherwise)."""
        from biosteer.simulate import large_ism_kernels as ik

        tva, n = self.tva, self.n
        position = np.empty_like(tva.position)
        frame = np.empty((n, self.dim, self.dim))
        speed = np.empty(n)
        curvature = np.empty_like(tva.curvature)
        neighbours = np.empty((n, self.params.k), dtype=np.int64)
        spin = np.empty_like(self._held)
        theta = np.empty(n)
        with kernel_threads(n):
            ik.scatter_ism(tva.ids, tva.position, tva.frame, tva.kernel_speed, tva.curvature,
                           tva.chosen, self._held, self._theta, position, frame,
                           speed, curvature, neighbours, spin, theta)
        return AgentState(position, frame, speed, self.time), curvature, neighbours, spin, theta

