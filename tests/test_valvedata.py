"""Behaviour of barrel_ocp.data: loading datak, step windows, the synthetic record."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from scipy.optimize import brentq

from barrel_ocp import data as vd
from barrel_ocp.cli.main import main
from barrel_ocp.config import thesis
from barrel_ocp.errors import InputError

REPO = Path(__file__).resolve().parents[1]
SHIPPED = vd.example_path()
F63 = 1.0 - math.exp(-1.0)


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def generated():
    return vd.make_valve_data(seed=0)


@pytest.fixture(scope="module")
def datak(generated):
    return generated[0]


@pytest.fixture(scope="module")
def record(datak):
    return vd.record_from_array(datak, source="generated-seed-0")


def _digest(path: Path):
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.exists() else None


def _small_record(n=2000, step_at=None, h=1e-3):
    """A clean 1 kHz record: demand 0, then 1 mm from 0-based index `step_at`."""
    t = np.arange(n) * h
    d = np.zeros(n)
    if step_at is not None:
        d[step_at:] = 1.0
    x = np.zeros(n)
    return np.column_stack([t, x, d])


# ----------------------------------------------------------------------------- round trips


def test_mat_round_trip(tmp_path, datak):
    p = vd.write_datak(tmp_path / "datak.mat", datak)
    raw = scipy.io.loadmat(str(p))
    assert [k for k in raw if not k.startswith("__")] == ["datak"]
    assert raw["datak"].shape == datak.shape and raw["datak"].dtype == np.float64
    assert p.read_bytes()[:10] == b"MATLAB 5.0"
    rec = vd.load_datak(p)
    np.testing.assert_array_equal(rec.as_matrix(), datak)  # NaN == NaN here
    assert rec.source == str(p)
    assert rec.sample_s == pytest.approx(1e-3, rel=1e-9)
    assert rec.n == datak.shape[0]


def test_csv_round_trip(tmp_path, datak):
    p = vd.write_datak(tmp_path / "datak.csv", datak)
    assert p.read_text().splitlines()[0] == "time_s,position_mm,demand_mm"
    rec = vd.load_datak(p)
    np.testing.assert_array_equal(rec.as_matrix(), datak)


def test_hand_written_csv_with_header_and_nan(tmp_path):
    lines = ["time,pos,dem"] + [
        f"{k * 0.001:.3f},{'nan' if k == 50 else 0.01 * k},{0.25 if k >= 100 else 0}" for k in range(200)
    ]
    p = tmp_path / "hand.csv"
    p.write_text("\n".join(lines) + "\n")
    rec = vd.load_datak(p)
    assert rec.n == 200 and math.isnan(rec.position_mm[50])
    assert rec.demand_mm[100] == 0.25 and rec.sample_s == pytest.approx(1e-3)


def test_mat_with_nan_in_record_loads(tmp_path, datak):
    d = datak[:500].copy()
    d[10, 1] = np.nan
    d[11, 2] = np.inf
    p = tmp_path / "nan.mat"
    scipy.io.savemat(str(p), {"datak": d})
    rec = vd.load_datak(p)
    assert math.isnan(rec.position_mm[10]) and math.isinf(rec.demand_mm[11])


def test_shipped_file_is_the_seed0_generator_output(datak):
    assert SHIPPED.exists(), "barrel_ocp/data/datak.mat missing: barrel-ocp make-valve-data --out barrel_ocp/data/datak.mat"
    assert SHIPPED.stat().st_size < 5 * 1024 * 1024
    rec = vd.load_datak(SHIPPED)
    assert rec.as_matrix().shape == datak.shape
    np.testing.assert_allclose(rec.as_matrix(), datak, rtol=0, atol=1e-9, equal_nan=True)


# ----------------------------------------------------------------------------- load errors


def _mat(path, **variables):
    scipy.io.savemat(str(path), variables)
    return path


def _bad_cases(tmp_path, datak):
    good = datak[:1000].copy()
    cases = {}
    cases["missing"] = (tmp_path / "nope.mat", ["not found"])

    p = tmp_path / "garbage.mat"
    p.write_bytes(bytes(range(256)) * 8)
    cases["not_mat"] = (p, ["not a readable MATLAB v5 MAT file"])

    p = tmp_path / "garbage.bin"
    p.write_bytes(b"\x00\x01\x02" * 300)
    cases["not_mat_bin"] = (p, ["MAT"])

    p = tmp_path / "prose.mat"
    p.write_text("this is a text file, not data\nat all\n")
    cases["text_not_csv"] = (p, ["not a MAT file", "not a valid CSV"])

    p = tmp_path / "empty.mat"
    p.write_bytes(b"")
    cases["empty"] = (p, ["empty"])

    p = tmp_path / "v73.mat"
    hdr = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2024 HDF5 schema 1.00 ."
    p.write_bytes(hdr.ljust(128, b" ") + b"\x00" * 384 + b"\x89HDF\r\n\x1a\n" + b"\x00" * 512)
    cases["v73"] = (p, ["v7.3", "-v7", "savemat"])

    p = tmp_path / "hdf5.mat"
    p.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 1000)
    cases["hdf5"] = (p, ["v7.3", "-v7"])

    cases["no_datak"] = (_mat(tmp_path / "other.mat", foo=good, bar=np.eye(2)), ["no variable 'datak'", "bar", "foo"])
    cases["transposed"] = (_mat(tmp_path / "transposed.mat", datak=good.T), ["3 x 1000", "N x 3"])
    cases["two_cols"] = (_mat(tmp_path / "twocols.mat", datak=good[:, :2]), ["1000 x 2", "N x 3"])
    cases["char"] = (_mat(tmp_path / "char.mat", datak="hello"), ["'datak'", "numeric"])
    cases["too_short"] = (_mat(tmp_path / "short.mat", datak=good[:50]), ["50 rows", "too short"])

    d = good.copy()
    d[[300, 301], 0] = d[[301, 300], 0]
    cases["not_increasing"] = (_mat(tmp_path / "order.mat", datak=d), ["not strictly increasing", "row 302"])

    d = np.delete(good, 400, axis=0)
    cases["gap"] = (_mat(tmp_path / "gap.mat", datak=d), ["not uniformly sampled", "tolerance", "row"])

    d = good.copy()
    d[:, 0] += np.linspace(0, 1, d.shape[0]) ** 2 * 0.3  # jitter/chirp of the clock
    cases["nonuniform"] = (_mat(tmp_path / "chirp.mat", datak=d), ["not uniformly sampled", "tolerance"])

    d = good.copy()
    d[7, 0] = np.nan
    cases["nan_time"] = (_mat(tmp_path / "nantime.mat", datak=d), ["not finite", "row 8"])

    p = tmp_path / "bad.csv"
    p.write_text("t,x,d\n0,0,0\n0.001,abc,0\n")
    cases["csv_bad_value"] = (p, ["line 3"])

    p = tmp_path / "cols.csv"
    p.write_text("t,x,d\n" + "".join(f"{k / 1000},0\n" for k in range(200)))
    cases["csv_columns"] = (p, ["line 2", "3 expected"])

    p = tmp_path / "header.csv"
    p.write_text("t,x\n" + "".join(f"{k / 1000},0,0\n" for k in range(200)))
    cases["csv_header"] = (p, ["header", "3 expected"])
    return cases


CASE_NAMES = [
    "missing", "not_mat", "not_mat_bin", "text_not_csv", "empty", "v73", "hdf5", "no_datak",
    "transposed", "two_cols", "char", "too_short", "not_increasing", "gap", "nonuniform",
    "nan_time", "csv_bad_value", "csv_columns", "csv_header",
]


@pytest.mark.parametrize("case", CASE_NAMES)
def test_load_errors_are_one_line_input_errors(tmp_path, datak, case):
    path, must = _bad_cases(tmp_path, datak)[case]
    before = _digest(path)
    with pytest.raises(InputError) as ei:
        vd.load_datak(path)
    msg = str(ei.value)
    assert "\n" not in msg and "Traceback" not in msg
    assert str(path) in msg, msg
    for word in must:
        assert word in msg, f"{word!r} not in {msg!r}"
    assert _digest(path) == before  # unchanged (or still absent)


def test_every_error_case_is_tested(tmp_path, datak):
    assert set(_bad_cases(tmp_path, datak)) == set(CASE_NAMES)


# ----------------------------------------------------------------------------- writing


def test_write_refuses_to_overwrite(tmp_path, datak):
    p = vd.write_datak(tmp_path / "d.mat", datak[:1000])
    before = _digest(p)
    with pytest.raises(InputError) as ei:
        vd.write_datak(p, datak[:2000])
    assert str(p) in str(ei.value) and "overwrite" in str(ei.value)
    assert _digest(p) == before
    vd.write_datak(p, datak[:2000], overwrite=True)
    assert vd.load_datak(p).n == 2000


@pytest.mark.parametrize(
    "name, arr, word",
    [
        ("bad.xlsx", np.zeros((200, 3)), "suffix"),
        ("shape.mat", np.zeros((200, 4)), "N x 3"),
        ("time.mat", np.zeros((200, 3)), "not strictly increasing"),
    ],
)
def test_write_rejects_bad_input_and_leaves_nothing(tmp_path, name, arr, word):
    p = tmp_path / name
    with pytest.raises(InputError) as ei:
        vd.write_datak(p, arr)
    assert word in str(ei.value) and str(p) in str(ei.value)
    assert not p.exists()
    assert list(tmp_path.iterdir()) == []  # no temporary left behind


def test_write_output_is_reproducible(tmp_path, datak):
    a = vd.write_datak(tmp_path / "a.mat", datak)
    b = vd.write_datak(tmp_path / "b.mat", datak)
    assert a.read_bytes() == b.read_bytes()


def test_cli_refuses_existing_file_quickly(tmp_path, capsys):
    p = tmp_path / "x.mat"
    p.write_bytes(b"keep me")
    assert main(["make-valve-data", "--out", str(p)]) == 2
    err = capsys.readouterr().err
    assert "refusing to overwrite" in err and str(p) in err and err.count("\n") == 1
    assert p.read_bytes() == b"keep me"


# ----------------------------------------------------------------------------- thesis windows


def test_thesis_windows_have_listed_demands_and_start_right_after_a_step(record):
    wins = vd.thesis_windows(record)
    assert len(wins) == 16
    assert [w.start_sample for w in wins] == list(thesis.THESIS_WINDOW_STARTS)
    assert [w.demand_mm for w in wins] == list(thesis.THESIS_WINDOW_DEMANDS)
    assert [w.role for w in wins] == ["fit"] * 12 + ["check"] * 4
    d = record.demand_mm
    for w, level in zip(wins, thesis.THESIS_WINDOW_DEMANDS):
        assert w.usable, w.reason
        assert w.n == 1000 and w.start == w.start_sample - 1
        assert w.time_s[0] == pytest.approx((w.start_sample - 1) * 1e-3)
        # the step happens between samples start_sample-1 and start_sample (1-based):
        assert d[w.start - 1] == -level and d[w.start] == level  # from -I to +I
        assert w.step_mm == pytest.approx(2 * level)
        np.testing.assert_array_equal(w.demand_signal_mm, level)  # no other step inside
        # measured initial state: settled at the old level, hardly moving
        assert abs(w.x0_mm - (-level)) < 0.03
        assert abs(w.v0_mm_s) < 1.0
        # the spool has not yet left the old level at the step instant
        assert abs(w.position_mm[0] - w.x0_mm) < 0.03
        # and reaches the new level within the window (a full step response)
        assert abs(np.mean(w.position_mm[-200:]) - level) < 0.05 * abs(level) + 0.01


def test_thesis_windows_are_free_of_disturbances(record):
    wins = vd.thesis_windows(record, max_jump_mm=0.1)
    assert all(w.usable for w in wins), [w.reason for w in wins if not w.usable]
    for w in wins:
        assert np.all(np.isfinite(w.position_mm))


def test_thesis_windows_need_a_long_enough_1khz_record(datak):
    short = vd.record_from_array(datak[:59999], "short-rec")
    with pytest.raises(InputError) as ei:
        vd.thesis_windows(short)
    assert "short-rec" in str(ei.value) and "60000" in str(ei.value)
    d = datak.copy()
    d[:, 0] *= 2.0
    with pytest.raises(InputError) as ei:
        vd.thesis_windows(vd.record_from_array(d, "slow-rec"))
    assert "1 kHz" in str(ei.value)


def test_window_with_nan_is_marked_unusable(datak):
    d = datak.copy()
    d[14499, 1] = np.nan  # sample 14500 (1-based), inside the first window
    d[40500, 2] = np.inf  # inside the 40001 window, in the demand
    rec = vd.record_from_array(d, "nan-rec")
    wins = {w.start_sample: w for w in vd.thesis_windows(rec)}
    assert not wins[14001].usable and "14500" in wins[14001].reason and "NaN" in wins[14001].reason
    assert not wins[40001].usable and "demand" in wins[40001].reason
    assert sum(w.usable for w in wins.values()) == 14
    auto = {w.start_sample: w for w in vd.auto_windows(rec)}
    assert not auto[14001].usable and "14500" in auto[14001].reason


def test_no_usable_window_is_an_input_error(datak):
    d = datak.copy()
    d[:, 1] = np.nan
    rec = vd.record_from_array(d, "all-nan")
    for fn in (vd.thesis_windows, vd.auto_windows):
        with pytest.raises(InputError) as ei:
            fn(rec)
        assert "no usable window" in str(ei.value) and "all-nan" in str(ei.value)
    flat = vd.record_from_array(_small_record(3000), "flat")
    with pytest.raises(InputError, match="no usable window"):
        vd.auto_windows(flat)
    assert vd.auto_windows(flat, require_usable=False) == []


# ----------------------------------------------------------------------------- auto windows


def test_auto_windows_find_every_step_of_the_generated_record(record, generated):
    schedule = generated[1]["schedule"]
    changes = [s for s, _ in schedule[1:]]  # every level change, 1-based first sample
    wins = vd.auto_windows(record, window_s=1.0)
    assert [w.start_sample for w in wins] == changes
    levels = dict(schedule)
    for w in wins:
        assert w.demand_mm == levels[w.start_sample] and w.n == 1000
    by_start = {w.start_sample: w for w in wins}
    for tw in vd.thesis_windows(record):
        aw = by_start[tw.start_sample]  # all sixteen Appendix 1 windows are among them
        assert aw.demand_mm == tw.demand_mm and aw.usable
        np.testing.assert_array_equal(aw.position_mm, tw.position_mm)
        assert aw.x0_mm == tw.x0_mm and aw.v0_mm_s == tw.v0_mm_s
    # the generator's NaN dropouts fall inside two of the other windows
    unusable = {w.start_sample for w in wins if not w.usable}
    assert unusable == {24001, 57001}
    assert all("NaN" in by_start[s].reason for s in unusable)


def test_auto_windows_spike_check_flags_disturbed_windows(record):
    wins = {w.start_sample: w for w in vd.auto_windows(record, max_jump_mm=0.1)}
    for s1, spike in ((38001, 38400), (53001, 53500)):  # the generator's spikes
        assert not wins[s1].usable and "spike" in wins[s1].reason and str(spike) in wins[s1].reason
    assert all(wins[s].usable for s in thesis.THESIS_WINDOW_STARTS)


def test_auto_window_convention_on_a_hand_made_step():
    rec = vd.record_from_array(_small_record(3000, step_at=500), "hand")
    (w,) = vd.auto_windows(rec, window_s=0.5)
    assert w.start == 500 and w.start_sample == 501  # first sample holding the new demand
    assert w.time_s[0] == pytest.approx(0.5) and w.n == 500
    assert w.demand_mm == 1.0 and w.previous_demand_mm == 0.0 and w.step_mm == 1.0
    assert w.demand_signal_mm[0] == 1.0 and rec.demand_mm[w.start - 1] == 0.0


def test_auto_window_cut_by_record_end_is_unusable():
    rec = vd.record_from_array(_small_record(1200, step_at=700), "end")
    (w,) = vd.auto_windows(rec, window_s=1.0, require_usable=False)
    assert w.n == 500 and not w.usable and "only 500 of 1000" in w.reason


def test_auto_windows_merge_a_two_sample_step_and_ignore_small_wiggles():
    d = _small_record(4000)
    d[1000, 2] = 0.5
    d[1001:, 2] = 1.0  # a step spread over two samples
    d[:, 2] += 0.001 * np.sin(np.arange(4000))  # command ripple far below the threshold
    rec = vd.record_from_array(d, "ramp")
    (w,) = vd.auto_windows(rec)
    assert w.start == 1000 and w.demand_mm == pytest.approx(1.0, abs=0.002)


def test_start_state_is_estimated_from_samples_up_to_the_step():
    d = _small_record(3000, step_at=1000)
    t = d[:, 0]
    d[:, 1] = 0.1 + 2.0 * t  # a spool moving at 2 mm/s
    rec = vd.record_from_array(d, "moving")
    (w,) = vd.auto_windows(rec)
    assert w.x0_mm == pytest.approx(0.1 + 2.0 * t[1000], abs=1e-9)
    assert w.v0_mm_s == pytest.approx(2.0, rel=1e-6)


def test_auto_windows_rejects_a_bad_duration(record):
    with pytest.raises(InputError, match="window_s"):
        vd.auto_windows(record, window_s=-1.0)


# ----------------------------------------------------------------------------- generator


def _t63_from_roots(K, T):
    """Step response of K/(T s^2 + s + K) from its (real, distinct) roots, 63 % time."""
    disc = 1.0 - 4.0 * T * K
    assert disc > 0  # overdamped for the thesis values
    s1 = (-1.0 + math.sqrt(disc)) / (2 * T)
    s2 = (-1.0 - math.sqrt(disc)) / (2 * T)
    y = lambda t: 1 + (s2 * math.exp(s1 * t) - s1 * math.exp(s2 * t)) / (s1 - s2)  # noqa: E731
    return brentq(lambda t: y(t) - F63, 1e-6, 1.0), s1, s2


def test_nominal_model_step_time_from_roots():
    t63, s1, s2 = _t63_from_roots(thesis.VALVE_K_PER_S, thesis.VALVE_T_S)
    assert s1 == pytest.approx(-23.6, abs=0.1) and s2 == pytest.approx(-288.9, abs=0.5)
    assert 1 / abs(s1) < t63 < 1 / abs(s1) + 1 / abs(s2) + 1e-3  # dominant pole plus a bit
    assert vd.model_step_fraction_time(thesis.VALVE_K_PER_S, thesis.VALVE_T_S) == pytest.approx(t63, rel=1e-6)


def _clean_t63(amp):
    t = np.arange(1500) * 1e-3
    d = np.where(np.arange(t.size) >= 100, amp, -amp)
    x = vd.simulate_true_valve(t, d, x0_mm=-amp)
    return vd.step_fraction_time(t[100:] - t[100], x[100:], -amp, amp)


def test_true_valve_mid_amplitude_is_close_to_the_identified_model(record):
    t63_model, _, _ = _t63_from_roots(thesis.VALVE_K_PER_S, thesis.VALVE_T_S)
    assert _clean_t63(0.5) == pytest.approx(t63_model, rel=0.30)
    for w in vd.thesis_windows(record):  # also on the noisy record
        if abs(w.demand_mm) == 0.5:
            t63 = vd.step_fraction_time(w.t_rel_s, w.position_mm, w.x0_mm, w.demand_mm)
            assert t63 == pytest.approx(t63_model, rel=0.30), w.label


def _clean_peak_velocity_per_mm(amp):
    """Largest 1-ms velocity of a clean step from -amp to +amp, per mm of step [1/s]."""
    t = np.arange(1500) * 1e-3
    d = np.where(np.arange(t.size) >= 100, amp, -amp)
    x = vd.simulate_true_valve(t, d, x0_mm=-amp)
    return float(np.max(np.diff(x[100:])) / 1e-3 / (2 * amp))


def test_true_valve_large_steps_are_slower_than_small_ones(record):
    """The pilot-flow saturation slows the +-2 mm steps: a slightly later 63 % time and a
    lower peak velocity per mm of step than the smaller steps (a linear valve has the same
    for every amplitude).  The larger difference is in the fitted T (tests/test_identify.py,
    per-amplitude fits)."""
    t63 = {a: _clean_t63(a) for a in (0.25, 0.5, 1.0, 2.0)}
    assert t63[2.0] > 1.01 * max(t63[0.25], t63[0.5], t63[1.0]), t63
    assert t63[2.0] > 1.025 * t63[0.5], t63
    vel = {a: _clean_peak_velocity_per_mm(a) for a in (0.5, 2.0)}
    assert vel[2.0] < 0.96 * vel[0.5], vel
    by_amp = {}
    for w in vd.thesis_windows(record):
        t63w = vd.step_fraction_time(w.t_rel_s, w.position_mm, w.x0_mm, w.demand_mm)
        by_amp.setdefault(abs(w.demand_mm), []).append(t63w)
    for a in (0.25, 0.5, 1.0):  # also on the noisy record, every window
        assert min(by_amp[2.0]) > max(by_amp[a]), (a, by_amp)


def test_true_valve_calibration_table():
    """The parameters, 63 % times and peak velocities documented in `TrueValveParams`."""
    assert vd.TrueValveParams().as_dict() == pytest.approx({
        "K0_per_s": 22.5, "tau1_s": 0.0006, "tau2_s": 0.0028, "vmax_pos_mm_s": 150.0,
        "vmax_neg_mm_s": 140.0, "deadband_mm_s": 0.25, "deadband_position_mm": 0.25 / 22.5})
    assert vd.model_step_fraction_time() == pytest.approx(0.0460, abs=5e-5)
    table = {0.25: (46.3, 19.4), 0.5: (45.6, 19.5), 1.0: (45.6, 19.3), 2.0: (47.1, 18.2)}
    for amp, (t63_ms, vel) in table.items():
        assert _clean_t63(amp) * 1e3 == pytest.approx(t63_ms, abs=0.06), amp
        assert _clean_peak_velocity_per_mm(amp) == pytest.approx(vel, abs=0.06), amp


def test_generator_layout_and_description(generated):
    datak, desc = generated
    assert datak.shape == (65000, 3) and datak.dtype == np.float64
    assert desc["synthetic"] is True and desc["seed"] == 0
    t = datak[:, 0]
    assert t[0] == 0.0 and np.allclose(np.diff(t), 1e-3)
    assert np.isnan(datak[:, 1]).sum() == sum(e["n"] for e in desc["events"] if e["kind"] == "dropout:NaN") > 0
    assert np.all(np.isfinite(datak[:, 2])) and np.max(np.abs(datak[:, 2])) <= 7.0
    # LVDT noise about 0.005 mm RMS: in the settled second half of a quiet window
    w = vd.thesis_windows(vd.record_from_array(datak))[0]
    resid = w.position_mm[500:] - np.polyval(np.polyfit(w.t_rel_s[500:], w.position_mm[500:], 1), w.t_rel_s[500:])
    assert 0.0035 < np.std(resid) < 0.0065
    # disturbances exist outside the thesis windows
    assert np.nanmax(np.abs(np.diff(datak[:, 1]))) > 0.1


def test_generator_is_deterministic_per_seed(datak):
    other, _ = vd.make_valve_data(seed=1)
    np.testing.assert_array_equal(other[:, 0], datak[:, 0])
    np.testing.assert_array_equal(other[:, 2], datak[:, 2])
    assert not np.allclose(other[:, 1], datak[:, 1], equal_nan=True)
    # seed 0 again: identical to the module fixture, via the shipped file comparison above
    # and a direct short re-check of the noise-free valve
    t = np.arange(300) * 1e-3
    d = np.where(t >= 0.1, 1.0, 0.0)
    np.testing.assert_array_equal(vd.simulate_true_valve(t, d), vd.simulate_true_valve(t, d))
