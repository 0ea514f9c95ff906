"""Benchmark: design evaluations side by side on pinned worker processes (flapshell.parallel).

The paper's eight optimizations are independent jobs; whether running them side by side pays
depends on how well one evaluation uses the cores on its own. This runs the same two paper
case 1 evaluations (forward run and adjoint of C_T and C_P, cold) twice:

* one after the other in this process (``Workers()``, the default of ``reproduce``);
* side by side on two pinned processes (``Workers(2)``, ``reproduce --workers 2``),

each job after a one-cycle warm-up of its own (the compilation cache is warm; the warm-up
traces the JAX relations in that process), and prints and saves
(benchmarks/results/bench_parallel.json) the evaluation times, the wall time of the two
timed evaluations and the throughput ratio, with the load average.

    .venv/bin/python benchmarks/bench_parallel.py
"""

from __future__ import annotations

import os
import platform
import time

from _report import paper_runs_aero, save

import flapshell
from flapshell.parallel import Job, Workers, run_jobs


def evaluation(k: int) -> dict:
    """A warm-up evaluation (one cycle), then the timed one: paper case 1, C_T and C_P."""
    from flapshell.config import Config, with_overrides
    from flapshell.sensitivity import evaluate

    cfg = with_overrides(Config(), aero=paper_runs_aero())
    evaluate(with_overrides(cfg, time={"n_cycles": 1}), functions=("CT", "CP"))
    t0 = time.time()
    ev = evaluate(cfg, functions=("CT", "CP"))
    t1 = time.time()
    return {"job": k, "start": t0, "end": t1, "evaluation_s": t1 - t0, "forward_s": ev.forward_time,
            "adjoint_s": ev.adjoint_time, "CT": ev.values["CT"], "CP": ev.values["CP"],
            "cores": sorted(os.sched_getaffinity(0))}


def main() -> None:
    out = {"machine": platform.machine(), "cores": os.cpu_count(), "version": flapshell.__version__,
           "date": time.strftime("%Y-%m-%d")}
    for name, workers in (("one after the other", Workers()), ("two pinned processes", Workers(2))):
        load = os.getloadavg()[0]
        res = run_jobs([Job(str(k), evaluation, (k,)) for k in range(2)], workers)
        runs = list(res.values())
        span = max(r["end"] for r in runs) - min(r["start"] for r in runs)
        busy = sum(r["evaluation_s"] for r in runs)
        out[name] = {"evaluations": runs, "timed_wall_s": span if not workers.serial else busy,
                     "load_average_1min": load}
        print(f"{name}: evaluations {[round(r['evaluation_s'], 1) for r in runs]} s, "
              f"wall of the two {out[name]['timed_wall_s']:.1f} s (load {load:.2f})")
    a, b = out["one after the other"], out["two pinned processes"]
    out["throughput_ratio"] = a["timed_wall_s"] / b["timed_wall_s"]
    same = all(x["CT"] == y["CT"] and x["CP"] == y["CP"] for x, y in zip(a["evaluations"], b["evaluations"],
                                                                       strict=True))
    out["same_values"] = same
    print(f"throughput, two pinned processes against one after the other: {out['throughput_ratio']:.2f}x; "
          f"values equal bit for bit: {same}")
    save("bench_parallel", out)


if __name__ == "__main__":
    main()
