"""Mesh-level kernels: gather/scatter, vmapped element forces and AD tangents, sparse assembly.

Global DOF numbering: node n owns DOFs 6 n + (0..5) = (u_x, u_y, u_z, psi_x, psi_y, psi_z).
Full nodal arrays have shape (n_nodes, 6). The free-DOF map (paper Eq. 3's Q matrix) selects
the unclamped DOFs: ``u_full = Q u_free``, clamped entries zero.

Element matrices (n_el, 18, 18) come from ``jax.jacfwd`` of the element force, vmapped; they
are summed into a fixed CSC pattern of the free DOFs by one ``np.bincount`` with a
precomputed index map (:class:`SparsePattern`), so no Python loop runs over elements.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from flapshell.structure import corotational as cr
from flapshell.structure import elements as el
from flapshell.traced import register_pytree, stored_jit


@register_pytree
class ElementData(NamedTuple):
    """Geometry-only element arrays (JAX), scaled by the thickness where used.

    x_el : (n_el, 3, 3) m undeformed nodal coordinates.
    km1, kb1 : (n_el, 9, 9) membrane stiffness per unit t, bending stiffness per unit t^3.
    mt1 : (n_el, 3, 3) translational consistent mass per unit t.
    mr3 : (n_el,) nodal rotary inertia per unit t^3.
    """

    x_el: jax.Array
    km1: jax.Array
    kb1: jax.Array
    mt1: jax.Array
    mr3: jax.Array


def validate_mesh(nodes, triangles) -> tuple[np.ndarray, np.ndarray]:
    """Check shapes and indices of a triangle mesh; return float / int copies.

    Raises
    ------
    ValueError
        naming ``nodes`` or ``triangles`` when the shape or an index is invalid, or when a
        triangle is degenerate.
    """
    nodes = np.asarray(nodes, dtype=float)
    triangles = np.asarray(triangles)
    if nodes.ndim != 2 or nodes.shape[1] != 3 or nodes.shape[0] < 3:
        raise ValueError(f"nodes must have shape (n_nodes >= 3, 3), got {nodes.shape}")
    if triangles.ndim != 2 or triangles.shape[1] != 3 or triangles.shape[0] < 1:
        raise ValueError(f"triangles must have shape (n_tri >= 1, 3), got {triangles.shape}")
    if not np.issubdtype(triangles.dtype, np.integer):
        raise ValueError("triangles must hold integer node indices")
    if triangles.min() < 0 or triangles.max() >= nodes.shape[0]:
        raise ValueError(f"triangles must index nodes in [0, {nodes.shape[0] - 1}]")
    p = nodes[triangles]
    area2 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    scale = np.max(np.ptp(nodes, axis=0))
    if np.any(area2 <= 1e-12 * scale**2):
        raise ValueError(f"triangles {np.flatnonzero(area2 <= 1e-12 * scale**2)[:5]} are degenerate")
    return nodes, triangles.astype(np.int64)


def validate_thickness(thickness, n_el: int) -> np.ndarray:
    """(n_el,) float thickness; ValueError naming ``thickness`` unless all are finite and > 0."""
    t = np.asarray(thickness, dtype=float)
    if t.ndim == 0:
        t = np.full(n_el, float(t))
    if t.shape != (n_el,):
        raise ValueError(f"thickness must be a scalar or have shape ({n_el},), got {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(t <= 0.0):
        raise ValueError("thickness must be finite and > 0 m in every element")
    return t


@stored_jit(name="structure.element_data")
def _element_data(x_el, youngs_modulus, poisson_ratio, density) -> ElementData:
    xl = jax.vmap(cr.local_coordinates)(x_el)
    km1, kb1, mt1, mr3 = jax.vmap(el.local_element_matrices, in_axes=(0, None, None, None))(
        xl, youngs_modulus, poisson_ratio, density)
    return ElementData(x_el, km1, kb1, mt1, mr3)


def element_data(nodes, triangles, youngs_modulus, poisson_ratio, density) -> ElementData:
    """Precompute :class:`ElementData` for a mesh (vmapped over elements, compiled once per
    mesh size: op by op it costs seconds at the start of every run).
    """
    x_el = jnp.asarray(np.asarray(nodes)[np.asarray(triangles)])
    return _element_data(x_el, float(youngs_modulus), float(poisson_ratio), float(density))


def element_dofs(triangles) -> np.ndarray:
    """(n_el, 18) global DOF indices of each element, node-major."""
    tri = np.asarray(triangles)
    return (6 * tri[:, :, None] + np.arange(6)[None, None, :]).reshape(-1, 18)


def gather(d_full, triangles):
    """(n_el, 3, 6) element DOFs from nodal (n_nodes, 6) values (JAX)."""
    return d_full[triangles]


def scatter(fe, triangles, n_nodes: int):
    """(n_nodes, 6) nodal sums of element vectors fe (n_el, 18) (JAX, differentiable)."""
    return jax.ops.segment_sum(fe.reshape(-1, 6), jnp.asarray(triangles).reshape(-1), num_segments=n_nodes)


def element_mass_matrices(data: ElementData, thickness):
    """(n_el, 18, 18) consistent element mass, kg (translations) and kg m^2 (rotations).

    Translations: linear-field consistent mass rho t A (1 + delta_ij)/12 for each component;
    rotations: lumped rotary inertia rho t^3 A / 36 per component (see
    :func:`flapshell.structure.elements.rotary_inertia_unit`).
    """
    t = jnp.asarray(thickness)
    mt = data.mt1 * t[:, None, None]  # (n_el, 3, 3)
    mr = data.mr3 * t**3  # (n_el,)
    sel_t = jnp.zeros((6, 6)).at[:3, :3].set(jnp.eye(3))
    sel_r = jnp.zeros((6, 6)).at[3:, 3:].set(jnp.eye(3))
    m = jnp.einsum("eab,ij->eaibj", mt, sel_t) + jnp.einsum("e,ab,ij->eaibj", mr, jnp.eye(3), sel_r)
    return m.reshape(-1, 18, 18)


def internal_force(data: ElementData, triangles, d_full, thickness):
    """(n_nodes, 6) assembled corotational internal force P(d) (N, N m per rad), pure JAX."""
    de = gather(d_full, triangles)
    fe = jax.vmap(cr.element_force_pre)(data.x_el, de, thickness, data.km1, data.kb1)
    return scatter(fe, triangles, d_full.shape[0])


def element_forces_and_tangents(data: ElementData, de, thickness):
    """Element forces (n_el, 18) and AD tangents (n_el, 18, 18), vmapped over elements.

    The forces are :func:`~flapshell.structure.corotational.element_force_pre` (``jax.grad``
    of the energy, the same as in the residual); the tangents come from
    :func:`~flapshell.structure.corotational.element_force_tangent_pre` (the AD Hessian by
    the chain rule through the element frame; equal to ``jax.jacfwd`` of the force to
    round-off, about 2-3x cheaper). Callers that use only the tangents pay only for them.
    """
    fe = jax.vmap(cr.element_force_pre)(data.x_el, de, thickness, data.km1, data.kb1)
    _, ke = jax.vmap(cr.element_force_tangent_pre)(data.x_el, de, thickness, data.km1, data.kb1)
    return fe, ke


def element_tangent_parts(data: ElementData, de, thickness, q_stress=None):
    """Element tangents (n_el, 18, 18), local deformational DOFs q (n_el, 18) and their
    Jacobians dq/dd (n_el, 18, 18), vmapped over elements
    (:func:`~flapshell.structure.corotational.element_tangent_parts`; ``q_stress`` (n_el, 18):
    the local deformations whose stresses enter the geometric stiffness, default q).
    """
    axes = (0, 0, 0, 0, 0, None if q_stress is None else 0)
    _, ke, q, jac = jax.vmap(cr.element_tangent_parts, in_axes=axes)(data.x_el, de, thickness, data.km1,
                                                                      data.kb1, q_stress)
    return ke, q, jac


def strain_energy(data: ElementData, triangles, d_full, thickness):
    """(n_el,) element strain energies in J (pure JAX)."""
    de = gather(d_full, triangles)
    return jax.vmap(cr.element_energy_pre)(data.x_el, de, thickness, data.km1, data.kb1)


def free_dof_map(n_nodes: int, clamped_dofs) -> tuple[np.ndarray, np.ndarray]:
    """Free DOF indices and the full -> free index map (-1 for clamped DOFs).

    Parameters
    ----------
    clamped_dofs : (k,) int global DOF indices in [0, 6 n_nodes).
    """
    n = 6 * n_nodes
    c = np.unique(np.asarray(clamped_dofs, dtype=np.int64).ravel())
    if c.size and (c.min() < 0 or c.max() >= n):
        raise ValueError(f"clamped_dofs must lie in [0, {n - 1}]")
    mask = np.ones(n, dtype=bool)
    mask[c] = False
    free = np.flatnonzero(mask)
    full_to_free = -np.ones(n, dtype=np.int64)
    full_to_free[free] = np.arange(free.size)
    return free, full_to_free


def q_matrix(n_nodes: int, free: np.ndarray) -> sp.csr_matrix:
    """(6 n_nodes, n_free) sparse Q of paper Eq. (3): u_full = Q u_free (clamped rows zero)."""
    n = 6 * n_nodes
    return sp.csr_matrix((np.ones(free.size), (free, np.arange(free.size))), shape=(n, free.size))


class SparsePattern:
    """Fixed CSC pattern of the free-free block of element-assembled matrices.

    Built once per mesh and clamp set; :meth:`assemble` sums element matrices into it with
    a single ``np.bincount`` (no Python loop over elements).
    """

    def __init__(self, triangles, n_nodes: int, free: np.ndarray, full_to_free: np.ndarray):
        edofs = element_dofs(triangles)  # (n_el, 18)
        n_free = free.size
        fr = full_to_free[edofs]  # (n_el, 18)
        rows = np.broadcast_to(fr[:, :, None], (fr.shape[0], 18, 18)).reshape(-1)
        cols = np.broadcast_to(fr[:, None, :], (fr.shape[0], 18, 18)).reshape(-1)
        self.mask = (rows >= 0) & (cols >= 0)
        key = cols[self.mask] * n_free + rows[self.mask]
        ukey, self.inverse = np.unique(key, return_inverse=True)
        self.indices = (ukey % n_free).astype(np.int32)
        col = ukey // n_free
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(col, minlength=n_free))]).astype(np.int32)
        self.nnz = ukey.size
        self.n_free = n_free

    def assemble(self, element_matrices) -> sp.csc_matrix:
        """(n_free, n_free) CSC sum of element matrices (n_el, 18, 18) restricted to free DOFs."""
        vals = np.asarray(element_matrices).reshape(-1)[self.mask]
        data = np.bincount(self.inverse, weights=vals, minlength=self.nnz)
        return sp.csc_matrix((data, self.indices.copy(), self.indptr.copy()), shape=(self.n_free, self.n_free))
