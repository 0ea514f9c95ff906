"""Benchmark: the rigid paper case (16 x 8 panels, 200 steps, free wake of 10 rows).

Prints and saves (benchmarks/results/bench_rigid.json) the wall time, time per step, peak
memory (max resident set size) and a profile split of the step into circulation solve, loads
and wake advance, for both force methods. Compilation is excluded by a short warm-up run
(the Numba kernels are cached on disk after the first run anyway).

    .venv/bin/python benchmarks/bench_rigid.py
"""

from __future__ import annotations

import cProfile
import json
import os
import platform
import pstats
import resource
import time
from pathlib import Path

from _report import paper_runs_aero

import flapshell
from flapshell.config import Config, with_overrides
from flapshell.runs import run_rigid
from flapshell.runtime import setup


def profile_split(cfg: Config) -> dict[str, float]:
    prof = cProfile.Profile()
    prof.enable()
    run_rigid(cfg)
    prof.disable()
    st = pstats.Stats(prof)
    out = {}
    for (file, _, name), (_, _, _, cum, _) in st.stats.items():
        if name in ("solve_circulation", "aero_loads", "advance_wake", "march") and "flapshell" in file:
            out[name] = cum
        if name in ("_velocities_kernel", "_normal_influence_kernel"):
            out[name] = out.get(name, 0.0) + cum
    return out


def main() -> None:
    setup()
    base = with_overrides(Config(), aero=paper_runs_aero())
    run_rigid(with_overrides(base, time={"n_cycles": 1, "steps_per_cycle": 10}))  # warm-up
    results = {"machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                           "processor": platform.processor() or platform.machine(),
                           "python": platform.python_version()},
               "version": flapshell.__version__, "cases": {}}
    for method in ("pressure", "kutta-joukowski"):
        cfg = with_overrides(base, aero={"force_method": method})
        walls, cpus = [], []
        for _ in range(3):
            t0, c0 = time.perf_counter(), time.process_time()
            res = run_rigid(cfg)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
        wall = min(walls)
        split = profile_split(cfg)
        results["cases"][method] = {
            "n_steps": res.summary["n_steps"], "wall_time_s": wall, "wall_times_s": walls,
            "cpu_times_s (all threads)": cpus, "load_average_1min": os.getloadavg()[0],
            "time_per_step_ms": 1e3 * wall / res.summary["n_steps"],
            "profile_cumulative_s (under cProfile)": split,
            "CT_ave": res.summary["CT_ave"], "CP_ave": res.summary["CP_ave"],
        }
        print(f"{method:16s}: {wall:6.2f} s for {res.summary['n_steps']} steps "
              f"({1e3 * wall / res.summary['n_steps']:.1f} ms/step); profile {split}")
    results["peak_rss_MiB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak memory (max RSS): {results['peak_rss_MiB']:.0f} MiB")
    path = Path(__file__).parent / "results" / "bench_rigid.json"
    path.write_text(json.dumps(results, indent=2) + "\n")
    print(f"saved {path}")


if __name__ == "__main__":
    main()
