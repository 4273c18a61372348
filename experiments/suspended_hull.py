"""The suspended hull on an ISO 8608 road: where the hull's pitch-rate power lies against
the rigid hull's, and the stabilisation error through it with given gains.

    python experiments/suspended_hull.py                       # Table 2 gains
    python experiments/suspended_hull.py --gains out/tune/gains.toml
    python experiments/suspended_hull.py --no-spectra --seeds 10 11 12 13 14

Runs (dither on, the model file's disturbance feed-forward):
  1. spectra: class C at 40 km/h (seed 0), 20 s, rigid (4.6 m) and suspended hull: the
     fraction of the hull pitch-rate power below 3 Hz and the median frequency
     (`barrel_ocp.analysis.metrics.rate_spectrum`), and the linearised bounce and pitch
     modes of the suspension; figure experiments/out/suspended_hull_spectra.png;
  2. errors: class C at 40 km/h through the suspended hull, one 20 s run per seed
     (default seeds 10-14, none of them a tuning road), for Table 2 and each --gains
     file: RMS and peak error in mil, their mean over the seeds, against the director
     class's 0.2 mil.
Prints the tables and writes experiments/out/suspended_hull.json.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from barrel_ocp.analysis import metrics
from barrel_ocp.components.suspension import modes
from barrel_ocp.config.gains import read_gains
from barrel_ocp.jobs.simulate import simulate
from barrel_ocp.output import files as io

OUT = Path(__file__).resolve().parent / "out"
DIRECTOR_MIL = 0.2


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains", nargs="*", default=[], help="gains files to compare with Table 2")
    ap.add_argument("--seeds", nargs="*", type=int, default=[10, 11, 12, 13, 14])
    ap.add_argument("--road-class", default="C")
    ap.add_argument("--speed", type=float, default=40.0)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--no-spectra", action="store_true")
    ap.add_argument("--no-table2", action="store_true", help="only the --gains files")
    a = ap.parse_args(argv)
    OUT.mkdir(exist_ok=True)
    out = {"road_class": a.road_class, "speed_kmh": a.speed, "duration_s": a.duration}
    say = lambda s: (print(s), sys.stdout.flush())

    if not a.no_spectra:
        spectra = {}
        for hull in ("rigid", "suspended"):
            t0 = time.perf_counter()
            r = simulate(a.speed, a.duration, road=f"iso8608:{a.road_class}:0", hull=hull)
            sp = metrics.rate_spectrum(r.t, r.result.value("road.omega"), r.axis.settle_s)
            spectra[hull] = {"fraction_below_3hz": sp["fraction_below"], "median_hz": sp["median_hz"],
                             "rms_rate_rad_s": float(np.std(r.result.value("road.omega"))),
                             "f_hz": sp["f_hz"].tolist(), "psd": sp["psd"].tolist(),
                             "rms_mil_table2": r.summary["metrics"]["rms_mil"]}
            say(f"{hull:9s}: {100 * sp['fraction_below']:.1f} % of the pitch-rate power below "
                f"3 Hz, median {sp['median_hz']:.2f} Hz, RMS rate "
                f"{spectra[hull]['rms_rate_rad_s'] * 1e3:.2f} mrad/s ({time.perf_counter() - t0:.0f} s)")
            if hull == "suspended":
                out["modes"] = modes(r.axis.hull.spec)
        out["spectra"] = spectra
        for m in out["modes"]["modes"]:
            say(f"  {m['mode']}: {m['frequency_hz']:.2f} Hz, damping ratio {m['damping_ratio']:.2f}")
        from barrel_ocp.output.figures.base import plt, save
        fig, ax = plt.subplots(figsize=(7, 4))
        for hull, s in spectra.items():
            ax.loglog(s["f_hz"][1:], s["psd"][1:], label=f"{hull} hull")
        ax.axvline(3.0, color="0.5", ls="--", lw=1)
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("hull pitch-rate PSD [(rad/s)$^2$/Hz]")
        ax.set_title(f"ISO 8608 class {a.road_class}, {a.speed:g} km/h")
        ax.legend()
        save(fig, OUT / "suspended_hull_spectra.png")

    sets = ([("Table 2", None)] if not a.no_table2 else []) + [(g, g) for g in a.gains]
    out["errors"] = {}
    for label, gfile in sets:
        rows = []
        for seed in a.seeds:
            t0 = time.perf_counter()
            r = simulate(a.speed, a.duration, road=f"iso8608:{a.road_class}:{seed}",
                         hull="suspended", gains=read_gains(gfile) if gfile else None)
            m = r.summary["metrics"]
            rows.append({"seed": seed, "rms_mil": m["rms_mil"], "peak_mil": m["peak_mil"],
                         "class": metrics.stabiliser_class(m["peak_mil"]),
                         "wheel_stop_events": sum(v for k, v in r.summary["events"]["by_kind"].items()
                                                  if k.startswith("road."))})
            say(f"{label}: seed {seed}: RMS {m['rms_mil']:.3f} mil, peak {m['peak_mil']:.3f} mil "
                f"({time.perf_counter() - t0:.0f} s)")
        rms = float(np.mean([x["rms_mil"] for x in rows]))
        out["errors"][label] = {"runs": rows, "mean_rms_mil": rms,
                                "max_rms_mil": float(max(x["rms_mil"] for x in rows)),
                                "meets_director_0.2_mil": rms <= DIRECTOR_MIL}
        say(f"{label}: mean RMS over {len(rows)} seeds {rms:.3f} mil against {DIRECTOR_MIL} mil")
    name = "suspended_hull.json" if not a.no_spectra else "suspended_hull_errors.json"
    io.write_json(OUT / name, out)


if __name__ == "__main__":
    main()
