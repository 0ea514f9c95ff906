"""Flat triangular shell element kernels in local (element) coordinates, pure JAX.

The element is the superposition of

* the **Allman (1984) membrane triangle with drilling rotations**: the linear-strain triangle
  (LST, the paper's membrane element) whose mid-side displacements are eliminated in favour of
  corner in-plane ("drilling") rotations, Eq. (A1) below; plus a one-term penalty that removes
  its single spurious zero-energy mode (equal drilling rotations with no translation);
* the **DKT plate-bending triangle** (Batoz, Bathe & Ho 1980): a quadratic field of normal
  rotations beta on the six-node triangle, with the discrete Kirchhoff constraints imposed at
  the corners and mid-sides, Eq. (B1)-(B3).

Both stiffness matrices are exact integrals of quadratic integrands with the 3-point mid-side
rule. Local degrees of freedom per node are (u, v, w, theta_x, theta_y, theta_z); membrane
uses (u, v, theta_z), bending (w, theta_x, theta_y). Units are SI throughout.

(A1) Allman mid-side displacement of edge i -> j (outward normal, CCW element):
     u_ij = (u_i + u_j)/2 + (y_j - y_i)(theta_j - theta_i)/8,
     v_ij = (v_i + v_j)/2 - (x_j - x_i)(theta_j - theta_i)/8
     [D.J. Allman, Comput. Struct. 19 (1984) 1-8; R.D. Cook et al., Concepts and Applications
     of FEA, 4th ed., section 7.8].
(B1) beta = (beta_x, beta_y) = -grad w, and a rotation vector theta gives
     beta = (theta_y, -theta_x).
(B2) mid-side tangential rotation from the cubic Hermite w along the edge:
     beta_s,m = -3/(2 L) (w_j - w_i) - (beta_s,i + beta_s,j)/4,
(B3) mid-side normal rotation linear along the edge: beta_n,m = (beta_n,i + beta_n,j)/2
     [J.-L. Batoz, K.-J. Bathe, L.-W. Ho, IJNME 15 (1980) 1771-1812].

Curvatures kappa = (beta_x,x, beta_y,y, beta_x,y + beta_y,x), so the strain at distance z from
the mid-surface is eps(z) = eps_m + z kappa (plane stress).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

#: Drilling penalty of the Allman element, relative to G t A: energy
#: 0.5 * DRILL_PENALTY * G t A (mean(theta_z) - omega_c)^2, omega_c the continuum rotation
#: 0.5 (v_x - u_y) of the LST field at the centroid. It vanishes for every linear displacement
#: field with consistent rotations (so the patch test is unaffected) and only removes the
#: spurious mode; the value follows the usual small-penalty choice (Hughes-Brezzi gamma ~ G/1000).
DRILL_PENALTY = 1e-3

# Mid-side quadrature points (area coordinates) and weights (fraction of the area): exact for
# quadratic polynomials, i.e. for the LST and DKT strain energies. NumPy float64 arrays: a JAX
# array made at import time takes the float precision of that moment, and a program imported
# before flapshell.runtime.setup() switches float64 on would carry 1/3 in float32.
_QP = np.array([[0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.5, 0.0, 0.5]])
_QW = np.full(3, 1.0 / 3.0)
_EDGES = ((0, 1), (1, 2), (2, 0))  # mid-side node k of the 6-node triangle is edge k


def plane_stress_matrix(youngs_modulus, poisson_ratio):
    """(3, 3) plane-stress elasticity matrix in Pa (Voigt order xx, yy, xy with engineering shear)."""
    e, nu = youngs_modulus, poisson_ratio
    c = e / (1.0 - nu**2)
    return c * jnp.array([[1.0, nu, 0.0], [nu, 1.0, 0.0], [0.0, 0.0, 0.5 * (1.0 - nu)]])


def triangle_geometry(xl):
    """Area (m^2) and area-coordinate gradients of a local triangle.

    Parameters
    ----------
    xl : (3, 2) local nodal coordinates, counter-clockwise.

    Returns
    -------
    area : () m^2
    dL : (3, 2) 1/m, dL_i/dx, dL_i/dy.
    """
    x, y = xl[:, 0], xl[:, 1]
    b = jnp.array([y[1] - y[2], y[2] - y[0], y[0] - y[1]])
    c = jnp.array([x[2] - x[1], x[0] - x[2], x[1] - x[0]])
    two_a = x[1] * y[2] - x[2] * y[1] - x[0] * y[2] + x[2] * y[0] + x[0] * y[1] - x[1] * y[0]
    return 0.5 * two_a, jnp.stack([b, c], axis=1) / two_a


def _quadratic_shape_gradients(lam, dL):
    """(6, 2) gradients of the 6-node triangle shape functions at area coordinates ``lam`` (3,)."""
    corner = (4.0 * lam - 1.0)[:, None] * dL
    mid = jnp.stack([4.0 * (lam[i] * dL[j] + lam[j] * dL[i]) for i, j in _EDGES])
    return jnp.concatenate([corner, mid], axis=0)


def _quadratic_shape_values(lam):
    corner = lam * (2.0 * lam - 1.0)
    mid = jnp.stack([4.0 * lam[i] * lam[j] for i, j in _EDGES])
    return jnp.concatenate([corner, mid])


def allman_lst_field(xl, qm):
    """Six-node LST nodal displacements (6, 2) m of the Allman element, Eq. (A1).

    Parameters
    ----------
    xl : (3, 2) m local coordinates.
    qm : (3, 3) membrane DOFs per node (u, v, theta_z), m and rad.
    """
    uv, th = qm[:, :2], qm[:, 2]
    mids = []
    for i, j in _EDGES:
        dx, dy = xl[j] - xl[i]
        dth = th[j] - th[i]
        mids.append(0.5 * (uv[i] + uv[j]) + jnp.array([dy, -dx]) * dth / 8.0)
    return jnp.concatenate([uv, jnp.stack(mids)], axis=0)


def membrane_strain(xl, qm, lam):
    """Membrane strain (eps_xx, eps_yy, gamma_xy) of the Allman element at area coordinates ``lam``."""
    _, dL = triangle_geometry(xl)
    g = _quadratic_shape_gradients(lam, dL)  # (6, 2)
    uv = allman_lst_field(xl, qm)  # (6, 2)
    grad = uv.T @ g  # (2, 2): [[u_x, u_y], [v_x, v_y]]
    return jnp.array([grad[0, 0], grad[1, 1], grad[0, 1] + grad[1, 0]])


def _membrane_rotation_mismatch(xl, qm):
    """mean(theta_z) - omega_c, omega_c = (v_x - u_y)/2 of the LST field at the centroid."""
    _, dL = triangle_geometry(xl)
    g = _quadratic_shape_gradients(jnp.full(3, 1.0 / 3.0), dL)
    uv = allman_lst_field(xl, qm)
    grad = uv.T @ g
    return jnp.mean(qm[:, 2]) - 0.5 * (grad[1, 0] - grad[0, 1])


def membrane_stiffness_unit(xl, youngs_modulus, poisson_ratio):
    """(9, 9) Allman membrane stiffness per unit thickness, N/m^2... (times t gives N/m).

    DOF order (u1, v1, thz1, u2, v2, thz2, u3, v3, thz3). Includes the drilling penalty
    ``DRILL_PENALTY``. Multiply by the thickness t (m) for the stiffness.
    """
    area, _ = triangle_geometry(xl)
    d = plane_stress_matrix(youngs_modulus, poisson_ratio)
    q0 = jnp.zeros((3, 3))
    k = jnp.zeros((9, 9))
    for p in range(3):
        b = jax.jacfwd(lambda q, p=p: membrane_strain(xl, q, _QP[p]))(q0).reshape(3, 9)
        k = k + _QW[p] * area * b.T @ d @ b
    bd = jax.jacfwd(lambda q: _membrane_rotation_mismatch(xl, q))(q0).reshape(1, 9)
    shear_modulus = youngs_modulus / (2.0 * (1.0 + poisson_ratio))
    return k + DRILL_PENALTY * shear_modulus * area * bd.T @ bd


def dkt_rotation_field(xl, qb):
    """Six-node field of normal rotations beta (6, 2) of the DKT element, Eqs. (B1)-(B3).

    Parameters
    ----------
    xl : (3, 2) m local coordinates.
    qb : (3, 3) bending DOFs per node (w, theta_x, theta_y), m and rad.
    """
    w = qb[:, 0]
    beta = jnp.stack([qb[:, 2], -qb[:, 1]], axis=1)  # (3, 2), Eq. (B1)
    mids = []
    for i, j in _EDGES:
        e = xl[j] - xl[i]
        length = jnp.sqrt(e @ e)
        s = e / length
        n = jnp.array([s[1], -s[0]])
        bs_i, bs_j = beta[i] @ s, beta[j] @ s
        bn_i, bn_j = beta[i] @ n, beta[j] @ n
        bs_m = -1.5 * (w[j] - w[i]) / length - 0.25 * (bs_i + bs_j)  # (B2)
        bn_m = 0.5 * (bn_i + bn_j)  # (B3)
        mids.append(bs_m * s + bn_m * n)
    return jnp.concatenate([beta, jnp.stack(mids)], axis=0)


def dkt_curvature(xl, qb, lam):
    """Curvatures (kappa_xx, kappa_yy, 2 kappa_xy) in 1/m of the DKT element at area coordinates ``lam``."""
    _, dL = triangle_geometry(xl)
    g = _quadratic_shape_gradients(lam, dL)
    beta = dkt_rotation_field(xl, qb)
    grad = beta.T @ g  # [[bx_x, bx_y], [by_x, by_y]]
    return jnp.array([grad[0, 0], grad[1, 1], grad[0, 1] + grad[1, 0]])


def bending_stiffness_unit(xl, youngs_modulus, poisson_ratio):
    """(9, 9) DKT bending stiffness per unit t^3 (times t^3 gives N m).

    DOF order (w1, thx1, thy1, w2, thx2, thy2, w3, thx3, thy3); D_b = t^3 / 12 * D_plane_stress.
    """
    area, _ = triangle_geometry(xl)
    d = plane_stress_matrix(youngs_modulus, poisson_ratio) / 12.0
    q0 = jnp.zeros((3, 3))
    k = jnp.zeros((9, 9))
    for p in range(3):
        b = jax.jacfwd(lambda q, p=p: dkt_curvature(xl, q, _QP[p]))(q0).reshape(3, 9)
        k = k + _QW[p] * area * b.T @ d @ b
    return k


def translational_mass_unit(xl, density):
    """(3, 3) consistent mass of the linear (3-node) translation field per unit thickness, kg/m.

    M_ij = rho A (1 + delta_ij) / 12; the same matrix applies to each of the three translation
    components. Times t (m) gives kg.
    """
    area, _ = triangle_geometry(xl)
    return density * area / 12.0 * (jnp.ones((3, 3)) + jnp.eye(3))


def rotary_inertia_unit(xl, density):
    """() lumped rotary inertia per node per unit t^3, kg/m: rho A / 36 (times t^3 gives kg m^2).

    rho t^3/12 * A/3 on each rotation component of each node (also the drilling one, which keeps
    M non-singular; its value is immaterial for a thin shell).
    """
    area, _ = triangle_geometry(xl)
    return density * area / 36.0


def local_element_matrices(xl, youngs_modulus, poisson_ratio, density):
    """Geometry-only element matrices, scaled later by the element thickness.

    Returns
    -------
    km1 : (9, 9) membrane stiffness per unit t.
    kb1 : (9, 9) bending stiffness per unit t^3.
    mt1 : (3, 3) translational consistent mass per unit t.
    mr3 : () rotary inertia per node per unit t^3.
    """
    return (membrane_stiffness_unit(xl, youngs_modulus, poisson_ratio),
            bending_stiffness_unit(xl, youngs_modulus, poisson_ratio),
            translational_mass_unit(xl, density),
            rotary_inertia_unit(xl, density))


def local_stiffness(xl, thickness, youngs_modulus, poisson_ratio):
    """(18, 18) linear local shell stiffness, DOFs (u, v, w, thx, thy, thz) per node.

    Membrane part scales with t, bending with t^3.
    """
    km1 = membrane_stiffness_unit(xl, youngs_modulus, poisson_ratio)
    kb1 = bending_stiffness_unit(xl, youngs_modulus, poisson_ratio)
    k = jnp.zeros((18, 18))
    im, ib = MEMBRANE_DOFS, BENDING_DOFS
    k = k.at[jnp.ix_(im, im)].set(thickness * km1)
    k = k.at[jnp.ix_(ib, ib)].set(thickness**3 * kb1)
    return k


#: Positions of the membrane (u, v, thz) and bending (w, thx, thy) DOFs in the 18-vector.
MEMBRANE_DOFS = jnp.array([0, 1, 5, 6, 7, 11, 12, 13, 17])
BENDING_DOFS = jnp.array([2, 3, 4, 8, 9, 10, 14, 15, 16])


def surface_stresses(xl, q_local, thickness, youngs_modulus, poisson_ratio):
    """Plane stresses (2, 3) Pa at the centroid, bottom (z = -t/2) and top (z = +t/2) surfaces.

    Parameters
    ----------
    q_local : (3, 6) local deformational DOFs per node.
    """
    lam = jnp.full(3, 1.0 / 3.0)
    eps_m = membrane_strain(xl, q_local[:, jnp.array([0, 1, 5])], lam)
    kappa = dkt_curvature(xl, q_local[:, jnp.array([2, 3, 4])], lam)
    d = plane_stress_matrix(youngs_modulus, poisson_ratio)
    z = jnp.array([-0.5, 0.5]) * thickness
    eps = eps_m[None, :] + z[:, None] * kappa[None, :]
    return eps @ d.T


def von_mises(sigma):
    """Plane-stress von Mises stress (...,) Pa of stresses (..., 3) = (s_xx, s_yy, s_xy)."""
    sx, sy, txy = sigma[..., 0], sigma[..., 1], sigma[..., 2]
    return jnp.sqrt(jnp.maximum(sx**2 - sx * sy + sy**2 + 3.0 * txy**2, 0.0))
