"""Validation of the MMA iteration (flapshell.optimize.mma) on problems with known optima.

References: Svanberg (1987), IJNME 24:359-373 (cantilever beam); Svanberg (2007), "MMA and
GCMMA - two methods for nonlinear optimization" (three-variable problem, subproblem solver).
Tolerances: the optimum error is bounded by the subproblem barrier parameter (1e-9: the
objective is biased by about ``epsi`` per complementarity pair), so "optimum" tolerances are
1e-8 relative on f; design tolerances are set by the stopping rule (KKT residual <= 1e-6).
"""

import numpy as np
import pytest
from mma_problems import (
    BEAM_BOUNDS,
    BEAM_C,
    BEAM_F_STAR,
    BEAM_X0,
    BEAM_X_STAR_PUBLISHED,
    TOY_BOUNDS,
    TOY_F_STAR,
    TOY_X0,
    TOY_X_STAR,
    beam,
    beam_x_star,
    separable_quadratic,
    solve,
    toy,
)

from flapshell.optimize import mma as mma_module
from flapshell.optimize.mma import (
    MMASettings,
    MMAState,
    kkt_residual,
    mma_init,
    mma_update,
    solve_subproblem,
    stationarity_residual,
)


def test_beam_closed_form_matches_published_optimum():
    """The closed form x_j = S^(1/3) c_j^(1/4) reproduces the published x* and f*."""
    xs = beam_x_star()
    np.testing.assert_allclose(xs, BEAM_X_STAR_PUBLISHED, atol=1e-6)
    assert abs(0.0624 * xs.sum() - BEAM_F_STAR) < 1e-14
    assert abs(beam(xs)[2][0]) < 1e-13


def test_beam_reaches_optimum_within_15_iterations():
    """Svanberg (1987) five-segment cantilever beam, start x = 5, bounds [1, 10]."""
    state, infos = solve(beam, BEAM_X0, BEAM_BOUNDS, MMASettings(), 15)
    assert infos[-1].converged, infos[-1]
    assert len(infos) <= 15
    f0, _, fval, _ = beam(state.x)
    assert abs(f0 - BEAM_F_STAR) / BEAM_F_STAR < 1e-8
    assert fval[0] <= 1e-6
    np.testing.assert_allclose(state.x, beam_x_star(), atol=1e-5)
    assert infos[-1].kkt <= 1e-6 or infos[-1].rel_change <= 1e-10
    assert all(i.subproblem.converged for i in infos)


def test_toy_problem_reaches_optimum_within_15_iterations():
    """Svanberg (2007) notes, three-variable problem with two quadratic constraints."""
    state, infos = solve(toy, TOY_X0, TOY_BOUNDS, MMASettings(), 15)
    assert infos[-1].converged, infos[-1]
    assert len(infos) <= 15
    f0, _, fval, _ = toy(state.x)
    assert abs(f0 - TOY_F_STAR) / TOY_F_STAR < 1e-8
    assert np.all(fval <= 1e-6)
    np.testing.assert_allclose(state.x, TOY_X_STAR, atol=1e-6)
    # Both constraints are active at the optimum.
    np.testing.assert_allclose(fval, 0.0, atol=1e-6)


@pytest.mark.parametrize("n", [512])
def test_separable_quadratic_many_variables(n):
    """512 variables, closed-form optimum (Lagrange multiplier of the mass constraint).

    Every subproblem must reach the final barrier level 1e-9 (0.9e-9 in max-norm).
    """
    evaluate, x0, x_star, f_star = separable_quadratic(n, seed=3)
    settings = MMASettings()
    state, infos = solve(evaluate, x0, (0.0, 1.0), settings, 60)
    assert infos[-1].converged
    assert all(i.subproblem.converged for i in infos)
    assert max(i.subproblem.residual for i in infos) <= 0.9 * settings.subproblem_tol
    f0, _, fval, _ = evaluate(state.x)
    assert abs(f0 - f_star) / f_star < 1e-7
    assert fval[0] <= 1e-6
    np.testing.assert_allclose(state.x, x_star, atol=1e-4)
    # Some variables sit on each bound at the optimum: the bound multipliers are exercised.
    assert np.any(x_star == 0.0) or np.any(x_star == 1.0)


def test_objective_scaling_initial_is_invariant():
    """scaling='initial' removes a constant factor on the objective: same iterates."""
    def beam_big(x):
        f0, g, fv, J = beam(x)
        return 1000.0 * f0, 1000.0 * g, fv, J

    s_ref = MMASettings(scaling="initial")
    x_ref, _ = solve(beam, BEAM_X0, BEAM_BOUNDS, s_ref, 15)
    x_big, infos = solve(beam_big, BEAM_X0, BEAM_BOUNDS, s_ref, 15)
    np.testing.assert_allclose(x_big.x, x_ref.x, rtol=1e-9)
    assert x_big.f0_scale == pytest.approx(1.0 / (1000.0 * 0.0624 * 25.0), rel=1e-15)
    assert abs(beam(x_big.x)[0] - BEAM_F_STAR) / BEAM_F_STAR < 1e-8


def test_constraint_scale_multiplies_constraint():
    state = mma_init(TOY_X0, *TOY_BOUNDS, MMASettings())
    s1 = MMASettings(constraint_scale=(1.0, 1.0))
    s2 = MMASettings(constraint_scale=(2.0, 0.5))
    _, i1 = mma_update(state, *toy(state.x), TOY_BOUNDS, s1)
    _, i2 = mma_update(state, *toy(state.x), TOY_BOUNDS, s2)
    # Unscaled constraints are reported; the scaled violation uses the multipliers.
    np.testing.assert_array_equal(i1.constraints, i2.constraints)
    assert not np.allclose(i1.subproblem.lam, i2.subproblem.lam)


def test_kkt_residual_zero_at_exact_beam_optimum():
    """At x* with the analytic multiplier lam = 0.0624 x_j^4 / (3 c_j) the residual vanishes."""
    xs = beam_x_star()
    f0, g, fv, J = beam(xs)
    lam = np.array([0.0624 * xs[0] ** 4 / (3.0 * BEAM_C[0])])
    c = np.array([1000.0])
    args = dict(y=np.zeros(1), z=0.0, lam=lam, xsi=np.zeros(5), eta=np.zeros(5), mu=c - lam,
                zet=1.0, s=-fv, xmin=np.ones(5), xmax=np.full(5, 10.0), df0dx=g, fval=fv,
                dfdx=J, a0=1.0, a=np.zeros(1), c=c, d=np.ones(1))
    norm2, normmax = kkt_residual(xs, **args)
    assert normmax < 1e-12
    # A wrong multiplier is detected.
    args["lam"] = 1.1 * lam
    args["mu"] = c - 1.1 * lam
    assert kkt_residual(xs, **args)[1] > 1e-3


def test_stationarity_residual_finds_the_analytic_multiplier_at_the_beam_optimum():
    """At x* the best multiplier is the analytic lam = 0.0624 x_j^4 / (3 c_j) and the residual
    vanishes, from any start multiplier; at a design off the optimum it does not.
    """
    xs = beam_x_star()
    _, g, fv, J = beam(xs)
    lam_exact = 0.0624 * xs[0] ** 4 / (3.0 * BEAM_C[0])
    for lam0 in (None, [0.0], [10.0]):
        res, lam = stationarity_residual(xs, g, fv, J, np.ones(5), np.full(5, 10.0), lam0=lam0)
        assert res < 1e-12
        assert lam[0] == pytest.approx(lam_exact, rel=1e-10)
    x = xs.copy()
    x[2] *= 1.05
    _, g, fv, J = beam(x)
    assert stationarity_residual(x, g, fv, J, np.ones(5), np.full(5, 10.0))[0] > 1e-3


def test_stopping_rule_accepts_the_residual_with_the_best_multipliers():
    """At the beam optimum x* of a first state (no subproblem multipliers: MMA's residual is
    inf) the best multipliers still make x* a KKT point, so the stopping test holds there and
    names that residual; 5 % off x* in one segment it does not hold.
    """
    settings = MMASettings()
    xs = beam_x_star()
    f0, g, fv, J = beam(xs)
    _, info = mma_update(mma_init(xs, *BEAM_BOUNDS, settings), f0, g, fv, J, BEAM_BOUNDS, settings)
    assert info.kkt == np.inf and info.stationarity < 1e-12
    assert info.converged and "best multipliers" in info.reason
    x = xs.copy()
    x[2] *= 1.05
    f0, g, fv, J = beam(x)
    _, info = mma_update(mma_init(x, *BEAM_BOUNDS, settings), f0, g, fv, J, BEAM_BOUNDS, settings)
    assert info.stationarity > 1e-3 and not info.converged and info.reason == ""
    assert mma_module.stopping_reason(settings, 0.0, 1.0, 0.9 * settings.kkt_tol, 1.0, 1.0)
    assert not mma_module.stopping_reason(settings, 2 * settings.feas_tol, 0.0, 0.0, 0.0, 0.0)


def test_stationarity_residual_of_bounds_and_inactive_constraints():
    """Min sum (x_j - t_j)^2 on [0, 1] s.t. sum x <= 10 (slack 9.5): a variable pushed into its
    bound counts nothing, one pushed away from it counts r^2 d^2 / (1 + d^2); the multiplier
    trades the stationarity of x1, x2 against complementarity, in closed form here.
    """
    t = np.array([-0.5, 0.3, 1.4])
    x = np.array([0.0, 0.3, 0.2])  # x0 at its bound (optimal), x1 optimal, x2 not (t2 > 1)
    g = 2 * (x - t)
    fval, dfdx = np.array([x.sum() - 10.0]), np.ones((1, 3))
    res, lam = stationarity_residual(x, g, fval, dfdx, np.zeros(3), np.ones(3))
    w1, w2 = (d**2 / (1 + d**2) for d in (x[1], 1.0 - x[2]))  # r1 = lam > 0, r2 < 0
    lam_exact = -g[2] * w2 / (w2 + w1 + 9.5**2)  # minimiser of (g2+lam)^2 w2 + lam^2 (w1+9.5^2)
    assert lam[0] == pytest.approx(lam_exact, rel=1e-12)
    assert res == pytest.approx(np.sqrt((g[2] + lam_exact)**2 * w2
                                        + lam_exact**2 * (w1 + 9.5**2)), rel=1e-12)
    # With the constraint off (no constraints at all: m = 0 is not MMA's case), lam = 0 gives
    # the variable's own term.
    assert stationarity_residual(x, g, fval, 0 * dfdx, np.zeros(3), np.ones(3))[0] == (
        pytest.approx(abs(g[2]) * np.sqrt(w2), rel=1e-12))


@pytest.mark.parametrize("seed", range(4))
def test_stationarity_residual_is_the_minimum_over_the_multipliers(seed):
    """The sign-pattern NNLS agrees with a brute-force minimisation over lam >= 0 (m = 2)."""
    from scipy.optimize import minimize

    rng = np.random.default_rng(seed)
    n = 40
    x = rng.uniform(0.0, 1.0, n)
    x[:8] = 0.0
    x[8:12] = 1.0
    g, J = rng.normal(size=n), rng.normal(size=(2, n))
    fval = np.array([-0.01, 0.0])
    res, lam = stationarity_residual(x, g, fval, J, np.zeros(n), np.ones(n))

    def f(lm):
        r = g + J.T @ lm
        d = np.where(r > 0, x, 1.0 - x)
        return np.sum(r**2 * d**2 / (1 + d**2)) + (lm[0] * 0.01) ** 2

    brute = min(minimize(f, l0, bounds=[(0, None)] * 2, method="L-BFGS-B",
                         options={"ftol": 1e-15, "gtol": 1e-12}).fun
                for l0 in ([0, 0], [1, 1], [5, 0], [0, 5], [3, 3]))
    assert res**2 <= brute * (1 + 1e-9) + 1e-15
    assert res**2 == pytest.approx(brute, rel=1e-6)
    assert np.all(lam >= 0)


def _random_subproblem(n, m, seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.3, 0.7, n)
    low, upp = x - 0.5, x + 0.5
    alpha, beta = x - 0.2, x + 0.2
    p0, q0 = rng.uniform(0.01, 1, n), rng.uniform(0.01, 1, n)
    P, Q = rng.uniform(0.01, 1, (m, n)), rng.uniform(0.01, 1, (m, n))
    b = P @ (1 / (upp - x)) + Q @ (1 / (x - low)) - rng.uniform(-0.1, 0.1, m)
    return (p0, q0, P, Q, b, low, upp, alpha, beta, 1.0, np.zeros(m), np.full(m, 1000.0),
            np.ones(m))


@pytest.mark.parametrize("n,m", [(6, 2), (3, 5)])
def test_newton_reductions_agree(n, m):
    """The (dlam, dz) and (dx, dz) reductions of the Newton system give the same step."""
    args = _random_subproblem(n, m, seed=n + 10 * m)
    rng = np.random.default_rng(1)
    p0, q0, P, Q, b, low, upp, alpha, beta = args[:9]
    x = alpha + rng.uniform(0.1, 0.9, n) * (beta - alpha)
    w = [x, rng.uniform(0.5, 2, m), 0.7, rng.uniform(0.5, 2, m), rng.uniform(0.5, 2, n),
         rng.uniform(0.5, 2, n), rng.uniform(0.5, 2, m), 1.3, rng.uniform(0.5, 2, m)]
    d1 = mma_module._newton_direction(w, 1e-3, *args, True)
    d2 = mma_module._newton_direction(w, 1e-3, *args, False)
    for u, v in zip(d1, d2, strict=True):
        np.testing.assert_allclose(u, v, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("n,m", [(300, 2), (3, 5)])
def test_subproblem_solver_reaches_tolerance(n, m):
    args = _random_subproblem(n, m, seed=7)
    sub = solve_subproblem(*args, tol=1e-9)
    assert sub.converged
    assert sub.residual <= 0.9e-9
    alpha, beta = args[7], args[8]
    assert np.all(sub.x > alpha) and np.all(sub.x < beta)
    assert np.all(sub.lam > 0) and np.all(sub.s > 0)


def test_state_round_trip_is_exact():
    state = mma_init(TOY_X0, *TOY_BOUNDS, MMASettings())
    new_state, _ = mma_update(state, *toy(state.x), TOY_BOUNDS, MMASettings())
    back = MMAState.from_arrays(new_state.to_arrays())
    for k, v in new_state.to_arrays().items():
        assert np.array_equal(np.asarray(getattr(back, k)), v), k


@pytest.mark.parametrize("kwargs,name", [
    (dict(move=-0.1), "move"), (dict(move=1.5), "move"), (dict(asyinit=0.0), "asyinit"),
    (dict(asydecr=1.2), "asydecr"), (dict(asyincr=0.5), "asyincr"), (dict(albefa=1.0), "albefa"),
    (dict(c=-1.0), "c"), (dict(subproblem_tol=0.1), "subproblem_tol"),
    (dict(objective_scale=0.0), "objective_scale"), (dict(scaling="auto"), "scaling"),
    (dict(kkt_tol=-1.0), "kkt_tol"),
])
def test_bad_settings_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        MMASettings(**kwargs)


def test_bad_bounds_start_and_shapes_raise():
    s = MMASettings()
    with pytest.raises(ValueError, match="xmin must be < xmax"):
        mma_init([1.0, 2.0], [0.0, 3.0], [5.0, 2.5], s)
    with pytest.raises(ValueError, match="x0 must lie in"):
        mma_init([1.0, 6.0], 0.0, 5.0, s)
    state = mma_init(TOY_X0, *TOY_BOUNDS, s)
    f0, g, fv, J = toy(state.x)
    with pytest.raises(ValueError, match="df0dx"):
        mma_update(state, f0, g[:2], fv, J, TOY_BOUNDS, s)
    with pytest.raises(ValueError, match="dfdx"):
        mma_update(state, f0, g, fv, J.T, TOY_BOUNDS, s)
    with pytest.raises(ValueError, match="c has"):
        mma_update(state, f0, g, fv, J, TOY_BOUNDS, MMASettings(c=(1.0, 2.0, 3.0)))
    with pytest.raises(ValueError, match="finite"):
        mma_update(state, np.nan, g, fv, J, TOY_BOUNDS, s)


def test_changing_number_of_constraints_raises():
    s = MMASettings()
    state = mma_init(TOY_X0, *TOY_BOUNDS, s)
    state, _ = mma_update(state, *toy(state.x), TOY_BOUNDS, s)
    f0, g, fv, J = toy(state.x)
    with pytest.raises(ValueError, match="m = 1 constraints"):
        mma_update(state, f0, g, fv[:1], J[:1], TOY_BOUNDS, s)
