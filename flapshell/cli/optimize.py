"""``flapshell optimize`` and ``flapshell reproduce``: the paper's thickness optimizations.

Exit status: 0 on success, 2 on bad input (one line naming the parameter, before any work), 3
on a failed solve (the baseline or verification forward run diverged, or the optimizer gave
up after repeated failed evaluations), 1 for ``reproduce`` when some optimizations failed and
the others finished.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from flapshell.cli.options import (
    add_aero_options,
    add_worker_options,
    base_config,
    build_config,
    checked,
    open_unit_float,
    positive_int,
    reporter,
    workers_of,
)
from flapshell.config import CASES, ConfigError
from flapshell.optimize.case import optimize_case
from flapshell.optimize.driver import OptimizationFailed
from flapshell.optimize.mma import MMASettings
from flapshell.optimize.problems import PROBLEMS, describe_active, with_stress_limit
from flapshell.optimize.reproduce import FULL_MAX_ITER, QUICK_MAX_ITER, reproduce
from flapshell.sensitivity import SOLVE_FAILURES
from flapshell.sensitivity.stress import WINDOWS

#: what ends an optimization with exit status 3
FAILED_SOLVES = SOLVE_FAILURES + (OptimizationFailed,)


def _run(call):
    """``(call(), None)``, or ``(None, exit status)`` after one line on stderr: 2 for bad input
    (a ConfigError or ValueError, raised before any solve; a damaged file the run reads), 3 for
    a failed solve, 4 for a file that could not be written.
    """
    try:
        return call(), None
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return None, 2
    except FAILED_SOLVES as exc:
        print(f"error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return None, 3
    except OSError as exc:  # a write that failed (flapshell.io.WriteError names the path)
        print(f"error: {exc}", file=sys.stderr)
        return None, 4


def cmd_optimize(args: argparse.Namespace) -> int:
    """``flapshell optimize``: one of the paper's problems for one case."""
    limit = args.stress_limit
    tag = "" if limit is None else f"-stress{limit / 1e6:g}MPa"
    out = Path(args.out) if args.out else Path("results") / "optimize" / f"case{args.case}-{args.problem}{tag}"
    if args.stress_window is not None and limit is None:
        print("error: --stress-window needs --stress-limit", file=sys.stderr)
        return 2
    problem = with_stress_limit(args.problem, limit, args.stress_window or "last-cycle")
    res, status = _run(lambda: optimize_case(
        build_config(args), args.case, problem, out, max_iter=args.max_iter, resume=args.resume,
        evaluate=args.evaluate_fn, progress=reporter(args), forward=args.forward_fn,
        solver_tol=args.gradient_solver_tol, mma_overrides=dict(args.mma) if args.mma else None))
    if status is not None:
        return status
    s = res.summary
    b, o, r = s["baseline"], s["optimum"], s["relative_change"]
    print(f"case {s['case']}, {problem.label} ({problem.source}): {s['iterations']} iterations, "
          f"{'converged' if s['converged'] else 'NOT converged'}"
          + (f" ({s['stop_reason']})" if s["stop_reason"] else ""))
    print(f"{'':>18} {'baseline':>12} {'optimum':>12} {'change':>9}")
    for key, label, scale in (("mass_kg", "mass (g)", 1e3), ("CT_ave", "CT_ave", 1.0),
                              ("CP_ave", "CP_ave", 1.0), ("eta", "eta", 1.0)):
        print(f"{label:>18} {b[key] * scale:12.6g} {o[key] * scale:12.6g} {100 * r[key]:+8.2f}%")
    print(f"{'active':>18} {describe_active(s)} (within {100 * s['active_tolerance']:g} % of the "
          f"limit, multiplier > {s['kkt_tol']:g}); KKT {s['kkt_residual']:.2e}")
    print(f"{'peak von Mises':>18} {o['max_von_mises_Pa'] / 1e6:.1f} MPa over the run, "
          f"{s['stress']['last_cycle_max_von_mises_Pa'] / 1e6:.1f} MPa in the last cycle "
          f"(limit {s['stress']['limit_Pa'] / 1e6:.0f} MPa)")
    print(f"{'verification':>18} {'agrees' if s['verification']['agrees'] else 'DIFFERS'} "
          f"(largest relative difference "
          f"{max(s['verification']['relative_difference'].values()):.1e})")
    print(f"results written to {out}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``flapshell reproduce``: the eight optimizations, figures and tables.md."""
    s, status = _run(lambda: reproduce(
        Path(args.out), quick=args.quick, max_iter=args.max_iter, evaluate=args.evaluate_fn,
        forward=args.forward_fn, cfg=base_config(args),
        resume=args.resume, progress=reporter(args), cases=tuple(args.case) if args.case else CASES,
        workers=workers_of(args)))
    if status is not None:
        return status
    failed = [k for k, v in s["runs"].items() if "failed" in v]
    for ch in s["checks"]:
        verdict = {None: "n/a", True: "agrees", False: "DIFFERS"}[ch["agrees"]]
        print(f"[{verdict:>7}] {ch['claim']}")
    print(f"{len(s['runs']) - len(failed)} of {len(s['runs'])} optimizations finished in "
          f"{s['wall_time_s']:.0f} s; tables written to {Path(args.out) / 'tables.md'}")
    if failed:
        print(f"error: failed: {', '.join(failed)} (messages in {Path(args.out) / 'summary.json'})",
              file=sys.stderr)
        return 1
    return 0


def _mma_setting(text: str) -> tuple[str, object]:
    """Argparse type of ``--mma NAME=VALUE``: a scalar field of MMASettings and a value in its
    range (checked against the defaults here, against the run's other settings before any
    solve).
    """
    name, sep, value = text.partition("=")
    fields = {f.name: f for f in dataclasses.fields(MMASettings)}
    if not sep or name not in fields:
        raise argparse.ArgumentTypeError(
            f"--mma takes NAME=VALUE with NAME one of {', '.join(sorted(fields))}; got {text!r}")
    kind = {"scaling": str, "subproblem_max_newton": int}.get(name, float)
    try:
        v = kind(value)
        MMASettings(**{name: v})
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--mma {name}: {exc}") from None
    return name, v


def add_parsers(subparsers, evaluate=None, forward=None) -> None:
    """Register ``optimize`` and ``reproduce`` on an argparse ``subparsers`` object.

    ``evaluate``/``forward`` replace the adjoint evaluator and the forward runner (tests);
    the defaults are :func:`flapshell.sensitivity.evaluate` and ``run_flexible``.
    """
    o = subparsers.add_parser(
        "optimize", help="optimize the thickness distribution (paper Eq. 28 or 29) with MMA")
    o.add_argument("--case", type=int, choices=CASES, required=True,
                   help="clamped-boundary case (paper section 5)")
    o.add_argument("--problem", choices=tuple(PROBLEMS), required=True,
                   help="max-thrust: Eq. (28), Table 2; min-power: Eq. (29), Table 3; max-efficiency: "
                        "maximize eta = CT/CP with the constraints of Eq. (29) (not in the paper)")
    o.add_argument("--max-iter", type=positive_int("--max-iter"), default=50, metavar="K",
                   help="maximum MMA iterations (default 50)")
    o.add_argument("--stress-limit", metavar="PA",
                   type=checked("--stress-limit", float, "a number (Pa)", lambda v: 1e5 <= v <= 1e10,
                                "lie in [1e5, 1e10] Pa"),
                   help="also constrain the last cycle's von Mises stress (its KS aggregate, an upper "
                        "bound of the peak) to this limit, e.g. 80e6 (not in the paper)")
    o.add_argument("--stress-window", choices=WINDOWS,
                   help="the steps the stress constraint covers: last-cycle (default, the periodic "
                        "response) or run (the start-up from rest included)")
    o.add_argument("--resume", action="store_true",
                   help="continue the optimization checkpointed in --out")
    o.add_argument("--out", metavar="DIR", help="run folder (default results/optimize/case<N>-<problem>)")
    o.add_argument("--gradient-solver-tol", type=open_unit_float("--gradient-solver-tol"),
                   metavar="TOL",
                   help="Newton tolerance of the gradient evaluations, in (0, 1), their coupling "
                        "tolerance 1/100 of it (default: the tighter of the config's and 1e-8; on "
                        "--resume, the run's; another value applies from the next iteration and is "
                        "recorded)")
    o.add_argument("--mma", type=_mma_setting, action="append", metavar="NAME=VALUE",
                   help="replace an MMA setting of the run (repeatable), e.g. asymin=1e-3 "
                        "(flapshell.optimize.mma.MMASettings; on --resume, from the next "
                        "iteration on, recorded in the checkpoint and the summary)")
    o.add_argument("--config", metavar="FILE", help="TOML file of parameters (keys as in Config.to_toml())")
    add_aero_options(o)
    o.add_argument("--quiet", action="store_true", help="no progress output")
    o.set_defaults(func=cmd_optimize, evaluate_fn=evaluate, forward_fn=forward)

    r = subparsers.add_parser(
        "reproduce", help="run the paper's eight optimizations and write tables.md beside "
                          "its Tables 2 and 3")
    r.add_argument("--quick", action="store_true",
                   help="coarse mesh, few steps and iterations (a pipeline check, minutes)")
    r.add_argument("--max-iter", type=positive_int("--max-iter"), metavar="K",
                   help=f"MMA iterations per optimization (default {QUICK_MAX_ITER} with --quick, "
                        f"else {FULL_MAX_ITER})")
    r.add_argument("--out", metavar="DIR", default="results/reproduce",
                   help="output folder (default results/reproduce)")
    r.add_argument("--case", type=int, choices=CASES, action="append",
                   help="run only this case (repeatable; default all four)")
    r.add_argument("--resume", action="store_true", help="continue interrupted optimizations")
    r.add_argument("--config", metavar="FILE", help="TOML file of base parameters (--quick coarsens it)")
    add_aero_options(r)
    # a replaced evaluator or forward runner (tests) runs in this process: it need not pickle
    add_worker_options(r, default=1 if evaluate is not None or forward is not None else None)
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.set_defaults(func=cmd_reproduce, evaluate_fn=evaluate, forward_fn=forward)
