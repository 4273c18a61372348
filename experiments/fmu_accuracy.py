"""The exported FMUs against the project's own runs: the friction test bed's fourteen
cases in Co-Simulation against HybridIntegrator (CVODES at rtol 1e-10), and the
elevation axis at 40 km/h for 20 s in Co-Simulation and Model Exchange (fmpy's CVode)
against `simulate --speed 40`. Needs fmpy and a C compiler.

    python experiments/fmu_accuracy.py          # about 20 s
    python experiments/fmu_accuracy.py --iso    # and the axis on an ISO 8608 road, 5 s

Prints, per case, the event counts, whether the event sequences (guard, mode before and
after) agree, the largest event-time and theta_r differences; for the axis the peak
|theta| after 2 s, its relative difference and whether the mode sequences agree.
"""
from __future__ import annotations

import re
import sys
import tempfile
from pathlib import Path

import fmpy
import numpy as np

from barrel_ocp.jobs.export_fmu import export_fmu
from barrel_ocp.jobs.simulate import simulate
from barrel_ocp.systems.friction_testbed import TestBed

EVENT = re.compile(r"event at t = (\S+) s: (\S+), (\S+) -> (\S+)")
MODES = ["stick", "slip+", "slip-", "stop+", "stop-"]


def fmu_run(path, kind, stop, start_values=None, outputs=("theta_r_rad",)):
    msgs = []
    r = fmpy.simulate_fmu(str(path), fmi_type=kind, stop_time=stop, output_interval=1e-3,
                          start_values=start_values or {}, output=[*outputs, "mode"],
                          debug_logging=True,
                          logger=lambda env, name, st, cat, msg: msgs.append(msg.decode()))
    evs = [EVENT.match(m).groups() for m in msgs if m.startswith("event at")]
    return r, [(float(t), g, a, b) for t, g, a, b in evs]


def testbed(d: Path):
    path = d / "testbed.fmu"
    export_fmu("friction-testbed", path)
    bed = TestBed(rtol=1e-10, atol=1e-12)
    total, same_all, dt_max, th_max = 0, True, 0.0, 0.0
    print("friction test bed, Co-Simulation (RK4 0.5 ms) against HybridIntegrator (CVODES, rtol 1e-10)")
    print(" case  events  same sequence  max |dt_event| [s]  max |d theta_r| [rad]")
    for i, case in enumerate(bed.cases, 1):
        ref = bed.run_case(case, bed.duration)
        sv = {"torque.A_T": case["A_T"], "torque.f_T": case["f_T"],
              "hull.A_D": case["A_D"], "hull.f_D": case["f_D"]}
        r, evs = fmu_run(path, "CoSimulation", bed.duration, sv)
        same = [e[1:] for e in evs] == [(e.guard, e.mode_before, e.mode_after) for e in ref.events]
        dt = max([abs(a[0] - b.t) for a, b in zip(evs, ref.events)] or [0.0])
        th = float(np.abs(np.interp(ref.t, r["time"], r["theta_r_rad"])
                          - ref.state("joint.theta_r")).max())
        total, same_all = total + len(ref.events), same_all and same
        dt_max, th_max = max(dt_max, dt), max(th_max, th)
        print(f" {i:4d}  {len(ref.events):6d}  {str(same):13s}  {dt:18.2e}  {th:21.2e}")
    print(f" all: {total} events, sequences the same: {same_all}, event times within "
          f"{dt_max:.2g} s, theta_r within {th_max:.2g} rad\n")


def axis(d: Path):
    path = d / "axis.fmu"
    export_fmu("elevation-axis", path, speed_kmh=40)
    s = simulate(40, 20.0)
    ts = s.timeseries()
    pk = float(np.abs(ts["theta_rad"][ts["t_s"] >= 2]).max())
    seq = [e.mode_after.split("=")[1] for e in s.result.events]
    print(f"elevation axis, 40 km/h, 20 s: simulate peak |theta| after 2 s {pk:.6e} rad, "
          f"{len(seq)} events")
    for kind in ("CoSimulation", "ModelExchange"):
        r, evs = fmu_run(path, kind, 20.0, outputs=("theta_rad",))
        pf = float(np.abs(r["theta_rad"][r["time"] >= 2]).max())
        fseq = [e[3].split("=")[1] for e in evs]
        print(f"  {kind:13s} peak {pf:.6e} rad ({(pf / pk - 1) * 100:+.4f} %), "
              f"{len(evs)} events, the same mode sequence: {fseq == seq}")
        # fmpy's own output grid (no output_interval: at most 1000 points, 32 ms apart):
        # the peak of those samples against simulate's at the same instants
        r = fmpy.simulate_fmu(str(path), fmi_type=kind, stop_time=20.0, output=["theta_rad"])
        sel = r["time"] >= 2
        pd = float(np.abs(r["theta_rad"][sel]).max())
        ps = float(np.abs(np.interp(r["time"][sel], ts["t_s"], ts["theta_rad"])).max())
        dt = float(np.median(np.diff(r["time"])))
        print(f"  {kind:13s} fmpy's default grid ({dt * 1e3:.0f} ms): peak {pd:.6e} rad, "
              f"{(pd / pk - 1) * 100:+.2f} % against simulate's 1 ms peak, "
              f"{(pd / ps - 1) * 100:+.4f} % against simulate at the same instants")


def iso_road(d: Path, road="iso8608:C:1", T=5.0):
    path = d / "iso.fmu"
    export_fmu("elevation-axis", path, speed_kmh=40, road=road)
    s = simulate(40, T, road=road)
    ref = [(e.guard, e.mode_before, e.mode_after) for e in s.result.events]
    r, evs = fmu_run(path, "CoSimulation", T, outputs=("theta_rad",))
    dt = max([abs(a[0] - b.t) for a, b in zip(evs, s.result.events)] or [0.0])
    ts = s.timeseries()
    pk = float(np.abs(ts["theta_rad"][ts["t_s"] >= 2]).max())
    pf = float(np.abs(r["theta_rad"][r["time"] >= 2]).max())
    print(f"elevation axis, 40 km/h, {road}, {T:g} s: {len(ref)} events, the same sequence: "
          f"{[e[1:] for e in evs] == ref}, event times within {dt:.2g} s, peak |theta| after "
          f"2 s {pk:.6e} rad, FMU {(pf / pk - 1) * 100:+.4f} %; simulate's CVODES intervals "
          f"{s.summary['solver'].get('rk4_cvodes_intervals')}")


def main():
    with tempfile.TemporaryDirectory() as tmp:
        testbed(Path(tmp))
        axis(Path(tmp))
        if "--iso" in sys.argv[1:]:
            iso_road(Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
