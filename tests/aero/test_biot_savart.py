"""Biot-Savart kernels: closed-form values (verification) and compiled vs JAX reference (round-off)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flapshell.aero.biot_savart import (
    segment_normal_influence,
    segment_normal_influence_jax,
    segment_velocities,
    segment_velocities_and_subset,
    segment_velocities_jax,
)
from flapshell.verification.aero import segment_midplane_speed, square_ring_centre_speed


def test_square_ring_centre_closed_form():
    """Katz & Plotkin (2001) Eq. 2.68 summed over 4 sides: |v| = 2 sqrt(2) Gamma / (pi a)."""
    computed, exact = square_ring_centre_speed(side=0.7, gamma=2.5)
    assert computed == pytest.approx(exact, rel=1e-13)


def test_finite_segment_closed_form_and_direction():
    """Straight segment, Katz & Plotkin section 2.9: |v| = Gamma/(4 pi h) L / sqrt(h^2 + L^2/4)."""
    computed, exact = segment_midplane_speed(length=3.0, h=0.4, gamma=1.3)
    assert computed == pytest.approx(exact, rel=1e-13)
    # Right-hand rule: a segment along +x induces velocity e_x x e_y = +z at a point on +y.
    v = segment_velocities(np.array([[0.0, 1.0, 0.0]]), np.array([[-1.0, 0, 0]]), np.array([[1.0, 0, 0]]),
                           np.array([1.0]), 0.0)
    assert v[0, 2] > 0 and abs(v[0, 0]) < 1e-15 and abs(v[0, 1]) < 1e-15


def test_long_segment_tends_to_infinite_line():
    """A long segment at its midplane approaches the 2-D point vortex Gamma / (2 pi h)."""
    computed, _ = segment_midplane_speed(length=1e5, h=0.5, gamma=1.0)
    assert computed == pytest.approx(1.0 / (2 * math.pi * 0.5), rel=1e-9)


def test_core_regularization_is_smooth_and_vanishes_on_axis():
    """Velocity is zero on the segment axis and at its end points, finite near it (core eps)."""
    a, b = np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 0]])
    pts = np.array([[0.5, 0, 0], [0.0, 0, 0], [1.0, 0, 0], [0.5, 1e-9, 0]])
    v = segment_velocities(pts, a, b, np.array([1.0]), 1e-3)
    assert np.all(v[:3] == 0.0)
    assert np.all(np.isfinite(v)) and np.linalg.norm(v[3]) < 1e-3
    # Far from the core the relative change is (eps/h)^2.
    h, eps = 0.1, 1e-4
    v0 = segment_velocities(np.array([[0.5, h, 0]]), a, b, np.array([1.0]), 0.0)
    v1 = segment_velocities(np.array([[0.5, h, 0]]), a, b, np.array([1.0]), eps)
    assert abs(np.linalg.norm(v1) / np.linalg.norm(v0) - 1) < 2 * (eps / h) ** 2


@pytest.mark.parametrize("mirror", [False, True])
def test_compiled_kernels_equal_jax_reference(mirror):
    """Numba kernels against the plain-JAX reference at round-off (regression of the fast path)."""
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(37, 3))
    a = rng.normal(size=(53, 3))
    b = a + 0.3 * rng.normal(size=(53, 3))
    g = rng.normal(size=53)
    nrm = rng.normal(size=(37, 3))
    v = segment_velocities(pts, a, b, g, 1e-3, mirror)
    v_ref = np.asarray(segment_velocities_jax(jnp.asarray(pts), jnp.asarray(a), jnp.asarray(b), jnp.asarray(g),
                                              1e-3, mirror))
    np.testing.assert_allclose(v, v_ref, rtol=1e-11, atol=1e-13 * np.abs(v_ref).max())
    A = segment_normal_influence(pts, nrm, a, b, 1e-3, mirror)
    A_ref = np.asarray(segment_normal_influence_jax(jnp.asarray(pts), jnp.asarray(nrm), jnp.asarray(a),
                                                    jnp.asarray(b), 1e-3, mirror))
    np.testing.assert_allclose(A, A_ref, rtol=1e-11, atol=1e-13 * np.abs(A_ref).max())
    np.testing.assert_allclose(A @ g, np.einsum("pk,pk->p", v, nrm), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("mirror", [False, True])
@pytest.mark.parametrize("n_p", [3, 128])
def test_velocities_and_subset_equal_separate_sums_bit_for_bit(mirror, n_p):
    """The one-pass sums of all segments and of a subset equal :func:`segment_velocities` of
    all and of the subset alone, bit for bit (the pressure method's wake sums rely on it),
    for one block of points and for one block per thread.
    """
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(n_p, 3))
    a = rng.normal(size=(300, 3))
    b = a + 0.2 * rng.normal(size=(300, 3))
    g = rng.normal(size=300)
    g[::7] = 0.0  # skipped segments
    sub = rng.random(300) < 0.4
    v, w = segment_velocities_and_subset(pts, a, b, g, sub, 1e-3, mirror)
    assert np.array_equal(v, segment_velocities(pts, a, b, g, 1e-3, mirror))
    assert np.array_equal(w, segment_velocities(pts, a[sub], b[sub], g[sub], 1e-3, mirror))
    v_ref = np.asarray(segment_velocities_jax(jnp.asarray(pts), jnp.asarray(a[sub]), jnp.asarray(b[sub]),
                                              jnp.asarray(g[sub]), 1e-3, mirror))
    np.testing.assert_allclose(w, v_ref, rtol=1e-11, atol=1e-13 * np.abs(v_ref).max())
    with pytest.raises(ValueError, match="subset"):
        segment_velocities_and_subset(pts, a, b, g, sub[:-1], 1e-3, mirror)


def test_jax_reference_derivatives_match_finite_differences():
    """The differentiable reference: jvp of the velocity w.r.t. the points vs central differences."""
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(5, 3))
    a = rng.normal(size=(7, 3))
    b = a + 0.5 * rng.normal(size=(7, 3))
    g = rng.normal(size=7)
    d = rng.normal(size=pts.shape)

    def f(p):
        return segment_velocities_jax(p, jnp.asarray(a), jnp.asarray(b), jnp.asarray(g), 1e-2, True)

    _, jv = jax.jvp(f, (jnp.asarray(pts),), (jnp.asarray(d),))
    h = 1e-6
    fd = (np.asarray(f(jnp.asarray(pts + h * d))) - np.asarray(f(jnp.asarray(pts - h * d)))) / (2 * h)
    np.testing.assert_allclose(np.asarray(jv), fd, rtol=1e-6, atol=1e-8)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="points"):
        segment_velocities(np.zeros((3, 2)), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1), 0.0)
