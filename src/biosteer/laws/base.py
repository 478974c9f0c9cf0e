"""The contract every steering law satisfies.

A law is a pure function ``law(state) -> Controls``: it reads an ``AgentState`` and returns the
natural curvatures to hold over the next step, plus labelled diagnostics for the record. Laws
are built by factories from frozen parameter dataclasses (``make_tva(TVAParams(...))``) and never
read a clock, a file or a random generator.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from biosteer.geometry.state import AgentState

FloatArray = NDArray[np.float64]


class Diagnostic(NamedTuple):
    """A recorded quantity: its dimension names (without ``time``), values and attributes."""

    dims: tuple[str, ...]
    values: NDArray[np.generic] | float | int
    attrs: Mapping[str, str] = {}


@dataclass(frozen=True)
class Controls:
    """Output of a law for one step.

    Attributes
    ----------
    curvature : (n, d - 1) float, 1/m: ``u_i`` (and ``v_i`` in 3D).
    diagnostics : name -> Diagnostic, e.g. ``contrast`` with dims ``("agent",)``.
    """

    curvature: FloatArray
    diagnostics: Mapping[str, Diagnostic] = field(default_factory=dict)


Law = Callable[[AgentState], Controls]


def turn_rate(speed: FloatArray, curvature: FloatArray) -> FloatArray:
    """Turning rate (rad/s): signed ``nu u`` in 2D, ``nu sqrt(u^2 + v^2)`` in 3D."""
    if curvature.shape[1] == 1:
        return speed * curvature[:, 0]
    return speed * np.linalg.norm(curvature, axis=1)


def polarization(tangent: FloatArray) -> float:
    """``|mean_i x_i|``: 1 when all agents share one heading, ~0 when disordered."""
    return float(np.linalg.norm(tangent.mean(axis=0)))
