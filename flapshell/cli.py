"""Command line: ``flapshell simulate | gradient | optimize | reproduce | verify``.

Every command takes the same config object as the Python API; bad input (an unknown case,
a config key that does not exist, a value out of range) is reported as one line naming the
parameter, with exit status 2, before any work starts.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from flapshell import __version__
from flapshell.config import FORCE_METHODS, Config, ConfigError, with_overrides

log = logging.getLogger("flapshell")


def _checked(name: str, convert, kind: str, ok, requirement: str):
    """argparse type: ``convert(text)`` (else "``name`` must be ``kind``"), then ``ok(value)``
    (else "``name`` must ``requirement``"), each error naming the flag and the value."""
    def parse(text: str):
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be {kind}, got {text!r}") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"{name} must {requirement}, got {v:g}")
        return v
    return parse


def _positive_int(name: str):
    return _checked(name, int, "an integer", lambda v: v >= 1, "be >= 1")


def _open_unit_float(name: str):
    """A float in (0, 1), e.g. a solver tolerance."""
    return _checked(name, float, "a number", lambda v: 0.0 < v < 1.0, "lie in (0, 1)")


def build_config(args: argparse.Namespace) -> Config:
    """The run config: defaults (paper Table 1), then --config FILE, then command-line flags."""
    cfg = Config.from_toml(args.config) if args.config else Config()
    overrides: dict = {}
    if getattr(args, "case", None) is not None:
        overrides["case"] = args.case
    if getattr(args, "force_method", None):
        overrides["aero"] = {"force_method": args.force_method}
    time_over = {}
    if getattr(args, "cycles", None) is not None:
        time_over["n_cycles"] = args.cycles
    if getattr(args, "steps_per_cycle", None) is not None:
        time_over["steps_per_cycle"] = args.steps_per_cycle
    if time_over:
        overrides["time"] = time_over
    return with_overrides(cfg, **overrides) if overrides else cfg


def cmd_simulate(args: argparse.Namespace) -> int:
    cfg = build_config(args)
    out = Path(args.out)
    from flapshell import runs

    thickness = None
    if args.thickness:
        if args.rigid:
            print("error: --thickness has no meaning with --rigid", file=sys.stderr)
            return 2
        from flapshell.mesh import wing_mesh

        try:
            thickness = runs.read_thickness(args.thickness, wing_mesh(cfg.wing).n_elements)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    if args.in_vacuo:
        res = runs.run_in_vacuo(cfg, out=out, progress=not args.quiet, thickness=thickness)
    elif args.rigid:
        res = runs.run_rigid(cfg, out=out, progress=not args.quiet)
    else:
        res = runs.run_flexible(cfg, out=out, progress=not args.quiet, thickness=thickness, vtk=args.vtk)
    keys = [k for k in ("CL_ave", "CT_ave", "CP_ave", "eta", "mass_kg", "tip_w_max_m", "max_von_mises_Pa",
                        "max_von_mises_last_cycle_Pa",
                        "sub_iterations_mean", "n_steps", "wall_time_s")
            if k in res.summary]
    for k in keys:
        v = res.summary[k]
        print(f"{k:>14}: {v:.6g}" if isinstance(v, float) else f"{k:>14}: {v}")
    print(f"results written to {out}")
    return 0


def cmd_gradient(args: argparse.Namespace) -> int:
    cfg = build_config(args)
    from flapshell import runs
    from flapshell.mesh import wing_mesh

    thickness = None
    if args.thickness:
        try:
            thickness = runs.read_thickness(args.thickness, wing_mesh(cfg.wing).n_elements)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    functions = tuple(args.function) if args.function else ("CT", "CP", "eta", "mass")
    summary = runs.run_gradient(cfg, out=Path(args.out), functions=functions, thickness=thickness,
                                check_fd=args.check_fd, progress=not args.quiet)
    for k, v in summary["values"].items():
        print(f"{k:>14}: {v:.6g}")
    print(f"{'forward':>14}: {summary['forward_time_s']:.1f} s, adjoint {summary['adjoint_time_s']:.1f} s "
          f"({summary['linear_solve']['iterations_mean']:.1f} GMRES iterations per step and function)")
    for row in summary.get("finite_difference_check", {}).get("directions", []):
        errs = ", ".join(f"{f} {row[f]['relative_error']:.1e}" for f in functions)
        print(f"{'FD check':>14}: direction {row['direction']}: relative error {errs}")
    print(f"results written to {args.out}")
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from flapshell.verification.records import records_table
    from flapshell.verification.suite import run_suite

    report = None if args.quiet else (lambda line: print(line, flush=True))
    records = run_suite(quick=args.quick, out=Path(args.out), progress=report)
    print(records_table(records))
    print(f"verification records written to {args.out}")
    return 0 if all(r.passed for r in records) else 1


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="flapshell", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"flapshell {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="simulate the flapping wing (flexible by default) and write a results folder")
    mode = s.add_mutually_exclusive_group()
    mode.add_argument("--rigid", action="store_true", help="rigid wing, aerodynamics only")
    s.add_argument("--thickness", help="element thicknesses (m): CSV or NPY, one value per element")
    mode.add_argument("--in-vacuo", action="store_true", help="flexible wing, inertial loads only (no air)")
    s.add_argument("--case", type=int, choices=(1, 2, 3, 4), help="clamped-boundary case (paper section 5)")
    s.add_argument("--config", help="TOML file of parameters (keys as in Config.to_toml())")
    s.add_argument("--force-method", choices=FORCE_METHODS, help="aerodynamic load model")
    s.add_argument("--cycles", type=_positive_int("--cycles"), help="number of flapping cycles")
    s.add_argument("--steps-per-cycle", type=_positive_int("--steps-per-cycle"), help="time steps per cycle")
    s.add_argument("--vtk", action="store_true", help="also write a VTK time series of wing and wake (flexible)")
    s.add_argument("--out", default="results/run", help="results folder (default results/run)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_simulate)

    g = sub.add_parser("gradient", help="adjoint design gradients of CT, CP, eta, mass w.r.t. element thickness")
    g.add_argument("--case", type=int, choices=(1, 2, 3, 4), help="clamped-boundary case (paper section 5)")
    g.add_argument("--function", action="append", choices=("CT", "CP", "CL", "eta", "mass"),
                   help="function to differentiate (repeatable; default CT, CP, eta, mass)")
    g.add_argument("--thickness", help="element thicknesses (m): CSV or NPY, one value per element")
    g.add_argument("--check-fd", type=int, default=0, metavar="K",
                   help="also compare with central finite differences along K random directions (2K more runs)")
    g.add_argument("--config", help="TOML file of parameters (keys as in Config.to_toml())")
    g.add_argument("--cycles", type=_positive_int("--cycles"), help="number of flapping cycles")
    g.add_argument("--steps-per-cycle", type=_positive_int("--steps-per-cycle"), help="time steps per cycle")
    g.add_argument("--out", default="results/gradient", help="results folder (default results/gradient)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=cmd_gradient)

    from flapshell.optimize.commands import add_parsers

    add_parsers(sub)

    v = sub.add_parser("verify", help="run the verification cases and write verification.json")
    v.add_argument("--quick", action="store_true", help="coarse meshes and few steps (about a minute)")
    v.add_argument("--out", default="results/verify", help="output folder (default results/verify)")
    v.add_argument("--quiet", action="store_true", help="no progress output")
    v.set_defaults(func=cmd_verify)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # a failed solve (Newton, coupling, gradient): step and residuals
        from flapshell.sensitivity import SOLVE_FAILURES

        if isinstance(exc, SOLVE_FAILURES):
            print(f"error: {exc}", file=sys.stderr)
            return 3
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
