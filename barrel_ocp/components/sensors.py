"""Sensors: rate gyroscopes, the barrel angle sensor and the load-pressure transducer
(thesis Sections 2.2.2, 3.1 and 5.1).

Sensors take no load: a gyro or angle sensor puts no torque on the flange it is attached
to (flange.tau = 0), a pressure transducer draws no flow (q = 0). Their readings leave on
SIGNAL ports ('value'); a sensor's output port value is defined by the sensor's equation.

Initial states: `gyro_initial_state` gives the gyro states for a start without a
transient (see there).
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..core import HYDRAULIC, ROTATIONAL, SIGNAL, Fragment
from .sources import horner, quintic_hermite

POS = (0.0, float("inf"))
STRICT_POS = (5e-324, float("inf"))   # > 0: the smallest positive double is allowed


#: The RK4 step a run with gyro noise takes at most (`ElevationAxis`): omega_max h <= 0.5 on
#: the noise's top line, where RK4's relative error per step on a harmonic, about
#: (omega h)^5 / 120, is 2.6e-4, the order of the fast path's tolerance (rtol 1e-4). The
#: axis at 40 km/h (6 s, 300 Hz noise): 0.25 ms steps take 71 intervals of 6000 to the
#: half steps and 141 to the 16x steps, 0.5 ms steps 2414 and 553 (and 17 to CVODES),
#: and take 3.2 times as long.
NOISE_OMEGA_H = 0.5


class GyroNoise:
    """A seeded realisation of a rate gyro's noise n(t) [rad/s] per unit of its two
    coefficients (IEEE Std 952 noise terms of a rate sensor):

      angle random walk N [rad/sqrt(s)]: white rate noise, one-sided PSD 2 N^2 (the
        standard's two-sided N^2), so the integrated angle spreads as N sqrt(t);
      bias instability B [rad/s]: flicker rate noise, one-sided PSD (B^2 / pi) / f (the
        standard's two-sided (B^2 / 2 pi) / f), whose Allan deviation floor is
        sqrt(2 ln 2 / pi) B = 0.664 B.

    Both by harmonic superposition (as the ISO 8608 road): `n_harmonics` lines in bins
    with geometrically spaced edges over [f_min, f_max] Hz, each at its bin's geometric
    centre with amplitude sqrt(2 S(f_i) df_i) and a phase uniform on [0, 2 pi), drawn
    from numpy.random.default_rng(seed) (white and flicker with their own phases).
    f_max (default 300 Hz) lies beyond the gyro's 30 Hz bandwidth, which filters what
    is above; below f_min (default 0.01 Hz, a 100 s period) the flicker is left out.
    `expr(t, N, B)` is n(t) as a casadi expression (N, B may be parameters)."""

    def __init__(self, seed, f_min=0.01, f_max=300.0, n_harmonics=400):
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            from ..errors import InputError
            raise InputError(f"gyro noise: seed = {seed!r} must be an integer >= 0")
        self.seed = int(seed)
        edges = np.geomspace(f_min, f_max, n_harmonics + 1)
        self.f = np.sqrt(edges[:-1] * edges[1:])
        df = np.diff(edges)
        rng = np.random.default_rng(self.seed)
        self.phase_w = rng.uniform(0, 2 * math.pi, n_harmonics)
        self.phase_b = rng.uniform(0, 2 * math.pi, n_harmonics)
        self.amp_w = np.sqrt(2 * 2.0 * df)                        # per N: S = 2 N^2
        self.amp_b = np.sqrt(2 * df / (math.pi * self.f))         # per B: S = B^2/(pi f)

    def expr(self, t, arw, bias):
        w = 2 * math.pi * ca.DM(self.f) * t
        white = ca.dot(ca.DM(self.amp_w), ca.sin(w + ca.DM(self.phase_w)))
        flick = ca.dot(ca.DM(self.amp_b), ca.sin(w + ca.DM(self.phase_b)))
        return arw * white + bias * flick

    def evaluate(self, t, arw, bias) -> np.ndarray:
        """n(t) [rad/s] on a numpy array of times (for tests and plots)."""
        w = 2 * math.pi * np.outer(np.asarray(t, float), self.f)
        return (arw * np.sin(w + self.phase_w) @ self.amp_w
                + bias * np.sin(w + self.phase_b) @ self.amp_b)

    def rk4_step(self) -> float:
        """The largest RK4 step [s] for this noise: NOISE_OMEGA_H / omega_max."""
        return NOISE_OMEGA_H / (2 * math.pi * float(self.f.max()))

    def derivatives(self, t) -> np.ndarray:
        """(len(t), 2, 3): the white and the flicker part per unit coefficient and their
        first two time derivatives at the times t [s]."""
        t = np.asarray(t, float)
        om = 2 * math.pi * self.f
        # sin(w t + ph) = sin(w t) cos(ph) + cos(w t) sin(ph): one sine and cosine table
        # for both parts, then one product ([sin cos] (n, 2 nh) by (2 nh, 6))
        cols = []
        for ph, amp in ((self.phase_w, self.amp_w), (self.phase_b, self.amp_b)):
            a, b = amp * np.cos(ph), amp * np.sin(ph)
            cols += [np.concatenate([a, b]), np.concatenate([-b * om, a * om]),
                     np.concatenate([-a * om**2, -b * om**2])]
        W = np.column_stack(cols)
        out = np.empty((len(t), 6))
        for k in range(0, len(t), 4096):            # (4096 x n_harmonics at a time)
            arg = np.outer(t[k: k + 4096], om)
            out[k: k + 4096] = np.hstack([np.sin(arg), np.cos(arg)]) @ W
        return out.reshape(len(t), 2, 3)

    def hermite_error_bound(self, h) -> np.ndarray:
        """Bounds on the sampled parts' error (`SampledNoise`) on intervals of h [s]: the
        quintic Hermite's h^6 max|n^(6)| / 46080, per unit coefficient (white, flicker)."""
        om6 = (2 * math.pi * self.f) ** 6
        return np.array([self.amp_w @ om6, self.amp_b @ om6]) * h**6 / 46080.0


class SampledNoise:
    """A GyroNoise given to the model as sampled signals instead of its harmonic sum (as
    `road.SampledRoad` does for a road): on each grid interval its white and flicker
    parts are quintics in time matching them and their first two derivatives at both
    ends, with coefficients as smooth inputs of the gyro (`noise_t_ref`, `white_c0..c5`,
    `flicker_c0..c5`), computed before a run (`samples`). A right-hand side then costs
    two polynomials per gyro instead of 800 sines. The error (`GyroNoise.
    hermite_error_bound`) is largest for the top lines (300 Hz against a 1 ms grid:
    about 1e-3 of their size), which the gyro's 30 Hz low pass then divides by about
    100."""

    def __init__(self, noise: GyroNoise, frag: Fragment):
        from ..core import time as t
        self.noise = noise
        self.t_ref = frag.input("noise_t_ref", "s", smooth=True,
                                doc="start of the noise samples' interval")
        self.cw = [frag.input(f"white_c{m}", f"1/s^{m + 0.5:g}", smooth=True,
                              doc=f"white noise per unit arw: coefficient of (t - t_ref)^{m}")
                   for m in range(6)]
        self.cb = [frag.input(f"flicker_c{m}", f"1/s^{m}", smooth=True,
                              doc=f"flicker noise per unit bias: coefficient of (t - t_ref)^{m}")
                   for m in range(6)]
        tau = t - self.t_ref
        self.white, self.flicker = horner(self.cw, tau), horner(self.cb, tau)

    def symbols(self) -> list:
        """The input symbols, in the order of `samples`' columns."""
        return [self.t_ref, *self.cw, *self.cb]

    def samples(self, tg) -> tuple[np.ndarray, np.ndarray]:
        """((len(tg), 13) input samples in `symbols` order: row k the quintics of [tg[k],
        tg[k+1]], the last row repeating the last interval's), error bounds per unit
        coefficient (white, flicker) for the grid's longest interval."""
        tg = np.asarray(tg, float)
        h = np.diff(tg)
        d = self.noise.derivatives(tg)
        cols = [tg[:-1]]
        for i in range(2):
            cols += quintic_hermite(h, d[:, i, 0], d[:, i, 1], d[:, i, 2])
        U = np.column_stack(cols)
        return np.vstack([U, U[-1:]]), self.noise.hermite_error_bound(float(h.max()))


class Gyro(Fragment):
    """Rate gyroscope measuring the absolute rate `w` of the flange it is attached to,
    through the second-order low pass (thesis Section 3.1, Appendix 3)

        G(s) = wn^2 / (s^2 + 2 zeta wn s + wn^2),   y'' + 2 zeta wn y' + wn^2 y = wn^2 (w + n(t)).

    n(t) is the gyro's noise, off (0) unless `noise` (a GyroNoise) is given: its angle
    random walk `arw` [rad/sqrt(s)] and bias instability `bias_instability` [rad/s]
    are parameters (declared either way, so that one model file serves both).

    Parameters: wn [rad/s] natural frequency (thesis 2 pi 30 rad/s); zeta [-] damping ratio
    (thesis 0.707; Section 3.1 text says 0.7, Appendix 3 has 0.707).
    States: y [rad/s] the measured rate; ydot [rad/s^2] its derivative.
    Ports: flange (rotational; tau = 0, the gyro carries no load; it reads the flange's
    absolute rate potential w), out (signal, value = y [rad/s]).
    Outputs: rate (= y).
    """

    def __init__(self, name="gyro", doc="", noise=None, sampled=False):
        from ..core import time as t
        super().__init__(name, doc or self.__doc__)
        wn = self.parameter("wn", "rad/s", doc="gyro natural frequency", bounds=STRICT_POS,
                            source="thesis 3.1, App. 3: wn = 30*2*pi")
        z = self.parameter("zeta", "", doc="gyro damping ratio", bounds=POS,
                           source="thesis App. 3: z = 0.707")
        arw = self.parameter("arw", "rad/sqrt(s)", default=0.0, bounds=POS,
                             doc="angle random walk (used with noise on)")
        bias = self.parameter("bias_instability", "rad/s", default=0.0, bounds=POS,
                              doc="bias instability (used with noise on)")
        #: the noise as sampled signals (`SampledNoise`), with `sampled`; else None
        self.sampled_noise = SampledNoise(noise, self) if noise is not None and sampled else None
        if self.sampled_noise is not None:
            n = arw * self.sampled_noise.white + bias * self.sampled_noise.flicker
        else:
            n = noise.expr(t, arw, bias) if noise is not None else 0.0
        y = self.state("y", "rad/s", doc="measured rate")
        yd = self.state("ydot", "rad/s^2", doc="derivative of the measured rate")
        f = self.port("flange", ROTATIONAL)
        out = self.port("out", SIGNAL)
        self.equation(f.tau, "no load")
        self.equation(self.der(y) - yd, "gyro kinematics")
        self.equation(self.der(yd) - (wn**2 * (f.w + n - y) - 2 * z * wn * yd), "gyro dynamics")
        self.equation(out.value - y, "gyro reading")
        self.output("rate", y)


def gyro_initial_state(rate0, accel0, wn, zeta, prefix: str = "") -> dict:
    """Gyro states at t = 0 that start it without a transient.

    For an input of rate `rate0` [rad/s] changing at `accel0` [rad/s^2] this is the gyro's
    steady state on the ramp w(t) = rate0 + accel0 t: the measured rate lags by the
    ramp error 2 zeta accel0 / wn, so

        y(0) = rate0 - 2 zeta accel0 / wn,   ydot(0) = accel0,

    and then der(ydot) = 0 and der(y) = der(w) exactly. With accel0 = 0 it is the static
    steady state y = rate0, ydot = 0 (all derivatives zero). Pure arithmetic: works on
    floats and on casadi SX/MX (to differentiate the initial state). Keys are the state
    names 'y', 'ydot', prefixed by `prefix + '.'` when `prefix` is given (e.g. the gyro's
    path 'gyro_b' gives 'gyro_b.y').
    """
    out = {"y": rate0 - 2 * zeta * accel0 / wn, "ydot": accel0}
    return {f"{prefix}.{k}" if prefix else k: v for k, v in out.items()}


class AngleSensor(Fragment):
    """Barrel angle sensor (inclinometer/encoder) measuring the absolute angle `phi` of the
    flange it is attached to (thesis Section 3.1).

    Ideal by default. Parameter: q [rad] quantisation step, q = 0 switches quantisation off
    (the model file's default in continuous simulation). With q > 0
    the reading is q * round(phi / q) (round half up), built from casadi floor/if_else and
    NO events: the reading is then a staircase, the right-hand side jumps at every
    quantum without the integrator knowing (CVODES gets through by rejected steps, so
    runs get slower), and sensitivities see a zero derivative of the reading
    (no saltation at the jumps). Use q > 0 for a look at quantisation in simulation only,
    never for gradient-based identification or tuning.
    Ports: flange (rotational; tau = 0, no load), out (signal, value = reading [rad]).
    Outputs: angle (the reading).
    """

    def __init__(self, name="angle_sensor", doc=""):
        super().__init__(name, doc or self.__doc__)
        q = self.parameter("q", "rad", doc="quantisation step (0 = off)", bounds=POS,
                           source="project choice: optional quantisation, off by default")
        f = self.port("flange", ROTATIONAL)
        out = self.port("out", SIGNAL)
        q_safe = ca.if_else(q > 0, q, 1.0)
        reading = ca.if_else(q > 0, q * ca.floor(f.phi / q_safe + 0.5), f.phi)
        self.equation(f.tau, "no load")
        self.equation(out.value - reading, "angle reading")
        self.output("angle", reading)


class LoadPressure(Fragment):
    """Load-pressure transducer: p_L = p_a - p_b [Pa] (thesis 2.2.2, Fig. 34).

    No parameters and no states: the transducer is ideal (its gain lives in the controller's
    k_pf). Ports: a, b (hydraulic, zero flow: the transducer draws no oil), out (signal,
    value = p_a - p_b [Pa]). Outputs: p_L.
    """

    def __init__(self, name="load_pressure", doc=""):
        super().__init__(name, doc or self.__doc__)
        a, b = self.port("a", HYDRAULIC), self.port("b", HYDRAULIC)
        out = self.port("out", SIGNAL)
        self.equation(a.q, "no flow at a")
        self.equation(b.q, "no flow at b")
        self.equation(out.value - (a.p - b.p), "load pressure")
        self.output("p_L", a.p - b.p)
