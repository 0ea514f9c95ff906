"""Total-derivative verification of the design gradients (coarse case, fast).

* Adjoint gradient . d against a central finite difference of the full coupled run along a
  seeded random direction d: relative error <= 1e-5. Step: thickness + eps d with
  |d_e| ~ 1e-4 m and eps = 1e-3 (a relative thickness change of about 1e-4); the forward
  runs are converged to 1e-12 (Newton and sub-iterations) so that their error is far below
  the difference.
* Adjoint against the direct method (paper Eq. 23, forward mode) on the same direction:
  relative 1e-8 (both solve their step systems to 1e-10 relative); C_L to 1e-8 of the size
  of its dot product's terms (its round-off floor, measured: the test's docstring).
* Mass gradient against its closed form 2 rho A_e (and the run summary's mass).
"""

import numpy as np
import pytest

from flapshell.config import ConfigError, with_overrides
from flapshell.mesh import wing_mesh
from flapshell.sensitivity import (
    AdjointConvergenceError,
    adjoint_gradients,
    direct_derivatives,
    evaluate,
    mass_and_gradient,
)

from .conftest import coarse_config, coarse_thickness, default_lattice_config

EPS = 1e-3


@pytest.fixture(scope="module")
def gradients(coarse_run):
    g, rep = adjoint_gradients(coarse_run["run"], ("CT", "CP", "CL"))
    return g, rep


@pytest.fixture(scope="module")
def finite_differences(direction):
    cfg = coarse_config()
    h0 = coarse_thickness()
    vp = evaluate(cfg, h0 + EPS * direction, functions=()).values
    vm = evaluate(cfg, h0 - EPS * direction, functions=()).values
    return {k: (vp[k] - vm[k]) / (2 * EPS) for k in ("CT", "CP", "CL", "eta", "mass")}


@pytest.mark.parametrize("name", ["CT", "CP"])
def test_adjoint_matches_central_difference(gradients, direction, finite_differences, name):
    g, _ = gradients
    fd = finite_differences[name]
    assert g[name] @ direction == pytest.approx(fd, rel=1e-5)


def test_lift_gradient_matches_central_difference(gradients, direction, finite_differences):
    g, _ = gradients
    fd = finite_differences["CL"]
    assert abs(g["CL"] @ direction - fd) <= 1e-5 * abs(fd)


def test_adjoint_equals_direct_method(coarse_run, gradients, direction):
    """The two are transposes of one linearization, so they differ by the solvers' tolerance
    and round-off. C_T, C_P: relative 1e-8. C_L: 1e-8 of ||g|| ||d||. The lift's directional
    derivative carries about 1e-8 of relative round-off here whatever the step solves'
    tolerance: 1.0e-8 at GMRES 1e-10 and 1.2e-8 at 1e-12, measured on the VJP kernels'
    size-fixed blocks (2.5e-9 and 5.4e-9 with blocks per thread). That is 2.3e-9 of
    ||g|| ||d||, the size of the terms of the dot product.
    """
    assert_adjoint_equals_direct(coarse_run["run"], gradients, direction)


def assert_gradients_match_central_differences(cfg, gradients, direction, names=("CT", "CP", "CL")) -> dict:
    """Adjoint gradient . direction against the central difference of the full run at
    ``coarse_thickness() +- EPS direction`` (relative 1e-5) for each of ``names``; returns the
    two runs' values (``"plus"``, ``"minus"``).
    """
    h0 = coarse_thickness()
    vp = evaluate(cfg, h0 + EPS * direction, functions=()).values
    vm = evaluate(cfg, h0 - EPS * direction, functions=()).values
    g, _ = gradients
    for k in names:
        fd = (vp[k] - vm[k]) / (2 * EPS)
        assert g[k] @ direction == pytest.approx(fd, rel=1e-5), k
    return {"plus": vp, "minus": vm}


def assert_adjoint_equals_direct(run, gradients, direction) -> None:
    """C_T, C_P: relative 1e-8; C_L: 1e-8 of ||g|| ||d|| (the test above); both sweeps' step
    solves to 1e-9 or better.
    """
    g, rep = gradients
    d, rep_d = direct_derivatives(run, direction[None], ("CT", "CP", "CL"))
    for k in ("CT", "CP"):
        assert g[k] @ direction == pytest.approx(d[k][0], rel=1e-8), k
    scale = np.linalg.norm(g["CL"]) * np.linalg.norm(direction)
    assert abs(g["CL"] @ direction - d["CL"][0]) <= 1e-8 * scale
    assert rep.max_residual <= 1e-9 and rep_d.max_residual <= 1e-9


def test_evaluate_eta_and_mass(coarse_run, gradients, direction, finite_differences):
    ev = evaluate(coarse_config(), coarse_thickness(), functions=("eta", "mass"))
    assert set(ev.gradients) == {"eta", "mass"}
    assert ev.gradients["eta"] @ direction == pytest.approx(finite_differences["eta"], rel=1e-5)
    cfg = coarse_config()
    mass, g_mass = mass_and_gradient(cfg, coarse_thickness())
    np.testing.assert_allclose(g_mass, 2 * cfg.material.density * wing_mesh(cfg.wing).element_areas(), rtol=1e-14)
    assert ev.values["mass"] == pytest.approx(mass, rel=1e-14)
    assert ev.gradients["mass"] @ direction == pytest.approx(finite_differences["mass"], rel=1e-8)
    # values are those of the forward run's summary
    assert ev.values["CT"] == pytest.approx(finite_differences and ev.summary["CT_ave"], rel=0)


def test_an_unreachable_step_tolerance_raises_adjoint_convergence_error(coarse_run):
    """A step solve that cannot reach its tolerance (1e-30, below round-off) is reported with
    its step and residual, as the type the optimizer treats as a failed evaluation.
    """
    with pytest.raises(AdjointConvergenceError, match="solve of step") as err:
        adjoint_gradients(coarse_run["run"], ("CT",), tol=1e-30)
    assert err.value.residual > 1e-29 and err.value.tol == 1e-30 and err.value.step >= 0


def test_bad_input_is_refused_before_work():
    cfg = coarse_config()
    with pytest.raises(ConfigError, match="thickness"):
        evaluate(cfg, -coarse_thickness())
    with pytest.raises(ConfigError, match="functions"):
        evaluate(cfg, coarse_thickness(), functions=("thrust",))


def _assert_lattice_gradient_matches_central_difference(cfg, direction):
    """C_T and C_P gradients of ``cfg`` along ``direction`` against a central difference of the
    full run, relative 1e-5; ``cfg``'s lattice moves both values from :func:`coarse_config`'s.
    """
    h0 = coarse_thickness()
    res = evaluate(cfg, h0, functions=("CT", "CP"))
    vp = evaluate(cfg, h0 + EPS * direction, functions=()).values
    vm = evaluate(cfg, h0 - EPS * direction, functions=()).values
    base = evaluate(coarse_config(), h0, functions=()).values
    for k in ("CT", "CP"):
        fd = (vp[k] - vm[k]) / (2 * EPS)
        assert res.gradients[k] @ direction == pytest.approx(fd, rel=1e-5), k
        assert abs(res.values[k] / base[k] - 1.0) > 1e-4, k  # the setting does move the result


def test_default_lattice_gradient_matches_central_difference(direction):
    """At the package's vortex-lattice defaults (step-fraction shedding and free-vorticity
    induced drag together).
    """
    _assert_lattice_gradient_matches_central_difference(default_lattice_config(), direction)


def test_step_fraction_shedding_gradient_matches_central_difference(direction):
    """With ``aero.shedding = "step-fraction"`` (the trailing ring row 0.3 U dt behind the
    trailing edge) the adjoint follows the same lattice.
    """
    _assert_lattice_gradient_matches_central_difference(
        with_overrides(coarse_config(), aero={"shedding": "step-fraction"}), direction)
