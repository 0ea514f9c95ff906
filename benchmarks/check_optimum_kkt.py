"""Check: the KKT residual of each finished optimum, with gradients from an independent evaluation.

The optimizer's stopping rule tests the KKT residual with the gradients of its own last
evaluation: warm-started from the previous iterate and converged to the run's gradient solver
tolerance (:data:`flapshell.optimize.evaluator.GRADIENT_SOLVER_TOL`, 1e-8). At thin-root
designs those gradients can be off (docs/optimize.md, "Gradient outliers"), so a converged
run is not yet a verified optimum. This script evaluates each
optimum of a ``reproduce`` results folder again, cold (no warm start), with the Newton and
coupling tolerances at ``--tol`` (default 1e-10), forms the problem's scaled functions and
gradients exactly as the optimizer does (:class:`flapshell.optimize.evaluator.MMAEvaluate`),
and records

- the stationarity residual with the best multipliers
  (:func:`flapshell.optimize.mma.stationarity_residual`) from these gradients, beside the one
  from the optimizer's gradients at the same design;
- the relative max-norm difference between the two objective gradients, and the largest
  entry's index;
- C_T and C_P of both evaluations.

Prints and saves benchmarks/results/check_optimum_kkt.json (``--save NAME`` to change).

    .venv/bin/python benchmarks/check_optimum_kkt.py results/paper [--tol 1e-10] [--only case2/max-thrust]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from _report import machine, save

from flapshell.config import Config
from flapshell.optimize.baseline import run_baseline
from flapshell.optimize.checkpoint import load_iteration, read_history
from flapshell.optimize.evaluator import MMAEvaluate
from flapshell.optimize.mma import stationarity_residual
from flapshell.runtime import setup


def _baseline(cfg, run: Path, problem: dict):
    """The optimizer's scaling: the case's stored baseline run (``caseN/baseline``, the layout of
    ``reproduce``), reused as the optimizer reuses it; it must give the checkpoint's C_T0, C_P0.
    """
    base = run_baseline(cfg, run.parent / "baseline")
    if (base.CT, base.CP, base.mass_kg) != (problem["CT0"], problem["CP0"], problem["mass0_kg"]):
        raise SystemExit(f"{run.parent / 'baseline'} is not the baseline of {run}: "
                         f"C_T0 {base.CT} vs {problem['CT0']}, C_P0 {base.CP} vs {problem['CP0']}")
    return base


def check_run(run: Path, tol: float) -> dict:
    """The record of one finished optimization folder ``run`` (``caseN/<problem>``)."""
    ckpt = run / "checkpoint"
    problem = json.loads((ckpt / "problem.json").read_text())
    bounds = json.loads((ckpt / "settings.json").read_text())
    xmin, xmax = np.asarray(bounds["xmin"], float), np.asarray(bounds["xmax"], float)
    last = int(read_history(ckpt)["iteration"][-1])
    it = load_iteration(ckpt, last)
    x = it["x"]
    run_cfg = Config.from_dict(problem["config"])
    cfg = replace(run_cfg, solver=replace(run_cfg.solver, newton_tol=tol, coupling_tol=tol))
    ev = MMAEvaluate(cfg, problem["problem"], _baseline(run_cfg, run, problem))
    t0 = time.perf_counter()
    f0, df0, fval, dfdx = ev(x)
    seconds = time.perf_counter() - t0
    run_res, _ = stationarity_residual(x, it["df0dx"], it["fval"], it["dfdx"], xmin, xmax)
    new_res, lam = stationarity_residual(x, df0, fval, dfdx, xmin, xmax)
    diff = np.abs(df0 - it["df0dx"])
    j = int(np.argmax(diff))
    return {
        "run": f"{run.parent.name}/{run.name}", "iteration": last, "solver_tol": tol,
        "run_solver_tol": problem["gradient_solver_tolerances"][-1]["newton_tol"],
        "f0_run": float(it["f0"]), "f0_check": float(f0),
        "fval_run": it["fval"].tolist(), "fval_check": fval.tolist(),
        "stationarity_run_gradients": float(run_res),
        "stationarity_check_gradients": float(new_res),
        "multipliers_check": np.asarray(lam).tolist(),
        "df0dx_rel_max_diff": float(diff.max() / np.abs(df0).max()),
        "df0dx_largest_diff_element": j,
        "df0dx_run_at_element": float(it["df0dx"][j]), "df0dx_check_at_element": float(df0[j]),
        "dfdx_rel_max_diff": float(np.abs(dfdx - it["dfdx"]).max() / np.abs(dfdx).max()),
        "evaluation_s": seconds,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, help="a reproduce results folder (caseN/<problem>/)")
    ap.add_argument("--tol", type=float, default=1e-10, help="Newton and coupling tolerance")
    ap.add_argument("--only", action="append", default=[], metavar="caseN/PROBLEM",
                    help="check only these runs (repeatable)")
    ap.add_argument("--save", default="check_optimum_kkt", help="name of the JSON record")
    args = ap.parse_args()
    setup()
    if not 0 < args.tol < 1e-4:
        raise SystemExit(f"--tol must be in (0, 1e-4); got {args.tol}")
    runs = sorted(p.parent for p in args.results.glob("case*/*/summary.json")
                  if (p.parent / "checkpoint").is_dir())
    if args.only:
        runs = [r for r in runs if f"{r.parent.name}/{r.name}" in args.only]
    if not runs:
        raise SystemExit(f"no finished optimization folder (caseN/PROBLEM/summary.json) in {args.results}")
    records = []
    for run in runs:
        rec = check_run(run, args.tol)
        records.append(rec)
        print(f"{rec['run']} (iteration {rec['iteration']}): stationarity {rec['stationarity_run_gradients']:.2e} "
              f"with the run's gradients (tol {rec['run_solver_tol']:.0e}), "
              f"{rec['stationarity_check_gradients']:.2e} cold at {args.tol:.0e}; "
              f"objective gradient differs by {rec['df0dx_rel_max_diff']:.2e} of its max "
              f"(element {rec['df0dx_largest_diff_element']}: {rec['df0dx_run_at_element']:.4g} vs "
              f"{rec['df0dx_check_at_element']:.4g}); f0 {rec['f0_run']:.9f} vs {rec['f0_check']:.9f}; "
              f"{rec['evaluation_s']:.0f} s", flush=True)
    save(args.save, {"machine": machine(), "results": str(args.results), "records": records})


if __name__ == "__main__":
    main()
