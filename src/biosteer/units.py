"""Quantities with units, as the paper writes them, converted explicitly to SI.

A quantity is a number or a string ``"<number> <unit expression>"``. Unit expressions are
products of ``unit^power`` factors separated by spaces or ``*``; ``/`` divides by the factor that
follows (``"60 mm/s"``, ``"1 Hz"``, ``"0.001 /mm"`` or ``"0.001 1/mm"``, ``"1e-15 mm^-6 s^3"``,
``"50 deg/s"``).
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
    """Exponents of length and time (angles are dimensionless, radians are SI).

    ``angle_power``, when set, is the power of radians the quantity is written with
    (``rad^2/s`` for a rotational diffusion): a unit string naming an angle unit with another
    power (``"0.05 rad/s"``) is then an error, although radians themselves are dimensionless.
    """

    length: int = 0
    time: int = 0
    name: str = ""
    angle_power: int | None = None

    def describe(self) -> str:
        """The SI units as text: ``"m s^-1"``, or ``"rad^2/s"`` when ``angle_power`` is set."""
        if self.angle_power is not None:
            return _fraction((("rad", self.angle_power), ("m", self.length), ("s", self.time)))
        parts = []
        if self.length:
            parts.append("m" if self.length == 1 else f"m^{self.length}")
        if self.time:
            parts.append("s" if self.time == 1 else f"s^{self.time}")
        return " ".join(parts) or "dimensionless"


def _power(symbol: str, power: int) -> str:
    return symbol if power == 1 else f"{symbol}^{power}"


def _fraction(factors: tuple[tuple[str, int], ...]) -> str:
    """``(("rad", 2), ("m", 0), ("s", -1))`` -> ``"rad^2/s"`` (a form ``to_si`` reads back)."""
    top = " ".join(_power(sym, p) for sym, p in factors if p > 0) or "1"
    return top + "".join(f"/{_power(sym, -p)}" for sym, p in factors if p < 0)


DIMENSIONLESS = Dimension(0, 0, "dimensionless")
LENGTH = Dimension(1, 0, "length")
TIME = Dimension(0, 1, "time")
SPEED = Dimension(1, -1, "speed")
FREQUENCY = Dimension(0, -1, "frequency")
TURN_RATE = Dimension(0, -1, "turning rate")
ANGLE = Dimension(0, 0, "angle")
INVERSE_LENGTH = Dimension(-1, 0, "inverse length")
# radians are dimensionless, so rad^2/s is 1/s ("0.05 rad^2/s", "3 deg^2/s", "0.05 /s"); an
# angle to another power ("0.05 rad/s", a turning rate) is refused
ROTATIONAL_DIFFUSION = Dimension(0, -1, "rotational diffusion", angle_power=2)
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


_ANGLE_UNITS = frozenset({"rad", "deg"})


@dataclass(frozen=True)
class _Parsed:
    """A unit expression read: factor to SI, exponents, and the power of angle units used
    (``None`` when the expression names no angle unit)."""

    scale: float
    length: int
    time: int
    angle: int | None


def _parse_units(expr: str, text: str) -> _Parsed:
    scale, length, time = 1.0, 0, 0
    angle: int | None = None
    sign = 1
    tokens = re.findall(r"/|\*|[^\s/*]+", expr)
    for token in tokens:
        if token == "/":
            sign = -1
            continue
        if token in ("*", "1"):  # "1/s": a unit numerator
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
        if match.group(1) in _ANGLE_UNITS:
            angle = (angle or 0) + power
        sign = 1
    if sign == -1:
        raise UnitError(f"dangling '/' in {text!r}")
    return _Parsed(scale, length, time, angle)


def _angle_error(text: str, parsed: _Parsed, dimension: Dimension) -> str | None:
    """Why ``text`` is refused for a dimension written with ``angle_power`` (else None)."""
    wanted = dimension.angle_power
    if wanted is None or parsed.angle is None or parsed.angle == wanted:
        return None
    if (parsed.angle, parsed.length, parsed.time) == (1, 0, -1):
        what = "is a turning rate"
    else:
        what = f"has angle units to the power {parsed.angle}"
    degrees = dimension.describe().replace("rad", "deg", 1)
    plain = _fraction((("m", dimension.length), ("s", dimension.time)))
    article = "an" if dimension.name[:1] in "aeiou" else "a"
    return (f"{text!r} {what}; {article} {dimension.name} is in {dimension.describe()} "
            f"(or {degrees}, {plain})")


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
        parsed = _parse_units(match.group(2), value)
    except UnitError as err:
        raise UnitError(f"{field}: {err}") from None
    # Angles are dimensionless: 1/s, Hz, rad/s and deg/s all measure rates.
    if (parsed.length, parsed.time) != (dimension.length, dimension.time):
        article = "an" if dimension.name[:1] in "aeiou" else "a"
        raise UnitError(
            f"{field}: {value!r} is not {article} {dimension.name} (expected units of "
            f"{dimension.describe()})"
        )
    angle_error = _angle_error(value, parsed, dimension)
    if angle_error is not None:
        raise UnitError(f"{field}: {angle_error}")
    return number * parsed.scale
