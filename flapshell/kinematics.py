"""Prescribed flapping motion (paper Eq. 26) and the body -> inertial transforms.

The body frame (x, y, z) is attached to the wing root; it rotates about the inertial X axis
(the free-stream direction) by beta(t), and its origin sits ``root_offset`` from that axis
along body y. A body point r is at inertial position R_x(beta) (r + [0, root_offset, 0]);
the body angular velocity is beta_dot e_X. The mirror wing is the reflection Y -> -Y.
"""

from __future__ import annotations

import numpy as np

from flapshell.config import KinematicsConfig


def beta(t, kin: KinematicsConfig):
    """Flap angle in rad: beta_m (1 - exp(beta_o t^2)) sin(omega t) (paper Eq. 26)."""
    t = np.asarray(t, dtype=float)
    return kin.beta_m * (1.0 - np.exp(kin.beta_o * t**2)) * np.sin(kin.omega * t)


def beta_dot(t, kin: KinematicsConfig):
    """D beta / dt in rad/s (analytic derivative of Eq. 26)."""
    t = np.asarray(t, dtype=float)
    e = np.exp(kin.beta_o * t**2)
    w = kin.omega
    return kin.beta_m * (-2.0 * kin.beta_o * t * e * np.sin(w * t) + (1.0 - e) * w * np.cos(w * t))


def beta_ddot(t, kin: KinematicsConfig):
    """d^2 beta / dt^2 in rad/s^2 (analytic derivative of Eq. 26)."""
    t = np.asarray(t, dtype=float)
    e = np.exp(kin.beta_o * t**2)
    w, b = kin.omega, kin.beta_o
    de = 2.0 * b * t * e  # d e / dt
    dde = (2.0 * b + 4.0 * b**2 * t**2) * e
    s, c = np.sin(w * t), np.cos(w * t)
    return kin.beta_m * (-dde * s - 2.0 * de * w * c - (1.0 - e) * w**2 * s)


def rotation_x(angle: float) -> np.ndarray:
    """(3, 3) rotation matrix about the X axis by ``angle`` rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def body_to_inertial(points_body: np.ndarray, angle: float, root_offset: float) -> np.ndarray:
    """Inertial positions (..., 3) m of body points (..., 3) m at flap angle ``angle``."""
    p = np.asarray(points_body, dtype=float) + np.array([0.0, root_offset, 0.0])
    return p @ rotation_x(angle).T


def body_velocity_inertial(points_body: np.ndarray, angle: float, rate: float, root_offset: float,
                           deformation_rate_body: np.ndarray | None = None) -> np.ndarray:
    """Inertial velocity (..., 3) m/s of body points: Omega x r plus R v_def (rotation about X)."""
    r = body_to_inertial(points_body, angle, root_offset)
    omega = np.array([rate, 0.0, 0.0])
    v = np.cross(omega, r)
    if deformation_rate_body is not None:
        v = v + np.asarray(deformation_rate_body) @ rotation_x(angle).T
    return v


def mirror(points: np.ndarray) -> np.ndarray:
    """Reflection of inertial points (..., 3) about the X-Z plane (Y -> -Y): the mirror wing."""
    p = np.array(points, dtype=float, copy=True)
    p[..., 1] *= -1.0
    return p
