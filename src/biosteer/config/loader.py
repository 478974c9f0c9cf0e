"""Build frozen dataclasses from TOML tables.

Field metadata drives conversion:

- ``{"unit": Dimension}``: a number (SI) or a quantity string such as ``"60 mm/s"``; for a
  tuple/list field every item is converted.
- ``{"unit_items": (Dimension | None, ...)}``: a list of fixed-length rows (``[[20.0, 1]]``)
  whose columns are converted by position (``None`` leaves a column as it is).
- ``{"choices": (...)}``: the value must be one of them.

Unknown keys are errors naming the key and the allowed ones; errors raised by a dataclass's
``__post_init__`` (messages start with the field name) come back prefixed with the table path.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

from biosteer.config.errors import ConfigError
from biosteer.units import Dimension, UnitError, to_si

T = TypeVar("T")


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _convert(value: Any, meta: Mapping[str, Any], type_hint: Any, where: str) -> Any:
    unit: Dimension | None = meta.get("unit")
    items = meta.get("unit_items")
    if items is not None:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list of rows like {list(items)!r}")
        rows = []
        for r, row in enumerate(value):
            if not isinstance(row, list | tuple) or len(row) != len(items):
                raise ConfigError(f"{where}[{r}]: expected a row of {len(items)} values")
            rows.append(tuple(
                to_si(v, dim, f"{where}[{r}][{c}]") if dim is not None else v
                for c, (v, dim) in enumerate(zip(row, items, strict=True))
            ))
        return tuple(rows)
    if unit is not None:
        try:
            return _to_si_nested(value, unit, where)
        except UnitError as err:
            raise ConfigError(str(err)) from None
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        allowed = ", ".join(repr(c) for c in choices)
        raise ConfigError(f"{where}: {value!r} is not allowed; choose one of {allowed}")
    return _coerce(value, type_hint, where)


def _to_si_nested(value: Any, unit: Dimension, where: str) -> Any:
    if isinstance(value, list | tuple):
        return tuple(_to_si_nested(v, unit, f"{where}[{i}]") for i, v in enumerate(value))
    return to_si(value, unit, where)


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Check a plain value against a simple type hint (int, float, str, bool, tuples)."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0] if errors else f"{where}: unexpected value {value!r}")
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        return tuple(value)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected a whole number, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def load_dataclass(cls: type[T], table: Mapping[str, Any] | None, path: str = "") -> T:
    """Validate ``table`` into an instance of the frozen dataclass ``cls``.

    Parameters
    ----------
    cls : a dataclass type whose fields may carry ``unit``/``unit_items``/``choices`` metadata;
        a field whose type is itself a dataclass is loaded recursively from a sub-table.
    table : the TOML table (``None`` means empty: all defaults).
    path : dotted path of the table, for messages (``"law"``).

    >>> from biosteer.laws.tva import TVAParams
    >>> load_dataclass(TVAParams, {"k": 3, "mu": "1 Hz"}, "law").mu
    1.0
    >>> load_dataclass(TVAParams, {"K": 3}, "law")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    biosteer.config.errors.ConfigError: law.K: unknown key; allowed keys: fallback_tol, k, ...
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    data = dict(table or {})
    if not isinstance(table, Mapping | None):
        raise ConfigError(f"{path or 'table'}: expected a table, got {type(table).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            allowed = ", ".join(sorted(fields))
            raise ConfigError(f"{_join(path, key)}: unknown key; allowed keys: {allowed}")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        where = _join(path, name)
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{where}: required key is missing")
            continue
        hint = hints[name]
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            kwargs[name] = load_dataclass(hint, data[name], where)
        else:
            kwargs[name] = _convert(data[name], f.metadata, hint, where)
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as err:
        raise ConfigError(f"{_join(path, str(err))}" if path else str(err)) from None


def to_table(obj: Any) -> dict[str, Any]:
    """A dataclass instance back to a TOML-ready table (SI numbers, None values dropped)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if value is None:
            continue
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out[f.name] = to_table(value)
        elif isinstance(value, tuple):
            out[f.name] = [list(v) if isinstance(v, tuple) else v for v in value]
        else:
            out[f.name] = value
    return out


def _parse_value(text: str) -> Any:
    """A ``--set`` value: any TOML value (``3``, ``"1 Hz"``, ``[1, 2]``), else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(table: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Return a deep copy of ``table`` with ``key.sub=value`` overrides applied.

    >>> apply_overrides({"law": {"k": 3}}, ["law.k=1", "law.mu=2 Hz"])
    {'law': {'k': 1, 'mu': '2 Hz'}}
    """
    import copy

    out = copy.deepcopy(dict(table))
    for item in overrides:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. law.k=1")
        parts = key.split(".")
        node = out
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {key}: {part!r} is a value, not a table")
            node = child
        node[parts[-1]] = _parse_value(raw.strip())
    return out
