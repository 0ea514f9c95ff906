"""Sparse assembly, free-DOF map (paper Eq. 3's Q), input validation, global AD tangent vs FD."""

import numpy as np
import pytest

from flapshell.structure import assembly as asm
from flapshell.structure.plates import rectangle_mesh


def test_sparse_pattern_equals_dense_scatter():
    """Bincount assembly into the fixed CSC pattern equals a dense element loop."""
    nodes, tri = rectangle_mesh(1.0, 0.5, 3, 2)
    free, f2f = asm.free_dof_map(nodes.shape[0], np.arange(6))
    pat = asm.SparsePattern(tri, nodes.shape[0], free, f2f)
    ke = np.random.default_rng(0).normal(size=(tri.shape[0], 18, 18))
    dense = np.zeros((6 * nodes.shape[0],) * 2)
    for e, dofs in enumerate(asm.element_dofs(tri)):
        dense[np.ix_(dofs, dofs)] += ke[e]
    np.testing.assert_allclose(pat.assemble(ke).toarray(), dense[np.ix_(free, free)], atol=1e-12)


def test_q_matrix_restores_clamped_zeros():
    """u_full = Q u_free with clamped rows zero (paper Eq. 3)."""
    free, _ = asm.free_dof_map(4, [0, 1, 2, 9])
    q = asm.q_matrix(4, free)
    u = q @ np.arange(1.0, free.size + 1)
    assert np.all(u[[0, 1, 2, 9]] == 0) and np.all(u[free] == np.arange(1.0, free.size + 1))


@pytest.mark.parametrize("bad", [-1e-3, 0.0, np.nan])
def test_bad_thickness_raises(bad):
    with pytest.raises(ValueError, match="thickness"):
        asm.validate_thickness(np.array([1e-3, bad]), 2)


def test_bad_mesh_raises():
    with pytest.raises(ValueError, match="nodes"):
        asm.validate_mesh(np.zeros((3, 2)), np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="triangles"):
        asm.validate_mesh(np.eye(3), np.array([[0, 1, 5]]))
    with pytest.raises(ValueError, match="clamped_dofs"):
        asm.free_dof_map(2, [12])


def test_global_ad_tangent_matches_finite_differences():
    """Assembled AD tangent vs central differences of the assembled internal force (wing mesh)."""
    from flapshell.verification.structure import ad_tangent_fd_error

    assert ad_tangent_fd_error() < 1e-6
