"""Velocity induced by straight vortex segments (Biot-Savart law) with a smooth core.

A segment from ``a`` to ``b`` with circulation ``gamma`` induces at point ``p``
(Katz & Plotkin, *Low-Speed Aerodynamics*, 2nd ed., Eq. 10.115, with a regularized core)::

    r1 = p - a,  r2 = p - b,  r0 = b - a
    v  = gamma / (4 pi) * (r1 x r2) / (|r1 x r2|^2 + eps^2 |r0|^2)
         * r0 . (r1 / sqrt(|r1|^2 + eps^2) - r2 / sqrt(|r2|^2 + eps^2))

``eps`` is the core radius (m). ``|r1 x r2| / |r0|`` is the distance h of ``p`` from the
segment axis, so the first factor is 1/h^2 -> 1/(h^2 + eps^2): a Rankine-like core in which
the velocity falls linearly to zero on the axis, and the velocity is a smooth function of
every argument (needed for exact derivatives through the free wake). At distances h >> eps
the relative change from the singular law is (eps/h)^2. A point on a segment (or at its end)
gets exactly zero velocity from that segment.

Two implementations, one formula:

* ``*_jax`` functions: plain ``jax.numpy``, vectorized, the reference (and differentiable).
* compiled Numba kernels (``segment_velocities``, ``segment_normal_influence``): loops over
  the segments actually present, parallel over blocks of points (velocities) or points
  (influence matrix), with inner loops that vectorize; these are the hot spot of a run.
  Tests hold them to the JAX reference at round-off.
* compiled derivative kernels (``segment_velocities_vjp``, ``segment_normal_influence_vjp``,
  ``segment_velocities_jvp``): exact reverse/forward-mode products from the closed-form
  partials of one segment (derivation in the comment above ``_pair_vjp``), for the discrete
  adjoint and the direct method. Tests hold them to ``jax.vjp`` / ``jax.jvp`` of the reference.

The mirror wing (reflection Y -> -Y about the X-Z plane) is included by ``mirror=True``: the
image of a segment a -> b with strength gamma is the segment from m(b) to m(a) with the same
strength (a reflection reverses the sense of rotation).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numba as nb
import numpy as np
from numba.core import types as nbt
from numba.extending import intrinsic

from flapshell.runtime import thread_policy

FOUR_PI = 4.0 * math.pi

# The kernels' fast-math flags: all of LLVM's except ``reassoc``. With ``reassoc`` (and
# ``parallel=True``, ``cache=True``) a kernel loaded from Numba's disk cache computes other
# round-off than the same kernel compiled in the process, so an optimization checkpointed by
# one process and resumed by another would not be an exact resume; without it the two agree
# bit for bit (tests/test_runtime.py). The inner loops run over independent points or
# segments, so they vectorize without reassociation; the two VJP kernels store their
# per-point terms and sum them after the loop (_row_sums). The cost against all flags is in
# docs/performance.md, "Fast-math flags and the disk cache".
FASTMATH = {"nnan", "ninf", "nsz", "arcp", "contract", "afn"}


# --------------------------------------------------------------------------- JAX reference
def segment_velocities_jax(points, a, b, gamma, core: float, mirror: bool = False):
    """Velocity (n_points, 3) induced by segments a -> b (n_seg, 3) of strength gamma (n_seg,)."""
    v = _segment_velocity_jax(points, a, b, gamma, core)
    if mirror:
        v = v + _segment_velocity_jax(points, _mirror_jax(b), _mirror_jax(a), gamma, core)
    return v


def segment_normal_influence_jax(points, normals, a, b, core: float, mirror: bool = False):
    """Normal velocity (n_points, n_seg) at ``points`` induced by each unit-strength segment."""
    unit = jnp.ones(a.shape[0])

    def per_segment(a_, b_):
        v = _pair_velocity_jax(points[:, None, :], a_[None], b_[None], unit[None], core)
        return v

    v = per_segment(a, b)
    if mirror:
        v = v + per_segment(_mirror_jax(b), _mirror_jax(a))
    return jnp.einsum("psk,pk->ps", v, normals)


def _mirror_jax(x):
    return x * jnp.array([1.0, -1.0, 1.0])


def _pair_velocity_jax(p, a, b, gamma, core):
    """Broadcasting kernel: p, a, b (..., 3), gamma (...) -> velocity (..., 3)."""
    r1 = p - a
    r2 = p - b
    r0 = b - a
    c = jnp.cross(r1, r2)
    eps2 = core * core
    den = jnp.sum(c * c, axis=-1) + eps2 * jnp.sum(r0 * r0, axis=-1)
    n1 = jnp.sqrt(jnp.sum(r1 * r1, axis=-1) + eps2)
    n2 = jnp.sqrt(jnp.sum(r2 * r2, axis=-1) + eps2)
    dot = jnp.sum(r0 * r1, axis=-1) / n1 - jnp.sum(r0 * r2, axis=-1) / n2
    # den > 0 whenever eps > 0 or p is off the axis; guard the eps = 0, on-axis case.
    safe = jnp.where(den > 0.0, den, 1.0)
    k = jnp.where(den > 0.0, gamma * dot / (FOUR_PI * safe), 0.0)
    return c * k[..., None]


def _segment_velocity_jax(points, a, b, gamma, core):
    v = _pair_velocity_jax(points[:, None, :], a[None], b[None], gamma[None], core)
    return v.sum(axis=1)


# --------------------------------------------------------------------------- Numba kernels
@intrinsic
def _det2(typingctx, a, b, c, d):
    """A b - c d as fma(a, b, -(c d)), emitted without fast-math flags so that the compiler
    can neither fuse nor reorder it otherwise.

    On the axis of a segment (and at its end points) r1 x r2 is pure round-off, amplified by
    k ~ 1/eps^2. Left to fast-math, whether and which product is fused into an FMA depends
    on how the surrounding loop is vectorized, so the forward, JVP and VJP kernels would get
    different round-off there; with this one explicit form they get the same bits. (It costs
    what the compiler's own contraction did: one multiply, one FMA. Where the CPU has no FMA
    instruction, llvm.fma is a slower, still exact, libm call.)
    """
    if not all(t == nbt.float64 for t in (a, b, c, d)):
        return None

    def codegen(context, builder, signature, args):
        a_, b_, c_, d_ = args
        return builder.fma(a_, b_, builder.fneg(builder.fmul(c_, d_)))

    return nbt.float64(nbt.float64, nbt.float64, nbt.float64, nbt.float64), codegen


@intrinsic
def _fma(typingctx, a, b, c):
    """The fused multiply-add a b + c (one rounding), emitted without fast-math flags (as :func:`_det2`)."""
    if not all(t == nbt.float64 for t in (a, b, c)):
        return None

    def codegen(context, builder, signature, args):
        a_, b_, c_ = args
        return builder.fma(a_, b_, c_)

    return nbt.float64(nbt.float64, nbt.float64, nbt.float64), codegen


# The forward kernels are bound by the divide/square-root unit (two square roots and one
# division per point-segment pair), so their inner loops are written to vectorize: no
# early return in the pair (the den = 0 guard is a select), and the loop runs over data
# contiguous in memory. _velocities_kernel holds a block of points transposed (as the VJP
# kernel does) and sweeps it once per segment; _normal_influence_kernel writes one row of
# the matrix per point from the segments transposed (component-major).
@nb.njit(inline="always", fastmath=FASTMATH)
def _pair_geometry(px, py, pz, ax, ay, az, bx, by, bz, eps2):
    """r1 = p - a, r2 = p - b, r0 = b - a, c = r1 x r2 and den = |c|^2 + eps^2 |r0|^2 of one
    point and one segment (the terms every pair kernel starts from).
    """
    r1x, r1y, r1z = px - ax, py - ay, pz - az
    r2x, r2y, r2z = px - bx, py - by, pz - bz
    r0x, r0y, r0z = bx - ax, by - ay, bz - az
    cx = _det2(r1y, r2z, r1z, r2y)
    cy = _det2(r1z, r2x, r1x, r2z)
    cz = _det2(r1x, r2y, r1y, r2x)
    den = cx * cx + cy * cy + cz * cz + eps2 * (r0x * r0x + r0y * r0y + r0z * r0z)
    return r1x, r1y, r1z, r2x, r2y, r2z, r0x, r0y, r0z, cx, cy, cz, den


@nb.njit(inline="always", fastmath=FASTMATH)
def _pair_factors(r1x, r1y, r1z, r2x, r2y, r2z, r0x, r0y, r0z, den, eps2):
    """1/den, 1/n_i, D_i = r0.r_i / n_i and k = (D_1 - D_2) / den (den > 0), shared by the
    derivative kernels; n_i = sqrt(|r_i|^2 + eps^2).
    """
    inv_den = 1.0 / den
    i1 = 1.0 / math.sqrt(r1x * r1x + r1y * r1y + r1z * r1z + eps2)
    i2 = 1.0 / math.sqrt(r2x * r2x + r2y * r2y + r2z * r2z + eps2)
    d1 = (r0x * r1x + r0y * r1y + r0z * r1z) * i1
    d2 = (r0x * r2x + r0y * r2y + r0z * r2z) * i2
    return inv_den, i1, i2, d1, d2, (d1 - d2) * inv_den


@nb.njit(inline="always", fastmath=FASTMATH)
def _pair(px, py, pz, ax, ay, az, bx, by, bz, eps2):
    """Velocity components per unit circulation (times 4 pi) of one segment at one point.

    k = (r0.r1 / n1 - r0.r2 / n2) / den is formed as one division,
    (r0.r1 n2 - r0.r2 n1) / (n1 n2 den); den = 0 (eps = 0, p on the axis) gives 0.
    """
    r1x, r1y, r1z, r2x, r2y, r2z, r0x, r0y, r0z, cx, cy, cz, den = _pair_geometry(
        px, py, pz, ax, ay, az, bx, by, bz, eps2)
    n1 = math.sqrt(r1x * r1x + r1y * r1y + r1z * r1z + eps2)
    n2 = math.sqrt(r2x * r2x + r2y * r2y + r2z * r2z + eps2)
    num = (r0x * r1x + r0y * r1y + r0z * r1z) * n2 - (r0x * r2x + r0y * r2y + r0z * r2z) * n1
    ok = den > 0.0  # den > 0 implies n1, n2 > 0
    k = num / ((n1 * n2 * den) if ok else 1.0)
    k = k if ok else 0.0
    return cx * k, cy * k, cz * k


@nb.njit(inline="always")
def _segment_ends(a, b, s, img):
    """Start and end of segment ``s`` (img = 0), or of its image about the X-Z plane (img = 1),
    which runs from m(b) to m(a), m = diag(1, -1, 1).
    """
    if img == 0:
        return a[s, 0], a[s, 1], a[s, 2], b[s, 0], b[s, 1], b[s, 2]
    return b[s, 0], -b[s, 1], b[s, 2], a[s, 0], -a[s, 1], a[s, 2]


@nb.njit(inline="always")
def _most_skips(skip_ptr):
    """The most points that leave out one segment (the size of a kernel's ``held`` buffer)."""
    most = 0
    for s in range(skip_ptr.shape[0] - 1):
        most = max(most, skip_ptr[s + 1] - skip_ptr[s])
    return most


@nb.njit(inline="always")
def _swap_held(skip_ptr, skip_pts, s, i0, m, v, w, held, keep):
    """For the block's points that leave out segment s: keep (``keep``) their rows 0-2 of
    ``v`` and ``w`` in ``held``, or put back what was kept (their sums without segment s).
    """
    for q in range(skip_ptr[s + 1] - skip_ptr[s]):
        j = skip_pts[skip_ptr[s] + q] - i0
        if 0 <= j < m:
            for k in range(3):
                if keep:
                    held[k, q] = v[k, j]
                    held[3 + k, q] = w[k, j]
                else:
                    v[k, j] = held[k, q]
                    w[k, j] = held[3 + k, q]


@nb.njit(parallel=True, fastmath=FASTMATH, cache=True)
def _velocities_kernel(points, a, b, gamma, eps2, mirror, n_chunks, subset, skip_ptr, skip_pts, out, out_subset):
    # Points are split into n_chunks contiguous blocks, one prange iteration each; a block
    # holds its points and its velocity sums transposed (component-major, contiguous over
    # points) and adds each segment to all of them in a vectorized inner loop. The image is a
    # second pass over the block (start m(b), end m(a)). The segments flagged in ``subset``
    # are also summed into out_subset, in the same pass. The sums are explicit fused
    # multiply-adds (_fma), so that both loops, and a call for the subset alone, give the same
    # bits (left to fast-math, the contraction depends on the loop). The points that leave
    # segment s out (skip_pts[skip_ptr[s]:skip_ptr[s + 1]], _skip_lists) get their sums back
    # after its pass: exactly the sums without it, and no test in the vectorized loop.
    n_p = points.shape[0]
    n_s = a.shape[0]
    n_img = 2 if mirror else 1
    for c in nb.prange(n_chunks):
        i0 = (c * n_p) // n_chunks
        m = ((c + 1) * n_p) // n_chunks - i0
        x = np.empty((3, m))  # points of the block
        v = np.zeros((3, m))  # 4 pi times their velocity
        w = np.zeros((3, m))  # 4 pi times the velocity of the subset
        n_held = 1
        if skip_ptr is not None:  # (None: the branches below are compiled out)
            n_held = max(1, _most_skips(skip_ptr))
        held = np.empty((6, n_held))
        for j in range(m):
            for k in range(3):
                x[k, j] = points[i0 + j, k]
        for s in range(n_s):
            g = gamma[s]
            if g == 0.0:
                continue
            for img in range(n_img):
                ax, ay, az, bx, by, bz = _segment_ends(a, b, s, img)
                if skip_ptr is not None and img == 0:
                    _swap_held(skip_ptr, skip_pts, s, i0, m, v, w, held, True)
                if subset[s]:
                    for j in range(m):
                        ux, uy, uz = _pair(x[0, j], x[1, j], x[2, j], ax, ay, az, bx, by, bz, eps2)
                        v[0, j] = _fma(g, ux, v[0, j])
                        v[1, j] = _fma(g, uy, v[1, j])
                        v[2, j] = _fma(g, uz, v[2, j])
                        w[0, j] = _fma(g, ux, w[0, j])
                        w[1, j] = _fma(g, uy, w[1, j])
                        w[2, j] = _fma(g, uz, w[2, j])
                else:
                    for j in range(m):
                        ux, uy, uz = _pair(x[0, j], x[1, j], x[2, j], ax, ay, az, bx, by, bz, eps2)
                        v[0, j] = _fma(g, ux, v[0, j])
                        v[1, j] = _fma(g, uy, v[1, j])
                        v[2, j] = _fma(g, uz, v[2, j])
                if skip_ptr is not None and img == 0:
                    _swap_held(skip_ptr, skip_pts, s, i0, m, v, w, held, False)
        for j in range(m):
            for k in range(3):
                out[i0 + j, k] = v[k, j] / FOUR_PI
                out_subset[i0 + j, k] = w[k, j] / FOUR_PI


@nb.njit(parallel=True, fastmath=FASTMATH, cache=True)
def _normal_influence_kernel(points, normals, a, b, eps2, mirror, out):
    # seg_t (6, n_seg): a and b transposed, contiguous over segments, so that the inner loop
    # over segments (one row of out per point) vectorizes. The image m(b) -> m(a) is formed
    # from the same loads, as in _velocities_kernel (so the same round-off on its axis).
    n_p = points.shape[0]
    n_s = a.shape[0]
    seg_t = np.empty((6, n_s))
    for s in range(n_s):
        for k in range(3):
            seg_t[k, s] = a[s, k]
            seg_t[3 + k, s] = b[s, k]
    for i in nb.prange(n_p):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        nx, ny, nz = normals[i, 0] / FOUR_PI, normals[i, 1] / FOUR_PI, normals[i, 2] / FOUR_PI
        row = out[i]
        if mirror:
            for s in range(n_s):
                ax, ay, az = seg_t[0, s], seg_t[1, s], seg_t[2, s]
                bx, by, bz = seg_t[3, s], seg_t[4, s], seg_t[5, s]
                ux, uy, uz = _pair(px, py, pz, ax, ay, az, bx, by, bz, eps2)
                wx, wy, wz = _pair(px, py, pz, bx, -by, bz, ax, -ay, az, eps2)
                row[s] = (ux + wx) * nx + (uy + wy) * ny + (uz + wz) * nz
        else:
            for s in range(n_s):
                ux, uy, uz = _pair(px, py, pz, seg_t[0, s], seg_t[1, s], seg_t[2, s],
                                   seg_t[3, s], seg_t[4, s], seg_t[5, s], eps2)
                row[s] = ux * nx + uy * ny + uz * nz


def _as_points(x, name: str) -> np.ndarray:
    """``x`` as a C-contiguous float64 (n, 3) kernel input, or a ValueError naming it. Every
    public kernel call passes here first, so it also sets the OpenMP wait policy
    (:func:`flapshell.runtime.thread_policy`) before the first parallel kernel loads libgomp.
    """
    thread_policy()
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {x.shape}")
    return x


def segment_velocities(points, a, b, gamma, core: float, mirror: bool = False, skip=None) -> np.ndarray:
    """Velocity (n_points, 3) m/s induced at ``points`` by segments a -> b of strength ``gamma``.

    Parameters
    ----------
    points : (n_points, 3) m
    a, b : (n_seg, 3) m, segment start and end points
    gamma : (n_seg,) m^2/s, circulation (right-handed about a -> b)
    core : m, core radius (>= 0)
    mirror : include the image segments about the X-Z plane
    skip : None, or (n_points,) int: point i leaves out segment skip[i] (its image stays), -1
        for none. A point on a segment's axis gets zero velocity from it in exact arithmetic,
        but in floating point its distance from the axis is round-off that the core
        amplifies by 1/eps^2; the Kutta-Joukowski loads, evaluated at the segments' own
        midpoints, skip the segment itself.
    """
    return segment_velocities_and_subset(points, a, b, gamma, None, core, mirror, skip)[0]


def _skip_lists(skip, n_points: int, n_seg: int) -> tuple[np.ndarray, np.ndarray]:
    """``skip`` as the kernels' lists: for each segment s, the points that leave it out are
    ``pts[ptr[s]:ptr[s + 1]]`` (ptr (n_seg+1,), pts int64). None for None: the kernels are
    then compiled without the skipping code, the same loops as without the option.
    """
    if skip is None:
        return None, None
    skip = _as_shape(skip, (n_points,), "skip", np.int64)
    if np.any((skip < -1) | (skip >= n_seg)):
        raise ValueError(f"skip must hold segment indices in [0, {n_seg}) or -1")
    pts = np.flatnonzero(skip >= 0)
    pts = pts[np.argsort(skip[pts], kind="stable")]
    ptr = np.concatenate([[0], np.cumsum(np.bincount(skip[pts], minlength=n_seg))]).astype(np.int64)
    return ptr, pts.astype(np.int64)


def segment_velocities_and_subset(points, a, b, gamma, subset, core: float,
                                  mirror: bool = False, skip=None) -> tuple[np.ndarray, np.ndarray]:
    """Velocities (n_points, 3) m/s induced at ``points`` by all segments and by a subset of
    them, in one pass over the point-segment pairs.

    The first is :func:`segment_velocities` (bit for bit); the second sums the segments with
    ``subset[s]`` true (a boolean (n_seg,) mask, or None for none) in the same order, so it
    equals :func:`segment_velocities` of those segments bit for bit. The pressure method
    needs both at the collocation points: the whole wake and its streamwise segments.
    ``skip`` as in :func:`segment_velocities`.
    """
    points = _as_points(points, "points")
    a, b = _as_points(a, "a"), _as_points(b, "b")
    gamma = np.ascontiguousarray(gamma, dtype=np.float64)
    n_s = a.shape[0]
    flags = np.zeros(n_s, dtype=np.bool_) if subset is None else _as_shape(subset, (n_s,), "subset", np.bool_)
    out = np.zeros_like(points)
    out_subset = np.zeros_like(points)
    if n_s and points.shape[0]:
        # one block of points per thread; one block for tiny sums (not worth the thread count query)
        n_chunks = _n_chunks(points.shape[0]) if points.shape[0] * n_s >= 4096 else 1
        _velocities_kernel(points, a, b, gamma, float(core) ** 2, bool(mirror), n_chunks, flags,
                           *_skip_lists(skip, points.shape[0], n_s), out, out_subset)
    return out, out_subset


def segment_normal_influence(points, normals, a, b, core: float, mirror: bool = False) -> np.ndarray:
    """Normal velocity (n_points, n_seg) at ``points`` along ``normals`` per unit segment strength."""
    points, normals = _as_points(points, "points"), _as_points(normals, "normals")
    a, b = _as_points(a, "a"), _as_points(b, "b")
    out = np.empty((points.shape[0], a.shape[0]))  # every entry is written
    if a.shape[0] and points.shape[0]:
        _normal_influence_kernel(points, normals, a, b, float(core) ** 2, bool(mirror), out)
    return out


# --------------------------------------------------------------------------- derivative kernels
# Closed-form partials of one segment (the derivation shared by the jvp and vjp kernels below).
#
# Per unit circulation and times 4 pi, the velocity of one segment is u = c k with
#
#     c = r1 x r2,   den = |c|^2 + eps^2 |r0|^2,   n_i = sqrt(|r_i|^2 + eps^2),
#     D = r0.r1 / n1 - r0.r2 / n2,   k = D / den,
#
# r1 = p - a, r2 = p - b, r0 = b - a. Forward mode (dr1 = dp - da, dr2 = dp - db, dr0 = db - da):
#
#     dc   = dr1 x r2 + r1 x dr2
#     dden = 2 c.dc + 2 eps^2 r0.dr0
#     dD   = (dr0.r1 + r0.dr1) / n1 - (r0.r1)(r1.dr1) / n1^3
#          - (dr0.r2 + r0.dr2) / n2 + (r0.r2)(r2.dr2) / n2^3
#     du   = k dc + c (dD - k dden) / den
#
# Reverse mode, cotangent w on u: with s = w.c, q = s / den, t = -2 q k and e = k w + t c,
#
#     dL/dr1 = r2 x e + q (r0 / n1 - (r0.r1) r1 / n1^3)
#     dL/dr2 = e x r1 - q (r0 / n2 - (r0.r2) r2 / n2^3)
#     dL/dr0 = q (r1 / n1 - r2 / n2) + t eps^2 r0
#
# and dL/dp = dL/dr1 + dL/dr2, dL/da = -dL/dr1 - dL/dr0, dL/db = -dL/dr2 + dL/dr0. The
# velocity is linear in gamma, so its partial is u itself. Where den = 0 (eps = 0 and p on the
# axis) the forward kernel returns 0, and so do these partials (as the JAX reference's
# guarded branch does). The image segment runs from m(b) to m(a), m = diag(1, -1, 1): its
# partial with respect to its start point is chained to b (times m), its end point to a.


@nb.njit(inline="always", fastmath=FASTMATH)
def _pair_vjp(px, py, pz, ax, ay, az, bx, by, bz, wx, wy, wz, eps2):
    """U = (4 pi) velocity per unit circulation, and w^T du/d(p, a, b): 12 scalars."""
    r1x, r1y, r1z, r2x, r2y, r2z, r0x, r0y, r0z, cx, cy, cz, den = _pair_geometry(
        px, py, pz, ax, ay, az, bx, by, bz, eps2)
    if den <= 0.0:
        return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    inv_den, i1, i2, d1, d2, k = _pair_factors(r1x, r1y, r1z, r2x, r2y, r2z, r0x, r0y, r0z,
                                               den, eps2)
    q = (wx * cx + wy * cy + wz * cz) * inv_den
    t = -2.0 * q * k
    ex, ey, ez = k * wx + t * cx, k * wy + t * cy, k * wz + t * cz
    # q (r0 - (r0.r_i / n_i) r_i / n_i) / n_i, i = 1, 2
    f1 = q * i1
    f2 = q * i2
    h1 = d1 * i1
    h2 = d2 * i2
    g1x = r2y * ez - r2z * ey + f1 * (r0x - h1 * r1x)
    g1y = r2z * ex - r2x * ez + f1 * (r0y - h1 * r1y)
    g1z = r2x * ey - r2y * ex + f1 * (r0z - h1 * r1z)
    g2x = ey * r1z - ez * r1y - f2 * (r0x - h2 * r2x)
    g2y = ez * r1x - ex * r1z - f2 * (r0y - h2 * r2y)
    g2z = ex * r1y - ey * r1x - f2 * (r0z - h2 * r2z)
    te = t * eps2
    g0x = f1 * r1x - f2 * r2x + te * r0x
    g0y = f1 * r1y - f2 * r2y + te * r0y
    g0z = f1 * r1z - f2 * r2z + te * r0z
    return (cx * k, cy * k, cz * k,
            g1x + g2x, g1y + g2y, g1z + g2z,
            -g1x - g0x, -g1y - g0y, -g1z - g0z,
            g0x - g2x, g0y - g2y, g0z - g2z)


@nb.njit(inline="always", fastmath=FASTMATH)
def _pair_jvp(px, py, pz, ax, ay, az, bx, by, bz, dpx, dpy, dpz, dax, day, daz, dbx, dby, dbz, eps2):
    """U = (4 pi) velocity per unit circulation and its tangent du along (dp, da, db): 6 scalars."""
    r1x, r1y, r1z, r2x, r2y, r2z, r0x, r0y, r0z, cx, cy, cz, den = _pair_geometry(
        px, py, pz, ax, ay, az, bx, by, bz, eps2)
    if den <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    s1x, s1y, s1z = dpx - dax, dpy - day, dpz - daz
    s2x, s2y, s2z = dpx - dbx, dpy - dby, dpz - dbz
    s0x, s0y, s0z = dbx - dax, dby - day, dbz - daz
    inv_den, i1, i2, d1, d2, k = _pair_factors(r1x, r1y, r1z, r2x, r2y, r2z, r0x, r0y, r0z,
                                               den, eps2)
    dcx = s1y * r2z - s1z * r2y + r1y * s2z - r1z * s2y
    dcy = s1z * r2x - s1x * r2z + r1z * s2x - r1x * s2z
    dcz = s1x * r2y - s1y * r2x + r1x * s2y - r1y * s2x
    dden = 2.0 * (cx * dcx + cy * dcy + cz * dcz) + 2.0 * eps2 * (r0x * s0x + r0y * s0y + r0z * s0z)
    dd1 = ((s0x * r1x + s0y * r1y + s0z * r1z) + (r0x * s1x + r0y * s1y + r0z * s1z)
           - d1 * i1 * (r1x * s1x + r1y * s1y + r1z * s1z)) * i1
    dd2 = ((s0x * r2x + s0y * r2y + s0z * r2z) + (r0x * s2x + r0y * s2y + r0z * s2z)
           - d2 * i2 * (r2x * s2x + r2y * s2y + r2z * s2z)) * i2
    dk = (dd1 - dd2 - k * dden) * inv_den
    return (cx * k, cy * k, cz * k,
            k * dcx + cx * dk, k * dcy + cy * dk, k * dcz + cz * dk)


@nb.njit(parallel=True, fastmath=FASTMATH, cache=True)
def _velocities_jvp_kernel(points, a, b, gamma, points_dot, a_dot, b_dot, gamma_dot, eps2, mirror,
                           n_chunks, skip_ptr, skip_pts, out, out_dot):
    # The block structure of _velocities_kernel: a block of points and their tangents held
    # transposed, each segment (and then its image, whose tangents are chained through
    # m = diag(1, -1, 1) like its end points) added to all of them in a vectorized loop
    # (explicit fused multiply-adds). Skipped pairs as in _velocities_kernel.
    n_p = points.shape[0]
    n_s = a.shape[0]
    n_img = 2 if mirror else 1
    for c in nb.prange(n_chunks):
        i0 = (c * n_p) // n_chunks
        m = ((c + 1) * n_p) // n_chunks - i0
        x = np.empty((6, m))  # points and their tangents
        acc = np.zeros((6, m))  # 4 pi times the velocity (rows 0-2) and its tangent (3-5)
        n_held = 1
        if skip_ptr is not None:  # (None: the branches below are compiled out)
            n_held = max(1, _most_skips(skip_ptr))
        held = np.empty((6, n_held))
        tangent = acc[3:]
        for j in range(m):
            for k in range(3):
                x[k, j] = points[i0 + j, k]
                x[3 + k, j] = points_dot[i0 + j, k]
        for s in range(n_s):
            g = gamma[s]
            gd = gamma_dot[s]
            for img in range(n_img):
                ax, ay, az, bx, by, bz = _segment_ends(a, b, s, img)
                dax, day, daz, dbx, dby, dbz = _segment_ends(a_dot, b_dot, s, img)
                if skip_ptr is not None and img == 0:
                    _swap_held(skip_ptr, skip_pts, s, i0, m, acc, tangent, held, True)
                for j in range(m):
                    ux, uy, uz, wx, wy, wz = _pair_jvp(x[0, j], x[1, j], x[2, j], ax, ay, az, bx, by, bz,
                                                       x[3, j], x[4, j], x[5, j], dax, day, daz, dbx, dby, dbz,
                                                       eps2)
                    acc[0, j] = _fma(g, ux, acc[0, j])
                    acc[1, j] = _fma(g, uy, acc[1, j])
                    acc[2, j] = _fma(g, uz, acc[2, j])
                    acc[3, j] = _fma(gd, ux, _fma(g, wx, acc[3, j]))
                    acc[4, j] = _fma(gd, uy, _fma(g, wy, acc[4, j]))
                    acc[5, j] = _fma(gd, uz, _fma(g, wz, acc[5, j]))
                if skip_ptr is not None and img == 0:
                    _swap_held(skip_ptr, skip_pts, s, i0, m, acc, tangent, held, False)
        for j in range(m):
            for k in range(3):
                out[i0 + j, k] = acc[k, j] / FOUR_PI
                out_dot[i0 + j, k] = acc[3 + k, j] / FOUR_PI


@nb.njit(inline="always")
def _store_ends(acc, j, gax, gay, gaz, gbx, gby, gbz):
    """Column ``j`` of rows 0-5 of ``acc``: one point's terms of a segment's end-point
    cotangents, summed over the points by :func:`_row_sums`.
    """
    acc[0, j] = gax
    acc[1, j] = gay
    acc[2, j] = gaz
    acc[3, j] = gbx
    acc[4, j] = gby
    acc[5, j] = gbz


@nb.njit(inline="always", fastmath=FASTMATH)
def _row_sums(acc, m, s6):
    """Sums over the first ``m`` columns of rows 0-5 of ``acc``, and ``s6`` plus the sum of row
    6: a segment's end-point cotangents (and the circulation's) from the per-point terms that
    the VJP kernels store in their vectorized loop (summing inside it would need ``reassoc``,
    which FASTMATH leaves out). Seven independent chains of additions in one loop, each summed
    in the order of the points.
    """
    s0 = s1 = s2 = s3 = s4 = s5 = 0.0
    for j in range(m):
        s0 += acc[0, j]
        s1 += acc[1, j]
        s2 += acc[2, j]
        s3 += acc[3, j]
        s4 += acc[4, j]
        s5 += acc[5, j]
        s6 += acc[6, j]
    return s0, s1, s2, s3, s4, s5, s6


@nb.njit(parallel=True, fastmath=FASTMATH, cache=True)
def _velocities_vjp_sets_kernel(points, a, b, gamma, eps2, mirror, v_bar, member, n_chunks, skip_ptr, skip_pts,
                                points_bar, seg_bar):
    # Points are split into n_chunks contiguous blocks, one prange iteration each: a block owns
    # its rows of points_bar and its own slice seg_bar[chunk] (n_seg, 7: a_bar, b_bar,
    # gamma_bar) of the segment cotangents, which the caller sums over blocks. No shared writes.
    # Within a block the points, their cotangents and their partials are held transposed
    # (component-major, contiguous over points) so that the inner loop over points vectorizes;
    # the image is a second pass (not a branch in that loop), so mirror=False does half the work.
    # k velocity fields over subsets ("sets") of one segment list:
    # v_k(p) = sum_{s in set k} gamma_s u(p, a_s, b_s), cotangents v_bar[k]. The pair (p, s) gets
    # the cotangent w = sum_k member[k, s] v_bar[k, p]: one pass over the union of the sets.
    # A point that leaves out segment s (not its image) has w = 0 in the segment's first pass.
    n_p = points.shape[0]
    n_s = a.shape[0]
    n_k = v_bar.shape[0]
    n_img = 2 if mirror else 1
    for c in nb.prange(n_chunks):
        i0 = (c * n_p) // n_chunks
        m = ((c + 1) * n_p) // n_chunks - i0
        x = np.empty((3, m))
        vb = np.empty((3 * n_k, m))
        w = np.empty((3, m))
        q = np.zeros((3, m))
        acc = np.empty((7, m))  # per-point terms of the segment's sums (see below)
        n_held = 1
        if skip_ptr is not None:  # (None: the branches below are compiled out)
            n_held = max(1, _most_skips(skip_ptr))
        held = np.empty((6, n_held))
        zeros = np.zeros_like(held)
        nothing = np.zeros((3, m))
        for j in range(m):
            for k in range(3):
                x[k, j] = points[i0 + j, k]
            for kk in range(n_k):
                for k in range(3):
                    vb[3 * kk + k, j] = v_bar[kk, i0 + j, k]
        for s in range(n_s):
            for j in range(m):
                w[0, j] = 0.0
                w[1, j] = 0.0
                w[2, j] = 0.0
            for kk in range(n_k):
                mk = member[kk, s]
                if mk != 0.0:
                    for j in range(m):
                        w[0, j] += mk * vb[3 * kk, j]
                        w[1, j] += mk * vb[3 * kk + 1, j]
                        w[2, j] += mk * vb[3 * kk + 2, j]
            g = gamma[s] / FOUR_PI
            sg = 0.0
            for img in range(n_img):
                sy = 1.0 - 2.0 * img
                ax, ay, az, bx, by, bz = _segment_ends(a, b, s, img)
                if skip_ptr is not None:
                    if img == 0:  # the skipping points' w set aside (0 in this pass)
                        _swap_held(skip_ptr, skip_pts, s, i0, m, w, nothing, held, True)
                        _swap_held(skip_ptr, skip_pts, s, i0, m, w, nothing, zeros, False)
                    else:
                        _swap_held(skip_ptr, skip_pts, s, i0, m, w, nothing, held, False)
                # The loop over points stores each point's terms, summed after it (_row_sums):
                # sums inside it would need ``reassoc`` to vectorize.
                for j in range(m):
                    wx, wy, wz = w[0, j], w[1, j], w[2, j]
                    (ux, uy, uz, gpx, gpy, gpz, gax, gay, gaz,
                     gbx, gby, gbz) = _pair_vjp(x[0, j], x[1, j], x[2, j], ax, ay, az, bx, by, bz,
                                                wx, wy, wz, eps2)
                    _store_ends(acc, j, gax, gay, gaz, gbx, gby, gbz)
                    acc[6, j] = wx * ux + wy * uy + wz * uz
                    q[0, j] += g * gpx
                    q[1, j] += g * gpy
                    q[2, j] += g * gpz
                sax, say, saz, sbx, sby, sbz, sg = _row_sums(acc, m, sg)
                o = 3 * img
                seg_bar[c, s, o] += g * sax
                seg_bar[c, s, o + 1] += g * sy * say
                seg_bar[c, s, o + 2] += g * saz
                seg_bar[c, s, 3 - o] += g * sbx
                seg_bar[c, s, 4 - o] += g * sy * sby
                seg_bar[c, s, 5 - o] += g * sbz
            seg_bar[c, s, 6] = sg / FOUR_PI
        for j in range(m):
            for k in range(3):
                points_bar[i0 + j, k] = q[k, j]


@nb.njit(parallel=True, fastmath=FASTMATH, cache=True)
def _normal_influence_vjp_kernel(points, normals, a, b, eps2, mirror, A_bar_t, n_chunks,
                                 points_bar, normals_bar, seg_bar):
    # Same block structure as _velocities_vjp_sets_kernel; seg_bar[chunk] is (n_seg, 6: a_bar, b_bar)
    # and A_bar_t is the cotangent transposed, (n_seg, n_points), contiguous over points.
    n_p = points.shape[0]
    n_s = a.shape[0]
    n_img = 2 if mirror else 1
    for c in nb.prange(n_chunks):
        i0 = (c * n_p) // n_chunks
        m = ((c + 1) * n_p) // n_chunks - i0
        x = np.empty((6, m))  # p, n/(4 pi) of the block
        q = np.zeros((6, m))  # p_bar, normals_bar of the block
        acc = np.zeros((7, m))  # per-point terms of the segment's sums (_row_sums; row 6 unused)
        for j in range(m):
            for k in range(3):
                x[k, j] = points[i0 + j, k]
                x[3 + k, j] = normals[i0 + j, k] / FOUR_PI
        for s in range(n_s):
            for img in range(n_img):
                sy = 1.0 - 2.0 * img
                ax, ay, az, bx, by, bz = _segment_ends(a, b, s, img)
                for j in range(m):
                    wbar = A_bar_t[s, i0 + j]
                    wx, wy, wz = wbar * x[3, j], wbar * x[4, j], wbar * x[5, j]
                    (ux, uy, uz, gpx, gpy, gpz, gax, gay, gaz,
                     gbx, gby, gbz) = _pair_vjp(x[0, j], x[1, j], x[2, j], ax, ay, az, bx, by, bz,
                                                wx, wy, wz, eps2)
                    _store_ends(acc, j, gax, gay, gaz, gbx, gby, gbz)
                    q[0, j] += gpx
                    q[1, j] += gpy
                    q[2, j] += gpz
                    q[3, j] += wbar * ux
                    q[4, j] += wbar * uy
                    q[5, j] += wbar * uz
                sax, say, saz, sbx, sby, sbz, _ = _row_sums(acc, m, 0.0)
                o = 3 * img
                seg_bar[c, s, o] += sax
                seg_bar[c, s, o + 1] += sy * say
                seg_bar[c, s, o + 2] += saz
                seg_bar[c, s, 3 - o] += sbx
                seg_bar[c, s, 4 - o] += sy * sby
                seg_bar[c, s, 5 - o] += sbz
        for j in range(m):
            for k in range(3):
                points_bar[i0 + j, k] = q[k, j]
                normals_bar[i0 + j, k] = q[3 + k, j] / FOUR_PI


@nb.njit(inline="always", fastmath=FASTMATH)
def _pair_grad(px, py, pz, ax, ay, az, bx, by, bz, eps2):
    """U = (4 pi) velocity per unit circulation and its gradient du_j/dp_k (row-major, 9
    values): 12 scalars.

    The tangent of :func:`_pair_jvp` along dp = e_k (segment fixed): s1 = s2 = e_k, s0 = 0,
    so dc = r0 x e_k, dden = 2 c.dc, dD_i = (r0_k - (D_i / n_i) r_i,k) / n_i; the shared
    terms (c, den, n_i, D_i, k) are formed once for the three directions.
    """
    r1x, r1y, r1z, r2x, r2y, r2z, r0x, r0y, r0z, cx, cy, cz, den = _pair_geometry(
        px, py, pz, ax, ay, az, bx, by, bz, eps2)
    if den <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    inv_den, i1, i2, d1, d2, k = _pair_factors(r1x, r1y, r1z, r2x, r2y, r2z, r0x, r0y, r0z,
                                               den, eps2)
    h1 = d1 * i1
    h2 = d2 * i2
    # direction x: dc = (0, r0z, -r0y)
    dkx = ((r0x - h1 * r1x) * i1 - (r0x - h2 * r2x) * i2
           - k * 2.0 * (cy * r0z - cz * r0y)) * inv_den
    # direction y: dc = (-r0z, 0, r0x)
    dky = ((r0y - h1 * r1y) * i1 - (r0y - h2 * r2y) * i2
           - k * 2.0 * (cz * r0x - cx * r0z)) * inv_den
    # direction z: dc = (r0y, -r0x, 0)
    dkz = ((r0z - h1 * r1z) * i1 - (r0z - h2 * r2z) * i2
           - k * 2.0 * (cx * r0y - cy * r0x)) * inv_den
    return (cx * k, cy * k, cz * k,
            cx * dkx, -k * r0z + cx * dky, k * r0y + cx * dkz,
            k * r0z + cy * dkx, cy * dky, -k * r0x + cy * dkz,
            -k * r0y + cz * dkx, k * r0x + cz * dky, cz * dkz)


@nb.njit(parallel=True, fastmath=FASTMATH, cache=True)
def _velocity_gradients_kernel(points, a, b, gamma, eps2, mirror, n_chunks, out, grad):
    # The block structure of _velocities_kernel: a block of points held transposed, each
    # segment added to all of them in a vectorized loop (12 sums per point: the velocity and
    # its 3 x 3 gradient, explicit fused multiply-adds), the image a second pass.
    n_p = points.shape[0]
    n_s = a.shape[0]
    n_img = 2 if mirror else 1
    for c in nb.prange(n_chunks):
        i0 = (c * n_p) // n_chunks
        m = ((c + 1) * n_p) // n_chunks - i0
        x = np.empty((3, m))
        acc = np.zeros((12, m))  # 4 pi times the velocity (rows 0-2) and the gradient (3-11)
        for j in range(m):
            for k in range(3):
                x[k, j] = points[i0 + j, k]
        for s in range(n_s):
            g = gamma[s]
            if g == 0.0:
                continue
            for img in range(n_img):
                ax, ay, az, bx, by, bz = _segment_ends(a, b, s, img)
                for j in range(m):
                    t = _pair_grad(x[0, j], x[1, j], x[2, j], ax, ay, az, bx, by, bz, eps2)
                    for r in range(12):
                        acc[r, j] = _fma(g, t[r], acc[r, j])
        for j in range(m):
            for k in range(3):
                out[i0 + j, k] = acc[k, j] / FOUR_PI
            for k in range(9):
                grad[i0 + j, k // 3, k % 3] = acc[3 + k, j] / FOUR_PI


def segment_velocity_gradients(points, a, b, gamma, core: float,
                               mirror: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Velocity (n_points, 3) of :func:`segment_velocities` and its gradient with respect to
    the points, ``grad[i, j, k] = dv_j / dp_k`` (n_points, 3, 3), segments fixed.

    Equal to three :func:`segment_velocities_jvp` calls along the unit directions (the
    tests check it to round-off), in one pass that forms the terms shared by the three
    directions once.
    """
    points = _as_points(points, "points")
    a, b = _as_points(a, "a"), _as_points(b, "b")
    n_p, n_s = points.shape[0], a.shape[0]
    gamma = _as_shape(gamma, (n_s,), "gamma")
    out = np.zeros_like(points)
    grad = np.zeros((n_p, 3, 3))
    if n_s and n_p:
        _velocity_gradients_kernel(points, a, b, gamma, float(core) ** 2, bool(mirror), _n_chunks(n_p), out, grad)
    return out, grad


def _n_chunks(n_points: int) -> int:
    """Blocks of points of a kernel whose outputs are per point: one per thread (the result
    does not depend on how the points are blocked).
    """
    return max(1, min(n_points, nb.get_num_threads()))


#: Points per block of the VJP kernels, at least (:func:`_reduction_chunks`).
REDUCTION_BLOCK = 64
#: Blocks of the VJP kernels, at most.
REDUCTION_MAX_BLOCKS = 16


def _reduction_chunks(n_points: int) -> int:
    """Blocks of points of a VJP kernel, whose segment cotangents are summed over the blocks:
    a number fixed by the problem size alone (n_points // REDUCTION_BLOCK, 1 to
    REDUCTION_MAX_BLOCKS), not by the thread count, so that the sums, and the gradients, are
    the same bits in every process: one pinned to one core (a worker of flapshell.parallel),
    one on a 2-core laptop, one on a 64-core node. The paper mesh's 128 collocation points are
    2 blocks.
    """
    return max(1, min(REDUCTION_MAX_BLOCKS, n_points // REDUCTION_BLOCK))


def _as_shape(x, shape: tuple[int, ...], name: str, dtype=np.float64) -> np.ndarray:
    x = np.ascontiguousarray(x, dtype=dtype)
    if x.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {x.shape}")
    return x


def segment_velocities_jvp(points, a, b, gamma, core: float, mirror: bool,
                           points_dot, a_dot, b_dot, gamma_dot, skip=None) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and its directional derivative (forward mode) of :func:`segment_velocities`.

    Exact Jacobian-vector product ``v_dot = dv/dp points_dot + dv/da a_dot + dv/db b_dot
    + dv/dgamma gamma_dot`` from the closed-form partials of one segment (module comment
    above ``_pair_vjp``: ``du = k dc + c (dD - k dden) / den``), the mirror image chained
    through m = diag(1, -1, 1). Used by the direct sensitivity method and to check the VJP.

    Parameters
    ----------
    points : (n_points, 3) m
    a, b : (n_seg, 3) m, segment start and end points
    gamma : (n_seg,) m^2/s
    core : m, core radius (>= 0)
    mirror : include the image segments about the X-Z plane
    points_dot : (n_points, 3), a_dot, b_dot : (n_seg, 3), gamma_dot : (n_seg,) tangents
    skip : as in :func:`segment_velocities`

    Returns
    -------
    v : (n_points, 3) m/s, equal to :func:`segment_velocities`
    v_dot : (n_points, 3), the tangent of v
    """
    points = _as_points(points, "points")
    a, b = _as_points(a, "a"), _as_points(b, "b")
    n_p, n_s = points.shape[0], a.shape[0]
    gamma = _as_shape(gamma, (n_s,), "gamma")
    points_dot = _as_shape(points_dot, (n_p, 3), "points_dot")
    a_dot, b_dot = _as_shape(a_dot, (n_s, 3), "a_dot"), _as_shape(b_dot, (n_s, 3), "b_dot")
    gamma_dot = _as_shape(gamma_dot, (n_s,), "gamma_dot")
    out = np.zeros_like(points)
    out_dot = np.zeros_like(points)
    if n_s and n_p:
        _velocities_jvp_kernel(points, a, b, gamma, points_dot, a_dot, b_dot, gamma_dot,
                               float(core) ** 2, bool(mirror), _n_chunks(n_p), *_skip_lists(skip, n_p, n_s), out,
                               out_dot)
    return out, out_dot


def segment_velocities_vjp(points, a, b, gamma, core: float, mirror: bool,
                           v_bar, skip=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Transpose-Jacobian product (reverse mode) of :func:`segment_velocities`.

    With ``v_i = sum_s gamma_s / (4 pi) u(p_i, a_s, b_s)`` (plus the image u(p_i, m b_s,
    m a_s) if ``mirror``) and the cotangent ``v_bar``, returns ``sum_i v_bar_i . dv_i/dx``
    for x = points, a, b, gamma. Per (point, segment) pair, with cotangent w on u,
    s = w.c, q = s/den, t = -2 q k, e = k w + t c (notation of the module comment above
    ``_pair_vjp``)::

        dL/dr1 = r2 x e + q (r0/n1 - (r0.r1) r1/n1^3)
        dL/dr2 = e x r1 - q (r0/n2 - (r0.r2) r2/n2^3)
        dL/dr0 = q (r1/n1 - r2/n2) + t eps^2 r0
        p_bar += dL/dr1 + dL/dr2,  a_bar += -dL/dr1 - dL/dr0,  b_bar += dL/dr0 - dL/dr2
        gamma_bar_s += v_bar_i . u / (4 pi)

    The image's start-point partial is added to b_bar and its end-point partial to a_bar,
    each times m = diag(1, -1, 1). Parallel over blocks of points; each block writes its own
    segment buffer (summed afterwards), so there are no races.

    Parameters
    ----------
    points : (n_points, 3) m
    a, b : (n_seg, 3) m, segment start and end points
    gamma : (n_seg,) m^2/s
    core : m, core radius (>= 0)
    mirror : include the image segments about the X-Z plane
    v_bar : (n_points, 3) cotangent of the velocity
    skip : as in :func:`segment_velocities`

    Returns
    -------
    points_bar : (n_points, 3)
    a_bar, b_bar : (n_seg, 3)
    gamma_bar : (n_seg,)
    """
    points = _as_points(points, "points")
    a, b = _as_points(a, "a"), _as_points(b, "b")
    n_p, n_s = points.shape[0], a.shape[0]
    gamma = _as_shape(gamma, (n_s,), "gamma")
    v_bar = _as_shape(v_bar, (n_p, 3), "v_bar")
    return segment_velocities_vjp_sets(points, a, b, gamma, core, mirror, v_bar[None], np.ones((1, n_s)), skip)


def segment_velocities_vjp_sets(points, a, b, gamma, core: float, mirror: bool, v_bar, member, skip=None
                                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Reverse-mode product of k velocity fields induced by subsets of one segment list.

    ``v_k(p) = sum_{s in set k} gamma_s u(p, a_s, b_s)`` with ``member[k, s]`` the (0/1, or
    any) weight of segment s in set k, cotangents ``v_bar[k]``: the sum over k of
    :func:`segment_velocities_vjp` of each set, in one pass over the segments (the pair
    cotangent is ``sum_k member[k, s] v_bar[k, p]``). Shapes: points (n_points, 3), a, b
    (n_seg, 3), gamma (n_seg,), v_bar (k, n_points, 3), member (k, n_seg); ``skip`` as in
    :func:`segment_velocities` (for every set). Returns as :func:`segment_velocities_vjp`.
    """
    return SetsVJP(points, a, b, gamma, core, mirror, member, skip)(v_bar)


class SetsVJP:
    """:func:`segment_velocities_vjp_sets` of fixed points, segments, sets and skips, its
    arguments checked once: a linear map of the cotangents ``v_bar`` (k, n_points, 3), called
    many times with the same geometry (the adjoint's GMRES products).
    """

    def __init__(self, points, a, b, gamma, core: float, mirror: bool, member, skip=None):
        self.points = _as_points(points, "points")
        self.a, self.b = _as_points(a, "a"), _as_points(b, "b")
        n_p, n_s = self.points.shape[0], self.a.shape[0]
        self.gamma = _as_shape(gamma, (n_s,), "gamma")
        member = np.ascontiguousarray(member, dtype=np.float64)
        self.member = _as_shape(member, (member.shape[0], n_s), "member")
        self.eps2, self.mirror = float(core) ** 2, bool(mirror)
        self.skip_lists = _skip_lists(skip, n_p, n_s)
        self.n_chunks = _reduction_chunks(n_p)

    def __call__(self, v_bar) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(points_bar (n_points, 3), a_bar, b_bar (n_seg, 3), gamma_bar (n_seg,))."""
        n_p, n_s = self.points.shape[0], self.a.shape[0]
        v_bar = _as_shape(v_bar, (self.member.shape[0], n_p, 3), "v_bar")
        points_bar = np.zeros((n_p, 3))
        if not (n_s and n_p):
            return points_bar, np.zeros((n_s, 3)), np.zeros((n_s, 3)), np.zeros(n_s)
        seg_bar = np.zeros((self.n_chunks, n_s, 7))
        _velocities_vjp_sets_kernel(self.points, self.a, self.b, self.gamma, self.eps2, self.mirror, v_bar,
                                    self.member, self.n_chunks, *self.skip_lists, points_bar, seg_bar)
        seg = seg_bar.sum(axis=0)
        return points_bar, np.ascontiguousarray(seg[:, 0:3]), np.ascontiguousarray(seg[:, 3:6]), seg[:, 6].copy()


def segment_normal_influence_vjp(points, normals, a, b, core: float, mirror: bool,
                                 A_bar) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Transpose-Jacobian product (reverse mode) of :func:`segment_normal_influence`.

    ``A_is = n_i . u(p_i, a_s, b_s) / (4 pi)`` (plus the image). With cotangent ``A_bar``
    the pair's cotangent on u is ``w = A_bar_is n_i / (4 pi)``; the partials with respect to
    p, a, b are those of :func:`segment_velocities_vjp` (same closed form), and
    ``normals_bar_i = sum_s A_bar_is u / (4 pi)``.

    Parameters
    ----------
    points, normals : (n_points, 3) m and unit normals (not renormalized: A is linear in them)
    a, b : (n_seg, 3) m, segment start and end points
    core : m, core radius (>= 0)
    mirror : include the image segments about the X-Z plane
    A_bar : (n_points, n_seg) cotangent of the influence matrix

    Returns
    -------
    points_bar, normals_bar : (n_points, 3)
    a_bar, b_bar : (n_seg, 3)
    """
    points, normals = _as_points(points, "points"), _as_points(normals, "normals")
    a, b = _as_points(a, "a"), _as_points(b, "b")
    n_p, n_s = points.shape[0], a.shape[0]
    if normals.shape[0] != n_p:
        raise ValueError(f"normals must have shape {(n_p, 3)}, got {normals.shape}")
    A_bar = _as_shape(A_bar, (n_p, n_s), "A_bar")
    points_bar = np.zeros((n_p, 3))
    normals_bar = np.zeros((n_p, 3))
    if not (n_s and n_p):
        return points_bar, normals_bar, np.zeros((n_s, 3)), np.zeros((n_s, 3))
    n_chunks = _reduction_chunks(n_p)
    seg_bar = np.zeros((n_chunks, n_s, 6))
    A_bar_t = np.ascontiguousarray(A_bar.T)  # (n_seg, n_points): contiguous over points in the kernel
    _normal_influence_vjp_kernel(points, normals, a, b, float(core) ** 2, bool(mirror), A_bar_t, n_chunks,
                                 points_bar, normals_bar, seg_bar)
    seg = seg_bar.sum(axis=0)  # (n_seg, 6)
    return points_bar, normals_bar, np.ascontiguousarray(seg[:, 0:3]), np.ascontiguousarray(seg[:, 3:6])
