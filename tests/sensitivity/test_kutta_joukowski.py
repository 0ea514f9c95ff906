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

from flapshell.sensitivity import adjoint_gradients, direct_derivatives, evaluate
from flapshell.sensitivity.linearization import SolveStats, StepLinearization, StepQuantities

from .conftest import coarse_thickness, kutta_joukowski_config
from .test_linearization import _random_state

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
    g, rep = gradients
    d, rep_d = direct_derivatives(coarse_run_kj["run"], direction[None], ("CT", "CP", "CL"))
    for k in ("CT", "CP"):
        assert g[k] @ direction == pytest.approx(d[k][0], rel=1e-8), k
    scale = np.linalg.norm(g["CL"]) * np.linalg.norm(direction)
    assert abs(g["CL"] @ direction - d["CL"][0]) <= 1e-8 * scale
    assert rep.max_residual <= 1e-9 and rep_d.max_residual <= 1e-9


def test_kutta_joukowski_step_chain_and_transpose(coarse_run_kj):
    run, rel = coarse_run_kj["run"], coarse_run_kj["relations"]
    cfg, model = run.config, run.model
    assert rel.kutta_joukowski
    nc, ns = cfg.wing.n_chord, cfg.wing.n_span
    rng = np.random.default_rng(7)
    for i in (1, 3, cfg.time.n_steps - 1):
        lin = StepLinearization(rel, run, i, model.thickness, cfg, 1e-11)
        out = rel.chain_eval(*lin.prim, lin.c)
        np.testing.assert_allclose(np.asarray(out[1]), run.steps[i].loads_body, rtol=0,
                                   atol=1e-10 * np.max(np.abs(run.steps[i].loads_body)))
        scale = {"u": 1e-3, "v": 1e-1, "a": 10.0, "f": 1e-2, "gamma": 1e-2, "W": 1e-3, "Gw": 1e-2}
        sdot = _random_state(rng, model, nc, ns, lin.r, scale)
        tdot = 1e-5 * rng.standard_normal(model.n_elements)
        sbar = _random_state(rng, model, nc, ns, lin.r + 1, {})
        w = StepQuantities(force=rng.standard_normal(3), power=rng.standard_normal(), SE=rng.standard_normal(),
                           KE=rng.standard_normal(), PD=rng.standard_normal())
        stats = SolveStats([], [])
        s_out, q = lin.jvp(sdot, tdot, stats)
        prev_bar, t_bar, _ = lin.vjp(sbar, w, stats)
        lhs = sum(np.sum(a * b) for a, b in zip(sbar, s_out, strict=True)) + float(w.force @ q.force) + sum(
            getattr(w, k) * getattr(q, k) for k in ("power", "SE", "KE", "PD"))
        rhs = sum(np.sum(a * b) for a, b in zip(prev_bar, sdot, strict=True)) + float(t_bar @ tdot)
        assert lhs == pytest.approx(rhs, rel=1e-8), (i, lhs, rhs)
