"""The values a sweep gives each parameter: grid lines, or random draws from a list of
choices or from a (log-)uniform or integer range. Quantity strings are converted with the unit
of the scenario field they set."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from biosteer.config.errors import ConfigError
from biosteer.units import Dimension, UnitError, to_si

RANGE_KEYS = ("low", "high", "log", "integer")


@dataclass(frozen=True)
class Parameter:
    """One swept parameter.

    Attributes
    ----------
    key : dotted scenario key, e.g. ``"law.k"``.
    values : the value of each grid line (grid) or of each sample (random), as written in
        the file or drawn (SI numbers).
    coords : the same values in SI (numbers) or as strings: the store's coordinate.
    units : SI unit of ``coords`` ("" for counts, choices and dimensionless values).
    scale : "log" for a log-uniform random range (figures use a log axis), else "linear".
    """

    key: str
    values: tuple[Any, ...]
    coords: tuple[Any, ...]
    units: str = ""
    scale: str = "linear"

    @property
    def name(self) -> str:
        """The store's name for the parameter: the key with dots as underscores."""
        return self.key.replace(".", "_")


def _units(dim: Dimension | None) -> str:
    return "" if dim is None or (dim.length == 0 and dim.time == 0) else dim.describe()


def _coord(value: Any, dim: Dimension | None, where: str) -> Any:
    if isinstance(value, Mapping | list | tuple):
        raise ConfigError(f"{where}: expected a single number, string or boolean, got {value!r}")
    if dim is None:
        return value
    try:
        return to_si(value, dim, where)
    except UnitError as err:
        raise ConfigError(str(err)) from None


def grid_parameter(key: str, raw: Any, dim: Dimension | None, where: str) -> Parameter:
    """The grid lines of ``key`` from ``raw``, a non-empty list of distinct scalars.

    ``dim`` is the field's unit (None: none); ``where`` prefixes error messages.

    >>> from biosteer.units import FREQUENCY
    >>> grid_parameter("law.mu", ["1 Hz", 2], FREQUENCY, "parameters.law.mu").coords
    (1.0, 2.0)
    """
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{where}: a grid needs a non-empty list of values, got {raw!r}")
    coords = tuple(_coord(v, dim, f"{where}[{i}]") for i, v in enumerate(raw))
    if len(set(coords)) != len(coords):
        raise ConfigError(f"{where}: values repeat in {raw!r}")
    return Parameter(key, tuple(raw), coords, _units(dim))


def random_parameter(key: str, raw: Any, dim: Dimension | None, where: str, samples: int,
                     rng: np.random.Generator) -> Parameter:
    """``samples`` random values of ``key``: uniform choices from a list, or draws from
    ``{low, high[, log][, integer]}`` (uniform; log-uniform; whole numbers, both ends
    included), with ``rng``.
    """
    if isinstance(raw, list) and raw:
        picks = rng.integers(0, len(raw), samples)
        coords = [_coord(v, dim, f"{where}[{i}]") for i, v in enumerate(raw)]
        return Parameter(key, tuple(raw[i] for i in picks), tuple(coords[i] for i in picks),
                         _units(dim))
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: expected a list of choices or a table "
                          f"{{low = ..., high = ...[, log = true][, integer = true]}}")
    for k in raw:
        if k not in RANGE_KEYS:
            raise ConfigError(f"{where}.{k}: unknown key; allowed keys: {', '.join(RANGE_KEYS)}")
    for k in ("low", "high"):
        if k not in raw:
            raise ConfigError(f"{where}.{k}: required key is missing")
    low, high = (float(_coord(raw[k], dim, f"{where}.{k}")) for k in ("low", "high"))
    log, integer = raw.get("log", False), raw.get("integer", False)
    for k, flag in (("log", log), ("integer", integer)):
        if not isinstance(flag, bool):
            raise ConfigError(f"{where}.{k}: expected true or false, got {flag!r}")
    if not high > low:
        raise ConfigError(f"{where}.high: must be > low = {raw['low']!r}, got {raw['high']!r}")
    if log and not low > 0:
        raise ConfigError(f"{where}.low: a log range needs low > 0, got {raw['low']!r}")
    if log and integer:
        raise ConfigError(f"{where}.log: cannot be combined with integer = true")
    if integer:
        values: tuple[Any, ...] = tuple(int(v) for v in rng.integers(math.ceil(low),
                                                                     math.floor(high) + 1,
                                                                     samples))
    elif log:
        values = tuple(float(v) for v in np.exp(rng.uniform(np.log(low), np.log(high), samples)))
    else:
        values = tuple(float(v) for v in rng.uniform(low, high, samples))
    return Parameter(key, values, values, _units(dim), "log" if log else "linear")
