"""Rough-road tuning objectives: ISO 8608 road cases with a hull, and the damping
constraint's parameter variants (jobs/tune.py)."""
import types

import pytest

from barrel_ocp.errors import InputError
from barrel_ocp.jobs.tune import Damping, load_objective


def test_shipped_rough_objective_reads():
    o = load_objective("elevation_axis", "tune_rough")
    assert {c.road.split(":")[1] for c in o.cases} <= {"B", "C"}
    assert all(c.hull == "suspended" and 20 <= c.speed_kmh <= 40 for c in o.cases)
    assert o.robust == {"cylinder.beta": 0.2, "barrel.J": 0.2, "joint.T_c": 0.2}
    assert o.min_damping == 0.05 and o.overshoot_max == 0.15


@pytest.mark.parametrize("case, message", [
    ('road = "iso8608:Q"', "road_class"),
    ('hull = "suspended"', "hull needs a road"),
    ('road = "iso8608:C:1"\npeak_hull_rate = 0.01', "peak_hull_rate needs the sine road"),
])
def test_bad_road_cases_are_refused(tmp_path, case, message):
    p = tmp_path / "obj.toml"
    p.write_text(f"[tune]\nfree = [\"pos_kp\"]\n[tune.bounds]\npos_kp = [1.0, 10.0]\n"
                 f"[[tune.cases]]\nname = \"x\"\nspeed_kmh = 40.0\n{case}\n")
    with pytest.raises(InputError, match=message):
        load_objective("elevation_axis", str(p))


def test_robust_spread_names_a_known_parameter(tmp_path):
    p = tmp_path / "obj.toml"
    p.write_text("[tune]\nfree = [\"pos_kp\"]\n[tune.bounds]\npos_kp = [1.0, 10.0]\n"
                 "[tune.robust]\n\"valve.K\" = 0.2\n[[tune.cases]]\nspeed_kmh = 40.0\n")
    with pytest.raises(InputError, match="cannot be spread"):
        load_objective("elevation_axis", str(p))


def test_damping_variants_are_the_nominal_and_every_corner():
    axis = types.SimpleNamespace(values={"cylinder.beta": 1.0e9, "barrel.J": 500.0,
                                         "joint.T_c": 50.0})
    d = Damping(axis, {"cylinder.beta": 0.2, "barrel.J": 0.2, "joint.T_c": 0.2})
    assert d.variants[0] == {} and len(d.variants) == 9
    corners = {tuple(sorted(v.items())) for v in d.variants[1:]}
    assert len(corners) == 8
    for v in d.variants[1:]:
        assert {round(v["cylinder.beta"] / 1e9, 9), round(v["barrel.J"] / 500, 9),
                round(v["joint.T_c"] / 50, 9)} <= {0.8, 1.2}


def test_damping_start_moves_an_unstable_corner_onto_the_constraint():
    """Table 2's loop is unstable on the soft, heavy corner of the rough objective's spread;
    the damping start (linearised loops only) moves the gains to where every variant has
    at least the constraint's damping, and leaves a start that meets it where it is."""
    import numpy as np
    from barrel_ocp.jobs.tune import damping_start, prepare
    obj, base, g0, _ = prepare(objective="tune_rough")
    assert obj.damping_first
    d = Damping(base, obj.robust)
    lo = np.array([obj.bounds[k][0] for k in obj.free])
    hi = np.array([obj.bounds[k][1] for k in obj.free])
    tuner = types.SimpleNamespace(free=obj.free, lo=lo, hi=hi, damping=d,
                                  gains=lambda z: {**g0, **dict(zip(obj.free, lo + z * (hi - lo)))})
    z0 = (np.array([g0[k] for k in obj.free]) - lo) / (hi - lo)
    assert min(z for _, z in d.per_variant(g0)) < 0          # unstable somewhere
    z1 = damping_start(tuner, z0, obj.min_damping, lambda m: None)
    assert np.all((0 <= z1) & (z1 <= 1))
    worst = min(z for _, z in d.per_variant(tuner.gains(z1)))
    assert worst >= obj.min_damping
    assert damping_start(tuner, z1, obj.min_damping, lambda m: None) is z1
