"""FMI 2.0 export of an assembled hybrid system: one FMU for Model Exchange and
Co-Simulation (`build.write_fmu`). The C wrapper (c/fmu.c) and the FMI 2.0 headers of the
FMI standard (c/fmi2*.h, 2-Clause BSD licence, copyright the Modelica Association Project
"FMI"; the licence text is in each header) are package data."""
from .build import FmuModel, write_fmu

__all__ = ["FmuModel", "write_fmu"]
