"""The `sweep` job: Monte Carlo and design sweeps, many `simulate` runs on local worker
processes or a Dask cluster.

A spec file (TOML) names the axes, crossed into cases, and the parameter spreads drawn per
case::

    [sweep]
    duration_s = 5
    seed = 7                      # the draws of [spread] are reproducible from it
    [axes]
    speed_kmh = [20, 40]
    road = ["iso8608:C"]
    road_seed = {from = 1, to = 200}
    hull = ["rigid"]
    gains = ["table2"]            # or paths to gains files
    [spread]
    "cylinder.beta" = {dist = "uniform", rel = 0.2}
    "joint.T_c" = {dist = "normal", rel = 0.1}

Case `i` draws its spread from ``numpy.random.default_rng([seed, i])``, so a case's
parameters depend neither on the order the cases run in nor on the number of workers. A
spread varies the plant: the controller stays as designed for the nominal model (its spool
scale k_s and derived feed-forward are those of the model file's values).

Each finished case is one line of `results.jsonl` (written and fsynced as it finishes); a
rerun of the same spec by the same code skips the cases already there (the spec's hash
covers the spec, the files it names and the package's sources).

    import barrel_ocp as b
    r = b.sweep("spec.toml", out="out/sweep", workers=2)
    r.summary["metrics"]["rms_mrad"]["p95"]
"""
from __future__ import annotations

import concurrent.futures as cf
import difflib
import functools
import hashlib
import itertools
import json
import math
import multiprocessing as mp
import multiprocessing.connection as mp_connection
import os
import signal
import sys
import threading
import time
import tomllib
from collections import OrderedDict
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import BarrelError, InputError

__all__ = ["Spec", "SweepResult", "load_spec", "make_executor", "run_case", "sweep",
           "statistics", "METRICS"]

#: [sweep] keys: {key: what it is}.
SWEEP_KEYS = {"duration_s": "seconds simulated per case (> 0)",
              "seed": "integer >= 0 the [spread] draws come from",
              "settle_s": "metrics start after this time [s] (default: the model file's)",
              "model": "model file path (relative to the spec) or shipped name",
              "dff": "thesis | derived | none", "dither": "true | false"}
#: Axes, in the order a case lists them, with their defaults (one value each).
AXES = {"speed_kmh": [40.0], "road": ["iso8608:C"], "road_seed": [None], "hull": ["rigid"],
        "gains": ["table2"]}
DISTS = ("uniform", "normal", "lognormal")
#: The metrics of a case that summary.json gives statistics of.
METRICS = ("peak_mrad", "rms_mrad", "peak_mil", "rms_mil", "events")
PERCENTILES = (5, 50, 90, 95, 99)
#: Pool restarts after a worker process died, before the cases still open are recorded
#: with the error "worker died".
MAX_RESTARTS = 3


# ---- the spec -----------------------------------------------------------------------------
@dataclass
class Spec:
    """A parsed spec file. `cases()`: the crossed axes, each with its id."""

    path: str
    duration_s: float
    seed: int
    settle_s: float | None
    model: str
    dff: str | None
    dither: bool
    axes: dict                                    # axis -> list of values
    spread: dict                                  # parameter -> {dist, rel | abs}
    hash: str = ""
    files: list = field(default_factory=list)     # files whose content the hash covers

    def cases(self) -> list:
        """[{id, axes: {axis: value}, draws: {parameter: standard draw}}] of every case."""
        names = list(self.axes)
        out = []
        for i, vals in enumerate(itertools.product(*(self.axes[n] for n in names))):
            out.append({"id": i, "axes": dict(zip(names, vals)), "draws": self.draws(i)})
        return out

    def draws(self, case_id: int) -> dict:
        """{parameter: standard draw} of case `case_id`: U(-1, 1) for uniform, N(0, 1)
        for normal and lognormal, from default_rng([seed, case_id])."""
        rng = np.random.default_rng([self.seed, case_id])
        return {k: float(rng.uniform(-1.0, 1.0) if s["dist"] == "uniform" else rng.standard_normal())
                for k, s in self.spread.items()}


def _nearest(word, allowed) -> str:
    near = difflib.get_close_matches(str(word), list(allowed), n=1)
    return f"did you mean {near[0]!r}? " if near else ""


def _number(where, v, lo=-math.inf, hi=math.inf, lo_open=False, integer=False):
    ok = not isinstance(v, bool) and isinstance(v, int if integer else (int, float))
    ok = ok and math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
    if not ok:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise InputError(f"{where} = {v!r}; allowed: {'an integer' if integer else 'a number'} in {rng}")
    return int(v) if integer else float(v)


def _axis_values(where, v, integer=False) -> list:
    """A list, a scalar, or {from, to[, step]} (integers, both ends included)."""
    if isinstance(v, dict):
        bad = set(v) - {"from", "to", "step"}
        if bad or not {"from", "to"} <= set(v):
            raise InputError(f"{where} = {v!r}; a range is {{from = INT, to = INT[, step = INT]}}")
        a = _number(f"{where}.from", v["from"], integer=True)
        b = _number(f"{where}.to", v["to"], integer=True)
        step = _number(f"{where}.step", v.get("step", 1), lo=1, integer=True)
        if b < a:
            raise InputError(f"{where} = {{from = {a}, to = {b}}} is empty; allowed: to >= from")
        v = list(range(a, b + 1, step))
    elif not isinstance(v, list):
        v = [v]
    if not v:
        raise InputError(f"{where} = [] is empty; give at least one value")
    return v


def load_spec(path) -> Spec:
    """Read and check a spec file; every bad key or value is refused in one line naming
    the file, the key, the value and what is allowed."""
    from ..components.road import parse_hull, parse_road
    from ..config.gains import read_gains
    from ..config.model_file import load_model, shipped

    p = Path(path)
    try:
        raw = p.read_bytes()
        data = tomllib.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        raise InputError(f"sweep spec {p} not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise InputError(f"sweep spec {p}: not readable TOML ({e})") from None
    for k in data:
        if k not in ("sweep", "axes", "spread"):
            raise InputError(f"{p}: unknown table [{k}]; {_nearest(k, ('sweep', 'axes', 'spread'))}"
                             "allowed: [sweep], [axes], [spread]")
        if not isinstance(data[k], dict):
            raise InputError(f"{p}: {k} must be a table")
    sw = data.get("sweep", {})
    for k in sw:
        if k not in SWEEP_KEYS:
            raise InputError(f"{p}: unknown key sweep.{k}; {_nearest(k, SWEEP_KEYS)}"
                             f"allowed: {', '.join(SWEEP_KEYS)}")
    if "duration_s" not in sw:
        raise InputError(f"{p}: sweep.duration_s missing (seconds simulated per case)")
    duration = _number(f"{p}: sweep.duration_s", sw["duration_s"], lo=0, lo_open=True)
    seed = _number(f"{p}: sweep.seed", sw.get("seed", 0), lo=0, integer=True)
    settle = sw.get("settle_s")
    if settle is not None:
        settle = _number(f"{p}: sweep.settle_s", settle, lo=0, hi=duration)
        if settle >= duration:
            raise InputError(f"{p}: sweep.settle_s = {settle:g} must be below duration_s = {duration:g}")
    here = p.resolve().parent

    def resolve(name):          # a file beside the spec, else a shipped name or path as is
        q = here / name
        return str(q) if q.is_file() else name

    model = sw.get("model", "elevation_axis")
    if not isinstance(model, str):
        raise InputError(f"{p}: sweep.model = {model!r}; allowed: a model file path or shipped name")
    model = resolve(model)
    mf = load_model(model)
    dff = sw.get("dff")
    if dff is not None and dff not in ("thesis", "derived", "none"):
        raise InputError(f"{p}: sweep.dff = {dff!r}; {_nearest(dff, ('thesis', 'derived', 'none'))}"
                         "allowed: thesis, derived, none")
    dither = sw.get("dither", True)
    if not isinstance(dither, bool):
        raise InputError(f"{p}: sweep.dither = {dither!r}; allowed: true, false")

    ax = data.get("axes", {})
    for k in ax:
        if k not in AXES:
            raise InputError(f"{p}: unknown axis axes.{k}; {_nearest(k, AXES)}allowed: {', '.join(AXES)}")
    axes = {}
    for k in list(ax) + [k for k in AXES if k not in ax]:     # the file's order, then defaults
        where = f"{p}: axes.{k}"
        vals = _axis_values(where, ax[k], integer=k == "road_seed") if k in ax else list(AXES[k])
        if k == "speed_kmh":
            vals = [_number(where, v, lo=0, hi=100, lo_open=True) for v in vals]
        elif k == "road_seed":
            vals = [v if v is None else _number(where, v, lo=0, integer=True) for v in vals]
        else:
            for v in vals:
                if not isinstance(v, str):
                    raise InputError(f"{where} = {v!r}; allowed: strings")
        if k == "gains":
            vals = ["table2" if v == "table2" else resolve(v) for v in vals]
            for v in vals:
                if v != "table2":
                    try:
                        read_gains(v)
                    except InputError as e:
                        raise InputError(f"{where}: {e}; allowed: \"table2\" or a gains file") from None
        if len(set(vals)) != len(vals):
            raise InputError(f"{where} = {vals!r} repeats a value")
        axes[k] = vals
    seeded = axes["road_seed"] != [None]
    for r in axes["road"]:
        try:
            parse_road(r)
        except InputError as e:
            raise InputError(f"{p}: axes.road: {e}") from None
        if seeded and not (r.lower().startswith("iso8608:") and r.count(":") == 1):
            raise InputError(f"{p}: axes.road_seed seeds ISO 8608 roads given without a seed "
                             f"(\"iso8608:CLASS\"); axes.road has {r!r}")
    for h in axes["hull"]:
        try:
            parse_hull(h)
        except InputError as e:
            raise InputError(f"{p}: axes.hull: {e}") from None

    spread = {}
    names = sorted(mf.params)
    for name, s in data.get("spread", {}).items():
        where = f"{p}: spread.{name}"
        if name not in mf.params:
            raise InputError(f"{where}: unknown parameter of {mf.path}; {_nearest(name, names)}"
                             "parameters are named like cylinder.beta, joint.T_c")
        if name.startswith("road."):
            raise InputError(f"{where}: the road's parameters are set by the axes, not spread")
        if not isinstance(s, dict) or set(s) - {"dist", "rel", "abs"} or "dist" not in s \
                or len({"rel", "abs"} & set(s)) != 1:
            raise InputError(f"{where} = {s!r}; allowed: {{dist = \"uniform\"|\"normal\"|"
                             "\"lognormal\", rel = FRACTION}} or {dist = ..., abs = SI_VALUE}")
        if s["dist"] not in DISTS:
            raise InputError(f"{where}.dist = {s['dist']!r}; {_nearest(s['dist'], DISTS)}"
                             f"allowed: {', '.join(DISTS)}")
        if "rel" in s:
            hi = {"uniform": 0.99, "normal": 0.3, "lognormal": 1.0}[s["dist"]]
            w = _number(f"{where}.rel", s["rel"], lo=0, hi=hi, lo_open=True)
            spread[name] = {"dist": s["dist"], "rel": w}
        else:
            if s["dist"] == "lognormal":
                raise InputError(f"{where}: a lognormal spread is relative; use rel")
            w = _number(f"{where}.abs", s["abs"], lo=0, lo_open=True)
            spread[name] = {"dist": s["dist"], "abs": w}

    files = [model if Path(model).is_file() else str(shipped(model))]
    files += [g for g in axes["gains"] if g != "table2"]
    files += [r.split(":", 1)[1] for r in axes["road"] if r.lower().startswith("csv:")]
    h = hashlib.sha256(json.dumps({"sweep": [duration, seed, settle, dff, dither], "axes": axes,
                                   "spread": spread}, sort_keys=True).encode())
    h.update(code_hash().encode())      # results of other code are not resumed
    for f in files:
        try:
            h.update(Path(f).read_bytes())
        except OSError:
            pass
    return Spec(str(p), duration, seed, settle, model, dff, dither, axes, spread,
                h.hexdigest()[:16], files)


@functools.lru_cache(maxsize=1)
def code_hash() -> str:
    """A hash of the package's Python and C sources (this installation's code: the fast
    path's chunk is C, core/scan.c): a sweep's results are resumed only by the code that
    computed them."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for f in sorted([*root.rglob("*.py"), *root.rglob("*.c")]):
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


# ---- one case, in a worker ------------------------------------------------------------------
#: This process's ElevationAxis objects, built and compiled once each: {key: axis}.
_AXES: OrderedDict = OrderedDict()
_AXES_KEEP = 4
#: Held by a case while it runs: a Dask worker runs tasks on several threads (`dask
#: worker`'s default is one a core), and a cached axis, its integrator's buffers and its
#: compiled code's work arrays serve one run at a time (two threads on one axis ran one
#: case with the other's parameters, or crashed the worker). The cases of a process run
#: one after another; parallel work comes from processes (`dask worker --nworkers N
#: --nthreads 1`, or the local pool).
ONE_CASE_AT_A_TIME = threading.Lock()


def _axis(key):
    """(axis, built now?) for key (model, road, hull, gains, dff, dither)."""
    from ..config.gains import read_gains
    from ..systems.elevation_axis import ElevationAxis
    if key in _AXES:
        _AXES.move_to_end(key)
        return _AXES[key], False
    model, road, hull, gains, dff, dither = key
    ax = ElevationAxis(model, road=road, hull=hull, dff=dff, dither=dither,
                       overrides=None if gains == "table2" else read_gains(gains))
    ax.integrator.compile([ax.system.initial_mode])
    _AXES[key] = ax
    while len(_AXES) > _AXES_KEEP:
        _AXES.popitem(last=False)
    return ax, True


def _road_of(ax, road):
    """(profile, parameter overrides) that run `road` on `ax`, built on the same road kind:
    another ISO 8608 seed on the same frequency grid is overrides of the road's phases;
    any other road is the axis's own (no overrides)."""
    from ..components.road import parse_road
    if ax.profile is None or ax.profile.kind != "iso8608":
        return ax.profile, {}
    profile = parse_road(road)[0]
    if not ax.profile.same_grid(profile):
        raise InputError(f"road {road!r}: not on the frequency grid of the model built for "
                         f"{ax.road_spec!r}")
    return profile, {f"road.{k}": v for k, v in profile.parameter_values().items()}


def drawn_value(nominal, spread, x) -> float:
    """The parameter value for standard draw `x` of `spread` around `nominal` (SI)."""
    if "abs" in spread:
        return nominal + spread["abs"] * x
    if spread["dist"] == "lognormal":
        return nominal * math.exp(spread["rel"] * x)
    return nominal * (1.0 + spread["rel"] * x)


def run_case(task) -> dict:
    """One case (a `task` of `Spec`-derived plain data): build or reuse the axis, draw the
    parameters, `simulate`; the record, or the record with its error. One at a time in a
    process (`ONE_CASE_AT_A_TIME`)."""
    with ONE_CASE_AT_A_TIME:
        return _run_case(task)


def _run_case(task) -> dict:
    from ..jobs.simulate import simulate
    case, spec = task["case"], task["spec"]
    a = case["axes"]
    road = a["road"] if a["road_seed"] is None else f"{a['road']}:{a['road_seed']}"
    rec = {"id": case["id"], "spec": spec["hash"], "axes": a, "params": {}}
    t0 = time.perf_counter()
    try:
        # An ISO 8608 road's seed is a set of parameter values of one model (`parametric`):
        # the axis is built once a worker for all seeds.
        ax, built = _axis((spec["model"], a["road"], a["hull"], a["gains"], spec["dff"], spec["dither"]))
        profile, road_vals = _road_of(ax, road)
        params = {k: drawn_value(ax.values[k], spec["spread"][k], x) for k, x in case["draws"].items()}
        rec["params"] = params
        nominal, nominal_profile = ax.values, ax.profile
        # the road of the case, the plant drawn; the controller as designed
        ax.values, ax.profile = dict(nominal, **road_vals, **params), profile
        try:
            if params:
                ax._check(ax.values)
            s = simulate(a["speed_kmh"], spec["duration_s"], axis=ax, settle_s=spec["settle_s"]).summary
        finally:
            ax.values, ax.profile = nominal, nominal_profile
        m = {k: v for k, v in s["metrics"].items() if k != "settle_s"}
        rec["metrics"] = m | {"events": s["events"]["count"]}
        rec["built"] = built
    except BarrelError as e:
        rec["error"] = {"kind": type(e).__name__, "message": str(e)}
    except Exception as e:     # a bug or a library failure: recorded, the sweep goes on
        rec["error"] = {"kind": type(e).__name__, "message": str(e) or repr(e)}
    rec["worker"] = os.getpid()
    rec["wall_s"] = time.perf_counter() - t0
    return rec


def _init_local_worker():
    """Local pool workers ignore Ctrl-C: the parent stops them."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# ---- executors ------------------------------------------------------------------------------
class _Dask:
    """A Dask client as a concurrent.futures executor (`submit`, `map`, `shutdown`)."""

    def __init__(self, client, own):
        self.client, self.own = client, own
        self.executor = client.get_executor(pure=False)

    def submit(self, fn, *args):
        return self.executor.submit(fn, *args)

    def map(self, fn, *its):
        return self.executor.map(fn, *its)

    def shutdown(self, wait=True, cancel_futures=False):
        self.executor.shutdown(wait=wait and not cancel_futures)
        if self.own:
            self.client.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.shutdown(cancel_futures=exc[0] is not None)


def make_executor(workers=None, scheduler=None):
    """An executor for sweep and tune: a Dask cluster's with `scheduler` (an address
    tcp://HOST:PORT or a scheduler file), else a local ProcessPoolExecutor of `workers`
    processes (default: the core count)."""
    if scheduler is None:
        n = workers or os.cpu_count() or 1
        if n < 1:
            raise InputError(f"--workers {workers} must be >= 1")
        ctx = mp.get_context("fork" if sys.platform != "win32" else "spawn")
        return cf.ProcessPoolExecutor(n, mp_context=ctx, initializer=_init_local_worker)
    try:
        from distributed import Client
    except ImportError:
        raise InputError("--scheduler needs Dask: pip install 'barrel-ocp[sweep]' "
                         "(dask[distributed])") from None
    s = str(scheduler)
    if "://" not in s:
        if not Path(s).is_file():
            raise InputError(f"--scheduler {s}: neither an address tcp://HOST:PORT nor a scheduler file")
        kw = {"scheduler_file": s}
    else:
        kw = {"address": s}
    try:
        client = Client(**kw, timeout="5s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        raise InputError(f"--scheduler {s}: cannot connect ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    return _Dask(client, own=True)


# ---- the run ----------------------------------------------------------------------------------
@dataclass
class SweepResult:
    """What `sweep` returns: `records` (one dict a case, by id), `summary` (summary.json),
    `spec`, `out` and `ran` (the cases this call ran; 0 when all were finished before)."""

    spec: Spec
    records: list
    summary: dict
    out: Path
    ran: int = 0

    def table(self) -> dict:
        """{column: array} of every case: id, the axes, the drawn parameters, the metrics
        and the error (empty when it ran)."""
        recs = sorted(self.records, key=lambda r: r["id"])
        cols = {"id": np.array([r["id"] for r in recs], float)}
        for k in self.spec.axes:
            vals = [r["axes"][k] for r in recs]
            if k in ("speed_kmh", "road_seed"):
                cols[k] = np.array([np.nan if v is None else v for v in vals], float)
            else:
                cols[k] = np.array([str(v) for v in vals])
        for k in self.spec.spread:
            cols[k] = np.array([r["params"].get(k, np.nan) for r in recs], float)
        for k in METRICS:
            cols[k] = np.array([r.get("metrics", {}).get(k, np.nan) for r in recs], float)
        cols["error"] = np.array([_one_line(r["error"]["message"]) if "error" in r else ""
                                  for r in recs])
        return cols

    def to_dataframe(self):
        from .result import dataframe
        return dataframe(self.table())

    def plot(self) -> dict:
        from ..output.figures import sweep as fig
        return fig.figures(self)


def _one_line(s):
    return str(s).replace("\n", " ").replace(",", ";")


def statistics(x) -> dict:
    """{n, mean, std, min, max, p5, p50, p90, p95, p99} of the finite values of x."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not len(x):
        return {"n": 0}
    out = {"n": int(len(x)), "mean": float(x.mean()), "std": float(x.std(ddof=1)) if len(x) > 1 else 0.0,
           "min": float(x.min()), "max": float(x.max())}
    out.update({f"p{q}": float(np.percentile(x, q)) for q in PERCENTILES})
    return out


def class_fractions(records) -> dict:
    """{class: {limit_mil, peak, rms}}: the fraction of the cases whose peak / RMS error
    meets each stabiliser class of the thesis (STABILISER_CLASSES_MIL)."""
    from ..config.thesis import STABILISER_CLASSES_MIL
    out = {}
    for name, lim in STABILISER_CLASSES_MIL.items():
        out[name] = {"limit_mil": lim} | {
            k: (float(np.mean([r["metrics"][f"{k}_mil"] <= lim for r in records])) if records else None)
            for k in ("peak", "rms")}
    return out


def _summary(spec, records, total) -> dict:
    ok = [r for r in records if "error" not in r]
    by_kind = {}
    for r in records:
        if "error" in r:
            by_kind[r["error"]["kind"]] = by_kind.get(r["error"]["kind"], 0) + 1
    groups = {}
    for r in ok:
        g = f"{r['axes']['speed_kmh']:g} km/h, {r['axes']['hull']}"
        groups.setdefault(g, []).append(r)
    return {"spec": spec.path, "spec_hash": spec.hash, "cases": total, "finished": len(records),
            "failed": len(records) - len(ok), "errors_by_kind": by_kind,
            "duration_s": spec.duration_s, "seed": spec.seed,
            "axes": spec.axes, "spread": spec.spread,
            "metrics": {k: statistics([r["metrics"][k] for r in ok]) for k in METRICS},
            "classes": class_fractions(ok),
            "by_speed_hull": {g: {k: statistics([r["metrics"][k] for r in rs])
                                  for k in ("peak_mrad", "rms_mrad")} | {"classes": class_fractions(rs)}
                              for g, rs in groups.items()}}


def read_results(path, spec_hash) -> dict:
    """{id: record} of a results.jsonl written for the spec with `spec_hash` (a torn last
    line, from a process killed while writing, is dropped; records of a case that lost
    its worker are dropped so that it runs again)."""
    path = Path(path)
    if not path.exists():
        return {}
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):          # a torn last line: cut it off
        data = data[:data.rfind(b"\n") + 1]
        with open(path, "r+b") as f:
            f.truncate(len(data))
    out = {}
    for n, line in enumerate(data.decode("utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            r = json.loads(line)
            h, i = r["spec"], int(r["id"])
        except (ValueError, KeyError, TypeError):
            raise InputError(f"{path}:{n}: not a sweep result line; remove it or use another --out") from None
        if h != spec_hash:
            raise InputError(f"{path} holds results of another spec or barrel-ocp code (hash {h}, "
                             f"this one {spec_hash}); use another --out or remove the file")
        if r.get("error", {}).get("kind") == "WorkerDied":
            out.pop(i, None)
            continue
        out[i] = r
    return out


class _Writer:
    """Appends one JSON line a record to results.jsonl, flushed and fsynced each."""

    def __init__(self, path):
        self.f = open(path, "a", encoding="utf-8")

    def write(self, rec):
        from ..output.files import _clean
        self.f.write(json.dumps(_clean(rec)) + "\n")
        self.f.flush()
        os.fsync(self.f.fileno())

    def close(self):
        self.f.close()


class _Progress:
    """cases done / total, failures, rate and time left, on stderr at most once a second."""

    def __init__(self, total, done, stream=None):
        self.total, self.done0, self.done = total, done, done
        self.failed = 0
        self.t0 = self.last = time.perf_counter()
        self.stream = stream or sys.stderr
        self.shown = None

    def update(self, rec, final=False):
        if rec is not None:
            self.done += 1
            self.failed += "error" in rec
        now = time.perf_counter()
        if self.shown == self.done or (not final and now - self.last < 1.0 and self.done < self.total):
            return
        self.last, self.shown = now, self.done
        ran = self.done - self.done0
        rate = ran / max(now - self.t0, 1e-9)
        left = (self.total - self.done) / rate if rate > 0 else math.inf
        eta = "?" if not math.isfinite(left) else (f"{left / 60:.0f} min" if left > 90 else f"{left:.0f} s")
        self.stream.write(f"sweep: {self.done}/{self.total} cases, {self.failed} failed, "
                          f"{rate:.2f} cases/s, {eta} left\n")
        self.stream.flush()


def close_pool(ex, timeout=10.0):
    """Shut a local pool down after its last result: its workers exit on their own, and
    one that has not within `timeout` s is terminated. (A worker that died idle, killed
    by a signal or the OOM killer, can leave the task queue's lock held: the others then
    wait on it for ever, and so did CPython's own shutdown, waiting for them.)"""
    if not isinstance(ex, cf.ProcessPoolExecutor):
        ex.shutdown()
        return
    procs = {p.sentinel: p for p in (getattr(ex, "_processes", None) or {}).values()}
    th = getattr(ex, "_executor_manager_thread", None)      # (shutdown drops both)
    ex.shutdown(wait=False)
    end = time.monotonic() + timeout
    while procs and time.monotonic() < end:
        for sentinel in mp_connection.wait(list(procs), end - time.monotonic()):
            procs.pop(sentinel)
    for p in procs.values():
        p.terminate()
    if th is not None:
        th.join(timeout)


def stop_pool(ex):
    """Stop an executor at once: pending cases cancelled, local workers terminated."""
    if isinstance(ex, cf.ProcessPoolExecutor):
        for p in list((getattr(ex, "_processes", None) or {}).values()):
            p.terminate()
    try:
        ex.shutdown(wait=False, cancel_futures=True)
    except Exception:
        pass


def sweep(spec, out="out/sweep", workers=None, scheduler=None, executor=None, progress=True,
          plots=True, on_record=None) -> SweepResult:
    """Run the cases of `spec` (a Spec or a spec file path) not yet in `out`/results.jsonl.

    workers: local processes (default the core count; 1 runs in this process); scheduler:
    a Dask scheduler address or file; executor: any concurrent.futures-like executor to use
    instead (not shut down here). progress: a line on stderr at most once a second (or a
    stream). on_record(record): called after each record is written. Writes results.jsonl,
    summary.json, cases.csv and, with `plots`, PNG figures to `out`.
    """
    spec = spec if isinstance(spec, Spec) else load_spec(spec)
    out = Path(out)
    if not out.is_dir():
        from ..output.files import out_dir
        out = out_dir(out)
    cases = spec.cases()
    done = read_results(out / "results.jsonl", spec.hash)
    todo = [c for c in cases if c["id"] not in done]
    sdict = {"hash": spec.hash, "model": spec.model, "duration_s": spec.duration_s,
             "settle_s": spec.settle_s, "dff": spec.dff, "dither": spec.dither, "spread": spec.spread}
    tasks = [{"case": c, "spec": sdict} for c in todo]
    stream = progress if hasattr(progress, "write") else (sys.stderr if progress else open(os.devnull, "w"))
    bar = _Progress(len(cases), len(done), stream)
    if todo:
        own = executor is None and (scheduler is not None or (workers or os.cpu_count() or 1) > 1)
        pool = [make_executor(workers, scheduler) if own else executor]
        writer = _Writer(out / "results.jsonl")

        def record(rec):
            writer.write(rec)
            done[rec["id"]] = rec
            bar.update(rec)
            if on_record:
                on_record(rec)
        try:
            if pool[0] is None:
                for t in tasks:
                    record(run_case(t))
            else:
                _run_on(pool, tasks, record,
                        (lambda: make_executor(workers)) if own and scheduler is None else None)
        except KeyboardInterrupt:
            if own:
                stop_pool(pool[0])
                own = False
            raise
        finally:
            writer.close()
            if own:
                close_pool(pool[0])
        bar.update(None, final=True)
    res = SweepResult(spec, sorted(done.values(), key=lambda r: r["id"]), {}, out, len(todo))
    res.summary = _summary(spec, res.records, len(cases))
    if todo or not (out / "summary.json").exists():
        from ..output import files
        files.write_json(out / "summary.json", res.summary)
        files.write_csv(out / "cases.csv", res.table())
        if plots:
            from ..output.figures.base import save
            for name, fig in res.plot().items():
                save(fig, out / f"{name}.png")
    return res


def _run_on(pool, tasks, record, rebuild=None):
    """Submit every task to the executor `pool[0]`, record each as it finishes. If a
    worker of a local pool died, `rebuild()` makes a new pool (in `pool[0]`) for the open
    cases (MAX_RESTARTS times; then, or without `rebuild`, they are recorded with the error
    "WorkerDied", which a rerun retries)."""
    restarts = 0
    while tasks:
        futs = {pool[0].submit(run_case, t): t for t in tasks}
        broken = []
        for f in cf.as_completed(futs):
            t = futs[f]
            try:
                rec = f.result()
            except BrokenProcessPool:
                broken.append(t)
                continue
            except Exception as e:      # Dask: KilledWorker and the like
                kind = "WorkerDied" if "Killed" in type(e).__name__ else type(e).__name__
                rec = _failed(t, kind, str(e) or repr(e))
            record(rec)
        tasks = sorted(broken, key=lambda t: t["case"]["id"])
        restarts += 1
        if tasks and (rebuild is None or restarts > MAX_RESTARTS):
            for t in tasks:
                record(_failed(t, "WorkerDied", "a worker process died while this case was "
                               "open; a rerun retries it"))
            return
        if tasks:
            close_pool(pool[0])
            pool[0] = rebuild()


def _failed(task, kind, message) -> dict:
    c = task["case"]
    return {"id": c["id"], "spec": task["spec"]["hash"], "axes": c["axes"], "params": {},
            "error": {"kind": kind, "message": message}}
