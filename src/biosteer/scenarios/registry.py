"""The registry of built-in named scenarios.

Built-ins are functions returning TOML text, registered with ``@scenario("name")`` in the
modules that ``_load_builtins`` imports explicitly (no file scanning, no name guessing).
"""

from __future__ import annotations

from collections.abc import Callable

_REGISTRY: dict[str, Callable[[], str]] = {}
_loaded = False


def scenario(name: str) -> Callable[[Callable[[], str]], Callable[[], str]]:
    """Register the decorated function (returning TOML text) as the built-in ``name``."""

    def register(fn: Callable[[], str]) -> Callable[[], str]:
        if name in _REGISTRY and _REGISTRY[name] is not fn:
            raise ValueError(f"scenario {name!r} is registered twice")
        _REGISTRY[name] = fn
        if not fn.__doc__:
            fn.__doc__ = f"The TOML text of the built-in scenario {name!r}."
        return fn

    return register


def _load_builtins() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    from biosteer.scenarios import (  # noqa: F401
        mmc,
        testbed,
        tva,
    )


def builtin_names() -> list[str]:
    """Names of every built-in scenario, sorted."""
    _load_builtins()
    return sorted(_REGISTRY)


def builtin_text(name: str) -> str:
    """The TOML text of the built-in ``name``."""
    _load_builtins()
    if name not in _REGISTRY:
        known = ", ".join(sorted(_REGISTRY))
        raise KeyError(f"scenario: unknown built-in {name!r}; known: {known}")
    return _REGISTRY[name]()
