"""The fixed-step (RK4) path of the hybrid integrator, against closed forms and CVODES.

- RK4 on the harmonic oscillator x'' = -w^2 x: the closed form cos(w t), and the global
  error falling 16-fold when the step halves (fourth order).
- x' = -k x: RK4 is stable only for h k < 2.785; a step above that is refused, the
  default step stays below it, and a mode entered later with a faster pole is caught.
- The elevation axis at 40 km/h: the RK4 run's peak stabilisation error within 0.1 % of
  an rtol 1e-10 CVODES run, with the same events.
- Compiled libraries are cached by their source: a second build loads, not compiles;
  without a C compiler the same run is interpreted and gives the same numbers.
- The compiled chunk (scan.c) against the CasADi chunk: the same outputs up to its first
  candidate crossing, where it stops; its candidate rule that of the scan; whole runs
  with and without it the same. Build time counts a nested build once.
"""

import math
import shutil

import casadi as ca
import numpy as np
import pytest

from barrel_ocp.core import Fragment, HybridIntegrator, assemble, fixed_step, time
from barrel_ocp.core.hybrid import RK4Refused, _Run
from barrel_ocp.errors import InputError

HAVE_CC = fixed_step.find_compiler() is not None


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache directory (other tests share the user's cache, as runs do)."""
    monkeypatch.setenv("BARREL_OCP_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


class Oscillator(Fragment):
    """x'' = -w^2 x as (x, v)."""

    def __init__(self, name="osc"):
        super().__init__(name)
        w = self.parameter("w", "rad/s", default=2 * math.pi)
        x = self.state("x", "m", start=1.0)
        v = self.state("v", "m/s")
        self.equation(self.der(x) - v, "rate")
        self.equation(self.der(v) + w**2 * x, "spring")


class Decay(Fragment):
    """x' = -k x, and -k_fast x after a clock guard at t_switch (mode 'fast')."""

    def __init__(self, name="decay", k=100.0, k_fast=100.0, t_switch=10.0):
        super().__init__(name)
        k = self.parameter("k", "1/s", default=k)
        kf = self.parameter("k_fast", "1/s", default=k_fast)
        ts = self.parameter("t_switch", "s", default=t_switch)
        x = self.state("x", "", start=1.0)
        self.set_modes(("slow", "fast"), "slow")
        self.mode_equation({"slow": self.der(x) + k * x, "fast": self.der(x) + kf * x}, "decay")
        self.guard("slow", "switch", ts - time, "fast")


def system(frag):
    top = Fragment("top")
    top.add(frag)
    return assemble(top)


def test_rk4_oscillator_closed_form_and_fourth_order():
    """One second of x'' = -(2 pi)^2 x from x = 1: x(1) = cos(2 pi) = 1, v(1) = 0. The
    error with n steps against 2n: ratio 16 (h^4) within 10 %."""
    x, p, u = ca.SX.sym("x", 2), ca.SX.sym("w"), ca.SX(0, 1)
    ode = lambda t, z: ca.vertcat(z[1], -p**2 * z[0])
    exact = np.array([1.0, 0.0])
    errs = []
    for n in (50, 100, 200):
        F = fixed_step.rk4_part(ode, x, p, u, n)
        xf = np.array(F([1.0, 0.0], [2 * math.pi, 0.0, 1.0], ca.DM(0, 1))).ravel()
        errs.append(np.abs(xf - exact).max())
    assert errs[-1] < 1e-6
    for a, b in zip(errs, errs[1:]):
        assert 16 * 0.9 < a / b < 16 * 1.1, errs


def test_rk4_run_of_the_oscillator_against_cvodes_and_closed_form():
    s = system(Oscillator())
    hi = HybridIntegrator(s, 0.01, integrator="rk4", rk4_step=1e-3, rk4_rtol=1e-6,
                          rk4_atol=1e-8)
    r = hi.run(2.0)
    assert r.stats["integrator"] == "rk4" and r.stats["rk4_cvodes_intervals"] == 0
    assert np.abs(r.state("osc.x") - np.cos(2 * math.pi * r.t)).max() < 1e-8
    assert 0 < r.stats["rk4_local_error"] <= 1


def test_stability_limit_of_rk4():
    assert fixed_step.stability_limit([-1.0]) == pytest.approx(2.7853, abs=1e-4)
    assert fixed_step.stability_limit([-1e-12 + 1j]) == pytest.approx(2 * math.sqrt(2), abs=1e-4)
    assert fixed_step.stability_limit([0.5, 1j * 0]) == math.inf      # growth, not a limit
    # The limit is where one step's growth |R(h lambda)| passes 1.
    for lam in (-3.0, -1 + 2j, -0.2 + 5j):
        h = fixed_step.stability_limit([lam])
        assert fixed_step.stability_factor(0.999 * h * lam) <= 1
        assert fixed_step.stability_factor(1.001 * h * lam) > 1


def test_a_step_above_the_stability_limit_is_refused():
    """k = 1e4 1/s: the limit is 2.785e-4 s; a 1 ms step is refused. The default step is
    at most half the limit (h k <= 1.39): stable, but one step's growth R(-h k) is off
    e^(-h k) by 7 % at h k = 1.25, which the error estimate sees: those intervals are
    integrated again with 16x the steps (compiled; CVODES takes them where that misses
    too, or without a compiler), or, with fallback off, the run is refused."""
    s = system(Decay(k=1e4, k_fast=1e4))
    with pytest.raises(InputError, match="stability"):
        HybridIntegrator(s, 1e-3, integrator="rk4", rk4_step=1e-3).run(0.01)
    r = HybridIntegrator(s, 1e-3, integrator="rk4", rtol=1e-10, atol=1e-12).run(0.003)
    assert r.stats["rk4_step_s"] <= 0.5 * 2.7853e-4 * 1.0001
    assert r.stats["rk4_refined_intervals" if HAVE_CC else "rk4_cvodes_intervals"] > 0
    assert np.abs(r.state("decay.x") - np.exp(-1e4 * r.t)).max() < 1e-8
    with pytest.raises(RK4Refused, match="local error"):
        HybridIntegrator(s, 1e-3, integrator="rk4", fallback=False).run(0.003)


def test_a_faster_mode_entered_later_is_caught():
    """k = 10 until t = 0.05 s, then 1e4: the 0.5 ms step is stable in the first mode and
    not in the second. Refused (fallback off), or the second mode run on RK4 with a step
    within half its stability limit 2.785e-4 s (fallback on), the first at 0.5 ms."""
    s = system(Decay(k=10.0, k_fast=1e4, t_switch=0.05))
    hi = HybridIntegrator(s, 1e-3, integrator="rk4", fallback=False)
    with pytest.raises(RK4Refused, match="stability limit"):
        hi.run(0.1)
    hi = HybridIntegrator(s, 1e-3, integrator="rk4", rtol=1e-10, atol=1e-12)
    r = hi.run(0.1)
    assert r.stats["integrator"] == "rk4" and "fallback" not in r.stats
    assert r.stats["rk4_step_s"] == 5e-4 and r.stats["rk4_step_changes"] == 1
    assert r.stats["rk4_step_min_s"] <= 0.5 * 2.7853e-4 * 1.0001
    t = r.t
    exact = np.where(t <= 0.05, np.exp(-10 * t), math.exp(-0.5) * np.exp(-1e4 * (t - 0.05)))
    assert np.abs(r.state("decay.x") - exact).max() < 1e-7


def test_sensitivities_stay_on_cvodes():
    s = system(Oscillator())
    hi = HybridIntegrator(s, 0.01, integrator="rk4")
    r = hi.run(0.5, sens=["osc.w"])
    assert r.stats["integrator"] == "cvodes"
    with pytest.raises(InputError, match="cvodes"):
        hi.run(0.5, sens=["osc.w"], integrator="rk4")


def peak(res):
    e = res.value("barrel.flange.phi") - res.value("reference.theta_ref")
    return np.abs(e[res.t >= 2.0]).max()


def test_elevation_axis_rk4_against_a_tight_cvodes_run():
    """6 s at 40 km/h: the fast path's peak error within 0.1 % of rtol 1e-10 CVODES, the
    same events in the same order at times within 0.1 ms."""
    from barrel_ocp.systems.elevation_axis import ElevationAxis
    ov = {"road.speed": 40 / 3.6}
    fast = ElevationAxis(integrator="rk4").run(6.0, ov)
    tight = ElevationAxis(rtol=1e-10, atol=1e-12).run(6.0, ov)
    assert fast.stats["integrator"] == "rk4"
    assert len(tight.events) > 0
    assert [(e.guard, e.mode_after) for e in fast.events] == \
        [(e.guard, e.mode_after) for e in tight.events]
    assert max(abs(a.t - b.t) for a, b in zip(fast.events, tight.events)) < 1e-4
    assert abs(peak(fast) / peak(tight) - 1) < 1e-3


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_compiled_library_is_cached_and_reused(cache):
    s = system(Oscillator())
    hi = HybridIntegrator(s, 0.01, integrator="rk4")
    r1 = hi.run(1.0)
    assert hi.build_stats["libraries_compiled"] == 1 and len(list(cache.glob("*.so"))) == 1
    hi2 = HybridIntegrator(system(Oscillator()), 0.01, integrator="rk4")
    r2 = hi2.run(1.0)
    assert hi2.build_stats.get("libraries_compiled", 0) == 0
    assert hi2.build_stats["libraries_reused"] == 1
    assert np.array_equal(r1.x, r2.x)


def test_without_a_compiler_the_run_is_interpreted(monkeypatch, capsys, cache):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    monkeypatch.setattr(fixed_step, "_said", set())
    s = system(Oscillator())
    hi = HybridIntegrator(s, 0.01, integrator="rk4", rk4_step=1e-3)
    r = hi.run(2.0)
    err = capsys.readouterr().err
    assert "no C compiler" in err and err.count("\n") == 1
    assert hi.build_stats["compiler"] is None
    assert np.abs(r.state("osc.x") - np.cos(2 * math.pi * r.t)).max() < 1e-8
    if HAVE_CC:
        monkeypatch.delenv("CC")
        rc = HybridIntegrator(system(Oscillator()), 0.01, integrator="rk4", rk4_step=1e-3).run(2.0)
        assert np.abs(rc.x - r.x).max() < 1e-12


def test_no_compiler_on_path(monkeypatch, capsys, tmp_path):
    """PATH without gcc/cc and no $CC: interpreted as well."""
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    assert shutil.which("gcc") is None
    assert fixed_step.find_compiler() is None


class Drain(Fragment):
    """y' = -K y / (y + d): a level drained at the constant rate K while y >> d, and as
    y / d -> 0 at the rate K / d: y approaches zero and never reaches it (as a chamber's
    absolute pressure with entrained air). The Jacobian at the start (-K d / (1 + d)^2)
    allows any step; near zero RK4 at 0.5 ms overshoots far below it."""

    def __init__(self, lower):
        super().__init__("tank")
        K = self.parameter("K", "m/s", default=10.0)
        d = self.parameter("d", "m", default=1e-3)
        y = self.state("y", "m", start=1.0, lower=lower)
        self.equation(self.der(y) + K * y / (y + d), "outflow")


def test_rk4_result_below_a_states_physical_limit_goes_to_cvodes():
    """With the state's lower limit declared, RK4 intervals that leave the domain go to
    CVODES (or, fallback off, the run is refused naming the state); the run then follows
    a tight CVODES run. (Without the limit the same run, its error test sampled every
    tenth interval, ended at y = -0.46.)"""
    ref = HybridIntegrator(system(Drain(0.0)), 1e-3, rtol=1e-11, atol=1e-14).run(0.15)
    r = HybridIntegrator(system(Drain(0.0)), 1e-3, integrator="rk4").run(0.15)
    assert r.stats["rk4_out_of_domain"] >= 1
    assert r.state("tank.y").min() > -1e-8
    assert np.abs(r.state("tank.y") - ref.state("tank.y")).max() < 1e-5
    with pytest.raises(RK4Refused, match="tank.y below its physical limit"):
        HybridIntegrator(system(Drain(0.0)), 1e-3, integrator="rk4", fallback=False).run(0.15)


def test_one_interval_candidate_test_is_the_scans_rule():
    """The event loop's per-interval candidate test (Python floats), the chunk scan's
    (numpy) and the compiled chunk's (scan.c) are one rule: a sign change from >= -tol
    to < 0, or a Hermite dip between positive ends. Random guards: sign changes, dips
    and neither, each many times; values within the noise level of zero among them."""
    rng = np.random.default_rng(7)
    run = _Run.__new__(_Run)
    kinds = {"change": 0, "dip": 0, "none": 0}
    cscan = None
    if HAVE_CC:
        hi = HybridIntegrator(system(Decay()), 1e-3, integrator="rk4")
        cscan = hi.fns(hi.system.initial_mode, hi.default_nsub()).cscan
    for _ in range(2000):
        ga, gb = rng.normal(size=4) * 1e-3, rng.normal(size=4) * 1e-3
        gda, gdb = rng.normal(size=4), rng.normal(size=4)
        tol = np.abs(rng.normal(size=4)) * 1e-4
        ga[rng.random(4) < 0.2] *= 0.05                   # within the noise level
        gb[rng.random(4) < 0.2] *= 0.05
        want = np.nonzero(run._candidates(ga, gda, gb, gdb, 1e-3, tol))[0].tolist()
        assert _Run._candidates1(ga, gda, gb, gdb, 1e-3, tol) == want
        if cscan is not None:
            assert [j for j in range(4) if cscan.candidate(ga[j], gda[j], gb[j], gdb[j],
                                                           1e-3, tol[j])] == want
        for j in range(4):
            if j in want:
                kinds["change" if gb[j] < 0 else "dip"] += 1
            else:
                kinds["none"] += 1
    assert min(kinds.values()) > 30, kinds            # every branch taken


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_compiled_chunk_is_the_casadi_chunk_up_to_its_first_candidate():
    """The compiled chunk (scan.c) and the CasADi one (`_RK4Fns.chunk_scan`, the
    interpreter's) from the same points of a run with events: the same states, guards,
    noise levels, error samples and domain counts on the intervals the compiled one
    computes, and it stops exactly after the first interval where the scan's rule
    (`_Run._candidates`) finds a candidate crossing or whose error sample is above 1
    (stop 3, where no candidate is), or runs the whole chunk if neither. With
    stride 1 (`_Run._local_errors`) it stops at the first interval above 1."""
    from barrel_ocp.jobs.simulate import road_overrides
    from barrel_ocp.systems.elevation_axis import ElevationAxis
    ax = ElevationAxis(integrator="rk4", road="iso8608:B")
    res = ax.run(1.5, road_overrides(ax, 40.0, None))
    hi = ax.integrator
    assert len(res.events) > 20
    run = _Run.__new__(_Run)
    stops = {0: 0, 1: 0, 3: 0}
    for i, k in enumerate(np.linspace(10, len(res.t) - 202, 40).astype(int)):
        M = (200, 6)[i % 2]                 # (events every 10 ms or so: short ones end)
        fn = hi.fns(res.modes[res.mode_index[k]], hi.default_nsub())
        x0 = res.x[k] / hi.nominal
        U = res.u[k: k + M + 1]
        c, stop = fn.cscan(x0, res.params, res.t[k], U, M, hi.dt, fn.nsub)
        ref = hi.call(fn.chunk_scan(M, hi.dt), x0=x0, p=np.concatenate([res.params, [res.t[k]]]),
                      u=U.T)
        n = c["xf"].shape[1]
        stops[stop] += 1
        assert stop in (0, 1, 3) and (stop != 0 or n == M)
        np.testing.assert_allclose(c["xf"], ref["xf"][:, :n], rtol=1e-12, atol=1e-14)
        for key in ("g", "gdot", "n"):
            np.testing.assert_allclose(c[key], ref[key][:, : n + 1], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(c["err"], ref["err"][:, : -(-n // hi.err_stride)],
                                   rtol=1e-8, atol=1e-12)
        assert np.array_equal(c["low"], ref["low"][:, :n])
        g, gd = ref["g"], ref["gdot"]
        tol = hi.solver_opts["abstol"] * ref["n"][:, 0] + 4 * hi.event_tol * np.abs(gd[:, 0])
        cand = np.nonzero(run._candidates(g[:, :-1], gd[:, :-1], g[:, 1:], gd[:, 1:], hi.dt,
                                          tol).any(axis=0))[0]
        over = np.nonzero(~(ref["err"][0] <= 1))[0] * hi.err_stride     # sampled intervals
        first_cand = cand[0] + 1 if len(cand) else M + 1
        first_over = over[0] + 1 if len(over) else M + 1
        assert min(first_cand, first_over, M) == n
        assert stop == (1 if first_cand == n else 3 if first_over == n else 0)
        if stop == 0:
            e1, s1 = fn.cscan(x0, res.params, res.t[k], U, M, hi.dt, fn.nsub, stride=1)
            n1 = e1["xf"].shape[1]
            assert (s1 == 3 and e1["err"][0, n1 - 1] > 1) or (s1 == 0 and n1 == M)
            assert np.all(e1["err"][0, : n1 - 1] <= 1)
    assert stops[0] >= 3 and stops[1] >= 3 and stops[3] >= 1, stops   # every outcome seen


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
@pytest.mark.parametrize("road, duration, t_tol, x_tol", [(None, 3.0, 1e-9, 1e-9),
                                                          ("iso8608:B", 1.5, 1e-7, 1e-5)])
def test_run_with_the_compiled_chunk_is_the_run_with_the_casadi_chunk(monkeypatch, road,
                                                                      duration, t_tol, x_tol):
    """The elevation axis at 40 km/h with the compiled chunks and pieces, and with the
    CasADi ones: the same events, the same trajectory (the chunks split the run
    differently, so the sampled error estimates fall on other intervals: on the sine road
    equal to 1e-9; on the ISO road, where some intervals take the half steps' result in
    one run and not the other, to 1e-5 of each state's range, the tolerance 1e-4).
    Intervals that both miss go to CVODES in both runs (the refined steps are the
    compiled path's)."""
    from barrel_ocp.core import hybrid
    from barrel_ocp.jobs.simulate import road_overrides
    from barrel_ocp.systems.elevation_axis import ElevationAxis
    monkeypatch.setattr(hybrid._Run, "_refined", lambda self, *a: None)
    ax = ElevationAxis(integrator="rk4", road=road)
    ov = road_overrides(ax, 40.0, None)
    fast = ax.run(duration, ov)
    orig = hybrid._RK4Fns.__init__

    def without_c(self, *a, **k):
        orig(self, *a, **k)
        self.cscan = None
    monkeypatch.setattr(hybrid._RK4Fns, "__init__", without_c)
    slow = ElevationAxis(integrator="rk4", road=road).run(duration, ov)
    assert fast.stats["rk4_chunk_intervals"] < slow.stats["rk4_chunk_intervals"]
    assert len(fast.events) > (20 if road else 0)
    assert [(e.guard, e.mode_after) for e in fast.events] == \
        [(e.guard, e.mode_after) for e in slow.events]
    assert max(abs(a.t - b.t) for a, b in zip(fast.events, slow.events)) < t_tol
    # (the friction feed-forward's filter follows tanh(w / 1e-5 rad/s), a step within
    # microseconds of a reversal: on the ISO road it differs by 0.05 at one such switch
    # between the runs; at the default k_fc = 0 it drives nothing)
    keep = [i for i, n in enumerate(ax.integrator.x_names) if n != "controller.fc_z"]
    assert np.abs((fast.x - slow.x) / hi_scale(fast))[:, keep].max() < x_tol


def hi_scale(res):
    return np.maximum(np.abs(res.x).max(axis=0), 1e-300)


def test_build_time_counts_a_nested_build_once():
    """A chunk's build builds its part, the guards' map and the half steps inside: the
    time counted (build_s, which `simulate` subtracts from the run's wall time) is the
    elapsed time, not the sum of the nested builds'."""
    import time as _t
    hi = HybridIntegrator(system(Decay()), 1e-3, integrator="rk4", compiled=False)
    fn = hi.fns(hi.system.initial_mode, hi.default_nsub())
    b0, t0 = hi.build_s, _t.perf_counter()
    fn.chunk_scan(20, hi.dt)
    elapsed = _t.perf_counter() - t0
    assert 0 < hi.build_s - b0 <= elapsed


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_threads_sharing_an_integrator_take_turns():
    """Two threads running one compiled axis at once (30 and 40 km/h) get the runs each
    gets alone: the buffered calls and the C chunk's work arrays serve one run at a time."""
    import threading
    from barrel_ocp.systems.elevation_axis import ElevationAxis
    ax = ElevationAxis(integrator="rk4")
    ovs = [{"road.speed": v / 3.6} for v in (30.0, 40.0)]
    alone = [ax.run(1.0, ov).x for ov in ovs]
    for _ in range(3):
        got = [None, None]

        def one(i):
            got[i] = ax.run(1.0, ovs[i]).x
        ts = [threading.Thread(target=one, args=(i,)) for i in range(2)]
        for t in ts:
            t.start()
        for t in ts:
            t.join()
        assert all(np.array_equal(a, g) for a, g in zip(alone, got))


class Forced(Fragment):
    """x' = -k x + a sin(w t): a 300 Hz forcing that RK4 at 0.5 ms resolves only with its
    half steps (h w = 0.94 rad)."""

    def __init__(self, name="forced"):
        super().__init__(name)
        k = self.parameter("k", "1/s", default=50.0)
        a = self.parameter("a", "1/s", default=100.0)
        w = self.parameter("w", "rad/s", default=2 * math.pi * 300)
        x = self.state("x", "", start=1.0)
        self.equation(self.der(x) + k * x - a * ca.sin(w * time), "forced decay")


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_a_chunk_stops_where_its_error_sample_fails():
    """Where RK4 misses its tolerances on most intervals (300 Hz forcing, 0.5 ms steps),
    the run keeps them through the half steps and meets the closed form; a compiled chunk
    stops at its first error sample above the tolerances, so the intervals computed stay
    a small multiple of the run's (a chunk running on to its full length for every
    accepted interval made gyro-noise runs on the elevation axis 25 times slower)."""
    s = system(Forced())
    hi = HybridIntegrator(s, 1e-3, integrator="rk4")
    r = hi.run(2.0)
    k, a, w = 50.0, 100.0, 2 * math.pi * 300
    C = 1.0 + a * w / (k**2 + w**2)
    exact = C * np.exp(-k * r.t) + a * (k * np.sin(w * r.t) - w * np.cos(w * r.t)) / (k**2 + w**2)
    assert np.abs(r.state("forced.x") - exact).max() < 3 * hi.rk4_rtol     # |x| <= 1.02
    n = len(r.t) - 1
    assert r.stats["rk4_half_step_intervals"] > n / 2
    assert r.stats["rk4_chunk_intervals"] < 3 * n
