"""Frequency response of the open-loop plant against the thesis's Table 1 and fitted
transfer functions (3.2)-(3.3), the disturbance feed-forward derived from this model
against the thesis's (3.5), loop margins, the load-pressure feedback study and road runs
with each feed-forward (thesis Section 3.2, Table 1, Figs. 28-30).

    python experiments/frequency_response.py            # 5-10 minutes (ISO 8608 runs)
    python experiments/frequency_response.py --quick    # without the ISO 8608 runs
    python experiments/frequency_response.py --reuse    # road runs from the last JSON

Writes experiments/out/frequency_response.md, frequency_response.json and the figures
fr_bode.png (with the simulated sine tests), fr_gff.png, fr_lpfb.png, fr_ff_residual.png,
fr_disturbance.png.
No parameter is changed to match the thesis: the model file's values are used as they are.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

from barrel_ocp.analysis import closed_loop, fitting, frequency, modal, sweep
from barrel_ocp.components.crank import crank_kinematics
from barrel_ocp.components.cylinder import hydraulic_stiffness
from barrel_ocp.config import thesis as thesis_data
from barrel_ocp.jobs.bode import bode, json_ready
from barrel_ocp.jobs.simulate import simulate
from barrel_ocp.output import files as io
from barrel_ocp.output.figures import bode as plots_bode
from barrel_ocp.output.figures.base import plt, save
from barrel_ocp.systems.elevation_axis import ElevationAxis

OUT = Path(__file__).resolve().parent / "out"
TWO_PI = 2 * math.pi


def poly(c, digits=5):
    c = np.asarray(c, float)
    n = len(c) - 1
    terms = []
    for i, v in enumerate(c):
        k = n - i
        if v == 0:
            continue
        s = "" if k == 0 else ("s" if k == 1 else f"s^{k}")
        terms.append(f"{v:.{digits}g}{(' ' + s) if s else ''}")
    return " + ".join(terms).replace("+ -", "- ") or "0"


def roots_text(c):
    c = np.asarray(c, float)
    c = c[np.flatnonzero(c)[0]:] if np.any(c) else c
    if c.size < 2:
        return "none"
    r = np.roots(c)
    z, wn = modal.damping(r)
    out = []
    for ri, zi, wi in sorted(zip(r, z, wn), key=lambda t: abs(t[0])):
        if ri.imag < -1e-9:
            continue
        if abs(ri.imag) > 1e-9:
            out.append(f"{wi / TWO_PI:.3g} Hz pair (damping {zi:.3g})")
        else:
            out.append(f"{ri.real:.4g} rad/s")
    return ", ".join(out)


def hydraulic_frequency_at(v, y_p):
    """Hand formula f_n [Hz] with the piston at y_p (chamber volumes from y_p), the arm
    at theta_r = 0."""
    _, arm = crank_kinematics(0.0, v["crank.a"], v["crank.r"], v["crank.alpha_10"], v["crank.y_c"])
    Va = v["cylinder.A_a"] * (y_p + v["cylinder.dd"])
    Vb = v["cylinder.A_b"] * (v["cylinder.L_s"] - y_p + v["cylinder.dd"])
    k = hydraulic_stiffness(v["cylinder.A_a"], v["cylinder.A_b"], Va, Vb, v["cylinder.beta"]) * arm ** 2
    return math.sqrt(k / v["barrel.J"]) / TWO_PI


def ff_residual_figure(path, plant, gff_num, gff_den, wn, zeta):
    """|G_d + G_u G_gyro G_ff| / |G_d|: what each feed-forward leaves of the hull's
    disturbance (open loop), with and without the hull gyro in the feed-forward path."""
    f = np.logspace(-1, 2, 500)
    w = TWO_PI * f
    gyro = frequency.tf_eval([wn ** 2], [1.0, 2 * zeta * wn, wn ** 2], w)
    Gu, Gd = plant.Gu(w), plant.Gd(w)
    thesis = frequency.tf_eval([-c for c in thesis_data.THESIS_GFF[0]], thesis_data.THESIS_GFF[1], w)
    derived = frequency.tf_eval(gff_num, gff_den, w)
    fig, ax = plt.subplots(figsize=(9, 5))
    for H, lab, st in ((derived, "derived", "-"), (thesis, "thesis (3.5)", "--")):
        ax.semilogx(f, 20 * np.log10(np.abs(Gd + Gu * H) / np.abs(Gd)), ls=st,
                    label=f"{lab}, ideal hull-rate sensor")
        ax.semilogx(f, 20 * np.log10(np.abs(Gd + Gu * gyro * H) / np.abs(Gd)), ls=st, lw=2.2,
                    label=f"{lab}, through the hull gyro (30 Hz)")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_ylim(-80, 20)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("residual disturbance [dB re no feed-forward]")
    ax.set_title("Open-loop disturbance left by the feed-forward: |G_d + G_u G_gyro G_ff| / |G_d|",
                 fontsize=10)
    ax.grid(True, which="both", lw=0.4)
    ax.legend(fontsize=8)
    save(fig, path)


def disturbance_figure(path, curves):
    """|theta / omega_h| of the linearised closed loop for each feed-forward setting."""
    fig, ax = plt.subplots(figsize=(9, 5))
    for lab, (f, H) in curves.items():
        ax.semilogx(f, 20 * np.log10(np.abs(H)), label=lab)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("|theta / omega_h| [dB re 1 rad per rad/s]")
    ax.set_title("Closed loop (Table 2 gains): barrel angle per hull rate", fontsize=10)
    ax.grid(True, which="both", lw=0.4)
    ax.legend(fontsize=8)
    save(fig, path)


def linear_prediction(res, ss, settle_s):
    """RMS of the barrel angle that the linearised closed loop `ss` = (A, B, C, D) (hull
    rate in) predicts for the hull rate of a simulated run: a first-order-hold discrete
    simulation from rest on the run's own grid (the run starts in equilibrium with the
    barrel on target, so its error is the response to the hull rate), after settle_s."""
    import scipy.signal
    t = res.t
    wh = res.value("road.omega")
    dt = t[1] - t[0]
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete(ss, dt, method="foh")
    _, y, _ = scipy.signal.dlsim((Ad, Bd, Cd, Dd, dt), wh)
    e = np.asarray(y).ravel()
    sel = t >= settle_s
    return float(np.sqrt(np.mean(e[sel] ** 2)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the ISO 8608 road runs")
    ap.add_argument("--reuse", action="store_true",
                    help="take the road runs from the last frequency_response.json")
    args = ap.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    log = lambda m: (sys.stderr.write(m + "\n"), sys.stderr.flush())

    axis = ElevationAxis()
    t0 = time.perf_counter()
    res = bode(axis=axis, method="linear")
    summary = res.summary
    t_lin = time.perf_counter() - t0
    log(f"linear analysis {t_lin:.1f} s")
    plant = res.plant
    t0 = time.perf_counter()
    sw = sweep.sweep(plant, thesis_data.TABLE1_FREQ_HZ)
    t_sweep = time.perf_counter() - t0
    log(f"{2 * len(thesis_data.TABLE1_FREQ_HZ)} sine tests {t_sweep:.1f} s")
    save(plots_bode.bode(dataclasses.replace(res, sweeps=sw)), OUT / "fr_bode.png")
    save(plots_bode.gff(res), OUT / "fr_gff.png")
    save(plots_bode.lpfb(res), OUT / "fr_lpfb.png")
    v = axis.values
    ff_residual_figure(OUT / "fr_ff_residual.png", plant, summary["G_ff"]["num"],
                       summary["G_ff"]["den"], v["gyro_hull.wn"], v["gyro_hull.zeta"])

    # ---- closed-loop disturbance rejection with each feed-forward
    dff_over = {"thesis": {}, "derived": fitting.gff_controller_params(summary["G_ff"]["num"],
                                                                     summary["G_ff"]["den"]),
                "none": {"controller.k_dff": 0.0}}
    fd = np.logspace(-1, 2, 600)
    dist = {}
    for lab, ov in dff_over.items():
        A_, B_, C_, D_ = closed_loop.closed_loop_disturbance(axis, ov, outputs=("barrel.flange.phi",))
        dist[lab] = (A_, B_, C_, D_)
    disturbance_figure(OUT / "fr_disturbance.png",
                       {f"G_ff {lab}": (fd, frequency.freqresp_ss(*dist[lab], TWO_PI * fd)[0, 0])
                        for lab in dist})
    dist_db = {lab: 20 * np.log10(np.abs(frequency.freqresp_ss(*dist[lab], TWO_PI * np.array(
        [1.0, 5.0, 10.0, 20.0, 25.0]))[0, 0])) for lab in dist}

    # ---- road runs with each feed-forward
    cases = [("sine (App. 3)", 20, {}), ("sine (App. 3)", 40, {}),
             ("sine, peak hull rate 0.016 rad/s", 20, {"peak_hull_rate": 0.016}),
             ("sine, peak hull rate 0.008 rad/s", 40, {"peak_hull_rate": 0.008})]
    if not args.quick:
        cases.append(("ISO 8608 class C, seed 0 (10 s)", 40, {"road": "iso8608:C", "duration": 10.0}))
    runs = []
    prev = OUT / "frequency_response.json"
    if args.reuse and prev.is_file():
        import json
        runs = json.loads(prev.read_text())["road_runs"]
        if args.quick:
            runs = [r for r in runs if not r["road"].startswith("ISO")]
        cases = []
    for label, speed, kw in cases:
        row = {"road": label, "speed_kmh": speed}
        kw = dict(kw)
        dur = kw.pop("duration", 20.0)
        for dff in ("thesis", "derived", "none"):
            t0 = time.perf_counter()
            rep = simulate(speed, dur, dff=dff, **kw)
            m = rep.summary["metrics"]
            row[dff] = {"peak_mrad": m["peak_mrad"], "rms_mrad": m["rms_mrad"],
                        "rms_mil": m["rms_mil"], "wall_s": time.perf_counter() - t0,
                        "linear_rms_mrad": 1e3 * linear_prediction(rep.result, dist[dff],
                                                                   m["settle_s"])}
            log(f"  {label} {speed} km/h dff={dff}: RMS {m['rms_mrad']:.4g} mrad "
                f"({time.perf_counter() - t0:.1f} s)")
        runs.append(row)

    # ---- numbers for the text
    tab = summary["table1"]
    sweep_db = {k: np.array([r["db"] for r in sw[k]]) for k in ("Gu", "Gd")}
    lock = summary["Gd_peak"]["locked_valve"]
    m = summary["margins"]
    fit = summary["fit"]
    gff = summary["G_ff"]
    lp = m["lpfb"]
    y_p_app3 = crank_kinematics(0.0, v["crank.a"], v["crank.r"], v["crank.alpha_10"], 0.7)[0]
    f_mid = hydraulic_frequency_at(v, v["cylinder.L_s"] / 2)
    below15 = thesis_data.TABLE1_FREQ_HZ < 15
    dev = {k: float(np.max(np.abs(sweep_db[k][below15] - np.asarray(tab[f"{k}_db"])[below15])))
           for k in ("Gu", "Gd")}
    i26 = list(thesis_data.TABLE1_FREQ_HZ).index(26.0)

    L = []
    w = L.append
    w("# Frequency response, fits and disturbance feed-forward (thesis Section 3.2)\n")
    flags = (" --quick" if args.quick else "") + (" --reuse" if args.reuse else "")
    w(f"Generated by `python experiments/frequency_response.py{flags}` "
      "with the shipped model file, unchanged. "
      f"Linear analysis {t_lin:.1f} s, {2 * len(thesis_data.TABLE1_FREQ_HZ)} simulated sine tests "
      f"{t_sweep:.1f} s, total {time.perf_counter() - t_start:.0f} s.\n")
    w("Test set-up as in the thesis: the plant alone (controller and gyros out, only the "
      "valve's LVDT loop closed), Coulomb friction off (joint in `slip+` with T_c = 0), "
      "theta_r = 0 under the static unbalance load, valve centred. G_u: velocity command "
      "[rad/s] through k_s = "
      f"{v['controller.k_s'] * 1e3:.4g} mm per rad/s to the barrel's absolute rate; G_d: hull "
      "rate to barrel rate. *Linear*: exact CasADi Jacobians (the critical-centre valve's "
      "raising and lowering gains averaged, which is also how k_s is defined, so "
      f"G_u(0) = {summary['Gu_dc_db']:.4f} dB). *Sweep*: sine tests of 0.1 rad/s through the "
      "nonlinear model with the project's hybrid integrator (command amplitude reduced "
      "below 0.32 Hz so the barrel's swing stays within 0.05 rad, and trimmed so it does "
      "not walk into a stop), fitted by least squares over the steady-state cycles.\n")
    w("## Table 1 beside the model [dB]\n")
    w("| f [Hz] | G_d thesis | G_d linear | G_d sweep | G_u thesis | G_u linear | G_u sweep |")
    w("|---:|---:|---:|---:|---:|---:|---:|")
    for i, f in enumerate(thesis_data.TABLE1_FREQ_HZ):
        w(f"| {f:g} | {thesis_data.TABLE1_GD_DB[i]:.2f} | {tab['Gd_db'][i]:.2f} | {sweep_db['Gd'][i]:.2f} "
          f"| {thesis_data.TABLE1_GU_DB[i]:.2f} | {tab['Gu_db'][i]:.2f} | {sweep_db['Gu'][i]:.2f} |")
    w("")
    dev_all = {k: float(np.max(np.abs(sweep_db[k] - np.asarray(tab[f"{k}_db"])))) for k in ("Gu", "Gd")}
    amp = {k: [r["amplitude"] for r in sw[k]] for k in ("Gu", "Gd")}
    w(f"Linear and sweep agree below 15 Hz within {dev['Gd']:.2g} dB (G_d) and "
      f"{dev['Gu']:.2g} dB (G_u), and at every Table 1 frequency within {dev_all['Gd']:.2g} dB "
      f"and {dev_all['Gu']:.2g} dB (at 26 Hz the sweep gives {sweep_db['Gu'][i26]:.2f} dB "
      f"against {tab['Gu_db'][i26]:.2f} dB for G_u). The tests are small-signal: near the "
      "hydraulic mode each input is reduced until the linearised chamber pressure swing is "
      "at most 20 % of the lower static chamber pressure (amplitudes "
      f"{min(amp['Gd']):.2g}-{max(amp['Gd']):.2g} rad/s hull rate, {min(amp['Gu']):.2g}-"
      f"{max(amp['Gu']):.2g} rad/s command). At a full 0.1 rad/s the chambers of the "
      "entrained-air fluid reach vacuum above about 13 Hz and the barrel partly decouples "
      "from the hull: cavitation, not a frequency response. Figure: `fr_bode.png` (lines: "
      "linearisation, fits and (3.2)-(3.3); circles: Table 1; crosses: sine tests).\n")
    w("## Fitted transfer functions (orders of (3.2)-(3.3))\n")
    w("Descending powers of s, normalised to a unit constant term of the denominator.\n")
    td = np.array(thesis_data.THESIS_DEN4) / thesis_data.THESIS_DEN4[-1]
    w("| | numerator | denominator | poles | zeros |")
    w("|---|---|---|---|---|")
    w(f"| G_d thesis (3.2) | {poly(np.array(thesis_data.THESIS_GD[0]) / 36100)} | {poly(td)} | "
      f"{roots_text(td)} | {roots_text(thesis_data.THESIS_GD[0])} |")
    w(f"| G_d model | {poly(fit['Gd']['num'])} | {poly(fit['Gd']['den'])} | "
      f"{roots_text(fit['Gd']['den'])} | {roots_text(fit['Gd']['num'])} |")
    w(f"| G_u thesis (3.3) | {poly(np.array(thesis_data.THESIS_GU[0]) / 36100)} | {poly(td)} | "
      f"{roots_text(td)} | {roots_text(thesis_data.THESIS_GU[0])} |")
    w(f"| G_u model | {poly(fit['Gu']['num'])} | {poly(fit['Gu']['den'])} | "
      f"{roots_text(fit['Gu']['den'])} | {roots_text(fit['Gu']['num'])} |")
    w("")
    w(f"Fit errors (relative, 300 exact samples over 0.1-100 Hz): G_u max "
      f"{fit['Gu']['err_max']:.1e}, G_d max {fit['Gd']['err_max']:.1e}. The fits are exact "
      "because this model's own orders fit inside the thesis's: G_u is the valve's two real "
      "poles times the hydraulic pair over a constant (its s coefficient is zero), and G_d "
      "is the hydraulic pair alone, which on the shared denominator has the valve's "
      "quadratic as its numerator (plus a zero at -k/b far out, from the viscous "
      "friction). G_d is fitted on G_u's denominator, as the thesis's share theirs: fitted "
      "alone at 3/4 it would leave free pole-zero pairs.\n")
    w("## Hydraulic resonance\n")
    w(f"- Open loop (locked valve): {lock['freq_hz']:.3f} Hz, damping {lock['damping']:.2g} "
      f"(the viscous friction b = {v['joint.b']:g} N m s/rad alone). Hand formula "
      f"sqrt(k_rot/J_b) with k_rot = beta (A_a^2/V_a + A_b^2/V_b) arm^2 = "
      f"{lock['k_rot']:.4g} N m/rad: {lock['hand_freq_hz']:.3f} Hz (with the crank's geometric "
      f"stiffness F d(arm)/d(theta_r) = {lock['k_geom']:.0f} N m/rad: "
      f"{lock['hand_exact_freq_hz']:.4f} Hz, equal to the linearisation).")
    w(f"- |G_d| at the resonance: {summary['Gd_peak']['db']:.1f} dB (about 1/(2 zeta)); on the "
      f"400-point grid the largest value is {summary['Gd_peak']['grid_db']:.1f} dB at "
      f"{summary['Gd_peak']['grid_freq_hz']:.2f} Hz, which only says how close a grid point "
      "falls. Table 1: 25.8 dB at 30 Hz; the thesis's (3.2) puts a 30.2 Hz pair of damping "
      "0.16 there.")
    w(f"- Closed loop with the Table 2 gains: least damped mode {m['least_damped_mode']} at "
      f"{m['least_damped_hz']:.2f} Hz, damping {m['min_damping']:.4f}; structural zero modes "
      "excluded: " + "; ".join(z["name"] for z in m["zero_modes"]) + ".\n")
    w("## Disturbance feed-forward\n")
    tn, tdd = thesis_data.THESIS_GFF
    w(f"- thesis (3.5): G_ff = -({poly(np.array(tn) / tdd[-1])}) / ({poly(np.array(tdd) / tdd[-1])})")
    w(f"- derived (poles at -{gff['pole_rad_s']:g} rad/s, {gff['poles_added']} added): "
      f"G_ff = ({poly(gff['num'])}) / ({poly(gff['den'])}); |G_ff G_u + G_d|/|G_d| with the "
      f"added poles' roll-off removed: {gff['check_rel_err_max']:.1e} below "
      f"{gff['pole_rad_s'] / 10:g} rad/s.")
    w(f"- The derived numerator is -(T s^2 + s + K)/K = -({v['valve.T']:g} s^2 + s + "
      f"{v['valve.K']:g})/{v['valve.K']:g} (up to the far zero from b): G_d and G_u share the "
      "hydraulic pair, so it cancels, and what is left is the inverse of the spool "
      "dynamics. With the valve closed the oil column carries the barrel with the hull; "
      "to hold it in space the valve has to pass the flow the hull's motion displaces, "
      "and the feed-forward is the hull rate through the inverse spool. The thesis's (3.5) "
      "instead carries the 7.64 Hz zero pair of its (3.2) numerator (which there nearly "
      "cancels (3.2)'s 7.96 Hz pole pair): the dip to -5 dB near 7 Hz in `fr_gff.png`.")
    fr = np.array([2.0, 10.0])
    wr = TWO_PI * fr
    gy = frequency.tf_eval([v["gyro_hull.wn"] ** 2], [1.0, 2 * v["gyro_hull.zeta"] * v["gyro_hull.wn"],
                                                v["gyro_hull.wn"] ** 2], wr)
    res_gy = 20 * np.log10(np.abs(plant.Gd(wr) + plant.Gu(wr) * gy * frequency.tf_eval(
        gff["num"], gff["den"], wr)) / np.abs(plant.Gd(wr)))
    w("- The feed-forward reads the hull gyro, not the hull rate: the gyro's "
      f"{v['gyro_hull.wn'] / TWO_PI:.0f} Hz, {v['gyro_hull.zeta']:g} low pass (about "
      f"2 zeta/wn = {2 * v['gyro_hull.zeta'] / v['gyro_hull.wn'] * 1e3:.1f} ms of lag) limits what "
      f"the derived G_ff cancels to {res_gy[0]:.1f} dB at 2 Hz and {res_gy[1]:.1f} dB at 10 Hz "
      "(open loop, `fr_ff_residual.png`). Putting the gyro into the design "
      "(-G_d/(G_u G_gyro)) would need a fifth-order G_ff, beyond the controller's "
      "third-order realisation.\n")
    w("Closed loop with the Table 2 gains, barrel angle per hull rate |theta/omega_h| [dB] "
      "(`fr_disturbance.png`):\n")
    w("| G_ff | 1 Hz | 5 Hz | 10 Hz | 20 Hz | 25 Hz |")
    w("|---|---:|---:|---:|---:|---:|")
    for lab, d in dist_db.items():
        w(f"| {lab} | " + " | ".join(f"{x:.1f}" for x in d) + " |")
    w("")
    w("Road runs (Table 2 gains, dither on, 20 s unless stated; error after 2 s) [mrad]; "
      "in brackets the peak, and the RMS the linearised closed loop (friction off) predicts "
      "from the run's own hull rate:\n")
    w("| road | km/h | thesis G_ff RMS (peak; linear) | derived G_ff | none |")
    w("|---|---:|---:|---:|---:|")
    for r in runs:
        cell = lambda d: (f"{r[d]['rms_mrad']:.4g} ({r[d]['peak_mrad']:.4g}; "
                          f"{r[d]['linear_rms_mrad']:.3g})")
        w(f"| {r['road']} | {r['speed_kmh']} | {cell('thesis')} | {cell('derived')} | {cell('none')} |")
    w("")
    sine_rows = [r for r in runs if not r["road"].startswith("ISO")]
    agree = max(abs(r["none"]["rms_mrad"] / r["none"]["linear_rms_mrad"] - 1) for r in sine_rows)
    para = (f"Without feed-forward the linearised closed loop reproduces the simulated RMS on the "
      f"sine roads within {100 * agree:.1f} %: that error is the linear response to the hull "
      "rate. Both feed-forwards cancel most of it (the derived one more, at low frequency: "
      f"{dist_db['thesis'][0] - dist_db['derived'][0]:.0f} dB below the thesis's (3.5) at 1 Hz), "
      "and what the simulation leaves is mostly nonlinear, Coulomb friction at the road's "
      "reversals and the dither, about which the linear design has nothing to say.")
    iso = [r for r in runs if r["road"].startswith("ISO")]
    if iso:
        r = iso[0]
        para += (f" On the ISO 8608 class C road ({r['speed_kmh']} km/h) the RMS is "
          f"{r['thesis']['rms_mrad']:.3g} mrad with (3.5), {r['derived']['rms_mrad']:.3g} with the "
          f"derived G_ff and {r['none']['rms_mrad']:.3g} without (linearised: "
          f"{r['thesis']['linear_rms_mrad']:.3g}, {r['derived']['linear_rms_mrad']:.3g}, "
          f"{r['none']['linear_rms_mrad']:.3g}). The hull rate of a random road has most of its "
          "content at 10-30 Hz (the slope spectrum of an n^-2 road is flat in spatial "
          "frequency, so the rate rises with frequency up to the rigid hull's averaging), and "
          f"there the derived G_ff is worse than none ({dist_db['derived'][3]:.1f} against "
          f"{dist_db['none'][3]:.1f} dB at 20 Hz, {dist_db['derived'][4]:.1f} against "
          f"{dist_db['none'][4]:.1f} dB at 25 Hz): the hull gyro's lag and the poles at "
          f"-{gff['pole_rad_s']:g} rad/s turn its exact cancellation into an error that the "
          "lightly damped closed-loop hydraulic mode amplifies. The linearised loop "
          "over-predicts this road's error about twofold but ranks the three alike: a "
          "critical-centre spool that moves has a flow-pressure coefficient that damps the "
          "hydraulic mode (the G_u sweep near the resonance shows it), and Coulomb friction "
          "dissipates. The derived G_ff is the exact -G_d/G_u of the linear plant as the "
          "thesis defines it, not an optimum for such roads; tuning can treat its "
          "coefficients (and the gyro) as part of the design.")
    w(para + "\n")
    w("## Loops with the Table 2 gains\n")
    vl, pl = m["velocity_loop"], m["position_loop"]
    w(f"- Velocity loop (cut at the barrel gyro's reading, position loop open): crossover "
      f"{vl['crossover_hz']:.2f} Hz with {vl['pm_at_crossover_deg']:.0f} deg phase margin; gain "
      f"margin {vl['gm_min_db']:.2f} dB at {vl['gm_min_f_hz']:.2f} Hz, and the closed loop indeed "
      "loses stability when both velocity gains are scaled by that factor. Further gain "
      f"crossovers at {', '.join(f'{x:.2f}' for x in vl['gc_f_hz'][1:])} Hz around the resonance: "
      + vl["note"])
    w(f"- Position loop (cut at the inclinometer's reading, velocity loop closed): crossover "
      f"{pl['crossover_hz']:.2f} Hz, phase margin {pl['pm_at_crossover_deg']:.1f} deg, gain margin "
      f"{pl['gm_min_db']:.1f} dB at {pl['gm_min_f_hz']:.2f} Hz.\n")
    w("## Load-pressure feedback (thesis 2.2.2)\n")
    w("| tau [s] | plant hydraulic damping at k_pf = 1e-10 m/Pa | closed-loop min damping | closed loop |")
    w("|---|---:|---:|---|")
    for lab, th in lp["thesis_setting"].items():
        w(f"| {th['tau_s']:g} ({lab}) | {th['plant_damping']:.4f} | {th['closed_min_damping']:.5f} | "
          f"{'unstable' if th['closed_unstable'] else 'stable'} |")
    off = lp["k_pf_off"]
    kk = np.asarray(lp["k_pf_m_per_Pa"])
    best = {lab: (kk[int(np.nanargmax(c))], float(np.nanmax(c)))
            for lab, c in lp["closed_loop_min_damping"].items()}
    w(f"| k_pf = 0 (model file default) | {off['plant_damping']:.2g} | {off['closed_min_damping']:.4f} | stable |")
    w("")
    wn_h = TWO_PI * lock["freq_hz"]
    lag = -math.degrees(np.angle(frequency.tf_eval([v["valve.K"]], [v["valve.T"], 1.0, v["valve.K"]],
                                             [wn_h])[0]))
    w("With the thesis's sign the feedback removes damping: at the resonance this valve "
      f"lags by {lag:.0f} deg, so the high-passed load pressure arrives as a negative "
      "damper. Reversed in sign it adds damping: the closed-loop minimum damping peaks at "
      + "; ".join(f"{d:.4f} for k_pf = {k:.2g} m/Pa (tau {lp['tau_s'][lab]:g} s)"
                  for lab, (k, d) in best.items())
      + " (`fr_lpfb.png`). This is the evidence behind the model file's default k_pf = 0, and a "
      "negative k_pf is a candidate for tuning.\n")
    w("## Where and why the model differs from the thesis\n")
    w(f"The hydraulic resonance is the feature both share: this model puts it at "
      f"{lock['freq_hz']:.1f} Hz, the thesis's Table 1 and (3.2) near 30 Hz. The frequency "
      "follows from beta, the areas, the arm and the chamber volumes at theta_r = 0, i.e. "
      "from where the piston sits: with the project's geometry choice (y_c = 0.6639 m, piston at "
      f"{lock['y_p_m'] * 1e3:.0f} mm) it is {lock['freq_hz']:.1f} Hz; at mid-stroke it would be "
      f"{f_mid:.1f} Hz (the lowest possible), with Appendix 3's y_c = 0.7 m (piston at "
      f"{y_p_app3 * 1e3:.0f} mm, a geometry the model refuses) "
      f"{hydraulic_frequency_at(v, y_p_app3):.1f} Hz. The thesis's damping is the larger "
      f"difference: this model, with no leakage, a critical-centre valve at null and b = "
      f"{v['joint.b']:g} N m s/rad, has a damping of {lock['damping']:.1g}; the thesis's "
      "(3.2) has 0.16 and relative degree 1 (a -20 dB per decade asymptote), and Table 1 "
      f"lies above this model from 30 Hz on ({thesis_data.TABLE1_GD_DB[-1]:.1f} against "
      f"{tab['Gd_db'][-1]:.1f} dB at 100 Hz), although its 25.8 dB at 30 Hz alone would mean "
      "a damping near 0.026 (1/(2 zeta)) if 30 Hz were the resonance: the table and its own "
      "fit disagree. A damper-like path between hull and barrel in a valve-controlled "
      "actuator is a flow-pressure coefficient (leakage, valve underlap, a moving spool as "
      "in our G_u sweep) or the load-pressure feedback, which was part of the thesis's "
      "valve. The Simulink model is not public, so which one it was cannot be told. "
      "G_u cannot match "
      "Table 1: its rise to +5.6 dB at 7 Hz is (3.3)'s 7.96 Hz pair of damping 0.4, whereas "
      f"this valve, T x3'' + x3' = K (x_d - x3) with the identified K = {v['valve.K']:g} 1/s and "
      f"T = {v['valve.T']:g} s, is overdamped (real poles at 3.75 Hz and 46 Hz) and rolls G_u "
      "off from 3.75 Hz. The thesis's identified valve and its Table 1 are not the same "
      "valve. No parameter was changed to bring the two closer.\n")
    w("Figures: `fr_bode.png`, `fr_gff.png`, `fr_lpfb.png`, `fr_ff_residual.png`, "
      "`fr_disturbance.png`.")
    (OUT / "frequency_response.md").write_text("\n".join(L) + "\n", encoding="utf-8")
    io.write_json(OUT / "frequency_response.json", {
        "bode": summary, "sweep": json_ready(sw), "road_runs": runs,
        "timing_s": {"linear": t_lin, "sweep": t_sweep, "total": time.perf_counter() - t_start}})
    log(f"wrote {OUT / 'frequency_response.md'} ({time.perf_counter() - t_start:.0f} s)")


if __name__ == "__main__":
    main()
