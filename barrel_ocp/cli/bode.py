"""`barrel-ocp bode`: frequency responses, fits, feed-forward and margins (parse, run
`barrel_ocp.bode`, write)."""
from __future__ import annotations

import math
import sys
import time

from ..errors import InputError


def _freqs(text):
    """'1,2.5,10' -> [1.0, 2.5, 10.0] (Hz, positive, finite)."""
    try:
        vals = [float(v) for v in str(text).replace(" ", "").split(",") if v != ""]
    except ValueError:
        raise InputError(f"--freqs {text!r}: give comma-separated frequencies in Hz, "
                         "e.g. 1,5,10") from None
    if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
        raise InputError(f"--freqs {text!r}: frequencies must be positive finite numbers [Hz]")
    return vals


def register(sub):
    b = sub.add_parser("bode", help="frequency responses G_u, G_d, fits, G_ff and margins",
                       description="Open-loop frequency responses of the plant (only the "
                       "valve's LVDT loop closed, Coulomb friction off, thesis Section 3.2): "
                       "G_u (velocity command through k_s to barrel rate) and G_d (hull rate "
                       "to barrel rate) at the Table 1 frequencies and on a fine grid, their "
                       "fits of the orders of (3.2)-(3.3), the feed-forward G_ff = -G_d/G_u "
                       "made proper (3.5), loop margins, closed-loop poles and the "
                       "load-pressure feedback study. Writes summary.json, bode.png, gff.png and "
                       "lpfb.png to --out, and with --export the linear model as a .mat file.")
    b.add_argument("--method", choices=("linear", "sweep"), default="linear",
                   help="linear: exact linearisation (default); sweep: simulated sine tests "
                   "of 0.1 rad/s through the nonlinear model")
    b.add_argument("--out", default="out/bode", help="output directory (default out/bode)")
    b.add_argument("--json", action="store_true", help="print the summary JSON on stdout, nothing else")
    b.add_argument("--model", default="elevation_axis", help="model file (default: shipped elevation_axis)")
    b.add_argument("--pole", type=float, default=None, metavar="RAD_S",
                   help="poles added to -G_d/G_u to make G_ff proper [rad/s] (default: the "
                   "model file's options.dff_pole_rad_s; shipped: 700)")
    b.add_argument("--freqs", default=None, metavar="HZ,HZ,...",
                   help="frequencies [Hz] instead of the fine grid (linear) or of the Table 1 "
                   "frequencies (sweep)")
    b.add_argument("--export", default=None, metavar="FILE.mat",
                   help="also write the linear model to FILE.mat (MATLAB v5; replaced if it "
                   "exists): A, B, C, D with inputs [u; omega_h] (velocity command, hull rate "
                   "[rad/s]) and output the barrel rate [rad/s], for ss(A, B, C, D); "
                   "state_names, input_names, output_names (and *_units) as column cell "
                   "arrays; x_op, x_shift: the plant's state is x_op + x + x_shift omega_h; Gu_num, Gu_den, Gd_num, Gd_den, "
                   "Gff_num, Gff_den as row vectors in descending powers of s, for tf(num, "
                   "den); description, this layout. Loads with scipy.io.loadmat too")
    b.set_defaults(func=run)
    return b


def run(args):
    from ..jobs.bode import bode
    from ..output import files
    from ..output.figures.base import save

    if args.pole is not None and not (math.isfinite(args.pole) and args.pole > 0):
        raise InputError(f"--pole {args.pole} rad/s must be a positive number")
    freqs = _freqs(args.freqs) if args.freqs is not None else None
    export = files.mat_path(args.export) if args.export is not None else None
    out = files.check_out(args.out)
    t0 = time.perf_counter()

    def progress(which, f, r):
        if not args.json:
            sys.stderr.write(f"  sweep {which} {f:7.3g} Hz: {r['db']:8.3f} dB "
                             f"{r['phase_deg']:8.2f} deg ({r['wall_s']:.2f} s)\n")

    res = bode(args.model, method=args.method, pole_rad_s=args.pole, freqs_hz=freqs,
               progress=progress)
    summary = res.summary
    figs = {} if args.no_plots else res.plot()
    with files.output_set(out) as d:
        files.write_json(d / "summary.json", summary)
        for name, fig in figs.items():
            save(fig, d / f"{name}.png")
        if export is not None:
            files.write_mat_variables(export, res.export_variables())
    if args.json:
        print(files.dumps(summary))
    else:
        m = summary["margins"]
        pk = summary["Gd_peak"]
        sys.stderr.write(
            f"G_d peak {pk['db']:.1f} dB at {pk['freq_hz']:.2f} Hz (hydraulic resonance, damping "
            f"{pk['damping']:.2g}); G_u(0) = {summary['Gu_dc_db']:.3f} dB; closed loop min damping "
            f"{m['min_damping']:.4f} at {m['least_damped_hz']:.2f} Hz; velocity loop GM "
            f"{m['velocity_loop']['gm_min_db']:.2f} dB, crossover "
            f"{m['velocity_loop']['crossover_hz']:.2f} Hz; position loop PM "
            f"{m['position_loop']['pm_at_crossover_deg']:.1f} deg at "
            f"{m['position_loop']['crossover_hz']:.2f} Hz; {time.perf_counter() - t0:.1f} s; "
            f"wrote {out}/" + (f" and {export}" if export is not None else "") + "\n")
