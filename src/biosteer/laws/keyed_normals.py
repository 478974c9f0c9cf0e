"""Standard normals keyed on ``(seed, stream, step, index)``: the noise of every law and engine.

Sample ``j`` of step ``k`` on stream ``s`` of a run seeded ``seed`` is a function of those four
numbers alone (counter-based, as Philox and Threefry are: Salmon et al., SC 2011). Nothing is
carried between draws, so an engine draws any agent's sample on any core and in any order, and
the exact engine (numpy, here) and the large one (numba, ``biosteer.simulate.large_noise``)
give the same numbers, bit for bit. Sample ``j`` is agent ``j // w``'s component ``j % w`` of
an ``(n, w)`` draw, so an agent's noise does not depend on where an engine keeps it.

Bits. Draw ``t = 0, 1, ...`` of sample ``j`` is SplitMix64's output function (Steele, Lea and
Flood, OOPSLA 2014) at position ``j + t 2^40 + 1`` of the Weyl sequence
``key + position * GAMMA`` (mod 2^64), where a step's ``key`` is the same function at position
``step + 1`` of the sequence of its stream's key, the first 64-bit word of numpy's
``SeedSequence([seed, stream])`` (numpy's seeding, as ``default_rng([seed, stream])``). The
first draws of consecutive samples are consecutive SplitMix64 outputs (which pass BigCrush),
and every draw of a step has a position of its own (``j < 2^40``, ``t < 2^24``).

Normals. Marsaglia and Tsang's ziggurat (J. Stat. Softw. 5(8), 2000) with 256 layers on 64-bit
draws, laid out as numpy's: 8 bits pick the layer, 1 the sign, 52 the magnitude. 99 % of the
samples take one draw; the wedges take one uniform more per try, the tail beyond ``R`` two per
try (Marsaglia's exponential method). The tables are built here from ``R`` and the layers'
area; they are numpy's to 1e-14 (numpy computed its own in higher precision).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "FI",
    "GAMMA",
    "INV_R",
    "KI",
    "MANTISSA",
    "MAX_INDEX",
    "MIX",
    "MIX_SHIFTS",
    "TO_UNIT",
    "TRY_STRIDE",
    "WI",
    "R",
    "keyed_normals",
    "standard_normals",
    "step_key",
]

GAMMA = 0x9E3779B97F4A7C15
"""SplitMix64's increment (2^64 over the golden ratio, odd)."""
TRY_STRIDE = 1 << 40
"""Positions between a sample's successive draws."""
MAX_INDEX = TRY_STRIDE
"""Samples per step (``j < MAX_INDEX``: 5.5 10^11 agents in 3D)."""
_MASK = (1 << 64) - 1
MIX = (0xBF58476D1CE4E5B9, 0x94D049BB133111EB)
"""SplitMix64's two multipliers (its output function: xor-shift, multiply, twice, xor-shift)."""
MIX_SHIFTS = (30, 27, 31)
"""The output function's three shifts, in order."""
MANTISSA = (1 << 52) - 1
"""The 52 bits of a draw that hold a ziggurat candidate's magnitude."""
TO_UNIT = 1.0 / 9007199254740992.0
"""2^-53: the top 53 bits of a draw times this are a uniform in [0, 1)."""
_M1, _M2 = MIX
_FRAC = MANTISSA

R = 3.6541528853610088
"""Where the ziggurat's base layer ends and its tail begins."""
_AREA = 4.9286732339746519e-3  # of each layer: with it the top layer closes at x = 0
INV_R = 1.0 / R


def _tables() -> tuple[NDArray[np.uint64], NDArray[np.float64], NDArray[np.float64]]:
    """``KI`` (magnitudes below which a layer's sample is under the curve), ``WI`` (the
    magnitude's scale), ``FI`` (the density at each layer's edge); layer 0 is the base (with
    the tail), layer 255 the widest above it, layer 1 the top."""
    m = float(1 << 52)
    ki, wi, fi = [0] * 256, [0.0] * 256, [0.0] * 256
    q = _AREA / math.exp(-0.5 * R * R)
    ki[0], wi[0], fi[0] = int(R / q * m), q / m, 1.0
    wi[255], fi[255] = R / m, math.exp(-0.5 * R * R)
    x, right = R, R
    for i in range(254, 0, -1):
        x = math.sqrt(-2.0 * math.log(_AREA / x + math.exp(-0.5 * x * x)))
        ki[i + 1] = int(x / right * m)
        right = x
        fi[i] = math.exp(-0.5 * x * x)
        wi[i] = x / m
    return np.array(ki, dtype=np.uint64), np.array(wi), np.array(fi)


# numba's kernels (biosteer.simulate.large_noise) freeze these tables when they compile; the
# word numba here puts this module in the cache's key (biosteer.neighbours.numba_cache), so
# an edit of it compiles them again
KI, WI, FI = _tables()


@functools.lru_cache(maxsize=256)
def _stream_key(seed: int, stream: int) -> int:
    words = np.random.SeedSequence([seed, stream]).generate_state(1, dtype=np.uint64)
    return int(words[0])


def step_key(seed: int, stream: int, step: int) -> int:
    """The 64-bit key of one step of one stream (see the module notes)."""
    return _draw(_stream_key(int(seed), int(stream)), int(step), 0)


_G, _STRIDE = np.uint64(GAMMA), np.uint64(TRY_STRIDE)
_K1, _K2, _ONE = np.uint64(_M1), np.uint64(_M2), np.uint64(1)
_S8, _S9, _S11 = np.uint64(8), np.uint64(9), np.uint64(11)
_S30, _S27, _S31 = (np.uint64(s) for s in MIX_SHIFTS)
_LAYER, _MAG = np.uint64(0xFF), np.uint64(_FRAC)
_TO_UNIT = TO_UNIT
SCALAR_BELOW = 64
"""Samples whose first draw is rejected are finished one by one below this many."""


def _bits(key: np.uint64, index: NDArray[np.uint64], tries: NDArray[np.uint64] | None = None
          ) -> NDArray[np.uint64]:
    """SplitMix64's output at the positions of draw ``tries`` (default 0) of samples
    ``index`` (call under ``np.errstate(over="ignore")``: the arithmetic is mod 2^64)."""
    position = index + _ONE if tries is None else index + tries * _STRIDE + _ONE
    z = key + position * _G
    z = (z ^ (z >> _S30)) * _K1
    z = (z ^ (z >> _S27)) * _K2
    return z ^ (z >> _S31)


def _try(r: NDArray[np.uint64]) -> tuple[NDArray[np.float64], NDArray[np.intp],
                                         NDArray[np.bool_]]:
    """The candidate of each draw ``r``, its layer, and whether it lies under the curve."""
    layer = (r & _LAYER).astype(np.intp)
    rabs = (r >> _S9) & _MAG
    x = rabs.astype(np.float64) * WI[layer]
    np.negative(x, out=x, where=((r >> _S8) & _ONE).astype(bool))
    return x, layer, rabs < KI[layer]


def _draw(key: int, j: int, t: int) -> int:
    """``_bits`` of one draw, in Python integers."""
    z = (key + (j + t * TRY_STRIDE + 1) * GAMMA) & _MASK
    z = ((z ^ (z >> MIX_SHIFTS[0])) * _M1) & _MASK
    z = ((z ^ (z >> MIX_SHIFTS[1])) * _M2) & _MASK
    return z ^ (z >> MIX_SHIFTS[2])


def _tail(key: int, j: int, t: int, negative: bool) -> float:
    """A sample beyond ``R`` from draws ``t, t + 1, ...`` of sample ``j``."""
    while True:
        xx = -INV_R * math.log1p(-(_draw(key, j, t) >> 11) * _TO_UNIT)
        yy = -math.log1p(-(_draw(key, j, t + 1) >> 11) * _TO_UNIT)
        t += 2
        if yy + yy > xx * xx:
            return -(R + xx) if negative else R + xx


def _one(key: int, j: int) -> float:
    """Sample ``j``'s normal, one draw after another (as ``large_noise.keyed_normal``)."""
    t = 0
    while True:
        r = _draw(key, j, t)
        t += 1
        layer, rabs, negative = r & 0xFF, (r >> 9) & _FRAC, bool((r >> 8) & 1)
        x = float(rabs) * float(WI[layer])
        x = -x if negative else x
        if rabs < int(KI[layer]):
            return x
        if layer == 0:
            return _tail(key, j, t, negative)
        u = (_draw(key, j, t) >> 11) * _TO_UNIT
        t += 1
        if (float(FI[layer - 1]) - float(FI[layer])) * u + float(FI[layer]) < math.exp(
                -0.5 * x * x):
            return x


def _rounds(key: int, index: NDArray[np.uint64]) -> NDArray[np.float64]:
    """The normals of samples ``index``, vectorised: every sample still to draw takes its
    next try in each round (under ``np.errstate(over="ignore")``)."""
    k = np.uint64(key)
    out = np.empty(index.shape)
    tries = np.zeros(index.shape, dtype=np.uint64)
    todo = np.arange(index.size)
    while todo.size:
        x, layer, under = _try(_bits(k, index[todo], tries[todo]))
        tries[todo] += _ONE
        out[todo[under]] = x[under]
        tail = ~under & (layer == 0)
        for s, neg in zip(todo[tail], x[tail] < 0, strict=True):
            out[s] = _tail(key, int(index[s]), int(tries[s]), bool(neg))
        wedge = ~under & (layer != 0)
        w, xw, lw = todo[wedge], x[wedge], layer[wedge]
        u = (_bits(k, index[w], tries[w]) >> _S11).astype(np.float64) * _TO_UNIT
        tries[w] += _ONE
        inside = (FI[lw - 1] - FI[lw]) * u + FI[lw] < np.exp(-0.5 * xw * xw)
        out[w[inside]] = xw[inside]
        todo = w[~inside]
    return out


def keyed_normals(key: int, index: NDArray[np.integer]) -> NDArray[np.float64]:
    """The standard normals of samples ``index`` (each ``0 <= j < MAX_INDEX``) of the step
    whose key is ``key`` (``step_key``), in ``index``'s shape."""
    idx = np.asarray(index, dtype=np.uint64)
    flat = idx.reshape(-1)
    with np.errstate(over="ignore"):
        out, _, under = _try(_bits(np.uint64(key), flat))
        rest = np.flatnonzero(~under)  # ~1.2 %: a wedge or the tail
        if rest.size >= SCALAR_BELOW:
            out[rest] = _rounds(key, flat[rest])
        else:
            for s in rest:
                out[s] = _one(key, int(flat[s]))
    return out.reshape(idx.shape)


def standard_normals(seed: int, stream: int, step: int, shape: tuple[int, ...]
                     ) -> NDArray[np.float64]:
    """Step ``step``'s standard normals of ``stream``, ``shape`` ``(n, w)`` (row-major: row
    ``a`` holds samples ``a w ... a w + w - 1``)."""
    size = math.prod(shape)
    if size > MAX_INDEX:
        raise ValueError(f"shape: at most {MAX_INDEX} samples per step, got {size}")
    return keyed_normals(step_key(seed, stream, step),
                         np.arange(size, dtype=np.uint64)).reshape(shape)
