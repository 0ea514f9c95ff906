"""Cross-check of flapshell's MMA against NLopt's MMA (test-time only; the ``test`` extra).

NLopt's ``LD_MMA`` is Svanberg's globally convergent variant (Svanberg 2002, SIAM J. Optim.
12:555-573: conservative convex separable approximations with inner iterations), a different
algorithm from the 1987/2007 MMA that flapshell implements, so the iterates are not
comparable. What must agree is where both end: the optimum of each problem. NLopt is run to
a relative design tolerance of 1e-12 or 5000 evaluations; its CCSA iterates approach an active
constraint from outside and slowly, so it ends infeasible by up to 2.2e-7 (measured: beam
1.1e-7, toy 8.3e-9, separable 2.1e-7), and that sets the agreement. Measured differences from
flapshell's optimum: objective 3.7e-8, 6.7e-10, 4.3e-7 relative; design 6.9e-6, 3.1e-7,
5.5e-6 absolute. Asserted: NLopt infeasibility <= 1e-6, objectives to 2e-6 relative, designs
to 3e-5 absolute (the x are O(1)); flapshell's own accuracy is asserted much tighter against
the closed-form optima in tests/optimize/test_mma.py.
"""

import numpy as np
import pytest
from mma_problems import (
    BEAM_BOUNDS,
    BEAM_X0,
    TOY_BOUNDS,
    TOY_X0,
    beam,
    separable_quadratic,
    solve,
    toy,
)

from flapshell.optimize.mma import MMASettings

nlopt = pytest.importorskip("nlopt")


def _nlopt_solve(fun, x0, bounds):
    """Minimize ``fun`` (the mma_problems signature) with NLopt's LD_MMA; returns (x, f, evals)."""
    x0 = np.asarray(x0, dtype=float)
    n, m = x0.size, np.size(fun(x0)[2])
    opt = nlopt.opt(nlopt.LD_MMA, n)
    opt.set_lower_bounds(np.full(n, float(bounds[0])))
    opt.set_upper_bounds(np.full(n, float(bounds[1])))
    calls = [0]

    def objective(x, grad):
        calls[0] += 1
        f0, df0, _, _ = fun(x)
        if grad.size:
            grad[:] = df0
        return float(f0)

    def constraints(result, x, grad):
        _, _, fval, dfdx = fun(x)
        result[:] = fval
        if grad.size:
            grad[:] = dfdx

    opt.set_min_objective(objective)
    opt.add_inequality_mconstraint(constraints, np.full(m, 1e-12))
    opt.set_xtol_rel(1e-12)
    opt.set_ftol_rel(1e-15)
    opt.set_maxeval(5000)
    x = opt.optimize(x0)
    return x, opt.last_optimum_value(), calls[0]


@pytest.mark.parametrize("name", ["beam", "toy", "separable-64"])
def test_optimum_agrees_with_nlopt_mma(name):
    if name == "beam":
        fun, x0, bounds = beam, BEAM_X0, BEAM_BOUNDS
    elif name == "toy":
        fun, x0, bounds = toy, TOY_X0, TOY_BOUNDS
    else:
        fun, x0, _, _ = separable_quadratic(64, seed=3)
        bounds = (0.0, 1.0)
    x_nl, f_nl, _ = _nlopt_solve(fun, x0, bounds)
    state, infos = solve(fun, x0, bounds, MMASettings(), 60)
    assert infos[-1].converged, infos[-1]
    x_fs = state.x
    f_fs = fun(x_fs)[0]
    assert np.all(fun(x_nl)[2] <= 1e-6), "NLopt ended infeasible"
    assert np.all(fun(x_fs)[2] <= 1e-6), "flapshell ended infeasible"
    assert abs(f_fs - f_nl) <= 2e-6 * abs(f_nl), (f_fs, f_nl)
    np.testing.assert_allclose(x_fs, x_nl, atol=3e-5)
