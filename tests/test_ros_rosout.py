"""/rosout on the real wire (Cyclone DDS, loopback, a domain of the test's own): what biosteer
publishes is what a reader gets, and a failed write never reaches the control loop."""

from __future__ import annotations

import json
import subprocess
import sys

from test_ros_procs import ROOT, dds_env, domain_fixture  # noqa: F401 - the `domain` fixture

ROSOUT_ROUND_TRIP = """
import json, sys, time
from biosteer.runtime import dds
from biosteer.runtime.messages import Log
from biosteer.runtime.rosout import ROSOUT_TOPIC, WARN, INFO, Rosout
from biosteer.runtime.qos import ROSOUT
config = dds.DdsConfig.loopback(int(sys.argv[1]))
dds.configure(config)
dds.set_node("probe_node", "/lab")
failures = []
out = Rosout(config, on_failure=failures.append)
out.log(WARN, "first")
out.log(INFO, "bad \\ud800 text")      # not UTF-8: the write fails
out.log(WARN, "after the failure")    # published
out.log(INFO, "bad again \\ud800")     # counted, not reported twice
try:
    out.log(7, "no such level")
    level_refused = False
except ValueError:
    level_refused = True
# a reader that joins now still gets what was published (transient local)
reader = dds.reader(config, ROSOUT_TOPIC, Log, dds.dds_qos(ROSOUT))
got = []
end = time.monotonic() + 5
while time.monotonic() < end and len(got) < 2:
    got += [(m.level, m.name, m.msg) for m in reader.take(N=10)]
    time.sleep(0.05)
print(json.dumps({"got": got, "failures": failures, "count": out.failures,
                  "level_refused": level_refused}))
"""


def test_rosout_publishes_and_a_failed_write_raises_nothing(domain: int) -> None:
    done = subprocess.run([sys.executable, "-c", ROSOUT_ROUND_TRIP, str(domain)],
                          env=dds_env(domain), capture_output=True, text=True, timeout=60,
                          cwd=ROOT)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["got"] == [[30, "lab.probe_node", "first"],
                             [30, "lab.probe_node", "after the failure"]], result
    assert result["count"] == 2 and len(result["failures"]) == 1, result
    assert result["failures"][0].startswith("lab.probe_node: /rosout: a line could not be "
                                            "published"), result
    assert result["level_refused"]
