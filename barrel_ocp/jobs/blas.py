"""One BLAS thread while a job's optimiser runs, so that its iterates do not depend on
how the process was started.

scipy's SLSQP gives different iterates (from the third on, in the last bits, and the paths
then part) with OpenBLAS on one thread and on two, on a 10-variable problem with no BLAS
call in the user's functions: its own BLAS/LAPACK calls round differently. The command
line sets OPENBLAS_NUM_THREADS=1 before numpy loads; a Python caller has numpy loaded
already, where only OpenBLAS's own `openblas_set_num_threads` still works. This finds the
OpenBLAS libraries the process has loaded (numpy's and scipy's, `/proc/self/maps` on
Linux) and sets them to one thread for the block. Elsewhere (another BLAS, another system)
it does nothing and says so in `pinned`."""
from __future__ import annotations

import contextlib
import ctypes
import re

#: The thread functions' names in OpenBLAS builds: plain, and those of the
#: scipy-openblas wheels numpy and scipy ship (prefixed, 64-bit integer ones suffixed).
_NAMES = [("openblas_set_num_threads", "openblas_get_num_threads"),
          ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
          ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
          ("openblas_set_num_threads64_", "openblas_get_num_threads64_")]


def _openblas_controls() -> list:
    """[(set, get)] of every OpenBLAS library this process has loaded (Linux)."""
    try:
        maps = open("/proc/self/maps").read()
    except OSError:
        return []
    out = []
    for path in sorted(set(re.findall(r"(/\S*openblas\S*\.so[\d.]*)$", maps, re.M | re.I))):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for set_name, get_name in _NAMES:
            if hasattr(lib, set_name) and hasattr(lib, get_name):
                out.append((getattr(lib, set_name), getattr(lib, get_name)))
                break
    return out


@contextlib.contextmanager
def one_blas_thread():
    """Run the block with every loaded OpenBLAS on one thread (restored after); yields
    {'pinned': the number of libraries set, 'threads_before': their thread counts}."""
    import numpy  # noqa: F401  (numpy's OpenBLAS is loaded before the search)
    import scipy.linalg  # noqa: F401  (and scipy's, which SLSQP uses)
    controls = _openblas_controls()
    before = [get() for _, get in controls]
    for set_, _ in controls:
        set_(1)
    try:
        yield {"pinned": len(controls), "threads_before": before}
    finally:
        for (set_, _), n in zip(controls, before):
            set_(n)
