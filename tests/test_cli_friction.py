"""`barrel-ocp friction-cases`: the JSON contract, the cases' physics, and bad input."""
import json
from pathlib import Path

import pytest

from barrel_ocp.cli.main import main
from barrel_ocp.config.model_file import shipped

KEYS = {"A_T", "f_T", "A_D", "f_D", "max_abs_theta_r_deg", "reached_stop", "mode_changes",
        "stuck_fraction"}


@pytest.fixture(scope="module")
def summary(tmp_path_factory):
    out = tmp_path_factory.mktemp("fc")
    import io
    import contextlib
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["friction-cases", "--json", "--out", str(out)]) == 0
    return json.loads(buf.getvalue()), out


def test_json_contract_and_files(summary):
    d, out = summary
    assert d["duration_s"] == 20.0 and len(d["cases"]) == 14
    for i, c in enumerate(d["cases"], 1):
        assert set(c) == KEYS
        assert (out / f"case{i:02d}.csv").is_file() and (out / f"case{i:02d}.png").is_file()
    assert json.loads((out / "summary.json").read_text()) == d


def test_cases_physics(summary):
    d, _ = summary
    cases = d["cases"]
    for i in (0, 8):            # cases 1 and 9: the drive never exceeds T_c (2.18)
        assert cases[i]["mode_changes"] == 0 and cases[i]["stuck_fraction"] == 1.0
        assert cases[i]["max_abs_theta_r_deg"] == 0.0
    for i in (12, 13):          # cases 13 and 14 reach both stops, never beyond them
        assert cases[i]["reached_stop"] == "both"
        assert cases[i]["max_abs_theta_r_deg"] == pytest.approx(20.0, abs=1e-9)
    for c in cases[:12]:        # spec 9: none of the twelve Appendix 2 rows reaches a stop
        assert c["reached_stop"] == "none"
        assert 0.0 <= c["stuck_fraction"] <= 1.0


def test_help_explains_options(capsys):
    with pytest.raises(SystemExit) as e:
        main(["friction-cases", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for opt in ("--out", "--json", "--model", "--duration"):
        assert opt in text


def _bad_model(tmp_path, old, new):
    src = Path(shipped("friction_testbed")).read_text()
    assert old in src
    p = tmp_path / "bad.toml"
    p.write_text(src.replace(old, new, 1))
    return p


@pytest.mark.parametrize("old, new, needle", [
    ("J = { value = 1.0", "J = { value = -1.0", "barrel.J"),
    ("T_c = { value = 1.0", "T_c = { value = -0.5", "joint.T_c"),
    ("b = { value = 0.2", "b = { value = -0.2", "joint.b"),
    ("[parameters.joint]", "[parameters.joint", "malformed TOML"),
    ("f_T = 1.0\n", "f_T = 0.0\n", "f_T"),
    ("T_c = { value = 1.0", "T_c = { value = 'one'", "not a number"),
    ("[parameters.joint]", "[parameters.joint]\nbogus = { value = 1.0 }", "unknown parameter"),
])
def test_bad_model_files_exit_2(tmp_path, capsys, old, new, needle):
    p = _bad_model(tmp_path, old, new)
    before = p.read_text()
    rc = main(["friction-cases", "--model", str(p), "--json", "--out", str(tmp_path / "o")])
    err = capsys.readouterr()
    assert rc == 2 and err.out == ""
    assert needle in err.err and len(err.err.strip().splitlines()) == 1
    assert p.read_text() == before


def test_unknown_option_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["friction-cases", "--bogus"])
    assert e.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_missing_model_file_exit_2(tmp_path, capsys):
    rc = main(["friction-cases", "--model", str(tmp_path / "nope.toml")])
    assert rc == 2 and "not found" in capsys.readouterr().err
