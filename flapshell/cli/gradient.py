"""``flapshell gradient``: values and adjoint design gradients of one design into a folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flapshell import runs
from flapshell.cli.options import add_aero_options, build_config, checked, positive_int
from flapshell.config import CASES
from flapshell.io import read_thickness
from flapshell.mesh import wing_mesh
from flapshell.sensitivity import FUNCTIONS

DEFAULT_FUNCTIONS = ("CT", "CP", "eta", "mass")


def cmd_gradient(args: argparse.Namespace) -> int:
    """``flapshell gradient``: values and adjoint design gradients of one design into ``--out``;
    prints the values, the timings and any finite-difference check.

    Returns the exit status: 0, or 2 when the ``--thickness`` file cannot be read (bad
    configurations and failed solves propagate to :func:`flapshell.cli.main`: 2 and 3).
    """
    cfg = build_config(args)
    thickness = None
    if args.thickness:
        try:
            thickness = read_thickness(args.thickness, wing_mesh(cfg.wing).n_elements)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    functions = tuple(dict.fromkeys(args.function)) if args.function else DEFAULT_FUNCTIONS
    summary = runs.run_gradient(cfg, out=Path(args.out), functions=functions, thickness=thickness,
                                check_fd=args.check_fd, progress=not args.quiet)
    for k, v in summary["values"].items():
        print(f"{k:>14}: {v:.6g}")
    print(f"{'forward':>14}: {summary['forward_time_s']:.1f} s, adjoint {summary['adjoint_time_s']:.1f} s "
          f"({summary['linear_solve']['iterations_mean']:.1f} GMRES iterations per step and function)")
    check = summary.get("finite_difference_check")
    if check:
        print(f"{'FD check':>14}: central differences, step {check['step']:g} of a random direction, "
              f"forward runs at solver tolerance {check['solver_tolerance']:g}")
    for row in (check or {}).get("directions", []):
        errs = ", ".join(f"{f} {row[f]['relative_error']:.1e}" for f in functions)
        print(f"{'FD check':>14}: direction {row['direction']}: relative error {errs}")
    print(f"results written to {args.out}")
    return 0


def add_parser(subparsers) -> None:
    """Register ``gradient`` on an argparse ``subparsers`` object."""
    g = subparsers.add_parser("gradient", help="adjoint design gradients of CT, CP, eta, mass w.r.t. element "
                                               "thickness")
    g.add_argument("--case", type=int, choices=CASES, help="clamped-boundary case (paper section 5)")
    g.add_argument("--function", action="extend", nargs="+", choices=FUNCTIONS, metavar="NAME",
                   help=f"functions to differentiate, any of {', '.join(FUNCTIONS)} (one or more, repeatable; "
                        f"default {' '.join(DEFAULT_FUNCTIONS)})")
    g.add_argument("--thickness", metavar="FILE", help="element thicknesses (m): CSV or NPY, one value per element")
    g.add_argument("--check-fd", type=checked("--check-fd", int, "an integer", lambda v: v >= 0, "be >= 0"),
                   default=0, metavar="K",
                   help="also compare with central finite differences along K random directions (2K more runs)")
    g.add_argument("--config", metavar="FILE", help="TOML file of parameters (keys as in Config.to_toml())")
    add_aero_options(g)
    g.add_argument("--cycles", type=positive_int("--cycles"), metavar="N", help="number of flapping cycles")
    g.add_argument("--steps-per-cycle", type=positive_int("--steps-per-cycle"), metavar="N",
                   help="time steps per cycle")
    g.add_argument("--out", metavar="DIR", default="results/gradient", help="results folder (default results/gradient)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=cmd_gradient)
