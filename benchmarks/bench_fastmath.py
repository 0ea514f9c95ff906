"""Benchmark: the Biot-Savart kernels with ``biot_savart.FASTMATH`` against all fast-math flags.

``FASTMATH`` leaves out LLVM's ``reassoc``: with it, kernels loaded from Numba's disk cache
gave other round-off than the same kernels compiled in the process
(tests/aero/test_kernel_cache.py). This script measures what leaving it out costs. It compiles
each kernel's Python function a second time with ``fastmath=True`` (not cached), and times
both versions back to back in every repeat, as CPU time of the process, on the shapes of a
paper-size run: 128 points x 3200 segments with the image, and the 128 x 280 influence
matrix. Both versions are checked to agree to round-off. The median of the per-repeat ratios
is reported.

    .venv/bin/python benchmarks/bench_fastmath.py

Results: benchmarks/results/bench_fastmath.json
"""

from __future__ import annotations

import time

import numba as nb
import numpy as np
from _report import machine, save

from flapshell.aero import biot_savart as bs

KERNELS = ("_velocities_kernel", "_normal_influence_kernel", "_velocities_vjp_sets_kernel",
           "_velocity_gradients_kernel", "_velocities_jvp_kernel", "_normal_influence_vjp_kernel")


def _calls(rng):
    p, n = rng.normal(size=(128, 3)), rng.normal(size=(128, 3))
    a, b, g = rng.normal(size=(3200, 3)), rng.normal(size=(3200, 3)), rng.normal(size=3200)
    a2, b2 = rng.normal(size=(280, 3)), rng.normal(size=(280, 3))
    a_bar = rng.normal(size=(128, 280))
    return {
        "velocities": lambda: bs.segment_velocities(p, a, b, g, 1e-3, mirror=True),
        "influence matrix": lambda: bs.segment_normal_influence(p, n, a2, b2, 1e-3, mirror=True),
        "velocities vjp": lambda: bs.segment_velocities_vjp(p, a, b, g, 1e-3, True, n),
        "velocity gradients": lambda: bs.segment_velocity_gradients(p, a, b, g, 1e-3, mirror=True),
        "velocities jvp": lambda: bs.segment_velocities_jvp(p, a, b, g, 1e-3, True, n, a, b, g),
        "influence vjp": lambda: bs.segment_normal_influence_vjp(p, n, a2, b2, 1e-3, True, a_bar),
    }


def _as_tuple(x) -> tuple:
    return x if isinstance(x, tuple) else (x,)


def _use(kernels: dict) -> None:
    """Put ``kernels`` (name -> dispatcher) into the module, where its functions call them."""
    for k, v in kernels.items():
        setattr(bs, k, v)


def main(repeats: int = 15, inner: int = 5) -> None:
    missing = [k for k in KERNELS if not hasattr(bs, k)]
    if missing:
        raise SystemExit(f"biot_savart has no kernel(s) {missing}; update KERNELS")
    all_flags = {k: nb.njit(parallel=True, fastmath=True)(getattr(bs, k).py_func) for k in KERNELS}
    calls = _calls(np.random.default_rng(0))
    mine = {k: getattr(bs, k) for k in KERNELS}
    variants = {"FASTMATH": mine, "fastmath=True": all_flags}
    times = {name: {c: [] for c in calls} for name in variants}
    values = {}
    for name, ks in variants.items():  # compile, and check agreement
        _use(ks)
        values[name] = {c: _as_tuple(f()) for c, f in calls.items()}
    _use(mine)
    for c in calls:
        for x, y in zip(values["FASTMATH"][c], values["fastmath=True"][c], strict=True):
            scale = np.max(np.abs(y))
            if not np.max(np.abs(np.asarray(x) - y)) <= 1e-12 * scale:
                raise SystemExit(f"{c}: the two flag sets disagree beyond round-off")
    for _ in range(repeats):
        for c, f in calls.items():
            for name, ks in variants.items():
                _use(ks)
                t0 = time.process_time()
                for _ in range(inner):
                    f()
                times[name][c].append((time.process_time() - t0) / inner)
    _use(mine)
    out = {"machine": machine(), "threads": nb.get_num_threads(), "repeats": repeats}
    for c in calls:
        ratios = np.array(times["FASTMATH"][c]) / np.array(times["fastmath=True"][c])
        out[f"{c}: FASTMATH ms (CPU, median)"] = round(1e3 * float(np.median(times["FASTMATH"][c])), 3)
        out[f"{c}: fastmath=True ms"] = round(1e3 * float(np.median(times["fastmath=True"][c])), 3)
        out[f"{c}: ratio (median per repeat)"] = round(float(np.median(ratios)), 3)
    save("bench_fastmath", out)


if __name__ == "__main__":
    main()
