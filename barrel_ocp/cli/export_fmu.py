"""`barrel-ocp export-fmu`: the hybrid model as an FMI 2.0 FMU (parse, run
`barrel_ocp.export_fmu`, report)."""
from __future__ import annotations

import sys


def register(sub):
    s = sub.add_parser("export-fmu", help="the hybrid model as an FMI 2.0 FMU (ME and CS)",
                       description="Write the elevation axis or the friction test bed as an "
                       "FMI 2.0 FMU, Model Exchange and Co-Simulation in one binary "
                       "(binaries/linux64 and sources/), for Simulink, OpenModelica, Dymola, "
                       "fmpy or a co-simulation master. Every model-file parameter is an FMU "
                       "parameter under its dotted name.")
    s.add_argument("--system", choices=("elevation-axis", "friction-testbed"),
                   default="elevation-axis", help="which system (default elevation-axis)")
    s.add_argument("--model", default=None, metavar="FILE",
                   help="model file (default: the system's shipped one)")
    s.add_argument("--speed", type=float, default=None, metavar="KMH",
                   help="vehicle speed for the elevation axis, 0 < v <= 100 km/h (needed there)")
    s.add_argument("--road", default=None, help="elevation axis: sine | bump | "
                   "iso8608:CLASS[:SEED] | csv:FILE (default: the model file's options.road)")
    s.add_argument("--hull", default=None, help="elevation axis: point | rigid[:LENGTH_M]")
    s.add_argument("--dff", choices=("thesis", "derived", "none"), default=None,
                   help="elevation axis: disturbance feed-forward (default: the model file's)")
    s.add_argument("--no-dither", action="store_true", help="elevation axis: no valve dither")
    s.add_argument("--gains", default=None, metavar="FILE",
                   help="elevation axis: controller gains TOML ([gains] table, as tune writes)")
    s.add_argument("--case", type=int, default=None, metavar="N",
                   help="friction test bed: start values from case N of the model file "
                   "(default: the model file's parameters, no excitation)")
    s.add_argument("--step", type=float, default=None, metavar="S",
                   help="Co-Simulation RK4 step in s (default: 0.5 ms, at most half the "
                   "stability limit at the start)")
    s.add_argument("--no-compile", action="store_true",
                   help="sources-only FMU (no binaries/): for a machine without a C compiler")
    s.add_argument("--out", required=True, metavar="X.fmu", help="the FMU to write")
    s.add_argument("--json", action="store_true", help="print the summary JSON on stdout, nothing else")
    s.set_defaults(func=run)
    return s


def run(args):
    from ..jobs.export_fmu import export_fmu
    from ..output import files

    r = export_fmu(args.system, args.out, model=args.model, speed_kmh=args.speed,
                   road=args.road, hull=args.hull, dff=args.dff, dither=not args.no_dither,
                   gains=args.gains, case=args.case, step=args.step,
                   compile=not args.no_compile)
    s = r.summary
    if args.json:
        print(files.dumps(s))
    else:
        what = "binary and sources" if s["compiled"] else "sources only"
        sys.stderr.write(f"wrote {s['fmu']} ({what}; {s['states']} states, {s['parameters']} "
                         f"parameters, {s['n_modes']} modes, {s['n_event_indicators']} event "
                         f"indicators; Co-Simulation RK4 step {s['rk4_step_s']:g} s) in "
                         f"{s['build_s']:.1f} s\n")
