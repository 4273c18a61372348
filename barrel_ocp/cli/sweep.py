"""`barrel-ocp sweep`: Monte Carlo and design sweeps of `simulate` (parse, run, write)."""
from __future__ import annotations

import sys


def register(sub):
    s = sub.add_parser("sweep", help="Monte Carlo and design sweeps of simulate runs",
                       description="Run every case of a sweep spec (axes crossed into cases, "
                       "parameter spreads drawn per case from the seed) on local worker "
                       "processes or a Dask cluster. Writes results.jsonl (one line a case, as "
                       "it finishes; a rerun skips finished cases), summary.json, cases.csv and "
                       "figures to --out.")
    s.add_argument("spec", metavar="SPEC.toml", help="the sweep spec file")
    s.add_argument("--out", default="out/sweep", help="output directory (default out/sweep)")
    s.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: the core count; 1 runs in this process)")
    s.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="Dask scheduler: tcp://HOST:PORT or a scheduler file (needs the 'sweep' "
                   "extra, dask[distributed])")
    s.add_argument("--json", action="store_true", help="print the summary JSON on stdout, nothing else")
    s.set_defaults(func=run)
    return s


def run(args):
    from ..errors import InputError
    from ..jobs.sweep import load_spec, make_executor, sweep

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers {args.workers} must be >= 1")
    if args.workers is not None and args.scheduler is not None:
        raise InputError("--workers and --scheduler exclude each other (the cluster has its workers)")
    spec = load_spec(args.spec)
    executor = make_executor(scheduler=args.scheduler) if args.scheduler else None
    try:
        res = sweep(spec, args.out, workers=args.workers, executor=executor,
                    plots=not args.no_plots)
    finally:
        if executor is not None:
            executor.shutdown(cancel_futures=sys.exc_info()[0] is not None)
    s = res.summary
    if args.json:
        from ..output import files
        print(files.dumps(s))
    else:
        m = s["metrics"]
        line = (f"{s['finished']}/{s['cases']} cases ({res.ran} run now), {s['failed']} failed")
        if m["rms_mrad"].get("n"):
            line += (f"; RMS error p50 {m['rms_mrad']['p50']:.3g} / p95 {m['rms_mrad']['p95']:.3g} mrad, "
                     f"peak p50 {m['peak_mrad']['p50']:.3g} / p95 {m['peak_mrad']['p95']:.3g} mrad")
        sys.stderr.write(f"{line}; wrote {res.out}/\n")
