"""Rotating-frame loads: spinning bar stretch and rotating cantilever frequency."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flapshell.structure import rotating as rot
from flapshell.verification import structure as vs


def test_frame_matrices_are_jacobians_of_frame_residual():
    """M_t (x) (WW + W_t) and M_t (x) 2W equal jacfwd of the frame residual (exact linearization)."""
    mt = jnp.array([[2.0, 1, 1], [1, 2, 1], [1, 1, 2]]) / 12
    x = jnp.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    om, omd, off = jnp.array([1.0, -2.0, 0.5]), jnp.array([3.0, 0.0, -1.0]), jnp.array([0.0, 0.3, 0.0])
    u = jnp.ones((3, 3)) * 0.1
    v = jnp.ones((3, 3)) * 0.2
    ju = jax.jacfwd(lambda uu: rot.element_frame_residual(mt, x, uu, v, om, omd, off))(u).reshape(9, 9)
    jv = jax.jacfwd(lambda vv: rot.element_frame_residual(mt, x, u, vv, om, omd, off))(v).reshape(9, 9)
    ka, kg = rot.element_frame_matrices(mt, om, omd)
    t = np.array([0, 1, 2, 6, 7, 8, 12, 13, 14])
    np.testing.assert_allclose(np.asarray(ka)[np.ix_(t, t)], ju, atol=1e-14)
    np.testing.assert_allclose(np.asarray(kg)[np.ix_(t, t)], jv, atol=1e-14)


def test_spinning_bar_radial_stretch():
    """Static stretch of a spinning strip vs the rotating-bar ODE solution (analytic)."""
    r = vs.spinning_bar(8)
    assert r["u_tip"] == pytest.approx(r["u_ref"], rel=0.005)


def test_ritz_reference_reproduces_published_values():
    """The Ritz reference reproduces Hodges & Rutkowski (1981) / Wright et al. (1982):
    3.5160 (Omega_bar = 0), 3.6816 (1), 4.1373 (2), out-of-plane bending, r0 = 0.
    """
    assert vs.rotating_beam_ritz(0.0) == pytest.approx(3.5160, abs=2e-4)
    assert vs.rotating_beam_ritz(1.0, softening=False) == pytest.approx(3.6816, abs=2e-4)
    assert vs.rotating_beam_ritz(2.0, softening=False) == pytest.approx(4.1373, abs=2e-4)


def test_rotating_cantilever_in_plane_axis_frequency():
    """Cantilever spinning about an axis in its plane (bending in the plane of rotation):
    centrifugal stiffening + spin softening vs Ritz, lambda = sqrt(4.1373^2 - 4) = 3.6218.
    """
    r = vs.rotating_cantilever_frequency(2.0, 8)
    assert r["lambda"] == pytest.approx(r["lambda_ref"], rel=0.01)
    assert r["lambda"] > 3.516  # stiffening beats softening here
