"""Road profiles and hull-pitch models: physics checks, not snapshots."""

import json
import math

import casadi as ca
import numpy as np
import pytest

from barrel_ocp.components.road import (
    BumpRoad, CsvRoad, ISO8608Road, PointContactHull, RigidHull, SineRoad, hull_motion,
    parse_hull, parse_road, sine_amplitude_for_peak_hull_rate,
)
from barrel_ocp.errors import InputError

T = ca.SX.sym("t")
KMH = 1 / 3.6


def motion_function(profile, hull, speed):
    m = hull_motion(profile, hull, speed, T)
    names = ["theta_h", "omega_h", "alpha_h", "y", "a_n"]
    f = ca.Function("motion", [T], [m[k] for k in names], ["t"], names)
    return lambda t: {k: np.asarray(v).ravel() for k, v in f.call({"t": ca.DM(np.atleast_1d(t)).T}).items()}


def write_csv(path, rows, header="distance_m,height_m"):
    path.write_text(header + "\n" + "\n".join(",".join(str(c) for c in r) for r in rows) + "\n")
    return path


@pytest.fixture
def sine_csv(tmp_path):
    s = np.linspace(0.0, 60.0, 121)
    return write_csv(tmp_path / "sine_road.csv", zip(s, 0.05 * np.sin(2 * np.pi * s / 15.0))), s


# ------------------------------------------------------------------------- ISO 8608


def test_iso_variance_equals_band_integral_of_psd():
    road = ISO8608Road("C", seed=3)
    gd0, n0 = 256e-6, 0.1
    integral = gd0 * n0**2 * (1 / 0.011 - 1 / 2.83)  # integral of G_d(n0) (n/n0)^-2 dn
    assert road.variance() == pytest.approx(integral, rel=1e-9)
    assert road.band_variance() == pytest.approx(integral, rel=1e-12)
    # each harmonic uses its own bin width: the amplitudes follow sqrt(2 G_d(n_i) dn_i)
    assert np.allclose(road.amplitudes**2 / 2, road.psd(road.frequencies) * road.bandwidths)
    assert np.all(np.diff(np.log(road.frequencies)) == pytest.approx(math.log(2.83 / 0.011) / 200))


def test_iso_class_ratio_is_four_per_step():
    variances = [ISO8608Road(c, seed=1).variance() for c in "ABCDEFGH"]
    assert np.allclose(np.array(variances[1:]) / variances[:-1], 4.0)


def test_iso_empirical_psd_matches_in_octave_bands():
    road = ISO8608Road("B", seed=7)
    ds, n_samples = 0.1, 2**18  # 26 km, Nyquist 5 cycle/m > n_max
    height = road.evaluate(ds * np.arange(n_samples))
    assert np.var(height) == pytest.approx(road.variance(), rel=0.05)
    window = np.hanning(n_samples)
    spectrum = np.abs(np.fft.rfft(height * window)) ** 2 * 2 / (n_samples**2 * np.mean(window**2))
    freq = np.fft.rfftfreq(n_samples, ds)
    edges = 0.011 * 2.0 ** np.arange(9)  # eight octaves up to 2.8 cycle/m
    for lo, hi in zip(edges[:-1], edges[1:]):
        empirical = spectrum[(freq >= lo) & (freq < hi)].sum()
        expected = 64e-6 * 0.1**2 * (1 / lo - 1 / hi)
        assert empirical == pytest.approx(expected, rel=0.02), (lo, hi)


def test_iso_seed_reproducible_and_symbolic_matches_numeric():
    a, b, c = ISO8608Road("D", 5), ISO8608Road("D", 5), ISO8608Road("D", 6)
    s = np.linspace(0, 300, 57)
    assert np.array_equal(a.evaluate(s), b.evaluate(s))
    assert not np.allclose(a.evaluate(s), c.evaluate(s))
    x = ca.SX.sym("x")
    symbolic = ca.Function("y", [x], [a.height(x)])
    assert np.allclose(np.asarray(symbolic(ca.DM(s).T)).ravel(), a.evaluate(s), atol=1e-14)


def test_iso_parametric_road_is_one_code_for_every_seed_and_class():
    """As parameters of the road fragment (defaults: the realisation's phases and level),
    two classes and seeds give the same generated code, and each, at its defaults, the
    realisation's own heights."""
    from barrel_ocp.core import Fragment
    s = np.linspace(0, 300, 57)
    x = ca.SX.sym("x")
    codes = []
    for road in (ISO8608Road("B", 1), ISO8608Road("D", 7)):
        frag = Fragment("road", "")
        r = road.parametric(frag)
        ps = [v for v in frag.vars.values() if v.kind == "parameter"]
        assert len(ps) == road.n_harmonics + 1
        f = ca.Function("y", [x, ca.vertcat(*[v.sym for v in ps])], [r.height(x)])
        y = np.asarray(f(ca.DM(s).T, ca.DM([v.default for v in ps]))).ravel()
        assert np.allclose(y, road.evaluate(s), rtol=0, atol=1e-14 * road.variance() ** 0.5 * 100)
        gen = ca.CodeGenerator("y")
        gen.add(f)
        codes.append(gen.dump())
    assert codes[0] == codes[1]


# ----------------------------------------------------------- exact hull derivatives


def road_cases(tmp_path):
    s = np.linspace(0.0, 80.0, 161)
    csv_path = write_csv(tmp_path / "road.csv", zip(s, 0.04 * np.sin(2 * np.pi * s / 12.0) + 0.002 * s))
    return [
        (SineRoad(), PointContactHull(), 20 * KMH),
        (SineRoad(0.3, 20.0), RigidHull(), 40 * KMH),
        (BumpRoad(0.1, 10.0, 10.0), PointContactHull(), 5.0),
        (BumpRoad(0.1, 10.0, 10.0), RigidHull(), 5.0),
        (ISO8608Road("A", 2), PointContactHull(), 3.0),
        (ISO8608Road("C", 2), RigidHull(), 40 * KMH),
        (CsvRoad(csv_path), PointContactHull(), 5.0),
        (CsvRoad(csv_path), RigidHull(), 5.0),
    ]


def test_exact_derivatives_agree_with_central_differences(tmp_path):
    h = 2e-5  # truncation ~ (h omega)^2/6 with omega up to 2 pi 2.83 v (ISO band top)
    for profile, hull, speed in road_cases(tmp_path):
        motion = motion_function(profile, hull, speed)
        t = np.array([1.3, 2.1, 3.05, 4.4])  # bump: inside and outside, away from its ends
        m, plus, minus = motion(t), motion(t + h), motion(t - h)
        label = (profile.describe(), hull.describe())
        for value, integral in [("omega_h", "theta_h"), ("alpha_h", "omega_h")]:
            fd = (plus[integral] - minus[integral]) / (2 * h)
            assert np.allclose(m[value], fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(fd)) + 1e-12), label
        fd2 = (plus["y"] - 2 * m["y"] + minus["y"]) / h**2
        assert np.allclose(m["a_n"], fd2, rtol=1e-3, atol=1e-3 * np.max(np.abs(fd2)) + 1e-9), label


def test_symbolic_amplitude_and_speed():
    amplitude, speed = ca.SX.sym("le"), ca.SX.sym("v")
    m = hull_motion(SineRoad(amplitude), PointContactHull(), speed, T)
    f = ca.Function("f", [T, amplitude, speed], [m["omega_h"], m["a_n"]])
    k, v, le = 2 * np.pi / 100, 20 * KMH, 0.1
    t_peak = (np.pi / 2) / (k * v)  # slope zero, height at its crest
    omega, a_n = (float(x) for x in f(t_peak, le, v))
    assert omega == pytest.approx(-le * k**2 * v, rel=1e-12)
    assert a_n == pytest.approx(-le * (k * v) ** 2, rel=1e-12)


# ------------------------------------------------------------ sine and peak hull rate


@pytest.mark.parametrize("amplitude", [0.1, 2.0, 7.0])  # peak slope 0.006, 0.13, 0.44
def test_sine_point_contact_peak_rate(amplitude):
    v, wavelength = 20 * KMH, 100.0
    k = 2 * np.pi / wavelength
    motion = motion_function(SineRoad(amplitude, wavelength), PointContactHull(), v)
    t = np.linspace(0, wavelength / v, 20001)
    assert np.max(np.abs(motion(t)["omega_h"])) == pytest.approx(v * k**2 * amplitude, rel=1e-7)


@pytest.mark.parametrize("peak, speed_kmh", [(0.016, 20), (0.008, 40), (0.002, 10)])
def test_amplitude_for_peak_hull_rate_inverts(peak, speed_kmh):
    v = speed_kmh * KMH
    amplitude = sine_amplitude_for_peak_hull_rate(peak, v)
    motion = motion_function(SineRoad(amplitude), PointContactHull(), v)
    t = np.linspace(0, 100.0 / v, 40001)
    assert np.max(np.abs(motion(t)["omega_h"])) == pytest.approx(peak, rel=1e-7)


def test_amplitude_for_peak_hull_rate_errors():
    with pytest.raises(InputError, match="peak_rate_rad_s"):
        sine_amplitude_for_peak_hull_rate(-0.01, 5.0)
    with pytest.raises(InputError, match="allowed"):  # would need slope >= 1
        sine_amplitude_for_peak_hull_rate(1.0, 5.0)
    with pytest.raises(InputError, match="speed_m_s"):
        sine_amplitude_for_peak_hull_rate(0.01, 0.0)


# ---------------------------------------------------------------------- rigid hull


def test_rigid_hull_long_wave_follows_point_contact_half_length_ahead():
    v, contact = 40 * KMH, 4.6
    road = SineRoad(0.1, 100.0)
    point = motion_function(road, PointContactHull(), v)
    rigid = motion_function(road, RigidHull(contact), v)
    t = np.linspace(0, 20, 401)
    shifted = point(t + contact / 2 / v)  # rigid mid-point is L_c/2 ahead of s = v t
    amp = np.max(np.abs(shifted["theta_h"]))
    # chord over L_c vs slope at its middle: sinc(k L_c / 2) = 1 - 0.35 %
    assert np.max(np.abs(rigid(t)["theta_h"] - shifted["theta_h"])) < 0.004 * amp
    # mean of the end heights vs height at the middle: cos(k L_c / 2) = 1 - 1.0 %
    assert np.max(np.abs(rigid(t)["y"] - shifted["y"])) < 0.011 * 0.1


@pytest.mark.parametrize("ratio", [1.0, 0.5, 1.5, 3.0])  # L_c / wavelength
def test_rigid_hull_attenuation_follows_sinc(ratio):
    contact, v = 4.6, 5.0
    road = SineRoad(1e-3, contact / ratio)
    t = np.linspace(0, 4 * road.wavelength_m / v, 4001)
    point = np.max(np.abs(motion_function(road, PointContactHull(), v)(t)["theta_h"]))
    rigid = np.max(np.abs(motion_function(road, RigidHull(contact), v)(t)["theta_h"]))
    gain = abs(np.sinc(ratio))  # |sin(pi L_c/lambda) / (pi L_c/lambda)|
    assert rigid == pytest.approx(gain * point, rel=1e-4, abs=1e-12 * point)


def test_rigid_hull_starts_on_the_road():
    # at t = 0 the rear end is at s = 0 and the front at s = L_c
    road, hull = SineRoad(0.1, 100.0), RigidHull(4.6)
    m = motion_function(road, hull, 5.0)(0.0)
    y_front, y_rear = road.evaluate(4.6), 0.0
    assert m["theta_h"][0] == pytest.approx(math.asin((y_front - y_rear) / 4.6), rel=1e-12)
    assert m["y"][0] == pytest.approx((y_front + y_rear) / 2, rel=1e-12)


# ----------------------------------------------------------------------------- bump


def test_bump_zero_outside_peak_inside_and_smooth_at_ends():
    bump = BumpRoad(height_m=0.2, length_m=8.0, start_m=5.0)
    outside = np.r_[np.linspace(-20, 4.999, 50), np.linspace(13.001, 40, 50)]
    assert np.all(bump.evaluate(outside) == 0.0)
    assert bump.evaluate(9.0) == pytest.approx(0.2)
    assert np.all(bump.evaluate(np.linspace(5, 13, 101)) >= 0)
    x = ca.SX.sym("x")
    y = bump.height(x)
    d1 = ca.jacobian(y, x)
    d2 = ca.jacobian(d1, x)
    f = ca.Function("f", [x], [y, d1, d2])
    for edge in (5.0, 13.0):
        for side in (-1e-6, 1e-6):  # C1 (in fact C3): value, slope, curvature -> 0
            values = [float(v) for v in f(edge + side)]
            assert abs(values[0]) < 1e-20 and abs(values[1]) < 1e-14 and abs(values[2]) < 1e-8


# ------------------------------------------------------------------------------ CSV


def test_csv_interpolates_holds_flat_and_is_smooth(sine_csv):
    path, s = sine_csv
    road = CsvRoad(path)
    y = 0.05 * np.sin(2 * np.pi * s / 15.0)
    assert np.allclose(road.evaluate(s), y, atol=1e-12)
    mid = s[:-1] + 0.25
    assert np.allclose(road.evaluate(mid)[20:-20], 0.05 * np.sin(2 * np.pi * mid / 15.0)[20:-20], atol=1e-6)
    assert np.all(road.evaluate([-100.0, -1e4]) == y[0])
    assert np.allclose(road.evaluate([200.0, 1e4]), y[-1], atol=1e-15)
    x = ca.SX.sym("x")
    h = road.height(x)
    d = [h]
    for _ in range(3):
        d.append(ca.jacobian(d[-1], x))
    f = ca.Function("f", [x], d)
    for edge in (road._lo, road._hi):  # switch to the held end height: no visible jump
        below, above = (np.array([float(v) for v in f(edge + e)]) for e in (-1e-9, 1e-9))
        assert np.allclose(below[1:], above[1:], atol=1e-12) and below[0] == pytest.approx(above[0], abs=1e-12)


def test_csv_nonuniform_is_resampled(tmp_path):
    s = np.sort(np.r_[0.0, np.random.default_rng(0).uniform(0, 50, 80), 50.0])
    road = CsvRoad(write_csv(tmp_path / "uneven.csv", zip(s, 0.05 * np.sin(2 * np.pi * s / 20))))
    assert road.to_dict()["resampled"] is True
    assert np.allclose(road.evaluate(s), 0.05 * np.sin(2 * np.pi * s / 20), atol=2e-3)


@pytest.mark.parametrize("rows, header, message", [
    ([(0, 0), (1, "x"), (2, 0), (3, 0)], "distance_m,height_m", "row 3"),
    ([(0, 0), (1, 0), (2, 0)], "distance_m,height_m", "at least 4"),
    ([(0, 0), (1, 0), (1, 0), (3, 0)], "distance_m,height_m", "row 4.*strictly increasing"),
    ([(0, 0), (2, 0), (1, 0), (3, 0)], "distance_m,height_m", "row 4.*strictly increasing"),
    ([(0, 0), (1, "nan"), (2, 0), (3, 0)], "distance_m,height_m", "row 3.*NaN"),
    ([(0, 0, 1), (1, 0), (2, 0), (3, 0)], "distance_m,height_m", "row 2.*columns"),
    ([(0, 0), (1, 0), (2, 0), (3, 0)], "s,y", "header"),
])
def test_csv_errors_name_file_and_row(tmp_path, rows, header, message):
    path = write_csv(tmp_path / "bad_road.csv", rows, header)
    with pytest.raises(InputError, match=f"bad_road.csv.*{message}"):
        CsvRoad(path)


def test_csv_missing_file(tmp_path):
    with pytest.raises(InputError, match="no_such_road.csv.*not found"):
        CsvRoad(tmp_path / "no_such_road.csv")


# --------------------------------------------------------------------------- parsing


def test_parse_road_forms_and_default_hulls(sine_csv):
    path, _ = sine_csv
    profile, hull = parse_road("sine")
    assert isinstance(profile, SineRoad) and isinstance(hull, PointContactHull)
    assert profile.amplitude_m == 0.1 and profile.wavelength_m == 100.0
    profile, hull = parse_road("sine:0.2:50")
    assert (profile.amplitude_m, profile.wavelength_m) == (0.2, 50.0)
    profile, hull = parse_road("bump")
    assert isinstance(profile, BumpRoad) and isinstance(hull, RigidHull)
    profile, hull = parse_road("iso8608:c:12")
    assert (profile.road_class, profile.seed) == ("C", 12) and hull.contact_length_m == 4.6
    assert parse_road("iso8608:B")[0].seed == 0
    profile, hull = parse_road(f"csv:{path}")
    assert isinstance(profile, CsvRoad) and isinstance(hull, RigidHull)
    assert isinstance(parse_road("iso8608:A", hull="point")[1], PointContactHull)
    for p in (SineRoad(), SineRoad(ca.SX.sym("le")), BumpRoad(), ISO8608Road("E"), CsvRoad(path)):
        json.dumps(p.to_dict())
        assert isinstance(p.describe(), str) and p.describe()


@pytest.mark.parametrize("spec", ["", "square", "sine:abc", "sine:1:2:3", "iso8608", "iso8608:Z",
                                  "iso8608:C:x", "iso8608:C:-1", "csv:", "bump:1:0"])
def test_parse_road_errors(spec):
    with pytest.raises(InputError):
        parse_road(spec)


def test_parse_road_error_lists_forms():
    with pytest.raises(InputError, match="allowed forms: sine.*bump.*iso8608.*csv"):
        parse_road("gravel")


def test_parse_hull():
    assert isinstance(parse_hull("point"), PointContactHull)
    assert parse_hull("rigid").contact_length_m == 4.6
    assert parse_hull("Rigid:3.5").contact_length_m == 3.5
    for bad in ("", "tracked", "rigid:", "rigid:x", "point:2"):
        with pytest.raises(InputError, match="allowed forms: point, rigid, rigid:LENGTH_M, suspended"):
            parse_hull(bad)
    with pytest.raises(InputError, match="contact_length_m"):
        parse_hull("rigid:-1")


def test_hull_motion_rejects_bad_input():
    with pytest.raises(InputError, match="speed_m_s"):
        hull_motion(SineRoad(), PointContactHull(), -1.0, T)
    with pytest.raises(InputError, match="symbol"):
        hull_motion(SineRoad(), PointContactHull(), 1.0, 2.0)


# ------------------------------------------------------------------ the sampled road


def _sampled_motion(road, hull, speed, tg):
    """The road fragment with the sampled ISO road: (hull motion function of (t, u) at
    the fragment's defaults, input samples on `tg`, error bound)."""
    from barrel_ocp.components.road import road_source
    from barrel_ocp.core import time as t
    frag = road_source("road", road, hull, sampled=True)
    sr = frag.sampled_road
    ps = [v for v in frag.vars.values() if v.kind == "parameter"]
    vals = {v.name: v.default for v in ps}
    vals.update(speed=speed, amplitude=0.0, wavelength=100.0)   # (the sine's, unused)
    P = ca.vertcat(*[v.sym for v in ps])
    names = ["theta", "omega", "alpha", "a_n"]
    f = ca.Function("m", [t, ca.vertcat(*sr.symbols()), P], [frag.outputs[k] for k in names])
    cf = ca.Function("c", [P], [ca.vertcat(*[c[0] for c in sr.contacts]),
                                ca.vertcat(*[c[1] for c in sr.contacts])])
    pv = [vals[v.name] for v in ps]
    s0, v = (np.asarray(o).ravel() for o in cf(pv))
    U, bound = sr.samples(tg, list(zip(s0, v)), road.phases, road.gd_n0)
    return (lambda tt, k: np.array([float(o) for o in f(tt, U[k], pv)])), U, bound


def test_sampled_road_is_the_exact_hull_motion_between_samples():
    """The sampled ISO 8608 road (quintic Hermite per 1 ms interval and contact) gives the
    hull pitch, rate, acceleration and trunnion acceleration of the exact harmonic sum at
    the samples and anywhere between them, to far below the model's tolerances; the
    error bound it reports holds. (The accelerations are second derivatives of the
    interpolated heights: their error, about 3e-7 of their size on class B, falls as
    dt^4, the heights' as dt^6.)"""
    road, speed, hull = ISO8608Road("B", 3), 40 * KMH, RigidHull()
    tg = np.arange(0, 301) * 1e-3
    f, U, bound = _sampled_motion(road, hull, speed, tg)
    exact = motion_function(road, hull, speed)
    assert U.shape == (len(tg), 1 + 6 * 2)          # t_ref; front and rear contacts
    assert 0 < bound < 1e-9 * road.variance() ** 0.5
    rng = np.random.default_rng(0)
    for k in list(range(0, 300, 37)) + [299]:
        for frac in (0.0, rng.uniform(), 1.0):
            tt = tg[k] + frac * 1e-3
            got = f(tt, k)
            ref = exact(tt)
            want = np.array([ref[n][0] for n in ("theta_h", "omega_h", "alpha_h", "a_n")])
            tol = np.array([1e-12, 1e-9, 1e-5, 1e-5])   # rad, rad/s, rad/s^2, m/s^2
            assert np.all(np.abs(got - want) < tol), (k, frac, got, want)
    # the next interval's polynomial starts where this one ends (continuity, C2)
    assert np.allclose(f(tg[120], 119), f(tg[120], 120), rtol=1e-9, atol=1e-14)


def test_point_contact_keeps_the_exact_road():
    from barrel_ocp.components.road import road_source
    assert road_source("road", ISO8608Road("B", 0), PointContactHull(),
                       sampled=True).sampled_road is None


def test_sampled_road_refuses_a_grid_too_coarse_for_the_road():
    road, hull = ISO8608Road("C", 0), RigidHull()
    with pytest.raises(InputError, match="too long for the road"):
        _sampled_motion(road, hull, 100 * KMH, np.arange(0, 11) * 0.05)
