"""Test problems for the MMA driver, with their published or closed-form optima.

Sources
-------
* Five-segment cantilever beam: Svanberg (1987), "The method of moving asymptotes - a new
  method for structural optimization", IJNME 24:359-373, the five-segment cantilever beam
  example: ``min 0.0624 sum(x)`` s.t. ``61/x1^3 + 37/x2^3 + 19/x3^3 + 7/x4^3 + 1/x5^3 <= 1``,
  start ``x = 5``, bounds ``[1, 10]``. Lagrange conditions give ``x_j = S^(1/3) c_j^(1/4)`` with
  ``S = sum_j c_j^(1/4)`` and ``f* = 0.0624 S^(4/3) = 1.339956360599074``.
* Three-variable toy problem: Svanberg (2007), "MMA and GCMMA - two methods for nonlinear
  optimization", KTH notes, its three-variable example: ``min x1^2 + x2^2 + x3^2`` s.t.
  ``(x1-5)^2 + (x2-2)^2 + (x3-1)^2 <= 9``, ``(x1-3)^2 + (x2-4)^2 + (x3-3)^2 <= 9``,
  ``0 <= x <= 5``, start ``(4, 3, 2)``; ``f* = 8.770245902791999`` at
  ``x* = (2.01751859, 1.78001144, 1.23750715)``.
"""

import numpy as np

from flapshell.optimize.mma import mma_init, mma_update


def solve(fun, x0, bounds, settings, max_iter):
    """Iterate flapshell's MMA on ``fun`` until its stopping rule or ``max_iter`` iterations.

    Returns ``(state, infos)``: the state whose design met the rule (or the last one) and the
    per-iteration diagnostics.
    """
    state = mma_init(x0, *bounds, settings)
    infos = []
    for _ in range(max_iter):
        new_state, info = mma_update(state, *fun(state.x), bounds, settings)
        infos.append(info)
        if info.converged:
            return state, infos
        state = new_state
    return state, infos

BEAM_C = np.array([61.0, 37.0, 19.0, 7.0, 1.0])
BEAM_F_STAR = 1.339956360599074
BEAM_X_STAR_PUBLISHED = np.array([6.016016, 5.309174, 4.494330, 3.501475, 2.152665])
BEAM_X0 = np.full(5, 5.0)
BEAM_BOUNDS = (1.0, 10.0)

TOY_F_STAR = 8.770245902791999
TOY_X_STAR = np.array([2.01751859, 1.78001144, 1.23750715])
TOY_X0 = np.array([4.0, 3.0, 2.0])
TOY_BOUNDS = (0.0, 5.0)
_TOY_C1 = np.array([5.0, 2.0, 1.0])
_TOY_C2 = np.array([3.0, 4.0, 3.0])


def beam_x_star() -> np.ndarray:
    """Closed-form optimum of the beam: ``x_j = S^(1/3) c_j^(1/4)``."""
    r = BEAM_C**0.25
    return np.sum(r) ** (1.0 / 3.0) * r


def beam(x):
    """Objective, gradient, constraint (shape (1,)) and its Jacobian (1, 5) of the beam."""
    x = np.asarray(x, dtype=float)
    return (0.0624 * np.sum(x), np.full(5, 0.0624),
            np.array([np.sum(BEAM_C / x**3) - 1.0]), (-3.0 * BEAM_C / x**4)[None, :])


def toy(x):
    """Objective, gradient, constraints (2,) and Jacobian (2, 3) of the toy problem."""
    x = np.asarray(x, dtype=float)
    fval = np.array([np.sum((x - _TOY_C1) ** 2) - 9.0, np.sum((x - _TOY_C2) ** 2) - 9.0])
    return x @ x, 2.0 * x, fval, np.vstack([2.0 * (x - _TOY_C1), 2.0 * (x - _TOY_C2)])


def separable_quadratic(n: int, seed: int = 0):
    """``min sum w_j (x_j - t_j)^2 / 2`` s.t. ``sum m_j x_j <= M``, ``0 <= x <= 1``.

    Returns ``(evaluate, x0, x_star, f_star)``. The optimum is ``x_j = clip(t_j - lam m_j / w_j,
    0, 1)`` with the multiplier ``lam > 0`` found by bisection on the (monotone) mass; the
    targets are drawn so that the mass constraint is active.
    """
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.5, 2.0, n)
    t = rng.uniform(0.2, 1.2, n)          # some targets above the upper bound
    m = rng.uniform(0.5, 1.5, n)
    mass_cap = 0.5 * np.sum(m * np.clip(t, 0.0, 1.0))

    def x_of(lam):
        return np.clip(t - lam * m / w, 0.0, 1.0)

    lo, hi = 0.0, 10.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if m @ x_of(mid) > mass_cap else (lo, mid)
    x_star = x_of(0.5 * (lo + hi))
    f_star = 0.5 * np.sum(w * (x_star - t) ** 2)

    def evaluate(x):
        x = np.asarray(x, dtype=float)
        return (0.5 * np.sum(w * (x - t) ** 2), w * (x - t),
                np.array([m @ x / mass_cap - 1.0]), (m / mass_cap)[None, :])

    x0 = np.full(n, 0.5)
    return evaluate, x0, x_star, f_star
