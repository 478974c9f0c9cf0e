"""The Rerun web viewer, served on 127.0.0.1, loaded in headless Chromium, shows the stream.

Chromium talks to us over the DevTools protocol (``websockets``): we load the page with
``renderer=webgl`` (WebGPU crashes in software), block every non-local host, and take
screenshots until the agents' group colour appears. Needs Debian's ``chromium``
(``scripts/system-deps.sh``).
"""

from __future__ import annotations

import base64
import io
import json
import shutil
import subprocess
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from biosteer.runtime.viewer import GROUP_COLOURS, RerunViewer, free_port
from test_ros_procs import stop

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _screenshot(ws_url: str) -> np.ndarray:
    import matplotlib.image as mpimg
    from websockets.sync.client import connect

    with connect(ws_url, max_size=1 << 26, open_timeout=10) as ws:
        ws.send(json.dumps({"id": 1, "method": "Page.captureScreenshot",
                            "params": {"format": "png"}}))
        while True:
            reply = json.loads(ws.recv(timeout=30))
            if reply.get("id") == 1:
                break
    png = base64.b64decode(reply["result"]["data"])
    return np.asarray(mpimg.imread(io.BytesIO(png), format="png"))[..., :3]


def _colour_pixels(image: np.ndarray, rgb: np.ndarray, tol: float = 0.08) -> int:
    return int(np.all(np.abs(image - rgb / 255.0) < tol, axis=-1).sum())


@pytest.mark.slow
@pytest.mark.timeout(240)
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian chromium (scripts/system-deps.sh)")
def test_served_viewer_shows_streamed_agents_in_headless_chromium(tmp_path: Path) -> None:
    names = [f"p{i}" for i in range(1, 9)]
    rrd = tmp_path / "run.rrd"
    viewer = RerunViewer(names, serve=True, rrd=rrd, bounds=(-0.5, 4.5, -2.0, 2.0))
    done = threading.Event()

    def stream() -> None:
        k = 0
        while not done.is_set():
            t = 0.04 * k
            position = np.column_stack([0.5 * np.arange(8), 0.5 * np.sin(0.5 * t + np.arange(8))])
            viewer.log_state(t, position, np.zeros(8), np.zeros(8, dtype=np.int64),
                             theta=np.exp(-t), n_groups=1)
            k += 1
            time.sleep(0.04)

    streamer = threading.Thread(target=stream, daemon=True)
    streamer.start()
    port = free_port()
    cmd = [str(CHROMIUM), "--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
           "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--no-first-run",
           f"--user-data-dir={tmp_path / 'profile'}", f"--remote-debugging-port={port}",
           "--remote-allow-origins=*", "--window-size=1280,800",
           "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1",
           viewer.url + "&renderer=webgl"]
    browser = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    try:
        assert viewer.url.startswith("http://127.0.0.1:")
        end = time.monotonic() + 30
        ws_url = None
        while ws_url is None and time.monotonic() < end:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=2) as r:
                    pages = [p for p in json.load(r) if p.get("type") == "page"]
                ws_url = pages[0]["webSocketDebuggerUrl"] if pages else None
            except OSError:
                time.sleep(0.5)
        assert ws_url is not None, "chromium did not open its debugging port"
        found = 0
        image = None
        end = time.monotonic() + 150
        while time.monotonic() < end:
            time.sleep(5)
            image = _screenshot(ws_url)
            found = _colour_pixels(image, GROUP_COLOURS[0].astype(float))
            if found > 500:
                break
        if image is not None:
            import matplotlib.image as mpimg

            mpimg.imsave(tmp_path / "viewer.png", image)
        assert found > 500, f"too few agent-coloured pixels in the viewer page ({tmp_path})"
    finally:
        done.set()
        streamer.join(5)
        stop(browser)
        viewer.close()
    assert rrd.exists() and rrd.stat().st_size > 1000


def test_run_command_records_the_viewer_stream(tmp_path: Path) -> None:
    """``biosteer run --rrd``: the simulated run replayed into a Rerun recording."""
    from click.testing import CliRunner

    from biosteer.cli import main

    rrd = tmp_path / "flock.rrd"
    result = CliRunner().invoke(main, ["run", "tva-flocking", "--set", "duration=2",
                                       "--no-figures", "--out", str(tmp_path), "--rrd", str(rrd)])
    assert result.exit_code == 0, result.output
    assert rrd.exists() and rrd.stat().st_size > 10_000


SERVE = """
import time
from biosteer.runtime.viewer import RerunViewer
viewer = RerunViewer(["a", "b"], serve=True)
print(viewer.process.pid, flush=True)
time.sleep(60)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.timeout(60)
def test_viewer_server_never_outlives_its_process(tmp_path: Path) -> None:
    import signal
    import sys

    viewer = RerunViewer(["a"], serve=True)
    pid = viewer.process.pid if viewer.process is not None else -1
    assert _alive(pid)
    viewer.close()
    assert not _alive(pid)
    # and when the streaming process is SIGKILLed, its server goes too
    proc = subprocess.Popen([sys.executable, "-c", SERVE], stdout=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        assert proc.stdout is not None
        server = int(proc.stdout.readline())
        assert _alive(server)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        end = time.monotonic() + 10
        while _alive(server) and time.monotonic() < end:
            time.sleep(0.1)
        assert not _alive(server)
    finally:
        stop(proc)
