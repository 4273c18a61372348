"""Benchmark of the fast simulation path: RK4 (compiled, and interpreted as without a C
compiler) against CVODES and scipy's LSODA, all in the same process, on the thesis's road
cases and an ISO 8608 class B road.

    python experiments/benchmarks/fast.py            # about 10-20 min on a loaded 2-core VM
    python experiments/benchmarks/fast.py --quick    # LSODA and the interpreted path on the
                                                     # 40 km/h case only

Cases (`barrel-ocp simulate` with default gains, dither on): the Appendix 3 sine at 20 and
40 km/h, the sines of the thesis's quoted peak hull rates (0.016 rad/s at 20 km/h, 0.008
at 40 km/h), 40 km/h without disturbance feed-forward (the thesis's comparison run), all
20 s; ISO 8608 class B (seed 0, rigid hull) at 40 km/h, 5 s.

Per case: integration wall time (the least of --repeats warm runs; compilation and the
other builds before the timing, reported apart), the peak stabilisation error (after
settle_s) against an rtol 1e-10, atol 1e-12 CVODES run (CVODES itself timed once: its runs
are long enough to average the machine's noise), and whether the events (guard,
mode after, time within 0.1 ms) are the same. LSODA: `simulate.py`'s baseline (scipy
solve_ivp on the same compiled right-hand side, guards and resets, at the model file's
rtol/atol), timed once (--lsoda-repeats N: the least of N runs). Prints a table of ratios;
writes experiments/out/benchmark_fast.json.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from simulate import ScipyHybrid, machine  # noqa: E402  (the LSODA baseline)

from barrel_ocp.analysis import metrics  # noqa: E402
from barrel_ocp.jobs.simulate import road_overrides  # noqa: E402
from barrel_ocp.output import files as io  # noqa: E402
from barrel_ocp.systems.elevation_axis import ElevationAxis  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "out"
CASES = [
    dict(label="sine 40 km/h", speed=40.0),
    dict(label="sine 20 km/h", speed=20.0),
    dict(label="sine 20 km/h, 0.016 rad/s", speed=20.0, peak=0.016),
    dict(label="sine 40 km/h, 0.008 rad/s", speed=40.0, peak=0.008),
    dict(label="sine 40 km/h, no DFF", speed=40.0, dff="none"),
    dict(label="ISO 8608 B 40 km/h", speed=40.0, road="iso8608:B", duration=5.0),
]


def peak(ax, res):
    e = res.value("barrel.flange.phi") - res.value("reference.theta_ref")
    return metrics.stabilization(res.t, e, min(ax.settle_s, 0.5 * res.t[-1]))["peak_mrad"]


def same_events(a, b, tol=1e-4):
    return len(a.events) == len(b.events) and all(
        x.guard == y.guard and x.mode_after == y.mode_after and abs(x.t - y.t) < tol
        for x, y in zip(a.events, b.events))


def timed(ax, D, ov, repeats, **kw):
    walls, res = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = ax.run(D, ov, **kw)
        walls.append(time.perf_counter() - t0)
    return min(walls), res


def case_run(c, repeats, lsoda, interp, lsoda_repeats=1):
    D = c.get("duration", 20.0)
    kw = dict(road=c.get("road"), dff=c.get("dff"))
    t0 = time.perf_counter()
    ax = ElevationAxis(integrator="rk4", **kw)
    ov = road_overrides(ax, c["speed"], c.get("peak"))
    ax.run(D, ov)                                   # builds and compiles the modes it enters
    build = time.perf_counter() - t0
    hi = ax.integrator
    out = {"label": c["label"], "duration_s": D, "build_s": build,
           "compile_s": hi.build_stats.get("compile_s", 0.0),
           "libraries_compiled": hi.build_stats.get("libraries_compiled", 0),
           "libraries_reused": hi.build_stats.get("libraries_reused", 0)}
    out["rk4_s"], r = timed(ax, D, ov, repeats)
    ax.run(0.2, ov, integrator="cvodes")            # CVODES's integrators built
    out["cvodes_s"], rc = timed(ax, D, ov, 1, integrator="cvodes")   # long: timed once
    tight_ax = ElevationAxis(rtol=1e-10, atol=1e-12, sampled_road=False, **kw)   # the exact road
    rt = tight_ax.run(D, ov)
    pt = peak(tight_ax, rt)
    out.update(events=len(r.events), peak_tight_mrad=pt,
               rk4_err_pct=100 * (peak(ax, r) / pt - 1), cvodes_err_pct=100 * (peak(ax, rc) / pt - 1),
               rk4_same_events=same_events(r, rt), cvodes_same_events=same_events(rc, rt),
               rk4_stats={k: v for k, v in r.stats.items() if k.startswith("rk4") or k == "integrator"})
    if interp:
        ai = ElevationAxis(integrator="rk4", **kw)
        ai.integrator.compiled = False
        ai.run(D, ov)
        out["interp_s"], ri = timed(ai, D, ov, repeats)
        out["interp_err_pct"] = 100 * (peak(ai, ri) / pt - 1)
        out["interp_same_events"] = same_events(ri, rt)
    if lsoda:
        walls = []
        for _ in range(lsoda_repeats):
            sh = ScipyHybrid(ax, ov, "LSODA", hi.solver_opts["reltol"], hi.solver_opts["abstol"])
            sh.set_inputs(D)           # the sampled road's inputs, as `ax.run` makes them
            sh.fast(ax.system.initial_mode)
            t0 = time.perf_counter()
            try:
                tg, _, e = sh.run(D)
            except (RuntimeError, TypeError) as err:     # the baseline's own failures
                out["lsoda_error"] = f"{type(err).__name__}: {err}"
                return out
            walls.append(time.perf_counter() - t0)
        out["lsoda_s"] = min(walls)
        pk = metrics.stabilization(tg, e, min(ax.settle_s, 0.5 * D))["peak_mrad"]
        out["lsoda_err_pct"] = 100 * (pk / pt - 1)
        out["lsoda_events"] = len(sh.events)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", type=int, default=None, help="run only case N (0-based)")
    ap.add_argument("--lsoda-repeats", type=int, default=1,
                    help="LSODA timed as the least of this many runs (default 1: its runs are "
                         "long enough to average the machine's noise on an idle machine)")
    ap.add_argument("--out", default=str(OUT))
    a = ap.parse_args(argv)
    info = machine()
    info["nproc"] = os.cpu_count()
    try:
        info["lscpu"] = subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()[:15]
    except OSError:
        info["lscpu"] = []
    say = lambda s: (sys.stderr.write(s + "\n"), sys.stderr.flush())
    rows = []
    todo = CASES if a.only is None else [CASES[a.only]]
    for i, c in enumerate(todo):
        main_case = c is CASES[0] or c is CASES[-1]
        say(f"{c['label']} ...")
        rows.append(case_run(c, a.repeats, lsoda_repeats=a.lsoda_repeats,
                             lsoda=main_case or not a.quick,
                             interp=main_case or not a.quick))
    hdr = (f"{'case':28s} {'rk4 [s]':>8s} {'CVODES':>8s} {'interp.':>8s} {'LSODA':>8s} "
           f"{'LSODA/rk4':>9s} {'CV/rk4':>7s} {'CV/int':>7s} {'rk4 err':>9s} {'CV err':>9s} "
           f"{'events':>6s} {'same':>5s}")
    lines = [f"{info['cpu']}, nproc {info['nproc']}, Python {info['python']}, CasADi "
             f"{info['casadi']}, scipy {info['scipy']}; 1-min load average at the start "
             f"{info['load_average_1min']:.1f}", "", hdr, "-" * len(hdr)]
    f = lambda r, k: f"{r[k]:8.3f}" if k in r else f"{'-':>8s}"
    q = lambda r, a_, b: f"{r[a_] / r[b]:.1f}" if a_ in r and b in r else "-"
    for r in rows:
        lines.append(f"{r['label']:28s} {f(r, 'rk4_s')} {f(r, 'cvodes_s')} {f(r, 'interp_s')} "
                     f"{f(r, 'lsoda_s')} {q(r, 'lsoda_s', 'rk4_s'):>9s} {q(r, 'cvodes_s', 'rk4_s'):>7s} "
                     f"{q(r, 'cvodes_s', 'interp_s'):>7s} {r['rk4_err_pct']:+8.4f}% "
                     f"{r['cvodes_err_pct']:+8.4f}% {r['events']:6d} "
                     f"{'yes' if r['rk4_same_events'] else 'NO':>5s}")
    lines.append("")
    for r in rows:
        lines.append(f"{r['label']}: build {r['build_s']:.2f} s (compile {r['compile_s']:.2f} s, "
                     f"{r['libraries_compiled']} libraries compiled, {r['libraries_reused']} "
                     f"reused); rk4 {r['rk4_stats']}"
                     + (f"; interpreted err {r['interp_err_pct']:+.4f}%, same events "
                        f"{r['interp_same_events']}" if "interp_s" in r else "")
                     + (f"; LSODA err {r['lsoda_err_pct']:+.4f}%, {r['lsoda_events']} events"
                        if "lsoda_s" in r else "")
                     + (f"; LSODA baseline failed: {r['lsoda_error']}" if "lsoda_error" in r
                        else ""))
    print("\n".join(lines))
    out = io.out_dir(a.out)
    io.write_json(out / "benchmark_fast.json", {"machine": info, "runs": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
