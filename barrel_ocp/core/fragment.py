"""Fragments: the unit of modelling.

A fragment declares named, symbolic variables (states, algebraics, inputs, parameters)
with units, residual equations `0 = r(...)`, ports (connectors) and, optionally, a hybrid
part: a discrete mode, guard functions per mode and reset maps. A composite fragment holds
children and `connect`s their ports; `barrel_ocp.core.assembly.assemble` flattens the tree.

Conventions (as in Modelica): a residual is an SX expression that must vanish; a flow
variable at a port is positive into the fragment; a guard is positive inside its mode and
fires when it crosses zero from positive to negative.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca

from ..errors import ModelError

#: The one time symbol shared by every fragment [s].
time = ca.SX.sym("t")

_used_names: set[str] = set()


def _symbol(name: str) -> ca.SX:
    """A fresh scalar SX symbol with a unique printable name."""
    base, k = name, 1
    while name in _used_names:
        k += 1
        name = f"{base}~{k}"
    _used_names.add(name)
    return ca.SX.sym(name)


@dataclass
class Variable:
    """One scalar model variable. `kind` is state, algebraic, input or parameter."""

    name: str
    kind: str
    sym: ca.SX
    unit: str = ""
    doc: str = ""
    start: float | None = None      # states: default initial value
    nominal: float = 1.0            # states: typical magnitude (integrator scaling)
    lower: float = -float("inf")    # states: the physical domain's lower limit (exclusive)
    der: ca.SX | None = None        # states: symbol of the time derivative
    default: float | None = None    # parameters: value when the model file gives none
    default_from: "Variable | None" = None  # parameters: take this one's value when not given
    at_least: "Variable | None" = None      # parameters: may not be below this one
    bounds: tuple[float, float] = (-float("inf"), float("inf"))  # parameters: allowed range
    source: str = ""                # parameters: thesis equation, appendix or spec choice
    scale: float | None = None      # parameters: typical magnitude where the value may be 0
                                    # (scales its sensitivity column; see HybridIntegrator.run)
    smooth: bool = False            # inputs: the signal is continuous across samples (a
                                    # piecewise polynomial): a new sample is no step
    fragment: "Fragment | None" = None


@dataclass(frozen=True)
class Connector:
    """A connector type: potential variables (equal when connected) and flow variables
    (summing to zero when connected), each with a unit."""

    name: str
    potentials: tuple[tuple[str, str], ...]
    flows: tuple[tuple[str, str], ...] = ()


HYDRAULIC = Connector("hydraulic", (("p", "Pa"),), (("q", "m^3/s"),))
# Mechanical flanges carry position, rate and acceleration as potentials so that no index
# reduction is needed: sources prescribe all three exactly, joints relate them, and a
# stateless mass or inertia reads its acceleration from its flange.
ROTATIONAL = Connector("rotational", (("phi", "rad"), ("w", "rad/s"), ("a", "rad/s^2")),
                       (("tau", "N m"),))
TRANSLATIONAL = Connector("translational", (("s", "m"), ("v", "m/s"), ("a", "m/s^2")),
                          (("f", "N"),))
SIGNAL = Connector("signal", (("value", ""),))


class Port:
    """An instance of a connector on a fragment; its fields are algebraic variables."""

    def __init__(self, fragment: "Fragment", name: str, connector: Connector):
        self.fragment, self.name, self.connector = fragment, name, connector
        self.vars: dict[str, ca.SX] = {}
        for fname, unit in connector.potentials + connector.flows:
            self.vars[fname] = fragment.algebraic(f"{name}.{fname}", unit, doc=f"port {name}")

    def __getattr__(self, item):
        try:
            return self.__dict__["vars"][item]
        except KeyError:
            raise AttributeError(item) from None

    @property
    def path(self) -> str:
        return f"{self.fragment.path}.{self.name}" if self.fragment.path else self.name

    def __repr__(self):
        return f"Port({self.path}: {self.connector.name})"


@dataclass
class Guard:
    """A zero-crossing function of mode `mode`: fires when `expr` goes from > 0 to < 0,
    switching the fragment to `target` and applying `reset` {state symbol name: new value
    expression} (states not named keep their value)."""

    name: str
    mode: str
    expr: ca.SX
    target: str
    reset: dict = field(default_factory=dict)
    fragment: "Fragment | None" = None


class Fragment:
    """A symbolic DAE fragment; subclass it or build one directly."""

    def __init__(self, name: str, doc: str = ""):
        if not name or "." in name:
            raise ModelError(f"fragment name {name!r} must be non-empty and contain no '.'")
        self.name, self.doc = name, doc
        self.parent: Fragment | None = None
        self.vars: dict[str, Variable] = {}
        self.equations: list[tuple[ca.SX, str]] = []
        self.mode_equations: list[tuple[dict, str]] = []
        self.ports: dict[str, Port] = {}
        self.children: dict[str, Fragment] = {}
        self.connections: list[tuple[Port, ...]] = []
        self.modes: tuple[str, ...] = ()
        self.initial_mode: str | None = None
        self.guards: list[Guard] = []
        self.outputs: dict[str, ca.SX] = {}

    # ---- names ---------------------------------------------------------------------
    @property
    def path(self) -> str:
        """Hierarchical name below the top-level system ('' for the top)."""
        if self.parent is None:
            return ""
        pp = self.parent.path
        return f"{pp}.{self.name}" if pp else self.name

    def _declare(self, name, kind, unit, doc, **kw) -> Variable:
        if name in self.vars:
            raise ModelError(f"{self.name}: variable {name!r} declared twice")
        v = Variable(name, kind, _symbol(f"{self.name}.{name}"), unit, doc, fragment=self, **kw)
        self.vars[name] = v
        return v

    # ---- declarations ----------------------------------------------------------------
    def state(self, name, unit="", start=0.0, nominal=1.0, doc="", lower=-float("inf")) -> ca.SX:
        """A state; `lower`: the limit it stays above in exact arithmetic (an absolute
        pressure's zero): a fixed-step result below it is refused (`hybrid`)."""
        v = self._declare(name, "state", unit, doc, start=start, nominal=nominal, lower=lower)
        v.der = _symbol(f"der({self.name}.{name})")
        return v.sym

    def der(self, sym: ca.SX) -> ca.SX:
        """The derivative symbol of one of this fragment's states."""
        for v in self.vars.values():
            if v.kind == "state" and ca.is_equal(v.sym, sym):
                return v.der
        raise ModelError(f"{self.name}: der() of {sym} which is not a state of this fragment")

    def algebraic(self, name, unit="", doc="") -> ca.SX:
        return self._declare(name, "algebraic", unit, doc).sym

    def input(self, name, unit="", doc="", smooth=False) -> ca.SX:
        """An external input signal, given to the integrator as a sampled time series,
        held on each grid interval. `smooth`: the samples are the coefficients of a signal
        that is continuous across grid points (a piecewise polynomial in time), so a new
        sample is not a step: no mode-entry check at it (`hybrid`)."""
        return self._declare(name, "input", unit, doc, smooth=smooth).sym

    def parameter(self, name, unit="", default=None, doc="", source="",
                  bounds=(-float("inf"), float("inf")), scale=None, at_least=None) -> ca.SX:
        """`scale` [unit]: a typical magnitude, for a parameter whose value may be zero
        (a gain that is off by default); it scales sensitivities with respect to it.
        `default` is a number, or another parameter of this fragment (its symbol): this one
        then takes that one's value unless it is given. `at_least`: another parameter of
        this fragment that this one may not be below."""
        if scale is not None and not (float(scale) > 0 and float(scale) < float("inf")):
            raise ModelError(f"{self.name}: parameter {name!r} scale = {scale!r} must be > 0 and finite")
        src = self._parameter_of(default) if isinstance(default, ca.SX) else None
        return self._declare(name, "parameter", unit, doc, default=None if src else default,
                             source=source, bounds=tuple(bounds),
                             scale=None if scale is None else float(scale), default_from=src,
                             at_least=None if at_least is None else self._parameter_of(at_least)).sym

    def _parameter_of(self, sym) -> Variable:
        for v in self.vars.values():
            if v.kind == "parameter" and ca.is_equal(v.sym, sym):
                return v
        raise ModelError(f"{self.name}: {sym} is not a parameter of this fragment")

    def port(self, name, connector: Connector) -> Port:
        if name in self.ports:
            raise ModelError(f"{self.name}: port {name!r} declared twice")
        p = Port(self, name, connector)
        self.ports[name] = p
        return p

    def equation(self, residual, label: str = ""):
        """Add `0 = residual` (valid in every mode)."""
        self.equations.append((ca.SX(residual), label or f"{self.name} eq{len(self.equations)}"))

    def mode_equation(self, residuals: dict, label: str = ""):
        """Add one residual whose form depends on the mode: {mode: residual}."""
        missing = set(self.modes) - set(residuals)
        if missing:
            raise ModelError(f"{self.name}: mode equation {label!r} lacks modes {sorted(missing)}")
        self.mode_equations.append(({m: ca.SX(r) for m, r in residuals.items()},
                                    label or f"{self.name} mode-eq{len(self.mode_equations)}"))

    def set_modes(self, modes, initial: str):
        if initial not in modes:
            raise ModelError(f"{self.name}: initial mode {initial!r} not in {list(modes)}")
        self.modes, self.initial_mode = tuple(modes), initial

    def guard(self, mode, name, expr, target, reset=None):
        """Leave `mode` for `target` when `expr` crosses zero from above; `reset` maps
        this fragment's state symbols to their new values."""
        if mode not in self.modes or target not in self.modes:
            raise ModelError(f"{self.name}: guard {name!r} between unknown modes {mode}->{target}")
        own = {str(v.sym) for v in self.vars.values() if v.kind == "state"}
        foreign = [str(k) for k in (reset or {}) if str(k) not in own]
        if foreign:
            raise ModelError(f"{self.name}: guard {name!r} resets {', '.join(foreign)}, which "
                             f"{'is' if len(foreign) == 1 else 'are'} not a state of this fragment; "
                             "a guard may reset only its own fragment's states (states: "
                             f"{', '.join(sorted(own)) or 'none'})")
        reset = {str(k): ca.SX(v) for k, v in (reset or {}).items()}
        self.guards.append(Guard(name, mode, ca.SX(expr), target, reset, self))

    def output(self, name, expr):
        """A named output expression (a derived quantity to record)."""
        self.outputs[name] = ca.SX(expr)

    # ---- composition -----------------------------------------------------------------
    def add(self, child: "Fragment") -> "Fragment":
        if child.name in self.children:
            raise ModelError(f"{self.name}: two children named {child.name!r}")
        if child.parent is not None:
            raise ModelError(f"fragment {child.name!r} already belongs to {child.parent.name!r}")
        child.parent = self
        self.children[child.name] = child
        return child

    def connect(self, *ports: Port):
        """Connect ports of this fragment's children (or its own): potentials equal,
        flows sum to zero."""
        if len(ports) < 2:
            raise ModelError("connect() needs at least two ports")
        kinds = {p.connector for p in ports}
        if len(kinds) != 1:
            raise ModelError("connect(): mixed connector types "
                             + ", ".join(f"{p.path} ({p.connector.name})" for p in ports))
        self.connections.append(tuple(ports))

    def walk(self):
        """This fragment and all descendants, parents first."""
        yield self
        for c in self.children.values():
            yield from c.walk()
