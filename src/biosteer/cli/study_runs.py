"""The runs of a study command (``order``, ``leaders``, ``mmc-noise``, ``propagation``), one by
one: progress on stderr, and each run's result saved as it comes, so that a study stopped part
way (Ctrl-C, a crash, a node's time limit) resumes from where it was.

A run is saved under ``<out>/runs/<key>.nc``, the key a hash of the run's scenario (its TOML,
which holds the seed), of how the command runs it (engine, backend) and of biosteer's version;
a saved run is read back instead of run again. Once the study's own file is written the folder
is removed: a later study runs afresh, so a changed biosteer never hands back an old result
unannounced, while a resumed one says how many runs it took from the folder.
"""

from __future__ import annotations

import hashlib
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import xarray as xr

from biosteer.cli.common import console, progress_bar


class StudyRuns:
    """Counts, times and (with ``folder``) saves the runs of one study.

    Parameters
    ----------
    label : what the progress lines say (the scenario's name).
    total : runs the study makes.
    folder : where each run is saved, or None (runs that return no Dataset to keep).
    tag : how the runs are made, part of each run's key (e.g. ``"engine=large"``).
    update : ``(done, total)`` of a progress bar, or None: a line per run instead.
    """

    def __init__(self, label: str, total: int, folder: Path | None, tag: str = "",
                 update: Callable[[int, int], None] | None = None) -> None:
        self.label, self.total, self.folder, self.tag = label, int(total), folder, tag
        self.done = 0
        self.resumed = 0
        self._update = update
        self._start = time.perf_counter()

    def key(self, case: Any) -> str:
        """The run's file name (without ``.nc``)."""
        from biosteer import __version__

        text = f"biosteer {__version__}\n{self.tag}\n{case.to_toml()}"
        return hashlib.sha256(text.encode()).hexdigest()[:24]

    def wrap(self, run: Callable[..., Any]) -> Callable[..., Any]:
        """``run`` (called with a scenario first), counted, and saved where it returns a
        Dataset and the study has a folder."""
        def counted(case: Any, *args: Any, **kwargs: Any) -> Any:
            path = None if self.folder is None else self.folder / f"{self.key(case)}.nc"
            if path is not None and path.exists():
                from biosteer.io.netcdf import load_result

                result: Any = load_result(path)
                self.resumed += 1
            else:
                result = run(case, *args, **kwargs)
                if path is not None and isinstance(result, xr.Dataset):
                    from biosteer.io.netcdf import save_result

                    save_result(result, path)
            self._count()
            return result

        return counted

    def _count(self) -> None:
        self.done += 1
        if self._update is not None:
            self._update(self.done, self.total)
            return
        spent = time.perf_counter() - self._start
        left = spent / self.done * (self.total - self.done)
        saved = f", {self.resumed} from saved runs" if self.resumed else ""
        console.print(f"{self.label}: {self.done}/{self.total} runs ({_span(spent)}, "
                      f"~{_span(left)} left{saved})", highlight=False)

    def finish(self) -> None:
        """The study is saved: drop its runs."""
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)


def _span(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


@contextmanager
def study_runs(label: str, total: int, out: Path | None, tag: str = "") -> Iterator[StudyRuns]:
    """``StudyRuns`` for a study writing to ``out`` (its runs under ``out / "runs"``; None:
    nothing saved): a progress bar on a terminal, a line per run otherwise (a log file). Says
    first how many runs it makes and where they are kept."""
    folder = None if out is None else out / "runs"
    kept = 0 if folder is None or not folder.is_dir() else len(list(folder.glob("*.nc")))
    where = "" if folder is None else f", each kept in {folder} until the study is saved"
    again = f" ({kept} saved by an unfinished run: resuming)" if kept else ""
    console.print(f"{label}: {total} runs{where}{again}", highlight=False)
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    if console.is_terminal:
        with progress_bar(label, total, unit="runs") as update:
            yield StudyRuns(label, total, folder, tag, update)
    else:
        yield StudyRuns(label, total, folder, tag)
