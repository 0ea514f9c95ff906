"""Element-independent corotational (EICR) triangle: internal force in global coordinates, pure JAX.

Kinematics (Rankin & Nour-Omid 1988; Felippa & Haugen, CMAME 194 (2005) 2285-2335):

* nodal DOFs d_i = (u_i, psi_i): translation (m) and the **total rotation vector** psi_i (rad)
  of node i, measured from the undeformed configuration in the (body) frame the mesh is
  given in; R_i = exp(hat(psi_i)) (Rodrigues).
* element frame E = [e1 e2 e3] from the current nodes: e1 along side 1-2, e3 the unit normal,
  e2 = e3 x e1; E0 the same frame of the undeformed element.
* deformational local DOFs: ubar_i = E^T (x_i - x_c) - E0^T (X_i - X_c) and
  thetabar_i = axial-log(E^T R_i E0) (Eq. C1), so any rigid motion (x -> Q x + c,
  R_i -> Q R_i) leaves them exactly zero.
* element strain energy U = 0.5 t qm^T Km1 qm + 0.5 t^3 qb^T Kb1 qb in the local DOFs
  (Allman + DKT, :mod:`flapshell.structure.elements`), and the internal force is its gradient
  f_e = dU/dd_e, so the tangent dF/dd = d^2U/dd^2 (from ``jax.jacfwd``) is exact and
  symmetric; geometric (stress) stiffness comes out of the differentiation of E(x).

Why total rotation vectors: they are additive, so Newmark / generalized-alpha updates and the
later discrete adjoint stay plain vector algebra, and every quantity is a smooth function of
(d, t) that JAX differentiates. The map is singular only at |psi| = 2 pi; rotations of a
flapping wing stay well below pi. For static load stepping through larger rotations (the
Sze end-moment roll-up) the static solver replaces psi by the equivalent vector of norm
2 pi - |psi| once |psi| > 1.5 pi, between load steps (:func:`canonical_rotation_vector`). The moment conjugate to psi is
T(psi)^T m (:func:`rotation_vector_moment`), equal to m for rotations about a fixed axis.

(C1) The deformational rotation vector of R_d = E^T R_i E0 is
     thetabar = atan2(|v|, c)/|v| v, v = axial(R_d - R_d^T)/2 = sin(theta) n,
     c = (tr R_d - 1)/2 = cos(theta): the exact logarithm for |theta| < pi, smooth at 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from flapshell.structure import elements as el

_SMALL = 1e-6  # below this theta^2, series expansions replace the closed forms


def hat(v):
    """(3, 3) skew matrix of v (3,): hat(v) w = v x w."""
    return jnp.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def axial(a):
    """(3,) axial vector of the skew part of a (3, 3): axial(hat(v)) = v."""
    return 0.5 * jnp.array([a[2, 1] - a[1, 2], a[0, 2] - a[2, 0], a[1, 0] - a[0, 1]])


def rotation_matrix(psi):
    """(3, 3) rotation matrix exp(hat(psi)) of a rotation vector psi (3,) rad (Rodrigues).

    Smooth (and safely differentiable) at psi = 0 through series for theta^2 < 1e-6.
    """
    t2 = psi @ psi
    small = t2 < _SMALL
    t2s = jnp.where(small, 1.0, t2)
    th = jnp.sqrt(t2s)
    a = jnp.where(small, 1.0 - t2 / 6.0 + t2**2 / 120.0, jnp.sin(th) / th)
    b = jnp.where(small, 0.5 - t2 / 24.0 + t2**2 / 720.0, (1.0 - jnp.cos(th)) / t2s)
    k = hat(psi)
    return jnp.eye(3) + a * k + b * (k @ k)


def rotation_tangent(psi):
    """(3, 3) T(psi) with hat(delta omega) R = delta R for delta psi: delta omega = T(psi) delta psi.

    T = I + (1 - cos th)/th^2 hat(psi) + (th - sin th)/th^3 hat(psi)^2 (spatial form).
    """
    t2 = psi @ psi
    small = t2 < _SMALL
    t2s = jnp.where(small, 1.0, t2)
    th = jnp.sqrt(t2s)
    b = jnp.where(small, 0.5 - t2 / 24.0 + t2**2 / 720.0, (1.0 - jnp.cos(th)) / t2s)
    c = jnp.where(small, 1.0 / 6.0 - t2 / 120.0 + t2**2 / 5040.0, (th - jnp.sin(th)) / (t2s * th))
    k = hat(psi)
    return jnp.eye(3) + b * k + c * (k @ k)


def rotation_vector_moment(psi, moment):
    """Generalized force (3,) conjugate to the rotation vector psi of a spatial moment (3,) N m.

    The virtual work m . delta omega = (T(psi)^T m) . delta psi.
    """
    return rotation_tangent(psi).T @ moment


def canonical_rotation_vector(psi, threshold=1.5 * 3.141592653589793):
    """Rotation vectors (..., 3) of the same rotations, re-expressed where |psi| > threshold.

    psi -> psi (1 - 2 pi / |psi|) (norm 2 pi - |psi| < pi, opposite sense) where
    |psi| > threshold (default 1.5 pi, which keeps the new vectors well inside the ball of
    radius pi). Used between static load steps only: it changes psi discontinuously, which a
    time integrator must not see.
    """
    psi = np.asarray(psi, dtype=float)
    n = np.linalg.norm(psi, axis=-1, keepdims=True)
    scale = np.where(n > threshold, 1.0 - 2.0 * np.pi / np.where(n > 0, n, 1.0), 1.0)
    return psi * scale


def _rotation_log(r):
    """Rotation vector (3,) of a rotation matrix with angle < pi, Eq. (C1).

    theta n = atan2(s, c) / s * v with v = axial(r) = sin(theta) n, s = |v|,
    c = (tr r - 1)/2 = cos(theta); the series of atan(x)/x (x = s/c) replaces it near s = 0.
    """
    v = axial(r)
    c = 0.5 * (jnp.trace(r) - 1.0)
    s2 = v @ v
    small = (s2 < _SMALL) & (c > 0.5)
    s2s = jnp.where(small, 1.0, s2)
    s = jnp.sqrt(s2s)
    x2 = s2 / (c * c)
    f = jnp.where(small, (1.0 - x2 / 3.0 + x2**2 / 5.0 - x2**3 / 7.0) / c, jnp.arctan2(s, c) / s)
    return f * v


def element_frame(x):
    """Corotated element frame of a triangle.

    Parameters
    ----------
    x : (3, 3) m nodal coordinates (rows are nodes).

    Returns
    -------
    frame : (3, 3) columns e1, e2, e3 (e3 the unit normal, right-handed with the node order).
    centroid : (3,) m.
    """
    a = x[1] - x[0]
    n = jnp.cross(a, x[2] - x[0])
    e1 = a / jnp.sqrt(a @ a)
    e3 = n / jnp.sqrt(n @ n)
    e2 = jnp.cross(e3, e1)
    return jnp.stack([e1, e2, e3], axis=1), jnp.mean(x, axis=0)


def local_coordinates(x_nodes):
    """(3, 2) m coordinates of the undeformed element in its own frame (centroid origin)."""
    frame, c = element_frame(x_nodes)
    return ((x_nodes - c) @ frame)[:, :2]


def deformational_dofs(x_nodes, d):
    """Local deformational DOFs (3, 6): (ubar (3), thetabar (3)) per node in the current frame.

    Parameters
    ----------
    x_nodes : (3, 3) m undeformed nodal coordinates X_e.
    d : (3, 6) nodal DOFs (u m, psi rad) in the same frame as X_e.
    """
    e0, c0 = element_frame(x_nodes)
    x = x_nodes + d[:, :3]
    e, c = element_frame(x)
    ubar = (x - c) @ e - (x_nodes - c0) @ e0  # (3, 3)
    rd = jax.vmap(lambda p: e.T @ rotation_matrix(p) @ e0)(d[:, 3:])  # (3, 3, 3)
    th = jax.vmap(_rotation_log)(rd)
    return jnp.concatenate([ubar, th], axis=1)


def strain_energy_local(q, thickness, km1, kb1):
    """Element strain energy (J) from local deformational DOFs q (3, 6) and unit matrices."""
    q = q.reshape(18)
    qm = q[el.MEMBRANE_DOFS]
    qb = q[el.BENDING_DOFS]
    return 0.5 * thickness * qm @ km1 @ qm + 0.5 * thickness**3 * qb @ kb1 @ qb


def element_energy_pre(x_nodes, d, thickness, km1, kb1):
    """Corotational element strain energy (J) with precomputed unit matrices (hot path)."""
    return strain_energy_local(deformational_dofs(x_nodes, d), thickness, km1, kb1)


def element_energy(x_nodes, d, thickness, youngs_modulus, poisson_ratio):
    """Corotational element strain energy (J).

    Parameters
    ----------
    x_nodes : (3, 3) m undeformed coordinates X_e.
    d : (3, 6) nodal DOFs (translations m, rotation vectors rad).
    thickness : () m.
    youngs_modulus : Pa. poisson_ratio : -.
    """
    xl = local_coordinates(x_nodes)
    km1 = el.membrane_stiffness_unit(xl, youngs_modulus, poisson_ratio)
    kb1 = el.bending_stiffness_unit(xl, youngs_modulus, poisson_ratio)
    return element_energy_pre(x_nodes, d, thickness, km1, kb1)


def element_force(x_nodes, d, thickness, youngs_modulus, poisson_ratio):
    """(18,) corotational internal force f_e = dU/dd_e in the mesh frame (N and N m per rad).

    Order (u1, psi1, u2, psi2, u3, psi3). The tangent is ``jax.jacfwd`` of this function.
    """
    g = jax.grad(element_energy, argnums=1)(x_nodes, d, thickness, youngs_modulus, poisson_ratio)
    return g.reshape(18)


def element_force_pre(x_nodes, d, thickness, km1, kb1):
    """(18,) internal force with precomputed unit matrices (same as :func:`element_force`)."""
    return jax.grad(element_energy_pre, argnums=1)(x_nodes, d, thickness, km1, kb1).reshape(18)


def element_tangent_pre(x_nodes, d, thickness, km1, kb1):
    """(18, 18) tangent d f_e / d d_e by forward-mode AD of :func:`element_force_pre`.

    The reference form (``jax.jacfwd`` of the ``jax.grad`` force, 18 directions through the
    whole element); the solvers use the equal, cheaper :func:`element_force_tangent_pre`.
    """
    jac = jax.jacfwd(element_force_pre, argnums=1)(x_nodes, d, thickness, km1, kb1)
    return jac.reshape(18, 18)


def _exp2(a):
    """I + hat(a) + hat(a)^2 / 2: exp(hat(a)) to second order (value and first two derivatives at a = 0)."""
    k = hat(a)
    return jnp.eye(3) + k + 0.5 * (k @ k)


def element_force_tangent_pre(x_nodes, d, thickness, km1, kb1):
    """Internal force (18,) and tangent (18, 18) of one element, the AD Hessian by the chain rule
    (:func:`element_tangent_parts` with the stresses of ``d``).
    """
    f, k_t, _, _ = element_tangent_parts(x_nodes, d, thickness, km1, kb1)
    return f, k_t


def element_tangent_parts(x_nodes, d, thickness, km1, kb1, q_stress=None):
    """Internal force (18,), tangent (18, 18), local deformational DOFs q (18,) and their
    Jacobian J = dq/dd (18, 18) of one element; the AD Hessian by the chain rule.

    Equal (to round-off) to :func:`element_force_pre` and :func:`element_tangent_pre` (the
    ``jax.jacfwd`` of the force, 18 directions through the whole element), at a fraction of
    its cost (docs/performance.md, "Structure"). With q(d) the local deformational DOFs (18; per node
    (ubar_i, thetabar_i)), K the local stiffness (t Km1 on the membrane, t^3 Kb1 on the
    bending DOFs) and g = K q:

        f = J^T g,   K_T = J^T K J + sum_k g_k d^2 q_k / dd^2,   J = dq/dd,

    and the second-order term is split by what each part of q depends on:

    * ubar(u) depends on the 9 translations only: Hessian H_u of g_u . ubar (9 directions).
    * thetabar_i depends on the translations only through the element frame E, a rotation:
      near the current configuration E(x) = E_c exp(hat(alpha(x))), E_c the current frame
      (held fixed), alpha = 0 at x. The rotation vector enters through R(psi_i + delta) =
      exp(hat(w(delta))) R(psi_i), w the spatial spin. So E^T R E0 = exp(-hat a) exp(hat b) Z0
      with a = alpha, b = E_c^T w, Z0 = E_c^T R(psi_i) E0, and (Baker-Campbell-Hausdorff)
      exp(-hat a) exp(hat b) = exp(hat c) + O(3), c = b - a - (a x b)/2. So
      thetabar_i = L_i(c), L_i(c) = log(exp(hat c) Z0): a function of 3 variables.
    * Second order (gamma = dL/dc^T g_theta,i, B = E_c^T dw/ddelta, H_c the Hessian of
      g_theta,i . L_i): d^2/da^2 = H_c, d^2/da ddelta = -H_c B + hat(gamma) B / 2,
      d^2/ddelta^2 = B^T H_c B + Hessian of (E_c gamma) . w; the a-terms reach the
      translations through dalpha/du, plus the Hessian of lambda . alpha(u),
      lambda = -sum_i gamma_i (folded into H_u).

    Each Jacobian and Hessian is ``jax.jacfwd`` / ``jax.hessian`` of one of these small
    functions (3 or 9 inputs). Only first and second derivatives at the current point enter,
    so the second-order-exact forms alpha = axial(E_c^T E), w = axial(R(psi + delta) R^T) and
    exp(hat c) = I + hat c + hat(c)^2/2 are used: the result is exact at ``d`` (tests hold the
    assembled Newton matrix to ``jax.jacfwd`` of the residual). It is a value at ``d``, not a
    function to differentiate once more with respect to ``d`` (E_c is held fixed); it is
    differentiable with respect to the thickness.

    ``q_stress`` (18,), if given, replaces q in the local forces g = K q of the second-order
    term only: the tangent of the mixed-integration-point Newton iteration, in which the local
    stresses are unknowns of their own (:mod:`flapshell.structure.dynamics`). The force ``f``
    is always that of ``d``.
    """
    u, psi = d[:, :3], d[:, 3:]
    e0, c0 = element_frame(x_nodes)
    ub0 = (x_nodes - c0) @ e0
    ec = jax.lax.stop_gradient(element_frame(x_nodes + u)[0])
    ec_t = ec.T

    def ubar_alpha(uu):
        x = x_nodes + uu
        e, c = element_frame(x)
        ub, al = (x - c) @ e - ub0, axial(ec_t @ e)
        return (ub, al), ub

    def theta_parts(p):
        r = rotation_matrix(p)
        z0 = ec_t @ r @ e0

        def log_c(c):
            th = _rotation_log(_exp2(c) @ z0)
            return th, th

        def spin(dl):
            return axial(rotation_matrix(p + dl) @ r.T)

        lc, th = jax.jacfwd(log_c, has_aux=True)(zero)
        return th, lc, ec_t @ jax.jacfwd(spin)(zero), log_c, spin

    zero = jnp.zeros(3)
    (j_ub, j_al), ub = jax.jacfwd(ubar_alpha, has_aux=True)(u)  # (3, 3, 3, 3), (3, 3, 3)
    th, lc, bm = jax.vmap(lambda p: theta_parts(p)[:3])(psi)
    j_ta, j_tp = -lc, jnp.einsum("iab,ibc->iac", lc, bm)
    j_al = j_al.reshape(3, 9)
    eye3 = jnp.eye(3)
    # J (q node i, comp a | d node j, comp b), q = (ubar, thetabar), d = (u, psi) per node
    j_thu = jnp.einsum("iab,bjc->iajc", j_ta, j_al.reshape(3, 3, 3))
    j_thp = jnp.einsum("iab,ij->iajb", j_tp, eye3)
    jac = jnp.concatenate([jnp.concatenate([j_ub, jnp.zeros((3, 3, 3, 3))], axis=3),
                           jnp.concatenate([j_thu, j_thp], axis=3)], axis=1).reshape(18, 18)
    q = jnp.concatenate([ub, th], axis=1).reshape(18)
    jm, jb = jac[el.MEMBRANE_DOFS], jac[el.BENDING_DOFS]
    km, kb = thickness * km1, thickness**3 * kb1
    gm, gb = km @ q[el.MEMBRANE_DOFS], kb @ q[el.BENDING_DOFS]
    f = jm.T @ gm + jb.T @ gb
    if q_stress is not None:
        gm, gb = km @ q_stress[el.MEMBRANE_DOFS], kb @ q_stress[el.BENDING_DOFS]
    g = jnp.zeros(18).at[el.MEMBRANE_DOFS].set(gm).at[el.BENDING_DOFS].set(gb).reshape(3, 6)
    k_mat = jm.T @ km @ jm + jb.T @ kb @ jb
    g_u, g_t = g[:, :3], g[:, 3:]
    lam = jnp.einsum("iab,ia->b", j_ta, g_t)

    def s_u(uu):
        ub_, al = ubar_alpha(uu)[0]
        return jnp.sum(g_u * ub_) + lam @ al

    def node_hessians(p, gi):
        _, lc_i, b_i, log_c, spin = theta_parts(p)
        gam = lc_i.T @ gi
        h_c = jax.hessian(lambda c: gi @ log_c(c)[0])(zero)
        h_w = jax.hessian(lambda dl: (ec @ gam) @ spin(dl))(zero)
        h_ap = -h_c @ b_i + 0.5 * hat(gam) @ b_i
        return h_c, h_ap, b_i.T @ h_c @ b_i + h_w

    h_uu = jax.hessian(s_u)(u).reshape(9, 9)
    h_aa, h_ap, h_pp = jax.vmap(node_hessians)(psi, g_t)
    h_uu = (h_uu + j_al.T @ jnp.sum(h_aa, axis=0) @ j_al).reshape(3, 3, 3, 3)
    h_up = jnp.einsum("am,iab->mib", j_al, h_ap).reshape(3, 3, 3, 3)
    h_pp = jnp.einsum("iab,ij->iajb", h_pp, eye3)
    k_geo = jnp.concatenate([jnp.concatenate([h_uu, h_up], axis=3),
                             jnp.concatenate([jnp.transpose(h_up, (2, 3, 0, 1)), h_pp], axis=3)],
                            axis=1).reshape(18, 18)
    return f, k_mat + k_geo, q, jac

