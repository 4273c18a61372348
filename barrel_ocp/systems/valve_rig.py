"""The servo-valve test rig of the identification (thesis Section 2.2.1, Appendix 1; spec
section 10). Composition only:

    demand input (measured spool demand, mm -> m) --signal--> ServoValve --a, b--> fixed pressures

One rig can hold several valves, one per step-response window, all with ONE set of valve
parameters (`valve.K`, `valve.T`, ...): a single integrator run then simulates every
window at once (each valve started from its window's measured state and driven by its
window's demand), and one set of forward sensitivities w.r.t. `valve.K`, `valve.T` serves
the whole least-squares problem. The first valve is named `valve`, the others `valve_1`,
`valve_2`, ...; their parameters are the first valve's (shared symbols), so the parameter
names are exactly those of the model file's `[parameters.valve]`.

The hydraulic ports do not act on the spool model (T x3'' + x3' = K (x_d - x3)): they are
closed by two fixed-pressure fragments (one manifold for all `a` ports, one for all `b`
ports) at half the supply pressure by default.
"""
from __future__ import annotations

import casadi as ca

from ..components.valve import ServoValve
from ..core import HYDRAULIC, SIGNAL, Fragment, assemble
from ..core.assembly import System
from ..errors import InputError
from ..params import ModelFile, convert, load_model

#: Parameters of the spool dynamics that the identification estimates.
IDENTIFIED = ("valve.K", "valve.T")


class DemandInput(Fragment):
    """The measured spool position demand as an external input, in mm (the unit of the
    identification data), delivered on a SIGNAL port in m.

    Inputs: x_d_mm [mm] (sampled, held per sample by the integrator). Ports: out (signal,
    value = 1e-3 x_d_mm [m])."""

    def __init__(self, name="demand", doc=""):
        super().__init__(name, doc or self.__doc__)
        x_d_mm = self.input("x_d_mm", "mm", doc="measured spool position demand")
        out = self.port("out", SIGNAL)
        self.equation(out.value - 1e-3 * x_d_mm, "demand mm -> m")


class FixedPressure(Fragment):
    """A hydraulic port held at a fixed pressure p [Pa]; it takes whatever flow it is
    given. Parameters: p [Pa] (gage). Ports: port (hydraulic)."""

    def __init__(self, name, p_default=35e5, doc=""):
        super().__init__(name, doc or self.__doc__)
        p = self.parameter("p", "Pa", default=p_default, doc="fixed port pressure (gage)",
                           source="valve rig: half the supply pressure (no load)")
        port = self.port("port", HYDRAULIC)
        self.equation(port.p - p, "fixed pressure")


def _share_parameters(master: Fragment, other: Fragment):
    """Make `other`'s parameters the symbols of `master` (same class, same names): the
    declarations are dropped from `other` and its equations and outputs rewritten."""
    names = [n for n, v in other.vars.items() if v.kind == "parameter"]
    old = ca.vertcat(*[other.vars[n].sym for n in names])
    new = ca.vertcat(*[master.vars[n].sym for n in names])
    for n in names:
        del other.vars[n]
    sub = lambda e: ca.substitute(ca.SX(e), old, new)  # noqa: E731
    other.equations = [(sub(e), lab) for e, lab in other.equations]
    other.mode_equations = [({m: sub(r) for m, r in d.items()}, lab)
                            for d, lab in other.mode_equations]
    other.outputs = {k: sub(e) for k, e in other.outputs.items()}
    for g in other.guards:
        g.expr = sub(g.expr)
        g.reset = {k: sub(v) for k, v in g.reset.items()}


def valve_name(i: int) -> str:
    return "valve" if i == 0 else f"valve_{i}"


def demand_name(i: int) -> str:
    return "demand" if i == 0 else f"demand_{i}"


def build(n_valves: int = 1) -> System:
    """The assembled rig with `n_valves` valves sharing one parameter set."""
    n_valves = int(n_valves)
    if n_valves < 1:
        raise InputError(f"valve rig: n_valves = {n_valves}; at least 1")
    top = Fragment("valve_rig", "servo valve identification rig (thesis 2.2.1, Appendix 1)")
    load_a = top.add(FixedPressure("load_a"))
    load_b = top.add(FixedPressure("load_b"))
    a_ports, b_ports = [load_a.ports["port"]], [load_b.ports["port"]]
    master = None
    for i in range(n_valves):
        valve = ServoValve(valve_name(i))
        if master is None:
            master = valve
        else:
            _share_parameters(master, valve)
        top.add(valve)
        dem = top.add(DemandInput(demand_name(i)))
        top.connect(dem.ports["out"], valve.ports["demand"])
        a_ports.append(valve.ports["a"])
        b_ports.append(valve.ports["b"])
    top.connect(*a_ports)
    top.connect(*b_ports)
    return assemble(top)


def valve_values(model="elevation_axis") -> dict:
    """{full name: SI value} of the model file's `[parameters.valve]` (the only section the
    rig uses; the others belong to the full elevation axis). `model` is a path, a shipped
    model name or a loaded `ModelFile`."""
    mf = model if isinstance(model, ModelFile) else load_model(model)
    probe = ServoValve("valve")
    out, unknown = {}, []
    for full, (value, unit) in mf.params.items():
        if not full.startswith("valve."):
            continue
        v = probe.vars.get(full[len("valve."):])
        if v is None or v.kind != "parameter":
            unknown.append(full)
            continue
        out[full] = convert(value, unit, v.unit, f"{mf.path}: {full}")
    if unknown:
        have = ", ".join(f"valve.{n}" for n, v in probe.vars.items() if v.kind == "parameter")
        raise InputError(f"{mf.path}: unknown valve parameter(s) {', '.join(sorted(unknown))} "
                         f"(the valve has: {have})")
    return out
