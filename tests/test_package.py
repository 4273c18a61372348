"""The package's shape: no import cycles (imports read with ast, lazy ones included), no
side effects at import, everything shipped that the code reads, the public API, and the
command line's common flags."""
from __future__ import annotations

import ast
import graphlib
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import barrel_ocp
from barrel_ocp.cli import main

PKG = Path(barrel_ocp.__file__).resolve().parent
REPO = PKG.parent


# ------------------------------------------------------------------ the module graph


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _type_checking_only(tree):
    """Nodes under `if TYPE_CHECKING:` (never run: no import at run time)."""
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            for sub in node.body:
                skip.update(id(n) for n in ast.walk(sub))
    return skip


def import_graph(root: Path) -> dict:
    """{module: {modules it imports}} over the package at `root`, from every import
    statement anywhere in a file (inside functions too). `from P import N` counts as an
    import of P.N when that is a module; importing a module also runs its packages'
    __init__, so those count too, except the importer's own packages (already running:
    `from . import x` imports only x)."""
    files = {_module_name(p, root): p for p in root.rglob("*.py")}
    packages = {_module_name(p, root) for p in root.rglob("__init__.py")}
    graph = {}
    for mod, path in files.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        skip = _type_checking_only(tree)
        here = mod if mod in packages else mod.rpartition(".")[0]
        targets = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                targets.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here.split(".")[: len(here.split(".")) - node.level + 1]
                    base = ".".join(base + ([node.module] if node.module else []))
                else:
                    base = node.module
                targets.add(base)
                targets.update(f"{base}.{a.name}" for a in node.names
                               if f"{base}.{a.name}" in files)
        own = {".".join(mod.split(".")[:k]) for k in range(1, mod.count(".") + 2)}
        edges = set()
        for t in targets:
            if t not in files or t in own:
                continue
            edges.add(t)
            parts = t.split(".")
            edges.update(p for p in (".".join(parts[:k]) for k in range(1, len(parts)))
                         if p not in own)
        edges.discard(mod)
        graph[mod] = edges
    return graph


def cycles(graph: dict) -> list:
    """[] if the graph has no cycle, else [one cycle as a list of modules]."""
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as e:
        return [e.args[1]]
    return []


def test_the_cycle_finder_finds_a_lazy_cycle(tmp_path):
    """The check itself: a package whose two modules import each other, one of them inside
    a function (as linear.py and systems/elevation_axis.py once did), is reported; the same
    package without the back edge is not."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .sub import b\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from ..a import g\n")
    (cycle,) = cycles(import_graph(pkg))
    assert set(cycle) == {"pkg.a", "pkg.sub.b"}
    (pkg / "sub" / "b.py").write_text("def f():\n    return 1\n")
    assert cycles(import_graph(pkg)) == []


def test_the_package_has_no_import_cycle():
    graph = import_graph(PKG)
    assert "barrel_ocp.systems.elevation_axis" in graph and graph["barrel_ocp.jobs.simulate"]
    assert cycles(graph) == []


# ------------------------------------------------------------------ import side effects


def test_importing_the_package_changes_no_environment_and_no_recursion_limit():
    """In a fresh interpreter with no BLAS thread variables set: import barrel_ocp, touch
    every public name and import every module; os.environ and the recursion limit are as
    before, and matplotlib is not loaded by the jobs (only by plotting)."""
    code = r"""
import importlib, json, os, pkgutil, sys
env, limit = dict(os.environ), sys.getrecursionlimit()
import barrel_ocp
for name in barrel_ocp.__all__:
    getattr(barrel_ocp, name)
mpl_after_api = "matplotlib" in sys.modules
for m in pkgutil.walk_packages(barrel_ocp.__path__, "barrel_ocp."):
    if not m.name.endswith("__main__"):
        importlib.import_module(m.name)
changed = sorted(k for k in set(env) | set(os.environ) if env.get(k) != os.environ.get(k))
print(json.dumps({"changed": changed, "limit": [limit, sys.getrecursionlimit()],
                  "mpl_after_api": mpl_after_api}))
"""
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, cwd=REPO, timeout=300)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["changed"] == []
    assert r["limit"][0] == r["limit"][1]
    assert r["mpl_after_api"] is False


def test_public_api_names_and_their_documentation():
    for name in ("ElevationAxis", "simulate", "identify", "tune", "linearize", "bode",
                 "friction_cases", "sweep", "export_fmu"):
        assert name in barrel_ocp.__all__
        obj = getattr(barrel_ocp, name)
        assert callable(obj) and obj.__doc__ and len(obj.__doc__.strip()) > 40, name
    with pytest.raises(AttributeError):
        barrel_ocp.no_such_name


# ------------------------------------------------------------------ what is shipped


def test_pyproject_ships_every_subpackage_and_the_data_the_code_reads():
    tool = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(tool["packages"])
    found = {_module_name(p, PKG) for p in PKG.rglob("__init__.py")}
    assert found <= listed, f"not in pyproject's packages: {sorted(found - listed)}"
    assert "barrel_ocp.models" in listed and tool["package-dir"]["barrel_ocp.models"] == "models"
    assert "*.toml" in tool["package-data"]["barrel_ocp.models"]
    assert "*.mat" in tool["package-data"]["barrel_ocp.data"]
    assert (PKG / "data" / "datak.mat").is_file()
    assert "barrel_ocp.fmu.c" in listed     # (a data directory Python can import)
    assert {"*.c", "*.h"} <= set(tool["package-data"]["barrel_ocp.fmu.c"])
    assert "*.c" in tool["package-data"]["barrel_ocp.core"] and (PKG / "core" / "scan.c").is_file()
    assert {p.name for p in (PKG / "fmu" / "c").iterdir()} >= {
        "fmu.c", "fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"}


def test_the_example_record_loads_from_any_directory(tmp_path, monkeypatch):
    from barrel_ocp import data
    monkeypatch.chdir(tmp_path)
    rec = data.load_datak("example")
    assert data.is_synthetic("example") and rec.n == data.SYNTHETIC_N
    assert rec.sample_s == pytest.approx(1e-3)


# ------------------------------------------------------------------ the command line


def _run(args, capsys):
    try:
        code = main(args)
    except SystemExit as e:              # argparse's --version, --help and usage errors
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("command", ["simulate", "identify", "tune", "bode", "friction-cases",
                                     "sweep", "export-fmu", "make-valve-data"])
def test_every_command_has_version_and_quiet(command, capsys):
    code, out, err = _run([command, "--version"], capsys)
    assert code == 0 and out.strip() == f"barrel-ocp {barrel_ocp.__version__}"
    code, out, err = _run([command, "--help"], capsys)
    assert code == 0 and "--quiet" in out
    if command not in ("tune", "make-valve-data", "export-fmu"):
        assert "--no-plots" in out


def test_one_flag_for_the_disturbance_feed_forward(capsys):
    code, out, err = _run(["simulate", "--speed", "40", "--no-dff"], capsys)
    assert code == 2 and "--no-dff" in err and err.count("\n") == 1


def test_help_says_which_defaults_come_from_the_model_file(capsys):
    _, out, _ = _run(["simulate", "--help"], capsys)
    flat = " ".join(out.split())
    for opt in ("options.road", "options.dff", "options.settle_s", "options.hull"):
        assert opt in flat
    _, out, _ = _run(["bode", "--help"], capsys)
    assert "options.dff_pole_rad_s" in " ".join(out.split())


def test_quiet_leaves_stderr_empty_and_no_plots_writes_no_figures(tmp_path, capsys):
    code, out, err = _run(["simulate", "--speed", "40", "--duration", "0.6", "--settle", "0.2",
                           "--quiet", "--no-plots", "--out", str(tmp_path)], capsys)
    assert code == 0 and err == "" and out == ""
    assert (tmp_path / "summary.json").is_file() and not list(tmp_path.glob("*.png"))
    code, out, err = _run(["simulate", "--speed", "400", "--quiet"], capsys)
    assert code == 2 and "--speed" in err and err.count("\n") == 1     # errors still reach stderr
