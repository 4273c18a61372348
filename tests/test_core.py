"""Tests of the modelling core (fragments, assembly, hybrid integrator) against closed-form
solutions and mathematical facts; nothing here compares the code with its own output.

Tests whose name starts with `test_BUG_` document defects of the core found while writing
these tests; they fail until the core is fixed (see each docstring for the reproduction
and the suggested fix).
"""

import math
import re

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose

from barrel_ocp.core import ROTATIONAL, Fragment, HybridIntegrator, assemble, time
from barrel_ocp.errors import ChatteringError, ModelError

TIGHT = dict(rtol=1e-10, atol=1e-12)


# ---- small fragments used only here ---------------------------------------------------
class Body(Fragment):
    """A rigid body with its own states (angle, rate): J phi'' = flange torque."""

    def __init__(self, name="body"):
        super().__init__(name)
        J = self.parameter("J", "kg m^2", default=2.0)
        phi = self.state("phi", "rad", start=0.0)
        w = self.state("w", "rad/s", start=0.0)
        f = self.port("flange", ROTATIONAL)
        self.equation(self.der(phi) - w, "kinematics")
        self.equation(f.phi - phi, "flange angle")
        self.equation(f.w - w, "flange rate")
        self.equation(f.a - self.der(w), "flange acceleration")
        self.equation(J * self.der(w) - f.tau, "Newton")


class Spring(Fragment):
    """A torsion spring to ground: it takes tau = k phi from what it is connected to."""

    def __init__(self, name="spring"):
        super().__init__(name)
        k = self.parameter("k", "N m/rad", default=8.0)
        f = self.port("flange", ROTATIONAL)
        self.equation(f.tau - k * f.phi, "Hooke")


def oscillator():
    top = Fragment("osc")
    body = top.add(Body("body"))
    spring = top.add(Spring("spring"))
    top.connect(body.ports["flange"], spring.ports["flange"])
    return assemble(top)


class Lag(Fragment):
    """tau y' = u - y, optionally with a mode switch when y crosses `level` (no reset)."""

    def __init__(self, name="lag", level=None):
        super().__init__(name)
        tau = self.parameter("tau", "s", default=0.3)
        y = self.state("y", start=0.0)
        u = self.input("u")
        self.equation(tau * self.der(y) - (u - y), "lag")
        if level is not None:
            self.set_modes(("below", "above"), "below")
            self.guard("below", "up", level - y, "above")
            self.guard("above", "down", y - level, "below")


def lag_system(level=None):
    top = Fragment("top")
    top.add(Lag("lag", level))
    return assemble(top)


def lag_exact(u, dt, tau, y0=0.0):
    """Exact solution on the grid for u[k] held on [t_k, t_k+1), and d y / d tau."""
    a = math.exp(-dt / tau)
    da = a * dt / tau**2
    y, dy = [y0], [0.0]
    for k in range(len(u) - 1):
        y.append(u[k] + (y[-1] - u[k]) * a)
        dy.append(dy[-1] * a + (y[-2] - u[k]) * da)
    return np.array(y), np.array(dy)


class Ball(Fragment):
    """Bouncing ball: h' = v, v' = -g; at h = 0 the velocity is reversed, v := -e v
    (and, if `reset_h`, h := 0). One mode 'fly', guard 'fly' -> 'fly'."""

    def __init__(self, name="ball", e=0.8, reset_h=False):
        super().__init__(name)
        h = self.state("h", "m", start=1.0)
        v = self.state("v", "m/s", start=0.0)
        ee = self.parameter("e", default=e)
        g = self.parameter("g", "m/s^2", default=9.81)
        self.equation(self.der(h) - v, "kinematics")
        self.equation(self.der(v) + g, "gravity")
        self.set_modes(("fly",), "fly")
        reset = {v: -ee * v}
        if reset_h:
            reset[h] = 0
        self.guard("fly", "bounce", h, "fly", reset)


def ball_system(e=0.8, reset_h=False):
    top = Fragment("world")
    top.add(Ball("ball", e, reset_h))
    return assemble(top)


def ball_bounce_times(n, h0=1.0, g=9.81, e=0.8):
    """Analytic impact times of the bouncing ball, and the Zeno (accumulation) time."""
    t1 = math.sqrt(2 * h0 / g)
    v1 = g * t1
    times = [t1]
    for k in range(1, n):
        times.append(times[-1] + 2 * e**k * v1 / g)
    zeno = t1 + 2 * e * v1 / g / (1 - e)
    return np.array(times), zeno


# ---- analytic checks without events ---------------------------------------------------
def test_linear_oscillator_against_closed_form():
    s = oscillator()
    J, k, phi0, w0 = 2.0, 8.0, 0.3, -0.7
    om = math.sqrt(k / J)
    r = HybridIntegrator(s, 0.05, **TIGHT).run(
        6.0, x0={"body.phi": phi0, "body.w": w0})
    t = r.t
    assert r.events == []
    assert_allclose(r.state("body.phi"), phi0 * np.cos(om * t) + w0 / om * np.sin(om * t),
                    atol=1e-8)
    assert_allclose(r.state("body.w"), -phi0 * om * np.sin(om * t) + w0 * np.cos(om * t),
                    atol=1e-8)
    # The spring torque, an eliminated/algebraic variable, is Hooke's law on the state.
    assert_allclose(r.value("spring.flange.tau"), k * r.state("body.phi"), atol=1e-12)
    # Energy is conserved.
    E = 0.5 * J * r.state("body.w") ** 2 + 0.5 * k * r.state("body.phi") ** 2
    assert_allclose(E, E[0], rtol=1e-7)


def test_linear_oscillator_sensitivities_against_analytic_derivatives():
    s = oscillator()
    J, k, phi0, w0 = 2.0, 8.0, 0.3, -0.7
    om = math.sqrt(k / J)
    r = HybridIntegrator(s, 0.05, **TIGHT).run(
        6.0, x0={"body.phi": phi0, "body.w": w0},
        sens=["spring.k", "body.J", "x0:body.phi", "x0:body.w"])
    t = r.t
    # phi = phi0 cos(om t) + w0/om sin(om t), om = sqrt(k/J)
    dphi_dom = -phi0 * t * np.sin(om * t) + w0 * (t * np.cos(om * t) / om
                                                   - np.sin(om * t) / om**2)
    dom_dk, dom_dJ = 1 / (2 * J * om), -k / (2 * J**2 * om)
    ip = s.state_names.index("body.phi")
    assert_allclose(r.sens[:, ip, 0], dphi_dom * dom_dk, atol=1e-7)
    assert_allclose(r.sens[:, ip, 1], dphi_dom * dom_dJ, atol=1e-7)
    assert_allclose(r.sens[:, ip, 2], np.cos(om * t), atol=1e-7)
    assert_allclose(r.sens[:, ip, 3], np.sin(om * t) / om, atol=1e-7)


def test_values_and_their_sensitivities_across_sampling_blocks():
    """Values are sampled in blocks of SAMPLE_BLOCK points (the last one padded): on a
    grid of two blocks and three points more, the spring torque is Hooke's law on the
    state at every point, and its sensitivity to k is phi + k dphi/dk (closed form)."""
    s = oscillator()
    J, k, phi0, w0 = 2.0, 8.0, 0.3, -0.7
    om = math.sqrt(k / J)
    hi = HybridIntegrator(s, 0.005, **TIGHT)
    n = 2 * hi.SAMPLE_BLOCK + 3
    r = hi.run((n - 1) * 0.005, x0={"body.phi": phi0, "body.w": w0}, sens=["spring.k"])
    t = r.t
    assert len(t) == n
    phi = phi0 * np.cos(om * t) + w0 / om * np.sin(om * t)
    dphi_dk = (-phi0 * t * np.sin(om * t) + w0 * (t * np.cos(om * t) / om
                                                 - np.sin(om * t) / om**2)) / (2 * J * om)
    tau = r.value("spring.flange.tau")
    assert_allclose(tau, k * r.state("body.phi"), atol=1e-12)
    assert_allclose(tau, k * phi, atol=1e-6)
    assert_allclose(r.value_sens("spring.flange.tau")[:, 0], phi + k * dphi_dk, atol=1e-6)
    assert_allclose(r.values(["body.phi", "spring.flange.tau"])[-3:, 1], tau[-3:], rtol=0)


def test_alias_elimination_happens_for_connected_ports():
    s = oscillator()
    # connect(body.flange, spring.flange): three potentials equal, flows sum to zero.
    assert s.alias, "no alias was eliminated"
    for n in ("phi", "w", "a"):
        assert any(a.endswith(f"flange.{n}") for a in s.alias)
    assert {"body.flange.tau", "spring.flange.tau"} & set(s.alias)
    # Two states, so after elimination the ODE has exactly two unknown derivatives plus
    # the algebraics that are left; the reduced right-hand side is J phi'' = -k phi.
    mm = s.mode_model()
    x = np.array([0.4, -1.1])
    p = s.param_vector({"body.J": 2.0, "spring.k": 8.0})
    assert_allclose(np.array(mm.rhs(0.0, x, p, [])).ravel(), [-1.1, -8.0 * 0.4 / 2.0])


def test_input_sample_k_applies_on_t_k_to_t_k_plus_1():
    """chunk=1 (one CVODES call per grid interval) sidesteps BUG 4 below."""
    s = lag_system()
    tau, dt, n = 0.3, 0.1, 40
    rng = np.random.default_rng(3)
    u = rng.uniform(-1, 1, n + 1)
    r = HybridIntegrator(s, dt, chunk=1, **TIGHT).run(n * dt, u=u, params={"lag.tau": tau},
                                                      sens=["lag.tau"])
    y, dy = lag_exact(u, dt, tau)
    assert_allclose(r.state("lag.y"), y, atol=1e-9)
    assert_allclose(r.sens[:, 0, 0], dy, atol=1e-8)
    # Sanity of the test itself: holding sample k on [t_k-1, t_k) is clearly different.
    y_shift, _ = lag_exact(np.r_[u[1:], u[-1]], dt, tau)
    assert np.abs(y_shift - r.state("lag.y")).max() > 1e-2


@pytest.mark.parametrize("chunk", [7, 200])
def test_BUG_input_time_series_with_chunked_cvodes(chunk):
    """BUG 4 (core, hybrid.py _ModeFns.chunk): with the default chunk (> 1) any input
    that changes between samples makes CVODES fail ("CV_ERR_FAILURE ... error test failed
    repeatedly" at the first sample where u jumps), so no model with an input series
    can be simulated with the default settings. CasADi 3.8.2's CVODES integrator with an
    output grid does not restart at the piecewise-constant control changes (CasADi issue
    #3189, "CVodes multi-point failure"; idas handles the same call). Fix: for systems
    with inputs, cut each chunk at the next sample where u changes (M = length of the run
    of equal samples), or integrate interval by interval, or build the chunk integrator
    with idas."""
    s = lag_system()
    tau, dt, n = 0.3, 0.1, 40
    u = np.random.default_rng(3).uniform(-1, 1, n + 1)
    r = HybridIntegrator(s, dt, chunk=chunk, **TIGHT).run(n * dt, u=u,
                                                          params={"lag.tau": tau})
    assert_allclose(r.state("lag.y"), lag_exact(u, dt, tau)[0], atol=1e-9)


def test_input_held_through_a_mid_interval_event():
    """Mode switches at y = level (no reset, same ODE) must not disturb the exact solution;
    each switch is at the analytic crossing time, and sensitivities are continuous."""
    level, tau, dt, n = 0.2, 0.3, 0.1, 40
    s = lag_system(level)
    rng = np.random.default_rng(7)
    u = rng.uniform(-1, 1, n + 1)
    r = HybridIntegrator(s, dt, chunk=1, **TIGHT).run(n * dt, u=u, params={"lag.tau": tau},
                                                      sens=["lag.tau"])
    y, dy = lag_exact(u, dt, tau)
    assert_allclose(r.state("lag.y"), y, atol=1e-9)
    assert_allclose(r.sens[:, 0, 0], dy, atol=1e-8)
    crossings = []
    for k in range(n):
        if (y[k] - level) * (y[k + 1] - level) < 0:
            crossings.append(k * dt + tau * math.log((y[k] - u[k]) / (level - u[k])))
    assert len(crossings) >= 4
    assert_allclose([e.t for e in r.events], crossings, atol=1e-8)
    assert [e.guard for e in r.events] == ["lag.up", "lag.down"] * (len(crossings) // 2) \
        + ["lag.up"] * (len(crossings) % 2)


def test_BUG_guard_violated_by_an_input_step_fires():
    """BUG 3 (core, hybrid.py): a guard that becomes negative because an input sample jumps
    at a grid point never fires. g = 0.5 - u with u stepping 0 -> 1 at t = 0.4 must switch
    the mode at t = 0.4 (sample 4 applies on [0.4, 0.5)); the integrator never switches.
    Cause: _scan evaluates g at grid point k+i with u[k+i] but _candidates only looks for
    a sign change g(t_k) >= 0 > g(t_k+1); on the retry the interval end is evaluated with
    u[k] (g >= 0), and from then on g < 0 at the interval start, which is never a
    candidate. Fix: at every grid point where u changes, run the entry check
    (enter_with_sens(t_k, x, S, None, u[k], None, None)) before integrating interval k,
    i.e. treat an input jump like a mode entry."""
    f = Fragment("top")
    sw = f.add(Fragment("sw"))
    x = sw.state("x", start=0.0)
    u = sw.input("u")
    sw.equation(sw.der(x) - 1.0)
    sw.set_modes(("off", "on"), "off")
    sw.guard("off", "trip", 0.5 - u, "on")
    s = assemble(f)
    uu = np.zeros(11)
    uu[4:] = 1.0
    r = HybridIntegrator(s, 0.1, chunk=1).run(1.0, u=uu)
    assert [e.guard for e in r.events] == ["sw.trip"]
    assert_allclose(r.events[0].t, 0.4, atol=1e-12)


# ---- assembly errors --------------------------------------------------------------------
def test_dangling_port_is_reported_with_its_path():
    top = Fragment("top")
    top.add(Body("body"))
    with pytest.raises(ModelError, match=r"dangling.*body\.flange"):
        assemble(top).mode_model()


def test_unknown_variable_in_an_equation_is_named():
    top = Fragment("top")
    x = top.state("x")
    ghost = ca.SX.sym("ghost_var")
    top.equation(top.der(x) - ghost * x)
    with pytest.raises(ModelError, match="ghost_var"):
        assemble(top).mode_model()


def test_too_many_equations_is_reported_with_the_unknowns():
    top = Fragment("top")
    x = top.state("x")
    top.equation(top.der(x) + x)
    top.equation(top.der(x) - 2 * x)
    with pytest.raises(ModelError, match=r"too many equations.*unknowns: der\(x\)"):
        assemble(top).mode_model()


def test_too_few_equations_is_reported_with_the_unknowns():
    top = Fragment("top")
    x = top.state("x")
    y = top.algebraic("y")
    top.equation(top.der(x) - 2 * y)
    with pytest.raises(ModelError, match=r"too few equations.*unknowns:") as ei:
        assemble(top).mode_model()
    assert "der(x)" in str(ei.value) and "y" in str(ei.value)


def test_nonlinear_algebraic_loop_names_both_variables():
    top = Fragment("top")
    x = top.state("x")
    y = top.algebraic("y")
    z = top.algebraic("z")
    top.equation(top.der(x) - 2 * y)
    top.equation(y**3 + z - ca.sin(time))   # y^3 + 2 y = sin t: nonlinear in a loop
    top.equation(z - 2 * y)
    with pytest.raises(ModelError, match="nonlinear algebraic loop") as ei:
        assemble(top).mode_model()
    msg = str(ei.value)
    assert re.search(r"\by\b", msg) and re.search(r"\bz\b", msg)


def test_structurally_singular_system_is_reported():
    top = Fragment("top")
    x = top.state("x")
    y = top.algebraic("y")
    top.algebraic("z")
    top.equation(top.der(x) + x - y)
    top.equation(y - 3 * x)
    top.equation(2 * y - 6 * x + top.der(x))    # as many equations as unknowns, but z
    with pytest.raises(ModelError, match=r"structurally singular.*\bz\b"):  # appears in none
        assemble(top).mode_model()


def test_linear_algebraic_loop_is_solved():
    """A linear loop of two algebraics is not an error: y + z = t, y - 2 z = 0."""
    top = Fragment("top")
    x = top.state("x")
    y = top.algebraic("y")
    z = top.algebraic("z")
    top.equation(top.der(x) - y)
    top.equation(y + 3 * z - time)
    top.equation(y - 2 * z)
    s = assemble(top)
    r = HybridIntegrator(s, 0.1, **TIGHT).run(1.0)
    # y = 2 t / 5, x = t^2 / 5
    assert_allclose(r.state("x"), r.t**2 / 5, atol=1e-10)
    assert_allclose(r.value("z"), r.t / 5, atol=1e-12)



@pytest.mark.parametrize("seed", range(4))
def test_blt_solves_shuffled_block_triangular_systems_in_dependency_order(seed):
    """A linear system of chained blocks (single equations and loops of 2-3, each block
    using unknowns of earlier ones), equations and unknowns shuffled: the sorted solution
    is free of unknowns (so every block was solved after the blocks it needs) and equals
    numpy's dense solve."""
    from barrel_ocp.core.assembly import solve_blt
    rng = np.random.default_rng(seed)
    sizes = rng.integers(1, 4, 12)
    n = int(sizes.sum())
    A = np.zeros((n, n))
    k = 0
    for m in sizes:
        A[k:k + m, k:k + m] = rng.standard_normal((m, m)) + 3 * np.eye(m)   # the loop
        A[k:k + m, :k] = rng.standard_normal((m, k)) * (rng.random((m, k)) < 0.3)
        k += m
    b = rng.standard_normal(n)
    rows, cols = rng.permutation(n), rng.permutation(n)
    z = [ca.SX.sym(f"z{j}") for j in range(n)]
    eqs = [(sum(A[i, j] * z[j] for j in range(n) if A[i, j]) - b[i], f"eq{i}") for i in rows]
    names = [f"z{j}" for j in cols]
    sol = solve_blt(eqs, names, [z[j] for j in cols], {})
    got = np.array([float(ca.evalf(sol[f"z{j}"])) for j in range(n)])   # raises if symbolic
    assert_allclose(got, np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)


def test_blt_of_a_chain_longer_than_the_recursion_limit():
    """z_0 = 1, z_i = z_(i-1) + 1: z_(N-1) = N, with N above Python's recursion limit and
    the limit left as it was (the sorting does not recurse)."""
    from barrel_ocp.core.assembly import solve_blt
    import sys
    limit = sys.getrecursionlimit()
    N = limit + 200
    z = [ca.SX.sym(f"z{i}") for i in range(N)]
    eqs = [(z[0] - 1, "e0")] + [(z[i] - z[i - 1] - 1, f"e{i}") for i in range(1, N)]
    sol = solve_blt(eqs[::-1], [f"z{i}" for i in range(N)], z, {})
    assert float(ca.evalf(sol[f"z{N - 1}"])) == N
    assert sys.getrecursionlimit() == limit

# ---- chattering ------------------------------------------------------------------------
def test_mode_logic_without_consistent_mode_raises_chattering():
    top = Fragment("top")
    f = top.add(Fragment("flip"))
    x = f.state("x", start=0.0)
    f.equation(f.der(x) - 1.0)
    f.set_modes(("A", "B"), "A")
    f.guard("A", "to_B", x - 1.0, "B")      # already violated at x = 0
    f.guard("B", "to_A", -1.0 - x, "A")     # already violated at x = 0
    s = assemble(top)
    with pytest.raises(ChatteringError, match=r"t = 0\.0+ s"):
        HybridIntegrator(s, 0.1).run(1.0)


@pytest.mark.parametrize("reset_h", [False, True], ids=["reset_v", "reset_v_and_h"])
def test_bouncing_ball_impact_times(reset_h):
    """Before the accumulation point every impact is at the analytic time.
    reset_v FAILS by BUG 1: `locate` places the post-event state event_tol past the root,
    so h = -v * (1..2) event_tol < 0 after the reset; the entry check's noise level
    (gtol = atol |g_x| nominal = 1e-12 here) is smaller than that, so the same guard is
    'violated' again and the run stops with a ChatteringError ("no consistent mode") at
    the first impact, t = 0.4515 s. (With atol = 1e-9 the first impacts pass by luck.)
    Fix: give the entry check (and _candidates' 'starts at zero' test) a slack of the
    overshoot, about 2 event_tol |g'| with g' the guard's rate before the reset, for a
    guard that rises after the reset; or report the post-event state at the root."""
    times, zeno = ball_bounce_times(12)
    s = ball_system(0.8, reset_h)
    r = HybridIntegrator(s, 1e-2, **TIGHT).run(3.0)
    expected = times[times < 3.0]
    assert [e.guard for e in r.events] == ["ball.bounce"] * len(expected)
    assert_allclose([e.t for e in r.events], expected, atol=1e-7)
    assert r.state("ball.h").min() > -1e-9


@pytest.mark.parametrize("reset_h", [False, True], ids=["reset_v", "reset_v_and_h"])
def test_zeno_ball_raises_chattering_near_the_accumulation_time(reset_h):
    """e = 0.8: infinitely many impacts before t_zeno = t1 (1 + 2 e / (1 - e)) = 4.0637 s;
    the chattering detector must stop the run there, naming the time.
    reset_v fails by BUG 1 (stops at the first impact, t = 0.45 s). reset_v_and_h fails
    by BUG 2: once the ball's flight after an impact is shorter than 1/8 of the rest of
    the grid interval, the crossing is missed (see test_mechanics' BUG 2 test), the ball
    falls through the floor (h = -18 m at t = 6 s) and no error is raised at all."""
    _, zeno = ball_bounce_times(1)
    s = ball_system(0.8, reset_h)
    with pytest.raises(ChatteringError) as ei:
        HybridIntegrator(s, 1e-2, **TIGHT).run(6.0)
    stamps = [float(v) for v in re.findall(r"(\d+\.\d+) s", str(ei.value))]
    assert stamps, f"the message names no time: {ei.value}"
    assert abs(max(stamps) - zeno) < 5e-3, (max(stamps), zeno, str(ei.value))


def test_buffered_evaluation_matches_the_function_call():
    """The integrator's FunctionBuffer path gives what the plain call gives, matrix layout
    (column-major) and all, for integrators with inputs on an output grid; missing
    arguments are zero, and a solver failure still raises."""
    from barrel_ocp.core.hybrid import _Buffered

    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("p", 3)
    ode = ca.vertcat(x[1], -p[0] * x[0] - p[1] * x[1] + p[2] * u)
    F = ca.integrator("F", "idas", {"x": x, "u": u, "p": p, "ode": ode}, 0.0,
                      [0.1 * (k + 1) for k in range(7)])
    kw = {"x0": np.array([1.0, -0.5]), "p": np.array([4.0, 0.3, 2.0]),
          "u": np.linspace(-1, 1, 7)[None, :]}
    b = _Buffered(F)
    assert _Buffered.applies(F)
    got, ref = b(**kw), {k: np.array(v) for k, v in F(**kw).items()}
    assert got["xf"].shape == (2, 7)
    assert_allclose(got["xf"], ref["xf"], rtol=0, atol=1e-14)
    with pytest.raises(TypeError, match="x_0"):
        b(x_0=kw["x0"])                         # a misspelt input is not silently zero
    got0 = b(x0=kw["x0"], p=kw["p"])            # u missing: zero input
    assert_allclose(got0["xf"], np.array(F(x0=kw["x0"], p=kw["p"])["xf"]), atol=1e-14)
    y = ca.SX.sym("y")
    G = ca.integrator("G", "cvodes", {"x": y, "ode": -1e8 * y + ca.sin(1e4 * y)},
                      0.0, [1.0], {"max_num_steps": 3})
    bg = _Buffered(G)
    with pytest.raises(RuntimeError, match="TOO_MUCH_WORK"):
        bg(x0=np.array([1.0]))


def test_values_of_a_constant_in_a_mode_met_at_one_grid_point():
    """A variable that is a constant (the zero reference) in a mode that holds one grid
    point only: CasADi's one-point map of it has a structurally zero output, which the
    buffered evaluation takes as a dense zero (a rough-road run ended in a ValueError)."""
    from barrel_ocp.core.hybrid import _Buffered
    from barrel_ocp.systems.elevation_axis import ElevationAxis
    ax = ElevationAxis()
    hi, s, p = ax.integrator, ax.system, ax.param_vector()
    x0 = np.asarray(ax.initial_state(p), float).ravel()
    for name, want in (("reference.theta_ref", 0.0),
                       ("joint.theta_r", x0[s.state_names.index("joint.theta_r")])):
        F = hi.value_function(s.initial_mode, (name,))
        for n in (1, 3):
            G = F.map("vals", "serial", n, [2], [])
            got = _Buffered(G)(t=np.zeros((1, n)), x=np.tile(x0[:, None], n), p=p,
                               u=np.zeros((s.u.numel(), n)))["v"]
            assert got.shape == (1, n)
            assert_allclose(got, want)
