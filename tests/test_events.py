"""Event location and the run interface of the hybrid integrator, against closed forms.

- A guard linear in t (a clock) has its root hit exactly by the first regula-falsi
  iterate: the event must be reported there, not at the end of the output interval.
- An inertia J driven by a constant torque T0 against Coulomb friction T_c into a stop
  at theta_max from rest: theta = a t^2 / 2 with a = (T0 - T_c) / J, so the impact is at
  t* = sqrt(2 theta_max / a), and dt*/dT0 = -t* / (2 (T0 - T_c)).
"""

import math

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose

from barrel_ocp.components.mechanics import Inertia, MotionSource, TorqueSource, TrunnionJoint
from barrel_ocp.core import ROTATIONAL, Fragment, HybridIntegrator, assemble, time
from barrel_ocp.errors import InputError, ModelError

TIGHT = dict(rtol=1e-12, atol=1e-14, event_tol=1e-14)


class Clock(Fragment):
    """No states: one guard `at - t`, a parameter."""

    def __init__(self, name="clock", at=0.25):
        super().__init__(name)
        a = self.parameter("at", "s", default=at)
        self.set_modes(("before", "after"), "before")
        self.guard("before", "tick", a - time, "after")


def clock_system():
    top = Fragment("top")
    top.add(Clock())
    return assemble(top)


def stop_bed():
    """Resting hull, trunnion joint, barrel inertia, constant torque T0."""
    top = Fragment("bed")
    still = lambda f: {"theta": ca.SX(0), "omega": ca.SX(0), "alpha": ca.SX(0)}
    hull = top.add(MotionSource("hull", still))
    joint = top.add(TrunnionJoint("joint"))
    barrel = top.add(Inertia("barrel"))
    torque = top.add(TorqueSource("torque", lambda f: f.parameter("T0", "N m", default=3.0)))
    top.connect(hull.ports["flange"], joint.ports["flange_a"])
    top.connect(joint.ports["flange_b"], barrel.ports["flange"], torque.ports["flange"])
    return assemble(top)


STOP = {"barrel.J": 2.0, "joint.b": 0.0, "joint.T_c": 1.0, "joint.theta_min": -1.0,
        "joint.theta_max": 0.5, "torque.T0": 3 + 1e-7}


def impact_time(p):
    return math.sqrt(2 * p["joint.theta_max"] * p["barrel.J"] / (p["torque.T0"] - p["joint.T_c"]))


@pytest.mark.parametrize("dt", [0.1, 0.03, 0.25 / 3])
def test_guard_linear_in_t_fires_at_its_root(dt):
    """The clock fires at 0.25 s whatever the grid (it did at 0.3 for dt 0.1, 0.27 for
    dt 0.03: the first iterate lands on g == 0.0 exactly)."""
    r = HybridIntegrator(clock_system(), dt).run(0.6)
    assert [e.guard for e in r.events] == ["clock.tick"]
    assert abs(r.events[0].t - 0.25) < 1e-9


@pytest.mark.parametrize("dt", [0.5, 0.25, 0.1, 1e-2, 1e-3])
def test_stop_impact_at_the_closed_form_time(dt):
    t_star = impact_time(STOP)                      # 0.999999975 s
    r = HybridIntegrator(stop_bed(), dt, rtol=1e-10, atol=1e-12).run(2.0, params=STOP)
    hits = [e for e in r.events if e.guard == "joint.hit_upper"]
    assert len(hits) == 1
    assert abs(hits[0].t - t_star) < 1e-9, (hits[0].t, t_star)


@pytest.mark.parametrize("integrator", ["cvodes", "rk4"])
def test_an_event_lies_one_to_two_event_tol_past_its_root(integrator):
    """Constant torque past friction: theta is quadratic in t (RK4 integrates it to
    rounding) and the stop's guard falls through zero at the closed-form t*. The event is
    placed in [t* + event_tol, t* + 2 event_tol], where the guard is already negative,
    whichever way location ends (Newton's estimate or the bracket's width)."""
    tol = 1e-9
    hi = HybridIntegrator(stop_bed(), 1e-3, rtol=1e-12, atol=1e-14, event_tol=tol,
                          integrator=integrator)
    r = hi.run(1.5, params=STOP)
    hit = [e for e in r.events if e.guard == "joint.hit_upper"]
    assert len(hit) == 1
    d = hit[0].t - impact_time(STOP)
    assert tol * (1 - 1e-3) <= d <= 2 * tol * (1 + 1e-3), d


def test_event_time_finite_differences_at_h_1e_7():
    """Event times are smooth in the parameters: central differences at h = 1e-7 agree
    with the closed-form derivative and with the event's own time sensitivity."""
    hi = HybridIntegrator(clock_system(), 0.1, **TIGHT)
    t = lambda a: hi.run(0.6, params={"clock.at": a}).events[0].t
    h = 1e-7
    assert_allclose((t(0.25 + h) - t(0.25 - h)) / (2 * h), 1.0, rtol=1e-6)
    ev = hi.run(0.6, params={"clock.at": 0.25}, sens=["clock.at"]).events[0]
    assert_allclose(ev.t_sens, [1.0], rtol=1e-12)

    bed = HybridIntegrator(stop_bed(), 0.1, **TIGHT)

    def hit(T0, sens=None):
        r = bed.run(2.0, params=dict(STOP, **{"torque.T0": T0}), sens=sens)
        return [e for e in r.events if e.guard == "joint.hit_upper"][0]

    T0 = STOP["torque.T0"]
    exact = -impact_time(STOP) / (2 * (T0 - STOP["joint.T_c"]))
    fd = (hit(T0 + h).t - hit(T0 - h).t) / (2 * h)
    assert_allclose(fd, exact, rtol=1e-4)
    assert_allclose(hit(T0, ["torque.T0"]).t_sens, [exact], rtol=1e-7)


def test_event_records_the_state_before_and_after_the_reset():
    r = HybridIntegrator(stop_bed(), 0.1, rtol=1e-10, atol=1e-12).run(2.0, params=STOP)
    ev = [e for e in r.events if e.guard == "joint.hit_upper"][0]
    s = r.system
    th, w = s.state_names.index("joint.theta_r"), s.state_names.index("joint.omega_r")
    a = (STOP["torque.T0"] - STOP["joint.T_c"]) / STOP["barrel.J"]
    assert_allclose(ev.x_before[w], a * impact_time(STOP), rtol=1e-8)   # impact rate
    assert_allclose(ev.x_before[th], STOP["joint.theta_max"], atol=1e-9)
    assert ev.x_after[w] == 0.0 and ev.x_after[th] == STOP["joint.theta_max"]   # plastic stop
    assert ev.t_sens is None                                            # no sensitivities


def test_run_takes_a_duration_that_is_not_a_multiple_of_dt():
    """A free inertia under constant net torque: omega = a t, theta = a t^2 / 2 at the
    last point t0 + duration, on a grid whose last interval is shorter."""
    p = dict(STOP, **{"joint.theta_max": 100.0})
    a = (p["torque.T0"] - p["joint.T_c"]) / p["barrel.J"]
    hi = HybridIntegrator(stop_bed(), 0.1, rtol=1e-10, atol=1e-12)
    for duration in (1.234, 0.05, 0.3 + 1e-12):
        r = hi.run(duration, params=p)
        assert_allclose(r.t[-1], duration if duration != 0.3 + 1e-12 else 0.3, rtol=0, atol=1e-11)
        assert np.all(np.diff(r.t) > 0) and np.all(np.diff(r.t) <= 0.1 + 1e-12)
        assert_allclose(r.state("joint.omega_r"), a * r.t, rtol=1e-8, atol=1e-12)
        assert_allclose(r.state("joint.theta_r"), a * r.t**2 / 2, rtol=1e-8, atol=1e-12)
    with pytest.raises(InputError, match="positive"):
        hi.run(0.0, params=p)
    with pytest.raises(InputError, match="positive"):
        hi.run(float("nan"), params=p)


def test_mode_errors_name_the_fragments_modes():
    hi = HybridIntegrator(stop_bed(), 0.1)
    with pytest.raises(InputError, match=r"joint: stick\|slip\+\|slip-\|stop\+\|stop-"):
        hi.run(0.2, params=STOP, mode="stick")               # a string, not a tuple
    with pytest.raises(InputError, match=r"'slipp' of fragment joint .*stick\|slip\+"):
        hi.run(0.2, params=STOP, mode=("slipp",))
    with pytest.raises(InputError, match="no hybrid fragment 'jnt'"):
        hi.run(0.2, params=STOP, mode={"jnt": "stick"})
    r = hi.run(0.2, params=STOP, mode={"joint": "stick"})   # the dict form works
    assert r.events[0].mode_before == "joint=stick"


def test_reset_of_another_fragments_state_is_refused():
    other = Fragment("other")
    x = other.state("x")
    f = Fragment("f")
    f.set_modes(("a", "b"), "a")
    with pytest.raises(ModelError, match=r"resets other\.x, which is not a state of this fragment"):
        f.guard("a", "g", 1 - time, "b", {x: 0})


class Body(Fragment):
    """A body that owns its states (angle, rate)."""

    def __init__(self, name):
        super().__init__(name)
        J = self.parameter("J", "kg m^2", default=1.0)
        phi, w = self.state("phi", "rad"), self.state("w", "rad/s")
        f = self.port("flange", ROTATIONAL)
        self.equation(self.der(phi) - w)
        self.equation(f.phi - phi)
        self.equation(f.w - w)
        self.equation(f.a - self.der(w))
        self.equation(J * self.der(w) - f.tau)


def test_over_constrained_connection_is_named():
    """Two bodies that each own the states of one motion, connected rigidly: two
    equations too many, and the message names the connection."""
    top = Fragment("top")
    a, b = top.add(Body("a")), top.add(Body("b"))
    top.connect(a.ports["flange"], b.ports["flange"])
    with pytest.raises(ModelError, match=r"too many equations.*over-constrained connection: "
                                         r"connect\(a\.flange, b\.flange\)"):
        assemble(top).mode_model()


class Pushed(Fragment):
    """J w' = T_off - k phi: a spring-held body with a torque offset T_off (default 0)."""

    def __init__(self, scale=None):
        super().__init__("body")
        J = self.parameter("J", default=2.0)
        k = self.parameter("k", default=8.0)
        T = self.parameter("T_off", default=0.0, scale=scale)
        phi, w = self.state("phi"), self.state("w")
        self.equation(self.der(phi) - w)
        self.equation(J * self.der(w) - (T - k * phi))


def pushed(scale=None):
    top = Fragment("top")
    top.add(Pushed(scale))
    return assemble(top)


def test_sensitivity_to_a_zero_parameter_is_its_closed_form_at_any_scale():
    """phi(t) = T_off (1 - cos(om t)) / k: d phi / d T_off = (1 - cos(om t)) / k at
    T_off = 0, whichever typical magnitude scales the column; a zero parameter without
    one is refused rather than scaled by 1."""
    om = math.sqrt(8.0 / 2.0)
    for scale, sens_scale in ((2.0, None), (None, {"body.T_off": 0.5})):
        hi = HybridIntegrator(pushed(scale), 0.05, rtol=1e-10, atol=1e-12)
        r = hi.run(3.0, sens=["body.T_off"], sens_scale=sens_scale)
        assert_allclose(r.sens[:, 0, 0], (1 - np.cos(om * r.t)) / 8.0, atol=1e-8)
    with pytest.raises(InputError, match=r"body\.T_off, which is 0 and has no typical magnitude"):
        HybridIntegrator(pushed(), 0.05).run(1.0, sens=["body.T_off"])
