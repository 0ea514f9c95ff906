"""Nonlinear static equilibrium of the shell by Newton with load stepping, and the linear solve.

:func:`solve_static` solves P(d) + lam r_frame(d) = lam F(d) for load factors lam = k / n_steps
(a steady rotating frame and follower loads included); :func:`linear_static` solves
K0 d = F at the undeformed state. The residual and its tangent are
:data:`~flapshell.structure.residuals.static_residual_and_tangents`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np
import scipy.sparse.linalg as spla

from flapshell.structure import corotational as cr
from flapshell.structure import rotating as rot
from flapshell.structure.newton import NewtonConvergenceError, as_load, load_derivative, restrict, stagnated
from flapshell.structure.residuals import static_residual_and_tangents

log = logging.getLogger(__name__)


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
    load = as_load(load, model.n_nodes)
    d = np.zeros((model.n_nodes, 6)) if d0 is None else np.array(d0, dtype=float)
    omega = jnp.zeros(3) if frame is None else jnp.asarray(frame.rates(0.0)[0])
    offset = jnp.zeros(3) if frame is None else jnp.asarray(frame.offset, dtype=float)
    thickness = jnp.asarray(model.thickness)
    lams, hist, iters = [0.0], [d.copy()], []
    for k in range(1, n_steps + 1):
        lam = k / n_steps
        res_hist = []
        scale = None
        for it in range(max_iter + 1):
            r, kt_e, p = static_residual_and_tangents(model.data, model.tri_jax, jnp.asarray(d), thickness, lam,
                                                      omega, offset)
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
            if nr <= max(tol * scale, atol) or stagnated(res_hist, scale):
                break
            if it == max_iter:
                raise NewtonConvergenceError(k, it, res_hist, what="load step")
            kt = model.pattern.assemble(kt_e)
            if callable(load) and load_jacobian is not None:
                kt = kt - lam * restrict(model, load_derivative(load_jacobian, load, (lam, d)))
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
