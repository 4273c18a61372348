"""`barrel-ocp make-valve-data`: write the synthetic valve identification record."""
from __future__ import annotations

import sys
from pathlib import Path

from ..errors import InputError


def run(args):
    from ..data.record import write_datak
    from ..data.synthetic_valve import make_valve_data
    from ..output import files

    out = Path(args.out)
    if out.suffix.lower() not in (".mat", ".csv"):
        raise InputError(f"--out {out}: unsupported suffix {out.suffix!r}; .mat (MATLAB v5) or .csv")
    if out.exists() and not args.overwrite:
        raise InputError(f"--out {out} exists; refusing to overwrite it (pass --overwrite)")
    if out.exists() and out.is_dir():
        raise InputError(f"--out {out} is a directory")
    if not 0 <= args.seed < 2 ** 32:
        raise InputError(f"--seed {args.seed} is outside [0, {2 ** 32 - 1}]")
    datak, desc = make_valve_data(args.seed)
    p = write_datak(out, datak, overwrite=args.overwrite)
    if args.json:
        desc = dict(desc)
        desc["path"] = str(p)
        print(files.dumps(desc))
    sys.stderr.write(f"barrel-ocp make-valve-data: wrote {p} ({datak.shape[0]} x 3, seed "
                     f"{args.seed}, {p.stat().st_size} bytes); SYNTHETIC record, not the "
                     "thesis's test data\n")


def register(sub):
    m = sub.add_parser(
        "make-valve-data", help="write the synthetic valve identification record (datak.mat)",
        description="Write a SYNTHETIC datak record (65 s at 1 kHz, N x 3: time s, LVDT "
        "position mm, demand mm) from a documented three-stage 'true' valve with amplitude-"
        "dependent behaviour, LVDT noise, rig transients and disturbances, with steps placed "
        "so the Appendix 1 windows apply (barrel_ocp.data.make_valve_data).")
    m.add_argument("--out", required=True, help="output file (.mat MATLAB v5, or .csv)")
    m.add_argument("--seed", type=int, default=0, help="random seed (default 0: the shipped file)")
    m.add_argument("--overwrite", action="store_true", help="replace an existing file")
    m.add_argument("--json", action="store_true", help="print the record's description as JSON")
    m.set_defaults(func=run)
    return m
