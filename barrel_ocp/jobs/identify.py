"""The `identify` job: the servo valve's spool gain K [1/s] and time constant T [s] from
the LVDT step tests of a `datak` record (thesis Sections 2.2.1, 4.1.1, Appendix 1, Figs.
12-14, 35-36). The problem, fit and statistics are `barrel_ocp.analysis.valve_fit`.

    import barrel_ocp as b
    r = b.identify("example")                    # the shipped (synthetic) record
    r.summary["K"], r.summary["T"], r.summary["ci95"], r.plot()
"""
from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..analysis.valve_fit import (DEFAULT_START, THESIS_RESULT, WEIGHTS, FitResult,
                                  Identification, _ss, amplitude_of)
from ..config.model_file import ModelFile, load_model, with_values
from ..config.thesis import THESIS_GRID
from ..data.record import EXAMPLE, ValveRecord, is_synthetic, load_datak
from ..data.windows import Window, auto_windows, thesis_windows
from ..errors import InputError, NumericalError
from ..systems.valve_rig import valve_values
from .result import dataframe

__all__ = ["SYNTHETIC_NOTE", "IdentifyResult", "identify", "parse_grid", "parse_start",
           "grid_axes", "load_windows", "surface_axes"]

SYNTHETIC_NOTE = ("data: synthetic record (barrel_ocp.data.make_valve_data), not the "
                  "thesis's test data")


@dataclass
class IdentifyResult:
    """What `identify` returns. `summary`: the JSON summary the CLI prints (K, T, 95 %
    intervals, cost, per-window rows, timings, ...); `record`: the data; `model`: the
    model file; `ident`: the `Identification` problem (its `windows`, `dt`, residuals);
    `fit`: the `FitResult`; `fit_idx`, `check_idx`: window indices (into
    `ident.windows`) fitted and checked; `per_amplitude_fits`: [(amplitude, indices,
    FitResult)]; `warnings`; `grid_axes`: (Ks, Ts); `surface`: (Ks, Ts, cost) or None;
    `model_mm`: the identified model's spool position [mm] per window, (n, windows)."""

    summary: dict
    record: ValveRecord
    model: ModelFile
    ident: Identification
    fit: FitResult
    fit_idx: list
    check_idx: list
    per_amplitude_fits: list
    warnings: list
    grid_axes: tuple
    surface: tuple | None
    model_mm: np.ndarray

    @property
    def K(self) -> float:
        return self.fit.K

    @property
    def T(self) -> float:
        return self.fit.T

    def to_dataframe(self):
        """The per-window rows of the summary as a pandas DataFrame (pandas is optional)."""
        rows = self.summary["windows"]
        keys = [k for k in rows[0] if k != "reason"] + ["reason"] if rows else []
        return dataframe({k: [r[k] for r in rows] for k in keys})

    def model_file_data(self) -> dict:
        """The model file's data with the identified valve.K and valve.T (for
        `barrel_ocp.config.model_file.write_toml`), their source naming the data."""
        s = self.summary
        ci = s["ci95"]
        source = (f"identified by barrel-ocp identify --method {s['method']} from "
                  f"{s['data']}{' (SYNTHETIC record)' if s['synthetic_data'] else ''}, "
                  f"--weights {s['weights']}; 95 % CI K [{ci['K'][0]:.5g}, {ci['K'][1]:.5g}] "
                  f"1/s, T [{ci['T'][0]:.5g}, {ci['T'][1]:.5g}] s")
        return with_values(self.model, {"valve.K": (s["K"], "1/s"), "valve.T": (s["T"], "s")},
                           source)

    def plot(self) -> dict:
        """{'fit', 'error_surface' (if computed), 'steps', 'amplitude' (with per-amplitude
        fits)}: matplotlib Figures (like thesis Figs. 14, 35, 36)."""
        from ..output.figures import identify as fig
        note = SYNTHETIC_NOTE if self.summary["synthetic_data"] else f"data: {self.record.source}"
        roles = {i: "fit" for i in self.fit_idx}
        roles.update({i: "check" for i in self.check_idx})
        res = self.fit
        figs = {"fit": fig.fit(self.ident.windows, self.ident.dt, self.model_mm, res.K, res.T,
                               roles, note=note)}
        if self.surface is not None:
            sK, sT, C = self.surface
            marks = {res.method: (res.K, res.T), "thesis": (THESIS_RESULT["K"], THESIS_RESULT["T"])}
            figs["error_surface"] = fig.error_surface(sK, sT, C, marks, note=note)
        figs["steps"] = fig.steps(self.ident.all_windows, self.ident.dt, note=note)
        if self.summary.get("per_amplitude"):
            figs["amplitude"] = fig.amplitude(self.summary["per_amplitude"],
                                              {"K": res.K, "T": res.T, "ci95": res.ci95},
                                              note=note)
        return figs


def parse_grid(text: str):
    """'Kmin:Kstep:Kmax,Tmin:Tstep:Tmax' -> ((Kmin, Kstep, Kmax), (Tmin, Tstep, Tmax))."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2:
        raise InputError(f"--grid {text!r}: expected Kmin:Kstep:Kmax,Tmin:Tstep:Tmax "
                         "(e.g. 21:0.1:23,0.002:0.0002:0.004)")
    out = []
    for name, part in zip(("K", "T"), parts):
        f = part.split(":")
        try:
            lo, step, hi = (float(v) for v in f)
        except ValueError:
            raise InputError(f"--grid {text!r}: the {name} range {part!r} is not "
                             "min:step:max with three numbers") from None
        if not all(math.isfinite(v) for v in (lo, step, hi)) or lo <= 0 or step <= 0 or hi < lo:
            raise InputError(f"--grid {text!r}: the {name} range needs 0 < min <= max and "
                             f"step > 0, got {part!r}")
        out.append((lo, step, hi))
    return tuple(out)


def parse_start(start):
    """'auto', "K,T" (e.g. "10,0.01") or (K, T) -> 'auto' or (K [1/s], T [s])."""
    if start is None or (isinstance(start, str) and start == "auto"):
        return "auto"
    if isinstance(start, str):
        try:
            K, T = (float(v) for v in start.split(","))
        except ValueError:
            raise InputError(f"--start {start!r}: expected K,T (e.g. 10,0.01) or auto") from None
    else:
        K, T = (float(v) for v in start)
    if not (K > 0 and T > 0 and math.isfinite(K) and math.isfinite(T)):
        raise InputError(f"--start {start!r}: K [1/s] and T [s] must be positive and finite")
    return K, T


def grid_axes(grid=THESIS_GRID, max_points: int = 100000):
    """The grid's K and T values, MATLAB-style min:step:max (end included within 1e-9)."""
    counts = [math.floor((hi - lo) / step + 1e-9) + 1 for lo, step, hi in grid]
    if counts[0] * counts[1] > max_points:       # checked before anything is allocated
        raise InputError(f"--grid of {counts[0]:.4g} x {counts[1]:.4g} points is larger than "
                         f"{max_points}; use a coarser --grid")
    axes = [np.round(lo + step * np.arange(n), 12) for (lo, step, hi), n in zip(grid, counts)]
    return axes[0], axes[1]


#: Fraction of the position's variation about each window's mean that a fit must explain
#: (1 - SSE / SS about the mean, over the fit windows); below it the fit is no better than
#: a constant position and is refused.
MIN_EXPLAINED = 0.5


def explained_fraction(ident, r, idx) -> float:
    """1 - sum of squared residuals `r` / sum of squares of the measured positions about
    each window's mean, over the windows `idx` (1: a perfect fit; <= 0: no better than a
    constant; -inf for a constant record)."""
    idx = list(idx)
    mask = ident.mask[:, idx]
    meas = np.where(mask, ident.meas[:, idx], np.nan)
    about_mean = np.nansum((meas - np.nanmean(meas, axis=0)) ** 2)
    sse = float(np.sum(np.where(mask, r[:, idx], 0.0) ** 2))
    if not about_mean > 0:
        return -math.inf
    return 1.0 - sse / about_mean


def load_windows(record: ValveRecord, windows: str = "auto", window_s: float = 1.0):
    """The record's windows ('auto' or 'thesis') and warnings for the unusable ones."""
    if windows == "auto":
        wins = auto_windows(record, window_s)
    elif windows == "thesis":
        wins = thesis_windows(record)
        if window_s != 1.0:
            raise InputError(f"--window-s {window_s} applies to --windows auto only (the "
                             "Appendix 1 windows are 1 s)")
    else:
        raise InputError(f"--windows {windows!r}: auto or thesis")
    warnings = [f"window {w.label} (sample {w.start_sample}) skipped: {w.reason}"
                for w in wins if not w.usable]
    return wins, warnings


def _split(n_usable_windows: Sequence[Window], all_windows, fit_first):
    """Indices (into the usable list) of the fitted and the checked windows."""
    usable = list(n_usable_windows)
    if fit_first is None:
        return list(range(len(usable))), []
    if fit_first < 1:
        raise InputError(f"--fit-first {fit_first}: at least 1")
    if fit_first >= len(all_windows):
        raise InputError(f"--fit-first {fit_first} leaves no window to check "
                         f"({len(all_windows)} windows)")
    first = {id(w) for w in all_windows[:fit_first]}
    fit = [i for i, w in enumerate(usable) if id(w) in first]
    check = [i for i, w in enumerate(usable) if id(w) not in first]
    if not fit:
        raise InputError(f"--fit-first {fit_first}: none of the first {fit_first} windows "
                         "is usable")
    if not check:
        raise InputError(f"--fit-first {fit_first}: no usable window left to check")
    return fit, check


def identify(data=EXAMPLE, *, windows: str = "auto", window_s: float = 1.0,
             fit_first: int | None = None, per_amplitude: bool = False,
             method: str = "gradient", grid=THESIS_GRID, start=DEFAULT_START,
             model="elevation_axis", rtol: float = 1e-7, atol: float = 1e-9,
             per_window_grid: bool = False, surface: bool = True, progress=None,
             weights: str = WEIGHTS[0]) -> IdentifyResult:
    """Identify the valve's K [1/s] and T [s] from the step windows of a record: the whole
    job of `barrel-ocp identify`.

    data: a datak file (.mat or CSV), `barrel_ocp.data.EXAMPLE` ("example": the shipped,
    synthetic record) or a `ValveRecord`; windows: 'auto' (one window of `window_s` [s]
    after every demand step) or 'thesis' (the sixteen Appendix 1 windows); fit_first: fit
    on the first N windows and check on the rest; per_amplitude: also fit each step
    amplitude alone; method: 'gradient' (least squares with exact sensitivities from
    `start`, 'auto' or (K, T) or "K,T") or 'grid' (the search over `grid`, a tuple or
    "Kmin:Kstep:Kmax,Tmin:Tstep:Tmax"); model: the model file whose [parameters.valve] is
    used; per_window_grid: one simulation per grid point and window (the thesis's
    m-file); surface: compute the error surface for the figure; weights: 'amplitude' or
    'none' (`window_weights`); progress(message): called as the work advances.
    """
    t_total = _time.perf_counter()
    if not (isinstance(window_s, (int, float)) and math.isfinite(window_s) and window_s > 0):
        raise InputError(f"--window-s {window_s}: a positive number of seconds")
    grid = parse_grid(grid) if isinstance(grid, str) else grid
    start = parse_start(start)
    if fit_first is not None and fit_first < 1:
        raise InputError(f"--fit-first {fit_first}: at least 1")
    mf = model if isinstance(model, ModelFile) else load_model(model)
    valve_values(mf)                                  # the valve section is valid
    if isinstance(data, ValveRecord):
        record, synthetic = data, False
    else:
        record, synthetic = load_datak(data), is_synthetic(data)
    say = progress or (lambda _m: None)
    if method not in ("gradient", "grid"):
        raise InputError(f"--method {method!r}: gradient or grid")
    if weights not in WEIGHTS:
        raise InputError(f"--weights {weights!r}: {' or '.join(WEIGHTS)}")
    wins, warnings = load_windows(record, windows, window_s)
    for w in warnings:
        say(f"warning: {w}")
    fit_idx, check_idx = _split([w for w in wins if w.usable], wins, fit_first)
    Ks, Ts = grid_axes(grid)
    t0 = _time.perf_counter()
    ident = Identification(wins, mf, rtol=rtol, atol=atol, weights=weights)
    build_s = _time.perf_counter() - t0
    say(f"model built ({len(ident.windows)} windows in one rig, {build_s:.2f} s)")
    fit_w = ident.window_weights(fit_idx)
    weight_of = {i: float(v) for i, v in zip(fit_idx, fit_w)}
    amp_groups: dict[float, list] = {}
    for i in fit_idx:
        amp_groups.setdefault(amplitude_of(ident.windows[i]), []).append(weight_of[i])
    say(f"weights {weights}: " + ", ".join(f"{a:g} mm x{len(ws)} (w {ws[0]:.3g})"
                                           for a, ws in sorted(amp_groups.items())))
    t1 = _time.perf_counter()
    if method == "gradient":
        res = ident.fit(fit_idx, start)
    else:
        res = ident.grid(Ks, Ts, fit_idx, per_window=per_window_grid)
    say(f"{res.method}: K = {res.K:.4g} 1/s, T = {res.T:.4g} s, cost {res.cost:.4g} mm^2, "
        f"{res.iterations} iterations, {res.evaluations} runs, {res.wall_s:.3f} s ({res.message})")
    if method == "gradient" and not res.converged:
        raise NumericalError(f"valve fit did not converge: {res.message}; the record may not "
                             "be a step response of this valve (try --method grid, another "
                             "--start K,T, or check the record's columns and signs)")
    r, _ = ident.residuals(res.K, res.T)
    explained = explained_fraction(ident, r, fit_idx)
    if not explained > MIN_EXPLAINED:
        raise NumericalError(
            f"the fit (K = {res.K:.4g} 1/s, T = {res.T * 1e3:.4g} ms) explains "
            f"{max(explained, 0) * 100:.1f} % of the position's variation in the fit windows, "
            f"no better than a constant position (needed: > {MIN_EXPLAINED:.0%}): the LVDT "
            "position does not follow the demand (a constant record, an inverted sign, or "
            "swapped columns?)")
    ci_start = ident.start_state_ci(res, fit_idx)
    rms_w = ident.window_rms(res.K, res.T, r)
    validation = None
    if check_idx:
        rc = r[:, check_idx][ident.mask[:, check_idx]]
        validation = math.sqrt(_ss(rc) / rc.size)
    amp_rows, amp_fits = None, []
    if per_amplitude:
        groups: dict[float, list[int]] = {}
        for i, w in enumerate(ident.windows):
            groups.setdefault(amplitude_of(w), []).append(i)
        amp_rows = []
        for amp in sorted(groups):
            gi = groups[amp]
            if amp == 0:
                continue
            if method == "gradient":
                g = ident.fit(gi, (res.K, res.T))
            else:
                g = ident.grid(Ks, Ts, gi)
            amp_fits.append((amp, gi, g))
            amp_rows.append({"amplitude_mm": amp, "n_windows": len(gi), "K": g.K, "T": g.T,
                             "ci95": g.ci95, "cost": g.cost, "rms_mm": g.rms_mm,
                             "iterations": g.iterations, "converged": g.converged,
                             "start_samples": [ident.windows[i].start_sample for i in gi]})
            say(f"  amplitude {amp:g} mm ({len(gi)} windows): K = {g.K:.4g}, T = {g.T:.4g}")
    ident_s = _time.perf_counter() - t1
    usable_pos = {id(w): i for i, w in enumerate(ident.windows)}
    fit_set = set(fit_idx)
    rows = []
    for w in wins:
        i = usable_pos.get(id(w))
        role = ("fit" if i in fit_set else "check") if i is not None else "skipped"
        rows.append({"start_sample": w.start_sample, "demand_mm": w.demand_mm,
                     "rms_mm": float(rms_w[i]) if i is not None else None,
                     "used": i in fit_set, "role": role, "label": w.label,
                     "reason": w.reason, "amplitude_mm": amplitude_of(w),
                     "weight": weight_of.get(i, 0.0) if i is not None else 0.0})
    summary = {
        "K": res.K, "T": res.T, "cost": res.cost, "rms_mm": res.rms_mm, "ci95": res.ci95,
        "explained_fraction": explained,
        "method": res.method, "iterations": res.iterations, "weights": weights,
        "windows": rows,
    }
    if per_amplitude:
        summary["per_amplitude"] = amp_rows
    if check_idx:
        summary["validation_rms_mm"] = validation
    summary.update({
        "wall_s": res.wall_s,
        "evaluations": res.evaluations, "converged": res.converged, "message": res.message,
        "start": list(res.start) if res.start else None,
        "ci95_with_start_state": ci_start,
        "std": res.std, "n_samples": res.n_samples,
        "windows_mode": windows, "thesis_result": THESIS_RESULT,
        "data": record.source, "synthetic_data": synthetic,
        "timing": {"build_s": build_s, "identify_s": res.wall_s,
                   "identify_all_s": ident_s},
        "warnings": warnings,
    })
    if method == "grid":
        summary["grid"] = {"K": [float(Ks[0]), float(Ks[-1]), int(Ks.size)],
                           "T": [float(Ts[0]), float(Ts[-1]), int(Ts.size)],
                           "per_window": bool(per_window_grid)}
    summary["model"] = mf.path
    if synthetic:
        summary["note"] = SYNTHETIC_NOTE
    surf = None
    if surface:
        if res.surface is not None:
            surf = (np.asarray(res.surface["K"]), np.asarray(res.surface["T"]),
                    res.surface["cost"])
        else:
            sK, sT = surface_axes(res.K, res.T, grid)
            surf = (sK, sT, ident.surface(sK, sT, fit_idx))
    summary["timing"]["total_s"] = _time.perf_counter() - t_total
    return IdentifyResult(summary, record, mf, ident, res, fit_idx, check_idx, amp_fits,
                          warnings, (Ks, Ts), surf, ident.simulate(res.K, res.T))


def surface_axes(K, T, grid=THESIS_GRID):
    """A grid of the search grid's steps and size centred on (K, T) (for Fig. 35)."""
    (klo, kst, khi), (tlo, tst, thi) = grid
    nk = int(math.floor((khi - klo) / kst + 1e-9)) + 1
    nt = int(math.floor((thi - tlo) / tst + 1e-9)) + 1
    nk, nt = min(nk, 41), min(nt, 41)
    Ks = K + kst * (np.arange(nk) - (nk - 1) / 2)
    Ts = T + tst * (np.arange(nt) - (nt - 1) / 2)
    Ks, Ts = Ks[Ks > 0], Ts[Ts > 0]
    return Ks, Ts
