"""Bad and harsh input through the command line, as a new user meets it: every refused
run ends with exit 2 (bad input) or 3 (numerical trouble), exactly one line on stderr that
names the problem and the file or option, no traceback, no output written (no out
directory, not even an empty one) and the input files unchanged.

The cases run `barrel_ocp.cli.main` (the function) in-process from a scratch directory; each is refused
before any integration, so they are quick."""
from __future__ import annotations

import contextlib
import hashlib
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from barrel_ocp.cli import main
from barrel_ocp.config.model_file import shipped

MODEL = shipped("elevation_axis").read_text(encoding="utf-8")


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def refused(tmp_path, capsys, monkeypatch, argv, *, code=2, mentions=(), files=()):
    """Run the CLI in tmp_path, which then holds only `files` (unchanged); assert the exit
    code, one stderr line naming `mentions`, no traceback, nothing on stdout."""
    monkeypatch.chdir(tmp_path)
    before = {f: _digest(tmp_path / f) for f in files}
    rc = main(argv)
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert rc == code, err
    assert len(lines) == 1, err
    assert "Traceback" not in err and "error:" in lines[0]
    for m in mentions:
        assert m.lower() in lines[0].lower(), (m, lines[0])
    assert out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(files), "left outputs behind"
    assert {f: _digest(tmp_path / f) for f in files} == before
    return lines[0]


def model_with(tmp_path, old, new, name="model.toml", count=1):
    """The shipped model file with `old` replaced by `new` (`count` times, checked)."""
    assert MODEL.count(old) >= count, old
    text = MODEL.replace(old, new) if new is not None else MODEL
    (tmp_path / name).write_text(text, encoding="utf-8")
    return name


SIM = ["simulate", "--speed", "40", "--duration", "3", "--no-plots", "--out", "out"]


# ---- defect 1: CSV roads -----------------------------------------------------------------
def test_latin1_csv_refused(tmp_path, capsys, monkeypatch):
    (tmp_path / "road.csv").write_bytes("distance_m,height_m\n0,0\n1,0\n2,0\n3,0\n# Höhe\n"
                                        .encode("latin-1"))
    refused(tmp_path, capsys, monkeypatch, SIM + ["--road", "csv:road.csv"],
            mentions=("road.csv", "UTF-8"), files=("road.csv",))


def test_csv_slope_beyond_limit_refused(tmp_path, capsys, monkeypatch):
    """Huge heights (1 km bumps on 1 m spacing) used to pitch the hull by NaN: the pitch
    the hull would take on the rows is checked against its limit, for either hull."""
    rows = "".join(f"{s},{1000.0 * (s % 2)}\n" for s in range(10))
    (tmp_path / "road.csv").write_text("distance_m,height_m\n" + rows)
    for hull in ("point", "rigid"):
        refused(tmp_path, capsys, monkeypatch, SIM + ["--road", "csv:road.csv", "--hull", hull],
                mentions=("road.csv", "pitch sine", "< 0.5", hull), files=("road.csv",))


# ---- defect 5: model files ---------------------------------------------------------------
MODEL_CASES = {
    "empty file": ("", "", ("model.toml", "empty")),
    "beta missing": (None, None, ("no value", "cylinder.beta")),
    "no [parameters]": ("[parameters.", "[params.", ("unknown table", "parameters")),
    "rho = 0": ("rho = { value = 890.0,", "rho = { value = 0,", ("valve.rho", "> 0")),
    "rtol = -1": ("rtol = 1e-6 ", "rtol = -1 ", ("options.rtol", "[1e-14, 0.1]")),
    "rtol = abc": ("rtol = 1e-6 ", 'rtol = "abc" ', ("options.rtol", "not a finite number")),
    "settle_s = abc": ("settle_s = 2.0", 'settle_s = "abc"', ("options.settle_s", "not a finite number")),
    "p_s without unit": ('p_s = { value = 70.0, unit = "bar",', "p_s = { value = 70.0,",
                         ("valve.p_s", "no unit", "Pa")),
    "option typo": ('road = "sine" ', 'rod = "bump" ', ("options.rod", "did you mean 'road'")),
    # (road is a tune case's key since rough-road tuning; a misspelt one is refused)
    "tune case road": ('name = "20kmh_appendix3"\n', 'name = "20kmh_appendix3"\nrod = "iso8608:E"\n',
                       ("tune.cases[0].rod", "did you mean 'road'")),
    "Cd = 0": ("Cd = { value = 0.625,", "Cd = { value = 0,", ("valve.Cd", "> 0")),
    "parameter typo": ("[parameters.valve]\nK = {", "[parameters.valve]\nKk = {",
                       ("valve.Kk", "did you mean 'valve.K'")),
}


@pytest.mark.parametrize("case", list(MODEL_CASES))
def test_model_file_refused(case, tmp_path, capsys, monkeypatch):
    old, new, mentions = MODEL_CASES[case]
    if case == "empty file":
        (tmp_path / "model.toml").write_text("")
    elif old is None:                     # delete the line of beta
        text = "\n".join(l for l in MODEL.splitlines() if not l.startswith("beta ="))
        (tmp_path / "model.toml").write_text(text)
    else:
        model_with(tmp_path, old, new, count=1)
    refused(tmp_path, capsys, monkeypatch, SIM + ["--model", "model.toml"],
            mentions=("model.toml",) + tuple(mentions), files=("model.toml",))


def test_friction_case_value_refused(tmp_path, capsys, monkeypatch):
    text = shipped("friction_testbed").read_text()
    (tmp_path / "bed.toml").write_text(text.replace("A_T = 1.0\n", 'A_T = "x"\n', 1))
    refused(tmp_path, capsys, monkeypatch, ["friction-cases", "--model", "bed.toml", "--out", "o"],
            mentions=("bed.toml", "cases[0].A_T", "not a finite number"), files=("bed.toml",))


def test_tune_case_option_refused(tmp_path, capsys, monkeypatch):
    name = model_with(tmp_path, 'name = "20kmh_appendix3"\n',
                      'name = "20kmh_appendix3"\nrod = "iso8608:E"\n')
    refused(tmp_path, capsys, monkeypatch, ["tune", "--model", name, "--out", "o"],
            mentions=(name, "tune.cases[0].rod", "did you mean 'road'"), files=(name,))


def test_tune_case_road_without_a_known_class_refused(tmp_path, capsys, monkeypatch):
    """A tune case's road is checked before any run: an ISO 8608 class that does not exist."""
    name = model_with(tmp_path, 'name = "20kmh_appendix3"\n',
                      'name = "20kmh_appendix3"\nroad = "iso8608:Q"\n')
    refused(tmp_path, capsys, monkeypatch, ["tune", "--model", name, "--out", "o"],
            mentions=(name, "road_class"), files=(name,))


# ---- gains files -------------------------------------------------------------------------
def test_gains_file_with_parameters_refused(tmp_path, capsys, monkeypatch):
    (tmp_path / "g.toml").write_text('[gains]\nvel_kp = 1.0\n[parameters.valve]\n'
                                     'K = { value = 1, unit = "1/s" }\n')
    refused(tmp_path, capsys, monkeypatch, SIM + ["--gains", "g.toml"],
            mentions=("g.toml", "[parameters]"), files=("g.toml",))


def test_negative_gain_names_the_gains_file(tmp_path, capsys, monkeypatch):
    (tmp_path / "g.toml").write_text("[gains]\nvel_kp = -1.0\n")
    line = refused(tmp_path, capsys, monkeypatch, SIM + ["--gains", "g.toml"],
                   mentions=("g.toml", "vel_kp", "range"), files=("g.toml",))
    assert "elevation_axis.toml" not in line


# ---- defect 6: sizes ---------------------------------------------------------------------
@pytest.mark.parametrize("argv, mentions", [
    (["simulate", "--speed", "40", "--duration", "inf"], ("--duration", "positive")),
    (["simulate", "--speed", "40", "--duration", "1e9"], ("--duration", "at most", "1000 s")),
    (["friction-cases", "--duration", "1e9"], ("--duration", "at most")),
    (["friction-cases", "--duration", "inf"], ("--duration", "positive")),
    (["identify", "--data", "example", "--method", "grid",
      "--grid", "1:1e-9:100,0.002:0.0002:0.004"], ("--grid", "larger than")),
])
def test_sizes_refused_with_the_limit(argv, mentions, tmp_path, capsys, monkeypatch):
    refused(tmp_path, capsys, monkeypatch, argv + ["--out", "o", "--no-plots"], mentions=mentions)


# ---- defect 7: identify ------------------------------------------------------------------
def _record(tmp_path, name, fn):
    d = scipy.io.loadmat(Path(__file__).parents[1] / "barrel_ocp" / "data" / "datak.mat")["datak"]
    d = fn(d.copy())
    scipy.io.savemat(tmp_path / name, {"datak": d})
    return name


@pytest.mark.parametrize("name, change", [
    ("constant.mat", lambda d: np.column_stack([d[:, 0], np.full(len(d), 0.5), d[:, 2]])),
    ("inverted.mat", lambda d: np.column_stack([d[:, 0], -d[:, 1], d[:, 2]])),
])
def test_identify_meaningless_fit_is_numerical(name, change, tmp_path, capsys, monkeypatch):
    """A constant position record and a sign-inverted LVDT have no step response to fit: the
    fit cannot explain more of the position than its mean does (exit 3, one error line;
    the job's progress lines come before it)."""
    f = _record(tmp_path, name, change)
    monkeypatch.chdir(tmp_path)
    before = _digest(tmp_path / f)
    for method in ("gradient", "grid"):
        rc = main(["identify", "--data", f, "--method", method, "--out", "o", "--no-plots"])
        err = capsys.readouterr().err
        assert rc == 3, err
        errors = [l for l in err.splitlines() if "error:" in l]
        assert len(errors) == 1 and "Traceback" not in err
        assert re.search("converge|no better than a constant", errors[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == [f]
    assert _digest(tmp_path / f) == before


def test_identify_write_model_refuses_existing(tmp_path, capsys, monkeypatch):
    (tmp_path / "copy.toml").write_text(MODEL)
    refused(tmp_path, capsys, monkeypatch, ["identify", "--data", "example", "--write-model",
                                            "copy.toml", "--out", "o"],
            mentions=("--write-model", "copy.toml", "--overwrite"), files=("copy.toml",))


# ---- defect 4: outputs -------------------------------------------------------------------
def test_out_that_is_a_file_refused(tmp_path, capsys, monkeypatch):
    (tmp_path / "out").write_text("mine")
    refused(tmp_path, capsys, monkeypatch, SIM, mentions=("--out", "not a directory"),
            files=("out",))


def test_out_holding_foreign_files_refused(tmp_path, capsys, monkeypatch):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "thesis.docx").write_text("mine")
    (tmp_path / "out" / "summary.json").mkdir()          # an output name that is a directory
    monkeypatch.chdir(tmp_path)
    assert main(SIM) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "thesis.docx" in err
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["summary.json", "thesis.docx"]


def test_read_only_parent_refused(tmp_path, capsys, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if (ro / "probe").exists() or _writable(ro):
            pytest.skip("running as a user that ignores permissions")
        refused(tmp_path, capsys, monkeypatch, SIM[:-1] + ["ro/out"], mentions=("--out", "ro"),
                files=("ro",))
    finally:
        ro.chmod(0o755)


def _writable(d: Path) -> bool:
    try:
        (d / "probe").write_text("")
    except OSError:
        return False
    (d / "probe").unlink()
    return True


# ---- defect 8: smaller -------------------------------------------------------------------
@pytest.mark.parametrize("argv, mentions", [
    (SIM + ["--road", ""], ("--road", "empty")),
    (SIM[:-1] + [""], ("--out", "empty")),
    (["simulate", "--speed", "1e-9", "--duration", "3", "--out", "o"], ("--speed", "km/h")),
    (["make-valve-data", "--seed", "-1", "--out", "x.mat"], ("--seed", "-1")),
])
def test_small_input_errors(argv, mentions, tmp_path, capsys, monkeypatch):
    line = refused(tmp_path, capsys, monkeypatch, argv, mentions=mentions)
    assert "elevation_axis.toml" not in line


def test_mat_output_is_reproducible(tmp_path):
    """Two writes of the same data give the same bytes (scipy's header carries the time of
    writing; ours is fixed), and the file reads back to the data."""
    from barrel_ocp.output.files import write_mat
    cols = {"t_s": np.linspace(0, 1, 11), "p_a_Pa": np.arange(11.0), "mode": ["slip"] * 11}
    write_mat(tmp_path / "a.mat", cols)
    import time
    time.sleep(1.1)
    write_mat(tmp_path / "b.mat", cols)
    assert (tmp_path / "a.mat").read_bytes() == (tmp_path / "b.mat").read_bytes()
    back = scipy.io.loadmat(tmp_path / "a.mat")
    assert np.array_equal(back["p_a_Pa"].ravel(), cols["p_a_Pa"])


def test_solver_messages_become_one_warning_line(capsys):
    """CVODES's own stderr lines (printed through CasADi) are collected: one warning line
    on stderr and the summary's warnings list, grouped by their words."""
    import casadi as ca
    from barrel_ocp.cli.solver_output import collect
    x, t = ca.SX.sym("x"), ca.SX.sym("t")
    F = ca.integrator("F", "cvodes", {"x": x, "t": t, "ode": 1 / (1 - t) ** 2}, 0, [1.0],
                      {"max_num_steps": 20000})
    with collect("simulate") as warnings:
        with contextlib.suppress(RuntimeError):   # dx/dt -> inf at t = 1
            F(x0=1)
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "warning: the ODE solver printed" in err
    assert warnings and all(w.startswith("solver: ") for w in warnings)
    assert any("t + h = t" in w for w in warnings)


# ---- chamber pressures -------------------------------------------------------------------
class _Run:
    """A run's output grid and chamber pressures (what `chamber_pressures` reads)."""

    def __init__(self, t, pa, pb):
        self.t, self._v = t, {"cylinder.p_a": pa, "cylinder.p_b": pb}

    def value(self, name):
        return self._v[name]


def test_time_below_cavitation_threshold_is_measured():
    """p_a = A sin(2 pi f t) spends a third of each period below -A/2 (sin < -1/2 on
    (7/12, 11/12) of a period); p_b stays high. Over 10 periods on a fine grid the
    measured time is 10/3 periods within one grid interval per crossing."""
    from barrel_ocp.jobs.simulate import chamber_pressures
    f, A, dt = 2.0, 2e5, 1e-4
    t = np.arange(0, 10 / f + dt / 2, dt)
    r = chamber_pressures(_Run(t, A * np.sin(2 * np.pi * f * t), np.full_like(t, 3e6)), -A / 2)
    assert r["below_threshold_s"] == pytest.approx(10 / f / 3, abs=20 * dt)
    assert r["p_a_min_bar"] == pytest.approx(-A / 1e5, rel=1e-6)
    assert r["p_b_max_bar"] == 30.0 and r["threshold_bar"] == -1.0


@pytest.mark.parametrize("spec, mentions", [
    ('{ value = -0.9 }', ("cavitation_threshold",)),
    ('{ value = -2, unit = "bar", source = "x" }', ("cavitation_threshold", "absolute zero")),
    ('{ value = 0.5, unit = "bar", source = "x" }', ("cavitation_threshold", "atmospheric")),
    ('{ value = -0.9, unit = "psi", source = "x" }', ("cavitation_threshold", "psi")),
])
def test_cavitation_threshold_option_checked(spec, mentions, tmp_path, capsys, monkeypatch):
    line = MODEL.split("cavitation_threshold = ", 1)[1].split("\n", 1)[0]
    name = model_with(tmp_path, f"cavitation_threshold = {line}", f"cavitation_threshold = {spec}")
    refused(tmp_path, capsys, monkeypatch, SIM + ["--model", name],
            mentions=(name,) + mentions, files=(name,))
