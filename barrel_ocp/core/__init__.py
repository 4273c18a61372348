"""The modelling core: connectors, fragments, assembly and the hybrid integrator.
Nothing here knows about hydraulics or barrels."""
from .assembly import System, assemble
from .fragment import (HYDRAULIC, ROTATIONAL, SIGNAL, TRANSLATIONAL, Connector, Fragment,
                       Port, time)
from .hybrid import Event, HybridIntegrator, SimResult

__all__ = ["System", "assemble", "Fragment", "Port", "Connector", "HYDRAULIC", "ROTATIONAL",
           "TRANSLATIONAL", "SIGNAL", "time", "HybridIntegrator", "SimResult", "Event"]
