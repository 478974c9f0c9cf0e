"""Parameter sweeps: many scenario runs as Dask tasks, summarised into one Zarr store.

``load_sweep`` validates a SWEEP.toml, ``run_sweep`` runs what is not done yet and
``open_results`` reads the store; ``biosteer.sweeps.figures`` draws it. Dask and Zarr are
imported only when a sweep runs or its store is opened.
"""

from biosteer.sweeps.metrics import METRICS, MetricSettings, summarise
from biosteer.sweeps.runner import SummaryRecorder, SweepReport, run_sweep
from biosteer.sweeps.spec import Parameter, Sweep, load_sweep, loads_sweep
from biosteer.sweeps.store import SweepStore, open_results

__all__ = [
    "METRICS",
    "MetricSettings",
    "Parameter",
    "SummaryRecorder",
    "Sweep",
    "SweepReport",
    "SweepStore",
    "load_sweep",
    "loads_sweep",
    "open_results",
    "run_sweep",
    "summarise",
]
