"""How far the large engine's agents strayed since its lists were built (see ``LargeTVA``).

``Strays`` owns what every proof of a candidate list measures from: the rebuild positions
``ref`` (float32, about ``centre``), the common ``shift`` they are moved by (the flock's mean
drift, which keeps the strays small), the bound ``dmax`` on every agent's stray from them, the
farthest any agent can have moved since the rebuild (``travel``, which the held rows' promises
are kept in), and the rounding every proof allows for (``slop``). A refresh
(``biosteer.simulate.large_refresh``) moves the rebuild positions on without a new grid: the
grid's positions are then ``grid_shift`` and ``grid_slop`` off the strays' own frame.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from biosteer.neighbours.grid import bounding_box

#: the rebuild positions, kept only to measure how far agents strayed since: float32 (half
#: the memory; the rounding, at most 2^-24 of a coordinate, is added to every allowance)
REF_DTYPE = np.float32


class Strays:
    """The rebuild positions of a ``dim``-dimensional flock and the strays from them.

    ``ref`` (n, dim) float32, empty while there is none (before the first rebuild, and in the
    KD-tree mode); ``centre``, ``shift``, ``drift`` (3,) m, m, m/s; ``dmax``, ``travel`` m;
    ``grid_shift`` (3,) m and ``grid_slop`` m, what the rebuild grid's positions ``g`` are
    off: ``|position_j - g_j - grid_shift - shift| <= dmax + slop() + grid_slop``.
    """

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self.ref: Any = np.empty((0, dim), dtype=REF_DTYPE)
        self.centre = np.zeros(3)
        self.shift = np.zeros(3)
        self.drift = np.zeros(3)
        self.dmax = 0.0
        self.travel = 0.0
        self.grid_shift = np.zeros(3)
        self.grid_slop = 0.0
        self._error = 0.0
        self._scale = 0.0
        self._measured = (-1, 0.0)

    def rebase(self, position: Any, refresh: bool = False) -> None:
        """``position`` (n, dim) become the rebuild positions (those of a new grid): nothing has
        strayed or travelled since. ``refresh``: the grid and the lists stay (a refresh),
        so ``travel`` goes on and the grid is now as far off as the strays were."""
        from biosteer.simulate import large_layout_kernels as lay

        if refresh:
            grid_shift, grid_slop = self.grid_shift + self.shift, self.grid_slop + self.dmax
            grid_slop += self.slop()
            travel = self.travel
        else:
            grid_shift, grid_slop, travel = np.zeros(3), 0.0, 0.0

        self.ref = np.empty((0, self.dim), dtype=REF_DTYPE)  # freed before its successor
        low, high = bounding_box(position)
        self._scale = max(float(high.max()), -float(low.min()))
        # kept relative to the flock's centre, in float32: a coordinate is held to half an
        # ulp, 2^-24 of its size, so |ref + centre - position| <= _error, and every
        # displacement measured from ref is widened by it
        self.centre = np.zeros(3)
        self.centre[:self.dim] = 0.5 * (low + high)
        self.ref = np.empty((position.shape[0], self.dim), dtype=REF_DTYPE)
        lay.centred(position, self.centre, self.ref)
        half = float(np.max(0.5 * (high - low)))
        self._error = math.sqrt(self.dim) * 2.0**-24 * (half + 1e-12 * self._scale)
        self.shift = np.zeros(3)
        self.dmax = 0.0
        self.travel, self.grid_shift, self.grid_slop = travel, grid_shift, grid_slop

    def clear(self) -> None:
        """No rebuild positions (the KD-tree mode, whose lists need no proof)."""
        self.ref = np.empty((0, self.dim), dtype=REF_DTYPE)
        self.shift = np.zeros(3)
        self.dmax = 0.0

    def slop(self) -> float:
        """m: the absolute rounding every proof allows for (see ``tva_controls``)."""
        slop = 1e-12 * (1.0 + self._scale + float(np.abs(self.shift).max()) + self.dmax)
        # own and dmax are measured from the float32 ref: each may be short by _error
        return slop + 2.0 * self._error

    def measured(self, step: int, farthest: float) -> None:
        """The farthest stray of state ``step``, as ``tva_controls`` measured it (m)."""
        self._measured = (step, farthest)

    def advance(self, step: int, vmax: float, dt: float) -> None:
        """State ``step`` moves on by ``dt`` (s), no agent faster than ``vmax`` (m/s): the
        shift follows the mean drift, ``travel`` and ``dmax`` grow by the farthest move
        (``dmax`` stays 0 without rebuild positions to stray from)."""
        # any common shift keeps the bound valid; the mean drift keeps delta_max small
        shift = self.shift + self.drift * dt
        # no agent moves farther than its arc, speed * dt; the position's rounding is added
        move = (vmax * dt * (1.0 + 1e-12)
                + 1e-15 * (1.0 + self._scale + float(np.abs(shift).max()) + self.dmax))
        self.travel += move
        # the farthest stray after the step: the one measured on this state (else the last
        # bound), plus the step's move and the shift's
        at, strayed = self._measured
        far = (strayed if at == step else self.dmax) + move
        far += float(np.linalg.norm(shift - self.shift)) * (1.0 + 1e-12)
        self.dmax = far if self.ref.shape[0] else 0.0
        self.shift = shift
