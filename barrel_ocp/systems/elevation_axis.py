"""The elevation axis (thesis Chapters 2-4; docs/model.md): composition, the spool
scale k_s computed from the model, and the steady initial state.

    road ──flange── joint ──flange── barrel inertia
     │  \\             (stick/slip/stops)   │  unbalance (a_n, kappa from the road)
     │   gyro_hull     crank ── rod ── cylinder ── a,b ── valve ── demand ── controller
     │                   │                          └ load pressure ┘          │
     └──────────────── hull side                 gyro_barrel, inclinometer ────┘
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import scipy.optimize

from ..components.controller import (CascadeController, Reference, controller_initial_state,
                                     dither_initial_spool)
from ..components.crank import SliderCrank, check_geometry, crank_kinematics
from ..components.cylinder import Cylinder, check_mixture
from ..components.mechanics import Inertia, TrunnionJoint, Unbalance
from ..components.road import SineRoad, SuspendedHull, parse_road, road_source
from ..components.suspension import read_suspension, static_state
from ..components.sensors import AngleSensor, Gyro, LoadPressure, gyro_initial_state
from ..components.valve import ServoValve, orifice_flows, valve_gain
from ..core import Fragment, HybridIntegrator, assemble, fixed_step
from ..core import time as tsym
from ..errors import InputError, ModelError
from ..config.model_file import load_model

DFF_CHOICES = ("thesis", "derived", "none")


def build(profile=None, hull=None, reference="zero", gyro_noise=None, sampled_road=False,
          sampled_noise=False):
    """Assemble the elevation axis. `profile`/`hull`: road objects (None: the sine road
    on the model's amplitude/wavelength parameters with the point-contact hull).
    `sampled_road`: an ISO 8608 road enters as sampled signals (`road.SampledRoad`; the
    system's attribute `sampled_road`, None otherwise), not as its harmonic sum.
    `gyro_noise`: None (off) or a seed: both gyros get a GyroNoise realisation, the
    barrel's from seed 2 s and the hull's from 2 s + 1 (independent, reproducible);
    `sampled_noise`: as sampled signals (`sensors.SampledNoise`; the system's attribute
    `sampled_noise`, {gyro name: SampledNoise}, empty otherwise)."""
    from ..components.sensors import GyroNoise
    nb, nh = (None, None) if gyro_noise is None else \
        (GyroNoise(2 * int(gyro_noise)), GyroNoise(2 * int(gyro_noise) + 1))
    top = Fragment("axis", "elevation axis of a main battle tank's barrel")
    road = top.add(road_source("road", profile, hull, sampled=sampled_road))
    joint = top.add(TrunnionJoint("joint"))
    barrel = top.add(Inertia("barrel"))
    unb = top.add(Unbalance("unbalance"))
    crank = top.add(SliderCrank("crank"))
    cyl = top.add(Cylinder("cylinder"))
    valve = top.add(ServoValve("valve"))
    lp = top.add(LoadPressure("load_pressure"))
    gb = top.add(Gyro("gyro_barrel", noise=nb, sampled=sampled_noise))
    gh = top.add(Gyro("gyro_hull", noise=nh, sampled=sampled_noise))
    inc = top.add(AngleSensor("inclinometer"))
    ref = top.add(Reference("reference", reference))
    ctl = top.add(CascadeController("controller"))
    P = lambda f, n: f.ports[n]
    top.connect(P(road, "flange"), P(joint, "flange_a"), P(crank, "hull"), P(gh, "flange"))
    top.connect(P(joint, "flange_b"), P(barrel, "flange"), P(unb, "flange"), P(crank, "barrel"),
                P(gb, "flange"), P(inc, "flange"))
    top.connect(P(road, "a_n"), P(unb, "a_n"))
    top.connect(P(road, "kappa"), P(unb, "kappa"))
    top.connect(P(crank, "rod"), P(cyl, "rod"))
    top.connect(P(valve, "a"), P(cyl, "a"), P(lp, "a"))
    top.connect(P(valve, "b"), P(cyl, "b"), P(lp, "b"))
    top.connect(P(ref, "theta"), P(ctl, "theta_ref"))
    top.connect(P(ref, "rate"), P(ctl, "rate_ref"))
    top.connect(P(inc, "out"), P(ctl, "theta_meas"))
    top.connect(P(gb, "out"), P(ctl, "omega_meas"))
    top.connect(P(gh, "out"), P(ctl, "omega_hull"))
    top.connect(P(lp, "out"), P(ctl, "p_load"))
    top.connect(P(ctl, "demand"), P(valve, "demand"))
    system = assemble(top)
    system.sampled_road = getattr(road, "sampled_road", None)
    system.sampled_noise = {g.name: g.sampled_noise for g in (gb, gh) if g.sampled_noise}
    system.noise_rk4_step = None if nb is None else min(nb.rk4_step(), nh.rk4_step())
    return system


def spool_scale(v: dict, theta_r=0.0) -> float:
    """k_s [m per rad/s] from the model (docs/model.md): the inverse of the mean of the raising
    and lowering steady-state gains d omega_r / d x3 at theta_r under the static unbalance
    load, each from the steady state of the valve, chambers, crank and barrel (viscous
    friction included, Coulomb friction not: it is a load that the loop overcomes)."""
    Kv = valve_gain(v["valve.Cd"], v["valve.w"], v["valve.rho"])
    _, arm = crank_kinematics(theta_r, v["crank.a"], v["crank.r"], v["crank.alpha_10"],
                              v["crank.y_c"])
    Aa, Ab, ps = v["cylinder.A_a"], v["cylinder.A_b"], v["valve.p_s"]
    Tu = v["unbalance.m_b"] * v["unbalance.g"] * v["unbalance.l_g"] * math.cos(theta_r)
    gains = []
    for x3 in (1e-4, -1e-4):
        def res(z):
            pa, pb, w = z[0] * 1e5, z[1] * 1e5, z[2]
            Qa, Qb = orifice_flows(x3, pa, pb, Kv, ps, v["valve.p_e"], v["valve.va_op"],
                                   v["valve.p_tr"])
            return [(float(Qa) - Aa * arm * w) * 1e4, (float(Qb) - Ab * arm * w) * 1e4,
                    ((pa * Aa - pb * Ab) * arm - Tu - v["joint.b"] * w) / max(Tu, 1.0)]
        pl = Tu / arm / (Aa + Ab) * 2
        z0 = [(ps + pl) / 2e5, (ps - pl) / 2e5, 0.0]
        sol = scipy.optimize.root(res, z0, method="hybr", tol=1e-12)
        if not sol.success:
            raise InputError(f"cannot compute k_s: no steady state of the valve and cylinder "
                             f"at x3 = {x3 * 1e3:+.2f} mm ({sol.message}); check valve.p_s "
                             "against the unbalance load")
        gains.append(sol.x[2] / x3)
    return 1.0 / (0.5 * (gains[0] + gains[1]))


def friction_impulse(v: dict, theta_r=0.0, direction=0) -> float:
    """The friction feed-forward's physical gain k_fc [m s]: the spool-demand impulse
    (integral of x_d dt; the valve's DC gain is 1, so also of x3 dt) that moves the
    actuator torque by T_c with the barrel locked to the hull at theta_r, from the static
    unbalance pressures. A reversal, 2 T_c, takes 2 k_fc.

    Locked rod: p_a' = beta/V_a Q_a, p_b' = -beta/V_b Q_b, so the force rate per spool
    opening is c_F = Kv beta (A_a sqrt(dp_a)/V_a + A_b sqrt(dp_b)/V_b), with the orifice
    drops of the opening direction (x3 > 0: p_s - p_a and p_b - p_e; x3 < 0: p_a - p_e
    and p_s - p_b), and k_fc = T_c / (arm c_F): for direction +1 (raising the torque,
    x3 > 0) or -1, or their mean (direction 0; one k_fc serves both).
    Linear in the impulse: exact for impulses that change the pressures little (T_c is
    about 1 bar of load pressure here)."""
    from .operating_point import static_pressures
    Kv = valve_gain(v["valve.Cd"], v["valve.w"], v["valve.rho"])
    pa, pb, y_p, arm = static_pressures(v, theta_r)
    Aa, Ab, ps, pe = v["cylinder.A_a"], v["cylinder.A_b"], v["valve.p_s"], v["valve.p_e"]
    Va, Vb = Aa * (y_p + v["cylinder.dd"]), Ab * (v["cylinder.L_s"] - y_p + v["cylinder.dd"])
    k = [v["joint.T_c"] / (arm * Kv * v["cylinder.beta"]
                           * (Aa * math.sqrt(da) / Va + Ab * math.sqrt(db) / Vb))
         for da, db in ((ps - pa, pb - pe), (pa - pe, ps - pb))]
    return {1: k[0], -1: k[1], 0: 0.5 * (k[0] + k[1])}[direction]


class ElevationAxis:
    """The elevation axis with its model file, ready to simulate.

    model : path or shipped name; road/hull/dff override the model file's [options].
    reference : 'zero' | 'step' | 'sat_sine' (the controller's reference generator).
    quadratures : callable(system) -> {name: SX integrand in model variables}, integrated
        with the states (integral costs, with sensitivities).
    integrator : 'cvodes' | 'rk4' (fixed-step RK4 in the same event loop, compiled when a
        C compiler is there; runs with sensitivities use CVODES); rk4_step [s] its
        largest step (HybridIntegrator; with gyro noise at most `GyroNoise.rk4_step`,
        0.27 ms for the 300 Hz top line, so 0.25 ms on the 1 ms grid).
    gyro_noise : None (off, the default) or an integer seed: the gyros' angle random walk
        and bias instability (the model file's gyro_*.arw, bias_instability) on.
    sampled_road : an ISO 8608 road enters the model as sampled signals (the default,
        True; `road.SampledRoad`: a quintic per grid interval and contact point, exact to
        the bound in the run's stats) rather than as its 200-harmonic sum in every
        right-hand side and guard (False: the FMU export, which has no inputs). Runs
        with sensitivities with respect to the road's own parameters (speed, phases,
        level, station positions) need False.
    sampled_noise : the gyro noise (with gyro_noise) enters as sampled signals (the
        default, True; `sensors.SampledNoise`: a quintic per grid interval for each
        gyro's white and flicker parts, the bound in the run's stats
        `<gyro>_noise_sample_error_bound_rad_s`) rather than as 800 sines per gyro in
        every right-hand side.
    """

    def __init__(self, model="elevation_axis", *, road=None, hull=None, dff=None,
                 reference="zero", dither=True, overrides=None, rtol=None, atol=None, dt=None,
                 chunk=200, quadratures=None, integrator="cvodes", rk4_step=None,
                 gyro_noise=None, sampled_road=True, sampled_noise=True):
        self.model = load_model(model)
        opt = self.model.section("options")
        self.options = opt
        self.road_spec = road or opt.get("road", "sine")
        hull_spec = hull or opt.get("hull", "default")
        self.dff = dff or opt.get("dff", "thesis")
        if self.dff not in DFF_CHOICES:
            raise InputError(f"dff = {self.dff!r}; allowed: {', '.join(DFF_CHOICES)}")
        # [suspension] is read (and checked) whenever the file has it; the suspended hull
        # needs it.
        g = self.model.params.get("unbalance.g", (9.81, None))[0]
        self.suspension = read_suspension(self.model, g) if "suspension" in self.model.data \
            else None
        hull_arg = None if hull_spec == "default" else hull_spec
        if hull_arg is not None and not hasattr(hull_arg, "kind"):
            from ..components.road import parse_hull
            hull_arg = parse_hull(hull_arg)
        if isinstance(hull_arg, SuspendedHull) and hull_arg.spec is None:
            if self.suspension is None:
                read_suspension(self.model, g)         # names the missing table
            hull_arg = SuspendedHull(self.suspension)
        profile, hull_obj = parse_road(self.road_spec, hull_arg)
        sine = profile.kind == "sine"
        sine_vals = {}
        if sine:       # the sine's numbers are model parameters (so they stay symbolic)
            if ":" in self.road_spec:
                sine_vals = {"road.amplitude": float(profile.amplitude_m),
                             "road.wavelength": float(profile.wavelength_m)}
            profile = None
        self.profile, self.hull = profile, hull_obj
        self.reference = reference
        if gyro_noise is not None and (isinstance(gyro_noise, bool) or not isinstance(
                gyro_noise, int) or gyro_noise < 0):
            raise InputError(f"gyro noise seed {gyro_noise!r} must be an integer >= 0")
        self.gyro_noise = gyro_noise
        self.system = build(profile, hull_obj, reference, gyro_noise, sampled_road,
                            sampled_noise)
        try:        # the states' typical magnitudes (the integrator's scaling)
            self.system.set_nominal(self.model.nominals_for(self.system))
        except ModelError as e:
            raise InputError(f"{self.model.path}: [nominal]: {e}") from None
        hull_vals = hull_obj.spec.values("road") if isinstance(hull_obj, SuspendedHull) else {}
        vals = self.model.values_for(self.system, computed=("controller.k_s", *sine_vals,
                                                             *hull_vals, *(overrides or {})))
        vals.update(hull_vals)
        vals.update(sine_vals)
        vals.update(overrides or {})
        if not dither:
            vals["controller.dither_amp"] = 0.0
        self._check(vals)
        vals["controller.k_s"] = spool_scale(vals)
        if self.dff == "none":
            vals["controller.k_dff"] = 0.0
        self.values = vals
        if self.dff == "derived":
            from ..analysis.fitting import derived_gff
            self.gff_derived = derived_gff(self, float(opt.get("dff_pole_rad_s", 700.0)))
            self.values.update(self.gff_derived["params"])
        self.settle_s = float(opt.get("settle_s", 2.0))
        self.dt = float(dt or opt.get("dt_s", 1e-3))
        self.integrator = HybridIntegrator(
            self.system, self.dt, rtol=float(rtol or opt.get("rtol", 1e-7)),
            atol=float(atol or opt.get("atol", 1e-9)), chunk=chunk,
            quadratures=quadratures(self.system) if quadratures else None,
            integrator=integrator, rk4_step=rk4_step if rk4_step is not None or
            self.system.noise_rk4_step is None else
            min(fixed_step.DEFAULT_STEP_S, self.system.noise_rk4_step))
        self._x0_fn = self._initial_state_function()
        self._road_fn, self.road_params, self._road_perm = self._road_function()
        self._road_last = None      # the last road samples (`inputs`)
        self._noise_last = None     # the last noise samples, by grid (`inputs`)

    # ---- parameters ---------------------------------------------------------------------
    def _check(self, v):
        """Physical checks beyond the per-parameter bounds, with names and ranges."""
        where = self.model.path
        for name in ("cylinder.beta", "cylinder.A_a", "cylinder.A_b", "cylinder.L_s",
                     "barrel.J", "valve.p_s", "valve.Cd", "valve.w"):
            if not v[name] > 0:
                raise InputError(f"{where}: {name} = {v[name]!r} must be > 0")
        for name in ("cylinder.dd", "joint.T_c", "joint.b", "unbalance.m_b"):
            if not v[name] >= 0:
                raise InputError(f"{where}: {name} = {v[name]!r} must be >= 0")
        bad = check_mixture(v["cylinder.beta"], v["cylinder.p_beta"], v["cylinder.alpha"],
                            v["cylinder.n_poly"])
        if bad:
            raise InputError(f"{where}: {bad}")
        if v["valve.p_e"] >= v["valve.p_s"]:
            raise InputError(f"{where}: valve.p_e = {v['valve.p_e']} Pa must be below "
                             f"valve.p_s = {v['valve.p_s']} Pa")
        try:
            check_geometry(v["crank.a"], v["crank.r"], v["crank.alpha_10"], v["crank.y_c"],
                           v["cylinder.L_s"], v["joint.theta_min"], v["joint.theta_max"])
        except InputError as e:
            msg = str(e)   # check_geometry names everything crank.*; use the owners' names
            for old, new in (("crank.L_s", "cylinder.L_s"), ("crank.theta_min", "joint.theta_min"),
                             ("crank.theta_max", "joint.theta_max")):
                msg = msg.replace(old, new)
            raise InputError(f"{where}: {msg}") from None

    def param_vector(self, overrides=None) -> np.ndarray:
        vals = dict(self.values)
        vals.update(overrides or {})
        try:
            return self.system.param_vector(vals)
        except InputError as e:
            raise InputError(f"{self.model.path}: {e}") from None

    def sym(self, name):
        """The SX symbol of a model variable (for quadratures and constraints)."""
        return self.system.var_by_name[name].sym

    # ---- initial state (steady, docs/model.md) ---------------------------------------------------------
    def _initial_state_function(self):
        """x0(p) as a CasADi function, so its Jacobian serves the sensitivities."""
        s = self.system
        P = {n: s.var_by_name[n].sym for n in s.param_names}
        mm = s.mode_model(s.initial_mode)
        vals = mm.exprs["values"]
        x0 = self._hull_initial_state(P)
        hx = [s.var_by_name[n].sym for n in x0]
        hv = [ca.SX(v) for v in x0.values()]

        sr = s.sampled_road        # its inputs at t = 0: the exact road there
        ux, uv = (sr.symbols(), sr.exact_inputs(0.0)) if sr is not None else ([], [])

        def at0(name):
            e = ca.substitute(vals[s.value_names.index(name)], tsym, 0.0)
            return ca.substitute([e], hx + ux, hv + uv)[0] if hx or ux else e
        th_h, w_h = at0("road.theta"), at0("road.omega")
        al_h, a_n = at0("road.alpha"), at0("road.a_n")
        th_r = -th_h                                       # barrel on target: theta = 0
        _, arm = crank_kinematics(th_r, P["crank.a"], P["crank.r"], P["crank.alpha_10"],
                                  P["crank.y_c"])
        Tu = P["unbalance.m_b"] * (a_n + P["unbalance.g"] * ca.cos(th_h)) * P["unbalance.l_g"]
        Aa, Ab, ps = P["cylinder.A_a"], P["cylinder.A_b"], P["valve.p_s"]
        pa = (Tu / arm + ps * Ab) / (Aa + Ab)             # p_a A_a - p_b A_b = T_u/arm
        pb = ps - pa                                       # p_a + p_b = p_s
        x3, v3 = dither_initial_spool(P["valve.K"], P["valve.T"], P["controller.dither_amp"],
                                      P["controller.dither_hz"])
        x0.update({"joint.theta_r": th_r, "joint.omega_r": 0.0, "cylinder.p_a": pa,
                   "cylinder.p_b": pb, "valve.x3": x3, "valve.v3": v3})
        for g in ("gyro_barrel", "gyro_hull"):
            x0.update(gyro_initial_state(w_h, al_h, P[f"{g}.wn"], P[f"{g}.zeta"], prefix=g))
        # The controller sees the gyros' readings (which lag a ramping rate), not the truth.
        x0.update(controller_initial_state(P, x0["gyro_hull.y"], pa - pb,
                                           omega_meas0=x0["gyro_barrel.y"],
                                           rate_ref0=at0("reference.rate_ref"),
                                           prefix="controller"))
        missing = [n for n in s.state_names if n not in x0]
        if missing:
            raise InputError(f"initial state: no rule for states {missing}")
        expr = ca.vertcat(*[ca.SX(x0[n]) for n in s.state_names])
        return ca.Function("x0", [s.p], [expr, ca.jacobian(expr, s.p)])

    def initial_state_function(self) -> ca.Function:
        """x0(p): Function (p) -> the steady initial state (`_initial_state_function`)."""
        return ca.Function("x0", [self.system.p], [self._x0_fn(self.system.p)[0]])

    def _hull_initial_state(self, P) -> dict:
        """The suspended hull's states at t = 0 (none for the other hulls): at rest on the
        road heights under its wheels, moving with the road's rates there (the quasi-static
        motion), so that it starts without a transient of its own beyond the dynamic one."""
        if not isinstance(self.hull, SuspendedHull):
            return {}
        spec = self.hull.spec
        prof = self.profile.bound(P, "road.") if self.profile is not None else \
            SineRoad(P["road.amplitude"], P["road.wavelength"])
        n = spec.stations
        x = [P[f"road.body.x{i}"] for i in range(1, n + 1)]
        tt = ca.SX.sym("t0")
        r = [prof.height(P["road.speed"] * tt + (xi - x[-1])) for xi in x]
        r0 = [ca.substitute(ri, tt, 0.0) for ri in r]
        rd0 = [ca.substitute(ca.jacobian(ri, tt), tt, 0.0) for ri in r]
        z, th = static_state(spec, r0)
        w, q = static_state(spec, rd0, weight=False)
        return {"road.body.z": z, "road.body.w_z": w, "road.body.theta": th, "road.body.q": q}

    def _road_function(self):
        """(Function p -> (contact starts s0 [m], speeds [m/s], phases [rad], gd_n0 [m^3]),
        names of the parameters it depends on, the system's input index of each of the
        sampled road's inputs) for the sampled road; (None, [], []) without one."""
        s, sr = self.system, self.system.sampled_road
        if sr is None:
            return None, [], []
        outs = sr.sample_parameters()
        allo = ca.vertcat(*outs)
        names = [n for n in s.param_names if ca.depends_on(allo, s.var_by_name[n].sym)]
        return ca.Function("road_contacts", [s.p], outs), names, self._columns(sr.symbols())

    def _columns(self, syms) -> list:
        """The system's input indices of the input symbols `syms`."""
        s = self.system
        return [s.input_names.index(s.name_of_sym[str(x)]) for x in syms]

    def inputs(self, p, tg) -> tuple[np.ndarray | None, dict]:
        """(input samples (len(tg), nu), their interpolation error bounds as run stats)
        of the sampled road and gyro noise on the grid `tg` for the parameter vector `p`;
        (None, {}) for a model without inputs. The last samples are kept: a run on the
        same grid with the same road parameters (contacts, speeds, phases, class) reuses
        them, and the noise's (they depend on the seed and the grid only)."""
        s = self.system
        if not s.input_names:
            return None, {}
        tg = np.asarray(tg, float)
        U = np.zeros((len(tg), len(s.input_names)))
        stats = {}
        if self._road_fn is not None:
            s0, v, ph, gd = (np.array(o, float).ravel() for o in self._road_fn(p))
            key = np.concatenate([s0, v, ph, gd])
            last = self._road_last
            if last is None or not (np.array_equal(last[0], key) and np.array_equal(last[1], tg)):
                V, bound = s.sampled_road.samples(tg, list(zip(s0, v)), ph, float(gd[0]))
                self._road_last = last = (key, tg.copy(), V, bound)
            U[:, self._road_perm] = last[2]
            stats["road_sample_error_bound_m"] = last[3]
        if s.sampled_noise:
            if self._noise_last is None or not np.array_equal(self._noise_last[0], tg):
                self._noise_last = (tg.copy(), {g: sn.samples(tg) for g, sn in
                                                s.sampled_noise.items()})
            for g, sn in s.sampled_noise.items():
                V, (bw, bb) = self._noise_last[1][g]
                U[:, self._columns(sn.symbols())] = V
                pv = lambda n: p[s.param_names.index(f"{g}.{n}")]
                stats[f"{g}_noise_sample_error_bound_rad_s"] = pv("arw") * bw + \
                    pv("bias_instability") * bb
        return U, stats

    def initial_state(self, p) -> np.ndarray:
        return np.array(self._x0_fn(p)[0]).ravel()

    def initial_state_sens(self, p, names) -> np.ndarray:
        J = np.array(self._x0_fn(p)[1])
        return np.column_stack([J[:, self.system.param_names.index(n)] if n in
                                self.system.param_names else np.zeros(J.shape[0])
                                for n in names])

    # ---- runs ----------------------------------------------------------------------------
    def run(self, duration, overrides=None, sens=None, progress=None, sens_scale=None,
            integrator=None):
        """`sens_scale`: {parameter: typical magnitude}; `integrator`: 'cvodes' | 'rk4'
        for this run (default: the axis's) (HybridIntegrator.run)."""
        p = self.param_vector(overrides)
        x0 = self.initial_state(p)
        th0 = x0[self.system.state_names.index("joint.theta_r")]
        lo, hi = (p[self.system.param_names.index(n)] for n in ("joint.theta_min", "joint.theta_max"))
        if not lo <= th0 <= hi:
            raise InputError(f"the road pitches the hull by {-th0:.4g} rad at t = 0, so the barrel "
                             f"cannot start on target: theta_r(0) = {th0:.4g} rad is beyond the stops "
                             f"[{lo:.4g}, {hi:.4g}] rad; use a gentler road or start point")
        x0s = self.initial_state_sens(p, sens) if sens else None
        bad = [n for n in (sens or []) if n in self.road_params]
        if bad:
            raise InputError(f"sensitivity w.r.t. {', '.join(bad)}: the sampled road's "
                             "samples depend on it; build the axis with sampled_road=False")
        u, bounds = self.inputs(p, self.integrator.grid(duration))
        res = self.integrator.run(duration, x0=x0, params=p, u=u, sens=sens, x0_sens=x0s,
                                  progress=progress, sens_scale=sens_scale,
                                  integrator=integrator)
        res.stats.update(bounds)
        return res

    def describe_road(self) -> dict:
        if self.profile is None:
            return {"kind": "sine", "amplitude_m": self.values["road.amplitude"],
                    "wavelength_m": self.values["road.wavelength"], "hull": self.hull.to_dict()}
        d = self.profile.to_dict()
        d["hull"] = self.hull.to_dict()
        return d
