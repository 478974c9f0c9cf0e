"""Per-run summary metrics of a sweep: pure functions of a result Dataset.

Every metric reads only the recorded time series ``flock_contrast`` (Theta(t) = sum_i Theta_i),
``polarization`` and ``n_groups`` (TVA diagnostics, see ``biosteer.laws.tva``), so the same
functions serve a full trajectory and the scalar-only record a sweep keeps
(``biosteer.sweeps.runner.SummaryRecorder``).

>>> import numpy as np, xarray as xr
>>> ds = xr.Dataset({"flock_contrast": ("time", [4.0, 0.5, 0.001, 0.0]),
...                  "polarization": ("time", [0.2, 0.9, 1.0, 1.0]),
...                  "n_groups": ("time", [1, 1, 2, 2])},
...                 coords={"time": [0.0, 1.0, 2.0, 3.0], "agent": np.arange(4)})
>>> summarise(ds, MetricSettings(align_threshold=0.01))
{'final_contrast': 0.0, 'final_polarization': 1.0, 'n_groups': 2, 'time_to_align': 2.0, \
'split': True}
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import xarray as xr

ALIGN_ON = ("mean", "sum")


@dataclass(frozen=True)
class MetricSettings:
    """``[metrics]`` of a sweep file.

    Attributes
    ----------
    names : metrics to keep, a subset of ``METRICS`` (default: all of them).
    align_threshold : float, dimensionless: the flock counts as aligned while its contrast is
        at or below this value.
    align_on : "mean" compares ``Theta(t) / n`` (comparable across flock sizes), "sum"
        compares ``Theta(t)`` itself.
    """

    names: tuple[str, ...] = ()
    align_threshold: float = 0.01
    align_on: str = field(default="mean", metadata={"choices": ALIGN_ON})

    def __post_init__(self) -> None:
        unknown = [n for n in self.names if n not in METRICS]
        if unknown:
            raise ValueError(
                f"names: unknown metric {unknown[0]!r}; choose from {', '.join(METRICS)}"
            )
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"names: a metric is listed twice in {list(self.names)!r}")
        if not self.align_threshold > 0:
            raise ValueError(f"align_threshold: must be > 0, got {self.align_threshold!r}")
        if self.align_on not in ALIGN_ON:
            raise ValueError(f"align_on: choose one of {', '.join(ALIGN_ON)}")

    @property
    def selected(self) -> tuple[str, ...]:
        """The metric names in force (all of ``METRICS`` when ``names`` is empty)."""
        return self.names or tuple(METRICS)


def _series(ds: xr.Dataset, name: str) -> np.ndarray:
    if name not in ds:
        raise KeyError(
            f"{name}: the result has no such variable; sweep metrics need the TVA law's "
            f"diagnostics (flock_contrast, polarization, n_groups)"
        )
    return np.asarray(ds[name].values)


def final_contrast(ds: xr.Dataset, settings: MetricSettings) -> float:
    """Theta at the last recorded time, ``sum_i Theta_i`` (dimensionless, in [0, 2n])."""
    return float(_series(ds, "flock_contrast")[-1])


def final_polarization(ds: xr.Dataset, settings: MetricSettings) -> float:
    """``|mean_i x_i|`` at the last recorded time (1 = one common heading)."""
    return float(_series(ds, "polarization")[-1])


def final_groups(ds: xr.Dataset, settings: MetricSettings) -> int:
    """Number of connected groups of the symmetrised K-NN graph at the last recorded time."""
    return int(_series(ds, "n_groups")[-1])


def time_to_align(ds: xr.Dataset, settings: MetricSettings) -> float:
    """Seconds from the start until the contrast goes below the threshold for good.

    The contrast is ``Theta(t) / n`` (``align_on = "mean"``) or ``Theta(t)`` ("sum"). The
    result is the first recorded time from which every later record is ``<= align_threshold``,
    measured from the first record; 0 if aligned from the start, NaN if not aligned at the end.
    Its resolution is the record interval (``dt * record_every``).
    """
    theta = _series(ds, "flock_contrast").astype(float)
    if settings.align_on == "mean":
        theta = theta / ds.sizes["agent"]
    time = np.asarray(ds["time"].values, dtype=float)
    aligned = theta <= settings.align_threshold
    if not aligned[-1]:
        return float("nan")
    unaligned = np.nonzero(~aligned)[0]
    first = 0 if unaligned.size == 0 else int(unaligned[-1]) + 1
    return float(time[first] - time[0])


def split(ds: xr.Dataset, settings: MetricSettings) -> bool:
    """Whether the flock ends in more than one group."""
    return final_groups(ds, settings) > 1


class Metric(NamedTuple):
    """A summary metric: its function, the dtype it is stored with, its attributes and the
    law diagnostics it reads (``polarization`` is recorded for every law)."""

    fn: Callable[[xr.Dataset, MetricSettings], Any]
    dtype: type
    attrs: dict[str, str]
    needs: tuple[str, ...] = ()


METRICS: dict[str, Metric] = {
    "final_contrast": Metric(final_contrast, np.float64,
                             {"units": "1", "long_name": "Theta = sum_i Theta_i at the end"},
                             ("flock_contrast",)),
    "final_polarization": Metric(final_polarization, np.float64,
                                 {"units": "1", "long_name": "|mean_i x_i| at the end"}),
    "n_groups": Metric(final_groups, np.int64,
                       {"units": "1", "long_name": "number of groups at the end"},
                       ("n_groups",)),
    "time_to_align": Metric(time_to_align, np.float64,
                            {"units": "s", "long_name": "time until aligned for good, "
                             "NaN = not aligned at the end"}, ("flock_contrast",)),
    "split": Metric(split, np.bool_, {"long_name": "more than one group at the end"},
                    ("n_groups",)),
}


def summarise(ds: xr.Dataset, settings: MetricSettings) -> dict[str, float | int | bool]:
    """The selected metrics of one result, as plain Python scalars."""
    return {name: METRICS[name].fn(ds, settings) for name in settings.selected}
