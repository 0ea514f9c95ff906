"""Benchmark: one design evaluation under the two OpenMP wait policies of the Numba kernels.

flapshell sets ``OMP_WAIT_POLICY=PASSIVE`` (unless it is already set) before Numba loads its
OpenMP threading layer (:mod:`flapshell.aero.biot_savart`). This script measures what that
buys: the same evaluation (paper case 3, 256 elements, 200 steps, the forward run and the
adjoint gradients of CT_ave and CP_ave, as one iteration of a min-power optimization) in a fresh
process per policy, ``ACTIVE`` (libgomp's spin-waiting) and ``PASSIVE``, each after a one-cycle
warm-up that compiles the kernels and the JAX relations. It also checks that both policies give
the same numbers.

Prints and saves benchmarks/results/bench_threads.json.

    .venv/bin/python benchmarks/bench_threads.py
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import numba
from _report import paper_runs_aero, save

POLICIES = ("ACTIVE", "PASSIVE")

_CHILD = r"""
import json, resource, time
import numpy as np
from flapshell.runtime import setup
from flapshell.config import Config, with_overrides
from flapshell.sensitivity import evaluate
setup()
cfg = with_overrides(Config(), aero=AERO, case=3)
evaluate(with_overrides(cfg, time={"n_cycles": 1}), functions=("CT", "CP"))
t0 = time.perf_counter()
ev = evaluate(cfg, functions=("CT", "CP"))
wall = time.perf_counter() - t0
print(json.dumps({"forward_s": ev.forward_time, "adjoint_s": ev.adjoint_time, "evaluation_s": wall,
                  "gmres_iterations_mean": ev.report.mean_iterations,
                  "CT": ev.values["CT"], "CP": ev.values["CP"],
                  "grad_CT_norm": float(np.linalg.norm(ev.gradients["CT"])),
                  "grad_CP_norm": float(np.linalg.norm(ev.gradients["CP"])),
                  "peak_rss_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def run_policy(policy: str) -> dict:
    """One evaluation in a fresh process with ``OMP_WAIT_POLICY=policy``; its JSON record."""
    env = {**os.environ, "OMP_WAIT_POLICY": policy}
    child = _CHILD.replace("AERO", repr(paper_runs_aero()))
    out = subprocess.run([sys.executable, "-c", child], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    load0 = os.getloadavg()[0]
    runs = {p: run_policy(p) for p in POLICIES}
    a, p = runs["ACTIVE"], runs["PASSIVE"]
    out = {
        "case": "paper case 3, 16 x 8 panels / 256 triangles, 200 steps, forward + adjoint of CT_ave and CP_ave",
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "numba_threads": numba.config.NUMBA_NUM_THREADS},
        "load_average_1min_before_after": [load0, os.getloadavg()[0]],
        "runs": runs,
        "speedup_evaluation": a["evaluation_s"] / p["evaluation_s"],
        "speedup_forward": a["forward_s"] / p["forward_s"],
        "speedup_adjoint": a["adjoint_s"] / p["adjoint_s"],
        "relative_difference_CT_CP": max(abs(a[k] - p[k]) / abs(a[k]) for k in ("CT", "CP")),
    }
    save("bench_threads", out)


if __name__ == "__main__":
    main()
