"""The command line, one module per sub-command (`simulate`, `identify`, `tune`, `bode`,
`friction_cases`, `sweep`, `make_valve_data`); `main` parses and dispatches.

`entry_point` is the `barrel-ocp` executable. It is kept light (no numpy, no CasADi) so
that its SIGINT handler is in place before the sub-commands' imports (about 0.3 s): an
interrupt there ends with exit 130 and one line, as it does later in `main`."""
import os
import signal
import sys

__all__ = ["main", "entry_point"]

#: The BLAS/OpenMP thread variables the command line sets (to 1, unless already set).
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _interrupted_at_start(signum, frame):
    sys.stderr.write("barrel-ocp: interrupted while starting; no outputs written\n")
    os._exit(130)


def entry_point():
    """One BLAS thread per process (the small dense linear algebra here gains nothing from
    BLAS threads, and on a busy 2-core machine they contend: sensitivity runs measured
    2-3x slower), set before numpy loads; then `main`. A SIGINT that Python would report
    (its default handler; not one the shell set to be ignored) ends the start-up with
    exit 130."""
    for v in THREAD_VARIABLES:
        os.environ.setdefault(v, "1")
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _interrupted_at_start)
    from .main import main as run
    code = run()
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # the run is complete: exit with its code
    sys.exit(code)


def __getattr__(name):
    if name == "main":
        from .main import main
        return main
    raise AttributeError(f"module 'barrel_ocp.cli' has no attribute {name!r}")
