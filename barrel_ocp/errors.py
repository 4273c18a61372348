"""Errors that reach the user as one line and an exit code.

`InputError` (exit 2): bad input named precisely (file, variable, value, allowed range).
`ModelError` (exit 2): a structural problem in a model (dangling port, unknown variable,
equation count, algebraic loop), naming the variables involved.
`NumericalError` (exit 3): solver failure, chattering events, no convergence; the message
says where and what to try.
"""


class BarrelError(Exception):
    """Base class; `exit_code` is what the CLI returns."""

    exit_code = 2


class InputError(BarrelError):
    exit_code = 2


class ModelError(BarrelError):
    exit_code = 2


class NumericalError(BarrelError):
    exit_code = 3


class ChatteringError(NumericalError):
    """More mode changes than allowed within a short interval."""


#: Set by `sigint_handler` once SIGINT arrived; read by `interrupted`.
_sigint = [False]


def sigint_handler(signum=None, frame=None):
    """The command line's SIGINT handler: note the interrupt, then raise KeyboardInterrupt
    as Python's default handler does. CasADi turns an exception raised while it runs a
    solver into a RuntimeError (or finishes the call); `interrupted` tells either from a
    solver failure, so an interrupt is never retried as a failed integration."""
    _sigint[0] = True
    raise KeyboardInterrupt


def reset_interrupt():
    _sigint[0] = False


def interrupted(exc=None) -> bool:
    """True once SIGINT arrived (`sigint_handler`), or if `exc` is CasADi's report of a
    KeyboardInterrupt raised inside a solver call."""
    return _sigint[0] or (exc is not None and "interrupt" in str(exc).lower())
