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
