"""Model files: reading, unit conversion to SI, validation against the system's declared
parameters, and writing.

A model file is TOML. Parameters live under `[parameters.<fragment path>]`, each an inline
table `{ value = ..., unit = "...", source = "..." }`; the value is converted from its unit
to the unit the fragment declares (deg -> rad, mm -> m, bar -> Pa, km/h -> m/s, ...).
States' nominal values (typical magnitudes, the integrator's scaling) may be given the same
way under `[nominal.<fragment path>]`. Other top-level tables (options, tune, run, cases,
gains, meta) belong to the system that reads them; their names are checked on load
against `SCHEMA` (an unknown one is refused, naming the nearest valid name), and in
`ModelFile.values_for` the parameters against the system's declarations (units required
where the parameter has a dimension, declared bounds, none missing).
"""
from __future__ import annotations

import copy
import difflib
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import InputError

#: Units that mean "dimensionless"; a parameter declared with one of them may omit `unit`.
DIMENSIONLESS = ("", "1", "-")

#: What a file may hold besides [parameters] and [nominal]: {table: {key: kind}}, kind
#: "num" (a finite number, with (lo, hi) as "num:lo:hi"), "str", "bool", "list",
#: "entry" ({ value, unit, source }), a dict (a sub-table) or a one-element list [dict]
#: (an array of tables). Names outside it are refused, naming the nearest valid one.
#: Values of the tune and friction-case tables are checked where they are read.
_CASE = {"name": "str", "speed_kmh": "num", "duration_s": "num", "peak_hull_rate": "num",
         "weight": "num", "road": "str", "hull": "str"}
SCHEMA = {
    "model": {"name": "str", "description": "str"},
    "options": {"road": "str", "hull": "str", "dff": "str", "dff_pole_rad_s": "num:1e-3:1e7",
                "settle_s": "num:0:1e4", "dt_s": "num:1e-6:0.1", "rtol": "num:1e-14:0.1",
                "atol": "num:1e-16:1", "cavitation_threshold": "entry"},
    "tune": {"free": "list", "dither": "bool", "rtol": "num", "atol": "num", "ks_rho": "num",
             "peak_weight": "num", "friction_ff_start": "str",
             "constraints": {"overshoot_max": "num", "min_damping": "num", "spool_limit": "bool",
                             "damping_first": "bool"},
             "step": {"height_rad": "num", "time_s": "num", "rise_s": "num",
                      "duration_s": "num", "weight": "num"},
             "bounds": "table", "cases": [_CASE], "robust": "table"},
    "run": {"duration_s": "num:1e-3:1e5", "dt_s": "num:1e-6:1"},
    "cases": [{"A_T": "num", "f_T": "num", "A_D": "num", "f_D": "num", "source": "str",
               "name": "str"}],
    "suspension": "table",
    "gains": "table", "meta": "table",
}


def nearest(name, choices) -> str:
    """'; did you mean X?' for the closest of `choices` to `name`, or the list of them."""
    close = difflib.get_close_matches(str(name), list(choices), n=1, cutoff=0.5)
    if close:
        return f"; did you mean {close[0]!r}?"
    return f"; allowed: {', '.join(choices)}" if choices else ""


def _check_tables(path, data, schema, where=""):
    """Refuse names and values in `data` that `schema` does not allow (see SCHEMA)."""
    for k, v in data.items():
        name = f"{where}{k}"
        if k not in schema:
            kind = "table" if isinstance(v, dict) else "key"
            raise InputError(f"{path}: unknown {kind} {name!r}"
                             f"{nearest(k, list(schema))}")
        kind = schema[k]
        if isinstance(kind, dict):
            if not isinstance(v, dict):
                raise InputError(f"{path}: {name} must be a table")
            _check_tables(path, v, kind, name + ".")
        elif isinstance(kind, list):
            if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
                raise InputError(f"{path}: {name} must be an array of tables [[{name}]]")
            for i, x in enumerate(v):
                _check_tables(path, x, kind[0], f"{name}[{i}].")
        elif kind == "table":
            if not isinstance(v, dict):
                raise InputError(f"{path}: {name} must be a table")
        elif kind == "str" and not isinstance(v, str):
            raise InputError(f"{path}: {name} = {v!r} must be a string")
        elif kind == "bool" and not isinstance(v, bool):
            raise InputError(f"{path}: {name} = {v!r} must be true or false")
        elif kind == "list" and not isinstance(v, list):
            raise InputError(f"{path}: {name} = {v!r} must be a list")
        elif kind == "entry" and not (isinstance(v, dict) and "value" in v):
            raise InputError(f"{path}: {name} must be {{ value = ..., unit = \"...\", "
                             "source = \"...\" }")
        elif kind.startswith("num"):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputError(f"{path}: {name} = {v!r} is not a finite number")
            lo, hi = (float(x) for x in kind.split(":")[1:]) if ":" in kind else (-math.inf, math.inf)
            if not lo <= v <= hi:
                raise InputError(f"{path}: {name} = {v!r} is outside [{lo:g}, {hi:g}]")


# (file unit, declared unit) -> factor.
_CONVERT = {
    ("deg", "rad"): math.pi / 180, ("mm", "m"): 1e-3, ("bar", "Pa"): 1e5, ("MPa", "Pa"): 1e6,
    ("km/h", "m/s"): 1 / 3.6, ("mm/Pa", "m/Pa"): 1e-3, ("mm per rad/s", "m per rad/s"): 1e-3,
    ("l/min", "m^3/s"): 1e-3 / 60, ("deg/h", "rad/s"): math.pi / 180 / 3600,
    ("deg/sqrt(h)", "rad/sqrt(s)"): math.pi / 180 / 60, ("t", "kg"): 1e3, ("Hz", "rad/s"): 2 * math.pi, ("deg/s", "rad/s"): math.pi / 180,
}


@dataclass
class ModelFile:
    """A parsed model file: SI parameter values by full name, their sources, the rest."""

    path: str
    data: dict
    params: dict = field(default_factory=dict)      # full name -> (value, unit as written)
    sources: dict = field(default_factory=dict)
    nominals: dict = field(default_factory=dict)    # full state name -> (value, unit)

    @property
    def name(self) -> str:
        return self.data.get("model", {}).get("name", Path(self.path).stem)

    def section(self, key, default=None):
        return self.data.get(key, {} if default is None else default)

    def values_for(self, system, computed=()) -> dict:
        """{full name: SI value} for the parameters `system` declares, checked: unknown
        names refused (naming the nearest declared one), a unit required wherever the
        parameter has a dimension, units converted, each value within the parameter's
        declared bounds, and every parameter without a default given (except those in
        `computed`, which the system derives)."""
        if not self.params:
            raise InputError(f"{self.path}: no [parameters.<fragment>] tables (this model's "
                             f"parameters: {', '.join(system.param_names[:6])}, ...)")
        out = {}
        for full, (value, unit) in self.params.items():
            v = system.var_by_name.get(full)
            if v is None or v.kind != "parameter":
                raise InputError(f"{self.path}: unknown parameter {full!r}"
                                 f"{nearest(full, system.param_names)}")
            where = f"{self.path}: {full}"
            if unit is None and v.unit not in DIMENSIONLESS:
                raise InputError(f"{where} has no unit; write {{ value = {value!r}, unit = "
                                 f"\"{v.unit}\", ... }} (or a unit that converts to {v.unit})")
            x = convert(value, unit or "", v.unit, where)
            lo, hi = v.bounds
            if not lo <= x <= hi:
                written = f"{where} = {value!r}{' ' + unit if unit else ''}"
                if hi == math.inf and 0 < lo <= 1e-12:
                    raise InputError(f"{written} must be > 0")
                if hi == math.inf and lo == 0:
                    raise InputError(f"{written} must be >= 0")
                raise InputError(f"{written} is outside its allowed range [{lo:g}, {hi:g}] "
                                 f"{v.unit}")
            out[full] = x
        missing = [n for n in system.param_names
                   if n not in out and n not in computed and system.var_by_name[n].default is None
                   and system.var_by_name[n].default_from is None]
        if missing:
            first = system.var_by_name[missing[0]]
            table, _, key = missing[0].rpartition(".")
            raise InputError(f"{self.path}: no value for parameter(s) {', '.join(missing)} "
                             f"(e.g. [parameters.{table}] {key} = {{ value = ..., unit = "
                             f"\"{first.unit}\", source = \"...\" }})")
        return out

    def nominals_for(self, system) -> dict:
        """{full state name: nominal in the state's SI unit} from the [nominal] tables (the
        names are checked by System.set_nominal)."""
        out = {}
        for full, (value, unit) in self.nominals.items():
            v = system.var_by_name.get(full)
            out[full] = convert(value, unit, v.unit if v is not None else unit,
                                f"{self.path}: nominal {full}")
        return out

    def param_vector(self, system, overrides: dict | None = None) -> np.ndarray:
        vals = self.values_for(system)
        vals.update(overrides or {})
        missing = [n for n in system.param_names
                   if n not in vals and system.var_by_name[n].default is None
                   and system.var_by_name[n].default_from is None]
        if missing:
            raise InputError(f"{self.path}: no value for parameter(s) {', '.join(missing)}")
        try:
            return system.param_vector(vals)
        except InputError as e:
            raise InputError(f"{self.path}: {e}") from None


def convert(value, unit: str, to_unit: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: value {value!r} is not a number")
    if not math.isfinite(value):
        raise InputError(f"{where}: value {value!r} is not finite")
    if unit is None or unit == to_unit or (unit in DIMENSIONLESS and to_unit in DIMENSIONLESS):
        return float(value)
    f = _CONVERT.get((unit, to_unit))
    if f is None:
        raise InputError(f"{where}: cannot convert unit {unit!r} to {to_unit!r}")
    return float(value) * f


def shipped(name: str) -> Path:
    """Path of a model file shipped with the package (e.g. 'elevation_axis'): installed as
    barrel_ocp.models, or the top-level models/ of a source tree run in place."""
    try:
        base = resources.files("barrel_ocp.models")
    except ModuleNotFoundError:
        base = Path(__file__).resolve().parents[2] / "models"
    return Path(str(base.joinpath(f"{name}.toml")))


def load_model(path) -> ModelFile:
    """Read a model file given by path, or by the name of a shipped model."""
    p = Path(path)
    if not p.suffix and not p.exists():
        p = shipped(str(path))
    if not p.is_file():
        raise InputError(f"model file {path} not found")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{p}: malformed TOML: {e}") from None
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a text (UTF-8 TOML) file") from None
    mf = ModelFile(str(p), data)
    if not data:
        raise InputError(f"{p}: empty model file (expected [parameters.<fragment>] tables)")
    _check_tables(p, {k: v for k, v in data.items() if k not in ("parameters", "nominal")},
                  {**SCHEMA, "parameters": "table", "nominal": "table"})
    _collect(mf, data.get("parameters", {}), "", mf.params, "parameters")
    _collect(mf, data.get("nominal", {}), "", mf.nominals, "nominal")
    return mf


def _collect(mf, table, prefix, into, section):
    """Entries { value, unit, source } of table [section.prefix] into `into` (full name ->
    (value, unit)); sources into mf.sources."""
    what = "parameter" if section == "parameters" else section
    if not isinstance(table, dict):
        raise InputError(f"{mf.path}: [{section}{'.' + prefix if prefix else ''}] must be a table")
    for k, v in table.items():
        full = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict) and "value" in v:
            extra = set(v) - {"value", "unit", "source", "doc", "note"}
            if extra:
                raise InputError(f"{mf.path}: {what} {full} has unknown keys {sorted(extra)}")
            unit = v.get("unit")
            if unit is not None and not isinstance(unit, str):
                raise InputError(f"{mf.path}: {what} {full}: unit = {unit!r} must be a string")
            into[full] = (v["value"], unit)
            mf.sources[full] = v.get("source", "")
            convert(v["value"], "", "", f"{mf.path}: {what} {full}")   # a number?
        elif isinstance(v, dict):
            _collect(mf, v, full, into, section)
        else:
            raise InputError(f"{mf.path}: {what} {full} must be a table "
                             "{ value = ..., unit = \"...\", source = \"...\" }")


def with_values(mf: ModelFile, updates: dict, source: str) -> dict:
    """A copy of the model file's data with parameters {full name: SI value} replaced
    (written in the declared SI unit, with `source`)."""
    data = copy.deepcopy(mf.data)
    for full, (value, unit) in updates.items():
        t = data.setdefault("parameters", {})
        *path, leaf = full.split(".")
        for k in path:
            t = t.setdefault(k, {})
        t[leaf] = {"value": float(value), "unit": unit, "source": source}
    return data


# ---- a small TOML writer for the files this project writes -------------------------------
def _fmt(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_fmt(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v)} to TOML")


def _key(k):
    return k if k.replace("_", "").replace("-", "").isalnum() else _fmt(k)


def dumps_toml(data: dict) -> str:
    """TOML text for nested tables whose leaves are scalars, arrays or inline tables
    (parameter entries are recognised by their 'value' key)."""
    lines = []

    def table(t, name):
        scalars = {k: v for k, v in t.items()
                   if not (isinstance(v, dict) and "value" not in v)
                   and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))}
        if scalars or not name:
            if name:
                lines.append(f"\n[{name}]")
            for k, v in scalars.items():
                lines.append(f"{_key(k)} = {_fmt(v)}")
        for k, v in t.items():
            sub = f"{name}.{_key(k)}" if name else _key(k)
            if isinstance(v, dict) and "value" not in v:
                table(v, sub)
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                for item in v:
                    lines.append(f"\n[[{sub}]]")
                    for kk, vv in item.items():
                        lines.append(f"{_key(kk)} = {_fmt(vv)}")

    table(data, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def write_toml(path, data: dict, overwrite=True):
    p = Path(path)
    if p.exists() and not overwrite:
        raise InputError(f"{p} exists; refusing to overwrite it")
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(dumps_toml(data), encoding="utf-8")
