"""Chamber pressures on rough roads with the entrained-air fluid, and what the fluid changes
in the thesis's cases.

    python experiments/fluid.py              # about 2 min on 2 idle cores (5 loaded)
    python experiments/fluid.py --compare    # also the rough roads with alpha = 0

Runs (Table 2 gains, dither on, disturbance feed-forward on):
  1. ISO 8608 classes C and D at 40 km/h and E at 60 km/h (seed of the road spec's
     default), rigid hull, 5 s: the minimum of each chamber's gage pressure, which must
     stay above -1 bar (absolute above zero), the maximum, and the stabilisation error;
     with --compare also with cylinder.alpha = 0 (a constant bulk modulus, the thesis's
     fluid, beside the same valve), where the chambers go far below vacuum;
  2. the thesis's cases with the model file's fluid and with alpha = 0: the Appendix 3
     sine at 20 and 40 km/h (point hull, 20 s) peak and RMS error; the linearised plant's
     hydraulic resonance, G_d peak, G_u(0), the velocity loop's crossover and phase
     margin, the model's RMS and largest departure from Table 1 and the (3.2)-(3.3) fit
     errors (`barrel-ocp bode`'s numbers, `barrel_ocp.bode`).
Prints the tables and writes experiments/out/fluid.json.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from barrel_ocp.jobs.bode import bode
from barrel_ocp.output import files as io
from barrel_ocp.components.valve import P_ATM
from barrel_ocp.jobs.simulate import simulate
from barrel_ocp.systems.elevation_axis import ElevationAxis

OUT = Path(__file__).resolve().parent / "out"
ROUGH = [("iso8608:C", 40.0), ("iso8608:D", 40.0), ("iso8608:E", 60.0)]
THESIS_SPEEDS = (20.0, 40.0)
NO_GAS = {"cylinder.alpha": 0.0}
FLUIDS = {"mixture": {}, "alpha = 0": NO_GAS}
LIMIT_PA = -1e5                         # the acceptance's -1 bar gage


def road_run(case: dict) -> dict:
    """One closed-loop run: chamber pressure extremes and the stabilisation error."""
    t0 = time.perf_counter()
    ax = ElevationAxis(road=case["road"], hull=case["hull"], overrides=case["overrides"])
    rep = simulate(case["speed"], case["duration"], axis=ax)
    r, m = rep.result, rep.summary["metrics"]
    p = {k: r.value(f"cylinder.{k}") for k in ("p_a", "p_b")}
    return dict(case, peak_mrad=m["peak_mrad"], rms_mrad=m["rms_mrad"],
                min_Pa={k: float(v.min()) for k, v in p.items()},
                max_Pa={k: float(v.max()) for k, v in p.items()},
                below_vacuum={k: float(np.mean(v <= -P_ATM)) for k, v in p.items()},
                wall_s=time.perf_counter() - t0)


def linear_numbers(overrides: dict) -> dict:
    """The bode report's numbers for the thesis cases (linearisation, no simulation)."""
    s = bode(axis=ElevationAxis(overrides=overrides), method="linear").summary
    t = s["table1"]
    dev = {k: np.asarray(t[f"{k}_db"]) - np.asarray(t[f"thesis_{k}_db"]) for k in ("Gu", "Gd")}
    v = s["margins"]["velocity_loop"]
    return {"locked_hz": s["Gd_peak"]["locked_valve"]["freq_hz"],
            "Gd_peak_hz": s["Gd_peak"]["freq_hz"], "Gd_peak_db": s["Gd_peak"]["db"],
            "Gu_dc_db": s["Gu_dc_db"], "crossover_hz": v["crossover_hz"],
            "pm_deg": v["pm_at_crossover_deg"],
            "table1_db": {k: np.asarray(t[f"{k}_db"]).tolist() for k in ("Gu", "Gd")},
            **{f"table1_{k}_rms_db": float(np.sqrt(np.mean(d ** 2))) for k, d in dev.items()},
            **{f"table1_{k}_max_db": float(np.max(np.abs(d))) for k, d in dev.items()},
            **{f"fit_{k}_err": s["fit"][k]["err_max"] for k in ("Gu", "Gd")}}


def run_all(todo, jobs):
    if jobs <= 1:
        return [road_run(c) for c in todo]
    with concurrent.futures.ProcessPoolExecutor(jobs) as pool:
        return list(pool.map(road_run, todo))


def change(new, old):
    return f"{100 * (new / old - 1):+.3f} %" if old else "-"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--compare", action="store_true",
                    help="also run the rough roads with alpha = 0 (constant modulus; +2 min)")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="parallel processes (default: min(2, CPUs))")
    a = ap.parse_args(argv)
    t_start = time.perf_counter()
    rough = [dict(road=road, speed=v, hull="rigid", duration=5.0, fluid=f, overrides=ov)
             for f, ov in FLUIDS.items() if a.compare or not ov for road, v in ROUGH]
    thesis = [dict(road="sine", speed=v, hull=None, duration=20.0, fluid=f, overrides=ov)
              for f, ov in FLUIDS.items() for v in THESIS_SPEEDS]
    runs = run_all(rough + thesis, a.jobs)
    lin = {f: linear_numbers(ov) for f, ov in FLUIDS.items()}
    w = print
    w("\nISO 8608 roads, rigid hull, 5 s: chamber gage pressures [bar] (limit -1 bar, "
      f"absolute zero {-P_ATM / 1e5:.5f} bar)")
    w(f"{'road':<11}{'km/h':>5}  {'fluid':<10}{'min p_a':>11}{'min p_b':>11}{'max':>9}"
      f"{'<= vacuum':>11}{'peak mrad':>11}{'RMS mrad':>10}  ok")
    for r in runs[:len(rough)]:
        lo = min(r["min_Pa"].values())
        w(f"{r['road']:<11}{r['speed']:>5.0f}  {r['fluid']:<10}{r['min_Pa']['p_a'] / 1e5:>11.4f}"
          f"{r['min_Pa']['p_b'] / 1e5:>11.4f}{max(r['max_Pa'].values()) / 1e5:>9.1f}"
          f"{100 * max(r['below_vacuum'].values()):>10.1f}%{r['peak_mrad']:>11.4g}"
          f"{r['rms_mrad']:>10.4g}  {'yes' if lo > LIMIT_PA else 'NO'}")
    th = {(r["fluid"], r["speed"]): r for r in runs[len(rough):]}
    w("\nThesis cases: mixture against alpha = 0 (the thesis's constant beta)")
    w(f"{'quantity':<42}{'mixture':>13}{'alpha = 0':>13}{'change':>11}")
    rows = []
    for v in THESIS_SPEEDS:
        for key, lab in (("peak_mrad", "peak error"), ("rms_mrad", "RMS error")):
            rows.append((f"Appendix 3 sine {v:.0f} km/h {lab} [mrad]",
                         th[("mixture", v)][key], th[("alpha = 0", v)][key]))
    for key, lab in (("locked_hz", "locked-valve hydraulic mode [Hz]"),
                     ("Gd_peak_hz", "G_d peak (hydraulic resonance) [Hz]"),
                     ("Gd_peak_db", "G_d peak [dB]"), ("crossover_hz", "velocity loop crossover [Hz]"),
                     ("pm_deg", "velocity loop phase margin [deg]"),
                     ("table1_Gu_rms_db", "Table 1 G_u: RMS model - thesis [dB]"),
                     ("table1_Gd_rms_db", "Table 1 G_d: RMS model - thesis [dB]"),
                     ("table1_Gu_max_db", "Table 1 G_u: max |model - thesis| [dB]"),
                     ("table1_Gd_max_db", "Table 1 G_d: max |model - thesis| [dB]")):
        rows.append((lab, lin["mixture"][key], lin["alpha = 0"][key]))
    for lab, new, old in rows:
        w(f"{lab:<42}{new:>13.6g}{old:>13.6g}{change(new, old):>11}")
    for lab, key in (("G_u(0) [dB]", "Gu_dc_db"), ("fit error G_u (relative)", "fit_Gu_err"),
                     ("fit error G_d (relative)", "fit_Gd_err")):
        w(f"{lab:<42}{lin['mixture'][key]:>13.3g}{lin['alpha = 0'][key]:>13.3g}"
          f"{lin['mixture'][key] - lin['alpha = 0'][key]:>+11.2g}")
    d = {k: np.max(np.abs(np.subtract(lin["mixture"]["table1_db"][k],
                                      lin["alpha = 0"]["table1_db"][k]))) for k in ("Gu", "Gd")}
    w(f"{'Table 1 frequencies: largest model change [dB]':<42}"
      f"  G_u {d['Gu']:.4f}, G_d {d['Gd']:.4f}")
    walls = ", ".join(f"{r['wall_s']:.0f}" for r in runs[:len(rough)])
    w(f"\ntotal {time.perf_counter() - t_start:.0f} s (rough-road runs {walls} s)")
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "fluid.json").write_text(json.dumps(io._clean(
        {"rough": runs[:len(rough)], "thesis": runs[len(rough):], "linear": lin}), indent=1))
    bad = [r for r in runs[:len(rough)] if r["fluid"] == "mixture"
           and min(r["min_Pa"].values()) <= LIMIT_PA]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
