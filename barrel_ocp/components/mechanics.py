"""Rotational mechanics: rigid inertia, torque and motion sources, and the trunnion joint
with viscous and Coulomb friction and hard stops (thesis Section 2.4, spec section 5).

Rotational flanges carry angle `phi` [rad], rate `w` [rad/s] and acceleration `a`
[rad/s^2] as potentials and the torque `tau` [N m] into the component as flow.
"""
from __future__ import annotations

import math

import casadi as ca

from ..core import ROTATIONAL, Fragment

POS = (0.0, float("inf"))


class Inertia(Fragment):
    """Rigid body rotating about a fixed axis: J a = sum of flange torques.

    Parameters: J [kg m^2] (thesis J_b, 2.16). Ports: flange (rotational). No states: the
    body's motion is fixed by what it is connected to (here the trunnion joint's states).
    """

    def __init__(self, name="inertia", doc=""):
        super().__init__(name, doc or self.__doc__)
        J = self.parameter("J", "kg m^2", doc="moment of inertia", bounds=(1e-12, float("inf")))
        f = self.port("flange", ROTATIONAL)
        self.equation(J * f.a - f.tau, "Newton (2.16)")


class TorqueSource(Fragment):
    """Applies a prescribed torque T(t) [N m] to what its flange is connected to.

    `torque(frag)` builds the torque expression in `barrel_ocp.core.time` and parameters
    it declares on `frag`. Ports: flange (rotational).
    """

    def __init__(self, name, torque, doc=""):
        super().__init__(name, doc or self.__doc__)
        f = self.port("flange", ROTATIONAL)
        T = ca.SX(torque(self))
        self.equation(f.tau + T, "applied torque")
        self.output("torque", T)


class MotionSource(Fragment):
    """Prescribes the angle, rate and acceleration of its flange exactly (the hull as an
    angular-velocity source, thesis 2.23-2.28). `motion(frag)` returns a dict with SX
    expressions `theta` [rad], `omega` [rad/s], `alpha` [rad/s^2] in time and parameters
    declared on `frag`; any further entries become outputs. Ports: flange (rotational)."""

    def __init__(self, name, motion, doc=""):
        super().__init__(name, doc or self.__doc__)
        f = self.port("flange", ROTATIONAL)
        m = motion(self)
        self.equation(f.phi - m["theta"], "prescribed angle")
        self.equation(f.w - m["omega"], "prescribed rate")
        self.equation(f.a - m["alpha"], "prescribed acceleration")
        for k, v in m.items():
            self.output(k, v)


def sine_rate(amplitude="A_D", frequency="f_D"):
    """Hull rate omega_h = A sin(2 pi f t) from theta_h(0) = 0 (spec section 9)."""
    def motion(frag):
        from ..core import time as t
        A = frag.parameter(amplitude, "rad/s", doc="hull rate amplitude", bounds=POS)
        f = frag.parameter(frequency, "Hz", doc="hull rate frequency", bounds=(1e-9, float("inf")))
        w = 2 * math.pi * f
        return {"theta": A / w * (1 - ca.cos(w * t)), "omega": A * ca.sin(w * t),
                "alpha": A * w * ca.cos(w * t)}
    return motion


def sine_torque(amplitude="A_T", frequency="f_T"):
    """T = A sin(2 pi f t) (spec section 9)."""
    def torque(frag):
        from ..core import time as t
        A = frag.parameter(amplitude, "N m", doc="torque amplitude", bounds=POS)
        f = frag.parameter(frequency, "Hz", doc="torque frequency", bounds=(1e-9, float("inf")))
        return A * ca.sin(2 * math.pi * f * t)
    return torque


class TrunnionJoint(Fragment):
    """Barrel-to-hull joint with viscous and Coulomb friction and hard stops on the
    relative angle (thesis 2.16-2.20, Figs. 19-21 and 43; spec section 5).

    Parameters: b [N m s/rad] viscous friction; T_c [N m] Coulomb friction;
    theta_min, theta_max [rad] hard stops on theta_r.
    States: theta_r [rad] barrel angle relative to the hull, omega_r [rad/s].
    Ports: flange_a (hull side), flange_b (barrel side).
    Modes: stick, slip+, slip-, stop+, stop-. In the locked modes (stick, stop+-) the
    torque the joint takes from the barrel side, flange_b.tau, is the resultant torque
    T* = T - T_u - J alpha_h of (2.17); its comparison with T_c is (2.18)-(2.19):
      stick -> slip+ when T* > T_c, stick -> slip- when T* < -T_c;
      slip+- -> stick when omega_r crosses 0 (the stick mode's own check then sends a
        reversing slip on to the other slip mode at once, as in Modelica's friction);
      slip+- -> stop+- when theta_r reaches a stop: plastic impact, omega_r := 0;
      stop+ -> slip- only when T* < -T_c, stop- -> slip+ only when T* > T_c.
    """

    def __init__(self, name="joint", doc=""):
        super().__init__(name, doc or self.__doc__)
        b = self.parameter("b", "N m s/rad", doc="viscous friction", bounds=POS)
        Tc = self.parameter("T_c", "N m", doc="Coulomb friction torque", bounds=POS)
        lo = self.parameter("theta_min", "rad", doc="lower hard stop of theta_r")
        hi = self.parameter("theta_max", "rad", doc="upper hard stop of theta_r")
        th = self.state("theta_r", "rad", doc="barrel angle relative to the hull")
        w = self.state("omega_r", "rad/s", doc="barrel rate relative to the hull")
        a, bb = self.port("flange_a", ROTATIONAL), self.port("flange_b", ROTATIONAL)
        self.set_modes(("stick", "slip+", "slip-", "stop+", "stop-"), "stick")
        dw = self.der(w)
        self.equation(self.der(th) - w, "relative kinematics")
        self.equation(bb.phi - a.phi - th, "relative angle")
        self.equation(bb.w - a.w - w, "relative rate")
        self.equation(bb.a - a.a - dw, "relative acceleration")
        self.equation(a.tau + bb.tau, "massless joint")
        self.mode_equation({"stick": dw, "stop+": dw, "stop-": dw,
                            "slip+": bb.tau - (b * w + Tc), "slip-": bb.tau - (b * w - Tc)},
                           "friction (2.16)-(2.19)")
        Tstar = bb.tau
        self.guard("stick", "breakaway+", Tc - Tstar, "slip+")
        self.guard("stick", "breakaway-", Tc + Tstar, "slip-")
        self.guard("slip+", "stuck", w, "stick", {w: 0})
        self.guard("slip-", "stuck", -w, "stick", {w: 0})
        self.guard("slip+", "hit_upper", hi - th, "stop+", {w: 0, th: hi})
        self.guard("slip-", "hit_lower", th - lo, "stop-", {w: 0, th: lo})
        self.guard("stop+", "release", Tc + Tstar, "slip-")
        self.guard("stop-", "release", Tc - Tstar, "slip+")
        self.output("joint_torque", bb.tau)


class Unbalance(Fragment):
    """Unbalance torque of a barrel pivoted off its centre of mass (thesis 2.21-2.22,
    spec section 5): T_u = m_b (a_n + g cos(kappa)) l_g cos(theta), acting against
    elevation, with a_n the trunnion's vertical acceleration and kappa the hull pitch.

    Parameters: m_b [kg], l_g [m], g [m/s^2]. Ports: flange (rotational, the barrel:
    theta = flange.phi is absolute), SIGNAL 'a_n' [m/s^2] and 'kappa' [rad].
    """

    def __init__(self, name="unbalance", doc=""):
        from ..core import SIGNAL
        super().__init__(name, doc or self.__doc__)
        m = self.parameter("m_b", "kg", doc="barrel mass", bounds=POS)
        lg = self.parameter("l_g", "m", doc="pivot to centre of mass", bounds=POS)
        g = self.parameter("g", "m/s^2", doc="gravity", bounds=POS)
        f = self.port("flange", ROTATIONAL)
        a_n, kappa = self.port("a_n", SIGNAL), self.port("kappa", SIGNAL)
        Tu = m * (a_n.value + g * ca.cos(kappa.value)) * lg * ca.cos(f.phi)
        self.equation(f.tau - Tu, "unbalance torque (2.22)")
        self.output("T_u", Tu)
