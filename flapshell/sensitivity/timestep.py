"""The linearized aeroelastic time step: exact tangent and transpose maps of one converged step.

A converged step i of :func:`flapshell.coupling.simulate_coupled` maps the state after step
i-1,

    s_{i-1} = (u, v, a, f, Gamma, W, Gw)_{i-1}   (structure, body-frame aerodynamic load,
                                                 circulation, wake nodes and strengths),

and the element thickness h to s_i through the unknowns y_i = (u_i, Gamma_i), which solve the
two residuals of the step (paper Eqs. 4 and 1 with the generalized-alpha relations):

    R_a = n . (v_kin + v_wing(Gamma_i) + v_wake) = 0          (no penetration, nc ns rows)
    R_s = M a_m + C v_f + P(u_f) + r_frame - (1 - alpha_f) f_i - alpha_f f_{i-1} = 0  (free DOFs)

with f_i the consistent nodal load of the pressure method on the configuration u_i. The
explicit parts of the step are the Newmark relations (v_i, a_i), the loads and the per-step
quantities that the objectives sum (force, aerodynamic power, strain and kinetic energy,
damping power), and the wake advance (shedding, free-wake relaxation of the newest rows).

How the relations are split
---------------------------
* Local, fixed-size relations of the step are one JAX function, :meth:`StepRelations.chain`
  (Newmark, wing kinematics, lattice geometry, the velocities induced at the collocation points
  by the wing and by the two wake segment sets attached to the trailing edge, the pressure
  loads, the structural energies), and :meth:`StepRelations.residual` (the structural
  residual, :func:`flapshell.structure.solvers.gen_alpha_residual`). JAX differentiates them:
  the same functions the forward solver evaluates (:mod:`flapshell.aero.lattice`,
  :func:`flapshell.aero.uvlm.pressure_method_loads`, the structure kernels).
* The far wake (every wake segment not attached to the trailing edge: it does not move with
  u_i) enters the local function through its induced velocity at the collocation points,
  linearized about the converged collocation points ``c0``: ``v_far + G (c - c0)``, with
  ``G = dv_far/dc`` (3 x 3 per point). The value and first derivative at ``c0`` are exact, so
  the tangent maps are exact. ``v_far``, ``G`` and their derivatives with respect to the far
  wake come from the compiled Biot-Savart kernels and their hand-written JVP / VJP kernels
  (:mod:`flapshell.aero.biot_savart`), as does the wake advance, which sees all segments.

:class:`StepLinearization` gathers the converged state of one step and exposes the forward
(direct method) and reverse (adjoint) products; :mod:`flapshell.sensitivity.adjoint` chains
them over the time history.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg as sla
import scipy.sparse.linalg as spla

from flapshell.aero.biot_savart import (
    segment_normal_influence,
    segment_velocities,
    segment_velocities_jvp,
    segment_velocity_gradients,
    segment_velocities_vjp,
    segment_velocities_vjp_sets,
)
from flapshell.aero.lattice import (
    collocation_points,
    ring_corners,
    lattice_segments,
    n_spanwise_segments,
    panel_geometry,
    segment_strengths,
)
from flapshell.aero.uvlm import _incidence, pressure_method_loads
from flapshell.kinematics import beta, beta_dot, rotation_x
from flapshell.structure import assembly as asm
from flapshell.structure import solvers


# ----------------------------------------------------------------------------- linear maps
def lattice_segments_transpose(a_bar: np.ndarray, b_bar: np.ndarray, m: int, n: int) -> np.ndarray:
    """Transpose of :func:`~flapshell.aero.lattice.lattice_segments` on an (m+1, n+1) grid.

    a_bar, b_bar : (n_seg, 3) cotangents of the segment end points -> (m+1, n+1, 3).
    """
    n_sp = (m + 1) * n
    g = np.zeros((m + 1, n + 1, 3))
    g[:, :-1] += a_bar[:n_sp].reshape(m + 1, n, 3)
    g[:, 1:] += b_bar[:n_sp].reshape(m + 1, n, 3)
    g[:-1, :] += a_bar[n_sp:].reshape(m, n + 1, 3)
    g[1:, :] += b_bar[n_sp:].reshape(m, n + 1, 3)
    return g


def segment_strengths_transpose(s_bar: np.ndarray, m: int, n: int) -> np.ndarray:
    """Transpose of :func:`~flapshell.aero.lattice.segment_strengths`: (n_seg,) -> (m, n)."""
    n_sp = (m + 1) * n
    span = s_bar[:n_sp].reshape(m + 1, n)
    chord = s_bar[n_sp:].reshape(m, n + 1)
    return span[:-1] - span[1:] + chord[:, 1:] - chord[:, :-1]


def _far_masks(r: int, ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Disjoint boolean masks over the segments of the wake lattice [TE; W] (r rings deep).

    The far wake is every segment that does not touch the trailing edge (all but spanwise
    row 0 and the chordwise segments of ring row 0). span_far : its spanwise segments;
    stream : its chordwise (streamwise) ones. Each far segment is in exactly one, so the
    kernels see it once; far-wake sums are span_far + stream.
    """
    n_sp = n_spanwise_segments(r, ns)
    n_seg = n_sp + r * (ns + 1)
    span_far = np.zeros(n_seg, dtype=bool)
    span_far[ns:n_sp] = True
    stream = np.zeros(n_seg, dtype=bool)
    stream[n_sp + ns + 1:] = True
    return span_far, stream


class AdjointConvergenceError(RuntimeError):
    """The transposed (adjoint) or forward-mode (direct) linear solve of one time step did not
    reach its tolerance; ``step`` is the time step, ``residual`` the relative residual reached."""

    def __init__(self, step: int, residual: float, iterations: int, tol: float) -> None:
        super().__init__(f"adjoint/direct linear solve of step {step} did not converge: relative "
                         f"residual {residual:.2e} after {iterations} GMRES iterations "
                         f"(tolerance {tol:.0e})")
        self.step, self.residual, self.iterations, self.tol = step, residual, iterations, tol


# --------------------------------------------------------------------- the JAX relations
@dataclass(frozen=True)
class StepConstants:
    """Per-step arrays that the local relations treat as constants (inertial frame, SI)."""

    R: jnp.ndarray          # (3, 3) body -> inertial rotation at t_i
    omega_in: jnp.ndarray   # (3,) inertial angular velocity beta_dot e_X
    omega_body: jnp.ndarray  # (3,) body-frame angular velocity at t_i (kinetic energy)
    colloc0: jnp.ndarray    # (nc ns, 3) converged collocation points
    grad_v: jnp.ndarray     # (nc ns, 3, 3) d v_far / d c
    grad_w: jnp.ndarray     # (nc ns, 3, 3) d w_far / d c (far streamwise segments)
    om_f: jnp.ndarray       # (3,) frame rate at t_f
    omd_f: jnp.ndarray      # (3,) frame acceleration at t_f


jax.tree_util.register_pytree_node(
    StepConstants,
    lambda c: ((c.R, c.omega_in, c.omega_body, c.colloc0, c.grad_v, c.grad_w, c.om_f, c.omd_f), None),
    lambda _, ch: StepConstants(*ch),
)

#: names of the primal inputs of :meth:`StepRelations.chain`, in order
CHAIN_INPUTS = ("u", "gamma", "u_p", "v_p", "a_p", "gamma_p", "w0", "g0", "v_far", "w_far", "v_wing", "v_near",
                "w_near")
#: names of its outputs, in order
CHAIN_OUTPUTS = ("R_a", "f", "force", "power", "corners", "v", "a")
#: the near-field segment sets: wing rings, wake segments on the trailing edge, streamwise ones
NEAR_SETS = ("wing", "near", "stream")


class StepRelations:
    """The differentiable relations of one step for a given run (jitted once per run).

    The step's local relations are split where the near-field Biot-Savart sums sit, so that
    those run in the compiled kernels with their hand-written JVP/VJP (as in the forward
    solver) and JAX sees only panel-local work:

    ``geometry(u)`` -> collocation points, ring corners;
    ``near_sets(corners, gamma, w0, g0)`` -> segment end points and strengths of the wing
    lattice, of the wake segments attached to the trailing edge and of the streamwise ones
    (linear);  compiled sums -> v_wing, v_near, w_near at the collocation points;
    ``chain(...)`` -> residual R_a, loads, force, power, corners, Newmark v and a.

    Parameters
    ----------
    model : a :class:`~flapshell.structure.model.ShellModel` of the mesh and material (its
        element data, triangles and damping are used; its thickness is not: every product
        takes the thickness as an argument).
    nc, ns : lattice shape. dt : s. gp : generalized-alpha parameters.
    v_inf : (3,) m/s; rho : kg/m^3; core : m; mirror : bool; offset : (3,) m root offset.
    """

    def __init__(self, model, nc: int, ns: int, dt: float, gp, v_inf, rho: float, core: float,
                 mirror: bool, offset):
        self.model = model
        self.nc, self.ns, self.dt, self.gp = nc, ns, float(dt), gp
        self.v_inf = jnp.asarray(v_inf, dtype=float)
        self.rho, self.core, self.mirror = float(rho), float(core), bool(mirror)
        self.offset = jnp.asarray(offset, dtype=float)
        self.X = jnp.asarray(model.nodes)
        self.alpha = model.damping_alpha
        self.chain_eval = jax.jit(self.chain)
        self.chain_vjp = jax.jit(self._chain_vjp)
        self.chain_vjp_y = jax.jit(self._chain_vjp_y)
        self.chain_jvp = jax.jit(self._chain_jvp)
        self.geometry_eval = jax.jit(self.geometry)
        self.geometry_vjp = jax.jit(lambda u, c, cot: jax.vjp(lambda uu: self.geometry(uu, c), u)[1](cot)[0])
        self.geometry_jvp = jax.jit(lambda u, c, du: jax.jvp(lambda uu: self.geometry(uu, c), (u,), (du,))[1])
        self.near_sets_eval = jax.jit(self.near_sets)
        self.near_sets_vjp = jax.jit(lambda prim, cot: jax.vjp(self.near_sets, *prim)[1](cot))
        self.residual_vjp = jax.jit(self._residual_vjp)
        self.residual_jvp = jax.jit(self._residual_jvp)
        self.quantities_vjp = jax.jit(self._quantities_vjp)
        self.quantities_jvp = jax.jit(self._quantities_jvp)

    # -- local relations ------------------------------------------------------------------
    def _inertial(self, u, v, c: StepConstants):
        x = (self.X + u[:, :3] + self.offset) @ c.R.T
        V = jnp.cross(c.omega_in, x) + v[:, :3] @ c.R.T
        nc, ns = self.nc, self.ns
        return x.reshape(nc + 1, ns + 1, 3), V.reshape(nc + 1, ns + 1, 3)

    def geometry(self, u, c: StepConstants):
        """Collocation points (nc ns, 3) and ring corners (nc+1, ns+1, 3) of the configuration u."""
        P, _ = self._inertial(u, jnp.zeros_like(u), c)
        return collocation_points(P).reshape(-1, 3), ring_corners(P)

    def near_sets(self, corners, gamma, w0, g0):
        """(a, b, g) of the three near-field segment sets (NEAR_SETS), linear in the inputs."""
        nc, ns = self.nc, self.ns
        a_w, b_w = lattice_segments(corners)
        g_w = segment_strengths(gamma)
        te = corners[-1]
        g_ch0 = jnp.pad(g0, (1, 0)) - jnp.pad(g0, (0, 1))  # chordwise segments of wake ring 0
        n_sp = n_spanwise_segments(nc, ns)
        return (a_w, b_w, g_w,
                jnp.concatenate([te[:-1], te]), jnp.concatenate([te[1:], w0]), jnp.concatenate([g0, g_ch0]),
                jnp.concatenate([a_w[n_sp:], te]), jnp.concatenate([b_w[n_sp:], w0]),
                jnp.concatenate([g_w[n_sp:], g_ch0]))

    def chain(self, u, gamma, u_p, v_p, a_p, gamma_p, w0, g0, v_far, w_far, v_wing, v_near, w_near,
              c: StepConstants):
        """Panel-local relations of the step (see the class docstring); outputs CHAIN_OUTPUTS."""
        nc, ns = self.nc, self.ns
        am, af, beta_, gamma_ = self.gp
        v, a = solvers.newmark_update(u, u_p, v_p, a_p, self.dt, beta_, gamma_)
        P, Vg = self._inertial(u, v, c)
        geom = panel_geometry(P)
        colloc = geom.collocation.reshape(-1, 3)
        dc = colloc - c.colloc0
        v_far_loc = v_far + jnp.einsum("pij,pj->pi", c.grad_v, dc)
        w_far_loc = w_far + jnp.einsum("pij,pj->pi", c.grad_w, dc)
        v_kin = self.v_inf[None, :] - collocation_points(Vg).reshape(-1, 3)
        normals = geom.normals.reshape(-1, 3)
        v_wake = v_near + v_far_loc
        R_a = jnp.sum(normals * (v_kin + v_wing + v_wake), axis=-1)
        F_nodes, _ = pressure_method_loads(geom, gamma, gamma_p, v_kin.reshape(nc, ns, 3), v_wake.reshape(nc, ns, 3),
                                           (w_near + w_far_loc).reshape(nc, ns, 3), self.dt, self.rho)
        f_body = F_nodes.reshape(-1, 3) @ c.R
        force = F_nodes.sum(axis=(0, 1))
        power = -jnp.sum(F_nodes * Vg)
        return R_a, f_body, force, power, geom.corners, v, a

    def quantities(self, u, v, h, omega_body):
        """Strain energy, kinetic energy (absolute velocity) and damping power (J, J, W) of u, v.

        The same sums as :func:`flapshell.coupling.coupled_histories` (element mass matrices
        of :func:`~flapshell.structure.assembly.element_mass_matrices`).
        """
        data, tri = self.model.data, self.model.tri_jax
        se = jnp.sum(asm.strain_energy(data, tri, u, h))
        me = asm.element_mass_matrices(data, h)
        vt = v.at[:, :3].add(jnp.cross(omega_body, self.X + u[:, :3] + self.offset))
        vte = vt[tri].reshape(-1, 18)
        ve = v[tri].reshape(-1, 18)
        ke = 0.5 * jnp.einsum("ei,eij,ej->", vte, me, vte)
        pd = self.alpha * jnp.einsum("ei,eij,ej->", ve, me, ve)
        return se, ke, pd

    def residual(self, u, u_p, v_p, a_p, h, f, f_p, c: StepConstants):
        """Structural residual (n_nodes, 6) of the step with the alpha-weighted aerodynamic load."""
        af = self.gp[1]
        f_ext = jnp.zeros_like(u).at[:, :3].set((1.0 - af) * f + af * f_p)
        return solvers.gen_alpha_residual(u, u_p, v_p, a_p, h, f_ext, c.om_f, c.omd_f, self.offset,
                                          data=self.model.data, triangles=self.model.tri_jax, dt=self.dt,
                                          params=self.gp, damping_alpha=self.alpha)

    # -- products (jitted in __init__) ----------------------------------------------------
    def _chain_vjp(self, prim, c, cot):
        _, f = jax.vjp(lambda *p: self.chain(*p, c), *prim)
        return f(cot)

    def _chain_vjp_y(self, prim, c, cot_ra, cot_f):
        """Cotangents on (u, gamma, v_wing, v_near, w_near) for cotangents on R_a and f only."""
        def fn(u, g, vw, vn, wn):
            return self.chain(u, g, *prim[2:10], vw, vn, wn, c)[:2]
        _, f = jax.vjp(fn, prim[0], prim[1], *prim[10:13])
        return f((cot_ra, cot_f))

    def _chain_jvp(self, prim, c, tan):
        return jax.jvp(lambda *p: self.chain(*p, c), prim, tan)[1]

    def _residual_vjp(self, prim, c, lam):
        _, f = jax.vjp(lambda *p: self.residual(*p, c), *prim)
        return f(lam)

    def _residual_jvp(self, prim, c, tan):
        return jax.jvp(lambda *p: self.residual(*p, c), prim, tan)[1]

    def _quantities_vjp(self, u, v, h, omega_body, cot):
        _, f = jax.vjp(lambda uu, vv, hh: self.quantities(uu, vv, hh, omega_body), u, v, h)
        return f(cot)

    def _quantities_jvp(self, u, v, h, omega_body, du, dv, dh):
        return jax.jvp(lambda uu, vv, hh: self.quantities(uu, vv, hh, omega_body), (u, v, h), (du, dv, dh))[1]


# ------------------------------------------------------------------ one converged step
@dataclass
class SolveStats:
    """Iterations of the linear solves of a sweep (one entry per step and right-hand side)."""

    iterations: list
    residuals: list


class StepLinearization:
    """Step i of a stored run, linearized at its converged state.

    Parameters
    ----------
    rel : :class:`StepRelations` of the run. run : the :class:`~flapshell.coupling.CoupledResult`.
    i : step index (1..n_steps). h : (n_el,) thickness. cfg : the run's Config.
    tol : relative tolerance of the GMRES solves of the step's coupled linear system.
    """

    def __init__(self, rel: StepRelations, run, i: int, h: np.ndarray, cfg, tol: float):
        self.rel, self.i, self.tol = rel, i, tol
        model = run.extra["model"]
        self.model = model
        nc, ns = rel.nc, rel.ns
        core, mirror = rel.core, rel.mirror
        s, sp_ = run.steps[i], run.steps[i - 1]
        frame = run.extra["frame"]
        t = s.t
        af = rel.gp[1]
        R = rotation_x(float(beta(t, cfg.kinematics)))
        om_in = np.array([float(beta_dot(t, cfg.kinematics)), 0.0, 0.0])
        om_f, omd_f = frame.rates(sp_.t + (1.0 - af) * rel.dt)
        # converged geometry (NumPy, the forward relations)
        x = (model.nodes + s.u[:, :3] + np.asarray(rel.offset)) @ R.T
        geom = panel_geometry(x.reshape(nc + 1, ns + 1, 3))
        self.corners = geom.corners
        colloc0 = geom.collocation.reshape(-1, 3)
        normals = geom.normals.reshape(-1, 3)
        wake = s.wake
        self.r = r = wake.n_rows
        self.wake_grid = wake.grid(geom.corners[-1])  # (r+1, ns+1, 3)
        self.Gw = wake.strengths
        # far wake: segments of [TE; W] not attached to the trailing edge
        wa, wb = lattice_segments(self.wake_grid)
        wg = segment_strengths(self.Gw)
        self.wa, self.wb, self.wg = wa, wb, wg
        self.span_far, self.stream = span_far, stream = _far_masks(r, ns)
        grad_v = np.zeros((colloc0.shape[0], 3, 3))
        grad_w = np.zeros_like(grad_v)
        v_far = np.zeros_like(colloc0)
        w_far = np.zeros_like(colloc0)
        for mask, val, grad in ((stream, w_far, grad_w), (span_far, v_far, grad_v)):
            if mask.any():  # velocity and its gradient at the collocation points, one pass
                val[:], grad[:] = segment_velocity_gradients(colloc0, wa[mask], wb[mask], wg[mask],
                                                             core, mirror)
        v_far += w_far  # the far-wake velocity sums both sets
        grad_v += grad_w
        self.colloc0 = colloc0
        self.c = StepConstants(np.asarray(R), np.asarray(om_in), np.asarray(frame.rates(t)[0]), np.asarray(colloc0),
                               np.asarray(grad_v), np.asarray(grad_w), np.asarray(om_f), np.asarray(omd_f))
        if r >= 1:
            w0, g0 = wake.nodes[0], wake.strengths[0]
        else:  # no wake yet: zero-strength placeholders (their cotangents are discarded)
            w0, g0 = geom.corners[-1] + np.array([1.0, 0.0, 0.0]) * rel.dt, np.zeros(ns)
        # near-field segment sets and their velocities at the collocation points
        self.near_prim = tuple(np.asarray(z) for z in (geom.corners, s.gamma, w0, g0))
        sets = [np.asarray(z) for z in rel.near_sets_eval(*self.near_prim)]
        self.sets = [tuple(sets[3 * k:3 * k + 3]) for k in range(3)]
        v_near = [segment_velocities(colloc0, a_, b_, g_, core, mirror) for a_, b_, g_ in self.sets]
        self.prim = tuple(np.asarray(z) for z in (s.u, s.gamma, sp_.u, sp_.v, sp_.a, sp_.gamma, w0, g0,
                                                   v_far, w_far, *v_near))
        self.h = np.asarray(h)
        self.u, self.v = np.asarray(s.u), np.asarray(s.v)
        self.res_prim = tuple(np.asarray(z) for z in (s.u, sp_.u, sp_.v, sp_.a, h, s.loads_body, sp_.loads_body))
        # factorizations: structural Newton matrix dR_s/du (loads fixed) and the wing influence C1
        coef = jnp.array([*rel.gp, rel.dt, model.damping_alpha])
        kt_e = solvers._dynamic_kernel_jit(model.data, model.tri_jax, np.asarray(s.u), np.asarray(sp_.u),
                                           np.asarray(sp_.v), np.asarray(sp_.a), np.asarray(h), coef,
                                           np.asarray(om_f), np.asarray(omd_f), rel.offset)
        self.K = model.pattern.assemble(kt_e).tocsc()
        self.K_lu = spla.splu(self.K)
        a_w, b_w = self.sets[0][0], self.sets[0][1]
        C1 = segment_normal_influence(colloc0, normals, a_w, b_w, core, mirror) @ _incidence(nc, ns)
        self.C1_lu = sla.lu_factor(C1, check_finite=False)
        self.a_w, self.b_w, self.g_wing = a_w, b_w, self.sets[0][2]
        # all segments (wing + wake) that the wake advance sees, built once per step
        self.adv_segs = (np.concatenate([a_w, wa]), np.concatenate([b_w, wb]), np.concatenate([self.g_wing, wg]))
        # union of the wing and near sets, with the membership of the three sets (for _near_vjp)
        self.union = tuple(np.concatenate([self.sets[0][k], self.sets[1][k]]) for k in range(3))
        n_w, n_n = a_w.shape[0], self.sets[1][0].shape[0]
        n_sp = n_spanwise_segments(nc, ns)
        member = np.zeros((3, n_w + n_n))
        member[0, :n_w] = 1.0
        member[1, n_w:] = 1.0
        member[2, n_sp:n_w] = 1.0
        member[2, n_w + ns:] = 1.0
        self.member = member
        self.n_loc = min(cfg.aero.n_free_wake + 1, r + 1)
        self.n_free, self.n_g = model.n_free, nc * ns
        self.af = af

    # -- helpers --------------------------------------------------------------------------
    def _split(self, z):
        return z[:self.n_free], z[self.n_free:]

    def _full(self, x_free):
        return self.model.to_full(x_free)

    def _gmres(self, matvec, precond, rhs, stats: SolveStats, x0=None):
        n = rhs.size
        A = spla.LinearOperator((n, n), matvec=matvec, dtype=float)
        M = spla.LinearOperator((n, n), matvec=precond, dtype=float)
        count = [0]
        norm_b = float(np.linalg.norm(rhs))
        if norm_b == 0.0:
            stats.iterations.append(0)
            stats.residuals.append(0.0)
            return np.zeros(n)

        def cb(_):
            count[0] += 1

        x, info = spla.gmres(A, rhs, x0=x0, rtol=self.tol, atol=0.0, restart=40, maxiter=3, M=M, callback=cb,
                             callback_type="pr_norm")
        res = float(np.linalg.norm(matvec(x) - rhs)) / norm_b
        if info != 0 and res > 10 * self.tol:
            raise AdjointConvergenceError(self.i, res, count[0], self.tol)
        stats.iterations.append(count[0])
        stats.residuals.append(res)
        return x

    def _near_vjp(self, vbars):
        """Cotangents of (u, gamma, w0, g0) from cotangents of (v_wing, v_near, w_near).

        The streamwise set is made of segments of the other two (same end points and
        strengths), so one compiled pass over the union (wing + near) with per-set cotangents
        gives every partial: the streamwise cotangents land on the union's segments.
        """
        rel = self.rel
        p_bar, ab, bb, gb = segment_velocities_vjp_sets(self.colloc0, self.union[0], self.union[1], self.union[2],
                                                        rel.core, rel.mirror, np.stack(vbars), self.member)
        n_w = self.a_w.shape[0]
        zeros = [np.zeros_like(x) for x in self.sets[2]]
        set_bars = (ab[:n_w], bb[:n_w], gb[:n_w], ab[n_w:], bb[n_w:], gb[n_w:], *zeros)
        cb, gam_b, w0_b, g0_b = rel.near_sets_vjp(self.near_prim, set_bars)
        u_b = rel.geometry_vjp(self.u, self.c, (p_bar, cb))
        return np.asarray(u_b), np.asarray(gam_b), np.asarray(w0_b), np.asarray(g0_b)

    def _near_jvp(self, du, dgam, dw0, dg0):
        """Tangents of (v_wing, v_near, w_near) from tangents of (u, gamma, w0, g0)."""
        rel = self.rel
        dcol, dcorn = rel.geometry_jvp(self.u, self.c, np.asarray(du))
        dsets = [np.asarray(z) for z in rel.near_sets_eval(dcorn, np.asarray(dgam), np.asarray(dw0), np.asarray(dg0))]
        dcol = np.asarray(dcol)
        out = []
        for k, (a_, b_, g_) in enumerate(self.sets):
            _, vd = segment_velocities_jvp(self.colloc0, a_, b_, g_, rel.core, rel.mirror, dcol, dsets[3 * k],
                                           dsets[3 * k + 1], dsets[3 * k + 2])
            out.append(vd)
        return out

    # -- reverse mode ---------------------------------------------------------------------
    def _matvec_T(self, z):
        lam_s, lam_a = self._split(z)
        cot_f = np.asarray(-(1.0 - self.af) * self._full(lam_s)[:, :3])
        bu, bg, *vbars = self.rel.chain_vjp_y(self.prim, self.c, np.asarray(lam_a), cot_f)
        nu, ng, _, _ = self._near_vjp(vbars)
        out_u = self.K.T @ lam_s + self.model.to_free(np.asarray(bu) + nu)
        return np.concatenate([out_u, (np.asarray(bg) + ng).ravel()])

    def _precond_T(self, z):
        zs, za = self._split(z)
        return np.concatenate([self.K_lu.solve(zs, trans="T"), sla.lu_solve(self.C1_lu, za, trans=1, check_finite=False)])

    def _chain_full_vjp(self, cot):
        """Cotangents of every chain input, the near-field sums folded back into u, gamma, w0, g0."""
        bars = dict(zip(CHAIN_INPUTS, (np.asarray(x) for x in self.rel.chain_vjp(self.prim, self.c, cot))))
        nu, ng, nw0, ng0 = self._near_vjp([bars["v_wing"], bars["v_near"], bars["w_near"]])
        bars["u"] = bars["u"] + nu
        bars["gamma"] = bars["gamma"] + ng
        bars["w0"] = bars["w0"] + nw0
        bars["g0"] = bars["g0"] + ng0
        return bars

    def advance_vjp(self, W_bar: np.ndarray, Gw_bar: np.ndarray):
        """Transpose of the wake advance: (W_i, Gw_i) cotangents -> (corners, gamma, W_{i-1}, Gw_{i-1}).

        Returns corners_bar (nc+1, ns+1, 3), gamma_bar (nc, ns), W_p_bar (r, ns+1, 3), Gw_p_bar (r, ns).
        """
        rel, nc, ns, r = self.rel, self.rel.nc, self.rel.ns, self.r
        grid_bar = np.array(W_bar, dtype=float)  # nodes = grid + vel dt
        n_loc = self.n_loc
        pts = self.wake_grid[:n_loc].reshape(-1, 3)
        a_all, b_all, g_all = self.adv_segs
        p_bar, a_bar, b_bar, g_bar = segment_velocities_vjp(pts, a_all, b_all, g_all, rel.core, rel.mirror,
                                                            grid_bar[:n_loc].reshape(-1, 3) * rel.dt)
        grid_bar[:n_loc] += p_bar.reshape(n_loc, ns + 1, 3)
        n_w = self.a_w.shape[0]
        corners_bar = lattice_segments_transpose(a_bar[:n_w], b_bar[:n_w], nc, ns)
        gamma_bar = segment_strengths_transpose(g_bar[:n_w], nc, ns)
        grid_bar += lattice_segments_transpose(a_bar[n_w:], b_bar[n_w:], r, ns)
        Gw_p_bar = np.array(Gw_bar[1:], dtype=float)
        if r:
            Gw_p_bar += segment_strengths_transpose(g_bar[n_w:], r, ns)
        gamma_bar[-1] += Gw_bar[0]
        corners_bar[-1] += grid_bar[0]
        return corners_bar, gamma_bar, grid_bar[1:], Gw_p_bar

    def _far_vjp(self, v_bar, mask):
        """Far-wake cotangents (W_p (r, ns+1, 3), Gw_p (r, ns)) of a velocity cotangent at c0."""
        r, ns = self.r, self.rel.ns
        if not mask.any():
            return np.zeros((r, ns + 1, 3)), np.zeros((r, ns))
        _, a_bar, b_bar, g_bar = segment_velocities_vjp(self.colloc0, self.wa[mask], self.wb[mask], self.wg[mask],
                                                        self.rel.core, self.rel.mirror, v_bar)
        n_seg = mask.size
        A, B, G = np.zeros((n_seg, 3)), np.zeros((n_seg, 3)), np.zeros(n_seg)
        A[mask], B[mask], G[mask] = a_bar, b_bar, g_bar
        grid_bar = lattice_segments_transpose(A, B, r, ns)
        return grid_bar[1:], segment_strengths_transpose(G, r, ns)

    def vjp(self, sbar: dict, w: dict, stats: SolveStats) -> tuple[dict, np.ndarray]:
        """Adjoint of the step: cotangents of s_i (and objective weights of step i) -> s_{i-1}, h.

        sbar : u, v, a (n_nodes, 6), f (n_nodes, 3), gamma (nc, ns), W (r+1, ns+1, 3),
        Gw (r+1, ns) cotangents of the state after the step. w : weights of the step's
        quantities: force (3,), power, SE, KE, PD. Returns (cotangents of s_{i-1}, h_bar).
        """
        rel, r = self.rel, self.r
        if np.any(sbar["W"]) or np.any(sbar["Gw"]):
            corners_bar, gamma_bar, W_p_bar, Gw_p_bar = self.advance_vjp(sbar["W"], sbar["Gw"])
        else:
            corners_bar = np.zeros_like(self.corners)
            gamma_bar = np.zeros((rel.nc, rel.ns))
            W_p_bar, Gw_p_bar = np.zeros((r, rel.ns + 1, 3)), np.zeros((r, rel.ns))
        h_bar = np.zeros(self.model.n_elements)
        u_q = np.zeros_like(sbar["u"])
        v_bar = np.asarray(sbar["v"])
        if w["SE"] or w["KE"] or w["PD"]:
            qu, qv, qh = rel.quantities_vjp(self.u, self.v, self.h, self.c.omega_body,
                                            (np.asarray(w["SE"]), np.asarray(w["KE"]), np.asarray(w["PD"])))
            u_q, v_bar, h_bar = np.asarray(qu), v_bar + np.asarray(qv), h_bar + np.asarray(qh)
        cot = (np.zeros(self.n_g), np.asarray(sbar["f"]), np.asarray(w["force"]), np.asarray(float(w["power"])),
               np.asarray(corners_bar), np.asarray(v_bar), np.asarray(sbar["a"]))
        bars = self._chain_full_vjp(cot)
        b_u = self.model.to_free(np.asarray(sbar["u"]) + bars["u"] + u_q)
        b_g = (np.asarray(sbar["gamma"]) + gamma_bar + bars["gamma"]).ravel()
        # the previous (later) step's multipliers start GMRES: they change little from step to step
        lam = self._gmres(self._matvec_T, self._precond_T, -np.concatenate([b_u, b_g]), stats, x0=sbar.get("lam"))
        lam_s, lam_a = self._split(lam)
        lam6 = self._full(lam_s)
        cot2 = (np.asarray(lam_a), np.asarray(-(1.0 - self.af) * lam6[:, :3])) + tuple(
            np.zeros_like(c_) for c_ in cot[2:])
        bars2 = self._chain_full_vjp(cot2)
        rb = [np.asarray(x) for x in rel.residual_vjp(self.res_prim, self.c, np.asarray(lam6))]
        tot = {k: bars[k] + bars2[k] for k in CHAIN_INPUTS}
        out = {
            "u": tot["u_p"] + rb[1], "v": tot["v_p"] + rb[2], "a": tot["a_p"] + rb[3],
            "f": rb[6], "gamma": tot["gamma_p"],
        }
        h_bar = h_bar + rb[4]
        if r:
            # v_far sums the span_far and stream segments, w_far the stream ones
            dW, dG = self._far_vjp(tot["v_far"], self.span_far)
            W_p_bar = W_p_bar + dW
            Gw_p_bar = Gw_p_bar + dG
            dW, dG = self._far_vjp(tot["v_far"] + tot["w_far"], self.stream)
            W_p_bar = W_p_bar + dW
            Gw_p_bar = Gw_p_bar + dG
            W_p_bar[0] += tot["w0"]
            Gw_p_bar[0] += tot["g0"]
        out["W"], out["Gw"] = W_p_bar, Gw_p_bar
        out["lam"] = lam
        return out, h_bar

    # -- forward mode (direct method) -----------------------------------------------------
    def _matvec(self, z):
        du_f, dg = self._split(z)
        du = self._full(du_f)
        dg = dg.reshape(self.rel.nc, self.rel.ns)
        vn = self._near_jvp(du, dg, np.zeros((self.rel.ns + 1, 3)), np.zeros(self.rel.ns))
        tan = (np.asarray(du), np.asarray(dg)) + tuple(np.zeros_like(p) for p in self.prim[2:10]) + tuple(
            np.asarray(x) for x in vn)
        out = self.rel.chain_jvp(self.prim, self.c, tan)
        out_s = self.K @ du_f - (1.0 - self.af) * self.model.to_free(_pad6(np.asarray(out[1])))
        return np.concatenate([out_s, np.asarray(out[0])])

    def _precond(self, z):
        zs, za = self._split(z)
        return np.concatenate([self.K_lu.solve(zs), sla.lu_solve(self.C1_lu, za, check_finite=False)])

    def _far_jvp(self, W_dot, Gw_dot, mask):
        ns = self.rel.ns
        if not mask.any():
            return np.zeros_like(self.colloc0)
        grid_dot = np.concatenate([np.zeros((1, ns + 1, 3)), W_dot])
        ad, bd = lattice_segments(grid_dot)
        gd = segment_strengths(Gw_dot)
        _, vd = segment_velocities_jvp(self.colloc0, self.wa[mask], self.wb[mask], self.wg[mask], self.rel.core,
                                       self.rel.mirror, np.zeros_like(self.colloc0), ad[mask], bd[mask], gd[mask])
        return vd

    def _chain_full_jvp(self, tan_in):
        """Chain output tangents for tangents of (u, gamma, prev..., w0, g0, v_far, w_far)."""
        vn = self._near_jvp(tan_in[0], tan_in[1], tan_in[6], tan_in[7])
        tan = tuple(np.asarray(z) for z in tan_in) + tuple(np.asarray(x) for x in vn)
        return [np.asarray(x) for x in self.rel.chain_jvp(self.prim, self.c, tan)]

    def jvp(self, sdot: dict, h_dot: np.ndarray, stats: SolveStats) -> tuple[dict, dict]:
        """Direct method: tangents of s_{i-1} and h -> tangents of s_i and of the step's quantities."""
        rel, r, nc, ns = self.rel, self.r, self.rel.nc, self.rel.ns
        if r:
            wfd = self._far_jvp(sdot["W"], sdot["Gw"], self.stream)
            vfd = self._far_jvp(sdot["W"], sdot["Gw"], self.span_far) + wfd
            w0d, g0d = sdot["W"][0], sdot["Gw"][0]
        else:
            vfd = wfd = np.zeros_like(self.colloc0)
            w0d, g0d = np.zeros((ns + 1, 3)), np.zeros(ns)
        zero_u = np.zeros_like(sdot["u"])
        zero_g = np.zeros((nc, ns))
        tan0 = [zero_u, zero_g, sdot["u"], sdot["v"], sdot["a"], sdot["gamma"], w0d, g0d, vfd, wfd]
        out0 = self._chain_full_jvp(tan0)
        rs0 = np.asarray(rel.residual_jvp(self.res_prim, self.c, tuple(
            np.asarray(z) for z in (zero_u, sdot["u"], sdot["v"], sdot["a"], h_dot, out0[1], sdot["f"]))))
        rhs = -np.concatenate([self.model.to_free(rs0), out0[0]])
        y = self._gmres(self._matvec, self._precond, rhs, stats)
        du_f, dg = self._split(y)
        du = self._full(du_f)
        dg = dg.reshape(nc, ns)
        d = dict(zip(CHAIN_OUTPUTS, self._chain_full_jvp([du, dg] + tan0[2:])))
        qd = rel.quantities_jvp(self.u, self.v, self.h, self.c.omega_body, np.asarray(du), np.asarray(d["v"]),
                                np.asarray(h_dot))
        # wake advance
        grid_dot = np.concatenate([d["corners"][-1][None], sdot["W"]], axis=0)
        n_loc = self.n_loc
        ad_w, bd_w = lattice_segments(d["corners"])
        ad_k, bd_k = lattice_segments(grid_dot)
        a_all, b_all, g_all = self.adv_segs
        _, vel_dot = segment_velocities_jvp(
            self.wake_grid[:n_loc].reshape(-1, 3), a_all, b_all, g_all, rel.core, rel.mirror,
            grid_dot[:n_loc].reshape(-1, 3), np.concatenate([ad_w, ad_k]), np.concatenate([bd_w, bd_k]),
            np.concatenate([segment_strengths(dg), segment_strengths(sdot["Gw"])]))
        W_dot = grid_dot.copy()
        W_dot[:n_loc] += rel.dt * vel_dot.reshape(n_loc, ns + 1, 3)
        Gw_dot = np.concatenate([dg[-1][None], sdot["Gw"]], axis=0)
        state = {"u": du, "v": d["v"], "a": d["a"], "f": d["f"], "gamma": dg, "W": W_dot, "Gw": Gw_dot}
        q = {"force": d["force"], "power": float(d["power"]), "SE": float(qd[0]), "KE": float(qd[1]),
             "PD": float(qd[2])}
        return state, q


def _pad6(f3: np.ndarray) -> np.ndarray:
    out = np.zeros((f3.shape[0], 6))
    out[:, :3] = f3
    return out
