"""The method of moving asymptotes (MMA), caller-driven ("ask/tell").

Implements the original MMA of Svanberg (1987), "The method of moving asymptotes - a new
method for structural optimization", IJNME 24:359-373, in the form of Svanberg's 2007
notes "MMA and GCMMA - two methods for nonlinear optimization" (KTH), sections 2-5:

* the problem solved is the artificial-variable form (notes, eq. (1.2))::

      min   f_0(x) + a_0 z + sum_i (c_i y_i + d_i y_i^2 / 2)
      s.t.  f_i(x) - a_i z - y_i <= 0,         i = 1..m
            xmin_j <= x_j <= xmax_j,           j = 1..n
            y_i >= 0, z >= 0

  which, for ``a_0 = 1``, ``a_i = 0`` and large ``c_i``, has the solution of the standard
  problem ``min f_0 s.t. f_i <= 0`` with ``y = 0, z = 0`` whenever that one is feasible;
* at each iterate ``x^k`` the functions are replaced by convex separable approximations with
  moving asymptotes ``L^k < x^k < U^k`` (notes, eqs. (3.1)-(3.5)) and move-limit bounds
  ``alpha^k <= x <= beta^k`` (eq. (3.6)); the asymptotes follow the oscillation rule of
  section 3;
* the convex subproblem is solved by the primal-dual interior-point method of section 5 with a
  barrier parameter ``epsi`` driven from 1 down to ``MMASettings.subproblem_tol`` by factors of
  10, each level solved by damped Newton steps until the max-norm of the relaxed KKT residual is
  below ``0.9 epsi``.

The caller evaluates functions and gradients itself and calls :func:`mma_update` once per
iteration; :func:`mma_init` builds the first :class:`MMAState`. All arrays are float64; no
state is kept outside the returned objects.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, fields, replace

import numpy as np
from scipy.optimize import nnls

logger = logging.getLogger(__name__)

__all__ = [
    "MMASettings",
    "MMAState",
    "MMAInfo",
    "SubproblemResult",
    "mma_init",
    "mma_update",
    "solve_subproblem",
    "kkt_residual",
    "stationarity_residual",
    "stopping_reason",
]


def _check_range(name: str, value: float, lo: float, hi: float,
                 lo_open: bool, hi_open: bool) -> None:
    ok_lo = value > lo if lo_open else value >= lo
    ok_hi = value < hi if hi_open else value <= hi
    if not (math.isfinite(value) and ok_lo and ok_hi):
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ValueError(f"{name} = {value!r} is outside its allowed range {lb}{lo}, {hi}{rb}")


@dataclass(frozen=True)
class MMASettings:
    """Parameters of the MMA iteration; immutable, validated on construction.

    Parameters
    ----------
    move : float
        Move limit as a fraction of ``xmax - xmin``: ``|x^{k+1} - x^k| <= move (xmax - xmin)``
        (notes eq. (3.6)). Allowed range (0, 1].
    asyinit : float
        Initial asymptote distance, fraction of ``xmax - xmin`` (iterations 1 and 2). (0, 1].
    asyincr, asydecr : float
        Asymptote expansion (non-oscillating variable) and contraction (oscillating variable)
        factors. ``asyincr`` in [1, 10], ``asydecr`` in (0, 1].
    asymin, asymax : float
        Bounds on ``x - L`` and ``U - x`` as fractions of ``xmax - xmin``. ``0 < asymin <
        asymax``.
    albefa : float
        ``alpha >= L + albefa (x - L)``, ``beta <= U - albefa (U - x)``. (0, 1).
    raa0 : float
        Regularisation of the approximations, ``10^-5`` in the notes eq. (3.3). [0, 1).
    a0 : float
        Coefficient of ``z`` in the objective. > 0.
    a, c, d : float or tuple of float
        Coefficients ``a_i >= 0``, ``c_i >= 0``, ``d_i >= 0`` of the artificial variables;
        a scalar applies to every constraint. ``c_i + d_i > 0`` is required.
    objective_scale : float
        Multiplier applied to ``f_0`` and its gradient before the MMA step. > 0.
    constraint_scale : float or tuple of float
        Multipliers applied to each ``f_i`` and its gradient. > 0.
    scaling : {"none", "initial"}
        ``"initial"`` additionally divides the objective by ``max(|f_0(x^0)|, 1e-12)``, fixed at
        the first iteration and stored in the state (so a resumed run uses the same factor).
    subproblem_tol : float
        Final barrier parameter ``epsi`` of the interior-point solver; the subproblem residual
        (of the scaled problem) ends below ``0.9 subproblem_tol`` in max-norm. (0, 1e-3].
    subproblem_max_newton : int
        Newton iterations allowed per barrier level. >= 1.
    kkt_tol : float
        Stop when a KKT residual of a feasible iterate is at most this: that with the
        multipliers of the subproblem that produced it (:func:`kkt_residual`, max-norm) or
        that with the multipliers that make it smallest (:func:`stationarity_residual`,
        Euclidean norm, an upper bound of its max-norm). >= 0.
    f_tol, x_tol : float
        Also stop when, at a feasible iterate, the relative change of the scaled objective is at
        most ``f_tol`` and the next step ``max_j |x^{k+1}_j - x^k_j| / (xmax_j - xmin_j)`` is at
        most ``x_tol``. >= 0.
    feas_tol : float
        An iterate is feasible when every scaled constraint is ``<= feas_tol``. >= 0.
    """

    move: float = 0.5
    asyinit: float = 0.5
    asyincr: float = 1.2
    asydecr: float = 0.7
    asymin: float = 0.01
    asymax: float = 10.0
    albefa: float = 0.1
    raa0: float = 1e-5
    a0: float = 1.0
    a: float | tuple[float, ...] = 0.0
    c: float | tuple[float, ...] = 1000.0
    d: float | tuple[float, ...] = 1.0
    objective_scale: float = 1.0
    constraint_scale: float | tuple[float, ...] = 1.0
    scaling: str = "none"
    subproblem_tol: float = 1e-9
    subproblem_max_newton: int = 200
    kkt_tol: float = 1e-6
    f_tol: float = 1e-10
    x_tol: float = 1e-6
    feas_tol: float = 1e-6

    def __post_init__(self) -> None:
        _check_range("move", self.move, 0.0, 1.0, True, False)
        _check_range("asyinit", self.asyinit, 0.0, 1.0, True, False)
        _check_range("asyincr", self.asyincr, 1.0, 10.0, False, False)
        _check_range("asydecr", self.asydecr, 0.0, 1.0, True, False)
        _check_range("asymin", self.asymin, 0.0, self.asymax, True, True)
        _check_range("asymax", self.asymax, self.asymin, math.inf, True, True)
        _check_range("albefa", self.albefa, 0.0, 1.0, True, True)
        _check_range("raa0", self.raa0, 0.0, 1.0, False, True)
        _check_range("a0", self.a0, 0.0, math.inf, True, True)
        for name in ("a", "c", "d"):
            for v in np.atleast_1d(np.asarray(getattr(self, name), dtype=float)):
                _check_range(name, float(v), 0.0, math.inf, False, True)
        _check_range("objective_scale", self.objective_scale, 0.0, math.inf, True, True)
        for v in np.atleast_1d(np.asarray(self.constraint_scale, dtype=float)):
            _check_range("constraint_scale", float(v), 0.0, math.inf, True, True)
        if self.scaling not in ("none", "initial"):
            raise ValueError(f"scaling = {self.scaling!r} must be one of 'none', 'initial'")
        _check_range("subproblem_tol", self.subproblem_tol, 0.0, 1e-3, True, False)
        k = self.subproblem_max_newton
        if int(k) != k or k < 1:
            raise ValueError(
                f"subproblem_max_newton = {self.subproblem_max_newton!r} must be an integer >= 1"
            )
        _check_range("kkt_tol", self.kkt_tol, 0.0, math.inf, False, True)
        _check_range("f_tol", self.f_tol, 0.0, math.inf, False, True)
        _check_range("x_tol", self.x_tol, 0.0, math.inf, False, True)
        _check_range("feas_tol", self.feas_tol, 0.0, math.inf, False, True)

    def coefficients(self, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(a, c, d)`` broadcast to shape ``(m,)``; raises ValueError on a length mismatch."""
        out = []
        for name in ("a", "c", "d"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.ndim == 0:
                v = np.full(m, float(v))
            elif v.shape != (m,):
                raise ValueError(
                    f"{name} has {v.size} entries; the problem has m = {m} constraints")
            out.append(v.copy())
        a, c, d = out
        if np.any(c + d <= 0.0):
            raise ValueError(
                "c + d must be > 0 for every constraint (c_i, d_i >= 0, not both zero)")
        return a, c, d

    def constraint_scales(self, m: int) -> np.ndarray:
        """Constraint multipliers broadcast to shape ``(m,)``."""
        v = np.asarray(self.constraint_scale, dtype=float)
        if v.ndim == 0:
            return np.full(m, float(v))
        if v.shape != (m,):
            raise ValueError(
                f"constraint_scale has {v.size} entries; the problem has m = {m} constraints"
            )
        return v.copy()


@dataclass(frozen=True)
class SubproblemResult:
    """Primal-dual solution of one MMA subproblem (notes section 5), shapes ``(n,)``/``(m,)``.

    ``x, y, z`` are primal; ``lam`` multiplies the approximated constraints, ``xsi``/``eta``
    the bounds ``alpha <= x``/``x <= beta``, ``mu`` ``y >= 0``, ``zet`` ``z >= 0``; ``s`` are
    the constraint slacks. ``residual`` is the final relaxed-KKT max-norm, ``newton_iterations``
    the total Newton steps, ``converged`` whether every barrier level met its tolerance.
    """

    x: np.ndarray
    y: np.ndarray
    z: float
    lam: np.ndarray
    xsi: np.ndarray
    eta: np.ndarray
    mu: np.ndarray
    zet: float
    s: np.ndarray
    residual: float
    newton_iterations: int
    converged: bool


@dataclass(frozen=True)
class MMAState:
    """Everything the next MMA iteration needs; checkpointing it allows an exact resume.

    Attributes
    ----------
    iteration : int
        Number of completed MMA updates; ``x`` is the design to evaluate next.
    x, xold1, xold2 : ndarray, shape (n,)
        Design to evaluate, and the two previous designs (equal to ``x`` at the start).
    low, upp : ndarray, shape (n,)
        Asymptotes used to produce ``x`` (meaningful once ``iteration >= 1``).
    move : float
        Current move limit (fraction of ``xmax - xmin``); the driver shrinks it after a failed
        evaluation.
    f0_prev : float
        Scaled objective at ``xold1`` (NaN at the start); for the relative-change test.
    f0_scale : float
        Objective multiplier in use (NaN until fixed at the first update).
    lam, xsi, eta, mu, y, s : ndarray
        Multipliers and slacks of the subproblem whose solution is ``x`` (empty at the start).
    z, zet : float
        Artificial variable and its multiplier from the same subproblem (NaN at the start).
    """

    iteration: int
    x: np.ndarray
    xold1: np.ndarray
    xold2: np.ndarray
    low: np.ndarray
    upp: np.ndarray
    move: float
    f0_prev: float = math.nan
    f0_scale: float = math.nan
    lam: np.ndarray = field(default_factory=lambda: np.zeros(0))
    xsi: np.ndarray = field(default_factory=lambda: np.zeros(0))
    eta: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mu: np.ndarray = field(default_factory=lambda: np.zeros(0))
    y: np.ndarray = field(default_factory=lambda: np.zeros(0))
    s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    z: float = math.nan
    zet: float = math.nan

    def to_arrays(self) -> dict[str, np.ndarray]:
        """All fields as NumPy arrays (0-d for scalars), for ``np.savez``; exact round trip."""
        return {f.name: np.asarray(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_arrays(cls, arrays) -> MMAState:
        """Inverse of :meth:`to_arrays`; ``arrays`` maps each field name to its array."""
        kw = {}
        for f in fields(cls):
            v = np.asarray(arrays[f.name])
            if f.name == "iteration":
                kw[f.name] = int(v)
            elif v.ndim == 0:
                kw[f.name] = float(v)
            else:
                kw[f.name] = np.array(v, dtype=float)
        return cls(**kw)

    @property
    def has_multipliers(self) -> bool:
        """Whether the state carries the multipliers of the subproblem that produced ``x``."""
        return self.lam.size > 0 or self.xsi.size > 0


@dataclass(frozen=True)
class MMAInfo:
    """Diagnostics of one :func:`mma_update` call, all at the evaluated design ``state.x``.

    ``objective``/``constraints`` are unscaled; ``max_violation`` is ``max(0, max_i f_i)`` of
    the scaled constraints; ``kkt`` is the max-norm KKT residual of the scaled problem with the
    multipliers of the previous subproblem (inf at iteration 0, which has no multipliers);
    ``stationarity`` the KKT residual of the scaled problem with the best multipliers
    (:func:`stationarity_residual`); ``rel_change`` is ``|f0 - f0_prev| / max(|f0_prev|,
    1e-12)`` of the scaled objective (inf at iteration 0); ``step`` is the max-norm of
    ``(x^{k+1} - x^k) / (xmax - xmin)``; ``reason`` is "" or the satisfied stopping test.
    """

    iteration: int
    objective: float
    constraints: np.ndarray
    max_violation: float
    kkt: float
    stationarity: float
    rel_change: float
    step: float
    converged: bool
    reason: str
    subproblem: SubproblemResult


def _as_bounds(problem_bounds, n: int) -> tuple[np.ndarray, np.ndarray]:
    xmin, xmax = problem_bounds
    xmin = np.broadcast_to(np.asarray(xmin, dtype=float), (n,)).copy()
    xmax = np.broadcast_to(np.asarray(xmax, dtype=float), (n,)).copy()
    if not (np.all(np.isfinite(xmin)) and np.all(np.isfinite(xmax))):
        raise ValueError("xmin and xmax must be finite")
    if np.any(xmin >= xmax):
        j = int(np.argmax(xmin >= xmax))
        raise ValueError(
            f"xmin must be < xmax for every variable; at j = {j}: xmin = {xmin[j]!r}, "
            f"xmax = {xmax[j]!r}"
        )
    return xmin, xmax


def mma_init(x0, xmin, xmax, settings: MMASettings) -> MMAState:
    """First state: ``x = xold1 = xold2 = x0``, move limit from ``settings``.

    Parameters
    ----------
    x0, xmin, xmax : array_like, shape (n,)
        Start design and bounds (scalars broadcast); ``xmin < xmax`` and ``xmin <= x0 <= xmax``.
    settings : MMASettings

    Returns
    -------
    MMAState

    Raises
    ------
    ValueError
        On bounds with ``xmin >= xmax`` or a start design outside them.
    """
    x0 = np.array(x0, dtype=float).ravel()
    if x0.size == 0 or not np.all(np.isfinite(x0)):
        raise ValueError("x0 must be a non-empty finite vector")
    xmin, xmax = _as_bounds((xmin, xmax), x0.size)
    if np.any(x0 < xmin) or np.any(x0 > xmax):
        j = int(np.argmax((x0 < xmin) | (x0 > xmax)))
        raise ValueError(
            f"x0 must lie in [xmin, xmax]; at j = {j}: x0 = {x0[j]!r} not in "
            f"[{xmin[j]!r}, {xmax[j]!r}]"
        )
    return MMAState(
        iteration=0, x=x0.copy(), xold1=x0.copy(), xold2=x0.copy(),
        low=xmin.copy(), upp=xmax.copy(), move=float(settings.move),
    )


# ---------------------------------------------------------------------------------------------
# Subproblem: primal-dual interior point (Svanberg 2007 notes, section 5)
# ---------------------------------------------------------------------------------------------

def _relaxed_kkt(w, epsi, p0, q0, P, Q, b, low, upp, alpha, beta, a0, a, c, d) -> np.ndarray:
    """Residual of the relaxed KKT conditions (notes eq. (5.5)), stacked in one vector."""
    x, y, z, lam, xsi, eta, mu, zet, s = w
    ux1 = upp - x
    xl1 = x - low
    plam = p0 + P.T @ lam
    qlam = q0 + Q.T @ lam
    gvec = P @ (1.0 / ux1) + Q @ (1.0 / xl1)
    rex = plam / ux1**2 - qlam / xl1**2 - xsi + eta
    rey = c + d * y - mu - lam
    rez = np.array([a0 - zet - a @ lam])
    relam = gvec - a * z - y + s - b
    rexsi = xsi * (x - alpha) - epsi
    reeta = eta * (beta - x) - epsi
    remu = mu * y - epsi
    rezet = np.array([zet * z - epsi])
    res = lam * s - epsi
    return np.concatenate([rex, rey, rez, relam, rexsi, reeta, remu, rezet, res])


def _newton_direction(w, epsi, p0, q0, P, Q, b, low, upp, alpha, beta, a0, a, c, d, m_lt_n):
    """Newton step of the relaxed KKT system, reduced to (dlam, dz) or (dx, dz) (notes 5.3)."""
    x, y, z, lam, xsi, eta, mu, zet, s = w
    ux1 = upp - x
    xl1 = x - low
    plam = p0 + P.T @ lam                               # (n,)
    qlam = q0 + Q.T @ lam
    gvec = P @ (1.0 / ux1) + Q @ (1.0 / xl1)            # (m,)
    G = P / ux1**2 - Q / xl1**2                         # (m, n): d g_i / d x_j
    delx = plam / ux1**2 - qlam / xl1**2 - epsi / (x - alpha) + epsi / (beta - x)
    dely = c + d * y - lam - epsi / y
    delz = a0 - a @ lam - epsi / z
    dellam = gvec - a * z - y - b + epsi / lam
    diagx = 2.0 * (plam / ux1**3 + qlam / xl1**3) + xsi / (x - alpha) + eta / (beta - x)
    diagy = d + mu / y
    diaglamyi = s / lam + 1.0 / diagy
    m = lam.size
    if m_lt_n:
        # (Dly + G Dx^-1 G^T) dlam + a dz = dellam + dely/Dy - G Dx^-1 delx
        # a^T dlam - (zet/z) dz = delz
        A = np.empty((m + 1, m + 1))
        A[:m, :m] = (G / diagx) @ G.T + np.diag(diaglamyi)
        A[:m, m] = a
        A[m, :m] = a
        A[m, m] = -zet / z
        rhs = np.concatenate([dellam + dely / diagy - G @ (delx / diagx), [delz]])
        sol = np.linalg.solve(A, rhs)
        dlam, dz = sol[:m], sol[m]
        dx = -(delx + G.T @ dlam) / diagx
    else:
        # (Dx + G^T Dly^-1 G) dx - G^T Dly^-1 a dz = -delx - G^T Dly^-1 (dellam + dely/Dy), etc.
        inv = 1.0 / diaglamyi
        dellamyi = dellam + dely / diagy
        n = x.size
        A = np.empty((n + 1, n + 1))
        A[:n, :n] = np.diag(diagx) + (G.T * inv) @ G
        axz = -G.T @ (a * inv)
        A[:n, n] = axz
        A[n, :n] = axz
        A[n, n] = zet / z + a @ (a * inv)
        rhs = -np.concatenate([delx + G.T @ (dellamyi * inv), [delz - a @ (dellamyi * inv)]])
        sol = np.linalg.solve(A, rhs)
        dx, dz = sol[:n], sol[n]
        dlam = (G @ dx - a * dz + dellamyi) * inv
    dy = (dlam - dely) / diagy
    dxsi = -xsi + epsi / (x - alpha) - xsi * dx / (x - alpha)
    deta = -eta + epsi / (beta - x) + eta * dx / (beta - x)
    dmu = -mu + epsi / y - mu * dy / y
    dzet = -zet + epsi / z - zet * dz / z
    ds = -s + epsi / lam - s * dlam / lam
    return (dx, dy, dz, dlam, dxsi, deta, dmu, dzet, ds)


def solve_subproblem(p0, q0, P, Q, b, low, upp, alpha, beta, a0, a, c, d,
                     tol: float = 1e-9, max_newton: int = 200) -> SubproblemResult:
    """Solve the MMA subproblem by the primal-dual interior-point method of the 2007 notes.

    Subproblem (notes eq. (4.1))::

        min  sum_j (p0_j/(U_j - x_j) + q0_j/(x_j - L_j)) + a0 z + sum_i (c_i y_i + d_i y_i^2/2)
        s.t. sum_j (P_ij/(U_j - x_j) + Q_ij/(x_j - L_j)) - a_i z - y_i <= b_i
             alpha_j <= x_j <= beta_j,  y >= 0,  z >= 0

    The relaxed KKT conditions (complementarity products set to ``epsi``, notes eq. (5.5)) are
    solved by damped Newton steps for ``epsi = 1, 0.1, ..., tol``; at each level the iteration
    stops when the max-norm of the residual is ``<= 0.9 epsi``. The step keeps every positive
    variable and ``x - alpha``, ``beta - x`` at least 1/101 of its current value, and is halved
    (at most 50 times) until the 2-norm of the residual decreases.

    Parameters
    ----------
    p0, q0 : ndarray, shape (n,)
    P, Q : ndarray, shape (m, n)
    b : ndarray, shape (m,)
    low, upp, alpha, beta : ndarray, shape (n,)
        ``low < alpha < beta < upp``.
    a0 : float
    a, c, d : ndarray, shape (m,)
    tol : float
        Final barrier parameter.
    max_newton : int
        Newton iterations per barrier level.

    Returns
    -------
    SubproblemResult
    """
    n = p0.size
    m = b.size
    args = (p0, q0, P, Q, b, low, upp, alpha, beta, a0, a, c, d)
    x = 0.5 * (alpha + beta)
    w = [
        x, np.ones(m), 1.0, np.ones(m),
        np.maximum(1.0, 1.0 / (x - alpha)), np.maximum(1.0, 1.0 / (beta - x)),
        np.maximum(1.0, 0.5 * c), 1.0, np.ones(m),
    ]
    n_levels = max(0, int(round(-math.log10(tol))))
    levels = [10.0**-k for k in range(n_levels + 1)]
    if levels[-1] > tol:
        levels.append(tol)
    total_newton = 0
    converged = True
    rmax = math.inf
    m_lt_n = m < n
    for epsi in levels:
        r = _relaxed_kkt(w, epsi, *args)
        rnorm = np.linalg.norm(r)
        rmax = np.max(np.abs(r))
        it = 0
        while rmax > 0.9 * epsi and it < max_newton:
            it += 1
            dw = _newton_direction(w, epsi, *args, m_lt_n)
            x, dx = w[0], dw[0]
            ratios = [-1.01 * dx / (x - alpha), 1.01 * dx / (beta - x)]
            for k in range(1, 9):
                ratios.append(np.atleast_1d(-1.01 * dw[k] / w[k]))
            step = 1.0 / max(1.0, max(float(np.max(rr)) if rr.size else 0.0 for rr in ratios))
            w_old = w
            for _ in range(51):
                w = [wk + step * dk for wk, dk in zip(w_old, dw, strict=True)]
                r_new = _relaxed_kkt(w, epsi, *args)
                rnew_norm = np.linalg.norm(r_new)
                if rnew_norm < rnorm:
                    break
                step *= 0.5
            r = r_new
            rnorm = rnew_norm
            rmax = np.max(np.abs(r))
        total_newton += it
        if rmax > 0.9 * epsi:
            converged = False
            logger.warning(
                "MMA subproblem: barrier level epsi=%.1e not reached after %d Newton steps "
                "(residual %.3e)", epsi, it, rmax,
            )
    x, y, z, lam, xsi, eta, mu, zet, s = w
    return SubproblemResult(
        x=x, y=y, z=float(z), lam=lam, xsi=xsi, eta=eta, mu=mu, zet=float(zet), s=s,
        residual=float(rmax), newton_iterations=total_newton, converged=converged,
    )


# ---------------------------------------------------------------------------------------------
# KKT residual of the original (scaled) problem
# ---------------------------------------------------------------------------------------------

def scaled_violation(fval, settings: MMASettings) -> float:
    """``max(0, max_i c_i f_i)`` of the constraint values ``fval`` (m,) scaled by
    ``settings.constraint_scales``; 0 for an unconstrained problem (the ``max_violation`` of
    :class:`MMAInfo`, compared with ``feas_tol``).
    """
    fval = np.atleast_1d(np.asarray(fval, dtype=float))
    if not fval.size:
        return 0.0
    return float(max(0.0, np.max(settings.constraint_scales(fval.size) * fval)))


def kkt_residual(x, y, z, lam, xsi, eta, mu, zet, s, xmin, xmax, df0dx, fval, dfdx,
                 a0, a, c, d) -> tuple[float, float]:
    """KKT residual of the artificial-variable problem (notes eq. (1.2)) at ``x``.

    The multipliers are those of the subproblem whose solution is ``x`` (Svanberg's
    ``kktcheck`` convention); ``xsi``/``eta`` are read as multipliers of the *original* bounds
    ``xmin``/``xmax``, so a move limit still active at ``x`` shows as a non-zero residual.
    Components::

        df0dx + dfdx^T lam - xsi + eta,   c + d y - mu - lam,   a0 - zet - a^T lam,
        fval - a z - y + s,   xsi (x - xmin),   eta (xmax - x),   mu y,   zet z,   lam s

    Parameters
    ----------
    x : ndarray, shape (n,)
    y, lam, mu, s : ndarray, shape (m,)
    z, zet : float
    xsi, eta, xmin, xmax, df0dx : ndarray, shape (n,)
    fval : ndarray, shape (m,)
    dfdx : ndarray, shape (m, n)
    a0 : float
    a, c, d : ndarray, shape (m,)

    Returns
    -------
    norm2, normmax : float
        Euclidean and max-norm of the stacked residual.
    """
    r = np.concatenate([
        df0dx + dfdx.T @ lam - xsi + eta,
        c + d * y - mu - lam,
        [a0 - zet - a @ lam],
        fval - a * z - y + s,
        xsi * (x - xmin),
        eta * (xmax - x),
        mu * y,
        [zet * z],
        lam * s,
    ])
    return float(np.linalg.norm(r)), float(np.max(np.abs(r)))


def _stationarity_terms(lam, x, df0dx, dfdx, xmin, xmax):
    """``r`` (stationarity of the Lagrangian) and its weight ``d / sqrt(1 + d^2)`` in
    :func:`stationarity_residual` at ``lam``, ``d`` the distance to the bound ``-r`` points at.
    """
    r = df0dx + dfdx.T @ lam
    d = np.where(r > 0.0, x - xmin, xmax - x)
    return r, d / np.sqrt(1.0 + d**2)


def stationarity_residual(x, df0dx, fval, dfdx, xmin, xmax, lam0=None,
                          max_rounds: int = 50) -> tuple[float, np.ndarray]:
    """KKT residual of ``min f0 s.t. f_i <= 0, xmin <= x <= xmax`` at ``x`` with the
    multipliers that make it smallest, and those multipliers.

    :func:`kkt_residual` uses the multipliers of the MMA subproblem whose solution is ``x``,
    which lag the iterate: while the iterates still move (or a variable oscillates near a
    bound) that residual can stay large at a point that is nearly stationary. This measure asks
    instead whether *any* multipliers make ``x`` a KKT point. With ``r = df0dx + dfdx^T lam``
    it is::

        min over lam >= 0, xsi >= 0, eta >= 0 of
            |r - xsi + eta|^2 + |xsi (x - xmin)|^2 + |eta (xmax - x)|^2
            + |lam max(-fval, 0)|^2 + |max(fval, 0)|^2

    the same components as :func:`kkt_residual` with ``y = z = 0``. The bound multipliers
    minimise in closed form, leaving per variable ``r_j^2 d_j^2 / (1 + d_j^2)`` with ``d_j`` the
    distance to the bound that ``-r_j`` points at (zero for a variable held at its bound by
    its gradient). The rest is convex and piecewise quadratic in ``lam``; it is minimised
    exactly by non-negative least squares on the sign pattern of ``r``, repeated until the
    pattern no longer changes (at that fixed point the minimiser of the piece satisfies the
    optimality conditions of the whole function).

    Parameters
    ----------
    x, df0dx, xmin, xmax : ndarray, shape (n,)
    fval : ndarray, shape (m,)
    dfdx : ndarray, shape (m, n)
    lam0 : ndarray, shape (m,), optional
        Start multipliers (e.g. MMA's); default zeros.
    max_rounds : int
        Sign-pattern rounds; the best point found is returned if the pattern still changes.

    Returns
    -------
    residual : float
        Euclidean norm of the residual at the best multipliers (an upper bound of its
        max-norm, the norm of :func:`kkt_residual`).
    lam : ndarray, shape (m,)
    """
    x, df0dx, xmin, xmax = (np.asarray(v, dtype=float) for v in (x, df0dx, xmin, xmax))
    fval = np.atleast_1d(np.asarray(fval, dtype=float))
    dfdx = np.asarray(dfdx, dtype=float).reshape(fval.size, x.size)
    slack = np.maximum(-fval, 0.0)
    infeas2 = float(np.sum(np.maximum(fval, 0.0)**2))

    def value(lam):
        r, w = _stationarity_terms(lam, x, df0dx, dfdx, xmin, xmax)
        return float(np.sum((w * r)**2) + np.sum((lam * slack)**2)) + infeas2

    lam = np.zeros(fval.size) if lam0 is None else np.maximum(np.asarray(lam0, float), 0.0)
    best_lam, best = lam.copy(), value(lam)
    pattern = None
    for _ in range(max_rounds):
        r, w = _stationarity_terms(lam, x, df0dx, dfdx, xmin, xmax)
        new_pattern = r > 0.0
        if pattern is not None and np.array_equal(new_pattern, pattern):
            break
        pattern = new_pattern
        A = np.vstack([w[:, None] * dfdx.T, np.diag(slack)])
        b = np.concatenate([-w * df0dx, np.zeros(fval.size)])
        lam, _ = nnls(A, b)
        v = value(lam)
        if v < best:
            best_lam, best = lam.copy(), v
    return math.sqrt(best), best_lam


# ---------------------------------------------------------------------------------------------
# One MMA iteration
# ---------------------------------------------------------------------------------------------

def _check_gradients(n, f0, df0dx, fval, dfdx):
    f0 = float(f0)
    df0dx = np.asarray(df0dx, dtype=float)
    if df0dx.shape != (n,):
        raise ValueError(f"df0dx has shape {df0dx.shape}; expected (n,) = ({n},)")
    fval = np.atleast_1d(np.asarray(fval, dtype=float))
    if fval.ndim != 1:
        raise ValueError(f"fval has shape {fval.shape}; expected (m,)")
    m = fval.size
    dfdx = np.asarray(dfdx, dtype=float)
    if m == 1 and dfdx.shape == (n,):
        dfdx = dfdx.reshape(1, n)
    if dfdx.shape != (m, n):
        raise ValueError(f"dfdx has shape {dfdx.shape}; expected (m, n) = ({m}, {n})")
    if not (math.isfinite(f0) and np.all(np.isfinite(df0dx)) and np.all(np.isfinite(fval))
            and np.all(np.isfinite(dfdx))):
        raise ValueError("f0, df0dx, fval and dfdx must be finite")
    return f0, df0dx, fval, dfdx


def stopping_reason(settings: MMASettings, max_violation: float, kkt: float,
                    stationarity: float, rel_change: float, step: float) -> str:
    """The stopping test of :func:`mma_update`: "" or the test that the iterate satisfies.

    A feasible iterate (``max_violation <= feas_tol``) stops when its KKT residual with the
    subproblem's multipliers (``kkt``) or with the best multipliers (``stationarity``) is at
    most ``kkt_tol``, or when ``rel_change <= f_tol`` and ``step <= x_tol``. Either residual
    at most ``kkt_tol`` shows multipliers that make the iterate a KKT point to that tolerance;
    the subproblem's lag the iterate, and in the paper-size runs they kept MMA's residual
    above the tolerance for 1-55 iterations after the best multipliers' had met it
    (docs/optimize.md, "KKT measure and stopping rule").
    """
    if max_violation > settings.feas_tol:
        return ""
    if kkt <= settings.kkt_tol:
        return f"kkt residual {kkt:.3e} <= kkt_tol {settings.kkt_tol:.1e}"
    if stationarity <= settings.kkt_tol:
        return (f"kkt residual with the best multipliers {stationarity:.3e} <= kkt_tol "
                f"{settings.kkt_tol:.1e}")
    if rel_change <= settings.f_tol and step <= settings.x_tol:
        return (f"relative objective change {rel_change:.3e} <= f_tol {settings.f_tol:.1e}"
                f" and step {step:.3e} <= x_tol {settings.x_tol:.1e}")
    return ""


def mma_update(state: MMAState, f0, df0dx, fval, dfdx, problem_bounds,
               settings: MMASettings) -> tuple[MMAState, MMAInfo]:
    """One MMA iteration: stopping test at ``state.x``, then the next design.

    Given the functions at ``x^k = state.x``, update the asymptotes (notes section 3:
    ``L = x - asyinit (xmax - xmin)`` for ``k <= 2``, else ``L = x^k - gamma (x^{k-1} - L^{k-1})``
    with ``gamma = asyincr, asydecr, 1`` as ``(x^k - x^{k-1})(x^{k-1} - x^{k-2})`` is positive,
    negative, zero, clipped to ``[asymin, asymax] (xmax - xmin)`` from ``x``; ``U``
    symmetrically), the move bounds ``alpha = max(xmin, L + albefa (x - L), x - move (xmax -
    xmin))`` and ``beta`` symmetrically, the approximation coefficients (notes eq. (3.3))::

        p_ij = (U_j - x_j)^2 (1.001 (df_i/dx_j)^+ + 0.001 (df_i/dx_j)^- + raa0/(xmax_j - xmin_j))
        q_ij = (x_j - L_j)^2 (0.001 (df_i/dx_j)^+ + 1.001 (df_i/dx_j)^- + raa0/(xmax_j - xmin_j))

    and solve the subproblem (:func:`solve_subproblem`).

    Parameters
    ----------
    state : MMAState
    f0 : float
        Objective at ``state.x`` (unscaled).
    df0dx : array_like, shape (n,)
    fval : array_like, shape (m,)
        Constraint values, feasible when ``<= 0``.
    dfdx : array_like, shape (m, n)
        Constraint gradients (shape ``(n,)`` accepted for ``m = 1``).
    problem_bounds : tuple of array_like
        ``(xmin, xmax)``, each shape (n,) or scalar.
    settings : MMASettings

    Returns
    -------
    new_state : MMAState
        With ``x`` the next design to evaluate.
    info : MMAInfo
        Diagnostics at ``state.x``; ``info.converged`` means ``state.x`` satisfies the
        stopping rule: feasible (``max_i f_i <= feas_tol``, scaled) and either ``kkt <=
        kkt_tol``, ``stationarity <= kkt_tol`` or (``rel_change <= f_tol`` and ``step <=
        x_tol``) (:func:`stopping_reason`).

    Raises
    ------
    ValueError
        On gradient shapes that do not match ``n = state.x.size`` and ``m = fval.size``.
    """
    x = state.x
    n = x.size
    f0, df0dx, fval, dfdx = _check_gradients(n, f0, df0dx, fval, dfdx)
    m = fval.size
    xmin, xmax = _as_bounds(problem_bounds, n)
    a, c, d = settings.coefficients(m)
    a0 = float(settings.a0)

    f0_scale = state.f0_scale
    if not math.isfinite(f0_scale):
        f0_scale = float(settings.objective_scale)
        if settings.scaling == "initial":
            f0_scale /= max(abs(f0), 1e-12)
    fscale = settings.constraint_scales(m)
    f0s = f0_scale * f0
    df0s = f0_scale * df0dx
    fs = fscale * fval
    dfs = fscale[:, None] * dfdx

    # Stopping test at x^k with the multipliers of the subproblem that produced x^k.
    max_violation = scaled_violation(fval, settings)
    if state.has_multipliers and state.lam.size != m:
        raise ValueError(
            f"fval has m = {m} constraints; the previous iterations had {state.lam.size}")
    if state.has_multipliers:
        _, kkt = kkt_residual(x, state.y, state.z, state.lam, state.xsi, state.eta, state.mu,
                              state.zet, state.s, xmin, xmax, df0s, fs, dfs, a0, a, c, d)
    else:
        kkt = math.inf
    stationarity = stationarity_residual(x, df0s, fs, dfs, xmin, xmax,
                                         lam0=state.lam if state.has_multipliers else None)[0]
    if math.isfinite(state.f0_prev):
        rel_change = abs(f0s - state.f0_prev) / max(abs(state.f0_prev), 1e-12)
    else:
        rel_change = math.inf
    # Asymptotes (notes section 3).
    span = xmax - xmin
    if state.iteration < 2:
        low = x - settings.asyinit * span
        upp = x + settings.asyinit * span
    else:
        sign = (x - state.xold1) * (state.xold1 - state.xold2)
        gamma = np.ones(n)
        gamma[sign > 0.0] = settings.asyincr
        gamma[sign < 0.0] = settings.asydecr
        low = x - gamma * (state.xold1 - state.low)
        upp = x + gamma * (state.upp - state.xold1)
        low = np.clip(low, x - settings.asymax * span, x - settings.asymin * span)
        upp = np.clip(upp, x + settings.asymin * span, x + settings.asymax * span)
    alpha = np.maximum.reduce([low + settings.albefa * (x - low), x - state.move * span, xmin])
    beta = np.minimum.reduce([upp - settings.albefa * (upp - x), x + state.move * span, xmax])

    # Approximations (notes eq. (3.3)).
    ux2 = (upp - x) ** 2
    xl2 = (x - low) ** 2
    reg = settings.raa0 / span
    p0 = ux2 * (1.001 * np.maximum(df0s, 0.0) + 0.001 * np.maximum(-df0s, 0.0) + reg)
    q0 = xl2 * (0.001 * np.maximum(df0s, 0.0) + 1.001 * np.maximum(-df0s, 0.0) + reg)
    P = ux2 * (1.001 * np.maximum(dfs, 0.0) + 0.001 * np.maximum(-dfs, 0.0) + reg)
    Q = xl2 * (0.001 * np.maximum(dfs, 0.0) + 1.001 * np.maximum(-dfs, 0.0) + reg)
    b = P @ (1.0 / (upp - x)) + Q @ (1.0 / (x - low)) - fs

    sub = solve_subproblem(p0, q0, P, Q, b, low, upp, alpha, beta, a0, a, c, d,
                           tol=settings.subproblem_tol,
                           max_newton=int(settings.subproblem_max_newton))
    xnew = np.clip(sub.x, xmin, xmax)
    step = float(np.max(np.abs(xnew - x) / span))
    reason = stopping_reason(settings, max_violation, kkt, stationarity, rel_change, step)
    new_state = replace(
        state, iteration=state.iteration + 1, x=xnew, xold1=x.copy(), xold2=state.xold1.copy(),
        low=low, upp=upp, f0_prev=f0s, f0_scale=f0_scale,
        lam=sub.lam, xsi=sub.xsi, eta=sub.eta, mu=sub.mu, y=sub.y, s=sub.s, z=sub.z, zet=sub.zet,
    )
    info = MMAInfo(
        iteration=state.iteration, objective=f0, constraints=fval.copy(),
        max_violation=max_violation, kkt=kkt, stationarity=stationarity,
        rel_change=rel_change, step=step,
        converged=bool(reason), reason=reason, subproblem=sub,
    )
    logger.debug(
        "MMA iter %d: f0=%.10g max viol=%.3e kkt=%.3e (best multipliers %.3e) change=%.3e "
        "step=%.3e (subproblem %d Newton, res %.1e)", state.iteration, f0, max_violation, kkt,
        stationarity, rel_change, step, sub.newton_iterations, sub.residual,
    )
    return new_state, info
