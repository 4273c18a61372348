"""Rough roads: ISO 8608 classes B, C and D at 20 and 40 km/h, the point, rigid and
suspended hull, Table 2 gains beside tuned ones; errors, hull pitch-rate spectra and what
limits the tuned gains.

    barrel-ocp tune --out out/tune                             # thesis objective
    barrel-ocp tune --objective tune_rough --out out/tune_rough
    python experiments/rough_roads.py --gains out/tune/gains.toml out/tune_rough/gains.toml
    python experiments/rough_roads.py --seeds 5 --duration 20 --classes C --speeds 40 \\
        --hulls suspended --gains out/tune_rough/gains.toml     # the five-seed check

Runs (dither on, the model file's disturbance feed-forward):
  1. one `barrel-ocp sweep` (spec written to experiments/out/rough_roads/spec.toml, a rerun
     resumes): axes speed, road class, road seeds 11..(10 + SEEDS) (none of them a tuning
     road), hull, gains; per class, speed, hull and gain set the mean and largest RMS and
     peak error over the seeds [mil] and the best stabiliser class the mean peak meets;
  2. hull pitch-rate spectra on class C at 40 km/h (seed 11, Table 2 gains) for each hull:
     the fraction of the power below 3 Hz and the median frequency
     (`barrel_ocp.analysis.metrics.rate_spectrum`), figure
     experiments/out/rough_roads/spectra.png, and the suspended hull's linearised modes;
  3. what limits each tuned gain set: the active constraints and bounds at its optimum
     with their multipliers (the `kkt` entry of the tune summary.json beside the gains
     file), and its stopping rule.
Prints the tables (and writes them to OUT/rough_roads.md and rough_roads.json, OUT
experiments/out/rough_roads unless --out; with --write-docs to docs/results/DOCS.md,
DOCS rough_roads unless --docs).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from barrel_ocp.analysis import metrics
from barrel_ocp.config.thesis import STABILISER_CLASSES_MIL
from barrel_ocp.errors import BarrelError
from barrel_ocp.jobs.simulate import simulate
from barrel_ocp.jobs.sweep import sweep
from barrel_ocp.output import files as io

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "out" / "rough_roads"
SPEC = """[sweep]
duration_s = {duration}
settle_s = {settle}
seed = 1
[axes]
speed_kmh = {speeds}
road = {roads}
road_seed = {{from = 11, to = {last_seed}}}
hull = {hulls}
gains = {gains}
"""


def gains_label(g) -> str:
    return "Table 2" if g == "table2" else Path(g).parent.name or Path(g).stem


def error_table(res) -> tuple[str, list]:
    rows = ["| class | speed | hull | gains | seeds | failed | RMS mean / max [mil] | "
            "peak mean / max [mil] | class (mean peak) |", "|---|---|---|---|---|---|---|---|---|"]
    data = []
    ax = res.spec.axes
    for road in ax["road"]:
        for v in ax["speed_kmh"]:
            for hull in ax["hull"]:
                for g in ax["gains"]:
                    rs = [r for r in res.records if r["axes"]["road"] == road
                          and r["axes"]["speed_kmh"] == v and r["axes"]["hull"] == hull
                          and r["axes"]["gains"] == g]
                    ok = [r["metrics"] for r in rs if "error" not in r]
                    row = {"road": road, "speed_kmh": v, "hull": hull, "gains": gains_label(g),
                           "seeds": len(rs), "failed": len(rs) - len(ok)}
                    if ok:
                        rms = [m["rms_mil"] for m in ok]
                        pk = [m["peak_mil"] for m in ok]
                        row.update(rms_mean_mil=float(np.mean(rms)), rms_max_mil=max(rms),
                                   peak_mean_mil=float(np.mean(pk)), peak_max_mil=max(pk),
                                   cls=metrics.stabiliser_class(float(np.mean(pk))))
                    data.append(row)
                    f = (lambda a, b: f"{row[a]:.3g} / {row[b]:.3g}") if ok else (lambda a, b: "-")
                    rows.append(f"| {road.split(':')[1]} | {v:g} km/h | {hull} | {row['gains']} | "
                                f"{len(rs)} | {row['failed']} | {f('rms_mean_mil', 'rms_max_mil')} | "
                                f"{f('peak_mean_mil', 'peak_max_mil')} | {row.get('cls', '-')} |")
    return "\n".join(rows), data


def spectra(hulls, speed, road, duration, out_dir=OUT):
    out, curves = {}, {}
    for hull in hulls:
        r = simulate(speed, duration, road=road, hull=hull)
        w = r.result.value("road.omega")
        sp = metrics.rate_spectrum(r.t, w, r.axis.settle_s)
        out[hull] = {"fraction_below_3hz": sp["fraction_below"], "median_hz": sp["median_hz"],
                     "rms_rate_mrad_s": 1e3 * float(np.std(w[r.t >= r.axis.settle_s]))}
        curves[hull] = (sp["f_hz"], sp["psd"])
        if hull == "suspended":
            from barrel_ocp.components.suspension import modes
            out["suspended_modes"] = modes(r.axis.hull.spec)["modes"]
    from barrel_ocp.output.figures.base import plt, save
    fig, ax = plt.subplots(figsize=(7, 4))
    for hull, (f, p) in curves.items():
        ax.loglog(f[1:], p[1:], label=f"{hull} hull")
    ax.axvline(3.0, color="0.5", ls="--", lw=1)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("hull pitch-rate PSD [(rad/s)$^2$/Hz]")
    ax.set_title(f"{road}, {speed:g} km/h")
    ax.legend()
    save(fig, out_dir / "spectra.png")
    return out


def limits(gfile) -> dict | None:
    """The tune summary beside a gains file: stopping rule, objective, the active set."""
    s = Path(gfile).with_name("summary.json")
    if not s.is_file():
        return None
    d = json.loads(s.read_text())
    return {"stop_rule": d.get("stop_rule"), "converged": d.get("converged"),
            "objective": (d.get("objective") or {}).get("final"),
            "active": (d.get("kkt") or {}).get("active", {})}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains", nargs="*", default=[], help="tuned gains files beside Table 2")
    ap.add_argument("--classes", nargs="*", default=["B", "C", "D"])
    ap.add_argument("--speeds", nargs="*", type=float, default=[20.0, 40.0])
    ap.add_argument("--hulls", nargs="*", default=["point", "rigid", "suspended"])
    ap.add_argument("--seeds", type=int, default=3, help="road seeds per case (default 3)")
    ap.add_argument("--duration", type=float, default=5.0, help="seconds a run (default 5)")
    ap.add_argument("--no-table2", action="store_true", help="only the --gains files")
    ap.add_argument("--no-spectra", action="store_true")
    ap.add_argument("--workers", type=int, default=None, help="local processes (default: cores)")
    ap.add_argument("--write-docs", action="store_true", help="write docs/results/DOCS.md")
    ap.add_argument("--docs", default="rough_roads", help="DOCS (default rough_roads)")
    ap.add_argument("--out", default=str(OUT), help=f"output directory (default {OUT})")
    a = ap.parse_args(argv)
    files = [Path(g).resolve() for g in a.gains]
    for g in files:
        if not g.is_file():
            sys.exit(f"gains file {g} not found (run `barrel-ocp tune` first)")
    gains = ([] if a.no_table2 else ["table2"]) + [g.as_posix() for g in files]
    if not gains:
        sys.exit("no gain set: drop --no-table2 or pass --gains")
    out_dir = Path(a.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    settle = min(2.0, a.duration / 2)
    spec = out_dir / "spec.toml"
    q = lambda xs: json.dumps(list(xs))
    spec.write_text(SPEC.format(duration=a.duration, settle=settle, speeds=q(a.speeds),
                                roads=q(f"iso8608:{c}" for c in a.classes), last_seed=10 + a.seeds,
                                hulls=q(a.hulls), gains=q(gains)))
    try:
        res = sweep(spec, out_dir, workers=a.workers)
    except BarrelError as e:
        sys.exit(f"rough_roads: {e}")
    table, data = error_table(res)
    head = (f"# Rough roads\n\nISO 8608 road seeds 11..{10 + a.seeds}, {a.duration:g} s runs, "
            f"metrics after {settle:g} s, dither on; 1 mil = 2 pi/6400 rad; classes (peak): "
            + ", ".join(f"{c} {lim} mil" for c, lim in STABILISER_CLASSES_MIL.items())
            + ". Generated by `python experiments/rough_roads.py "
            + " ".join(argv if argv is not None else sys.argv[1:]) + "`.\n")
    parts = [head, "## Errors\n", table]
    out = {"errors": data}
    if not a.no_spectra:
        road = f"iso8608:{'C' if 'C' in a.classes else a.classes[0]}:11"
        sp = spectra(a.hulls, 40.0 if 40.0 in a.speeds else a.speeds[-1], road, max(a.duration, 10.0),
                     out_dir)
        out["spectra"] = sp
        parts += ["\n## Hull pitch rate (" + road + ", Table 2 gains)\n",
                  "| hull | power below 3 Hz | median frequency [Hz] | RMS rate [mrad/s] |",
                  "|---|---|---|---|"]
        parts += [f"| {h} | {100 * s['fraction_below_3hz']:.1f} % | {s['median_hz']:.2f} | "
                  f"{s['rms_rate_mrad_s']:.2f} |" for h, s in sp.items() if h in a.hulls]
        for m in sp.get("suspended_modes", []):
            parts.append(f"\nSuspended hull, linearised: {m['mode']} {m['frequency_hz']:.2f} Hz, "
                         f"damping ratio {m['damping_ratio']:.2f}.")
    lim = {gains_label(g): limits(g) for g in gains if g != "table2"}
    out["limits"] = lim
    for label, d in lim.items():
        if d is None:
            parts.append(f"\n{label}: no tune summary.json beside the gains file.")
            continue
        act = ", ".join(f"{k} ({v:.3g})" for k, v in sorted(d["active"].items(), key=lambda kv: -kv[1]))
        parts.append(f"\n{label}: stopped by {d['stop_rule']} (converged {d['converged']}), "
                     f"objective {d['objective']:.4g}; active at the optimum (multiplier): "
                     f"{act or 'none'}.")
    text = "\n".join(parts) + "\n"
    print(text)
    (out_dir / "rough_roads.md").write_text(text)
    io.write_json(out_dir / "rough_roads.json", out)
    if a.write_docs:
        (ROOT / "docs" / "results" / f"{a.docs}.md").write_text(text)


if __name__ == "__main__":
    main()
