"""Outputs: kinetic energy split and surface von Mises stress against closed forms."""

import numpy as np
import pytest

from flapshell.structure import outputs
from flapshell.structure.model import ShellMaterial, ShellModel
from flapshell.structure.plates import rectangle_mesh


def test_rigid_kinetic_energy_of_spinning_plate():
    """Undeformed plate 1 x 0.5 m spinning about x at Omega: T = Omega^2 I_x / 2,
    I_x = m (y^2 + z^2) integral = m b^2 / 3 for y in [0, b] (linear-field consistent mass
    integrates quadratics exactly).
    """
    nodes, tri = rectangle_mesh(1.0, 0.5, 2, 2)
    model = ShellModel(nodes, tri, 1e-3, ShellMaterial(1e9, 0.3, 1000.0))
    z = np.zeros((model.n_nodes, 6))
    ke = outputs.kinetic_energies(model, z, z, omega=(2.0, 0.0, 0.0))
    mass = 1000.0 * 1e-3 * 0.5
    assert ke["rigid"] == pytest.approx(0.5 * 4.0 * mass * 0.25 / 3.0, rel=1e-12)
    assert ke["total"] == pytest.approx(ke["rigid"]) and ke["deformational"] == 0.0


def test_von_mises_pure_bending():
    """Uniform curvature kappa about y (w = -kappa x^2 / 2), nu = 0: surface stress E kappa t / 2."""
    nodes, tri = rectangle_mesh(1.0, 0.5, 2, 2)
    model = ShellModel(nodes, tri, 1e-2, ShellMaterial(1e9, 0.0, 1000.0))
    kappa = 1e-6  # small: the geometrically exact membrane stretch (kappa x)^2/2 stays negligible
    d = np.zeros((model.n_nodes, 6))
    d[:, 2] = -0.5 * kappa * nodes[:, 0] ** 2
    d[:, 4] = kappa * nodes[:, 0]  # theta_y = -w_x
    vm = outputs.von_mises_surfaces(model, d)
    np.testing.assert_allclose(vm, 1e9 * kappa * 0.5e-2, rtol=1e-4)
