"""Benchmark: forward runs warm-started from the previous MMA iterate's trajectory.

The optimization evaluations start each step's Newton solve (and the first aerodynamic solve)
from the trajectory of the last completed iteration (:class:`flapshell.coupling.WarmStart`,
:class:`flapshell.optimize.problems.MMAEvaluate`). For pairs of successive iterates of the
committed paper-size runs (``results/paper-2026-12-15``), early and late, thrust and power designs, this
script runs design k cold (the reference) and then design k + 1 cold and warm-started from
it, at the optimization's solver tolerance
(:data:`~flapshell.optimize.problems.GRADIENT_SOLVER_TOL`), and records the forward wall time,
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

from _report import machine, save

ROOT = Path(__file__).resolve().parents[1]

# (case, checkpoint under results/paper-2026-12-15, iteration k; the pair is k -> k + 1)
PAIRS = (
    (2, "case2/min-power/checkpoint", 1),
    (1, "case1/max-thrust/checkpoint", 5),
    (1, "case1/min-power/checkpoint", 19),
    (4, "case4/max-thrust/checkpoint", 15),
    (2, "case2/max-thrust/checkpoint", 62),
    (3, "case3/max-thrust/checkpoint", 99),
)


def main() -> None:
    import flapshell
    from flapshell import coupling
    from flapshell.config import Config, with_overrides
    from flapshell.coupling import coupled_histories, simulate_coupled
    from flapshell.optimize.driver import load_iteration
    from flapshell.optimize.problems import GRADIENT_SOLVER_TOL
    from flapshell.runs import coefficient_summary
    from flapshell.structure import solvers

    setup()
    counts = {"fac": 0, "it": 0, "failed": 0}
    orig = solvers.gen_alpha_step

    def counting(*args, **kw):
        try:
            new, rep = orig(*args, **kw)
        except solvers.NewtonConvergenceError as exc:
            counts["failed"] += 1
            counts["it"] += exc.iterations
            raise
        counts["fac"] += rep.n_factorizations
        counts["it"] += rep.iterations
        return new, rep

    solvers.gen_alpha_step = counting  # coupling calls solvers.gen_alpha_step at run time
    assert coupling.solvers is solvers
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
    for case, ckpt, k in PAIRS:
        cfg = with_overrides(Config(), case=case)
        cfg = replace(cfg, solver=replace(cfg.solver, newton_tol=tol, coupling_tol=tol))
        x0 = load_iteration(ROOT / "results" / "paper-2026-12-15" / ckpt, k)["x"] * 1e-3
        x1 = load_iteration(ROOT / "results" / "paper-2026-12-15" / ckpt, k + 1)["x"] * 1e-3
        if not warmed_up:
            simulate_coupled(with_overrides(cfg, time={"n_cycles": 1}), thickness=x0)
            warmed_up = True
        ref, _ = run(cfg, x0)
        _, cold = run(cfg, x1)
        _, warm = run(cfg, x1, ref.warm_start())
        rec = {"pair": f"{ckpt.split('/checkpoint')[0]} {k} -> {k + 1}",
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
