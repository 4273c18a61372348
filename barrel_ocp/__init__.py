"""barrel-ocp: an acausal CasADi model of a gun-barrel elevation axis, after H. Afacan,
*Modeling and Control of a Stabilization System*, M.Sc. thesis, Middle East Technical
University, 2004 (`barrel_ocp.config.thesis.CITATION`).

The public API, what the command line's jobs are:

    import barrel_ocp as b
    r = b.simulate(speed_kmh=40)           # closed-loop road run   -> SimulateResult
    v = b.identify("example")              # valve K, T from steps   -> IdentifyResult
    p = b.linearize()                      # open-loop plant         -> PlantModel
    f = b.bode()                           # G_u, G_d, G_ff, margins -> BodeResult
    t = b.tune()                           # optimal gains           -> TuneResult
    c = b.friction_cases()                 # friction test bed       -> FrictionCasesResult
    s = b.sweep("spec.toml")               # Monte Carlo of simulate -> SweepResult
    e = b.export_fmu("elevation-axis", "axis.fmu", speed_kmh=40)   # FMI 2.0 -> ExportFmuResult
    ax = b.ElevationAxis()                 # the model itself, to run or analyse

Every result has `.summary` (the JSON the command prints), numpy arrays, `.plot()` (a dict
of matplotlib Figures) and, where it holds tables or time series, `.to_dataframe()` (if
pandas is installed). The rooms, each depending only on those above it:

    config/      model files, units, gains files, the thesis's numbers
    core/        connectors, fragments, assembly, the hybrid integrator (no physics)
    components/  one physical domain per module; sources and sinks beside them
    systems/     compositions: elevation axis, plant variants, operating point, test rigs
    data/        valve records, step windows, the synthetic valve
    analysis/    linearisation, frequency responses, fits, modes, margins, metrics
    fmu/         FMI 2.0 export of an assembled system (C wrapper, FMI headers)
    jobs/        simulate, identify, tune, linearize, bode, friction_cases, sweep, export_fmu
    output/      files (JSON, CSV, MAT) and figures
    cli/         one module per sub-command

Importing the package does nothing else: the names below load their modules on first use.
"""
from __future__ import annotations

import importlib

#: False at run time (as typing.TYPE_CHECKING, without importing typing: the command line's
#: SIGINT handler goes in after this module, so it is kept light).
TYPE_CHECKING = False

__version__ = "0.1.0"

#: Public name -> the module that defines it.
_API = {
    "ElevationAxis": "barrel_ocp.systems.elevation_axis",
    "simulate": "barrel_ocp.jobs.simulate",
    "identify": "barrel_ocp.jobs.identify",
    "tune": "barrel_ocp.jobs.tune",
    "linearize": "barrel_ocp.jobs.linearize",
    "bode": "barrel_ocp.jobs.bode",
    "friction_cases": "barrel_ocp.jobs.friction_cases",
    "sweep": "barrel_ocp.jobs.sweep",
    "export_fmu": "barrel_ocp.jobs.export_fmu",
}

__all__ = [*_API, "__version__"]

if TYPE_CHECKING:  # for type checkers and IDEs; at run time `__getattr__` loads them
    from .jobs.bode import bode  # noqa: F401
    from .jobs.export_fmu import export_fmu  # noqa: F401
    from .jobs.friction_cases import friction_cases  # noqa: F401
    from .jobs.identify import identify  # noqa: F401
    from .jobs.linearize import linearize  # noqa: F401
    from .jobs.simulate import simulate  # noqa: F401
    from .jobs.sweep import sweep  # noqa: F401
    from .jobs.tune import tune  # noqa: F401
    from .systems.elevation_axis import ElevationAxis  # noqa: F401


def __getattr__(name):
    if name in _API:
        value = getattr(importlib.import_module(_API[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'barrel_ocp' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))
