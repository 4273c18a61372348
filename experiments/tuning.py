"""Thesis (Table 2) gains against the gains of `barrel-ocp tune`.

    barrel-ocp tune                      # writes out/tune/gains.toml (about 8 min on 2 idle cores)
    python experiments/tuning.py         # about 30 s on 2 idle cores (ISO runs dominate)
    python experiments/tuning.py --gains FILE --no-diagnostics

Both gain sets, dither on (as `simulate` runs it), 20 s runs, metrics after the model's
settling time (2 s), on
  (a) the four tuning cases: 20 and 40 km/h on the Appendix 3 sine road, and on the
      sines at the thesis's quoted peak hull rates (0.016 rad/s at 20 km/h, 0.008 rad/s
      at 40 km/h);
  (b) cases not used for tuning: ISO 8608 class C and D roads (seed 1) at 20 and 40 km/h
      with the rigid hull (4.6 m);
  (c) the model with bulk modulus cylinder.beta, barrel inertia barrel.J and Coulomb
      friction joint.T_c each changed by +-20 % (40 km/h, Appendix 3 road). The changes
      are passed as overrides to ElevationAxis, which checks them and recomputes k_s
      from the changed model (none of the three enters k_s, so it stays 7.73 mm/(rad/s)).
Peak and RMS error in mrad and mil, their ratio tuned / Table 2 and the stabiliser
class (thesis 4.5: basic 1.0, second-generation 0.5, director 0.2 mil) beside each.
For ISO 8608 class C at 40 km/h it analyses what limits the RMS error (valve bandwidth,
Coulomb friction at the reversals, the 30 Hz gyros, the hydraulic mode's damping): from
the runs themselves (error spectrum, spool saturation, events) and, unless
--no-diagnostics, from diagnostic runs with one limit removed at a time (explanation,
not results). Writes experiments/out/tuning.md, tuning.json and tuning.png.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from barrel_ocp.analysis import metrics
from barrel_ocp.output import files as io
from barrel_ocp.errors import InputError
from barrel_ocp.output.figures.base import plt, save
from barrel_ocp.config.gains import GAINS, read_gains
from barrel_ocp.jobs.simulate import simulate

OUT = Path(__file__).resolve().parent / "out"
MIL = metrics.MIL
CLASSES = metrics.STABILISER_CLASSES_MIL
DEFAULT_GAINS = "out/tune/gains.toml"
ISO_SEED = 1
HULL_ISO = "rigid"                        # 4.6 m contact length
#: (a) the tuning cases: (name, speed km/h, quoted peak hull rate rad/s or None).
TUNING = [("20 km/h, Appendix 3 sine", 20, None), ("40 km/h, Appendix 3 sine", 40, None),
          ("20 km/h, peak hull rate 0.016 rad/s", 20, 0.016),
          ("40 km/h, peak hull rate 0.008 rad/s", 40, 0.008)]
#: (c) model parameters changed by +-20 % on the 40 km/h Appendix 3 road.
VARIED = {"cylinder.beta": "bulk modulus", "barrel.J": "barrel inertia",
          "joint.T_c": "Coulomb friction"}
CHANGE = 0.20
#: The case whose limits are analysed (acceptance: ISO 8608 class C at 40 km/h).
FOCUS = ("C", 40)
#: Diagnostics on the focus case: one limit removed at a time (explanation only).
DIAG_LABELS = {"T_c = 0": "Coulomb friction off (and the friction feed-forward with it)",
               "mode damped": "hydraulic mode damped: cross-port leakage C_leak = 3e-12 m^3/(s Pa)",
               "valve 4x faster": "valve K x4, T / 4 (both spool poles 4x faster)",
               "gyros 300 Hz": "both gyros wn x10 (300 Hz)"}
C_LEAK_DIAG = 3e-12                     # m^3/(s Pa): damping 0.18 (Table 2 gains)


def diag_overrides(v: dict) -> dict:
    """{diagnostic: parameter overrides} from the nominal values `v`."""
    return {"T_c = 0": {"joint.T_c": 0.0, "controller.k_fc": 0.0},
            "mode damped": {"cylinder.C_leak": C_LEAK_DIAG},
            "valve 4x faster": {"valve.K": 4 * v["valve.K"], "valve.T": v["valve.T"] / 4},
            "gyros 300 Hz": {"gyro_barrel.wn": 10 * v["gyro_barrel.wn"],
                             "gyro_hull.wn": 10 * v["gyro_hull.wn"]}}


# ----------------------------------------------------------------------------- analysis
def valve_bandwidth(K, T):
    """Spool K/(T s^2 + s + K): poles [rad/s] and the -3 dB frequency [Hz].
    |G(jw)|^2 = 1/2  <=>  T^2 u^2 + (1 - 2 K T) u - K^2 = 0 with u = w^2."""
    poles = np.roots([T, 1.0, K])
    a, b, c = T * T, 1 - 2 * K * T, -K * K
    u = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    return sorted(float(-p.real) for p in poles), math.sqrt(u) / (2 * math.pi)


def valve_phase_deg(f, K, T):
    w = 2 * math.pi * f
    return -math.degrees(math.atan2(w, K - T * w * w))


def gyro_response(f, wn, zeta):
    """(gain, phase deg) of wn^2 / (s^2 + 2 zeta wn s + wn^2) at f [Hz]."""
    g = wn * wn / complex(wn * wn - (2 * math.pi * f) ** 2, 2 * zeta * wn * 2 * math.pi * f)
    return abs(g), math.degrees(np.angle(g))


def spectrum(t, x, settle):
    """Welch PSD of x after `settle` (one-sided): (f [Hz], P)."""
    import scipy.signal
    sel = t >= t[0] + settle - 1e-12
    fs = 1.0 / float(np.median(np.diff(t)))
    f, P = scipy.signal.welch(x[sel] - np.mean(x[sel]), fs=fs, nperseg=min(4096, sel.sum()))
    return f, P


def band_fraction(f, P, lo, hi):
    tot = np.trapezoid(P, f)
    m = (f >= lo) & (f < hi)
    return float(np.trapezoid(P[m], f[m]) / tot) if tot > 0 and m.sum() > 1 else 0.0


def median_frequency(f, P):
    c = np.concatenate([[0.0], np.cumsum(0.5 * (P[1:] + P[:-1]) * np.diff(f))])
    return float(np.interp(0.5 * c[-1], c, f))


def damping(axis, gains):
    """(damping, frequency [Hz]) of the least-damped pole of the axis's linearised closed
    loop (barrel_ocp.linear: static operating point, Coulomb friction off) with `gains`."""
    from barrel_ocp.analysis.closed_loop import closed_loop_damping_of
    r = closed_loop_damping_of(axis, {f"controller.{k}": v for k, v in gains.items()})
    return r["min_damping"], r["least_damped_hz"]


# ----------------------------------------------------------------------------- runs
def run_case(task: dict) -> dict:
    """One closed-loop road run with one gain set (a worker process)."""
    from barrel_ocp.systems.elevation_axis import ElevationAxis

    t0 = time.perf_counter()
    ov = {f"controller.{k}": v for k, v in task["gains"].items()}
    ov.update(task.get("params") or {})
    out = {k: v for k, v in task.items() if k != "gains"}
    try:
        ax = ElevationAxis(task["model"], road=task["road"], hull=task.get("hull"),
                           overrides=ov, chunk=task.get("chunk", 200))
        rep = simulate(task["speed"], task["duration"], axis=ax,
                       peak_hull_rate=task.get("peak_hull_rate"))
    except Exception as e:            # a diagnostic may destabilise the loop: say so
        out.update(error=f"{type(e).__name__}: {e}", case_s=time.perf_counter() - t0)
        return out
    r, s = rep.result, rep.summary
    settle = s["metrics"]["settle_s"]
    sel = r.t >= r.t[0] + settle - 1e-12
    e = r.value("barrel.flange.phi") - r.value("reference.theta_ref")
    wh = r.value("road.omega")
    xd = r.value("controller.x_d")
    x3 = r.value("valve.x3")
    v = ax.values
    stuck_ev = [x.t for x in r.events if x.guard == "joint.stuck" and x.t >= settle]
    out.update(metrics=s["metrics"], events=s["events"]["count"],
               reversals_per_s=len(stuck_ev) / (r.t[-1] - settle),
               peak_hull_rate_rad_s=float(np.max(np.abs(wh[sel]))),
               spool_sat_frac=float(np.mean(np.abs(xd[sel]) >= v["valve.x_max"] * (1 - 1e-9))),
               orifice_sat_frac=float(np.mean(np.abs(x3[sel]) >= v["valve.va_op"] * (1 - 1e-9))),
               max_xd_over_xmax=float(np.max(np.abs(xd[sel])) / v["valve.x_max"]),
               k_s_mm_per_rad_s=v["controller.k_s"] * 1e3, wall_s=s["wall_s"])
    es = e[sel]
    h = len(es) // 2                  # does the error grow over the run?
    out["rms_growth"] = float(np.sqrt(np.mean(es[h:] ** 2)) / np.sqrt(np.mean(es[:h] ** 2)))
    if task.get("linearise"):         # the linearised closed loop (sine-road axes only)
        out["min_damping"], out["least_damped_hz"] = damping(ax, task["gains"])
    if task.get("analyse"):
        f, Pe = spectrum(r.t, e, settle)
        fh, Ph = spectrum(r.t, wh, settle)
        err = e[sel]
        # error at the reversals: samples within +-w of a stuck event (a zero crossing
        # of the relative rate), against the share of time those windows cover
        ts = r.t[sel]
        ev = np.array(stuck_ev)
        win = {}
        if len(ev):
            k = np.clip(np.searchsorted(ev, ts), 1, max(1, len(ev) - 1))
            dist = np.minimum(np.abs(ts - ev[k - 1]), np.abs(ts - ev[np.minimum(k, len(ev) - 1)]))
        else:
            dist = np.full_like(ts, np.inf)
        for w_ms in (2.0, 5.0):
            near = dist <= w_ms * 1e-3
            win[w_ms] = {"time_frac": float(near.mean()),
                         "sq_err_frac": float(np.sum(err[near] ** 2) / np.sum(err ** 2))}
        out["analysis"] = {"f": f.tolist(), "Pe": Pe.tolist(), "fh": fh.tolist(), "Ph": Ph.tolist(),
                           "e_median_hz": median_frequency(f, Pe),
                           "e_peak_psd_hz": float(f[1:][np.argmax(Pe[1:])]),
                           "wh_median_hz": median_frequency(fh, Ph),
                           "reversal_windows": win,
                           "rms_hull_rate_rad_s": float(np.sqrt(np.mean(wh[sel] ** 2)))}
    out["case_s"] = time.perf_counter() - t0
    return out


def build_tasks(model, g_thesis, g_tuned, duration, nominal, diagnostics, chunk_iso):
    tasks = []

    def add(**kw):
        for tag, g in (("thesis", g_thesis), ("tuned", g_tuned)):
            tasks.append(dict(kw, gains=g, gainset=tag, model=model, duration=duration))

    for cls in ("C", "D"):                       # longest first for the pool
        for vk in (40, 20):
            add(group="iso", name=f"ISO 8608 class {cls}, {vk} km/h, rigid hull",
                key=f"iso_{cls}_{vk}", speed=vk, road=f"iso8608:{cls}:{ISO_SEED}", hull=HULL_ISO,
                chunk=chunk_iso, analyse=(cls, vk) == FOCUS)
    if diagnostics:
        for tag, ov in diag_overrides(nominal).items():
            add(group="diag", name=f"ISO 8608 class {FOCUS[0]}, {FOCUS[1]} km/h: {tag}",
                key=f"diag_{tag}", diag=tag, speed=FOCUS[1],
                road=f"iso8608:{FOCUS[0]}:{ISO_SEED}", hull=HULL_ISO, chunk=chunk_iso, params=ov)
    for name, vk, phr in TUNING:
        add(group="tuning", name=name, key=f"tuning_{vk}_{phr}", speed=vk, road="sine",
            peak_hull_rate=phr, linearise=True)
    for p, what in VARIED.items():
        for sgn in (+1, -1):
            add(group="robust", name=f"{what} {p} {sgn * CHANGE:+.0%}", key=f"robust_{p}_{sgn}",
                speed=40, road="sine", params={p: nominal[p] * (1 + sgn * CHANGE)},
                param=p, change=sgn * CHANGE, linearise=True)
    return tasks


def run_all(tasks, jobs):
    if jobs <= 1:
        return [run_case(t) for t in tasks]
    out = [None] * len(tasks)
    with concurrent.futures.ProcessPoolExecutor(jobs) as pool:
        futs = {pool.submit(run_case, t): i for i, t in enumerate(tasks)}
        for f in concurrent.futures.as_completed(futs):
            i = futs[f]
            out[i] = f.result()
            t = tasks[i]
            sys.stderr.write(f"  done: {t['name']} ({t['gainset']} gains, "
                             f"{out[i]['case_s']:.0f} s)\n")
            sys.stderr.flush()
    return out


def pair_up(res):
    """[(thesis run, tuned run)], one per case, in the report's order."""
    by = {}
    order = []
    for r in res:
        if r["key"] not in by:
            order.append(r["key"])
        by.setdefault(r["key"], {})[r["gainset"]] = r
    rank = {"tuning": 0, "iso": 1, "robust": 2, "diag": 3}
    pairs = [(by[k]["thesis"], by[k]["tuned"]) for k in order]
    return sorted(pairs, key=lambda p: (rank[p[0]["group"]],
                                        p[0]["name"] if p[0]["group"] == "iso" else ""))


# ----------------------------------------------------------------------------- report
def cls(m):
    return f"{metrics.stabiliser_class(m['peak_mil'])} / {metrics.stabiliser_class(m['rms_mil'])}"


def g3(x):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.3g}"


def table(pairs, extra=None):
    head = ("| case | Table 2 peak [mrad] | [mil] | RMS [mrad] | [mil] | class (peak / RMS) "
            "| tuned peak [mrad] | [mil] | RMS [mrad] | [mil] | class (peak / RMS) "
            "| ratio peak | ratio RMS |")
    sep = "|---" * 13 + "|"
    if extra:
        head += "".join(f" {h} |" for h, _ in extra)
        sep += "---|" * len(extra)
    L = [head, sep]
    for a, b in pairs:
        if "error" in a or "error" in b:
            L.append(f"| {a['name']} | " + " | ".join(["failed: " + (a.get('error') or b.get('error'))]
                                                      + ["-"] * (11 + len(extra or []))) + " |")
            continue
        ma, mb = a["metrics"], b["metrics"]
        row = (f"| {a['name']} | {ma['peak_mrad']:.3g} | {ma['peak_mil']:.3g} | {ma['rms_mrad']:.3g} "
               f"| {ma['rms_mil']:.3g} | {cls(ma)} | {mb['peak_mrad']:.3g} | {mb['peak_mil']:.3g} "
               f"| {mb['rms_mrad']:.3g} | {mb['rms_mil']:.3g} | {cls(mb)} "
               f"| {mb['peak_mrad'] / ma['peak_mrad']:.3f} | {mb['rms_mrad'] / ma['rms_mrad']:.3f} |")
        for _, fn in extra or []:
            row += f" {fn(a, b)} |"
        L.append(row)
    return L


def table_text(pairs):
    """The main table as plain text (for the terminal)."""
    L = [f"{'case':<52} {'T2 peak':>8} {'T2 RMS':>8} {'tuned pk':>8} {'tuned RMS':>9} "
         f"{'r pk':>6} {'r RMS':>6}  class T2 / tuned (peak)", " " * 53 + "[mil]" + " " * 48]
    for a, b in pairs:
        if "error" in a or "error" in b:
            L.append(f"{a['name']:<52} failed: {a.get('error') or b.get('error')}")
            continue
        ma, mb = a["metrics"], b["metrics"]
        L.append(f"{a['name']:<52} {ma['peak_mil']:8.3g} {ma['rms_mil']:8.3g} {mb['peak_mil']:8.3g} "
                 f"{mb['rms_mil']:9.3g} {mb['peak_mil'] / ma['peak_mil']:6.3f} "
                 f"{mb['rms_mil'] / ma['rms_mil']:6.3f}  {metrics.stabiliser_class(ma['peak_mil'])}"
                 f" / {metrics.stabiliser_class(mb['peak_mil'])}")
    return "\n".join(L)


def limits(focus, diag, nominal, lin):
    """Numbers and the paragraph on what limits the focus case's RMS error."""
    a, b = focus
    K, T = nominal["valve.K"], nominal["valve.T"]
    poles, f3 = valve_bandwidth(K, T)
    wn, zg = nominal["gyro_barrel.wn"], nominal["gyro_barrel.zeta"]
    n = {"valve_poles_rad_s": poles, "valve_pole_hz": [p / (2 * math.pi) for p in poles],
         "valve_f3db_hz": f3}
    for tag, r in (("thesis", a), ("tuned", b)):
        an = r["analysis"]
        f, P = np.array(an["f"]), np.array(an["Pe"])
        fh, Ph = np.array(an["fh"]), np.array(an["Ph"])
        z, fz = lin[tag]
        d = {"rms_mil": r["metrics"]["rms_mil"], "peak_mil": r["metrics"]["peak_mil"],
             "e_median_hz": an["e_median_hz"], "e_peak_psd_hz": an["e_peak_psd_hz"],
             "e_frac_above_f3": band_fraction(f, P, f3, f[-1] + 1),
             "wh_frac_above_f3": band_fraction(fh, Ph, f3, fh[-1] + 1),
             "wh_median_hz": an["wh_median_hz"],
             "valve_phase_at_e_median_deg": valve_phase_deg(an["e_median_hz"], K, T),
             "gyro_phase_at_e_median_deg": gyro_response(an["e_median_hz"], wn, zg)[1],
             "gyro_phase_at_f3_deg": gyro_response(f3, wn, zg)[1],
             "min_damping": z, "least_damped_hz": fz,
             "e_frac_near_mode": band_fraction(f, P, 0.8 * fz, 1.25 * fz),
             "wh_frac_near_mode": band_fraction(fh, Ph, 0.8 * fz, 1.25 * fz),
             "e_frac_above_20hz": band_fraction(f, P, 20.0, f[-1] + 1),
             "spool_sat_frac": r["spool_sat_frac"], "orifice_sat_frac": r["orifice_sat_frac"],
             "max_xd_over_xmax": r["max_xd_over_xmax"],
             "reversals_per_s": r["reversals_per_s"], "reversal_windows": an["reversal_windows"]}
        for dtag, pair in diag.items():
            rr = pair[0 if tag == "thesis" else 1]
            d[f"diag:{dtag}"] = None if "error" in rr else rr["metrics"]["rms_mil"]
            if "error" in rr:
                d[f"diag_error:{dtag}"] = rr["error"]
        n[tag] = d
    return n


def limits_text(n):
    A, B = n["thesis"], n["tuned"]
    lim = CLASSES["director"]
    pct = lambda x: f"{100 * x:.0f} %"
    chg = lambda d, key: (None if d.get(f"diag:{key}") is None
                          else d[f"diag:{key}"] / d["rms_mil"] - 1)
    sg = lambda x: "-" if x is None else f"{100 * x:+.0f} %"
    L = [f"## What limits the RMS error on ISO 8608 class {FOCUS[0]} at {FOCUS[1]} km/h", "",
         "| | Table 2 gains | tuned gains | director class |", "|---|---|---|---|",
         f"| RMS error [mil] | {A['rms_mil']:.3g} | {B['rms_mil']:.3g} | {lim:g} |",
         f"| RMS / director limit | {A['rms_mil'] / lim:.1f} x | {B['rms_mil'] / lim:.1f} x | 1 |",
         f"| peak error [mil] | {A['peak_mil']:.3g} | {B['peak_mil']:.3g} | {lim:g} |",
         f"| least-damped closed-loop pole | {A['min_damping']:.3f} at {A['least_damped_hz']:.1f} Hz "
         f"| {B['min_damping']:.3f} at {B['least_damped_hz']:.1f} Hz | - |"]
    diag = [k for k in DIAG_LABELS if f"diag:{k}" in A]
    if diag:
        L += ["", "Diagnostics (explanation only, not results): the same road with one limit "
              "removed, same gains; RMS error [mil], its change, and the least-damped pole of "
              "that model's linearised closed loop.", "",
              "| diagnostic | Table 2: RMS [mil] | change | damping | tuned: RMS [mil] | change | damping |",
              "|---|---|---|---|---|---|---|"]
        for k in diag:
            za, zb = A.get(f"diag_damping:{k}"), B.get(f"diag_damping:{k}")
            L.append(f"| {DIAG_LABELS[k]} | {g3(A[f'diag:{k}'])} | {sg(chg(A, k))} | "
                     f"{'-' if za is None else f'{za:.3f}'} | {g3(B[f'diag:{k}'])} | "
                     f"{sg(chg(B, k))} | {'-' if zb is None else f'{zb:.3f}'} |")
    L.append("")
    f3 = n["valve_f3db_hz"]
    p1, p2 = n["valve_pole_hz"]
    verdict = ("Neither gain set comes near the director class here"
               if min(A["rms_mil"], B["rms_mil"]) > lim else "The director class is met here")
    par = [f"{verdict}: the tuned gains give an RMS error {B['rms_mil'] / lim:.1f} times the "
           f"0.2 mil limit (Table 2: {A['rms_mil'] / lim:.1f} times; tuned / Table 2 = "
           f"{B['rms_mil'] / A['rms_mil']:.2f}). What limits it:", ""]
    v4a, v4b = chg(A, "valve 4x faster"), chg(B, "valve 4x faster")
    txt = (f"- **Valve bandwidth.** The spool's K/(T s^2 + s + K) with K = {n['K']:g} 1/s and "
           f"T = {n['T']:g} s has real poles at {p1:.2f} Hz and {p2:.1f} Hz; its -3 dB "
           f"frequency is {f3:.2f} Hz. On this road {pct(B['wh_frac_above_f3'])} of the "
           f"hull-rate power lies above {f3:.2f} Hz (median frequency {B['wh_median_hz']:.1f} Hz), "
           f"and so does {pct(B['e_frac_above_f3'])} of the tuned loop's error power (Table 2: "
           f"{pct(A['e_frac_above_f3'])}). At the error's median frequency "
           f"({B['e_median_hz']:.1f} Hz tuned, {A['e_median_hz']:.1f} Hz Table 2) the spool alone "
           f"lags by {-B['valve_phase_at_e_median_deg']:.0f} deg (Table 2: "
           f"{-A['valve_phase_at_e_median_deg']:.0f} deg). "
           + ("The spool demand does not saturate" if max(A["spool_sat_frac"], B["spool_sat_frac"]) == 0
              else "The spool demand saturates only briefly" if max(A["spool_sat_frac"], B["spool_sat_frac"]) < 0.01
              else "The spool demand saturates")
           + f": max |x_d| / x_max = {B['max_xd_over_xmax']:.2f} tuned, "
           f"{A['max_xd_over_xmax']:.2f} Table 2, at the limit {100 * B['spool_sat_frac']:.2g} % / "
           f"{100 * A['spool_sat_frac']:.2g} % of the time.")
    if v4a is not None and v4b is not None:
        za, zb = A.get("diag_damping:valve 4x faster"), B.get("diag_damping:valve 4x faster")
        txt += (f" A spool four times faster (diagnostic) changes the RMS error by {sg(v4a)} "
                f"with the Table 2 gains and by {sg(v4b)} with the tuned gains"
                + (f", but with these gains it leaves the linearised loop unstable (least "
                   f"damping {za:.3f} / {zb:.3f}): the spool's lag is part of what keeps the "
                   "hydraulic mode stable, so the bandwidth could only be used with other gains "
                   "and more damping." if za is not None and min(za, zb) < 0 else "."))
    par.append(txt)
    w2, w5 = B["reversal_windows"][2.0], B["reversal_windows"][5.0]
    a2 = A["reversal_windows"][2.0]
    fa, fb = chg(A, "T_c = 0"), chg(B, "T_c = 0")
    conc = w2["sq_err_frac"] / w2["time_frac"] if w2["time_frac"] > 0 else float("nan")
    txt = (f"- **Coulomb friction at the reversals.** The barrel's rate relative to the hull "
           f"reverses {B['reversals_per_s']:.0f} times a second (Table 2: "
           f"{A['reversals_per_s']:.0f}); each reversal flips the {n['T_c']:g} N m friction "
           f"torque. Within +-2 ms of a reversal lies {pct(w2['sq_err_frac'])} of the tuned "
           f"loop's squared error, in {pct(w2['time_frac'])} of the time, {conc:.2f} times its "
           f"share of the time (+-5 ms: {pct(w5['sq_err_frac'])} in {pct(w5['time_frac'])}; "
           f"Table 2, +-2 ms: {pct(a2['sq_err_frac'])} in {pct(a2['time_frac'])}).")
    if fa is not None and fb is not None:
        small = max(abs(fa), abs(fb)) < 0.1
        txt += (f" Without Coulomb friction (diagnostic; its feed-forward off too) the RMS "
                f"error changes by {sg(fb)} (tuned) and {sg(fa)} (Table 2)"
                + ((", so on this road friction is not what limits it"
                    + (": the reversals mark where the error is large (the relative rate "
                       "reverses with the hull motion), but the friction torque is not what "
                       "makes it." if conc > 1.1 else ".")) if small else
                   ", so friction is a substantial part of it."))
    par.append(txt)
    ga, gb = chg(A, "gyros 300 Hz"), chg(B, "gyros 300 Hz")
    txt = (f"- **Sensors.** The gyros are second-order at 30 Hz with damping {n['gyro_zeta']:g}: "
           f"they lag {-B['gyro_phase_at_f3_deg']:.0f} deg at the valve's {f3:.2f} Hz and "
           f"{-B['gyro_phase_at_e_median_deg']:.0f} deg at the tuned error's median "
           f"{B['e_median_hz']:.1f} Hz; {pct(B['e_frac_above_20hz'])} of the tuned error power "
           f"(Table 2: {pct(A['e_frac_above_20hz'])}) lies above 20 Hz, where their lag passes "
           f"{-gyro_response(20.0, n['gyro_wn'], n['gyro_zeta'])[1]:.0f} deg.")
    if ga is not None and gb is not None:
        za, zb = A.get("diag_damping:gyros 300 Hz"), B.get("diag_damping:gyros 300 Hz")
        txt += (f" With 300 Hz gyros (diagnostic) the RMS error changes by {sg(gb)} (tuned) "
                f"and {sg(ga)} (Table 2)"
                + (f"; their linearised loop is then unstable (least damping {za:.3f} / "
                   f"{zb:.3f}): the gyros' lag, too, helps keep the hydraulic mode stable "
                   "with these gains." if za is not None and min(za, zb) < 0 else "."))
    par.append(txt)
    par.append(
        f"- **The hydraulic mode's damping.** The least-damped pole of the linearised closed "
        f"loop has damping {A['min_damping']:.3f} at {A['least_damped_hz']:.1f} Hz with the "
        f"Table 2 gains and {B['min_damping']:.3f} at {B['least_damped_hz']:.1f} Hz with the "
        f"tuned ones. Within -20/+25 % of that pole's frequency lies {pct(A['e_frac_near_mode'])} "
        f"(Table 2) and {pct(B['e_frac_near_mode'])} (tuned) of the error power, against "
        f"{pct(A['wh_frac_near_mode'])} and {pct(B['wh_frac_near_mode'])} of the hull-rate "
        f"power in the same bands"
        + (", so the lightly damped mode amplifies the road there." if
           A["e_frac_near_mode"] > 1.2 * A["wh_frac_near_mode"] else ".")
        + (f" Damping the mode with a small cross-port leakage (diagnostic: C_leak = "
           f"{C_LEAK_DIAG:g} m^3/(s Pa), {n['leak_l_min']:.2f} l/min at the static load; least "
           f"damping {A['diag_damping:mode damped']:.3f} / {B['diag_damping:mode damped']:.3f}) "
           f"changes the RMS error by {sg(chg(A, 'mode damped'))} (Table 2) and "
           f"{sg(chg(B, 'mode damped'))} (tuned)." if chg(A, "mode damped") is not None
           and chg(B, "mode damped") is not None else ""))
    return L + par


def tuner_note(model, duration):
    """How the tuner's own runs of these cases differ from the runs here."""
    try:
        from barrel_ocp.jobs.tune import load_objective
        ob = load_objective(model)
    except Exception:                 # the note is a courtesy; the table does not need it
        return ""
    durs = sorted({c.duration_s for c in ob.cases})
    return (f"(The tuner runs them for {' / '.join(f'{d:g}' for d in durs)} s "
            f"{'with' if ob.dither else 'without'} dither; here each runs {duration:g} s with "
            "dither.)")


def tune_note(gains_path):
    """How the gains were found: from the tune run's summary.json beside the gains file."""
    p = Path(gains_path).with_name("summary.json")
    try:
        s = json.loads(p.read_text())
        k = s["kkt"]
    except (OSError, ValueError, KeyError):       # a courtesy, as tuner_note
        return []
    return ["", f"`barrel-ocp tune` ({s['wall_s']:.0f} s, {s['iterations']} iterations, "
            f"{s['runs']['sensitivity']} evaluations with sensitivities and {s['runs']['plain']} "
            f"without): objective {s['objective']['initial']:.4g} -> {s['objective']['final']:.4g}, "
            f"{'converged' if s['converged'] else 'NOT converged'} (first-order optimality: "
            f"stationarity {k['stationarity']:.3g}, active: {', '.join(k['active']) or 'none'}); "
            f"gradient check {s['gradient_check'].get('max_rel_err', float('nan')):.1e}."]


def markdown(pairs, g_thesis, g_tuned, gains_path, duration, lim, wall, jobs, same=False,
             model="elevation_axis"):
    grp = lambda g: [p for p in pairs if p[0]["group"] == g]
    L = ["# Tuned gains against the thesis's Table 2 gains", "",
         f"Tuned gains from `{gains_path}`; Table 2 gains from the model file's defaults. Each "
         f"case is one {duration:g} s closed-loop run per gain set with dither on (as `simulate` "
         f"runs it), metrics after the {pairs[0][0]['metrics']['settle_s']:g} s settling time, "
         "error e = theta - theta_ref, 1 mil = 2 pi/6400 rad = 0.982 mrad. 'ratio' is tuned / "
         "Table 2 (below 1: the tuned gains are better). 'class' is the best stabiliser class "
         "of thesis 4.5 (basic 1.0, second-generation 0.5, director 0.2 mil) that the peak / "
         "the RMS error meets. Generated by `python experiments/tuning.py` "
         f"({wall:.0f} s with {jobs} processes).", "",
         "## Gains", "", "| gain | unit | Table 2 | tuned |", "|---|---|---|---|"]
    for k, u in GAINS.items():
        L.append(f"| {k} | {u or '-'} | {g_thesis[k]:.6g} | {g_tuned[k]:.6g} |")
    if same:
        L += ["", "**The gains file holds the Table 2 gains** (a `barrel-ocp tune` run without "
              "iterations?), so every ratio below is 1."]
    L += tune_note(gains_path)
    zc = lambda a, b: (f"{a['min_damping']:.3f} / {b['min_damping']:.3f}"
                       if "min_damping" in a and "min_damping" in b else "-")
    L += ["", "## (a) The tuning cases", "",
          "Appendix 3 sine road (0.1 m over 100 m, point-contact hull) and the sines whose "
          "amplitude gives the thesis's quoted peak hull rates. " + tuner_note(model, duration), ""]
    L += table(grp("tuning"), [("min damping T2 / tuned", zc)])
    L += ["", "## (b) Cases not used for tuning: ISO 8608 roads", "",
          f"Seed {ISO_SEED}, rigid hull (4.6 m contact length); one realisation each.", ""]
    L += table(grp("iso"))
    L += ["", f"## (c) Cases not used for tuning: model parameters +-{CHANGE:.0%}", "",
          "40 km/h, Appendix 3 sine; one parameter changed at a time (k_s recomputed from the "
          "changed model; 'min damping' is the least-damped pole of the linearised closed loop "
          "of the changed model).", ""]
    L += table(grp("robust"), [("min damping T2 / tuned", zc)])
    unst = [(a["name"], tag, r) for a, b in grp("robust")
            for tag, r in (("Table 2", a), ("tuned", b)) if r.get("min_damping", 1.0) < 0]
    if unst:
        nom = next((p for p in grp("tuning") if p[0]["speed"] == 40
                    and p[0].get("peak_hull_rate") is None and "rms_growth" in p[0]), None)
        gr = [r["rms_growth"] for _, _, r in unst if "rms_growth" in r]
        L += ["", "The linearised closed loop is unstable (least-damped pole with negative "
              "damping) for: " + "; ".join(f"{n} with the {t} gains" for n, t, _ in unst) + "."]
        if gr:
            L[-1] += (" In those nonlinear runs the RMS error of the second half of the run is "
                      + ", ".join(f"{x:.2f}" for x in gr) + " times that of the first half"
                      + (f" (nominal model: {nom[0]['rms_growth']:.2f} / {nom[1]['rms_growth']:.2f})"
                         if nom else "")
                      + (": no growing oscillation shows within the run, but the linear "
                         "stability margin is gone." if max(gr) < 2 else
                         ": the error grows over the run, so these numbers depend on its length."))
    if lim is not None:
        L += [""] + limits_text(lim)
    ok = [p for p in grp("tuning") if "error" not in p[0] and "error" not in p[1]]
    if ok:
        worst = max(b["metrics"]["peak_mrad"] / a["metrics"]["peak_mrad"] for a, b in ok)
        L += ["", "## Acceptance check (tuning cases)", "",
              f"Largest tuned / Table 2 peak ratio on the four tuning cases: {worst:.3f} "
              f"(acceptance: at most 1/3, {'met' if worst <= 1 / 3 + 1e-12 else 'NOT met'}). "
              "Least-damped closed-loop pole with the tuned gains: "
              f"{ok[0][1].get('min_damping', float('nan')):.3f} (acceptance: at least 0.05)."]
        bad = [(a, b) for a, b in ok if b["metrics"]["peak_mrad"] > a["metrics"]["peak_mrad"] / 3]
        if bad:
            L[-1] += (" Peak ratio above 1/3: " + "; ".join(
                f"{a['name']} (peak {b['metrics']['peak_mrad'] / a['metrics']['peak_mrad']:.2f}, "
                f"RMS {b['metrics']['rms_mrad'] / a['metrics']['rms_mrad']:.2f})" for a, b in bad)
                + ". The tuner's objective sums each case's integral of squared error and a "
                "smooth peak (`peak_weight` in the model file's [tune] table); the peaks "
                "form where the barrel sticks to the hull at the road's reversals (the "
                "friction feed-forward, k_fc and fc_lead, is what acts on them).")
    L += ["", "Figure: `tuning.png` (peak and RMS errors, both gain sets, log scale).", ""]
    return "\n".join(L)


def figure(path, pairs):
    pairs = [p for p in pairs if p[0]["group"] != "diag" and "error" not in p[0] and "error" not in p[1]]
    names = [p[0]["name"] for p in pairs]
    x = np.arange(len(pairs))
    fig, axs = plt.subplots(2, 1, figsize=(12, 8.5), sharex=True)
    for a, what in zip(axs, ("peak", "rms")):
        va = [p[0]["metrics"][f"{what}_mil"] for p in pairs]
        vb = [p[1]["metrics"][f"{what}_mil"] for p in pairs]
        a.bar(x - 0.2, va, 0.4, label="Table 2 gains", color="tab:orange")
        a.bar(x + 0.2, vb, 0.4, label="tuned gains", color="tab:blue")
        for (cname, lim), c in zip(CLASSES.items(), ("0.3", "0.5", "tab:green")):
            a.axhline(lim, color=c, ls="--", lw=0.9)
            a.text(len(pairs) - 0.5, lim, f" {cname} {lim:g} mil", va="bottom", ha="right",
                   fontsize=7, color=c)
        a.set_yscale("log")
        a.set_ylabel(f"{'peak' if what == 'peak' else 'RMS'} error [mil]")
        a.grid(True, axis="y", which="both", lw=0.4)
        for i, g in enumerate(p[0]["group"] for p in pairs):
            if i and g != pairs[i - 1][0]["group"]:
                a.axvline(i - 0.5, color="k", lw=0.6)
    axs[0].legend(fontsize=8, loc="upper left")
    axs[0].set_title("Stabilisation error: Table 2 against tuned gains (tuning cases | ISO 8608, "
                     "rigid hull | model +-20 %, 40 km/h App. 3)", fontsize=10)
    axs[1].set_xticks(x)
    axs[1].set_xticklabels(names, rotation=40, ha="right", fontsize=7)
    save(fig, path)


# ----------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains", default=DEFAULT_GAINS, metavar="FILE",
                    help=f"tuned gains (TOML with [gains]; default {DEFAULT_GAINS})")
    ap.add_argument("--model", default="elevation_axis", help="model file (default: shipped)")
    ap.add_argument("--duration", type=float, default=20.0, help="seconds per run (default 20)")
    ap.add_argument("--jobs", type=int, default=2, help="parallel processes (default 2)")
    ap.add_argument("--chunk", type=int, default=20,
                    help="integrator chunk for the ISO runs (shorter is faster with dense events)")
    ap.add_argument("--no-diagnostics", action="store_true",
                    help="skip the diagnostic runs on the class C, 40 km/h case")
    ap.add_argument("--out", default=str(OUT))
    a = ap.parse_args(argv)
    if not Path(a.gains).is_file():
        sys.stderr.write(f"error: gains file {a.gains} not found; run `barrel-ocp tune` first "
                         "(it writes out/tune/gains.toml), or pass --gains FILE\n")
        return 2
    try:
        from barrel_ocp.systems.elevation_axis import ElevationAxis
        tuned_file = {k.split(".", 1)[1]: v for k, v in read_gains(a.gains).items()}
        base = ElevationAxis(a.model, road="sine")
    except InputError as e:
        sys.stderr.write(f"error: {e}\n")
        return 2
    nominal = dict(base.values)
    g_thesis = {k: nominal[f"controller.{k}"] for k in GAINS}
    g_tuned = dict(g_thesis, **tuned_file)
    same = all(math.isclose(g_tuned[k], g_thesis[k], rel_tol=1e-12, abs_tol=0.0) for k in GAINS)
    if same:
        sys.stderr.write(f"warning: {a.gains} holds the Table 2 gains (tune kept its start "
                         "point?); every ratio will be 1\n")
    out = io.out_dir(a.out)
    t0 = time.perf_counter()
    tasks = build_tasks(a.model, g_thesis, g_tuned, a.duration, nominal,
                        not a.no_diagnostics, a.chunk)
    sys.stderr.write(f"{len(tasks)} runs on {a.jobs} processes\n")
    res = run_all(tasks, max(1, a.jobs))
    pairs = pair_up(res)
    diag = {p[0]["diag"]: p for p in pairs if p[0]["group"] == "diag"}
    main_pairs = [p for p in pairs if p[0]["group"] != "diag"]
    focus = next((p for p in pairs if p[0]["key"] == f"iso_{FOCUS[0]}_{FOCUS[1]}"), None)
    lim = None
    if focus and "error" not in focus[0] and "error" not in focus[1]:
        lin = {tag: damping(base, g) for tag, g in (("thesis", g_thesis), ("tuned", g_tuned))}
        lim = limits(focus, diag, nominal, lin)
        lim.update(K=nominal["valve.K"], T=nominal["valve.T"], T_c=nominal["joint.T_c"],
                   gyro_zeta=nominal["gyro_barrel.zeta"], gyro_wn=nominal["gyro_barrel.wn"])
        x0 = base.initial_state(base.param_vector())
        sn = base.system.state_names
        p_load = x0[sn.index("cylinder.p_a")] - x0[sn.index("cylinder.p_b")]
        lim["leak_l_min"] = C_LEAK_DIAG * abs(p_load) * 6e4
        for dtag in diag:                 # the diagnostic models' linearised loops
            axd = ElevationAxis(a.model, road="sine", overrides=diag_overrides(nominal)[dtag])
            for tag, g in (("thesis", g_thesis), ("tuned", g_tuned)):
                lim[tag][f"diag_damping:{dtag}"] = damping(axd, g)[0]
    wall = time.perf_counter() - t0
    md = markdown(main_pairs, g_thesis, g_tuned, a.gains, a.duration, lim, wall, a.jobs, same,
                  a.model)
    (out / "tuning.md").write_text(md, encoding="utf-8")
    figure(out / "tuning.png", main_pairs)
    strip = lambda r: {k: v for k, v in r.items() if k != "analysis"}
    io.write_json(out / "tuning.json", {
        "gains_file": str(a.gains), "gains_thesis": g_thesis, "gains_tuned": g_tuned,
        "duration_s": a.duration, "wall_s": wall,
        "cases": [{"name": x["name"], "group": x["group"], "thesis": strip(x), "tuned": strip(y)}
                  for x, y in pairs],
        "limits": lim})
    print(table_text(main_pairs))
    if lim is not None:
        A, B = lim["thesis"], lim["tuned"]
        print(f"\nISO 8608 class {FOCUS[0]}, {FOCUS[1]} km/h: RMS {A['rms_mil']:.3g} mil (Table 2), "
              f"{B['rms_mil']:.3g} mil (tuned), director class {CLASSES['director']:g} mil")
    print(f"\nwrote {out / 'tuning.md'}, {out / 'tuning.png'}, {out / 'tuning.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
