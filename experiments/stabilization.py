"""Stabilisation on the road (thesis Chapter 4, Figs. 50-59).

    python experiments/stabilization.py            # 6-15 min on 2 cores (the ISO runs dominate)
    python experiments/stabilization.py --no-iso   # the thesis's road cases only, ~20 s

Runs, each with and without disturbance feed-forward (Table 2 gains, dither on):
  1. the thesis's cases: 20 and 40 km/h on the Appendix 3 sine (le = 0.1 m, lambda = 100 m,
     point-contact hull), and on the sine whose amplitude gives the thesis's quoted peak
     hull rates (0.016 rad/s at 20 km/h, 0.008 rad/s at 40 km/h, `peak_hull_rate`),
     against the thesis's 1e-3 rad and 6e-4 rad and the 1.0 / 0.5 / 0.2 mil classes;
  2. ISO 8608 classes B, C, D (seed 1) at both speeds with the rigid hull (4.6 m);
  3. diagnostics that say where the small error of the thesis's cases comes from
     (Coulomb friction off; a fit of the error to the hull rate). They explain; they are
     not results and nothing is tuned.
Writes experiments/out/stabilization.md, stabilization.json and the figures
stabilization_thesis_roads.png, stabilization_iso.png.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from barrel_ocp.analysis import metrics
from barrel_ocp.output import files as io
from barrel_ocp.output.figures.base import plt, save
from barrel_ocp.jobs.simulate import simulate
from barrel_ocp.systems.elevation_axis import ElevationAxis

OUT = Path(__file__).resolve().parent / "out"
MIL = metrics.MIL
#: Thesis Section 4.5: {speed km/h: (quoted peak hull rate rad/s, error with DFF rad)}.
THESIS = {20: (0.016, 1e-3), 40: (0.008, 6e-4)}
#: Reference values for ISO 8608, Table 2 gains, rigid hull 4.6 m, 20 s, RMS [mil].
ISO_REFERENCE_RMS_MIL = {("B", 20): 0.3, ("C", 40): 1.5}
ISO_SEED = 1
#: Diagnostic variants of the thesis cases (explanation only, not results).
DIAGNOSTICS = {"T_c = 0": {"joint.T_c": 0.0},
               "T_c = 0, m_b = 0": {"joint.T_c": 0.0, "unbalance.m_b": 0.0}}


def run_case(case: dict) -> dict:
    """One road run (with and without DFF); returns metrics and decimated time series."""
    t0 = time.perf_counter()
    ax = ElevationAxis(road=case["road"], hull=case.get("hull"),
                       overrides=case.get("overrides"), chunk=case.get("chunk", 200))
    rep = simulate(case["speed"], case["duration"], axis=ax, compare_dff=case.get("compare", True),
                   peak_hull_rate=case.get("peak_hull_rate"))
    r, s = rep.result, rep.summary
    e = r.value("barrel.flange.phi") - r.value("reference.theta_ref")
    wh = r.value("road.omega")
    sel = r.t >= s["metrics"]["settle_s"]
    ah = r.value("road.alpha")[sel]
    # RMS frequency of the hull rate, sqrt(<alpha^2> / <omega^2>) / 2 pi: where the disturbance is
    f_rms = math.sqrt(np.mean(ah**2) / max(np.mean(wh[sel] ** 2), 1e-300)) / (2 * math.pi)
    ev_t = np.array([x.t for x in r.events])
    t_peak = float(r.t[sel][np.argmax(np.abs(e[sel]))])
    out = {**{k: v for k, v in case.items() if k != "overrides"},
           "overrides": case.get("overrides") or {},
           "amplitude_m": s["road"].get("amplitude_m"),
           "peak_hull_rate_rad_s": float(np.max(np.abs(wh))),
           "hull_rate_rms_freq_hz": f_rms,
           "metrics": s["metrics"], "metrics_no_dff": s.get("metrics_no_dff"),
           "events": s["events"]["count"], "events_by_kind": s["events"]["by_kind"],
           "t_peak_s": t_peak,
           "peak_to_nearest_event_s": float(np.min(np.abs(ev_t - t_peak))) if len(ev_t) else None,
           "wall_s": s["wall_s"], "case_s": time.perf_counter() - t0}
    k = max(1, len(r.t) // 4000)
    out["series"] = {"t": r.t[::k], "e": e[::k], "omega_h": wh[::k],
                     "e0": ((rep.result_no_dff.value("barrel.flange.phi")
                             - rep.result_no_dff.value("reference.theta_ref"))[::k]
                            if rep.result_no_dff is not None else None)}
    return out


def cases(duration, iso, chunk_iso):
    thesis = []
    for v in (20, 40):
        thesis.append(dict(group="thesis", label="Appendix 3 sine", speed=v, road="sine",
                           duration=duration))
        thesis.append(dict(group="thesis", label="sine at the thesis's peak hull rate",
                           speed=v, road="sine", peak_hull_rate=THESIS[v][0], duration=duration))
    diag = [dict(c, group="diagnostic", label=c["label"] + ", " + tag, diag=tag, overrides=ov,
                 compare=False) for tag, ov in DIAGNOSTICS.items() for c in thesis]
    isos = [dict(group="iso", label=f"ISO 8608 class {c}", cls=c, speed=v,
                 road=f"iso8608:{c}:{ISO_SEED}", hull="rigid:4.6", duration=duration,
                 chunk=chunk_iso)
            for c in ("B", "C", "D") for v in (20, 40)] if iso else []
    if iso:      # friction off on the mildest rough road: is friction what limits the DFF?
        isos.append(dict(isos[0], group="iso_diag", label="ISO 8608 class B, T_c = 0",
                         overrides={"joint.T_c": 0.0}))
    return thesis, diag, isos


def run_all(todo, jobs):
    if jobs <= 1:
        return [run_case(c) for c in todo]
    with concurrent.futures.ProcessPoolExecutor(jobs) as pool:
        futs = [pool.submit(run_case, c) for c in todo]
        out = []
        for c, f in zip(todo, futs):
            out.append(f.result())
            sys.stderr.write(f"  done: {c['label']} at {c['speed']} km/h "
                             f"({out[-1]['case_s']:.1f} s)\n")
        return out


# ----------------------------------------------------------------------------- figures
def fig_runs(path, runs, title, ncols=2):
    n = len(runs)
    nrows = math.ceil(n / ncols)
    fig, axs = plt.subplots(nrows, ncols, figsize=(11, 2.9 * nrows), squeeze=False)
    for a, r in zip(axs.ravel(), runs):
        s = r["series"]
        if s["e0"] is not None:
            a.plot(s["t"], s["e0"] / MIL, lw=0.8, color="tab:orange", label="without DFF")
        a.plot(s["t"], s["e"] / MIL, lw=0.8, color="tab:blue", label="with DFF (3.5)")
        a.axvspan(0, r["metrics"]["settle_s"], color="0.92")
        a.set_title(f"{r['label']}, {r['speed']} km/h: peak {r['metrics']['peak_mil']:.3g} mil, "
                    f"RMS {r['metrics']['rms_mil']:.3g} mil", fontsize=9)
        a.set_ylabel("error [mil]")
        a.grid(True)
    for a in axs.ravel()[n:]:
        a.set_visible(False)
    for a in axs[-1]:
        a.set_xlabel("time [s]")
    axs[0, 0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    save(fig, path)


# ----------------------------------------------------------------------------- report
def fmt(x, nd=3):
    return "-" if x is None else f"{x:.{nd}g}"


def markdown(thesis, diag, isos, duration, wall):
    L = ["# Stabilisation error on the road (thesis Chapter 4, Figs. 50-59)", "",
         f"Table 2 gains, dither on, {duration:g} s runs, metrics after the {thesis[0]['metrics']['settle_s']:g} s "
         "settling time; error e = theta - theta_ref with theta_ref = 0; 1 mil = 2 pi/6400 rad "
         "= 0.982 mrad. 'class' is the best stabiliser class of thesis 4.5 the peak error "
         "meets (basic 1.0, second-generation 0.5, director 0.2 mil). Generated by "
         f"`python experiments/stabilization.py` ({wall:.0f} s).", "",
         "## The thesis's road cases", "",
         "| speed | road | amplitude [m] | peak hull rate [rad/s] | peak error with DFF [mrad] "
         "| [mil] | RMS with DFF [mil] | peak without DFF [mrad] | RMS without DFF [mil] "
         "| thesis, with DFF | class | events |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in thesis:
        m, m0 = r["metrics"], r["metrics_no_dff"]
        quoted = r.get("peak_hull_rate") is not None
        th = (f"{THESIS[r['speed']][1] * 1e3:g} mrad ({THESIS[r['speed']][1] / MIL:.2f} mil) at "
              f"{THESIS[r['speed']][0]:g} rad/s" if quoted else "-")
        L.append(f"| {r['speed']} km/h | {r['label']} | {fmt(r['amplitude_m'])} | "
                 f"{r['peak_hull_rate_rad_s']:.4f} | {m['peak_mrad']:.3g} | {m['peak_mil']:.3g} | "
                 f"{m['rms_mil']:.3g} | {m0['peak_mrad']:.3g} | {m0['rms_mil']:.3g} | {th} | "
                 f"{metrics.stabiliser_class(m['peak_mil'])} | {r['events']} |")
    ratio = [THESIS[r["speed"]][1] * 1e3 / r["metrics"]["peak_mrad"] for r in thesis
             if r.get("peak_hull_rate") is not None]
    dff_gain = [r["metrics_no_dff"]["peak_mrad"] / r["metrics"]["peak_mrad"] for r in thesis]
    L += ["", f"Disturbance feed-forward lowers the peak error {min(dff_gain):.0f} to "
          f"{max(dff_gain):.0f} times, as in the thesis (Figs. 52-59: the runs with DFF are "
          "the best). At the thesis's quoted peak hull rates this model's peak error is "
          f"{min(ratio):.0f} to {max(ratio):.0f} times below the thesis's "
          "1e-3 rad and 6e-4 rad.", "",
          "### Why this model's errors are far below the thesis's", "",
          "This is stated, not tuned away:", ""]
    app3 = [r for r in thesis if r.get("peak_hull_rate") is None]
    L += [
        "- **The roads are gentle.** The Appendix 3 sine (0.1 m over 100 m) pitches the hull "
        f"at most {app3[0]['peak_hull_rate_rad_s'] * 1e3:.1f} mrad/s at 20 km/h and "
        f"{app3[1]['peak_hull_rate_rad_s'] * 1e3:.1f} mrad/s at 40 km/h, at 0.056 Hz and "
        "0.11 Hz. Even the sines matched to the thesis's quoted 0.016 and 0.008 rad/s "
        f"(amplitudes {thesis[1]['amplitude_m']:.2f} m and {thesis[3]['amplitude_m']:.2f} m) "
        "move at those frequencies, far below the loops' bandwidths (the position loop "
        "alone, Kp = 5 1/s, is at 0.8 Hz; the velocity loop is faster), where the velocity "
        "loop's integral action and the feed-forward cancel almost all of the hull motion. The thesis's quoted rates and the Appendix 3 road cannot both hold at both "
        "speeds (docs/model.md), so the thesis's own numbers come from runs we cannot "
        "reconstruct exactly.",
    ]
    name = lambda r: f"{r['speed']} km/h {'quoted rate' if r.get('peak_hull_rate') else 'App. 3'}"
    d_tc, d_mb = diag["T_c = 0"], diag["T_c = 0, m_b = 0"]
    near = [r["peak_to_nearest_event_s"] for r in thesis if r["peak_to_nearest_event_s"] is not None]
    share = lambda d: [1 - dd["metrics"]["peak_mrad"] / r["metrics"]["peak_mrad"]
                       for r, dd in zip(thesis, d)]
    fr, fm = share(d_tc), share(d_mb)
    dom = [i for i, x in enumerate(fr) if x >= 0.5]          # friction is most of the peak
    rest = [i for i in range(len(thesis)) if i not in dom]
    L += [
        "- **What remains is micro-radians, and it comes from the road's reversals and the "
        "loop's finite rejection.** In every thesis case the peak error comes within "
        f"{max(near) * 1e3:.0f} ms of a friction event: where the hull's pitch rate reverses "
        "the barrel's relative motion stops, sticks to the hull and breaks away again, and the "
        "Coulomb torque (50 N m) is a step load the loop has to take up. The diagnostics "
        "below (explanation only, not results) switch the contributions off one at a time. "
        "Without Coulomb friction the peak error falls by "
        + ", ".join(f"{x:.0%} ({name(r)})" for x, r in zip(fr, thesis))
        + "; without friction and without the unbalance (so the valve's raising and "
        "lowering flow gains are equal at the reversal) by "
        + ", ".join(f"{x:.0%}" for x in fm)
        + ". "
        + (f"So Coulomb friction at the reversals dominates the peak in "
           f"{', '.join(name(thesis[i]) for i in dom)}, as expected. " if dom else
           "So Coulomb friction alone dominates the peak in none of them, against "
           "expectation. ")
        + (f"In {', '.join(name(thesis[i]) for i in rest)}, "
           f"{min(1 - fm[i] for i in rest):.0%} to {max(1 - fm[i] for i in rest):.0%} of "
           "the peak stays with neither: the smooth residual of the loop with G_ff (3.5), which is the "
           "thesis's fit and not the inverse of this model's plant; the unbalance-loaded "
           "valve at the reversals (its flow gain changes with the flow direction, "
           "sqrt(p_s - p_a) against sqrt(p_a)) adds "
           f"{min(fm[i] - fr[i] for i in rest):.0%} to {max(fm[i] - fr[i] for i in rest):.0%} "
           "of the peak there. " if rest else "")
        + "The RMS error is set by the smooth residual: it moves by at most "
        f"{max(abs(dd['metrics']['rms_mrad'] / r['metrics']['rms_mrad'] - 1) for r, dd in zip(thesis, d_tc)):.0%} "
        "without friction.",
        "- **Rough roads are where a stabiliser is really tested.** On ISO 8608 roads the "
        "hull pitches faster and at higher frequencies, breaks the barrel free hundreds of "
        "times, and the errors reach and pass the thesis's classes (below).",
        "", "### Diagnostics (explanation only), with DFF: peak / RMS error [urad]", "",
        "| speed | road | as modelled | T_c = 0 | T_c = 0, m_b = 0 | peak to nearest friction event [ms] |",
        "|---|---|---|---|---|---|"]
    u = lambda r: f"{r['metrics']['peak_mrad'] * 1e3:.2f} / {r['metrics']['rms_mrad'] * 1e3:.2f}"
    for r, a1, a2 in zip(thesis, d_tc, d_mb):
        L.append(f"| {r['speed']} km/h | {r['label']} | {u(r)} | {u(a1)} | {u(a2)} | "
                 f"{fmt((r['peak_to_nearest_event_s'] or 0) * 1e3, 2)} |")
    if isos:
        L += ["", f"## ISO 8608 roads (seed {ISO_SEED}, rigid hull 4.6 m)", "",
              "One realisation each, so only the size of the reference implementation's values "
              "is comparable (Table 2 gains, rigid hull 4.6 m, 20 s).", "",
              "| class | speed | peak hull rate [rad/s] | peak with DFF [mil] | RMS with DFF [mil] "
              "| peak without DFF [mil] | RMS without DFF [mil] | reference RMS [mil] "
              "| class (peak) | events |",
              "|---|---|---|---|---|---|---|---|---|---|"]
        for r in isos:
            m, m0 = r["metrics"], r["metrics_no_dff"]
            ref = ISO_REFERENCE_RMS_MIL.get((r["cls"], r["speed"]))
            L.append(f"| {r['cls']} | {r['speed']} km/h | {r['peak_hull_rate_rad_s']:.3f} | "
                     f"{m['peak_mil']:.3g} | {m['rms_mil']:.3g} | {m0['peak_mil']:.3g} | "
                     f"{m0['rms_mil']:.3g} | {'about ' + fmt(ref, 2) if ref else '-'} | "
                     f"{metrics.stabiliser_class(m['peak_mil'])} | {r['events']} |")
        gain = [r["metrics_no_dff"]["rms_mil"] / r["metrics"]["rms_mil"] for r in isos]
        L += ["", f"Disturbance feed-forward lowers the RMS error {min(gain):.1f} to "
              f"{max(gain):.1f} times on these roads, against {min(dff_gain):.0f} to "
              f"{max(dff_gain):.0f} times (peak) on the smooth sines, although the barrel "
              "now sticks and breaks away hundreds of times (the events column)."]
        if diag.get("iso"):
            d = diag["iso"][0]
            r = next(x for x in isos if x["cls"] == d["cls"] and x["speed"] == d["speed"])
            L += ["", f"Diagnostic (explanation only): class {d['cls']} at {d['speed']} km/h "
                  f"without Coulomb friction gives RMS {d['metrics']['rms_mil']:.3g} mil with DFF "
                  f"and {d['metrics_no_dff']['rms_mil']:.3g} mil without (against "
                  f"{r['metrics']['rms_mil']:.3g} and {r['metrics_no_dff']['rms_mil']:.3g} mil "
                  "with it). So friction is not what limits the feed-forward on rough roads: "
                  "the hull rate's RMS frequency is now "
                  f"{min(x['hull_rate_rms_freq_hz'] for x in isos):.1f} to "
                  f"{max(x['hull_rate_rms_freq_hz'] for x in isos):.1f} Hz (against "
                  f"{min(x['hull_rate_rms_freq_hz'] for x in thesis):.2f} to "
                  f"{max(x['hull_rate_rms_freq_hz'] for x in thesis):.2f} Hz on the sines), where the thesis's G_ff (3.5), fitted to "
                  "the thesis's plant, no longer inverts this one (this valve "
                  "model rolls G_u off from about 3.75 Hz, where the thesis's fitted (3.3) has "
                  "a 7.96 Hz pole pair), and the loop's own rejection falls with frequency."]
    L += ["", "Figures: `stabilization_thesis_roads.png`"
          + (", `stabilization_iso.png`." if isos else "."), ""]
    return "\n".join(L)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="seconds per run (default 20)")
    ap.add_argument("--no-iso", action="store_true", help="skip the ISO 8608 runs")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="parallel processes (default: min(2, CPUs))")
    ap.add_argument("--chunk", type=int, default=20,
                    help="integrator chunk length for the ISO runs (grid intervals per CVODES "
                         "call; shorter is faster when events are dense, same results)")
    ap.add_argument("--out", default=str(OUT))
    a = ap.parse_args(argv)
    out = io.out_dir(a.out)
    t0 = time.perf_counter()
    thesis_c, diag_c, iso_c = cases(a.duration, not a.no_iso, a.chunk)
    todo = iso_c + thesis_c + diag_c          # longest first for the pool
    res = run_all(todo, a.jobs)
    isos, thesis, rest = res[:len(iso_c)], res[len(iso_c):len(iso_c) + 4], res[len(iso_c) + 4:]
    diag = {tag: [r for r in rest if r["diag"] == tag] for tag in DIAGNOSTICS}
    diag["iso"] = [r for r in isos if r["group"] == "iso_diag"]
    isos = [r for r in isos if r["group"] == "iso"]
    wall = time.perf_counter() - t0
    fig_runs(out / "stabilization_thesis_roads.png", thesis,
             "Stabilisation error on the thesis's roads (Appendix 3 sine; sine at the quoted peak hull rate)")
    if isos:
        fig_runs(out / "stabilization_iso.png", isos,
                 f"Stabilisation error on ISO 8608 roads (seed {ISO_SEED}, rigid hull 4.6 m)")
    md = markdown(thesis, diag, isos, a.duration, wall)
    (out / "stabilization.md").write_text(md, encoding="utf-8")
    strip = lambda rs: [{k: v for k, v in r.items() if k != "series"} for r in rs]
    io.write_json(out / "stabilization.json", {"thesis_roads": strip(thesis),
                                               "diagnostics": {k: strip(v) for k, v in diag.items()},
                                               "iso8608": strip(isos)})
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
