"""Static Newton with load stepping and generalized-alpha dynamics with Newton at each step.

Equations of motion in the (possibly rotating) body frame, paper Eq. (1):

    M u_tt + C u_t + P(u) + r_frame(u, u_t, t) = F(u, t),   C = alpha M,

with r_frame the Euler / centrifugal / Coriolis terms of :mod:`~flapshell.structure.rotating`
and F external (possibly configuration-dependent, "follower") loads.

Generalized-alpha (J. Chung & G.M. Hulbert, J. Appl. Mech. 60 (1993) 371-375), with
rho_inf the spectral radius at infinite frequency:

    alpha_m = (2 rho - 1)/(rho + 1), alpha_f = rho/(rho + 1),
    gamma = 1/2 - alpha_m + alpha_f, beta = (1 - alpha_m + alpha_f)^2 / 4,
    u_{n+1} = u_n + dt v_n + dt^2 ((1/2 - beta) a_n + beta a_{n+1}),
    v_{n+1} = v_n + dt ((1 - gamma) a_n + gamma a_{n+1}),
    R(u_{n+1}) = M a_m + C v_f + P(u_f) + r_frame(u_f, v_f, t_f) - F(u_f, t_f) = 0,
    x_m = (1 - alpha_m) x_{n+1} + alpha_m x_n,  x_f = (1 - alpha_f) x_{n+1} + alpha_f x_n.

The unknown of Newton is u_{n+1}; the residual :func:`gen_alpha_residual` is a pure JAX function
of (u_{n+1}, u_n, v_n, a_n, thickness, loads, frame rates), the one the discrete adjoint will
differentiate. The Newton tangent is the sparse assembly of the element AD tangents plus the
exact (linear) mass, damping and frame blocks; a test holds it to ``jax.jacfwd`` of the residual.

Convergence: ||R_free|| <= tol * scale, with scale the largest of ||R_0||, ||F||, and the norms
of the element-level internal, inertia + damping and frame parts of the residual at the first
iteration (the paper's 1e-6 on the residual norm, made relative to the force level so that it
sits above the round-off floor of the assembled sums).
"""

from __future__ import annotations

import logging
import time as _time
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from flapshell.structure import assembly as asm
from flapshell.structure import corotational as cr
from flapshell.structure import rotating as rot

log = logging.getLogger(__name__)


class NewtonConvergenceError(RuntimeError):
    """Newton did not converge: carries the step, the iteration count and the residual history."""

    def __init__(self, step, iterations: int, residual_history, what: str = "time step",
                 attempts: str | None = None, reason: str | None = None):
        self.step = step
        self.iterations = iterations
        self.residual_history = list(residual_history)
        hist = ", ".join(f"{r:.3e}" for r in self.residual_history)
        tried = f" (tried: {attempts})" if attempts else ""
        why = f" ({reason})" if reason else ""
        super().__init__(f"Newton did not converge at {what} {step} after {iterations} iterations"
                         f"{why}{tried}; residual norms: [{hist}]")


class GenAlphaParameters(NamedTuple):
    """Chung-Hulbert parameters (dimensionless)."""

    alpha_m: float
    alpha_f: float
    beta: float
    gamma: float


def gen_alpha_parameters(spectral_radius: float) -> GenAlphaParameters:
    """Chung & Hulbert (1993) Eq. (25) parameters for spectral radius rho_inf in [0, 1]."""
    rho = float(spectral_radius)
    if not (0.0 <= rho <= 1.0):
        raise ValueError(f"spectral_radius = {spectral_radius!r} must lie in [0, 1]")
    am = (2.0 * rho - 1.0) / (rho + 1.0)
    af = rho / (rho + 1.0)
    return GenAlphaParameters(am, af, 0.25 * (1.0 - am + af) ** 2, 0.5 - am + af)


@dataclass(frozen=True)
class DynamicState:
    """Structural state at time t: nodal arrays (n_nodes, 6) of DOFs, rates and accelerations."""

    t: float
    u: np.ndarray
    v: np.ndarray
    a: np.ndarray


@dataclass
class StepReport:
    """Newton record of one step."""

    iterations: int
    residual_history: list
    assembly_time: float = 0.0
    factor_time: float = 0.0
    n_factorizations: int = 0
    factor: object = None  # the last Newton factorization (reusable by a modified Newton)


def newmark_update(u_next, u_n, v_n, a_n, dt, beta, gamma):
    """(v_{n+1}, a_{n+1}) from u_{n+1} and the previous state (Newmark relations; JAX or NumPy)."""
    a_next = (u_next - u_n - dt * v_n - dt**2 * (0.5 - beta) * a_n) / (beta * dt**2)
    v_next = v_n + dt * ((1.0 - gamma) * a_n + gamma * a_next)
    return v_next, a_next


def _element_dynamic_parts(data, de_f, ve_f, ae_m, thickness, damping_alpha, omega, omega_dot, offset):
    """Element residual parts (n_el, 18): internal P(u_f), inertia + damping M(a_m + alpha v_f), frame."""
    me = asm.element_mass_matrices(data, thickness)
    fi = jax.vmap(cr.element_force_pre)(data.x_el, de_f, thickness, data.km1, data.kb1)
    mt = data.mt1 * thickness[:, None, None]
    fr = jax.vmap(rot.element_frame_residual, in_axes=(0, 0, 0, 0, None, None, None))(
        mt, data.x_el, de_f[:, :, :3], ve_f[:, :, :3], omega, omega_dot, offset)  # (n_el, 3, 3)
    fr18 = jnp.zeros_like(de_f).at[:, :, :3].set(fr).reshape(-1, 18)
    inertia = jnp.einsum("eij,ej->ei", me, (ae_m + damping_alpha * ve_f).reshape(-1, 18))
    return fi, inertia, fr18


def _element_dynamic_terms(data, de_f, ve_f, ae_m, thickness, damping_alpha, omega, omega_dot, offset):
    """Element residual pieces (n_el, 18) M a_m + alpha M v_f + P(u_f) + r_frame."""
    fi, inertia, fr18 = _element_dynamic_parts(data, de_f, ve_f, ae_m, thickness, damping_alpha, omega,
                                               omega_dot, offset)
    return fi + inertia + fr18


def motion_residual(u, v, a, thickness, f_ext, omega, omega_dot, offset, *, data: asm.ElementData,
                    triangles, damping_alpha):
    """Equations-of-motion residual M a + C v + P(u) + r_frame(u, v) - f_ext (n_nodes, 6), pure JAX.

    All nodal arrays (n_nodes, 6): u (m, rad), v, a their rates; thickness (n_el,) m;
    f_ext N and N m; omega, omega_dot (3,) frame rates; offset (3,) m; C = damping_alpha M.
    """
    tri = jnp.asarray(triangles)
    re = _element_dynamic_terms(data, u[tri], v[tri], a[tri], thickness, damping_alpha,
                                omega, omega_dot, offset)
    return asm.scatter(re, tri, u.shape[0]) - f_ext


def gen_alpha_residual(u_next, u_n, v_n, a_n, thickness, f_ext, omega, omega_dot, offset, *,
                       data: asm.ElementData, triangles, dt, params: GenAlphaParameters,
                       damping_alpha):
    """Generalized-alpha step residual (n_nodes, 6), pure JAX (the function the adjoint differentiates).

    Parameters
    ----------
    u_next : (n_nodes, 6) unknown DOFs at t_{n+1} (m, rad).
    u_n, v_n, a_n : (n_nodes, 6) state at t_n.
    thickness : (n_el,) m.
    f_ext : (n_nodes, 6) external loads evaluated at (u_f, t_f), N and N m.
    omega, omega_dot : (3,) frame rates at t_f; offset : (3,) m.
    data, triangles : mesh arrays; dt : s; params : Chung-Hulbert parameters.
    damping_alpha : 1/s (C = alpha M).

    Returns
    -------
    (n_nodes, 6) R = M a_m + C v_f + P(u_f) + r_frame(u_f, v_f, t_f) - f_ext.
    The clamped entries are meaningless (reactions); use the free entries.
    """
    am, af, beta, gamma = params
    v_next, a_next = newmark_update(u_next, u_n, v_n, a_n, dt, beta, gamma)
    u_f = (1.0 - af) * u_next + af * u_n
    v_f = (1.0 - af) * v_next + af * v_n
    a_m = (1.0 - am) * a_next + am * a_n
    return motion_residual(u_f, v_f, a_m, thickness, f_ext, omega, omega_dot, offset, data=data,
                           triangles=triangles, damping_alpha=damping_alpha)


def _dynamic_kernel(data, tri, u_next, u_n, v_n, a_n, thickness, coef, omega, omega_dot, offset):
    """Element effective tangents (n_el, 18, 18) dR/du_{n+1} (AD element tangent + exact linear blocks)."""
    am, af, beta, gamma, dt, alpha = coef[0], coef[1], coef[2], coef[3], coef[4], coef[5]
    u_f = (1.0 - af) * u_next + af * u_n
    _, ke = asm.element_forces_and_tangents(data, u_f[tri], thickness)
    me = asm.element_mass_matrices(data, thickness)
    mt = data.mt1 * thickness[:, None, None]
    ka, kg = jax.vmap(rot.element_frame_matrices, in_axes=(0, None, None))(mt, omega, omega_dot)
    c_a = (1.0 - am) / (beta * dt**2)
    c_v = (1.0 - af) * gamma / (beta * dt)
    return (1.0 - af) * (ke + ka) + (c_a + c_v * alpha) * me + c_v * kg


_dynamic_kernel_jit = jax.jit(_dynamic_kernel)


def _dynamic_residual_kernel(data, tri, u_next, u_n, v_n, a_n, thickness, coef, omega, omega_dot, offset):
    """Residual without external loads (n_nodes, 6), u_f, and the norms of its three parts (3,)."""
    am, af, beta, gamma, dt, alpha = coef[0], coef[1], coef[2], coef[3], coef[4], coef[5]
    v_next, a_next = newmark_update(u_next, u_n, v_n, a_n, dt, beta, gamma)
    u_f = (1.0 - af) * u_next + af * u_n
    v_f = (1.0 - af) * v_next + af * v_n
    a_m = (1.0 - am) * a_next + am * a_n
    parts = _element_dynamic_parts(data, u_f[tri], v_f[tri], a_m[tri], thickness, alpha, omega, omega_dot, offset)
    # element-level norms: the size of the forces that cancel in the assembled residual, so
    # the relative tolerance stays above its round-off floor
    norms = jnp.array([jnp.linalg.norm(p) for p in parts])
    return asm.scatter(parts[0] + parts[1] + parts[2], tri, u_next.shape[0]), u_f, norms


_dynamic_residual_jit = jax.jit(_dynamic_residual_kernel)


def _static_kernel(data, tri, d, thickness, lam, omega, offset):
    """Static residual P(d) + lam r_frame(d) (n_nodes, 6) and element tangents."""
    de = d[tri]
    fe, ke = asm.element_forces_and_tangents(data, de, thickness)
    mt = data.mt1 * thickness[:, None, None]
    zero = jnp.zeros(3)
    fr = jax.vmap(rot.element_frame_residual, in_axes=(0, 0, 0, 0, None, None, None))(
        mt, data.x_el, de[:, :, :3], jnp.zeros_like(de[:, :, :3]), omega, zero, offset)
    fr18 = jnp.zeros_like(de).at[:, :, :3].set(fr).reshape(-1, 18)
    ka, _ = jax.vmap(rot.element_frame_matrices, in_axes=(0, None, None))(mt, omega, zero)
    res = asm.scatter(fe + lam * fr18, tri, d.shape[0])
    return res, ke + lam * ka, jnp.maximum(jnp.linalg.norm(fe), lam * jnp.linalg.norm(fr18))


_static_kernel_jit = jax.jit(_static_kernel)


class _NewtonFactor:
    """Sparse LU of a generalized-alpha Newton matrix, with a checked fast path.

    The dynamic Newton matrix (tangent + c_a M + gyroscopic/frame blocks) has a symmetric
    pattern and a dominant symmetric positive part, so SuperLU in symmetric mode (minimum
    degree on A^T + A, diagonal pivots) factors it in about 60 % of the time of the default
    COLAMD with partial pivoting (in-vacuo wing, 864 DOFs: 2.0 ms against 3.5 ms) with the
    same backward error (~1e-18). Every solve checks the backward error
    ||K x - r||_inf / (||K||_inf ||x||_inf + ||r||_inf); above 1e-13, or if the diagonal-pivot
    factorization fails, the matrix is refactored with the default (partial pivoting) and the
    solve repeated, so an indefinite or strongly non-symmetric matrix (follower-load
    Jacobians) gets the robust factorization.
    """

    _BACKWARD_TOL = 1e-13

    def __init__(self, kt):
        self.kt = kt
        self.checked = False
        self.k_norm = spla.norm(kt, np.inf)
        try:
            self.lu = spla.splu(kt, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                options=dict(SymmetricMode=True))
        except RuntimeError:
            self._fallback()

    def _fallback(self):
        self.lu = spla.splu(self.kt)
        self.checked = True

    def solve(self, r):
        x = self.lu.solve(r)
        if not self.checked:
            scale = self.k_norm * np.max(np.abs(x)) + np.max(np.abs(r))
            err = np.max(np.abs(self.kt @ x - r))
            if not (err <= self._BACKWARD_TOL * scale):
                log.debug("diagonal-pivot LU backward error %.1e > %.0e: refactoring with partial pivoting",
                          err / scale if scale > 0 else np.inf, self._BACKWARD_TOL)
                self._fallback()
                x = self.lu.solve(r)
        return x


def _stagnated(res_hist, scale) -> bool:
    """True when Newton has hit its round-off floor: three iterations without halving the
    residual after it fell below 1e-4 of the force scale (the corotational membrane forces of
    stiff, nearly rigid elements carry round-off of order eps * E t * size)."""
    if len(res_hist) < 4 or res_hist[-1] > 1e-4 * scale:
        return False
    r = res_hist[-4:]
    if all(r[i + 1] > 0.5 * r[i] for i in range(3)):
        log.debug("Newton stagnated at its round-off floor: %s", res_hist)
        return True
    return False


def _as_load(load, n_nodes):
    """Normalize a load spec: None, a constant (n_nodes, 6) array, or a callable."""
    if load is None:
        return None
    if callable(load):
        return load
    arr = np.asarray(load, dtype=float)
    if arr.shape != (n_nodes, 6):
        raise ValueError(f"load must have shape ({n_nodes}, 6) or be callable, got {arr.shape}")
    return arr


def _load_jacobian(jac_spec, fn, args):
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


def _restrict(model, j_full):
    """Free-free block of a full (6n, 6n) dense or sparse matrix, as CSC."""
    f = model.free
    if sp.issparse(j_full):
        return sp.csc_matrix(sp.csr_matrix(j_full)[f][:, f])
    return sp.csc_matrix(np.asarray(j_full)[np.ix_(f, f)])


# ------------------------------------------------------------------------------------------
# statics
# ------------------------------------------------------------------------------------------
@dataclass
class StaticResult:
    """Load-stepping history: load factors (n+1,), DOFs (n+1, n_nodes, 6), Newton iterations per step."""

    load_factors: np.ndarray
    displacements: np.ndarray
    iterations: list = field(default_factory=list)


def solve_static(model, load=None, *, n_steps: int = 10, frame: rot.FrameMotion | None = None,
                 load_jacobian=None, tol: float = 1e-6, atol: float = 0.0, max_iter: int = 25, d0=None,
                 canonicalize_rotations: bool = True) -> StaticResult:
    """Nonlinear static equilibrium P(d) + lam r_frame(d) = lam F(d) by Newton with load stepping.

    Parameters
    ----------
    model : :class:`~flapshell.structure.model.ShellModel`.
    load : None, (n_nodes, 6) reference load (N, and generalized moments conjugate to the
        rotation vector; see :func:`~flapshell.structure.corotational.rotation_vector_moment`),
        or a callable ``load(lam, d) -> (n_nodes, 6)`` (follower loads).
    n_steps : equal load increments lam = k / n_steps.
    frame : steady rotating frame (its omega at t = 0 is used; Euler terms ignored).
    load_jacobian : for callable loads: None (load independent of d), ``"auto"`` (jax.jacfwd),
        or ``callable(lam, d) -> (6n, 6n)``.
    tol : relative residual tolerance (paper: 1e-6). atol : absolute tolerance (N).
    max_iter : Newton iterations per step.
    canonicalize_rotations : map rotation vectors to norm <= pi after each converged step.

    Raises
    ------
    NewtonConvergenceError
        naming the load step, iteration count and residual history.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps = {n_steps} must be >= 1")
    load = _as_load(load, model.n_nodes)
    d = np.zeros((model.n_nodes, 6)) if d0 is None else np.array(d0, dtype=float)
    omega = jnp.zeros(3) if frame is None else jnp.asarray(frame.rates(0.0)[0])
    offset = jnp.zeros(3) if frame is None else jnp.asarray(frame.offset, dtype=float)
    thick = jnp.asarray(model.thickness)
    lams, hist, iters = [0.0], [d.copy()], []
    for k in range(1, n_steps + 1):
        lam = k / n_steps
        res_hist = []
        scale = None
        for it in range(max_iter + 1):
            r, kt_e, p = _static_kernel_jit(model.data, model.tri_jax, jnp.asarray(d), thick, lam, omega, offset)
            r = np.asarray(r)
            if load is None:
                f = np.zeros_like(d)
            elif callable(load):
                f = lam * np.asarray(load(lam, d))
            else:
                f = lam * load
            rf = model.to_free(r - f)
            nr = float(np.linalg.norm(rf))
            res_hist.append(nr)
            if not np.isfinite(nr):
                raise NewtonConvergenceError(k, it, res_hist, what="load step")
            if scale is None:
                scale = max(nr, float(p), float(np.linalg.norm(model.to_free(f))), 1e-300)
            if nr <= max(tol * scale, atol) or _stagnated(res_hist, scale):
                break
            if it == max_iter:
                raise NewtonConvergenceError(k, it, res_hist, what="load step")
            kt = model.pattern.assemble(kt_e)
            if callable(load) and load_jacobian is not None:
                kt = kt - lam * _restrict(model, _load_jacobian(load_jacobian, load, (lam, d)))
            du = spla.splu(kt.tocsc()).solve(-rf)
            d = d + model.to_full(du)
        if canonicalize_rotations:
            d[:, 3:] = cr.canonical_rotation_vector(d[:, 3:])
        iters.append(it)
        lams.append(lam)
        hist.append(d.copy())
        log.debug("load step %d: lam=%.3f, %d Newton iterations, residuals %s", k, lam, it, res_hist)
    return StaticResult(np.array(lams), np.array(hist), iters)


def linear_static(model, load) -> np.ndarray:
    """Linear solution K0 d = F at the undeformed state; returns (n_nodes, 6)."""
    k0 = model.tangent_stiffness(np.zeros((model.n_nodes, 6)))
    f = model.to_free(np.asarray(load, dtype=float))
    return model.to_full(spla.splu(k0.tocsc()).solve(f))


# ------------------------------------------------------------------------------------------
# dynamics
# ------------------------------------------------------------------------------------------
def _ext_at(external_force, t, d):
    if external_force is None:
        return np.zeros_like(d)
    if callable(external_force):
        return np.asarray(external_force(t, d), dtype=float)
    return external_force


def initial_state(model, u0=None, v0=None, t0: float = 0.0, *, frame: rot.FrameMotion | None = None,
                  external_force=None) -> DynamicState:
    """State at t0 with the acceleration that satisfies the equations of motion (M a0 = F - ...)."""
    n = model.n_nodes
    u0 = np.zeros((n, 6)) if u0 is None else np.array(u0, dtype=float)
    v0 = np.zeros((n, 6)) if v0 is None else np.array(v0, dtype=float)
    omega, omega_dot = (np.zeros(3), np.zeros(3)) if frame is None else frame.rates(t0)
    offset = np.zeros(3) if frame is None else np.asarray(frame.offset, dtype=float)
    r0 = motion_residual(jnp.asarray(u0), jnp.asarray(v0), jnp.zeros((n, 6)), jnp.asarray(model.thickness),
                         jnp.asarray(_ext_at(external_force, t0, u0)), jnp.asarray(omega),
                         jnp.asarray(omega_dot), jnp.asarray(offset), data=model.data,
                         triangles=model.tri_jax, damping_alpha=model.damping_alpha)
    rf = model.to_free(np.asarray(r0))
    if np.linalg.norm(rf) == 0.0:
        a0 = np.zeros((n, 6))
    else:
        a0 = model.to_full(spla.splu(model.mass_matrix()).solve(-rf))
    return DynamicState(float(t0), u0, v0, a0)


def gen_alpha_step(model, state: DynamicState, dt: float, *, params: GenAlphaParameters,
                   frame: rot.FrameMotion | None = None, external_force=None, external_jacobian=None,
                   tol: float = 1e-6, atol: float = 0.0, max_iter: int = 25, step_index=None, u_guess=None,
                   modified: bool = False, tangent_refresh_ratio: float = 0.25, predictor: str = "newmark",
                   max_backtracks: int = 6, backtrack_growth: float = 10.0,
                   divergence_ratio: float | None = None, factor=None) -> tuple[DynamicState, StepReport]:
    """Advance one generalized-alpha step from ``state`` (the single-step API for the coupling).

    Parameters
    ----------
    model : ShellModel. state : :class:`DynamicState` at t_n. dt : s.
    params : :func:`gen_alpha_parameters` output.
    frame : body-frame motion (Euler, centrifugal, Coriolis loads) or None (inertial frame).
    external_force : None, a constant (n_nodes, 6) array (N, N m), or a callable
        ``external_force(t, d) -> (n_nodes, 6)`` evaluated at t_f and the configuration
        d = u_f; pass follower loads (pressures on the deformed wing) this way.
    external_jacobian : for a callable load, None (load independent of d), ``"auto"``
        (dense ``jax.jacfwd`` of ``external_force``, which must then be JAX-traceable), or a
        callable ``(t, d) -> (6 n_nodes, 6 n_nodes)`` dense or sparse dF/dd.
    tol : relative residual tolerance; atol : absolute residual tolerance (N, default 0);
    max_iter : Newton iteration limit.
    step_index : label used in the error message. u_guess : (n_nodes, 6) Newton start
        (default: from ``predictor``).
    predictor : Newton start when ``u_guess`` is None: "newmark" (u + dt v + dt^2 a / 2,
        fewest iterations for smooth forced motion), "velocity" (u + dt v) or "constant" (u;
        the robust choice at rho_inf = 1, where the barely-resolved rotary-inertia modes of a
        thin shell keep oscillating accelerations, and for suddenly applied concentrated loads,
        whose initial acceleration makes the Newmark predictor kinked; in-vacuo flapping:
        newmark 2.9-3.2 iterations per step, constant 3.9).
    max_backtracks : an update that grows the residual norm more than ``backtrack_growth``
        times is halved up to this many times (0: plain Newton).
    backtrack_growth : residual growth factor that triggers a halving (default 10; the
        coupling's last, damped retry uses 2). >= 1.
    divergence_ratio : None (default: run to ``max_iter``), or give up as soon as a residual
        norm exceeds this multiple of the first one (> 1), so that a caller with a better
        fallback does not spend ``max_iter`` iterations on a divergence.
    factor : with ``modified=True``, a factorization to start from (``StepReport.factor`` of an
        earlier call on the same step, e.g. the previous aeroelastic sub-iteration).
    modified : False: full Newton (AD tangent re-assembled and factorized every iteration).
        True: modified Newton, the factorization is kept while the residual norm drops by at
        least ``tangent_refresh_ratio`` per iteration and refreshed otherwise. Both converge
        to the same residual tolerance.

    Returns
    -------
    (new state at t_n + dt, :class:`StepReport`)

    Raises
    ------
    NewtonConvergenceError
        with the step, the iterations and the residual norm history.
    """
    if not backtrack_growth >= 1.0:
        raise ValueError(f"backtrack_growth = {backtrack_growth!r} must be >= 1")
    if divergence_ratio is not None and not divergence_ratio > 1.0:
        raise ValueError(f"divergence_ratio = {divergence_ratio!r} must be None or > 1")
    am, af, beta, gamma = params
    omega, omega_dot = (np.zeros(3), np.zeros(3)) if frame is None else frame.rates(state.t + (1.0 - af) * dt)
    offset = np.zeros(3) if frame is None else np.asarray(frame.offset, dtype=float)
    t_f = state.t + (1.0 - af) * dt
    coef = jnp.array([am, af, beta, gamma, dt, model.damping_alpha])
    u_n, v_n, a_n = (jnp.asarray(x) for x in (state.u, state.v, state.a))
    if u_guess is None:
        if predictor == "newmark":
            u = state.u + dt * state.v + 0.5 * dt**2 * state.a
        elif predictor == "velocity":
            u = state.u + dt * state.v
        elif predictor == "constant":
            u = state.u.copy()
        else:
            raise ValueError(f"predictor = {predictor!r} must be 'newmark', 'velocity' or 'constant'")
    else:
        u = np.array(u_guess, dtype=float)
    u = model.to_full(model.to_free(u))
    thick = jnp.asarray(model.thickness)
    res_hist, t_asm, t_fac, scale = [], 0.0, 0.0, None
    om, omd, off = jnp.asarray(omega), jnp.asarray(omega_dot), jnp.asarray(offset)
    args = (u_n, v_n, a_n, thick, coef, om, omd, off)
    lu, n_factor = (factor if modified else None), 0
    # Backtracking: a Newton update that grows the residual norm more than tenfold (or makes
    # it non-finite) is halved, up to ``max_backtracks`` times, before the next tangent; large
    # steps of the thin shell otherwise overshoot into the stiff membrane directions (seen:
    # 4.8 -> 3.5e4). Smaller increases are left to Newton: near the round-off floor the
    # residual norm is noise, and halving them slows the ordinary steps down.
    u_prev, nr_prev, n_back, it = None, None, 0, 0
    while True:
        r_int, u_f, part_norms = _dynamic_residual_jit(model.data, model.tri_jax, jnp.asarray(u), *args)
        u_f = np.asarray(u_f)
        f = _ext_at(external_force, t_f, u_f)
        rf = model.to_free(np.asarray(r_int) - f)
        nr = float(np.linalg.norm(rf))
        if u_prev is not None and n_back < max_backtracks and not (nr <= backtrack_growth * nr_prev):
            u = u_prev + 0.5 * (u - u_prev)
            n_back += 1
            continue
        res_hist.append(nr)
        if not np.isfinite(nr):
            raise NewtonConvergenceError(step_index, it, res_hist)
        if scale is None:
            scale = max(nr, float(np.linalg.norm(model.to_free(f))), float(np.max(part_norms)), 1e-300)
        if nr <= max(tol * scale, atol) or _stagnated(res_hist, scale):
            break
        if it == max_iter:
            raise NewtonConvergenceError(step_index, it, res_hist)
        if divergence_ratio is not None and nr > divergence_ratio * res_hist[0]:
            raise NewtonConvergenceError(step_index, it, res_hist, reason=(
                f"diverged: residual norm {nr / res_hist[0]:.3g} times the first, above "
                f"divergence_ratio = {divergence_ratio:g}"))
        slow = len(res_hist) > 1 and nr > tangent_refresh_ratio * res_hist[-2]
        if lu is None or not modified or slow:
            t0 = _time.perf_counter()
            kt_e = _dynamic_kernel_jit(model.data, model.tri_jax, jnp.asarray(u), *args)
            kt = model.pattern.assemble(kt_e)
            if callable(external_force) and external_jacobian is not None:
                kt = kt - (1.0 - af) * _restrict(model, _load_jacobian(external_jacobian, external_force, (t_f, u_f)))
            t1 = _time.perf_counter()
            lu = _NewtonFactor(kt)
            t_asm += t1 - t0
            t_fac += _time.perf_counter() - t1
            n_factor += 1
        u_prev, nr_prev, n_back = u, nr, 0
        u = u + model.to_full(lu.solve(-rf))
        it += 1
    v_next, a_next = newmark_update(u, state.u, state.v, state.a, dt, beta, gamma)
    v_next, a_next = model.to_full(model.to_free(v_next)), model.to_full(model.to_free(a_next))
    return DynamicState(state.t + dt, u, v_next, a_next), StepReport(it, res_hist, t_asm, t_fac, n_factor, lu)


@dataclass
class DynamicResult:
    """Time history: t (n+1,), u, v, a (n+1, n_nodes, 6), Newton iterations per step (n,)."""

    t: np.ndarray
    u: np.ndarray
    v: np.ndarray
    a: np.ndarray
    newton_iterations: np.ndarray
    assembly_time: float = 0.0
    factor_time: float = 0.0
    n_factorizations: int = 0


def simulate(model, n_steps: int, dt: float, *, spectral_radius: float = 0.8,
             frame: rot.FrameMotion | None = None, external_force=None, external_jacobian=None,
             initial: DynamicState | None = None, tol: float = 1e-6, atol: float = 0.0, max_iter: int = 25,
             modified: bool = False, predictor: str = "newmark", callback: Callable | None = None) -> DynamicResult:
    """Generalized-alpha time marching of ``n_steps`` steps of ``dt`` (full-run driver).

    ``callback(step, state, report)`` is called after each step. Other parameters: see
    :func:`gen_alpha_step`. The initial state defaults to rest at t = 0 with a consistent
    initial acceleration (:func:`initial_state`).
    """
    if n_steps < 1 or not (dt > 0):
        raise ValueError(f"n_steps = {n_steps} must be >= 1 and dt = {dt} > 0 s")
    params = gen_alpha_parameters(spectral_radius)
    state = initial if initial is not None else initial_state(model, frame=frame, external_force=external_force)
    ts, us, vs, as_, its = [state.t], [state.u], [state.v], [state.a], []
    t_asm = t_fac = 0.0
    n_fac = 0
    for k in range(1, n_steps + 1):
        state, rep = gen_alpha_step(model, state, dt, params=params, frame=frame, external_force=external_force,
                                    external_jacobian=external_jacobian, tol=tol, atol=atol, max_iter=max_iter, step_index=k,
                                    modified=modified, predictor=predictor)
        ts.append(state.t)
        us.append(state.u)
        vs.append(state.v)
        as_.append(state.a)
        its.append(rep.iterations)
        t_asm += rep.assembly_time
        t_fac += rep.factor_time
        n_fac += rep.n_factorizations
        if callback is not None:
            callback(k, state, rep)
    return DynamicResult(np.array(ts), np.array(us), np.array(vs), np.array(as_), np.array(its), t_asm, t_fac, n_fac)
