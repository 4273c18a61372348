"""Simulated sine tests through the nonlinear open-loop plant: the frequency responses
G_u and G_d measured as the thesis's test would, beside the exact linearisation.

Each test runs the project's HybridIntegrator on `build_plant('sine')` (slip+ with
T_c = 0, so the joint's zero-crossing events still happen), started on the linear model's
periodic orbit, and fits the barrel rate by least squares with the undamped hydraulic
ringing as a nuisance term, with inputs small enough that the chambers stay far from
vacuum (`sweep_point`).
"""
from __future__ import annotations

import math
import time as _time

import numpy as np

from ..core import HybridIntegrator
from ..errors import InputError
from ..systems.operating_point import mode_tuple, plant_operating_point, static_pressures
from ..systems.plant import build_plant
from .frequency import TWO_PI
from .linearize import PlantModel, open_loop_plant

__all__ = ["sweep_point", "sweep"]


def _sine_fit(t, y, w, w_ring=()):
    """Least-squares fit y ~ c0 + c1 t + sum_k (a_k sin k w t + b_k cos k w t) (k = 1..3)
    + ringing terms at w_ring; returns (a_1 + j b_1, residual RMS). The fundamental's
    phasor a + j b is the response to sin(w t) (y = Im((a + j b) e^{j w t}))."""
    cols = [np.ones_like(t), t - t.mean()]
    for k in (1, 2, 3):
        cols += [np.sin(k * w * t), np.cos(k * w * t)]
    span = t[-1] - t[0]
    for wr in w_ring:
        # a ringing term too close to a harmonic is not separable over the window
        if all(abs(wr - k * w) > 2 * TWO_PI / span for k in (1, 2, 3)):
            cols += [np.sin(wr * t), np.cos(wr * t)]
    M = np.column_stack(cols)
    c, *_ = np.linalg.lstsq(M, y, rcond=None)
    res = y - M @ c
    return complex(c[2], c[3]), float(np.sqrt(np.mean(res ** 2)))


def sweep_point(axis_or_plant, f_hz, which="Gu", amplitude=0.1, cycles=4, settle_cycles=1,
                points_per_cycle=48, rtol=1e-10, atol=1e-12, start="linear", max_swing_rad=0.05,
                max_cycles=300, max_dp_frac=0.2):
    """One simulated sine test through the nonlinear plant (the project's
    HybridIntegrator on `build_plant('sine')`, slip+ with T_c = 0, so the joint's
    zero-crossing events still happen): input `which` = 'Gu' (velocity command
    amplitude sin(2 pi f t) through k_s) or 'Gd' (hull rate amplitude sin(2 pi f t)).
    The barrel rate is fitted over `cycles` cycles after `settle_cycles` by least squares
    (`_sine_fit`, with a DC, a drift, harmonics 2-3 and the hydraulic ringing as
    nuisance terms). start 'linear' starts on the linearised model's periodic orbit (so
    the undamped hydraulic mode is excited only by the nonlinearity), 'rest' at the
    operating point.

    The command's amplitude is reduced below 0.1 rad/s where its angle swing
    amplitude/omega would exceed `max_swing_rad` (below 0.32 Hz for 0.05 rad): at
    0.1 Hz a 0.1 rad/s command swings the barrel by +-9 deg, into the -10 deg stop. The
    critical-centre valve's flow is positively homogeneous in the spool position, so its
    describing function does not depend on the amplitude; only the crank's geometry
    would. The command is trimmed by a constant bias, as a test engineer would keep the
    barrel from walking into a stop: a sine through the valve's unequal raising and
    lowering gains k+ ~ sqrt(p_b), k- ~ sqrt(p_a) has a mean flow (k+ - k-) X / pi for a
    spool amplitude X (in command units A |x3/x_d|), which bias = -(k+ - k-) X /
    (pi (k+ + k-)/2) cancels to first order (the spool passes a constant bias at gain 1
    but attenuates the sine above 3.75 Hz). The hull input keeps
    the full amplitude (the barrel moves with the hull; its relative motion is tiny).
    Near the hydraulic resonance f_n the fit window is lengthened to at least
    3 f / |f - f_n| cycles so the ringing separates from the forced response.
    Returns {freq_hz, amplitude, H (complex), db, phase_deg, resid_rms, events, wall_s}."""
    plant = axis_or_plant if isinstance(axis_or_plant, PlantModel) else open_loop_plant(axis_or_plant)
    if which not in ("Gu", "Gd"):
        raise InputError(f"sweep: which = {which!r} (Gu | Gd)")
    if not (f_hz > 0 and amplitude > 0):
        raise InputError(f"sweep: frequency {f_hz!r} Hz and amplitude {amplitude!r} rad/s must be > 0")
    s = build_plant("sine")
    w = TWO_PI * f_hz
    if which == "Gu" and max_swing_rad:
        amplitude = min(amplitude, max_swing_rad * w)
    v = dict(plant.values)
    pa0, pb0, _, _ = static_pressures(v)
    B = plant.B_d if which == "Gd" else plant.B_u
    Z1 = np.linalg.solve(1j * w * np.eye(plant.A.shape[0]) - plant.A, B[:, 0])   # per unit input
    ip = [plant.state_names.index(n) for n in ("cylinder.p_a", "cylinder.p_b")]
    dp1 = float(np.max(np.abs(Z1[ip])))
    if max_dp_frac and dp1 > 0:
        amplitude = min(amplitude, max_dp_frac * min(pa0, pb0) / dp1)
    kp, km = math.sqrt(max(pb0 - v["valve.p_e"], 0.0)), math.sqrt(max(pa0 - v["valve.p_e"], 0.0))
    bias = 0.0
    if which == "Gu":   # the spool's amplitude, A |x3/x_d (jw)|, sets the mean flow
        i3 = plant.state_names.index("valve.x3")
        X = np.linalg.solve(1j * w * np.eye(plant.A.shape[0]) - plant.A, plant.B_u[:, 0])
        spool = amplitude * abs(X[i3]) / v["command.k_s"]
        bias = -(kp - km) / (math.pi * 0.5 * (kp + km)) * spool
    v.update({"hull.freq": f_hz, "command.freq": f_hz,
              "hull.amp": amplitude if which == "Gd" else 0.0,
              "command.amp": amplitude if which == "Gu" else 0.0, "command.bias": bias})
    p = s.param_vector(v)
    x_op = plant_operating_point(s, v)
    if start == "linear":
        x0 = x_op + (Z1 * amplitude).imag          # input sin: x = Im(Z e^{jwt}); x = z at t = 0 (omega_h = 0)
    elif start == "rest":
        x0 = x_op
    else:
        raise InputError(f"sweep: start = {start!r} (linear | rest)")
    lam = plant.poles()
    w_ring = sorted({float(l.imag) for l in lam if l.imag > 1e-6})
    n_per = max(points_per_cycle, int(math.ceil(8 * max(w_ring, default=0.0) / w)))
    near = [3 * w / abs(w - wr) for wr in w_ring if abs(w - wr) > 0]
    cycles = int(min(max([cycles] + [math.ceil(c) for c in near]), max_cycles))
    n_cyc = settle_cycles + cycles
    dt = 1.0 / (f_hz * n_per)
    # one cycle per CVODES chunk: a chunk integrates past guards before they are checked
    hi = HybridIntegrator(s, dt, rtol=rtol, atol=atol, chunk=n_per)
    t0 = _time.perf_counter()
    w_r0 = x0[s.state_names.index("joint.omega_r")]
    jm = "slip+" if w_r0 > 0 else "slip-" if w_r0 < 0 else "stick"
    res = hi.run(n_per * n_cyc * dt, x0=x0, params=p, mode=mode_tuple(s, jm))
    wall = _time.perf_counter() - t0
    y = res.value("barrel.flange.w")
    sel = res.t >= settle_cycles / f_hz - 1e-12
    H, resid = _sine_fit(res.t[sel], y[sel], w, w_ring)
    H = H / amplitude
    return {"freq_hz": float(f_hz), "amplitude": float(amplitude), "H": H, "db": 20 * math.log10(abs(H)),
            "phase_deg": math.degrees(np.angle(H)), "resid_rms": resid / amplitude,
            "events": len(res.events), "wall_s": wall, "cycles": cycles, "bias": bias}


def sweep(axis_or_plant, freqs_hz, which=("Gu", "Gd"), amplitude=0.1, progress=None, **kw):
    """Sine tests at each frequency for each of `which`; returns {name: [sweep_point]}."""
    plant = axis_or_plant if isinstance(axis_or_plant, PlantModel) else open_loop_plant(axis_or_plant)
    out = {k: [] for k in which}
    for k in which:
        for f in freqs_hz:
            out[k].append(sweep_point(plant, float(f), k, amplitude, **kw))
            if progress is not None:
                progress(k, f, out[k][-1])
    return out
