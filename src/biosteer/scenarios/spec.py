"""Scenario files: the TOML schema of a run, validated on load.

A scenario names a law and its parameters, the flock (dimension, number of agents, speeds,
initial placement) and the time grid. Example::

    name = "tva-flocking"
    dimension = 2
    n_agents = 8
    duration = "40 s"
    dt = "0.04 s"
    seed = 7

    [law]
    name = "tva"
    k = 3
    mu = "1 Hz"

    [speed]
    value = "60 mm/s"

    [initial]
    placement = "box"
    size = "1.5 m"

    [noise]                       # optional: turning-rate and sensor noise, see
    rotational_diffusion = "0.01 rad^2/s"   # biosteer.simulate.noise

    [[informed]]                  # optional, any law: covert leaders or turn initiators,
    count = 2                     # see biosteer.laws.informed
    select = "side"
    direction = "30 deg"
    weight = 0.5
    start = "5 s"

``[law] name`` may also name a user's law, ``"package.module:factory"``, or one installed
under the entry-point group ``biosteer.laws`` (see ``biosteer.laws.user``).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import tomli_w

from biosteer.config.errors import ConfigError
from biosteer.config.loader import apply_overrides, load_dataclass, to_table
from biosteer.laws.informed import InformedSpec
from biosteer.laws.registry import LawSpec, get_law
from biosteer.units import ANGLE, FREQUENCY, LENGTH, ROTATIONAL_DIFFUSION, SPEED, TIME, to_si

PLACEMENTS = ("box", "disc", "ball", "clusters", "explicit")
HEADINGS = ("random", "aligned", "explicit", "outward")
PROFILES = ("constant", "sinusoid", "table")


@dataclass(frozen=True)
class SpeedSpec:
    """``[speed]``: constant (``value``: one speed or one per agent), ``sinusoid``
    (``value`` is the mean; ``amplitude``, ``period``, ``phase`` = "zero" | "random") or
    ``table`` (``times`` and one row of ``values`` per time, piecewise constant)."""

    value: tuple[float, ...] | float = field(default=0.06, metadata={"unit": SPEED,
                                                                     "example": "60 mm/s"})
    profile: str = field(default="constant", metadata={"choices": PROFILES})
    amplitude: tuple[float, ...] | float = field(default=0.0, metadata={"unit": SPEED})
    period: float = field(default=10.0, metadata={"unit": TIME})
    phase: str = field(default="zero", metadata={"choices": ("zero", "random")})
    times: tuple[float, ...] = field(default=(), metadata={"unit": TIME})
    values: tuple[tuple[float, ...], ...] = field(default=(), metadata={"unit": SPEED})

    def __post_init__(self) -> None:
        values = self.value if isinstance(self.value, tuple) else (self.value,)
        if any(not v > 0 for v in values):
            raise ValueError(f"value: every speed must be > 0, got {self.value!r}")
        if self.profile == "table" and not self.times:
            raise ValueError("times: a table profile needs times and values")


@dataclass(frozen=True)
class InitialSpec:
    """``[initial]``: where the agents start and where they point.

    placement: box (side ``size``, corner at the origin), disc / ball (``radius``, centred at
    the origin), clusters (``clusters`` groups of ``radius`` whose centres are ``separation``
    apart on a circle), explicit (``positions``, metres unless ``length_unit`` says otherwise).
    heading: random, aligned (``mean_heading`` plus uniform noise of half-width ``spread``),
    outward (away from the centre), explicit (``headings`` in ``heading_unit``, 2D, or
    ``tangents``, 3D). With clusters, ``cluster_headings`` (one per cluster, ``heading_unit``)
    aligns each cluster.
    """

    placement: str = field(default="box", metadata={"choices": PLACEMENTS})
    size: float = field(default=1.0, metadata={"unit": LENGTH})
    radius: float = field(default=1.0, metadata={"unit": LENGTH})
    clusters: int = 3
    separation: float = field(default=2.0, metadata={"unit": LENGTH})
    positions: tuple[tuple[float, ...], ...] = ()
    length_unit: str = field(default="m", metadata={"choices": ("m", "mm", "cm")})
    heading: str = field(default="random", metadata={"choices": HEADINGS})
    mean_heading: float = field(default=0.0, metadata={"unit": ANGLE})
    spread: float = field(default=0.0, metadata={"unit": ANGLE})
    headings: tuple[float, ...] = ()
    cluster_headings: tuple[float, ...] = ()
    heading_unit: str = field(default="rad", metadata={"choices": ("rad", "deg")})
    tangents: tuple[tuple[float, ...], ...] = ()

    def __post_init__(self) -> None:
        for name in ("size", "radius", "separation"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        if self.clusters < 1:
            raise ValueError(f"clusters: must be >= 1, got {self.clusters}")
        if self.placement == "explicit" and not self.positions:
            raise ValueError("positions: placement = 'explicit' needs a list of positions")
        if self.heading == "explicit" and not (self.headings or self.tangents):
            raise ValueError("headings: heading = 'explicit' needs headings (2D) or tangents (3D)")


@dataclass(frozen=True)
class NoiseSpec:
    """``[noise]`` (``biosteer.simulate.noise``; every sample keyed on the seed and the step):

    - ``rotational_diffusion`` = D_r, rad^2/s: white noise on every agent's turning rate,
      independent per agent, step and component and held over each step (a free planar
      agent's heading spreads with variance 2 D_r t);
    - ``sensor_position`` (m) and ``sensor_velocity`` (m/s): the law computes from positions
      and velocities measured with white Gaussian errors of these standard deviations per
      axis (``with_sensor_noise``; the exact engine and the simulated test-bed, not the large
      engine).

    0, the default of each, is the noise-free law."""

    rotational_diffusion: float = field(default=0.0, metadata={"unit": ROTATIONAL_DIFFUSION,
                                                               "example": "0.05 rad^2/s"})
    sensor_position: float = field(default=0.0, metadata={"unit": LENGTH, "example": "5 mm"})
    sensor_velocity: float = field(default=0.0, metadata={"unit": SPEED, "example": "1 mm/s"})

    def __post_init__(self) -> None:
        if not self.rotational_diffusion >= 0:
            raise ValueError(f"rotational_diffusion: must be >= 0 rad^2/s, got "
                             f"{self.rotational_diffusion!r}")
        for key, unit in (("sensor_position", "m"), ("sensor_velocity", "m/s")):
            if not getattr(self, key) >= 0:
                raise ValueError(f"{key}: must be >= 0 {unit}, got {getattr(self, key)!r}")

    @property
    def sensed(self) -> bool:
        """True when the law reads noisy measurements."""
        return self.sensor_position > 0 or self.sensor_velocity > 0


@runtime_checkable
class RunChecked(Protocol):
    """Law parameters that must agree with the run (TVA: K and ``k_schedule`` against the
    number of agents and the duration)."""

    def check_run(self, n_agents: int, duration: float, count_name: str = "n_agents") -> None:
        """Raise ``ValueError`` (starting with the field) if the run cannot take them."""
        ...


def _whole_number(value: Any, key: str, least: int, noun: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{key}: expected a whole number, got {value!r}")
    if value < least:
        raise ValueError(f"{key}: must be {noun}>= {least}, got {value}")


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: the same checks whether it is loaded from TOML or built in
    Python (``Scenario("x", "tva", TVAParams(k=5), n_agents=2)`` is refused). Quantities are
    SI; ``law_params`` is an instance of the law's parameter class.

    ``dt`` is the control period of every engine: the exact step, the large engine and the
    robot test-bed (which runs at ``1 / dt``); a ``[testbed] rate_hz`` that disagrees with it
    is an error naming both keys. ``testbed`` is the raw ``[testbed]`` table, validated by the
    test-bed layer when a run is made on robots.
    """

    name: str
    law: str
    law_params: Any = field(metadata={"toml": False})
    dimension: int = 2
    n_agents: int = 8
    duration: float = field(default=40.0, metadata={"unit": TIME})
    dt: float = field(default=0.04, metadata={"unit": TIME})
    record_every: int = 1
    seed: int = 0
    description: str = ""
    speed: SpeedSpec = field(default_factory=SpeedSpec)
    initial: InitialSpec = field(default_factory=InitialSpec)
    testbed: Mapping[str, Any] | None = None
    noise: NoiseSpec = field(default_factory=NoiseSpec)
    informed: tuple[InformedSpec, ...] = ()

    def __post_init__(self) -> None:
        spec = get_law(self.law)
        if not isinstance(self.law_params, spec.params_cls):
            raise ValueError(f"law_params: expected {spec.params_cls.__name__} for law "
                             f"{spec.name!r}, got {type(self.law_params).__name__}")
        _whole_number(self.dimension, "dimension", 2)
        if self.dimension not in (2, 3):
            raise ValueError(f"dimension: must be 2 or 3, got {self.dimension}")
        if self.dimension not in spec.dimensions:
            dims = " or ".join(str(d) for d in spec.dimensions)
            raise ValueError(f"dimension: law {spec.name!r} runs in {dims} dimensions only")
        _whole_number(self.n_agents, "n_agents", 0)
        if self.n_agents < 2:
            raise ValueError(f"n_agents: need at least 2 agents, got {self.n_agents}")
        if spec.n_agents is not None and self.n_agents != spec.n_agents:
            raise ValueError(f"n_agents: law {spec.name!r} couples exactly {spec.n_agents} "
                             f"agents, got {self.n_agents}")
        _whole_number(self.record_every, "record_every", 1)
        for key in ("dt", "duration"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{key}: expected a time in s, got {value!r}")
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{key}: must be > 0 s, got {value:g}")
        if isinstance(self.law_params, RunChecked):
            try:
                self.law_params.check_run(self.n_agents, self.duration)
            except ValueError as err:
                raise ValueError(f"law.{err}") from None
        if self.testbed is not None and not isinstance(self.testbed, Mapping):
            raise ValueError(f"testbed: expected a table, got {type(self.testbed).__name__} "
                             f"{self.testbed!r}")
        self._check_testbed_rate()
        per_agent = [("speed.value", self.speed.value), ("initial.positions",
                     self.initial.positions), ("initial.headings", self.initial.headings),
                     ("initial.tangents", self.initial.tangents)]
        for where, value in per_agent:
            if isinstance(value, tuple) and value and len(value) != self.n_agents:
                raise ValueError(f"{where}: expected {self.n_agents} entries (n_agents), got "
                                 f"{len(value)}")
        for where, rows in (("initial.positions", self.initial.positions),
                            ("initial.tangents", self.initial.tangents)):
            if any(len(r) != self.dimension for r in rows):
                raise ValueError(f"{where}: every entry needs {self.dimension} coordinates")
        _whole_number(self.seed, "seed", 0, "a whole number ")
        for i, group in enumerate(self.informed):
            try:
                group.check_agents(self.n_agents)
            except ValueError as err:
                raise ValueError(f"informed[{i}].{err}") from None

    def _check_testbed_rate(self) -> None:
        """One clock: ``dt`` owns the control period; ``[testbed] rate_hz``, if given, must be
        ``1 / dt``."""
        if not self.testbed or "rate_hz" not in self.testbed:
            return
        rate = to_si(self.testbed["rate_hz"], FREQUENCY, "testbed.rate_hz")
        if not (rate > 0 and abs(rate * self.dt - 1.0) <= 1e-9):
            raise ValueError(f"testbed.rate_hz: {rate:g} Hz disagrees with dt = {self.dt:g} s "
                             f"({1.0 / self.dt:g} Hz); dt is the control period of every "
                             f"engine, the test-bed included: drop testbed.rate_hz")

    @property
    def law_spec(self) -> LawSpec:
        return get_law(self.law)

    def to_table(self) -> dict[str, Any]:
        """The scenario as a TOML-ready table, all quantities in SI."""
        table: dict[str, Any] = {
            "name": self.name,
            "description": self.description,
            "dimension": self.dimension,
            "n_agents": self.n_agents,
            "duration": self.duration,
            "dt": self.dt,
            "record_every": self.record_every,
            "seed": self.seed,
            "law": {"name": self.law, **to_table(self.law_params)},
            "speed": to_table(self.speed),
            "initial": to_table(self.initial),
        }
        if self.noise != NoiseSpec():
            table["noise"] = to_table(self.noise)
        if self.informed:
            table["informed"] = [to_table(group) for group in self.informed]
        if self.testbed is not None:
            table["testbed"] = dict(self.testbed)
        return _drop_inapplicable(table)

    def to_toml(self) -> str:
        """TOML text that loads back into an equal scenario."""
        return tomli_w.dumps(self.to_table())


SCENARIO_TABLES: dict[str, type] = {"speed": SpeedSpec, "initial": InitialSpec,
                                    "noise": NoiseSpec}
"""The sub-tables of a scenario with a fixed schema (``[law]``'s depends on its name)."""


def load_law(table: Mapping[str, Any] | None, path: str = "law") -> tuple[LawSpec, Any]:
    """A ``[law]`` table (``name`` plus that law's parameters) -> (spec, params)."""
    if table is not None and not isinstance(table, Mapping):
        raise ConfigError(f"{path}: expected a table of name and the law's parameters, got "
                          f"{type(table).__name__} {table!r}; e.g. [{path}] name = \"tva\"")
    if table is None or "name" not in table:
        raise ConfigError(f"{path}.name: required key is missing (e.g. name = \"tva\")")
    rest = {k: v for k, v in table.items() if k != "name"}
    try:
        spec = get_law(str(table["name"]), f"{path}.name")
    except ValueError as err:
        raise ConfigError(str(err)) from None
    return spec, load_dataclass(spec.params_cls, rest, path)


def scenario_from_table(table: Mapping[str, Any],
                        changed: Sequence[str] | None = None) -> Scenario:
    """Validate a whole scenario table (see the module docstring) with the dataclass loader.

    A key that the chosen option ignores (``initial.size`` with ``placement = "disc"``) is an
    error. When ``changed`` lists the dotted keys that were set on top of a base scenario
    (``--set``, sweep parameters), such a key coming from the base is dropped instead: it was
    meant for the base's choice.
    """
    law_table = table.get("law")
    spec, params = load_law(law_table)
    rest = {k: v for k, v in table.items() if k != "law"}
    rest.setdefault("name", "unnamed")
    overridden = set(changed or ())
    if "duration" in overridden and not overridden & {"law", "law.k_schedule"}:
        with contextlib.suppress(ValueError):  # the loader reports a bad duration, with its key
            params = _drop_late_changes(params, to_si(rest.get("duration", 40.0), TIME,
                                                      "duration"))
    if changed is not None:
        inherited = [(sec, key) for sec, key, _, _ in _inapplicable(rest)
                     if f"{sec}.{key}" not in changed]
        rest = copy.deepcopy(rest)
        for sec, key in inherited:
            del rest[sec][key]
    sc = load_dataclass(Scenario, rest, given={"law": spec.name, "law_params": params})
    _check_applicable(rest)
    return sc


def _drop_late_changes(params: Any, duration: float) -> Any:
    """A base scenario's ``k_schedule`` entries at or after a shortened ``duration`` (set on top,
    e.g. ``--set duration="4 s"`` for a quick look) are dropped: they were meant for the base's
    longer run and would never take effect."""
    schedule = getattr(params, "k_schedule", None)
    if not schedule:
        return params
    kept = tuple(row for row in schedule if row[0] < duration)
    return dataclasses.replace(params, k_schedule=kept) if kept != schedule else params


def check_law_run(params: Any, n_agents: int, duration: float,
                  count_name: str = "n_agents") -> None:
    """Law parameters against a run of ``n_agents`` agents (``count_name``: what the file
    calls that number, ``n_robots`` in a lab) lasting ``duration`` s: ``ConfigError`` naming
    ``law.<field>`` when the law's ``check_run`` refuses them."""
    if isinstance(params, RunChecked):
        try:
            params.check_run(n_agents, duration, count_name)
        except ValueError as err:
            raise ConfigError(f"law.{err}") from None


# Keys that only mean something for some choices; given with another choice they would be
# silently ignored, so they are errors instead.
_APPLIES: dict[tuple[str, str], dict[str, tuple[str, ...]]] = {
    ("initial", "placement"): {
        "size": ("box",), "radius": ("disc", "ball", "clusters"), "clusters": ("clusters",),
        "separation": ("clusters",), "positions": ("explicit",),
        "length_unit": ("explicit",), "cluster_headings": ("clusters",),
    },
    ("initial", "heading"): {
        "mean_heading": ("aligned",), "headings": ("explicit",), "tangents": ("explicit",),
    },
    ("speed", "profile"): {
        "amplitude": ("sinusoid",), "period": ("sinusoid",), "phase": ("sinusoid",),
        "times": ("table",), "values": ("table",), "value": ("constant", "sinusoid"),
    },
}
_DEFAULT_CHOICE = {("initial", "placement"): "box", ("initial", "heading"): "random",
                   ("speed", "profile"): "constant"}


def _inapplicable(table: Mapping[str, Any]) -> list[tuple[str, str, str, tuple[str, ...]]]:
    """(section, key, selector, allowed choices) of every key the chosen options ignore."""
    found = []
    for (section, selector), keys in _APPLIES.items():
        sub = table.get(section) or {}
        if not isinstance(sub, Mapping):
            continue  # a plain value where a table belongs: the loader names it
        choice = sub.get(selector, _DEFAULT_CHOICE[(section, selector)])
        for key, allowed in keys.items():
            if key in sub and choice not in allowed:
                found.append((section, key, selector, allowed))
    return found


def _drop_inapplicable(table: dict[str, Any]) -> dict[str, Any]:
    for section, key, _, _ in _inapplicable(table):
        del table[section][key]
    return table


def _check_applicable(table: Mapping[str, Any]) -> None:
    for section, key, selector, allowed in _inapplicable(table):
        choice = table[section].get(selector, _DEFAULT_CHOICE[(section, selector)])
        where = " or ".join(repr(a) for a in allowed)
        raise ConfigError(f"{section}.{key}: not used with {selector} = {choice!r} "
                          f"(only with {selector} = {where})")


def read_table(source: str | Path) -> dict[str, Any]:
    """The raw table of a built-in scenario name or a TOML file path."""
    from biosteer.scenarios.registry import builtin_names, builtin_text

    text_source = str(source)
    if text_source in builtin_names():
        return tomllib.loads(builtin_text(text_source))
    path = Path(source)
    if not path.exists():
        known = ", ".join(builtin_names())
        raise ConfigError(
            f"scenario: {text_source!r} is neither a built-in scenario nor a file; "
            f"built-ins: {known}"
        )
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None


def load_scenario(source: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Load a built-in scenario by name or a TOML file, with ``key=value`` overrides."""
    changed = [item.partition("=")[0].strip() for item in overrides]
    return scenario_from_table(apply_overrides(read_table(source), overrides), changed)


def loads_scenario(text: str) -> Scenario:
    """A scenario from TOML text (e.g. the ``scenario`` attribute of a saved result)."""
    return scenario_from_table(tomllib.loads(text))
