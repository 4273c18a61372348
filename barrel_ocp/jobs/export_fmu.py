"""The `export-fmu` job: the elevation axis or the friction test bed as an FMI 2.0 FMU
(Model Exchange and Co-Simulation in one binary) that Simulink, OpenModelica, Dymola,
fmpy or a co-simulation master runs.

    import barrel_ocp as b
    r = b.export_fmu("elevation-axis", "axis.fmu", speed_kmh=40)
    r.summary["guid"], r.summary["rk4_step_s"]

    import fmpy
    res = fmpy.simulate_fmu("axis.fmu", fmi_type="CoSimulation", stop_time=20,
                            output=["theta_rad", "mode"])

Every model-file parameter is a parameter of the FMU under its dotted name (tunable, so
it may change between communication steps); those derived from others at export (the
spool scale controller.k_s, the derived G_ff's coefficients) are declared fixed. The
states are calculated from the parameters at initialisation (x0(p), as `simulate` starts).
Co-Simulation integrates with fixed RK4 steps (`fixed_step`) of at most `step` [s]: by
default the fast path's choice, 0.5 ms and at most half the RK4 stability limit at the
start; the limit in every mode at the initial state is reported and the step refused if
it is above it in the initial mode.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from ..core import fixed_step
from ..core.fragment import time as tsym
from ..errors import InputError
from ..fmu import FmuModel, write_fmu

__all__ = ["SYSTEMS", "ExportFmuResult", "export_fmu", "fmu_model"]

SYSTEMS = ("elevation-axis", "friction-testbed")

#: FMU outputs of the elevation axis: {column (as simulate's timeseries): (variable, unit)}.
AXIS_OUTPUTS = {"theta_rad": ("barrel.flange.phi", "rad"), "theta_r_rad": ("joint.theta_r", "rad"),
                "omega_rad_s": ("barrel.flange.w", "rad/s"), "omega_h_rad_s": ("road.omega", "rad/s"),
                "theta_h_rad": ("road.theta", "rad"), "x3_m": ("valve.x3", "m"),
                "p_a_Pa": ("cylinder.p_a", "Pa"), "p_b_Pa": ("cylinder.p_b", "Pa"),
                "F_N": ("cylinder.F", "N"), "x_d_m": ("controller.x_d", "m")}
#: FMU outputs of the friction test bed (as friction-cases' timeseries).
TESTBED_OUTPUTS = {"theta_h_rad": ("hull.theta", "rad"), "omega_h_rad_s": ("hull.omega", "rad/s"),
                   "theta_r_rad": ("joint.theta_r", "rad"), "omega_r_rad_s": ("joint.omega_r", "rad/s"),
                   "torque_Nm": ("torque.torque", "N m")}


@dataclass
class ExportFmuResult:
    """What `export_fmu` returns: `path` of the FMU; `summary` (JSON-ready: system, GUID,
    sizes, the RK4 step and stability limits, compilation)."""

    path: Path
    summary: dict


def fmu_model(system="elevation-axis", *, model=None, speed_kmh=None, road=None, hull=None,
              dff=None, dither=True, gains=None, case=None, step=None) -> tuple:
    """The FmuModel of a system with its parameters (as `simulate` or `friction-cases`
    would run it) and the stability limits {mode: s} at the initial state."""
    if system not in SYSTEMS:
        raise InputError(f"--system {system!r}; allowed: {', '.join(SYSTEMS)}")
    if system == "elevation-axis":
        m = _axis(model, speed_kmh, road, hull, dff, dither, gains)
        if case is not None:
            raise InputError("--case selects a friction test bed case; the elevation axis has none")
    else:
        for name, v in (("--speed", speed_kmh), ("--road", road), ("--hull", hull),
                        ("--dff", dff), ("--gains", gains)):
            if v is not None:
                raise InputError(f"{name} applies to the elevation axis, not the friction test bed")
        m = _testbed(model, case)
    limits = stability_limits(m)
    first = limits[m.system.mode_names(m.system.initial_mode)]
    if step is None:
        m.step = min(fixed_step.DEFAULT_STEP_S, fixed_step.STABILITY_MARGIN * first)
    else:
        if not (step > 0 and np.isfinite(step)):
            raise InputError(f"--step {step!r} s must be positive and finite")
        if step > first:
            raise InputError(f"--step {step:g} s is above RK4's stability limit {first:.4g} s "
                             f"at the start (mode {m.system.mode_names(m.system.initial_mode)})")
        m.step = float(step)
    return m, limits


def _axis(model, speed_kmh, road, hull, dff, dither, gains):
    from ..config.gains import read_gains
    from ..systems.elevation_axis import ElevationAxis
    from .simulate import road_overrides
    if speed_kmh is None:
        raise InputError("--speed KMH is needed for --system elevation-axis")
    if gains is not None and not isinstance(gains, dict):
        gains = read_gains(gains)
    axis = ElevationAxis(model or "elevation_axis", road=road, hull=hull, dff=dff,
                         dither=dither, overrides=gains, integrator="rk4",
                         sampled_road=False)       # an FMU has no inputs: the road's own sum
    p = axis.param_vector(road_overrides(axis, speed_kmh))
    s = axis.system
    fixed = {"controller.k_s": "the spool scale derived at export from the valve, cylinder, "
                               "crank and unbalance parameters (docs/model.md); not recomputed"}
    if axis.dff == "derived":
        for k in axis.gff_derived["params"]:
            fixed[k] = "a coefficient of the derived disturbance feed-forward, fitted at export"
    P = lambda n: s.var_by_name[n].sym
    th0 = axis.initial_state_function()(s.p)[s.state_names.index("joint.theta_r")]
    beyond = ("the road pitches the hull so far at t = 0 that the barrel cannot start on "
              "target: theta_r(0) is beyond joint.theta_{}; use a gentler road")
    checks = [(th0 - P("joint.theta_min"), beyond.format("min")),
              (P("joint.theta_max") - th0, beyond.format("max"))]
    hi = axis.integrator
    name = f"elevation axis at {speed_kmh:g} km/h on the {axis.describe_road()['kind']} road"
    return FmuModel(s, "barrel_ocp_elevation_axis", f"barrel-ocp: {name}", p,
                    axis.initial_state_function(), AXIS_OUTPUTS, fixed_step.DEFAULT_STEP_S,
                    fixed, checks, atol=hi.solver_opts["abstol"], event_tol=hi.event_tol,
                    max_chain=hi.max_chain, chatter_count=hi.chatter_count,
                    chatter_window=hi.chatter_window, stop_time=20.0, output_step=axis.dt)


def _testbed(model, case):
    from ..systems.friction_testbed import TestBed
    bed = TestBed(model or "friction_testbed")
    s = bed.system
    values = dict(bed.base)
    what = "the model file's parameters"
    if case is not None:
        if not 1 <= case <= len(bed.cases):
            raise InputError(f"--case {case}: the model file {bed.model.path} has cases "
                             f"1..{len(bed.cases)}")
        values = bed.params(bed.cases[case - 1])
        what = f"case {case}"
    p = s.param_vector(values)
    x0 = ca.Function("x0", [s.p], [ca.DM(s.state_vector())])
    hi = bed.integrator
    return FmuModel(s, "barrel_ocp_friction_testbed", f"barrel-ocp: friction test bed, {what}",
                    p, x0, TESTBED_OUTPUTS, fixed_step.DEFAULT_STEP_S,
                    atol=hi.solver_opts["abstol"], event_tol=hi.event_tol,
                    max_chain=hi.max_chain, chatter_count=hi.chatter_count,
                    chatter_window=hi.chatter_window, stop_time=bed.duration,
                    output_step=bed.dt)


def stability_limits(m: FmuModel) -> dict:
    """{mode name: RK4's stability limit [s]} at t = 0 and the initial state
    (`fixed_step.stability_limit` of the Jacobian's eigenvalues)."""
    s = m.system
    x0 = np.array(m.x0(m.params)).ravel()
    out = {}
    for mode in s.all_modes():
        xdot = s.mode_model(mode).exprs["xdot"]
        J = ca.Function("J", [tsym, s.x, s.p], [ca.densify(ca.jacobian(xdot, s.x))])
        out[s.mode_names(mode)] = fixed_step.stability_limit(
            np.linalg.eigvals(np.array(J(0.0, x0, m.params))))
    return out


def export_fmu(system="elevation-axis", out="model.fmu", *, model=None, speed_kmh=None,
               road=None, hull=None, dff=None, dither=True, gains=None, case=None, step=None,
               compile=True) -> ExportFmuResult:
    """Write the FMU of `system` ('elevation-axis' | 'friction-testbed') to `out`.

    model: model file (default: the shipped one); speed_kmh, road, hull, dff, dither,
    gains: the elevation axis's run (as `simulate`); case: the friction test bed's case
    (1-based; default: the model file's parameters, no excitation); step: the
    Co-Simulation RK4 step [s]; compile: False writes a sources-only FMU (no binaries/),
    which an importer with a C compiler builds."""
    t0 = time.perf_counter()
    m, limits = fmu_model(system, model=model, speed_kmh=speed_kmh, road=road, hull=hull,
                          dff=dff, dither=dither, gains=gains, case=case, step=step)
    info = write_fmu(m, out, compile=compile)
    s = m.system
    summary = {"system": system, "fmu": str(out), "model_identifier": m.identifier,
               "description": m.description, **info,
               "states": len(s.state_names), "parameters": len(s.param_names),
               "fixed_parameters": sorted(m.fixed), "outputs": [*m.outputs, "mode"],
               "modes": [s.mode_names(md) for md in s.all_modes()],
               "rk4_step_s": m.step, "stability_limit_s": limits,
               "default_experiment": {"stop_time_s": m.stop_time, "step_s": m.output_step},
               "build_s": time.perf_counter() - t0}
    return ExportFmuResult(Path(out), summary)
