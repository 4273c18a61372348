"""Benchmark: wall time of the gradient method and of the grid search on the same windows,
in the same process, after the model is built, and their ratio.

    python experiments/benchmarks/identify.py [--data FILE] [--windows thesis|auto]
                                              [--weights amplitude|none] [--repeat N] [--json]

Default: the shipped SYNTHETIC record (barrel_ocp/data/datak.mat), the thesis protocol (the
twelve Appendix 1 fit windows), the thesis grid K 21:0.1:23, T 0.002:0.0002:0.004, the
CLI's default window weights 'amplitude' (all 1 on the thesis windows: four per amplitude).
Timed:

  gradient (auto start)      least squares (scipy trf) from the data-driven start (the default)
  gradient (K=10, T=0.01)    the same from a far start
  grid (batched)             one integrator run per grid point for all windows (what
                             `identify --method grid` does)
  grid (per window)          one run per grid point AND window, as the thesis's m-file

Every figure is the minimum over `--repeat` runs (the machine may be shared), the grids
once each unless --repeat-grid is given. The model build (assembly, CVODES/IDAS function
generation, one warm-up run) is reported separately and not in any ratio.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

# One BLAS thread: the problems are small, and a threaded BLAS on a machine whose other
# cores are busy adds milliseconds of jitter to single calls (both methods alike).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from barrel_ocp import data as vd  # noqa: E402
from barrel_ocp.analysis import valve_fit as idf  # noqa: E402
from barrel_ocp.config.thesis import THESIS_GRID  # noqa: E402
from barrel_ocp.jobs.identify import grid_axes  # noqa: E402


def best_of(f, n):
    best, out = float("inf"), None
    for _ in range(max(1, n)):
        t0 = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=vd.EXAMPLE, help="datak file (default: the shipped record)")
    ap.add_argument("--windows", choices=("thesis", "auto"), default="thesis")
    ap.add_argument("--weights", choices=idf.WEIGHTS, default=idf.WEIGHTS[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--repeat-grid", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    rec = vd.load_datak(a.data)
    wins = vd.thesis_windows(rec) if a.windows == "thesis" else vd.auto_windows(rec)
    t0 = time.perf_counter()
    ident = idf.Identification(wins, weights=a.weights)
    build_s = time.perf_counter() - t0
    use = list(range(12)) if a.windows == "thesis" else None
    Ks, Ts = grid_axes(THESIS_GRID)
    t0 = time.perf_counter()
    ident._single_sim()                            # the one-valve rig of the per-window grid
    build_single_s = time.perf_counter() - t0

    rows = {}
    t, r = best_of(lambda: ident.fit(use), a.repeat)
    rows["gradient (auto start)"] = (t, r)
    t, r = best_of(lambda: ident.fit(use, idf.FAR_START), a.repeat)
    rows["gradient (K=10, T=0.01)"] = (t, r)
    t, r = best_of(lambda: ident.grid(Ks, Ts, use, with_ci=False), a.repeat_grid)
    rows["grid (batched)"] = (t, r)
    t, r = best_of(lambda: ident.grid(Ks, Ts, use, per_window=True, with_ci=False), a.repeat_grid)
    rows["grid (per window)"] = (t, r)

    n_w = len(use) if use is not None else len(ident.windows)
    wv = ident.window_weights(use)
    out = {"data": a.data, "synthetic": True, "windows": a.windows, "n_windows": n_w,
           "weights": a.weights, "window_weights_min_max": [float(wv.min()), float(wv.max())],
           "grid_points": int(Ks.size * Ts.size), "build_s": build_s,
           "build_single_valve_rig_s": build_single_s, "methods": {}, "ratios": {}}
    for name, (t, r) in rows.items():
        out["methods"][name] = {"wall_s": t, "K": r.K, "T": r.T, "cost": r.cost,
                                "iterations": r.iterations, "integrator_runs": r.evaluations}
    for g in ("grid (batched)", "grid (per window)"):
        for m in ("gradient (auto start)", "gradient (K=10, T=0.01)"):
            out["ratios"][f"{g} / {m}"] = rows[g][0] / rows[m][0]
    grad, grid = rows["gradient (auto start)"][1], rows["grid (batched)"][1]
    out["gradient_cost_le_grid_best"] = bool(grad.cost <= grid.cost)
    out["agree_within_grid_step"] = bool(abs(grad.K - grid.K) <= 0.1 + 1e-12
                                         and abs(grad.T - grid.T) <= 0.0002 + 1e-12)
    out["grid_best_on_edge"] = not grid.converged
    if a.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"valve identification benchmark: {a.data} (SYNTHETIC record), {a.windows} "
          f"windows, {n_w} fitted, grid {Ks.size} x {Ts.size}, weights {a.weights} "
          f"(w {wv.min():.3g} .. {wv.max():.3g})")
    print(f"model build (not timed below): {build_s:.3f} s "
          f"(+ one-valve rig for the per-window grid {build_single_s:.3f} s)")
    print(f"{'method':26s} {'wall [s]':>9s} {'runs':>6s} {'iter':>5s} {'K [1/s]':>10s} "
          f"{'T [ms]':>9s} {'cost [mm^2]':>12s}")
    for name, (t, r) in rows.items():
        print(f"{name:26s} {t:9.4f} {r.evaluations:6d} {r.iterations:5d} {r.K:10.4f} "
              f"{r.T * 1e3:9.4f} {r.cost:12.6g}")
    for k, v in out["ratios"].items():
        print(f"ratio {k:50s} {v:7.1f}")
    print(f"gradient cost <= grid's best point: {out['gradient_cost_le_grid_best']}; "
          f"agree within one grid step: {out['agree_within_grid_step']}"
          + ("; the grid's best point is on its edge (the optimum lies outside the grid)"
             if out["grid_best_on_edge"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
