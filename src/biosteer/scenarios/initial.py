"""Initial states from an ``[initial]`` table: explicit or seeded random placements."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from biosteer.geometry.frames import frames_from_headings, frames_from_tangents, random_frames
from biosteer.scenarios.spec import InitialSpec

FloatArray = NDArray[np.float64]
_LENGTH_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}


def _in_ball(n: int, dim: int, radius: float, rng: np.random.Generator) -> FloatArray:
    direction = rng.normal(size=(n, dim))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    r = radius * rng.uniform(0.0, 1.0, n) ** (1.0 / dim)
    return direction * r[:, None]


def place(spec: InitialSpec, n: int, dim: int, rng: np.random.Generator
          ) -> tuple[FloatArray, NDArray[np.int64]]:
    """Positions (n, dim) in metres and each agent's cluster label (0 unless clustered)."""
    label = np.zeros(n, dtype=np.int64)
    if spec.placement == "explicit":
        pos = np.asarray(spec.positions, dtype=float) * _LENGTH_UNITS[spec.length_unit]
        return pos, label
    if spec.placement == "box":
        return rng.uniform(0.0, spec.size, (n, dim)), label
    if spec.placement in ("disc", "ball"):
        return _in_ball(n, dim, spec.radius, rng), label
    # clusters: centres on a circle (in the x-y plane) of chord `separation` between neighbours
    c = spec.clusters
    label = np.arange(n, dtype=np.int64) % c
    angle = 2 * np.pi * np.arange(c) / c
    ring = spec.separation / (2 * np.sin(np.pi / c)) if c > 1 else 0.0
    centres = np.zeros((c, dim))
    centres[:, 0], centres[:, 1] = ring * np.cos(angle), ring * np.sin(angle)
    return centres[label] + _in_ball(n, dim, spec.radius, rng), label


def orient(spec: InitialSpec, position: FloatArray, label: NDArray[np.int64],
           rng: np.random.Generator) -> FloatArray:
    """Frames (n, dim, dim) for the agents at ``position``."""
    n, dim = position.shape
    scale = np.pi / 180.0 if spec.heading_unit == "deg" else 1.0
    if spec.heading == "random" and not spec.cluster_headings:
        return random_frames(n, dim, rng)
    if spec.heading == "explicit":
        if dim == 2:
            if len(spec.headings) != n:
                raise ValueError(f"initial.headings: expected {n} headings")
            return frames_from_headings(np.asarray(spec.headings) * scale)
        if len(spec.tangents) != n:
            raise ValueError(f"initial.tangents: expected {n} tangents of 3 coordinates")
        return frames_from_tangents(np.asarray(spec.tangents, dtype=float))
    noise = rng.uniform(-spec.spread, spec.spread, n)
    if spec.cluster_headings:
        if len(spec.cluster_headings) != int(label.max()) + 1:
            raise ValueError("initial.cluster_headings: expected one heading per cluster")
        base = np.asarray(spec.cluster_headings)[label] * scale
    elif spec.heading == "outward":
        base = np.arctan2(position[:, 1] - position[:, 1].mean(),
                          position[:, 0] - position[:, 0].mean())
    else:
        base = np.full(n, spec.mean_heading)
    heading = base + noise
    if dim == 2:
        return frames_from_headings(heading)
    tangent = np.stack([np.cos(heading), np.sin(heading), np.zeros(n)], axis=1)
    return frames_from_tangents(tangent)
