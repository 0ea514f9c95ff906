"""``flapshell sweep``: one run per point of a Cartesian product of config overrides."""

from __future__ import annotations

import argparse
from pathlib import Path

from flapshell.cli.options import add_run_options, add_worker_options, build_config, reporter, workers_of
from flapshell.sensitivity import FUNCTIONS
from flapshell.sweep import parse_setting, sweep


def cmd_sweep(args: argparse.Namespace) -> int:
    """``flapshell sweep``: the points into ``--out``, then ``sweep.csv`` and the figures; exit
    status 0, or 1 when some points failed (their rows name the failure).
    """
    kind = "gradient" if args.gradient else "rigid" if args.rigid else "flexible"
    settings = [parse_setting(t) for t in args.set]
    s = sweep(build_config(args), settings, Path(args.out), kind, thickness_file=args.thickness,
              functions=tuple(args.function) if args.function else ("CT", "CP", "eta", "mass"),
              workers=workers_of(args), progress=reporter(args))
    print(f"{s['n_points'] - s['failed']} of {s['n_points']} points finished in {s['wall_time_s']:.0f} s on "
          f"{s['workers']}; table written to {Path(args.out) / 'sweep.csv'}")
    return 1 if s["failed"] else 0


def add_parser(subparsers) -> None:
    """Register ``sweep`` on an argparse ``subparsers`` object."""
    s = subparsers.add_parser("sweep", help="run every combination of config values (one simulate or gradient "
                                            "run per point) and tabulate C_T, C_P, eta")
    s.add_argument("--set", action="append", required=True, metavar="KEY=V1,V2,...",
                   help="a swept config key (section.name as in Config.to_toml(), or case) and its values; "
                        "repeat for a Cartesian product, e.g. --set kinematics.omega=30,40,50")
    mode = s.add_mutually_exclusive_group()
    mode.add_argument("--rigid", action="store_true", help="rigid wing, aerodynamics only")
    mode.add_argument("--gradient", action="store_true", help="values and adjoint gradients at every point")
    s.add_argument("--function", action="append", choices=FUNCTIONS,
                   help="with --gradient: a function to differentiate (repeatable; default CT, CP, eta, mass)")
    add_run_options(s)
    s.add_argument("--out", metavar="DIR", default="results/sweep", help="output folder (default results/sweep)")
    add_worker_options(s)
    s.add_argument("--quiet", action="store_true", help="no progress output")
    s.set_defaults(func=cmd_sweep)
