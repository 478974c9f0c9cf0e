"""Quantities with units, as the paper writes them, converted explicitly to SI.

A quantity is a number or a string ``"<number> <unit expression>"``. Unit expressions are
products of ``unit^power`` factors separated by spaces or ``*``; ``/`` divides by the factor that
follows (``"60 mm/s"``, ``"1 Hz"``, ``"0.001 /mm"``, ``"1e-15 mm^-6 s^3"``, ``"50 deg/s"``).
A bare number is taken to be SI already.

>>> to_si("60 mm/s", SPEED)
0.06
>>> to_si("0.001 /mm", INVERSE_LENGTH)
1.0
>>> round(to_si("1e-15 mm^-6 s^3", DISSIPATION_GAIN), 6)
1000.0
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

__all__ = [
    "ANGLE",
    "DIMENSIONLESS",
    "DISSIPATION_GAIN",
    "FREQUENCY",
    "INVERSE_LENGTH",
    "LENGTH",
    "MMC_ENERGY",
    "ROTATIONAL_DIFFUSION",
    "SPEED",
    "TIME",
    "TURN_RATE",
    "Dimension",
    "UnitError",
    "to_si",
]


class UnitError(ValueError):
    """A quantity string could not be parsed or has the wrong dimension."""


@dataclass(frozen=True)
class Dimension:
    """Exponents of length and time (angles are dimensionless, radians are SI)."""

    length: int = 0
    time: int = 0
    name: str = ""

    def describe(self) -> str:
        parts = []
        if self.length:
            parts.append("m" if self.length == 1 else f"m^{self.length}")
        if self.time:
            parts.append("s" if self.time == 1 else f"s^{self.time}")
        return " ".join(parts) or "dimensionless"


DIMENSIONLESS = Dimension(0, 0, "dimensionless")
LENGTH = Dimension(1, 0, "length")
TIME = Dimension(0, 1, "time")
SPEED = Dimension(1, -1, "speed")
FREQUENCY = Dimension(0, -1, "frequency")
TURN_RATE = Dimension(0, -1, "turning rate")
ANGLE = Dimension(0, 0, "angle")
INVERSE_LENGTH = Dimension(-1, 0, "inverse length")
# radians are dimensionless, so rad^2/s is 1/s ("0.05 rad^2/s", "3 deg^2/s")
ROTATIONAL_DIFFUSION = Dimension(0, -1, "rotational diffusion")
# k_d of the dissipative MMC law: E has units m^4 s^-2, so k_d * lambda * gamma * E is 1/s
# only if k_d is m^-6 s^3 (the paper's mm^-6 s^3).
DISSIPATION_GAIN = Dimension(-6, 3, "dissipation gain")
# E(rho, gamma) = rho^2 (delta^2 - gamma^2) exp(-2 mu rho): m^4 s^-2
MMC_ENERGY = Dimension(4, -2, "MMC conserved quantity")

# unit symbol -> (factor to SI, length exponent, time exponent)
_UNITS: dict[str, tuple[float, int, int]] = {
    "m": (1.0, 1, 0),
    "mm": (1e-3, 1, 0),
    "cm": (1e-2, 1, 0),
    "km": (1e3, 1, 0),
    "s": (1.0, 0, 1),
    "ms": (1e-3, 0, 1),
    "min": (60.0, 0, 1),
    "Hz": (1.0, 0, -1),
    "rad": (1.0, 0, 0),
    "deg": (math.pi / 180.0, 0, 0),
}

_NUMBER = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*)$")
_FACTOR = re.compile(r"^([A-Za-z]+)(?:\^([-+]?\d+))?$")


def _parse_units(expr: str, text: str) -> tuple[float, int, int]:
    scale, length, time = 1.0, 0, 0
    sign = 1
    tokens = re.findall(r"/|\*|[^\s/*]+", expr)
    for token in tokens:
        if token == "/":
            sign = -1
            continue
        if token == "*":
            continue
        match = _FACTOR.match(token)
        if match is None or match.group(1) not in _UNITS:
            known = ", ".join(sorted(_UNITS))
            raise UnitError(f"unknown unit {token!r} in {text!r}; known units: {known}")
        factor, dl, dt = _UNITS[match.group(1)]
        power = sign * int(match.group(2) or 1)
        scale *= factor**power
        length += dl * power
        time += dt * power
        sign = 1
    if sign == -1:
        raise UnitError(f"dangling '/' in {text!r}")
    return scale, length, time


def to_si(value: object, dimension: Dimension, field: str = "value") -> float:
    """Convert ``value`` (number or quantity string) to SI, checking its dimension.

    Parameters
    ----------
    value : float or str
        ``0.06`` (taken as SI) or ``"60 mm/s"``.
    dimension : Dimension
        What the field measures; a unit of another dimension is an error.
    field : str
        Name used in error messages (``"speed.value"``).
    """
    if isinstance(value, bool):
        raise UnitError(f"{field}: expected a {dimension.name} quantity, got a boolean")
    if isinstance(value, int | float):
        return float(value)
    if not isinstance(value, str):
        raise UnitError(
            f"{field}: expected a number or a string like '1.5 {dimension.describe()}', "
            f"got {type(value).__name__}"
        )
    match = _NUMBER.match(value)
    if match is None:
        raise UnitError(f"{field}: cannot read a number from {value!r}")
    number = float(match.group(1))
    if not match.group(2).strip():
        return number  # "1.5" written as a string: SI, like a bare number
    try:
        scale, length, time = _parse_units(match.group(2), value)
    except UnitError as err:
        raise UnitError(f"{field}: {err}") from None
    # Angles are dimensionless: 1/s, Hz, rad/s and deg/s all measure rates.
    if (length, time) != (dimension.length, dimension.time):
        article = "an" if dimension.name[:1] in "aeiou" else "a"
        raise UnitError(
            f"{field}: {value!r} is not {article} {dimension.name} (expected units of "
            f"{dimension.describe()})"
        )
    return number * scale
