"""Exact sums in the large engine: the same bits whatever the order of the terms.

A held row sums its neighbours' velocities in its last ranking's order, and when a row was
last ranked depends on the lists' upkeep (their size, the search that built them, refreshes
or rebuilds chosen by the time they take); the flock's sums over the slots run in chunks per
thread, in an order a re-sort changes. Rounded to a grid fine enough, each term is a multiple
of its step and every partial sum is exact: the order no longer matters, so the trajectories
and the flock's summaries are the same bits with any lists, any upkeep and any threads
(``tests/test_large_reproducible.py``). The law's terms lose at most half a step, ~2^-49 of
the largest (the float sums they replace lost ~2^-53 at each addition); the flock's are
split over two grids (``exact_sums``), to ~2^-60 of a term. Cost, 10^6 agents stepped in turn
with the unrounded sums (same process, load 1-1.9): 2D +2.6-5.9 %, 3D +1-4.7 %, clustered
flocks +2-5 %.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from biosteer.neighbours.numba_cache import configure_cache

configure_cache()

import numba as nb  # noqa: E402  (the cache folder must be set before numba is imported)


def exact_grid(count: int, bound: float) -> float:
    """``big``: ``(x + big) - big`` rounds ``x`` to a multiple of a power of two so fine
    that ``count`` such terms ``|x| <= bound`` (and a few ulps more) add up exactly in
    float64, in any order: 1.5 times 2^52 of the grid's steps."""
    top = max(count * bound, 2.0**-960)
    return float(1.5 * 2.0 ** (math.ceil(math.log2(top)) + 1))


def exact_sums(n: int) -> np.ndarray:
    """``tva_controls``' grids of the flock's sums of ``n`` contrasts (``|x| <= 2``) and
    tangents (``|x| <= 1``): each term is split into its part on a first grid and the rest,
    rounded to a second grid 2^-52 n times finer; both add up exactly (the same bits in any
    order, any chunks, any threads), to ~2^-60 of a term. (4,): ``big`` of ``exact_grid``
    for the contrast's two grids, then the tangents'."""
    out = []
    for bound in (2.0, 1.0):
        big = exact_grid(n, bound)
        out += [big, exact_grid(n, big / 1.5 * 2.0**-53)]  # half the first grid's step
    return np.array(out)


@nb.njit(cache=True, error_model="numpy", inline="always")
def split(x, big, fine):
    """``x`` on the grid of ``big`` and the rest on the grid of ``fine`` (see
    ``exact_sums``)."""
    coarse = (x + big) - big
    return coarse, ((x - coarse) + fine) - fine


#: rows whose flock terms are held before they are added, a lane each (see ``add_lanes``)
LANES = 64
#: ``tva_controls``' chunk-sum column of the contrast's rest (see ``split``), followed by the
#: tangents' (their first-grid parts are in columns 0 and 3-5)
REST = 10


@nb.njit(cache=True, error_model="numpy", inline="always")
def add_lanes(held, count, terms, lanes, grids):
    """Terms ``held[a, :count]`` split (``split``; the first on the contrast's grids, the
    others on the tangents') and added to ``lanes[2 a]`` and ``lanes[2 a + 1]``, lane by
    lane: a loop the compiler can run four lanes at a time (split as each row is done, the
    flock's sums cost about twice as much)."""
    for a in range(terms):
        big = grids[0] if a == 0 else grids[2]
        fine = grids[1] if a == 0 else grids[3]
        for u in range(count):
            coarse, rest = split(held[a, u], big, fine)
            lanes[2 * a, u] += coarse
            lanes[2 * a + 1, u] += rest


def flock_sums(chunks: Any, d: int, speed: Any) -> tuple[float, Any, Any]:
    """From ``tva_controls``' chunk sums: the flock's contrast, its tangents' sum (d,) and
    its velocities' (d,) (with one speed for all, that speed times the tangents'; else a
    plain sum, not exact: it only moves the proofs' common shift, which any value keeps
    valid)."""
    sums = chunks.sum(axis=0)  # each column on its grid: exact in any order
    tangents = sums[3:3 + d] + sums[REST + 1:REST + 1 + d]
    velocity = speed[0] * tangents if speed.shape[0] == 1 else sums[6:6 + d]
    return float(sums[0] + sums[REST]), tangents, velocity
