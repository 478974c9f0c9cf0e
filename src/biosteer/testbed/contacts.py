"""Contacts of disc-shaped robots with each other and with the arena walls.

After each integration step, overlapping discs are pushed apart along the line of their centres
(half the overlap each) and discs beyond a wall are pushed back inside, repeated until nothing
overlaps: robots never pass through walls or each other. Every overlap found is reported.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

WALL = -1
"""``Contact.other`` of a wall contact."""


@dataclass(frozen=True)
class Contact:
    """A body touching something.

    Attributes
    ----------
    robot : int, body index (the controlled robots first, then the predator).
    other : int, the other body's index, or ``WALL`` (-1).
    time : float, s, when the contact was first seen in its control period.
    """

    robot: int
    other: int
    time: float


def resolve_contacts(
    position: FloatArray,
    radius: float,
    bounds: tuple[float, float, float, float],
    *,
    tol: float = 1e-9,
    max_iter: int = 50,
) -> tuple[FloatArray, list[tuple[int, int]]]:
    """Separate overlapping discs and keep them inside the walls.

    Parameters
    ----------
    position : (m, 2) float, m, disc centres.
    radius : float, m, disc radius (all bodies alike).
    bounds : (x_min, x_max, y_min, y_max), m, inner faces of the walls.
    tol : float, m, overlaps up to this are accepted.
    max_iter : int, projection sweeps.

    Returns
    -------
    position : (m, 2) float, the corrected centres (a new array).
    pairs : (i, j) with ``j > i`` for disc contacts and ``(i, WALL)`` for walls, each once.

    >>> p, c = resolve_contacts(np.array([[0.0, 0.0], [0.3, 0.0]]), 0.2, (-5, 5, -5, 5))
    >>> np.round(p[:, 0], 6), c
    (array([-0.05,  0.35]), [(0, 1)])
    """
    p = np.array(position, dtype=float)
    m = p.shape[0]
    lo = np.array([bounds[0], bounds[2]]) + radius
    hi = np.array([bounds[1], bounds[3]]) - radius
    if np.any(lo > hi):
        raise ValueError(f"arena: {bounds} is too small for a robot of radius {radius} m")
    found: set[tuple[int, int]] = set()
    first, second = _pairs(m)
    for _ in range(max_iter):
        outside = ((p < lo - tol) | (p > hi + tol)).any(axis=1)
        if outside.any():
            found.update((int(i), WALL) for i in np.nonzero(outside)[0])
            p = np.clip(p, lo, hi)
        delta = p[first] - p[second]
        dist = np.sqrt((delta * delta).sum(axis=1))
        overlap = 2.0 * radius - dist
        hits = np.nonzero(overlap > tol)[0]
        if hits.size == 0:
            break
        push = np.zeros_like(p)
        for h in hits:
            i, j = int(first[h]), int(second[h])
            found.add((i, j))
            d = dist[h]
            normal = delta[h] / d if d > 1e-12 else np.array([1.0, 0.0])
            half = 0.5 * (overlap[h] + 0.5 * tol)
            push[i] += half * normal
            push[j] -= half * normal
        p = p + push
    return p, sorted(found)


@lru_cache(maxsize=16)
def _pairs(m: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    i, j = np.triu_indices(m, 1)
    return i, j


def max_overlap(position: FloatArray, radius: float) -> float:
    """Largest pairwise overlap ``2 r - |p_i - p_j|`` (m); negative when nobody touches."""
    p = np.asarray(position, dtype=float)
    m = p.shape[0]
    if m < 2:
        return -np.inf
    delta = p[:, None, :] - p[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", delta, delta))
    return float((2.0 * radius - dist[np.triu_indices(m, 1)]).max())
