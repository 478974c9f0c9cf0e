"""Agent speeds: constant, a per-step table, or any function of time.

The engine samples the speed at the start of each step and holds it over the step (zero-order
hold, as for the controls).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
SpeedFn = Callable[[float], FloatArray]


@dataclass(frozen=True)
class ConstantSpeed:
    """Every agent keeps its own speed. ``value``: (n,) float, m/s."""

    value: FloatArray

    def __call__(self, t: float) -> FloatArray:
        return self.value


@dataclass(frozen=True)
class SinusoidSpeed:
    """``nu_i(t) = mean_i + amplitude_i sin(2 pi t / period + phase_i)`` (m/s, s, rad)."""

    mean: FloatArray
    amplitude: FloatArray
    period: float
    phase: FloatArray

    def __post_init__(self) -> None:
        if np.any(np.abs(self.amplitude) >= self.mean):
            raise ValueError("speed.amplitude: must be smaller than the mean speed (speeds > 0)")
        if not self.period > 0:
            raise ValueError(f"speed.period: must be > 0, got {self.period}")

    def __call__(self, t: float) -> FloatArray:
        return self.mean + self.amplitude * np.sin(2 * np.pi * t / self.period + self.phase)


@dataclass(frozen=True)
class TableSpeed:
    """Piecewise-constant speeds: ``values[j]`` (n,) m/s from ``times[j]`` (s) on."""

    times: FloatArray
    values: FloatArray

    def __post_init__(self) -> None:
        if self.times.ndim != 1 or self.values.shape[0] != self.times.shape[0]:
            raise ValueError("speed.values: need one row of speeds per entry of speed.times")
        if np.any(np.diff(self.times) <= 0):
            raise ValueError("speed.times: must be strictly increasing")
        if np.any(self.values <= 0):
            raise ValueError("speed.values: every speed must be > 0")

    def __call__(self, t: float) -> FloatArray:
        j = max(int(np.searchsorted(self.times, t + 1e-12, side="right")) - 1, 0)
        return self.values[j]


def as_speed_fn(speed: object, n: int, dt: float) -> SpeedFn:
    """Normalise a speed specification to a function of time.

    ``speed`` may be a scalar or (n,) array (constant), an (n_steps, n) array (row ``k`` held
    over step ``k``), or a callable ``t -> (n,)``.
    """
    if callable(speed):
        return speed
    arr: FloatArray = np.asarray(speed, dtype=np.float64)
    if arr.ndim == 0:
        return ConstantSpeed(np.full(n, float(arr)))
    if arr.ndim == 1:
        if arr.shape != (n,):
            raise ValueError(f"speed: expected {n} speeds, got {arr.shape[0]}")
        return ConstantSpeed(arr.copy())
    if arr.ndim == 2 and arr.shape[1] == n:
        return TableSpeed(np.arange(arr.shape[0], dtype=np.float64) * dt, arr.copy())
    raise ValueError(f"speed: expected a scalar, (n,), (n_steps, n) or a function; got {arr.shape}")
