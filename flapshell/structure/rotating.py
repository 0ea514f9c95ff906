"""Inertial loads of a rotating body frame (the flapping wing root frame), pure JAX.

The structure is written in a body frame that rotates with angular velocity Omega(t) (body
components) about a fixed point; a body point at r = X + u (relative to the body origin) sits
at r + o from that point, o the body-frame offset of the body origin (flapping wing: the
root is ``root_offset`` along body y from the inertial X axis). Its inertial acceleration in
body components is (e.g. Géradin & Cardona, Flexible Multibody Dynamics, 2001, ch. 5;
Cook et al., Concepts and Applications of FEA, section 11.14)

    a = u_tt + 2 Omega x u_t + Omega_t x (r + o) + Omega x (Omega x (r + o)).

With the consistent translational mass M_t (the linear-field mass of each triangle, applied
to each component) the frame terms enter the residual as

    r_frame = M_t [ (W W + W_t)(X + u + o) + 2 W u_t ],  W = hat(Omega), W_t = hat(Omega_t)

(Euler: W_t, centrifugal: W W, Coriolis: 2 W u_t). Their exact linearization is
d r_frame / d u = M_t (x) (W W + W_t) (W W is negative semi-definite: spin softening) and
d r_frame / d u_t = M_t (x) 2 W (skew: gyroscopic). The rotary inertia of the thin shell
(rho t^3/12) is not given frame terms: relative to the translational terms they are of order
(t / element size)^2.

The flapping motion of the paper: Omega = beta_dot(t) e_x, Omega_t = beta_ddot(t) e_x
(paper Eq. 26; :mod:`flapshell.kinematics`).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from flapshell.kinematics import beta_ddot, beta_dot
from flapshell.structure.corotational import hat


def frame_matrix(omega, omega_dot):
    """(3, 3) A = hat(Omega) hat(Omega) + hat(Omega_t), 1/s^2."""
    w = hat(omega)
    return w @ w + hat(omega_dot)


def element_frame_residual(mt, x_el, u_el, v_el, omega, omega_dot, offset):
    """(3, 3) per-node frame inertia terms M_t[(WW + W_t)(X + u + o) + 2 W u_t] of one element, N.

    Parameters
    ----------
    mt : (3, 3) kg translational consistent mass of the element.
    x_el, u_el, v_el : (3, 3) undeformed positions (m), displacements (m), velocities (m/s).
    omega, omega_dot : (3,) body angular velocity (rad/s) and acceleration (rad/s^2).
    offset : (3,) m body-frame position of the body origin relative to the rotation centre.
    """
    a = frame_matrix(omega, omega_dot)
    w = hat(omega)
    acc = (x_el + u_el + offset) @ a.T + 2.0 * v_el @ w.T  # (3 nodes, 3)
    return mt @ acc


def element_frame_matrices(mt, omega, omega_dot):
    """Element blocks (18, 18) of d r_frame / d u (stiffness-like) and d r_frame / d u_t (gyroscopic).

    Only the translation slots are non-zero: M_t (x) (WW + W_t) and M_t (x) 2W.
    """
    a = frame_matrix(omega, omega_dot)
    g = 2.0 * hat(omega)
    sel = jnp.zeros((6, 3)).at[:3, :3].set(jnp.eye(3))
    ka = jnp.einsum("ab,pi,ij,qj->apbq", mt, sel, a, sel).reshape(18, 18)
    kg = jnp.einsum("ab,pi,ij,qj->apbq", mt, sel, g, sel).reshape(18, 18)
    return ka, kg


@dataclass(frozen=True)
class FrameMotion:
    """Prescribed rotation of the body frame about a fixed point.

    Attributes
    ----------
    omega : callable t -> (3,) body angular velocity, rad/s.
    omega_dot : callable t -> (3,) body angular acceleration, rad/s^2.
    offset : (3,) m position of the body origin relative to the rotation centre (body frame).
    """

    omega: object
    omega_dot: object
    offset: tuple = (0.0, 0.0, 0.0)

    def rates(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(Omega, Omega_t) at time t as float arrays (3,)."""
        return (np.asarray(self.omega(t), dtype=float).reshape(3),
                np.asarray(self.omega_dot(t), dtype=float).reshape(3))


def constant_spin(omega, offset=(0.0, 0.0, 0.0)) -> FrameMotion:
    """A frame spinning at a constant body angular velocity ``omega`` (3,) rad/s."""
    w = tuple(float(x) for x in np.asarray(omega, dtype=float).reshape(3))
    return FrameMotion(omega=lambda t: w, omega_dot=lambda t: (0.0, 0.0, 0.0),
                       offset=tuple(float(x) for x in offset))


def flapping_frame(kinematics, root_offset: float) -> FrameMotion:
    """The paper's flapping frame: rotation beta(t) about body/inertial x (paper Eq. 26, Fig. 1).

    Parameters
    ----------
    kinematics : :class:`flapshell.config.KinematicsConfig`.
    root_offset : m, distance of the wing root from the flapping axis (along body y).
    """
    def omega(t):
        return (float(beta_dot(t, kinematics)), 0.0, 0.0)

    def omega_dot(t):
        return (float(beta_ddot(t, kinematics)), 0.0, 0.0)

    return FrameMotion(omega=omega, omega_dot=omega_dot, offset=(0.0, float(root_offset), 0.0))
