"""A live web viewer on Rerun, served on 127.0.0.1 only, and ``.rrd`` recordings.

``rerun.serve_grpc()`` / ``serve_web_viewer()`` listen on every interface and cannot be told
otherwise, so the viewer runs the ``rerun`` CLI bundled with ``rerun-sdk``
(``rerun --serve-web --bind 127.0.0.1 --port P --web-viewer-port W``) as a child process and
this process streams to it with ``connect_grpc``. Open ``RerunViewer.url`` in a browser
(headless Chromium needs ``&renderer=webgl``).

Streamed per tick (timeline ``t``, s): ``world/agents`` points coloured by group with labels,
``world/headings`` arrows (length ``arrow_length`` m; y is mirrored because Rerun's 2D views
point y down, so the world ENU frame reads as a map with north up), ``metrics/theta`` (Theta(t)),
``metrics/polarization``, ``metrics/n_groups``.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from biosteer.robots.protocol import PoseBatch

GROUP_COLOURS = np.array([
    [230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48], [145, 30, 180],
    [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128],
], dtype=np.uint8)
"""RGB of group 0, 1, ... (cycled)."""


def _blueprint(bounds: tuple[float, float, float, float] | None) -> Any:
    """The layout: the flock on the left (``bounds`` (x_min, x_max, y_min, y_max) m, or
    automatic), Theta, polarization and groups stacked on the right."""
    import rerun.blueprint as rrb

    visual = None if bounds is None else rrb.VisualBounds2D(
        x_range=(bounds[0], bounds[1]), y_range=(-bounds[3], -bounds[2]))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="world", name="flock (m, world frame)",
                              visual_bounds=visual),
            rrb.Vertical(rrb.TimeSeriesView(origin="metrics/theta", name="Theta(t)"),
                         rrb.TimeSeriesView(origin="metrics/polarization", name="polarization"),
                         rrb.TimeSeriesView(origin="metrics/n_groups", name="groups")),
            column_shares=[2, 1]),
        collapse_panels=True)


def free_port() -> int:
    """An unused TCP port on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rerun_executable() -> str:
    """The ``rerun`` viewer binary of rerun-sdk (``rerun_cli/rerun``; else the ``rerun``
    command next to this Python or on PATH). The binary itself, not the Python wrapper that
    execs it as a grandchild, so that stopping the child stops the server."""
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        binary = Path(spec.origin).with_name("rerun")
        if binary.exists():
            return str(binary)
    local = Path(sys.executable).with_name("rerun")
    if local.exists():
        return str(local)
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("viewer: the `rerun` command of rerun-sdk is not installed "
                                "(pip install 'biosteer[viewer]')")
    return found


def _die_with_parent() -> None:
    """In the child before exec (Linux): SIGTERM it when this process dies, even by SIGKILL."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGTERM))


def _wait_port(port: int, timeout: float, proc: subprocess.Popen[bytes]) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"viewer: rerun exited with code {proc.returncode}")
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise TimeoutError(f"viewer: rerun did not listen on 127.0.0.1:{port} within {timeout} s")


class RerunViewer:
    """Streams a flock to a Rerun web viewer on 127.0.0.1 and/or an ``.rrd`` file.

    Parameters
    ----------
    names : agent names (labels).
    serve : start the local web viewer (``False``: only record to ``rrd``).
    rrd : path of an ``.rrd`` recording, or None.
    grpc_port, web_port : TCP ports (0 = pick free ones).
    arrow_length : m, heading arrow length.
    bounds : (x_min, x_max, y_min, y_max) m shown by the flock view (None: automatic).
    application_id : Rerun application id.
    """

    def __init__(self, names: Sequence[str], *, serve: bool = True, rrd: str | Path | None = None,
                 grpc_port: int = 0, web_port: int = 0, arrow_length: float = 0.3,
                 bounds: tuple[float, float, float, float] | None = None,
                 application_id: str = "biosteer") -> None:
        import rerun as rr

        if not serve and rrd is None:
            raise ValueError("viewer: nothing to do (serve = False and no rrd path)")
        self._rr = rr
        self.names = list(names)
        self.arrow_length = arrow_length
        self.process: subprocess.Popen[bytes] | None = None
        self.grpc_port = grpc_port or free_port()
        self.web_port = web_port or free_port()
        sinks: list[Any] = []
        if serve:
            cmd = [rerun_executable(), "--serve-web", "--bind", "127.0.0.1",
                   "--port", str(self.grpc_port), "--web-viewer-port", str(self.web_port)]
            self.process = subprocess.Popen(cmd, stdin=subprocess.DEVNULL,
                                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                            start_new_session=True, preexec_fn=_die_with_parent)
            try:
                _wait_port(self.grpc_port, 30.0, self.process)
            except BaseException:
                self._kill()
                raise
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"))
        if rrd is not None:
            Path(rrd).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(rrd)))
        self.recording = rr.RecordingStream(application_id)
        self.recording.set_sinks(*sinks)
        self.recording.send_blueprint(_blueprint(bounds))
        # series in greys, so that the group colours only mark agents
        for path, colour in (("metrics/theta", (20, 20, 20)),
                             ("metrics/polarization", (110, 110, 110)),
                             ("metrics/n_groups", (170, 170, 170))):
            self.recording.log(path, rr.SeriesLines(colors=[colour], names=path.split("/")[-1]),
                               static=True)

    @property
    def url(self) -> str:
        """The viewer page, connected to this stream."""
        return (f"http://127.0.0.1:{self.web_port}/?url=rerun%2Bhttp://127.0.0.1:"
                f"{self.grpc_port}/proxy")

    def log_state(self, t: float, position: NDArray[np.float64], heading: NDArray[np.float64],
                  group: NDArray[np.int64] | None = None, theta: float | None = None,
                  polarization: float | None = None, n_groups: int | None = None) -> None:
        """One frame: positions (n, 2) m, headings (n,) rad, groups (n,), Theta, polarization."""
        rr, rec = self._rr, self.recording
        rec.set_time("t", duration=float(t))
        # Rerun's 2D views point y down (image convention): mirror y to show ENU as a map
        pos = np.asarray(position, dtype=float)[:, :2] * np.array([1.0, -1.0])
        head = -np.asarray(heading, dtype=float)
        g = np.zeros(len(pos), dtype=np.int64) if group is None else np.asarray(group)
        colours = GROUP_COLOURS[g % len(GROUP_COLOURS)]
        rec.log("world/agents", rr.Points2D(pos, colors=colours, radii=0.08,
                                            labels=self.names[: len(pos)]))
        vectors = self.arrow_length * np.column_stack([np.cos(head), np.sin(head)])
        rec.log("world/headings", rr.Arrows2D(vectors=vectors, origins=pos, colors=colours))
        pol = (float(np.linalg.norm(np.column_stack([np.cos(head), np.sin(head)]).mean(axis=0)))
               if polarization is None else polarization)
        rec.log("metrics/polarization", rr.Scalars(pol))
        if theta is not None:
            rec.log("metrics/theta", rr.Scalars(float(theta)))
        if n_groups is not None:
            rec.log("metrics/n_groups", rr.Scalars(float(n_groups)))

    def log_tick(self, t: float, poses: PoseBatch, diagnostics: Mapping[str, Any]) -> None:
        """Stream one control tick (a ``TickRecord``'s poses and diagnostics)."""
        def value(name: str) -> Any:
            d = diagnostics.get(name)
            return None if d is None else getattr(d, "values", d)

        group = value("group")
        theta = value("flock_contrast")
        n_groups = value("n_groups")
        self.log_state(t, poses.position, poses.heading,
                       None if group is None else np.asarray(group, dtype=np.int64),
                       None if theta is None else float(theta), None,
                       None if n_groups is None else int(n_groups))

    def log_dataset(self, ds: Any) -> None:
        """Replay a results Dataset (``position``, ``tangent``, optional ``group``,
        ``flock_contrast``, ``polarization``), planar projection of 3D runs."""
        pos = np.asarray(ds["position"].values, dtype=float)[..., :2]
        tan = np.asarray(ds["tangent"].values, dtype=float)[..., :2]
        head = np.arctan2(tan[..., 1], tan[..., 0])
        times = np.asarray(ds["time"].values, dtype=float)
        group = ds["group"].values if "group" in ds else None
        theta = ds["flock_contrast"].values if "flock_contrast" in ds else None
        pol = ds["polarization"].values if "polarization" in ds else None
        for k, t in enumerate(times):
            self.log_state(float(t), pos[k], head[k],
                           None if group is None else group[k],
                           None if theta is None else float(theta[k]),
                           None if pol is None else float(pol[k]))

    def _kill(self) -> None:
        """Stop the viewer server's whole process group."""
        if self.process is None or self.process.poll() is not None:
            return
        for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, sig)
            try:
                self.process.wait(wait)
                return
            except subprocess.TimeoutExpired:
                continue

    def close(self, keep_serving: bool = False) -> None:
        """Flush the stream; stop the served viewer unless ``keep_serving``."""
        self.recording.flush(timeout_sec=10.0)
        if not keep_serving:
            self.recording.disconnect()
            self._kill()

    def __enter__(self) -> RerunViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
