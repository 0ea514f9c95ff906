"""``flapshell simulate``: a rigid, in-vacuo or flexible run of a case into a results folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flapshell import runs
from flapshell.animation import COLORS
from flapshell.cli.options import add_run_options, build_config
from flapshell.io import read_thickness
from flapshell.mesh import wing_mesh

#: summary entries printed after a run, in this order (those the run has)
PRINTED = ("CL_ave", "CT_ave", "CP_ave", "eta", "mass_kg", "tip_w_max_m", "max_von_mises_Pa",
           "max_von_mises_last_cycle_Pa", "sub_iterations_mean", "n_steps", "wall_time_s")


def cmd_simulate(args: argparse.Namespace) -> int:
    """``flapshell simulate``: a rigid, in-vacuo or (default) flexible run into ``--out``; prints
    the summary entries of :data:`PRINTED` the run has.

    Returns the exit status: 0, or 2 when the ``--thickness`` file cannot be read or is given
    with ``--rigid``, or ``--animate`` is given with ``--in-vacuo``, ``--animate-color``
    without ``--animate`` or ``von-mises`` with ``--rigid`` (bad configurations and failed
    solves propagate to :func:`flapshell.cli.main`: 2 and 3).
    """
    cfg = build_config(args)
    out = Path(args.out)
    if args.animate_color is not None and not args.animate:
        print("error: --animate-color needs --animate", file=sys.stderr)
        return 2
    if args.animate and args.in_vacuo:
        print("error: --animate needs the aerodynamics (a flexible or --rigid run): an --in-vacuo run "
              "has no pressure and no wake to draw", file=sys.stderr)
        return 2
    if args.animate and args.rigid and args.animate_color == "von-mises":
        print("error: --animate-color von-mises needs a flexible run: a rigid wing has no stress",
              file=sys.stderr)
        return 2
    color = args.animate_color or "pressure"
    thickness = None
    if args.thickness:
        if args.rigid:
            print("error: --thickness has no meaning with --rigid", file=sys.stderr)
            return 2
        try:
            thickness = read_thickness(args.thickness, wing_mesh(cfg.wing).n_elements)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    if args.in_vacuo:
        res = runs.run_in_vacuo(cfg, out=out, progress=not args.quiet, thickness=thickness)
    elif args.rigid:
        res = runs.run_rigid(cfg, out=out, progress=not args.quiet, animate=args.animate, animate_color=color)
    else:
        res = runs.run_flexible(cfg, out=out, progress=not args.quiet, thickness=thickness, vtk=args.vtk,
                                animate=args.animate, animate_color=color)
    for k in (k for k in PRINTED if k in res.summary):
        v = res.summary[k]
        print(f"{k:>14}: {v:.6g}" if isinstance(v, float) else f"{k:>14}: {v}")
    anim = res.summary.get("animation")
    if anim:
        print(f"{'animation':>14}: {anim['file']} ({anim['frames']} frames, {anim['size'][0]} x "
              f"{anim['size'][1]}, {anim['write_time_s']:.2f} s)" + (f"; {anim['note']}" if anim["note"] else ""))
    print(f"results written to {out}")
    return 0


def add_parser(subparsers) -> None:
    """Register ``simulate`` on an argparse ``subparsers`` object."""
    s = subparsers.add_parser("simulate", help="simulate the flapping wing (flexible by default) and write a "
                                               "results folder")
    mode = s.add_mutually_exclusive_group()
    mode.add_argument("--rigid", action="store_true", help="rigid wing, aerodynamics only")
    mode.add_argument("--in-vacuo", action="store_true", help="flexible wing, inertial loads only (no air)")
    add_run_options(s)
    s.add_argument("--vtk", action="store_true", help="also write a VTK time series of wing and wake (flexible)")
    s.add_argument("--animate", action="store_true",
                   help="also write animation.mp4 of the last cycle: wing pair, wake, C_T and C_L "
                        "(animation.gif without imageio-ffmpeg; flexible or --rigid)")
    s.add_argument("--animate-color", choices=COLORS,
                   help="colour of the animated wing: pressure (default) or von-mises (flexible only)")
    s.add_argument("--out", metavar="DIR", default="results/run", help="results folder (default results/run)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_simulate)
