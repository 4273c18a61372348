"""Rotational mechanics and the friction test bed: stick/slip/stop
physics against closed-form solutions, and sensitivities through mode changes against
central finite differences.

Tests whose name starts with `test_BUG_` document defects of the core; they fail until
the core is fixed (see the docstrings).
"""

import math

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import brentq

from barrel_ocp.core import Fragment, HybridIntegrator, assemble
from barrel_ocp.components.mechanics import (Inertia, MotionSource, TorqueSource,
                                             TrunnionJoint, sine_rate, sine_torque)

TIGHT = dict(rtol=1e-10, atol=1e-12)
FD_TOL = dict(rtol=1e-10, atol=1e-12, event_tol=1e-12)
DEG = math.pi / 180
BED = {"joint.b": 0.2, "joint.T_c": 1.0, "joint.theta_min": -10 * DEG,
       "joint.theta_max": 20 * DEG, "barrel.J": 1.0}


def still(frag):
    """A hull that does not move."""
    return {"theta": ca.SX(0), "omega": ca.SX(0), "alpha": ca.SX(0)}


def rate_from_zero(frag):
    """Hull rate omega_h = A (1 - cos(w t)): alpha_h = A w sin(w t) starts at zero, so the
    inertial torque -J alpha_h grows from zero (unlike sine_rate, whose peak is at t=0)."""
    from barrel_ocp.core import time as t
    A = frag.parameter("A", "rad/s")
    f = frag.parameter("f", "Hz")
    w = 2 * math.pi * f
    return {"theta": A * (t - ca.sin(w * t) / w), "omega": A * (1 - ca.cos(w * t)),
            "alpha": A * w * ca.sin(w * t)}


# A constant torque through TorqueSource: the lambda declares the parameter T0 on it.
constant_torque = lambda frag: frag.parameter("T0", "N m", doc="constant applied torque")  # noqa: E731


def bed(torque=None, motion=None):
    """The friction test bed (thesis Fig. 20)."""
    top = Fragment("testbed")
    hull = top.add(MotionSource("hull", motion or sine_rate()))
    joint = top.add(TrunnionJoint("joint"))
    barrel = top.add(Inertia("barrel"))
    tq = top.add(TorqueSource("torque", torque or sine_torque()))
    top.connect(hull.ports["flange"], joint.ports["flange_a"])
    top.connect(joint.ports["flange_b"], barrel.ports["flange"], tq.ports["flange"])
    return assemble(top), joint


def case(A_T, f_T, A_D, f_D, **kw):
    return {**BED, "torque.A_T": A_T, "torque.f_T": f_T, "hull.A_D": A_D, "hull.f_D": f_D, **kw}


def slip_closed_form(A, f, J, b, Tc, s, t0, th0, w0):
    """Slip with T = A sin(2 pi f t), still hull: J w' = T - s T_c - b w (s = +1 slip+,
    -1 slip-) from (th0, w0) at t0. Returns theta(t), omega(t)."""
    om, beta = 2 * math.pi * f, b / J
    D = beta**2 + om**2
    C1, C2, c = A / J * beta / D, -A / J * om / D, -s * Tc / b
    wp = lambda t: C1 * np.sin(om * t) + C2 * np.cos(om * t) + c
    Wp = lambda t: -C1 * np.cos(om * t) / om + C2 * np.sin(om * t) / om + c * t
    K = w0 - wp(t0)
    w = lambda t: wp(t) + K * np.exp(-beta * (t - t0))
    th = lambda t: th0 + Wp(t) - Wp(t0) + K * (1 - np.exp(-beta * (t - t0))) / beta
    return th, w


def first_root(fun, a, b, n=4000):
    """The first zero of fun on (a, b]: scan for the first sign change, then brentq."""
    ts = np.linspace(a, b, n)
    v = fun(ts)
    i = int(np.nonzero(np.sign(v[1:]) != np.sign(v[:-1]))[0][0])
    return brentq(fun, ts[i], ts[i + 1], xtol=1e-14)


# ---- structure -----------------------------------------------------------------------
def test_reduced_ode_of_the_test_bed_is_the_hand_derived_one():
    """slip+: J w' = T - b w - T_c - J alpha_h (2.16 with the relative coordinates);
    stick and stops: w' = 0; stick guards from T* = T - J alpha_h (2.17)-(2.19)."""
    s, _ = bed()
    assert s.alias, "connected ports must be alias-eliminated"
    assert {"barrel.flange.phi", "hull.flange.w"} <= set(s.alias)
    rng = np.random.default_rng(0)

    for _ in range(5):
        P = case(*rng.uniform(0.1, 2, 4), **{"joint.b": rng.uniform(0.1, 1),
                                              "joint.T_c": rng.uniform(0.1, 2),
                                              "barrel.J": rng.uniform(0.5, 3)})
        p = s.param_vector(P)
        t = rng.uniform(0, 10)
        x = np.array([rng.uniform(-0.1, 0.3), rng.uniform(-2, 2)])
        w = x[1]
        T = P["torque.A_T"] * math.sin(2 * math.pi * P["torque.f_T"] * t)
        om_h = 2 * math.pi * P["hull.f_D"]
        alpha_h = P["hull.A_D"] * om_h * math.cos(om_h * t)
        J, b, Tc = P["barrel.J"], P["joint.b"], P["joint.T_c"]
        rhs = lambda m: np.array(s.mode_model((m,)).rhs(t, x, p, [])).ravel()
        assert_allclose(rhs("slip+"), [w, (T - b * w - Tc - J * alpha_h) / J], rtol=1e-12)
        assert_allclose(rhs("slip-"), [w, (T - b * w + Tc - J * alpha_h) / J], rtol=1e-12)
        for m in ("stick", "stop+", "stop-"):
            assert rhs(m)[1] == 0.0
        Tstar = T - J * alpha_h
        g = np.array(s.mode_model(("stick",)).guards(t, x, p, [])).ravel()
        assert_allclose(g, [Tc - Tstar, Tc + Tstar], rtol=1e-12, atol=1e-14)
        # The barrel's absolute angle is the hull's plus the relative one.
        v = s.mode_model(("slip+",)).values(t, x, p, [])
        vn = dict(zip(s.value_names, np.array(v).ravel()))
        assert_allclose(vn["barrel.flange.phi"], vn["hull.theta"] + x[0], rtol=1e-12)


# ---- constant torque from rest ---------------------------------------------------------
T0 = 1.6


def _const_closed_form(T, Tc, b, J):
    w = lambda t: (T - Tc) / b * (1 - np.exp(-b * t / J))
    th = lambda t: (T - Tc) / b * (t - J / b * (1 - np.exp(-b * t / J)))
    return th, w


def test_constant_torque_from_rest_closed_form_and_stop_time():
    s, _ = bed(constant_torque, still)
    P = {**BED, "torque.T0": T0}
    r = HybridIntegrator(s, 1e-2, **TIGHT).run(3.0, params=P)
    th, w = _const_closed_form(T0, 1.0, 0.2, 1.0)
    t_hit = brentq(lambda t: th(t) - BED["joint.theta_max"], 1e-3, 10, xtol=1e-14)
    # T > T_c at t = 0: leaves stick at once (chained entry), then hits the upper stop.
    assert [(e.guard, e.mode_after) for e in r.events] == [
        ("joint.breakaway+", "joint=slip+"), ("joint.hit_upper", "joint=stop+")]
    assert r.events[0].t == 0.0
    assert abs(r.events[1].t - t_hit) < 1e-7
    before, after = r.t < t_hit, r.t > t_hit
    assert_allclose(r.state("joint.theta_r")[before], th(r.t[before]), atol=1e-9)
    assert_allclose(r.state("joint.omega_r")[before], w(r.t[before]), atol=1e-9)
    # Plastic impact: held exactly at the stop, at rest, while T pushes into it.
    assert np.all(r.state("joint.theta_r")[after] == BED["joint.theta_max"])
    assert np.all(r.state("joint.omega_r")[after] == 0.0)


def test_constant_torque_sensitivities_against_analytic_derivatives():
    """Implicit differentiation of theta(t_hit) = theta_max: dt_hit/dT_c etc., and of the
    cost C = int theta^2: dC/dT_c = -2/(T-T_c) int_0^t_hit theta^2 dt (the boundary terms
    cancel because theta is continuous at the stop); dC/dtheta_max = 2 theta_max (t_f -
    t_hit)."""
    s, joint = bed(constant_torque, still)
    th_sym = joint.vars["theta_r"].sym
    P = {**BED, "torque.T0": T0}
    tf = 3.0
    r = HybridIntegrator(s, 1e-2, quadratures={"C": th_sym**2}, **TIGHT).run(
        tf, params=P, sens=["joint.T_c", "torque.T0", "joint.theta_max"])
    Tc, b, J, thmax = 1.0, 0.2, 1.0, BED["joint.theta_max"]
    th, w = _const_closed_form(T0, Tc, b, J)
    t_hit = brentq(lambda t: th(t) - thmax, 1e-3, 10, xtol=1e-14)
    from scipy.integrate import quad
    I2 = quad(lambda t: th(t) ** 2, 0, t_hit, epsabs=1e-14, epsrel=1e-13)[0]
    assert_allclose(r.quad("C"), I2 + thmax**2 * (tf - t_hit), rtol=1e-8)
    dC = r.quad_sens("C")
    assert_allclose(dC, [-2 / (T0 - Tc) * I2, 2 / (T0 - Tc) * I2, 2 * thmax * (tf - t_hit)],
                    rtol=1e-6)
    # After the stop the state no longer depends on T_c, T0; theta = theta_max exactly.
    assert_allclose(r.sens[-1, :2, :], [[0, 0, 1], [0, 0, 0]], atol=1e-12)


# ---- hull-driven stick and slip --------------------------------------------------------
@pytest.mark.parametrize("A_T,f_T,A_D,f_D", [(0, 1, 0.4, 1 / 3), (1, 1, 0, 1)],
                         ids=["case9_hull_below_friction", "case1_torque_touches_friction"])
def test_below_friction_the_barrel_never_leaves_stick(A_T, f_T, A_D, f_D):
    """Case 9: the hull's inertial torque peaks at J A_D 2 pi f_D = 0.84 N m < T_c;
    case 1: the torque only touches T_c, and (2.19) needs it to exceed it."""
    s, _ = bed()
    r = HybridIntegrator(s, 1e-2).run(20.0, params=case(A_T, f_T, A_D, f_D))
    assert r.events == []
    assert np.all(r.state("joint.theta_r") == 0.0)
    assert np.all(r.state("joint.omega_r") == 0.0)
    om = 2 * math.pi * f_D
    # The barrel rides with the hull: theta_h = A_D / w (1 - cos w t).
    assert_allclose(r.value("barrel.flange.phi"), A_D / om * (1 - np.cos(om * r.t)),
                    atol=1e-12)


def test_hull_inertial_torque_just_above_friction_slips_at_the_2_17_time():
    """T* = -J alpha_h = -J A w sin(w t) crosses -T_c at t = asin(T_c / (J A w)) / w."""
    s, _ = bed(torque=lambda f: ca.SX(0), motion=rate_from_zero)
    f = 1 / 3
    om = 2 * math.pi * f
    A = 1.05 * BED["joint.T_c"] / (BED["barrel.J"] * om)
    r = HybridIntegrator(s, 1e-2, **TIGHT).run(1.5, params={**BED, "hull.A": A,
                                                            "hull.f": f})
    t_slip = math.asin(BED["joint.T_c"] / (BED["barrel.J"] * A * om)) / om
    assert r.events, "the barrel must slip"
    e = r.events[0]
    assert (e.guard, e.mode_after) == ("joint.breakaway-", "joint=slip-")
    assert abs(e.t - t_slip) < 1e-7
    stuck = r.t < t_slip
    assert np.all(r.state("joint.theta_r")[stuck] == 0.0)
    assert np.all(r.state("joint.theta_r")[r.t > t_slip + 0.05] < 0)


def test_chained_entry_rule_leaves_stick_at_t0():
    """Case 10: T*(0) = -J A_D 2 pi f_D = -1.26 N m is already beyond -T_c at t = 0; the
    guard makes no sign change, so only the entry check can fire it."""
    s, _ = bed()
    P = case(0, 1, 0.6, 1 / 3)
    r = HybridIntegrator(s, 1e-2, **TIGHT).run(1.0, params=P)
    e = r.events[0]
    assert e.t == 0.0
    assert (e.guard, e.mode_before, e.mode_after) == ("joint.breakaway-", "joint=stick",
                                                      "joint=slip-")
    # Early slip- from rest: J w' = -J alpha_h + T_c - b w, so w'(0) = -1.2566 + 1.
    om = 2 * math.pi / 3
    assert_allclose(r.value("der(joint.omega_r)")[0], -0.6 * om + 1.0, rtol=1e-12)
    assert r.state("joint.omega_r")[1] < 0


# ---- plastic impact and release -------------------------------------------------------
def test_plastic_impact_and_release_only_beyond_friction():
    """Case 13, T = 1.5 sin(2 pi t / 6): breakaway+ at T = T_c, slip+ to the upper stop
    (plastic), held there while T falls through 0 and down to -T_c, released into slip-
    exactly at T(t) = -T_c, then slip- to the lower stop."""
    s, _ = bed()
    A, f, Tc = 1.5, 1 / 6, 1.0
    P = case(A, f, 0, 1)
    r = HybridIntegrator(s, 1e-2, **TIGHT).run(6.5, params=P)
    om = 2 * math.pi * f
    t_b = math.asin(Tc / A) / om
    th, _ = slip_closed_form(A, f, 1.0, 0.2, Tc, +1, t_b, 0.0, 0.0)
    t_up = first_root(lambda t: th(t) - P["joint.theta_max"], t_b + 1e-3, 6)
    t_rel = (math.pi + math.asin(Tc / A)) / om          # T(t_rel) = -T_c, T falling
    th2, _ = slip_closed_form(A, f, 1.0, 0.2, Tc, -1, t_rel, P["joint.theta_max"], 0.0)
    t_lo = first_root(lambda t: th2(t) - P["joint.theta_min"], t_rel + 1e-3, t_rel + 6)
    got = [(e.guard, e.mode_after) for e in r.events]
    assert got == [("joint.breakaway+", "joint=slip+"), ("joint.hit_upper", "joint=stop+"),
                   ("joint.release", "joint=slip-"), ("joint.hit_lower", "joint=stop-")]
    assert_allclose([e.t for e in r.events], [t_b, t_up, t_rel, t_lo], rtol=0, atol=1e-7)
    held = (r.t > t_up) & (r.t < t_rel)
    assert np.all(r.state("joint.theta_r")[held] == P["joint.theta_max"])
    assert np.all(r.state("joint.omega_r")[held] == 0.0)
    # Torque pulling away but not beyond friction (t in (3, t_rel)) keeps it at the stop.
    assert np.any((r.t > 3.0 + 0.05) & held)
    lo = r.t > t_lo
    assert np.all(r.state("joint.theta_r")[lo] == P["joint.theta_min"])


def test_reversal_at_zero_rate_continues_in_the_other_slip_direction():
    """Slip+ from w0 = 1 under T = -1.6 N m: w reaches 0 while |T*| > T_c, so stuck is
    followed at the same instant by breakaway- (chained), with J w' = T - T_c - b w before
    and J w' = T + T_c - b w after."""
    s, _ = bed(constant_torque, still)
    T, Tc, b, J, w0 = -1.6, 1.0, 0.2, 1.0, 1.0
    P = {**BED, "torque.T0": T, "joint.theta_min": -1.0}
    r = HybridIntegrator(s, 1e-2, **TIGHT).run(2.0, params=P, mode=("slip+",),
                                               x0={"joint.omega_r": w0})
    winf = (T - Tc) / b
    t0 = J / b * math.log((w0 - winf) / (-winf))
    assert [(e.guard, e.mode_after, e.chained) for e in r.events] == [
        ("joint.stuck", "joint=stick", False), ("joint.breakaway-", "joint=slip-", True)]
    assert abs(r.events[0].t - t0) < 1e-7 and r.events[1].t == r.events[0].t
    winf2 = (T + Tc) / b
    late = r.t > t0
    assert_allclose(r.state("joint.omega_r")[late],
                    winf2 * (1 - np.exp(-b * (r.t[late] - t0) / J)), atol=1e-8)


# ---- sensitivities through mode changes vs central finite differences --------------------
def _fd_check(s, joint, P, tf, names, steps, x0=None, mode=None, min_events=3):
    th = joint.vars["theta_r"].sym
    quad = {"C": th**2}
    I = HybridIntegrator(s, 1e-2, quadratures=quad, **FD_TOL)
    r = I.run(tf, params=P, x0=x0, mode=mode, sens=names)
    seq = [(e.guard, e.mode_after) for e in r.events]
    assert len(seq) >= min_events
    ix = [I.x_names.index("joint.theta_r"), I.x_names.index("C")]
    for k, (n, h) in enumerate(zip(names, steps)):
        ends = []
        for sg in (+1, -1):
            PP, XX = dict(P), dict(x0 or {})
            if n.startswith("x0:"):
                XX[n[3:]] = XX.get(n[3:], 0.0) + sg * h
            else:
                PP[n] += sg * h
            rr = I.run(tf, params=PP, x0=XX, mode=mode)
            assert [(e.guard, e.mode_after) for e in rr.events] == seq, \
                f"event sequence changes when perturbing {n}"
            ends.append(rr.x[-1, ix])
        fd = (ends[0] - ends[1]) / (2 * h)
        an = r.sens[-1, ix, k]
        assert_allclose(an, fd, rtol=1e-4, atol=1e-7, err_msg=f"d(theta_r, C)/d {n}")
    return r, seq


def test_sensitivities_through_stops_against_finite_differences():
    """Case 13 for 8 s: breakaway+, hit_upper, release, hit_lower, release; ends in slip+.
    Through the stops: the reset theta := theta_max carries d/dtheta_max; the release
    time depends on T_c and A_T; the initial angle is forgotten at the first stop."""
    s, joint = bed()
    P = case(1.5, 1 / 6, 0, 1)
    names = ["joint.T_c", "torque.A_T", "joint.theta_max", "x0:joint.theta_r"]
    r, seq = _fd_check(s, joint, P, 8.0, names, [1e-4] * 4)
    assert [g for g, _ in seq] == ["joint.breakaway+", "joint.hit_upper", "joint.release",
                                   "joint.hit_lower", "joint.release"]
    assert abs(r.sens[-1, 0, names.index("joint.T_c")]) > 0.1


def test_sensitivities_through_stick_slip_stick_against_finite_differences():
    """Start slipping (w0 = 0.2) under T = 1.1 sin(2 pi t / 4): slip+ -> stick ->
    slip+ -> stick -> slip-, no stop reached."""
    s, joint = bed()
    P = case(1.1, 1 / 4, 0, 1)
    names = ["joint.T_c", "torque.A_T", "x0:joint.omega_r", "x0:joint.theta_r"]
    r, seq = _fd_check(s, joint, P, 3.0, names, [1e-4] * 4, x0={"joint.omega_r": 0.2},
                       mode=("slip+",))
    assert [m for _, m in seq] == ["joint=stick", "joint=slip+", "joint=stick", "joint=slip-"]
    assert abs(r.sens[-1, 0, names.index("x0:joint.omega_r")]) > 1e-3


def test_sensitivities_through_a_chained_reversal_against_finite_differences():
    """stuck and breakaway- at the same instant: the saltation uses the field of the
    final mode (slip-)."""
    s, joint = bed(constant_torque, still)
    P = {**BED, "torque.T0": -1.6, "joint.theta_min": -1.0}
    names = ["joint.T_c", "torque.T0", "x0:joint.omega_r"]
    _fd_check(s, joint, P, 2.0, names, [1e-4] * 3, x0={"joint.omega_r": 1.0},
              mode=("slip+",), min_events=2)


# ---- defects ------------------------------------------------------------------------------
def test_BUG_short_slip_after_a_mid_interval_breakaway_must_stick_again():
    """BUG 2 (core, hybrid.py _Run._probe): after breakaway+ in the middle of a grid
    interval, slip+ starts with the guard 'stuck' (g = omega_r) exactly at 0. If omega_r
    returns to 0 within 1/8 of the rest of the interval, _probe's 7 interior samples are
    all negative, it finds no positive point (ga = 0 is not > 0), returns None, and the
    crossing is lost: the barrel keeps 'slipping forward' with omega_r < 0, friction
    pushing it backwards (omega_r reaches -0.34 rad/s here). With T = A sin(2 pi t / 6)
    >= 0 on [0, 3] the barrel can never move backwards.
    Repro: case(1.00001, 1/6, 0, 1), dt = 0.2, 3 s. Fix: in _probe, when ga == 0 and
    gda > 0 (or generally when no positive sample is found), search a positive point
    geometrically towards ta (ta + (tb - ta) 2^-k) or take ta + a few event_tol as the
    positive side, and run Illinois from there."""
    s, _ = bed()
    A, f = 1.00001, 1 / 6
    r = HybridIntegrator(s, 0.2, **TIGHT).run(3.0, params=case(A, f, 0, 1))
    t_b = math.asin(1.0 / A) / (2 * math.pi * f)
    _, w = slip_closed_form(A, f, 1.0, 0.2, 1.0, +1, t_b, 0.0, 0.0)
    t_stick = first_root(w, t_b + 1e-4, t_b + 0.5)
    assert [e.guard for e in r.events] == ["joint.breakaway+", "joint.stuck"]
    assert abs(r.events[0].t - t_b) < 1e-7
    # omega_r peaks near 1e-8 rad/s, so the end of this slip is ill-conditioned (an
    # error of atol in omega_r moves it by ~1e-7 s): a looser check.
    assert abs(r.events[1].t - t_stick) < 1e-5
    assert r.state("joint.omega_r").min() >= 0.0
