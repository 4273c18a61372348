"""The hybrid integrator: CVODES (through CasADi) between events, the project's own event
loop at events, and forward sensitivities that stay correct through events.

How a run goes, on a uniform output grid of spacing `dt`:

1. From a grid point, one compiled CVODES call integrates a chunk of up to `chunk`
   intervals in the current mode (states scaled by their nominal values); after an
   event chunks restart at a tenth of that and double while no event comes.
2. Every guard of the mode is evaluated on the chunk's points, with its time derivative;
   an interval holds a crossing when a guard changes sign from >= 0 to < 0, or when the
   cubic Hermite interpolant of the guard dips below zero between two positive values.
3. The first such crossing is located by Newton steps on the guard's time derivative
   (Illinois steps where Newton leaves the bracket) on short integrations from the
   interval's start, to `event_tol` (default 1e-10 s); the event lies 1 to 2 event_tol
   past the root, where the guard is already negative.
4. The guard's reset is applied and the new mode entered; the new mode's guards are
   checked at once (a guard already past its threshold, or at zero and falling, fires
   immediately: chained events at the same instant). More than `max_chain` changes at one
   instant, or more than `chatter_count` within `chatter_window` seconds, stop the run
   with a `ChatteringError` that says where and between which modes.
5. Sensitivities S = dx/dq for chosen parameters and initial states q are propagated
   between events by one CVODES/IDAS integration of the ODE augmented with its forward
   sensitivity equations S' = f_x S + f_q (`_ModeFns.sens`; the trajectory itself comes
   from the plain integrator, so a sensitivity run has a plain run's values). At an
   event at tau with guard g, reset R, fields f- (before) and f+ (after):

       dtau/dq = -(g_x S- + g_q) / (g_x f- + g_t)
       S+      = R_x (S- + f- dtau/dq) + R_q - f+ dtau/dq         (saltation)

   applied through every reset of a chain, with f+ the field of the final mode.

Integral costs are quadrature states appended to x (they are never reset).
"""
from __future__ import annotations

import array
import collections
import contextlib
import sys
import threading
import time as _time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.linalg import lapack

from ..errors import ChatteringError, InputError, NumericalError, interrupted
from . import fixed_step
from .assembly import System
from .fragment import time as tsym


#: The cubic Hermite basis (h00, h10, h01, h11) at 33 points of an interval (`_candidates`).
_S = np.linspace(0.0, 1.0, 33)
_HERMITE = np.stack([2 * _S**3 - 3 * _S**2 + 1, _S**3 - 2 * _S**2 + _S,
                     -2 * _S**3 + 3 * _S**2, _S**3 - _S**2], axis=1)


class RK4Refused(NumericalError):
    """An RK4 run that cannot meet its tolerances: the local-error estimate above them,
    a step above the stability limit at a mode entry, or a non-finite state."""


@dataclass
class Event:
    """One mode change. `x_before`/`x_after`: the state vector (states then quadratures,
    in `HybridIntegrator.x_names` order) just before and just after the guard's reset;
    `t_sens`: d(t)/d(q) for the run's sensitivity names q [s per unit of q], shape (ns,)
    (zeros for an event at a fixed time: an entry check at the start or at an input
    step), or None in a run without sensitivities. Events chained at one instant share
    their time and its sensitivity."""

    t: float
    guard: str
    mode_before: str
    mode_after: str
    chained: bool = False
    x_before: np.ndarray | None = None
    x_after: np.ndarray | None = None
    t_sens: np.ndarray | None = None


@dataclass
class SimResult:
    """Result of `HybridIntegrator.run`. Rows are grid points."""

    t: np.ndarray
    x: np.ndarray                       # (nt, nx + nq): states then quadratures
    mode_index: np.ndarray              # (nt,) index into `modes`
    modes: list                         # mode tuples
    events: list
    params: np.ndarray
    u: np.ndarray                       # (nt, nu)
    integrator: "HybridIntegrator"
    sens: np.ndarray | None = None      # (nt, nx + nq, ns)
    sens_names: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)

    @property
    def system(self) -> System:
        return self.integrator.system

    def state(self, name) -> np.ndarray:
        return self.x[:, self.integrator.x_names.index(name)]

    def quad(self, name) -> float:
        """Final value of a quadrature (integral cost)."""
        return float(self.x[-1, self.integrator.x_names.index(name)])

    def quad_sens(self, name) -> np.ndarray:
        return self.sens[-1, self.integrator.x_names.index(name), :]

    def value(self, name) -> np.ndarray:
        """Any model variable (state, derivative, algebraic, alias, output) on the grid."""
        return self.values([name])[:, 0]

    def values(self, names) -> np.ndarray:
        """Several model variables on the grid, shape (nt, len(names))."""
        names = tuple(names)
        out = np.empty((len(self.t), len(names)))
        hi = self.integrator
        for mi, mode in enumerate(self.modes):
            sel = np.nonzero(self.mode_index == mi)[0]
            if len(sel):
                out[sel] = hi.sample(("vals", tuple(mode), names),
                                     lambda: hi.value_function(mode, names), self, sel)["v"]
        return out

    def value_sens(self, name) -> np.ndarray:
        """d(variable)/d(sens parameters) on the grid, shape (nt, ns)."""
        return self.integrator._value_sens(self, name)

    def event_counts(self) -> dict:
        c = collections.Counter(e.guard for e in self.events)
        return dict(sorted(c.items()))


class _ModeFns:
    """Compiled functions of one mode, built on first use."""

    cscan = None        # the chunk and piece in C (RK4, compiled: fixed_step.CompiledScan)

    def __init__(self, hi: "HybridIntegrator", mode: tuple):
        s, self.hi = hi.system, hi
        self.mm = mm = s.mode_model(mode)
        nx, nq = hi.nx, hi.nq
        t, x, p, u = tsym, s.x, s.p, s.u
        quad = [mm.closed(e) for e in hi.quad_exprs]
        f = ca.vertcat(mm.exprs["xdot"], *quad)
        xa = ca.vertcat(x, hi.qsym)
        args, argn = [t, xa, p, u], ["t", "x", "p", "u"]
        D = ca.densify          # dense outputs: every call goes through a FunctionBuffer
        self.f = ca.Function("f", args, [D(f)], argn, ["f"])
        g = mm.exprs["g"]
        self.ng = g.shape[0]
        gdot = ca.jtimes(g, xa, f) + ca.jacobian(g, t) if self.ng else ca.SX(0, 1)
        # n: what a state error of one nominal value per state does to each guard (the
        # guards' noise levels, `_Run.guards`).
        noise = ca.mtimes(ca.fabs(D(ca.jacobian(g, xa))), ca.DM(hi.nominal))
        self.g = ca.Function("g", args, [D(g), D(gdot), D(noise)], argn, ["g", "gdot", "n"])
        self.gjac = ca.Function("gjac", args, [D(g), D(ca.jacobian(g, xa)), D(ca.jacobian(g, t)),
                                               D(ca.jacobian(g, p))], argn, ["g", "gx", "gt", "gp"])
        # Resets: with their Jacobians (the sensitivities' saltation), and the state
        # alone (plain runs: the Jacobian in p is nx x np dense).
        self.resets, self.jumps = [], []
        for r in mm.resets:
            xp = ca.vertcat(r(t, x, p, u), hi.qsym)
            self.resets.append(ca.Function("R", args, [D(xp), D(ca.jacobian(xp, xa)),
                                                       D(ca.jacobian(xp, p))],
                                           argn, ["xp", "Rx", "Rp"]))
            self.jumps.append(ca.Function("R", args, [D(xp)], argn, ["xp"]))
        # Scaled ODEs for CVODES: x = nominal * xs.
        n = ca.DM(hi.nominal)
        xs, tau = ca.SX.sym("xs", nx + nq), ca.SX.sym("tau")
        t0, h = ca.SX.sym("t0"), ca.SX.sym("h")
        ode_chunk = self.f(t0 + tau, n * xs, p, u) / n
        ode_part = h * self.f(t0 + h * tau, n * xs, p, u) / n
        self.dae_chunk = {"x": xs, "t": tau, "p": ca.vertcat(p, t0), "u": u, "ode": ode_chunk}
        self.dae_part = {"x": xs, "t": tau, "p": ca.vertcat(p, t0, h), "u": u, "ode": ode_part}
        self._psym, self._extra = p, {"chunk": [t0], "part": [t0, h]}
        self.opts = dict(hi.solver_opts)
        self._chunks, self._sens, self._gmaps = {}, {}, {}
        self._part = None

    @property
    def part(self):
        """The CVODES integrator over one stretch [t0, t0 + h] (x0, p = [p; t0; h], u)."""
        if self._part is None:
            with self.hi.building():
                self._part = ca.integrator("part", "cvodes", self.dae_part, 0.0, [1.0], self.opts)
        return self._part

    def chunk(self, M, dt):
        key = (M, dt)
        if key not in self._chunks:
            # CVODES in CasADi 3.8 fails at jumps of a piecewise-constant input on an
            # output grid (CasADi's tracker, #3189); IDAS handles them, so systems with step
            # inputs use IDAS for chunks (the short constant-input steps stay on CVODES).
            # Smooth inputs (a road's piecewise polynomial) have no jumps: CVODES.
            plugin = "idas" if self.hi.system.step_inputs.any() else "cvodes"
            with self.hi.building():
                self._chunks[key] = ca.integrator("chunk", plugin, self.dae_chunk, 0.0,
                                                  [dt * (k + 1) for k in range(M)], self.opts)
        return self._chunks[key]

    def gmap(self, n):
        if n not in self._gmaps:
            with self.hi.building():
                self._gmaps[n] = self.g.map("gmap", "serial", n, [2], [])   # p not repeated
        return self._gmaps[n]

    def sens(self, which, ns, M=1, dt=1.0):
        """The integrator of the ODE ('chunk' on M grid intervals of dt, or 'part' over
        one stretch) with forward sensitivities for `ns` directions: inputs x0 = [xs;
        vec(S)] and p = [p; t0 (, h); vec(E)] (E the (np, ns) parameter seeds), output
        xf = [xs; vec(S)] at the grid points, S' = f_xs S + f_p E.

        S comes from one integration of the ODE augmented with its sensitivity equations
        (CasADi's generic forward derivative of an integrator integrates the trajectory
        again beside an augmented copy: on the 16-window valve rig 4.7x a plain run;
        this 1.4x), in which the sensitivities take part in the error test (as CVODES's
        errconS). (Kept out of it, carried as S / 2^100, i.e. with an absolute tolerance
        of 2^100 atol, they also leave the corrector's convergence test, and gradients of
        the tuning objective and of the valve fit came out wrong by 1e2 to 1e8 relative.)
        That integration's steps differ from the plain one's, so the trajectory xs comes
        from the plain integrator (the call a plain run makes): a sensitivity run gives a
        plain run's values to the last bit."""
        key = (which, ns, M, dt)
        if key not in self._sens:
            dae = self.dae_chunk if which == "chunk" else self.dae_part
            xs, ode, p = dae["x"], dae["ode"], self._psym
            S = ca.SX.sym("S", xs.numel(), ns)
            E = ca.SX.sym("E", p.numel(), ns)
            dS = ca.mtimes(ca.jacobian(ode, xs), S) + ca.mtimes(ca.jacobian(ode, p), E)
            aug = {"x": ca.vertcat(xs, ca.vec(S)), "t": dae["t"], "u": dae["u"],
                   "p": ca.vertcat(p, *self._extra[which], ca.vec(E)),
                   "ode": ca.vertcat(ode, ca.vec(dS))}
            if which == "chunk":
                plugin = "idas" if dae["u"].numel() else "cvodes"   # see `chunk`
                grid, plain = [dt * (k + 1) for k in range(M)], self.chunk(M, dt)
            else:
                plugin, grid, plain = "cvodes", [1.0], self.part
            F = ca.integrator(f"{which}_sens", plugin, aug, 0.0, grid, self.opts)
            x0, pp = ca.MX.sym("x0", aug["x"].numel()), ca.MX.sym("p", aug["p"].numel())
            u = ca.MX.sym("u", F.sparsity_in("u"))
            xf = ca.vertcat(plain(x0=x0[: xs.numel()], p=pp[: plain.nnz_in("p")], u=u)["xf"],
                            F(x0=x0, p=pp, u=u)["xf"][xs.numel():, :])
            self._sens[key] = ca.Function(f"{which}_sens", [x0, pp, u], [xf],
                                          ["x0", "p", "u"], ["xf"])
        return self._sens[key]


class _RK4Fns(_ModeFns):
    """A mode's functions for the fixed-step path (`fixed_step`): chunks and parts of
    `nsub` RK4 steps per output interval with the CVODES ones' interfaces, the part with
    2 nsub steps for the error estimate, the Jacobian for the stability check, and the
    event loop's functions; compiled into one library when a C compiler is there."""

    def __init__(self, hi: "HybridIntegrator", mode: tuple, nsub: int):
        super().__init__(hi, mode)
        s = hi.system
        self.nsub, self.npar = nsub, s.p.numel()
        n = ca.DM(hi.nominal)
        xs = ca.SX.sym("xs", hi.nx + hi.nq)
        ode = lambda t, z: self.f(t, n * z, s.p, s.u) / n
        t, xa = tsym, ca.vertcat(s.x, hi.qsym)
        jac = ca.densify(ca.jacobian(self.f(t, xa, s.p, s.u), xa))

        def named(F, name):         # unique names in one library; cse for the interpreter
            sx = F.sx_in()
            return ca.Function(name, sx, F.call(sx), F.name_in(), F.name_out(), {"cse": True})

        # (gjac serves only the sensitivities' saltation: CVODES runs; not compiled)
        funcs = [fixed_step.rk4_part(ode, xs, s.p, s.u, 1, "bo_step"),
                 ca.Function("bo_jac", [t, xa, s.p, s.u], [jac], ["t", "x", "p", "u"], ["J"]),
                 named(self.f, "bo_f"), named(self.g, "bo_g")]
        funcs += [named(R, f"bo_reset{i}") for i, R in enumerate(self.jumps)]
        lib, so, self.cscan = None, None, None
        if hi.compiled:
            name = s.mode_names(mode).replace("+", "p").replace("-", "m")
            # (one step compiled, composed nsub times: one library serves every nsub; the
            # chunk with its checks in C, scan.c)
            tag = "_".join(["bo", *"".join(c if c.isalnum() else " " for c in name).split()])
            built = fixed_step.compile_functions(funcs[:4], tag, hi.build_stats,
                                                 extra=fixed_step.scan_source())
            if built is not None:
                lib, so = built
            if lib is not None and funcs[4:]:      # the resets, once per event: -O0
                cold = fixed_step.compile_functions(funcs[4:], tag + "_resets", hi.build_stats,
                                                    fixed_step.COLD_CFLAGS)
                lib = lib + cold[0] if cold is not None else None
        if lib is not None:
            self.cscan = fixed_step.CompiledScan(
                so, hi.nx + hi.nq, self.npar, s.u.numel(), self.ng, hi.chunk, hi.err_stride,
                hi.nominal, np.where(np.isfinite(hi.lower), hi.lower, -np.inf), hi.rk4_rtol,
                hi.rk4_atol, hi.solver_opts["abstol"], hi.event_tol, _HERMITE)
        (step, self.jac, self.f, self.g), self.jumps = (lib or funcs)[:4], (lib or funcs)[4:]
        # the compiled step composed n times; interpreted: the steps written out (1.5x
        # faster than composed)
        self._n_steps = (lambda n, name: fixed_step.repeat_steps(step, n, self.npar, name)) \
            if lib else (lambda n, name: fixed_step.rk4_part(ode, xs, s.p, s.u, n, name))
        self._parts, self._fines, self._pieces = {}, {}, {}

    def steps(self, n):
        """The part with n RK4 steps per stretch (x0, p = [p; t0; h], u) -> xf."""
        if n not in self._parts:
            with self.hi.building():
                self._parts[n] = self._n_steps(n, f"rk4_part{n}")
        return self._parts[n]

    @property
    def part(self):
        return self.steps(self.nsub)

    def piece(self, check):
        """The part fused with the guards at its end, in one call: (x0, p = [p; t0; h], u)
        -> xf (scaled), g, gdot, n at (t0 + h, xf); with `check` also xfine (the half
        steps' result) and err, xf's local error estimate (`_Run._rk4_error`)."""
        if check not in self._pieces:
            with self.hi.building():
                hi, part = self.hi, self.part
                x0, pp = ca.MX.sym("x0", part.size1_in(0)), ca.MX.sym("p", self.npar + 2)
                u = ca.MX.sym("u", part.size1_in(2))
                xf = part(x0, pp, u)
                out, names = [xf], ["xf"]
                if check:
                    xh = self.fine(x0, pp, u)
                    out, names = [xf, xh, self._error(xf, xh)], ["xf", "xfine", "err"]
                out += self.g(pp[self.npar] + pp[self.npar + 1], xf * ca.DM(hi.nominal),
                              pp[: self.npar], u)
                self._pieces[check] = ca.Function("piece", [x0, pp, u], out, ["x0", "p", "u"],
                                                  names + ["g", "gdot", "n"])
        return self._pieces[check]

    @property
    def fine(self):
        """The part with the half steps (the error estimate's comparison)."""
        return self.steps(2 * self.nsub)

    def _error(self, coarse, fine):
        """`_Run._rk4_error` in CasADi symbols, per column: (1, m)."""
        hi = self.hi
        d = (coarse - fine) * (16 / 15) / (hi.rk4_rtol * ca.fabs(fine) + hi.rk4_atol)
        return ca.sqrt(ca.sum1(d * d) / d.size1())

    def chunk(self, M, dt):
        key = (M, dt)
        if key not in self._chunks:
            with self.hi.building():
                self._chunks[key] = fixed_step.rk4_chunk(self.part, M, dt, self.npar)
        return self._chunks[key]

    def chunk_scan(self, M, dt):
        """The chunk fused with what the event loop asks of it, in one call: (x0, p =
        [p; t0], u (nu, M + 1)) -> xf (nx, M) scaled; g, gdot, n (ng, M + 1) at the grid
        points (point i with input column i); err (1, #samples): the local error
        estimates of intervals 0, err_stride, 2 err_stride, ... (`_Run._estimate`);
        low (1, M): how many states are at or below their lower limit at each point."""
        key = ("scan", M, dt)
        if key not in self._chunks:
            with self.hi.building():
                hi, npar = self.hi, self.npar
                x0, pp = ca.MX.sym("x0", hi.nx + hi.nq), ca.MX.sym("p", npar + 1)
                U = ca.MX.sym("u", self.part.size1_in(2), M + 1)
                xf = self.chunk(M, dt)(x0, pp, U[:, :M])
                XX = ca.horzcat(x0, xf)
                T = pp[npar] + ca.DM(dt * np.arange(M + 1)).T
                out = list(self.gmap(M + 1)(T, XX * ca.repmat(ca.DM(hi.nominal), 1, M + 1),
                                            pp[:npar], U))
                i = list(range(0, M, hi.err_stride))
                xh = self.fine_map(len(i))(XX[:, i], ca.vertcat(pp[:npar], dt), T[:, i], U[:, i])
                err = self._error(XX[:, [j + 1 for j in i]], xh)
                lo = np.nonzero(np.isfinite(hi.lower))[0].tolist()    # states with a limit
                low = ca.sum1(ca.le(xf[lo, :] * ca.repmat(ca.DM(hi.nominal[lo]), 1, M),
                                    ca.repmat(ca.DM(hi.lower[lo]), 1, M))) if lo else \
                    ca.DM.zeros(1, M)
                self._chunks[key] = ca.Function("chunk_scan", [x0, pp, U], [xf, *out, err, low],
                                                ["x0", "p", "u"],
                                                ["xf", "g", "gdot", "n", "err", "low"])
        return self._chunks[key]

    def fine_map(self, m):
        """(x0 (nx, m), p = [p; h], t0 (1, m), u (nu, m)) -> xf (nx, m): the 2 nsub-step
        part from m points over h each."""
        if m not in self._fines:
            with self.hi.building():
                fine = self.fine
                x0 = ca.MX.sym("x0", fine.size1_in(0), m)
                pp, t0 = ca.MX.sym("p", self.npar + 1), ca.MX.sym("t0", 1, m)
                u = ca.MX.sym("u", fine.size1_in(2), m)
                P = ca.vertcat(ca.repmat(pp[: self.npar], 1, m), t0, ca.repmat(pp[self.npar], 1, m))
                self._fines[m] = ca.Function("fine_map", [x0, pp, t0, u], [fine.map(m)(x0, P, u)],
                                             ["x0", "p", "t0", "u"], ["xf"])
        return self._fines[m]

    def sens(self, *a, **k):
        raise InputError("sensitivities need integrator='cvodes'")


class _Buffered:
    """A CasADi Function evaluated through its FunctionBuffer: arguments and results live
    in array.array buffers that numpy reads and writes without copies. Converting a DM
    result of 10^5 elements to numpy costs about 3 ms, more than the CVODES call that made
    it. Called like the Function with keyword arguments (missing ones are zero); returns
    {output name: numpy array of the output's shape}. Dense inputs and outputs only."""

    def __init__(self, F: ca.Function):
        if not all(F.sparsity_out(i).is_dense() for i in range(F.n_out())):
            # (a map over one point of a constant has a structurally zero output)
            a = F.mx_in()
            F = ca.Function(F.name(), a, [ca.densify(o) for o in F.call(a)], F.name_in(),
                            F.name_out())
        if not self.applies(F):
            raise ValueError(f"{F.name()}: sparse inputs; call it directly")
        self._F = F                      # kept alive beside its buffer
        self.buf, self.ev = F.buffer()
        self.name = F.name()
        self.names_in = set(F.name_in())
        self._mem, self.args, self.res = [], {}, {}
        for i in range(F.n_in()):
            a = array.array("d", bytes(8 * F.sparsity_in(i).nnz()))
            self._mem.append(a)
            self.buf.set_arg(i, a)
            if len(a):
                self.args[F.name_in(i)] = np.frombuffer(a)
        for i in range(F.n_out()):
            sp = F.sparsity_out(i)
            a = array.array("d", bytes(8 * sp.nnz()))
            self._mem.append(a)
            self.buf.set_res(i, a)
            v = np.frombuffer(a) if len(a) else np.zeros(0)
            # (a view of the buffer in the output's shape: CasADi stores column-major)
            self.res[F.name_out(i)] = v.reshape(sp.size2(), sp.size1()).T

    @staticmethod
    def applies(F: ca.Function) -> bool:
        return all(F.sparsity_in(i).is_dense() for i in range(F.n_in())) and \
            all(F.sparsity_out(i).is_dense() for i in range(F.n_out()))

    def __call__(self, **kw):
        if not self.names_in.issuperset(kw):
            raise TypeError(f"{self.name}: no input(s) {sorted(set(kw) - self.names_in)}")
        for name, view in self.args.items():
            v = kw.get(name)
            if v is None:
                view[:] = 0.0
            elif isinstance(v, np.ndarray) and v.ndim < 2:
                view[:] = v
            else:
                view[:] = np.asarray(v, float).ravel(order="F")
        self.ev()
        return {name: v.copy() for name, v in self.res.items()}


class HybridIntegrator:
    """Hybrid simulation with events and forward sensitivities on one compiled system.

    Parameters
    ----------
    system : System from `assemble`.
    dt : output grid spacing [s]; events are located between grid points.
    quadratures : {name: SX integrand in model variables, or (integrand, nominal value)};
        integrated as extra states (the nominal value scales their absolute tolerance).
    rtol, atol : CVODES tolerances; atol applies to states scaled by their nominal values.
    chunk : grid intervals per CVODES call between events.
    event_tol : bracket width at which event location stops [s].
    max_chain, chatter_count, chatter_window : chattering detection (see module doc).
    max_events : a run stops with NumericalError beyond this many events.
    integrator : 'cvodes' (the default) or 'rk4': fixed-step RK4 chunks (`fixed_step`)
        in the same event loop. Runs with sensitivities always use CVODES.
    rk4_step : the largest RK4 step [s] (default: 0.5 ms, at most half the stability
        limit at the start); each output interval takes ceil(dt / rk4_step) equal steps.
    rk4_rtol, rk4_atol : the RK4 path's tolerances on its local error per output
        interval (estimated on every 10th interval of a chunk by a comparison with twice
        the steps; CVODES's weighted RMS norm on the nominal-scaled states). An interval
        above them (a fast transient: the start, a steep switch) takes the half steps'
        result where that meets them, else CVODES integrates that interval; RK4 goes on
        after it. (CVODES's rtol/atol bound its error per internal step,
        a few per output interval; at rtol 1e-6 the RK4 path at its tolerances had the
        smaller global error on the elevation axis.)
    compiled : compile the RK4 path's functions with the C compiler (if there is one).
    fallback : False: an RK4 run stops with a NumericalError (RK4Refused) where its
        error estimate exceeds its tolerances, or where its step is above the stability
        limit at a mode entry; True: CVODES takes over those intervals, a mode entered
        with the step above its stability limit runs on with a smaller step (at most half
        the limit; `_Run._check_step`), and a non-finite state hands the whole run to
        CVODES.
    """

    def __init__(self, system: System, dt: float, *, quadratures: dict | None = None,
                 rtol=1e-7, atol=1e-9, chunk=200, event_tol=1e-10, max_chain=8,
                 chatter_count=40, chatter_window=1e-3, max_events=200000,
                 max_num_steps=200000, solver_opts: dict | None = None,
                 integrator="cvodes", rk4_step=None, rk4_rtol=1e-4, rk4_atol=1e-6,
                 compiled=True, fallback=True):
        if not dt > 0:
            raise InputError(f"dt = {dt!r} s must be positive")
        self.integrator = self._kind(integrator)
        if rk4_step is not None and not (float(rk4_step) > 0 and np.isfinite(rk4_step)):
            raise InputError(f"rk4_step = {rk4_step!r} s must be positive and finite")
        self.rk4_step = None if rk4_step is None else float(rk4_step)
        self.compiled, self.fallback = bool(compiled), bool(fallback)
        self.rk4_rtol, self.rk4_atol = float(rk4_rtol), float(rk4_atol)
        self.err_stride = 10        # every 10th interval of a chunk gets an error estimate
        self.build_stats: dict = {}
        self.build_s = 0.0          # seconds spent building mode functions, in all
        self._build_depth = 0       # (`building`: nested builds are counted once)
        self.system, self.dt, self.chunk = system, float(dt), int(chunk)
        quads = {k: (v if isinstance(v, tuple) else (v, 1.0)) for k, v in (quadratures or {}).items()}
        if not system.state_names and not quads:
            # CVODES needs a state: a system without one (guards in t only) integrates
            # the elapsed time as a quadrature.
            quads = {"elapsed_s": (ca.SX(1), 1.0)}
        self.quad_names = list(quads)
        self.quad_exprs = [ca.SX(e) for e, _ in quads.values()]
        self.nq = len(self.quad_names)
        self.qsym = ca.SX.sym("q", self.nq)
        self.nx = len(system.state_names)
        self.x_names = system.state_names + self.quad_names
        self.nominal = np.concatenate([system.nominal, [float(n) for _, n in quads.values()]])
        self.lower = np.concatenate([system.lower, np.full(len(quads), -np.inf)])
        self.event_tol, self.max_chain = event_tol, max_chain
        self.chatter_count, self.chatter_window = chatter_count, chatter_window
        self.max_events = max_events
        self.solver_opts = {"abstol": atol, "reltol": rtol, "max_num_steps": max_num_steps,
                            **(solver_opts or {})}
        self._fns: dict[tuple, _ModeFns] = {}
        self._values: dict = {}
        self._buffered: dict = {}
        self._blocks: dict = {}     # `sample`'s maps
        # one run at a time: the buffered calls and the compiled chunk's work arrays are
        # the integrator's own (threads sharing an integrator take turns)
        self._lock = threading.RLock()

    @contextlib.contextmanager
    def building(self):
        """Time what is built inside into build_s; a build inside another (a chunk that
        builds its part) is the outer one's time, counted once."""
        self._build_depth += 1
        t0 = _time.perf_counter()
        try:
            yield
        finally:
            self._build_depth -= 1
            if not self._build_depth:
                self.build_s += _time.perf_counter() - t0

    def call(self, F: ca.Function, **kw) -> dict:
        """Evaluate F (an integrator) with numpy arguments; numpy results, by name."""
        key = id(F)
        if key not in self._buffered:       # F kept alive beside its buffer
            with self.building():
                self._buffered[key] = (F, _Buffered(F))
        return self._buffered[key][1](**kw)

    @staticmethod
    def _kind(integrator):
        if integrator not in ("cvodes", "rk4"):
            raise InputError(f"integrator = {integrator!r}; allowed: cvodes, rk4")
        return integrator

    def fns(self, mode, nsub=None) -> _ModeFns:
        """A mode's functions: CVODES (nsub None) or RK4 with nsub steps per interval."""
        key = (tuple(mode), nsub)
        if key not in self._fns:
            with self.building():
                self._fns[key] = _ModeFns(self, key[0]) if nsub is None else \
                    _RK4Fns(self, key[0], nsub)
        return self._fns[key]

    def default_nsub(self, h_limit=float("inf")) -> int:
        """RK4 steps per output interval: rk4_step, or 0.5 ms and at most half the
        stability limit `h_limit` [s]."""
        h = self.rk4_step or min(fixed_step.DEFAULT_STEP_S,
                                 fixed_step.STABILITY_MARGIN * h_limit)
        return max(1, int(np.ceil(self.dt / h * (1 - 1e-12))))

    def compile(self, modes=None):
        """Build the functions of the given (default: all) modes now, not on first use
        (for integrator='rk4' those of the default step)."""
        for m in modes or self.system.all_modes():
            self.fns(m, self.default_nsub() if self.integrator == "rk4" else None)

    def stability_limit(self, mode, t, x, p, u, nsub=None, step=None) -> float:
        """The largest stable RK4 step [s] at (t, x) in `mode`, from the eigenvalues of
        the Jacobian of the right-hand side (`fixed_step.stability_limit`); `nsub`: whose
        RK4 functions evaluate it (default: those of the default step). With `step` [s]
        given, a step that is stable for any eigenvalue directions returns the lower
        bound SAFE_RADIUS / max|lambda| instead of the exact limit."""
        fn = self.fns(mode, nsub or self.default_nsub())
        J = fn.cscan.jacobian(t, x, p, u) if fn.cscan is not None else \
            self.call(fn.jac, t=t, x=x, p=p, u=u)["J"]
        # (LAPACK's dgeev itself: 70 us against numpy's eigvals 110-140 us on the axis's
        # 19 x 19, once per mode entry)
        wr, wi, _, _, info = lapack.dgeev(J, compute_vl=0, compute_vr=0)
        lam = wr + 1j * wi if info == 0 and np.isfinite(J).all() else np.linalg.eigvals(J)
        rho = float(np.abs(lam).max()) if len(lam) else 0.0
        if step is not None and step * rho <= fixed_step.SAFE_RADIUS:
            return fixed_step.SAFE_RADIUS / rho if rho else float("inf")
        return fixed_step.stability_limit(lam)

    # ------------------------------------------------------------------------------------
    def run(self, duration: float, *, x0=None, params=None, u=None, t0=0.0, mode=None,
            sens=None, x0_sens=None, sens_scale=None, progress=None,
            integrator=None) -> SimResult:
        """Simulate `duration` seconds on the grid t0 + k dt (and t0 + duration, when the
        duration is not a multiple of dt: the last interval is then shorter).

        x0 : state vector (numpy, length nx) or {name: value} over the defaults.
        params : parameter vector or {name: value} over the defaults.
        u : (nt, nu) input samples, held constant on [t_k, t_k+1).
        mode : initial mode: a tuple with one mode name per hybrid fragment (in
               `system.hybrid` order), or {fragment path: mode} over the initial modes.
        sens : names of parameters and of initial states ('x0:<state name>') to
               differentiate with respect to. x0_sens (nx, ns) overrides the initial
               sensitivity (for initial states that depend on parameters).
        sens_scale : {parameter name: typical magnitude} for the sensitivity columns'
               scaling (default: |value|, else the parameter's declared scale, else the
               width of its finite bounds); it changes the error test, not the result.
        progress : callable(t) called after each chunk (for progress reports).
        integrator : 'cvodes' | 'rk4' for this run (default: the integrator's own; a run
               with sensitivities uses CVODES unless 'rk4' is asked for, which it refuses).
        Threads sharing an integrator take turns: one run at a time.
        """
        with self._lock:
            return self._run(duration, x0, params, u, t0, mode, sens, x0_sens, sens_scale,
                             progress, integrator)

    def _run(self, duration, x0, params, u, t0, mode, sens, x0_sens, sens_scale, progress,
             integrator):
        s = self.system
        tg = self.grid(duration, t0)
        nsteps = len(tg) - 1
        p = params if isinstance(params, np.ndarray) else s.param_vector(params)
        x = x0 if isinstance(x0, np.ndarray) else s.state_vector(x0)
        x = np.concatenate([np.asarray(x, float), np.zeros(self.nq)])
        nu = len(s.input_names)
        if u is None:
            if nu:
                raise InputError(f"inputs {s.input_names} need samples (u)")
            u = np.zeros((nsteps + 1, 0))
        u = np.asarray(u, float).reshape(len(u), -1) if nu else np.zeros((nsteps + 1, 0))
        if u.shape != (nsteps + 1, nu):
            raise InputError(f"u has shape {u.shape}, expected ({nsteps + 1}, {nu})")
        sens = list(sens or [])
        ns = len(sens)
        Ep = np.zeros((len(p), ns))
        S = np.zeros((self.nx + self.nq, ns))
        cs = np.ones(ns)          # column scales of the augmented integrators (`_Run`)
        for k, name in enumerate(sens):
            if name.startswith("x0:"):
                if name[3:] not in s.state_names:
                    raise InputError(f"sensitivity w.r.t. unknown state {name[3:]!r}")
                S[s.state_names.index(name[3:]), k] = 1.0
                cs[k] = self.nominal[s.state_names.index(name[3:])]
            elif name in s.param_names:
                Ep[s.param_names.index(name), k] = 1.0
                cs[k] = self._column_scale(name, p[s.param_names.index(name)], sens_scale)
            else:
                raise InputError(f"sensitivity w.r.t. unknown parameter {name!r}")
        if x0_sens is not None:
            S[: self.nx] = x0_sens
        mode = self._mode(mode)
        kind = self._kind(integrator) if integrator is not None else \
            ("cvodes" if ns else self.integrator)
        if ns and kind == "rk4":
            raise InputError("sensitivities need integrator='cvodes' (the rk4 path has none)")
        nsub = None
        if kind == "rk4":
            h_lim = self.stability_limit(mode, tg[0], x, p, u[0])
            nsub = self.default_nsub(h_lim)
            if self.dt / nsub > h_lim:
                raise InputError(f"rk4_step = {self.dt / nsub:.4g} s is above RK4's stability "
                                 f"limit {h_lim:.4g} s at the start (mode "
                                 f"{s.mode_names(mode)}); give a smaller rk4_step or use "
                                 "integrator='cvodes'")
        run = _Run(self, tg, p, u, Ep, ns, cs, nsub)
        if nsub is not None:
            run.stats["rk4_stability_limit_s"] = h_lim      # at the start
        run.progress = progress
        try:
            return run.go(x, S if ns else None, mode, sens)
        except RK4Refused as e:
            if not self.fallback:
                raise
            sys.stderr.write(f"barrel-ocp: {e}; running it with CVODES instead\n")
            res = self.run(duration, x0=x[: self.nx], params=p, u=u, t0=t0, mode=mode,
                           progress=progress, integrator="cvodes")
            res.stats["fallback"] = str(e)
            return res

    def grid(self, duration, t0=0.0) -> np.ndarray:
        """The output grid of a run of `duration` [s] from `t0`: t0 + k dt up to t0 +
        duration; a last, shorter interval if duration is not a multiple of dt (within
        1e-9 of one it is rounded to it)."""
        try:
            duration = float(duration)
        except (TypeError, ValueError):
            raise InputError(f"duration {duration!r} must be a number of seconds") from None
        if not (duration > 0 and np.isfinite(duration)):
            raise InputError(f"duration {duration!r} s must be positive and finite")
        n = duration / self.dt
        nfull = int(round(n)) if abs(n - round(n)) <= 1e-9 * max(1.0, n) else int(np.floor(n))
        tg = t0 + self.dt * np.arange(nfull + 1)
        if nfull == 0 or t0 + duration - tg[-1] > 1e-9 * self.dt * max(1.0, n):
            tg = np.append(tg if nfull else tg[:1], t0 + duration)
        return tg

    def _mode(self, mode) -> tuple:
        """The initial mode tuple from None, a tuple/list, or {fragment path: mode}."""
        s = self.system
        paths = [f.path or f.name for f in s.hybrid]
        known = "; ".join(f"{pth}: {'|'.join(f.modes)}" for pth, f in zip(paths, s.hybrid)) or "none"
        if mode is None:
            return s.initial_mode
        if isinstance(mode, dict):
            bad = [k for k in mode if k not in paths]
            if bad:
                raise InputError(f"mode: no hybrid fragment {bad[0]!r}; hybrid fragments and "
                                 f"their modes: {known}")
            out = tuple(mode.get(pth, m) for pth, m in zip(paths, s.initial_mode))
        elif isinstance(mode, (tuple, list)):
            out = tuple(mode)
        else:
            raise InputError(f"mode {mode!r} must be a tuple with one mode per hybrid fragment "
                             f"or a dict {{fragment: mode}}; hybrid fragments and their modes: {known}")
        if len(out) != len(s.hybrid):
            raise InputError(f"mode {out!r} has {len(out)} entries for {len(s.hybrid)} hybrid "
                             f"fragment(s); hybrid fragments and their modes: {known}")
        for pth, f, m in zip(paths, s.hybrid, out):
            if m not in f.modes:
                raise InputError(f"mode {m!r} of fragment {pth} is not one of its modes "
                                 f"{'|'.join(f.modes)}")
        return out

    def _column_scale(self, name, value, sens_scale) -> float:
        """Typical magnitude of a sensitivity parameter (see `run`)."""
        if sens_scale and name in sens_scale:
            c = float(sens_scale[name])
            if not (c > 0 and np.isfinite(c)):
                raise InputError(f"sens_scale[{name!r}] = {sens_scale[name]!r} must be > 0 and finite")
            return c
        if value != 0:
            return abs(float(value))
        v = self.system.var_by_name[name]
        if v.scale is not None:
            return v.scale
        lo, hi = v.bounds
        if np.isfinite(lo) and np.isfinite(hi) and hi > lo:
            return float(hi - lo)
        raise InputError(f"sensitivity w.r.t. {name}, which is 0 and has no typical magnitude: "
                         f"give sens_scale={{{name!r}: ...}} or declare the parameter's scale")

    def value_function(self, mode, names) -> ca.Function:
        """Function (t, x, p, u) -> the named variables in `mode` (cached; called with
        horizontally stacked points it evaluates them all)."""
        key = (tuple(mode), tuple(names))
        if key not in self._values:
            s = self.system
            bad = [n for n in names if n not in s.value_names]
            if bad:
                raise InputError(f"unknown variable(s) {bad}")
            v = s.mode_model(mode).exprs["values"]
            e = ca.vertcat(*[v[s.value_names.index(n)] for n in names])
            self._values[key] = ca.Function("vals", [tsym, s.x, s.p, s.u], [ca.densify(e)],
                                            ["t", "x", "p", "u"], ["v"])
        return self._values[key]

    #: Points per call of `sample`'s maps. A map is made once per mode and variable set
    #: (2-3 ms): a map over all of a run's points, made anew for each run, cost time in
    #: proportion to them (75 ms a variable on an 11 s run, 25 times its evaluation).
    SAMPLE_BLOCK = 512

    def sample(self, key, make, res: SimResult, sel) -> dict:
        """{output: (len(sel), rows)}: the dense column outputs of the Function make() (t,
        x, p, u), made once under `key`, at the points sel of res, SAMPLE_BLOCK points a
        call through one buffer (the last block padded with its last point)."""
        with self._lock:
            if key not in self._blocks:
                with self.building():
                    F = make()
                    self._blocks[key] = _Buffered(F.map(F.name() + "_block", "serial",
                                                        self.SAMPLE_BLOCK, [2], []))  # p once
            buf, B, n = self._blocks[key], self.SAMPLE_BLOCK, len(sel)
            out = None
            for i in range(0, n, B):
                idx = sel[np.minimum(np.arange(i, i + B), n - 1)]
                r = buf(t=res.t[idx][None, :], x=res.x[idx, : self.nx].T, p=res.params,
                        u=res.u[idx].T)
                if out is None:
                    out = {k: np.empty((n, v.shape[0])) for k, v in r.items()}
                m = min(B, n - i)
                for k, v in r.items():
                    out[k][i: i + m] = v[:, :m].T
            return out

    def _value_sens(self, res: SimResult, name):
        s = self.system
        j = s.value_names.index(name)
        ns = len(res.sens_names)
        out = np.empty((len(res.t), ns))
        Ep = np.zeros((len(res.params), ns))
        for k, n in enumerate(res.sens_names):
            if n in s.param_names:
                Ep[s.param_names.index(n), k] = 1.0

        def make(mode):
            v = s.mode_model(mode).exprs["values"][j]
            return ca.Function("vj", [tsym, s.x, s.p, s.u],
                               [ca.densify(ca.jacobian(v, s.x)).T,
                                ca.densify(ca.jacobian(v, s.p)).T],
                               ["t", "x", "p", "u"], ["vx", "vp"])
        for mi, mode in enumerate(res.modes):
            sel = np.nonzero(res.mode_index == mi)[0]
            if len(sel):
                r = self.sample(("sens", tuple(mode), name), lambda: make(mode), res, sel)
                out[sel] = np.einsum("ij,ijk->ik", r["vx"], res.sens[sel, : self.nx]) + \
                    r["vp"] @ Ep
        return out


class _Run:
    """State of one simulation run (kept out of the integrator so it is reusable)."""

    def __init__(self, hi: HybridIntegrator, tg, p, u, Ep, ns, cs, nsub=None):
        self.hi, self.tg, self.p, self.u, self.Ep, self.ns = hi, tg, p, u, Ep, ns
        self.step_u = hi.system.step_inputs
        self.nsub = self.nsub0 = nsub    # RK4 steps per output interval, None for CVODES
        self.cs = cs        # column scales of the sensitivities (`_aug_x0`)
        self.n = hi.nominal
        self.events: list[Event] = []
        self.changes = collections.deque()
        self.stats = {"integrator": "cvodes" if nsub is None else "rk4",
                      "chunks": 0, "part_calls": 0, "events": 0, "false_alarms": 0}
        if nsub is not None:
            self.stats.update({"rk4_step_s": hi.dt / nsub, "rk4_entry_checks": 0,
                               "rk4_step_changes": 0, "rk4_step_min_s": hi.dt / nsub,
                               "rk4_local_error": 0.0, "rk4_error_samples": 0,
                               "rk4_half_step_intervals": 0,
                               "rk4_refined_intervals": 0, "rk4_cvodes_intervals": 0,
                               "rk4_chunk_intervals": 0})
        self.progress = None
        self._memo = []         # [(fn, t, x, u, guards)]: recent guard values (`guards`)

    def fns(self, mode) -> _ModeFns:
        return self.hi.fns(mode, self.nsub)

    def _args(self, t, x, ua):
        return {"t": t, "x": x, "p": self.p, "u": ua}

    # ---- integration primitives ----------------------------------------------------------
    def _call(self, F, what, t, **kw):
        try:
            out = self.hi.call(F, **kw)
        except RuntimeError as e:
            if interrupted(e):           # SIGINT inside CVODES: not a failed integration
                raise KeyboardInterrupt from None
            msg = str(e).splitlines()[-1][:160]
            raise NumericalError(f"CVODES failed {what} near t = {t:.6f} s in mode "
                                 f"{self.hi.system.mode_names(self.mode)}: {msg}; try a tighter "
                                 "rtol, a smaller dt, or check the parameters") from None
        if interrupted():                # SIGINT that CasADi caught and did not report
            raise KeyboardInterrupt
        return out

    def part(self, fn, ta, xa, tb, ua, Sa=None, check=True):
        """Integrate from (ta, xa) to tb with input ua held; returns xb (and Sb).
        `check` False: an RK4 piece without its error test (`_checked_part`), for the
        iterates of event location, whose accepted end is integrated again with it."""
        self.stats["part_calls"] += 1
        xs = xa / self.n
        if Sa is None:
            if self.nsub is None:
                r = self._call(fn.part, "between events", ta, x0=xs,
                               p=np.concatenate([self.p, [ta, tb - ta]]), u=ua)
                return r["xf"].ravel() * self.n
            if fn.cscan is None:
                r = self.hi.call(fn.piece(check), x0=xs,
                                 p=np.concatenate([self.p, [ta, tb - ta]]), u=ua)
            else:
                r = fn.cscan.piece(xs, self.p, ta, tb - ta, ua, fn.nsub, check)
            coarse = r["xf"].ravel()
            if not np.isfinite(coarse).all():
                raise RK4Refused(f"rk4: non-finite state between t = {ta:.6f} s and "
                                 f"{tb:.6f} s in mode {self.hi.system.mode_names(self.mode)}")
            xs_b = self._checked_part(fn, ta, tb, xs, ua, coarse, r["xfine"].ravel(),
                                      float(r["err"][0, 0])) if check else coarse
            xb = xs_b * self.n
            if xs_b is coarse and fn.ng:    # the guards at the end come with it (`guards`)
                gd = r["gdot"].ravel()
                tol = r["tol"] if "tol" in r else self.gtol(r["n"].ravel(), gd)
                self._remember(fn, tb, xb, ua, (r["g"].ravel(), gd, tol))
            return xb
        pp = np.concatenate([self.p, [ta, tb - ta]])
        F = fn.sens("part", self.ns)
        r = self._call(F, "(sensitivities)", ta, x0=self._aug_x0(xs, Sa),
                       p=np.concatenate([pp, self._aug_seeds()]), u=ua)
        xb, Sb = self._aug_split(r["xf"], 1)
        return xb[0], Sb[0]

    def _checked_part(self, fn, ta, tb, xs, ua, coarse, fine, err):
        """An RK4 piece between events (scaled states: from xs, the result `coarse`, the
        half steps' `fine`, the error estimate `err` of coarse) with the chunks' error
        test (`_estimate`): `coarse` within the tolerances, else the half steps' result
        where that is within them, else (fallback on) that of REFINE times the steps
        (`_refined`) or CVODES's (`_beyond_half_steps`); refused with fallback off."""
        x_out = np.minimum(coarse, fine) * self.n       # (nominal scales are positive)
        if np.any(x_out <= self.hi.lower):   # outside a state's domain: CVODES, or refused
            self._refuse_out_of_domain(int(np.searchsorted(self.tg, ta, side="right")) - 1,
                                       x_out, 1)
            err = np.inf
        self.stats["rk4_error_samples"] += 1
        if err <= 1:
            self.stats["rk4_local_error"] = max(self.stats["rk4_local_error"], err)
            return coarse
        if err / 16 <= 1:
            self.stats["rk4_half_step_intervals"] += 1
            self.stats["rk4_local_error"] = max(self.stats["rk4_local_error"], err / 16)
            return fine
        if not self.hi.fallback:
            raise RK4Refused(f"rk4: local error {err:.3g} x the tolerances (rtol "
                             f"{self.hi.rk4_rtol:g}, atol {self.hi.rk4_atol:g}) between "
                             f"t = {ta:.6f} s and {tb:.6f} s with the step "
                             f"{self.hi.dt / self.nsub:.4g} s")
        return self._beyond_half_steps(fn, ta, tb, xs, ua)

    # The augmented (sensitivity) integrators work on S~ = (dx/dq) / nominal * c, column k
    # scaled by c_k = |q_k| for a parameter (1 if q_k = 0), nominal(state) for an initial
    # state: sensitivities to relative changes, all of order one for the error test.
    def _aug_x0(self, xs, S):
        return np.concatenate([xs, (S / self.n[:, None] * self.cs).ravel(order="F")])

    def _aug_seeds(self):
        return (self.Ep * self.cs).ravel(order="F")

    def _aug_split(self, xf, M):
        """(nxa (1 + ns), M) augmented outputs -> states (M, nxa), sensitivities (M, nxa, ns)."""
        nxa = len(self.n)
        X = (xf[:nxa] * self.n[:, None]).T
        S = xf[nxa:].reshape(self.ns, nxa, M).transpose(2, 1, 0)
        return X, S * (self.n[:, None] / self.cs)[None]

    def guards(self, fn, t, x, ua):
        """The mode's guards at (t, x), their time derivatives and noise levels (`gtol`).
        The last three evaluations (and what RK4 pieces and chunks brought, `part`, `go`)
        are kept for a call at the same (t, x object, u)."""
        if fn.ng == 0:
            return np.zeros(0), np.zeros(0), np.zeros(0)
        for m in self._memo:
            if m[0] is fn and m[2] is x and m[1] == t and \
                    (m[3] is ua or np.array_equal(m[3], ua)):
                return m[4]
        if fn.cscan is not None:
            out = fn.cscan.guards(t, x, self.p, ua)
        else:
            r = self.hi.call(fn.g, **self._args(t, x, ua))
            gd = r["gdot"].ravel()
            out = r["g"].ravel(), gd, self.gtol(r["n"].ravel(), gd)
        self._remember(fn, t, x, ua, out)
        return out

    def _remember(self, fn, t, x, ua, guards):
        self._memo = [(fn, t, x, ua, guards)] + self._memo[:2]

    # ---- events --------------------------------------------------------------------------
    def gtol(self, noise, gd):
        """Per-guard noise level within which a guard counts as zero: what a state error
        of atol (times each state's nominal value; `noise`: the guards' output n) does to
        it, plus how far it moves in 4 event_tol (an event is placed up to 2 event_tol
        past its root, and a reset that does not clamp the state leaves the guard that
        far on the wrong side)."""
        return self.hi.solver_opts["abstol"] * noise + 4 * self.hi.event_tol * np.abs(gd)

    def _fires_at_entry(self, g, gd, tol):
        """(guard index, 'violated' | 'grazing') of the first guard that fires on entry:
        already negative beyond its noise level, or at zero (within it) and falling;
        (-1, None) if none."""
        for j in range(len(g)):
            if g[j] < -tol[j]:
                return j, "violated"
            if g[j] <= tol[j] and gd[j] < 0:
                return j, "grazing"
        return -1, None

    def enter(self, t, x, W, dtau, ua, first_guard=None):
        """Apply the reset of `first_guard` (if any), then resolve chained events at t.
        W is the total derivative of x at the event (S- + f- dtau) or None.

        A chain that would return to a mode it already visited at this instant stops
        where it is if the blocked transition only grazes its guard (g = 0, falling: a
        boundary decided by rounding, as at a breakaway where the slip acceleration is
        zero to machine precision); if the guard is clearly violated the modes have no
        consistent choice and the run stops with a ChatteringError."""
        chain, visited, j, kind = 0, [self.mode], first_guard, "crossing"
        while True:
            fn = self.fns(self.mode)
            if j is None:
                g, gd, tol = self.guards(fn, t, x, ua)
                j, kind = self._fires_at_entry(g, gd, tol)
                if j < 0:
                    return x, W
            hi_idx, guard = fn.mm.guard_list[j]
            m = list(self.mode)
            m[hi_idx] = guard.target
            target = tuple(m)
            if chain and target in visited:
                if kind == "grazing":
                    self.stats["grazing_stops"] = self.stats.get("grazing_stops", 0) + 1
                    return x, W
                raise ChatteringError(
                    f"chattering: no consistent mode at t = {t:.9f} s: the chain "
                    + " -> ".join(self.hi.system.mode_names(v) for v in visited + [target])
                    + f" returns to a mode whose guard {guard.name} is violated; check the "
                    "guards and resets of the hybrid fragments")
            chain += 1
            if chain > self.hi.max_chain:
                raise ChatteringError(
                    f"chattering: more than {self.hi.max_chain} mode changes at the same instant "
                    f"t = {t:.9f} s; the mode logic has no consistent mode here")
            r = self.hi.call(fn.jumps[j] if W is None else fn.resets[j], **self._args(t, x, ua))
            xp = r["xp"].ravel()
            if W is not None:
                W = r["Rx"] @ W + r["Rp"] @ self.Ep
            before = self.hi.system.mode_names(self.mode)
            self.mode = target
            visited.append(target)
            gname = f"{guard.fragment.path}.{guard.name}" if guard.fragment.path else guard.name
            self.events.append(Event(float(t), gname, before,
                                     self.hi.system.mode_names(self.mode), chain > 1,
                                     np.array(x, float), xp.copy(),
                                     None if dtau is None else np.asarray(dtau, float).ravel().copy()))
            self._count_change(t)
            x, j = xp, None

    def _count_change(self, t):
        self.stats["events"] += 1
        if self.stats["events"] > self.hi.max_events:
            raise NumericalError(f"more than {self.hi.max_events} events by t = {t:.6f} s; "
                                 "raise max_events or check the model for chattering")
        dq = self.changes
        dq.append(t)
        while dq and dq[0] < t - self.hi.chatter_window:
            dq.popleft()
        if len(dq) > self.hi.chatter_count:
            kinds = collections.Counter(e.guard for e in self.events[-len(dq):])
            raise ChatteringError(
                f"chattering: {len(dq)} mode changes between t = {dq[0]:.6f} s and {t:.6f} s "
                f"(guards {dict(kinds)}); the hybrid model switches faster than it moves. Try: "
                "check the friction/stop parameters and the forcing near that time, add "
                "hysteresis, or raise chatter_count/chatter_window if this is physical")

    def locate(self, fn, ta, xa, tb, ua, cands, ga, gb, tol):
        """Locate the earliest crossing among guards `cands` in (ta, tb].
        Returns (te, x_minus, j) or None if no guard actually crosses."""
        best = None
        for j in cands:
            a, fa = ta, ga[j]
            b, fb = tb, gb[j]
            if fb >= 0 or fa <= tol[j]:  # a dip, or a start at zero (within noise)
                probe = self._probe(fn, ta, xa, tb, ua, j, ga[j], gb[j], tol[j])
                if probe is None:
                    continue
                (a, fa), (b, fb) = probe
            if best is not None and a >= best[0]:
                continue
            if fa <= 0:          # a zero-length excursion: the root is at a
                b = a
            b = self._root(fn, ta, xa, tb, ua, j, a, fa, b, fb)
            xb = self.part(fn, ta, xa, b, ua)
            if best is None or b < best[0]:
                best = (b, xb, j)
        return best

    def _root(self, fn, ta, xa, tb, ua, j, a, fa, b, fb):
        """The event time of guard j, which falls from fa > 0 at a to fb < 0 at b on the
        trajectory from (ta, xa): a time 1 to 2 event_tol past its root, where the guard
        is negative beyond rounding. Newton steps on the guard's time derivative, aimed
        1.5 event_tol past the root (two or three from a secant start), kept inside the
        bracket; Illinois steps where Newton leaves it; done when the Newton estimate
        of the root lies 1 to 2 event_tol before a negative iterate, or when the bracket
        is event_tol wide (its end plus event_tol, at most the interval's end tb)."""
        tol = self.hi.event_tol
        side, it = 0, 0
        c = b - fb * (b - a) / (fb - fa) if b > a else b
        while b - a > tol and it < 200:
            it += 1
            xc = self.part(fn, ta, xa, c, ua, check=False)
            g, gd, _ = self.guards(fn, c, xc, ua)
            fc, dc = g[j], gd[j]
            if fc < 0:
                if dc < 0 and tol <= fc / dc <= 2 * tol:    # c - root, from Newton
                    return c
                b, fb = c, fc
                if side == -1:
                    fa *= 0.5
                side = -1
            elif fc > 0:
                a, fa = c, fc
                if side == 1:
                    fb *= 0.5
                side = 1
            else:               # an iterate exactly on the root
                b = c
                break
            c = c - fc / dc + 1.5 * tol if dc < 0 else np.nan
            if not (a < c < b):
                c = b - fb * (b - a) / (fb - fa)
                if not (a < c < b):
                    c = 0.5 * (a + b)
        return min(b + tol, tb)

    def _probe(self, fn, ta, xa, tb, ua, j, ga, gb, tol):
        """For an interval without a plain sign change (a dip between positive ends, or
        a start at zero), find a point with g > 0 followed by one with g < 0. A guard that
        starts at zero and is negative at every sample is searched geometrically towards
        the start; if it is negative arbitrarily close to it, the crossing is taken at
        the first sample (a zero-length excursion)."""
        g_at = lambda c: self.guards(fn, c, self.part(fn, ta, xa, c, ua, check=False), ua)[0][j]
        pos = (ta, ga) if ga > tol else None
        first_neg = None
        for c in np.linspace(ta, tb, 9)[1:-1]:
            fc = g_at(c)
            if fc > 0 and first_neg is None:
                pos = (c, fc)
            elif fc < 0:
                if pos is not None:
                    return pos, (c, fc)
                first_neg = first_neg or (c, fc)
        if pos is not None:
            return (pos, (tb, gb)) if gb < 0 else None
        if ga > tol:
            return None
        neg = first_neg or ((tb, gb) if gb < 0 else None)
        if neg is None:
            return None
        for _ in range(40):              # geometric search towards the start
            c = ta + 0.125 * (neg[0] - ta)
            fc = g_at(c)
            if fc > 0:
                return (c, fc), neg
            if fc < 0:
                neg = (c, fc)
            if c - ta <= self.hi.event_tol:
                break
        return (neg[0], 0.0), neg        # zero-length excursion: the event is at neg

    # ---- main loop -----------------------------------------------------------------------
    def go(self, x, S, mode, sens_names):
        hi, tg, ns = self.hi, self.tg, self.ns
        nt, nxa = len(tg), hi.nx + hi.nq
        X = np.empty((nt, nxa))
        SS = np.empty((nt, nxa, ns)) if S is not None else None
        modes, mode_idx = [], np.empty(nt, dtype=int)
        self.mode = mode
        wall = _time.perf_counter()

        def mode_index():
            if self.mode not in modes:
                modes.append(self.mode)
            return modes.index(self.mode)

        # Entry check at the start: a guard already past its threshold fires now.
        x, S = self.enter_with_sens(tg[0], x, S, None, self.u[0], None)
        X[0], mode_idx[0] = x, mode_index()
        if S is not None:
            SS[0] = S
        k, t_cur, on_grid = 0, tg[0], True
        # Chunks cover uniform intervals; a shorter last one (a duration that is not a
        # multiple of dt) is integrated on its own.
        n_uni = nt - 1 - int(tg[-1] - tg[-2] < hi.dt * (1 - 1e-9))
        M_max = max(1, min(hi.chunk, n_uni))
        M_min = max(1, min(M_max, hi.chunk // 10))
        M = M_max
        fallback_until = 0
        stepped = bool(self.step_u.any())
        while k < nt - 1:
            if on_grid and k and np.any((self.u[k] != self.u[k - 1])[self.step_u]):
                # An input step may push a guard past zero: check as on entry. (A smooth
                # input's new sample continues the same signal: no step.)
                x, S = self.enter_with_sens(tg[k], x, S, None, self.u[k], None)
                X[k], mode_idx[k] = x, mode_index()
                if S is not None:
                    SS[k] = S
            fn = self.fns(self.mode)
            r = c_hit = None
            if on_grid and fallback_until <= k < n_uni:
                n_av = min(M, n_uni - k)
                pp = np.concatenate([self.p, [t_cur]])
                self.stats["chunks"] += 1
                try:
                    if S is None and self.nsub is not None and fn.cscan is not None \
                            and not stepped:
                        # RK4 compiled: the chunk stops at its first candidate crossing,
                        # so it is always the longest (scan.c)
                        n_av = min(M_max, n_uni - k)
                        r, stop = fn.cscan(x / self.n, self.p, t_cur,
                                           self._inputs(k, n_av + 1), n_av, hi.dt, fn.nsub)
                        n_av = r["xf"].shape[1]
                        self.stats["rk4_chunk_intervals"] += n_av
                        Xc = (r["xf"] * self.n[:, None]).T
                        if stop == 2:
                            raise NumericalError("rk4: non-finite state in a chunk")
                        c_hit = (n_av - 1, "cross") if stop == 1 else False
                    elif S is None and self.nsub is not None:
                        # RK4: the guards on the chunk's points and the sampled error
                        # estimates come with it (`_scan`, `_estimate`)
                        r = self.hi.call(fn.chunk_scan(M, hi.dt), x0=x / self.n, p=pp,
                                         u=self._inputs(k, M + 1).T)
                        self.stats["rk4_chunk_intervals"] += M
                        Xc = (r["xf"] * self.n[:, None]).T[:n_av]
                        if not np.all(np.isfinite(Xc)):
                            raise NumericalError("rk4: non-finite state in a chunk")
                    elif S is None:
                        r = self._call(fn.chunk(M, hi.dt), "in a chunk", t_cur, x0=x / self.n,
                                       p=pp, u=self._inputs(k, M).T)
                        Xc = (r["xf"] * self.n[:, None]).T[:n_av]
                        if self.nsub is not None and not np.all(np.isfinite(Xc)):
                            raise NumericalError("rk4: non-finite state in a chunk")
                    else:
                        r = self._call(fn.sens("chunk", ns, M, hi.dt), "in a chunk", t_cur,
                                       x0=self._aug_x0(x / self.n, S),
                                       p=np.concatenate([pp, self._aug_seeds()]),
                                       u=self._inputs(k, M).T)
                        Xc, Sc = self._aug_split(r["xf"], M)
                        Xc = Xc[:n_av]
                except NumericalError:
                    # A long chunk can run past a guard into a region where the model
                    # fails before the guards are checked; go interval by interval.
                    fallback_until = k + M
                    self.stats["chunk_fallbacks"] = self.stats.get("chunk_fallbacks", 0) + 1
            if r is not None:
                if c_hit is None:
                    hit = self._scan(fn, k, x, Xc, r)
                    if hit is not None and hit[0] > n_av:
                        hit = None
                else:
                    hit = c_hit or None
                n_acc = n_av if hit is None else hit[0]
                redo = self._estimate(fn, k, x, Xc, n_acc, r) if self.nsub is not None else None
                if redo is not None:
                    # RK4 above its tolerances here: up to the first such interval, then
                    # that one with the half steps (if they meet the tolerances), or by
                    # CVODES; or CVODES over a stretch that left a state's domain; then
                    # RK4 again.
                    Xc = redo if isinstance(redo, np.ndarray) else \
                        self._cvodes_chunk(k, x, redo, t_cur)
                    n_av = len(Xc)
                    hit = self._scan(fn, k, x, Xc)
                    if hit is not None and hit[0] > n_av:
                        hit = None
                    n_acc = n_av if hit is None else hit[0]
                    if not isinstance(redo, np.ndarray):
                        self.stats["rk4_cvodes_intervals"] += n_acc
                if n_acc:
                    if S is not None:
                        SS[k + 1: k + 1 + n_acc] = Sc[:n_acc]
                        S = SS[k + n_acc].copy()
                    X[k + 1: k + 1 + n_acc] = Xc[:n_acc]
                    mode_idx[k + 1: k + 1 + n_acc] = mode_index()
                    k += n_acc
                    x, t_cur = X[k].copy(), tg[k]
                    if self.progress is not None:
                        self.progress(t_cur)
                    if redo is None and "g" in r and fn.ng:   # the guards there, for `guards`
                        gd = r["gdot"][:, n_acc]
                        self._remember(fn, t_cur, x, self.u[k], (
                            r["g"][:, n_acc], gd, self.gtol(r["n"][:, n_acc], gd)))
                if hit is None:
                    M = min(2 * M, M_max)   # no event: lengthen the chunks again
                    continue
                if hit[1] == "step":
                    continue        # a step: the entry check at the loop's top handles it
            # Advance over one interval [t_cur, tg[k+1]] with event checking.
            tb, ua = tg[k + 1], self.u[k]
            # (with sensitivities one augmented call gives xb and Sb; Sb is dropped if an
            # event falls in the interval)
            xb, Sb = self.part(fn, t_cur, x, tb, ua, S) if S is not None \
                else (self.part(fn, t_cur, x, tb, ua), None)
            ga, gda, tol = self.guards(fn, t_cur, x, ua)
            gb, gdb, _ = self.guards(fn, tb, xb, ua)
            cands = self._candidates1(ga, gda, gb, gdb, tb - t_cur, tol)
            ev = self.locate(fn, t_cur, x, tb, ua, cands, ga, gb, tol) if len(cands) else None
            if ev is None:
                if len(cands):
                    self.stats["false_alarms"] += 1
                if S is not None:
                    S = SS[k + 1] = Sb
                k += 1
                x, t_cur, on_grid = xb, tb, True
                X[k], mode_idx[k] = x, mode_index()
                continue
            te, xm, j = ev
            M = M_min       # events come in clusters: short chunks waste less after one
            if S is not None:
                xm, Sm = self.part(fn, t_cur, x, te, ua, S)
            else:
                Sm = None
            x, S = self.enter_with_sens(te, xm, Sm, fn, ua, j)
            t_cur, on_grid = te, False
        self.stats["wall_s"] = _time.perf_counter() - wall
        return SimResult(tg, X, mode_idx, modes, self.events, self.p, self.u, hi,
                         SS, list(sens_names), self.stats)

    def enter_with_sens(self, te, xm, Sm, fn, ua, j):
        """Event at te (guard j of fn's mode, or an entry check if j is None) with the
        saltation update of the sensitivities."""
        if Sm is None:
            xp, _W = self.enter(te, xm, None, None, ua, j)
            if self.nsub is not None:
                self._check_step(te, xp, ua)
            return xp, None
        if j is None:
            W = Sm.copy()
            dtau = np.zeros((1, self.ns))
            f_minus = None
        else:
            r = self.hi.call(fn.gjac, **self._args(te, xm, ua))
            gx, gt, gp = r["gx"][j], float(r["gt"][j, 0]), r["gp"][j]
            f_minus = self.hi.call(fn.f, **self._args(te, xm, ua))["f"].ravel()
            den = gx @ f_minus + gt
            if abs(den) < 1e-300:
                raise NumericalError(f"event at t = {te:.9f} s: the guard touches zero without "
                                     "crossing (g' = 0); its time has no sensitivity")
            dtau = (-(gx @ Sm + gp @ self.Ep) / den).reshape(1, -1)
            W = Sm + np.outer(f_minus, dtau)
        xp, W = self.enter(te, xm, W, dtau, ua, j)
        f_plus = self.hi.call(self.fns(self.mode).f, **self._args(te, xp, ua))["f"].ravel()
        return xp, W - np.outer(f_plus, dtau)

    def _check_step(self, t, x, ua):
        """RK4 at a mode entry: the step must be within the stability limit there. Above
        it, the run goes on with the step that `default_nsub` takes for that limit (at most
        half of it; the same compiled library, composed more times), and back to the
        run's first step at a later entry where that one is within half the limit; with
        `fallback` False it stops (RK4Refused)."""
        lim = self.hi.stability_limit(self.mode, t, x, self.p, ua, self.nsub,
                                      step=self.hi.dt / self.nsub)
        self.stats["rk4_entry_checks"] += 1
        if self.hi.dt / self.nsub > lim:
            if not self.hi.fallback:
                raise RK4Refused(f"rk4: the step {self.hi.dt / self.nsub:.4g} s is above the "
                                 f"stability limit {lim:.4g} s on entering mode "
                                 f"{self.hi.system.mode_names(self.mode)} at t = {t:.6f} s")
            self.nsub = self.hi.default_nsub(lim)
            self.stats["rk4_step_changes"] += 1
            self.stats["rk4_step_min_s"] = min(self.stats["rk4_step_min_s"], self.hi.dt / self.nsub)
        elif self.nsub > self.nsub0 and self.hi.dt / self.nsub0 <= fixed_step.STABILITY_MARGIN * lim:
            self.nsub = self.nsub0
            self.stats["rk4_step_changes"] += 1

    def _estimate(self, fn, k, x, Xc, n, chunk):
        """Local error of every `err_stride`-th of the first n intervals of an RK4 chunk
        from grid point k (start x, results Xc): each integrated again with the half
        steps; the difference times 16/15 is the error of the result, and 1/16 of it that
        of the half steps' (`fixed_step`), in CVODES's weighted RMS norm with the RK4
        tolerances (weights rk4_rtol |x| + rk4_atol on the nominal-scaled states: 1 = at
        the tolerance). Where a sample is above the tolerance every interval up to the
        next sample is estimated. Returns None (all within), the results up to and with
        the first interval above the tolerance, that one from the half steps (when they
        meet it) or from CVODES; or, where a state left its domain, how many intervals
        CVODES is to integrate instead. `chunk`: the chunk call's outputs, with the
        samples' estimates and the domain check (`_RK4Fns.chunk_scan`)."""
        if not n:
            return None
        low = chunk["low"][0, :n] > 0
        if low.any():        # a state outside its domain (an absolute pressure below zero)
            out = np.nonzero(low)[0]
            return self._refuse_out_of_domain(k, Xc[out[0]], int(out[-1]) + 1)
        err = chunk["err"][0, : -(-n // self.hi.err_stride)]
        self.stats["rk4_error_samples"] += len(err)
        e = err.max()
        if e <= 1:           # (False for a NaN)
            self.stats["rk4_local_error"] = max(self.stats["rk4_local_error"], float(e))
            return None
        # a sample above the tolerance (or not finite): every interval through the last
        # such sample's stretch
        last = int(np.nonzero(~(err <= 1))[0][-1])
        XX = np.vstack([x[None, :], Xc]) / self.n
        err, fine = self._local_errors(fn, k, XX, min(n, (last + 1) * self.hi.err_stride))
        bad = np.nonzero(err > 1)[0]
        ok = err[err <= 1]
        if len(ok):
            self.stats["rk4_local_error"] = max(self.stats["rk4_local_error"], float(ok.max()))
        if not len(bad):
            return None
        j = int(bad[0])
        if err[j] / 16 <= 1:
            self.stats["rk4_half_step_intervals"] += 1
            self.stats["rk4_local_error"] = max(self.stats["rk4_local_error"], err[j] / 16)
            return np.vstack([Xc[:j], fine(j) * self.n])
        if not self.hi.fallback:
            raise RK4Refused(f"rk4: local error {err[j]:.3g} x the tolerances (rtol "
                             f"{self.hi.rk4_rtol:g}, atol {self.hi.rk4_atol:g}) at t = "
                             f"{self.tg[k + j]:.6f} s with the step "
                             f"{self.hi.dt / self.nsub:.4g} s")
        # That interval alone with REFINE times the steps, else by CVODES: the intervals
        # after it start from its result (a near-discontinuity, as a steep tanh's switch,
        # fails one or two intervals in a stretch that RK4 integrates well).
        xs_j = self._beyond_half_steps(fn, self.tg[k + j], self.tg[k + j + 1], XX[j],
                                       self.u[k + j])
        return np.vstack([Xc[:j], xs_j * self.n])

    def _beyond_half_steps(self, fn, ta, tb, xs, ua):
        """The scaled result of an interval [ta, tb] from xs that the RK4 step and its
        half both miss (`_estimate`, `_checked_part`, with fallback on): REFINE times the
        steps (`_refined`), else CVODES's."""
        xs_b = self._refined(fn, ta, tb, xs, ua)
        if xs_b is not None:
            return xs_b
        self.stats["rk4_cvodes_intervals"] += 1
        r = self._call(self.hi.fns(self.mode).part, "between events", ta, x0=xs,
                       p=np.concatenate([self.p, [ta, tb - ta]]), u=ua)
        return r["xf"].ravel()

    def _refined(self, fn, ta, tb, xs, ua):
        """An interval that the RK4 step and its half both miss, integrated with
        fixed_step.REFINE times the steps and checked against twice that (`_checked_part`'s
        test: that result within the tolerances, else the finer one within them): the
        scaled result, or None (then CVODES takes it). Compiled runs only."""
        if fn.cscan is None:
            return None
        n = fn.nsub * fixed_step.REFINE
        r = fn.cscan.piece(xs, self.p, ta, tb - ta, ua, n, True)
        err = float(r["err"][0, 0])
        x_out = np.minimum(r["xf"], r["xfine"]) * self.n
        if not np.isfinite(err) or np.any(x_out <= self.hi.lower):
            return None
        for xs_b, e in ((r["xf"], err), (r["xfine"], err / 16)):
            if e <= 1:
                self.stats["rk4_refined_intervals"] += 1
                self.stats["rk4_local_error"] = max(self.stats["rk4_local_error"], e)
                return xs_b
        return None

    def _refuse_out_of_domain(self, k, x_bad, m):
        """RK4 left a state's domain (`Fragment.state`'s lower): m intervals from grid
        point k go to CVODES (or the run is refused, with fallback off)."""
        self.stats["rk4_out_of_domain"] = self.stats.get("rk4_out_of_domain", 0) + 1
        if not self.hi.fallback:
            names = [n for n, v, lo in zip(self.hi.system.state_names, x_bad, self.hi.lower)
                     if v <= lo]
            raise RK4Refused(f"rk4: {', '.join(names)} below its physical limit after "
                             f"t = {self.tg[k]:.6f} s with the step {self.hi.dt / self.nsub:.4g} s")
        return m

    def _local_errors(self, fn, k, XX, m):
        """The local-error estimates (`_estimate`) of the m intervals from grid point k
        (XX: the scaled states at grid points k, k+1, ...), and j -> the half steps'
        scaled result of interval k + j. Compiled: the C chunk again from point k with an
        estimate on every interval (the chunk's intervals, so no candidate stops it); it
        stops at the first interval above the tolerances, the one the caller takes, so
        the estimates end there."""
        if fn.cscan is not None and not self.step_u.any():
            r, stop = fn.cscan(XX[0], self.p, self.tg[k], self._inputs(k, m + 1), m,
                               self.hi.dt, fn.nsub, stride=1)
            n = r["xf"].shape[1]
            if n == m or stop == 3:
                self.stats["rk4_error_samples"] += n
                err = r["err"][0]
                err[~np.isfinite(err)] = np.inf
                return err, lambda j: fn.cscan.piece(XX[j], self.p, self.tg[k + j], self.hi.dt,
                                                     self.u[k + j], fn.nsub, True)["xfine"]
        self.stats["rk4_error_samples"] += m
        i = np.arange(m)
        r = self.hi.call(fn.fine_map(m), x0=XX[i].T, p=np.concatenate([self.p, [self.hi.dt]]),
                         t0=self.tg[k + i][None, :], u=self.u[k + i].T)
        fine = r["xf"].T
        err = self._rk4_error(XX[i + 1], fine)
        err[~np.isfinite(err)] = np.inf
        return err, lambda j: fine[j]

    def _rk4_error(self, coarse, fine):
        """Local error of RK4 results `coarse` from the half steps' `fine` (scaled states,
        last axis): (coarse - fine) 16/15 in CVODES's weighted RMS norm with the RK4
        tolerances (1 = at the tolerance)."""
        d = (coarse - fine) * (16 / 15) / (self.hi.rk4_rtol * np.abs(fine) + self.hi.rk4_atol)
        return np.sqrt(np.einsum("...i,...i->...", d, d) / d.shape[-1])

    def _inputs(self, k, m):
        """The input samples of the m intervals from grid point k, (m, nu); past the
        grid's end the last sample repeated."""
        useg = self.u[k: k + m]
        if len(useg) < m:
            useg = np.vstack([useg, np.repeat(self.u[-1:], m - len(useg), axis=0)])
        return useg

    def _cvodes_chunk(self, k, x, m, t_cur):
        """CVODES over the m intervals from grid point k."""
        r = self._call(self.hi.fns(self.mode).chunk(m, self.hi.dt), "in a chunk", t_cur,
                       x0=x / self.n, p=np.concatenate([self.p, [t_cur]]),
                       u=self._inputs(k, m).T)
        return (r["xf"] * self.n[:, None]).T

    @staticmethod
    def _candidates1(ga, gda, gb, gdb, h, tol):
        """`_candidates` for one interval ((ng,) arrays), in Python floats (a few guards:
        17 us against numpy's 80 us here); returns the candidate guards' indices. The same
        rule as `_candidates` (tests/test_fixed_step.py holds them equal)."""
        out = []
        for j, (a, da, b, db, e) in enumerate(zip(ga.tolist(), gda.tolist(), gb.tolist(),
                                                  gdb.tolist(), tol.tolist())):
            if (a >= -e and b < 0) or (a > 0 and b > 0 and da < 0 and db > 0 and
                                       (_HERMITE @ [a, h * da, b, h * db]).min() < 0):
                out.append(j)
        return out

    def _candidates(self, ga, gda, gb, gdb, h, tol):
        """Guards that may cross in an interval: a sign change from >= 0 (within the
        noise level `tol`) to < 0, or a cubic Hermite interpolant that dips below zero
        between positive ends. Works on (ng,) or (ng, n) arrays; returns the mask."""
        if ga.ndim == 2:
            tol = tol[:, None]
        change = (ga >= -tol) & (gb < 0)
        # Hermite minimum for valleys (falling at a, rising at b).
        valley = (ga > 0) & (gb > 0) & (gda < 0) & (gdb > 0)
        if valley.any():
            va = np.nonzero(valley)
            herm = _HERMITE @ np.array([ga[va], h * gda[va], gb[va], h * gdb[va]])
            change[va] |= herm.min(axis=0) < 0
        return change

    def _scan(self, fn, k, x, Xc, chunk=None):
        """First interval of the chunk holding a candidate crossing, or the first grid
        point where a step of the input pushes a guard past zero: the number of points
        to accept before handling it and which it is ('cross' | 'step'), or None.
        `chunk`: the chunk call's outputs (with the guards, if it brought them)."""
        if fn.ng == 0:
            return None
        n = len(Xc)
        T = self.tg[k: k + n + 1]
        U = self.u[k: k + n + 1]
        G = lambda uu: self.hi.call(fn.gmap(n + 1), t=T[None, :],
                                    x=np.vstack([x[None, :], Xc]).T, p=self.p, u=uu)
        if chunk is None or "g" not in chunk:
            chunk = G(U.T)
        g, gd = chunk["g"][:, : n + 1], chunk["gdot"][:, : n + 1]
        tol = self.gtol(chunk["n"][:, 0], gd[:, 0])
        stepped = self.step_u.any()
        if stepped:              # guards at interval ends with the interval's own input
            re = G(np.vstack([U[:1], U[:-1]]).T)
            ge, gde = re["g"], re["gdot"]
        else:
            ge, gde = g, gd
        cross = self._candidates(g[:, :-1], gd[:, :-1], ge[:, 1:], gde[:, 1:], self.hi.dt,
                                 tol).any(axis=0)
        if stepped:
            step = ((ge[:, 1:] >= -tol[:, None]) & (g[:, 1:] < -tol[:, None])).any(axis=0)
            cross_or_step = cross | step
        else:
            cross_or_step = cross
        hit = np.nonzero(cross_or_step)[0]
        if not len(hit):
            return None
        i = int(hit[0])
        return (i, "cross") if cross[i] else (i + 1, "step")
