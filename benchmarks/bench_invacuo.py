"""Benchmark: in-vacuo flapping paper case (case 1, 256 elements, 4 cycles x 50 = 200 steps).

Reports wall time (solve, excluding JIT compilation, which a warm-up run of 2 steps absorbs),
Newton iterations per step, time per assembly (AD element tangents + sparse sum) and per
factorization (splu), peak memory, and, in the same process and interleaved, the per-call time
of the element tangent kernel (chain-rule AD Hessian, the one the solvers use) against the
reference ``jax.jacfwd`` of the ``jax.grad`` force; the 1-minute load average is recorded (the
machine is shared). Prints and writes benchmarks/results/bench_invacuo.json.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from flapshell.config import Config
from flapshell.runtime import setup
from flapshell.structure import corotational as cr
from flapshell.structure.dynamics import simulate
from flapshell.structure.flapping import simulate_in_vacuo, wing_model
from flapshell.structure.rotating import flapping_frame


def _tangent_timings(model, n_rep: int = 30) -> dict:
    """Per-call ms (min, median) of the element tangent kernels (256 elements), interleaved."""
    rng = np.random.default_rng(0)
    d = model.to_full(model.to_free(rng.normal(size=(model.n_nodes, 6)) * np.r_[[1e-3] * 3, [1e-1] * 3]))
    de, t, data = jnp.asarray(d)[model.tri_jax], jnp.asarray(model.thickness), model.data
    fns = {
        "chain_rule": jax.jit(
            lambda de: jax.vmap(cr.element_force_tangent_pre)(data.x_el, de, t, data.km1, data.kb1)[1]),
        "jacfwd_of_grad": jax.jit(lambda de: jax.vmap(cr.element_tangent_pre)(data.x_el, de, t, data.km1, data.kb1)),
    }
    ref = np.asarray(fns["jacfwd_of_grad"](de))
    diff = float(np.max(np.abs(np.asarray(fns["chain_rule"](de)) - ref)) / np.max(np.abs(ref)))
    ts = {k: [] for k in fns}
    for _ in range(n_rep):
        for k, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(de))
            ts[k].append(time.perf_counter() - t0)
    out = {f"tangent_{k}_ms_min": 1e3 * min(v) for k, v in ts.items()}
    out.update({f"tangent_{k}_ms_median": 1e3 * float(np.median(v)) for k, v in ts.items()})
    out["tangent_max_rel_diff"] = diff
    return out


def main() -> dict:
    setup()
    cfg = Config()
    model = wing_model(cfg)
    frame = flapping_frame(cfg.kinematics, cfg.wing.root_offset)
    t0 = time.perf_counter()
    simulate(model, 2, cfg.dt, frame=frame)  # JIT warm-up
    warm = time.perf_counter() - t0
    load0 = os.getloadavg()[0]
    res = simulate_in_vacuo(cfg)
    load1 = os.getloadavg()[0]
    n_fac = int(np.sum(res.newton_iterations))
    out = {
        "case": "in-vacuo flapping, case 1, 256 elements, 200 steps",
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "jit_warmup_s": warm,
        "wall_time_s": res.wall_time,
        "newton_iterations_per_step_mean": float(np.mean(res.newton_iterations)),
        "newton_iterations_per_step_max": int(np.max(res.newton_iterations)),
        "assembly_time_per_call_ms": 1e3 * res.assembly_time / max(n_fac, 1),
        "factorization_time_per_call_ms": 1e3 * res.factor_time / max(n_fac, 1),
        "n_factorizations": n_fac,
        "peak_rss_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "peak_tip_w_m": res.peak_tip_w,
        "peak_tip_w_chords": res.peak_tip_w / cfg.wing.chord,
        "von_mises_max_MPa": res.von_mises_max / 1e6,
        "load_average_1min_before_after": [load0, load1],
    }
    out.update(_tangent_timings(model))
    path = Path(__file__).resolve().parent / "results" / "bench_invacuo.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    for k, v in out.items():
        print(f"{k:40s} {v}")
    return out


if __name__ == "__main__":
    main()
