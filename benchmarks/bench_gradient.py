"""Benchmark: forward run and adjoint gradients of CT_ave and CP_ave (paper case 1, 256 elements).

Prints and saves (benchmarks/results/bench_gradient.json):
* the forward march and the adjoint sweep for two functions (CT, CP), wall times and ratio;
* GMRES iterations per step and function (relative tolerance 1e-10);
* the direct method (forward mode) for one and for two design directions: the marginal cost
  of a direction, and from it the cost of the direct method for all 256 thickness variables;
* peak memory (RSS) and the load average.
A one-cycle warm-up compiles the kernels and the JAX relations first.

    .venv/bin/python benchmarks/bench_gradient.py [--force-method kutta-joukowski]

The Kutta-Joukowski loads save to bench_gradient_kutta-joukowski.json.
"""

from __future__ import annotations

import argparse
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
from flapshell.sensitivity import adjoint_gradients, direct_derivatives


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--force-method", choices=("pressure", "kutta-joukowski"), default="pressure")
    args = ap.parse_args()
    setup()
    cfg = with_overrides(Config(), aero={**paper_runs_aero(), "force_method": args.force_method})
    warm = simulate_coupled(with_overrides(cfg, time={"n_cycles": 1}))
    adjoint_gradients(warm, ("CT", "CP"))
    direct_derivatives(warm, np.ones((1, 256)) * 1e-5, ("CT", "CP"))
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    run = simulate_coupled(cfg)
    t_fwd = time.perf_counter() - t0
    rss_fwd = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    grads, rep = adjoint_gradients(run, ("CT", "CP"))
    rss_adj = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rng = np.random.default_rng(0)
    D = 1e-4 * rng.standard_normal((2, 256))
    _, rep1 = direct_derivatives(run, D[:1], ("CT", "CP"))
    _, rep2 = direct_derivatives(run, D, ("CT", "CP"))
    per_dir = rep2.wall_time - rep1.wall_time
    direct_256 = rep1.wall_time + 255 * per_dir
    out = {
        "case": "paper case 1, 16 x 8 panels / 256 triangles, 200 steps, gradients of CT_ave and CP_ave",
        "force_method": args.force_method,
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform()},
        "load_average_1min_before_after": [load0, os.getloadavg()[0]],
        "forward_s": t_fwd,
        "adjoint_two_functions_s": rep.wall_time,
        "adjoint_over_forward": rep.wall_time / t_fwd,
        "gmres_iterations_mean": rep.mean_iterations,
        "gmres_iterations_max": rep.max_iterations,
        "gmres_relative_residual_max": rep.max_residual,
        "direct_one_direction_s": rep1.wall_time,
        "direct_two_directions_s": rep2.wall_time,
        "direct_marginal_per_direction_s": per_dir,
        "direct_256_variables_estimate_s": direct_256,
        "direct_256_over_adjoint": direct_256 / rep.wall_time,
        "peak_rss_MiB_after_forward": rss_fwd,
        "peak_rss_MiB_after_adjoint": rss_adj,
        "version": flapshell.__version__,
    }
    save("bench_gradient" if args.force_method == "pressure" else f"bench_gradient_{args.force_method}", out)


if __name__ == "__main__":
    main()
