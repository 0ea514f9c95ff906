"""Post-processing: strain energy, kinetic energy (rigid / deformational), surface von Mises stress.

All functions are pure (JAX where noted) over a :class:`~flapshell.structure.model.ShellModel`'s
arrays and nodal states (n_nodes, 6).

Kinetic energy in a frame rotating with Omega about a point at offset o (body components):
the inertial velocity of the translation field is V = u_t + Omega x (X + u + o), so

    T = 1/2 V^T M_t V + 1/2 psi_t^T M_r psi_t,
    T_rigid = 1/2 (Omega x (X + o))^T M_t (Omega x (X + o))     (undeformed wing, frame motion),
    T_def = 1/2 u_t^T M u_t                                     (deformation rates, all DOFs),

and T - T_rigid - T_def is the coupling part (reported separately).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from flapshell.structure import corotational as cr
from flapshell.structure import elements as el
from flapshell.traced import stored_jit


def strain_energy(model, d) -> float:
    """Total strain energy (J) at d (n_nodes, 6)."""
    return model.strain_energy(d)


def _mass_products(model):
    return model.mass_matrix_full()


def kinetic_energies(model, d, v, omega=(0.0, 0.0, 0.0), offset=(0.0, 0.0, 0.0), mass_full=None) -> dict:
    """Kinetic energies (J): total, rigid, deformational, coupling.

    Parameters
    ----------
    d, v : (n_nodes, 6) DOFs and rates (body frame).
    omega : (3,) rad/s body angular velocity of the frame. offset : (3,) m.
    mass_full : optional precomputed :meth:`ShellModel.mass_matrix_full`.
    """
    m = model.mass_matrix_full() if mass_full is None else mass_full
    w = np.asarray(omega, dtype=float)
    r = model.nodes + np.asarray(d)[:, :3] + np.asarray(offset, dtype=float)
    r0 = model.nodes + np.asarray(offset, dtype=float)
    vel = np.array(v, dtype=float)
    vt = vel.copy()
    vt[:, :3] += np.cross(w, r)
    vr = np.zeros_like(vel)
    vr[:, :3] = np.cross(w, r0)
    total = 0.5 * vt.ravel() @ (m @ vt.ravel())
    rigid = 0.5 * vr.ravel() @ (m @ vr.ravel())
    deform = 0.5 * vel.ravel() @ (m @ vel.ravel())
    return {"total": float(total), "rigid": float(rigid), "deformational": float(deform),
            "coupling": float(total - rigid - deform)}


def element_surface_von_mises(x_el, de, t, e, nu):
    """(2,) Pa von Mises stress of one element at its centroid, bottom and top surface (JAX)."""
    q = cr.deformational_dofs(x_el, de)
    xl = cr.local_coordinates(x_el)
    s = el.surface_stresses(xl, q, t, e, nu)
    return el.von_mises(s)  # (2,) bottom, top


_von_mises_all = stored_jit(jax.vmap(element_surface_von_mises, in_axes=(0, 0, 0, None, None)),
                            name="structure.von_mises")


def von_mises_surfaces(model, d) -> np.ndarray:
    """(n_el, 2) Pa von Mises stress at the element centroid, bottom (z = -t/2) and top (+t/2).

    Stresses from the corotated local strains eps(z) = eps_m + z kappa (plane stress).
    """
    de = jnp.asarray(d)[model.tri_jax]
    return np.asarray(_von_mises_all(model.data.x_el, de, jnp.asarray(model.thickness),
                                     model.material.youngs_modulus, model.material.poisson_ratio))


def von_mises_history(model, history) -> np.ndarray:
    """(n_t, n_el) Pa surface von Mises stress per step (the larger of bottom and top).

    ``history`` is the (n_t, n_nodes, 6) DOF history.
    """
    return np.stack([von_mises_surfaces(model, d).max(axis=1) for d in history])


def peak_of(vm) -> tuple[np.ndarray, float, int]:
    """Peak over time of a :func:`von_mises_history` ``vm`` (n_t, n_el).

    Returns
    -------
    per_element : (n_el,) Pa maximum over time and both surfaces.
    peak : Pa overall maximum. step : time index (into ``vm``) of the peak.
    """
    k = int(np.argmax(vm.max(axis=1)))
    return vm.max(axis=0), float(vm.max()), k


def peak_von_mises(model, history) -> tuple[np.ndarray, float, int]:
    """Peak over time of the surface von Mises stress of a DOF history (n_t, n_nodes, 6):
    ``peak_of(von_mises_history(model, history))``.
    """
    return peak_of(von_mises_history(model, history))
