"""Runs that must work or end cleanly: a CSV road end to end through `simulate`, the
output set written all-or-nothing, Ctrl-C during integration (exit 130, one line, no
outputs) and the chamber pressures on rough roads (above vacuum with the entrained-air
fluid)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from barrel_ocp.cli import main
from barrel_ocp.components.road import CsvRoad
from barrel_ocp.components.valve import P_ATM
from barrel_ocp.errors import InputError
from barrel_ocp.output import files


def test_simulate_csv_road_end_to_end(tmp_path, capsys, monkeypatch):
    """`simulate --speed 40 --road csv:FILE`: exit 0, the output set written; the road
    passes through the CSV rows and the hull pitch in the time series is the rigid hull's
    asin((y(s_f) - y(s_r)) / L_c) on it, while the stabilised barrel's angle (the summary's
    peak error) stays well below the hull's pitch."""
    s = np.arange(0.0, 60.0, 2.0)
    y = 0.03 * np.sin(2 * np.pi * s / 14.0)
    (tmp_path / "road.csv").write_text(
        "distance_m,height_m\n" + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in zip(s, y)))
    monkeypatch.chdir(tmp_path)
    rc = main(["simulate", "--speed", "40", "--road", "csv:road.csv", "--duration", "3",
               "--no-plots", "--out", "out", "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    summary = json.loads(out)
    assert summary["road"]["kind"] == "csv" and summary["road"]["rows"] == len(s)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == \
        ["summary.json", "timeseries.csv", "timeseries.mat"]
    ts = scipy.io.loadmat(tmp_path / "out" / "timeseries.mat")
    t, theta_h = ts["t_s"].ravel(), ts["theta_h_rad"].ravel()
    L, v = summary["road"]["hull"]["contact_length_m"], 40 / 3.6
    road = CsvRoad(tmp_path / "road.csv")
    assert np.allclose(road.evaluate(s), y, rtol=0, atol=1e-12)     # through every row
    expect = np.arcsin((road.evaluate(v * t + L) - road.evaluate(v * t)) / L)
    assert np.max(np.abs(theta_h - expect)) < 1e-6 * np.max(np.abs(expect))
    theta = ts["theta_rad"].ravel()          # the barrel's angle; its reference is 0 on roads
    assert np.max(np.abs(theta[t > 2])) < 0.5 * np.max(np.abs(theta_h[t > 2]))
    assert summary["metrics"]["peak_mrad"] == pytest.approx(1e3 * np.max(np.abs(theta[t >= 2])),
                                                            rel=1e-6)
    p = summary["pressures"]
    assert p["p_a_min_bar"] > p["threshold_bar"] and p["below_threshold_s"] == 0


# ---- the output set ----------------------------------------------------------------------
def _leftovers(d):
    return sorted(p.name for p in d.iterdir() if p.name.startswith("."))


def test_output_set_replaces_all_or_nothing(tmp_path):
    out = tmp_path / "a" / "b" / "run"
    with files.output_set(out) as d:                 # parents created, set renamed in
        files.write_json(d / "summary.json", {"run": 1})
        (d / "extra.csv").write_text("x\n")
    assert sorted(p.name for p in out.iterdir()) == ["extra.csv", "summary.json"]
    with pytest.raises(RuntimeError):                # a failure while writing: old set kept
        with files.output_set(out) as d:
            files.write_json(d / "summary.json", {"run": 2})
            raise RuntimeError("disk trouble")
    assert json.loads((out / "summary.json").read_text()) == {"run": 1}
    assert (out / "extra.csv").exists() and _leftovers(out.parent) == []
    with files.output_set(out) as d:                 # a new set replaces the old one whole
        files.write_json(d / "summary.json", {"run": 3})
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert _leftovers(out.parent) == []
    fresh = tmp_path / "x" / "y"                     # a refused run leaves no directories
    with pytest.raises(KeyboardInterrupt):
        with files.output_set(fresh):
            raise KeyboardInterrupt
    assert not (tmp_path / "x").exists()


def test_output_set_write_error_is_input_error(tmp_path):
    with pytest.raises(InputError, match="--out .*cannot write"):
        with files.output_set(tmp_path / "o") as d:
            open(d / "missing_dir" / "f.json", "w")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


# ---- Ctrl-C ------------------------------------------------------------------------------
def _cli(args, cwd, group=False):
    """The installed command in `cwd`; `group`: in a process group of its own (for a
    Ctrl-C as a terminal sends it, to the command and its workers)."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    exe = os.path.join(os.path.dirname(sys.executable), "barrel-ocp")   # the installed command
    if not os.path.exists(exe):
        pytest.skip("the barrel-ocp command is not installed beside this Python")
    # SIGINT as a terminal gives it: a job started in the background of a non-interactive
    # shell (as a CI runner may start the tests) inherits it ignored, and the command then
    # rightly leaves it ignored.
    return subprocess.Popen([exe, *args], cwd=cwd, preexec_fn=_default_sigint,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            process_group=0 if group else None)


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("delay_s", [1.0, 2.5, 4.0, 6.0, 8.5])
def test_sigint_during_a_run_exits_130_without_outputs(tmp_path, delay_s):
    """SIGINT at several moments of a rough-road run (building, compiling, integrating):
    exit 130, one line on stderr, no traceback, no output directory and no temporary
    directory left."""
    # The delays count from the end of the command's start-up (Python and the imports,
    # before its SIGINT handler is installed), timed here on this machine's present load.
    t0 = time.perf_counter()
    _cli(["--version"], tmp_path).communicate(timeout=300)
    startup_s = time.perf_counter() - t0
    # (240 s: the run is interrupted, so its length costs nothing; 60 s ended before the
    # latest delay on a fast machine with its libraries already compiled, and 5 s once
    # the road was sampled)
    p = _cli(["simulate", "--speed", "40", "--duration", "240", "--road", "iso8608:C",
              "--no-plots", "--out", "out"], tmp_path)
    time.sleep(1.5 * startup_s + delay_s)
    if p.poll() is not None:
        pytest.fail(f"the run ended before the interrupt: {p.communicate()[1]}")
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1].endswith("interrupted; no outputs written")
    assert len([l for l in err.splitlines() if "simulated" not in l]) == 1, err
    assert "Traceback" not in err and out == ""
    assert list(tmp_path.iterdir()) == []


def _tune_in_its_evaluations(tmp_path):
    """`tune` with two workers in a process group of its own, in the gradient check's
    evaluations (15 s after its start-up, timed here on this machine's present load)."""
    t0 = time.perf_counter()
    _cli(["--version"], tmp_path).communicate(timeout=300)
    startup_s = time.perf_counter() - t0
    p = _cli(["tune", "--workers", "2", "--out", "out"], tmp_path, group=True)
    time.sleep(1.5 * startup_s + 15.0)
    if p.poll() is not None:
        pytest.fail(f"tune ended too early: {p.communicate()[1]}")
    return p


def _ended(p, tmp_path, what, code, last):
    """tune's end after `what`: within 60 s, exit `code`, its last line ending with
    `last`, no traceback, no output directory, no process of its group left."""
    try:
        out, err = p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        pytest.fail(f"tune still running 60 s after {what}")
    assert p.returncode == code, err
    assert last in err.strip().splitlines()[-1]
    assert "Traceback" not in err and out == ""
    assert list(tmp_path.iterdir()) == []
    time.sleep(0.5)
    with pytest.raises(ProcessLookupError):        # the group is gone: no worker left
        os.killpg(p.pid, 0)


def test_ctrl_c_to_tune_and_its_workers_exits_130(tmp_path):
    """Ctrl-C in a terminal reaches the whole process group: `tune` and its two worker
    processes, in the middle of its evaluations. Exit 130 within seconds, one line, no
    output directory and no process left (the workers took the SIGINT themselves and the
    pool's map waited for ever)."""
    p = _tune_in_its_evaluations(tmp_path)
    os.killpg(p.pid, signal.SIGINT)
    _ended(p, tmp_path, "Ctrl-C", 130, "interrupted; no outputs written")


def test_a_tune_worker_killed_ends_tune_with_exit_3(tmp_path):
    """A worker of `tune` killed in the middle of its evaluations (SIGKILL, as the OOM
    killer does): exit 3 within seconds with one line naming it, no output directory,
    no process left (the pool's map waited for ever on the lost task)."""
    p = _tune_in_its_evaluations(tmp_path)
    kids = [int(c) for c in Path(f"/proc/{p.pid}/task/{p.pid}/children").read_text().split()]
    assert kids, "tune has no worker processes"
    os.kill(kids[0], signal.SIGKILL)
    _ended(p, tmp_path, "a worker was killed", 3, "worker process died")


@pytest.mark.parametrize("fraction", [0.25, 0.5, 0.75])
def test_sigint_while_starting_exits_130(tmp_path, fraction):
    """SIGINT during the start-up's imports (numpy, CasADi, the sub-commands: after the
    executable's light first module installed its handler, before `main` runs): exit 130
    and one line, not Python's KeyboardInterrupt traceback. The moment is a fraction of
    the way from the handler (timed by importing barrel_ocp.cli alone) to the end of
    the start-up (timed by `--version`); the interpreter's own start before it is
    Python's."""
    def wall(cmd):
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=tmp_path, capture_output=True, timeout=300)
        return time.perf_counter() - t0
    t_handler = wall([sys.executable, "-c", "import barrel_ocp.cli"])
    t_started = wall([os.path.join(os.path.dirname(sys.executable), "barrel-ocp"), "--version"])
    p = _cli(["simulate", "--speed", "40", "--no-plots", "--out", "out"], tmp_path)
    # (half of t_handler again as margin: a start-up slower than the timed one by tens of
    # ms put the signal before the handler once; later, main's handler says the same)
    time.sleep(1.5 * t_handler + fraction * max(t_started - t_handler, 0.0))
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert len(err.strip().splitlines()) == 1 and err.strip().endswith("no outputs written"), err
    assert "Traceback" not in err and out == ""
    assert list(tmp_path.iterdir()) == []


# ---- rough roads: the chambers stay above vacuum -----------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("road, speed", [("iso8608:C", 40), ("iso8608:D", 40), ("iso8608:E", 60)])
def test_rough_roads_keep_chambers_above_vacuum(road, speed):
    """ISO 8608 classes C and D at 40 km/h, E at 60 km/h (rigid hull, 5 s): with the
    entrained-air fluid both chamber pressures stay above -1 bar gauge (absolute above
    zero), where a constant bulk modulus gave -244 to -1340 bar; the summary's extremes
    are those of the time series."""
    from barrel_ocp.jobs.simulate import simulate
    r = simulate(speed, 5.0, road=road, hull="rigid")
    p = r.summary["pressures"]
    pa, pb = r.result.value("cylinder.p_a"), r.result.value("cylinder.p_b")
    assert p["p_a_min_bar"] == pytest.approx(pa.min() / 1e5) and \
        p["p_b_max_bar"] == pytest.approx(pb.max() / 1e5)
    assert min(pa.min(), pb.min()) > -1e5 > -P_ATM
