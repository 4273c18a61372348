"""Assembly: flatten a fragment tree into one system and reduce it, mode by mode, to an
explicit ODE in the states.

    fragments --flatten--> variables with hierarchical names, residuals, connection sets
              --connect--> potentials equal, flows sum to zero (dangling ports are errors)
              --alias----> trivial equations a = +-b removed by substitution
              --per mode-> block triangular form (casadi.Sparsity.btf: matching and
                           Dulmage-Mendelsohn decomposition) of the residuals in the
                           unknowns (state derivatives, algebraics);
                           each block solved symbolically (linear blocks only; a nonlinear
                           algebraic loop is reported with its variables)
              ----------> CasADi Functions of (t, x, p, u): rhs, every variable, guards.

Parameters stay symbolic: the same compiled functions serve simulation and optimisation.
"""
from __future__ import annotations

import itertools
import numbers
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import InputError, ModelError
from .fragment import Fragment, Port, Variable, time


def _full(v: Variable) -> str:
    p = v.fragment.path
    return f"{p}.{v.name}" if p else v.name


@dataclass
class ModeModel:
    """The reduced system in one combination of fragment modes."""

    mode: tuple                 # one mode name per hybrid fragment, in System.hybrid order
    rhs: ca.Function            # (t, x, p, u) -> xdot
    values: ca.Function         # (t, x, p, u) -> all variables, in System.value_names order
    guards: ca.Function         # (t, x, p, u) -> g (one per guard of this mode)
    guard_list: list            # [(hybrid index, Guard)]
    resets: list                # per guard: Function (t, x, p, u) -> x_plus
    exprs: dict                 # symbolic: 'xdot', 'values', 'g', 'solution' {name: expr}
    closed: object = None       # callable: SX in model variables -> SX in (t, x, p, u)


class System:
    """A flattened, assembled model. Build with `assemble(top)`."""

    def __init__(self, top: Fragment):
        self.top = top
        frags = list(top.walk())
        self.fragments = frags
        allvars = [v for f in frags for v in f.vars.values()]
        names = [_full(v) for v in allvars]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ModelError(f"duplicate variable names after flattening: {sorted(dup)}")
        self.var_by_name = dict(zip(names, allvars))
        self.name_of_sym = {str(v.sym): n for n, v in self.var_by_name.items()}
        for n, v in self.var_by_name.items():
            if v.der is not None:
                self.name_of_sym[str(v.der)] = f"der({n})"
        by_kind = lambda k: [n for n in names if self.var_by_name[n].kind == k]
        self.state_names = by_kind("state")
        self.param_names = by_kind("parameter")
        self.input_names = by_kind("input")
        self.algebraic_names = by_kind("algebraic")
        sym = lambda ns: ca.vertcat(*[self.var_by_name[n].sym for n in ns]) if ns else ca.SX(0, 1)
        self.x, self.p, self.u = sym(self.state_names), sym(self.param_names), sym(self.input_names)
        self.xdot = ca.vertcat(*[self.var_by_name[n].der for n in self.state_names]) \
            if self.state_names else ca.SX(0, 1)
        self.nominal = np.array([self.var_by_name[n].nominal for n in self.state_names])
        self.lower = np.array([self.var_by_name[n].lower for n in self.state_names])
        #: inputs whose new samples are steps (not `smooth`): the event loop checks guards there
        self.step_inputs = np.array([not self.var_by_name[n].smooth for n in self.input_names],
                                    dtype=bool)
        self.hybrid = [f for f in frags if f.modes]
        self.initial_mode = tuple(f.initial_mode for f in self.hybrid)
        self._check_symbols(frags)
        self._base = self._connect(frags)
        self._alias()
        self.value_names = (self.state_names + [f"der({n})" for n in self.state_names]
                            + [n for n in self.algebraic_names if n not in self.alias]
                            + sorted(self.alias) + self._output_names())
        self._modes: dict[tuple, ModeModel] = {}
        self._mode_names: dict[tuple, str] = {}

    # ---- structure -------------------------------------------------------------------
    def _output_names(self):
        return [f"{f.path}.{k}" if f.path else k for f in self.fragments for k in f.outputs]

    def _check_symbols(self, frags):
        """Every symbol used in an equation must be a declared variable or time."""
        known = set(self.name_of_sym) | {str(time)}
        for f in frags:
            exprs = [(e, lab) for e, lab in f.equations]
            exprs += [(e, lab) for d, lab in f.mode_equations for e in d.values()]
            exprs += [(g.expr, f"guard {g.name}") for g in f.guards]
            exprs += [(e, f"output {k}") for k, e in f.outputs.items()]
            for e, lab in exprs:
                unknown = [str(s) for s in ca.symvar(e) if str(s) not in known]
                if unknown:
                    raise ModelError(f"{f.path or f.name}: {lab} uses unknown variables {unknown}"
                                     " (not declared in any fragment of this system)")

    def _connect(self, frags):
        """Base residuals: fragment equations plus connection-set equations."""
        eqs = [(e, lab) for f in frags for e, lab in f.equations]
        # Union of connection sets (a port may appear in several connect() calls).
        parent: dict[int, int] = {}
        port_of: dict[int, Port] = {}

        def find(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for f in frags:
            for conn in f.connections:
                for p in conn:
                    if p.fragment is not f and p.fragment.parent is not f:
                        raise ModelError(f"{f.path or f.name}: connect() of {p.path}, which is not "
                                         "a port of this fragment or of one of its children")
                    parent.setdefault(id(p), id(p))
                    port_of[id(p)] = p
                for p in conn[1:]:
                    parent[find(id(p))] = find(id(conn[0]))
        sets: dict[int, list[Port]] = {}
        for i in parent:
            sets.setdefault(find(i), []).append(port_of[i])
        connected = set(parent)
        dangling = [p.path for f in frags for p in f.ports.values()
                    if id(p) not in connected and f.parent is not None]
        if dangling:
            raise ModelError(f"dangling ports (connect them): {', '.join(sorted(dangling))}")
        for ports in sets.values():
            c = ports[0].connector
            label = "connect(" + ", ".join(p.path for p in ports) + ")"
            for fname, _ in c.potentials:
                for p in ports[1:]:
                    eqs.append((p.vars[fname] - ports[0].vars[fname], label))
            for fname, _ in c.flows:
                eqs.append((sum(p.vars[fname] for p in ports[1:]) + ports[0].vars[fname], label))
        return eqs

    def _alias(self):
        """Remove equations a - b = 0 and a + b = 0 between algebraics by substitution."""
        alg = set(self.algebraic_names)
        self.alias: dict[str, ca.SX] = {}          # eliminated name -> expression
        keep, subs_from, subs_to = [], [], []
        for e, lab in self._base:
            if subs_from:
                e = ca.substitute(e, ca.vertcat(*subs_from), ca.vertcat(*subs_to))
            done = False
            if e.op() in (ca.OP_SUB, ca.OP_ADD) and e.n_dep() == 2:
                a, b = e.dep(0), e.dep(1)
                if a.is_symbolic() and b.is_symbolic():
                    na, nb = self.name_of_sym.get(str(a)), self.name_of_sym.get(str(b))
                    sign = 1 if e.op() == ca.OP_SUB else -1
                    for elim, other, en in ((b, a, nb), (a, b, na)):
                        if en in alg and en not in self.alias and not ca.is_equal(a, b):
                            # elim = sign * other  (for SUB: a = b; for ADD: a = -b)
                            val = sign * other
                            subs_to = [ca.substitute(s, elim, val) for s in subs_to]
                            subs_from.append(elim)
                            subs_to.append(val)
                            done = True
                            break
            if not done:
                keep.append((e, lab))
        self._subs = (ca.vertcat(*subs_from), ca.vertcat(*subs_to)) if subs_from else None
        for s, v in zip(subs_from, subs_to):
            self.alias[self.name_of_sym[str(s)]] = v
        self._base = [(self.subst_alias(e), lab) for e, lab in keep]

    def subst_alias(self, e):
        return ca.substitute(e, *self._subs) if self._subs is not None else ca.SX(e)

    # ---- parameters and states -------------------------------------------------------
    def default_params(self) -> dict:
        return {n: self.var_by_name[n].default for n in self.param_names}

    def param_vector(self, values: dict | None = None) -> np.ndarray:
        """Parameter vector from defaults overridden by `values` {full name: value}."""
        vals = self.default_params()
        for k, v in (values or {}).items():
            if k not in vals:
                raise InputError(f"unknown parameter {k!r}; known: {', '.join(self.param_names)}")
            vals[k] = v
        for k in self.param_names:          # defaults taken from another parameter
            src = self.var_by_name[k].default_from
            if src is not None and k not in (values or {}):
                vals[k] = vals[_full(src)]
        missing = [k for k, v in vals.items() if v is None]
        if missing:
            raise InputError(f"parameters without a value: {', '.join(missing)}")
        for k, v in vals.items():
            lo, hi = self.var_by_name[k].bounds
            if not (lo <= v <= hi) or not np.isfinite(v):
                raise InputError(f"parameter {k} = {v!r} {self.var_by_name[k].unit} is outside "
                                 f"its allowed range [{lo:g}, {hi:g}]")
            low = self.var_by_name[k].at_least
            if low is not None and v < vals[_full(low)]:
                raise InputError(f"parameter {k} = {v!r} {self.var_by_name[k].unit} must not be "
                                 f"below {_full(low)} = {vals[_full(low)]!r} {low.unit}")
        return np.array([float(vals[n]) for n in self.param_names])

    def state_vector(self, values: dict | None = None) -> np.ndarray:
        x = np.array([self.var_by_name[n].start for n in self.state_names], dtype=float)
        for k, v in (values or {}).items():
            if k not in self.state_names:
                raise InputError(f"unknown state {k!r}; states: {', '.join(self.state_names)}")
            x[self.state_names.index(k)] = v
        return x

    def set_nominal(self, values: dict):
        """Set states' nominal values {full state name: typical magnitude in the state's
        unit} over the fragments' defaults. Integrators scale by them (x = nominal * x_s,
        atol on x_s); set them before building an integrator."""
        for k, v in values.items():
            if k not in self.state_names:
                raise ModelError(f"nominal for unknown state {k!r}; states: {', '.join(self.state_names)}")
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not 0 < v < np.inf:
                raise ModelError(f"nominal of {k} = {v!r} must be a positive finite number")
            self.nominal[self.state_names.index(k)] = float(v)

    # ---- modes -----------------------------------------------------------------------
    def mode_names(self, mode: tuple) -> str:
        """'frag.path=mode,...' (kept per mode: every event names two)."""
        key = tuple(mode)
        names = self._mode_names.get(key)
        if names is None:
            names = self._mode_names[key] = ",".join(
                f"{f.path or f.name}={m}" for f, m in zip(self.hybrid, key)) or "-"
        return names

    def all_modes(self):
        return list(itertools.product(*[f.modes for f in self.hybrid]))

    def mode_model(self, mode: tuple | None = None) -> ModeModel:
        mode = tuple(mode) if mode is not None else self.initial_mode
        if mode not in self._modes:
            self._modes[mode] = self._reduce(mode)
        return self._modes[mode]

    def _reduce(self, mode: tuple) -> ModeModel:
        sel = {id(f): m for f, m in zip(self.hybrid, mode)}
        eqs = list(self._base)
        for f in self.fragments:
            for d, lab in f.mode_equations:
                eqs.append((self.subst_alias(d[sel[id(f)]]), f"{lab} [{sel[id(f)]}]"))
        unknown_names = [f"der({n})" for n in self.state_names] + \
            [n for n in self.algebraic_names if n not in self.alias]
        unk_syms = [self.var_by_name[n].der for n in self.state_names] + \
            [self.var_by_name[n].sym for n in self.algebraic_names if n not in self.alias]
        solution = solve_blt(eqs, unknown_names, unk_syms, self.name_of_sym)
        sol_syms = ca.vertcat(*unk_syms)
        sol_vals = ca.vertcat(*[solution[n] for n in unknown_names])

        def closed(e):
            """Express e in (t, x, p, u) only."""
            e = self.subst_alias(e)
            return ca.substitute(e, sol_syms, sol_vals)

        xdot = closed(self.xdot)
        outs = [closed(e) for f in self.fragments for e in f.outputs.values()]
        alias_vals = [closed(self.alias[n]) for n in sorted(self.alias)]
        values = ca.vertcat(self.x, xdot, *[solution[n] for n in unknown_names
                                          if not n.startswith("der(")], *alias_vals, *outs)
        args = [time, self.x, self.p, self.u]
        argn = ["t", "x", "p", "u"]
        rhs = ca.Function("rhs", args, [xdot], argn, ["xdot"])
        fval = ca.Function("values", args, [values], argn, ["v"])
        glist, gexprs, resets = [], [], []
        for hi, (f, m) in enumerate(zip(self.hybrid, mode)):
            for g in f.guards:
                if g.mode != m:
                    continue
                glist.append((hi, g))
                gexprs.append(closed(g.expr))
                xp = []
                for n in self.state_names:
                    v = self.var_by_name[n]
                    r = g.reset.get(str(v.sym))
                    xp.append(closed(r) if r is not None else v.sym)
                unknown_reset = set(g.reset) - {str(self.var_by_name[n].sym) for n in self.state_names}
                if unknown_reset:
                    raise ModelError(f"guard {g.name}: reset of non-states {sorted(unknown_reset)}")
                resets.append(ca.Function("reset", args, [ca.vertcat(*xp)], argn, ["x_plus"]))
        g = ca.vertcat(*gexprs) if gexprs else ca.SX(0, 1)
        fg = ca.Function("guards", args, [g], argn, ["g"])
        return ModeModel(mode, rhs, fval, fg, glist, resets,
                         {"xdot": xdot, "values": values, "g": g, "solution": solution}, closed)


def _btf(inc, n_eq, n_unk):
    """CasADi's block triangular form (Dulmage-Mendelsohn) of the incidence pattern
    (rows: equations, columns: unknowns): (nb, rowperm, colperm, rowblock, colblock,
    coarse_rowblock, coarse_colblock), see `casadi.Sparsity.btf`. In the coarse
    decomposition, rows [0, crb[1]) are the unmatched equations and [crb[1], crb[2]) the
    matched ones of the over-determined part; columns [ccb[3], ccb[4]) are the unmatched
    unknowns; ccb[3] is the structural rank."""
    rows = [i for i, js in enumerate(inc) for _ in js]
    cols = [j for js in inc for j in js]
    return ca.Sparsity.triplet(n_eq, n_unk, rows, cols).btf()


def _blocks_in_order(inc, btf):
    """The fine blocks [(equations, unknowns)] of the square part, each block's unknowns
    determined by its equations once every earlier block is solved."""
    nb, rp, cp, rb, cb = btf[:5]
    blocks = [([rp[i] for i in range(rb[k], rb[k + 1])], [cp[j] for j in range(cb[k], cb[k + 1])])
              for k in range(nb)]
    block_of = {j: k for k, (_, vs) in enumerate(blocks) for j in vs}
    needs = [max((block_of[j] for i in eqs for j in inc[i]), default=k)
             for k, (eqs, _) in enumerate(blocks)]
    if all(n <= k for k, n in enumerate(needs)):
        return blocks
    needs = [min((block_of[j] for i in eqs for j in inc[i]), default=k)
             for k, (eqs, _) in enumerate(blocks)]
    if all(n >= k for k, n in enumerate(needs)):
        return blocks[::-1]                     # block upper triangular: solve from the end
    raise RuntimeError("casadi.Sparsity.btf: blocks not in triangular order")


def solve_blt(eqs, unknown_names, unk_syms, name_of_sym) -> dict:
    """Solve residuals `eqs` [(expr, label)] for the unknowns by block-lower-triangular
    sorting (`casadi.Sparsity.btf`, no recursion). Returns {unknown name: expression free
    of unknowns}."""
    n_eq, n_unk = len(eqs), len(unknown_names)
    index = {str(s): i for i, s in enumerate(unk_syms)}
    inc = [sorted({index[str(s)] for s in ca.symvar(e) if str(s) in index}) for e, _ in eqs]
    if n_eq != n_unk:
        hint = _overdetermined(eqs, inc, n_unk) if n_eq > n_unk else ""
        raise ModelError(f"{n_eq} equations for {n_unk} unknowns "
                         f"({'too many equations' if n_eq > n_unk else 'too few equations'}); "
                         f"unknowns: {', '.join(unknown_names)}{hint}")
    if n_unk == 0:
        return {}
    btf = _btf(inc, n_eq, n_unk)
    rp, cp, crb, ccb = btf[1], btf[2], btf[5], btf[6]
    if ccb[3] < n_unk:                          # structural rank below n
        unmatched = [unknown_names[cp[j]] for j in range(ccb[3], ccb[4])]
        free = [eqs[rp[i]][1] for i in range(crb[0], crb[1])]
        raise ModelError("structurally singular: no equation determines "
                         f"{', '.join(unmatched)} (equations left over: {', '.join(free)})")
    value, out = {}, {}                         # unknown index -> solved expression
    for block, vs in _blocks_in_order(inc, btf):
        r = ca.vertcat(*[eqs[i][0] for i in block])
        known = sorted({j for i in block for j in inc[i]} - set(vs))   # all solved already
        if known:
            r = ca.substitute(r, ca.vertcat(*[unk_syms[j] for j in known]),
                              ca.vertcat(*[value[j] for j in known]))
        w = ca.vertcat(*[unk_syms[j] for j in vs])
        J = ca.jacobian(r, w)
        if ca.depends_on(J, w):
            names = ", ".join(unknown_names[j] for j in vs)
            raise ModelError(f"nonlinear algebraic loop in {names} "
                             f"(equations: {', '.join(eqs[i][1] for i in block)}) cannot be "
                             "solved symbolically; make one of them a state or linearise it")
        r0 = ca.substitute(r, w, ca.DM.zeros(w.shape))
        if len(vs) == 1:
            if J.is_zero():
                raise ModelError(f"equation {eqs[block[0]][1]} does not determine "
                                 f"{unknown_names[vs[0]]}")
            sol = -r0 / J
        else:
            sol = ca.solve(J, -r0)
        for k, j in enumerate(vs):
            value[j] = sol[k]
            out[unknown_names[j]] = sol[k]
    return out


def _overdetermined(eqs, inc, n_unk) -> str:
    """Where a system with more equations than unknowns is over-constrained: the
    over-determined part of the Dulmage-Mendelsohn decomposition (`_btf`: the equations
    left unmatched by a maximum matching and those that compete with them for the same
    unknowns). Connections among them are named first: two fragments that both fix the
    same motion (two sources, or two bodies that each own states of it) meet in a
    connect()."""
    btf = _btf(inc, len(eqs), n_unk)
    rp, crb = btf[1], btf[5]
    seen = {rp[i] for i in range(crb[0], crb[2])}
    labels = list(dict.fromkeys(eqs[i][1] for i in sorted(seen)))
    conns = [lab for lab in labels if lab.startswith("connect(")]
    others = [lab for lab in labels if lab not in conns]
    if conns:
        return (f"; the likely over-constrained connection: {'; '.join(conns)} (its fragments "
                "together fix the same variables twice"
                + (f"; other over-determined equations: {', '.join(others)})" if others else ")"))
    return f"; over-determined equations: {', '.join(labels)}"


def assemble(top: Fragment) -> System:
    """Flatten and check a fragment tree; modes are reduced lazily, on first use."""
    return System(top)
