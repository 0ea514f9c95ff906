"""Corotational element: objectivity, rotation maps, AD force/tangent vs finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
from scipy.linalg import expm

from flapshell.structure import corotational as cr

SPLIT_ACROSS_WORKERS = True  # long tests without module fixtures (tests/conftest.py)

X = jnp.array([[0.0, 0.0, 0.0], [1.0, 0.2, 0.1], [0.3, 0.9, -0.2]])

# the element force compiled once for the module's tests, not run op by op
element_force = jax.jit(cr.element_force)
element_force_pre = jax.jit(cr.element_force_pre)


def test_rotation_matrix_matches_matrix_exponential():
    """Rodrigues formula equals expm(hat(psi)), including the small-angle series branch."""
    for psi in (np.array([0.3, -1.2, 2.0]), np.array([1e-5, 2e-5, -1e-5])):
        np.testing.assert_allclose(cr.rotation_matrix(jnp.asarray(psi)), expm(np.asarray(cr.hat(psi))), atol=1e-14)


def test_rotation_tangent_is_derivative_of_exp():
    """T(psi): hat(T dpsi) = dR R^T (spatial spin), checked by forward AD."""
    psi = jnp.array([0.4, -0.9, 1.3])
    dpsi = jnp.array([0.2, 0.1, -0.3])
    r, dr = jax.jvp(cr.rotation_matrix, (psi,), (dpsi,))
    np.testing.assert_allclose(cr.axial(dr @ r.T), cr.rotation_tangent(psi) @ dpsi, atol=1e-13)


def test_finite_rigid_motion_gives_zero_force():
    """A finite rigid rotation (|psi| = 2.3 rad) plus translation: zero internal force (EICR objectivity)."""
    psi = jnp.array([0.5, -1.8, 1.3])
    q = cr.rotation_matrix(psi)
    d = jnp.concatenate([X @ q.T - X + 0.3, jnp.tile(psi, (3, 1))], axis=1)
    f = element_force(X, d, 0.01, 1e9, 0.3)
    assert float(jnp.max(jnp.abs(f))) < 1e-6  # vs forces ~1e5 for a 1e-3 deformation


def test_force_is_objective_under_superposed_rotation():
    """f(Q-rotated deformed state) = Q f(deformed state) blockwise (frame indifference)."""
    rng = np.random.default_rng(1)
    d = jnp.asarray(np.concatenate([1e-2 * rng.normal(size=(3, 3)), 0.2 * rng.normal(size=(3, 3))], axis=1))
    psi_q = jnp.array([0.7, 0.2, -0.4])
    q = cr.rotation_matrix(psi_q)
    x = X + d[:, :3]
    rots = jax.vmap(cr.rotation_matrix)(d[:, 3:])
    new_rot = jnp.einsum("ij,njk->nik", q, rots)
    # rotation vectors of Q R_i via the element log of a matrix close to... use scipy
    from scipy.spatial.transform import Rotation
    psi_new = Rotation.from_matrix(np.asarray(new_rot)).as_rotvec()
    d2 = jnp.concatenate([x @ q.T - X, jnp.asarray(psi_new)], axis=1)
    f1 = element_force(X, d, 0.01, 1e9, 0.3).reshape(3, 2, 3)
    f2 = element_force(X, d2, 0.01, 1e9, 0.3).reshape(3, 2, 3)
    # translational forces rotate with Q
    np.testing.assert_allclose(f2[:, 0], f1[:, 0] @ q.T, rtol=1e-8, atol=1e-8 * float(jnp.abs(f1).max()))


def test_ad_tangent_matches_central_differences_element():
    """Element AD tangent (jax.jacfwd of the force) vs central differences at a large-rotation state."""
    rng = np.random.default_rng(2)
    d = np.concatenate([1e-2 * rng.normal(size=(3, 3)), 0.5 * rng.normal(size=(3, 3))], axis=1)
    xl = cr.local_coordinates(X)
    from flapshell.structure import elements as el

    km1, kb1 = el.membrane_stiffness_unit(xl, 1e9, 0.3), el.bending_stiffness_unit(xl, 1e9, 0.3)
    kt = np.asarray(jax.jit(cr.element_tangent_pre)(X, jnp.asarray(d), 0.01, km1, kb1))
    kfd = np.zeros((18, 18))
    h = 1e-6
    for j in range(18):
        dp, dm = d.copy().ravel(), d.copy().ravel()
        dp[j] += h
        dm[j] -= h
        kfd[:, j] = (np.asarray(element_force_pre(X, jnp.asarray(dp.reshape(3, 6)), 0.01, km1, kb1))
                     - np.asarray(element_force_pre(X, jnp.asarray(dm.reshape(3, 6)), 0.01, km1, kb1))) / (2 * h)
    assert np.linalg.norm(kt - kfd) / np.linalg.norm(kt) < 1e-6
    np.testing.assert_allclose(kt, kt.T, atol=1e-9 * np.abs(kt).max())


def test_force_derivative_wrt_thickness():
    """D f_e / d t by AD equals central differences (thickness is the design variable)."""
    d = jnp.asarray(np.random.default_rng(3).normal(size=(3, 6)) * 0.05)
    g = jax.jit(jax.jacfwd(cr.element_force, argnums=2))(X, d, 0.01, 1e9, 0.3)
    h = 1e-7
    fd = (element_force(X, d, 0.01 + h, 1e9, 0.3) - element_force(X, d, 0.01 - h, 1e9, 0.3)) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8 * float(jnp.abs(g).max()))


def test_canonical_rotation_vector_same_rotation():
    """Re-expressed rotation vectors represent the same rotation."""
    psi = np.array([[0.0, 5.5, 0.0], [1.0, 0.5, 0.2]])
    out = cr.canonical_rotation_vector(psi)
    for a, b in zip(psi, out, strict=True):
        np.testing.assert_allclose(cr.rotation_matrix(jnp.asarray(a)), cr.rotation_matrix(jnp.asarray(b)), atol=1e-13)
    assert np.linalg.norm(out[0]) < np.pi
    np.testing.assert_array_equal(out[1], psi[1])


def test_tangent_parts_local_jacobian_and_independent_stresses():
    """``element_tangent_parts`` at a large-rotation state: J is ``jax.jacfwd`` of the local
    deformational DOFs, the force is that of d whatever ``q_stress``, and the tangent with
    independent local deformations q_s is J^T K J + Hessian of (K q_s) . q(d) (``jax.hessian``
    through the whole element kinematics, not the chain rule of the solver's kernel).
    """
    from flapshell.structure import elements as el

    rng = np.random.default_rng(7)
    d = jnp.asarray(np.concatenate([1e-2 * rng.normal(size=(3, 3)), 0.5 * rng.normal(size=(3, 3))], axis=1))
    xl = cr.local_coordinates(X)
    t = 0.01
    km1, kb1 = el.membrane_stiffness_unit(xl, 1e9, 0.3), el.bending_stiffness_unit(xl, 1e9, 0.3)
    k_loc = np.zeros((18, 18))
    k_loc[np.ix_(el.MEMBRANE_DOFS, el.MEMBRANE_DOFS)] = t * np.asarray(km1)
    k_loc[np.ix_(el.BENDING_DOFS, el.BENDING_DOFS)] = t**3 * np.asarray(kb1)

    def q_of(dd):
        return cr.deformational_dofs(X, dd.reshape(3, 6)).reshape(18)

    # compiled, not run op by op: the compilation cache keeps the programs between runs
    parts = jax.jit(cr.element_tangent_parts)
    f, k_t, q, jac = parts(X, d, t, km1, kb1)
    np.testing.assert_allclose(q, jax.jit(q_of)(d.reshape(18)), atol=1e-15)
    jac_ref = np.asarray(jax.jit(jax.jacfwd(q_of))(d.reshape(18)))
    np.testing.assert_allclose(jac, jac_ref, atol=1e-12 * np.abs(jac_ref).max())
    np.testing.assert_allclose(f, element_force_pre(X, d, t, km1, kb1), rtol=1e-12,
                               atol=1e-12 * float(jnp.abs(f).max()))
    q_s = np.asarray(q) * (1.0 + 0.5 * rng.normal(size=18)) + 1e-3 * rng.normal(size=18)
    f_s, k_s, _, _ = parts(X, d, t, km1, kb1, jnp.asarray(q_s))
    g_s = k_loc @ q_s
    hess = jax.jit(jax.hessian(lambda dd, g: g @ q_of(dd)))
    k_ref = jac_ref.T @ k_loc @ jac_ref + np.asarray(hess(d.reshape(18), jnp.asarray(g_s)))
    np.testing.assert_allclose(k_s, k_ref, atol=1e-9 * np.abs(k_ref).max())
    np.testing.assert_array_equal(f_s, f)
    assert np.abs(np.asarray(k_s) - np.asarray(k_t)).max() > 1e-3 * np.abs(k_ref).max()  # q_s matters
