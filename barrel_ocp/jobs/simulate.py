"""The `simulate` job: closed-loop road runs of the elevation axis (thesis Chapter 4,
Figs. 50-59).

    import barrel_ocp as b
    r = b.simulate(speed_kmh=40)                 # Appendix 3 road, Table 2 gains
    r.summary["metrics"]["peak_mrad"], r.t, r.error_rad, r.plot()
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..analysis import metrics
from ..components.road import sine_amplitude_for_peak_hull_rate
from ..components.valve import P_ATM
from ..config.model_file import convert
from ..config.gains import gains_of, read_gains
from ..errors import InputError
from ..systems.elevation_axis import ElevationAxis
from .result import dataframe

__all__ = ["SERIES", "SimulateResult", "simulate", "road_overrides"]

#: Most output samples (duration / dt_s) of one run: about 100 MB of states and series.
MAX_SAMPLES = 1e6

#: Time series of a run: {column: model variable}.
SERIES = {"theta_rad": "barrel.flange.phi", "theta_r_rad": "joint.theta_r",
          "omega_rad_s": "barrel.flange.w", "omega_h_rad_s": "road.omega",
          "theta_h_rad": "road.theta", "x3_m": "valve.x3", "p_a_Pa": "cylinder.p_a",
          "p_b_Pa": "cylinder.p_b", "F_N": "cylinder.F", "x_d_m": "controller.x_d"}


def _error(res) -> np.ndarray:
    return res.value("barrel.flange.phi") - res.value("reference.theta_ref")


@dataclass
class SimulateResult:
    """What `simulate` returns. `summary`: the JSON summary the CLI prints (metrics,
    events, gains, timings); `result`: the integrator's SimResult of the run (every model
    variable by name: `result.value(name)`), `result_no_dff` that of the comparison run
    without disturbance feed-forward (or None); `axis`: the ElevationAxis."""

    summary: dict
    result: object
    result_no_dff: object = None
    axis: object = None

    @property
    def t(self) -> np.ndarray:
        """Output times [s]."""
        return self.result.t

    @property
    def error_rad(self) -> np.ndarray:
        """Stabilisation error theta - theta_ref [rad] on `t`."""
        return _error(self.result)

    @property
    def error_no_dff_rad(self):
        """The error of the run without disturbance feed-forward [rad], or None."""
        return None if self.result_no_dff is None else _error(self.result_no_dff)

    def timeseries(self) -> dict:
        """{column: array}: t_s, the `SERIES` columns and the joint's mode per sample."""
        return timeseries(self.result)

    def to_dataframe(self):
        """`timeseries()` as a pandas DataFrame (pandas is optional)."""
        return dataframe(self.timeseries())

    def plot(self) -> dict:
        """{'stabilization', 'states'}: matplotlib Figures (like thesis Figs. 52-59)."""
        from ..output.figures import simulate as fig
        return {"stabilization": fig.stabilization(self), "states": fig.states(self.result)}


def road_overrides(axis, speed_kmh, peak_hull_rate=None) -> dict:
    """Road parameters of a run at `speed_kmh` [km/h] (and, on the sine road, the
    amplitude giving the peak hull rate `peak_hull_rate` [rad/s])."""
    lo, hi = (3.6 * b for b in axis.system.var_by_name["road.speed"].bounds)
    if not (lo <= speed_kmh <= hi):
        raise InputError(f"--speed {speed_kmh:g} km/h is outside [{lo:g}, {hi:g}] km/h")
    ov = {"road.speed": speed_kmh / 3.6}
    if peak_hull_rate is not None:
        if axis.profile is not None:
            raise InputError("--peak-hull-rate sets the sine road's amplitude; it needs --road sine")
        if not peak_hull_rate > 0:
            raise InputError(f"--peak-hull-rate {peak_hull_rate} rad/s must be > 0")
        ov["road.amplitude"] = sine_amplitude_for_peak_hull_rate(
            peak_hull_rate, speed_kmh / 3.6, axis.values["road.wavelength"])
    return ov


def simulate(speed_kmh, duration=20.0, *, model="elevation_axis", road=None, hull=None,
             dff=None, compare_dff=False, dither=True, gains=None, settle_s=None,
             peak_hull_rate=None, progress=None, axis=None, integrator="rk4",
             gyro_noise=None) -> SimulateResult:
    """One closed-loop road run at `speed_kmh` [km/h] for `duration` [s] (and one without
    disturbance feed-forward if `compare_dff`).

    model: model file path or shipped name; road: 'sine' | 'bump' | 'iso8608:CLASS[:SEED]'
    | 'csv:FILE' and hull: 'point' | 'rigid[:LENGTH_M]' (default: the model file's
    [options]); dff: 'thesis' | 'derived' | 'none' (default: the model file's); dither:
    valve dither on; gains: {controller parameter: value} or a gains-file path; settle_s:
    metrics start after this time [s] (default: the model file's options.settle_s);
    peak_hull_rate: choose the sine road's amplitude for this peak hull rate [rad/s];
    progress(t): called as the run advances; axis: an ElevationAxis to reuse (then model,
    road, hull, dff, dither and gains are its own); integrator: 'rk4' (fixed-step RK4,
    compiled: 4-11x faster than CVODES on the thesis's roads, errors against a tight run
    as small) or 'cvodes'; gyro_noise: None (ideal gyros) or a seed for the gyros' angle
    random walk and bias instability (the model file's gyro_*.arw, bias_instability).
    """
    if not (duration > 0 and math.isfinite(duration)):
        raise InputError(f"--duration {duration} s must be a positive number")
    if road is not None and not str(road).strip():
        raise InputError("--road is empty; allowed: sine | bump | iso8608:CLASS[:SEED] | csv:FILE")
    gains_file = None
    if isinstance(gains, (str, Path)):
        gains_file, gains = gains, read_gains(gains)
    t0 = time.perf_counter()
    built = axis is None
    if built:
        axis = ElevationAxis(model, road=road, hull=hull, dff=dff, dither=dither,
                             overrides=gains, integrator=integrator, gyro_noise=gyro_noise)
    n_samples = duration / axis.dt
    if n_samples > MAX_SAMPLES:
        raise InputError(f"--duration {duration:g} s is {n_samples:.3g} output samples at dt_s = "
                         f"{axis.dt:g} s; at most {MAX_SAMPLES:.0e} (--duration <= "
                         f"{MAX_SAMPLES * axis.dt:g} s)")
    for k, v in (gains or {}).items():        # named against the gains file, not the model
        lo, hi = axis.system.var_by_name[k].bounds
        if not lo <= v <= hi:
            raise InputError(f"{gains_file or 'gains'}: {k.split('.', 1)[1]} = {v!r} is outside "
                             f"its allowed range [{lo:g}, {hi:g}] {axis.system.var_by_name[k].unit}")
    settle = axis.settle_s if settle_s is None else float(settle_s)
    if not 0 <= settle < duration:
        raise InputError(f"--settle {settle} s must be in [0, duration = {duration} s)")
    ov = road_overrides(axis, speed_kmh, peak_hull_rate)
    threshold = cavitation_threshold(axis)
    if built:
        axis.integrator.compile([axis.system.initial_mode])
    build_s = time.perf_counter() - t0
    t1, b1 = time.perf_counter(), axis.integrator.build_s
    res = axis.run(duration, ov, progress=progress, integrator=integrator)
    run_build_s = axis.integrator.build_s - b1      # modes first entered in the run
    build_s += run_build_s
    wall_s = time.perf_counter() - t1 - run_build_s
    summary = {
        "speed_kmh": float(speed_kmh), "duration_s": float(duration),
        "road": axis.describe_road() | ({"amplitude_m": ov["road.amplitude"]}
                                        if "road.amplitude" in ov else {}),
        "dff": axis.dff if axis.values["controller.k_dff"] != 0 else "none",
        "gyro_noise": None if axis.gyro_noise is None else {
            "seed": axis.gyro_noise, **{f"{g}.{k}": axis.values[f"{g}.{k}"]
                                        for g in ("gyro_barrel", "gyro_hull")
                                        for k in ("arw", "bias_instability")}},
        "metrics": metrics.stabilization(res.t, _error(res), settle),
        "events": {"count": len(res.events), "by_kind": res.event_counts()},
        "hull_rate_spectrum": {k: v for k, v in metrics.rate_spectrum(
            res.t, res.value("road.omega"), settle).items() if k not in ("f_hz", "psd")},
        "pressures": chamber_pressures(res, threshold),
        "k_s_mm_per_rad_s": axis.values["controller.k_s"] * 1e3,
        "gains": gains_of(axis), "build_s": build_s, "wall_s": wall_s,
        "solver": {"dt_s": axis.dt, **{k: v for k, v in res.stats.items() if k != "wall_s"},
                   **axis.integrator.build_stats},
    }
    out = SimulateResult(summary, res, axis=axis)
    if compare_dff:
        ov0 = dict(ov, **{"controller.k_dff": 0.0})
        r0 = axis.run(duration, ov0, progress=progress, integrator=integrator)
        summary["metrics_no_dff"] = metrics.stabilization(r0.t, _error(r0), settle)
        out.result_no_dff = r0
    return out


#: Default cavitation threshold [Pa gauge] when the model file's options give none.
CAVITATION_THRESHOLD_PA = -0.9e5


def cavitation_threshold(axis) -> float:
    """The model file's `options.cavitation_threshold` ({ value, unit = "bar" | "Pa",
    source }) [Pa gauge], or `CAVITATION_THRESHOLD_PA`."""
    spec = axis.options.get("cavitation_threshold")
    if spec is None:
        return CAVITATION_THRESHOLD_PA
    where = f"{axis.model.path}: options.cavitation_threshold"
    if not isinstance(spec, dict) or "value" not in spec or "unit" not in spec:
        raise InputError(f"{where} must be {{ value = ..., unit = \"bar\", source = \"...\" }}")
    p = convert(spec["value"], spec["unit"], "Pa", where)
    if not -P_ATM < p < 0:
        raise InputError(f"{where} = {p:g} Pa gauge is outside (-{P_ATM:g}, 0) Pa: "
                         "between absolute zero and atmospheric")
    return p


def chamber_pressures(res, threshold_pa) -> dict:
    """Min and max of the chamber pressures p_a, p_b [bar gauge] on the output grid and the
    time [s] either spends below `threshold_pa` [Pa gauge] (a sample below it counts its
    grid interval)."""
    pa, pb = res.value("cylinder.p_a"), res.value("cylinder.p_b")
    below = np.minimum(pa, pb) < threshold_pa
    dt = np.diff(res.t)
    t_below = float(np.sum(dt[below[:-1] | below[1:]])) if len(dt) else 0.0
    return {"p_a_min_bar": float(pa.min()) / 1e5, "p_a_max_bar": float(pa.max()) / 1e5,
            "p_b_min_bar": float(pb.min()) / 1e5, "p_b_max_bar": float(pb.max()) / 1e5,
            "threshold_bar": threshold_pa / 1e5, "below_threshold_s": t_below,
            "atmospheric_Pa": P_ATM}


def timeseries(res) -> dict:
    """{column: array} of a run's SimResult: t_s, the `SERIES` columns and the joint's
    mode per sample."""
    cols = {"t_s": res.t}
    vals = res.values(list(SERIES.values()))
    for i, k in enumerate(SERIES):
        cols[k] = vals[:, i]
    cols["mode"] = [res.modes[k][_joint(res.system)] for k in res.mode_index]
    return cols


def _joint(system) -> int:
    """Index of the trunnion joint in the system's mode tuples (the suspended hull's
    wheel stations are hybrid too)."""
    return [f.name for f in system.hybrid].index("joint")
