"""The suspended hull (components/suspension.py): static sag, the linearised bounce and
pitch frequencies against the hand 2-DOF result, and the wheel-travel stops."""
import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from barrel_ocp.components.road import BumpRoad, SineRoad
from barrel_ocp.components.suspension import modes, read_suspension, suspended_hull
from barrel_ocp.config.model_file import load_model
from barrel_ocp.core import ROTATIONAL, SIGNAL, Fragment, HybridIntegrator, assemble
from barrel_ocp.errors import InputError


@pytest.fixture(scope="module")
def spec():
    return read_suspension(load_model("elevation_axis"))


def hull_system(spec, profile=None):
    """The hull alone: its port read by a probe that takes no torque."""
    top = Fragment("top")
    hull = top.add(suspended_hull("road", profile, spec, SineRoad))
    probe = top.add(Fragment("probe"))
    f = probe.port("flange", ROTATIONAL)
    probe.equation(f.tau, "no load")
    a, k = probe.port("a_n", SIGNAL), probe.port("kappa", SIGNAL)
    top.connect(hull.ports["flange"], f)
    top.connect(hull.ports["a_n"], a)
    top.connect(hull.ports["kappa"], k)
    return assemble(top)


def params(system, spec, speed=5.0):
    vals = spec.values("road")
    vals.update({"road.speed": speed, "road.amplitude": 0.0, "road.wavelength": 100.0})
    return system.param_vector(vals)


def x0_of(system, **kw):
    x = np.zeros(len(system.state_names))
    for k, v in kw.items():
        x[system.state_names.index(f"road.body.{k}")] = v
    return x


def test_static_sag_is_weight_over_total_rate(spec):
    s = hull_system(spec)
    sag = spec.sprung_mass * spec.g / (spec.stations * spec.sides * spec.wheel_rate)
    r = HybridIntegrator(s, 0.01, rtol=1e-10, atol=1e-12).run(
        15.0, x0=x0_of(s, z=-0.8 * sag, theta=0.01), params=params(s, spec))
    assert not r.events                       # within travel: every station in contact
    z, th = r.value("road.body.z"), r.value("road.body.theta")
    np.testing.assert_allclose(z[-1], -sag, rtol=1e-6)
    assert abs(th[-1]) < 1e-8
    np.testing.assert_allclose(spec.static_compression(), sag, rtol=1e-12)


def test_linearised_frequencies_match_hand_two_dof(spec):
    x = spec.positions()
    k = spec.sides * spec.wheel_rate
    # undamped: bounce and pitch decouple (stations symmetric about the centre of mass)
    f_b = math.sqrt(spec.stations * k / spec.sprung_mass) / (2 * math.pi)
    f_p = math.sqrt(k * np.sum(x**2) / spec.pitch_inertia) / (2 * math.pi)
    for sp in (dataclasses.replace(spec, damped=()), spec):
        s = hull_system(sp)
        mm = s.mode_model()
        from barrel_ocp.core import time as t
        A = ca.Function("A", [t, s.x, s.p], [ca.jacobian(mm.exprs["xdot"], s.x)])
        sag = sp.static_compression()
        lam = np.linalg.eigvals(np.array(A(0.0, x0_of(s, z=-sag), params(s, sp))))
        lam = lam[lam.imag > 0]
        got = sorted(np.abs(lam) / (2 * math.pi))
        ref = sorted(m["frequency_hz"] for m in modes(sp)["modes"])
        np.testing.assert_allclose(got, ref, rtol=1e-9)
        zeta = sorted(-lam.real / np.abs(lam))
        np.testing.assert_allclose(zeta, sorted(m["damping_ratio"] for m in modes(sp)["modes"]),
                                   rtol=1e-9, atol=1e-12)
        if not sp.damped:
            np.testing.assert_allclose(got, sorted([f_b, f_p]), rtol=1e-9)
            assert max(zeta) < 1e-12
        else:
            assert min(zeta) > 0.1


def test_wheel_stop_engages_when_travel_is_exceeded(spec):
    # A 0.4 m bump 1 m long at 20 km/h: the wheel passes it in 0.18 s, far quicker than
    # the hull responds, so the front station's compression rises past its 0.28 m jounce
    # travel; on a 0.2 m bump it stays within travel.
    v = 20 / 3.6
    hits = {}
    for h in (0.2, 0.4):
        s = hull_system(spec, BumpRoad(h, 1.0, 6.0))
        sag = spec.static_compression()
        r = HybridIntegrator(s, 1e-3, rtol=1e-9, atol=1e-11).run(
            1.5, x0=x0_of(s, z=-sag), params=params(s, spec, v))
        hits[h] = [e for e in r.events if e.guard == "road.wheel1.jounce_stop"]
        if hits[h]:
            e = hits[h][0]
            i = s.state_names
            z = e.x_before[i.index("road.body.z")]
            th = e.x_before[i.index("road.body.theta")]
            y = BumpRoad(h, 1.0, 6.0).evaluate(v * e.t + spec.positions()[0] - spec.positions()[-1])
            c = y - (z + spec.positions()[0] * math.sin(th))
            np.testing.assert_allclose(c, sag + spec.jounce_travel, atol=1e-7)
            c_max = r.value("road.wheel1.c").max()
            assert c_max > sag + spec.jounce_travel
    assert not hits[0.2] and hits[0.4]


def test_bad_suspension_table_is_refused(tmp_path):
    text = load_model("elevation_axis").path
    src = open(text).read().replace("rebound_travel = { value = 100.0", "rebound_travel = { value = 300.0")
    p = tmp_path / "m.toml"
    p.write_text(src)
    with pytest.raises(InputError, match="rebound_travel"):
        read_suspension(load_model(str(p)))
    p.write_text(src.replace("stop_rate =", "stop_rat ="))
    with pytest.raises(InputError, match="did you mean 'stop_rate'"):
        read_suspension(load_model(str(p)))


def test_gyro_noise_has_its_angle_random_walk_and_bias_instability():
    """The noise realisation's two IEEE 952 terms: the integrated white part spreads as
    N sqrt(T); the flicker part's Allan deviation sits at 0.664 B; a seed repeats."""
    from barrel_ocp.components.sensors import GyroNoise
    N, B, dt = 3.6e-5, 4.8e-6, 2e-3
    t = np.arange(0.0, 60.0, dt)
    ratios, allan = [], []
    for seed in (0, 1):
        n = GyroNoise(seed, f_max=100.0, n_harmonics=200)   # the band that matters at 1 s
        th = np.cumsum(n.evaluate(t, N, 0.0)) * dt
        k = int(1.0 / dt)
        ratios.append(np.std(th[k:] - th[:-k]) / (N * 1.0))
        avg = n.evaluate(t, 0.0, B).reshape(-1, k).mean(axis=1)     # 1 s averages
        allan.append(np.sqrt(0.5 * np.mean(np.diff(avg) ** 2)) / B)
    np.testing.assert_allclose(np.mean(ratios), 1.0, rtol=0.05)
    np.testing.assert_allclose(np.mean(allan), math.sqrt(2 * math.log(2) / math.pi), rtol=0.2)
    np.testing.assert_array_equal(GyroNoise(4).evaluate(t[:100], N, B),
                                  GyroNoise(4).evaluate(t[:100], N, B))
    assert not np.array_equal(GyroNoise(4).evaluate(t[:100], N, B),
                              GyroNoise(5).evaluate(t[:100], N, B))


def test_sampled_gyro_noise_is_the_noise_between_its_samples():
    """The noise as sampled quintics (`SampledNoise`, 1 ms grid): at the grid points it is
    the harmonic sum and its first two derivatives; midway and at random instants it is
    within its bound (h^6 max|n^(6)| / 46080), which is below 2e-3 of the noise's size."""
    from barrel_ocp.components.sensors import GyroNoise, SampledNoise
    from barrel_ocp.components.sources import horner
    from barrel_ocp.core import Fragment
    n = GyroNoise(7)
    sn = SampledNoise(n, Fragment("g"))
    tg = np.arange(0.0, 0.5 + 1e-12, 1e-3)
    U, (bw, bb) = sn.samples(tg)
    assert U.shape == (len(tg), 13)
    rng = np.random.default_rng(1)
    k = rng.integers(0, len(tg) - 1, 300)
    tau = np.concatenate([np.zeros(20), np.full(20, 5e-4), rng.uniform(0, 1e-3, 260)])
    for col, (N, B), bound in ((slice(1, 7), (1.0, 0.0), bw), (slice(7, 13), (0.0, 1.0), bb)):
        got = horner(list(U[k, col].T), tau)
        exact = n.evaluate(tg[k] + tau, N, B)
        assert np.abs(got - exact).max() <= bound
        assert np.abs(got[:20] - exact[:20]).max() < 1e-12 * np.abs(exact).max()
        assert bound < 2e-3 * np.abs(n.evaluate(tg, N, B)).max()
    assert np.array_equal(U[:-1, 0], tg[:-1]) and np.array_equal(U[-1], U[-2])


def test_axis_with_sampled_gyro_noise_runs_as_with_its_harmonic_sum():
    """The axis at 40 km/h with noisy gyros, the noise sampled (the default) and as its
    harmonic sum: the same events, the error within 1e-4 of its peak (the samples'
    bound in the stats is 1e-6 rad/s, about 1e-3 of the noise at 300 Hz, which the 30 Hz
    gyro divides by 100). The RK4 step resolves the noise's top line (omega h <= 0.5), so
    few intervals need the half steps (at the 0.5 ms of noiseless runs: 40 %)."""
    from barrel_ocp.jobs.simulate import road_overrides
    from barrel_ocp.systems.elevation_axis import ElevationAxis
    runs = []
    for sampled in (True, False):
        ax = ElevationAxis(integrator="rk4", gyro_noise=2, sampled_noise=sampled)
        assert bool(ax.system.sampled_noise) == sampled
        r = ax.run(1.0, road_overrides(ax, 40.0, None))
        runs.append((r, r.value("barrel.flange.phi") - r.value("reference.theta_ref")))
    (ra, ea), (rb, eb) = runs
    assert 0 < ra.stats["gyro_barrel_noise_sample_error_bound_rad_s"] < 1e-5
    assert ra.stats["rk4_step_s"] * 2 * math.pi * 300.0 <= 0.5
    assert ra.stats["rk4_half_step_intervals"] < 0.05 * (len(ra.t) - 1)
    assert [(e.guard, e.mode_after) for e in ra.events] == [(e.guard, e.mode_after) for e in rb.events]
    assert np.abs(ea - eb).max() < 1e-4 * np.abs(eb).max()


def test_axis_on_a_long_sine_follows_the_road_quasi_statically():
    """On the Appendix 3 sine (100 m at 40 km/h: 0.11 Hz, far below the 0.8 Hz pitch
    mode) the suspended hull pitches as a rigid hull over its first to last station, and
    the barrel starts on target (the hull starts at rest on the road, moving with it)."""
    from barrel_ocp.systems.elevation_axis import ElevationAxis
    ax = ElevationAxis(road="sine", hull="suspended", integrator="cvodes", dither=False)
    v = 40 / 3.6
    r = ax.run(2.0, {"road.speed": v})
    span = ax.hull.spec.spacing * (ax.hull.spec.stations - 1)
    k = 2 * math.pi / ax.values["road.wavelength"]
    le = ax.values["road.amplitude"]
    rigid = np.arcsin(le * (np.sin(k * (v * r.t + span)) - np.sin(k * v * r.t)) / span)
    th = r.value("road.theta")
    assert np.max(np.abs(th - rigid)) < 0.05 * np.max(np.abs(rigid))
    assert abs(r.value("barrel.flange.phi")[0]) < 1e-9
    np.testing.assert_allclose(r.value("road.omega")[0], np.gradient(th, r.t)[0], rtol=0.05)


def test_rate_spectrum_splits_the_power_of_two_tones():
    """Two tones of amplitudes 1 and 2 at 1 and 10 Hz: a fifth of the power lies below 3 Hz."""
    from barrel_ocp.analysis.metrics import rate_spectrum
    t = np.arange(0.0, 22.0, 1e-3)
    w = np.sin(2 * math.pi * 1.0 * t) + 2 * np.sin(2 * math.pi * 10.0 * t)
    s = rate_spectrum(t, w, settle_s=2.0, split_hz=3.0)
    np.testing.assert_allclose(s["fraction_below"], 0.2, atol=2e-3)
    assert s["median_hz"] == pytest.approx(10.0, abs=0.5)


def test_suspended_hull_on_another_road_seed_by_parameters_is_that_seeds_run():
    """An ISO 8608 seed is a set of parameter values of one model, through the suspended
    hull too (its wheels' road heights and its quasi-static start): the axis built on seed
    3, run with seed 4's phases, gives the run of an axis built on seed 4."""
    from barrel_ocp.components.road import parse_road
    from barrel_ocp.jobs.simulate import simulate
    from barrel_ocp.systems.elevation_axis import ElevationAxis
    ax = ElevationAxis(road="iso8608:C:3", hull="suspended", integrator="cvodes")
    other = parse_road("iso8608:C:4")[0]
    assert ax.profile.same_grid(other)
    ax.values.update({f"road.{k}": v for k, v in other.parameter_values().items()})
    ax.profile = other
    mine = simulate(40, 0.3, axis=ax, settle_s=0.1, integrator="cvodes").summary
    own = simulate(40, 0.3, road="iso8608:C:4", hull="suspended", settle_s=0.1,
                   integrator="cvodes").summary
    assert mine["events"]["count"] == own["events"]["count"]
    for k in ("peak_mrad", "rms_mrad"):
        assert mine["metrics"][k] == pytest.approx(own["metrics"][k], rel=1e-9)
