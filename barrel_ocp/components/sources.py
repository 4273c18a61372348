"""Sources and sinks for test set-ups: a hull motion source, a spool command, signal
inputs and sinks for cut loops, the measured spool demand of the valve rig, and a fixed
pressure.

Each is a fragment like any component: it states its own equations, and connections do
the rest. `Fragment.input` variables are external inputs (for linearisation, or held per
sample from data by the integrator).
"""
from __future__ import annotations

import math

import casadi as ca

from ..core import HYDRAULIC, ROTATIONAL, SIGNAL, Fragment
from ..core import time as tsym
from ..errors import ModelError

__all__ = ["HullDrive", "SpoolCommand", "SignalInput", "SignalSink", "DemandInput",
           "FixedPressure", "quintic_hermite", "horner"]

TWO_PI = 2.0 * math.pi


# ---- sampled signals (a road, a gyro's noise) ------------------------------------------------
def quintic_hermite(h, y, yd, ydd) -> list:
    """Coefficients c0..c5 of (t - t_k)^m on each grid interval [t_k, t_k + h_k] of the
    quintic that matches the signal y and its first two time derivatives yd, ydd (numpy
    arrays on the grid points) at both ends: a C2 piecewise polynomial. Its error on an
    interval is tau^3 (tau - h)^3 y^(6) / 720, at most h^6 max|y^(6)| / 46080."""
    c0, c1, c2 = y[:-1], yd[:-1], ydd[:-1] / 2
    D = y[1:] - (c0 + (c1 + c2 * h) * h)
    Dd = yd[1:] - (c1 + 2 * c2 * h)
    Ddd = ydd[1:] - 2 * c2
    return [c0, c1, c2, (10 * D - 4 * Dd * h + Ddd * h * h / 2) / h**3,
            (-15 * D + 7 * Dd * h - Ddd * h * h) / h**4,
            (6 * D - 3 * Dd * h + Ddd * h * h / 2) / h**5]


def horner(cs, tau):
    """The polynomial sum_m cs[m] tau^m (SX or numbers)."""
    out = cs[-1]
    for c in cs[-2::-1]:
        out = out * tau + c
    return out


class HullDrive(Fragment):
    """The hull as a motion source for plant tests: prescribes the rotational flange
    (angle, rate, acceleration) and gives the unbalance its SIGNALs a_n (vertical
    trunnion acceleration) and kappa (hull pitch).

    kind 'input': inputs theta [rad], omega [rad/s], alpha [rad/s^2], a_n [m/s^2]
        (Fragment.input; for linearisation: the caller keeps them consistent).
    kind 'sine': omega_h = amp sin(2 pi freq t), theta_h = amp/w (1 - cos(w t)) (level at
        t = 0, so the unbalance starts at its static value and the slow change of
        cos(theta) excites no ringing), alpha_h = amp w cos(w t), a_n = 0; parameters
        amp [rad/s] (0 = at rest), freq [Hz].
    Ports: flange (rotational), a_n, kappa (signal).
    """

    def __init__(self, name="hull", kind="input"):
        super().__init__(name, self.__doc__)
        f = self.port("flange", ROTATIONAL)
        an_p, k_p = self.port("a_n", SIGNAL), self.port("kappa", SIGNAL)
        if kind == "input":
            th, w = self.input("theta", "rad"), self.input("omega", "rad/s")
            al, an = self.input("alpha", "rad/s^2"), self.input("a_n", "m/s^2")
        elif kind == "sine":
            A = self.parameter("amp", "rad/s", default=0.0, bounds=(0.0, float("inf")),
                               doc="hull rate amplitude", source="thesis 3.2: 0.1 rad/s")
            fr = self.parameter("freq", "Hz", default=1.0, bounds=(1e-6, float("inf")),
                                doc="hull rate frequency")
            wr = TWO_PI * fr
            th, w = A / wr * (1 - ca.cos(wr * tsym)), A * ca.sin(wr * tsym)
            al, an = A * wr * ca.cos(wr * tsym), ca.SX(0.0)
        else:
            raise ModelError(f"{name}: kind {kind!r} unknown (input | sine)")
        self.equation(f.phi - th, "hull angle")
        self.equation(f.w - w, "hull rate")
        self.equation(f.a - al, "hull acceleration")
        self.equation(an_p.value - an, "trunnion vertical acceleration")
        self.equation(k_p.value - th, "hull pitch")
        self.output("omega", w)


class SpoolCommand(Fragment):
    """Spool demand x_d = k_s u [m] from a velocity command u [rad/s] (the thesis's G_u
    input: the controller's output scale k_s).

    kind 'input': input u [rad/s]; kind 'sine': u = amp sin(2 pi freq t) + bias with
    parameters amp [rad/s], freq [Hz], bias [rad/s] (a trim, see `barrel_ocp.analysis.sweep.sweep_point`).
    Parameter k_s [m per rad/s]. Port: out (signal, x_d [m]).
    """

    def __init__(self, name="command", kind="input"):
        super().__init__(name, self.__doc__)
        out = self.port("out", SIGNAL)
        ks = self.parameter("k_s", "m per rad/s", bounds=(5e-324, float("inf")),
                            doc="spool demand per rad/s", source="controller.k_s")
        if kind == "input":
            u = self.input("u", "rad/s")
        elif kind == "sine":
            A = self.parameter("amp", "rad/s", default=0.0, bounds=(0.0, float("inf")),
                               doc="command amplitude", source="thesis 3.2: 0.1 rad/s")
            fr = self.parameter("freq", "Hz", default=1.0, bounds=(1e-6, float("inf")),
                                doc="command frequency")
            bias = self.parameter("bias", "rad/s", default=0.0, doc="command trim")
            u = A * ca.sin(TWO_PI * fr * tsym) + bias
        else:
            raise ModelError(f"{name}: kind {kind!r} unknown (input | sine)")
        self.equation(out.value - ks * u, "spool demand")
        self.output("u", u)


class SignalInput(Fragment):
    """An input signal on a SIGNAL port 'out' (value = input 'u')."""

    def __init__(self, name):
        super().__init__(name, self.__doc__)
        out = self.port("out", SIGNAL)
        self.equation(out.value - self.input("u"), "injected signal")


class SignalSink(Fragment):
    """Reads a SIGNAL on port 'in' and does nothing with it (a cut loop's far end)."""

    def __init__(self, name):
        super().__init__(name, self.__doc__)
        self.port("in", SIGNAL)


class DemandInput(Fragment):
    """The measured spool position demand as an external input, in mm (the unit of the
    identification data), delivered on a SIGNAL port in m.

    Inputs: x_d_mm [mm] (sampled, held per sample by the integrator). Ports: out (signal,
    value = 1e-3 x_d_mm [m])."""

    def __init__(self, name="demand", doc=""):
        super().__init__(name, doc or self.__doc__)
        x_d_mm = self.input("x_d_mm", "mm", doc="measured spool position demand")
        out = self.port("out", SIGNAL)
        self.equation(out.value - 1e-3 * x_d_mm, "demand mm -> m")


class FixedPressure(Fragment):
    """A hydraulic port held at a fixed pressure p [Pa]; it takes whatever flow it is
    given. Parameters: p [Pa] (gage). Ports: port (hydraulic)."""

    def __init__(self, name, p_default=35e5, doc=""):
        super().__init__(name, doc or self.__doc__)
        p = self.parameter("p", "Pa", default=p_default, doc="fixed port pressure (gage)",
                           source="valve rig: half the supply pressure (no load)")
        port = self.port("port", HYDRAULIC)
        self.equation(port.p - p, "fixed pressure")
