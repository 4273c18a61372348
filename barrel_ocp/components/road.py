"""Road profiles and hull-pitch models: the disturbance source.

Thesis Section 2.4.1: the vehicle runs at constant speed `v` [m/s] along a road of height
`y_road(s)` [m] over the path coordinate `s` [m]; the hull pitches with the road,
`kappa = asin(dy_road/ds)` (2.27), and its rate `omega_h = d kappa/dt` (2.28) disturbs the
barrel. The vertical acceleration of the trunnion `a_n` enters the unbalance torque (2.22)
in place of the thesis's `alpha_d` (a project choice, docs/model.md).

Everything here is a pure symbolic builder: a profile maps a casadi SX (or float) path
coordinate to an SX height expression, and `hull_motion` differentiates exactly with
casadi AD (never finite differences).

Profiles (all have `height(s)`, `evaluate(s_array)`, `describe()`, `to_dict()`,
`default_hull()`):
    SineRoad      le sin(2 pi s / lambda), Appendix 3 (le = 0.1 m, lambda = 100 m)
    BumpRoad      one smooth (C3) bump, zero outside
    ISO8608Road   seeded harmonic superposition of an ISO 8608 class A-H
    CsvRoad       user data (distance_m, height_m), smooth quintic B-spline
Hulls: PointContactHull (the thesis's), RigidHull (contact length L_c, project choice 4.6 m),
SuspendedHull (bounce and pitch on torsion bars: `barrel_ocp.components.suspension`).

About 570 lines, one domain: the four profiles, the two hulls, the motion they make and
the fragment that carries it are read together (a profile is only meaningful through a
hull), so they stay in one module.
"""

from __future__ import annotations

import csv
import math
import os

import casadi as ca
import numpy as np

from barrel_ocp.errors import InputError

from .sources import horner, quintic_hermite

TWO_PI = 2.0 * math.pi

# ISO 8608 geometric-mean displacement PSD G_d(n0) [m^3] at n0 = 0.1 cycle/m, per road class
# (ISO 8608).
ISO8608_GD_N0 = {
    "A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6,
    "E": 4096e-6, "F": 16384e-6, "G": 65536e-6, "H": 262144e-6,
}
ISO8608_N0 = 0.1  # reference spatial frequency [cycle/m]

DEFAULT_CONTACT_LENGTH_M = 4.6  # [m] project choice: track contact length (docs/model.md)


def _is_symbolic(value) -> bool:
    return isinstance(value, (ca.SX, ca.MX))


def _number(name: str, value, *, positive=False, nonnegative=False, where="road") -> float:
    """Validate a numeric parameter; casadi symbols pass through unchecked."""
    if _is_symbolic(value):
        return value
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: {name} = {value!r} is not a number") from None
    if not math.isfinite(x):
        raise InputError(f"{where}: {name} = {value!r} must be finite")
    if positive and x <= 0.0:
        raise InputError(f"{where}: {name} = {x:g} must be > 0")
    if nonnegative and x < 0.0:
        raise InputError(f"{where}: {name} = {x:g} must be >= 0")
    return x


def _jsonable(value):
    return str(value) if _is_symbolic(value) else value


# --------------------------------------------------------------------------- profiles


class RoadProfile:
    """Base class: a road height `y_road(s)` [m] over the path coordinate `s` [m]."""

    kind = "road"

    def height(self, s):
        """Height [m] at `s` [m] (casadi SX or float) as a casadi expression."""
        raise NotImplementedError

    def slope(self, s):
        """Exact dy_road/ds [-] at `s`, by casadi AD of `height`."""
        s_path = ca.SX.sym("s_path")
        dyds = ca.jacobian(self.height(s_path), s_path)
        return ca.substitute(dyds, s_path, ca.SX(s) if not _is_symbolic(s) else s)

    def evaluate(self, s) -> np.ndarray:
        """Height [m] on a numpy array of `s` [m] (for plots and tests); same shape as `s`."""
        s_arr = np.asarray(s, dtype=float)
        s_path = ca.SX.sym("s_path")
        expr = self.height(s_path)
        free = [str(v) for v in ca.symvar(expr) if not ca.is_equal(v, s_path)]
        if free:
            raise InputError(f"{self.describe()}: cannot evaluate numerically, free symbols {free}")
        f = ca.Function("y_road", [s_path], [expr])
        flat = s_arr.reshape(1, -1)
        if flat.size == 0:
            return np.zeros_like(s_arr)
        return np.asarray(f(ca.DM(flat))).reshape(s_arr.shape)

    def default_hull(self) -> "Hull":
        return RigidHull()

    def parametric(self, frag) -> "RoadProfile":
        """This profile with its data as parameters of the road fragment `frag` (their
        defaults this profile's values), where that lets one compiled model serve many
        profiles; the base class has none and returns itself."""
        return self

    def bound(self, P: dict, prefix: str) -> "RoadProfile":
        """This profile on the symbols `P` ({dotted name: symbol}) of a model built with
        `parametric` under `prefix`; the base class has no parameters and returns itself."""
        return self

    def describe(self) -> str:
        raise NotImplementedError

    def to_dict(self) -> dict:
        raise NotImplementedError


class SineRoad(RoadProfile):
    """Sine road `y = le sin(2 pi s / lambda)` (thesis Appendix 3).

    Parameters: `amplitude_m` le [m] (default 0.1; may be a casadi symbol, a model
    parameter), `wavelength_m` lambda [m] (default 100, > 0; may also be symbolic).
    Default hull: point contact (the thesis's).
    """

    kind = "sine"

    def __init__(self, amplitude_m=0.1, wavelength_m=100.0):
        self.amplitude_m = _number("amplitude_m", amplitude_m, where="sine road")
        self.wavelength_m = _number("wavelength_m", wavelength_m, positive=True, where="sine road")

    def height(self, s):
        return self.amplitude_m * ca.sin(TWO_PI * s / self.wavelength_m)

    def default_hull(self):
        return PointContactHull()

    def describe(self):
        return f"sine, amplitude {self.amplitude_m} m, wavelength {self.wavelength_m} m"

    def to_dict(self):
        return {"kind": self.kind, "amplitude_m": _jsonable(self.amplitude_m),
                "wavelength_m": _jsonable(self.wavelength_m)}


class BumpRoad(RoadProfile):
    """A single bump on a flat road, zero outside `[start_m, start_m + length_m]`.

    Shape `y = h sin^4(pi (s - start)/L) = h ((1 - cos(2 pi (s - start)/L)) / 2)^2`: peak
    `h` at the middle, and y, y', y'', y''' all vanish at both ends, so the bump is C3.
    The plain 1-cos (haversine) bump is only C1: its y'' jumps at the ends, which would make
    the point-contact `omega_h` and every hull's `a_n` jump; the squared form keeps all the
    hull signals of `hull_motion` continuous. Built with casadi if_else, so it is exact.

    Parameters: `height_m` h [m], `length_m` L [m] (> 0), `start_m` [m].
    Default hull: rigid, L_c = 4.6 m.
    """

    kind = "bump"

    def __init__(self, height_m=0.1, length_m=10.0, start_m=10.0):
        self.height_m = _number("height_m", height_m, where="bump road")
        self.length_m = _number("length_m", length_m, positive=True, where="bump road")
        self.start_m = _number("start_m", start_m, where="bump road")

    def height(self, s):
        x = (s - self.start_m) / self.length_m
        inside = ca.logic_and(x >= 0, x <= 1)
        return ca.if_else(inside, self.height_m * ca.sin(math.pi * x) ** 4, 0)

    def describe(self):
        return (f"bump, height {self.height_m} m, length {self.length_m} m, "
                f"starting at {self.start_m} m")

    def to_dict(self):
        return {"kind": self.kind, "height_m": _jsonable(self.height_m),
                "length_m": _jsonable(self.length_m), "start_m": _jsonable(self.start_m),
                "shape": "sin^4 (C3)"}


class ISO8608Road(RoadProfile):
    """Seeded ISO 8608 random road by harmonic superposition.

    `y(s) = sum_i A_i sin(2 pi n_i s + phi_i)`, `A_i = sqrt(2 G_d(n_i) dn_i)`,
    `G_d(n) = G_d(n0) (n/n0)^-2`, `n0 = 0.1 cycle/m`, `G_d(n0)` of the class (A 16e-6 ...
    H 262144e-6 m^3), phases uniform on [0, 2 pi) from `numpy.random.default_rng(seed)`.

    Frequency grid: log-spaced. The band [n_min, n_max] = [0.011, 2.83] cycle/m spans a
    factor 257, and with G_d ~ n^-2 most of the height variance sits at the low end: a
    uniform grid of 200 lines would have dn = 0.014 > n_min (the low band would be one or
    two lines) and would repeat itself every 1/dn = 71 m. Log-spacing gives every octave
    the same number of lines (dn/n = 2.8 % at 200) and no short period. The band is cut
    into `n_harmonics` bins with geometrically spaced edges e_k; harmonic i sits at the
    bin's geometric centre n_i = sqrt(e_i e_(i+1)) with its own width dn_i = e_(i+1) - e_i.
    For G_d ~ n^-2 this makes G_d(n_i) dn_i equal the integral of G_d over the bin
    exactly, so the realisation's variance sum(A_i^2)/2 equals the band integral
    G_d(n0) n0^2 (1/n_min - 1/n_max).

    Parameters: `road_class` 'A'..'H', `seed` (int >= 0), `n_min`, `n_max` [cycle/m],
    `n_harmonics` (int >= 1). Default hull: rigid, L_c = 4.6 m (a point contact would
    see the short wavelengths; on rough classes its slope can exceed 1, and asin fails).
    """

    kind = "iso8608"

    def __init__(self, road_class="C", seed=0, n_min=0.011, n_max=2.83, n_harmonics=200):
        cls = str(road_class).strip().upper()
        if cls not in ISO8608_GD_N0:
            raise InputError(f"iso8608 road: road_class = {road_class!r}, allowed A..H")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise InputError(f"iso8608 road: seed = {seed!r} must be an integer >= 0")
        self.n_min = _number("n_min", n_min, positive=True, where="iso8608 road")
        self.n_max = _number("n_max", n_max, positive=True, where="iso8608 road")
        if self.n_max <= self.n_min:
            raise InputError(f"iso8608 road: n_max = {self.n_max:g} must be > "
                             f"n_min = {self.n_min:g}")
        if isinstance(n_harmonics, bool) or not isinstance(n_harmonics, (int, np.integer)) \
                or n_harmonics < 1:
            raise InputError(f"iso8608 road: n_harmonics = {n_harmonics!r} must be an integer >= 1")
        self.road_class = cls
        self.seed = int(seed)
        self.n_harmonics = int(n_harmonics)
        self.gd_n0 = ISO8608_GD_N0[cls]

        edges = np.geomspace(self.n_min, self.n_max, self.n_harmonics + 1)
        self.frequencies = np.sqrt(edges[:-1] * edges[1:])  # n_i [cycle/m]
        self.bandwidths = np.diff(edges)  # dn_i [cycle/m]
        self.amplitudes = np.sqrt(2.0 * self.psd(self.frequencies) * self.bandwidths)  # [m]
        self.phases = np.random.default_rng(self.seed).uniform(0.0, TWO_PI, self.n_harmonics)

    def psd(self, n):
        """Displacement PSD G_d(n) [m^3] at spatial frequency n [cycle/m]."""
        return self.gd_n0 * (np.asarray(n, dtype=float) / ISO8608_N0) ** -2

    def band_variance(self) -> float:
        """Integral of G_d(n) dn over [n_min, n_max] [m^2]: the target height variance."""
        return self.gd_n0 * ISO8608_N0**2 * (1.0 / self.n_min - 1.0 / self.n_max)

    def variance(self) -> float:
        """Height variance of the realisation, sum(A_i^2)/2 [m^2]."""
        return float(np.sum(self.amplitudes**2) / 2.0)

    def parametric(self, frag):
        """A copy whose phases `phase_000`... [rad] and level `gd_n0` [m^3] are parameters
        of `frag` (defaults: this realisation's), the frequency grid staying constant: the
        generated code of a model is then the same for every class and seed on the grid,
        so it compiles once (the fast path caches it by a hash of the code), where a
        constant harmonic sum compiled anew for each seed (about 25 s a mode)."""
        vals = self.parameter_values()
        phases = [frag.parameter(
            f"phase_{i:03d}", "rad", default=vals[f"phase_{i:03d}"], doc=f"phase of harmonic {i}",
            source=f"ISO 8608 road, seed {self.seed}") for i in range(self.n_harmonics)]
        gd = frag.parameter("gd_n0", "m^3", default=vals["gd_n0"], bounds=(0.0, math.inf),
                            doc="displacement PSD at n0 = 0.1 cycle/m",
                            source=f"ISO 8608 class {self.road_class}")
        return self._with(phases, gd)

    def bound(self, P: dict, prefix: str):
        """The parametric copy on the symbols `P[prefix + 'phase_000']`... of a built model
        (`P`: {dotted name: symbol}), or this realisation if the model has none."""
        if f"{prefix}phase_000" not in P:
            return self
        return self._with([P[f"{prefix}phase_{i:03d}"] for i in range(self.n_harmonics)],
                          P[f"{prefix}gd_n0"])

    def _with(self, phases, gd_n0):
        import copy
        r = copy.copy(self)
        r._phases, r._gd_n0 = ca.vertcat(*phases), gd_n0
        return r

    def parameter_values(self) -> dict:
        """{name: value} of this realisation's parameters in `parametric` (names within the
        road fragment): a model built on another realisation of the same frequency grid
        runs this one with them as overrides, without a rebuild."""
        out = {f"phase_{i:03d}": float(ph) for i, ph in enumerate(self.phases)}
        out["gd_n0"] = float(self.gd_n0)
        return out

    def same_grid(self, other) -> bool:
        """True if `other` is an ISO 8608 road on this one's frequency grid (so one
        parametric model serves both)."""
        return (isinstance(other, ISO8608Road) and other.n_harmonics == self.n_harmonics
                and other.n_min == self.n_min and other.n_max == self.n_max)

    def height(self, s):
        phases = getattr(self, "_phases", ca.DM(self.phases))
        amplitudes = ca.DM(self.amplitudes)
        if hasattr(self, "_gd_n0"):      # A_i = sqrt(G_d(n0)) sqrt(2 (n_i/n0)^-2 dn_i)
            shape = np.sqrt(2.0 * (self.frequencies / ISO8608_N0) ** -2 * self.bandwidths)
            amplitudes = ca.sqrt(self._gd_n0) * ca.DM(shape)
        arg = TWO_PI * ca.DM(self.frequencies) * s + phases
        return ca.dot(amplitudes, ca.sin(arg))

    def derivatives(self, s, phases=None, gd_n0=None, chunk=4096) -> np.ndarray:
        """(len(s), 3): height [m], slope [-] and curvature [1/m] (d^k y/ds^k, k = 0..2)
        at the numpy array `s` [m], exact (the harmonic sum and its derivatives), with
        `phases` [rad] and `gd_n0` [m^3] in place of this realisation's (another seed or
        class on the same grid, as `parameter_values`)."""
        ph = self.phases if phases is None else np.asarray(phases, float)
        amp = self._amplitudes(gd_n0)
        w = TWO_PI * self.frequencies
        flat = np.asarray(s, dtype=float).ravel()
        out = np.empty((flat.size, 3))
        B = 64          # on a uniform grid: exp(i w s) at every B-th point, rotated between
        R = None
        for k in range(0, flat.size, chunk):
            blk = flat[k:k + chunk]
            n = len(blk)
            ds = (blk[-1] - blk[0]) / (n - 1) if n > 1 else 0.0
            j = np.arange(n)
            if n >= 2 * B and np.abs(blk - (blk[0] + j * ds)).max() < 1e-9:
                if R is None or R[1] != ds:
                    R = (np.exp(1j * np.outer(np.arange(B) * ds, w)), ds)
                base = np.exp(1j * (np.outer(blk[::B], w) + ph))
                E = (base[:, None, :] * R[0][None, :, :]).reshape(-1, len(w))[:n]
                sn, cs = E.imag, E.real
            else:
                arg = np.outer(blk, w) + ph
                sn, cs = np.sin(arg), np.cos(arg)
            out[k:k + chunk] = np.column_stack([sn @ amp, cs @ (amp * w), -(sn @ (amp * w**2))])
        return out

    def hermite_error_bound(self, dt, speed, gd_n0=None) -> float:
        """Bound [m] on the error of the quintic Hermite interpolation of the height in time
        on intervals of `dt` [s] at `speed` [m/s] (`SampledRoad`): the sum over harmonics of
        A_i w_i^6 dt^6 / 46080, w_i = 2 pi n_i v (max |tau^3 (tau - dt)^3| / 6! = dt^6/46080)."""
        return float(np.sum(self._amplitudes(gd_n0) * (TWO_PI * self.frequencies * speed * dt) ** 6)
                     / 46080.0)

    def _amplitudes(self, gd_n0=None) -> np.ndarray:
        """A_i [m] at the level `gd_n0` [m^3] (None: this realisation's); A_i ~ sqrt(G_d(n0))."""
        return self.amplitudes if gd_n0 is None else \
            self.amplitudes * math.sqrt(float(gd_n0) / self.gd_n0)

    def evaluate(self, s, chunk=4096):
        """Height [m] on a numpy array of `s` [m], vectorised in numpy (chunked)."""
        s_arr = np.asarray(s, dtype=float)
        flat = s_arr.ravel()
        out = np.empty_like(flat)
        w = TWO_PI * self.frequencies
        for k in range(0, flat.size, chunk):
            block = flat[k:k + chunk]
            out[k:k + chunk] = np.sin(np.outer(block, w) + self.phases) @ self.amplitudes
        return out.reshape(s_arr.shape)

    def describe(self):
        return (f"ISO 8608 class {self.road_class}, seed {self.seed}, "
                f"{self.n_harmonics} log-spaced harmonics in [{self.n_min:g}, {self.n_max:g}] "
                f"cycle/m, RMS height {math.sqrt(self.variance()) * 1e3:.1f} mm")

    def to_dict(self):
        return {"kind": self.kind, "road_class": self.road_class, "seed": self.seed,
                "gd_n0_m3": self.gd_n0, "n0_cycle_per_m": ISO8608_N0,
                "n_min_cycle_per_m": self.n_min, "n_max_cycle_per_m": self.n_max,
                "n_harmonics": self.n_harmonics, "grid": "log-spaced, geometric bin centres",
                "rms_height_m": math.sqrt(self.variance())}


class SampledRoad(RoadProfile):
    """A road given to a model as sampled signals instead of its symbolic expression:
    the height under each contact point (a wheel station, a hull end) is a quintic
    polynomial in time on each grid interval, matching the exact height and its first
    two time derivatives at both ends (Hermite), so the signal and the hull rate and
    acceleration derived from it are continuous. Its coefficients are smooth inputs of
    the fragment (`Fragment.input(smooth=True)`), computed before a run from the exact
    profile (`samples`). Right-hand sides and guards then cost a polynomial per contact
    instead of the harmonic sum (200 sines and their derivatives per contact for an
    ISO 8608 road), and their generated code stays small.

    `exact`: the profile on the fragment's parameters (`ISO8608Road.parametric`); it keeps
    the symbolic height for the initial state (`exact_inputs`). A contact is a call of
    `height(s)` with `s` affine in time, s = s0(p) + v(p) t; each distinct (s0, v) gets the
    inputs y<j>_c0..c5 (coefficients of (t - t_ref)^m), one shared t_ref [s].
    Interpolation error (interval dt): the heights at most `hermite_error_bound` (9.5e-13 m
    on class B at 40 km/h and dt = 1 ms); the accelerations, second derivatives of the
    quintics, within about (w_max dt)^4 / 1920 of their size, w_max = 2 pi n_max v (the
    second derivative of the error tau^3 (tau - dt)^3 f^(6) / 720; 8e-7 on class B at 40
    km/h): `samples` refuses an interval where that exceeds MAX_ACCEL_RELATIVE_ERROR."""

    kind = "sampled"
    #: the largest allowed relative error of the sampled accelerations, (w_max dt)^4 / 1920
    MAX_ACCEL_RELATIVE_ERROR = 1e-4

    def __init__(self, exact: "ISO8608Road", frag):
        from ..core import time as t
        self.exact, self.frag, self._t = exact, frag, t
        self.t_ref = frag.input("t_ref", "s", doc="start of the road samples' interval",
                                smooth=True)
        self.contacts: list = []     # (s0, v, [c0..c5]) as SX

    def _contact(self, s):
        s = ca.SX(s)
        v = ca.jacobian(s, self._t)
        s0 = ca.substitute(s, self._t, ca.SX(0.0))
        if ca.depends_on(v, self._t):
            raise InputError("sampled road: a contact point must move at constant speed "
                             "(s = s0 + v t)")
        for c in self.contacts:
            if ca.is_equal(ca.simplify(c[0] - s0), ca.SX(0.0), 2) and \
                    ca.is_equal(ca.simplify(c[1] - v), ca.SX(0.0), 2):
                return c
        j = len(self.contacts)
        cs = [self.frag.input(f"y{j}_c{m}", f"m/s^{m}", smooth=True,
                              doc=f"contact {j}: coefficient of (t - t_ref)^{m}") for m in range(6)]
        self.contacts.append((s0, v, cs))
        return self.contacts[-1]

    def height(self, s):
        return horner(self._contact(s)[2], self._t - self.t_ref)

    def slope(self, s):
        return ca.jacobian(self.height(s), self._t) / self._contact(s)[1]

    def symbols(self) -> list:
        """The input symbols: t_ref, then each contact's six coefficients."""
        return [self.t_ref] + [c for _, _, cs in self.contacts for c in cs]

    def sample_parameters(self) -> list:
        """SX in the fragment's parameters of what `samples` needs: the contacts' starts
        s0 [m] and speeds v [m/s], the phases [rad] and the level gd_n0 [m^3]."""
        return [ca.vertcat(*[c[0] for c in self.contacts]),
                ca.vertcat(*[c[1] for c in self.contacts]),
                ca.SX(self.exact._phases), ca.SX(self.exact._gd_n0)]

    def exact_inputs(self, t) -> list:
        """SX expressions of the inputs (`symbols` order) that make the polynomials exact
        at time `t` (an SX symbol or number): t_ref = t, c_m = y^(m)(t)/m! (c3..c5 = 0)."""
        tt = ca.SX.sym("t_exact")
        out = [ca.SX(t)]
        for s0, v, _ in self.contacts:
            y = self.exact.height(s0 + v * tt)
            d = [y]
            for _m in range(2):
                d.append(ca.jacobian(d[-1], tt))
            out += [ca.substitute(d[0], tt, t), ca.substitute(d[1], tt, t),
                    ca.substitute(d[2], tt, t) / 2, 0.0, 0.0, 0.0]
        return [ca.SX(o) for o in out]

    def samples(self, tg, contacts, phases, gd_n0) -> tuple[np.ndarray, float]:
        """((len(tg), 1 + 6 n_contacts) input samples in `symbols` order, error bound [m]):
        row k the polynomial of [tg[k], tg[k+1]] (the last row repeats the last interval's,
        at its end). `contacts`: numeric (s0 [m], v [m/s]) per contact; `phases`, `gd_n0`:
        the run's road parameters."""
        tg = np.asarray(tg, float)
        h = np.diff(tg)
        if not len(h):
            raise InputError("sampled road: a run needs at least one interval")
        cols = [tg[:-1]]
        for s0, v in contacts:
            d = self.exact.derivatives(s0 + v * tg, phases, gd_n0)
            cols += quintic_hermite(h, d[:, 0], v * d[:, 1], v * v * d[:, 2])
        U = np.column_stack(cols)
        U = np.vstack([U, U[-1:]])
        v_max = max(abs(v) for _, v in contacts)
        bound = self.exact.hermite_error_bound(float(h.max()), v_max, gd_n0)
        acc = (TWO_PI * self.exact.n_max * v_max * float(h.max())) ** 4 / 1920.0
        if acc > self.MAX_ACCEL_RELATIVE_ERROR:
            raise InputError(f"sampled road: the grid interval {h.max():g} s is too long for "
                             f"the road at {v_max:g} m/s (the hull accelerations from the "
                             f"samples would be off by up to {acc:.1e} of their size, allowed "
                             f"{self.MAX_ACCEL_RELATIVE_ERROR:g}); use a dt_s below "
                             f"{h.max() * (self.MAX_ACCEL_RELATIVE_ERROR / acc) ** 0.25:.3g} s")
        return U, bound


class CsvRoad(RoadProfile):
    """User road from a CSV file: header `distance_m,height_m`, then >= 4 rows of numbers.

    Distances must be strictly increasing. Non-uniform data are first resampled on a
    uniform grid (spacing = median data spacing, fitted to the span) by a not-a-knot cubic
    spline; uniform data are used as they are. The height is the interpolating quintic
    quintic spline through the uniform samples (scipy `make_interp_spline`, k = 5), so the
    height and its first four derivatives are continuous. In CasADi it is the spline's
    piecewise polynomials: the interval index floor((s - s_0)/h) (zero derivative) looks
    up the six coefficients of its interval (a linear interpolant read at integer points
    only) and the polynomial in s - s_i carries the s-dependence, so casadi AD
    differentiates it to any order (the system's Jacobians take seven and more
    derivatives of the road; a casadi B-spline interpolant fails beyond its degree).

    Beyond the ends the height is held flat at the end values: the samples are padded with
    the end height over `PAD` spacings on each side (the spline's transient from the data
    into the flat pad decays by a factor ~0.4 per spacing, so at the pad's edge it is below
    1e-13 of the data's), and outside the padded grid an if_else returns the end height.
    The spline's transient is visible within a few spacings of each data end (it passes
    through the data exactly at the samples).
    Default hull: rigid, L_c = 4.6 m.
    """

    kind = "csv"
    PAD = 64
    DEGREE = 5

    def __init__(self, path):
        self.path = os.fspath(path)
        distance, height = _read_road_csv(self.path)
        self.rows = distance.size
        self.distance, self.height_m = distance, height
        self.s_first, self.s_last = float(distance[0]), float(distance[-1])
        self.y_first, self.y_last = float(height[0]), float(height[-1])

        spacing = np.diff(distance)
        span = self.s_last - self.s_first
        if np.max(spacing) - np.min(spacing) <= 1e-9 * span:
            grid, samples = distance, height
        else:
            from scipy.interpolate import CubicSpline
            n_steps = max(3, int(round(span / float(np.median(spacing)))))
            grid = np.linspace(self.s_first, self.s_last, n_steps + 1)
            samples = CubicSpline(distance, height)(grid)
        self.spacing_m = float(grid[1] - grid[0])
        self.resampled = grid is not distance

        pad = self.PAD * self.spacing_m
        knots = np.concatenate([self.s_first - pad + self.spacing_m * np.arange(self.PAD),
                                grid, self.s_last + self.spacing_m * np.arange(1, self.PAD + 1)])
        values = np.concatenate([np.full(self.PAD, self.y_first), samples,
                                 np.full(self.PAD, self.y_last)])
        self._lo, self._hi = float(knots[0]), float(knots[-1])
        from scipy.interpolate import make_interp_spline
        spline = make_interp_spline(knots, values, k=self.DEGREE)
        # The polynomial of each grid interval [s_i, s_i+1) about s_i: coef[i, j] is the
        # coefficient of (s - s_i)^(DEGREE - j) (its Taylor coefficients from the right).
        coef = np.column_stack([spline(knots[:-1], nu=m) / math.factorial(m)
                                for m in range(self.DEGREE, -1, -1)])
        self._coef = coef

    def height(self, s):
        h = self.spacing_m
        i = ca.floor((s - self._lo) / h)
        hit = ca.vertcat(*[i == k for k in range(self._coef.shape[0])])
        c = ca.mtimes(ca.DM(self._coef.T), hit)                    # this interval's
        ds = s - (self._lo + i * h)
        y = c[0]
        for j in range(1, self.DEGREE + 1):
            y = y * ds + c[j]
        return ca.if_else(s < self._lo, self.y_first, ca.if_else(s > self._hi, self.y_last, y))

    def describe(self):
        return (f"CSV road {self.path}: {self.rows} rows over "
                f"[{self.s_first:g}, {self.s_last:g}] m, held flat beyond the ends")

    def to_dict(self):
        return {"kind": self.kind, "path": self.path, "rows": self.rows,
                "distance_range_m": [self.s_first, self.s_last],
                "resampled": self.resampled, "spacing_m": self.spacing_m,
                "interpolant": f"interpolating spline degree {self.DEGREE}",
                "beyond_ends": "end height held"}


#: Limits of a road CSV: rows (each costs about 7 operations per road evaluation) and the
#: hull's pitch on it, as the sine of the pitch (0.5: 30 deg; beyond 1 it is undefined):
#: the slope between rows for the point-contact hull, the rise over the contact length
#: for the rigid hull (which rides over steps).
MAX_CSV_ROWS = 20000
MAX_CSV_SLOPE = 0.5


def check_csv_pitch(profile: "CsvRoad", hull: "Hull"):
    """Refuse a CSV road on which `hull` would pitch by more than asin(MAX_CSV_SLOPE),
    judged on the rows (point contact: slope between rows; rigid hull: the rise between
    rows L_c apart, linearly interpolated), naming the file, the place and the limit."""
    d, h = profile.distance, profile.height_m
    rigid = isinstance(hull, RigidHull) and not _is_symbolic(hull.contact_length_m)
    if rigid or (isinstance(hull, SuspendedHull) and hull.spec is not None):
        # the suspended hull: judged as a rigid hull over its first to last station
        L = float(hull.contact_length_m) if rigid else \
            float(hull.spec.spacing * (hull.spec.stations - 1))
        s = np.union1d(d, d - L)
        rise = np.interp(s + L, d, h) - np.interp(s, d, h)
        k = int(np.argmax(np.abs(rise)))
        sine, dy = abs(rise[k]) / L, rise[k]
        what = f"between {s[k]:g} and {s[k] + L:g} m (the rigid hull's contact length)"
    else:
        slope = np.diff(h) / np.diff(d)
        k = int(np.argmax(np.abs(slope)))
        sine, dy = abs(slope[k]), h[k + 1] - h[k]
        what = f"between the rows at {d[k]:g} and {d[k + 1]:g} m (point-contact hull)"
    if sine >= MAX_CSV_SLOPE:
        raise InputError(f"{profile.path}: the road rises {dy:g} m {what}, a hull pitch "
                         f"sine of {sine:.3g}; allowed < {MAX_CSV_SLOPE:g} (heights and "
                         "distances in metres)")


def _read_road_csv(path: str):
    if not os.path.isfile(path):
        raise InputError(f"{path}: road CSV file not found")
    distance, height = [], []
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:
            rows = [(k, r) for k, r in enumerate(csv.reader(handle), start=1)
                    if r and any(c.strip() for c in r)]
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: not a UTF-8 text file (byte {e.start}: "
                         f"{e.object[e.start:e.start + 1]!r}); save the CSV as UTF-8") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read the road CSV ({e.strerror})") from None
    if len(rows) > MAX_CSV_ROWS + 1:
        raise InputError(f"{path}: {len(rows) - 1} data rows, at most {MAX_CSV_ROWS} allowed "
                         "(the road's cost per evaluation grows with its rows; resample it)")
    if not rows:
        raise InputError(f"{path}: empty road CSV, expected header distance_m,height_m")
    line, header = rows[0]
    if [c.strip().lower() for c in header] != ["distance_m", "height_m"]:
        raise InputError(f"{path}: row {line}: header {header!r}, expected distance_m,height_m")
    for line, row in rows[1:]:
        if len(row) != 2:
            raise InputError(f"{path}: row {line}: {len(row)} columns, "
                             "expected 2 (distance_m,height_m)")
        try:
            d, h = float(row[0]), float(row[1])
        except ValueError:
            raise InputError(f"{path}: row {line}: {row!r} is not numeric") from None
        if not (math.isfinite(d) and math.isfinite(h)):
            raise InputError(f"{path}: row {line}: {row!r} is NaN or infinite")
        if distance and d <= distance[-1]:
            raise InputError(f"{path}: row {line}: distance_m = {d:g} is not > previous "
                             f"{distance[-1]:g} (must be strictly increasing)")
        distance.append(d)
        height.append(h)
    if len(distance) < 4:
        raise InputError(f"{path}: {len(distance)} data rows, at least 4 required")
    return np.array(distance), np.array(height)


# ------------------------------------------------------------------------------ hulls


class Hull:
    """Base class: maps the distance travelled `x = v t` [m] to pitch and trunnion height."""

    kind = "hull"

    def pitch_and_height(self, profile: RoadProfile, x):
        """(kappa [rad], y [m]) as casadi expressions of the distance travelled `x` [m]."""
        raise NotImplementedError


class PointContactHull(Hull):
    """The thesis's point contact: `kappa = asin(dy_road/ds)` at `s = x` (2.27); the
    trunnion height is the road height there. Undefined (NaN) where |dy/ds| >= 1."""

    kind = "point"

    def pitch_and_height(self, profile, x):
        return ca.asin(profile.slope(x)), profile.height(x)

    def describe(self):
        return "point contact (local road slope)"

    def to_dict(self):
        return {"kind": self.kind}


class RigidHull(Hull):
    """Rigid hull on a ground contact of length `contact_length_m` L_c [m] (project
    choice 4.6 m): `kappa = asin((y(s_f) - y(s_r)) / L_c)`, trunnion height from the
    mid-point `y_mid = (y(s_f) + y(s_r)) / 2`.

    The whole hull starts on the road: the rear end is at `s_r = x = v t` and the front at
    `s_f = L_c + v t`, so at t = 0 the rear is at s = 0. Against a point contact at s = v t
    the rigid hull is therefore ahead by L_c/2 (its mid-point is at L_c/2 + v t).
    """

    kind = "rigid"

    def __init__(self, contact_length_m=DEFAULT_CONTACT_LENGTH_M):
        self.contact_length_m = _number("contact_length_m", contact_length_m, positive=True,
                                        where="rigid hull")

    def pitch_and_height(self, profile, x):
        y_front = profile.height(x + self.contact_length_m)
        y_rear = profile.height(x)
        return ca.asin((y_front - y_rear) / self.contact_length_m), (y_front + y_rear) / 2

    def describe(self):
        return f"rigid hull, contact length {self.contact_length_m} m"

    def to_dict(self):
        return {"kind": self.kind, "contact_length_m": _jsonable(self.contact_length_m)}


class SuspendedHull(Hull):
    """The pitch-plane tracked-vehicle hull on torsion-bar suspension
    (`barrel_ocp.components.suspension`): its motion is a dynamic response with states,
    not a function of the road alone, so `pitch_and_height` does not apply. `spec`: a
    SuspensionSpec, or None until the axis reads the model file's [suspension] table."""

    kind = "suspended"

    def __init__(self, spec=None):
        self.spec = spec

    def pitch_and_height(self, profile, x):
        raise InputError("the suspended hull has states; its motion comes from simulating it")

    def describe(self):
        return "suspended hull (bounce and pitch on torsion bars and dampers)"

    def to_dict(self):
        d = {"kind": self.kind}
        if self.spec is not None:
            from .suspension import modes
            d["suspension"] = self.spec.to_dict()
            d["linearised"] = modes(self.spec)
        return d


def hull_motion(profile: RoadProfile, hull: Hull, speed_m_s, t) -> dict:
    """Hull motion as exact SX expressions of time `t` (thesis (2.27)-(2.28)).

    `t` [s]: a casadi SX scalar symbol. `speed_m_s` v [m/s] (>= 0; may be a casadi symbol).
    Distance travelled `x = v t`; see the hull classes for where the road is sampled
    (point contact at s = v t; rigid hull rear at v t, front at L_c + v t).

    Returns a dict of SX expressions in t:
        theta_h [rad]     hull pitch, = kappa
        omega_h [rad/s]   d theta_h/dt
        alpha_h [rad/s^2] d omega_h/dt
        y [m]             trunnion height: road height (point) or hull mid-point (rigid)
        a_n [m/s^2]       d^2 y/dt^2, vertical acceleration of the trunnion, used in the
                          unbalance torque (2.22) in place of the thesis's alpha_d
    All derivatives are casadi AD of the profile's expression, never finite differences.
    """
    if not (isinstance(t, ca.SX) and t.is_scalar() and t.is_symbolic()):
        raise InputError(f"hull_motion: t = {t!r} must be a casadi SX scalar symbol")
    speed = _number("speed_m_s", speed_m_s, nonnegative=True, where="hull_motion")
    kappa, y = hull.pitch_and_height(profile, speed * t)
    kappa, y = ca.SX(kappa), ca.SX(y)
    omega = ca.jacobian(kappa, t)
    alpha = ca.jacobian(omega, t)
    y_rate = ca.jacobian(y, t)
    a_n = ca.jacobian(y_rate, t)
    return {"theta_h": kappa, "omega_h": omega, "alpha_h": alpha, "y": y, "a_n": a_n}


def sine_amplitude_for_peak_hull_rate(peak_rate_rad_s, speed_m_s, wavelength_m=100.0) -> float:
    """Sine amplitude le [m] whose point-contact hull has peak |omega_h| = `peak_rate_rad_s`.

    With k = 2 pi / lambda, phi = k v t and c = le k: kappa = asin(c cos phi) and
    omega_h = -c k v sin phi / sqrt(1 - c^2 cos^2 phi). omega_h^2 = (c k v)^2 (1 - u) /
    (1 - c^2 u), u = cos^2 phi, decreases in u for c < 1, so the peak is at cos phi = 0,
    where the slope is zero and asin is locally linear: peak |omega_h| = le k^2 v exactly,
    despite the asin. Hence le = peak / (v k^2). Feasible only while the peak slope
    c = le k < 1, i.e. peak < v k (`--peak-hull-rate`).
    Example: 0.016 rad/s at 20 km/h, lambda = 100 m gives le = 0.73 m.
    """
    where = "peak hull rate"
    peak = _number("peak_rate_rad_s", peak_rate_rad_s, nonnegative=True, where=where)
    speed = _number("speed_m_s", speed_m_s, positive=True, where=where)
    wavelength = _number("wavelength_m", wavelength_m, positive=True, where=where)
    k = TWO_PI / wavelength
    if peak >= speed * k:
        raise InputError(f"{where}: peak_rate_rad_s = {peak:g} needs road slope >= 1 at "
                         f"{speed:g} m/s, wavelength {wavelength:g} m; allowed [0, {speed * k:g})")
    return peak / (speed * k * k)


# ---------------------------------------------------------------------------- parsing

ROAD_FORMS = ("sine[:AMPLITUDE_M[:WAVELENGTH_M]]", "bump[:HEIGHT_M[:LENGTH_M[:START_M]]]",
              "iso8608:CLASS[:SEED] (CLASS A..H)", "csv:FILE")
HULL_FORMS = ("point", "rigid", "rigid:LENGTH_M", "suspended")


def _floats(spec, fields, forms):
    try:
        return [float(f) for f in fields]
    except ValueError:
        raise InputError(f"road {spec!r}: non-numeric field; "
                         f"allowed forms: {', '.join(forms)}") from None


def parse_road(spec: str, hull=None):
    """Parse a CLI road string; return `(profile, hull)`.

    Forms: `sine[:AMPLITUDE_M[:WAVELENGTH_M]]`, `bump[:HEIGHT_M[:LENGTH_M[:START_M]]]`,
    `iso8608:CLASS[:SEED]` (seed 0 by default), `csv:FILE`. `hull` (a Hull, a hull string
    for `parse_hull`, or None) overrides the profile's default hull: sine -> point
    contact, bump / iso8608 / csv -> rigid 4.6 m.
    """
    text = str(spec).strip()
    head, _, rest = text.partition(":")
    head = head.lower()
    fields = rest.split(":") if rest else []
    if head == "sine" and len(fields) <= 2:
        profile = SineRoad(*_floats(text, fields, ROAD_FORMS))
    elif head == "bump" and len(fields) <= 3:
        profile = BumpRoad(*_floats(text, fields, ROAD_FORMS))
    elif head == "iso8608" and 1 <= len(fields) <= 2:
        seed = 0
        if len(fields) == 2:
            try:
                seed = int(fields[1])
            except ValueError:
                raise InputError(f"road {text!r}: seed {fields[1]!r} "
                                 "is not an integer >= 0") from None
        profile = ISO8608Road(fields[0], seed)
    elif head == "csv" and rest:
        profile = CsvRoad(rest)
    else:
        raise InputError(f"road {text!r} not understood; allowed forms: {', '.join(ROAD_FORMS)}")
    if hull is None:
        hull = profile.default_hull()
    elif not isinstance(hull, Hull):
        hull = parse_hull(hull)
    if isinstance(profile, CsvRoad):
        check_csv_pitch(profile, hull)
    return profile, hull


def parse_hull(spec: str) -> Hull:
    """Parse a CLI hull string: `point`, `rigid` (L_c = 4.6 m), `rigid:LENGTH_M` or
    `suspended` (its parameters: the model file's [suspension] table)."""
    text = str(spec).strip()
    head, sep, rest = text.partition(":")
    head = head.lower()
    if head == "suspended" and not sep:
        return SuspendedHull()
    if head == "point" and not sep:
        return PointContactHull()
    if head == "rigid" and not sep:
        return RigidHull()
    if head == "rigid" and rest:
        try:
            length = float(rest)
        except ValueError:
            length = None
        if length is not None:
            return RigidHull(length)
    raise InputError(f"hull {text!r} not understood; allowed forms: {', '.join(HULL_FORMS)}")


# --------------------------------------------------------------------------- fragment


def on_fragment(profile: RoadProfile, frag, sampled: list | None = None) -> RoadProfile:
    """The profile as the fragment `frag` uses it: on its parameters (`parametric`) and,
    when `sampled` is a list and the profile can be sampled (an ISO 8608 road), as a
    `SampledRoad` on its inputs (appended to `sampled`)."""
    prof = profile.parametric(frag)
    if sampled is not None and isinstance(profile, ISO8608Road):
        prof = SampledRoad(prof, frag)
        sampled.append(prof)
    return prof


def road_source(name="road", profile=None, hull=None, sampled=False):
    """The road/hull disturbance fragment.

    The fragment prescribes the hull's pitch, rate and acceleration on its ROTATIONAL
    flange 'flange' exactly and gives SIGNAL ports 'a_n' (vertical trunnion acceleration
    [m/s^2]) and 'kappa' (hull pitch [rad]) to the unbalance torque (2.22).
    Parameters: speed [m/s]; amplitude [m] and wavelength [m] of the sine road (declared
    for every profile so one model file serves all; used by the sine only).
    `profile` is a RoadProfile or None for the sine built on those parameters.
    `sampled`: an ISO 8608 road under a rigid or suspended hull enters as sampled signals
    (`SampledRoad`, the fragment's attribute `sampled_road`) instead of its harmonic sum
    (the point contact keeps the sum: its acceleration is the road's third derivative).
    """

    from ..core import SIGNAL
    from ..core import time as t
    from .mechanics import MotionSource

    if isinstance(hull, SuspendedHull):
        from .suspension import suspended_hull
        if hull.spec is None:
            raise InputError("suspended hull: no suspension parameters (the model file's "
                             "[suspension] table)")
        return suspended_hull(name, profile, hull.spec, SineRoad, on_fragment, sampled)

    hl = hull if hull is not None or profile is None else profile.default_hull()
    # The point contact's acceleration is the road's third derivative, which the sampled
    # road's quintics do not match at the samples: it keeps the exact sum.
    _sampled = [] if sampled and not isinstance(hl, PointContactHull) else None

    def motion(frag):
        v = frag.parameter("speed", "m/s", doc="vehicle speed", bounds=(1e-6, 100 / 3.6))
        le = frag.parameter("amplitude", "m", doc="sine road amplitude", bounds=(0, 10))
        lam = frag.parameter("wavelength", "m", doc="sine road wavelength", bounds=(1e-3, 1e6))
        prof = on_fragment(profile, frag, _sampled) if profile is not None else \
            SineRoad(le, lam)
        m = hull_motion(prof, hl if hl is not None else prof.default_hull(), v, t)
        return {"theta": m["theta_h"], "omega": m["omega_h"], "alpha": m["alpha_h"],
                "a_n": m["a_n"], "height": m["y"]}

    frag = MotionSource(name, motion, doc=road_source.__doc__)
    frag.sampled_road = _sampled[0] if _sampled else None     # (motion ran in the constructor)
    a_n, kappa = frag.port("a_n", SIGNAL), frag.port("kappa", SIGNAL)
    frag.equation(a_n.value - frag.outputs["a_n"], "trunnion vertical acceleration")
    frag.equation(kappa.value - frag.outputs["theta"], "hull pitch")
    return frag
