"""Benchmark: the coupled baseline (paper wing, case 1, 16 x 8, 200 steps, free wake).

Prints and saves (benchmarks/results/bench_coupled.json) the wall time of the time march,
its split into aerodynamics (lattice solve + loads over all sub-iterations), structure
(generalized-alpha Newton over all sub-iterations) and coupling overhead (the rest: transforms,
wake advance, bookkeeping), per-step times, iteration counts, peak memory and the load.
A short warm-up run compiles the kernels first.

    .venv/bin/python benchmarks/bench_coupled.py
"""

from __future__ import annotations

import os
import platform
import resource
import time

import numpy as np
from _report import paper_runs_aero, save

import flapshell
from flapshell.config import Config, with_overrides
from flapshell.coupling import simulate_coupled
from flapshell.runtime import setup


def main() -> None:
    setup()
    cfg = with_overrides(Config(), aero=paper_runs_aero())
    simulate_coupled(with_overrides(cfg, time={"n_cycles": 1}))  # compile (one cycle)
    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    res = simulate_coupled(cfg)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = cfg.time.n_steps
    subs = np.array([s.sub_iterations for s in res.steps[1:]])
    newton = np.array([s.newton_iterations for s in res.steps[1:]])
    out = {
        "case": "coupled baseline, case 1, 16 x 8 panels / 256 triangles, 200 steps, 10 free wake rows",
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform()},
        "load_average_1min_before_after": [load0, os.getloadavg()[0]],
        "wall_time_s": wall, "cpu_time_s": cpu,
        "aero_s": res.time_aero, "structure_s": res.time_structure,
        "coupling_overhead_s": wall - res.time_aero - res.time_structure,
        "time_per_step_ms": 1e3 * wall / n,
        "sub_iterations_mean": float(subs.mean()), "sub_iterations_max": int(subs.max()),
        "newton_iterations_per_step_mean": float(newton.mean()),
        "aero_per_sub_iteration_ms": 1e3 * res.time_aero / subs.sum(),
        "peak_rss_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "version": flapshell.__version__,
    }
    save("bench_coupled", out)


if __name__ == "__main__":
    main()
