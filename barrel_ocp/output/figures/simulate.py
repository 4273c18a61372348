"""Figures of a road run: stabilisation error (like thesis Figs. 52-59) and states."""
from __future__ import annotations

import numpy as np

from .base import plt

__all__ = ["stabilization", "states"]


def _err(res):
    return (res.value("barrel.flange.phi") - res.value("reference.theta_ref")) * 1e3


def stabilization(run):
    """Stabilisation error of a `SimulateResult` (with the comparison run without
    disturbance feed-forward, if it has one) and the hull pitch. Returns the Figure."""
    rep = run
    r, r0 = rep.result, rep.result_no_dff
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6.5))
    settle = rep.summary["metrics"]["settle_s"]
    for ax in (a1, a2):
        ax.plot(r.t, r.value("road.theta") * 1e3, color="0.75", lw=1, label="hull pitch (disturbance)") \
            if ax is a1 else None
        if r0 is not None:
            ax.plot(r0.t, _err(r0), lw=1, label="error without disturbance FF")
        ax.plot(r.t, _err(r), lw=1, label=f"error, disturbance FF {rep.summary['dff']}")
        ax.set_ylabel("mrad")
        ax.grid(True)
    a1.set_title(f"Stabilisation at {rep.summary['speed_kmh']:g} km/h "
                 f"(peak {rep.summary['metrics']['peak_mrad']:.3g} mrad after {settle:g} s)",
                 fontsize=10)
    a1.legend(fontsize=8, loc="upper right")
    e = _err(r)[r.t >= settle]
    lim = 1.2 * max(np.max(np.abs(e)), 1e-9)
    if r0 is not None:
        lim = max(lim, 1.2 * np.max(np.abs(_err(r0)[r0.t >= settle])))
    a2.set_ylim(-lim, lim)
    a2.set_xlim(settle, r.t[-1])
    a2.set_title("zoomed: stabilisation error", fontsize=9)
    a2.set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def states(res):
    """Angles, rates, spool, pressures, force and the joint mode of a run (a SimResult).
    Returns the Figure."""
    t = res.t
    fig, ax = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    v = lambda n: res.value(n)
    ax[0, 0].plot(t, v("barrel.flange.phi") * 1e3, label="barrel $\\theta$")
    ax[0, 0].plot(t, v("road.theta") * 1e3, label="hull $\\theta_h$")
    ax[0, 0].set_ylabel("angle [mrad]")
    ax[0, 1].plot(t, v("barrel.flange.w"), label="barrel $\\omega$")
    ax[0, 1].plot(t, v("road.omega"), label="hull $\\omega_h$")
    ax[0, 1].set_ylabel("rate [rad/s]")
    ax[1, 0].plot(t, v("valve.x3") * 1e3, label="spool $x_3$")
    ax[1, 0].plot(t, v("controller.x_d") * 1e3, lw=0.6, label="demand $x_d$")
    ax[1, 0].set_ylabel("spool [mm]")
    ax[1, 1].plot(t, v("cylinder.p_a") / 1e5, label="$p_a$")
    ax[1, 1].plot(t, v("cylinder.p_b") / 1e5, label="$p_b$")
    ax[1, 1].set_ylabel("pressure [bar]")
    ax[2, 0].plot(t, v("cylinder.F") / 1e3, label="actuator force")
    ax[2, 0].set_ylabel("force [kN]")
    names = [m[_joint(res.system)] for m in res.modes]
    order = ["stop-", "slip-", "stick", "slip+", "stop+"]
    idx = np.array([order.index(names[k]) for k in res.mode_index])
    ax[2, 1].step(t, idx, where="post")
    ax[2, 1].set_yticks(range(5), order)
    ax[2, 1].set_ylabel("joint mode")
    for a in ax.flat:
        a.grid(True)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8, loc="upper right")
    for a in ax[2]:
        a.set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def _joint(system) -> int:
    """Index of the trunnion joint in the system's mode tuples (the suspended hull's
    wheel stations are hybrid too)."""
    return [f.name for f in system.hybrid].index("joint")
