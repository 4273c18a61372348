"""barrel-ocp: an acausal CasADi model of a gun-barrel elevation axis.

The parts: `barrel_ocp.core` (fragments, assembly, hybrid integrator), `components`,
`systems`, and the jobs `simulate`, `identify`, `linear`, `tune`.
"""
import os as _os

# The small dense linear algebra here gains nothing from BLAS threads, and on a busy
# 2-core machine they contend (sensitivity runs measured 2-3x slower); one thread each.
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_v, "1")

__version__ = "0.1.0"
