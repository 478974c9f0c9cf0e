"""Built-in TVA scenarios (paper section 4: mu = 1 Hz, nu = 60 mm/s)."""

from biosteer.scenarios.registry import scenario


@scenario("tva-flocking")
def tva_flocking() -> str:
    return """
name = "tva-flocking"
description = "Experiment 1 in simulation: 8 agents, K = 3, arbitrary start; one common heading"
dimension = 2
n_agents = 8
duration = "40 s"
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
size = "1.5 m"
heading = "random"
"""


@scenario("tva-splitting")
def tva_splitting() -> str:
    return """
name = "tva-splitting"
description = "Experiment 2 in simulation: 8 agents, K = 1, three sub-clusters that split apart"
dimension = 2
n_agents = 8
duration = "40 s"
dt = "0.04 s"

[law]
name = "tva"
k = 1
mu = "1 Hz"

[speed]
value = "60 mm/s"

[initial]
placement = "explicit"
length_unit = "mm"
positions = [[0, 800], [150, 900], [-150, 900],
             [-693, -400], [-843, -350], [-743, -550],
             [693, -400], [843, -450]]
heading = "explicit"
heading_unit = "deg"
headings = [80, 100, 95, 200, 220, 215, 320, 340]
"""


@scenario("tva-two-agent")
def tva_two_agent() -> str:
    return """
name = "tva-two-agent"
description = "Two planar agents: Theta(t) = 2 exp(-4 mu t) / (C + exp(-4 mu t))"
dimension = 2
n_agents = 2
duration = "4 s"
dt = "0.01 s"

[law]
name = "tva"
k = 1
mu = "1 Hz"

[speed]
value = ["60 mm/s", "60 mm/s"]

[initial]
placement = "explicit"
positions = [[0.0, 0.0], [0.5, 0.0]]
heading = "explicit"
heading_unit = "deg"
headings = [60, -60]
"""


@scenario("tva-heterogeneous")
def tva_heterogeneous() -> str:
    return """
name = "tva-heterogeneous"
description = "12 agents with different, time-varying speeds (sinusoids, random phases)"
dimension = 2
n_agents = 12
duration = "40 s"
dt = "0.04 s"
seed = 3

[law]
name = "tva"
k = 3
mu = "1 Hz"

[speed]
profile = "sinusoid"
value = ["40 mm/s", "50 mm/s", "60 mm/s", "70 mm/s", "80 mm/s", "90 mm/s",
         "40 mm/s", "50 mm/s", "60 mm/s", "70 mm/s", "80 mm/s", "90 mm/s"]
amplitude = "20 mm/s"
period = "8 s"
phase = "random"

[initial]
placement = "disc"
radius = "1 m"
heading = "random"
"""


@scenario("tva-3d")
def tva_3d() -> str:
    return """
name = "tva-3d"
description = "200 agents in a ball, K = 7, three-dimensional TVA"
dimension = 3
n_agents = 200
duration = "40 s"
dt = "0.04 s"
record_every = 5
seed = 5

[law]
name = "tva"
k = 7
mu = "1 Hz"

[speed]
value = "60 mm/s"

[initial]
placement = "ball"
radius = "2 m"
heading = "random"
"""
