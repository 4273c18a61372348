"""`barrel-ocp tune`: optimal PID and feed-forward gains (CLI layer only)."""
from __future__ import annotations

import sys
import time


def register(sub):
    s = sub.add_parser("tune", help="optimal PID and feed-forward gains (gradient-based, through the hybrid model)",
                       description="Tune the position PI, velocity PID, velocity and disturbance "
                       "feed-forward, load-pressure feedback and friction feed-forward gains "
                       "by SLSQP (scipy) with exact gradients through the hybrid model "
                       "(friction, stops, valve limits), and test the result for first-order "
                       "optimality (KKT).")
    s.add_argument("--model", default="elevation_axis", help="model file (default: shipped elevation_axis)")
    s.add_argument("--objective", default=None, metavar="FILE",
                   help="TOML with a [tune] table replacing the model file's")
    s.add_argument("--free", default=None, metavar="LIST",
                   help="comma-separated gains to tune (others frozen), e.g. vel_kp,vel_ki")
    s.add_argument("--from", dest="start", default=None, metavar="FILE",
                   help="start gains (a gains TOML; default: the model file's, Table 2, with a free "
                   "k_fc at its physical value, tune.friction_ff_start)")
    s.add_argument("--max-iter", type=int, default=100, metavar="N",
                   help="SLSQP iterations (default 100)")
    s.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes for the road cases (default: cores)")
    s.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="run the cases on a Dask cluster: tcp://HOST:PORT or a scheduler file "
                   "(needs the 'sweep' extra, dask[distributed])")
    s.add_argument("--no-gradient-check", action="store_true", help="skip the finite-difference check")
    s.add_argument("--out", default="out/tune", help="output directory (default out/tune)")
    s.add_argument("--json", action="store_true", help="print the summary JSON on stdout, nothing else")
    s.set_defaults(func=run)


def run(args):
    from ..config.gains import read_gains
    from ..config.model_file import write_toml
    from ..errors import InputError
    from ..jobs.tune import tune
    from ..output import files as io
    from ..output.figures.base import save

    out = io.check_out(args.out)
    free = [k.strip() for k in args.free.split(",") if k.strip()] if args.free else None
    if args.free is not None and not free:
        raise InputError("--free needs at least one gain name")
    start = None
    if args.start:
        start = {k.split(".", 1)[1]: v for k, v in read_gains(args.start).items()}
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers {args.workers} must be >= 1")
    t0 = time.perf_counter()
    say = lambda m: (sys.stderr.write(m + "\n"), sys.stderr.flush())
    executor = None
    if args.scheduler:
        from ..jobs.sweep import make_executor
        executor = make_executor(scheduler=args.scheduler)
    try:
        res = tune(args.model, args.objective, start, free, args.max_iter, say, args.workers,
                   not args.no_gradient_check, executor=executor)
    finally:
        if executor is not None:
            executor.shutdown()
    res.wall_s = wall = time.perf_counter() - t0
    summary = res.summary
    figs = {} if args.no_plots else res.plot()
    with io.output_set(out) as d:
        write_toml(d / "gains.toml", {"meta": {"source": "barrel-ocp tune", "model": args.model,
                                               "objective_initial": res.objective_initial,
                                               "objective_final": res.objective_final},
                                      "gains": res.gains})
        io.write_json(d / "summary.json", summary)
        for name, fig in figs.items():
            save(fig, d / f"{name}.png")
    if args.json:
        print(io.dumps(summary))
    else:
        say(f"objective {res.objective_initial:.4g} -> {res.objective_final:.4g} in "
            f"{res.iterations} iterations ({wall:.0f} s; {res.runs['sensitivity']} sensitivity and "
            f"{res.runs['plain']} plain evaluations); {'converged' if res.converged else 'NOT converged'}: "
            f"{res.message}; min damping {res.margins['min_damping']:.3f}; wrote {out}/gains.toml")
