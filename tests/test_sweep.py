"""The sweep job: the spread draws' statistics, reproducibility over executors (one process,
a local pool, a Dask cluster), resume, failing cases and dying workers recorded, bad specs
refused in one line, and tune's cases served by an executor."""
from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import json
import os
import signal

import numpy as np
import pytest

from barrel_ocp.cli import main
from barrel_ocp.jobs import sweep as sweep_job
from barrel_ocp.jobs.sweep import drawn_value, load_spec, make_executor, read_results, sweep

ISSUE_SPEC = """[sweep]
duration_s = 5
seed = 7                      # draws of [spread] are reproducible from it
[axes]
speed_kmh = [20, 40]
road = ["iso8608:C"]
road_seed = {from = 1, to = 200}
hull = ["rigid"]
gains = ["table2"]            # or paths to gains files
[spread]
"cylinder.beta" = {dist = "uniform", rel = 0.2}
"joint.T_c" = {dist = "normal", rel = 0.1}
"""

#: Four short cases on one road (one axis build per worker), beta spread +-20 %.
SMALL_SPEC = """[sweep]
duration_s = 0.5
settle_s = 0.1
seed = 11
[axes]
speed_kmh = [20, 30, 40, 50]
road = ["iso8608:C"]
road_seed = [3]
[spread]
"cylinder.beta" = {dist = "uniform", rel = 0.2}
"""


def _write(tmp_path, text, name="spec.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _outcome(res):
    """{id: (axes, drawn parameters, metrics)} of a sweep: what must not depend on how it ran."""
    return {r["id"]: (r["axes"], r["params"], r.get("metrics"), r.get("error")) for r in res.records}


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    d = tmp_path_factory.mktemp("serial")
    spec = _write(d, SMALL_SPEC)
    return spec, sweep(spec, d / "out", workers=1, progress=False, plots=False)


def test_issue_spec_crosses_axes_and_draws_with_the_stated_statistics(tmp_path):
    """The issue's spec as written: 2 speeds x 200 road seeds = 400 cases. Over the 200
    cases of one speed, the uniform +-20 % factor on beta has mean 1 within 4 standard
    errors (sigma = 0.2/sqrt(3)), stays in [0.8, 1.2] and nearly fills it; the normal 10 %
    factor on T_c has mean 1 and standard deviation 0.1 within 4 standard errors."""
    spec = load_spec(_write(tmp_path, ISSUE_SPEC))
    cases = spec.cases()
    assert len(cases) == 400
    assert {(c["axes"]["speed_kmh"], c["axes"]["road_seed"]) for c in cases} == \
        {(v, s) for v in (20.0, 40.0) for s in range(1, 201)}
    one = [c for c in cases if c["axes"]["speed_kmh"] == 20.0]
    u = np.array([drawn_value(1.0, spec.spread["cylinder.beta"], c["draws"]["cylinder.beta"]) for c in one])
    n = np.array([drawn_value(1.0, spec.spread["joint.T_c"], c["draws"]["joint.T_c"]) for c in one])
    N = len(one)
    assert abs(u.mean() - 1) < 4 * 0.2 / np.sqrt(3) / np.sqrt(N)
    assert 0.8 <= u.min() < 0.81 and 1.19 < u.max() <= 1.2
    assert abs(n.mean() - 1) < 4 * 0.1 / np.sqrt(N)
    assert abs(n.std(ddof=1) - 0.1) < 4 * 0.1 / np.sqrt(2 * (N - 1))
    # a case's draw depends on (seed, case id) only, not on the other cases
    fewer = load_spec(_write(tmp_path, ISSUE_SPEC.replace("to = 200", "to = 5"), "fewer.toml"))
    assert fewer.draws(3) == spec.draws(3) and fewer.hash != spec.hash


def test_same_results_on_one_process_and_two_workers_model_built_once_a_worker(serial, tmp_path):
    """The same spec gives the same draws and bit-identical metrics in this process and on
    2 pool workers; each worker builds the axis once (one road), and beta is the drawn
    +-20 % of the model file's 1.72e9 Pa; RMS <= peak in every case."""
    spec, res1 = serial
    sweep_job._AXES.clear()          # forked workers would inherit this process's axis
    res2 = sweep(spec, tmp_path / "out", workers=2, progress=False, plots=False)
    assert len(res1.records) == 4 and res1.summary["failed"] == 0
    assert _outcome(res1) == _outcome(res2)
    assert sum(r["built"] for r in res1.records) == 1
    assert sum(r["built"] for r in res2.records) == len({r["worker"] for r in res2.records})
    for r in res1.records:
        assert 0.8 * 1.72e9 <= r["params"]["cylinder.beta"] <= 1.2 * 1.72e9
        assert 0 < r["metrics"]["rms_mrad"] <= r["metrics"]["peak_mrad"]
    st = res1.summary["metrics"]["rms_mrad"]
    x = [r["metrics"]["rms_mrad"] for r in res1.records]
    assert st["n"] == 4 and st["mean"] == pytest.approx(np.mean(x)) and st["max"] == max(x)
    assert st["p50"] == pytest.approx(np.median(x))
    peak_mil = [r["metrics"]["peak_mil"] for r in res1.records]
    for c in res1.summary["classes"].values():      # a class met by the peak is met by the RMS
        assert c["peak"] == np.mean([p <= c["limit_mil"] for p in peak_mil]) and c["rms"] >= c["peak"]


def test_road_seeds_run_on_one_model_give_each_seed_own_run(tmp_path):
    """Two road seeds in one process: one axis build (a seed is the road's phase
    parameters), and each case's metrics and events those of `simulate` on an axis built
    for that seed alone."""
    from barrel_ocp.jobs.simulate import simulate
    sweep_job._AXES.clear()
    spec = _write(tmp_path, SMALL_SPEC.replace("[20, 30, 40, 50]", "[40]")
                  .replace("road_seed = [3]", "road_seed = [3, 4]").split("[spread]")[0])
    res = sweep(spec, tmp_path / "out", workers=1, progress=False, plots=False)
    assert sum(r["built"] for r in res.records) == 1 and len(res.records) == 2
    for r in res.records:
        own = simulate(40, 0.5, road=f"iso8608:C:{r['axes']['road_seed']}", hull="rigid",
                       settle_s=0.1).summary
        assert r["metrics"]["events"] == own["events"]["count"]
        for k in ("peak_mrad", "rms_mrad"):
            assert r["metrics"][k] == pytest.approx(own["metrics"][k], rel=1e-12)
    a, b = (r["metrics"]["rms_mrad"] for r in res.records)
    assert a != b


def test_interrupted_sweep_resumes_with_the_rest_and_ends_as_a_clean_run(serial, tmp_path,
                                                                        monkeypatch):
    """Stopped (Ctrl-C) after 2 cases, the results file keeps those 2; a torn line left by a
    kill mid-write is dropped; the rerun runs only the other cases and the final set
    equals the clean run; a third run runs nothing; another spec, or the same spec with
    other code, is refused."""
    spec, clean = serial
    out = tmp_path / "out"

    def stop_after_two(rec):
        if len(read_results(out / "results.jsonl", rec["spec"])) >= 2:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        sweep(spec, out, workers=1, progress=False, plots=False, on_record=stop_after_two)
    lines = (out / "results.jsonl").read_text().splitlines()
    assert len(lines) == 2
    with open(out / "results.jsonl", "a") as f:
        f.write(lines[0][:40].replace('"id": 0', '"id": 3'))      # no newline: torn
    res = sweep(spec, out, workers=1, progress=False, plots=False)
    assert res.ran == 2 and _outcome(res) == _outcome(clean)
    assert len((out / "results.jsonl").read_text().splitlines()) == 4
    assert sweep(spec, out, workers=1, progress=False, plots=False).ran == 0
    other = _write(tmp_path, SMALL_SPEC.replace("seed = 11", "seed = 12"), "other.toml")
    with pytest.raises(Exception, match="another spec"):
        sweep(other, out, workers=1, progress=False)
    # the same spec after a change of the package's code: its results are not resumed
    before = load_spec(spec).hash
    monkeypatch.setattr(sweep_job, "code_hash", lambda: "other code")
    assert load_spec(spec).hash != before
    with pytest.raises(Exception, match="another spec or barrel-ocp code"):
        sweep(spec, out, workers=1, progress=False)


def test_a_killed_worker_loses_no_case(serial, tmp_path):
    """A pool worker killed (SIGKILL) after the first case: the pool is rebuilt, every case
    still finishes, with the clean run's results."""
    spec, clean = serial
    killed = []

    def kill_one(rec):
        if not killed:
            killed.append(rec["worker"])
            os.kill(rec["worker"], signal.SIGKILL)
    res = sweep(spec, tmp_path / "out", workers=2, progress=False, plots=False, on_record=kill_one)
    assert killed and res.summary["failed"] == 0
    assert _outcome(res) == _outcome(clean)


def test_a_pool_whose_worker_does_not_exit_is_closed():
    """`close_pool` after the last result: a worker that does not exit (here still in a task;
    in a sweep, one waiting on a lock left held by a killed worker, which hung CPython's
    shutdown for ever) is terminated after the timeout, and the pool's thread ends."""
    import time
    ex = make_executor(workers=2)
    fut = ex.submit(time.sleep, 60)
    procs, thread = list(ex._processes.values()), ex._executor_manager_thread
    time.sleep(0.5)
    t0 = time.monotonic()
    sweep_job.close_pool(ex, timeout=1.0)
    assert time.monotonic() - t0 < 5
    for p in procs:
        p.join(5)
        assert p.exitcode is not None
    assert thread is not None and not thread.is_alive()
    assert fut.done()


def test_a_failing_case_is_recorded_and_the_sweep_goes_on(tmp_path):
    """beta spread by +-3e9 Pa around 1.72e9 Pa: a draw below -0.573 gives a negative bulk
    modulus, refused for that case (recorded with its error naming cylinder.beta); the
    other case runs. The seed is chosen so that case 0 fails and case 1 does not."""
    text = SMALL_SPEC.replace("[20, 30, 40, 50]", "[20, 40]").replace(
        '{dist = "uniform", rel = 0.2}', '{dist = "uniform", abs = 3e9}')
    base = load_spec(_write(tmp_path, text))
    seed = next(s for s in range(1000) if dataclasses.replace(base, seed=s).draws(0)["cylinder.beta"] < -0.6
                and dataclasses.replace(base, seed=s).draws(1)["cylinder.beta"] > -0.5)
    spec = _write(tmp_path, text.replace("seed = 11", f"seed = {seed}"))
    res = sweep(spec, tmp_path / "out", workers=1, progress=False, plots=False)
    bad, good = res.records
    assert bad["error"]["kind"] == "InputError" and "cylinder.beta" in bad["error"]["message"]
    assert bad["params"]["cylinder.beta"] < 0 and good["metrics"]["rms_mrad"] > 0
    assert res.summary["failed"] == 1 and res.summary["metrics"]["rms_mrad"]["n"] == 1
    csv = (tmp_path / "out" / "cases.csv").read_text().splitlines()
    assert len(csv) == 3 and "cylinder.beta" in csv[1].split(",")[-1] and csv[2].split(",")[-1] == ""


@contextlib.contextmanager
def dask_executor(workers, threads):
    """A Dask LocalCluster of `workers` processes of `threads` threads on the loopback
    interface, as a sweep executor."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=workers, threads_per_worker=threads, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        ex = make_executor(scheduler=cluster.scheduler_address)
        try:
            yield ex
        finally:
            ex.shutdown()


def test_dask_local_cluster_gives_the_serial_results_and_survives_a_killed_worker(serial, tmp_path):
    """A Dask LocalCluster of 2 worker processes on the loopback interface gives the serial
    run's results; a worker killed after the first case is replaced and every case still
    finishes with the same results."""
    spec, clean = serial
    with dask_executor(2, 1) as ex:
        res = sweep(spec, tmp_path / "a", executor=ex, progress=False, plots=False)
        assert _outcome(res) == _outcome(clean)
        killed = []

        def kill_one(rec):
            if not killed:
                killed.append(rec["worker"])
                os.kill(rec["worker"], signal.SIGKILL)
        res = sweep(spec, tmp_path / "b", executor=ex, progress=False, plots=False,
                    on_record=kill_one)
        assert killed and _outcome(res) == _outcome(clean)


def test_dask_worker_threads_share_no_axis(serial, tmp_path):
    """A Dask worker runs its tasks on several threads (`dask worker`'s default is one a
    core): one worker process of 2 threads gives the serial run's results, each case with
    its own drawn beta (an axis shared by two threads would run one case with the other's
    parameters, or with its buffers half overwritten)."""
    spec, clean = serial
    with dask_executor(1, 2) as ex:
        res = sweep(spec, tmp_path / "a", executor=ex, progress=False, plots=False)
    assert len({r["worker"] for r in res.records}) == 1
    assert _outcome(res) == _outcome(clean)


@pytest.mark.parametrize("table, line, needle", [
    ("axes", "speeed_kmh = [20]", "did you mean 'speed_kmh'"),
    ("spread", '"cylinder.bta" = {dist = "uniform", rel = 0.2}', "did you mean 'cylinder.beta'"),
    ("spread", '"joint.T_c" = {dist = "unifrm", rel = 0.2}', "did you mean 'uniform'"),
    ("spread", '"joint.T_c" = {dist = "uniform", rel = 1.5}', "rel = 1.5; allowed: a number in (0, 0.99]"),
    ("axes", "road_seed = {from = 5, to = 1}", "empty"),
    ("axes", "speed_kmh = []", "empty"),
    ("axes", "speed_kmh = [120]", "speed_kmh = 120; allowed"),
    ("axes", 'road = ["iso8608:Q"]', "iso8608"),
])
def test_bad_specs_exit_2_in_one_line(tmp_path, capsys, table, line, needle):
    spec = _write(tmp_path, f"[sweep]\nduration_s = 1\n[{table}]\n{line}\n")
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "spec.toml" in err


def test_unreachable_scheduler_exits_2_in_one_line(tmp_path, capsys):
    pytest.importorskip("distributed")
    spec = _write(tmp_path, "[sweep]\nduration_s = 1\n")
    assert main(["sweep", str(spec), "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot connect" in err


def test_tuner_on_an_executor_evaluates_what_its_own_pool_does(tmp_path):
    """A Tuner whose cases run on a sweep executor (2 local processes) gives the objective
    and constraints of a Tuner running them in this process, bit for bit (a 0.5 s road
    case measured after 0.2 s)."""
    from barrel_ocp.config.model_file import shipped
    from barrel_ocp.jobs.tune import Tuner, load_objective
    from barrel_ocp.systems.elevation_axis import ElevationAxis
    text = shipped("elevation_axis").read_text()
    assert "settle_s = 2.0" in text
    model = str(_write(tmp_path, text.replace("settle_s = 2.0", "settle_s = 0.2"), "model.toml"))
    obj = load_objective(model)
    obj.cases = obj.cases[1:2]
    obj.cases[0].duration_s = 0.5
    obj.step.duration_s = 0.4
    base = ElevationAxis(model, road="sine")
    gains = {"pos_kp": 5.0, "pos_ki": 0.0, "vel_kp": 1.2, "vel_ki": 5.0, "vel_kd": 0.0,
             "k_vff": 1.0, "k_dff": 1.0, "k_pf": 0.0, "k_fc": 0.0, "fc_lead": 0.05}
    own = Tuner(model, obj, gains, base, workers=1)
    z = own.z_of(gains)
    a = own.evaluate(z, grad=False)
    own.close()
    with make_executor(workers=2) as ex:
        b = Tuner(model, obj, gains, base, executor=ex).evaluate(z, grad=False)
    assert a["f"] == b["f"] and np.array_equal(a["c"], b["c"]) and np.isfinite(a["f"])
    # one Dask worker of two threads: its tasks (the road case and the step) share the
    # worker's Evaluators, one at a time
    with dask_executor(1, 2) as ex:
        c = Tuner(model, obj, gains, base, executor=ex).evaluate(z, grad=False)
    assert a["f"] == c["f"] and np.array_equal(a["c"], c["c"])
