"""The contract every steering law satisfies.

A law is a pure function ``law(state) -> Controls``: it reads an ``AgentState`` and returns the
natural curvatures to hold over the next step, plus labelled diagnostics for the record. Laws
are built by factories from frozen parameter dataclasses (``make_tva(TVAParams(...))``) and never
read a clock, a file or a random generator. A law declares its diagnostics (``DiagnosticSpec``,
listed in its ``LawSpec``) so that logs and their readers handle any law the same way.

A law with memory (a spin, a filter) is a ``StatefulLaw``, in the same functional style: an
object with ``init(state, dt) -> law_state`` and a pure ``step(law_state, state) ->
(law_state, Controls)``; the per-agent law state is a value the engine threads from step to
step, never hidden in the object. ``dt`` (s) is the control period the engine holds controls
over, handed over once by the engine that owns time. Every engine runs both kinds through
``as_stateful(law)``: a plain ``law(state)`` becomes ``init -> None``, ``step -> (None,
law(state))``, so stateless laws run exactly as before. A stateful law may also be called as
``law(state)``: that is the controls of a fresh start, ``step(init(state, 0), state)``, what a
probe of its diagnostics needs; engines never call it that way.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from biosteer.geometry.state import AgentState

FloatArray = NDArray[np.float64]


class Diagnostic(NamedTuple):
    """A recorded quantity: its dimension names (without ``time``), values and attributes."""

    dims: tuple[str, ...]
    values: NDArray[np.generic] | float | int
    attrs: Mapping[str, str] = {}


DIAGNOSTIC_DTYPES = ("float64", "float32", "int64", "int32", "uint8", "bool")
"""The value types a diagnostic may declare (numpy names; each has a ROS 2 counterpart)."""

# a ROS 2 field name (rosidl): lower case, digits, single underscores, no trailing underscore
_NAME = re.compile(r"(?!.*__)(?!.*_$)[a-z][a-z0-9_]*")


@dataclass(frozen=True)
class DiagnosticSpec:
    """The declaration of one diagnostic a law returns: what a log needs to record it.

    Attributes
    ----------
    name : key in ``Controls.diagnostics``; lower case letters, digits and single underscores
        (it becomes a ROS 2 field name in MCAP logs).
    dims : dimension names of the values, without ``time`` (``("agent",)``; ``()`` for a
        scalar). ``agent`` has one entry per agent; any other dimension has a size fixed for a
        run (TVA's ``k`` = K_max + 1).
    dtype : numpy name of the value type, one of ``DIAGNOSTIC_DTYPES``.
    units : e.g. ``"m/s"``; ``""`` for none (the ``units`` attribute is then left out).
    long_name : what the quantity is (the ``long_name`` attribute).
    optional : the law returns it only in some configurations (MMC's ``energy_target``).

    >>> DiagnosticSpec("contrast", ("agent",), "float64").attrs()
    {}
    """

    name: str
    dims: tuple[str, ...]
    dtype: str
    units: str = ""
    long_name: str = ""
    optional: bool = False

    def __post_init__(self) -> None:
        if not _NAME.fullmatch(self.name):
            raise ValueError(f"name: {self.name!r} is not lower case letters, digits and "
                             "single underscores (a ROS 2 field name)")
        object.__setattr__(self, "dims", tuple(self.dims))
        if "time" in self.dims or len(set(self.dims)) != len(self.dims) or not all(
                isinstance(d, str) and d.isidentifier() for d in self.dims):
            raise ValueError(f"dims: {self.name}: expected distinct dimension names other than "
                             f"'time', got {self.dims!r}")
        if self.dtype not in DIAGNOSTIC_DTYPES:
            raise ValueError(f"dtype: {self.name}: must be one of {', '.join(DIAGNOSTIC_DTYPES)}"
                             f", got {self.dtype!r}")

    def attrs(self) -> dict[str, str]:
        """The variable attributes: ``units`` and ``long_name`` where declared."""
        return {k: v for k, v in (("units", self.units), ("long_name", self.long_name)) if v}

    def of(self, values: Any) -> Diagnostic:
        """This declaration's diagnostic with ``values`` (its dims and attributes from here)."""
        return Diagnostic(self.dims, values, self.attrs())

    def check(self, diagnostic: Diagnostic) -> NDArray[np.generic]:
        """``diagnostic``'s values as an array of the declared dtype.

        Raises ``ValueError`` naming the diagnostic when its dims differ from the declared ones,
        when its values do not have one axis per dim, or when their type does not convert to
        the declared one without changing kind (a float declared ``int64``, an int ``bool``).
        """
        values = np.asarray(diagnostic.values)
        if tuple(diagnostic.dims) != self.dims or values.ndim != len(self.dims):
            raise ValueError(f"{self.name}: declared with dims {self.dims}, got dims "
                             f"{tuple(diagnostic.dims)} and values of shape {values.shape}")
        if not np.can_cast(values.dtype, self.dtype, casting="same_kind"):
            raise ValueError(f"{self.name}: declared {self.dtype}, got {values.dtype} values")
        return values.astype(self.dtype, copy=False)


def check_diagnostics(specs: Sequence[DiagnosticSpec],
                      diagnostics: Mapping[str, Diagnostic]) -> dict[str, NDArray[np.generic]]:
    """Check what a law returned against its declarations; returns name -> values (as declared).

    Raises ``ValueError`` naming the diagnostic that is returned but not declared, declared
    (and not ``optional``) but missing, or different in dims or dtype (``DiagnosticSpec.check``).
    """
    declared = {s.name: s for s in specs}
    extra = sorted(set(diagnostics) - set(declared))
    if extra:
        raise ValueError(f"diagnostics {extra} are returned but not declared "
                         "(add a DiagnosticSpec to the law's LawSpec.diagnostics)")
    missing = sorted(n for n, s in declared.items() if not s.optional and n not in diagnostics)
    if missing:
        raise ValueError(f"diagnostics {missing} are declared but not returned "
                         "(declare them optional=True if the law leaves them out at times)")
    return {n: declared[n].check(d) for n, d in diagnostics.items()}


def declared_diagnostics(specs: Iterable[DiagnosticSpec], values: Mapping[str, Any]
                         ) -> dict[str, Diagnostic]:
    """The diagnostics ``values`` (name -> values), each with the dims and attributes of its
    declaration in ``specs`` (a name not declared there raises ``KeyError``)."""
    declared = {spec.name: spec for spec in specs}
    return {name: declared[name].of(value) for name, value in values.items()}


@dataclass(frozen=True)
class Controls:
    """Output of a law for one step.

    Attributes
    ----------
    curvature : (n, d - 1) float, 1/m: ``u_i`` (and ``v_i`` in 3D).
    diagnostics : name -> Diagnostic, e.g. ``contrast`` with dims ``("agent",)``.
    """

    curvature: FloatArray
    diagnostics: Mapping[str, Diagnostic] = field(default_factory=dict)


Law = Callable[[AgentState], Controls]


@runtime_checkable
class StatefulLaw(Protocol):
    """A law with per-agent memory, in the functional style (see the module docstring).

    ``init(state, dt)`` returns the law state at ``state`` (``dt``: s, the control period the
    engine holds each step's controls over); ``step(law_state, state)`` is pure: the controls
    to hold from ``state.time`` on and the law state for the next step. Calling the law,
    ``law(state)``, gives the controls of a fresh start (``LawWithMemory`` provides it), so a
    stateful law is also a ``Law`` wherever one is probed once.
    """

    def init(self, state: AgentState, dt: float) -> Any:
        """The law state at the first step."""
        ...

    def step(self, law_state: Any, state: AgentState) -> tuple[Any, Controls]:
        """``(next law state, controls held over [state.time, state.time + dt))``."""
        ...

    def __call__(self, state: AgentState) -> Controls:
        """The controls of a fresh start from ``state``."""
        ...


AnyLaw = Law | StatefulLaw
"""What engines accept: a plain ``law(state)`` or a ``StatefulLaw``."""


class LawWithMemory:
    """Base class of a stateful law: subclasses define ``init`` and ``step``; calling the law
    gives the controls of a fresh start (``step(init(state, 0), state)``)."""

    def init(self, state: AgentState, dt: float) -> Any:
        """The law state at the first step (subclasses define it)."""
        raise NotImplementedError

    def step(self, law_state: Any, state: AgentState) -> tuple[Any, Controls]:
        """One step (subclasses define it)."""
        raise NotImplementedError

    def __call__(self, state: AgentState) -> Controls:
        return self.step(self.init(state, 0.0), state)[1]


class Stateless(LawWithMemory):
    """A plain ``law(state) -> Controls`` as a ``StatefulLaw`` whose law state is ``None``."""

    def __init__(self, law: Law) -> None:
        self.law = law

    def init(self, state: AgentState, dt: float) -> None:
        """No law state."""
        return None

    def step(self, law_state: None, state: AgentState) -> tuple[None, Controls]:
        """``(None, law(state))``."""
        return None, self.law(state)

    def __call__(self, state: AgentState) -> Controls:
        return self.law(state)


class _Memory(LawWithMemory):
    """An object with ``init`` and ``step`` but no ``__call__`` (a user's), made callable."""

    def __init__(self, law: Any) -> None:
        self.law = law

    def init(self, state: AgentState, dt: float) -> Any:
        return self.law.init(state, dt)

    def step(self, law_state: Any, state: AgentState) -> tuple[Any, Controls]:
        return self.law.step(law_state, state)


def has_memory(law: object) -> bool:
    """Whether ``law`` carries a law state (has ``init`` and ``step``, and is not the
    ``Stateless`` adapter of a plain law)."""
    return (callable(getattr(law, "init", None)) and callable(getattr(law, "step", None))
            and not isinstance(law, Stateless))


def as_stateful(law: object) -> StatefulLaw:
    """``law`` as a ``StatefulLaw``: itself if it has ``init`` and ``step`` (made callable if
    it is not), else the ``Stateless`` adapter of the plain ``law(state)``."""
    if isinstance(law, Stateless):
        return law
    if has_memory(law):
        return law if callable(law) else _Memory(law)  # type: ignore[return-value]
    if not callable(law):
        raise TypeError(f"law: expected law(state) -> Controls or an object with init and "
                        f"step, got {type(law).__name__}")
    return Stateless(law)


def fresh_controls(law: AnyLaw, state: AgentState, dt: float = 0.0) -> Controls:
    """The controls ``law`` gives at a fresh start from ``state`` (``step(init(state))``)."""
    runner = as_stateful(law)
    return runner.step(runner.init(state, dt), state)[1]


def turn_rate(speed: FloatArray, curvature: FloatArray) -> FloatArray:
    """Turning rate (rad/s): signed ``nu u`` in 2D, ``nu sqrt(u^2 + v^2)`` in 3D."""
    if curvature.shape[1] == 1:
        return speed * curvature[:, 0]
    return speed * np.linalg.norm(curvature, axis=1)


def polarization(tangent: FloatArray) -> float:
    """``|mean_i x_i|``: 1 when all agents share one heading, ~0 when disordered."""
    return float(np.linalg.norm(tangent.mean(axis=0)))
