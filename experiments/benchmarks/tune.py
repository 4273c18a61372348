"""Benchmark of `barrel-ocp tune`'s optimiser: scipy's SLSQP (`barrel_ocp.jobs.tune.optimise`)
against the hand-written trust-region SQP it replaced, in the same process, on the same
problem (the default [tune] table, start, scaling, bounds and constraints).

    python experiments/benchmarks/tune.py              # both, then a complete tune() (see the README for times)
    python experiments/benchmarks/tune.py --quick      # SLSQP only
    python experiments/benchmarks/tune.py --eager      # also SLSQP with values from sensitivity runs
    python experiments/benchmarks/tune.py --no-tune --same-as out/tune/summary.json

Each method gets a fresh `Tuner` (new worker pool, empty cache) and is timed from the first
evaluation at the start to the end of the optimisation (no gradient check). The old
optimiser is not in the package any more: its `optimise` is read from the git history
(commit OLD_REV, the last with it) and run on today's Tuner. Printed per method: wall time,
problem evaluations with sensitivities and without (each evaluation runs every road case
and the step), final objective, largest constraint violation, least closed-loop damping,
the first-order optimality test's stationarity, and how the run stopped; then the ratios
against the old optimiser. Also the wall time of a complete `tune()` (gradient check
included, as `barrel-ocp tune` runs it). Writes experiments/out/benchmark_tune.json.
"""
from __future__ import annotations

import argparse
import ast
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import scipy.optimize

from barrel_ocp.jobs.blas import one_blas_thread
from barrel_ocp.output import files as io
from barrel_ocp.jobs.tune import Tuner, kkt, optimise, prepare, tune

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "experiments" / "out"
OLD_REV = "fc50a67"          # the last commit whose barrel_ocp/tune.py has the trust-region SQP


def old_optimise():
    """The trust-region SQP's `optimise` from git history (None if git cannot show it)."""
    try:
        src = subprocess.run(["git", "show", f"{OLD_REV}:barrel_ocp/tune.py"], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    fn = next(n for n in ast.parse(src).body if isinstance(n, ast.FunctionDef) and n.name == "optimise")
    ns = {"np": np, "scipy": scipy}
    exec(compile(ast.Module([fn], []), f"{OLD_REV}:barrel_ocp/tune.py", "exec"), ns)
    return ns["optimise"]


def run_method(name, setup, workers, eager=False, old=None):
    """One optimisation from the start on a fresh Tuner; `old`: the old optimiser."""
    obj, base, g0, _ = setup
    tuner = Tuner("elevation_axis", obj, g0, base, workers, eager=eager)
    try:
        t0 = time.perf_counter()
        z0 = tuner.z_of(g0)
        ev0 = tuner.evaluate(z0)
        with one_blas_thread():   # as tune() and the command line run
            if old is not None:       # its defaults: 30 iterations, radius 0.05
                z, hist, message = old(tuner, z0, np.zeros(len(z0)), np.ones(len(z0)), 30)
                rule = message
            else:
                z, hist, rule, message, _ = optimise(tuner, z0, 100)
        ev = tuner.evaluate(z)
        wall = time.perf_counter() - t0
        ref = 1e-3 * float(np.linalg.norm(ev0["df"]))
        k = kkt(ev, z, tuner.constraint_names, tuner.free, grad_ref=ref)
        return {"method": name, "wall_s": wall, "sensitivity_evals": tuner.counts["sensitivity"],
                "plain_evals": tuner.counts["plain"], "iterations": len(hist) - 1,
                "objective": float(ev["f"]), "max_violation": float(max(0.0, -np.min(ev["c"]))),
                "min_damping": float(ev["zeta"]), "stationarity": k["stationarity"],
                "kkt_passed": k["passed"], "stop": rule, "message": message,
                "gains": tuner.gains(z)}
    finally:
        tuner.close()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="SLSQP only (no old optimiser)")
    ap.add_argument("--eager", action="store_true", help="also SLSQP with every value from a sensitivity run")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--no-tune", action="store_true", help="skip the complete tune() timing")
    ap.add_argument("--same-as", metavar="SUMMARY", default=None,
                    help="a `barrel-ocp tune` summary.json: say whether its gains are the SLSQP row's")
    args = ap.parse_args(argv)
    old = None if args.quick else old_optimise()
    if not args.quick and old is None:
        print(f"(git cannot show {OLD_REV}:barrel_ocp/tune.py here: the old optimiser is skipped)")
    setup = prepare()
    methods = [("SLSQP", False, None)]
    if args.eager:
        methods.append(("SLSQP, values from sensitivity runs", True, None))
    if old is not None:
        methods.append(("trust-region SQP (old)", False, old))
    rows = []
    for name, eager, fn in methods:
        print(f"running {name} ...", flush=True)
        rows.append(run_method(name, setup, args.workers, eager, fn))
    full = None
    if not args.no_tune:
        t0 = time.perf_counter()
        res = tune(workers=args.workers)
        full = {"wall_s": time.perf_counter() - t0, "objective": res.objective_final,
                "converged": res.converged, "gradient_check_max_rel_err":
                    res.gradient_check["max_rel_err"], "runs": res.runs,
                "same_gains_as_benchmark_run": res.gains == rows[0]["gains"]}
    print(f"\n{'method':38s} {'wall [s]':>9s} {'sens':>5s} {'plain':>6s} {'iter':>5s} {'objective':>10s} "
          f"{'viol':>8s} {'damping':>8s} {'station.':>9s}  stop")
    for r in rows:
        print(f"{r['method']:38s} {r['wall_s']:9.1f} {r['sensitivity_evals']:5d} {r['plain_evals']:6d} "
              f"{r['iterations']:5d} {r['objective']:10.4f} {r['max_violation']:8.2g} "
              f"{r['min_damping']:8.3f} {r['stationarity']:9.3f}  {r['stop']}")
    base = rows[-1] if old is not None else None
    if base is not None:
        for r in rows[:-1]:
            print(f"{r['method']} / old: wall {r['wall_s'] / base['wall_s']:.2f}, sensitivity "
                  f"evaluations {r['sensitivity_evals'] / base['sensitivity_evals']:.2f}, objective "
                  f"{r['objective'] / base['objective']:.3f}")
    if full:
        print(f"complete tune() (gradient check included): {full['wall_s']:.1f} s, objective "
              f"{full['objective']:.4f}, converged {full['converged']}, gradient check "
              f"{full['gradient_check_max_rel_err']:.2e}, runs {full['runs']}, same gains as the "
              f"SLSQP row: {full['same_gains_as_benchmark_run']}")
    same = None
    if args.same_as:
        import json
        other = json.load(open(args.same_as))["gains"]
        same = {"summary": args.same_as, "identical": other == rows[0]["gains"],
                "max_abs_diff": {k: abs(other[k] - v) for k, v in rows[0]["gains"].items()}}
        print(f"gains identical to {args.same_as}: {same['identical']}")
    OUT.mkdir(parents=True, exist_ok=True)
    io.write_json(OUT / "benchmark_tune.json", {"methods": rows, "tune": full, "same_as": same})
    return 0


if __name__ == "__main__":
    sys.exit(main())
