"""Linear-systems numerics of barrel_ocp.analysis (responses, fits, feed-forward, damping,
margins) against known answers."""


import control
import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose
from scipy.optimize import brentq

from barrel_ocp.analysis import fitting, frequency, margins, modal

# Thesis (3.2), (3.3), (3.5)
GD_NUM = [0.08469, 18.92, 796.8, 36100.0]
DEN4 = [0.0004, 0.04032, 16.41, 638.4, 36100.0]
GU_NUM = [680.0, 35360.0]
GFF_DEN_35 = [0.001388, 2.015, 781.0, 35360.0]

W_FIT = 2 * np.pi * np.logspace(-1, 2, 200)  # 0.1 .. 100 Hz


def _norm(num, den):
    num, den = np.asarray(num, float), np.asarray(den, float)
    return num / den[-1], den / den[-1]


@pytest.mark.parametrize("num", [GD_NUM, GU_NUM], ids=["Gd_3.2", "Gu_3.3"])
def test_fit_recovers_thesis_tf_exactly(num):
    H = frequency.tf_eval(num, DEN4, W_FIT)
    n_num = len(num) - 1
    fn, fd, info = fitting.fit_tf(W_FIT, H, n_num, 4)
    en, ed = _norm(num, DEN4)
    assert_allclose(fn, en, rtol=1e-6)
    assert_allclose(fd, ed, rtol=1e-6)
    assert fd[-1] == 1.0
    assert info["converged"]
    assert info["err_max"] < 1e-8
    assert_allclose(np.sort_complex(info["poles"]), np.sort_complex(np.roots(DEN4)), rtol=1e-6)


def test_fit_weighted_and_noisy():
    rng = np.random.default_rng(0)
    H = frequency.tf_eval(GD_NUM, DEN4, W_FIT)
    Hn = H * (1 + 1e-4 * (rng.standard_normal(H.size) + 1j * rng.standard_normal(H.size)))
    fn, fd, info = fitting.fit_tf(W_FIT, Hn, 3, 4, weight=np.ones(W_FIT.size))
    assert info["err_rms"] < 1e-3
    # the ~29 Hz resonance survives
    assert_allclose(np.sort(np.abs(info["poles"])), np.sort(np.abs(np.roots(DEN4))), rtol=1e-2)


def test_freqresp_ss_matches_tf_eval():
    A, B, C, D = scipy.signal.tf2ss(GD_NUM, DEN4)
    H = frequency.freqresp_ss(A, B, C, D, W_FIT)
    assert H.shape == (1, 1, W_FIT.size)
    assert_allclose(H[0, 0], frequency.tf_eval(GD_NUM, DEN4, W_FIT), rtol=1e-10)
    # biproper case: D term
    A, B, C, D = scipy.signal.tf2ss([2.0, 3.0], [1.0, 5.0])
    assert_allclose(D, [[2.0]])
    assert_allclose(frequency.freqresp_ss(A, B, C, D, W_FIT)[0, 0], frequency.tf_eval([2, 3], [1, 5], W_FIT), rtol=1e-12)


def test_freqresp_ss_mimo():
    rng = np.random.default_rng(1)
    n, m, p = 40, 2, 3
    A = rng.standard_normal((n, n)) - 8 * np.eye(n)
    B, C, D = rng.standard_normal((n, m)), rng.standard_normal((p, n)), rng.standard_normal((p, m))
    w = np.logspace(-1, 3, 500)
    H = frequency.freqresp_ss(A, B, C, D, w)
    assert H.shape == (p, m, w.size)
    k = 123
    ref = C @ np.linalg.solve(1j * w[k] * np.eye(n) - A, B) + D
    assert_allclose(H[:, :, k], ref, rtol=1e-12)


def test_freqresp_ss_on_a_pole_is_inf():
    A, B, C, D = scipy.signal.tf2ss([1.0], [1.0, 1.0, 0.0])  # 1/(s(s+1))
    H = frequency.freqresp_ss(A, B, C, D, [0.0, 1.0])
    assert np.isinf(abs(H[0, 0, 0]))
    assert_allclose(H[0, 0, 1], 1 / (1j * (1j + 1)))


def test_feedforward_reproduces_thesis_3_5():
    num, den = fitting.feedforward_from(GD_NUM, DEN4, GU_NUM, DEN4, pole_rad_s=700.0)
    en, ed = _norm(-np.asarray(GD_NUM), GFF_DEN_35)
    assert_allclose(num, en, rtol=1e-6)
    # the thesis rounds 680/700^2 to 0.001388
    assert_allclose(den, ed, rtol=1e-3)
    assert_allclose(np.polyval(den, 0.0), 1.0)
    assert_allclose(np.sort(np.roots(den).real), [-700.0, -700.0, -35360 / 680], rtol=1e-6)


@pytest.mark.parametrize("extra", [None, 300.0], ids=["thesis", "distinct_dens"])
def test_feedforward_cancels_disturbance(extra):
    # with a distinct G_u denominator only part of the ratio cancels, and 3 poles are added
    gu_den = DEN4 if extra is None else np.polymul(DEN4, [1 / extra, 1.0])
    num, den = fitting.feedforward_from(GD_NUM, DEN4, GU_NUM, gu_den, pole_rad_s=700.0)
    assert len(den) == len(num)  # made proper: deg den == deg num after adding poles
    n_added = 2 if extra is None else 3
    w = 2 * np.pi * np.logspace(-1, 1, 60)  # 0.1 .. 10 Hz, well below 700 rad/s
    s = 1j * w
    Gd = frequency.tf_eval(GD_NUM, DEN4, w)
    resid = frequency.tf_eval(num, den, w) * frequency.tf_eval(GU_NUM, gu_den, w) + Gd
    # exactly the roll-off of the added poles: G_d (1 - 1/(s/700 + 1)^n) ...
    assert_allclose(resid, Gd * (1 - (s / 700 + 1) ** -n_added), rtol=1e-8, atol=1e-12)
    # ... which is small well below them (~ n w / 700)
    low = w < 2 * np.pi * 1.0
    assert np.max(np.abs(resid[low]) / np.abs(Gd[low])) < n_added * 2 * np.pi / 700 * 1.01


def test_damping_second_order():
    zeta0, wn0 = 0.3, 12.0
    lam = np.roots([1.0, 2 * zeta0 * wn0, wn0**2])
    zeta, wn = modal.damping(np.concatenate([lam, [-3.0, 2.0, 0.0]]))
    assert_allclose(zeta[:2], [zeta0, zeta0], rtol=1e-12)
    assert_allclose(wn[:2], [wn0, wn0], rtol=1e-12)
    assert_allclose(zeta[2:4], [1.0, -1.0])
    assert_allclose(wn[2:], [3.0, 2.0, 0.0])
    assert np.isnan(zeta[4])


def test_modal_analysis_excludes_zero_modes():
    zeta0, wn0 = 0.05, 2 * np.pi * 29.0
    A = np.zeros((4, 4))
    A[:2, :2] = [[0.0, 1.0], [-(wn0**2), -2 * zeta0 * wn0]]
    A[2, 2] = -50.0
    A[3, 0] = 1.0  # pure integrator of state 0: structural zero mode
    r = modal.modal_analysis(A, ["x", "v", "f", "i"])
    assert_allclose(r["min_damping"], zeta0, rtol=1e-9)
    assert_allclose(r["least_damped_hz"], 29.0, rtol=1e-9)
    assert_allclose(r["least_damped_eig"].imag, wn0 * np.sqrt(1 - zeta0**2), rtol=1e-9)
    assert len(r["zero_modes"]) == 1 and r["zero_modes"][0]["abs_rad_s"] <= modal.ZERO_TOL
    assert r["zero_modes"][0]["name"] == "zero mode of i"
    assert len(r["eigs"]) == 4 and r["unstable"] == 0
    assert [p["damping"] for p in r["poles"]] == pytest.approx([zeta0, 1.0])


def test_margins_textbook_loop():
    K = 2.0
    w = np.logspace(-2, 2, 4000)
    L = K / (1j * w * (1j * w + 1) * (1j * w + 2))
    m = margins.loop_margins(w, L)
    assert len(m["gm_db"]) == 1 and len(m["pm_deg"]) == 1
    assert_allclose(m["gm_min_db"], 20 * np.log10(6 / K), rtol=1e-4)
    assert_allclose(m["gm_min_f_hz"], np.sqrt(2) / (2 * np.pi), rtol=1e-4)
    wc = brentq(lambda x: x**2 * (x**2 + 1) * (x**2 + 4) - K**2, 1e-3, 10)
    pm = 180 - 90 - np.degrees(np.arctan(wc) + np.arctan(wc / 2))
    assert_allclose(m["gc_f_hz"][0], wc / (2 * np.pi), rtol=1e-4)
    assert_allclose(m["pm_min_deg"], pm, rtol=1e-4)


def test_margins_unstable_gain_and_note():
    K = 10.0  # above the critical gain 6: negative margins
    w = np.logspace(-2, 2, 4000)
    m = margins.loop_margins(w, K / (1j * w * (1j * w + 1) * (1j * w + 2)))
    assert_allclose(m["gm_min_db"], 20 * np.log10(6 / K), rtol=1e-4)
    assert m["pm_min_deg"] < 0
    assert margins.margins_note(0) == ""
    assert "Nyquist" in margins.margins_note(2)


def test_margins_no_crossing():
    w = np.logspace(-2, 2, 200)
    m = margins.loop_margins(w, 0.5 / (1j * w + 1))
    assert m["gm_db"] == [] and m["pm_deg"] == []
    assert np.isnan(m["gm_min_db"]) and np.isnan(m["pm_min_deg"])


# Textbook loops: type 1 with a real pole pair (stable and unstable gain), a lightly damped
# resonance (three gain crossovers), a conditionally stable type-3 loop (two phase
# crossovers), and a lead-lag loop with no phase crossover.
LOOPS = {
    "type1_K2": ([2.0], np.polymul([1, 1, 0], [1, 2])),
    "type1_K10": ([10.0], np.polymul([1, 1, 0], [1, 2])),
    "resonant": (np.polymul([50.0], [1 / 20, 1]),
                 np.polymul(np.polymul([1, 0], [1 / 5, 1]), [1 / 100**2, 2 * 0.02 / 100, 1])),
    "conditional": (np.polymul([30.0], np.polymul([1, 1], [1, 1])),
                    np.polymul([1, 0, 0, 0], np.polymul([1 / 20, 1], [1 / 20, 1]))),
    "lead_lag": ([4.0, 4.0], np.polymul([1, 0.1], np.polymul([1 / 50, 1], [1 / 50, 1]))),
}


def assert_margins_match_control(m, sys, f_max_hz, rel_f=1e-5, gm_db=1e-4, pm_deg=1e-3):
    """Every crossing python-control finds below f_max_hz (exact, from the system), and no
    other, with the same margin: `loop_margins` interpolates linearly on its grid, so the
    agreement is to the grid's resolution."""
    gm, pm, _, wpc, wgc, _ = control.stability_margins(sys, returnall=True)
    pc_hz, gc_hz = np.atleast_1d(wpc) / (2 * np.pi), np.atleast_1d(wgc) / (2 * np.pi)
    # python-control may return a root at w = 0 up to rounding (3e-15 Hz seen on a loop
    # with integrators, whose phase tends to -180 deg there): not a crossing
    f_min_hz = 1e-9 * f_max_hz
    keep_p = (pc_hz > f_min_hz) & (pc_hz < f_max_hz)
    keep_g = (gc_hz > f_min_hz) & (gc_hz < f_max_hz)
    assert_allclose(m["pc_f_hz"], np.sort(pc_hz[keep_p]), rtol=rel_f)
    assert_allclose(m["gm_db"], 20 * np.log10(np.atleast_1d(gm)[keep_p][np.argsort(pc_hz[keep_p])]),
                    atol=gm_db)
    assert_allclose(m["gc_f_hz"], np.sort(gc_hz[keep_g]), rtol=rel_f)
    assert_allclose(m["pm_deg"], np.atleast_1d(pm)[keep_g][np.argsort(gc_hz[keep_g])], atol=pm_deg)


@pytest.mark.parametrize("name", LOOPS)
def test_margins_agree_with_python_control_on_textbook_loops(name):
    num, den = LOOPS[name]
    w = frequency.refined_grid(np.roots(den), 1e-3, 1e3, 4000)
    m = margins.loop_margins(w, frequency.tf_eval(num, den, w))
    assert len(m["gc_f_hz"]) >= 1
    assert_margins_match_control(m, control.tf(list(num), list(den)), 1e3)
