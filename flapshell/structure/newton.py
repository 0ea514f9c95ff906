"""Newton machinery shared by the static and dynamic shell solvers.

:class:`NewtonSettings` holds the controls of one Newton solve (tolerances, iteration limit,
modified Newton, backtracking, early give-up); :class:`NewtonFactor` is the checked sparse LU
of a Newton matrix; :func:`stagnated` is the round-off-floor test; :func:`as_load`,
:func:`load_derivative` and :func:`restrict` turn a load specification (array or callable,
with its Jacobian) into what a Newton iteration uses. A solve that fails raises
:class:`NewtonConvergenceError`, which names the step, the iterations and the residuals.

Convergence: ||R_free|| <= tol * scale, with scale the largest of ||R_0||, ||F||, and the norms
of the element-level parts of the residual at the first iteration (the paper's 1e-6 on the
residual norm, made relative to the force level so that it sits above the round-off floor of
the assembled sums).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

log = logging.getLogger(__name__)


class NewtonConvergenceError(RuntimeError):
    """Newton did not converge: carries the step, the iteration count and the residual history."""

    def __init__(self, step, iterations: int, residual_history, what: str = "time step",
                 attempts: str | None = None, reason: str | None = None):
        self.step = step
        self.iterations = iterations
        self.residual_history = list(residual_history)
        self.reason = reason
        hist = ", ".join(f"{r:.3e}" for r in self.residual_history)
        tried = f" (tried: {attempts})" if attempts else ""
        why = f" ({reason})" if reason else ""
        super().__init__(f"Newton did not converge at {what} {step} after {iterations} iterations"
                         f"{why}{tried}; residual norms: [{hist}]")


@dataclass(frozen=True)
class NewtonSettings:
    """Controls of one Newton solve of a structural step.

    tol : relative residual tolerance (paper: 1e-6); atol : absolute tolerance (N, default 0).
    max_iter : Newton iteration limit.
    modified : False: full Newton (AD tangent re-assembled and factorized every iteration).
        True: modified Newton, the factorization is kept while the residual norm drops by at
        least ``tangent_refresh_ratio`` per iteration and refreshed otherwise. Both converge
        to the same residual tolerance.
    max_backtracks : an update that grows the residual norm more than ``backtrack_growth``
        times (or makes it non-finite) is halved up to this many times (0: plain Newton).
        Large steps of the thin shell otherwise overshoot into the stiff membrane directions
        (seen: 4.8 -> 3.5e4); smaller increases are left to Newton: near the round-off floor
        the residual norm is noise, and halving them slows the ordinary steps down.
    backtrack_growth : residual growth factor that triggers a halving (default 10). >= 1.
    divergence_ratio : None (run to ``max_iter``), or give up as soon as a residual norm
        exceeds this multiple of the first one (> 1), so that a caller with a better fallback
        does not spend ``max_iter`` iterations on a divergence.
    final_update : once the residual test passes, apply one more Newton update with the last
        factorization (one back substitution, no new tangent). The test measures one norm of a
        residual that mixes forces and moments of a badly conditioned thin shell, so a residual
        below the tolerance can leave the soft bending modes much less converged than the
        stiff ones; the Newton update does not depend on that scaling and removes the error of
        every mode to second order (to first order with a modified Newton factorization), at
        the cost of one back substitution (its measured effect on C_T and C_P:
        docs/structure.md, "Solvers"). Without a factorization (the start already met the
        tolerance) there is nothing to apply.
    mixed : the mixed-integration-point iteration of the dynamic step (Magisano, Leonetti &
        Garcea, CMAME 313 (2017) 986-1005): the elements' local deformations, whose stresses
        make the geometric stiffness, are unknowns of their own, updated by their
        linearization, so that the geometric stiffness does not carry the spurious membrane
        stress of a trial displacement (docs/structure.md, "Solvers"). The residual, the
        test and the solution are those of the displacement equations.
    """

    tol: float = 1e-6
    atol: float = 0.0
    max_iter: int = 25
    modified: bool = False
    tangent_refresh_ratio: float = 0.25
    max_backtracks: int = 6
    backtrack_growth: float = 10.0
    divergence_ratio: float | None = None
    final_update: bool = True
    mixed: bool = True

    def __post_init__(self) -> None:
        if not self.tol > 0.0 or not self.atol >= 0.0:
            raise ValueError(f"tol = {self.tol!r} must be > 0 and atol = {self.atol!r} >= 0")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) or self.max_iter < 0:
            raise ValueError(f"max_iter = {self.max_iter!r} must be an integer >= 0")
        if not self.backtrack_growth >= 1.0:
            raise ValueError(f"backtrack_growth = {self.backtrack_growth!r} must be >= 1")
        if self.divergence_ratio is not None and not self.divergence_ratio > 1.0:
            raise ValueError(f"divergence_ratio = {self.divergence_ratio!r} must be None or > 1")


class MixedState(NamedTuple):
    """The local deformations of the mixed-integration-point iteration at a solution: q
    (n_el, 18), whose stresses make the geometric stiffness, and the Jacobian dq/dd
    (n_el, 18, 18) that linearizes them. A start for the next solve (the next step, or the next
    sub-iteration of the same step).
    """

    q: np.ndarray
    jac: np.ndarray


class Linearization(NamedTuple):
    """The local deformations q(d_k) (n_el, 18) at the nodal DOFs d_k (n_nodes, 6) and their
    Jacobian J(d_k) (n_el, 18, 18): the mixed iteration's local deformations at a later
    iterate d follow it, q~ = q(d_k) + J(d_k) (d - d_k) element by element (:meth:`at`).
    """

    q: np.ndarray
    d: np.ndarray
    jac: np.ndarray

    def at(self, d, triangles) -> np.ndarray:
        """(n_el, 18) q~ at the nodal DOFs ``d`` (n_nodes, 6); ``triangles`` (n_el, 3)."""
        return self.q + np.matmul(self.jac, (d - self.d)[triangles].reshape(-1, 18, 1))[..., 0]


@dataclass
class StepReport:
    """Newton record of one step."""

    iterations: int
    residual_history: list
    assembly_time: float = 0.0
    factor_time: float = 0.0
    n_factorizations: int = 0
    factor: object = None  # the last Newton factorization (reusable by a modified Newton)
    stress: MixedState | None = None  # the mixed iteration's local deformations at the solution


class NewtonFactor:
    """Sparse LU of a generalized-alpha Newton matrix, with a checked fast path.

    The dynamic Newton matrix (tangent + c_a M + gyroscopic/frame blocks) has a symmetric
    pattern and a dominant symmetric positive part, so SuperLU in symmetric mode (minimum
    degree on A^T + A, diagonal pivots) factors it faster than the default COLAMD with partial
    pivoting, with the same backward error (docs/performance.md, "Structure"). Every solve checks the backward error
    ||K x - r||_inf / (||K||_inf ||x||_inf + ||r||_inf); above 1e-13, or if the diagonal-pivot
    factorization fails, the matrix is refactored with the default (partial pivoting) and the
    solve repeated, so an indefinite or strongly non-symmetric matrix (follower-load
    Jacobians) gets the robust factorization.

    ``check_every`` False checks only the first solve (a preconditioner, whose solves need not
    be exact: the adjoint's GMRES, which checks its own residual).
    """

    _BACKWARD_TOL = 1e-13

    def __init__(self, kt, check_every: bool = True):
        self.kt = kt
        self.checked = False
        self.check_every = check_every
        self.k_norm = spla.norm(kt, np.inf)
        try:
            self.lu = spla.splu(kt, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                options=dict(SymmetricMode=True))
        except RuntimeError:
            self._fallback()

    def _fallback(self):
        self.lu = spla.splu(self.kt)
        self.checked = True

    def solve(self, r, trans: str = "N"):
        """The solution x of K x = r (``trans`` "T": K^T x = r); above the backward-error
        bound, refactored with partial pivoting and solved again (class docstring).
        """
        x = self.lu.solve(r, trans=trans)
        if not self.checked:
            k_norm = spla.norm(self.kt, 1) if trans == "T" else self.k_norm  # ||K^T||_inf = ||K||_1
            scale = k_norm * np.max(np.abs(x)) + np.max(np.abs(r))
            kx = self.kt.T @ x if trans == "T" else self.kt @ x
            err = np.max(np.abs(kx - r))
            if not (err <= self._BACKWARD_TOL * scale):
                log.debug("diagonal-pivot LU backward error %.1e > %.0e: refactoring with partial pivoting",
                          err / scale if scale > 0 else np.inf, self._BACKWARD_TOL)
                self._fallback()
                x = self.lu.solve(r, trans=trans)
            elif not self.check_every:
                self.checked = True
        return x


def stagnated(res_hist, scale) -> bool:
    """True when Newton has hit its round-off floor: three iterations without halving the
    residual after it fell below 1e-4 of the force scale (the corotational membrane forces of
    stiff, nearly rigid elements carry round-off of order eps * E t * size).
    """
    if len(res_hist) < 4 or res_hist[-1] > 1e-4 * scale:
        return False
    r = res_hist[-4:]
    if all(r[i + 1] > 0.5 * r[i] for i in range(3)):
        log.debug("Newton stagnated at its round-off floor: %s", res_hist)
        return True
    return False


def as_load(load, n_nodes):
    """Normalize a load spec: None, a constant (n_nodes, 6) array, or a callable."""
    if load is None:
        return None
    if callable(load):
        return load
    arr = np.asarray(load, dtype=float)
    if arr.shape != (n_nodes, 6):
        raise ValueError(f"load must have shape ({n_nodes}, 6) or be callable, got {arr.shape}")
    return arr


def load_derivative(jac_spec, fn, args):
    """Dense or sparse (6n, 6n) dF/dd for a callable load, or None."""
    if jac_spec is None:
        return None
    if isinstance(jac_spec, str):
        if jac_spec != "auto":
            raise ValueError(f"load jacobian must be None, 'auto' or a callable, got {jac_spec!r}")
        *lead, d = args
        j = jax.jacfwd(lambda dd: jnp.asarray(fn(*lead, dd)).reshape(-1))(jnp.asarray(d))
        return np.asarray(j).reshape(d.size, d.size)
    return jac_spec(*args)


def restrict(model, j_full):
    """Free-free block of a full (6n, 6n) dense or sparse matrix, as CSC."""
    f = model.free
    if sp.issparse(j_full):
        return sp.csc_matrix(sp.csr_matrix(j_full)[f][:, f])
    return sp.csc_matrix(np.asarray(j_full)[np.ix_(f, f)])
