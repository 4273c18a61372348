"""barrel-ocp command line: parses, calls a job of the library, writes, exits. No model
logic here: each sub-command's module (`barrel_ocp.cli.<job>`) registers its options and
runs its job.

Every sub-command takes --version, --quiet (nothing on stderr but errors) and, where the
job draws figures, --no-plots. Exit codes: 0 ok, 2 bad input or model, 3 numerical
trouble, 130 interrupted.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading

from .. import __version__
from ..errors import BarrelError, interrupted, reset_interrupt, sigint_handler
from . import (bode, export_fmu, friction_cases, identify, make_valve_data, simulate,
               solver_output, sweep, tune)

__all__ = ["build_parser", "main"]

#: Sub-command modules, in the order `--help` lists them.
COMMANDS = (simulate, identify, tune, bode, friction_cases, sweep, export_fmu, make_valve_data)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2)."""

    def error(self, message):
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def _common_flags(parser, plots: bool):
    """--version and --quiet on every sub-command, --no-plots where it draws figures."""
    parser.add_argument("--version", action="version", version=f"barrel-ocp {__version__}")
    parser.add_argument("--quiet", action="store_true",
                        help="nothing on stderr but errors (no progress, no summary line)")
    if plots:
        parser.add_argument("--no-plots", action="store_true", help="write no figures")


def build_parser():
    p = _Parser(prog="barrel-ocp", description="Gun-barrel elevation axis: hybrid simulation, "
                "valve identification and optimal tuning on one CasADi model.")
    p.add_argument("--version", action="version", version=f"barrel-ocp {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for mod in COMMANDS:
        before = set(sub.choices)
        mod.register(sub)
        for name in set(sub.choices) - before:
            _common_flags(sub.choices[name], plots=mod not in (make_valve_data, export_fmu))
    return p


def main(argv=None) -> int:
    """Run one sub-command; returns the exit code (errors go to stderr as one line).

    SIGINT (Ctrl-C) ends any command with exit 130 and one line, however deep in a solver it
    arrives (`errors.sigint_handler`: CasADi reports it as a RuntimeError, or not at all);
    the outputs are written as one set at the end (`output.files.output_set`), so an
    interrupted run writes none."""
    args = build_parser().parse_args(argv)
    reset_interrupt()
    main_thread = (threading.current_thread() is threading.main_thread()
                   and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN)
    previous = signal.signal(signal.SIGINT, sigint_handler) if main_thread else None
    try:
        with contextlib.ExitStack() as stack:
            if args.quiet:
                devnull = stack.enter_context(open(os.devnull, "w"))
                stack.enter_context(contextlib.redirect_stderr(devnull))
            stack.enter_context(solver_output.collect(args.command))
            args.func(args)
    except BarrelError as e:
        if interrupted():
            return _interrupted(args)
        sys.stderr.write(f"barrel-ocp {args.command}: error: {_one_line(e)}\n")
        return e.exit_code
    except KeyboardInterrupt:
        return _interrupted(args)
    except BrokenPipeError:          # stdout closed early (e.g. piped into head)
        sys.stderr.close()
        return 0
    except Exception as e:           # CasADi's report of an interrupt outside the integrator
        if interrupted(e):
            return _interrupted(args)
        raise
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, previous)
    return 0


def _one_line(e) -> str:
    return " ".join(str(e).split())


def _interrupted(args) -> int:
    sys.stderr.write(f"barrel-ocp {args.command}: interrupted; no outputs written\n")
    return 130
