"""Benchmark: forward runs warm-started from the previous MMA iterate's trajectory.

The optimization evaluations start each step's Newton solve (and the first aerodynamic solve)
from the trajectory of the last completed iteration (:class:`flapshell.coupling.WarmStart`,
:class:`flapshell.optimize.evaluator.MMAEvaluate`). For pairs of successive iterates of
paper-size runs (``benchmarks/data``), early and late, thrust and power designs, this script
runs design k cold (the reference) and then design k + 1 cold and warm-started from it, at the
optimization's solver tolerance (:data:`~flapshell.optimize.evaluator.GRADIENT_SOLVER_TOL`),
and records the forward wall time,
the Newton factorizations and iterations (all attempts, failed ones included), the failed
attempts, the aeroelastic sub-iterations and the functions C_T, C_P of both runs (the warm
run's difference is the solver tolerance's). The adjoint does not depend on the starting
points and is not run. One process, after a one-cycle warm-up that compiles the kernels.

Prints and saves benchmarks/results/bench_warm_start.json.

    .venv/bin/python benchmarks/bench_warm_start.py
"""

from __future__ import annotations

import resource
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from _report import machine, paper_runs_aero, save

from flapshell.config import Config, with_overrides
from flapshell.coupling import coefficient_summary, coupled_histories, simulate_coupled
from flapshell.io import read_thickness
from flapshell.optimize.evaluator import GRADIENT_SOLVER_TOL
from flapshell.runtime import setup
from flapshell.structure import dynamics
from flapshell.structure.newton import NewtonConvergenceError

DATA = Path(__file__).resolve().parent / "data"

# (case, run, iteration k; the pair is k -> k + 1, designs in benchmarks/data)
PAIRS = (
    (2, "case2_min_power", 1),
    (1, "case1_max_thrust", 5),
    (1, "case1_min_power", 19),
    (4, "case4_max_thrust", 15),
    (2, "case2_max_thrust", 62),
    (3, "case3_max_thrust", 99),
)


def _design(run: str, k: int):
    return read_thickness(DATA / f"{run}_iter{k:03d}.csv", 256)


def main() -> None:
    setup()
    counts = {"fac": 0, "it": 0, "failed": 0}
    orig = dynamics.gen_alpha_step

    def counting(*args, **kw):
        try:
            new, rep = orig(*args, **kw)
        except NewtonConvergenceError as exc:
            counts["failed"] += 1
            counts["it"] += exc.iterations
            raise
        counts["fac"] += rep.n_factorizations
        counts["it"] += rep.iterations
        return new, rep

    dynamics.gen_alpha_step = counting  # the coupling calls dynamics.gen_alpha_step at run time
    tol = GRADIENT_SOLVER_TOL

    def run(cfg, x, warm=None):
        for k in counts:
            counts[k] = 0
        t0 = time.perf_counter()
        res = simulate_coupled(cfg, thickness=x, warm_start=warm)
        wall = time.perf_counter() - t0
        h = coupled_histories(res)
        s = coefficient_summary({k: h[k] for k in ("CL", "CT", "CP")}, cfg.time.steps_per_cycle)
        return res, {"forward_s": round(wall, 2), "structure_s": round(res.time_structure, 2),
                     "aero_s": round(res.time_aero, 2), "factorizations": counts["fac"],
                     "newton_iterations": counts["it"], "failed_attempts": counts["failed"],
                     "sub_iterations": int(sum(st.sub_iterations for st in res.steps[1:])),
                     "CT_ave": s["CT_ave"], "CP_ave": s["CP_ave"]}

    records = []
    warmed_up = False
    for case, run_name, k in PAIRS:
        cfg = with_overrides(Config(), aero=paper_runs_aero(), case=case)
        cfg = replace(cfg, solver=replace(cfg.solver, newton_tol=tol, coupling_tol=tol))
        x0, x1 = _design(run_name, k), _design(run_name, k + 1)
        if not warmed_up:
            simulate_coupled(with_overrides(cfg, time={"n_cycles": 1}), thickness=x0)
            warmed_up = True
        ref, _ = run(cfg, x0)
        _, cold = run(cfg, x1)
        _, warm = run(cfg, x1, ref.warm_start())
        rec = {"pair": f"{run_name} {k} -> {k + 1}",
               "max_change_mm": round(float(np.abs(x1 - x0).max() * 1e3), 4),
               "mean_change_mm": round(float(np.abs(x1 - x0).mean() * 1e3), 4),
               "cold": cold, "warm": warm,
               "forward_ratio": round(warm["forward_s"] / cold["forward_s"], 3),
               "factorization_ratio": round(warm["factorizations"] / cold["factorizations"], 3),
               "CT_rel_diff": abs(warm["CT_ave"] / cold["CT_ave"] - 1.0),
               "CP_rel_diff": abs(warm["CP_ave"] / cold["CP_ave"] - 1.0)}
        print(rec, flush=True)
        records.append(rec)
    out = {
        "machine": machine(),
        "solver_tol": tol,
        "pairs": records,
        "total_forward_s": {"cold": round(sum(r["cold"]["forward_s"] for r in records), 1),
                            "warm": round(sum(r["warm"]["forward_s"] for r in records), 1)},
        "peak_rss_MiB": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }
    save("bench_warm_start", out)


if __name__ == "__main__":
    main()
