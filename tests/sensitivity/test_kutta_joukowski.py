"""Design gradients with the Kutta-Joukowski loads, verified like the pressure method's.

``aero.force_method = "kutta-joukowski"``; the checks of tests/sensitivity/test_adjoint.py:

* adjoint gradient . d against a central finite difference of the full coupled run along a
  seeded direction (forward runs converged to 1e-12, step eps = 1e-3 of |d_e| ~ 1e-4 m):
  relative 1e-5 (measured 4e-7 to 8e-7; the error falls as eps^2, so it is truncation);
* adjoint against the direct method (paper Eq. 23) on the same direction: C_T, C_P relative
  1e-8, C_L 1e-8 of ||g|| ||d|| (as for the pressure method);
* the linearized step: the chain reproduces the forward solver's loads at the converged
  state, and its reverse product is the transpose of its forward product (dot-product test).
"""

import numpy as np
import pytest

from flapshell.sensitivity import adjoint_gradients, evaluate
from flapshell.sensitivity.linearization import StepLinearization

from .conftest import coarse_thickness, kutta_joukowski_config
from .test_adjoint import assert_adjoint_equals_direct
from .test_linearization import transpose_pair

EPS = 1e-3


@pytest.fixture(scope="module")
def direction():
    return 1e-4 * np.random.default_rng(3).standard_normal(16)


@pytest.fixture(scope="module")
def gradients(coarse_run_kj):
    return adjoint_gradients(coarse_run_kj["run"], ("CT", "CP", "CL"))


def test_kutta_joukowski_gradients_match_central_differences(gradients, direction):
    cfg, h0 = kutta_joukowski_config(), coarse_thickness()
    vp = evaluate(cfg, h0 + EPS * direction, functions=()).values
    vm = evaluate(cfg, h0 - EPS * direction, functions=()).values
    g, _ = gradients
    for k in ("CT", "CP", "CL"):
        fd = (vp[k] - vm[k]) / (2 * EPS)
        assert g[k] @ direction == pytest.approx(fd, rel=1e-5), k


def test_kutta_joukowski_adjoint_equals_direct_method(coarse_run_kj, gradients, direction):
    assert_adjoint_equals_direct(coarse_run_kj["run"], gradients, direction)


def test_kutta_joukowski_step_chain_and_transpose(coarse_run_kj):
    run, rel = coarse_run_kj["run"], coarse_run_kj["relations"]
    cfg, model = run.config, run.model
    assert rel.kutta_joukowski
    rng = np.random.default_rng(7)
    for i in (1, 3, cfg.time.n_steps - 1):
        lin = StepLinearization(rel, run, i, model.thickness, cfg, 1e-11)
        out = rel.chain_eval(*lin.prim, lin.c)
        np.testing.assert_allclose(np.asarray(out[1]), run.steps[i].loads_body, rtol=0,
                                   atol=1e-10 * np.max(np.abs(run.steps[i].loads_body)))
        lhs, rhs = transpose_pair(lin, rng, model, cfg.wing.n_chord, cfg.wing.n_span)
        assert lhs == pytest.approx(rhs, rel=1e-8), (i, lhs, rhs)
