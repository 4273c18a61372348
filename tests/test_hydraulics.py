"""Servo valve, cylinder and slider-crank: physics checks.

The fragments are tested standalone in small assembled systems whose other ends are
ideal sources (pressure, flow, motion, force), so each check reads the fragment's own
equations through the assembly, as the full axis will.
"""

import math

import casadi as ca
import numpy as np
import pytest
import scipy.integrate
import scipy.signal
from numpy.testing import assert_allclose

from barrel_ocp.components.crank import SliderCrank, check_geometry, crank_kinematics
from barrel_ocp.components.cylinder import Cylinder, hydraulic_stiffness
from barrel_ocp.components.mechanics import MotionSource
from barrel_ocp.components.valve import (ServoValve, orifice_flows, sgnsqrt, valve_gain,
                                         valve_tf)
from barrel_ocp.core import HYDRAULIC, SIGNAL, TRANSLATIONAL, Fragment, assemble
from barrel_ocp.core import time as T_SYM
from barrel_ocp.errors import InputError

DEG = math.pi / 180
# Valve, cylinder and crank parameters (SI).
VALVE = dict(K=21.8, T=0.0032, x_max=7.0e-3, va_op=6.5e-3, Cd=0.625, w=2 * 1.24e-3, rho=890.0,
             p_s=70e5, p_e=0.0, p_tr=1e4)
AREA = math.pi * (0.07**2 - 0.032**2) / 4
CYL = dict(A_a=AREA, A_b=AREA, L_s=0.2, dd=2e-3, beta=1.72e9, p_beta=35e5, alpha=0.0, n_poly=1.0,
           C_leak=0.0)
CRANK = dict(a=0.44, r=1.05, alpha_10=147 * DEG, y_c=0.6639)
KV = 0.625 * 2 * 1.24e-3 * math.sqrt(2 / 890.0)


# ------------------------------------------------------------------------- helpers


def source(name, connector, **fields):
    """A fragment with one port `port` whose fields are prescribed: a float, an SX in
    time, or a string (then a parameter of that name)."""
    f = Fragment(name)
    port = f.port("port", connector)
    for k, v in fields.items():
        f.equation(port.vars[k] - (f.parameter(v) if isinstance(v, str) else v), f"{name}.{k}")
    return f


def prefixed(prefix, values):
    return {f"{prefix}.{k}": v for k, v in values.items()}


def evaluate(system, params, states=None, t=0.0):
    """All values of the (single-mode) system as {name: float}."""
    mm = system.mode_model()
    v = mm.values(t, system.state_vector(states), system.param_vector(params),
                  np.zeros(len(system.input_names)))
    return dict(zip(system.value_names, np.asarray(v).ravel()))


def valve_rig(p_a, p_b, demand=0.0, **valve_params):
    """Valve between two pressure sources, with a constant demand."""
    top = Fragment("rig")
    valve = top.add(ServoValve("valve"))
    top.add(source("pa", HYDRAULIC, p="P"))
    top.add(source("pb", HYDRAULIC, p="P"))
    top.add(source("dem", SIGNAL, value="X"))
    top.connect(valve.ports["a"], top.children["pa"].ports["port"])
    top.connect(valve.ports["b"], top.children["pb"].ports["port"])
    top.connect(valve.ports["demand"], top.children["dem"].ports["port"])
    params = prefixed("valve", {**VALVE, **valve_params})
    params.update({"pa.P": p_a, "pb.P": p_b, "dem.X": demand})
    return assemble(top), params


def cylinder_rig(q_a, q_b, s, v, **cyl_params):
    """Cylinder fed by flow sources (q_a into a, q_b into b) with a prescribed rod motion;
    each argument is a float or an SX in time."""
    top = Fragment("rig")
    cyl = top.add(Cylinder("cyl"))
    # a source port's q is the flow into the source, so it is minus what it delivers
    top.add(source("qa", HYDRAULIC, q=-q_a))
    top.add(source("qb", HYDRAULIC, q=-q_b))
    top.add(source("motion", TRANSLATIONAL, s=s, v=v, a=ca.jacobian(ca.SX(v), T_SYM)))
    top.connect(cyl.ports["a"], top.children["qa"].ports["port"])
    top.connect(cyl.ports["b"], top.children["qb"].ports["port"])
    top.connect(cyl.ports["rod"], top.children["motion"].ports["port"])
    return assemble(top), prefixed("cyl", {**CYL, **cyl_params})


def ramp(theta0, omega):
    """Motion from theta0 at constant rate omega [rad, rad/s]."""
    return lambda frag: {"theta": theta0 + omega * T_SYM, "omega": omega + 0 * T_SYM,
                         "alpha": 0 * T_SYM}


def crank_rig(theta_h, omega_h, theta_b, omega_b, force=None):
    """Crank between a hull and a barrel moving at constant rates; on the rod either a
    force source acting like a cylinder that pushes with F = `force` (rod.f = -F), or
    (force None) a cylinder with blocked ports."""
    top = Fragment("rig")
    crank = top.add(SliderCrank("crank"))
    hull = top.add(MotionSource("hull", ramp(theta_h, omega_h)))
    barrel = top.add(MotionSource("barrel", ramp(theta_b, omega_b)))
    top.connect(crank.ports["hull"], hull.ports["flange"])
    top.connect(crank.ports["barrel"], barrel.ports["flange"])
    params = prefixed("crank", CRANK)
    if force is None:
        cyl = top.add(Cylinder("cyl"))
        top.add(source("qa", HYDRAULIC, q=0.0))
        top.add(source("qb", HYDRAULIC, q=0.0))
        top.connect(cyl.ports["a"], top.children["qa"].ports["port"])
        top.connect(cyl.ports["b"], top.children["qb"].ports["port"])
        top.connect(cyl.ports["rod"], crank.ports["rod"])
        params.update(prefixed("cyl", CYL))
    else:
        top.add(source("push", TRANSLATIONAL, f="F_neg"))
        top.connect(crank.ports["rod"], top.children["push"].ports["port"])
        params["push.F_neg"] = -force
    return assemble(top), params, crank


# ------------------------------------------------------------------------- regularised root


def test_sgnsqrt_within_one_percent_beyond_ten_p_tr():
    p_tr = 1e4
    dp = np.concatenate([-np.logspace(5, 9, 200), np.logspace(5, 9, 200)])
    exact = np.sign(dp) * np.sqrt(np.abs(dp))
    rel = np.abs(sgnsqrt(dp, p_tr) / exact - 1)
    assert rel.max() < 0.01
    assert sgnsqrt(10 * p_tr, p_tr) == pytest.approx(math.sqrt(10 * p_tr), rel=0.01)
    assert sgnsqrt(-10 * p_tr, p_tr) == pytest.approx(-math.sqrt(10 * p_tr), rel=0.01)


def test_sgnsqrt_is_c1_odd_and_increasing_through_zero():
    p_tr = 1e4
    x = ca.SX.sym("x")
    f = ca.Function("f", [x], [sgnsqrt(x, p_tr), ca.jacobian(sgnsqrt(x, p_tr), x)])
    value0, slope0 = (float(v) for v in f(0.0))
    assert value0 == 0.0
    assert slope0 == pytest.approx(1 / math.sqrt(p_tr), rel=1e-12)   # laminar: finite slope
    for eps in (1e-6, 1e-3, 1.0):
        vp, sp = (float(v) for v in f(eps))
        vm, sm = (float(v) for v in f(-eps))
        assert vp == pytest.approx(-vm, rel=1e-14)
        assert sp == pytest.approx(sm, rel=1e-14) and sp == pytest.approx(slope0, rel=1e-6)
    grid = np.linspace(-50 * p_tr, 50 * p_tr, 20001)
    values = sgnsqrt(grid, p_tr)
    assert np.all(np.diff(values) > 0)
    # the SX expression and the float evaluation agree
    assert float(f(3.3e5)[0]) == pytest.approx(sgnsqrt(3.3e5, p_tr), rel=1e-14)


# ------------------------------------------------------------------------- orifice flows


QUADRANTS = [  # (x3, p_a, p_b, p_e): every sign of x3 and of both pressure drops
    (3e-3, 30e5, 40e5, 0.0),     # x3 > 0: supply -> a, b -> tank (normal)
    (3e-3, 80e5, 40e5, 0.0),     # x3 > 0, p_a above supply: a backflows into supply
    (3e-3, 30e5, 1e5, 2e5),      # x3 > 0, p_b below tank: tank flows into b
    (3e-3, 80e5, 1e5, 2e5),      # x3 > 0, both reversed
    (-3e-3, 30e5, 40e5, 0.0),    # x3 < 0: a -> tank, supply -> b (normal)
    (-3e-3, 1e5, 40e5, 2e5),     # x3 < 0, p_a below tank: tank flows into a
    (-3e-3, 30e5, 80e5, 0.0),    # x3 < 0, p_b above supply: b backflows into supply
    (-3e-3, 1e5, 80e5, 2e5),     # x3 < 0, both reversed
]


def signed_root(dp):
    return math.copysign(math.sqrt(abs(dp)), dp)


@pytest.mark.parametrize("x3, p_a, p_b, p_e", QUADRANTS)
def test_orifice_flows_against_hand_formula(x3, p_a, p_b, p_e):
    p_s = VALVE["p_s"]
    if x3 >= 0:
        q_a, q_b = KV * x3 * signed_root(p_s - p_a), KV * x3 * signed_root(p_b - p_e)
    else:
        q_a, q_b = KV * x3 * signed_root(p_a - p_e), KV * x3 * signed_root(p_s - p_b)
    got = orifice_flows(x3, p_a, p_b, valve_gain(0.625, 2 * 1.24e-3, 890.0), p_s, p_e,
                        VALVE["va_op"], VALVE["p_tr"])
    # every |dp| here is >= 10 p_tr, where the regularisation is within 1 % (here < 0.3 %)
    assert_allclose(got, (q_a, q_b), rtol=3e-3)
    assert np.sign(got[0]) == np.sign(q_a) and np.sign(got[1]) == np.sign(q_b)


@pytest.mark.parametrize("x3, p_a, p_b, p_e", QUADRANTS)
def test_valve_fragment_ports_carry_the_orifice_flows(x3, p_a, p_b, p_e):
    system, params = valve_rig(p_a, p_b, p_e=p_e)
    v = evaluate(system, params, {"valve.x3": x3})
    q_a, q_b = orifice_flows(x3, p_a, p_b, KV, VALVE["p_s"], p_e, VALVE["va_op"], VALVE["p_tr"])
    assert v["valve.Q_a"] == pytest.approx(q_a, rel=1e-12)
    assert v["valve.Q_b"] == pytest.approx(q_b, rel=1e-12)
    assert v["valve.a.q"] == pytest.approx(-q_a, rel=1e-12)   # delivered into chamber a
    assert v["valve.b.q"] == pytest.approx(q_b, rel=1e-12)    # drawn from chamber b
    assert v["pa.port.q"] == pytest.approx(q_a, rel=1e-12)    # what the a side receives
    assert v["pb.port.q"] == pytest.approx(-q_b, rel=1e-12)


@pytest.mark.parametrize("p_a, p_b", [(30e5, 40e5), (80e5, 1e5), (0.0, 70e5), (35e5, 35e5)])
def test_flows_vanish_and_are_continuous_at_null(p_a, p_b):
    args = (KV, VALVE["p_s"], VALVE["p_e"], VALVE["va_op"], VALVE["p_tr"])
    assert orifice_flows(0.0, p_a, p_b, *args) == (0.0, 0.0)
    for eps in (1e-9, -1e-9):
        q_a, q_b = orifice_flows(eps, p_a, p_b, *args)
        assert abs(q_a) < KV * 1e-9 * 3e3 and abs(q_b) < KV * 1e-9 * 3e3
    # symbolic too: the SX expression is continuous through the branch switch
    x = ca.SX.sym("x")
    f = ca.Function("f", [x], list(orifice_flows(x, p_a, p_b, *args)))
    for xx in (0.0, 1e-12, -1e-12):
        assert abs(float(f(xx)[0])) < 1e-12 and abs(float(f(xx)[1])) < 1e-12


def test_spool_position_is_clipped_at_va_op_in_the_flows():
    args = (30e5, 40e5, KV, VALVE["p_s"], VALVE["p_e"], VALVE["va_op"], VALVE["p_tr"])
    va_op = VALVE["va_op"]
    for sign in (1, -1):
        at_limit = orifice_flows(sign * va_op, *args)
        assert orifice_flows(sign * 1e-2, *args) == pytest.approx(at_limit, rel=1e-15)
        below = orifice_flows(sign * 0.5 * va_op, *args)
        assert below == pytest.approx(tuple(0.5 * q for q in at_limit), rel=1e-12)
    system, params = valve_rig(30e5, 40e5)
    v = evaluate(system, params, {"valve.x3": 9e-3})
    assert v["valve.x3"] == 9e-3
    assert v["valve.Q_a"] == pytest.approx(orifice_flows(va_op, *args)[0], rel=1e-12)


# ------------------------------------------------------------------------- spool dynamics


def test_demand_is_clipped_at_x_max():
    for demand, expect in ((2e-3, 2e-3), (1e-2, 7e-3), (-1e-2, -7e-3)):
        system, params = valve_rig(30e5, 40e5, demand=demand)
        v = evaluate(system, params, {"valve.x3": 1e-3, "valve.v3": 0.05})
        assert v["valve.demand_clipped"] == pytest.approx(expect, rel=1e-15)
        K, T = VALVE["K"], VALVE["T"]
        assert v["der(valve.v3)"] == pytest.approx((K * (expect - 1e-3) - 0.05) / T, rel=1e-12)
        assert v["der(valve.x3)"] == pytest.approx(0.05, rel=1e-15)


def test_spool_step_response_matches_valve_tf():
    """The fragment's spool dynamics integrate to the step response of K/(T s^2 + s + K)."""
    step = 2e-3
    system, params = valve_rig(30e5, 40e5, demand=step)
    mm, p = system.mode_model(), system.param_vector(params)
    rhs = lambda t, x: np.asarray(mm.rhs(t, x, p, np.zeros(0))).ravel()
    t = np.linspace(0, 0.5, 501)
    sol = scipy.integrate.solve_ivp(rhs, (0, 0.5), system.state_vector(), t_eval=t,
                                    rtol=1e-10, atol=1e-14, method="LSODA")
    x3 = sol.y[system.state_names.index("valve.x3")]
    num, den = valve_tf(VALVE["K"], VALVE["T"])
    _, y = scipy.signal.step((num, den), T=t)
    assert_allclose(x3, step * y, atol=1e-7 * step)
    assert num[-1] / den[-1] == 1.0          # unit DC gain: x3 settles on the demand
    assert x3[-1] == pytest.approx(step, rel=1e-3)


# ------------------------------------------------------------------------- cylinder


def test_flow_matching_the_displacement_keeps_pressures_constant():
    y_dot = 0.05
    s = 0.08 + y_dot * T_SYM
    for A_b in (AREA, 0.6 * AREA):   # also with unequal areas
        system, params = cylinder_rig(AREA * y_dot, -A_b * y_dot, s, y_dot, A_b=A_b)
        v = evaluate(system, params, {"cyl.p_a": 40e5, "cyl.p_b": 30e5}, t=0.3)
        assert abs(v["der(cyl.p_a)"]) < 1e-6 and abs(v["der(cyl.p_b)"]) < 1e-6
        F = 40e5 * AREA - 30e5 * A_b
        assert v["cyl.F"] == pytest.approx(F, rel=1e-14)
        assert v["cyl.rod.f"] == pytest.approx(-F, rel=1e-14)   # pushes the rod with F
        assert v["cyl.p_L"] == pytest.approx(10e5, rel=1e-14)
        y = 0.08 + y_dot * 0.3
        assert v["cyl.V_a"] == pytest.approx(AREA * (y + 2e-3), rel=1e-14)
        assert v["cyl.V_b"] == pytest.approx(A_b * (0.2 - y + 2e-3), rel=1e-14)


def test_blocked_chambers_follow_the_compressibility_law():
    """Zero flow, slow piston displacement: p - p0 = -beta ln(V/V0) (exact integral of
    dp = -beta dV/V), so dp = -beta dV/V to first order."""
    y0, y_dot, t_end = 0.05, 1e-3, 1.0           # 1 mm in 1 s
    system, params = cylinder_rig(0.0, 0.0, y0 + y_dot * T_SYM, y_dot)
    mm, p = system.mode_model(), system.param_vector(params)
    x0 = system.state_vector({"cyl.p_a": 40e5, "cyl.p_b": 30e5})
    sol = scipy.integrate.solve_ivp(lambda t, x: np.asarray(mm.rhs(t, x, p, [])).ravel(),
                                    (0, t_end), x0, rtol=1e-11, atol=1e-3, method="LSODA")
    p_a, p_b = sol.y[:, -1]
    beta, dd, L_s = CYL["beta"], CYL["dd"], CYL["L_s"]
    Va0, Va1 = AREA * (y0 + dd), AREA * (y0 + y_dot * t_end + dd)
    Vb0, Vb1 = AREA * (L_s - y0 + dd), AREA * (L_s - y0 - y_dot * t_end + dd)
    assert p_a - 40e5 == pytest.approx(-beta * math.log(Va1 / Va0), rel=1e-7)
    assert p_b - 30e5 == pytest.approx(-beta * math.log(Vb1 / Vb0), rel=1e-7)
    # first order: within the relative size of the volume change
    assert p_a - 40e5 == pytest.approx(-beta * (Va1 - Va0) / Va0, rel=2 * (Va1 - Va0) / Va0)
    assert p_a < 40e5 and p_b > 30e5    # a expands (pressure falls), b is compressed


def test_leakage_moves_oil_from_a_to_b():
    C = 1e-12
    system, params = cylinder_rig(0.0, 0.0, 0.05, 0.0, C_leak=C)
    v = evaluate(system, params, {"cyl.p_a": 50e5, "cyl.p_b": 20e5})
    q_leak = C * 30e5
    beta = CYL["beta"]
    assert v["cyl.V_a"] * v["der(cyl.p_a)"] / beta == pytest.approx(-q_leak, rel=1e-12)
    assert v["cyl.V_b"] * v["der(cyl.p_b)"] / beta == pytest.approx(q_leak, rel=1e-12)


def test_blocked_cylinder_stiffness():
    """F' = A_a p_a' - A_b p_b' = -k_hyd y_p' from the fragment's equations."""
    y_dot = 0.02
    for A_b in (AREA, 0.7 * AREA):
        system, params = cylinder_rig(0.0, 0.0, 0.12 + y_dot * T_SYM, y_dot, A_b=A_b)
        v = evaluate(system, params, {"cyl.p_a": 30e5, "cyl.p_b": 45e5})
        dF = AREA * v["der(cyl.p_a)"] - A_b * v["der(cyl.p_b)"]
        k = hydraulic_stiffness(AREA, A_b, v["cyl.V_a"], v["cyl.V_b"], CYL["beta"])
        assert dF == pytest.approx(-k * y_dot, rel=1e-12)


# ------------------------------------------------------------------------- slider-crank


@pytest.mark.parametrize("theta_r_deg", [-10.0, -3.0, 0.0, 7.5, 20.0])
def test_crank_position_and_rate_against_geometry(theta_r_deg):
    theta_h, w_h, w_b = 0.03, 0.2, -0.5           # the hull moves too
    theta_r = theta_r_deg * DEG
    system, params, _ = crank_rig(theta_h, w_h, theta_h + theta_r, w_b, force=1e4)
    v = evaluate(system, params)
    y_p, arm = crank_kinematics(theta_r, **CRANK)
    # y_p from the triangle directly, (2.8)-(2.9) with the law of cosines
    a, r, al = CRANK["a"], CRANK["r"], CRANK["alpha_10"] - theta_r
    assert y_p == pytest.approx(math.hypot(r * math.cos(al) + a, r * math.sin(al)) - CRANK["y_c"],
                                rel=1e-13)
    assert v["crank.rod.s"] == pytest.approx(y_p, rel=1e-13)
    assert v["crank.y_p"] == pytest.approx(y_p, rel=1e-13)
    h = 1e-6
    y_plus, y_minus = (crank_kinematics(theta_r + d, **CRANK)[0] for d in (h, -h))
    dy = (y_plus - y_minus) / (2 * h)
    assert v["crank.arm"] == pytest.approx(dy, rel=1e-8)
    assert v["crank.rod.v"] == pytest.approx(dy * (w_b - w_h), rel=1e-8)
    assert v["crank.arm"] > 0     # positive elevation extends the actuator (spec 1)


@pytest.mark.parametrize("force", [2.5e5, -1.2e5])
def test_crank_power_balance_and_torque_sign(force):
    theta_h, w_h, w_b = -0.02, 0.15, 0.4
    system, params, _ = crank_rig(theta_h, w_h, theta_h + 5 * DEG, w_b, force=force)
    v = evaluate(system, params)
    assert v["crank.rod.f"] == pytest.approx(force, rel=1e-14)   # F, as seen by the crank
    power = (v["crank.rod.f"] * v["crank.rod.v"] + v["crank.hull.tau"] * v["crank.hull.w"]
             + v["crank.barrel.tau"] * v["crank.barrel.w"])
    assert abs(power) < 1e-9 * abs(force * v["crank.rod.v"])
    omega_r = w_b - w_h
    assert v["crank.torque"] * omega_r == pytest.approx(force * v["crank.rod.v"], rel=1e-12)
    # the barrel receives +F arm (its flange's torque into the barrel side), the hull -F arm
    assert v["barrel.flange.tau"] == pytest.approx(force * v["crank.arm"], rel=1e-12)
    assert v["hull.flange.tau"] == pytest.approx(-force * v["crank.arm"], rel=1e-12)
    assert np.sign(v["barrel.flange.tau"]) == np.sign(force)


def test_locked_valve_rotational_stiffness():
    """With blocked ports and zero net force, dT/dt = -k_hyd arm^2 omega_r, and with the
    spec values the 500 kg m^2 barrel rings at about 28 Hz at theta_r = 0 (spec 4)."""
    omega_r = 0.01
    system, params, crank = crank_rig(0.0, 0.0, 0.0, omega_r)
    mm = system.mode_model()
    torque = mm.closed(crank.outputs["torque"])
    x_sym = system.x
    dT = ca.jacobian(torque, T_SYM) + ca.mtimes(ca.jacobian(torque, x_sym), mm.exprs["xdot"])
    f = ca.Function("dT", [T_SYM, x_sym, system.p, system.u], [dT, torque])
    x0 = system.state_vector({"cyl.p_a": 35e5, "cyl.p_b": 35e5})      # A_a = A_b: F = 0
    p = system.param_vector(params)
    dT0, T0 = (float(z) for z in f(0.0, x0, p, np.zeros(0)))
    v = evaluate(system, params, {"cyl.p_a": 35e5, "cyl.p_b": 35e5})
    assert T0 == pytest.approx(0.0, abs=1e-6)
    k_hyd = hydraulic_stiffness(AREA, AREA, v["cyl.V_a"], v["cyl.V_b"], CYL["beta"])
    k_rot = k_hyd * v["crank.arm"] ** 2
    assert dT0 == pytest.approx(-k_rot * omega_r, rel=1e-10)
    f_hz = math.sqrt(k_rot / 500.0) / (2 * math.pi)
    assert 27.0 < f_hz < 29.0


def test_valve_cylinder_crank_chain_signs():
    """Opening the valve positively pressurises chamber a and drains b, so the force and
    the torque on a locked barrel rise (positive spool, positive elevation)."""
    top = Fragment("axis")
    valve, cyl, crank = (top.add(c) for c in (ServoValve("valve"), Cylinder("cyl"),
                                              SliderCrank("crank")))
    hull = top.add(MotionSource("hull", ramp(0.0, 0.0)))
    barrel = top.add(MotionSource("barrel", ramp(0.0, 0.0)))
    top.add(source("dem", SIGNAL, value=0.0))
    top.connect(valve.ports["a"], cyl.ports["a"])
    top.connect(valve.ports["b"], cyl.ports["b"])
    top.connect(valve.ports["demand"], top.children["dem"].ports["port"])
    top.connect(cyl.ports["rod"], crank.ports["rod"])
    top.connect(crank.ports["hull"], hull.ports["flange"])
    top.connect(crank.ports["barrel"], barrel.ports["flange"])
    system = assemble(top)
    params = {**prefixed("valve", VALVE), **prefixed("cyl", CYL), **prefixed("crank", CRANK)}
    v = evaluate(system, params, {"valve.x3": 1e-3, "cyl.p_a": 35e5, "cyl.p_b": 35e5})
    assert v["valve.Q_a"] > 0 and v["valve.Q_b"] > 0
    assert v["cyl.a.q"] == pytest.approx(v["valve.Q_a"], rel=1e-14)
    assert v["cyl.b.q"] == pytest.approx(-v["valve.Q_b"], rel=1e-14)
    assert v["der(cyl.p_a)"] > 0 and v["der(cyl.p_b)"] < 0
    dF = AREA * (v["der(cyl.p_a)"] - v["der(cyl.p_b)"])
    assert dF > 0 and v["barrel.flange.tau"] == pytest.approx(0.0, abs=1e-6)
    v = evaluate(system, params, {"valve.x3": 1e-3, "cyl.p_a": 40e5, "cyl.p_b": 30e5})
    assert v["crank.torque"] > 0 and v["barrel.flange.tau"] == pytest.approx(v["crank.torque"])


# ------------------------------------------------------------------------- geometry check


def test_spec_geometry_is_accepted_with_the_spec_numbers():
    y_min, y_max, arm_min, arm_max = check_geometry(**CRANK, L_s=0.2, theta_min=-10 * DEG,
                                                    theta_max=20 * DEG)
    # the spec's [3.6, 196.4] mm come from the centred y_c = 0.66387 m; the rounded
    # y_c = 0.6639 m gives [3.60, 196.35] mm
    assert y_min == pytest.approx(3.6e-3, abs=0.1e-3)
    assert y_max == pytest.approx(196.4e-3, abs=0.1e-3)
    assert arm_min == pytest.approx(0.27, abs=0.005) and arm_max == pytest.approx(0.43, abs=0.005)
    assert crank_kinematics(0.0, **CRANK)[1] == pytest.approx(0.349, abs=5e-4)
    # the extremes are exact: dense sampling never exceeds them
    th = np.linspace(-10 * DEG, 20 * DEG, 20001)
    yp, arm = crank_kinematics(th, **CRANK)
    assert yp.min() >= y_min - 1e-15 and yp.max() <= y_max + 1e-15
    assert arm.min() >= arm_min - 1e-15 and arm.max() <= arm_max + 1e-15
    assert yp.min() == pytest.approx(y_min, abs=1e-12)
    assert arm.max() == pytest.approx(arm_max, abs=1e-9)


def test_arm_extreme_inside_the_travel_is_found():
    """With alpha_1 passing acos(-a/r) the arm peaks at a inside the range, not at a stop."""
    alpha_peak = math.acos(-0.44 / 1.05)
    geometry = dict(a=0.44, r=1.05, alpha_10=alpha_peak, y_c=0.8)
    _, _, arm_min, arm_max = check_geometry(**geometry, L_s=0.4, theta_min=-10 * DEG,
                                            theta_max=20 * DEG)
    assert arm_max == pytest.approx(0.44, rel=1e-12)
    arm = crank_kinematics(np.linspace(-10 * DEG, 20 * DEG, 3001), **geometry)[1]
    assert arm.max() == pytest.approx(arm_max, rel=1e-6) and arm.min() == pytest.approx(arm_min)


def test_appendix3_y_c_is_refused_naming_y_c():
    with pytest.raises(InputError, match=r"crank\.y_c = 0\.7 m"):
        check_geometry(**{**CRANK, "y_c": 0.7}, L_s=0.2, theta_min=-10 * DEG, theta_max=20 * DEG)
    with pytest.raises(InputError, match=r"axis\.crank\.y_c"):
        check_geometry(**{**CRANK, "y_c": 0.6}, L_s=0.2, theta_min=-10 * DEG,
                       theta_max=20 * DEG, name_prefix="axis.crank")


@pytest.mark.parametrize("change, name", [
    ({"L_s": 0.15}, "L_s"),                       # travel longer than the stroke
    ({"alpha_10": 175 * DEG}, "alpha_10"),        # alpha_1 crosses 180 deg: dead centre
    ({"alpha_10": 5 * DEG}, "alpha_10"),          # alpha_1 crosses 0: stretched out
    ({"a": 1.05, "alpha_10": 175 * DEG, "y_c": 0.05}, "a"),   # a = r: y reaches 0
    ({"r": -1.0}, "r"),
    ({"theta_min": 30 * DEG}, "theta_min"),
])
def test_bad_geometry_is_refused_naming_the_parameter(change, name):
    args = {**CRANK, "L_s": 0.2, "theta_min": -10 * DEG, "theta_max": 20 * DEG, **change}
    with pytest.raises(InputError, match=rf"crank\.{name} ="):
        check_geometry(**args)
