"""Write an FMI 2.0 FMU (Model Exchange and Co-Simulation in one binary) of an assembled
hybrid system.

What goes into it, for every mode of the system (`System.all_modes`), as CasADi-generated
C (`fixed_step.c_source`, the fast path's code generation) in sources/model.c:

    bo_m<i>_f    (t, x, p) -> xdot                       the mode's right-hand side
    bo_m<i>_g    (t, x, p) -> g, dg/dt, |dg/dx| nominal   guards, their rates, noise scales
    bo_m<i>_y    (t, x, p) -> outputs                     the named output columns
    bo_m<i>_jac  (t, x, p) -> d xdot / dx                 for the RK4 stability check
    bo_m<i>_rk4  (x0, [p; t0; h]) -> x(t0 + h)            one RK4 step (`fixed_step.rk4_part`)
    bo_m<i>_r<j> (t, x, p) -> x+                          the reset of guard j
    bo_x0        (p) -> x0                                the initial state

with tables (guard counts, targets, names; parameter names, start values, bounds) that the
wrapper sources/fmu.c (package data) reads. The GUID is a hash of modelDescription.xml
and the sources; fmi2Instantiate refuses any other. The shared library is compiled with
the system's C compiler and cached on disk like the fast path's libraries.
"""
from __future__ import annotations

import hashlib
import re
import tempfile
import time
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from .. import __version__
from ..core import fixed_step
from ..core.assembly import System
from ..core.fragment import time as tsym
from ..errors import InputError

HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")


@dataclass
class FmuModel:
    """What to export. `params`: start values (in `system.param_names` order); `fixed`:
    {parameter: why} for parameters derived at export (declared variability="fixed");
    `x0`: Function (p) -> initial state; `outputs`: {column name: (model variable, unit)};
    `step`: the Co-Simulation RK4 step [s]; `checks`: [(SX in system.p, message)], each
    to be >= 0 at initialisation and after a parameter change (the parameters' `at_least`
    relations are added to them); the event rules' numbers as in
    `HybridIntegrator` (atol on nominal-scaled states, event_tol [s], ...)."""

    system: System
    identifier: str
    description: str
    params: np.ndarray
    x0: ca.Function
    outputs: dict
    step: float
    fixed: dict = field(default_factory=dict)
    checks: list = field(default_factory=list)
    atol: float = 1e-9
    event_tol: float = 1e-10
    max_chain: int = 8
    chatter_count: int = 40
    chatter_window: float = 1e-3
    stop_time: float = 20.0
    output_step: float = 1e-3


# ---- code ----------------------------------------------------------------------------------
def _functions(m: FmuModel):
    """The CasADi Functions of every mode and the mode tables."""
    s = m.system
    t, x, p = tsym, s.x, s.p
    args, argn = [t, x, p], ["t", "x", "p"]
    nominal = ca.DM(s.nominal)
    modes = s.all_modes()
    funcs, table = [], []
    for i, mode in enumerate(modes):
        mm = s.mode_model(mode)
        xdot, g = ca.densify(mm.exprs["xdot"]), ca.densify(mm.exprs["g"])
        fx = ca.Function("fx", args, [xdot])
        gx = ca.jacobian(g, x)
        gdot = ca.mtimes(gx, xdot) + ca.jacobian(g, t)
        noise = ca.mtimes(ca.fabs(gx), nominal)
        vals = mm.exprs["values"]
        y = ca.vertcat(*[vals[s.value_names.index(v)] for v, _ in m.outputs.values()])
        u = ca.SX(0, 1)
        opts = {"cse": True}
        F = lambda name, outs: ca.Function(f"bo_m{i}_{name}", args, [ca.densify(o) for o in outs],
                                           argn, [f"o{k}" for k in range(len(outs))], opts)
        funcs += [F("f", [xdot]), F("g", [g, ca.densify(gdot), ca.densify(noise)]),
                  F("y", [y]), F("jac", [ca.jacobian(xdot, x)]),
                  fixed_step.rk4_part(lambda tt, z: fx(tt, z, p), x, p, u, 1, f"bo_m{i}_rk4")]
        resets, targets, names = [], [], []
        for j, ((hi, guard), R) in enumerate(zip(mm.guard_list, mm.resets)):
            funcs.append(F(f"r{j}", [R(t, x, p, u)]))
            tgt = list(mode)
            tgt[hi] = guard.target
            resets.append(f"bo_m{i}_r{j}")
            targets.append(modes.index(tuple(tgt)))
            path = guard.fragment.path
            names.append(f"{path}.{guard.name}" if path else guard.name)
        table.append({"name": s.mode_names(mode), "ng": g.shape[0], "resets": resets,
                      "targets": targets, "guards": names})
    funcs.append(ca.Function("bo_x0", [p], [ca.densify(m.x0(p))], ["p"], ["x0"], {"cse": True}))
    checks = parameter_checks(m)
    c = ca.vertcat(*[e for e, _ in checks]) if checks else ca.SX(1, 1)
    funcs.append(ca.Function("bo_checks", [p], [ca.densify(c)], ["p"], ["c"], {"cse": True}))
    return funcs, table, modes


def parameter_checks(m: FmuModel) -> list:
    """[(SX >= 0 required, message)]: the parameters' `at_least` relations, then m.checks."""
    s = m.system
    out = []
    for n in s.param_names:
        low = s.var_by_name[n].at_least
        if low is not None:
            ln = f"{low.fragment.path}.{low.name}" if low.fragment.path else low.name
            out.append((s.var_by_name[n].sym - low.sym, f"{n} must not be below {ln}"))
    return out + list(m.checks)


def _c_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _c_num(v: float) -> str:
    if np.isinf(v):
        return "HUGE_VAL" if v > 0 else "-HUGE_VAL"
    return repr(float(v))


def _c_array(ctype, name, items, fmt):
    body = ", ".join(fmt(v) for v in items) if len(items) else "0"
    return f"const {ctype} {name}[{max(len(items), 1)}] = {{{body}}};\n"


def sources(m: FmuModel) -> dict:
    """{file name: text} of the generated C (model.h without its GUID line: `GUID_LINE`)."""
    s = m.system
    funcs, table, modes = _functions(m)
    ng = max([t["ng"] for t in table] + [0])
    nga = max(ng, 1)
    nx, npar, ny = len(s.state_names), len(s.param_names), len(m.outputs)
    sz = {k: max(getattr(F, k)() for F in funcs) for k in ("sz_arg", "sz_res", "sz_iw", "sz_w")}
    h = [f"/* {m.identifier}: generated by barrel-ocp {__version__} export-fmu. */",
         "#ifndef BO_MODEL_H", "#define BO_MODEL_H", "#include <math.h>",
         "#ifndef casadi_real", "#define casadi_real double", "#endif",
         "#ifndef casadi_int", "#define casadi_int long long int", "#endif",
         "GUID_LINE",
         f"#define BO_NX {nx}", f"#define BO_NP {npar}", f"#define BO_NY {ny}",
         f"#define BO_NG {ng}", f"#define BO_NMODES {len(modes)}",
         f"#define BO_INITIAL_MODE {modes.index(s.initial_mode)}",
         f"#define BO_NCHECK {len(parameter_checks(m))}",
         f"#define BO_STEP {m.step!r}", f"#define BO_ATOL {m.atol!r}",
         f"#define BO_EVENT_TOL {m.event_tol!r}", f"#define BO_MAX_CHAIN {int(m.max_chain)}",
         f"#define BO_CHATTER_COUNT {int(m.chatter_count)}",
         f"#define BO_CHATTER_WINDOW {m.chatter_window!r}",
         f"#define BO_SAFE_RADIUS {fixed_step.SAFE_RADIUS!r}",
         f"#define BO_STABILITY_MARGIN {fixed_step.STABILITY_MARGIN!r}",
         *[f"#define BO_{k.upper()} {max(int(v), 1)}" for k, v in sz.items()],
         "typedef int (*bo_fn)(const casadi_real **arg, casadi_real **res, casadi_int *iw, "
         "casadi_real *w, int mem);",
         "typedef struct {", "    const char *name;", "    int ng;",
         "    bo_fn f, g, y, jac, rk4;", f"    bo_fn reset[{nga}];", f"    int target[{nga}];",
         f"    const char *guard[{nga}];", "} bo_mode;",
         "extern const bo_mode BO_MODES[BO_NMODES];", "extern const bo_fn BO_X0, BO_CHECKS;",
         "extern const char *const BO_CHECK_MSG[];",
         f"extern const double BO_P_START[{max(npar, 1)}], BO_P_MIN[{max(npar, 1)}], "
         f"BO_P_MAX[{max(npar, 1)}], BO_NOMINAL[{max(nx, 1)}];",
         f"extern const int BO_P_TUNABLE[{max(npar, 1)}];",
         f"extern const char *const BO_P_NAME[{max(npar, 1)}];", "#endif", ""]
    code = fixed_step.c_source(funcs, "model")
    c = ["/* generated by barrel-ocp export-fmu: the model's CasADi Functions and their tables */",
         "#define CASADI_SYMBOL_EXPORT static", '#include "model.h"', code, ""]
    rows = []
    for i, t in enumerate(table):
        pad = nga - len(t["resets"])
        rows.append("    {" + ", ".join([
            _c_str(t["name"]), str(t["ng"]), f"bo_m{i}_f", f"bo_m{i}_g", f"bo_m{i}_y",
            f"bo_m{i}_jac", f"bo_m{i}_rk4",
            "{" + ", ".join(t["resets"] + ["0"] * pad) + "}",
            "{" + ", ".join([str(v) for v in t["targets"]] + ["0"] * pad) + "}",
            "{" + ", ".join([_c_str(v) for v in t["guards"]] + ["0"] * pad) + "}"]) + "}")
    c.append("const bo_mode BO_MODES[BO_NMODES] = {\n" + ",\n".join(rows) + "\n};\n")
    c.append("const bo_fn BO_X0 = bo_x0;\nconst bo_fn BO_CHECKS = bo_checks;\n")
    c.append(_c_array("char *const", "BO_CHECK_MSG", [t for _, t in parameter_checks(m)], _c_str))
    bounds = [s.var_by_name[n].bounds for n in s.param_names]
    c.append(_c_array("double", "BO_P_START", list(m.params), _c_num))
    c.append(_c_array("double", "BO_P_MIN", [b[0] for b in bounds], _c_num))
    c.append(_c_array("double", "BO_P_MAX", [b[1] for b in bounds], _c_num))
    c.append(_c_array("double", "BO_NOMINAL", list(s.nominal), _c_num))
    c.append(_c_array("int", "BO_P_TUNABLE", [n not in m.fixed for n in s.param_names],
                      lambda v: str(int(v))))
    c.append(_c_array("char *const", "BO_P_NAME", s.param_names, _c_str))
    return {"model.h": "\n".join(h), "model.c": "\n".join(c)}


# ---- units ---------------------------------------------------------------------------------
#: SI base-unit exponents (kg, m, s, A, K, mol, cd, rad) and factor of the unit symbols in
#: the model files' unit strings (after conversion to SI on load).
_BASE = {"kg": {"kg": 1}, "m": {"m": 1}, "s": {"s": 1}, "rad": {"rad": 1}, "K": {"K": 1},
         "A": {"A": 1}, "N": {"kg": 1, "m": 1, "s": -2}, "Pa": {"kg": 1, "m": -1, "s": -2},
         "Hz": {"s": -1}, "J": {"kg": 1, "m": 2, "s": -2}, "W": {"kg": 1, "m": 2, "s": -3}}


def unit_exponents(unit: str) -> dict | None:
    """{base unit: exponent} of a unit string such as 'N m s/rad' or 'm^3/(s Pa)'; None
    for a dimensionless ('', '1') or unparsable one (it is then exported without a unit)."""
    u = unit.strip()
    if u in ("", "1"):
        return None
    m = re.fullmatch(r"([^/()]+?)(?:\s*/\s*(\(([^()]+)\)|[^/()]+))?", u)
    if not m:
        return None
    out: dict = {}
    for part, sign in ((m.group(1), 1), (m.group(3) or m.group(2) or "", -1)):
        for tok in part.split():
            if tok == "1":          # '1/s': a numerator of one
                continue
            mt = re.fullmatch(r"([A-Za-z]+)(?:\^(-?[0-9]+))?", tok)
            if not mt or mt.group(1) not in _BASE:
                return None
            for b, e in _BASE[mt.group(1)].items():
                out[b] = out.get(b, 0) + sign * e * int(mt.group(2) or 1)
    return {k: v for k, v in out.items() if v} or None


def derivative_unit(unit: str) -> str:
    """The unit of a time derivative: 'rad' -> 'rad/s', 'm/s' -> 'm/s^2', '' -> '1/s'."""
    u = unit.strip()
    if u in ("", "1"):
        return "1/s"
    m = re.fullmatch(r"(.+)/s(?:\^([0-9]+))?", u)
    if m:
        return f"{m.group(1)}/s^{int(m.group(2) or 1) + 1}"
    return u + "/s" if "/" not in u else ""


# ---- model description -------------------------------------------------------------------------
def model_description(m: FmuModel, guid: str) -> str:
    s = m.system
    nx = len(s.state_names)
    modes = s.all_modes()
    ng = max(s.mode_model(md).exprs["g"].shape[0] for md in modes)
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": m.identifier, "guid": guid,
        "description": m.description, "generationTool": f"barrel-ocp {__version__}",
        "variableNamingConvention": "structured", "numberOfEventIndicators": str(ng)})
    files = ["model.c", "fmu.c"]
    for kind, attrs in (("ModelExchange", {}),
                        ("CoSimulation", {"canHandleVariableCommunicationStepSize": "true"})):
        el = ET.SubElement(root, kind, {"modelIdentifier": m.identifier,
                                        "canGetAndSetFMUstate": "true",
                                        "canSerializeFMUstate": "true",
                                        "canNotUseMemoryManagementFunctions": "false", **attrs})
        sf = ET.SubElement(el, "SourceFiles")
        for f in files:
            ET.SubElement(sf, "File", {"name": f})
    out_units = {col: u for col, (_, u) in m.outputs.items()}
    units = {}
    for u in ([s.var_by_name[n].unit for n in s.state_names + s.param_names]
              + [derivative_unit(s.var_by_name[n].unit) for n in s.state_names]
              + list(out_units.values())):
        e = unit_exponents(u or "")
        if e:
            units[u] = e
    ud = ET.SubElement(root, "UnitDefinitions")
    for u, e in sorted(units.items()):
        ET.SubElement(ET.SubElement(ud, "Unit", {"name": u}), "BaseUnit",
                      {k: str(v) for k, v in e.items()})
    lc = ET.SubElement(root, "LogCategories")
    ET.SubElement(lc, "Category", {"name": "logEvents", "description": "mode changes"})
    ET.SubElement(lc, "Category", {"name": "logStatusError", "description": "errors"})
    ET.SubElement(root, "DefaultExperiment", {"startTime": "0", "stopTime": repr(m.stop_time),
                                              "stepSize": repr(m.output_step)})
    mv = ET.SubElement(root, "ModelVariables")
    index = 0

    def var(name, attrs, real=None, typ="Real"):
        nonlocal index
        el = ET.SubElement(mv, "ScalarVariable", {"name": name, **attrs})
        ET.SubElement(el, typ, {k: v for k, v in (real or {}).items() if v is not None})
        index += 1
        return index

    unit_of = lambda u: u if u in units else None
    states, ders, outs = [], [], []
    for k, n in enumerate(s.state_names):
        v = s.var_by_name[n]
        states.append(var(n, {"valueReference": str(k), "causality": "local",
                              "variability": "continuous", "initial": "calculated",
                              "description": (v.doc or n) + " (from x0(p))"},
                          {"unit": unit_of(v.unit), "nominal": repr(float(s.nominal[k]))}))
    for k, n in enumerate(s.state_names):
        v = s.var_by_name[n]
        du = derivative_unit(v.unit)
        ders.append(var(f"der({n})", {"valueReference": str(nx + k), "causality": "local",
                                      "variability": "continuous"},
                        {"derivative": str(states[k]), "unit": unit_of(du)}))
    for k, n in enumerate(s.param_names):
        v = s.var_by_name[n]
        lo, hi = v.bounds
        desc = v.doc or n
        if n in m.fixed:
            desc += f" (fixed: {m.fixed[n]})"
        var(n, {"valueReference": str(2 * nx + k), "causality": "parameter",
                "variability": "fixed" if n in m.fixed else "tunable", "initial": "exact",
                "description": desc},
            {"start": repr(float(m.params[k])), "unit": unit_of(v.unit),
             "min": repr(float(lo)) if np.isfinite(lo) else None,
             "max": repr(float(hi)) if np.isfinite(hi) else None})
    base = 2 * nx + len(s.param_names)
    for k, (col, (v, _)) in enumerate(m.outputs.items()):
        outs.append(var(col, {"valueReference": str(base + k), "causality": "output",
                              "variability": "continuous", "initial": "calculated",
                              "description": f"model variable {v}"},
                        {"unit": unit_of(out_units[col])}))
    names = ", ".join(f"{i + 1} {s.mode_names(md)}" for i, md in enumerate(modes))
    outs.append(var("mode", {"valueReference": "0", "causality": "output",
                             "variability": "discrete", "initial": "calculated",
                             "description": f"hybrid mode: {names}"}, {}, "Integer"))
    ms = ET.SubElement(root, "ModelStructure")
    for tag, idx in (("Outputs", outs), ("Derivatives", ders),
                     ("InitialUnknowns", sorted(states + ders + outs))):
        el = ET.SubElement(ms, tag)
        for i in idx:
            ET.SubElement(el, "Unknown", {"index": str(i)})
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


# ---- the FMU ---------------------------------------------------------------------------------
def write_fmu(m: FmuModel, out, compile=True) -> dict:
    """Write the FMU to `out` (a .fmu zip, replaced whole). Returns {guid, compiled,
    compiler, cflags, compile_s, library_reused, n_modes, n_event_indicators}."""
    out = Path(out)
    if out.suffix.lower() != ".fmu":
        raise InputError(f"--out {out}: an FMU's file name ends in .fmu")
    if not m.identifier.isidentifier():
        raise InputError(f"model identifier {m.identifier!r} is not a C identifier")
    if not out.parent.is_dir():
        raise InputError(f"--out {out}: the directory {out.parent} does not exist")
    if m.system.input_names:
        raise InputError(f"the system has inputs ({', '.join(m.system.input_names)}); the FMU "
                         "export handles systems without inputs only")
    src = sources(m)
    pkg = resources.files("barrel_ocp.fmu") / "c"
    static = {n: (pkg / n).read_text() for n in ("fmu.c", *HEADERS)}
    md0 = model_description(m, "GUID")
    digest = hashlib.sha256("\0".join([md0, src["model.h"], src["model.c"], static["fmu.c"]])
                            .encode()).hexdigest()
    guid = "{%s-%s-%s-%s-%s}" % (digest[:8], digest[8:12], digest[12:16], digest[16:20],
                                 digest[20:32])
    src["model.h"] = src["model.h"].replace("GUID_LINE", f"#define BO_GUID {_c_str(guid)}")
    md = model_description(m, guid)
    info = {"guid": guid, "compiled": False, "n_modes": len(m.system.all_modes()),
            "n_event_indicators": int(md.split('numberOfEventIndicators="')[1].split('"')[0])}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "sources").mkdir()
        for n, text in {**src, **static}.items():
            (d / "sources" / n).write_text(text)
        so = None
        if compile:
            so = _compile(d / "sources", m.identifier, src, static, info)
        part = out.with_name(f".{out.name}.part")   # the FMU appears whole or not at all
        try:
            with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
                z.writestr("modelDescription.xml", md)
                for n in sorted({**src, **static}):
                    z.write(d / "sources" / n, f"sources/{n}")
                if so is not None:
                    z.write(so, f"binaries/linux64/{m.identifier}.so")
            part.replace(out)
        finally:
            part.unlink(missing_ok=True)
    return info


def _compile(srcdir: Path, identifier: str, src: dict, static: dict, info: dict):
    """The shared library, from the cache if the same sources were compiled before."""
    cc = fixed_step.find_compiler()
    info["compiler"] = cc
    if cc is None:
        raise InputError("no C compiler found (gcc, cc or $CC) to build the FMU's binary; "
                         "install one or give --no-compile for a sources-only FMU")
    t0 = time.perf_counter()
    size = len(src["model.c"])
    flags = fixed_step.CFLAGS if size <= fixed_step.LARGE_SOURCE else ("-O0", *fixed_step.CFLAGS[1:])
    flags = (*flags, "-fvisibility=hidden", "-std=c99")
    info["cflags"] = " ".join(flags)
    key = hashlib.sha256("\0".join([*src.values(), *static.values(), cc, " ".join(flags)])
                         .encode()).hexdigest()[:24]
    cache = fixed_step.cache_dir()
    so = cache / f"fmu_{identifier}_{key}.so"
    info["library_reused"] = so.exists()
    if not so.exists():
        try:
            cache.mkdir(parents=True, exist_ok=True)
            fixed_step.build_shared(cc, [srcdir / "fmu.c", srcdir / "model.c"], so, flags,
                                    include=[srcdir])
        except OSError as e:
            raise InputError(f"compiling the FMU with {cc} failed: {e}") from None
    info["compiled"] = True
    info["compile_s"] = time.perf_counter() - t0
    return so
