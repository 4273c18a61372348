"""The solvers' own messages on stderr (CVODES/IDAS through CasADi: "t + h = t on the next
step", "mxstep steps taken", ...), collected while a command runs instead of flooding the
terminal: the command reports them in one stderr line and, where it writes a summary, in
the summary's `warnings` list."""
from __future__ import annotations

import collections
import contextlib
import sys

from ..errors import interrupted

#: Text that marks a line as a solver's message, not one of the command's own.
SOLVER_MARKS = ("t + h = t", "mxstep", "CVODES", "CVode", "IDAS", "IDA_", "[IDA",
                "The solver will continue anyway", "mxhnil", "SUNDIALS", "KINSOL",
                "rhs failed", "right-hand side routine", "At t = ", "KeyboardInterrupt")


class _Filter:
    """A stand-in for sys.stderr: solver lines go to `counts`, the rest through."""

    def __init__(self, real, counts):
        self.real, self.counts, self.partial = real, counts, ""

    def write(self, text):
        self.partial += text
        *lines, self.partial = self.partial.split("\n")
        for line in lines:
            if any(m in line for m in SOLVER_MARKS):
                self.counts[" ".join(line.split())] += 1
            else:
                self.real.write(line + "\n")
        return len(text)

    def flush(self):
        self.real.flush()

    def __getattr__(self, name):
        return getattr(self.real, name)


def summarize(counts) -> list[str]:
    """The collected messages as summary warnings: each distinct line with its count (numbers
    in the lines differ from call to call, so lines are grouped by their words)."""
    groups = collections.OrderedDict()
    for line, n in counts.items():
        key = " ".join(w for w in line.split() if not any(c.isdigit() for c in w))
        first, total = groups.get(key, (line, 0))
        groups[key] = (first, total + n)
    return [f"solver: {first} ({n} time{'s' if n > 1 else ''})" for first, n in groups.values()]


@contextlib.contextmanager
def collect(command: str):
    """Collect the solvers' stderr lines while the block runs; yields a list that holds, on
    exit, `summarize`d warnings; prints one line naming them if there were any."""
    counts = collections.Counter()
    warnings: list[str] = []
    real = sys.stderr
    sys.stderr = _Filter(real, counts)
    try:
        yield warnings
    finally:
        f, sys.stderr = sys.stderr, real
        if f.partial:
            f.write("\n")
        if counts and not interrupted():     # after Ctrl-C: the solver's report of it
            warnings[:] = summarize(counts)
            n = sum(counts.values())
            while isinstance(real, _Filter):    # past an enclosing collect: one line, once
                real = real.real
            real.write(f"barrel-ocp {command}: warning: the ODE solver printed {n} message"
                       f"{'s' if n > 1 else ''} ({warnings[0][8:]}"
                       f"{'; and more' if len(warnings) > 1 else ''}); check the result, or try "
                       "a tighter rtol or a smaller dt\n")
