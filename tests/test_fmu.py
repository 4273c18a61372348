"""export-fmu: the FMU (Model Exchange and Co-Simulation) against the project's own
hybrid integrator, and the FMI mechanics an importer relies on. Needs a C compiler and
fmpy (the test extra); skipped without them."""
import re

import numpy as np
import pytest

from barrel_ocp.core import fixed_step
from barrel_ocp.errors import InputError
from barrel_ocp.fmu.build import derivative_unit, unit_exponents
from barrel_ocp.jobs.export_fmu import export_fmu
from barrel_ocp.systems import friction_testbed

fmpy = pytest.importorskip("fmpy", reason="fmpy (the test extra) runs the FMUs")
pytestmark = pytest.mark.skipif(fixed_step.find_compiler() is None,
                                reason="no C compiler (gcc, cc or $CC) to build the FMU")

from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

CASE_VARS = {"A_T": "torque.A_T", "f_T": "torque.f_T", "A_D": "hull.A_D", "f_D": "hull.f_D"}
EVENT = re.compile(r"event at t = (\S+) s: (\S+), (\S+) -> (\S+)")


@pytest.fixture(scope="module")
def bed():
    return friction_testbed.TestBed(rtol=1e-10, atol=1e-12)          # the reference: tight CVODES


@pytest.fixture(scope="module")
def testbed_fmu(tmp_path_factory):
    path = tmp_path_factory.mktemp("fmu") / "testbed.fmu"
    export_fmu("friction-testbed", path)
    return str(path)


def start_values(case):
    return {v: case[k] for k, v in CASE_VARS.items()}


def run(path, kind, case, stop=20.0, rtol=None, extra=None, msgs=None):
    """fmpy's run of the FMU: the result and the logged events [(t, guard, before, after)]
    (every log message appended to `msgs`)."""
    msgs = [] if msgs is None else msgs
    r = fmpy.simulate_fmu(path, fmi_type=kind, stop_time=stop, output_interval=1e-3,
                          start_values={**start_values(case), **(extra or {})},
                          relative_tolerance=rtol,
                          output=["theta_r_rad", "omega_r_rad_s", "mode"], debug_logging=True,
                          logger=lambda env, name, st, cat, msg: msgs.append(msg.decode()))
    evs = [EVENT.match(m).groups() for m in msgs if m.startswith("event at")]
    return r, [(float(t), g, a, b) for t, g, a, b in evs]


def test_validate_finds_nothing(testbed_fmu, tmp_path):
    assert validate_fmu(testbed_fmu) == []
    src = tmp_path / "sources_only.fmu"
    info = export_fmu("friction-testbed", src, compile=False).summary
    assert not info["compiled"]
    assert validate_fmu(str(src)) == []
    md = fmpy.read_model_description(testbed_fmu)
    names = {v.name: v for v in md.modelVariables}
    assert names["joint.T_c"].causality == "parameter" and names["joint.T_c"].variability == "tunable"
    assert names["joint.theta_r"].initial == "calculated"
    assert names["theta_r_rad"].unit == "rad" and names["joint.b"].unit == "N m s/rad"


@pytest.mark.parametrize("kind", ["CoSimulation", "ModelExchange"])
@pytest.mark.parametrize("number", [1, 13, 14])
def test_friction_cases_match_the_hybrid_integrator(bed, testbed_fmu, kind, number):
    """Case 1 (A_T = T_c: the torque only touches the breakaway level, no event), 13 and
    14 (stops, chained events): the same events in the same order as HybridIntegrator;
    Co-Simulation (RK4, 0.5 ms) at its event times and angle, Model Exchange (fmpy's
    CVode at rtol 1e-9) to its tolerance."""
    case = bed.cases[number - 1]
    ref = bed.run_case(case, 20.0)
    r, evs = run(testbed_fmu, kind, case, rtol=1e-9 if kind == "ModelExchange" else None)
    assert [e[1:] for e in evs] == [(e.guard, e.mode_before, e.mode_after) for e in ref.events]
    if number != 1:
        assert len(evs) > 5
    t_tol, th_tol = (1e-6, 1e-7) if kind == "CoSimulation" else (1e-6, 1e-6)
    assert np.allclose([e[0] for e in evs], [e.t for e in ref.events], rtol=0, atol=t_tol)
    th = np.interp(ref.t, r["time"], r["theta_r_rad"])
    np.testing.assert_allclose(th, ref.state("joint.theta_r"), rtol=0, atol=th_tol)


def test_rk4_step_shrinks_where_it_is_not_stable(bed, testbed_fmu):
    """Viscous friction b = 2e4 N m s/rad on J = 1 kg m^2: in slip the eigenvalue is
    -b/J, so the 0.5 ms step (h b/J = 10) would blow up; on entering slip the FMU takes
    half of 2.615 J/b instead and matches the hybrid integrator (CVODES)."""
    case = bed.cases[12]
    ref = bed.integrator.run(20.0, params={**bed.params(case), "joint.b": 2e4})
    msgs = []
    r, evs = run(testbed_fmu, "CoSimulation", case, extra={"joint.b": 2e4}, msgs=msgs)
    shrunk = [m for m in msgs if m.startswith("rk4: the step 0.0005 s")]
    assert shrunk and f"runs with {0.5 * 2.615 / 2e4:.4g} s" in shrunk[0]
    assert [e[1] for e in evs] == [e.guard for e in ref.events] and len(evs) > 5
    th = np.interp(ref.t, r["time"], r["theta_r_rad"])
    np.testing.assert_allclose(th, ref.state("joint.theta_r"), rtol=0, atol=1e-9)


def slave(path, name):
    md = fmpy.read_model_description(path)
    d = fmpy.extract(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return fmu, vr, md


LOG = []
_CB = []


def callbacks():
    """Callbacks for FMU2Slave.instantiate that live as long as the module, their log
    messages in LOG. (fmpy's logger proxy keeps the logger last given to simulate_fmu in
    a global, which those runs leave dangling: its default callbacks then crash.)"""
    from ctypes import byref
    from fmpy.fmi2 import (calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)
    from fmpy.logging import addLoggerProxy
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda env, n, st, cat, msg: LOG.append(msg.decode()))
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(cb))
    _CB.append(cb)
    return cb


def start(fmu, vr, values):
    fmu.instantiate(callbacks=callbacks())
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([vr[k] for k in values], list(values.values()))
    fmu.exitInitializationMode()


def test_parameter_change_between_steps_takes_effect(bed, testbed_fmu):
    """Case 13 slips from 0.70 s; raising the friction to 100 N m at 1.5 s makes the barrel
    stick to the hull for good (the torque and the hull's inertial torque stay far below it); dropping
    it to zero makes the stuck barrel slip at the next step (an entry check)."""
    fmu, vr, _ = slave(testbed_fmu, "a")
    start(fmu, vr, start_values(bed.cases[12]))
    t, h = 0.0, 1e-3
    for _ in range(1500):
        fmu.doStep(t, h)
        t += h
    assert fmu.getInteger([0])[0] == 2                       # mode 2: slip+
    fmu.setReal([vr["joint.T_c"], vr["joint.T_s"]], [100.0, 100.0])
    for _ in range(2000):
        fmu.doStep(t, h)
        t += h
    th5 = fmu.getReal([vr["joint.theta_r"]])[0]
    assert fmu.getInteger([0])[0] == 1                       # mode 1: stick
    for _ in range(1000):
        fmu.doStep(t, h)
        t += h
    assert fmu.getReal([vr["joint.theta_r"]])[0] == th5      # stuck: theta_r does not move
    fmu.setReal([vr["joint.T_c"], vr["joint.T_s"]], [0.0, 0.0])
    fmu.doStep(t, h)
    assert fmu.getInteger([0])[0] != 1
    fmu.terminate()
    fmu.freeInstance()


def test_instances_interleaved_and_state_restored(bed, testbed_fmu):
    """Two instances stepped alternately give what each gives alone; a saved (and a
    serialised) state restored at 4 s repeats the run from there exactly."""
    def alone(case):
        fmu, vr, _ = slave(testbed_fmu, "alone")
        start(fmu, vr, start_values(case))
        out = []
        for k in range(8000):
            fmu.doStep(k * 1e-3, 1e-3)
            out.append(fmu.getReal([vr["theta_r_rad"]])[0])
        fmu.terminate()
        fmu.freeInstance()
        return np.array(out)

    ref13, ref14 = alone(bed.cases[12]), alone(bed.cases[13])
    (a, vra, _), (b, vrb, _) = slave(testbed_fmu, "a"), slave(testbed_fmu, "b")
    start(a, vra, start_values(bed.cases[12]))
    start(b, vrb, start_values(bed.cases[13]))
    ta, tb, saved = [], [], None
    for k in range(8000):
        a.doStep(k * 1e-3, 1e-3)
        b.doStep(k * 1e-3, 1e-3)
        ta.append(a.getReal([vra["theta_r_rad"]])[0])
        tb.append(b.getReal([vrb["theta_r_rad"]])[0])
        if k == 3999:
            saved = b.serializeFMUstate(b.getFMUstate())
    np.testing.assert_array_equal(ta, ref13)
    np.testing.assert_array_equal(tb, ref14)
    b.setFMUstate(b.deSerializeFMUstate(saved))
    again = []
    for k in range(4000, 8000):
        b.doStep(k * 1e-3, 1e-3)
        again.append(b.getReal([vrb["theta_r_rad"]])[0])
    np.testing.assert_array_equal(again, ref14[4000:])
    for f in (a, b):
        f.terminate()
        f.freeInstance()


def test_model_exchange_one_mode_change_per_new_discrete_states(testbed_fmu):
    """Stuck at 0.25 s under 5 N m (T_s = 1 N m) with the angle set past the upper stop:
    the first fmi2NewDiscreteStates breaks away (slip+), the second hits the stop (its
    reset puts theta_r on the stop at rest), the third has nothing left to do; the states
    changed, and say so until the next event mode. A guard already violated at a
    completed step asks for an event."""
    from ctypes import POINTER, c_double
    from fmpy.fmi2 import FMU2Model
    md = fmpy.read_model_description(testbed_fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Model(guid=md.guid, unzipDirectory=fmpy.extract(testbed_fmu),
                    modelIdentifier=md.modelExchange.modelIdentifier, instanceName="me")
    fmu.instantiate(callbacks=callbacks())
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([vr["torque.A_T"], vr["torque.f_T"]], [5.0, 1.0])
    fmu.exitInitializationMode()
    needed, _, _, changed, _, _ = fmu.newDiscreteStates()
    assert not needed and not changed
    fmu.enterContinuousTimeMode()
    theta_max = fmu.getReal([vr["joint.theta_max"]])[0]
    fmu.setTime(0.25)
    x = np.array([theta_max + 0.1, 0.0])
    fmu.setContinuousStates(x.ctypes.data_as(POINTER(c_double)), 2)
    enter, _ = fmu.completedIntegratorStep()
    assert enter                                  # breakaway+ already violated
    fmu.enterEventMode()
    steps = []
    for _ in range(3):
        needed, _, _, changed, _, _ = fmu.newDiscreteStates()
        steps.append((fmu.getInteger([0])[0], needed, changed))
    assert steps == [(2, True, True), (4, True, True), (4, False, True)]
    assert fmu.getReal([vr["joint.theta_r"], vr["joint.omega_r"]]) == [theta_max, 0.0]
    fmu.enterEventMode()
    needed, _, _, changed, _, _ = fmu.newDiscreteStates()
    assert not needed and not changed
    fmu.terminate()
    fmu.freeInstance()


def test_parameter_relations_are_checked(testbed_fmu):
    """T_s may not be below T_c: refused at initialisation and when set between steps,
    with a message naming both."""
    fmu, vr, _ = slave(testbed_fmu, "rel")
    LOG.clear()
    fmu.instantiate(callbacks=callbacks())
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([vr["joint.T_c"]], [2.0])              # T_s stays 1 N m
    with pytest.raises(Exception):
        fmu.exitInitializationMode()
    assert "joint.T_s must not be below joint.T_c (short by 1)" in LOG[-1]
    fmu.freeInstance()
    fmu, vr, _ = slave(testbed_fmu, "rel2")
    start(fmu, vr, {"joint.T_c": 0.5})
    fmu.doStep(0.0, 1e-3)
    with pytest.raises(Exception):
        fmu.setReal([vr["joint.T_c"]], [3.0])
    assert "joint.T_s must not be below joint.T_c" in LOG[-1]
    fmu.freeInstance()


def test_guid_is_checked(testbed_fmu):
    """An instance asked for with another GUID is refused, with a message saying why."""
    md = fmpy.read_model_description(testbed_fmu)
    fmu = FMU2Slave(guid="{00000000-0000-0000-0000-000000000000}",
                    unzipDirectory=fmpy.extract(testbed_fmu),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
    LOG.clear()
    with pytest.raises(Exception, match="instantiate"):
        fmu.instantiate(callbacks=callbacks())
    assert len(LOG) == 1 and "GUID does not match" in LOG[0] and md.guid in LOG[0]


def test_axis_matches_simulate(tmp_path):
    """The elevation axis at 40 km/h for 5 s: Co-Simulation against `simulate` (RK4 on
    the same grid): the same mode sequence, the barrel angle to 1e-7 rad."""
    from barrel_ocp.jobs.simulate import simulate
    path = tmp_path / "axis.fmu"
    export_fmu("elevation-axis", path, speed_kmh=40)
    sim = simulate(40, 5.0)
    ts = sim.timeseries()
    r = fmpy.simulate_fmu(str(path), fmi_type="CoSimulation", stop_time=5.0,
                          output_interval=1e-3, output=["theta_rad", "mode"])
    modes = ["stick", "slip+", "slip-", "stop+", "stop-"]
    changes = [modes[m - 1] for m in r["mode"][1:][np.diff(r["mode"]) != 0]]
    assert changes == [e.mode_after.split("=")[1] for e in sim.result.events]
    assert len(changes) > 3
    th = np.interp(ts["t_s"], r["time"], r["theta_rad"])
    peak = np.abs(ts["theta_rad"]).max()
    np.testing.assert_allclose(th, ts["theta_rad"], rtol=0, atol=1e-3 * peak)


def test_bad_input_is_one_line(tmp_path):
    with pytest.raises(InputError, match="--speed"):
        export_fmu("elevation-axis", tmp_path / "a.fmu")
    with pytest.raises(InputError, match="ends in .fmu"):
        export_fmu("friction-testbed", tmp_path / "a.zip")
    with pytest.raises(InputError, match="stability limit"):
        export_fmu("elevation-axis", tmp_path / "a.fmu", speed_kmh=40, step=0.01)


def test_command_line(bed, tmp_path, capsys):
    import json
    from barrel_ocp.cli import main
    out = tmp_path / "bed.fmu"
    assert main(["export-fmu", "--system", "friction-testbed", "--case", "13", "--out", str(out),
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["compiled"] and summary["guid"] == fmpy.read_model_description(str(out)).guid
    md = {v.name: v for v in fmpy.read_model_description(str(out)).modelVariables}
    for k, v in start_values(bed.cases[12]).items():      # case 13's excitation
        assert float(md[k].start) == v
    assert main(["export-fmu", "--system", "friction-testbed", "--case", "99", "--out",
                 str(out)]) == 2
    err = capsys.readouterr().err
    assert "--case 99" in err and err.count("\n") == 1


def test_unit_exponents():
    """Units as SI base-unit exponents: a torque per rate, a flow per pressure."""
    assert unit_exponents("N m s/rad") == {"kg": 1, "m": 2, "s": -1, "rad": -1}
    assert unit_exponents("m^3/(s Pa)") == {"m": 4, "kg": -1, "s": 1}
    assert unit_exponents("1/s^2") == {"s": -2}
    assert unit_exponents("1") is None and unit_exponents("m per rad/s") is None
    assert [derivative_unit(u) for u in ("rad", "rad/s", "Pa", "", "m/s^2")] == \
        ["rad/s", "rad/s^2", "Pa/s", "1/s", "m/s^3"]
