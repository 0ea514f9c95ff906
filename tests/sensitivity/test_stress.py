"""The KS stress aggregate and its adjoint gradient (coarse case, fast).

* The aggregate bounds the true peak of the window from above, within scale ln(n) / rho.
* Adjoint gradient . d against a central finite difference of the aggregate of full coupled
  runs (forward runs converged to 1e-12) along a seeded random direction: relative 1e-5.
* The stresses it aggregates are those that ``simulate`` reports (von_mises_surfaces).
"""

import numpy as np
import pytest

from flapshell.config import ConfigError
from flapshell.coupling import simulate_coupled
from flapshell.sensitivity.stress import ks_aggregate, stress_aggregate, stress_gradient, window_steps
from flapshell.structure.outputs import von_mises_history

from .conftest import coarse_config, coarse_thickness, default_lattice_config

EPS = 1e-3


def test_ks_aggregate_bounds_and_weights():
    """The aggregate lies in [max, max + scale ln(n) / rho]; the weights are the softmax (sum 1); a single
    dominant value gives KS -> max as rho grows.
    """
    v = np.array([1.0e7, 2.0e7, 5.0e7, 4.9e7])
    for rho in (10.0, 100.0, 1000.0):
        ks, w = ks_aggregate(v, rho, 1e8)
        assert v.max() <= ks <= v.max() + 1e8 * np.log(v.size) / rho
        assert w.sum() == pytest.approx(1.0) and np.all(w >= 0)
    assert ks_aggregate(v, 1e4, 1e8)[0] == pytest.approx(5e7, rel=1e-4)
    with pytest.raises(ConfigError, match="rho"):
        ks_aggregate(v, 0.0, 1e8)
    with pytest.raises(ConfigError, match="window"):
        window_steps(20, 20, "first-cycle")


def test_stress_gradient_matches_central_difference(coarse_run):
    run = coarse_run["run"]
    agg, g, rep = stress_gradient(run, rho=50.0, scale=1e7)
    vm = von_mises_history(run.model, np.array([s.u for s in run.steps]))
    assert agg.peak == pytest.approx(vm[1:].max(), rel=1e-12)
    assert agg.peak <= agg.value <= agg.bound
    d = 1e-4 * np.random.default_rng(3).standard_normal(16)
    h0 = coarse_thickness()
    kp, km = (stress_aggregate(simulate_coupled(coarse_config(), thickness=h0 + s * EPS * d), rho=50.0,
                               scale=1e7)[0].value for s in (1.0, -1.0))
    fd = (kp - km) / (2 * EPS)
    assert g @ d == pytest.approx(fd, rel=1e-5)
    assert rep.max_residual <= 1e-9


def test_stress_gradient_at_the_default_lattice_matches_extrapolated_differences():
    """At the package's vortex-lattice defaults the aggregate curves more along the seeded
    direction: the central difference's error, falling as eps^2 (5.4e-4, 1.3e-4, 3.4e-5 at
    eps = 4e-3, 2e-3, 1e-3), is removed by Richardson extrapolation of eps and eps / 2, which
    must then agree with the adjoint to 1e-7 relative.
    """
    cfg = default_lattice_config()
    h0 = coarse_thickness()
    _, g, rep = stress_gradient(simulate_coupled(cfg, thickness=h0), rho=50.0, scale=1e7)
    d = 1e-4 * np.random.default_rng(3).standard_normal(16)

    def central(eps):
        kp, km = (stress_aggregate(simulate_coupled(cfg, thickness=h0 + s * eps * d), rho=50.0, scale=1e7)[0].value
                  for s in (1.0, -1.0))
        return (kp - km) / (2 * eps)

    fd1, fd2 = central(2 * EPS), central(EPS)
    assert g @ d == pytest.approx((4 * fd2 - fd1) / 3, rel=1e-7)
    assert rep.max_residual <= 1e-9


def test_evaluate_differentiates_the_stress_with_the_other_functions(coarse_run):
    """``evaluate(..., functions=(..., "stress"))``: the value is the aggregate with the
    evaluator's settings, and the gradient, from the sweep it shares with C_T, equals the one
    of a sweep of its own.
    """
    from flapshell.sensitivity import evaluate
    from flapshell.sensitivity.evaluate import STRESS_AGGREGATE

    ev = evaluate(coarse_config(), coarse_thickness(), functions=("CT", "stress"))
    agg, g, _ = stress_gradient(coarse_run["run"], **STRESS_AGGREGATE)
    assert ev.values["stress"] == pytest.approx(agg.value, rel=1e-12)
    np.testing.assert_allclose(ev.gradients["stress"], g, rtol=1e-9, atol=1e-9 * np.abs(g).max())


def test_evaluate_takes_the_stress_window(coarse_run):
    """``stress_window="run"``: the aggregate over every step, start-up included, which is the
    window's own aggregate and bounds the last cycle's from above (the start-up from rest holds
    the run's peak on this wing).
    """
    from flapshell.sensitivity.evaluate import STRESS_AGGREGATE, forward_run

    settings = {k: v for k, v in STRESS_AGGREGATE.items() if k != "window"}
    fwd = forward_run(coarse_config(), coarse_thickness(), stress_window="run")
    agg_run = stress_aggregate(coarse_run["run"], window="run", **settings)[0]
    agg_last = stress_aggregate(coarse_run["run"], window="last-cycle", **settings)[0]
    assert fwd.values["stress"] == pytest.approx(agg_run.value, rel=1e-12)
    assert agg_run.value >= agg_last.value and agg_run.peak >= agg_last.peak
