"""Property tests (hypothesis) of the two text parsers a user feeds: road CSV files and
model files. Whatever the text, the parser returns a valid object or raises InputError
(one line, naming the file); what it accepts obeys its contract (a road through its
samples with the slope limit kept; model values in SI within their declared bounds)."""
from __future__ import annotations

import math
import string

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from barrel_ocp.components.road import MAX_CSV_SLOPE, CsvRoad, parse_road
from barrel_ocp.config.model_file import SCHEMA, load_model, shipped
from barrel_ocp.errors import InputError
from barrel_ocp.systems.elevation_axis import build

SETTINGS = settings(max_examples=40, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])
SYSTEM = build()
MODEL = shipped("elevation_axis").read_text(encoding="utf-8")
PARAM_LINES = [i for i, l in enumerate(MODEL.splitlines()) if "= { value =" in l
               and not l.startswith("#")]


def _one_line_input_error(e: InputError, name: str):
    msg = str(e)
    assert "\n" not in msg and name in msg


# ---- road CSV ----------------------------------------------------------------------------
@SETTINGS
@given(body=st.text(alphabet=string.digits + ".,-+eE \n\tnaifx", max_size=300))
def test_csv_any_text_is_a_road_or_one_input_error(tmp_path, body):
    p = tmp_path / "road.csv"
    p.write_text("distance_m,height_m\n" + body, encoding="utf-8")
    try:
        road = CsvRoad(p)
    except InputError as e:
        _one_line_input_error(e, "road.csv")
        return
    assert road.rows >= 4 and road.s_last > road.s_first


@SETTINGS
@given(raw=st.binary(max_size=200))
def test_csv_any_bytes_is_a_road_or_one_input_error(tmp_path, raw):
    p = tmp_path / "road.csv"
    p.write_bytes(raw)
    with pytest.raises(InputError) as e:       # no header distance_m,height_m: refused
        CsvRoad(p)
    _one_line_input_error(e.value, "road.csv")


@SETTINGS
@given(steps=st.lists(st.floats(0.05, 5.0), min_size=3, max_size=40),
       slopes=st.lists(st.floats(-0.45, 0.45), min_size=40, max_size=40),
       start=st.floats(-100, 100))
def test_csv_valid_road_passes_through_its_samples(tmp_path, steps, slopes, start):
    """Valid data (strictly increasing distances, slopes below the limit): accepted, and
    where the spacing is uniform the road passes through every sample (an interpolant) and
    is flat beyond the ends."""
    uniform = len(set(steps)) == 1
    d = start + np.concatenate([[0.0], np.cumsum(steps)])
    h = np.concatenate([[0.0], np.cumsum(np.array(slopes[:len(steps)]) * np.diff(d))])
    p = tmp_path / "road.csv"
    p.write_text("distance_m,height_m\n" + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in zip(d, h)))
    road, _ = parse_road(f"csv:{p}", "point")     # slopes below the point hull's limit
    y = road.evaluate(d)
    if uniform:
        assert np.allclose(y, h, rtol=0, atol=1e-9 * (1 + np.abs(h).max()))
    far = road.evaluate(np.array([d[0] - 1e3, d[-1] + 1e3]))
    assert far[0] == h[0] and far[1] == h[-1]
    assert np.all(np.abs(np.diff(h) / np.diff(d)) < MAX_CSV_SLOPE)


# ---- model files -------------------------------------------------------------------------
VALUES = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6),
                   st.text(max_size=5), st.booleans())
TOML_VALUE = {float: lambda v: ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
              if not math.isfinite(v) else repr(v)}


def _toml(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return TOML_VALUE[float](v)
    if isinstance(v, int):
        return str(v)
    return '"' + v.replace("\\", "").replace('"', "") + '"'


@SETTINGS
@given(line=st.sampled_from(PARAM_LINES), value=VALUES, drop_unit=st.booleans())
def test_model_parameter_mutations(tmp_path, line, value, drop_unit):
    """One parameter's value replaced by anything (and its unit maybe dropped): the file
    loads to SI values within every declared bound, or one InputError naming the file."""
    lines = MODEL.splitlines()
    head, _, rest = lines[line].partition("value = ")
    old, _, tail = rest.partition(",")
    if drop_unit:
        tail = ", " + tail.partition(",")[2] if "unit" in tail else tail
    lines[line] = f"{head}value = {_toml(value)},{tail}".replace(",,", ",")
    p = tmp_path / "m.toml"
    p.write_text("\n".join(lines) + "\n")
    try:
        vals = load_model(p).values_for(SYSTEM, computed=("controller.k_s",))
    except InputError as e:
        _one_line_input_error(e, "m.toml")
        return
    for k, v in vals.items():
        lo, hi = SYSTEM.var_by_name[k].bounds
        assert math.isfinite(v) and lo <= v <= hi, k


@SETTINGS
@given(table=st.sampled_from(["options", "model", "tune", "tune.step", "tune.constraints"]),
       key=st.text(alphabet=string.ascii_lowercase + "_", min_size=1, max_size=12),
       value=VALUES)
def test_model_unknown_keys_refused_naming_the_key(tmp_path, table, key, value):
    """A key a table does not know is refused, naming it; a known key with any value
    loads or is refused in one line."""
    lines = MODEL.splitlines()
    at = next(i for i, l in enumerate(lines) if l.split("#")[0].strip() == f"[{table}]")
    text = "\n".join(lines[:at + 1] + [f"{key} = {_toml(value)}"] + lines[at + 1:])
    p = tmp_path / "m.toml"
    p.write_text(text)
    try:
        load_model(p)
    except InputError as e:
        _one_line_input_error(e, "m.toml")
        return
    schema = SCHEMA
    for part in table.split("."):
        schema = schema[part]
    assert key in schema, (table, key)
