"""The assembled elevation axis and `barrel-ocp simulate`: physics, not
snapshots.

- static equilibrium against a hand calculation of the unbalance load;
- the spec 7a initial state is at rest: zero derivative of the joint and the chambers;
- a run driven into the stops never passes them and the piston stays in its cylinder;
- disturbance feed-forward lowers the stabilisation error;
- the CLI: JSON keys and files, exit code 2 with one line for every invalid option value
  and model file.
"""

import contextlib
import io
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from barrel_ocp.errors import InputError
import scipy.io

from barrel_ocp.cli import main
from barrel_ocp.jobs.simulate import simulate
from barrel_ocp.systems.elevation_axis import ElevationAxis, friction_impulse

MODEL = Path(__file__).resolve().parents[1] / "models" / "elevation_axis.toml"
DEG = math.pi / 180
NO_ROAD = {"road.amplitude": 0.0}


def hand_pressures():
    """Chamber pressures [Pa] balancing the static unbalance at theta = theta_r = 0
    (Appendix 3 / spec 4-5 values, computed here independently of the library):
    p_a A - p_b A = m_b g l_g / arm(0), p_a + p_b = p_s."""
    a, r, alpha_10 = 0.44, 1.05, 147 * DEG
    y = math.sqrt(a * a + r * r + 2 * a * r * math.cos(alpha_10))        # (2.8)
    arm = a * r * math.sin(alpha_10) / y                                  # (2.15)
    area = math.pi * (0.07**2 - 0.032**2) / 4
    p_load = 250.0 * 9.81 * 0.25 / arm / area
    p_s = 70e5
    return (p_s + p_load) / 2, (p_s - p_load) / 2


# ------------------------------------------------------------------ static equilibrium


def test_hand_calculation_matches_the_spec_numbers():
    pa, pb = hand_pressures()
    assert pa / 1e5 == pytest.approx(37.9, abs=0.05)
    assert pb / 1e5 == pytest.approx(32.1, abs=0.05)


def test_static_equilibrium_valve_centred_no_road():
    ax = ElevationAxis(dither=False, overrides=NO_ROAD)
    res = ax.run(1.0)
    pa, pb = hand_pressures()
    assert res.events == []
    assert {res.system.mode_names(m) for m in res.modes} == {"joint=stick"}
    th_r = res.state("joint.theta_r")
    assert np.max(np.abs(th_r - th_r[0])) <= 1e-12
    assert np.max(np.abs(res.value("barrel.flange.phi"))) <= 1e-12
    np.testing.assert_allclose(res.state("cylinder.p_a"), pa, rtol=1e-9)
    np.testing.assert_allclose(res.state("cylinder.p_b"), pb, rtol=1e-9)
    # the actuator torque carries the unbalance; the joint takes nothing
    np.testing.assert_allclose(res.value("crank.torque"), 250.0 * 9.81 * 0.25, rtol=1e-9)
    assert np.max(np.abs(res.value("joint.joint_torque"))) <= 1e-6


def test_friction_impulse_moves_the_locked_actuator_torque_by_T_c():
    """friction_impulse(theta_r) is the spool impulse that moves the actuator torque by
    T_c with the barrel locked to the hull. With every feedback gain and the
    disturbance feed-forward off, the only spool demand is the friction feed-forward's
    impulse at the start of the sine road (the hull accelerates from zero rate at
    t = 0); while the barrel stays stuck the actuator torque must follow
    T_c / friction_impulse times the integral of x3, in the direction that carries the
    friction of the relative motion to come (omega_r = -omega_h)."""
    off = {f"controller.{k}": 0.0
           for k in ("pos_kp", "pos_ki", "vel_kp", "vel_ki", "vel_kd", "k_vff", "k_dff")}
    ax = ElevationAxis(dither=False, overrides=off, dt=1e-4)
    kfc = friction_impulse(ax.values)
    assert 1e-9 < kfc < 1e-7                          # m s: a few um of spool for 10 ms
    res = ax.run(0.1, {"road.speed": 20 / 3.6, "controller.k_fc": kfc})
    t, x3, torque = res.t, res.state("valve.x3"), res.value("crank.torque")
    stuck = t < (res.events[0].t if res.events else t[-1])
    direction = int(-np.sign(res.value("road.alpha")[0]))
    # at the run's start: the road tilts the hull, theta_r(0) = -theta_h(0) = -6 mrad
    k0 = friction_impulse(ax.values, res.state("joint.theta_r")[0], direction)
    T_c = ax.values["joint.T_c"]
    impulse = np.concatenate([[0.0], np.cumsum(0.5 * (x3[1:] + x3[:-1]) * np.diff(t))])
    sel = stuck & (t > 0.02)
    assert sel.sum() > 100
    assert np.all(np.sign(impulse[sel]) == direction)
    np.testing.assert_allclose((torque - torque[0])[sel], T_c * impulse[sel] / k0, rtol=3e-3)
    assert k0 == pytest.approx(kfc, rel=0.1)          # the mean of both directions


# ------------------------------------------------------------------ initial state (7a)


@pytest.mark.parametrize("road, speed_kmh, dither", [
    ("sine", 40.0, False),            # the Appendix 3 road
    ("sine", 40.0, True),             # dither on: the spool starts on its periodic orbit
    ("iso8608:C:1", 40.0, False),     # a hull that pitches and accelerates at t = 0
])
def test_initial_state_is_at_rest(road, speed_kmh, dither):
    ax = ElevationAxis(road=road, dither=dither)
    p = ax.param_vector({"road.speed": speed_kmh / 3.6})
    x0 = ax.initial_state(p)
    names = ax.system.state_names
    fn = ax.integrator.fns(ax.system.initial_mode)
    U = ax.inputs(p, ax.integrator.grid(0.01))[0]     # the sampled road's, at t = 0
    u0 = np.zeros(0) if U is None else U[0]
    assert (U is None) == (road == "sine")
    xdot = dict(zip(names, np.array(fn.f(0.0, x0, p, u0)).ravel()))
    x = dict(zip(names, x0))
    vals = dict(zip(ax.system.value_names,
                    np.array(ax.integrator.value_function(
                        ax.system.initial_mode, ax.system.value_names)(0.0, x0, p, u0)).ravel()))
    assert vals["barrel.flange.phi"] == pytest.approx(0.0, abs=1e-15)     # on target
    assert x["joint.theta_r"] == pytest.approx(-vals["road.theta"], abs=1e-15)
    assert x["joint.omega_r"] == 0.0                                       # stuck to the hull
    assert xdot["joint.theta_r"] == 0.0 and xdot["joint.omega_r"] == 0.0
    assert x["cylinder.p_a"] + x["cylinder.p_b"] == pytest.approx(ax.values["valve.p_s"], rel=1e-12)
    if not dither:
        # valve centred: no flow, so the chamber pressures do not move
        assert abs(xdot["cylinder.p_a"]) <= 1e-6 and abs(xdot["cylinder.p_b"]) <= 1e-6
    if road == "sine":
        pa, pb = hand_pressures()
        # the sine's initial slope tilts the hull and so the unbalance a little: cos(theta_h)
        assert x["cylinder.p_a"] == pytest.approx(pa, rel=2e-3)


# ------------------------------------------------------------------ hard stops


def _check_inside(ax, res):
    th_r = res.state("joint.theta_r")
    y_p = res.value("crank.y_p")
    assert np.all(th_r <= ax.values["joint.theta_max"] + 1e-12)
    assert np.all(th_r >= ax.values["joint.theta_min"] - 1e-12)
    assert np.all(y_p >= 0.0) and np.all(y_p <= ax.values["cylinder.L_s"])


@pytest.mark.parametrize("step_rad, guard", [(0.5, "joint.hit_upper"), (-0.4, "joint.hit_lower")])
def test_step_command_beyond_the_stop(step_rad, guard):
    """A reference beyond the stop (+0.5 rad > +20 deg, -0.4 rad < -10 deg): the barrel
    reaches the stop, is held there and never passes it."""
    ax = ElevationAxis(reference="step", overrides={
        **NO_ROAD, "reference.step_rad": step_rad, "reference.step_time_s": 0.1,
        "reference.step_rise_s": 0.05})
    res = ax.run(1.0)
    assert guard in res.event_counts()
    _check_inside(ax, res)
    stop = ax.values["joint.theta_max" if step_rad > 0 else "joint.theta_min"]
    t_hit = next(e.t for e in res.events if e.guard == guard)
    after = res.t > t_hit
    assert np.all(res.state("joint.theta_r")[after] == stop)    # pushed into it, held there


def test_bump_drives_the_barrel_into_the_lower_stop():
    """A steep bump (point-contact hull) pitches the hull faster than the loop can follow."""
    ax = ElevationAxis(road="bump:0.8:6:5", hull="point")
    res = ax.run(3.0, {"road.speed": 20 / 3.6})
    assert "joint.hit_lower" in res.event_counts()
    _check_inside(ax, res)


def test_initial_state_beyond_a_stop_is_refused():
    """Spec 7a puts theta_r(0) = -theta_h(0); on a road pitching the hull by more than a
    stop at t = 0 (here 10.9 deg against the -10 deg stop) no on-target start exists."""
    ax = ElevationAxis(road="sine:3:100")          # peak slope 0.19 rad, at s = 0
    with pytest.raises(InputError, match="beyond the stops"):
        ax.run(0.1, {"road.speed": 40 / 3.6})


# ------------------------------------------------------------------ CLI


def cli(argv):
    """(exit code, stdout, stderr) of `barrel-ocp` with argv."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as e:          # argparse's own errors
            code = e.code
    return code, out.getvalue(), err.getvalue()


ISSUE_KEYS = {"speed_kmh", "duration_s", "road", "dff", "metrics", "metrics_no_dff", "events",
              "k_s_mm_per_rad_s", "gains", "build_s", "wall_s"}
METRIC_KEYS = {"peak_mrad", "rms_mrad", "peak_mil", "rms_mil", "settle_s"}


def test_cli_simulate_json_and_files(tmp_path):
    code, out, err = cli(["simulate", "--speed", "40", "--duration", "3", "--compare-dff",
                          "--json", "--out", str(tmp_path)])
    assert code == 0, err
    s = json.loads(out)                                  # nothing else on stdout
    assert ISSUE_KEYS <= set(s)
    assert set(s["metrics"]) == METRIC_KEYS and set(s["metrics_no_dff"]) == METRIC_KEYS
    assert set(s["events"]) == {"count", "by_kind"}
    assert s["events"]["count"] == sum(s["events"]["by_kind"].values())
    assert s["speed_kmh"] == 40 and s["duration_s"] == 3
    assert s["k_s_mm_per_rad_s"] == pytest.approx(7.73, abs=0.05)      # spec 7
    assert s["gains"]["vel_kp"] == 1.2 and s["gains"]["pos_kp"] == 5.0
    assert s["metrics"]["peak_mil"] == pytest.approx(s["metrics"]["peak_mrad"] * 1e-3 * 6400 / (2 * math.pi))
    # disturbance feed-forward lowers the error (thesis Figs. 52-59)
    assert s["metrics"]["peak_mrad"] < s["metrics_no_dff"]["peak_mrad"]
    assert s["metrics"]["rms_mrad"] < s["metrics_no_dff"]["rms_mrad"]
    for f in ("summary.json", "timeseries.csv", "timeseries.mat", "stabilization.png", "states.png"):
        assert (tmp_path / f).is_file() and (tmp_path / f).stat().st_size > 0, f
    assert json.loads((tmp_path / "summary.json").read_text()) == s
    head = (tmp_path / "timeseries.csv").read_text().splitlines()
    cols = head[0].split(",")
    for c in ("t_s", "theta_rad", "theta_r_rad", "omega_rad_s", "omega_h_rad_s", "x3_m",
              "p_a_Pa", "p_b_Pa", "F_N", "mode"):
        assert c in cols
    assert len(head) == 3001 + 1
    mat = scipy.io.loadmat(tmp_path / "timeseries.mat")
    assert mat["t_s"].size == 3001


def test_cli_without_compare_has_no_no_dff_metrics(tmp_path):
    code, out, err = cli(["simulate", "--speed", "20", "--duration", "2.5", "--settle", "1",
                          "--json", "--no-dither", "--out", str(tmp_path)])
    assert code == 0, err
    s = json.loads(out)
    assert "metrics_no_dff" not in s
    assert s["metrics"]["settle_s"] == 1.0


def _assert_refused(code, out, err, *needles):
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert out == ""
    for n in needles:
        assert n in err, err


@pytest.fixture
def gains_files(tmp_path):
    bad = tmp_path / "bad_gains.toml"
    bad.write_text("[gains]\nvel_kp = 1.0\nwarp_factor = 9.0\n")
    return {"missing": str(tmp_path / "no_such_gains.toml"), "unknown": str(bad)}


@pytest.mark.parametrize("args, needle", [
    (["--speed", "0"], "--speed"),
    (["--speed", "101"], "--speed"),
    (["--speed", "-5"], "--speed"),
    (["--speed", "abc"], "--speed"),
    (["--speed", "40", "--duration", "0"], "--duration"),
    (["--speed", "40", "--road", "foo"], "road"),
    (["--speed", "40", "--road", "iso8608:Z"], "road_class"),
    (["--speed", "40", "--road", "csv:/nonexistent"], "/nonexistent"),
    (["--speed", "40", "--hull", "banana"], "hull"),
    (["--speed", "40", "--gains", "@missing"], "not found"),
    (["--speed", "40", "--gains", "@unknown"], "warp_factor"),
    (["--speed", "40", "--duration", "2", "--settle", "2"], "--settle"),
    (["--speed", "40", "--duration", "2", "--settle", "5"], "--settle"),
    (["--speed", "40", "--road", "iso8608:C", "--peak-hull-rate", "0.01"], "--peak-hull-rate"),
])
def test_cli_refuses_invalid_options(args, needle, gains_files, tmp_path):
    args = [gains_files[a[1:]] if a.startswith("@") else a for a in args]
    code, out, err = cli(["simulate", *args, "--out", str(tmp_path / "out")])
    _assert_refused(code, out, err, needle)


def model_with(tmp_path, section, key, value):
    """A copy of the shipped model file with one parameter's value replaced."""
    text, cur, hit, lines = MODEL.read_text(), None, False, []
    for line in text.splitlines():
        m = re.match(r"\[(.+)\]\s*$", line)
        if m:
            cur = m.group(1)
        if cur == f"parameters.{section}" and re.match(rf"{key}\s*=\s*\{{\s*value\s*=", line):
            line, n = re.subn(r"value\s*=\s*[^,]+,", f"value = {value},", line, count=1)
            hit = n == 1
        lines.append(line)
    assert hit, (section, key)
    p = tmp_path / f"model_{section}_{key}.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


@pytest.mark.parametrize("section, key, value, needles", [
    ("cylinder", "beta", "-1.72e9", ["cylinder.beta", "> 0"]),          # bulk modulus
    ("barrel", "J", "-500.0", ["barrel.J", "> 0"]),                      # inertia
    ("cylinder", "dd", "-2e-3", ["cylinder.dd", ">= 0"]),                # dead volumes
    ("cylinder", "A_a", "-3e-3", ["cylinder.A_a", "> 0"]),
    ("valve", "p_s", "-70.0", ["valve.p_s", "> 0"]),
    ("crank", "y_c", "0.7", ["crank.y_c", "must lie in"]),               # Appendix 3: piston leaves
    ("crank", "alpha_10", "175.0", ["crank.alpha_10"]),                  # dead centre in the travel
    ("cylinder", "beta", '"stiff"', ["cylinder.beta", "not a number"]),
])
def test_cli_refuses_invalid_model_files(section, key, value, needles, tmp_path):
    path = model_with(tmp_path, section, key, value)
    code, out, err = cli(["simulate", "--speed", "40", "--duration", "1", "--settle", "0.5",
                          "--model", str(path), "--out", str(tmp_path / "out")])
    _assert_refused(code, out, err, *needles)


def test_cli_refuses_malformed_toml(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text(MODEL.read_text().replace("[parameters.valve]", "[parameters.valve", 1))
    code, out, err = cli(["simulate", "--speed", "40", "--model", str(bad),
                          "--out", str(tmp_path / "out")])
    _assert_refused(code, out, err, "malformed TOML")


def test_cli_refuses_missing_model_file(tmp_path):
    code, out, err = cli(["simulate", "--speed", "40", "--model", str(tmp_path / "nope.toml"),
                          "--out", str(tmp_path / "out")])
    _assert_refused(code, out, err, "not found")


def test_geometry_message_names_the_model_file_parameter(tmp_path):
    path = model_with(tmp_path, "cylinder", "L_s", "0.05")
    code, out, err = cli(["simulate", "--speed", "40", "--duration", "1", "--settle", "0.5",
                          "--model", str(path), "--out", str(tmp_path / "out")])
    _assert_refused(code, out, err, "cylinder.L_s")


def test_library_dff_lowers_the_error_at_20_kmh():
    rep = simulate(20, 3.0, compare_dff=True, settle_s=1.0, dither=False)
    assert rep.summary["metrics"]["peak_mrad"] < rep.summary["metrics_no_dff"]["peak_mrad"]


@pytest.mark.parametrize("hull, n_inputs, duration", [("rigid", 13, 0.4), ("suspended", 43, 0.25)])
def test_sampled_iso_road_runs_as_the_exact_road(hull, n_inputs, duration):
    """ISO 8608 class B at 40 km/h on the rigid hull (two contacts) and the suspended hull
    (seven stations), with CVODES at rtol 1e-10: the
    axis with the road as sampled signals (the default) and with its exact harmonic sum
    give the same events and the same barrel angle to 2e-8 of its size (at the default
    rtol their difference is the integrator's own, 3e-6); the run reports
    the interpolation bound; sensitivities with respect to the road's speed (which the
    samples depend on) are refused with the way out."""
    from barrel_ocp.jobs.simulate import road_overrides
    runs = []
    for sampled in (True, False):
        ax = ElevationAxis(road="iso8608:B:4", hull=hull, sampled_road=sampled, rtol=1e-10,
                           atol=1e-12)
        assert (ax.system.sampled_road is not None) == sampled
        assert len(ax.system.input_names) == (n_inputs if sampled else 0)
        runs.append((ax, ax.run(duration, road_overrides(ax, 40.0))))
    (a, ra), (b, rb) = runs
    assert 0 < ra.stats["road_sample_error_bound_m"] < 1e-11
    assert [(e.guard, e.mode_after) for e in ra.events] == \
        [(e.guard, e.mode_after) for e in rb.events]
    assert all(abs(x.t - y.t) < 1e-6 for x, y in zip(ra.events, rb.events))
    th_a, th_b = ra.value("barrel.flange.phi"), rb.value("barrel.flange.phi")
    assert np.abs(th_a - th_b).max() < 2e-8 * np.abs(th_b).max()
    assert np.allclose(ra.value("road.omega"), rb.value("road.omega"), rtol=0, atol=1e-9)
    with pytest.raises(InputError, match="road.speed.*sampled_road=False"):
        a.run(0.01, road_overrides(a, 40.0), sens=["road.speed"])
