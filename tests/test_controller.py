"""Sensors, references and the cascade controller: behaviour
checked on assembled systems, through exact linearisation (casadi jacobians of the
compiled right-hand side) and through simulation with the hybrid integrator."""

import math

import casadi as ca
import numpy as np
import pytest

from barrel_ocp.components.controller import (
    CONTROLLER_STATES, CascadeController, Reference, controller_initial_state,
    controller_operating_point, dither_initial_spool, gff_realisation,
)
from barrel_ocp.components.mechanics import MotionSource, sine_rate
from barrel_ocp.components.sensors import AngleSensor, Gyro, LoadPressure, gyro_initial_state
from barrel_ocp.core import (HYDRAULIC, SIGNAL, Fragment, HybridIntegrator,
                             assemble, time)
from barrel_ocp.errors import InputError, ModelError
from barrel_ocp.analysis.frequency import freqresp_ss, tf_eval

# Thesis Table 2 gains, (3.5) feed-forward, spec defaults (test data, not package defaults).
GFF_NUM = [0.08469, 18.92, 796.8, 36100.0]
GFF_DEN = [0.001388, 2.015, 781.0, 35360.0]
CTRL = dict(pos_kp=5.0, pos_ki=0.0, vel_kp=1.2, vel_ki=5.0, vel_kd=0.0, deriv_N=1000.0,
            k_vff=1.0, k_dff=1.0, k_s=7.73e-3, dither_amp=0.325e-3, dither_hz=140.0,
            lpfb_tau=0.0445, k_pf=0.0, k_fc=0.0, fc_lead=0.05, fc_rate=1e-5, fc_tau=0.005,
            **{f"gff_n{3 - i}": v for i, v in enumerate(GFF_NUM)},
            **{f"gff_d{3 - i}": v for i, v in enumerate(GFF_DEN)})
WN, ZETA = 2 * math.pi * 30, 0.707
CTRL_INPUTS = ("theta_ref", "rate_ref", "theta_meas", "omega_meas", "omega_hull", "p_load")


# ----------------------------------------------------------------------------- helpers


class Const(Fragment):
    """Signal source with value = parameter 'value'."""

    def __init__(self, name):
        super().__init__(name)
        v = self.parameter("value", bounds=(-np.inf, np.inf))
        self.equation(self.port("out", SIGNAL).value - v)


class Sink(Fragment):
    """Reads a signal (an input port, no equation)."""

    def __init__(self, name):
        super().__init__(name)
        self.port("inp", SIGNAL)


class PressureSource(Fragment):
    def __init__(self, name):
        super().__init__(name)
        P = self.parameter("P", "Pa")
        self.equation(self.port("port", HYDRAULIC).p - P)


class SpoolMM(Fragment):
    """Valve spool in mm, T x3'' + x3' = K (x_d - x3) (spec 3); demand arrives in m."""

    def __init__(self, name="spool"):
        super().__init__(name)
        K, T = self.parameter("K", "1/s"), self.parameter("T", "s")
        x3, v3 = self.state("x3", "mm"), self.state("v3", "mm/s")
        cmd = self.port("cmd", SIGNAL)
        self.equation(self.der(x3) - v3)
        self.equation(T * self.der(v3) + v3 - K * (1e3 * cmd.value - x3))


def constant_motion(frag):
    return {"theta": frag.parameter("phi0", "rad"), "omega": frag.parameter("w0", "rad/s"),
            "alpha": frag.parameter("a0", "rad/s^2")}


def controller_bench(with_spool=False):
    """Controller with every input a constant-parameter source."""
    top = Fragment("top")
    c = top.add(CascadeController("ctrl"))
    for n in CTRL_INPUTS:
        top.connect(top.add(Const(n)).ports["out"], c.ports[n])
    if with_spool:
        top.connect(c.ports["demand"], top.add(SpoolMM()).ports["cmd"])
    else:
        top.connect(c.ports["demand"], top.add(Sink("sink")).ports["inp"])
    return assemble(top)


def ctrl_params(sysm, **over):
    vals = {f"ctrl.{k}": v for k, v in CTRL.items()}
    vals.update({f"{n}.value": 0.0 for n in CTRL_INPUTS if f"{n}.value" in sysm.param_names})
    vals.update(over)
    return sysm.param_vector(vals)


def value_expr(sysm, name, mode=None):
    mm = sysm.mode_model(mode)
    return mm.exprs["values"][sysm.value_names.index(name)]


def linearise(sysm, inp, out, p):
    """Numeric (A, B, C, D) from the input parameter `inp` to the variable `out`."""
    mm = sysm.mode_model()
    xdot, y = mm.exprs["xdot"], value_expr(sysm, out)
    ps = sysm.p[sysm.param_names.index(inp)]
    f = ca.Function("lin", [time, sysm.x, sysm.p],
                    [ca.jacobian(xdot, sysm.x), ca.jacobian(xdot, ps),
                     ca.jacobian(y, sysm.x), ca.jacobian(y, ps)])
    x0 = np.zeros(len(sysm.state_names))
    return [np.array(m) for m in f(0.0, x0, p)]


def rhs_at(sysm, x, p, t=0.0):
    return np.array(sysm.mode_model().rhs(t, x, p, [])).ravel()


W_TEST = np.array([0.3, 3.0, 30.0, 188.0, 700.0, 3000.0])


# ----------------------------------------------------------------------------- gyro


def gyro_bench(motion):
    top = Fragment("top")
    src, g = top.add(MotionSource("hull", motion)), top.add(Gyro("gyro"))
    top.connect(src.ports["flange"], g.ports["flange"])
    top.connect(g.ports["out"], top.add(Sink("sink")).ports["inp"])
    return assemble(top)


def test_gyro_linearised_response_is_the_second_order_low_pass():
    s = gyro_bench(constant_motion)
    p = s.param_vector({"gyro.wn": WN, "gyro.zeta": ZETA, "hull.phi0": 0.0, "hull.w0": 0.0,
                        "hull.a0": 0.0})
    A, B, C, D = linearise(s, "hull.w0", "sink.inp.value", p)
    assert -(C @ np.linalg.solve(A, B) - D).item() == pytest.approx(1.0, rel=1e-12)  # DC gain
    H = freqresp_ss(A, B, C, D, W_TEST)[0, 0]
    assert np.allclose(H, tf_eval([WN**2], [1, 2 * ZETA * WN, WN**2], W_TEST), rtol=1e-10)
    Hn = freqresp_ss(A, B, C, D, [WN])[0, 0, 0]
    assert 20 * np.log10(abs(Hn)) == pytest.approx(-3.0, abs=0.02)
    assert np.degrees(np.angle(Hn)) == pytest.approx(-90.0, abs=1e-9)


def test_gyro_takes_no_torque_and_simulated_sine_at_wn_is_3db_down_and_90deg_late():
    s = gyro_bench(sine_rate())
    f = WN / (2 * math.pi)
    A_D = 0.01
    p = s.param_vector({"gyro.wn": WN, "gyro.zeta": ZETA, "hull.A_D": A_D, "hull.f_D": f})
    # ramp steady state at t = 0: rate 0, acceleration A_D wn
    x0 = s.state_vector(gyro_initial_state(0.0, A_D * WN, WN, ZETA, prefix="gyro"))
    res = HybridIntegrator(s, dt=1 / (f * 40)).run(0.5, x0=x0, params=p)
    assert np.max(np.abs(res.value("hull.flange.tau"))) == 0.0
    t, y = res.t, res.state("gyro.y")
    sel = t > 0.3                              # well after the transient (zeta wn = 133/s)
    M = np.column_stack([np.sin(WN * t[sel]), np.cos(WN * t[sel])])
    a, b = np.linalg.lstsq(M, y[sel], rcond=None)[0]
    gain, phase = math.hypot(a, b) / A_D, math.degrees(math.atan2(b, a))
    assert 20 * math.log10(gain) == pytest.approx(20 * math.log10(1 / (2 * ZETA)), abs=1e-4)
    assert phase == pytest.approx(-90.0, abs=0.01)


def test_gyro_initial_state_is_the_ramp_steady_state():
    s = gyro_bench(constant_motion)
    rate0, acc0 = 0.013, -0.4
    p = s.param_vector({"gyro.wn": WN, "gyro.zeta": ZETA, "hull.phi0": 0.0, "hull.w0": rate0,
                        "hull.a0": acc0})
    x0 = s.state_vector(gyro_initial_state(rate0, acc0, WN, ZETA, prefix="gyro"))
    xd = rhs_at(s, x0, p)
    assert xd[s.state_names.index("gyro.y")] == pytest.approx(acc0, rel=1e-12)
    assert xd[s.state_names.index("gyro.ydot")] == pytest.approx(0.0, abs=1e-9)
    assert gyro_initial_state(rate0, 0.0, WN, ZETA) == {"y": rate0, "ydot": 0.0}


# ----------------------------------------------------------------------------- other sensors


def test_angle_sensor_ideal_and_quantised():
    top = Fragment("top")
    src, a = top.add(MotionSource("hull", constant_motion)), top.add(AngleSensor("incl"))
    top.connect(src.ports["flange"], a.ports["flange"])
    top.connect(a.ports["out"], top.add(Sink("sink")).ports["inp"])
    s = assemble(top)
    mm = s.mode_model()
    read = lambda phi, q: float(np.array(mm.values(0.0, [], s.param_vector(
        {"incl.q": q, "hull.phi0": phi, "hull.w0": 0.0, "hull.a0": 0.0}), []))[
        s.value_names.index("sink.inp.value")].item())
    assert read(0.123456789, 0.0) == 0.123456789
    q = 2 * math.pi / 2**16
    for phi in (0.123456789, -0.0031, 0.3 * q, -0.7 * q):
        assert read(phi, q) == pytest.approx(q * math.floor(phi / q + 0.5), abs=1e-15)
    assert np.max(np.abs(np.array(mm.values(0.0, [], s.param_vector(
        {"incl.q": 0.0, "hull.phi0": 1.0, "hull.w0": 0.0, "hull.a0": 0.0}), []))[
        s.value_names.index("hull.flange.tau")])) == 0.0


def test_load_pressure_is_pa_minus_pb_and_draws_no_flow():
    top = Fragment("top")
    lp = top.add(LoadPressure("pl"))
    sa, sb = top.add(PressureSource("sa")), top.add(PressureSource("sb"))
    top.connect(sa.ports["port"], lp.ports["a"])
    top.connect(sb.ports["port"], lp.ports["b"])
    top.connect(lp.ports["out"], top.add(Sink("sink")).ports["inp"])
    s = assemble(top)
    v = np.array(s.mode_model().values(0.0, [], s.param_vector({"sa.P": 37.9e5, "sb.P": 32.1e5}),
                                       [])).ravel()
    get = lambda n: v[s.value_names.index(n)]
    assert get("sink.inp.value") == pytest.approx(5.8e5, rel=1e-12)
    assert get("pl.a.q") == 0.0 and get("pl.b.q") == 0.0


# ----------------------------------------------------------------------------- controller


def test_gff_realisation_matches_the_polynomial_ratio():
    s = controller_bench()
    p = ctrl_params(s)
    A, B, C, D = linearise(s, "omega_hull.value", "ctrl.gff", p)
    H = freqresp_ss(A, B, C, D, W_TEST)[0, 0]
    assert np.allclose(H, tf_eval(GFF_NUM, GFF_DEN, W_TEST), rtol=1e-9)
    g = [s.state_names.index(f"ctrl.gff_x{i}") for i in (1, 2, 3)]   # the rest integrates
    dc = D - C[:, g] @ np.linalg.solve(A[np.ix_(g, g)], B[g])
    assert dc.item() == pytest.approx(36100 / 35360, rel=1e-12)
    # the feed-forward enters the command with the minus sign and k_dff
    p2 = ctrl_params(s, **{"ctrl.k_dff": 0.7})
    A, B, C, D = linearise(s, "omega_hull.value", "ctrl.u_total", p2)
    H = freqresp_ss(A, B, C, D, W_TEST)[0, 0]
    assert np.allclose(H, -0.7 * tf_eval(GFF_NUM, GFF_DEN, W_TEST), rtol=1e-9)
    # and the pure helper is the same realisation
    Ah, Bh, Ch, Dh = gff_realisation(GFF_NUM, GFF_DEN)
    Hh = freqresp_ss(np.array(Ah, float), np.array(Bh, float), np.array(Ch, float), Dh, W_TEST)
    assert np.allclose(Hh[0, 0], tf_eval(GFF_NUM, GFF_DEN, W_TEST), rtol=1e-9)


def test_velocity_pid_derivative_is_filtered():
    s = controller_bench()
    Kd, N = 0.02, 1000.0
    p = ctrl_params(s, **{"ctrl.vel_kp": 0.0, "ctrl.vel_ki": 0.0, "ctrl.vel_kd": Kd,
                          "ctrl.deriv_N": N})
    A, B, C, D = linearise(s, "rate_ref.value", "ctrl.u", p)
    H = freqresp_ss(A, B, C, D, W_TEST)[0, 0]
    assert np.allclose(H, Kd * 1j * W_TEST / (1j * W_TEST / N + 1), rtol=1e-10)
    # D is the derivative of the barrel-rate error: from the barrel gyro with the minus sign
    A, B, C, D = linearise(s, "omega_meas.value", "ctrl.u", p)
    H = freqresp_ss(A, B, C, D, W_TEST)[0, 0]
    assert np.allclose(H, -Kd * 1j * W_TEST / (1j * W_TEST / N + 1), rtol=1e-10)


def test_cascade_transfer_functions():
    s = controller_bench()
    kp, ki, vkp, vki, vkd, N, ks = 5.0, 2.0, 1.2, 5.0, 0.01, 800.0, 7.73e-3
    p = ctrl_params(s, **{"ctrl.pos_kp": kp, "ctrl.pos_ki": ki, "ctrl.vel_kp": vkp,
                          "ctrl.vel_ki": vki, "ctrl.vel_kd": vkd, "ctrl.deriv_N": N,
                          "ctrl.k_vff": 0.8, "ctrl.k_pf": 1e-10, "ctrl.k_s": ks})
    jw = 1j * W_TEST
    pid = vkp + vki / jw + vkd * jw / (jw / N + 1)

    def H(inp, out):
        return freqresp_ss(*linearise(s, inp, out, p), W_TEST)[0, 0]

    assert np.allclose(H("theta_ref.value", "ctrl.omega_c"), kp + ki / jw, rtol=1e-10)
    assert np.allclose(H("theta_meas.value", "ctrl.omega_c"), -(kp + ki / jw), rtol=1e-10)
    assert np.allclose(H("rate_ref.value", "ctrl.omega_c"), 0.8, rtol=1e-12)
    assert np.allclose(H("theta_ref.value", "ctrl.x_d"), ks * (kp + ki / jw) * pid, rtol=1e-9)
    assert np.allclose(H("omega_meas.value", "sink.inp.value"), -ks * pid, rtol=1e-9)
    tau = CTRL["lpfb_tau"]
    assert np.allclose(H("p_load.value", "ctrl.x_d"), -1e-10 * tau * jw / (tau * jw + 1),
                       rtol=1e-9)


def test_dither_in_demand_and_k_s_scale():
    s = controller_bench()
    p = ctrl_params(s, **{"rate_ref.value": 0.1, "ctrl.pos_kp": 0.0})
    x0 = np.zeros(len(s.state_names))
    xd = value_expr(s, "sink.inp.value")
    f = ca.Function("xd", [time, s.x, s.p], [xd])
    for t in (0.0, 1e-3, 2.2e-3):
        expect = 7.73e-3 * 1.2 * 0.1 + 0.325e-3 * math.sin(2 * math.pi * 140 * t)
        assert float(f(t, x0, p)) == pytest.approx(expect, rel=1e-12)


class HullRamp(Fragment):
    """Hull gyro reading a (t - t_c): the hull rate passes zero at t_c."""

    def __init__(self, name):
        super().__init__(name)
        a, tc = self.parameter("a", "rad/s^2", bounds=(-np.inf, np.inf)), self.parameter("tc", "s")
        self.equation(self.port("out", SIGNAL).value - a * (time - tc))


@pytest.mark.parametrize("a", [0.01, -0.02])
def test_friction_feedforward_is_an_impulse_of_2_kfc_led_by_fc_lead(a):
    """The hull rate ramps through zero at t_c, so the relative rate a stabilised barrel
    needs (w_des = -a (t - t_c)) reverses there and the friction torque flips. The
    feed-forward is x_fc = k_fc d/dt [tanh(w_pred / fc_rate) filtered by 1/(fc_tau s + 1)]
    with w_pred = w_des + fc_lead w_des' = -a (t - (t_c - fc_lead)) (the filtered
    derivative is exact on a ramp): an impulse of integral -2 k_fc sign(a), symmetric
    about t_c - fc_lead before the lag, whose centroid the lag delays by exactly fc_tau."""
    top = Fragment("top")
    c = top.add(CascadeController("ctrl"))
    for n in CTRL_INPUTS:
        src = top.add(HullRamp(n) if n == "omega_hull" else Const(n))
        top.connect(src.ports["out"], c.ports[n])
    top.connect(c.ports["demand"], top.add(Sink("sink")).ports["inp"])
    s = assemble(top)
    kfc, lead, tau, width, tc = 4e-8, 0.05, 0.005, 1e-4, 0.3
    vals = {f"ctrl.{k}": v for k, v in CTRL.items()}
    vals.update({f"{n}.value": 0.0 for n in CTRL_INPUTS if n != "omega_hull"})
    vals.update({"omega_hull.a": a, "omega_hull.tc": tc, "ctrl.k_fc": kfc, "ctrl.fc_lead": lead,
                 "ctrl.fc_tau": tau, "ctrl.fc_rate": width})
    p = s.param_vector(vals)
    x0 = s.state_vector(controller_initial_state(
        {k.removeprefix("ctrl."): v for k, v in vals.items() if k.startswith("ctrl.")},
        -a * tc, 0.0, prefix="ctrl"))
    res = HybridIntegrator(s, dt=1e-4, rtol=1e-10, atol=1e-14).run(0.7, x0=x0, params=p)
    t, x = res.t, res.value("ctrl.x_fc")
    assert abs(x[0]) < 1e-9 * kfc / tau                 # no impulse from the start
    area = np.trapezoid(x, t)
    assert area == pytest.approx(-2 * kfc * np.sign(a), rel=1e-6)
    assert np.trapezoid(t * x, t) / area == pytest.approx(tc - lead + tau, abs=1e-6)
    # off: k_fc = 0 leaves nothing of it in the demand
    p0 = s.param_vector(dict(vals, **{"ctrl.k_fc": 0.0}))
    r0 = HybridIntegrator(s, dt=1e-3).run(0.7, x0=x0, params=p0)
    assert np.max(np.abs(r0.value("ctrl.x_fc"))) == 0.0


@pytest.mark.parametrize("pos_ki, balance", [(0.0, False), (3.0, True), (3.0, False)])
def test_initial_state_makes_controller_stationary(pos_ki, balance):
    s = controller_bench()
    w_h, pL = 0.013, 5.8e5
    over = {"ctrl.pos_ki": pos_ki, "ctrl.vel_kd": 0.02, "ctrl.k_pf": 1e-10, "ctrl.k_dff": 0.9,
            "omega_hull.value": w_h, "omega_meas.value": w_h, "p_load.value": pL}
    p = ctrl_params(s, **over)
    params = {**CTRL, "pos_ki": pos_ki, "vel_kd": 0.02, "k_pf": 1e-10, "k_dff": 0.9}
    x0d = controller_initial_state(params, w_h, pL, balance_position_integral=balance,
                                   prefix="ctrl")
    assert list(x0d) == [f"ctrl.{n}" for n in CONTROLLER_STATES]
    x0 = s.state_vector(x0d)
    xd = dict(zip(s.state_names, rhs_at(s, x0, p)))
    op = controller_operating_point(params, w_h, pL, balance_position_integral=balance)
    stationary = balance and pos_ki != 0
    for n in s.state_names:
        if n == "ctrl.I_vel" and not stationary:
            # Table 2 has pos_ki = 0: nothing can cancel the rate error e_omega = -omega_h
            assert xd[n] == pytest.approx(-w_h, rel=1e-12)
            assert op["der_I_vel"] == pytest.approx(-w_h, rel=1e-12)
        else:
            assert xd[n] == pytest.approx(0.0, abs=1e-12), n
    v = ca.Function("v", [time, s.x, s.p], [value_expr(s, "sink.inp.value"),
                                            value_expr(s, "ctrl.u_total")])
    x_d, u_tot = (float(a) for a in v(0.0, x0, p))
    assert x_d == pytest.approx(0.0, abs=1e-15) and u_tot == pytest.approx(0.0, abs=1e-13)
    assert op["x_d"] == pytest.approx(0.0, abs=1e-15)


def test_initial_state_is_symbolic_and_differentiable_in_the_gains():
    s = controller_bench()
    names = ["pos_ki", "vel_kp", "vel_ki", "k_dff", "gff_n0", "gff_d0", "k_vff"]
    sym = {n: ca.SX.sym(n) for n in names}
    params = {**CTRL, **sym}
    w_h, pL, r0 = 0.013, 5.8e5, 0.004
    x0d = controller_initial_state(params, w_h, pL, rate_ref0=r0, balance_position_integral=True,
                                   prefix="ctrl")
    x0 = ca.vertcat(*[x0d.get(n, 0.0) for n in s.state_names])
    # the rhs at x0(q), with the system's parameter vector depending on q
    q = ca.vertcat(*sym.values())
    pvec = ca.vertcat(*[sym[n[5:]] if n[5:] in sym and n.startswith("ctrl.") else
                        ctrl_params(s, **{"omega_hull.value": w_h, "omega_meas.value": w_h,
                                          "p_load.value": pL, "rate_ref.value": r0})[i]
                        for i, n in enumerate(s.param_names)])
    xd = s.mode_model().rhs(0.0, x0, pvec, ca.SX(0, 1))
    F = ca.Function("F", [q], [xd, ca.jacobian(x0, q)])
    rng = np.random.default_rng(1)
    base = np.array([3.0, 1.2, 5.0, 1.0, 36100.0, 35360.0, 1.0])
    for _ in range(3):
        qv = base * rng.uniform(0.5, 1.5, base.size)
        xdv, J = F(qv)
        assert np.max(np.abs(np.array(xdv))) < 1e-12
        # exact derivative of I_vel w.r.t. vel_ki against a central difference
        iv, jk = s.state_names.index("ctrl.I_vel"), names.index("vel_ki")
        f = lambda k: float(ca.Function("g", [q], [x0])(np.where(np.arange(base.size) == jk,
                                                                 k, qv))[iv])
        h = 1e-6 * qv[jk]
        fd = (f(qv[jk] + h) - f(qv[jk] - h)) / (2 * h)
        assert float(J[iv, jk]) == pytest.approx(fd, rel=1e-6)
    # vel_ki = 0 in the symbolic form: falls back to I_vel = 0, no NaN
    g = ca.Function("g", [q], [x0])
    assert np.all(np.isfinite(np.array(g(np.array([0.0, 1.2, 0.0, 1.0, 36100, 35360, 1.0])))))


def test_initial_state_helper_names_missing_parameters():
    with pytest.raises(InputError, match="vel_ki"):
        controller_initial_state({k: v for k, v in CTRL.items() if k != "vel_ki"}, 0.0, 0.0)


# ----------------------------------------------------------------------------- dither


def test_dither_periodic_start_has_no_transient():
    s = controller_bench(with_spool=True)
    K, T, amp_m, hz = 21.8, 0.0032, 0.325e-3, 140.0
    p = ctrl_params(s, **{"spool.K": K, "spool.T": T})
    x3_0, v3_0 = dither_initial_spool(K, T, amp_m * 1e3, hz)     # the spool works in mm
    n_per = 50
    hi = HybridIntegrator(s, dt=1 / (hz * n_per), rtol=1e-10, atol=1e-12)
    w = 2 * math.pi * hz
    H = K / (K - T * w**2 + 1j * w)
    amp_mm = amp_m * 1e3 * abs(H)

    def run(x0d):
        res = hi.run(28 / hz, x0=s.state_vector(x0d), params=p)     # 0.2 s, 28 cycles
        return res.state("spool.x3")

    x3 = run({"spool.x3": x3_0, "spool.v3": v3_0})
    cycles = x3[:-1].reshape(28, n_per)
    assert abs(cycles[0].mean()) < 1e-3 * amp_mm                 # no bias from the start
    assert abs(cycles[-5:].mean()) < 1e-3 * amp_mm
    t = np.arange(n_per) / (hz * n_per)
    exact = amp_m * 1e3 * np.imag(H * np.exp(1j * w * t))
    assert np.max(np.abs(cycles[0] - exact)) < 1e-4 * amp_mm        # amplitude and phase
    assert np.max(np.abs(cycles[-1] - exact)) < 1e-4 * amp_mm
    # a spool started from rest is biased for tens of milliseconds (slow pole ~ -24 1/s)
    x3_rest = run({})
    assert abs(x3_rest[:-1].reshape(28, n_per)[0].mean()) > 0.1 * amp_mm


def test_dither_initial_spool_symbolic_matches_float():
    K, T, a, f = (ca.SX.sym(n) for n in "KTaf")
    x3, v3 = dither_initial_spool(K, T, a, f)
    F = ca.Function("F", [K, T, a, f], [x3, v3])
    got = [float(v) for v in F(21.8, 0.003, 0.325, 140.0)]
    assert got == pytest.approx(list(dither_initial_spool(21.8, 0.003, 0.325, 140.0)), rel=1e-14)


# ----------------------------------------------------------------------------- references


def reference_signals(kind, params, t):
    top = Reference("ref", kind)
    s = assemble(top)
    f = ca.Function("r", [time, s.p], [value_expr(s, "theta.value"), value_expr(s, "rate.value")])
    p = s.param_vector(params)
    out = np.array([[float(v) for v in f(ti, p)] for ti in t])
    return out[:, 0], out[:, 1]


def test_reference_step_rate_is_the_derivative_of_theta():
    t = np.linspace(0.0, 1.0, 20001)
    th, rate = reference_signals("step", {"step_rad": 0.05, "step_time_s": 0.2,
                                          "step_rise_s": 0.05}, t)
    assert np.all(th[t <= 0.2] == 0.0) and np.all(th[t >= 0.25] == pytest.approx(0.05))
    err = np.abs(rate - np.gradient(th, t))
    corners = (np.abs(t - 0.2) < 1e-4) | (np.abs(t - 0.25) < 1e-4)
    assert err[~corners].max() < 1e-5          # central difference error h^2/6 theta'''
    assert err.max() < 2e-3                     # at the kinks of the rate: h theta''/4
    assert rate.max() == pytest.approx(1.5 * 0.05 / 0.05, rel=1e-6)   # 6 x(1-x) peaks at 1.5
    # C1: the rate is continuous (no jump larger than one grid step's worth of change)
    assert np.max(np.abs(np.diff(rate))) < 6 * 0.05 / 0.05**2 * (t[1] - t[0]) * 1.01


def test_reference_sat_sine_saturates_with_zero_rate():
    t = np.linspace(0.0, 2.0, 40001)
    A, f, sat = 0.1, 1.0, 0.08
    th, rate = reference_signals("sat_sine", {"amp_rad": A, "freq_hz": f, "sat_rad": sat}, t)
    assert th.max() == pytest.approx(sat) and th.min() == pytest.approx(-sat)
    raw = A * np.sin(2 * np.pi * f * t)
    flat = np.abs(raw) >= sat
    assert flat.any() and np.all(rate[flat] == 0.0) and np.allclose(np.abs(th[flat]), sat)
    free = np.abs(raw) < sat
    assert np.allclose(th[free], raw[free])
    inner = np.abs(raw) < 0.95 * sat                               # away from the corners
    assert np.allclose(rate[inner], np.gradient(th, t)[inner], atol=1e-5)


def test_reference_zero_and_unknown_kind():
    th, rate = reference_signals("zero", {}, [0.0, 1.0, 3.7])
    assert np.all(th == 0.0) and np.all(rate == 0.0)
    with pytest.raises(ModelError, match="sine"):
        Reference("ref", "sine")


def test_closed_chain_assembles_with_sensors():
    """Reference, controller, gyros, inclinometer and load-pressure sensor connect
    into one system (signal ports: outputs defined once, inputs only read)."""
    top = Fragment("top")
    hull = top.add(MotionSource("hull", constant_motion))
    ref, c = top.add(Reference("ref", "zero")), top.add(CascadeController("ctrl"))
    gb, gh, inc = top.add(Gyro("gyro_b")), top.add(Gyro("gyro_h")), top.add(AngleSensor("incl"))
    lp, sa, sb = top.add(LoadPressure("pl")), top.add(PressureSource("sa")), top.add(PressureSource("sb"))
    top.connect(hull.ports["flange"], gb.ports["flange"], gh.ports["flange"], inc.ports["flange"])
    top.connect(sa.ports["port"], lp.ports["a"])
    top.connect(sb.ports["port"], lp.ports["b"])
    for a, b in ((ref.ports["theta"], c.ports["theta_ref"]), (ref.ports["rate"], c.ports["rate_ref"]),
                 (inc.ports["out"], c.ports["theta_meas"]), (gb.ports["out"], c.ports["omega_meas"]),
                 (gh.ports["out"], c.ports["omega_hull"]), (lp.ports["out"], c.ports["p_load"])):
        top.connect(a, b)
    top.connect(c.ports["demand"], top.add(Sink("sink")).ports["inp"])
    s = assemble(top)
    w_h, pL = 0.01, 5.8e5
    vals = {f"ctrl.{k}": v for k, v in CTRL.items()}
    vals.update({"gyro_b.wn": WN, "gyro_b.zeta": ZETA, "gyro_h.wn": WN, "gyro_h.zeta": ZETA,
                 "incl.q": 0.0, "hull.phi0": 0.0, "hull.w0": w_h, "hull.a0": 0.0,
                 "sa.P": 37.9e5, "sb.P": 32.1e5})
    p = s.param_vector(vals)
    x0d = {**controller_initial_state(CTRL, w_h, pL, prefix="ctrl"),
           **gyro_initial_state(w_h, 0.0, WN, ZETA, prefix="gyro_b"),
           **gyro_initial_state(w_h, 0.0, WN, ZETA, prefix="gyro_h")}
    xd = dict(zip(s.state_names, rhs_at(s, s.state_vector(x0d), p)))
    assert xd.pop("ctrl.I_vel") == pytest.approx(-w_h)
    assert max(abs(v) for v in xd.values()) < 1e-9
