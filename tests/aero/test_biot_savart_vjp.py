"""Derivative kernels of the Biot-Savart sums: compiled VJP/JVP vs JAX AD of the reference
(round-off) and vs central finite differences of the compiled forward kernels (truncation).
"""

import jax
import jax.numpy as jnp
import numba as nb
import numpy as np
import pytest

from flapshell.aero.biot_savart import (
    segment_normal_influence,
    segment_normal_influence_jax,
    segment_normal_influence_vjp,
    segment_velocities,
    segment_velocities_jax,
    segment_velocities_jvp,
    segment_velocities_vjp,
    segment_velocities_vjp_sets,
    segment_velocity_gradients,
)

M = np.array([1.0, -1.0, 1.0])
# Regression against the JAX reference: round-off of sums over ~50 segments; the absolute
# floor is relative to the largest entry (points on a segment axis amplify round-off in
# r1 x r2 by k ~ 1/eps^2, so tiny entries there are only known to a few digits absolutely).
RTOL, ATOL_REL = 1e-10, 1e-12


def _close(x, ref, rtol=RTOL, atol_rel=ATOL_REL):
    ref = np.asarray(ref)
    assert np.all(np.isfinite(x))
    np.testing.assert_allclose(x, ref, rtol=rtol, atol=atol_rel * max(np.abs(ref).max(), 1e-300))


def _inputs(seed, special, n_p=41, n_s=53):
    """Random points and segments; with ``special``, points at end points and on axes."""
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n_p, 3))
    a = rng.normal(size=(n_s, 3))
    b = a + 0.3 * rng.normal(size=(n_s, 3))
    g = rng.normal(size=n_s)
    g[::7] = 0.0  # zero strength: no point/end-point partials, but gamma_bar != 0
    nrm = rng.normal(size=(n_p, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    if special:
        pts[0], pts[1], pts[2] = a[0], b[1], b[2]              # end points
        pts[3] = 0.25 * a[3] + 0.75 * b[3]                      # on the axis, inside
        pts[4] = a[4] + 1.5 * (b[4] - a[4])                     # on the axis, beyond b
        pts[5], pts[6] = M * a[5], M * b[6]                     # end points of images
        pts[7] = M * (0.5 * a[8] + 0.5 * b[8])                  # on an image axis
        b[9] = a[10]                                            # shared node, point on it
        pts[8] = a[10]
    return pts, a, b, g, nrm, rng


CASES = [(0.0, False), (1e-3, False), (1e-3, True), (0.05, True)]  # (core, special points)


@pytest.mark.parametrize("mirror", [False, True])
@pytest.mark.parametrize("core,special", CASES)
def test_velocities_vjp_equals_jax_vjp(core, special, mirror):
    """segment_velocities_vjp vs jax.vjp of segment_velocities_jax (all four cotangents)."""
    pts, a, b, g, _, rng = _inputs(3, special)
    v_bar = rng.normal(size=pts.shape)
    f = lambda p, a_, b_, g_: segment_velocities_jax(p, a_, b_, g_, core, mirror)  # noqa: E731
    v_ref, pull = jax.vjp(f, *map(jnp.asarray, (pts, a, b, g)))
    ref = pull(jnp.asarray(v_bar))
    got = segment_velocities_vjp(pts, a, b, g, core, mirror, v_bar)
    assert [x.shape for x in got] == [pts.shape, a.shape, b.shape, g.shape]
    for x, r in zip(got, ref, strict=True):
        _close(x, r)
    assert np.all(got[3][::7] != 0.0) and np.all(got[1][::7] == 0.0)


@pytest.mark.parametrize("mirror", [False, True])
@pytest.mark.parametrize("core,special", CASES)
def test_normal_influence_vjp_equals_jax_vjp(core, special, mirror):
    """segment_normal_influence_vjp vs jax.vjp of segment_normal_influence_jax."""
    pts, a, b, _, nrm, rng = _inputs(4, special)
    A_bar = rng.normal(size=(pts.shape[0], a.shape[0]))
    f = lambda p, n, a_, b_: segment_normal_influence_jax(p, n, a_, b_, core, mirror)  # noqa: E731
    _, pull = jax.vjp(f, *map(jnp.asarray, (pts, nrm, a, b)))
    ref = pull(jnp.asarray(A_bar))
    got = segment_normal_influence_vjp(pts, nrm, a, b, core, mirror, A_bar)
    assert [x.shape for x in got] == [pts.shape, nrm.shape, a.shape, b.shape]
    for x, r in zip(got, ref, strict=True):
        _close(x, r)


@pytest.mark.parametrize("mirror", [False, True])
@pytest.mark.parametrize("core,special", CASES)
def test_velocities_jvp_equals_jax_jvp(core, special, mirror):
    """segment_velocities_jvp vs jax.jvp of the reference, along one random tangent of all inputs."""
    pts, a, b, g, _, rng = _inputs(5, special)
    d = [rng.normal(size=x.shape) for x in (pts, a, b, g)]
    f = lambda p, a_, b_, g_: segment_velocities_jax(p, a_, b_, g_, core, mirror)  # noqa: E731
    v_ref, t_ref = jax.jvp(f, tuple(map(jnp.asarray, (pts, a, b, g))), tuple(map(jnp.asarray, d)))
    v, t = segment_velocities_jvp(pts, a, b, g, core, mirror, *d)
    _close(v, v_ref)
    _close(t, t_ref)
    _close(v, segment_velocities(pts, a, b, g, core, mirror), rtol=1e-12, atol_rel=1e-14)


@pytest.mark.parametrize("mirror", [False, True])
@pytest.mark.parametrize("core,special", CASES)
def test_velocity_gradients_equal_jax_jacobian(core, special, mirror):
    """segment_velocity_gradients vs the point Jacobian of the reference by jax.jacfwd (each
    point's velocity depends only on that point: the block diagonal), and vs central
    differences of the compiled forward kernel.
    """
    pts, a, b, g, _, _ = _inputs(7, special)
    v, grad = segment_velocity_gradients(pts, a, b, g, core, mirror)
    assert grad.shape == (pts.shape[0], 3, 3)
    one = lambda p: segment_velocities_jax(p[None, :], a, b, g, core, mirror)[0]  # noqa: E731
    ref = jax.vmap(jax.jacfwd(one))(jnp.asarray(pts))
    _close(grad, ref)
    _close(v, segment_velocities(pts, a, b, g, core, mirror), rtol=1e-12, atol_rel=1e-14)
    if not special:  # smooth away from end points and axes
        h = 1e-6
        for k in range(3):
            e = np.zeros_like(pts)
            e[:, k] = h
            fd = (segment_velocities(pts + e, a, b, g, core, mirror)
                  - segment_velocities(pts - e, a, b, g, core, mirror)) / (2 * h)
            _close(grad[:, :, k], fd, rtol=1e-6, atol_rel=1e-7)


def _fd_dot(f, x, d, h):
    """Central difference of f along d (a tuple of input directions)."""
    plus = f(*[xi + h * di for xi, di in zip(x, d, strict=True)])
    minus = f(*[xi - h * di for xi, di in zip(x, d, strict=True)])
    return (plus - minus) / (2 * h)


@pytest.mark.parametrize("mirror", [False, True])
def test_velocities_vjp_dot_product_finite_differences(mirror):
    """<v_bar, J d> by central differences of the compiled forward kernel = <J^T v_bar, d>."""
    pts, a, b, g, _, rng = _inputs(6, special=False)
    core = 1e-2
    f = lambda p, a_, b_, g_: segment_velocities(p, a_, b_, g_, core, mirror)  # noqa: E731
    for _ in range(3):
        v_bar = rng.normal(size=pts.shape)
        d = [rng.normal(size=x.shape) for x in (pts, a, b, g)]
        lhs = np.sum(v_bar * _fd_dot(f, (pts, a, b, g), d, 1e-6))
        bars = segment_velocities_vjp(pts, a, b, g, core, mirror, v_bar)
        rhs = sum(np.sum(xb * di) for xb, di in zip(bars, d, strict=True))
        assert rhs == pytest.approx(lhs, rel=1e-7)
        # forward and reverse mode: the same bilinear form at round-off
        _, t = segment_velocities_jvp(pts, a, b, g, core, mirror, *d)
        assert np.sum(v_bar * t) == pytest.approx(rhs, rel=1e-12)


@pytest.mark.parametrize("mirror", [False, True])
def test_normal_influence_vjp_dot_product_finite_differences(mirror):
    """<A_bar, dA> by central differences of the compiled influence kernel = <J^T A_bar, d>."""
    pts, a, b, _, nrm, rng = _inputs(7, special=False)
    core = 1e-2
    f = lambda p, n, a_, b_: segment_normal_influence(p, n, a_, b_, core, mirror)  # noqa: E731
    for _ in range(3):
        A_bar = rng.normal(size=(pts.shape[0], a.shape[0]))
        d = [rng.normal(size=x.shape) for x in (pts, nrm, a, b)]
        lhs = np.sum(A_bar * _fd_dot(f, (pts, nrm, a, b), d, 1e-6))
        bars = segment_normal_influence_vjp(pts, nrm, a, b, core, mirror, A_bar)
        rhs = sum(np.sum(xb * di) for xb, di in zip(bars, d, strict=True))
        assert rhs == pytest.approx(lhs, rel=1e-7)


@pytest.mark.parametrize("n_p", [1, 2, 5])
def test_vjp_independent_of_thread_blocks(n_p):
    """The per-block segment buffers give the same cotangents on 1 thread as on all threads."""
    pts, a, b, g, nrm, rng = _inputs(8, special=True, n_p=max(n_p, 9))
    pts, nrm = pts[:n_p], nrm[:n_p]
    v_bar = rng.normal(size=pts.shape)
    A_bar = rng.normal(size=(n_p, a.shape[0]))
    n_threads = nb.get_num_threads()
    many = (segment_velocities_vjp(pts, a, b, g, 1e-3, True, v_bar),
            segment_normal_influence_vjp(pts, nrm, a, b, 1e-3, True, A_bar))
    nb.set_num_threads(1)
    try:
        one = (segment_velocities_vjp(pts, a, b, g, 1e-3, True, v_bar),
               segment_normal_influence_vjp(pts, nrm, a, b, 1e-3, True, A_bar))
    finally:
        nb.set_num_threads(n_threads)
    for xs, ys in zip(many, one, strict=True):
        for x, y in zip(xs, ys, strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-13, atol=1e-14 * max(np.abs(y).max(), 1e-300))


def test_empty_inputs_and_bad_shapes():
    z3 = np.zeros((0, 3))
    pb, ab, bb, gb = segment_velocities_vjp(np.ones((2, 3)), z3, z3, np.zeros(0), 0.0, False, np.ones((2, 3)))
    assert pb.shape == (2, 3) and not pb.any() and ab.shape == bb.shape == (0, 3) and gb.shape == (0,)
    pb, nb_, ab, bb = segment_normal_influence_vjp(z3, z3, np.ones((2, 3)), np.zeros((2, 3)), 0.0, True,
                                                   np.zeros((0, 2)))
    assert pb.shape == nb_.shape == (0, 3) and ab.shape == (2, 3) and not ab.any()
    with pytest.raises(ValueError, match="v_bar"):
        segment_velocities_vjp(np.ones((2, 3)), np.ones((1, 3)), np.zeros((1, 3)), np.ones(1), 0.0, False,
                               np.ones((3, 3)))
    with pytest.raises(ValueError, match="A_bar"):
        segment_normal_influence_vjp(np.ones((2, 3)), np.ones((2, 3)), np.ones((1, 3)), np.zeros((1, 3)),
                                     0.0, False, np.ones((1, 2)))
    with pytest.raises(ValueError, match="gamma_dot"):
        segment_velocities_jvp(np.ones((2, 3)), np.ones((1, 3)), np.zeros((1, 3)), np.ones(1), 0.0, False,
                               np.ones((2, 3)), np.ones((1, 3)), np.ones((1, 3)), np.ones(2))


def test_sets_vjp_equals_sum_of_set_vjps():
    """One pass over the union of k segment subsets = the sum of the k subset VJPs."""
    from flapshell.aero.biot_savart import segment_velocities_vjp, segment_velocities_vjp_sets

    rng = np.random.default_rng(4)
    pts = rng.standard_normal((9, 3))
    a, b = rng.standard_normal((14, 3)), rng.standard_normal((14, 3))
    g = rng.standard_normal(14)
    member = (rng.random((3, 14)) < 0.5).astype(float)
    vbar = rng.standard_normal((3, 9, 3))
    for mirror in (False, True):
        got = segment_velocities_vjp_sets(pts, a, b, g, 1e-3, mirror, vbar, member)
        want = [np.zeros((9, 3)), np.zeros((14, 3)), np.zeros((14, 3)), np.zeros(14)]
        for k in range(3):
            sel = member[k] > 0
            pb, ab, bb, gb = segment_velocities_vjp(pts, a[sel], b[sel], g[sel], 1e-3, mirror, vbar[k])
            want[0] += pb
            want[1][sel] += ab
            want[2][sel] += bb
            want[3][sel] += gb
        for x, y in zip(got, want, strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12 * np.max(np.abs(y)))


@pytest.mark.skipif(nb.config.NUMBA_NUM_THREADS < 2, reason="needs Numba threads to vary")
@pytest.mark.parametrize("n_p", [41, 130, 1100])
def test_vjp_kernels_give_the_same_bits_on_any_number_of_threads(n_p):
    """The VJP kernels sum their segment cotangents over blocks of points: the blocks depend
    on the problem size, not on the thread count, so a process pinned to one core (a worker of
    flapshell.parallel) and one on every core compute the same gradients.
    """
    pts, a, b, g, nrm, rng = _inputs(3, False, n_p=n_p, n_s=60)
    v_bar = rng.normal(size=(2, n_p, 3))
    member = (rng.uniform(size=(2, 60)) < 0.6).astype(float)
    A_bar = rng.normal(size=(n_p, 60))
    results = []
    threads = nb.get_num_threads()
    try:
        for t in (1, nb.config.NUMBA_NUM_THREADS):
            nb.set_num_threads(t)
            sets = segment_velocities_vjp_sets(pts, a, b, g, 1e-3, True, v_bar, member)
            normal = segment_normal_influence_vjp(pts, nrm, a, b, 1e-3, True, A_bar)
            results.append([np.asarray(x).tobytes() for x in (*sets, *normal)])
    finally:
        nb.set_num_threads(threads)
    assert results[0] == results[1]


def _skipping_reference(skip, core, mirror):
    """JAX reference of the sums with ``skip``: point i without segment skip[i] (its image kept)."""
    from flapshell.aero.biot_savart import _mirror_jax, _pair_velocity_jax

    def f(p, a_, b_, g_):
        keep = jnp.asarray(np.arange(a_.shape[0])[None, :] != np.asarray(skip)[:, None], dtype=float)
        v = jnp.sum(_pair_velocity_jax(p[:, None, :], a_[None], b_[None], g_[None], core) * keep[..., None], axis=1)
        if mirror:
            v = v + _pair_velocity_jax(p[:, None, :], _mirror_jax(b_)[None], _mirror_jax(a_)[None], g_[None],
                                       core).sum(axis=1)
        return v
    return f


@pytest.mark.parametrize("mirror", [False, True])
def test_skip_leaves_out_one_segment_per_point_in_every_kernel(mirror):
    """``skip``: point i leaves out segment skip[i] (not its image), in the forward sum, its
    JVP and its VJP (one set and several), against the JAX reference summed without it. The
    points sit at the skipped segments' midpoints, as in the Kutta-Joukowski loads, where the
    left-out term is round-off amplified by 1/eps^2. A bad index is refused.
    """
    pts, a, b, g, _, rng = _inputs(11, False, n_p=150)  # 2 blocks of the VJP kernels
    core = 1e-6
    n_p, n_s = pts.shape[0], a.shape[0]
    skip = np.full(n_p, -1)
    skip[:100] = rng.integers(0, n_s, 100)  # some segments skipped by several points
    pts[:100] = 0.5 * (a[skip[:100]] + b[skip[:100]])
    assert np.bincount(skip[:100]).max() > 1
    f = _skipping_reference(skip, core, mirror)
    args = tuple(map(jnp.asarray, (pts, a, b, g)))
    v_ref = np.asarray(f(*args))
    v = segment_velocities(pts, a, b, g, core, mirror, skip=skip)
    _close(v, v_ref)
    d = [rng.normal(size=x.shape) for x in (pts, a, b, g)]
    _, t_ref = jax.jvp(f, args, tuple(map(jnp.asarray, d)))
    v2, t = segment_velocities_jvp(pts, a, b, g, core, mirror, *d, skip=skip)
    _close(v2, v, rtol=1e-12, atol_rel=1e-14)
    _close(t, t_ref)
    vb = rng.normal(size=pts.shape)
    bars_ref = jax.vjp(f, *args)[1](jnp.asarray(vb))
    for x, ref in zip(segment_velocities_vjp(pts, a, b, g, core, mirror, vb, skip=skip), bars_ref, strict=True):
        _close(x, ref)
    # two sets: the second (half the segments) with its own cotangent
    member = np.stack([np.ones(n_s), (np.arange(n_s) % 2).astype(float)])
    vb2 = rng.normal(size=pts.shape)
    sets = segment_velocities_vjp_sets(pts, a, b, g, core, mirror, np.stack([vb, vb2]), member, skip)
    half = member[1] == 1.0
    g2 = jnp.where(jnp.asarray(half), 1.0, 0.0)
    bars2 = jax.vjp(lambda p, a_, b_, g_: f(p, a_, b_, g_ * g2), *args)[1](jnp.asarray(vb2))
    for x, r1, r2 in zip(sets, bars_ref, bars2, strict=True):
        _close(x, np.asarray(r1) + np.asarray(r2))
    # without skip the same kernels sum every segment
    _close(segment_velocities(pts, a, b, g, core, mirror),
           np.asarray(segment_velocities_jax(*args, core, mirror)))
    with pytest.raises(ValueError, match=r"skip must hold segment indices in \[0, 53\) or -1"):
        segment_velocities(pts, a, b, g, core, mirror, skip=np.full(n_p, n_s))
