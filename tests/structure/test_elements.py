"""Element kernels: rigid modes, patch tests, thickness scaling, mass (Allman 1984; Batoz et al. 1980)."""

import jax.numpy as jnp
import numpy as np
import pytest

from flapshell.structure import elements as el

XL = jnp.array([[0.0, 0.0], [1.0, 0.2], [0.3, 0.9]])


def test_membrane_and_bending_have_exactly_three_rigid_modes():
    """Allman + drilling penalty and DKT stiffness: rank 9 - 3 (Allman 1984; Batoz et al. 1980)."""
    for k in (el.membrane_stiffness_unit(XL, 1.0, 0.3), el.bending_stiffness_unit(XL, 1.0, 0.3)):
        ev = np.linalg.eigvalsh(np.asarray(k))
        assert np.all(np.abs(ev[:3]) < 1e-12 * ev[-1])
        assert ev[3] > 1e-6 * ev[-1]


def test_constant_strain_and_curvature_reproduced_exactly():
    """Single-element patch test: linear u,v (with theta_z = curl/2) and quadratic w give exact
    constant strains / curvatures at any point (MacNeal & Harder 1985).
    """
    x, y = XL[:, 0], XL[:, 1]
    qm = jnp.stack([1e-3 * x + 5e-4 * y, 2e-3 * y, -0.25e-3 * jnp.ones(3)], axis=1)
    a, b, c = 0.5, -0.2, 0.3
    w = 0.5 * (a * x**2 + b * y**2 + c * x * y)
    qb = jnp.stack([w, b * y + 0.5 * c * x, -(a * x + 0.5 * c * y)], axis=1)
    for lam in (jnp.array([0.2, 0.3, 0.5]), jnp.array([1.0, 0.0, 0.0])):
        np.testing.assert_allclose(el.membrane_strain(XL, qm, lam), [1e-3, 2e-3, 5e-4], atol=1e-15)
        np.testing.assert_allclose(el.dkt_curvature(XL, qb, lam), [-a, -b, -c], atol=1e-13)


def test_patch_tests_on_distorted_mesh():
    """Membrane and bending patch tests on a distorted 8-triangle patch (MacNeal & Harder 1985)."""
    from flapshell.verification.structure import patch_test_errors

    err = patch_test_errors()
    assert err["membrane"] < 1e-10
    assert err["bending"] < 1e-10


def test_thickness_scaling_membrane_t_bending_t3():
    """Membrane stiffness scales with t, bending with t^3 (issue 3)."""
    k1 = np.asarray(el.local_stiffness(XL, 1e-3, 40e9, 0.3))
    k2 = np.asarray(el.local_stiffness(XL, 2e-3, 40e9, 0.3))
    im, ib = np.asarray(el.MEMBRANE_DOFS), np.asarray(el.BENDING_DOFS)
    np.testing.assert_allclose(k2[np.ix_(im, im)], 2 * k1[np.ix_(im, im)], rtol=1e-12)
    np.testing.assert_allclose(k2[np.ix_(ib, ib)], 8 * k1[np.ix_(ib, ib)], rtol=1e-12)


def test_consistent_mass_total():
    """Consistent linear-field mass sums to rho A per unit thickness."""
    area, _ = el.triangle_geometry(XL)
    m = np.asarray(el.translational_mass_unit(XL, 1400.0))
    assert m.sum() == pytest.approx(1400.0 * float(area), rel=1e-14)
    np.testing.assert_allclose(m, m.T)


def test_von_mises_uniaxial():
    """Uniaxial stress: von Mises equals |sigma_xx|."""
    assert float(el.von_mises(jnp.array([3.0, 0.0, 0.0]))) == pytest.approx(3.0)
    assert float(el.von_mises(jnp.array([0.0, 0.0, 1.0]))) == pytest.approx(np.sqrt(3.0))


def test_element_matrices_do_not_depend_on_when_the_module_was_imported():
    """Imported before float64 is switched on (as a command line does), the element matrices
    equal those of a process that switched it on first: no float32 constant is left in them
    (a JAX array made at import time would carry 1/3 as 0.33333334).
    """
    import subprocess
    import sys

    code = """
import numpy as np
{first}
from flapshell.runtime import setup
setup()
import flapshell.structure.elements as el
xl = np.array([[0.0, 0.0], [0.3, 0.05], [0.1, 0.2]])
km, kb, mt, mr = (np.asarray(m) for m in el.local_element_matrices(xl, 4e10, 0.3, 1400.0))
print(repr(float(km.sum())), repr(float(kb.sum())), repr(float(np.abs(km).max())))
"""
    out = [subprocess.run([sys.executable, "-c", code.format(first=first)], capture_output=True, text=True,
                          check=True).stdout for first in ("import flapshell.structure.elements", "")]
    assert out[0] == out[1] and out[0].strip()
