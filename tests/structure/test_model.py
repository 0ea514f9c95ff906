"""ShellModel orchestration: validation and the linear cantilever (beam theory, nu = 0)."""

import pytest

from flapshell.structure.model import ShellMaterial, ShellModel, node_dofs
from flapshell.structure.plates import rectangle_mesh
from flapshell.verification.structure import BEAM_EIGENVALUES, linear_cantilever


def test_material_and_model_validation():
    with pytest.raises(ValueError, match="poisson_ratio"):
        ShellMaterial(1e9, 0.6, 1000.0)
    nodes, tri = rectangle_mesh(1.0, 1.0, 1, 1)
    with pytest.raises(ValueError, match="thickness"):
        ShellModel(nodes, tri, -1e-3, ShellMaterial(1e9, 0.3, 1000.0))
    with pytest.raises(ValueError, match="components"):
        node_dofs([0], [7])


def test_total_mass():
    nodes, tri = rectangle_mesh(2.0, 1.0, 2, 2)
    m = ShellModel(nodes, tri, 1e-3, ShellMaterial(1e9, 0.3, 1000.0))
    assert m.total_mass() == pytest.approx(2.0, rel=1e-13)
    assert m.with_thickness(2e-3).total_mass() == pytest.approx(4.0, rel=1e-13)


def test_linear_cantilever_tip_and_frequencies():
    """Cantilever plate, nu = 0: tip deflection P L^3/(3 D b) and beam eigenvalues 3.5160,
    22.0345, 61.697 (Blevins, Formulas for Natural Frequency, Table 8-1); errors drop with mesh.
    """
    coarse, fine = linear_cantilever(8, 1), linear_cantilever(16, 2)
    assert fine["w_tip"] == pytest.approx(fine["w_ref"], rel=1e-3)
    for i, ref in enumerate(BEAM_EIGENVALUES):
        e_c, e_f = abs(coarse["lambda"][i] - ref) / ref, abs(fine["lambda"][i] - ref) / ref
        assert e_f < (0.01, 0.02, 0.05)[i]
        assert e_f < e_c


def test_strain_energy_of_a_uniform_stretch_is_the_plane_stress_value():
    """u_x = eps x, u_y = 0 on a 2 x 1 plate: constant strain (eps, 0, 0), so the strain
    energy is E eps^2 t A / (2 (1 - nu^2)) (plane stress); the compiled kernel of
    ShellModel.strain_energy reproduces it (patch test of the membrane part).
    """
    import numpy as np

    nodes, tri = rectangle_mesh(2.0, 1.0, 4, 2)
    E, nu, t, eps = 1e9, 0.3, 1e-3, 1e-6
    m = ShellModel(nodes, tri, t, ShellMaterial(E, nu, 1000.0))
    d = np.zeros((m.n_nodes, 6))
    d[:, 0] = eps * np.asarray(nodes)[:, 0]
    exact = E * eps**2 * t * 2.0 / (2.0 * (1.0 - nu**2))
    assert m.strain_energy(d) == pytest.approx(exact, rel=1e-6)  # corotational: O(eps)
    assert m.strain_energy(np.zeros_like(d)) == 0.0
