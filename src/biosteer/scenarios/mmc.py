"""Built-in MMC scenarios (paper section 5.2: mu = 0.001 /mm, nu = 200 mm/s, 25 Hz).

The paper does not print its robots' initial state; these start 1.5 m apart (the circling
equilibrium is ``1 / mu`` = 1 m) with agent 1 turned 15 degrees off the symmetric circling
heading, which gives a periodic orbit with ``rho`` between about 0.6 and 1.5 m: an annulus of
radii ~0.3 and ~0.8 m, the size of a lab arena.
"""

from biosteer.scenarios.registry import scenario

_INITIAL = """
[initial]
placement = "explicit"
length_unit = "mm"
positions = [[750, 0], [-750, 0]]
heading = "explicit"
heading_unit = "deg"
headings = [105, -90]
"""


@scenario("mmc-pure")
def mmc_pure() -> str:
    return """
name = "mmc-pure"
description = "Mutual Motion Camouflage, pure law u = -mu lambda (paper Fig. mmc_traj)"
dimension = 2
n_agents = 2
duration = "120 s"
dt = "0.04 s"

[law]
name = "mmc"
mu = "0.001 /mm"
k_d = 0

[speed]
value = "200 mm/s"
""" + _INITIAL


@scenario("mmc-dissipative")
def mmc_dissipative() -> str:
    return """
name = "mmc-dissipative"
description = "MMC with dissipation k_d lambda gamma (E - E_d), E_d = E(0) (paper Fig. mmc_dis)"
dimension = 2
n_agents = 2
duration = "120 s"
dt = "0.04 s"

[law]
name = "mmc"
mu = "0.001 /mm"
k_d = "1e-15 mm^-6 s^3"

[speed]
value = "200 mm/s"
""" + _INITIAL


@scenario("mmc-unequal-speeds")
def mmc_unequal_speeds() -> str:
    return """
name = "mmc-unequal-speeds"
description = "MMC with different speeds (250 and 150 mm/s): both turn at one rate u"
dimension = 2
n_agents = 2
duration = "120 s"
dt = "0.04 s"

[law]
name = "mmc"
mu = "0.001 /mm"
k_d = "1e-15 mm^-6 s^3"

[speed]
value = ["250 mm/s", "150 mm/s"]
""" + _INITIAL
