"""The turning and spin noise of large flocks, drawn on every core, in each engine's slot order.

The exact engine's noise is ``biosteer.laws.keyed_normals``: sample ``j`` of a step is a
function of ``(seed, stream, step, j)`` alone. Here each slot ``s`` draws its agent's samples
``ids[s] w ... ids[s] w + w - 1`` itself (the same SplitMix64 positions, the same ziggurat and
its tables, so the same numbers bit for bit), in one parallel pass that writes the slots in
order: no stream to split between cores, no re-order into slots (which cost the earlier
PCG64 reproduction a pass of random writes, about as much as the draw).

numba is imported on first use, as everywhere in the large engine.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from biosteer.laws.keyed_normals import (
    FI,
    GAMMA,
    INV_R,
    KI,
    MANTISSA,
    MAX_INDEX,
    MIX,
    MIX_SHIFTS,
    TO_UNIT,
    TRY_STRIDE,
    WI,
    R,
    step_key,
)
from biosteer.neighbours.numba_cache import configure_cache
from biosteer.simulate.noise import NOISE_STREAM

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)

__all__ = ["TurningNormals", "keyed_normal", "turning_normals"]

_G = np.uint64(GAMMA)
_STRIDE = np.uint64(TRY_STRIDE)
# SplitMix64's constants are keyed_normals', as numba's uint64 globals
_M1, _M2 = np.uint64(MIX[0]), np.uint64(MIX[1])
_S30, _S27, _S31 = np.uint64(MIX_SHIFTS[0]), np.uint64(MIX_SHIFTS[1]), np.uint64(MIX_SHIFTS[2])
_U1, _U8, _U11 = np.uint64(1), np.uint64(8), np.uint64(11)
_BYTE = np.uint64(0xFF)
_FRAC = np.uint64(MANTISSA)
_TO_UNIT = TO_UNIT


@nb.njit(cache=True, error_model="numpy", inline="always")
def _draw(key, j, t):
    """SplitMix64's output at the position of draw ``t`` of sample ``j``."""
    z = key + (j + t * _STRIDE + _U1) * _G
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _unit(key, j, t):
    # through int64 (the value is below 2^53): x86 has no unsigned 64-bit conversion, and
    # LLVM's sequence for one costs more than the draw
    return np.float64(np.int64(_draw(key, j, t) >> _U11)) * _TO_UNIT


@nb.njit(cache=True, error_model="numpy", inline="always")
def keyed_normal(key, j):
    """Sample ``j``'s standard normal: ``biosteer.laws.keyed_normals.keyed_normals``. The
    first draw (99 % of the samples) inline; the rest out of line, so that the kernels that
    inline this stay small."""
    r = _draw(key, j, np.uint64(0))
    layer = np.intp(r & _BYTE)
    r = r >> _U8
    rabs = (r >> _U1) & _FRAC
    # the sign as a factor of +-1 (exact), not a branch taken half the time at random
    x = np.float64(np.int64(rabs)) * WI[layer] * (1.0 - 2.0 * np.float64(np.int64(r & _U1)))
    if rabs < KI[layer]:
        return x
    return _rejected(key, j)


@nb.njit(cache=True, error_model="numpy")
def _rejected(key, j):
    """``keyed_normal`` of a sample whose first draw fell outside its layer's column."""
    t = np.uint64(0)
    while True:
        r = _draw(key, j, t)
        t += _U1
        layer = np.intp(r & _BYTE)
        r = r >> _U8
        rabs = (r >> _U1) & _FRAC
        sign = 1.0 - 2.0 * np.float64(np.int64(r & _U1))
        x = np.float64(np.int64(rabs)) * WI[layer] * sign
        if rabs < KI[layer]:
            return x
        if layer == 0:
            while True:
                xx = -INV_R * np.log1p(-_unit(key, j, t))
                yy = -np.log1p(-_unit(key, j, t + _U1))
                t += np.uint64(2)
                if yy + yy > xx * xx:
                    return -(R + xx) if sign < 0 else R + xx
        u = _unit(key, j, t)
        t += _U1
        if (FI[layer - 1] - FI[layer]) * u + FI[layer] < np.exp(-0.5 * x * x):
            return x


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _fill(key, ids, out):
    """``out[s, c]`` = sample ``ids[s] w + c`` (``out`` (n, w))."""
    n, w = out.shape
    if w == 1:  # 2D: without the inner loop (as in 3D: unrolled)
        flat = out.reshape(n)
        for s in nb.prange(n):
            flat[s] = keyed_normal(key, np.uint64(ids[s]))
        return
    if w == 2:
        for s in nb.prange(n):
            first = np.uint64(ids[s]) * np.uint64(2)
            out[s, 0] = keyed_normal(key, first)
            out[s, 1] = keyed_normal(key, first + _U1)
        return
    for s in nb.prange(n):
        first = np.uint64(ids[s]) * np.uint64(w)
        for c in range(w):
            out[s, c] = keyed_normal(key, first + np.uint64(c))


class TurningNormals:
    """The standard normals of the turning (or spin) noise of every step.

    ``draw(step)`` returns ``biosteer.laws.keyed_normals.standard_normals(seed, stream, step,
    shape)``, bit for bit, drawn on numba's threads into a buffer that the next draw
    overwrites; ``draw_rows`` draws them straight into an engine's slot order.

    Parameters
    ----------
    seed : int, the run's seed.
    shape : tuple, ``(n, d - 1)``.
    stream : int, the generator stream: ``NOISE_STREAM`` (the turning noise) by default;
        ``biosteer.laws.ism.ISM_NOISE_STREAM`` gives the spin noise of the inertial spin model.
    """

    def __init__(self, seed: int, shape: tuple[int, int],
                 stream: int = NOISE_STREAM) -> None:
        self.seed, self.shape, self.stream = int(seed), (int(shape[0]), int(shape[1])), int(stream)
        if math.prod(self.shape) > MAX_INDEX:
            raise ValueError(f"shape: at most {MAX_INDEX} samples per step, got {self.shape}")
        self._agents = np.arange(self.shape[0], dtype=np.int64)
        self._out = np.empty(self.shape)

    def draw(self, step: int) -> NDArray[np.float64]:
        """The normals of step ``step``, shape ``shape``, in agent order."""
        return self.draw_rows(step, self._agents, self._out)

    def draw_rows(self, step: int, ids: NDArray[np.integer], out: NDArray[np.float64]
                  ) -> NDArray[np.float64]:
        """``out[s] = draw(step)[ids[s]]``: the normals of step ``step`` in an engine's slot
        order (``ids`` its agent indices; ``out`` (len(ids), d - 1), returned)."""
        key = np.uint64(step_key(self.seed, self.stream, step))
        _fill(key, ids, out)
        return out


def turning_normals(seed: int, step: int, shape: tuple[int, int],
                    stream: int = NOISE_STREAM) -> NDArray[np.float64]:
    """``biosteer.laws.keyed_normals.standard_normals(seed, stream, step, shape)`` drawn on
    numba's threads (a fresh array; ``stream`` defaults to ``NOISE_STREAM``)."""
    return TurningNormals(seed, shape, stream).draw(step).copy()
