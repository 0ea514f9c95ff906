"""``ShellModel``: a triangle-mesh shell (geometry, material, thickness, clamps) over pure kernels.

The class holds parameters and precomputed, geometry-only arrays; every physical relation it
exposes is a pure function in :mod:`~flapshell.structure.assembly`,
:mod:`~flapshell.structure.corotational`, :mod:`~flapshell.structure.rotating` or
:mod:`~flapshell.structure.residuals`; the solvers take a model as their first argument
(:mod:`~flapshell.structure.statics`, :mod:`~flapshell.structure.dynamics`). Thickness is a
per-element input (the design variable): :meth:`ShellModel.with_thickness` returns a new model
that shares the precomputed arrays.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from flapshell.structure import assembly as asm
from flapshell.traced import stored_jit

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ShellMaterial:
    """Isotropic shell material (SI). Raises ValueError naming a field outside its range."""

    youngs_modulus: float
    poisson_ratio: float
    density: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.youngs_modulus) and self.youngs_modulus > 0):
            raise ValueError(f"youngs_modulus = {self.youngs_modulus!r} must be > 0 Pa")
        if not (-1.0 < self.poisson_ratio < 0.5):
            raise ValueError(f"poisson_ratio = {self.poisson_ratio!r} must lie in (-1, 0.5)")
        if not (np.isfinite(self.density) and self.density > 0):
            raise ValueError(f"density = {self.density!r} must be > 0 kg/m^3")


def node_dofs(nodes, components=range(6)) -> np.ndarray:
    """Global DOF indices (k,) of ``components`` (0..5 = u_x,u_y,u_z,psi_x,psi_y,psi_z) of ``nodes``."""
    nodes = np.asarray(nodes, dtype=np.int64).ravel()
    comps = np.asarray(list(components), dtype=np.int64)
    if comps.size and (comps.min() < 0 or comps.max() > 5):
        raise ValueError("components must lie in [0, 5]")
    return (6 * nodes[:, None] + comps[None, :]).ravel()


class ShellModel:
    """Corotational Allman + DKT shell on any triangle mesh.

    Parameters
    ----------
    nodes : (n_nodes, 3) m undeformed coordinates (the body frame for a flapping wing).
    triangles : (n_el, 3) int node indices.
    thickness : float or (n_el,) m, > 0.
    material : :class:`ShellMaterial`.
    clamped_dofs : (k,) int global DOFs fixed at zero (see :func:`node_dofs`).
    damping_alpha : 1/s, mass-proportional Rayleigh damping C = alpha M (paper: 20).
    """

    def __init__(self, nodes, triangles, thickness, material: ShellMaterial, clamped_dofs=(),
                 damping_alpha: float = 0.0, _data: asm.ElementData | None = None):
        self.nodes, self.triangles = asm.validate_mesh(nodes, triangles)
        self.thickness = asm.validate_thickness(thickness, self.triangles.shape[0])
        if not (np.isfinite(damping_alpha) and damping_alpha >= 0):
            raise ValueError(f"damping_alpha = {damping_alpha!r} must be >= 0 1/s")
        self.material = material
        self.damping_alpha = float(damping_alpha)
        self.clamped_dofs = np.unique(np.asarray(clamped_dofs, dtype=np.int64).ravel())
        self.free, self.full_to_free = asm.free_dof_map(self.n_nodes, self.clamped_dofs)
        self.pattern = asm.SparsePattern(self.triangles, self.n_nodes, self.free, self.full_to_free)
        self.data = _data if _data is not None else asm.element_data(
            self.nodes, self.triangles, material.youngs_modulus, material.poisson_ratio, material.density)
        self.tri_jax = jnp.asarray(self.triangles)

    # -- sizes and maps -------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return self.nodes.shape[0]

    @property
    def n_elements(self) -> int:
        """Number of triangle elements."""
        return self.triangles.shape[0]

    @property
    def n_dof(self) -> int:
        """Number of global DOFs, 6 per node."""
        return 6 * self.n_nodes

    @property
    def n_free(self) -> int:
        """Number of free (not clamped) DOFs."""
        return self.free.size

    def with_thickness(self, thickness) -> ShellModel:
        """A model identical but for the element thickness (shares precomputed arrays)."""
        return ShellModel(self.nodes, self.triangles, thickness, self.material, self.clamped_dofs,
                          self.damping_alpha, _data=self.data)

    def q_matrix(self) -> sp.csr_matrix:
        """(6 n_nodes, n_free) Q of paper Eq. (3)."""
        return asm.q_matrix(self.n_nodes, self.free)

    def to_free(self, x_full) -> np.ndarray:
        """(n_free,) free entries of a nodal array (n_nodes, 6) or full vector (6 n_nodes,)."""
        return np.asarray(x_full).reshape(-1)[self.free]

    def to_full(self, x_free) -> np.ndarray:
        """(n_nodes, 6) nodal array from free entries (clamped entries zero)."""
        out = np.zeros(self.n_dof)
        out[self.free] = np.asarray(x_free)
        return out.reshape(self.n_nodes, 6)

    # -- physics ---------------------------------------------------------------------------
    def internal_force(self, d_full) -> np.ndarray:
        """(n_nodes, 6) internal force P(d) (N, and N m per rad of rotation vector)."""
        return np.asarray(_internal_force_jit(self.data, self.tri_jax, jnp.asarray(d_full),
                                              jnp.asarray(self.thickness)))

    def tangent_stiffness(self, d_full) -> sp.csc_matrix:
        """(n_free, n_free) AD tangent dP/dd at d (n_nodes, 6)."""
        de = jnp.asarray(d_full)[self.tri_jax]
        _, ke = _forces_tangents_jit(self.data, de, jnp.asarray(self.thickness))
        return self.pattern.assemble(ke)

    def element_mass(self):
        """(n_el, 18, 18) element mass matrices (JAX)."""
        return asm.element_mass_matrices(self.data, jnp.asarray(self.thickness))

    def mass_matrix(self) -> sp.csc_matrix:
        """(n_free, n_free) consistent mass matrix M (free DOFs)."""
        return self.pattern.assemble(self.element_mass())

    def mass_matrix_full(self) -> sp.csc_matrix:
        """(6 n_nodes, 6 n_nodes) mass matrix over all DOFs."""
        full = np.arange(self.n_dof)
        pat = asm.SparsePattern(self.triangles, self.n_nodes, full, full)
        return pat.assemble(self.element_mass())

    def strain_energy(self, d_full) -> float:
        """Total strain energy in J at d (n_nodes, 6)."""
        return float(_strain_energy_jit(self.data, self.tri_jax, jnp.asarray(d_full),
                                        jnp.asarray(self.thickness)))

    def total_mass(self) -> float:
        """kg, sum of rho t A."""
        rho_area = np.asarray(self.data.mt1.sum(axis=(1, 2)))  # rho A per element
        return float(np.sum(rho_area * self.thickness))


_internal_force_jit = stored_jit(asm.internal_force, name="structure.internal_force")
# Compiled once per mesh size: the energy bookkeeping calls it at every step.
_strain_energy_jit = stored_jit(lambda data, tri, d, t: jnp.sum(asm.strain_energy(data, tri, d, t)),
                               name="structure.strain_energy")
_forces_tangents_jit = stored_jit(asm.element_forces_and_tangents, name="structure.forces_tangents")
