"""Shared matplotlib setup: a headless backend and the palette for agents and groups."""

from __future__ import annotations

from typing import Any


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def agent_colours(n: int) -> list[Any]:
    """``n`` distinguishable colours."""
    plt = pyplot()
    cmap = plt.get_cmap("tab10" if n <= 10 else "turbo")
    return [cmap(i % 10) if n <= 10 else cmap(i / max(n - 1, 1)) for i in range(n)]
