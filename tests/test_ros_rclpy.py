"""biosteer against real ROS 2: rclpy nodes on Fast DDS (rmw_fastrtps_cpp), another DDS vendor.

rclpy comes from the package index as wheels into ``.venv-ros2/`` (``tests/ros2_env.py``; built
on first use, about 30-60 s, then reused). Each test runs biosteer's processes on its own DDS
domain, loopback only, and rclpy with ``ROS_DOMAIN_ID`` = that domain and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
"""

from __future__ import annotations

import json
import math
import signal
import sys
from pathlib import Path

import numpy as np
import pytest

from ros2_env import ros2_python, run_node
from test_ros_bag import read_with_rosbags
from test_ros_procs import (  # noqa: F401 - domain_fixture is the `domain` fixture
    BIOSTEER,
    LAB,
    domain_fixture,
    running,
    stop,
    wait_for,
)

pytestmark = pytest.mark.slow

NAMES = ["p1", "p2", "p3", "p4"]


@pytest.fixture(autouse=True, scope="module")
def _ros2_venv() -> None:
    """The ROS 2 venv exists before any test here starts biosteer's processes. Built inside
    ``run_node`` (30-60 s: a clean clone's first rclpy test, or one waiting on the lock while
    the other worker builds it), it kept a deploy started first waiting for poses past its
    30 s, which failed the rclpy lab test in a clean-clone run."""
    ros2_python()


def _lab(tmp_path: Path, names: list[str]) -> Path:
    """loopback.toml with only ``names`` as robots."""
    text = LAB.read_text().split("[[robots]]")[0]
    path = tmp_path / "lab.toml"
    path.write_text(text + "".join(f'[[robots]]\nname = "{n}"\n' for n in names))
    return path


def test_ros2_graph_lists_biosteer_nodes(domain: int, tmp_path: Path) -> None:
    """rclpy's get_node_names_and_namespaces() (``ros2 node list``, rqt_graph) lists the
    test-bed, deploy and the e-stop with their publishers and subscriptions."""
    lab = _lab(tmp_path, NAMES)
    args = [str(lab), "--set", f"dds.domain_id={domain}"]
    with running([BIOSTEER, "testbed", *args], domain, tmp_path / "tb.log"), \
            running([BIOSTEER, "deploy", *args, "--duration", "0", "--log", ""], domain,
                    tmp_path / "deploy.log"), \
            running([BIOSTEER, "estop", "engage", *args], domain, tmp_path / "estop.log"):
        graph = run_node("rclpy_graph.py", domain, tmp_path, "30", "biosteer_testbed",
                         "biosteer_deploy", "biosteer_estop")
    (tmp_path / "graph.json").write_text(json.dumps(graph, indent=1))
    assert graph["rmw"] == "rmw_fastrtps_cpp"
    nodes = {name for name, _ in graph["nodes"]}  # type: ignore[union-attr]
    assert {"biosteer_testbed", "biosteer_deploy", "biosteer_estop"} <= nodes, graph["nodes"]
    pubs, subs = graph["publishers"], graph["subscriptions"]
    assert isinstance(pubs, dict) and isinstance(subs, dict)

    def topics(table: list[list[object]]) -> dict[str, list[str]]:
        return {str(t): list(types) for t, types in table}  # type: ignore[call-overload]

    for name in NAMES:
        assert topics(pubs["biosteer_testbed"])[f"/{name}/pose"] == [
            "geometry_msgs/msg/PoseStamped"]
        assert topics(pubs["biosteer_testbed"])[f"/{name}/sonar"] == ["sensor_msgs/msg/Range"]
        assert topics(subs["biosteer_testbed"])[f"/{name}/cmd_vel"] == [
            "geometry_msgs/msg/Twist"]
        assert topics(pubs["biosteer_deploy"])[f"/{name}/cmd_vel"] == [
            "geometry_msgs/msg/Twist"]
        assert f"/{name}/pose" in topics(subs["biosteer_deploy"])
        assert f"/{name}/sonar" in topics(subs["biosteer_deploy"])
    assert topics(subs["biosteer_deploy"])["/estop"] == ["std_msgs/msg/Bool"]
    assert topics(pubs["biosteer_deploy"])["/rosout"] == ["rcl_interfaces/msg/Log"]
    assert topics(pubs["biosteer_estop"])["/estop"] == ["std_msgs/msg/Bool"]
    assert "ros_discovery_info" not in str(pubs)


@pytest.mark.parametrize("pose_qos", ["reliable", "best_effort"])
def test_rclpy_lab_drives_deploy(domain: int, tmp_path: Path, pose_qos: str) -> None:
    """An rclpy node plays the lab: it publishes each robot's PoseStamped (rclpy's default
    reliable QoS, or best effort), drives simulated robots with the Twist deploy sends, and the
    flock aligns; its transient-local e-stop stops every robot."""
    lab = _lab(tmp_path, NAMES)
    log = tmp_path / "deploy.log"
    bag = tmp_path / ("run.mcap" if pose_qos == "reliable" else "run")  # file; rosbag2 folder
    with running([BIOSTEER, "deploy", str(lab), "--set", f"dds.domain_id={domain}",
                  "--duration", "0", "--log", str(bag)], domain, log) as deploy:
        result = run_node("rclpy_lab.py", domain, tmp_path, ",".join(NAMES), pose_qos, "10")
        code = stop(deploy, signal.SIGINT, timeout=20)
    text = log.read_text()
    (tmp_path / "lab.json").write_text(json.dumps(result, indent=1))
    assert code == 0, text[-2000:]
    commands = result["commands"]
    assert isinstance(commands, list) and min(commands) >= 150, result  # 25 Hz for >= 10 s
    p0, p1 = result["polarization_start"], result["polarization_before_estop"]
    assert isinstance(p0, float) and isinstance(p1, float)
    assert p0 < 0.8 and p1 > 0.98, result
    after = result["after_estop"]
    assert isinstance(after, dict) and after["commands"] > 0 and after["non_zero"] == 0, result
    assert "e-stop engaged" in text or "estop" in text.lower(), text[-2000:]
    stopped = [ln for ln in text.splitlines() if ln.startswith("stopped by e-stop")]
    assert stopped and int(stopped[0].split()[-1]) > 0, text[-2000:]
    ticks = [ln for ln in text.splitlines() if ln.startswith("ticks ")]
    types, counts, _ = read_with_rosbags(bag)  # deploy's log, as rosbags reads it
    assert set(types) == {f"/{n}/{t}" for n in NAMES for t in ("pose", "cmd_vel")} | {
        "/biosteer/tick"}
    assert types["/p1/cmd_vel"] == "geometry_msgs/msg/Twist"
    assert types["/biosteer/tick"] == "biosteer_msgs/msg/Tick"
    assert set(counts.values()) == {int(ticks[0].split()[-1])}, (counts, ticks)


def test_rclpy_console_reads_deploys_notices_on_rosout(domain: int, tmp_path: Path) -> None:
    """deploy logs to /rosout as a ROS 2 node does: an rclpy subscriber (rqt_console's QoS)
    that joins after deploy started still gets its drivers' warning (transient local), then
    the e-stop it engages itself, as WARN lines under deploy's node name."""
    from biosteer.runtime.deploy import DRIVER_WARNING

    lab = _lab(tmp_path, NAMES)
    args = [str(lab), "--set", f"dds.domain_id={domain}"]
    deploy_log = tmp_path / "deploy.log"
    with running([BIOSTEER, "testbed", *args], domain, tmp_path / "tb.log"), \
            running([BIOSTEER, "deploy", *args, "--duration", "0", "--log", ""], domain,
                    deploy_log) as deploy:
        # its first tick comes after the warning went to /rosout (a fixed sleep was too
        # short on a loaded machine: deploy then published after the listener joined)
        wait_for(lambda: "tick 0," in deploy_log.read_text(), 60, "deploy's first tick")
        result = run_node("rclpy_rosout.py", domain, tmp_path, "biosteer_deploy", "6")
        code = stop(deploy, signal.SIGINT, timeout=20)
    text = deploy_log.read_text()
    (tmp_path / "rosout.json").write_text(json.dumps(result, indent=1))
    assert code == 0, text[-2000:]
    lines = result["lines"]
    assert isinstance(lines, list), result
    said = [(line["level"], line["msg"]) for line in lines]
    assert (30, DRIVER_WARNING) in said, said
    first = next(line for line in lines if line["msg"] == DRIVER_WARNING)
    assert first["stamp"] < result["listener_started"], result  # sent before it joined
    estop = [level for level, msg in said if "e-stop" in msg]
    assert estop and set(estop) == {30}, said
    assert "e-stop" in text  # the same line on the operator's terminal


SONAR_READER = """
import json, math, os, sys, time
import numpy as np
from biosteer.runtime import dds
from biosteer.runtime.lab import load_lab
from biosteer.runtime.ros2_backend import Ros2Backend
lab = load_lab(sys.argv[1], ["dds.domain_id=" + sys.argv[2]])
dds.configure(lab.dds)
backend = Ros2Backend(lab.robots[:1], lab.dds, n_sonar=4, estop_topic="")  # deploy's reader
print("reading", file=sys.stderr, flush=True)
rows, polled = [], []
end = time.monotonic() + 60.0
while time.monotonic() < end and not os.path.exists(sys.argv[3]):
    row = backend.read_ranges()[0]
    polled.append(time.monotonic())
    rows.append([float(v) if math.isfinite(v) else "inf" for v in row])
    time.sleep(0.04)
print(json.dumps({"rows": rows, "polled": polled}))
"""


def test_biosteer_reads_the_sonar_of_a_ros2_robot(domain: int, tmp_path: Path) -> None:
    """A robot driver's sonar ring (an rclpy publisher of this distro's sensor_msgs/Range:
    Kilted's, with its `variance` field) reaches deploy's ``read_ranges``, each sonar's range
    where it belongs: otherwise sonar avoidance would be off without a word."""
    import subprocess

    from test_ros_procs import ROOT, dds_env

    lab = _lab(tmp_path, NAMES)  # K = 3 needs four robots; p1's sonar is read
    done = tmp_path / "driver-done"
    with (tmp_path / "reader.log").open("w") as err:
        reader = subprocess.Popen([sys.executable, "-c", SONAR_READER, str(lab), str(domain),
                                   str(done)], env=dds_env(domain), stdout=subprocess.PIPE,
                                  stderr=err, text=True, cwd=ROOT)
        wait_for(lambda: "reading" in (tmp_path / "reader.log").read_text(), 60,
                 "the sonar reader")
        sent = run_node("rclpy_sonar.py", domain, tmp_path, "p1", "4", "5")
        done.touch()
        out, _ = reader.communicate(timeout=30)
    assert reader.returncode == 0, (tmp_path / "reader.log").read_text()[-2000:]
    got = json.loads(out.strip().splitlines()[-1])
    rows, polled = got["rows"], np.asarray(got["polled"])
    assert isinstance(sent["sent"], int) and sent["sent"] >= 100, sent
    assert isinstance(sent["first"], float) and isinstance(sent["last"], float), sent
    want = ["inf", *(float(np.float32(0.25 + 0.1 * k)) for k in (1, 2, 3))]
    whole = np.array([row == want for row in rows])
    # none shows anything else than the ring, and from the first whole ring the reader saw (the
    # two found each other) to the driver's last, the polls show the whole ring: discovery may
    # take a while (0-1.1 s here, idle or beside two busy loops), but not half of the driver's 5 s
    assert all(v == "inf" or v in want for row in rows for v in row), rows[::10]
    assert whole.any(), (sent, rows[::10])
    seen = polled[np.argmax(whole)]
    assert seen < sent["first"] + 2.5, (seen - sent["first"], sent)
    span = (polled >= seen) & (polled <= sent["last"])
    assert span.sum() >= 25 and whole[span].mean() >= 0.9, (whole[span].mean(), sent)


def test_deploy_holds_a_robot_whose_rclpy_sonar_driver_dies(domain: int, tmp_path: Path) -> None:
    """p1's sonar comes from an rclpy driver of its own (the test-bed's other robots keep
    theirs): deploy holds p1 still until the driver is heard, drives it while it is, and
    holds it again within the sonar's 1 s age once the driver is killed (SIGKILL: it just
    stops), saying so; the other robots drive on. Without this the avoidance of a robot
    whose sonar driver died would be blind without a word."""
    import os
    import subprocess
    import time

    from ros2_env import NODES, ros2_env
    from test_safety_wire import cmd_probe, read_probe

    tb_lab = _lab(tmp_path, NAMES)
    text = tb_lab.read_text().replace('[[robots]]\nname = "p1"\n',
                                      '[[robots]]\nname = "p1"\nsonar_topic = "/p1x/sonar"\n')
    assert "/p1x/sonar" in text
    lab = tmp_path / "deploy-lab.toml"
    lab.write_text(text)
    args = ["--set", f"dds.domain_id={domain}"]
    log = tmp_path / "deploy.log"
    with running([BIOSTEER, "testbed", str(tb_lab), *args], domain, tmp_path / "tb.log"), \
            running(cmd_probe(domain), domain, tmp_path / "p1.probe"), \
            running(cmd_probe(domain, "/p2/cmd_vel"), domain, tmp_path / "p2.probe"), \
            running([BIOSTEER, "deploy", str(lab), *args, "--duration", "0", "--log", ""],
                    domain, log) as deploy:
        wait_for(lambda: len(read_probe(tmp_path / "p1.probe")) > 75, 60, "deploy's commands")
        with (tmp_path / "driver.log").open("w") as err:
            driver = subprocess.Popen([str(ros2_python()), str(NODES / "rclpy_sonar.py"), "p1x",
                                       "8", "60"], env=ros2_env(domain, tmp_path),
                                      stdout=subprocess.DEVNULL, stderr=err, cwd=tmp_path)
            started = time.monotonic()
            try:
                wait_for(lambda: np.any(read_probe(tmp_path / "p1.probe")[:, 1] > 0), 30,
                         "p1 driven once its sonar is heard")
                time.sleep(4.0)
                killed = time.monotonic()
                os.kill(driver.pid, signal.SIGKILL)
                driver.wait(10)
                time.sleep(3.0)
            finally:
                if driver.poll() is None:
                    driver.kill()
        code = stop(deploy, signal.SIGINT, timeout=20)
    text = log.read_text()
    assert code == 0, text[-2000:]
    p1, p2 = read_probe(tmp_path / "p1.probe"), read_probe(tmp_path / "p2.probe")
    moving = p1[:, 1] > 0
    assert not moving[p1[:, 0] < started].any(), "p1 held before its sonar was heard"
    driven = (p1[:, 0] > started) & (p1[:, 0] < killed)
    assert moving[driven].mean() > 0.5, "p1 driven while its sonar is heard"
    late = p1[:, 0] > killed + 1.0 + 0.3  # the sonar's age, and a poll and a tick to spare
    assert late.sum() > 40 and not moving[late].any(), p1[late][:5]
    assert (p2[p2[:, 0] > killed + 1.3, 1] > 0).mean() > 0.9, "p2 (its sonar alive) drives on"
    assert "deploy: p1: its sonar went silent; held still" in text, text[-3000:]
    assert "p1: no sonar reading in" in text, text[-3000:]  # before the driver started
    held = [ln for ln in text.splitlines() if ln.startswith("held, no sonar (ticks)")]
    assert held and "p1 " in held[0] and "p2" not in held[0], held


@pytest.fixture(name="client", scope="module")
def client_fixture(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """What an rclpy client of ``biosteer testbed`` received while commanding p1 for 3 s."""
    from test_ros_procs import claim_domain

    tmp_path = tmp_path_factory.mktemp("client")
    lab = _lab(tmp_path, NAMES)
    with claim_domain() as domain, running(
            [BIOSTEER, "testbed", str(lab), "--set", f"dds.domain_id={domain}"], domain,
            tmp_path / "tb.log"):
        result = run_node("rclpy_testbed_client.py", domain, tmp_path, ",".join(NAMES), "3")
    (tmp_path / "client.json").write_text(json.dumps(result, indent=1))
    return result


def test_rclpy_client_of_testbed(client: dict[str, object]) -> None:
    """An rclpy node receives the test-bed's poses (best effort), and the robot it commands
    (rclpy's default QoS) moves as commanded while the others stay still."""
    poses, first, last = client["poses"], client["first"], client["last"]
    assert isinstance(poses, dict) and isinstance(first, dict) and isinstance(last, dict)
    for name in NAMES:
        assert poses[name] >= 200, poses  # 100 Hz for >= 3 s
    (x0, y0, h0), (x1, y1, h1) = first["p1"], last["p1"]
    assert 0.3 < ((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5 < 0.8  # 0.2 m/s for ~3 s
    turned = (h1 - h0 + math.pi) % (2 * math.pi) - math.pi
    assert 0.5 < turned < 1.2  # 0.3 rad/s for ~3 s
    for name in NAMES[1:]:
        (xa, ya, _), (xb, yb, _) = first[name], last[name]
        assert ((xb - xa) ** 2 + (yb - ya) ** 2) ** 0.5 < 0.02  # not commanded: still


@pytest.mark.xfail(strict=True, reason=(
    "the wheels are ROS 2 Kilted, whose sensor_msgs/Range has a `variance` field; biosteer "
    "writes the Humble/Jazzy layout (docs/ros2.md), which a Kilted reader drops"))
def test_rclpy_client_receives_testbed_sonar(client: dict[str, object]) -> None:
    """Every sonar of every robot reaches the rclpy node (``frame_id`` ``<robot>/sonar_<k>``)."""
    sonar = client["sonar"]
    assert isinstance(sonar, dict)
    for name in NAMES:
        assert sonar[name] == [f"{name}/sonar_{k}" for k in range(8)], sonar


if sys.platform != "linux":  # pragma: no cover
    pytest.skip("the ROS 2 wheels are Linux only", allow_module_level=True)
