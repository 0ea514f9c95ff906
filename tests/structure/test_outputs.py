"""Outputs: kinetic energy split and surface von Mises stress against closed forms."""

import numpy as np
import pytest

from flapshell.structure import outputs, statics
from flapshell.structure.model import ShellMaterial, ShellModel, node_dofs
from flapshell.structure.plates import nodes_where, rectangle_mesh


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


def _paper_wing_nu0():
    """The paper wing on the optimizer's 16 x 8 mesh, case 1 (root edge clamped), 0.5 mm,
    E = 40 GPa, nu = 0 (so that the plate bends as a beam and 6 M / (b h^2) is exact).
    """
    from flapshell.config import Config, with_overrides
    from flapshell.mesh import wing_mesh
    from flapshell.structure.flapping import wing_model

    cfg = with_overrides(Config(), material={"poisson_ratio": 0.0})
    return cfg, wing_mesh(cfg.wing), wing_model(cfg, case=1)


def test_von_mises_on_the_optimizer_mesh_against_beam_bending():
    """The stress the stress aggregate and ``simulate`` see (``von_mises_surfaces``), on the
    optimizer's mesh: a tip line load P (linear) gives at each element's centroid the beam
    bending stress 6 P (L - y_c) / (c h^2) (both surfaces; Euler-Bernoulli, nu = 0) within
    2 % away from the last three rows (measured: 0.6-0.9 % in the root half, up to 1.5 % where
    the moment is small; c chord, h thickness, L span). P is tiny because the stress
    recovery is the corotational (nonlinear) one: at a linear solution it adds the membrane
    strain of the rotations, of order E theta^2 / 2, which at P = 1e-3 N already reaches
    tens of percent of the bending stress near the tip.
    """
    from flapshell.structure.statics import linear_static

    cfg, mesh, model = _paper_wing_nu0()
    c, L, h = cfg.wing.chord, cfg.wing.length, cfg.material.thickness
    tip = np.flatnonzero(np.isclose(mesh.nodes[:, 1], L))
    w = np.ones(tip.size)
    xs = mesh.nodes[tip, 0]
    w[(xs == xs.min()) | (xs == xs.max())] = 0.5
    yc = mesh.element_centroids()[:, 1]
    inner = yc < L - 3 * L / cfg.wing.n_span  # away from the loaded tip rows
    P = 1e-6  # N
    f = np.zeros((model.n_nodes, 6))
    f[tip, 2] = P * w / w.sum()
    vm = outputs.von_mises_surfaces(model, linear_static(model, f))
    sigma = 6.0 * P * (L - yc) / (c * h**2)
    np.testing.assert_allclose(vm[inner, 0], sigma[inner], rtol=0.02)
    np.testing.assert_allclose(vm[inner, 1], sigma[inner], rtol=0.02)
    root = yc < L / 2
    np.testing.assert_allclose(vm[root], np.column_stack([sigma, sigma])[root], rtol=0.01)


def test_membrane_stress_of_a_strip_in_tension_on_the_optimizers_element_size():
    """A flat strip 100 x 20 mm, 16 x 4 panels (the 6.25 x 5 mm panels of the optimizer's 16 x 8
    wing), 0.5 mm, root clamped, nu = 0, pulled by 10 N shared along its tip edge (half an
    edge's share at each of its ends): in the middle half, away from the clamp and the loaded
    edge (Saint-Venant), the von Mises stress that simulate reports is the uniaxial P / (b h)
    within 1 % (measured 0.994-1.004), the mid-span displacement P x / (E b h) within 1e-3.
    """
    L, b, h, E, P, ny = 0.1, 0.02, 5e-4, 70e9, 10.0, 4
    nodes, tri = rectangle_mesh(L, b, 16, ny)
    root, tip = nodes_where(nodes, 0, 0.0), nodes_where(nodes, 0, L)
    model = ShellModel(nodes, tri, thickness=h, material=ShellMaterial(E, 0.0, 1600.0),
                       clamped_dofs=node_dofs(root), damping_alpha=0.0)
    F = np.zeros((model.n_nodes, 6))
    edge = tip[np.argsort(nodes[tip, 1])]
    for i, j in zip(edge[:-1], edge[1:], strict=True):
        F[i, 0] += 0.5 * P / ny
        F[j, 0] += 0.5 * P / ny
    d = statics.linear_static(model, F)
    vm = outputs.von_mises_surfaces(model, d)
    x = nodes[tri].mean(axis=1)[:, 0]
    mid = (x > 0.25 * L) & (x < 0.75 * L)
    np.testing.assert_allclose(vm[mid], P / (b * h), rtol=0.01)
    half = nodes_where(nodes, 0, 0.5 * L)
    np.testing.assert_allclose(d[half, 0], P * 0.5 * L / (E * b * h), rtol=1e-3)
