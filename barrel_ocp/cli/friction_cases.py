"""`barrel-ocp friction-cases`: the friction test bed's cases (parse, run
`barrel_ocp.jobs.friction_cases`, write)."""
from __future__ import annotations

import math
import sys


def register(sub):
    f = sub.add_parser("friction-cases", help="run the friction test bed cases (thesis Appendix 2)",
                       description="Run the fourteen friction test bed cases (the twelve "
                       "Appendix 2 rows and two cases that reach the stops) from rest, stuck, "
                       "and write summary.json, one CSV and one PNG per case.")
    f.add_argument("--model", default="friction_testbed",
                   help="model file (TOML) with parameters and cases (default: shipped friction_testbed)")
    f.add_argument("--duration", type=float, default=None,
                   help="seconds per case (default: the model file's run.duration_s; shipped: 20)")
    f.add_argument("--out", default="out/friction-cases", help="output directory (default: out/friction-cases)")
    f.add_argument("--json", action="store_true", help="print the summary JSON on stdout, nothing else")
    f.set_defaults(func=run)
    return f


def run(args):
    from ..jobs.friction_cases import friction_cases
    from ..output import files
    from ..output.figures.base import save

    def progress(i, n, case, row, wall_s):
        sys.stderr.write(f"case {i:2d}/{n}: A_T={case['A_T']:g} f_T={case['f_T']:.4g} "
                         f"A_D={case['A_D']:g} f_D={case['f_D']:.4g}: {row['mode_changes']} "
                         f"mode changes, stops {row['reached_stop']}, stuck "
                         f"{row['stuck_fraction']:.0%} ({wall_s:.2f} s)\n")
        sys.stderr.flush()

    from ..config.model_file import load_model
    from ..errors import InputError
    from ..jobs.simulate import MAX_SAMPLES
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise InputError(f"--duration {args.duration} must be a positive number of seconds")
    mf = load_model(args.model)
    dt = float(mf.section("run").get("dt_s", 1e-3))
    if args.duration is not None and args.duration / dt > MAX_SAMPLES:
        raise InputError(f"--duration {args.duration:g} s is {args.duration / dt:.3g} output "
                         f"samples per case at dt_s = {dt:g} s; at most {MAX_SAMPLES:.0e} "
                         f"(--duration <= {MAX_SAMPLES * dt:g} s)")
    out = files.check_out(args.out)
    res = friction_cases(args.model, args.duration, progress)
    figs = {} if args.no_plots else res.plot()
    with files.output_set(out) as d:
        for i in range(len(res.cases)):
            files.write_csv(d / f"case{i + 1:02d}.csv", res.timeseries(i))
        for name, fig in figs.items():
            save(fig, d / f"{name}.png")
        files.write_json(d / "summary.json", res.summary)
    if args.json:
        print(files.dumps(res.summary))
    else:
        sys.stderr.write(f"wrote {out}/summary.json, case*.csv"
                         + ("" if args.no_plots else ", case*.png") + "\n")
