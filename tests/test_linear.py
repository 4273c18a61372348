"""Linear analysis: exact linearisation of the open-loop plant and the closed
loop, fits of the orders of (3.2)-(3.3), the derived feed-forward, margins, the LPFB
study, simulated sine tests and the `bode` CLI. The assertions are physics (hand
formulas, cancellations, signs), not snapshots of the numbers."""

import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from barrel_ocp import cli
from barrel_ocp.analysis import closed_loop as cloop
from barrel_ocp.analysis import fitting, frequency, margins, modal, sweep
from barrel_ocp.analysis import linearize as lin
from barrel_ocp.config import thesis
from barrel_ocp.jobs.bode import BODE_KEYS
from barrel_ocp.systems.operating_point import LINEAR_OVERRIDES
from barrel_ocp.errors import InputError
from barrel_ocp.systems.elevation_axis import ElevationAxis

TWO_PI = 2 * math.pi


@pytest.fixture(scope="module")
def axis():
    return ElevationAxis()


@pytest.fixture(scope="module")
def plant(axis):
    return lin.open_loop_plant(axis)


def _run(args, capsys):
    try:
        code = cli.main(args)
    except SystemExit as e:                           # argparse's own usage errors
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


# ------------------------------------------------------------------ plant linearisation


def test_locked_valve_resonance_is_the_hand_formula(plant):
    """Spool held at 0: the flows are only the linearised orifice terms, which vanish at
    x3 = 0, so the barrel sits on the oil columns' spring k_rot = beta (A_a^2/V_a +
    A_b^2/V_b) arm^2; the crank's geometric stiffness F d(arm)/d(theta_r) is the only
    other (tiny) spring and the viscous b the only damping."""
    v = plant.values
    i_pa = plant.state_names.index("cylinder.p_a")
    assert plant.A[i_pa, i_pa] == 0.0                  # no flow-pressure coefficient at null
    lock = modal.locked_valve_modes(plant)
    assert lock["freq_hz"] == pytest.approx(lock["hand_freq_hz"], rel=1e-4)
    assert lock["freq_hz"] == pytest.approx(lock["hand_exact_freq_hz"], rel=1e-9)
    k = lock["k_rot"] - lock["k_geom"]
    assert lock["damping"] == pytest.approx(v["joint.b"] / (2 * math.sqrt(k * v["barrel.J"])),
                                            rel=1e-6)
    assert 20 < lock["freq_hz"] < 35                   # spec 4: about 28 Hz at theta_r = 0


def test_operating_point_is_an_equilibrium_and_gu_dc_is_unity(plant):
    """The mean of the raising and lowering one-sided spool gains is the k_s definition
    (spec 7), so G_u(0) = 1 (0 dB) up to the viscous and geometric terms; the hull's
    motion is passed through at DC by the locked oil column: G_d(0) = 1."""
    w = np.array([1e-3])
    assert abs(plant.Gu(w)[0]) == pytest.approx(1.0, abs=1e-3)
    assert abs(plant.Gd(w)[0]) == pytest.approx(1.0, abs=1e-6)


def test_plant_matches_the_closed_loop_plant_block(axis, plant):
    """The plant-only composition and the assembled axis are the same equations: the
    rows of the joint and cylinder states agree (the valve rows differ: the controller
    drives the spool in the closed loop)."""
    cl = cloop.closed_loop(axis)
    A_cl = cl.A()
    rows = ["joint.theta_r", "joint.omega_r", "cylinder.p_a", "cylinder.p_b"]
    cols = rows + ["valve.x3", "valve.v3"]
    ip = lambda names: [plant.state_names.index(n) for n in names]
    ic = lambda names: [cl.state_names.index(n) for n in names]
    a = plant.A[np.ix_(ip(rows), ip(cols))]
    b = A_cl[np.ix_(ic(rows), ic(cols))]
    assert_allclose(b, a, rtol=1e-12, atol=1e-12 * np.abs(a).max())
    others = [n for n in cl.state_names if n not in cols]
    assert np.all(A_cl[np.ix_(ic(rows), ic(others))] == 0)


def test_linearise_refuses_unknown_names(plant):
    s = plant.system
    with pytest.raises(InputError, match="unknown input"):
        lin.state_space(s, plant.p, plant.x_op, None, ("hull.nope",), ())
    with pytest.raises(InputError, match="unknown output"):
        lin.state_space(s, plant.p, plant.x_op, None, (), ("nope.w",))


def test_gd_peak_is_the_hydraulic_resonance(plant):
    res = frequency.resonance(plant)
    lock = modal.locked_valve_modes(plant)
    assert res["freq_hz"] == pytest.approx(lock["freq_hz"], rel=1e-6)
    # an almost undamped pair: the peak is about 1/(2 zeta) above the static gain
    assert res["db"] == pytest.approx(20 * math.log10(1 / (2 * res["damping"])), abs=1.0)


# ------------------------------------------------------------------ fits and G_ff


class _TF:
    """A 'plant' given by transfer functions (what fit_plant reads)."""

    def __init__(self, gu, gd):
        self.gu, self.gd = gu, gd

    def Gu(self, w):
        return frequency.tf_eval(*self.gu, w)

    def Gd(self, w):
        return frequency.tf_eval(*self.gd, w)


def test_fit_pipeline_reproduces_known_rational_functions_and_3_5():
    """Samples of the thesis's own (3.2)-(3.3) go through the project's pipeline
    (fit_plant, gff_from_fit): the fits return them exactly and G_ff is (3.5)."""
    fit = fitting.fit_plant(_TF(thesis.THESIS_GU, thesis.THESIS_GD))
    den = np.array(thesis.THESIS_DEN4) / thesis.THESIS_DEN4[-1]
    assert_allclose(fit["Gu"]["den"], den, rtol=1e-7)
    assert_allclose(fit["Gu"]["num"], np.array(thesis.THESIS_GU[0]) / 36100.0, rtol=1e-7)
    assert_allclose(fit["Gd"]["num"], np.array(thesis.THESIS_GD[0]) / 36100.0, rtol=1e-7)
    assert fit["Gu"]["err_max"] < 1e-9 and fit["Gd"]["err_max"] < 1e-9
    num, den_ff, added = fitting.gff_from_fit(fit, 700.0)
    tn, td = thesis.THESIS_GFF
    assert added == 2
    assert_allclose(num, -np.array(tn) / td[-1], rtol=2e-3)      # (3.5) is rounded to 4 digits
    assert_allclose(den_ff, np.array(td) / td[-1], rtol=2e-3)


def test_model_fits_are_exact(plant):
    fit = fitting.fit_plant(plant)
    assert fit["Gu"]["err_max"] < 1e-8 and fit["Gd"]["err_max"] < 1e-8
    # G_d shares the denominator, whose roots are the valve's two real poles and the
    # hydraulic pair
    f = np.sort(np.abs(fit["Gu"]["poles"])) / TWO_PI
    lock = modal.locked_valve_modes(plant)
    assert f[-2] == pytest.approx(lock["freq_hz"], rel=1e-6) or f[-3] == pytest.approx(
        lock["freq_hz"], rel=1e-6)
    K, T = plant.values["valve.K"], plant.values["valve.T"]
    valve = np.sort(np.abs(np.roots([T, 1.0, K])))
    assert_allclose(np.sort(np.abs(fit["Gu"]["poles"]))[[0, 3]], valve, rtol=1e-6)


def test_derived_gff_cancels_the_disturbance_below_the_added_poles(axis, plant):
    g = fitting.derived_gff(axis, 700.0)
    num, den = g["num"], g["den"]
    assert len(num) == 4 and len(den) == 4 and den[-1] == 1.0
    p = g["params"]
    d3, d2, d1, d0 = (p[f"controller.gff_d{i}"] for i in (3, 2, 1, 0))
    assert d3 > 0 and d0 > 0 and d2 * d1 > d3 * d0           # realisable, stable (Hurwitz)
    assert all(r.real < 0 for r in np.roots(den))
    assert g["check_rel_err_max"] < 1e-9                     # exactly -G_d/G_u before the poles
    w = TWO_PI * np.array([0.1, 0.5, 1.0, 3.0, 10.0])
    resid = np.abs(frequency.tf_eval(num, den, w) * plant.Gu(w) + plant.Gd(w)) / np.abs(plant.Gd(w))
    # what is left is the roll-off of the k added poles: |1 - (1 + jw/700)^-k| ~ k w/700
    k = g["poles_added"]
    assert np.all(resid < 1.05 * np.abs(1 - (1 + 1j * w / 700) ** -k))
    assert resid[0] < 3e-3                                   # 0.1 Hz: 3 w/700 = 2.7e-3
    # controller convention: it subtracts k_dff P omega_hull with P = -G_ff (DC gain +1)
    assert p["controller.gff_n0"] / d0 == pytest.approx(1.0, rel=1e-3)


def test_simulate_with_derived_dff_builds_and_runs():
    ax = ElevationAxis(dff="derived")
    g = fitting.derived_gff(ax, 700.0)
    for k, v in g["params"].items():
        assert ax.values[k] == pytest.approx(v, rel=1e-12)
    res = ax.run(0.5, {"road.speed": 40 / 3.6})
    e = res.value("barrel.flange.phi")
    assert np.all(np.isfinite(e)) and np.max(np.abs(e)) < 1e-3


# ------------------------------------------------------------------ closed loop


def test_closed_loop_damping_with_table2_gains(axis):
    """Table 2 gains, Coulomb friction off: every non-structural mode is stable and the
    least damped one is the hydraulic mode near its open-loop frequency, damped only a
    little by the velocity loop (spec: about 0.016). The two structural zero modes are
    named and excluded."""
    m = cloop.closed_loop(axis).modal()
    lock = modal.locked_valve_modes(lin.open_loop_plant(axis))
    assert 0.002 < m["min_damping"] < 0.05
    assert m["least_damped_mode"] == "hydraulic/barrel"
    assert m["least_damped_hz"] == pytest.approx(lock["freq_hz"], rel=0.15)
    assert m["unstable"] == 0
    names = " | ".join(z["name"] for z in m["zero_modes"])
    assert len(m["zero_modes"]) == 2
    assert "mean chamber pressure" in names and "I_pos" in names
    fast = cloop.closed_loop_damping_of(axis)
    assert fast["min_damping"] == pytest.approx(m["min_damping"], rel=1e-9)


def test_closed_loop_operating_point_is_the_axis_initial_state(axis):
    cl = cloop.closed_loop(axis)
    p = cl.p_of()
    x_cl = np.array(cl.x_fn(p)).ravel()
    x_ax = axis.initial_state(axis.param_vector(LINEAR_OVERRIDES))
    assert_allclose(x_cl, x_ax, rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(np.array(cl.f_fn(p)).ravel() / cl.nominal)) < 1e-9


def test_damping_gradient_matches_finite_differences(axis):
    names = ["controller.vel_kp", "controller.vel_ki", "controller.pos_kp"]
    r = cloop.closed_loop_damping_of(axis, wrt=names)
    for n in names:
        h = 1e-5 * max(1.0, abs(axis.values[n]))
        zp = cloop.closed_loop_damping_of(axis, {n: axis.values[n] + h})["min_damping"]
        zm = cloop.closed_loop_damping_of(axis, {n: axis.values[n] - h})["min_damping"]
        assert r["grad"][n] == pytest.approx((zp - zm) / (2 * h), rel=1e-4, abs=1e-9)


def test_velocity_loop_gain_margin_is_where_the_loop_goes_unstable(axis):
    m = margins.loop_margins_of(axis, "velocity")
    g = 10 ** (m["gm_min_db"] / 20)
    ov = lambda k: {"controller.vel_kp": 1.2 * k, "controller.vel_ki": 5.0 * k}
    assert cloop.closed_loop_damping_of(axis, ov(0.97 * g))["min_damping"] > 0
    assert cloop.closed_loop_damping_of(axis, ov(1.03 * g))["min_damping"] < 0


@pytest.mark.parametrize("which", ["velocity", "position"])
def test_loop_margins_agree_with_python_control(axis, which):
    """The project's margins of its own loops (grid refined at the lightly damped poles,
    crossings interpolated) against python-control's, which solves for the crossings of
    the same state space exactly: the velocity loop's three gain crossovers (one on each
    side of the hydraulic resonance) and its phase crossover, the position loop's one of
    each. The grid's resolution near the resonance (0.46 % steps) bounds the agreement."""
    import control
    from test_lti import assert_margins_match_control
    m = margins.loop_margins_of(axis, which)
    _, A, B, C, D = margins.loop_state_space(axis, which)
    assert len(m["gc_f_hz"]) == (3 if which == "velocity" else 1) and len(m["pc_f_hz"]) == 1
    assert_margins_match_control(m, control.ss(A, -B, C, -D), 1e3, rel_f=1e-4, gm_db=1e-3,
                                 pm_deg=0.02)


def test_thesis_pressure_feedback_removes_damping(axis):
    """Spec 3: with this valve's lag at the resonance, the thesis's k_pf = 1e-10 m/Pa
    makes the plant's hydraulic mode unstable for all three taus; reversed in sign it
    adds damping."""
    st = margins.lpfb_study(axis, k_pf=[-1e-10, 0.0, 1e-10])
    for lab in st["taus"]:
        neg, off, pos = st["plant_damping"][lab]
        assert pos < 0 < off < neg
        assert st["thesis"][lab]["plant_damping"] < 0
        assert st["closed_damping"][lab][2] < st["closed_damping"][lab][1]
    assert st["thesis"]["Section 4.1"]["closed_unstable"]
    assert st["thesis"]["Appendix 3"]["closed_unstable"]


def test_hull_driven_closed_loop_and_feed_forward_rejection(axis):
    """The closed loop with the hull as an input is the axis's own closed loop (same A on
    the axis's states), its barrel angle follows the hull at no frequency at DC (position
    loop), and the derived G_ff, exact -G_d/G_u but for the gyro's lag and the added poles,
    rejects the hull's motion far better than none at low frequency."""
    A, B, C, D = cloop.closed_loop_disturbance(axis, outputs=("barrel.flange.phi",))
    A_cl = cloop.closed_loop(axis).A()
    n = A_cl.shape[0]
    assert_allclose(A[:n, :n], A_cl, rtol=1e-12, atol=1e-12 * np.abs(A_cl).max())
    g = fitting.derived_gff(axis, 700.0)["params"]
    w = TWO_PI * np.array([0.5, 1.0])
    H = lambda ov: np.abs(frequency.freqresp_ss(*cloop.closed_loop_disturbance(
        axis, ov, outputs=("barrel.flange.phi",)), w)[0, 0])
    assert np.all(H(g) < 0.1 * H({"controller.k_dff": 0.0}))


# ------------------------------------------------------------------ sweeps


@pytest.mark.parametrize("which", ["Gu", "Gd"])
def test_small_signal_sweep_agrees_with_the_linearisation(plant, which):
    """Below, near and above the hydraulic mode: the sine tests' inputs are reduced so the
    chambers stay far from vacuum, where the nonlinear model is the linear one."""
    for f in (1.0, 6.0, 13.0, 20.0, 36.0):
        r = sweep.sweep_point(plant, f, which, cycles=3)
        H = (plant.Gu if which == "Gu" else plant.Gd)(np.array([TWO_PI * f]))[0]
        assert r["db"] == pytest.approx(20 * math.log10(abs(H)), abs=0.5)
        dph = (r["phase_deg"] - math.degrees(np.angle(H)) + 180) % 360 - 180
        assert abs(dph) < 5.0


# ------------------------------------------------------------------ linear models out


W_CHECK = TWO_PI * np.array([0.1, 1.0, 5.0, 20.0, 27.0, 60.0])


def test_to_control_gives_the_projects_response_with_names(plant):
    sys = plant.to_control()
    H = sys(1j * W_CHECK)                                   # (outputs, inputs, w)
    assert_allclose(H[0, 0], plant.Gu(W_CHECK), rtol=1e-9)
    assert_allclose(H[0, 1], plant.Gd(W_CHECK), rtol=1e-9)
    assert sys.state_labels == [n.replace(".", "_") for n in plant.state_names]
    assert sys.input_labels == ["command_u", "hull_omega"]
    assert sys.output_labels == ["barrel_flange_w"]


def test_to_scipy_gives_the_projects_response(plant):
    """scipy's response goes through its own zero-pole form, so away from the 1e-6-damped
    resonance (27.58 Hz)."""
    import scipy.signal
    ss = plant.to_scipy()
    w = W_CHECK[W_CHECK != TWO_PI * 27.0]
    for k, G in enumerate((plant.Gu, plant.Gd)):
        one = scipy.signal.StateSpace(ss.A, ss.B[:, [k]], ss.C, ss.D[:, [k]])
        _, H = scipy.signal.freqresp(one, w)
        assert_allclose(H, G(w), rtol=1e-6)


def test_to_control_without_python_control_is_a_one_line_error(plant, monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "control", None)
    with pytest.raises(ImportError, match="pip install control") as ei:
        plant.to_control()
    assert "\n" not in str(ei.value)


def test_bode_export_reproduces_the_summary_responses(tmp_path, capsys):
    """`bode --export`: the .mat's A, B, C, D give the summary's G_u and G_d at 1, 5 and
    20 Hz to 1e-6, G_u and G_d near DC are 1 (k_s is the inverse of the steady rate gain;
    the locked oil column carries the hull's motion), its G_u and G_d fits give the same
    responses, and its G_ff cancels G_d through G_u up to exactly the roll-off of the
    added poles."""
    import scipy.io
    path = tmp_path / "lin.mat"
    code, stdout, _ = _run(["bode", "--json", "--no-plots", "--out", str(tmp_path / "o"),
                            "--export", str(path)], capsys)
    assert code == 0
    d = json.loads(stdout)
    m = scipy.io.loadmat(path)
    A, B, C, D = m["A"], m["B"], m["C"], m["D"]
    n = A.shape[0]
    assert B.shape == (n, 2) and C.shape == (1, n) and D.shape == (1, 2)
    names = lambda key: [str(c[0]) for c in m[key].ravel()]   # noqa: E731
    assert names("input_names") == ["command.u", "hull.omega"]
    assert names("output_names") == ["barrel.flange.w"] and len(names("state_names")) == n
    tab = d["table1"]
    at = [tab["freq_hz"].index(f) for f in (1.0, 5.0, 20.0)]
    s = 1j * TWO_PI * np.array([1.0, 5.0, 20.0])
    H = np.array([C @ np.linalg.solve(sk * np.eye(n) - A, B) + D for sk in s])[:, 0, :]
    for k, key in enumerate(("Gu", "Gd")):
        db, deg = np.array(tab[f"{key}_db"])[at], np.array(tab[f"{key}_phase_deg"])[at]
        assert_allclose(H[:, k], 10 ** (db / 20) * np.exp(1j * np.radians(deg)), rtol=1e-6)
        fit = np.polyval(m[f"{key}_num"].ravel(), s) / np.polyval(m[f"{key}_den"].ravel(), s)
        assert_allclose(fit, H[:, k], rtol=1e-6)
    s0 = 1j * TWO_PI * 1e-3                         # near DC (A has structural zero modes)
    H0 = (C @ np.linalg.solve(s0 * np.eye(n) - A, B) + D)[0]
    assert abs(H0[0]) == pytest.approx(1.0, abs=1e-3) and abs(H0[1]) == pytest.approx(1.0, abs=1e-6)
    gff = np.polyval(m["Gff_num"].ravel(), s) / np.polyval(m["Gff_den"].ravel(), s)
    roll = 1 - (s / float(m["Gff_pole_rad_s"][0, 0]) + 1) ** -d["G_ff"]["poles_added"]
    assert_allclose(gff * H[:, 0] + H[:, 1], H[:, 1] * roll, rtol=1e-6)


def test_bode_export_bad_path_exits_2(tmp_path, capsys):
    for bad in (tmp_path / "lin.txt", tmp_path / "no" / "lin.mat"):
        code, stdout, err = _run(["bode", "--out", str(tmp_path / "o"), "--export", str(bad)],
                                 capsys)
        assert code == 2 and stdout == "" and len(err.strip().splitlines()) == 1


# ------------------------------------------------------------------ CLI


def test_bode_cli_json_keys_and_outputs(tmp_path, capsys):
    out = tmp_path / "bode"
    code, stdout, _ = _run(["bode", "--json", "--out", str(out)], capsys)
    assert code == 0
    d = json.loads(stdout)
    assert tuple(d) == BODE_KEYS
    assert set(d["table1"]) >= {"freq_hz", "Gu_db", "Gd_db"}
    assert set(d["Gd_peak"]) >= {"freq_hz", "db"}
    assert set(d["fit"]["Gu"]) >= {"num", "den"} and set(d["fit"]["Gd"]) >= {"num", "den"}
    assert set(d["G_ff"]) >= {"num", "den"}
    assert {"min_damping", "least_damped_hz", "velocity_loop", "position_loop"} <= set(d["margins"])
    assert len(d["table1"]["freq_hz"]) == len(thesis.TABLE1_FREQ_HZ)
    assert d["Gd_peak"]["freq_hz"] == pytest.approx(d["Gd_peak"]["locked_valve"]["freq_hz"], rel=1e-6)
    for f in ("summary.json", "bode.png", "gff.png", "lpfb.png"):
        assert (out / f).is_file()
    assert json.loads((out / "summary.json").read_text()) == d


@pytest.mark.parametrize("opts", [["--method", "nope"], ["--pole", "0"], ["--pole", "nan"],
                                  ["--freqs", "1,x"], ["--freqs", "-2"],
                                  ["--model", "/no/such/model.toml"]])
def test_bode_cli_bad_options_exit_2(tmp_path, capsys, opts):
    code, stdout, err = _run(["bode", "--json", "--out", str(tmp_path / "o")] + opts, capsys)
    assert code == 2
    assert stdout == ""
    assert len(err.strip().splitlines()) == 1
