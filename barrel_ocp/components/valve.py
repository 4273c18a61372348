"""Servo valve: lumped spool dynamics and a critical-centre 4-way orifice model (thesis
Sections 2.2 and 4.1).

The three stages and the valve's own LVDT position loop are lumped into one second-order
transfer function from spool demand `x_d` to third-stage spool position `x3`,
`K / (T s^2 + s + K)` (Fig. 11), i.e. `T x3'' + x3' = K (x_d - x3)`. The flows follow the
orifice equation (2.1) with the hydraulic valve gain `Kv = Cd w sqrt(2/rho)` (4.3)-(4.5).

Everything is SI: spool positions in m, pressures in Pa (gage), flows in m^3/s. (The
thesis's mm belong to the identification data only; `K` is a ratio of positions and
`T` a time, so neither changes with the length unit.)
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..core import HYDRAULIC, SIGNAL, Fragment

POSITIVE = (1e-12, float("inf"))
NONNEG = (0.0, float("inf"))
_SYMBOLIC = (ca.SX, ca.MX, ca.DM)
#: Atmospheric pressure [Pa], the zero of the gage pressures (standard atmosphere): a
#: gage pressure of -P_ATM is absolute zero.
P_ATM = 101325.0


def _symbolic(*xs) -> bool:
    return any(isinstance(x, _SYMBOLIC) for x in xs)


def _clip(x, lo, hi):
    """x limited to [lo, hi]: casadi fmin/fmax on symbols (no events), numpy otherwise."""
    if _symbolic(x, lo, hi):
        return ca.fmin(ca.fmax(x, lo), hi)
    out = np.minimum(np.maximum(x, lo), hi)
    return float(out) if np.ndim(out) == 0 else out


def _where(cond, a, b):
    """cond ? a : b, elementwise: casadi if_else on symbols, numpy otherwise."""
    if _symbolic(cond, a, b):
        return ca.if_else(cond, a, b)
    out = np.where(cond, a, b)
    return float(out) if np.ndim(out) == 0 else out


def sgnsqrt(dp, p_tr):
    """Regularised signed square root, sign(dp) sqrt(|dp|), C-infinity at dp = 0.

    Choice: Modelica.Fluid.Utilities.regRoot, `dp / (dp^2 + p_tr^2)^(1/4)`, rather than a
    piecewise cubic (regRoot2): one analytic expression, no branch, so the Jacobians the
    integrator and the identification use are smooth everywhere. Properties:
      - odd and strictly increasing (derivative `(dp^2/2 + p_tr^2) / (dp^2 + p_tr^2)^(5/4)`
        is positive), so a flow never reverses against its pressure drop;
      - laminar for |dp| << p_tr: slope `1 / sqrt(p_tr)` at 0 (finite, unlike sqrt);
      - relative error `(1 + (p_tr/dp)^2)^(-1/4) - 1`: -0.25 % at |dp| = 10 p_tr, below
        1 % for |dp| >= 4.94 p_tr, about `-(p_tr/dp)^2 / 4` beyond.
    `p_tr` [Pa] must be > 0 and should be scaled to the working pressures (an absolute
    width that is tiny against the supply pressure, the model file's 1e4 Pa against 70e5 Pa).
    Works on floats, numpy arrays and casadi SX/MX alike.
    """
    return dp / (dp * dp + p_tr * p_tr) ** 0.25


def vacuum_floor(p, width):
    """Gage pressure p [Pa] as an orifice sees it: its absolute value P_ATM + p floored at
    zero, smoothly, over `width` [Pa] (> 0; the orifice takes its laminar width p_tr).

    With z = (P_ATM + p) / width: z for z >= 1 (p unchanged), 0 for z <= -1 (absolute
    zero), and (z + 1)^3 (3 - z) / 16 between: value, slope and curvature continuous at
    both ends, strictly increasing inside, 3/16 at z = 0. So above width [Pa] absolute
    the orifice equations are exactly the unfloored ones, and a side below vacuum counts
    as at vacuum: the flow into a cavitating chamber is choked at the drop to absolute
    zero, as a vaporising liquid valve's is at the vapour pressure (Modelica.Fluid's
    ValveVaporizing: the outlet counts no lower than the saturation pressure, here
    taken as zero for oil). Being monotonic, the floor keeps every flow's direction,
    so no orifice flow can leave a chamber that is at or below a reservoir's pressure,
    and none can drain a chamber below the tank's absolute pressure (>= 0).
    Floats, numpy arrays or casadi SX."""
    z = (P_ATM + p) / width
    blend = -P_ATM + width * (z + 1.0) ** 3 * (3.0 - z) / 16.0
    return _where(z >= 1.0, p, _where(z <= -1.0, -P_ATM + 0.0 * z, blend))


def valve_gain(Cd, w, rho):
    """Hydraulic valve gain Kv = Cd w sqrt(2/rho) (4.4) [m^2/(s sqrt(Pa))]: Cd [-],
    w [m] orifice width, rho [kg/m^3]."""
    return Cd * w * (ca.sqrt(2.0 / rho) if _symbolic(Cd, w, rho) else math.sqrt(2.0 / rho))


def orifice_flows(x3, p_a, p_b, Kv, p_s, p_e, va_op, p_tr):
    """Flows of a critical-centre 4-way valve (thesis (4.1)-(4.5)).

    x3 [m] spool position (clipped to +-va_op [m] in the flow: the orifice opening limit);
    p_a, p_b [Pa] chamber pressures; p_s, p_e [Pa] supply and tank pressures;
    Kv [m^2/(s sqrt(Pa))] valve gain (4.4); p_tr [Pa] laminar width of `sgnsqrt` (no
    default: it is a model parameter, a project choice of 1e4 Pa in the model file).
    Returns (Q_a, Q_b) [m^3/s]: Q_a flows INTO chamber a, Q_b flows OUT OF chamber b:
      x3 >= 0: Q_a = Kv x3 sgnsqrt(p_s - p_a),  Q_b = Kv x3 sgnsqrt(p_b - p_e)
      x3 <  0: Q_a = Kv x3 sgnsqrt(p_a - p_e),  Q_b = Kv x3 sgnsqrt(p_s - p_b)
    Both branches vanish at x3 = 0, so the switch is continuous (its slope in x3 jumps, as
    a critical-centre valve's does). Every pressure enters through `vacuum_floor` with
    width p_tr (no change above p_tr absolute; the flow into a chamber below vacuum is
    the choked flow at vacuum). Floats in, floats out; SX in, SX out.
    """
    xo = _clip(x3, -va_op, va_op)
    pos = x3 >= 0
    p_a, p_b, p_s, p_e = (vacuum_floor(p, p_tr) for p in (p_a, p_b, p_s, p_e))
    q_a = Kv * xo * _where(pos, sgnsqrt(p_s - p_a, p_tr), sgnsqrt(p_a - p_e, p_tr))
    q_b = Kv * xo * _where(pos, sgnsqrt(p_b - p_e, p_tr), sgnsqrt(p_s - p_b, p_tr))
    return q_a, q_b


def valve_tf(K, T):
    """Spool transfer function x3/x_d = K / (T s^2 + s + K) (thesis Fig. 11) as
    (num, den) coefficient arrays in descending powers of s, as numpy.polyval and
    scipy.signal use (not normalised; the DC gain is num[-1]/den[-1] = 1)."""
    return np.array([float(K)]), np.array([float(T), 1.0, float(K)])


class ServoValve(Fragment):
    """Servo valve: lumped spool dynamics plus the 4-way orifice flows (thesis 2.2, 4.1).

    Parameters:
      K [1/s]       loop gain of the spool dynamics, T x3'' + x3' = K (x_d - x3)
                    (Fig. 11; identified 21.8, Section 4.1.1)
      T [s]         time constant of the spool dynamics (identified 0.0032 s)
      x_max [m]     demand limit: x_d is clipped to +-x_max (Appendix 3: 7.0 mm)
      va_op [m]     orifice opening limit: x3 is clipped to +-va_op in the flows (6.5 mm)
      Cd [-]        discharge coefficient (2.1), w [m] orifice width (2.1),
      rho [kg/m^3]  fluid density (2.1); Kv = Cd w sqrt(2/rho) (4.4)
      p_s, p_e [Pa] supply and tank (return) pressures, gage (4.1)-(4.2)
      p_tr [Pa]     laminar width of the regularised square root (`sgnsqrt`)
    States: x3 [m] third-stage spool position, v3 [m/s] its rate.
    Ports:
      demand (signal): spool position demand x_d [m], clipped to +-x_max here
                       (fmin/fmax, no events)
      a (hydraulic):   a.q = -Q_a (the valve delivers Q_a into chamber a)
      b (hydraulic):   b.q = +Q_b (Q_b leaves chamber b into the valve)
    Outputs: x3 [m], Q_a, Q_b [m^3/s] (as in `orifice_flows`), demand_clipped [m].
    """

    def __init__(self, name="valve", doc=""):
        super().__init__(name, doc or self.__doc__)
        K = self.parameter("K", "1/s", doc="spool loop gain", source="Fig. 11, 4.1.1",
                           bounds=POSITIVE)
        T = self.parameter("T", "s", doc="spool time constant", source="Fig. 11, 4.1.1",
                           bounds=POSITIVE)
        x_max = self.parameter("x_max", "m", doc="spool demand limit", source="Appendix 3 x_max",
                               bounds=NONNEG)
        va_op = self.parameter("va_op", "m", doc="orifice opening limit", source="Appendix 3 va_op",
                               bounds=NONNEG)
        Cd = self.parameter("Cd", "1", doc="discharge coefficient", source="(2.1)",
                            bounds=(0.0, 1.0))
        w = self.parameter("w", "m", doc="orifice width", source="(2.1)", bounds=NONNEG)
        rho = self.parameter("rho", "kg/m^3", doc="fluid density", source="(2.1)",
                             bounds=POSITIVE)
        p_s = self.parameter("p_s", "Pa", doc="supply pressure (gage)", source="(4.1)",
                             bounds=POSITIVE)
        p_e = self.parameter("p_e", "Pa", doc="tank pressure (gage)", source="(4.2)",
                             bounds=(-P_ATM, float("inf")))
        p_tr = self.parameter("p_tr", "Pa", doc="laminar width of the regularised root",
                              source="project choice: laminar region of the regularised root",
                              bounds=POSITIVE)
        x3 = self.state("x3", "m", nominal=1e-3, doc="third-stage spool position")
        v3 = self.state("v3", "m/s", nominal=0.1, doc="third-stage spool rate")
        demand = self.port("demand", SIGNAL)
        a, b = self.port("a", HYDRAULIC), self.port("b", HYDRAULIC)

        x_d = _clip(demand.value, -x_max, x_max)
        self.equation(self.der(x3) - v3, "spool kinematics")
        self.equation(T * self.der(v3) + v3 - K * (x_d - x3), "spool dynamics (Fig. 11)")
        q_a, q_b = orifice_flows(x3, a.p, b.p, valve_gain(Cd, w, rho), p_s, p_e, va_op, p_tr)
        self.equation(a.q + q_a, "orifice flow into chamber a (4.1)")
        self.equation(b.q - q_b, "orifice flow out of chamber b (4.2)")
        self.output("x3", x3)
        self.output("Q_a", q_a)
        self.output("Q_b", q_b)
        self.output("demand_clipped", x_d)
