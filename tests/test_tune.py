"""Tuning: the optimiser finds known optima and the first-order optimality test knows
them, gradients through the hybrid model agree with finite differences, runs reproduce,
gains files round-trip, bad problems are refused."""
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from barrel_ocp.cli.main import main
from barrel_ocp.core import Fragment, HybridIntegrator, assemble
from barrel_ocp.config.model_file import load_model, write_toml
from barrel_ocp.config.gains import read_gains
from barrel_ocp.jobs.simulate import simulate
from barrel_ocp.systems.elevation_axis import ElevationAxis, friction_impulse
from barrel_ocp.jobs.tune import (KKT_TOL, Damping, Evaluator, Tuner, kkt, ks_max, lagrangian_hessian,
                                  load_objective, preconditioner,
                                  optimise, tune)


class _LQPlant:
    """x' = -k x from x(0) = 1 with cost J = int (x^2 + rho u^2), u = -k x: in closed form
    J = (1 + rho k^2) / (2 k) (1 - exp(-2 k T)), minimal at k = 1/sqrt(rho) for large T."""

    def __init__(self, rho=0.25, T=10.0, lo=0.1, hi=10.0):
        f = Fragment("plant")
        x = f.state("x", start=1.0)
        k = f.parameter("k", default=1.0, bounds=(0, 100))
        self.rho, self.lo, self.hi = rho, lo, hi
        f.equation(f.der(x) + k * x)
        self.sys = assemble(f)
        self.T = T
        self.sim = HybridIntegrator(self.sys, 1e-2, rtol=1e-10, atol=1e-12,
                                    quadratures={"J": x**2 + rho * (k * x) ** 2})

    def evaluate(self, z, grad=True):
        k = self.lo + z[0] * (self.hi - self.lo)
        r = self.sim.run(self.T, params={"k": k}, sens=["k"] if grad else None)
        out = {"f": r.quad("J"), "c": np.zeros(0)}
        if grad:
            out["df"] = r.quad_sens("J") * (self.hi - self.lo)
            out["dc"] = np.zeros((0, 1))
        return out


def test_lq_plant_closed_form_and_optimum():
    pl = _LQPlant()
    k = 3.0
    J = (1 + pl.rho * k**2) / (2 * k) * (1 - math.exp(-2 * k * pl.T))
    z = np.array([(k - pl.lo) / (pl.hi - pl.lo)])
    assert pl.evaluate(z)["f"] == pytest.approx(J, rel=1e-7)
    zopt, hist, rule, _, k = optimise(pl, np.array([0.05]), max_iter=50, kkt_stop=False, ftol=1e-12)
    k_opt = pl.lo + zopt[0] * (pl.hi - pl.lo)
    assert k_opt == pytest.approx(1 / math.sqrt(pl.rho), rel=1e-4)
    assert rule == "slsqp" and hist[-1]["objective"] < hist[0]["objective"]
    # an interior minimum: the gradient itself has vanished against the start's
    assert k["passed"] and k["active"] == {} and k["grad_norm"] < 1e-4 * k["grad_ref"] / 1e-3


class _Rosenbrock:
    """Unconstrained Rosenbrock valley on the unit box (minimum f = 0 at z = (0.6, 0.6),
    where the gradient vanishes): a curved valley that quasi-Newton steps follow slowly."""

    def evaluate(self, z, grad=True):
        x, y = 5 * z - 2
        f = (1 - x) ** 2 + 100 * (y - x * x) ** 2
        df = 5 * np.array([-2 * (1 - x) - 400 * x * (y - x * x), 200 * (y - x * x)])
        return {"f": f, "df": df, "c": np.zeros(0), "dc": np.zeros((0, 2))}


def test_optimiser_descends_the_rosenbrock_valley_to_its_minimum():
    zopt, hist, rule, msg, k = optimise(_Rosenbrock(), np.array([0.1, 0.9]), max_iter=200,
                                         ftol=1e-12)
    assert rule == "kkt" and f"iteration {len(hist) - 1}" in msg and k["passed"]
    assert hist[-1]["objective"] < 1e-5 * hist[0]["objective"]
    assert zopt == pytest.approx([0.6, 0.6], abs=1e-3)


class _Disk:
    """min (z0 - a)^2 + (z1 - b)^2 on the unit box subject to r - z0 - z1 >= 0: for
    (a, b) = (2, 2), r = 1.5 the minimum is (0.75, 0.75) on the line with multiplier
    2 (2 - 0.75) = 2.5; for (a, b) = (2, 0.5), r = 3 it is (1, 0.5) on the bound z0 <= 1
    with multiplier 2 (2 - 1) = 2."""

    def __init__(self, a, b, r):
        self.a, self.b, self.r = a, b, r

    def evaluate(self, z, grad=True):
        z = np.asarray(z, float)
        return {"f": (z[0] - self.a) ** 2 + (z[1] - self.b) ** 2,
                "df": np.array([2 * (z[0] - self.a), 2 * (z[1] - self.b)]),
                "c": np.array([self.r - z[0] - z[1]]), "dc": np.array([[-1.0, -1.0]])}


@pytest.mark.parametrize("a, b, r, zstar, active, lam", [
    (2.0, 2.0, 1.5, [0.75, 0.75], "c0", 2.5),
    (2.0, 0.5, 3.0, [1.0, 0.5], "z0 at its upper bound", 2.0)])
def test_kkt_test_knows_a_constrained_minimum_and_its_multiplier(a, b, r, zstar, active, lam):
    p = _Disk(a, b, r)
    k = kkt(p.evaluate(zstar), zstar)
    assert k["passed"] and k["stationarity"] < 1e-12
    assert k["active"][active] == pytest.approx(lam, rel=1e-12)
    zopt, _, rule, _, _ = optimise(p, np.array([0.1, 0.2]), max_iter=50)
    # stationarity s leaves a gradient component s |grad f| along the active set; with
    # the Hessian 2 I that is a distance of at most s |grad f| / 2 from the minimum
    tol = KKT_TOL["stationarity"] * np.linalg.norm(p.evaluate(zstar)["df"]) / 2
    assert rule == "kkt" and np.linalg.norm(zopt - zstar) <= tol
    # a feasible point off the minimum fails the test: the gradient is not balanced
    off = np.array(zstar) - 0.1
    bad = kkt(p.evaluate(off), off)
    assert not bad["passed"] and bad["stationarity"] > 0.5
    # an infeasible one too, by the feasibility measure
    out = np.array([1.0, 1.0])
    assert kkt(p.evaluate(out), out)["feasibility"] == pytest.approx(max(0.0, 2 - r))


def test_ks_max_bounds_the_maximum():
    v = np.array([0.1, 0.5, 0.49, -1.0])
    m, g = ks_max(v, np.eye(4), 100.0)
    assert 0.5 <= m <= 0.5 + math.log(4) / 100
    assert g.sum() == pytest.approx(1.0) and g.argmax() == 1


@pytest.fixture(scope="module")
def short_problem():
    obj = load_objective()
    obj.cases = obj.cases[1:2]
    obj.cases[0].duration_s = 5.0          # holds a breakaway and the reversal's stick-slip
    obj.step.duration_s = 0.6
    obj.rtol, obj.atol = 1e-9, 1e-11
    return obj, Evaluator("elevation_axis", obj)


GAINS0 = {"pos_kp": 5.0, "pos_ki": 0.0, "vel_kp": 1.2, "vel_ki": 5.0, "vel_kd": 0.0,
          "k_vff": 1.0, "k_dff": 1.0, "k_pf": 0.0, "k_fc": 0.0, "fc_lead": 0.05}


def _road_pm(ev, case, gains, free, k, h):
    """The road case without gradients at gains[k] + h and gains[k] - h."""
    return [ev.road_case(case, dict(gains, **{k: gains[k] + d}), free, grad=False) for d in (h, -h)]


def test_objective_gradient_through_events_against_central_differences(short_problem):
    obj, ev = short_problem
    free = ["vel_kp", "vel_ki", "k_dff"]
    r = ev.road_case(obj.cases[0], GAINS0, free, grad=True)
    assert len(r["events"]) >= 3                  # breakaway, stick, breakaway ...
    for i, k in enumerate(free):
        # The error's ISE is ~1e-10 rad^2 s and the stick-slip reversal near 4.5 s has
        # short slips whose times are sensitive: a step of 1e-3 keeps the differences
        # clear of the event-location noise.
        h = 1e-3 * max(1.0, abs(GAINS0[k]))
        rp, rm = _road_pm(ev, obj.cases[0], GAINS0, free, k, h)
        assert rp["events"] == rm["events"] == r["events"]
        fd = (rp["ise"] - rm["ise"]) / (2 * h)
        assert r["d_ise"][i] == pytest.approx(fd, rel=1e-3, abs=1e-6 * abs(r["ise"]))
        fd_peak = (rp["peak"] - rm["peak"]) / (2 * h)
        assert r["d_peak"][i] == pytest.approx(fd_peak, rel=1e-2, abs=1e-4 * abs(r["peak"]))


def test_friction_feedforward_gradient_through_events(short_problem):
    """d ISE / d (k_fc, fc_lead) with the friction feed-forward on, at the reversal's
    stick/slip events, against central differences."""
    obj, ev = short_problem
    free = ["k_fc", "fc_lead"]
    base = dict(GAINS0, k_fc=3e-8, fc_lead=0.04)
    r = ev.road_case(obj.cases[0], base, free, grad=True)
    assert len(r["events"]) >= 2
    for i, k in enumerate(free):
        # a step of 1 %: smaller ones show the event-location noise (fc_lead moves the
        # ISE by only 0.3 % per 100 % here)
        h = 1e-2 * base[k]
        rp, rm = _road_pm(ev, obj.cases[0], base, free, k, h)
        assert rp["events"] == rm["events"] == r["events"]
        fd = (rp["ise"] - rm["ise"]) / (2 * h)
        assert r["d_ise"][i] == pytest.approx(fd, rel=3e-3)
        fd_peak = (rp["peak"] - rm["peak"]) / (2 * h)
        assert r["d_peak"][i] == pytest.approx(fd_peak, rel=1e-2)


def test_step_gradient_against_central_differences(short_problem):
    obj, ev = short_problem
    free = ["pos_kp", "vel_kp"]
    r = ev.step_case(GAINS0, free, grad=True)
    for i, k in enumerate(free):
        h = 1e-4 * GAINS0[k]
        gp, gm = dict(GAINS0), dict(GAINS0)
        gp[k] += h
        gm[k] -= h
        fd = (ev.step_case(gp, free, False)["itae"] - ev.step_case(gm, free, False)["itae"]) / (2 * h)
        # relative to the gradient's size: a component near zero is compared absolutely
        assert r["d_itae"][i] == pytest.approx(fd, rel=1e-3, abs=1e-3 * np.max(np.abs(r["d_itae"])))


def test_gradient_check_per_gain_and_one_sided_at_a_bound(short_problem):
    """Tuner.gradient_check on a short problem: pos_ki = 0 sits on its lower bound (a
    second-order one-sided stencil into the box), vel_kp and k_dff inside (central). The
    sensitivities and the tight differences agree per gain and along a direction, with
    the same event sequences in the road case and the step at every point."""
    obj, _ = short_problem
    obj = dataclasses.replace(obj, free=["pos_ki", "vel_kp", "k_dff"], rtol=1e-8, atol=1e-10)
    base = ElevationAxis(road="sine")
    tuner = Tuner("elevation_axis", obj, GAINS0, base, workers=1)
    try:
        z = tuner.z_of(GAINS0)
        gc = tuner.gradient_check(z)
    finally:
        tuner.close()
    pg = gc["per_gain"]
    assert pg["pos_ki"]["stencil"] == "one-sided" and pg["vel_kp"]["stencil"] == "central"
    assert gc["equal_events"] and len(gc["directions"]) == 1
    assert gc["max_rel_err"] <= 1e-4
    for r in pg.values():       # each gain's derivative is a real one, not noise
        assert r["rel_err_own"] <= 1e-3 and r["sens"] != 0


def test_damping_gradient_against_finite_differences(short_problem):
    _, ev = short_problem
    free = ["vel_kp", "vel_kd", "k_pf"]
    base = dict(GAINS0, vel_kd=0.0005)
    lin = Damping(ev.road)
    z0, _, g, _ = lin.min_damping(base, free)
    assert 0 < z0 < 0.05                  # the lightly damped hydraulic mode (spec 8)
    for i, k in enumerate(free):
        h = 1e-6 if k != "k_pf" else 1e-14
        gp, gm = dict(base), dict(base)
        gp[k] += h
        gm[k] -= h
        fd = (lin.min_damping(gp)[0] - lin.min_damping(gm)[0]) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-4, abs=1e-9)


def test_gains_file_round_trips_through_simulate(tmp_path):
    gains = dict(GAINS0, vel_kp=1.5, vel_ki=7.0, k_pf=-1e-10)
    path = tmp_path / "gains.toml"
    write_toml(path, {"meta": {"source": "test"}, "gains": gains})
    assert read_gains(path) == {f"controller.{k}": v for k, v in gains.items()}
    rep = simulate(40.0, 1.0, gains=path, settle_s=0.5)
    assert rep.summary["gains"] == gains


def _objective_file(tmp_path, text):
    base = load_model("elevation_axis").path
    src = Path(base).read_text()
    p = tmp_path / "obj.toml"
    p.write_text(src.split("[tune]")[0] + text)
    return str(p)


@pytest.mark.parametrize("start, free", [("physical", ["k_fc"]), ("model", ["k_fc"]),
                                         ("physical", ["vel_kp"])])
def test_free_friction_feedforward_starts_at_its_physical_impulse(start, free):
    """Table 2 has no friction feed-forward; a free k_fc starts at friction_impulse (the
    impulse that moves the locked actuator's torque by T_c), or at the model file's 0;
    a frozen k_fc stays at the model file's 0."""
    obj = load_objective()
    obj.cases = obj.cases[:1]
    obj.cases[0].duration_s = 2.5
    obj.step.duration_s = 0.3
    obj.free, obj.friction_ff_start = free, start
    res = tune(objective=obj, max_iter=0, workers=1, check_gradient=False)
    physical = start == "physical" and "k_fc" in free
    expect = friction_impulse(ElevationAxis(dither=False).values) if physical else 0.0
    assert res.gains_initial["k_fc"] == expect
    assert res.gains == res.gains_initial and ("physical" in res.start_from) == physical


_SHORT_TUNE = """[tune]
free = ["vel_kp", "vel_ki", "k_fc"]
[tune.step]
duration_s = 0.4
[tune.bounds]
vel_kp = [0.05, 10.0]
vel_ki = [0.0, 200.0]
k_fc = [0.0, 2e-7]
[[tune.cases]]
name = "40kmh"
speed_kmh = 40.0
duration_s = 3.0
"""


def test_same_problem_same_gains_from_cli_and_python(tmp_path, capsys):
    """The CLI (two worker processes) and a script (in-process) give bit-identical
    gains on the same problem: nothing depends on the caller, the worker count or the
    order in which the workers finish."""
    f = _objective_file(tmp_path, _SHORT_TUNE)
    rc = main(["tune", "--objective", f, "--max-iter", "2", "--no-gradient-check",
               "--workers", "2", "--out", str(tmp_path / "o"), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert rc == 0 and summary["iterations"] >= 1
    res = tune(objective=f, max_iter=2, workers=1, check_gradient=False)
    assert res.gains == summary["gains"]
    assert res.gains_initial["k_fc"] == friction_impulse(ElevationAxis(dither=False).values)
    assert summary["problem"]["start_gains"] == res.gains_initial
    # the message names the rule that ended the run
    assert summary["stop_rule"] != "max_iter" or "iteration limit 2" in summary["message"]


@pytest.mark.parametrize("text, needle", [
    ("", "no [tune] table"),
    ("[tune]\nfree = ['vel_kp']\n[tune.bounds]\nvel_kp = [1.0, 0.5]\n[[tune.cases]]\nspeed_kmh = 20\n", "lo < hi"),
    ("[tune]\nfree = ['vel_kp']\n[tune.bounds]\nbogus = [0, 1]\n[[tune.cases]]\nspeed_kmh = 20\n", "unknown gain"),
    ("[tune]\nfree = ['vel_ki']\n[tune.bounds]\nvel_kp = [0.1, 2]\n[[tune.cases]]\nspeed_kmh = 20\n", "no bounds"),
    ("[tune]\nfree = ['vel_kp']\n[tune.bounds]\nvel_kp = [0.1, 2]\n", "no road cases"),
    ("[tune]\nfree = ['vel_kp']\n[tune.bounds]\nvel_kp = [0.1, 2]\n[[tune.cases]]\nspeed_kmh = 'fast'\n", "not a finite number"),
    ("[tune]\nfree = ['vel_kp']\n[tune.bounds]\nvel_kp = [2, 3]\n[[tune.cases]]\nspeed_kmh = 20\n", "outside its bounds"),
    ("[tune]\nfriction_ff_start = 'zero'\nfree = ['vel_kp']\n[tune.bounds]\nvel_kp = [0.1, 2]\n"
     + "[[tune.cases]]\nspeed_kmh = 20\n", "friction_ff_start"),
    ("[tune]\nfree = ['vel_kp']\n[tune.bounds]\nvel_kp = [0.1, 2]\n[[tune.cases]]\nspeed_kmh = 20\n"
     + "duration_s = 1.5\n", "settling time"),
    ("[tune]\nfree = ['vel_kp']\n[tune.bounds]\nvel_kp = [0.1, 2]\n[tune.step]\ntime_s = 1.0\n"
     + "duration_s = 1.0\n[[tune.cases]]\nspeed_kmh = 20\n", "tune.step.duration_s"),
    ("[tune\n", "malformed TOML"),
])
def test_bad_objective_files_exit_2(tmp_path, capsys, text, needle):
    f = _objective_file(tmp_path, text)
    before = Path(f).read_text()
    rc = main(["tune", "--objective", f, "--out", str(tmp_path / "o"), "--json"])
    err = capsys.readouterr()
    assert rc == 2
    assert err.out == ""
    assert needle in err.err and len(err.err.strip().splitlines()) == 1
    assert Path(f).read_text() == before


@pytest.mark.parametrize("args, needle", [
    (["--free", "nope"], "unknown gain"),
    (["--max-iter", "-1"], "--max-iter"),
    (["--from", "/nonexistent/gains.toml"], "not found"),
    (["--workers", "0"], "--workers"),
])
def test_bad_options_exit_2(tmp_path, capsys, args, needle):
    rc = main(["tune", *args, "--out", str(tmp_path / "o"), "--json"])
    err = capsys.readouterr()
    assert rc == 2 and err.out == "" and needle in err.err


class _TiltedQuadratic:
    """min 1/2 (z - c)' A (z - c) subject to b - a' z >= 0 with A of condition 1e3: with
    c infeasible the minimum is z* = c - lam A^-1 a, lam = (a' c - b) / (a' A^-1 a)."""

    def __init__(self, n=6, seed=3):
        rng = np.random.default_rng(seed)
        Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        self.A = Q @ np.diag(np.logspace(0, 3, n)) @ Q.T
        self.c = np.full(n, 0.5) + 0.05 * rng.normal(size=n)
        self.a = np.ones(n) / math.sqrt(n)
        self.b = self.a @ self.c - 0.02
        Ai_a = np.linalg.solve(self.A, self.a)
        self.lam = (self.a @ self.c - self.b) / (self.a @ Ai_a)
        self.zstar = self.c - self.lam * Ai_a

    def evaluate(self, z, grad=True):
        d = np.asarray(z, float) - self.c
        return {"f": 0.5 * d @ self.A @ d, "df": self.A @ d,
                "c": np.array([self.b - self.a @ z]), "dc": -self.a[None, :]}


def test_lagrangian_hessian_and_its_metric_on_a_quadratic():
    p = _TiltedQuadratic()
    z = np.full(len(p.c), 0.999)          # near the upper bound: backward differences there
    H = lagrangian_hessian(p, z, np.array([0.7]))
    np.testing.assert_allclose(H, p.A, rtol=1e-6, atol=1e-6 * np.abs(p.A).max())
    T = preconditioner(H)
    np.testing.assert_allclose(T.T @ H @ T, np.eye(len(z)), atol=1e-9)     # positive definite: |H| = H
    # an indefinite H: its negative curvature counts by its size, tiny curvature by the floor
    T = preconditioner(np.diag([-4.0, 1e-9, 1e3]))
    np.testing.assert_allclose(np.abs(np.diag(T)), [0.5, 1.0, 1 / math.sqrt(1e3)])


def test_rounds_reach_the_constrained_minimum_of_a_badly_scaled_quadratic():
    p = _TiltedQuadratic()
    z, hist, rule, msg, k = optimise(p, np.full(len(p.c), 0.3), max_iter=200, kkt_stop=False,
                                      ftol=1e-14)
    assert np.linalg.norm(z - p.zstar) < 1e-5
    assert k["multipliers"][0] == pytest.approx(p.lam, rel=1e-4)


# ---- the same iterates from any caller --------------------------------------------------------
_SLSQP_SCRIPT = r'''
import json, os, sys
import numpy as np, scipy.optimize as so
n = 10
rng = np.random.default_rng(3)
A = rng.standard_normal((n, n)); H = A @ A.T + np.diag(np.geomspace(1e-2, 1e4, n))
b, C = rng.standard_normal(n), rng.standard_normal((3, n))
mv = lambda M, z: np.einsum("ij,j->i", M, z)        # no BLAS call in the problem itself
f = lambda z: 0.5 * z @ mv(H, z) - b @ z + 0.1 * np.sum(np.cos(3 * z)) + np.sum(z**4)
g = lambda z: mv(H, z) - b - 0.3 * np.sin(3 * z) + 4 * z**3
c = lambda z: 0.3 - 0.05 * mv(C, z) ** 2 - 0.01 * np.sin(mv(C, z))
dc = lambda z: (-0.1 * mv(C, z) - 0.01 * np.cos(mv(C, z)))[:, None] * C
xs = []
def run():
    so.minimize(f, np.full(n, 0.5), jac=g, method="SLSQP", bounds=[(0, 1)] * n,
                constraints=[{"type": "ineq", "fun": c, "jac": dc}],
                callback=lambda x: xs.append(x.tolist()), options={"maxiter": 30, "ftol": 1e-12})
if sys.argv[1] == "pinned":
    from barrel_ocp.jobs.blas import one_blas_thread
    with one_blas_thread() as info:
        run()
else:
    info = {}
    run()
print(json.dumps({"xs": xs, "info": info}))
'''


def test_slsqp_iterates_pinned_to_one_blas_thread_match_a_one_thread_process():
    """scipy's SLSQP rounds differently with OpenBLAS on one thread and on several (the
    iterates part from the third on): `tune` runs it with every loaded OpenBLAS set to one
    thread, as the command line's OPENBLAS_NUM_THREADS=1 does, so a Python caller on a
    multi-core machine gets the command line's iterates bit for bit."""
    import os
    import subprocess
    import sys

    def run(mode, **env):
        e = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
        p = subprocess.run([sys.executable, "-c", _SLSQP_SCRIPT, mode], env=e | env,
                           capture_output=True, text=True, check=True)
        return json.loads(p.stdout)
    one = run("plain", OPENBLAS_NUM_THREADS="1")
    pinned = run("pinned")
    if not pinned["info"]["pinned"]:
        pytest.skip("no OpenBLAS loaded here (another BLAS): nothing to pin")
    assert len(one["xs"]) > 5
    assert pinned["xs"] == one["xs"]
