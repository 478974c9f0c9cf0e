"""Built-in scenarios of the paper's robot experiments (section 5), for the test-bed.

All run at 25 Hz on Pioneer 3-DX robots. TVA: mu = 1 Hz, nu = 60 mm/s, sonar avoidance under
300 mm with omega_sat = 50 deg/s. MMC: mu = 0.001 /mm, nu = 200 mm/s (k_d = 1e-15 mm^-6 s^3
for the dissipative law), the MMC built-ins' start, sonar avoidance off (the paper describes it
for the TVA experiments only). Random starts are drawn from ``seed``
(``biosteer run tva-experiment-1 --set seed=7``).
"""

from __future__ import annotations

import tomllib

import tomli_w

from biosteer.scenarios.registry import scenario

_TVA_TESTBED = """
[testbed]
backend = "kinematic"
rate_hz = "25 Hz"
turn_rate_max = "50 deg/s"
sonar_trigger = "300 mm"
sonar_avoid = true
arena = ["12 m", "12 m"]
"""


def _mmc_on_robots(source: str, name: str, description: str) -> str:
    """The MMC built-in ``source`` (parameters kept in one place) with a ``[testbed]`` table."""
    from biosteer.scenarios import mmc

    table = tomllib.loads(getattr(mmc, source)())
    table["name"] = name
    table["description"] = description
    table["testbed"] = {"backend": "kinematic", "rate_hz": 25.0, "sonar_avoid": False}
    return tomli_w.dumps(table)


@scenario("mmc-pure-robots")
def mmc_pure_robots() -> str:
    """Pure MMC (paper Fig. mmc_traj) on two robots."""
    return _mmc_on_robots("mmc_pure", "mmc-pure-robots",
                          "Pure MMC on two Pioneer 3-DX robots (paper Fig. mmc_traj)")


@scenario("mmc-dissipative-robots")
def mmc_dissipative_robots() -> str:
    """Dissipative MMC (paper Fig. mmc_dis) on two robots."""
    return _mmc_on_robots("mmc_dissipative", "mmc-dissipative-robots",
                          "Dissipative MMC on two Pioneer 3-DX robots (paper Fig. mmc_dis)")


@scenario("tva-experiment-1")
def tva_experiment_1() -> str:
    """TVA Experiment 1: 8 robots, K = 3, random start in a 3 m box."""
    return """
name = "tva-experiment-1"
description = "TVA Experiment 1: 8 robots, K = 3, arbitrary start; flocking in one common heading"
dimension = 2
n_agents = 8
duration = "60 s"
dt = "0.04 s"
seed = 1

[law]
name = "tva"
k = 3
mu = "1 Hz"

[speed]
value = "60 mm/s"

[initial]
placement = "box"
size = "3 m"
heading = "random"
""" + _TVA_TESTBED + """min_separation = "0.8 m"
"""


@scenario("tva-experiment-2")
def tva_experiment_2() -> str:
    """TVA Experiment 2: 8 robots, K = 1, three nearby clusters."""
    return """
name = "tva-experiment-2"
description = "TVA Experiment 2: 8 robots, K = 1, three nearby sub-clusters that split apart"
dimension = 2
n_agents = 8
duration = "60 s"
dt = "0.04 s"
seed = 1

[law]
name = "tva"
k = 1
mu = "1 Hz"

[speed]
value = "60 mm/s"

[initial]
placement = "clusters"
clusters = 3
radius = "0.5 m"
separation = "2.2 m"
heading_unit = "deg"
cluster_headings = [30, 150, 270]
spread = "40 deg"
""" + _TVA_TESTBED + """min_separation = "0.65 m"
"""


@scenario("tva-experiment-3")
def tva_experiment_3() -> str:
    """TVA Experiment 3: 6 robots, K 3 -> 1 at 20 s, a predator."""
    return """
name = "tva-experiment-3"
description = "TVA Experiment 3: 6 robots, K = 3 -> 1 at 20 s, a predator attacks; two groups"
dimension = 2
n_agents = 6
duration = "60 s"
dt = "0.04 s"
seed = 1

[law]
name = "tva"
k = 3
mu = "1 Hz"
k_schedule = [["20 s", 1]]

[speed]
value = "60 mm/s"

[initial]
placement = "disc"
radius = "1.1 m"
heading = "aligned"
mean_heading = "0 deg"
spread = "60 deg"
""" + _TVA_TESTBED + """min_separation = "0.75 m"

[testbed.predator]
enabled = true
mode = "pursue"
start = ["4.0 m", "0 m"]
heading = "180 deg"
speed = "120 mm/s"
start_time = "14 s"
pass_radius = "0.3 m"
standoff = "0.56 m"
visible_to_flock = false
"""
