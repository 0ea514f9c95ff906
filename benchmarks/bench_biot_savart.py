"""Benchmark: compiled Biot-Savart kernels and their derivative kernels (VJP, JVP).

Forward kernels, before/after: the current ``segment_velocities`` / ``segment_normal_influence``
against ``_reference_old_*`` (a copy, kept only here, of the forward kernels before they were
rewritten to vectorize: one point per prange iteration, scalar loop over segments), on the
shapes of a run: velocities 128 points x 3200 segments (with and without the image) and
187 x 6600 (free wake, image), the influence matrix 128 x 280 (with and without the image),
and a tiny 5 x 7 case (call overhead); one thread and all threads. Old and new are timed
back to back in each repeat and checked to agree at round-off.

Then, for 128 points x 3200 segments (float64, core 1e-3, with and without the mirror
image), the forward kernels ``segment_velocities`` / ``segment_normal_influence`` and their
derivative kernels, and prints the ratios derivative / forward. The target for the reverse
mode is <= ~3x the forward kernel. Compilation is excluded (one warm-up call each; kernels
are cached on disk). Forward and derivative are timed back to back in every repeat, so both
see the same load: the machine this was written on has 2 cores shared with other users
(contended, load average above 4), where wall times scatter by 2x. Recorded: wall-time
minima and medians, their ratio, the median of the per-repeat wall ratios, and the ratio of
the median process CPU times (work done, the least sensitive to waiting for a core).

    .venv/bin/python benchmarks/bench_biot_savart.py

Results: benchmarks/results/bench_biot_savart.json
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from pathlib import Path

import numba as nb
import numpy as np

import flapshell
from flapshell.aero.biot_savart import (
    _as_points,
    segment_normal_influence,
    segment_normal_influence_vjp,
    segment_velocities,
    segment_velocities_jvp,
    segment_velocities_vjp,
)
from flapshell.runtime import setup

N_POINTS, N_SEG, CORE = 128, 3200, 1e-3
FOUR_PI = 4.0 * math.pi


# --------------------------------------------------------------------------- old forward kernels
# Copy (only renamed and rewrapped) of the forward kernels of flapshell.aero.biot_savart before the rewrite
# (commit 483cdba), for the before/after timing only.
@nb.njit(inline="always", fastmath=True)
def _reference_old_pair(px, py, pz, ax, ay, az, bx, by, bz, eps2):
    r1x, r1y, r1z = px - ax, py - ay, pz - az
    r2x, r2y, r2z = px - bx, py - by, pz - bz
    r0x, r0y, r0z = bx - ax, by - ay, bz - az
    cx = r1y * r2z - r1z * r2y
    cy = r1z * r2x - r1x * r2z
    cz = r1x * r2y - r1y * r2x
    den = cx * cx + cy * cy + cz * cz + eps2 * (r0x * r0x + r0y * r0y + r0z * r0z)
    if den <= 0.0:
        return 0.0, 0.0, 0.0
    n1 = math.sqrt(r1x * r1x + r1y * r1y + r1z * r1z + eps2)
    n2 = math.sqrt(r2x * r2x + r2y * r2y + r2z * r2z + eps2)
    dot = (r0x * r1x + r0y * r1y + r0z * r1z) / n1 - (r0x * r2x + r0y * r2y + r0z * r2z) / n2
    k = dot / den
    return cx * k, cy * k, cz * k


@nb.njit(parallel=True, fastmath=True)
def _reference_old_velocities_kernel(points, a, b, gamma, eps2, mirror, out):
    n_p = points.shape[0]
    n_s = a.shape[0]
    for i in nb.prange(n_p):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        vx = 0.0
        vy = 0.0
        vz = 0.0
        for s in range(n_s):
            g = gamma[s]
            if g == 0.0:
                continue
            ux, uy, uz = _reference_old_pair(px, py, pz, a[s, 0], a[s, 1], a[s, 2], b[s, 0], b[s, 1], b[s, 2],
                                             eps2)
            vx += g * ux
            vy += g * uy
            vz += g * uz
            if mirror:
                ux, uy, uz = _reference_old_pair(px, py, pz, b[s, 0], -b[s, 1], b[s, 2], a[s, 0], -a[s, 1],
                                                 a[s, 2], eps2)
                vx += g * ux
                vy += g * uy
                vz += g * uz
        out[i, 0] = vx / FOUR_PI
        out[i, 1] = vy / FOUR_PI
        out[i, 2] = vz / FOUR_PI


@nb.njit(parallel=True, fastmath=True)
def _reference_old_normal_influence_kernel(points, normals, a, b, eps2, mirror, out):
    n_p = points.shape[0]
    n_s = a.shape[0]
    for i in nb.prange(n_p):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        for s in range(n_s):
            ux, uy, uz = _reference_old_pair(px, py, pz, a[s, 0], a[s, 1], a[s, 2], b[s, 0], b[s, 1], b[s, 2],
                                             eps2)
            acc = ux * nx + uy * ny + uz * nz
            if mirror:
                ux, uy, uz = _reference_old_pair(px, py, pz, b[s, 0], -b[s, 1], b[s, 2], a[s, 0], -a[s, 1],
                                                 a[s, 2], eps2)
                acc += ux * nx + uy * ny + uz * nz
            out[i, s] = acc / FOUR_PI


def _reference_old_velocities(points, a, b, gamma, core, mirror=False):
    """The old ``segment_velocities`` (the same wrapper: input checks, output allocation)."""
    points = _as_points(points, "points")
    a, b = _as_points(a, "a"), _as_points(b, "b")
    gamma = np.ascontiguousarray(gamma, dtype=np.float64)
    out = np.zeros_like(points)
    if a.shape[0] and points.shape[0]:
        _reference_old_velocities_kernel(points, a, b, gamma, float(core) ** 2, bool(mirror), out)
    return out


def _reference_old_normal_influence(points, normals, a, b, core, mirror=False):
    """The old ``segment_normal_influence`` (the same wrapper)."""
    points, normals = _as_points(points, "points"), _as_points(normals, "normals")
    a, b = _as_points(a, "a"), _as_points(b, "b")
    out = np.zeros((points.shape[0], a.shape[0]))
    if a.shape[0] and points.shape[0]:
        _reference_old_normal_influence_kernel(points, normals, a, b, float(core) ** 2, bool(mirror), out)
    return out


def _problem(n_p: int, n_s: int, seed: int):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n_p, 3))
    a = 3.0 * rng.normal(size=(n_s, 3))
    b = a + 0.1 * rng.normal(size=(n_s, 3))
    g = rng.normal(size=n_s)
    nrm = rng.normal(size=(n_p, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return pts, a, b, g, nrm


# (name, kernel, n_points, n_segments, mirror)
FORWARD_CASES = [
    ("velocities_128x3200_mirror", "velocities", 128, 3200, True),
    ("velocities_128x3200_no_mirror", "velocities", 128, 3200, False),
    ("velocities_187x6600_mirror_free_wake", "velocities", 187, 6600, True),
    ("velocities_5x7_mirror_tiny", "velocities", 5, 7, True),
    ("normal_influence_128x280_mirror", "normal_influence", 128, 280, True),
    ("normal_influence_128x280_no_mirror", "normal_influence", 128, 280, False),
    ("normal_influence_5x7_mirror_tiny", "normal_influence", 5, 7, True),
]


def forward_before_after(repeats: int) -> dict[str, dict]:
    """Old vs new forward kernels, back to back in each repeat, at the current thread count."""
    out = {}
    for i, (name, kernel, n_p, n_s, mirror) in enumerate(FORWARD_CASES):
        pts, a, b, g, nrm = _problem(n_p, n_s, seed=10 + i)
        if kernel == "velocities":
            old = lambda pts=pts, a=a, b=b, g=g, mirror=mirror: _reference_old_velocities(  # noqa: E731
                pts, a, b, g, CORE, mirror)
            new = lambda pts=pts, a=a, b=b, g=g, mirror=mirror: segment_velocities(  # noqa: E731
                pts, a, b, g, CORE, mirror)
        else:
            old = lambda pts=pts, nrm=nrm, a=a, b=b, mirror=mirror: _reference_old_normal_influence(  # noqa: E731
                pts, nrm, a, b, CORE, mirror)
            new = lambda pts=pts, nrm=nrm, a=a, b=b, mirror=mirror: segment_normal_influence(  # noqa: E731
                pts, nrm, a, b, CORE, mirror)
        x_old, x_new = old(), new()
        err = float(np.abs(x_new - x_old).max() / np.abs(x_old).max())
        r = timed_pair(old, new, repeats if n_p * n_s > 1000 else 20 * repeats)
        out[name] = {"old_min_ms": r["forward_min_ms"], "old_median_ms": r["forward_median_ms"],
                     "new_min_ms": r["derivative_min_ms"], "new_median_ms": r["derivative_median_ms"],
                     "speedup_of_min": 1.0 / r["ratio_of_min"], "speedup_median_paired": 1.0 / r["ratio_median_paired"],
                     "speedup_cpu_time": 1.0 / r["ratio_cpu_time"], "max_abs_diff_rel_to_max": err,
                     "repeats": r["repeats"]}
        o = out[name]
        print(f"  {name:38s} old {o['old_min_ms']:8.3f} ms (median {o['old_median_ms']:8.3f}),"
              f" new {o['new_min_ms']:8.3f} ms (median {o['new_median_ms']:8.3f});"
              f" speedup {o['speedup_of_min']:5.2f} (paired median {o['speedup_median_paired']:5.2f},"
              f" cpu time {o['speedup_cpu_time']:5.2f}); diff {err:.1e}")
    return out


def timed_pair(forward, derivative, repeats: int) -> dict[str, float]:
    """Time ``forward`` and ``derivative`` back to back in each repeat (the same load on a
    shared machine), after one warm-up call each (compilation / cache load).
    """
    forward()
    derivative()
    tf, td, cf, cd = [], [], [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        forward()
        c1, t1 = time.process_time(), time.perf_counter()
        derivative()
        c2, t2 = time.process_time(), time.perf_counter()
        tf.append(t1 - t0)
        td.append(t2 - t1)
        cf.append(c1 - c0)
        cd.append(c2 - c1)
    tf, td = np.array(tf), np.array(td)
    return {"forward_min_ms": 1e3 * tf.min(), "forward_median_ms": 1e3 * float(np.median(tf)),
            "derivative_min_ms": 1e3 * td.min(), "derivative_median_ms": 1e3 * float(np.median(td)),
            "ratio_of_min": float(td.min() / tf.min()), "ratio_median_paired": float(np.median(td / tf)),
            "ratio_cpu_time": float(np.median(cd) / np.median(cf)), "repeats": repeats}


def main(repeats: int = 40) -> dict:
    setup()
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(N_POINTS, 3))
    a = 3.0 * rng.normal(size=(N_SEG, 3))
    b = a + 0.1 * rng.normal(size=(N_SEG, 3))
    g = rng.normal(size=N_SEG)
    nrm = rng.normal(size=(N_POINTS, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    v_bar = rng.normal(size=(N_POINTS, 3))
    A_bar = rng.normal(size=(N_POINTS, N_SEG))
    d = [rng.normal(size=x.shape) for x in (pts, a, b, g)]

    n_threads = nb.get_num_threads()
    load_start = os.getloadavg()
    print(f"load average (1, 5, 15 min): {load_start[0]:.2f} {load_start[1]:.2f} {load_start[2]:.2f}"
          f" on {os.cpu_count()} cores")
    forward = {}
    for threads in (1, n_threads):
        nb.set_num_threads(threads)
        print(f"forward kernels, old -> new, threads {threads}")
        forward[f"threads_{threads}"] = forward_before_after(repeats)
    nb.set_num_threads(n_threads)

    cases = {}
    # All threads, then one thread: on a contended machine a parallel region waits for its
    # descheduled thread (wall times bunch at the scheduler's time slice); one thread shows
    # the work ratio.
    for threads in (n_threads, 1):
        nb.set_num_threads(threads)
        for mirror in (False, True):
            t = {
                "velocities_vjp": timed_pair(
                    lambda mirror=mirror: segment_velocities(pts, a, b, g, CORE, mirror),
                    lambda mirror=mirror: segment_velocities_vjp(pts, a, b, g, CORE, mirror, v_bar), repeats),
                "velocities_jvp": timed_pair(
                    lambda mirror=mirror: segment_velocities(pts, a, b, g, CORE, mirror),
                    lambda mirror=mirror: segment_velocities_jvp(pts, a, b, g, CORE, mirror, *d), repeats),
                "normal_influence_vjp": timed_pair(
                    lambda mirror=mirror: segment_normal_influence(pts, nrm, a, b, CORE, mirror),
                    lambda mirror=mirror: segment_normal_influence_vjp(pts, nrm, a, b, CORE, mirror, A_bar),
                    repeats),
            }
            key = f"threads_{threads}_{'mirror' if mirror else 'no_mirror'}"
            cases[key] = t
            print(key)
            for name, r in t.items():
                print(f"  {name:22s} forward min {r['forward_min_ms']:7.2f} ms (median {r['forward_median_ms']:7.2f}),"
                      f" derivative min {r['derivative_min_ms']:7.2f} ms (median {r['derivative_median_ms']:7.2f});"
                      f" ratio {r['ratio_of_min']:4.2f} (paired median {r['ratio_median_paired']:4.2f},"
                      f" cpu time {r['ratio_cpu_time']:4.2f})")
    nb.set_num_threads(n_threads)
    load_end = os.getloadavg()
    print(f"load average at the end: {load_end[0]:.2f} {load_end[1]:.2f} {load_end[2]:.2f}")

    results = {
        "machine": {"cpu_count": os.cpu_count(), "numba_threads": n_threads,
                    "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                    "python": platform.python_version(), "numba": nb.__version__,
                    "note": "2 cores shared with other users (contended); see ratio_cpu_time for the work ratio",
                    "load_average_start": list(load_start), "load_average_end": list(load_end)},
        "version": flapshell.__version__,
        "problem": {"n_points": N_POINTS, "n_segments": N_SEG, "core": CORE, "dtype": "float64"},
        "forward_before_after": forward,
        "cases": cases,
    }
    out = Path(__file__).resolve().parent / "results" / "bench_biot_savart.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"saved {out}")
    return results


if __name__ == "__main__":
    main()
