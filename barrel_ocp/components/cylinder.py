"""Double-acting hydraulic cylinder with compressible chambers (thesis Section 2.3 and
4.2).

Mass conservation in each chamber (2.5)-(2.6) with the bulk modulus of oil that carries a
small volume fraction of undissolved gas (the entrained-air mixture model of Simscape's
hydraulic chambers and the Modelica/MapleSim hydraulics libraries), a massless piston
(thesis assumption) that passes the net pressure force (2.7) to its rod, chamber volumes
with a dead length at each end (Fig. 38), and an optional internal cross-port leakage.

The fluid (pressures p gage, p_abs = P_ATM + p): a liquid of constant bulk modulus E_l
carrying, per unit volume of liquid at atmospheric pressure, a volume alpha of gas at
atmospheric pressure that is compressed polytropically (p_abs V_gas^n = const). One unit
of liquid volume at atmospheric pressure then occupies

    s(p) = exp(-p / E_l) + alpha (P_ATM / p_abs)^(1/n)                    (mixture_volume)

at pressure p, so the mixture's density is rho(p) = rho(0) s(0) / s(p), and its tangent
bulk modulus rho / (d rho / d p) = -s / s' is

    E(p) = E_l (x + alpha g) / (x + alpha g E_l / (n p_abs)),   x = exp(-p / E_l),
           g = (P_ATM / p_abs)^(1/n)                                      (bulk_modulus)

This is the formula of Simscape's hydraulic chambers, E_l (1 + alpha g) / (1 + alpha g
E_l / (n p_abs)), with the liquid's volume x in place of 1: the form that is exactly the
derivative of a density (the two differ by less than the liquid's compression |p|/E_l,
3e-4 at most). Limits: E -> E_l where the gas is compressed away (alpha g E_l / (n p_abs) << 1;
alpha = 0 is a constant modulus exactly) and E -> n p_abs, the gas's own modulus, as
p_abs -> 0, so a chamber can approach absolute zero but never reach it.

The model file gives the modulus `beta` the mixture has at a gage pressure `p_beta` (the
thesis's constant beta, read as the oil's modulus at its working pressure), and E_l
follows (`liquid_modulus`).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from ..core import HYDRAULIC, TRANSLATIONAL, Fragment
from .valve import P_ATM

POSITIVE = (1e-12, float("inf"))
NONNEG = (0.0, float("inf"))


def _is_symbolic(*xs) -> bool:
    return any(isinstance(x, (ca.SX, ca.MX, ca.DM)) for x in xs)


def _gas_ratio(p, n):
    """w = (p_abs / P_ATM)^(1/n) [-] at gage pressure p [Pa], continued as an odd function
    below absolute zero (sign(u) |u|^(1/n); for n = 1 simply u), so that the bulk modulus
    stays finite at any iterate the integrator tries. Physical states keep p_abs > 0."""
    u = (P_ATM + p) / P_ATM
    if _is_symbolic(p, n):
        return ca.sign(u) * ca.fabs(u) ** (1.0 / n)
    return np.sign(u) * np.abs(u) ** (1.0 / n)


def mixture_volume(p, E_l, alpha, n):
    """s(p) [-]: volume at gage pressure p [Pa] of the mixture that holds one unit of
    liquid volume at atmospheric pressure (liquid exp(-p/E_l) plus gas
    alpha (P_ATM/p_abs)^(1/n)); E_l [Pa] the liquid's bulk modulus, alpha [-] gas volume
    per liquid volume at atmospheric pressure, n [-] polytropic index. The mixture's
    density is rho(p) = rho(0) s(0) / s(p) (the mass ratio of gas to liquid is fixed).
    Defined for p_abs = P_ATM + p > 0. Floats, numpy or SX."""
    exp = ca.exp if _is_symbolic(p, E_l, alpha, n) else np.exp
    return exp(-p / E_l) + alpha / _gas_ratio(p, n)


def bulk_modulus(p, E_l, alpha, n):
    """E(p) [Pa], the tangent bulk modulus rho/(d rho/dp) of the liquid-gas mixture at gage
    pressure p [Pa] (module docstring): with w = (p_abs/P_ATM)^(1/n) and x = exp(-p/E_l),

        E = n p_abs E_l (x w + alpha) / (alpha E_l + n p_abs x w),

    the module's formula multiplied through by n p_abs w, so that nothing divides by
    p_abs: E = E_l exactly for alpha = 0, and E -> n p_abs as p_abs -> 0 for alpha > 0.
    E_l [Pa], alpha [-], n [-] as in `mixture_volume`. Floats, numpy arrays or casadi SX."""
    exp = ca.exp if _is_symbolic(p, E_l, alpha, n) else np.exp
    xw = exp(-p / E_l) * _gas_ratio(p, n)
    p_abs = P_ATM + p
    return n * p_abs * E_l * (xw + alpha) / (alpha * E_l + n * p_abs * xw)


def liquid_modulus(beta, p_beta, alpha, n, iterations=5):
    """The liquid's bulk modulus E_l [Pa] that gives the mixture the bulk modulus `beta`
    [Pa] at gage pressure `p_beta` [Pa]: the root of bulk_modulus(p_beta, E_l, alpha, n)
    = beta.

    With P = P_ATM + p_beta, w = (P/P_ATM)^(1/n) and x = exp(-p_beta/E_l), `bulk_modulus`
    solved for E_l reads E_l = beta n P x w / (n P (x w + alpha) - alpha beta): explicit
    but for x, whose dependence on E_l is weak (relative sensitivity about p_beta/E_l,
    2e-3 at 35 bar), so a few fixed-point steps from x = 1 solve it to rounding (five:
    about 1e-13). alpha = 0 gives E_l = beta. A root exists only for alpha below
    n P w / (beta - n P) (7 % at 35 bar): more gas makes the mixture softer than beta
    even with a rigid liquid (`check_mixture`). Floats, numpy or SX."""
    exp = ca.exp if _is_symbolic(beta, p_beta, alpha, n) else np.exp
    P, w = P_ATM + p_beta, _gas_ratio(p_beta, n)
    x = 1.0
    for _ in range(iterations):
        E_l = beta * n * P * x * w / (n * P * (x * w + alpha) - alpha * beta)
        x = exp(-p_beta / E_l)
    return E_l


def check_mixture(beta, p_beta, alpha, n) -> str:
    """'' if `liquid_modulus` has a root for these cylinder parameters (floats), else the
    reason in one line naming them. The bound is exact: as E_l -> infinity the mixture's
    modulus at p_beta rises to n P (w + alpha) / alpha."""
    P = P_ATM + p_beta
    if not P > 0:
        return f"cylinder.p_beta = {p_beta} Pa is at or below absolute zero (-{P_ATM} Pa)"
    top = n * P * _gas_ratio(p_beta, n)
    if alpha * (beta - n * P) >= top:
        return (f"cylinder.alpha = {alpha} is too much gas: the mixture is softer than "
                f"cylinder.beta = {beta:.4g} Pa at {p_beta:.4g} Pa even with a rigid liquid "
                f"(alpha must be below {top / (beta - n * P):.3g})")
    return ""


def chamber_moduli(v: dict, p_a, p_b):
    """(E_a, E_b) [Pa]: the chambers' bulk moduli at pressures p_a, p_b [Pa] for the
    cylinder parameters in `v` (full names cylinder.beta, .p_beta, .alpha, .n_poly, SI),
    as the Cylinder fragment computes them (its outputs E_a, E_b)."""
    alpha, n = v["cylinder.alpha"], v["cylinder.n_poly"]
    E_l = liquid_modulus(v["cylinder.beta"], v["cylinder.p_beta"], alpha, n)
    return bulk_modulus(p_a, E_l, alpha, n), bulk_modulus(p_b, E_l, alpha, n)


def hydraulic_stiffness(A_a, A_b, V_a, V_b, beta, beta_b=None):
    """Translational stiffness [N/m] of the oil columns with both ports blocked:
    k_hyd = beta_a A_a^2 / V_a + beta_b A_b^2 / V_b, with beta_a = `beta` and beta_b =
    `beta_b` (default: `beta`), each chamber's bulk modulus at its pressure
    (`bulk_modulus`, the cylinder's output E_a, E_b).

    It follows from (2.6) with zero flows: F' = A_a p_a' - A_b p_b' = -k_hyd y_p'. Through a
    crank of moment arm `arm` [m] the barrel sees k_rot = k_hyd arm^2 [N m/rad] (at zero
    net force; otherwise the arm's variation adds F d(arm)/d(theta_r)).
    A_a, A_b [m^2], V_a, V_b [m^3], beta, beta_b [Pa]; floats, numpy arrays or casadi SX.
    """
    beta_b = beta if beta_b is None else beta_b
    return beta * A_a * A_a / V_a + beta_b * A_b * A_b / V_b


class Cylinder(Fragment):
    """Double-acting cylinder, massless piston (thesis 2.5-2.7, Fig. 38).

    Parameters:
      A_a, A_b [m^2]        net piston areas of chambers a and b (may differ; thesis uses
                            pi (0.07^2 - 0.032^2)/4 for both)
      L_s [m]               stroke
      dd [m]                dead length at each end of the stroke (Fig. 38)
      beta [Pa]             bulk modulus (2.5) of the oil in the chambers, i.e. of the
                            liquid-gas mixture, at the gage pressure p_beta
      p_beta [Pa]           where the mixture's modulus is beta (gage)
      alpha [-]             undissolved gas per liquid volume, both at atmospheric pressure
                            (0: the thesis's constant-beta liquid at every pressure)
      n_poly [-]            polytropic index of that gas, 1 (isothermal) ... 5/3
      C_leak [m^3/(s Pa)]   internal leakage from a to b, Q_leak = C_leak (p_a - p_b)
                            (0 in the thesis: "no internal leakage")
    States: p_a, p_b [Pa] chamber pressures (gage; P_ATM = 101325 Pa is the gage zero).
    Ports:
      a, b (hydraulic): a.q, b.q are the flows INTO chambers a and b, volume flows at the
          chamber's own state (mass flow / rho(p)); connected to a `ServoValve`,
          a.q = Q_a and b.q = -Q_b (Q_b leaves chamber b)
      rod (translational): rod.s = y_p, the piston position from the closed end of
          chamber a [m], rod.v = y_p' [m/s] (both set by whatever the rod is connected
          to); rod.f = -F, i.e. the cylinder pushes the rod with F = p_a A_a - p_b A_b (2.7)
    Equations: V_a = A_a (y_p + dd), V_b = A_b (L_s - y_p + dd). Mass in chamber a is
      rho(p_a) V_a, so d(rho V_a)/dt = rho(p_a) (a.q - Q_leak) gives
      rho' V_a p_a' + rho V_a' = rho (a.q - Q_leak), i.e. with E = rho / rho' (2.6):
      p_a' = E(p_a) / V_a (a.q - A_a y_p' - Q_leak), p_b' = E(p_b) / V_b (b.q + A_b y_p' + Q_leak),
      E = `bulk_modulus` (the mixture's tangent modulus) with the liquid's modulus
      E_l = `liquid_modulus`(beta, p_beta, alpha, n_poly), so that E(p_beta) = beta
      (E = beta at every pressure for alpha = 0).
    Outputs: F [N], V_a, V_b [m^3], p_L = p_a - p_b [Pa], E_a, E_b [Pa] the chambers'
      bulk moduli, E_l [Pa] the liquid's.
    """

    def __init__(self, name="cylinder", doc=""):
        super().__init__(name, doc or self.__doc__)
        A_a = self.parameter("A_a", "m^2", doc="net piston area, chamber a", source="(2.6a)",
                             bounds=POSITIVE)
        A_b = self.parameter("A_b", "m^2", doc="net piston area, chamber b", source="(2.6b)",
                             bounds=POSITIVE)
        L_s = self.parameter("L_s", "m", doc="stroke", source="thesis 4.2", bounds=POSITIVE)
        dd = self.parameter("dd", "m", doc="dead length at each end", source="Fig. 38",
                            bounds=NONNEG)
        beta = self.parameter("beta", "Pa", doc="bulk modulus of the oil at p_beta",
                              source="(2.5)", bounds=POSITIVE)
        p_beta = self.parameter("p_beta", "Pa", doc="gage pressure at which the modulus is beta",
                                source="entrained-air mixture", bounds=(-P_ATM, float("inf")))
        alpha = self.parameter("alpha", "1", doc="undissolved gas per liquid volume at "
                               "atmospheric pressure", source="entrained-air mixture",
                               bounds=NONNEG)
        n_poly = self.parameter("n_poly", "1", doc="polytropic index of the undissolved gas",
                                source="entrained-air mixture", bounds=(1.0, 5.0 / 3.0))
        C_leak = self.parameter("C_leak", "m^3/(s Pa)", doc="internal leakage coefficient a->b",
                                source="project choice: no leakage (the thesis assumes none)",
                                bounds=NONNEG)
        # (gage; the mixture's absolute pressure approaches zero but never reaches it)
        p_a = self.state("p_a", "Pa", nominal=1e6, doc="pressure in chamber a", lower=-P_ATM)
        p_b = self.state("p_b", "Pa", nominal=1e6, doc="pressure in chamber b", lower=-P_ATM)
        a, b = self.port("a", HYDRAULIC), self.port("b", HYDRAULIC)
        rod = self.port("rod", TRANSLATIONAL)

        y_p, v_p = rod.s, rod.v
        V_a = A_a * (y_p + dd)
        V_b = A_b * (L_s - y_p + dd)
        q_leak = C_leak * (p_a - p_b)
        F = p_a * A_a - p_b * A_b
        E_l = liquid_modulus(beta, p_beta, alpha, n_poly)
        E_a, E_b = bulk_modulus(p_a, E_l, alpha, n_poly), bulk_modulus(p_b, E_l, alpha, n_poly)
        self.equation(a.p - p_a, "port a pressure")
        self.equation(b.p - p_b, "port b pressure")
        self.equation(self.der(p_a) - E_a / V_a * (a.q - A_a * v_p - q_leak),
                      "mass balance chamber a (2.6a)")
        self.equation(self.der(p_b) - E_b / V_b * (b.q + A_b * v_p + q_leak),
                      "mass balance chamber b (2.6b)")
        self.equation(rod.f + F, "piston force (2.7)")
        self.output("F", F)
        self.output("V_a", V_a)
        self.output("V_b", V_b)
        self.output("p_L", p_a - p_b)
        self.output("E_a", E_a)
        self.output("E_b", E_b)
        self.output("E_l", E_l)
