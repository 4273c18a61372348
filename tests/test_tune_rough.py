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
