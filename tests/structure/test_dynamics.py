"""Generalized-alpha time stepping: Newton controls, damping, energy, order in time."""

import numpy as np
import pytest

from flapshell.structure import dynamics, residuals
from flapshell.structure.newton import NewtonConvergenceError, NewtonSettings
from flapshell.structure.plates import nodes_where
from flapshell.verification import structure as vs


def test_newton_settings_reject_values_outside_their_ranges():
    with pytest.raises(ValueError, match=r"backtrack_growth = 0.5 must be >= 1"):
        NewtonSettings(backtrack_growth=0.5)
    with pytest.raises(ValueError, match=r"divergence_ratio = 1.0 must be None or > 1"):
        NewtonSettings(divergence_ratio=1.0)
    with pytest.raises(ValueError, match=r"tol = 0.0 must be > 0"):
        NewtonSettings(tol=0.0)


def test_divergence_ratio_gives_up_early():
    """``divergence_ratio`` ends an attempt at the first residual norm above that multiple of
    the first one, and says so; without it the same step runs on (here it even converges: a
    suddenly applied tip load with a long step and no backtracking, whose first update grows
    the residual norm 6400-fold), which is why the coupling uses a large ratio, and never on
    its last attempt.
    """
    model = vs.strip_model(10.0, 1.0, 16, 1, 0.1, 1.2e6, 0.0, 1.0)
    f = np.zeros((model.n_nodes, 6))
    f[nodes_where(model.nodes, 0, 10.0), 2] = 2.0
    state = dynamics.initial_state(model)
    kw = dict(params=residuals.gen_alpha_parameters(0.5), external_force=f, predictor="constant",
              step_index=1)
    _, rep = dynamics.gen_alpha_step(model, state, 1.0, newton=NewtonSettings(max_backtracks=0), **kw)
    hist = rep.residual_history
    assert rep.iterations <= 12 and hist[1] > 1e3 * hist[0]
    with pytest.raises(NewtonConvergenceError, match=r"after 1 iterations \(diverged: residual norm "
                       r"[0-9.e+]+ times the first, above divergence_ratio = 1000\)") as err:
        dynamics.gen_alpha_step(model, state, 1.0, newton=NewtonSettings(max_backtracks=0, divergence_ratio=1e3),
                                **kw)
    assert err.value.residual_history == pytest.approx(hist[:2], rel=1e-12)


@pytest.mark.slow
def test_free_decay_rate():
    """Free decay under C = alpha M: envelope exp(-alpha t / 2) (modal Rayleigh damping)."""
    fd = vs.free_decay(periods=4.0, steps_per_period=40)
    assert fd["rate"] == pytest.approx(fd["rate_ref"], rel=0.01)


@pytest.mark.slow
def test_energy_conserved_rho1_linear_regime():
    """rho_inf = 1, no damping: energy conserved (Chung & Hulbert 1993)."""
    assert vs.energy_drift(periods=4.0, amplitude=1e-3)["drift"] < 1e-4


def test_second_order_in_time():
    """Generalized-alpha is second-order accurate (Chung & Hulbert 1993)."""
    assert vs.time_convergence_order((10, 20, 40), 160)["order"] == pytest.approx(2.0, abs=0.15)


def test_failed_step_is_retried_as_half_steps():
    """A tip load of half the Sze (2004) sec. 3.1 P_max applied suddenly to the strip (16 x 1,
    rho = 1, first period about 5.6 s): with dt = 0.25 s and the default Newmark predictor,
    Newton diverges at the first step (so with retries off the march fails, as a march
    without them did); retried as half steps (five steps of dt / 4 and dt / 8 here) it goes on,
    the history stays on the grid of dt, and the tip deflection at both steps is within 1 % of
    a march with 32 times smaller steps (the coarse steps' own discretization error).
    """
    model = vs.strip_model(10.0, 1.0, 16, 1, 0.1, 1.2e6, 0.0, 1.0)
    tip = nodes_where(model.nodes, 0, 10.0)
    f = np.zeros((model.n_nodes, 6))
    f[tip, 2] = 2.0
    with pytest.raises(NewtonConvergenceError, match="time step 1"):
        dynamics.simulate(model, 2, 0.25, external_force=f, min_substep=1.0)
    res = dynamics.simulate(model, 2, 0.25, external_force=f)
    assert [k for k, _ in res.substeps] == [1, 2] and all(n > 2 for _, n in res.substeps)
    np.testing.assert_array_equal(res.t, [0.0, 0.25, 0.5])
    fine = dynamics.simulate(model, 64, 0.25 / 32, external_force=f, predictor="constant")
    assert fine.substeps == []
    np.testing.assert_allclose(res.u[1:, tip, 2].mean(axis=1), fine.u[32::32, tip, 2].mean(axis=1), rtol=0.01)
    with pytest.raises(ValueError, match="min_substep"):
        dynamics.simulate(model, 2, 0.25, external_force=f, min_substep=0.0)
