"""`barrel-ocp simulate`: closed-loop road runs (parse, run `barrel_ocp.simulate`, write)."""
from __future__ import annotations

import sys
import time


def register(sub):
    s = sub.add_parser("simulate", help="closed-loop run of the elevation axis on a road",
                       description="Simulate the stabilised elevation axis on a road at "
                       "constant speed and report the stabilisation error (thesis Chapter 4). "
                       "Writes summary.json, timeseries.csv, timeseries.mat, stabilization.png "
                       "and states.png to --out.")
    s.add_argument("--speed", type=float, required=True, metavar="KMH",
                   help="vehicle speed, 0 < v <= 100 km/h")
    s.add_argument("--duration", type=float, default=20.0, metavar="S", help="seconds (default 20)")
    s.add_argument("--road", default=None, help="sine | bump | iso8608:CLASS[:SEED] | csv:FILE "
                   "(default: the model file's options.road; shipped: sine)")
    s.add_argument("--peak-hull-rate", type=float, default=None, metavar="RAD_S",
                   help="choose the sine amplitude giving this peak hull rate (thesis: "
                   "0.016 at 20 km/h, 0.008 at 40 km/h)")
    s.add_argument("--dff", choices=("thesis", "derived", "none"), default=None,
                   help="disturbance feed-forward: thesis (3.5), derived from this model, or "
                   "none (default: the model file's options.dff; shipped: thesis)")
    s.add_argument("--compare-dff", action="store_true",
                   help="also run without disturbance feed-forward and compare")
    s.add_argument("--no-dither", action="store_true", help="switch the valve dither off")
    s.add_argument("--hull", default=None, help="point | rigid[:LENGTH_M] | suspended (default: the model "
                   "file's options.hull; shipped: point on the sine road, rigid 4.6 m otherwise; suspended: the model file's [suspension])")
    s.add_argument("--gyro-noise", type=int, default=None, metavar="SEED",
                   help="gyro angle random walk and bias instability on (the model file's "
                   "gyro_*.arw, bias_instability), realised from SEED (default: ideal gyros)")
    s.add_argument("--gains", default=None, metavar="FILE",
                   help="controller gains TOML ([gains] table, as tune writes)")
    s.add_argument("--settle", type=float, default=None, metavar="S",
                   help="metrics start after S seconds (default: the model file's "
                   "options.settle_s; shipped: 2)")
    s.add_argument("--integrator", choices=("rk4", "cvodes"), default="rk4",
                   help="rk4: fixed-step RK4, compiled with the C compiler if there is one "
                   "(default); cvodes: variable-step BDF")
    s.add_argument("--model", default="elevation_axis", help="model file (default: shipped elevation_axis)")
    s.add_argument("--out", default="out/simulate", help="output directory (default out/simulate)")
    s.add_argument("--json", action="store_true", help="print the summary JSON on stdout, nothing else")
    s.set_defaults(func=run)
    return s


def run(args):
    from ..jobs.simulate import simulate
    from ..output import files
    from ..output.figures.base import save
    from . import solver_output

    out = files.check_out(args.out)
    started = time.perf_counter()
    last = [started]

    def progress(t):
        now = time.perf_counter()
        if now - started > 2.0 and now - last[0] > 1.0:
            last[0] = now
            sys.stderr.write(f"  simulated {t:6.2f} / {args.duration:g} s\n")

    with solver_output.collect("simulate") as solver_warnings:
        res = simulate(args.speed, args.duration, model=args.model, road=args.road,
                       hull=args.hull, dff=args.dff, compare_dff=args.compare_dff,
                       dither=not args.no_dither, gains=args.gains, settle_s=args.settle,
                       peak_hull_rate=args.peak_hull_rate, progress=progress,
                       integrator=args.integrator, gyro_noise=args.gyro_noise)
    res.summary["warnings"] = res.summary.get("warnings", []) + solver_warnings
    cols = res.timeseries()
    figs = {} if args.no_plots else res.plot()
    with files.output_set(out) as d:
        files.write_json(d / "summary.json", res.summary)
        files.write_csv(d / "timeseries.csv", cols)
        files.write_mat(d / "timeseries.mat", cols)
        for name, fig in figs.items():
            save(fig, d / f"{name}.png")
    m = res.summary["metrics"]
    cav = res.summary["pressures"]
    if cav["below_threshold_s"] > 0:
        sys.stderr.write(f"barrel-ocp simulate: warning: a chamber pressure fell below the "
                         f"cavitation threshold {cav['threshold_bar']:g} bar gauge for "
                         f"{cav['below_threshold_s']:.3g} s (min p_a {cav['p_a_min_bar']:.3g}, "
                         f"p_b {cav['p_b_min_bar']:.3g} bar gauge): the fluid model is outside "
                         "its range there\n")
    if args.json:
        print(files.dumps(res.summary))
    else:
        sys.stderr.write(f"peak error {m['peak_mrad']:.4g} mrad ({m['peak_mil']:.3g} mil), RMS "
                         f"{m['rms_mrad']:.4g} mrad; {res.summary['events']['count']} events; "
                         f"p_a {cav['p_a_min_bar']:.3g}..{cav['p_a_max_bar']:.3g} bar, p_b "
                         f"{cav['p_b_min_bar']:.3g}..{cav['p_b_max_bar']:.3g} bar gauge; "
                         f"integration {res.summary['wall_s']:.2f} s; wrote {out}/\n")
