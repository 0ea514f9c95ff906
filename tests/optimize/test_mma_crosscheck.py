"""Cross-check of flapshell's MMA against mmapy's ``mmasub`` (test-time only; mmapy is GPL-3.0).

Both implement Svanberg's 2007 formulation with the same parameters (a0 = 1, a = 0, c = 1000,
d = 1, move = 0.5, asyinit = 0.5, asyincr = 1.2, asydecr = 0.7, albefa = 0.1, raa0 = 1e-5).
mmapy's interior-point solver ends at the barrier level ``epsimin = 1e-7`` (hard-coded), so:

* with ``subproblem_tol = 1e-7`` the two codes take the same barrier path and the iterates
  agree to rounding (asserted: 1e-12 absolute over 12 iterations of both problems, each code
  run on its own iterates);
* with the default ``subproblem_tol = 1e-9`` they agree to mmapy's tolerance (asserted: 1e-5
  absolute per step, starting both from the same state; measured <= 2.8e-6).
"""

import numpy as np
import pytest
from mma_problems import BEAM_BOUNDS, BEAM_X0, TOY_BOUNDS, TOY_X0, beam, toy

from flapshell.optimize.mma import MMASettings, mma_init, mma_update

mmapy = pytest.importorskip("mmapy")

PROBLEMS = {"beam": (beam, BEAM_X0, BEAM_BOUNDS), "toy": (toy, TOY_X0, TOY_BOUNDS)}


def _col(v):
    return np.asarray(v, dtype=float).reshape(-1, 1)


def _mmapy_step(k, x, xold1, xold2, low, upp, fun, bounds):
    """One mmapy.mmasub call; ``k`` is the 0-based iteration (mmasub counts from 1)."""
    n = x.size
    f0, g, fv, J = fun(x)
    m = fv.size
    out = mmapy.mmasub(
        m, n, k + 1, _col(x), np.full((n, 1), bounds[0]), np.full((n, 1), bounds[1]),
        _col(xold1), _col(xold2), f0, _col(g), _col(fv), J, _col(low), _col(upp),
        1.0, np.zeros((m, 1)), np.full((m, 1), 1000.0), np.ones((m, 1)),
        move=0.5, asyinit=0.5, asydecr=0.7, asyincr=1.2, asymin=0.01, asymax=10.0,
        raa0=1e-5, albefa=0.1,
    )
    return out[0].ravel(), out[3].ravel(), out[9].ravel(), out[10].ravel()


@pytest.mark.parametrize("name", sorted(PROBLEMS))
def test_trajectories_agree_at_mmapy_tolerance(name):
    fun, x0, bounds = PROBLEMS[name]
    settings = MMASettings(subproblem_tol=1e-7, kkt_tol=0.0, f_tol=0.0)
    state = mma_init(x0, *bounds, settings)
    xm, xm1, xm2 = x0.copy(), x0.copy(), x0.copy()
    lowm, uppm = np.full(x0.size, bounds[0]), np.full(x0.size, bounds[1])
    for k in range(12):
        state, _ = mma_update(state, *fun(state.x), bounds, settings)
        xnew, _, lowm, uppm = _mmapy_step(k, xm, xm1, xm2, lowm, uppm, fun, bounds)
        xm2, xm1, xm = xm1, xm, xnew
        np.testing.assert_allclose(state.x, xm, rtol=0, atol=1e-12, err_msg=f"iteration {k}")
        np.testing.assert_allclose(state.low, lowm, rtol=0, atol=1e-12)
        np.testing.assert_allclose(state.upp, uppm, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", sorted(PROBLEMS))
def test_steps_agree_with_default_tolerance(name):
    fun, x0, bounds = PROBLEMS[name]
    settings = MMASettings(kkt_tol=0.0, f_tol=0.0)
    state = mma_init(x0, *bounds, settings)
    for k in range(12):
        xm, lam_m, low_m, upp_m = _mmapy_step(k, state.x, state.xold1, state.xold2, state.low,
                                              state.upp, fun, bounds)
        new_state, info = mma_update(state, *fun(state.x), bounds, settings)
        np.testing.assert_allclose(new_state.low, low_m, rtol=0, atol=1e-14)
        np.testing.assert_allclose(new_state.upp, upp_m, rtol=0, atol=1e-14)
        np.testing.assert_allclose(new_state.x, xm, rtol=0, atol=1e-5, err_msg=f"iteration {k}")
        np.testing.assert_allclose(info.subproblem.lam, lam_m, rtol=1e-5, atol=1e-6)
        state = new_state
