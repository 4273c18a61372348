"""Optimal tuning of the cascaded PID and feed-forward gains on the full nonlinear hybrid
model, with exact gradients from the project's integrator (sensitivities through the
stick/slip and stop events).

Problem (all of it stated in the model file's [tune] table or an --objective TOML):

    minimise   sum_c w_c [ISE_c(g)/ISE_c(g0) + w_p PEAK_c(g)/PEAK_c(g0)]
               + w_s ITAE_step(g) / ITAE_step(g0)
    subject to overshoot of the step <= overshoot_max          (thesis 4.5: 15 %)
               max |x_d| / x_max <= 1 on every road case        (spool demand limit)
               damping of every closed-loop pole >= min_damping  (linearised loop)
               lo <= g <= hi

ISE_c = integral of the squared stabilisation error of road case c, PEAK_c its (smooth)
peak after the settling time; ITAE = integral of t |e| of a step clear of the stops. Maxima are aggregated smoothly
(Kreisselmeier-Steinhauser), so every function has a gradient. The NLP is solved by
scipy's SLSQP (`optimise`) on variables z scaled to [0, 1] by their bounds: values and
constraints from plain runs, gradients from one sensitivity run per point (cached); the
cases run in parallel worker processes. Every result gets a first-order optimality
(KKT) test (`kkt`), and `converged` means that it passed.

The gains g are those of simulate.GAINS: position PI, velocity PID, k_vff, k_dff, k_pf
and the friction feed-forward's k_fc and fc_lead (components/controller.py). Table 2 has
no friction feed-forward; a free k_fc starts at its physical size (friction_ff_start).
"""
from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import math
import multiprocessing as mp
import os
import signal
import sys
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.optimize

from .blas import one_blas_thread
from ..analysis import metrics
from ..components.road import sine_amplitude_for_peak_hull_rate
from ..errors import InputError, NumericalError
from ..config.model_file import load_model
from ..config.gains import GAINS

TIGHT_RTOL, TIGHT_ATOL = 1e-11, 1e-13     # the finite-difference check's tolerances
PEAK_SCALE = 1e-5                          # [rad] unit of the smooth peak error
#: Where a free k_fc starts without --from: 'physical' = the impulse that moves the locked
#: actuator's torque by T_c (systems.elevation_axis.friction_impulse), 'model' = the model
#: file's value (0, off, in the shipped file).
FRICTION_FF_STARTS = ("physical", "model")
#: Parameters whose spread the damping constraint may be made robust to (tune.robust):
#: the oil's bulk modulus, the barrel's inertia and the Coulomb friction.
ROBUST_PARAMETERS = ("cylinder.beta", "barrel.J", "joint.T_c")


@dataclass
class RoadCase:
    name: str
    speed_kmh: float
    duration_s: float
    peak_hull_rate: float | None = None
    weight: float = 1.0
    road: str | None = None          # None: the model's sine road; else a --road string
    hull: str | None = None          # None: the road's default hull; else a --hull string


@dataclass
class StepCase:
    height_rad: float = 0.02
    time_s: float = 0.1
    rise_s: float = 0.05
    duration_s: float = 1.5
    weight: float = 1.0


@dataclass
class Objective:
    cases: list
    step: StepCase
    bounds: dict                     # gain -> (lo, hi)
    free: list
    overshoot_max: float = 0.15
    min_damping: float = 0.05
    spool_limit: bool = True
    dither: bool = False
    rtol: float = 1e-7
    atol: float = 1e-9
    ks_rho: float = 400.0
    peak_weight: float = 1.0
    friction_ff_start: str = "physical"
    source: str = ""
    robust: dict = field(default_factory=dict)   # {parameter: relative spread} of the damping
    damping_first: bool = False      # start where the (cheap, linear) damping constraint holds


def load_objective(model_path="elevation_axis", objective_path=None) -> Objective:
    """The tuning problem from the model file's [tune] table, or from `objective_path`."""
    src = objective_path or model_path
    mf = load_model(src)
    t = mf.data.get("tune")
    if not isinstance(t, dict):
        raise InputError(f"{mf.path}: no [tune] table (objective, cases, bounds)")
    where = mf.path

    def num(d, k, default=None, lo=-math.inf, hi=math.inf, ctx=""):
        v = d.get(k, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{where}: {ctx}{k} = {v!r} is not a finite number")
        if not lo <= v <= hi:
            raise InputError(f"{where}: {ctx}{k} = {v!r} is outside [{lo:g}, {hi:g}]")
        return float(v)

    cases = []
    for i, c in enumerate(t.get("cases", [])):
        ctx = f"tune.cases[{i}]."
        if not isinstance(c, dict) or "speed_kmh" not in c:
            raise InputError(f"{where}: {ctx[:-1]} needs name, speed_kmh, duration_s")
        phr = c.get("peak_hull_rate")
        road, hull = c.get("road"), c.get("hull")
        if road is not None:
            from ..components.road import parse_road
            try:
                profile, _ = parse_road(road, hull)
            except InputError as e:
                raise InputError(f"{where}: {ctx}road/hull: {e}") from None
            if phr is not None and profile.kind != "sine":
                raise InputError(f"{where}: {ctx}peak_hull_rate needs the sine road, not {road!r}")
        elif hull is not None:
            raise InputError(f"{where}: {ctx}hull needs a road (e.g. road = \"iso8608:C:1\")")
        cases.append(RoadCase(str(c.get("name", f"case{i}")), num(c, "speed_kmh", lo=1e-3, hi=100, ctx=ctx),
                              num(c, "duration_s", 20.0, lo=0.5, hi=600, ctx=ctx),
                              None if phr is None else num(c, "peak_hull_rate", lo=1e-9, ctx=ctx),
                              num(c, "weight", 1.0, lo=0, ctx=ctx), road, hull))
    if not cases:
        raise InputError(f"{where}: [tune] has no road cases ([[tune.cases]])")
    st = t.get("step", {})
    step = StepCase(num(st, "height_rad", 0.02, lo=1e-6, hi=0.3, ctx="tune.step."),
                    num(st, "time_s", 0.1, lo=0, ctx="tune.step."),
                    num(st, "rise_s", 0.05, lo=1e-4, ctx="tune.step."),
                    num(st, "duration_s", 1.5, lo=0.1, hi=60, ctx="tune.step."),
                    num(st, "weight", 1.0, lo=0, ctx="tune.step."))
    bounds = {}
    for k, v in t.get("bounds", {}).items():
        if k not in GAINS:
            raise InputError(f"{where}: tune.bounds: unknown gain {k!r}; allowed: {', '.join(GAINS)}")
        if (not isinstance(v, list) or len(v) != 2
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
                or not all(math.isfinite(x) for x in v) or not v[0] < v[1]):
            raise InputError(f"{where}: tune.bounds.{k} = {v!r} must be [lo, hi] with lo < hi")
        bounds[k] = (float(v[0]), float(v[1]))
    free = t.get("free", list(bounds))
    check_free(free, bounds, where)
    con = t.get("constraints", {})
    ffs = t.get("friction_ff_start", "physical")
    if ffs not in FRICTION_FF_STARTS:
        raise InputError(f"{where}: tune.friction_ff_start = {ffs!r}; allowed: "
                         f"{', '.join(FRICTION_FF_STARTS)}")
    robust = {}
    for k, v in t.get("robust", {}).items():
        if k not in ROBUST_PARAMETERS:
            raise InputError(f"{where}: tune.robust: {k!r} cannot be spread; allowed: "
                             f"{', '.join(ROBUST_PARAMETERS)}")
        robust[k] = num(t["robust"], k, lo=0, hi=0.9, ctx="tune.robust.")
    return Objective(cases, step, bounds, list(free),
                     num(con, "overshoot_max", 0.15, lo=0, hi=10, ctx="tune.constraints."),
                     num(con, "min_damping", 0.05, lo=-1, hi=1, ctx="tune.constraints."),
                     bool(con.get("spool_limit", True)), bool(t.get("dither", False)),
                     num(t, "rtol", 1e-7, lo=1e-12, hi=1e-2), num(t, "atol", 1e-9, lo=1e-14, hi=1e-2),
                     num(t, "ks_rho", 400.0, lo=1, hi=1e6), num(t, "peak_weight", 1.0, lo=0),
                     ffs, where, robust, bool(con.get("damping_first", False)))


def check_free(free, bounds, where):
    if not isinstance(free, list) or not free:
        raise InputError(f"{where}: free gains must be a non-empty list")
    for k in free:
        if k not in GAINS:
            raise InputError(f"{where}: unknown gain {k!r} to tune; allowed: {', '.join(GAINS)}")
        if k not in bounds:
            raise InputError(f"{where}: gain {k} is free but has no bounds (tune.bounds.{k})")


def ks_max(v, dv, rho):
    """Smooth maximum (Kreisselmeier-Steinhauser) of samples v (n,) and its gradient
    from dv (n, ns): >= max(v), within log(n)/rho of it."""
    m = float(np.max(v))
    w = np.exp(rho * (v - m))
    s = w.sum()
    return m + math.log(s) / rho, (w / s) @ dv


def event_sequence(r) -> tuple:
    """The run's mode changes in order: (guard, mode after) for each event."""
    return tuple((e.guard, e.mode_after) for e in r.events)


# ---- one process's evaluator -------------------------------------------------------------
class Evaluator:
    """Builds the road and step models once and evaluates cases (with gradients)."""

    def __init__(self, model, objective: Objective):
        from ..systems.elevation_axis import ElevationAxis
        self.obj = objective

        def quad_road(s):
            e = s.var_by_name["barrel.flange.phi"].sym - s.var_by_name["reference.theta.value"].sym
            return {"ise": (e**2, 1e-10)}      # nominal: rad^2 s of a thesis road case

        st = objective.step

        def quad_step(s):
            from ..core import time as t
            e = s.var_by_name["barrel.flange.phi"].sym - s.var_by_name["reference.theta.value"].sym
            eps = 1e-4 * st.height_rad
            tt = t - st.time_s
            itae = ca.if_else(t > st.time_s, tt * (ca.sqrt(e**2 + eps**2) - eps), 0)
            return {"itae": (itae, 1e-3 * st.height_rad)}

        kw = dict(dither=objective.dither, rtol=objective.rtol, atol=objective.atol)
        # Sensitivity columns scaled by the search range (a gain may sit at 0).
        self.sens_scale = {f"controller.{k}": hi - lo for k, (lo, hi) in objective.bounds.items()}
        self.road = ElevationAxis(model, road="sine", quadratures=quad_road, **kw)
        self._axes = {}
        self._make = lambda road, hull: ElevationAxis(model, road=road, hull=hull,
                                                      quadratures=quad_road, **kw)
        self.stepax = ElevationAxis(model, road="sine", reference="step", quadratures=quad_step,
                                    overrides={"reference.step_rad": st.height_rad,
                                               "reference.step_time_s": st.time_s,
                                               "reference.step_rise_s": st.rise_s,
                                               "road.amplitude": 0.0}, **kw)

    def overrides(self, gains: dict) -> dict:
        return {f"controller.{k}": v for k, v in gains.items()}

    def axis_of(self, case: RoadCase):
        """The case's axis: the sine road's, or one built for its road and hull (cached)."""
        if case.road is None:
            return self.road
        key = (case.road, case.hull)
        if key not in self._axes:
            self._axes[key] = self._make(*key)
        return self._axes[key]

    def road_case(self, case: RoadCase, gains: dict, free, grad=True):
        ax = self.axis_of(case)
        ov = self.overrides(gains)
        ov["road.speed"] = case.speed_kmh / 3.6
        if case.peak_hull_rate is not None:
            ov["road.amplitude"] = sine_amplitude_for_peak_hull_rate(
                case.peak_hull_rate, case.speed_kmh / 3.6, ax.values["road.wavelength"])
        sens = [f"controller.{k}" for k in free] if grad else None
        r = ax.run(case.duration_s, ov, sens=sens, sens_scale=self.sens_scale)
        e = r.value("barrel.flange.phi") - r.value("reference.theta_ref")
        out = {"ise": r.quad("ise"), "metrics": metrics.stabilization(r.t, e, ax.settle_s),
               "events": event_sequence(r)}
        # Smooth peak of |e| after the settling time, in units of PEAK_SCALE.
        after = r.t >= r.t[0] + ax.settle_s
        ea = np.sqrt(e[after] ** 2 + (1e-3 * PEAK_SCALE) ** 2) / PEAK_SCALE
        xmax = ax.values["valve.x_max"]
        xd = r.value("controller.x_d")
        v = np.sqrt(xd**2 + (1e-6 * xmax) ** 2) / xmax
        if grad:
            out["d_ise"] = r.quad_sens("ise")
            de = r.value_sens("barrel.flange.phi")[after]
            out["peak"], out["d_peak"] = ks_max(ea, (e[after] / (ea * PEAK_SCALE**2))[:, None] * de,
                                                self.obj.ks_rho)
            dxd = r.value_sens("controller.x_d")
            out["spool"], out["d_spool"] = ks_max(v, (xd / (v * xmax**2))[:, None] * dxd, self.obj.ks_rho)
        else:
            out["spool"] = ks_max(v, np.zeros((len(v), 1)), self.obj.ks_rho)[0]
            out["peak"] = ks_max(ea, np.zeros((len(ea), 1)), self.obj.ks_rho)[0]
        return out

    def step_case(self, gains: dict, free, grad=True):
        ax, st = self.stepax, self.obj.step
        ov = self.overrides(gains)
        ov.update({"road.speed": 1.0})
        sens = [f"controller.{k}" for k in free] if grad else None
        r = ax.run(st.duration_s, ov, sens=sens, sens_scale=self.sens_scale)
        y = r.value("barrel.flange.phi")
        z = y / st.height_rad - 1.0
        out = {"itae": r.quad("itae"), "response": metrics.step_response(r.t, y, st.height_rad, st.time_s),
               "t": r.t, "y": y, "events": event_sequence(r)}
        if grad:
            out["d_itae"] = r.quad_sens("itae")
            dz = r.value_sens("barrel.flange.phi") / st.height_rad
            out["overshoot"], out["d_overshoot"] = ks_max(z, dz, self.obj.ks_rho * 10)
        else:
            out["overshoot"] = ks_max(z, np.zeros((len(z), 1)), self.obj.ks_rho * 10)[0]
        return out


class Damping:
    """The closed-loop damping constraint from `barrel_ocp.analysis.closed_loop` (the linearised loop
    at the static operating point, Coulomb friction off, valve gain the mean of its
    raising and lowering branches), with the exact gradient from the eigenvectors."""

    def __init__(self, axis, robust=None):
        """`robust`: {parameter: relative spread s}: the damping is the least over the
        nominal model and every corner of the spreads (each parameter at (1 +- s) times
        its value), so the constraint holds on all of them (multi-model). The nominal
        loop is linearised with Coulomb friction off (LINEAR_OVERRIDES); a variant of
        joint.T_c linearises the slipping joint with its Coulomb torque (1 +- s) T_c on,
        which moves the operating point's pressures."""
        self.axis = axis
        import itertools
        names = sorted(robust or {})
        self.variants = [{}] + [
            {n: axis.values[n] * (1 + sgn * robust[n]) for n, sgn in zip(names, signs)}
            for signs in itertools.product((-1, 1), repeat=len(names))] if names else [{}]

    def per_variant(self, gains) -> list:
        """[(variant overrides, min damping)] at `gains`."""
        from ..analysis.closed_loop import closed_loop_damping_of
        ov = {f"controller.{k}": v for k, v in gains.items()}
        return [(var, closed_loop_damping_of(self.axis, {**ov, **var})["min_damping"])
                for var in self.variants]

    def min_damping(self, gains, free=None):
        """(zeta_min, f_hz, gradient w.r.t. the `free` gains or None, zero modes), the
        least over the variants."""
        from ..analysis.closed_loop import closed_loop, closed_loop_damping_of
        ov = {f"controller.{k}": v for k, v in gains.items()}
        wrt = [f"controller.{k}" for k in free] if free else None
        rs = [closed_loop_damping_of(self.axis, {**ov, **var}, wrt) for var in self.variants]
        r = min(rs, key=lambda x: x["min_damping"])
        grad = np.array([r["grad"][q] for q in wrt]) if wrt else None
        zero = [(z["name"], z["abs_rad_s"]) for z in closed_loop(self.axis).modal(ov)["zero_modes"]] \
            if free else []
        return r["min_damping"], r["least_damped_hz"], grad, zero


# ---- workers ------------------------------------------------------------------------------
_EV: dict = {}


def _init_worker(model, objective):
    _EV.clear()
    _EV["model"], _EV["obj"] = model, objective
    _EV[False] = Evaluator(model, objective)


def _init_pool_worker(model, objective):
    """A pool worker: Ctrl-C is the parent's to handle (a terminal sends SIGINT to the
    whole process group; workers that took it left the pool's map waiting for ever)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _init_worker(model, objective)


def _work(task):
    kind, i, gains, free, grad, tight = task
    if tight not in _EV:        # tight tolerances for the finite-difference check
        obj = dataclasses.replace(_EV["obj"], rtol=TIGHT_RTOL, atol=TIGHT_ATOL)
        _EV[tight] = Evaluator(_EV["model"], obj)
    ev = _EV[tight]
    if kind == "road":
        return ev.road_case(ev.obj.cases[i], gains, free, grad)
    return ev.step_case(gains, free, grad)


def _work_on(job):
    """`_work` in another executor's worker (a sweep pool, a Dask cluster): (model,
    objective, task), the Evaluators built there on first use; one task at a time in a
    process, like a sweep's cases (a Dask worker's threads share the Evaluators)."""
    from .sweep import ONE_CASE_AT_A_TIME
    model, objective, task = job
    with ONE_CASE_AT_A_TIME:
        if _EV.get("model") != model or _EV.get("obj") != objective:
            _init_worker(model, objective)
        return _work(task)


#: The first-order optimality test's thresholds (`kkt`): a constraint (or a bound of z)
#: within ACTIVE_TOL of its limit is active; the test passes when the Lagrangian's
#: gradient is below `stationarity` of the objective's gradient (both in z), the largest
#: multiplier x |constraint value| over the active set is below `complementarity` of the
#: gradient's norm, and no constraint is violated by more than `feasibility`. At an
#: interior minimum the gradient itself vanishes: the norm it is compared with is at
#: least GRAD_REF times the gradient's norm at the start.
ACTIVE_TOL = 1e-3
KKT_TOL = {"stationarity": 0.05, "complementarity": 1e-3, "feasibility": 1e-6}
GRAD_REF = 1e-3


def kkt(ev, z, names=None, gain_names=None, grad_ref=0.0) -> dict:
    """First-order optimality of `ev` (an evaluation: 'df', 'c', 'dc', constraints c >= 0)
    at z in [0, 1]^n. Multipliers lambda >= 0 of the active constraints, bounds of z
    included, are fitted by nonnegative least squares (scipy.optimize.nnls) to
    grad f = sum_i lambda_i grad c_i; stationarity = |grad f - J_active' lambda| /
    max(|grad f|, grad_ref)."""
    z = np.asarray(z, float)
    g, c, J = np.asarray(ev["df"], float), np.asarray(ev["c"], float), np.asarray(ev["dc"], float)
    n = len(z)
    names = names or [f"c{i}" for i in range(len(c))]
    gain_names = gain_names or [f"z{j}" for j in range(n)]
    rows, vals, labels, index = [], [], [], []
    for i, ci in enumerate(c):
        if ci <= ACTIVE_TOL:
            rows.append(J[i]), vals.append(ci), labels.append(names[i]), index.append(i)
    for j in range(n):
        e = np.zeros(n)
        if z[j] <= ACTIVE_TOL:
            e[j] = 1.0
            rows.append(e), vals.append(z[j]), labels.append(f"{gain_names[j]} at its lower bound")
        elif z[j] >= 1 - ACTIVE_TOL:
            e[j] = -1.0
            rows.append(e), vals.append(1 - z[j]), labels.append(f"{gain_names[j]} at its upper bound")
    A = np.array(rows).reshape(len(rows), n)
    lam = scipy.optimize.nnls(A.T, g)[0] if rows else np.zeros(0)
    gn = float(np.linalg.norm(g))
    den = max(gn, grad_ref)
    res = float(np.linalg.norm(g - A.T @ lam))
    vals = np.array(vals)
    mult = np.zeros(len(c))
    mult[index] = lam[:len(index)]
    out = {"stationarity": res / den if den > 0 else 0.0,
           "complementarity": float(np.max(lam * np.abs(vals))) / den if len(lam) and den > 0 else 0.0,
           "feasibility": float(max(0.0, -np.min(c) if len(c) else 0.0, -np.min(z), np.max(z) - 1)),
           "grad_norm": gn, "grad_ref": grad_ref, "lagrangian_grad_norm": res,
           "active": {k: float(m) for k, m in zip(labels, lam)},
           "multipliers": [float(m) for m in mult]}
    out["passed"] = all(out[k] <= t for k, t in KKT_TOL.items())
    return out


@dataclass
class TuneResult:
    gains_initial: dict
    start_from: str
    gains: dict
    objective_initial: float
    objective_final: float
    iterations: int
    history: list = field(default_factory=list)
    cases_initial: list = field(default_factory=list)
    cases_final: list = field(default_factory=list)
    step_initial: dict = field(default_factory=dict)
    step_final: dict = field(default_factory=dict)
    margins: dict = field(default_factory=dict)
    gradient_check: dict = field(default_factory=dict)
    success: bool = True        # every constraint holds at the final gains (to 1e-6)
    message: str = ""
    kkt: dict = field(default_factory=dict)
    stop_rule: str = ""         # which rule ended the run (see `optimise`)
    runs: dict = field(default_factory=dict)
    problem: dict = field(default_factory=dict)   # what reproduces the run
    wall_s: float = 0.0         # wall time of the whole tune [s]

    @property
    def converged(self) -> bool:
        return bool(self.kkt.get("passed", False))

    @property
    def summary(self) -> dict:
        """The JSON summary `barrel-ocp tune` writes and prints."""
        resp = ("overshoot_pct", "rise_s", "settling_s")
        cases = [{"name": a["name"], "speed_kmh": a["speed_kmh"],
                  "peak_mrad_initial": a["peak_mrad"], "peak_mrad": b["peak_mrad"],
                  "rms_mrad_initial": a["rms_mrad"], "rms_mrad": b["rms_mrad"]}
                 for a, b in zip(self.cases_initial, self.cases_final)]
        return {"gains_initial": self.gains_initial, "start": self.start_from, "gains": self.gains,
                "objective": {"initial": self.objective_initial, "final": self.objective_final},
                "cases": cases, "step": {k: self.step_final[k] for k in resp},
                "step_initial": {k: self.step_initial[k] for k in resp},
                "margins": self.margins, "iterations": self.iterations,
                "gradient_check": self.gradient_check, "feasible": self.success,
                "converged": self.converged, "kkt": self.kkt, "stop_rule": self.stop_rule,
                "message": self.message, "runs": self.runs, "history": self.history,
                "wall_s": self.wall_s, "problem": self.problem}

    def plot(self) -> dict:
        """{'convergence', 'before_after'}: matplotlib Figures of the run (no simulation:
        the step responses and case metrics the run computed)."""
        from ..output.figures import tune as fig
        return {"convergence": fig.convergence(self.history), "before_after": fig.before_after(self)}


class Tuner:
    """Evaluates the tuning problem in parallel worker processes (one Evaluator each).

    `evaluate(z, grad=False)` runs the cases without sensitivities, `evaluate(z, True)`
    with them; each result is cached by the exact z. With `eager`, a value-only request
    runs the sensitivities too (for an A/B of the two strategies)."""

    def __init__(self, model, objective: Objective, start: dict, axis, workers=None,
                 progress=None, eager=False, executor=None):
        """`axis`: an ElevationAxis of `model` for the (cheap) linearised damping;
        `executor`: a concurrent.futures-like executor (`make_executor`) to run the cases
        on instead of a pool of `workers` processes."""
        self.model, self.obj, self.start = model, objective, dict(start)
        self.free = list(objective.free)
        for k in self.free:
            lo, hi = objective.bounds[k]
            if not lo <= start[k] <= hi:
                raise InputError(f"start gain {k} = {start[k]:g} is outside its bounds [{lo:g}, {hi:g}]")
        self.lo = np.array([objective.bounds[k][0] for k in self.free])
        self.hi = np.array([objective.bounds[k][1] for k in self.free])
        self.progress = progress or (lambda msg: None)
        self.eager = eager
        self.workers = workers or min(os.cpu_count() or 1, len(objective.cases) + 1)
        ctx = mp.get_context("fork" if sys.platform != "win32" else "spawn")
        self.damping = Damping(axis, objective.robust)
        self.executor = executor
        self.pool = (cf.ProcessPoolExecutor(self.workers, mp_context=ctx,
                                            initializer=_init_pool_worker,
                                            initargs=(model, objective))
                     if self.workers > 1 and executor is None else None)
        if self.pool is None and executor is None:
            _init_worker(model, objective)
        self._cache = {}
        self.scale0 = None
        self.counts = {"sensitivity": 0, "plain": 0, "plain_tight": 0, "unstable_skipped": 0}
        self.constraint_names = ["overshoot", "damping"] + (
            [f"spool {c.name}" for c in objective.cases] if objective.spool_limit else [])

    def close(self, abort=False):
        """End the worker pool: let it finish, or with `abort` (an interrupt, an error)
        terminate it at once."""
        from .sweep import close_pool, stop_pool
        if self.pool is not None:
            (stop_pool if abort else close_pool)(self.pool)
            self.pool = None

    def gains(self, z) -> dict:
        g = dict(self.start)
        g.update(dict(zip(self.free, self.lo + np.asarray(z) * (self.hi - self.lo))))
        return g

    def z_of(self, gains) -> np.ndarray:
        return (np.array([gains[k] for k in self.free]) - self.lo) / (self.hi - self.lo)

    def _run_all(self, gains, grad, tight=False):
        return self._run_many([gains], grad, tight)[0]

    def _run_many(self, gains_list, grad, tight=False):
        """[(road case results, step result)] of every gains dict, all cases of all points
        in one batch over the workers."""
        m = len(self.obj.cases) + 1
        tasks = [t for gains in gains_list for t in
                 [("road", i, gains, self.free, grad, tight) for i in range(m - 1)]
                 + [("step", 0, gains, self.free, grad, tight)]]
        self.counts["plain_tight" if tight else "sensitivity" if grad else "plain"] += len(gains_list)
        if self.executor is not None:
            res = list(self.executor.map(_work_on, [(self.model, self.obj, t) for t in tasks]))
        else:
            try:
                res = list(self.pool.map(_work, tasks)) if self.pool else [_work(t) for t in tasks]
            except BrokenProcessPool:
                raise NumericalError("tune: a worker process died during an evaluation (killed, "
                                     "or out of memory); rerun, with fewer --workers if memory "
                                     "is short") from None
        return [(res[j * m:(j + 1) * m - 1], res[(j + 1) * m - 1]) for j in range(len(gains_list))]

    def evaluate(self, z, grad=True):
        """Objective, constraints (>= 0) and, with `grad`, their gradients in scaled
        variables. Cached by the exact z (no rounding: a point is never mistaken for a
        nearby one)."""
        return self.evaluate_many([z], grad)[0]

    def evaluate_many(self, zs, grad=True):
        """`evaluate` at every z of `zs`, the simulations of all of them in one batch."""
        zs = [np.asarray(z, float) for z in zs]
        grad = grad or self.eager
        keys = [(z.tobytes(), grad) for z in zs]
        ob = self.obj
        todo = {}
        for z, key in zip(zs, keys):
            if key in self._cache or key in todo:
                continue
            gains = self.gains(z)
            zeta, fz, dzeta, zero = self.damping.min_damping(gains, self.free if grad else None)
            if zeta <= 0 and not grad and self.scale0 is not None:
                # An unstable linearised loop: no need to simulate it (it may not finish);
                # a line search only needs to see that the point is worse.
                self.counts["unstable_skipped"] += 1
                c = np.full(len(self.constraint_names), -1.0)
                c[1] = zeta - ob.min_damping
                self._cache[key] = {"f": 1e6, "c": c, "zeta": zeta}
                continue
            todo[key] = (gains, zeta, fz, dzeta, zero)
        runs = self._run_many([v[0] for v in todo.values()], grad) if todo else []
        for (key, (gains, zeta, fz, dzeta, zero)), (cases, step) in zip(todo.items(), runs):
            if self.scale0 is None:
                self.scale0 = ([max(c["ise"], 1e-30) for c in cases], max(step["itae"], 1e-30),
                               [max(c["peak"], 1e-30) for c in cases])
            f = self._f(cases, step)
            cons = [ob.overshoot_max - step["overshoot"], zeta - ob.min_damping]
            if ob.spool_limit:
                cons += [1.0 - r["spool"] for r in cases]
            out = {"f": f, "c": np.array(cons), "cases": cases, "step": step, "gains": gains,
                   "zeta": zeta, "zeta_hz": fz, "zero_modes": zero}
            if grad:
                J = self.hi - self.lo                       # d gain / d z
                s_c, s_s, s_p = self.scale0
                df = sum(c.weight * (r["d_ise"] / s + ob.peak_weight * r["d_peak"] / sp)
                         for c, r, s, sp in zip(ob.cases, cases, s_c, s_p)) \
                    + ob.step.weight * step["d_itae"] / s_s
                dc = [-step["d_overshoot"], dzeta]
                if ob.spool_limit:
                    dc += [-r["d_spool"] for r in cases]
                out["df"] = df * J
                out["dc"] = np.array(dc) * J[None, :]
            self._cache[key] = out
        return [self._cache[key] for key in keys]

    def _f(self, cases, step) -> float:
        """sum_c w_c (ISE_c/ISE_c0 + w_peak peak_c/peak_c0) + w_s ITAE/ITAE_0."""
        s_c, s_s, s_p = self.scale0
        ob = self.obj
        return sum(c.weight * (r["ise"] / s + ob.peak_weight * r["peak"] / sp)
                   for c, r, s, sp in zip(ob.cases, cases, s_c, s_p)) \
            + ob.step.weight * step["itae"] / s_s

    def objective_only(self, z, tight=False):
        """(objective, event sequences of every case, the step last) without gradients
        (normalised as evaluate)."""
        cases, step = self._run_all(self.gains(z), False, tight)
        return self._f(cases, step), tuple(r["events"] for r in cases) + (step["events"],)

    def gradient_check(self, z, h=1e-4, n_dirs=1, seed=0):
        """The objective's gradient (sensitivities at the tuning tolerances) against
        finite differences of the objective at tight tolerances (rtol TIGHT_RTOL), per
        gain and along `n_dirs` random directions, in scaled variables z. A gain at least
        h from its bounds gets a central difference; one nearer a bound a second-order
        one-sided one, (-3 f0 + 4 f(h) - f(2h)) / 2h, into the box (random directions
        leave such gains out). The error is |fd - sens| over the sum of |terms| of the
        directional derivative: along a random direction d, sum_i |g_i d_i|; for one gain,
        the sum along sign(g), |g|_1 (the error's share of the gradient; its ratio to the
        gain's own |g_i| is `rel_err_own`). The objective has kinks where an event
        appears or vanishes, so a difference counts only where every case (the step too)
        has the same event sequence at all its points; the step is cut tenfold (twice at
        most) until it does. `max_rel_err` is the largest error of all."""
        z = np.asarray(z, float)
        base = self.evaluate(z, True)
        g = base["df"]
        n = len(z)
        f0 = []                 # the tight objective at z, if a one-sided stencil needs it

        def tight(zz):
            return self.objective_only(zz, True)

        def check(d, one_sided, terms):
            """(fd, step used or None, error) of the derivative along d."""
            for hh in (h, h / 10, h / 100):
                if one_sided:
                    if not f0:
                        f0.append(tight(z))
                    (fa, ea), (fb, eb) = tight(z + hh * d), tight(z + 2 * hh * d)
                    fd, same = (-3 * f0[0][0] + 4 * fa - fb) / (2 * hh), ea == eb == f0[0][1]
                else:
                    (fa, ea), (fb, eb) = tight(z + hh * d), tight(z - hh * d)
                    fd, same = (fa - fb) / (2 * hh), ea == eb
                if same:
                    break
            err = abs(fd - g @ d) / terms if terms > 0 else abs(fd)
            return fd, hh if same else None, float(err)

        per_gain = {}
        for i, k in enumerate(self.free):
            d = np.zeros(n)
            side = 1.0 if z[i] < h else -1.0 if z[i] > 1 - h else 0.0
            d[i] = side or 1.0
            fd, hh, err = check(d, side != 0, np.abs(g).sum())
            per_gain[k] = {"sens": float(g[i]), "fd": float(fd * d[i]), "rel_err": err,
                           "rel_err_own": float(abs(fd * d[i] - g[i]) / max(abs(g[i]), 1e-300)),
                           "step": hh, "stencil": "one-sided" if side else "central"}
        inner = (z >= h) & (z <= 1 - h)
        rng = np.random.default_rng(seed)
        dirs = []
        for _ in range(n_dirs if inner.any() else 0):
            d = rng.normal(size=n) * inner
            d /= np.linalg.norm(d)
            fd, hh, err = check(d, False, np.abs(g * d).sum())
            dirs.append({"sens": float(g @ d), "fd": float(fd), "rel_err": err, "step": hh,
                         "terms_over_sum": float(np.abs(g * d).sum() / max(abs(g @ d), 1e-300))})
        errs = [r["rel_err"] for r in per_gain.values()] + [r["rel_err"] for r in dirs]
        return {"max_rel_err": float(max(errs)), "per_gain": per_gain, "directions": dirs,
                "equal_events": all(r["step"] is not None for r in [*per_gain.values(), *dirs]),
                "method": "objective's gradient in z: sensitivities at the tuning tolerances "
                          f"against finite differences at rtol {TIGHT_RTOL:g} (central, or "
                          "second-order one-sided at a bound), error over the sum of |terms| "
                          "of the directional derivative (per gain: over |grad|_1), at equal "
                          "event sequences in every case (step: the step in z used, None if "
                          "the sequences never matched)"}


#: SLSQP's iterations per round, and the step in z of the Hessian's differences (`optimise`).
ROUND_ITER, HESSIAN_STEP = 20, 1e-3


class _Stop(Exception):
    """Raised when the first-order optimality test passes at a new iterate."""


def lagrangian_hessian(problem, z, lam, h=1e-3):
    """Forward-difference Hessian of the Lagrangian f - lam . c at z (symmetrised) from
    n gradient evaluations at z + h e_i (z - h e_i where that would leave [0, 1]); a
    problem with `evaluate_many(zs, grad)` evaluates them in one batch."""
    z = np.asarray(z, float)
    n = len(z)
    steps = np.where(z + h <= 1.0, h, -h)
    pts = [z + steps[i] * np.eye(n)[i] for i in range(n)]
    many = getattr(problem, "evaluate_many", None)
    evs = many(pts, True) if many else [problem.evaluate(p, True) for p in pts]
    ev0 = problem.evaluate(z, True)

    def gl(e):
        return e["df"] - lam @ e["dc"] if len(lam) else e["df"]
    g0 = gl(ev0)
    H = np.column_stack([(gl(e) - g0) / s for e, s in zip(evs, steps)])
    return (H + H.T) / 2


def preconditioner(H, floor=1e-3):
    """T with T' |H| T = I: |H| is H with its eigenvalues replaced by their absolute
    values, floored at `floor` x the largest (a saddle-free Newton metric); None if H
    carries no curvature."""
    w, V = np.linalg.eigh(H)
    top = float(np.max(np.abs(w))) if len(w) else 0.0
    if not (top > 0 and np.all(np.isfinite(w))):
        return None
    return V / np.sqrt(np.maximum(np.abs(w), floor * top))


def optimise(problem, z0, max_iter=100, progress=None, ftol=1e-6, kkt_stop=True, step0=0.05,
             refresh=None, fd_step=None):
    """Minimise problem's objective over z in [0, 1]^n subject to its constraints c >= 0
    by scipy's SLSQP. `problem.evaluate(z, grad)` -> {'f', 'c'} and with grad also
    {'df', 'dc'}; values come from value-only evaluations (SLSQP's line search),
    gradients from gradient ones, which SLSQP asks for at each new iterate only (a problem
    may cache them). At each new iterate the first-order optimality test runs (`kkt`,
    with the problem's `constraint_names` and `free` names if it has them).

    SLSQP runs in rounds of at most `refresh` iterations. Its quasi-Newton (BFGS) Hessian
    starts from the identity; in the first round the objective is scaled so that its first
    step (before the line search) moves z by about `step0` (0.05: 5 % of each range). A
    round that ends without the optimality test passing hands over to the next one, which
    restarts SLSQP from the round's last point in variables y, z = z_k + T y, with T'
    |H_L| T = I for the Lagrangian's Hessian H_L estimated there by forward differences of
    gradients (`lagrangian_hessian`, n gradient evaluations, multipliers from the test): its
    identity start is then that Hessian (a Newton step), not a guess. The box becomes
    linear constraints in y. The quasi-Newton update alone needs many iterations on this
    problem's curved, badly scaled valleys (it crept along the overshoot constraint for
    100 iterations with the stationarity at 0.08-0.9).

    `ftol` is relative to the objective at the start: SLSQP's own test (its `ftol`) gets
    ftol |f(z0)| in units of the scaled objective.

    Stopping rules (returned as `rule`): 'kkt' the optimality test passed (with
    `kkt_stop`); 'slsqp' SLSQP's own test (the change of f, or the step, below
    ftol |f(z0)|, and constraint violations below that too) in a round that did not move,
    also with ftol cut 100-fold and 10^4-fold;
    'max_iter' the iteration limit (over all rounds); 'slsqp-failed' SLSQP gave up (its
    message says why, e.g. a line search with no descent) in a round that did not move.
    Returns (z, history, rule, message, kkt at z)."""
    progress = progress or (lambda m: None)
    refresh, fd_step = refresh or ROUND_ITER, fd_step or HESSIAN_STEP
    z0 = np.clip(np.asarray(z0, float), 0.0, 1.0)
    n = len(z0)
    ev0 = problem.evaluate(z0, True)
    names = (getattr(problem, "constraint_names", None), getattr(problem, "free", None))
    ref = GRAD_REF * float(np.linalg.norm(ev0["df"]))
    gmax = float(np.max(np.abs(ev0["df"]))) if n else 0.0
    hist, last = [], {}
    f_tol = ftol * max(abs(ev0["f"]), 1e-300)

    def record(z):
        ev = problem.evaluate(z, True)
        k = kkt(ev, z, *names, grad_ref=ref)
        viol = float(max(0.0, -np.min(ev["c"]))) if len(ev["c"]) else 0.0
        step = float(np.max(np.abs(z - last["z"]))) if hist else 0.0
        hist.append({"iteration": len(hist), "objective": float(ev["f"]), "violation": viol,
                     "step": step, "stationarity": k["stationarity"]})
        last.update(z=np.array(z, float), kkt=k)
        progress(f"iter {len(hist) - 1:3d}  objective {ev['f']:.6g}  violation {viol:.3g}  "
                 f"step {step:.3g}  stationarity {k['stationarity']:.3g}")
        return k

    def at(z):                      # a new iterate: the optimality test
        z = np.array(z, float)
        if not (hist and np.array_equal(z, last["z"])):
            if record(z)["passed"] and kkt_stop:
                raise _Stop

    zk, T, fs, used, r = z0, None, (step0 / gmax if gmax > 0 else 1.0), 0, None
    tighten, f_tol_k = 0, f_tol
    try:
        at(zk)
        while used < max_iter:
            def z_of(y, zk=zk, T=T):
                return np.clip(y if T is None else zk + T @ y, 0.0, 1.0)

            def jac(y, z_of=z_of, T=T, fs=fs):
                z = z_of(y)
                at(z)
                g = problem.evaluate(z, True)["df"] * fs
                return T.T @ g if T is not None else g
            cons = []
            if len(ev0["c"]):
                cons.append({"type": "ineq", "fun": lambda y, z_of=z_of: problem.evaluate(z_of(y), False)["c"],
                             "jac": lambda y, z_of=z_of, T=T: problem.evaluate(z_of(y), True)["dc"]
                             @ (T if T is not None else np.eye(n))})
            if T is not None:       # the box in y
                cons.append({"type": "ineq", "fun": lambda y, zk=zk, T=T: np.r_[zk + T @ y, 1 - zk - T @ y],
                             "jac": lambda y, T=T: np.r_[T, -T]})
            it = min(refresh, max_iter - used)
            r = scipy.optimize.minimize(
                lambda y, z_of=z_of, fs=fs: problem.evaluate(z_of(y), False)["f"] * fs,
                np.zeros(n) if T is not None else zk, jac=jac, method="SLSQP",
                bounds=None if T is not None else [(0.0, 1.0)] * n, constraints=cons,
                options={"maxiter": it, "ftol": f_tol_k * fs})
            used += max(int(r.nit), 1)
            z = z_of(r.x)
            at(z)
            moved = not np.array_equal(z, zk)
            if r.status == 0 and not moved and tighten < 2:
                # SLSQP's own test, met at once, but not the optimality test: the same
                # round again with a 100 times smaller ftol (twice at most)
                tighten += 1
                f_tol_k /= 100
                continue
            if (r.status != 9 and not moved) or used >= max_iter:
                break
            tighten, f_tol_k = 0, f_tol
            zk = z
            progress(f"round ends ({r.message}); Hessian of the Lagrangian by differences "
                     f"({n} gradient evaluations)")
            lam = np.asarray(last["kkt"]["multipliers"], float)
            H = lagrangian_hessian(problem, zk, lam, fd_step)
            T, fs = preconditioner(H), 1.0
            if T is None:           # no curvature seen: the first round's scaling again
                g = np.max(np.abs(problem.evaluate(zk, True)["df"]))
                fs = step0 / g if g > 0 else 1.0
    except _Stop:
        it = len(hist) - 1
        return (last["z"], hist, "kkt", "the first-order optimality test passed "
                + (f"at iteration {it}" if it else "at the start"), last["kkt"])
    z = last["z"]
    if used >= max_iter:
        return z, hist, "max_iter", f"SLSQP's iteration limit {max_iter} reached", last["kkt"]
    if r is not None and r.status == 0:
        return z, hist, "slsqp", f"SLSQP's own test: {r.message} (ftol {ftol:g})", last["kkt"]
    return z, hist, "slsqp-failed", f"SLSQP stopped: {r.message}", last["kkt"]


def prepare(model="elevation_axis", objective=None, start=None, free=None):
    """The problem as `tune` solves it: (objective, an ElevationAxis of the model, start
    gains, where they come from). `objective`: an Objective (copied, not changed), a
    TOML path or None (the model file's [tune]); `start`: {gain: value} over the model
    file's gains; `free`: the gains to tune instead of the objective's."""
    from ..systems.elevation_axis import ElevationAxis, friction_impulse
    obj = objective if isinstance(objective, Objective) else load_objective(model, objective)
    obj = dataclasses.replace(obj, cases=[dataclasses.replace(c) for c in obj.cases],
                              step=dataclasses.replace(obj.step), free=list(obj.free))
    if free is not None:
        check_free(free, obj.bounds, "--free")
        obj.free = list(free)
    base = ElevationAxis(model, road="sine")
    for i, c in enumerate(obj.cases):
        if not c.duration_s > base.settle_s:
            raise InputError(f"{obj.source}: tune.cases[{i}].duration_s = {c.duration_s:g} s must "
                             f"exceed the model's settling time {base.settle_s:g} s (options.settle_s)")
    if not obj.step.time_s + obj.step.rise_s < obj.step.duration_s:
        raise InputError(f"{obj.source}: tune.step.duration_s = {obj.step.duration_s:g} s must exceed "
                         f"time_s + rise_s = {obj.step.time_s + obj.step.rise_s:g} s")
    g0 = {k: base.values[f"controller.{k}"] for k in GAINS}
    g0.update(start or {})
    start_from = "--from file" if start else "model file (Table 2)"
    if "k_fc" in obj.free and "k_fc" not in (start or {}) and obj.friction_ff_start == "physical":
        # Table 2 has no friction feed-forward, and at k_fc = 0 the objective is flat or
        # rising in k_fc (a small, mistimed impulse adds stick-slip): a local method
        # started there keeps it off. Start it at its physical size instead (also from a
        # start file without k_fc: the rule depends on the problem, not on the caller).
        g0["k_fc"] = friction_impulse(base.values)
        start_from += f", k_fc at the physical friction impulse {g0['k_fc']:.4g} m s"
    return obj, base, g0, start_from


def tune(model="elevation_axis", objective=None, start=None, free=None, max_iter=100,
         progress=None, workers=None, check_gradient=True, ftol=1e-6, executor=None) -> TuneResult:
    """Tune the gains; `start` defaults to the model file's (Table 2) gains (see
    `prepare`); `optimise` for max_iter and ftol; `executor` runs the cases (Tuner).
    Runs with OpenBLAS on one thread (`blas.one_blas_thread`), as the command line does:
    SLSQP's iterates depend on the BLAS thread count."""
    if max_iter < 0:
        raise InputError(f"--max-iter {max_iter} must be >= 0")
    obj, base, g0, start_from = prepare(model, objective, start, free)
    progress = progress or (lambda m: None)
    with one_blas_thread() as blas:     # the same iterates from any caller (`blas`)
        if not blas["pinned"]:
            progress("tune: no OpenBLAS found to set to one thread; a run from Python may "
                     "differ from the command line's (set OPENBLAS_NUM_THREADS=1 before numpy loads)")
        return _tune(model, obj, base, g0, start_from, max_iter, progress, workers,
                     check_gradient, ftol, executor, blas)


def _tune(model, obj, base, g0, start_from, max_iter, progress, workers, check_gradient, ftol,
          executor, blas) -> TuneResult:
    tuner = Tuner(model, obj, g0, base, workers, progress, executor=executor)
    try:
        z0 = tuner.z_of(g0)
        if obj.damping_first:
            z1 = damping_start(tuner, z0, obj.min_damping, progress)
            if not np.array_equal(z1, z0):
                z0, g0 = z1, tuner.gains(z1)
                start_from += ", moved onto the damping constraint (damping_first)"
        ev0 = tuner.evaluate(z0)
        gc = tuner.gradient_check(z0) if check_gradient else {}
        if gc:
            progress(f"gradient check: max relative error {gc['max_rel_err']:.2e}")
        if max_iter > 0:
            z, hist, rule, message, k = optimise(tuner, z0, max_iter, progress, ftol)
        else:
            z, hist, rule, message = z0, [], "max_iter", "no iterations (--max-iter 0)"
            k = kkt(ev0, z0, tuner.constraint_names, tuner.free,
                    GRAD_REF * float(np.linalg.norm(ev0["df"])))
        ev = tuner.evaluate(z)
        message = (f"stopped by {rule}: {message}; first-order optimality test "
                   f"{'passed' if k['passed'] else 'NOT passed'} (stationarity "
                   f"{k['stationarity']:.3g} <= {KKT_TOL['stationarity']:g}, complementarity "
                   f"{k['complementarity']:.3g} <= {KKT_TOL['complementarity']:g}, feasibility "
                   f"{k['feasibility']:.3g} <= {KKT_TOL['feasibility']:g})")
        progress(message)
        gains = tuner.gains(z)
        out = TuneResult(g0, start_from, gains, float(ev0["f"]), float(ev["f"]), max(len(hist) - 1, 0),
                         hist,
                         [_case_row(c, r) for c, r in zip(obj.cases, ev0["cases"])],
                         [_case_row(c, r) for c, r in zip(obj.cases, ev["cases"])],
                         _step_row(ev0["step"]), _step_row(ev["step"]),
                         {"min_damping": ev["zeta"], "least_damped_hz": ev["zeta_hz"],
                          "min_damping_initial": ev0["zeta"],
                          "variants": [{"overrides": var, "min_damping": z}
                                       for var, z in tuner.damping.per_variant(gains)],
                          "constraints": dict(zip(tuner.constraint_names, map(float, ev["c"]))),
                          "zero_modes_excluded": [{"state": n, "abs_eig": a} for n, a in ev["zero_modes"]]},
                         gc, bool(np.all(ev["c"] >= -KKT_TOL["feasibility"])), message, k, rule,
                         dict(tuner.counts), _problem_record(model, obj, g0, max_iter, ftol,
                                                             tuner.workers, blas))
        out.step_final["t"], out.step_final["y"] = ev["step"]["t"], ev["step"]["y"]
        out.step_initial["t"], out.step_initial["y"] = ev0["step"]["t"], ev0["step"]["y"]
        tuner.close()
        return out
    except BaseException:
        tuner.close(abort=True)
        raise


def damping_start(tuner, z0, min_damping, progress, margin=0.01):
    """The nearest point to z0 (in the bounds-scaled gains) where the damping constraint
    holds with `margin`, found on the linearised loops alone (one eigenproblem per variant,
    no simulation): SLSQP on |z - z0|^2 subject to zeta_min(z) >= min_damping + margin.
    A robust damping constraint (`tune.robust`) can start far from feasible (Table 2's
    loop is unstable on the soft, heavy corner), where SLSQP on the full problem crept in
    steps of 5e-4 without reducing the violation; starting feasible it need not restore
    feasibility through the simulated cases. z0 itself if it is feasible or none is found."""
    import scipy.optimize
    target = min_damping + margin
    scale = tuner.hi - tuner.lo

    def zeta(z):
        return tuner.damping.min_damping(tuner.gains(np.clip(z, 0, 1)), tuner.free)

    z_now, *_ = zeta(z0)
    if z_now >= min_damping:
        return z0
    r = scipy.optimize.minimize(
        lambda z: (float(np.sum((z - z0) ** 2)), 2 * (z - z0)), z0, jac=True, method="SLSQP",
        bounds=[(0.0, 1.0)] * len(z0), options={"maxiter": 200, "ftol": 1e-10},
        constraints=[{"type": "ineq", "fun": lambda z: zeta(z)[0] - target,
                      "jac": lambda z: zeta(z)[2] * scale}])
    z1 = np.clip(r.x, 0.0, 1.0)
    z_new = zeta(z1)[0]
    if z_new < min_damping:
        progress(f"damping start: no point with damping {target:g} found near the start "
                 f"({r.message}; {z_new:.3g} reached): starting from the start gains")
        return z0
    progress(f"damping start: least damping {z_now:.3g} -> {z_new:.3g} on the linearised "
             f"loops, moved {float(np.linalg.norm(z1 - z0)):.3g} in the scaled gains")
    return z1


def _problem_record(model, obj, g0, max_iter, ftol, workers, blas) -> dict:
    """What reproduces a run: the problem as solved, the start, the optimiser's settings
    and the software (the gains do not depend on the worker count or on the caller)."""
    import hashlib
    import platform
    path = load_model(model).path
    return {"model": str(path), "model_sha256": hashlib.sha256(open(path, "rb").read()).hexdigest(),
            "objective": dataclasses.asdict(obj), "start_gains": dict(g0),
            "optimiser": {"method": "scipy.optimize.minimize SLSQP in rounds, each restarted with "
                                    "the Lagrangian's Hessian by differences as its metric", "max_iter": max_iter,
                          "ftol": ftol, "kkt_tol": KKT_TOL, "active_tol": ACTIVE_TOL,
                          "round_iter": ROUND_ITER, "hessian_step": HESSIAN_STEP},
            "workers": workers,
            "software": {"python": platform.python_version(), "numpy": np.__version__,
                         "scipy": scipy.__version__, "casadi": ca.__version__,
                         "blas_threads": {v: os.environ.get(v) for v in
                                          ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")},
                         "openblas_set_to_one_thread": blas["pinned"]}}


def _case_row(case, r):
    return {"name": case.name, "speed_kmh": case.speed_kmh, "road": case.road or "sine",
            "hull": case.hull or "default", "peak_mrad": r["metrics"]["peak_mrad"],
            "rms_mrad": r["metrics"]["rms_mrad"], "spool_ratio": r["spool"], "ise": r["ise"]}


def _step_row(s):
    return dict(s["response"], itae=s["itae"], overshoot_ks=s["overshoot"])
