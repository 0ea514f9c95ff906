"""``flapshell verify``: every verification case against its independent reference."""

from __future__ import annotations

import argparse
from pathlib import Path

from flapshell.cli.options import reporter
from flapshell.verification.records import records_table
from flapshell.verification.suite import run_suite


def cmd_verify(args: argparse.Namespace) -> int:
    """``flapshell verify``: every verification case, records written to ``--out`` and printed as
    a table.

    Returns the exit status: 0 when every record passes, 1 otherwise.
    """
    records = run_suite(quick=args.quick, out=Path(args.out), progress=reporter(args))
    print(records_table(records))
    print(f"verification records written to {args.out}")
    return 0 if all(r.passed for r in records) else 1


def add_parser(subparsers) -> None:
    """Register ``verify`` on an argparse ``subparsers`` object."""
    v = subparsers.add_parser("verify", help="run the verification cases and write verification.json")
    v.add_argument("--quick", action="store_true", help="coarse meshes and few steps (about a minute)")
    v.add_argument("--out", metavar="DIR", default="results/verify", help="output folder (default results/verify)")
    v.add_argument("--quiet", action="store_true", help="no progress output")
    v.set_defaults(func=cmd_verify)
