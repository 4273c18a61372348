"""The suspended hull: a pitch-plane model of a tracked vehicle on torsion-bar suspension
(docs/model.md, "The suspended hull").

    road(s) ─ wheel 1 ─┐      ┌─ wheel N ─ road(s - (x_1 - x_N))
                       │ ...  │
                  hull body: bounce z, pitch theta (mass m, pitch inertia I_y)
                       │
                  trunnion point (x_T, h_T): pitch, pitch rate, a_n -> the elevation axis

The hull body owns four states (bounce z [m], its rate, pitch theta [rad], its rate) and
one translational port per road-wheel station, each fixed to the body at x_i [m] ahead of
the centre of mass. A station is the torsion bar (and, where the vehicle has one, the
damper) of the left and right road wheels at x_i, lumped into one vertical spring and
damper between the body and the road under the wheel; the wheels are massless and keep
contact with the road unless the arm reaches its rebound stop. Station i sees the road
at s_i = v t + (x_i - x_N): the same profile as the front wheel, delayed by
(x_1 - x_i) / v, and at t = 0 the rear wheel is at s = 0 (as the rigid hull's rear end).

Wheel travel is limited by end stops, handled by events like the trunnion joint's:
  contact -> bump when the compression c reaches the jounce stop c_bump: from there a
    stiff bump stop k_stop (c - c_bump) acts in parallel with the torsion bar;
  bump -> contact when c falls back below c_bump;
  contact -> droop when c falls to c_droop: the arm rests on its rebound stop (the
    torsion bar's preload k c_droop is taken by the stop) and the wheel leaves the road,
    so the station carries no load;
  droop -> contact when the road comes back up to the wheel (c rises to c_droop).

The body takes no load back from the barrel: the barrel's reaction torque (a few kN m
on a hull of pitch inertia 3e5 kg m^2) would change the hull's pitch acceleration by
about 1e-2 rad/s^2 at most, and the coupling is left out (one-way, as the road source).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..core import ROTATIONAL, SIGNAL, TRANSLATIONAL, Fragment
from ..core import time as _t
from ..errors import InputError

POS = (0.0, float("inf"))
STRICT = (1e-12, float("inf"))
MODES = ("contact", "bump", "droop")

#: The [suspension] table of a model file: key -> (SI unit, {file unit: factor}).
_UNITS = {"m": {"m": 1.0, "mm": 1e-3}, "kg": {"kg": 1.0, "t": 1e3},
          "kg m^2": {"kg m^2": 1.0}, "N/m": {"N/m": 1.0, "kN/m": 1e3},
          "N s/m": {"N s/m": 1.0, "kN s/m": 1e3}, "": {"": 1.0}}
KEYS = {"sprung_mass": "kg", "pitch_inertia": "kg m^2", "stations": "", "spacing": "m",
        "sides": "", "wheel_rate": "N/m", "damper_rate": "N s/m", "damped": "",
        "jounce_travel": "m", "rebound_travel": "m", "stop_rate": "N/m",
        "trunnion_x": "m", "trunnion_h": "m"}


@dataclass(frozen=True)
class SuspensionSpec:
    """A pitch-plane tracked-vehicle suspension, SI. Stations are numbered from the
    front (1) to the rear (N); `damped` lists the stations with dampers (1-based).

    sprung_mass [kg], pitch_inertia [kg m^2] about the centre of mass, stations N,
    spacing [m] between stations (the centre of mass midway between the first and the
    last), sides (2: left and right wheels lumped in each station), wheel_rate [N/m] of
    one road wheel's torsion bar at the wheel, damper_rate [N s/m] of one damper at the
    wheel, jounce_travel / rebound_travel [m] up / down from the static position,
    stop_rate [N/m] of one wheel's bump stop, trunnion_x / trunnion_h [m] the trunnion
    ahead of / above the centre of mass, g [m/s^2]."""

    sprung_mass: float
    pitch_inertia: float
    stations: int
    spacing: float
    sides: int
    wheel_rate: float
    damper_rate: float
    damped: tuple
    jounce_travel: float
    rebound_travel: float
    stop_rate: float
    trunnion_x: float
    trunnion_h: float
    g: float = 9.81

    def positions(self) -> np.ndarray:
        """x_i [m] of the stations ahead of the centre of mass, front first."""
        n = self.stations
        return ((n - 1) / 2.0 - np.arange(n)) * self.spacing

    def station_rate(self) -> float:
        return self.sides * self.wheel_rate

    def static_compression(self) -> float:
        """c_s [m]: each station's torsion-bar compression under the hull at rest on a
        flat road (equal loads: the centre of mass midway between the end stations)."""
        return self.sprung_mass * self.g / (self.stations * self.station_rate())

    def damping(self) -> np.ndarray:
        """Station damper rates [N s/m] (both sides), front first."""
        return np.array([self.sides * self.damper_rate if i + 1 in self.damped else 0.0
                         for i in range(self.stations)])

    def values(self, prefix="road") -> dict:
        """{full parameter name: SI value} of the fragments `suspended_hull` builds."""
        cs = self.static_compression()
        v = {f"{prefix}.body.m": self.sprung_mass, f"{prefix}.body.I_y": self.pitch_inertia,
             f"{prefix}.body.g": self.g, f"{prefix}.body.x_T": self.trunnion_x,
             f"{prefix}.body.h_T": self.trunnion_h}
        for i, (x, d) in enumerate(zip(self.positions(), self.damping()), start=1):
            w = f"{prefix}.wheel{i}"
            v.update({f"{prefix}.body.x{i}": float(x), f"{w}.k": self.station_rate(),
                      f"{w}.k_stop": self.sides * self.stop_rate,
                      f"{w}.c_bump": cs + self.jounce_travel,
                      f"{w}.c_droop": cs - self.rebound_travel})
            if i in self.damped:
                v[f"{w}.d"] = float(d)
        return v

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in KEYS}
        d["damped"] = list(self.damped)
        d["positions_m"] = self.positions().tolist()
        d["static_compression_m"] = self.static_compression()
        return d


def read_suspension(mf, g=9.81) -> SuspensionSpec:
    """The model file's [suspension] table as a SuspensionSpec: every key
    { value, unit, source }, units converted to SI, values checked."""
    t = mf.data.get("suspension")
    where = f"{mf.path}: [suspension]"
    if not isinstance(t, dict):
        raise InputError(f"{where} table missing: the suspended hull needs it "
                         f"(keys: {', '.join(KEYS)})")
    out = {}
    for k, v in t.items():
        if k not in KEYS:
            from ..config.model_file import nearest
            raise InputError(f"{where}: unknown key {k!r}{nearest(k, list(KEYS))}")
        if not isinstance(v, dict) or "value" not in v:
            raise InputError(f"{where}: {k} must be {{ value = ..., unit = \"...\", source = \"...\" }}")
        unit, si = v.get("unit", ""), KEYS[k]
        if unit not in _UNITS[si]:
            raise InputError(f"{where}: {k} unit {unit!r}; allowed: "
                             f"{', '.join(repr(u) for u in _UNITS[si])}")
        x = v["value"]
        if k == "damped":
            if not isinstance(x, list) or not all(isinstance(i, int) and not isinstance(i, bool)
                                                  for i in x):
                raise InputError(f"{where}: damped = {x!r} must be a list of station numbers")
            out[k] = tuple(sorted(set(x)))
            continue
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise InputError(f"{where}: {k} = {x!r} is not a finite number")
        out[k] = float(x) * _UNITS[si][unit]
    missing = [k for k in KEYS if k not in out]
    if missing:
        raise InputError(f"{where}: no value for {', '.join(missing)}")
    for k in ("stations", "sides"):
        if out[k] != int(out[k]) or out[k] < 1 or out[k] > 20:
            raise InputError(f"{where}: {k} = {out[k]:g} must be a whole number in [1, 20]")
        out[k] = int(out[k])
    if out["stations"] < 2:
        raise InputError(f"{where}: stations = {out['stations']} must be >= 2 (pitch needs two)")
    for k in ("sprung_mass", "pitch_inertia", "spacing", "wheel_rate", "jounce_travel",
              "rebound_travel", "stop_rate"):
        if not out[k] > 0:
            raise InputError(f"{where}: {k} = {out[k]:g} must be > 0")
    if out["damper_rate"] < 0:
        raise InputError(f"{where}: damper_rate = {out['damper_rate']:g} must be >= 0")
    bad = [i for i in out["damped"] if not 1 <= i <= out["stations"]]
    if bad:
        raise InputError(f"{where}: damped station {bad[0]} is outside [1, {out['stations']}]")
    spec = SuspensionSpec(**out, g=g)
    if spec.static_compression() <= spec.rebound_travel:
        raise InputError(f"{where}: rebound_travel = {spec.rebound_travel:g} m must be below the "
                         f"static compression {spec.static_compression():.4g} m (weight over the "
                         "total rate): the torsion bars are preloaded at full droop")
    return spec


class HullBody(Fragment):
    """The hull as a rigid body in the pitch plane: bounce z [m] of the centre of mass
    (from where all torsion bars are unloaded; up positive) and pitch theta [rad] (nose
    up positive).

        m z'' = -m g + sum_i f_i,     I_y theta'' = sum_i x_i cos(theta) f_i

    with f_i the vertical force of station i on the body at its port st<i>, fixed to the
    body at x_i ahead of the centre of mass: s_i = z + x_i sin(theta), its rate and
    acceleration by the rigid-body kinematics.
    Parameters: m [kg], I_y [kg m^2], g [m/s^2], x1..xN [m], x_T, h_T [m] (the trunnion).
    States: z, w_z [m/s], theta, q [rad/s]. Ports: st1..stN (translational).
    Outputs: a_n [m/s^2] the trunnion's vertical acceleration, y_T [m] its height."""

    def __init__(self, name="body", stations=7, doc=""):
        super().__init__(name, doc or self.__doc__)
        m = self.parameter("m", "kg", doc="sprung mass", bounds=STRICT)
        I = self.parameter("I_y", "kg m^2", doc="pitch inertia", bounds=STRICT)
        g = self.parameter("g", "m/s^2", doc="gravity", bounds=POS)
        xT = self.parameter("x_T", "m", doc="trunnion ahead of the centre of mass")
        hT = self.parameter("h_T", "m", doc="trunnion above the centre of mass")
        z = self.state("z", "m", doc="bounce of the centre of mass")
        w = self.state("w_z", "m/s", doc="bounce rate")
        th = self.state("theta", "rad", doc="hull pitch, nose up")
        q = self.state("q", "rad/s", doc="hull pitch rate")
        dw, dq = self.der(w), self.der(q)
        self.equation(self.der(z) - w, "bounce kinematics")
        self.equation(self.der(th) - q, "pitch kinematics")
        c, s = ca.cos(th), ca.sin(th)
        force, moment = 0, 0
        self.x = []
        for i in range(1, stations + 1):
            x = self.parameter(f"x{i}", "m", doc=f"station {i} ahead of the centre of mass")
            self.x.append(x)
            p = self.port(f"st{i}", TRANSLATIONAL)
            self.equation(p.s - (z + x * s), f"station {i} height")
            self.equation(p.v - (w + x * c * q), f"station {i} rate")
            self.equation(p.a - (dw + x * (c * dq - s * q**2)), f"station {i} acceleration")
            force += p.f
            moment += x * c * p.f
        self.equation(m * dw - (force - m * g), "bounce: Newton")
        self.equation(I * dq - moment, "pitch: Euler")
        # Trunnion height y_T = z + x_T sin(theta) + h_T cos(theta), differentiated twice.
        self.output("y_T", z + xT * s + hT * c)
        self.output("a_n", dw + xT * (c * dq - s * q**2) - hT * (s * dq + c * q**2))


class Station(Fragment):
    """One road-wheel station: the torsion bars (and dampers, if `damped`) of its wheels
    as a vertical spring between the body (port 'hull') and the road under the wheel,
    with jounce and rebound stops (modes contact, bump, droop; see the module).

    Compression c = y_road(s_i) - hull.s (m; the bars unloaded at c = 0), rate c'.
      contact: F = k c + d c';  bump: F + k_stop (c - c_bump);  droop: F = 0.
    Parameters: k [N/m], d [N s/m] (damped stations only), k_stop [N/m], c_bump, c_droop
    [m]. `road_height(t)`: the road height under this wheel as an SX expression in t.
    Ports: hull (translational; hull.f = -F, the load on the body is F up).
    Outputs: c [m], F [N]."""

    def __init__(self, name, road_height, damped=False, doc=""):
        super().__init__(name, doc or self.__doc__)
        k = self.parameter("k", "N/m", doc="torsion-bar rate at the wheels", bounds=STRICT)
        d = self.parameter("d", "N s/m", doc="damper rate at the wheels", bounds=POS) \
            if damped else 0.0
        ks = self.parameter("k_stop", "N/m", doc="bump-stop rate", bounds=POS)
        cb = self.parameter("c_bump", "m", doc="compression at the jounce stop")
        cd = self.parameter("c_droop", "m", doc="compression at full droop (rebound stop)")
        p = self.port("hull", TRANSLATIONAL)
        r = ca.SX(road_height)
        c = r - p.s
        cdot = ca.jacobian(r, _t) - p.v
        self.set_modes(MODES, "contact")
        F = k * c + d * cdot
        self.mode_equation({"contact": p.f + F, "bump": p.f + F + ks * (c - cb),
                            "droop": p.f}, "station force")
        self.guard("contact", "jounce_stop", cb - c, "bump")
        self.guard("bump", "off_stop", c - cb, "contact")
        self.guard("contact", "full_droop", c - cd, "droop")
        self.guard("droop", "touch_down", cd - c, "contact")
        self.output("c", c)


def suspended_hull(name, profile, spec: SuspensionSpec, make_sine, road_on=None,
                   sampled=False):
    """The suspended hull as the axis's road fragment `name`: parameters speed, amplitude,
    wavelength (as `road_source`), children body and wheel1..wheelN, and the hull port:
    the ROTATIONAL flange with the body's pitch, rate and acceleration, SIGNAL ports a_n
    (the trunnion's vertical acceleration) and kappa (the pitch). `make_sine(le, lam)`
    builds the sine road when `profile` is None; `road_on(profile, frag, sampled)` puts a
    profile on the fragment (`road.on_fragment`; None: on its parameters alone). Outputs
    theta, omega, alpha, a_n, height (of the trunnion) and z (bounce). `sampled`: an
    ISO 8608 road as sampled signals (`road.SampledRoad`, the fragment's attribute
    `sampled_road`)."""
    top = Fragment(name, suspended_hull.__doc__)
    v = top.parameter("speed", "m/s", doc="vehicle speed", bounds=(1e-6, 100 / 3.6))
    le = top.parameter("amplitude", "m", doc="sine road amplitude", bounds=(0, 10))
    lam = top.parameter("wavelength", "m", doc="sine road wavelength", bounds=(1e-3, 1e6))
    got = [] if sampled else None
    if profile is None:
        prof = make_sine(le, lam)
    else:
        prof = road_on(profile, top, got) if road_on else profile.parametric(top)
    top.sampled_road = got[0] if got else None
    body = top.add(HullBody("body", spec.stations))
    x_rear = body.x[-1]
    for i, x in enumerate(body.x, start=1):
        st = top.add(Station(f"wheel{i}", prof.height(v * _t + (x - x_rear)),
                             damped=i in spec.damped))
        top.connect(body.ports[f"st{i}"], st.ports["hull"])
    f = top.port("flange", ROTATIONAL)
    a_n, kappa = top.port("a_n", SIGNAL), top.port("kappa", SIGNAL)
    th, q = body.vars["theta"].sym, body.vars["q"].sym
    dq = body.vars["q"].der
    top.equation(f.phi - th, "hull pitch")
    top.equation(f.w - q, "hull pitch rate")
    top.equation(f.a - dq, "hull pitch acceleration")
    top.equation(a_n.value - body.outputs["a_n"], "trunnion vertical acceleration")
    top.equation(kappa.value - th, "hull pitch")
    for k, e in (("theta", th), ("omega", q), ("alpha", dq), ("a_n", body.outputs["a_n"]),
                 ("height", body.outputs["y_T"]), ("z", body.vars["z"].sym)):
        top.output(k, e)
    return top


def static_state(spec: SuspensionSpec, r, weight=True):
    """(z, theta) [m, rad] at rest on road heights `r` (one per station, front first;
    floats or SX): the linear (small-pitch) equilibrium of the stations' springs in
    contact, sum k (r_i - z - x_i theta) = m g, sum x_i k (r_i - z - x_i theta) = 0.
    weight=False drops m g: the same linear map applied to road rates gives the rates
    (z', theta') of the quasi-static motion."""
    x = spec.positions()
    k = spec.station_rate()
    n = len(x)
    Sx, Sxx = float(np.sum(x)), float(np.sum(x**2))
    Sr = sum(r[i] for i in range(n))
    Sxr = sum(float(x[i]) * r[i] for i in range(n))
    mg = spec.sprung_mass * spec.g if weight else 0.0
    det = n * Sxx - Sx**2
    # [n Sx; Sx Sxx] [z; theta] = [Sr - mg/k; Sxr]
    z = (Sxx * (Sr - mg / k) - Sx * Sxr) / det
    th = (n * Sxr - Sx * (Sr - mg / k)) / det
    return z, th


def modes(spec: SuspensionSpec) -> dict:
    """Bounce and pitch modes of the hull linearised about rest on a flat road (all
    stations in contact): M x'' + C x' + K x = 0 in x = (z, theta),

        M = diag(m, I_y),  K = sum_i k [[1, x_i], [x_i, x_i^2]],  C = sum_i d_i [[1, x_i], [x_i, x_i^2]],

    from the eigenvalues of the first-order system (numpy). Each mode: frequency [Hz]
    (undamped |lambda| / 2 pi), damping ratio -Re(lambda)/|lambda|, and which of bounce
    and pitch dominates its eigenvector (the bounce of the centre of mass against the
    pitch times the half station span)."""
    x = spec.positions()
    k = spec.station_rate()
    d = spec.damping()
    E = [np.array([[1.0, xi], [xi, xi * xi]]) for xi in x]
    K = sum(k * e for e in E)
    C = sum(di * e for di, e in zip(d, E))
    M = np.diag([spec.sprung_mass, spec.pitch_inertia])
    Mi = np.linalg.inv(M)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Mi @ K, -Mi @ C]])
    lam, vec = np.linalg.eig(A)
    half_span = float(x[0])
    out = []
    for j in np.argsort(np.abs(lam)):
        if lam[j].imag < 0:
            continue
        wn = abs(lam[j])
        v = vec[:2, j]
        name = "bounce" if abs(v[0]) > abs(v[1]) * half_span else "pitch"
        out.append({"mode": name, "frequency_hz": wn / (2 * math.pi),
                    "damping_ratio": float(-lam[j].real / wn),
                    "damped_frequency_hz": abs(lam[j].imag) / (2 * math.pi)})
    undamped = {"bounce_hz": math.sqrt(K[0, 0] / M[0, 0]) / (2 * math.pi),
                "pitch_hz": math.sqrt(K[1, 1] / M[1, 1]) / (2 * math.pi)}
    return {"modes": out, "uncoupled": undamped,
            "static_compression_m": spec.static_compression()}
