"""Command line: ``flapshell simulate | gradient | optimize | reproduce | sweep | verify``.

Every command takes the same config object as the Python API; bad input (an unknown case,
a config key that does not exist, a value out of range) is reported as one line naming the
parameter, with exit status 2, before any work starts; a failed solve (Newton, the coupling,
a gradient's step solve) is one line naming the step and the residuals, with exit status 3.
A file a run reads that is missing or damaged is one line naming it and what to do, with exit
status 2; a write that fails (permission, full disk) is one line naming the path, with exit
status 4, and leaves what was there before unchanged.
"""

from __future__ import annotations

import argparse
import logging
import sys

from flapshell import __version__
from flapshell.cli import gradient, optimize, simulate, sweep, verify
from flapshell.config import ConfigError
from flapshell.io import DamagedFileError
from flapshell.runtime import setup
from flapshell.sensitivity import SOLVE_FAILURES


def make_parser() -> argparse.ArgumentParser:
    """The ``flapshell`` argument parser with every subcommand."""
    p = argparse.ArgumentParser(prog="flapshell", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"flapshell {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    simulate.add_parser(sub)
    gradient.add_parser(sub)
    optimize.add_parsers(sub)
    sweep.add_parser(sub)
    verify.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``flapshell`` with ``argv`` (default ``sys.argv[1:]``); the exit status."""
    args = make_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    setup()
    try:
        return int(args.func(args))
    except (ConfigError, DamagedFileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except SOLVE_FAILURES as exc:  # a failed solve: the step and the residuals
        print(f"error: {exc}", file=sys.stderr)
        return 3
    except OSError as exc:  # a WriteError names the path and says the old state is kept
        print(f"error: {exc}", file=sys.stderr)
        return 4

