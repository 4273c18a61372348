"""A/B of the fast path's compiled chunk: scan.c (the RK4 chunk as a C loop that stops
after its first candidate crossing, and the piece between events in C) against the
CasADi chunk it replaced (a `mapaccum` of the compiled step with the guards mapped over
its points, every call through FunctionBuffer), both compiled, in the same process.

    python experiments/benchmarks/chunk.py             # about 1 min
    python experiments/benchmarks/chunk.py --repeats 7

Cases: 20 s at 40 km/h on the Appendix 3 sine road, and 5 s of ISO 8608 class B at
40 km/h (437 events), default gains, dither on. Per case: wall time of `ax.run` (the least
of --repeats warm runs; builds and compilation before), the intervals integrated in
chunks, events and peak stabilisation error of each variant. A is the default; B the
CasADi chunk and piece (`_RK4Fns.cscan` set to None after each mode's build). The
refinement of an interval that the step and its half both miss (16x the steps) runs on
scan.c, so B hands such intervals to CVODES; "A, no refine" is A with them on CVODES too,
and B / (A, no refine) is the chunk's own ratio. Prints a table; writes
experiments/out/benchmark_chunk.json.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from simulate import machine  # noqa: E402

from barrel_ocp.core import hybrid  # noqa: E402
from barrel_ocp.jobs.simulate import road_overrides  # noqa: E402
from barrel_ocp.output import files as io  # noqa: E402
from barrel_ocp.systems.elevation_axis import ElevationAxis  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "out"
CASES = [dict(label="sine 40 km/h, 20 s", road=None, duration=20.0),
         dict(label="ISO 8608 B 40 km/h, 5 s", road="iso8608:B", duration=5.0)]


def peak(res):
    e = res.value("barrel.flange.phi") - res.value("reference.theta_ref")
    return float(np.abs(e[res.t >= 2.0]).max()) if res.t[-1] > 2.0 else float(np.abs(e).max())


def variant(case, repeats, c_chunk, refine):
    """Least wall time of `repeats` warm runs and the last result, with or without the C
    chunk and the refinement."""
    orig_init, orig_refined = hybrid._RK4Fns.__init__, hybrid._Run._refined

    def init(self, *a, **k):
        orig_init(self, *a, **k)
        if not c_chunk:
            self.cscan = None
    hybrid._RK4Fns.__init__ = init
    if not refine:
        hybrid._Run._refined = lambda self, *a: None
    try:
        ax = ElevationAxis(integrator="rk4", road=case["road"])
        ov = road_overrides(ax, 40.0, None)
        ax.run(case["duration"], ov)                  # builds, compiles, caches the road
        walls = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = ax.run(case["duration"], ov)
            walls.append(time.perf_counter() - t0)
    finally:
        hybrid._RK4Fns.__init__, hybrid._Run._refined = orig_init, orig_refined
    return min(walls), res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(OUT))
    a = ap.parse_args(argv)
    rows = []
    for c in CASES:
        sys.stderr.write(f"{c['label']} ...\n")
        row = {"label": c["label"]}
        for key, cc, ref in (("A", True, True), ("A_no_refine", True, False),
                             ("B", False, False)):
            w, r = variant(c, a.repeats, cc, ref)
            row[key] = {"wall_s": w, "events": len(r.events), "peak_rad": peak(r),
                        "chunk_intervals": r.stats["rk4_chunk_intervals"],
                        "refined": r.stats["rk4_refined_intervals"],
                        "cvodes_intervals": r.stats["rk4_cvodes_intervals"]}
        rows.append(row)
    print(f"{'case':26s} {'A [s]':>8s} {'A no ref.':>9s} {'B [s]':>8s} {'B/A':>6s} "
          f"{'B/A no ref.':>11s} {'chunk intervals A / B':>22s} {'peak A/B - 1':>13s}")
    for r in rows:
        A, An, B = r["A"], r["A_no_refine"], r["B"]
        print(f"{r['label']:26s} {A['wall_s']:8.3f} {An['wall_s']:9.3f} {B['wall_s']:8.3f} "
              f"{B['wall_s'] / A['wall_s']:6.2f} {B['wall_s'] / An['wall_s']:11.2f} "
              f"{A['chunk_intervals']:>10d} / {B['chunk_intervals']:<9d} "
              f"{A['peak_rad'] / B['peak_rad'] - 1:13.2e}")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    io.write_json(out / "benchmark_chunk.json", {"machine": machine(), "rows": rows})


if __name__ == "__main__":
    main()
