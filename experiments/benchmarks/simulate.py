"""Benchmark of `barrel-ocp simulate`: the project's hybrid integrator against an in-process
scipy baseline on the same right-hand side.

    python experiments/benchmarks/simulate.py            # about 2-4 min
    python experiments/benchmarks/simulate.py --quick    # skip the scipy baseline

The case: 20 s at 40 km/h on the Appendix 3 road, Table 2 gains, dither on (the default
`barrel-ocp simulate --speed 40`).

- Ours: build time (model assembly, k_s, initial-state function; then the per-mode CasADi
  functions and the first CVODES chunk integrator) apart from the integration; the
  integration's wall time is the best of a few warm runs, with the real-time factor
  (simulated / wall seconds). Right-hand-side evaluations and steps are CVODES's own
  counters, summed over every CVODES call of the run (read after each call by wrapping
  `_Run._call`; the wrapper is only on for the counting run, not the timed ones).
- Baseline: `scipy.integrate.solve_ivp` (BDF and LSODA) on the project's compiled per-mode
  right-hand side `ElevationAxis.integrator.fns(mode).f`, with its exact Jacobian, the
  same rtol and the same absolute tolerances (atol times each state's nominal value, as
  the project scales its states), the same guard functions as terminal scipy events
  (direction: falling through zero) and the same resets, entry checks and chained-event
  logic. CasADi's Python call costs about 0.2 ms, which would make any baseline slow, so
  the baseline calls the functions through CasADi's buffer interface (a few us per call).
  Its peak error must agree with ours.
- Accuracy: the peak stabilisation error at the default tolerances against a run at
  rtol = 1e-10 (the requirement: within 1 %); then a few other tolerances, the dither off
  (against its own tight run) and a shorter integration chunk.
Prints a table and writes experiments/out/benchmark_simulate.json.
"""
from __future__ import annotations

import argparse
import collections
import os
import platform
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np
import scipy
import scipy.integrate

from barrel_ocp.analysis import metrics
from barrel_ocp.output import files as io
from barrel_ocp.core import HybridIntegrator, hybrid
from barrel_ocp.systems.elevation_axis import ElevationAxis

OUT = Path(__file__).resolve().parents[1] / "out"
SPEED_KMH, DURATION = 40.0, 20.0
TARGET_WALL_S_PER_S = 0.1 / 20.0                   # the goal: 20 s of the main job in at most 0.1 s
OV = {"road.speed": SPEED_KMH / 3.6}
#: CVODES without Newton iterations: LSODA stays on its non-stiff (Adams) method through
#: this run, so the dithered closed loop is not stiff at these tolerances.
ADAMS = {"linear_multistep_method": "adams", "nonlinear_solver_iteration": "functional"}


def machine() -> dict:
    cpu = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "casadi": ca.__version__, "numpy": np.__version__, "scipy": scipy.__version__,
            "os": platform.platform(),
            "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}


def settle(ax, duration) -> float:
    return min(ax.settle_s, 0.5 * duration)        # shorter runs (--duration) still measure


def peak_error(ax, res) -> float:
    e = res.value("barrel.flange.phi") - res.value("reference.theta_ref")
    return metrics.stabilization(res.t, e, settle(ax, res.t[-1]))["peak_mrad"]


# ------------------------------------------------------------------------------ ours
def build(solver_opts=None, **kw):
    """(axis, build seconds): assembly + compile of every mode + the first chunk integrator.
    `solver_opts`: CVODES options (ElevationAxis has no argument for them, so the
    integrator is rebuilt with the same settings plus these)."""
    t0 = time.perf_counter()
    ax = ElevationAxis(**kw)
    if solver_opts:
        hi = ax.integrator
        ax.integrator = HybridIntegrator(ax.system, ax.dt, rtol=hi.solver_opts["reltol"],
                                         atol=hi.solver_opts["abstol"], chunk=hi.chunk,
                                         solver_opts=solver_opts)
    t1 = time.perf_counter()
    ax.integrator.compile()
    fn = ax.integrator.fns(ax.system.initial_mode)
    fn.chunk(min(ax.integrator.chunk, int(round(DURATION / ax.dt))), ax.dt)
    t2 = time.perf_counter()
    return ax, {"assembly_s": t1 - t0, "compile_s": t2 - t1, "build_s": t2 - t0}


def count_cvodes(ax, duration):
    """Run once with CVODES's counters summed over all its calls."""
    acc = collections.Counter()
    orig = hybrid._Run._call

    def counting(self, F, what, t, **kw):
        # The plain call (not the integrator's FunctionBuffer path): only it keeps stats.
        t0 = time.perf_counter()
        r = {k: np.array(v) for k, v in F(**kw).items()}
        acc["time_" + ("chunks" if what == "in a chunk" else "short_calls")] += \
            time.perf_counter() - t0
        st = F.stats()
        for k in ("nfevals", "nsteps", "n_call_jacF", "netfails"):
            acc[k] += int(st.get(k, 0))
        acc["cvodes_calls"] += 1
        return r

    hybrid._Run._call = counting
    try:
        t0 = time.perf_counter()
        res = ax.run(duration, OV)
        acc["time_total"] = time.perf_counter() - t0
    finally:
        hybrid._Run._call = orig
    return dict(acc), res


def time_ours(ax, duration, repeats):
    walls, res = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = ax.run(duration, OV)
        walls.append(time.perf_counter() - t0)
    return min(walls), res


def ours(label, duration, repeats, **kw):
    ax, b = build(**kw)
    t0 = time.perf_counter()
    ax.run(duration, OV)                           # cold: first use of the part integrators
    cold = time.perf_counter() - t0
    wall, res = time_ours(ax, duration, repeats)
    counts, _ = count_cvodes(ax, duration)
    return ax, res, {"label": label, "wall_s": wall, "cold_wall_s": cold,
                     "rtf": duration / wall, **b, **counts,
                     "events": len(res.events), "event_kinds": res.event_counts(),
                     "chunks": res.stats["chunks"], "part_calls": res.stats["part_calls"],
                     "peak_mrad": peak_error(ax, res),
                     "rtol": ax.integrator.solver_opts["reltol"],
                     "atol": ax.integrator.solver_opts["abstol"], "chunk": ax.integrator.chunk}


# ------------------------------------------------------------------------------ scipy
def input_row(U, dt, t):
    """The input samples U (one row per grid point of dt) of the interval holding t."""
    return U[min(max(int(t / dt), 0), len(U) - 2)]


class Fast:
    """A CasADi Function (t, x, p, u) -> outputs called through its buffer interface with
    p and u fixed: a few microseconds per call instead of CasADi's ~0.2 ms Python call."""

    def __init__(self, F, p, nu=0, U=None, dt=None):
        self.F, self.U, self.dt = F, U, dt    # U: input samples per grid interval of dt
        self.buf, self.trigger = F.buffer()
        self.t, self.x = np.zeros(1), np.zeros(F.size1_in(1))
        self.p, self.u = np.array(p, float), np.zeros(max(nu, 1))
        for i, a in enumerate((self.t, self.x, self.p, self.u)):
            if F.nnz_in(i):
                self.buf.set_arg(i, memoryview(a))
        self.out = []
        for i in range(F.n_out()):
            o = np.zeros(F.nnz_out(i))
            self.buf.set_res(i, memoryview(o))
            self.out.append(o)
        self.calls = 0

    def __call__(self, t, x):
        self.t[0] = t
        self.x[:] = x
        if self.U is not None:
            self.u[:] = input_row(self.U, self.dt, t)
        self.trigger()
        self.calls += 1
        return self.out


class ScipyHybrid:
    """The project's hybrid model integrated by scipy.integrate.solve_ivp: same per-mode
    right-hand side, guards and resets, same entry checks (a guard already past its
    threshold, or at zero within its noise level and falling, fires on entering a mode)
    and chained events; integration restarts after every event."""

    def __init__(self, ax, overrides, method, rtol, atol):
        self.ax, self.hi, self.sys = ax, ax.integrator, ax.system
        self.p = ax.param_vector(overrides)
        self.method, self.rtol = method, rtol
        self.atol = atol * self.hi.nominal             # the project's atol is on x / nominal
        self._fast = {}
        self.U = None           # the sampled road's inputs (`ElevationAxis.inputs`)
        self.nfev = self.njev = self.nlu = 0
        self.events = []

    def fast(self, mode):
        if mode not in self._fast:
            fn = self.hi.fns(mode)
            t, x = ca.SX.sym("t"), ca.SX.sym("x", self.hi.nx)
            nu = len(self.sys.input_names)
            p, u = ca.SX.sym("p", len(self.p)), ca.SX.sym("u", nu)
            J = ca.Function("J", [t, x, p, u],
                            [ca.densify(ca.jacobian(fn.f(t, x, p, u), x))])
            # the guards and their rates (not the noise levels the event loop's g adds)
            G = ca.Function("G", [t, x, p, u], fn.g(t, x, p, u)[:2])
            kw = dict(nu=nu, U=self.U, dt=self.ax.dt)
            self._fast[mode] = (fn, Fast(fn.f, self.p, **kw), Fast(J, self.p, **kw),
                                Fast(G, self.p, **kw) if fn.ng else None)
        return self._fast[mode]

    def set_inputs(self, duration):
        """The sampled road's inputs on the run's grid (before timing a run of `duration`)."""
        dt = self.ax.dt
        self.U = self.ax.inputs(self.p, dt * np.arange(int(round(duration / dt)) + 1))[0]
        self._fast = {}

    def u_at(self, t):
        if self.U is None:
            return np.zeros(0)
        return input_row(self.U, self.ax.dt, t)

    def gtol(self, fn, t, x):
        gx = np.array(fn.gjac(t, x, self.p, self.u_at(t))[1])
        return self.hi.solver_opts["abstol"] * (np.abs(gx) @ self.hi.nominal)

    def enter(self, t, x, mode, j=None):
        visited, chain, kind = [mode], 0, "crossing"
        while True:
            fn, _, _, G = self.fast(mode)
            if j is None:
                if G is None:
                    return x, mode
                g, gd = (o.copy() for o in G(t, x))
                tol = self.gtol(fn, t, x)
                j, kind = -1, None
                for k in range(len(g)):
                    if g[k] < -tol[k]:
                        j, kind = k, "violated"
                        break
                    if g[k] <= tol[k] and gd[k] < 0:
                        j, kind = k, "grazing"
                        break
                if j < 0:
                    return x, mode
            hi_idx, guard = fn.mm.guard_list[j]
            target = list(mode)
            target[hi_idx] = guard.target
            target = tuple(target)
            if chain and target in visited:
                if kind == "grazing":
                    return x, mode
                raise RuntimeError(f"scipy baseline: inconsistent chain at t = {t}")
            chain += 1
            if chain > self.hi.max_chain:
                raise RuntimeError(f"scipy baseline: chattering at t = {t}")
            x = np.array(fn.resets[j](t, x, self.p, self.u_at(t))[0]).ravel()
            self.events.append((float(t), guard.name))
            mode, j = target, None
            visited.append(mode)

    def run(self, duration):
        dt = self.ax.dt
        n = int(round(duration / dt))
        tg = dt * np.arange(n + 1)
        X = np.empty((n + 1, self.hi.nx))
        M = np.empty(n + 1, dtype=object)
        if self.ax.system.input_names and self.U is None:
            self.set_inputs(duration)
        x = self.ax.initial_state(self.p)
        x, mode = self.enter(0.0, x, self.sys.initial_mode)
        X[0], M[0] = x, mode
        t = 0.0
        while t < duration:
            fn, F, J, G = self.fast(mode)
            events = []
            for k in range(fn.ng):
                ev = (lambda tt, y, k=k: G(tt, y)[0][k])
                ev.terminal, ev.direction = True, -1
                events.append(ev)
            t_eval = tg[(tg > t + 1e-12)]
            sol = scipy.integrate.solve_ivp(
                lambda tt, y: F(tt, y)[0].copy(), (t, duration), x, method=self.method,
                t_eval=t_eval, events=events or None, rtol=self.rtol, atol=self.atol,
                jac=lambda tt, y: J(tt, y)[0].reshape(self.hi.nx, self.hi.nx, order="F"))
            if sol.status < 0:
                raise RuntimeError(f"scipy {self.method} failed at t = {t}: {sol.message}")
            self.nfev += sol.nfev
            self.njev += sol.njev
            self.nlu += sol.nlu
            # scipy gives a list, not an array, when no t_eval point was reached before
            # a terminal event (an event inside the first output interval)
            idx = np.rint(np.asarray(sol.t, float) / dt).astype(int)
            if len(idx):
                X[idx], M[idx] = np.asarray(sol.y).reshape(self.hi.nx, -1).T, [mode] * len(idx)
            if sol.status == 1:
                hits = [(te[0], k) for k, te in enumerate(sol.t_events) if len(te)]
                te, k = min(hits)
                xe = sol.y_events[k][0]
                x, mode = self.enter(te, xe, mode, k)
                t = te
            else:
                t = duration
        modes = list(dict.fromkeys(M))
        e = np.empty(n + 1)
        for m in modes:
            sel = np.nonzero([mm == m for mm in M])[0]
            f = self.hi.value_function(m, ["barrel.flange.phi", "reference.theta_ref"])
            uu = np.zeros((0, len(sel))) if self.U is None else self.U[sel].T
            v = np.array(f(tg[sel][None, :], X[sel].T, self.p, uu))
            e[sel] = v[0] - v[1]
        return tg, X, e


def scipy_case(method, duration, rtol=None, atol=None):
    ax = ElevationAxis()
    rtol = rtol or ax.integrator.solver_opts["reltol"]
    atol = atol or ax.integrator.solver_opts["abstol"]
    sh = ScipyHybrid(ax, OV, method, rtol, atol)
    sh.fast(ax.system.initial_mode)          # compile outside the timing
    t0 = time.perf_counter()
    t, X, e = sh.run(duration)
    wall = time.perf_counter() - t0
    m = metrics.stabilization(t, e, settle(ax, duration))
    return {"label": f"scipy {method}", "wall_s": wall, "rtf": duration / wall,
            "nfevals": sh.nfev, "njev": sh.njev, "nlu": sh.nlu, "events": len(sh.events),
            "peak_mrad": m["peak_mrad"], "rtol": rtol, "atol": atol}


# ------------------------------------------------------------------------------ main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=DURATION)
    ap.add_argument("--repeats", type=int, default=3, help="warm timed runs (best is kept)")
    ap.add_argument("--quick", action="store_true", help="skip the scipy baseline")
    ap.add_argument("--out", default=str(OUT))
    a = ap.parse_args(argv)
    D = a.duration
    info = machine()
    say = lambda s: (sys.stderr.write(s + "\n"), sys.stderr.flush())
    say(f"machine: {info['cpu']}, {info['cores']} cores; Python {info['python']}, CasADi "
        f"{info['casadi']}, scipy {info['scipy']}")

    say("ours (default tolerances) ...")
    ax, res, base = ours("ours, default", D, a.repeats)
    base["label"] = f"ours, default (rtol {base['rtol']:g}, atol {base['atol']:g})"
    say("ours, tight reference (rtol 1e-10, atol 1e-12) ...")
    _, _, tight = ours("ours, tight (rtol 1e-10, atol 1e-12)", D, 1, rtol=1e-10, atol=1e-12)
    variants = []
    for rt, at in ((1e-5, 1e-7), (1e-6, 1e-8), (1e-7, 1e-9), (1e-8, 1e-10)):
        if (rt, at) == (base["rtol"], base["atol"]):
            continue
        say(f"ours, rtol {rt:g} ...")
        variants.append(ours(f"ours, rtol {rt:g}, atol {at:g}", D, a.repeats, rtol=rt, atol=at)[2])
    say("ours, chunk 20 ...")
    variants.append(ours("ours, default, chunk 20", D, a.repeats, chunk=20)[2])
    say("ours, Adams / functional iteration ...")
    variants.append(ours("ours, default, Adams + functional iter.", D, a.repeats,
                         solver_opts=ADAMS)[2])
    say("ours, dither off ...")
    nod = ours("ours, dither off", D, a.repeats, dither=False)[2]
    nod_adams = ours("ours, dither off, Adams + functional iter.", D, a.repeats, dither=False,
                     solver_opts=ADAMS)[2]
    nod_tight = ours("ours, dither off, tight (rtol 1e-10)", D, 1, dither=False, rtol=1e-10,
                     atol=1e-12)[2]
    for r in [base] + variants:
        r["peak_vs_tight_pct"] = 100 * (r["peak_mrad"] / tight["peak_mrad"] - 1)
    for r in (nod, nod_adams):
        r["peak_vs_tight_pct"] = 100 * (r["peak_mrad"] / nod_tight["peak_mrad"] - 1)
    tight["peak_vs_tight_pct"] = 0.0
    nod_tight["peak_vs_tight_pct"] = 0.0
    base_sc = []
    if not a.quick:
        for method in ("BDF", "LSODA"):
            say(f"scipy {method} (same rtol/atol, same events) ...")
            try:
                r = scipy_case(method, D)
                r["peak_vs_tight_pct"] = 100 * (r["peak_mrad"] / tight["peak_mrad"] - 1)
                r["peak_vs_ours_pct"] = 100 * (r["peak_mrad"] / base["peak_mrad"] - 1)
                r["ratio_to_ours"] = r["wall_s"] / base["wall_s"]
            except RuntimeError as e:
                r = {"label": f"scipy {method}", "error": str(e)}
            base_sc.append(r)

    rows = [base, tight] + variants + [nod, nod_adams, nod_tight] + base_sc
    hdr = (f"{'run':42s} {'wall [s]':>9s} {'x real time':>11s} {'rhs evals':>10s} "
           f"{'steps':>8s} {'events':>6s} {'peak [mrad]':>12s} {'vs tight':>9s}")
    lines = [f"{D:g} s at {SPEED_KMH:g} km/h, Appendix 3 road, dither on unless stated; "
             f"{info['cpu']}, {info['cores']} cores, Python {info['python']}, CasADi "
             f"{info['casadi']}, scipy {info['scipy']}; 1-min load average at the start "
             f"{info['load_average_1min']:.1f}", "", hdr, "-" * len(hdr)]
    for r in rows:
        if "error" in r:
            lines.append(f"{r['label']:42s} failed: {r['error']}")
            continue
        steps = f"{r['nsteps']:8d}" if "nsteps" in r else f"{'-':>8s}"
        lines.append(f"{r['label']:42s} {r['wall_s']:9.3f} {r['rtf']:11.1f} "
                     f"{r.get('nfevals', 0):10d} {steps} {r['events']:6d} "
                     f"{r['peak_mrad']:12.6f} {r['peak_vs_tight_pct']:+8.3f}%")
    lines += ["", f"build (assembly, k_s, x0 function): {base['assembly_s']:.3f} s; compile "
              f"(per-mode functions, first CVODES integrator): {base['compile_s']:.3f} s; first "
              f"(cold) run {base['cold_wall_s']:.3f} s",
              f"ours: {base['chunks']} chunks, {base['part_calls']} short CVODES calls "
              f"(event location and the interval after each event), {base['cvodes_calls']} "
              f"CVODES calls in all, {base.get('n_call_jacF', 0)} Jacobian evaluations",
              f"where the time goes (counting run, {base['time_total']:.3f} s): CVODES chunks "
              f"{base['time_chunks']:.3f} s, short CVODES calls {base['time_short_calls']:.3f} s, "
              f"the rest (guard scans, event logic, Python) "
              f"{base['time_total'] - base['time_chunks'] - base['time_short_calls']:.3f} s; "
              f"{1e6 * base['time_chunks'] / max(base['nsteps'], 1):.1f} us per CVODES step",
              f"accuracy: peak error at the default tolerances is "
              f"{base['peak_vs_tight_pct']:+.3f} % from the rtol 1e-10 run (requirement: within "
              f"1 %): {'ok' if abs(base['peak_vs_tight_pct']) <= 1 else 'FAILED'}",
              f"target: the {D:g} s run in at most {TARGET_WALL_S_PER_S * D:g} s of integration: "
              f"{'met' if base['wall_s'] <= TARGET_WALL_S_PER_S * D else 'NOT met'} ({base['wall_s']:.3f} s, "
              f"{base['rtf']:.0f} x real time)"]
    for r in base_sc:
        if "error" not in r:
            lines.append(f"{r['label']}: {r['ratio_to_ours']:.1f} x our wall time, {r['nfevals']} "
                         f"rhs + {r['njev']} Jacobian evaluations, {r['nlu']} LU factorisations; "
                         f"peak error {r['peak_vs_ours_pct']:+.3f} % from ours")
    text = "\n".join(lines)
    print(text)
    out = io.out_dir(a.out)
    io.write_json(out / "benchmark_simulate.json", {"machine": info, "duration_s": D, "runs": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
