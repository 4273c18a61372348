"""`barrel-ocp identify`: the valve's K and T from step tests (parse, run
`barrel_ocp.identify`, write)."""
from __future__ import annotations

import os
import sys
from pathlib import Path

from ..errors import InputError


def _say(msg):
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def run(args):
    from ..config.model_file import load_model, write_toml
    from ..jobs.identify import SYNTHETIC_NOTE, grid_axes, identify, parse_grid
    from ..output import files
    from ..output.figures.base import save

    # -- everything the user typed is checked before any work --------------------------
    grid = parse_grid(args.grid) if args.grid else None
    if grid is not None:
        grid_axes(grid)
    if args.write_model:
        wm = Path(args.write_model)
        if wm.exists() and wm.resolve() == Path(load_model(args.model).path).resolve():
            raise InputError(f"--write-model {wm} is the model file itself; name a copy")
        if wm.exists() and wm.is_dir():
            raise InputError(f"--write-model {wm} is a directory; name a .toml file")
        if wm.suffix.lower() != ".toml":
            raise InputError(f"--write-model {wm}: the file name must end in .toml")
        if wm.exists() and not args.overwrite:
            raise InputError(f"--write-model {wm} exists; refusing to overwrite it "
                             "(pass --overwrite)")
        if not wm.absolute().parent.is_dir():
            raise InputError(f"--write-model {wm}: directory {wm.absolute().parent} does not exist")
    out = files.check_out(args.out)

    kw = {"grid": grid} if grid is not None else {}
    res = identify(args.data, windows=args.windows, window_s=args.window_s,
                   fit_first=args.fit_first, per_amplitude=args.per_amplitude,
                   method=args.method, start=args.start, model=args.model,
                   per_window_grid=args.grid_per_window, surface=not args.no_plots,
                   weights=args.weights, progress=lambda m: _say(f"barrel-ocp identify: {m}"),
                   **kw)
    summary = res.summary
    figs = {} if args.no_plots else res.plot()
    with files.output_set(out) as d:
        for name, fig in figs.items():
            save(fig, d / f"{name}.png")
        files.write_json(d / "summary.json", summary)
        if args.write_model:
            part = wm.with_name(f".{wm.name}.part")     # beside it: the rename is atomic
            try:
                write_toml(part, res.model_file_data())
                os.replace(part, wm)
            finally:
                part.unlink(missing_ok=True)
    out_dir = out

    if args.write_model:
        _say(f"barrel-ocp identify: wrote {args.write_model} (valve.K = {summary['K']:.6g} 1/s, "
             f"valve.T = {summary['T']:.6g} s)")

    if args.json:
        print(files.dumps(summary))
    else:
        ci = summary["ci95"]
        _say(f"K = {summary['K']:.4f} 1/s  (95 % CI {ci['K'][0]:.4f} .. {ci['K'][1]:.4f})")
        _say(f"T = {summary['T'] * 1e3:.4f} ms (95 % CI {ci['T'][0] * 1e3:.4f} .. "
             f"{ci['T'][1] * 1e3:.4f})")
        _say(f"cost {summary['cost']:.5g} mm^2 per window ({summary['weights']} weights), "
             f"RMS {summary['rms_mm'] * 1e3:.2f} um"
             + (f", check RMS {summary['validation_rms_mm'] * 1e3:.2f} um"
                if summary.get("validation_rms_mm") is not None else ""))
        _say(f"wrote {out_dir}/summary.json" + ("" if args.no_plots else
             ", fit.png, error_surface.png, steps.png" + (", amplitude.png" if args.per_amplitude else "")))
        if summary["synthetic_data"]:
            _say(SYNTHETIC_NOTE)


def register(sub):
    p = sub.add_parser(
        "identify", help="identify the servo valve's K and T from LVDT step tests (datak.mat)",
        description="Fit the spool model T x3'' + x3' = K (x_d - x3) to step-response windows "
        "of a datak record (N x 3: time s, spool position mm, demand mm; MATLAB v5 .mat or CSV) "
        "by bounded least squares with exact sensitivities (scipy's trust-region solver, the "
        "default) or by the thesis's grid "
        "search, with 95 % confidence intervals. Writes summary.json, fit.png, "
        "error_surface.png, steps.png (and amplitude.png) to --out.")
    p.add_argument("--data", required=True,
                   help="datak record: .mat (v5/v7) holding 'datak' or CSV; 'example' is the "
                   "shipped synthetic record")
    p.add_argument("--windows", choices=("auto", "thesis"), default="auto",
                   help="auto: one window after every demand step (default); thesis: the "
                   "sixteen Appendix 1 windows")
    p.add_argument("--window-s", type=float, default=1.0,
                   help="window length after each step for --windows auto [s] (default 1)")
    p.add_argument("--fit-first", type=int, default=None, metavar="N",
                   help="fit on the first N windows, check on the rest (thesis: 12)")
    p.add_argument("--per-amplitude", action="store_true",
                   help="also fit each step amplitude separately (amplitude.png)")
    p.add_argument("--weights", choices=("amplitude", "none"), default="amplitude",
                   help="window weights in the cost (2.2): amplitude (default): every step "
                   "amplitude gets the same total weight, w = N / (amplitudes x windows of "
                   "that amplitude), all 1 with equally many windows per amplitude (thesis "
                   "4.1.1); none: the plain sum over all windows")
    p.add_argument("--method", choices=("gradient", "grid"), default="gradient",
                   help="gradient: bounded least squares (scipy.optimize.least_squares) with exact "
                   "sensitivities (default); "
                   "grid: the thesis's direct search")
    p.add_argument("--grid", default=None, metavar="Kmin:Kstep:Kmax,Tmin:Tstep:Tmax",
                   help="search grid for --method grid and the error surface's spacing "
                   "(default 21:0.1:23,0.002:0.0002:0.004, thesis Appendix 1)")
    p.add_argument("--grid-per-window", action="store_true",
                   help="grid search with one simulation per grid point and window, as the "
                   "thesis's m-file (default: one run per grid point for all windows)")
    p.add_argument("--start", default="auto", metavar="K,T",
                   help="start point of the gradient method (default auto: from the measured "
                   "63 %% times; e.g. 10,0.01)")
    p.add_argument("--model", default="elevation_axis",
                   help="model file whose [parameters.valve] is used (default: shipped elevation_axis)")
    p.add_argument("--write-model", default=None, metavar="FILE",
                   help="write a copy of the model file with the identified valve.K and valve.T")
    p.add_argument("--overwrite", action="store_true", help="let --write-model replace an existing file")
    p.add_argument("--out", default="out/identify", help="output directory (default out/identify)")
    p.add_argument("--json", action="store_true", help="print the summary JSON on stdout, nothing else")
    p.set_defaults(func=run)
    return p
