"""Benchmark of `barrel-ocp sweep`: 20 cases on 2 local worker processes against 1 (the
baseline, in this process's run of the same spec), and the rerun of a finished sweep.

    python experiments/benchmarks/sweep.py               # about 2-5 min on 2 cores
    python experiments/benchmarks/sweep.py --duration 0.5 --cases 10

The spec: ISO 8608 class C roads at 20 and 40 km/h, road seeds 1..cases/2, rigid hull,
Table 2 gains, beta and T_c spread uniformly by +-20 %. Each configuration runs the
command line (`barrel-ocp sweep`, a fresh process: imports, pool start and model builds
included) into its own empty directory, after a warm-up sweep of one short case that
compiles the model into the on-disk cache (both timed runs load it). The speed-up is wall(1 worker) / wall(2 workers);
on 2 idle cores it should be at least 1.7 (each worker builds its model per road once,
0.3 s against seconds of simulation). The rerun is `barrel-ocp sweep` on the finished
directory: it reads results.jsonl, finds every case done and runs nothing. Results with
the two worker counts must be identical (the draws come from the seed and the case id).
Prints the table and writes experiments/out/benchmark_sweep.json.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SPEC = """[sweep]
duration_s = {duration}
settle_s = {settle}
seed = 1
[axes]
speed_kmh = [20, 40]
road = ["iso8608:C"]
road_seed = {{from = 1, to = {seeds}}}
hull = ["rigid"]
gains = ["table2"]
[spread]
"cylinder.beta" = {{dist = "uniform", rel = 0.2}}
"joint.T_c" = {{dist = "uniform", rel = 0.2}}
"""


def run(args, cwd):
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "barrel_ocp", "sweep", *args, "--quiet", "--no-plots"],
                       cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode:
        sys.exit(f"barrel-ocp sweep {' '.join(args)} failed ({p.returncode}): {p.stderr.strip()}")
    return wall


def metrics(out):
    recs = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    return {r["id"]: (r["params"], r.get("metrics"), r.get("error")) for r in recs}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=20, help="cases (even; default 20)")
    ap.add_argument("--duration", type=float, default=1.0, help="seconds a case (default 1)")
    a = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "spec.toml").write_text(SPEC.format(duration=a.duration, settle=a.duration / 5,
                                                 seeds=a.cases // 2))
        # Warm-up: the fast path compiles the model once (one library for every seed and
        # class, cached on disk); neither timed run should pay for it.
        (d / "warm.toml").write_text(SPEC.format(duration=0.2, settle=0.04, seeds=1))
        run(["warm.toml", "--out", "warm", "--workers", "1"], d)
        w1 = run(["spec.toml", "--out", "w1", "--workers", "1"], d)
        w2 = run(["spec.toml", "--out", "w2", "--workers", "2"], d)
        rerun = run(["spec.toml", "--out", "w2", "--workers", "2"], d)
        same = metrics(d / "w1") == metrics(d / "w2")
        n = len(metrics(d / "w1"))
    res = {"cases": n, "duration_s": a.duration, "wall_1_worker_s": w1, "wall_2_workers_s": w2,
           "speedup": w1 / w2, "rerun_s": rerun, "identical_results": same,
           "cpu_count": os.cpu_count(), "load_avg_1min": os.getloadavg()[0]}
    print(f"{n} cases of {a.duration:g} s: 1 worker {w1:.1f} s, 2 workers {w2:.1f} s, "
          f"speed-up {w1 / w2:.2f} (target >= 1.7 on 2 idle cores; load average "
          f"{res['load_avg_1min']:.1f}); rerun of the finished sweep {rerun:.2f} s; "
          f"results identical: {same}")
    out = Path(__file__).resolve().parents[1] / "out"
    out.mkdir(exist_ok=True)
    (out / "benchmark_sweep.json").write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
