"""Figures of merit: stabilisation error (thesis 4.5) and step-response metrics."""
from __future__ import annotations

import math

import numpy as np

from ..config.thesis import STABILISER_CLASSES_MIL

__all__ = ["MIL", "stabilization", "stabiliser_class", "step_response", "rate_spectrum"]

MIL = 2 * math.pi / 6400          # 1 mil [rad]


def stabilization(t, error_rad, settle_s=2.0) -> dict:
    """Peak and RMS of the stabilisation error after `settle_s` (time-weighted RMS on
    the uniform grid), in mrad and mil."""
    t, e = np.asarray(t), np.asarray(error_rad)
    sel = t >= t[0] + settle_s - 1e-12
    if sel.sum() < 2:
        raise ValueError(f"settling time {settle_s} s leaves no samples to measure")
    e = e[sel]
    peak, rms = float(np.max(np.abs(e))), float(np.sqrt(np.mean(e**2)))
    return {"peak_mrad": peak * 1e3, "rms_mrad": rms * 1e3, "peak_mil": peak / MIL,
            "rms_mil": rms / MIL, "settle_s": float(settle_s)}


def rate_spectrum(t, rate, settle_s=2.0, split_hz=3.0) -> dict:
    """Where the power of a rate signal (the hull's pitch rate) lies: its power spectral
    density after `settle_s` by Welch's method (scipy.signal.welch, 2 s Hann segments,
    mean removed), the fraction of the power below `split_hz` and the median frequency
    (half the power below it)."""
    import scipy.signal
    t, w = np.asarray(t), np.asarray(rate)
    sel = t >= t[0] + settle_s - 1e-12
    w = w[sel]
    fs = 1.0 / float(np.median(np.diff(t)))
    f, pxx = scipy.signal.welch(w, fs, nperseg=min(len(w), int(round(2 * fs))))
    cum = np.cumsum(pxx)
    total = float(cum[-1])
    if not total > 0:
        return {"fraction_below": 0.0, "split_hz": split_hz, "median_hz": 0.0, "f_hz": f,
                "psd": pxx}
    below = float(np.sum(pxx[f < split_hz]) / total)
    median = float(f[np.searchsorted(cum, 0.5 * total)])
    return {"fraction_below": below, "split_hz": float(split_hz), "median_hz": median,
            "f_hz": f, "psd": pxx}


def stabiliser_class(peak_mil: float) -> str:
    """The best class of thesis 4.5 whose accuracy the error meets, or 'none'."""
    best = "none"
    for name, limit in STABILISER_CLASSES_MIL.items():
        if peak_mil <= limit:
            best = name
    return best


def step_response(t, y, target, t_step=0.0, band=0.02) -> dict:
    """Overshoot [%], 10-90 % rise time [s] and settling time into +-band [s] of a step
    from y(t_step) to `target`."""
    t, y = np.asarray(t), np.asarray(y)
    sel = t >= t_step
    t, y = t[sel] - t_step, y[sel]
    y0 = y[0]
    h = target - y0
    if h == 0:
        raise ValueError("step of zero height")
    z = (y - y0) / h
    over = max(0.0, float(z.max() - 1.0) * 100.0)

    def first(level):
        idx = np.nonzero(z >= level)[0]
        if not len(idx):
            return math.nan
        i = idx[0]
        if i == 0:
            return float(t[0])
        return float(t[i - 1] + (level - z[i - 1]) / (z[i] - z[i - 1]) * (t[i] - t[i - 1]))

    rise = first(0.9) - first(0.1)
    outside = np.nonzero(np.abs(z - 1.0) > band)[0]
    settle = float(t[outside[-1] + 1]) if len(outside) and outside[-1] + 1 < len(t) else \
        (0.0 if not len(outside) else math.nan)
    return {"overshoot_pct": over, "rise_s": rise, "settling_s": settle}
