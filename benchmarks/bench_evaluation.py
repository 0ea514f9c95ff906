"""Benchmark: the cost of one optimization evaluation at designs the paper-size runs visited.

An MMA iteration costs one evaluation: the forward aeroelastic run (paper mesh, 256 elements,
4 cycles of 50 steps) and the adjoint gradients of C_T (thrust problems) or of C_T and C_P
(power problems), at the solver tolerances of the optimization runs
(:data:`~flapshell.optimize.evaluator.GRADIENT_SOLVER_TOL` for Newton and the coupling,
:data:`~flapshell.optimize.evaluator.ADJOINT_TOL` for the adjoint's linear solves). The designs are the
uniform wing and iterates of paper-size runs kept in ``benchmarks/data`` (thin-root thrust designs,
where the structural Newton works hardest, and a power design). Each design is evaluated once, after a one-cycle
warm-up that compiles the kernels, in this one process; the record gives the forward and
adjoint times, the Newton iterations (of the attempts that converged), the aeroelastic
sub-iterations and the failed Newton attempts of the forward run, and
the function values (to compare two versions of the code: run the script in each checkout
with ``--label``).

Prints and saves benchmarks/results/bench_evaluation[_<label>].json.

    .venv/bin/python benchmarks/bench_evaluation.py [--label NAME]
"""

from __future__ import annotations

import argparse
import logging
import resource
import time
from dataclasses import replace
from pathlib import Path

from _report import machine, paper_runs_aero, save

from flapshell.config import Config, with_overrides
from flapshell.io import read_thickness
from flapshell.optimize.evaluator import ADJOINT_TOL, GRADIENT_SOLVER_TOL
from flapshell.runtime import setup
from flapshell.sensitivity import evaluate

DATA = Path(__file__).resolve().parent / "data"

# (name, case, design file in benchmarks/data or None for the uniform wing, functions)
DESIGNS = (
    ("uniform case 1, C_T", 1, None, ("CT",)),
    ("case 2 thrust iterate 63, C_T", 2, "case2_max_thrust_iter063.csv", ("CT",)),
    ("case 3 thrust iterate 100, C_T", 3, "case3_max_thrust_iter100.csv", ("CT",)),
    ("case 1 power iterate 20, C_T and C_P", 1, "case1_min_power_iter020.csv", ("CT", "CP")),
)


class _FailedAttempts(logging.Handler):
    """Counts the coupling's "Newton failed" log records (a first or second attempt given up)."""

    def __init__(self):
        super().__init__(logging.INFO)
        self.n = 0

    def emit(self, record):
        if "Newton failed" in record.getMessage():
            self.n += 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--label", default="", help="suffix of the output file name")
    args = parser.parse_args()

    setup()
    counter = _FailedAttempts()
    logging.getLogger("flapshell.coupling").addHandler(counter)
    logging.getLogger("flapshell.coupling").setLevel(logging.INFO)
    tol = GRADIENT_SOLVER_TOL
    records = []
    for name, case, design, functions in DESIGNS:
        cfg = with_overrides(Config(), aero=paper_runs_aero(), case=case)
        cfg = replace(cfg, solver=replace(cfg.solver, newton_tol=tol, coupling_tol=tol))
        x = None if design is None else read_thickness(DATA / design, 256)
        evaluate(with_overrides(cfg, time={"n_cycles": 1}), thickness=x, functions=functions,
                 tol=ADJOINT_TOL)
        counter.n = 0
        t0 = time.perf_counter()
        ev = evaluate(cfg, thickness=x, functions=functions, keep_run=True, tol=ADJOINT_TOL)
        wall = time.perf_counter() - t0
        steps = ev.run.steps[1:]
        rec = {
            "design": name, "evaluation_s": round(wall, 2), "forward_s": round(ev.forward_time, 2),
            "adjoint_s": round(ev.adjoint_time, 2),
            "structure_s": round(ev.run.time_structure, 2), "aero_s": round(ev.run.time_aero, 2),
            "newton_iterations": int(sum(s.newton_iterations for s in steps)),  # converged attempts
            "sub_iterations": int(sum(s.sub_iterations for s in steps)),
            "failed_newton_attempts": counter.n,
            "gmres_iterations_mean": round(float(ev.report.mean_iterations), 2),
            **{k: ev.values[k] for k in functions},
        }
        print(rec, flush=True)
        records.append(rec)
    out = {
        "machine": machine(),
        "solver_tol": tol,
        "adjoint_tol": ADJOINT_TOL,
        "designs": records,
        "total_evaluation_s": round(sum(r["evaluation_s"] for r in records), 1),
        "peak_rss_MiB": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }
    save("bench_evaluation" + (f"_{args.label}" if args.label else ""), out)


if __name__ == "__main__":
    main()
