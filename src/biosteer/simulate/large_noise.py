"""The exact engine's turning noise for large flocks, drawn on every core.

``biosteer.simulate.noise.with_turning_noise`` draws, at step ``k``, the standard normals
``numpy.random.default_rng([seed, NOISE_STREAM, k]).standard_normal((n, d - 1))``. numpy draws
them on one core (~10-20 ns each on this machine, a third of a 2D step of the large engine);
``turning_normals`` returns the same numbers, bit for bit, from both cores.

How. numpy's default generator is PCG64 (a 128-bit LCG, XSL-RR output) and ``standard_normal``
is its ziggurat: each sample takes one 64-bit draw 99 % of the time, a few more when it is
rejected. The LCG can jump ahead in ``O(log n)``, so chunk ``c`` starts at draw ``c L`` and draws
a little past its end. A sample's draws are a function of the draw it starts at, so a chunk's
sample boundaries coincide with the true ones from the first draw where both have a boundary
on: the merge finds that draw in the overlap (a few draws in), keeps each chunk's samples from
there, and copies them into place. A chunk that found no common boundary in the overlap (never
seen; possible in principle) makes the whole draw fall back to numpy. The ziggurat's tables are
numpy's (numba ships them, ``numba.np.random._constants``) and the tests compare with numpy.

numba is imported on first use, as everywhere in the large engine.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from biosteer.neighbours.numba_cache import configure_cache
from biosteer.simulate.noise import NOISE_STREAM

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)
from llvmlite import ir  # noqa: E402
from numba.extending import intrinsic  # noqa: E402
from numba.np.random._constants import (  # noqa: E402
    fi_double,
    ki_double,
    wi_double,
    ziggurat_nor_inv_r,
    ziggurat_nor_r,
)

__all__ = ["TurningNormals", "turning_normals"]

#: below this many samples numpy's own draw is used
PARALLEL_FROM = 20_000
#: draws each chunk takes past its nominal end, to meet the next chunk's boundaries
OVERLAP = 256
#: extra draws per sample budgeted for rejections (about 0.01 are needed)
REJECT_BUDGET = 0.03

_MULT = 0x2360ED051FC65DA44385DF649FCCF645
_MASK128 = (1 << 128) - 1
_M_HI = np.uint64(_MULT >> 64)
_M_LO = np.uint64(_MULT & 0xFFFFFFFFFFFFFFFF)
_U58 = np.uint64(58)
_U11 = np.uint64(11)
_U8 = np.uint64(8)
_U1 = np.uint64(1)
_U0 = np.uint64(0)
_U63 = np.uint64(63)
_U64 = np.uint64(64)
_FRAC = np.uint64(0x000FFFFFFFFFFFFF)
_BYTE = np.uint64(0xFF)


def _jump(state: int, inc: int, delta: int) -> int:
    """The LCG state ``delta`` steps after ``state`` (Brown's jump-ahead, mod 2^128)."""
    acc_mult, acc_plus, cur_mult, cur_plus = 1, 0, _MULT, inc
    while delta > 0:
        if delta & 1:
            acc_mult = (acc_mult * cur_mult) & _MASK128
            acc_plus = (acc_plus * cur_mult + cur_plus) & _MASK128
        cur_plus = ((cur_mult + 1) * cur_plus) & _MASK128
        cur_mult = (cur_mult * cur_mult) & _MASK128
        delta >>= 1
    return (acc_mult * state + acc_plus) & _MASK128


@intrinsic
def _mul_hi(typingctx, a, b):
    """High 64 bits of the 128-bit product of two uint64: one multiply instruction, where
    four 32-bit products made the chunks' draw 1.4x slower (10^6 samples, best of 20, six
    alternations: 3.0-3.1 against 4.3-4.4 ns per sample on one thread, 1.5 against 2.1 on
    two)."""
    sig = nb.types.uint64(nb.types.uint64, nb.types.uint64)

    def codegen(context, builder, signature, args):
        wide = ir.IntType(128)
        product = builder.mul(builder.zext(args[0], wide), builder.zext(args[1], wide))
        return builder.trunc(builder.lshr(product, ir.Constant(wide, 64)), ir.IntType(64))

    return sig, codegen


@nb.njit(cache=True, error_model="numpy", inline="always")
def _next(st):
    """PCG64 (XSL-RR 128/64) as numpy runs it: step ``st`` (hi, lo, inc_hi, inc_lo), then
    output."""
    hi = st[0]
    lo = st[1]
    nlo = lo * _M_LO
    nhi = _mul_hi(lo, _M_LO) + lo * _M_HI + hi * _M_LO  # type: ignore[call-arg]  # an intrinsic: typingctx is numba's
    slo = nlo + st[3]
    carry = _U1 if slo < nlo else _U0
    shi = nhi + st[2] + carry
    st[0] = shi
    st[1] = slo
    x = shi ^ slo
    rot = shi >> _U58
    return (x >> rot) | (x << ((_U64 - rot) & _U63))


@nb.njit(cache=True, error_model="numpy", inline="always")
def _next_double(st):
    # through int64 (the value is below 2^53): x86 has no unsigned 64-bit conversion, and
    # LLVM's sequence for one costs more than the draw
    return np.float64(np.int64(_next(st) >> _U11)) * (1.0 / 9007199254740992.0)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _chunks(states, inc_hi, inc_lo, span, values, starts, counts):
    """Chunk ``c`` draws standard normals from its state ``states[c]`` (hi, lo) until it has
    used ``span`` draws: ``values[c, s]`` and the draw ``starts[c, s]`` each started at
    (relative to the chunk's first draw); ``counts[c]`` samples."""
    nchunk, cap = values.shape
    for c in nb.prange(nchunk):
        st = np.empty(4, dtype=np.uint64)
        st[0] = states[c, 0]
        st[1] = states[c, 1]
        st[2] = inc_hi
        st[3] = inc_lo
        used = 0
        s = 0
        while used < span and s < cap:
            starts[c, s] = used
            while True:
                r = _next(st)
                used += 1
                idx = np.intp(r & _BYTE)
                r = r >> _U8
                rabs = (r >> _U1) & _FRAC
                # the sign as a factor of +-1 (exact), not a branch taken half the time at
                # random; both conversions through int64 (see _next_double): 10^6 samples on
                # one thread 11.4-12.1 -> 5.6-7.1 ms, the same numbers
                x = (np.float64(np.int64(rabs)) * wi_double[idx]
                     * (1.0 - 2.0 * np.float64(np.int64(r & _U1))))
                if rabs < ki_double[idx]:
                    break
                if idx == 0:
                    while True:
                        xx = -ziggurat_nor_inv_r * np.log1p(-_next_double(st))
                        yy = -np.log1p(-_next_double(st))
                        used += 2
                        if yy + yy > xx * xx:
                            x = ziggurat_nor_r + xx
                            if (rabs >> _U8) & _U1:
                                x = -x
                            break
                    break
                used += 1
                if ((fi_double[idx - 1] - fi_double[idx]) * _next_double(st)
                        + fi_double[idx]) < np.exp(-0.5 * x * x):
                    break
            values[c, s] = x
            s += 1
        counts[c] = s


@nb.njit(cache=True, error_model="numpy")
def _merge(starts, counts, length, first, last):
    """Each chunk's true samples ``first[c]:last[c]`` (see the module notes); False if some
    chunk met no common boundary."""
    nchunk = starts.shape[0]
    first[0] = 0
    for c in range(1, nchunk):
        # draws of chunk c - 1 past `length` (its nominal end) against chunk c's from 0
        a = np.searchsorted(starts[c - 1, :counts[c - 1]], length)
        b = 0
        found = False
        while a < counts[c - 1] and b < counts[c]:
            pa = starts[c - 1, a] - length
            pb = starts[c, b]
            if pa == pb:
                found = True
                break
            if pa < pb:
                a += 1
            else:
                b += 1
        if not found:
            return False
        last[c - 1] = a
        first[c] = b
    last[nchunk - 1] = counts[nchunk - 1]
    return True


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _gather(values, first, last, offset, out):
    """Copy chunk ``c``'s true samples to ``out[offset[c]:]`` (``out`` is flat)."""
    total = out.shape[0]
    for c in nb.prange(values.shape[0]):
        for s in range(first[c], last[c]):
            j = offset[c] + s - first[c]
            if j < total:
                out[j] = values[c, s]


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _scatter(values, first, last, offset, slot_of, out):
    """``_gather`` into slot order: sample ``j`` of agent ``a = j // w`` (``out`` (n, w))
    to ``out[slot_of[a], j - a w]``. One pass of random writes, where the copy into agent
    order and a gather by ``ids`` took two (10^6 agents, 2D, two threads: 3.8 against 4.5
    ms)."""
    total = out.size
    w = out.shape[1]
    flat = out.reshape(total)
    for c in nb.prange(values.shape[0]):
        base = offset[c] - first[c]
        end = min(last[c], total - base)
        if w == 1:  # 2D; no division by a width known only at run time (nor in 3D)
            for s in range(first[c], end):
                flat[slot_of[base + s]] = values[c, s]
        elif w == 2:
            for s in range(first[c], end):
                j = base + s
                flat[2 * slot_of[j >> 1] + (j & 1)] = values[c, s]
        else:
            for s in range(first[c], end):
                j = base + s
                a = j // w
                flat[w * slot_of[a] + j - a * w] = values[c, s]


class TurningNormals:
    """The standard normals of the turning noise of every step, in reused buffers.

    ``draw(step)`` returns ``numpy.random.default_rng([seed, stream, step])
    .standard_normal(shape)``, bit for bit, drawn in ``nchunk`` chunks on numba's threads. The
    array returned is overwritten by the next draw. Buffers are kept between steps: fresh
    pages would cost more than the draw itself (about 12 B per sample).

    Parameters
    ----------
    seed : int, the run's seed.
    shape : tuple, ``(n, d - 1)``.
    nchunk : int, work units (1: numpy's own draw).
    stream : int, the generator stream: ``NOISE_STREAM`` (the turning noise) by default;
        ``biosteer.laws.ism.ISM_NOISE_STREAM`` gives the spin noise of the inertial spin model.
    """

    def __init__(self, seed: int, shape: tuple[int, ...], nchunk: int,
                 stream: int = NOISE_STREAM) -> None:
        self.seed, self.shape, self.stream = int(seed), tuple(shape), int(stream)
        total = math.prod(self.shape)
        self.nchunk = max(int(nchunk), 1) if total >= PARALLEL_FROM else 1
        self.length = math.ceil(total * (1.0 + REJECT_BUDGET) / self.nchunk) + OVERLAP
        span = self.length + OVERLAP if self.nchunk > 1 else 0
        self._values = np.empty((self.nchunk, span))
        self._starts = np.empty((self.nchunk, span), dtype=np.int32)
        self._counts = np.empty(self.nchunk, dtype=np.int64)
        self._out = np.empty(total)
        self.fallbacks = 0

    def draw(self, step: int) -> NDArray[np.float64]:
        """The normals of step ``step``, shape ``shape``."""
        self._draw(step, None, self._out)
        return self._out.reshape(self.shape)

    def _draw(self, step: int, slot_of: NDArray[np.integer] | None, into: NDArray[np.float64]
              ) -> bool:
        """The normals of step ``step`` into ``into``, in agent order (``slot_of`` None) or
        row ``a`` at ``into[slot_of[a]]``: True; False where the chunks could not be merged
        and numpy drew them, into ``_out`` in agent order."""
        rng = np.random.default_rng([self.seed, self.stream, int(step)])
        out = self._out
        if self.nchunk > 1:
            pcg = rng.bit_generator.state["state"]
            state, inc = int(pcg["state"]), int(pcg["inc"])
            states = np.empty((self.nchunk, 2), dtype=np.uint64)
            for c in range(self.nchunk):
                jumped = _jump(state, inc, c * self.length)
                states[c] = (jumped >> 64, jumped & 0xFFFFFFFFFFFFFFFF)
            _chunks(states, np.uint64(inc >> 64), np.uint64(inc & 0xFFFFFFFFFFFFFFFF),
                    self._values.shape[1], self._values, self._starts, self._counts)
            first = np.zeros(self.nchunk, dtype=np.int64)
            last = np.zeros(self.nchunk, dtype=np.int64)
            ok = _merge(self._starts, self._counts, self.length, first, last)
            offset = np.concatenate([[0], np.cumsum(last - first)[:-1]])
            if ok and offset[-1] + last[-1] - first[-1] >= out.size:
                if slot_of is None:
                    _gather(self._values, first, last, offset, into.reshape(-1))
                else:
                    _scatter(self._values, first, last, offset, slot_of, into)
                return True
            self.fallbacks += 1
        rng.standard_normal(out=out)
        return False

    def draw_rows(self, step: int, ids: NDArray[np.integer], out: NDArray[np.float64],
                  slot_of: NDArray[np.integer] | None = None) -> NDArray[np.float64]:
        """``out[s] = draw(step)[ids[s]]``: the normals of step ``step`` re-ordered into an
        engine's slot order (``ids`` its agent indices; ``out`` (n, d - 1), returned).
        ``slot_of``, the inverse of ``ids`` where the caller keeps one, puts each sample in
        its slot as it is merged (see ``_scatter``), not by a pass of its own."""
        from biosteer.simulate import large_layout_kernels as lay

        if slot_of is None:
            self._draw(step, None, self._out)
        elif self._draw(step, slot_of, out):
            return out
        lay.gather_rows(self._out.reshape(self.shape), ids, out)  # agent order to slots
        return out


def turning_normals(seed: int, step: int, shape: tuple[int, ...], nchunk: int,
                    stream: int = NOISE_STREAM) -> NDArray[np.float64]:
    """``numpy.random.default_rng([seed, stream, step]).standard_normal(shape)`` (``stream``
    defaults to ``NOISE_STREAM``), the same numbers, drawn in ``nchunk`` chunks on numba's
    threads (a fresh array)."""
    return TurningNormals(seed, shape, nchunk, stream).draw(step).copy()
