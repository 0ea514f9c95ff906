"""Implicit aeroelastic coupling of the shell and the vortex lattice (paper section 2, Fig. 2).

Within each time step t_i the two solvers are sub-iterated (block Gauss-Seidel):

1. the wing shape z_i = z_0 + Q u_i (paper Eq. 3) and its velocity are taken to the inertial
   frame (rotation beta(t_i) about X, root offset), the vortex lattice is solved on it
   (Eq. 4) and the pressure loads are computed;
2. the nodal loads (consistent with the lattice: their work on the node velocities is the
   work of the panel loads) are rotated into the body frame and held fixed while Newton
   solves the generalized-alpha step of the shell (the structure's external force is the
   alpha-weighted one, (1 - alpha_f) F_i + alpha_f F_{i-1});

until the pressure change between sub-iterations is below ``solver.coupling_tol`` relative to
the pressure level (the paper's 1e-6), after a structural solve at ``solver.newton_tol`` (the
first solve of a step, under the loads of the predicted shape, stops at the looser
:data:`FIRST_SOLVE_TOL`). Then the wake is shed and relaxed and the step is
stored: every converged state is kept (:class:`CoupledStep`), which is what the discrete
adjoint of the whole history needs.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from flapshell import enable_x64
from flapshell.aero.march import aero_params, coefficients
from flapshell.aero.uvlm import AeroParams, Loads, Solution, Wake, advance_wake, aero_loads, solve_circulation
from flapshell.config import Config
from flapshell.kinematics import beta, beta_dot, rotation_x
from flapshell.mesh import WingMesh, wing_mesh
from flapshell.structure import outputs, solvers
from flapshell.structure.flapping import wing_model
from flapshell.structure.rotating import flapping_frame

log = logging.getLogger(__name__)


class CouplingConvergenceError(RuntimeError):
    """The aeroelastic sub-iterations of a step did not converge."""

    def __init__(self, step: int, history: list[float], tol: float):
        self.step, self.history, self.tol = step, history, tol
        hist = ", ".join(f"{h:.3e}" for h in history)
        super().__init__(
            f"aeroelastic sub-iterations did not converge at step {step}: relative pressure change "
            f"history [{hist}] (tolerance {tol:.1e}); try a smaller time step or a thicker wing")


@dataclass(frozen=True)
class CoupledStep:
    """The converged state of one step (what the adjoint sweep reads back).

    u, v, a : (n_nodes, 6) structural state at t (body frame). gamma : (nc, ns) circulation.
    wake : the wake the step saw (before shedding). loads_body : (n_nodes, 3) N aerodynamic
    nodal forces in the body frame. sub_iterations, newton_iterations : counts.
    """

    t: float
    u: np.ndarray
    v: np.ndarray
    a: np.ndarray
    gamma: np.ndarray
    wake: Wake
    loads_body: np.ndarray
    delta_p: np.ndarray
    force: np.ndarray
    power_aero: float
    sub_iterations: int
    newton_iterations: int
    residual_history: tuple = ()


@dataclass
class CoupledResult:
    """Histories of a coupled run (step 0 is the rest state at t = 0)."""

    config: Config
    steps: list[CoupledStep]
    wall_time: float
    time_aero: float
    time_structure: float
    extra: dict = field(default_factory=dict)

    @property
    def t(self) -> np.ndarray:
        return np.array([s.t for s in self.steps])

    def warm_start(self) -> WarmStart:
        """This run's trajectory as the :class:`WarmStart` of a run at a nearby design."""
        return WarmStart(np.array([s.u for s in self.steps]), np.array([s.v for s in self.steps[:2]]))


@dataclass(frozen=True)
class WarmStart:
    """The trajectory of a converged run of the same configuration at another (nearby) design:
    the reference of :func:`_predictor`.

    u : (n_steps + 1, n_nodes, 6) displacements of steps 0..n_steps. v_start : (2, n_nodes, 6)
    velocities of steps 0 and 1 (the velocity predictor of steps 1 and 2 reads them).
    """

    u: np.ndarray
    v_start: np.ndarray

    def check(self, n_steps: int, n_nodes: int) -> None:
        """Raise ValueError naming ``warm_start`` unless the arrays fit a run of ``n_steps``
        steps on ``n_nodes`` nodes and are finite."""
        want = ((n_steps + 1, n_nodes, 6), (2, n_nodes, 6))
        got = (np.shape(self.u), np.shape(self.v_start))
        if got != want:
            raise ValueError(f"warm_start has shapes u {got[0]}, v_start {got[1]}; this run "
                             f"needs u {want[0]}, v_start {want[1]} (same mesh and time steps)")
        if not (np.all(np.isfinite(self.u)) and np.all(np.isfinite(self.v_start))):
            raise ValueError("warm_start holds non-finite values")


def wing_inertial(mesh: WingMesh, u: np.ndarray, v: np.ndarray, t: float, cfg: Config):
    """Panel nodes and their velocities (nc+1, ns+1, 3) in the inertial frame.

    x = R(beta) (X + u + r_o), V = beta_dot e_X x x + R(beta) u_t (translations of the body DOFs).
    """
    b, bd = float(beta(t, cfg.kinematics)), float(beta_dot(t, cfg.kinematics))
    R = rotation_x(b)
    offset = np.array([0.0, cfg.wing.root_offset, 0.0])
    x = (mesh.nodes + u[:, :3] + offset) @ R.T
    V = np.cross(np.array([bd, 0.0, 0.0]), x) + v[:, :3] @ R.T
    return mesh.grid(x), mesh.grid(V), R


# A Newton attempt whose residual norm grows to this multiple of its first one is abandoned for
# the next attempt (``gen_alpha_step(divergence_ratio=...)``). The diverging first attempts of
# thin designs grew 190-2300x by their 4th-8th iteration and went on to 1e7-4e8 over all 25
# iterations; converging attempts rose at most 35x above their first residual (start-up
# step 1). In 58 evaluations of a fresh case 1 thrust run the 108 abandoned first attempts
# stopped after a median of 8 iterations (2-17). The last, damped attempt runs to its limit.
DIVERGENCE_RATIO = 1e3

# Relative Newton tolerance of a step's first structural solve (or ``solver.newton_tol`` where
# that is looser). Its loads come from the predicted shape and are replaced by the next
# sub-iteration's, so converging it to ``newton_tol`` buys nothing: the step is accepted only
# after a solve at ``newton_tol`` under the latest loads and an aerodynamic solve whose
# pressure change is within ``coupling_tol``, the same equations to the same tolerances.
# Counted over 200-step forward runs at newton_tol = coupling_tol = 1e-8 against converging
# the first solve fully: uniform wing of case 1, 712 factorizations and 1399 Newton
# iterations against 860 and 1511; case 2's thin-root thrust iterate 63, 1164 and 2057
# against 1434 and 1963. C_T moved by 1e-9 and 2.3e-8, C_P by 3.8e-7 and 4.6e-6; at
# tolerance 1e-10 the latter's C_P is 1.3259469, against 1.3259463 (this rule) and 1.3259401
# (full first solve) at 1e-8, so C_P carries about 5e-6 of tolerance noise either way.
FIRST_SOLVE_TOL = 1e-4


def _pressure_change(dp: np.ndarray, dp_prev: np.ndarray) -> float:
    scale = max(float(np.linalg.norm(dp)), 1e-300)
    return float(np.linalg.norm(dp - dp_prev)) / scale


def _extrapolate(u1, u2, u3, v1, dt: float, i: int) -> np.ndarray:
    """u_i from u_{i-1}, u_{i-2}, u_{i-3} and v_{i-1} (:func:`_predictor`'s formula; linear)."""
    if i >= 3:
        return 3.0 * u1 - 3.0 * u2 + u3
    return u1 + dt * v1


def _predictor(steps: list, state, dt: float, warm_start: WarmStart | None = None) -> np.ndarray:
    """First guess of u_i (n_nodes, 6): the first aerodynamic solve's geometry and Newton's start.

    With a ``warm_start`` (the trajectory U of a run at a nearby design), the guess is U_i plus
    the extrapolation below of the difference u - U: exact when the designs coincide, and the
    extrapolation's own error (the same at both designs to first order) cancels. Between
    successive iterates of the committed paper-size MMA runs it took 19-69 % fewer Newton
    factorizations over 200 steps than the extrapolation alone, and no failed attempts against
    0-3 (``benchmarks/bench_warm_start.py``).

    Without one: quadratic extrapolation of the last three converged steps, 3 u_{i-1} - 3 u_{i-2} + u_{i-3}
    (error O(dt^3)), once they exist; the velocity predictor u_{i-1} + dt v_{i-1} before. All
    predictors converge to the same step (the tolerance is on the residual). Against the
    velocity predictor, over the 200 steps at tolerance 1e-8: thin-root optimization iterates
    (case 1 at iteration 20 of a fresh run, case 2's and case 3's thrust iterates 63 and 100)
    took 7-18 % fewer Newton factorizations (failed attempts included) and 3-11 fewer failed
    first attempts; the uniform wing took 3 % more. The Newmark predictor
    u + dt v + dt^2 a / 2 was worse at the thin design (31 failed attempts against 12).
    """
    i = len(steps)
    u2, u3 = (steps[-2].u, steps[-3].u) if i >= 3 else (None, None)
    if warm_start is None:
        return _extrapolate(state.u, u2, u3, state.v, dt, i)
    U, V = warm_start.u, warm_start.v_start
    d2, d3 = (u2 - U[i - 2], u3 - U[i - 3]) if i >= 3 else (None, None)
    dv = state.v - V[i - 1] if i < 3 else None
    return U[i] + _extrapolate(state.u - U[i - 1], d2, d3, dv, dt, i)


def _structural_step(model, state, dt, gp, frame, f_ext, cfg: Config, i: int, u_guess, modified: bool, factor,
                     tol: float):
    """One generalized-alpha Newton solve of the shell with the loads fixed, to relative
    residual ``tol``.

    Up to three attempts, each tried only when the one before failed:

    1. Newton from ``u_guess`` (:func:`_predictor`, or the previous sub-iteration), modified
       Newton on later sub-iterations;
    2. full Newton from the constant predictor u_n. At 0.3 mm root thickness the velocity
       predictor of a start-up step overshot and Newton oscillated (4.8e3 -> 8.4e3 -> 5.5e3 ...
       diverged), while the constant predictor converged in 15 iterations;
    3. damped Newton from u_n: every update that more than doubles the residual norm is halved
       (up to 12 times) and twice the iterations are allowed. The case-2 thrust design of the
       paper-size MMA (thin root, step 24 at t/T = 0.48) diverged from both starts (8.5e3 ->
       3.4e4 -> 1.2e5 ...); damped Newton converged in 19 iterations, and the thrust of the
       design continued that of its neighbours smoothly (0.404673 -> 0.404694). A strictly
       monotone rule (halve every increase) is no good: the residual norm mixes forces and
       moments, ordinary Newton steps raise it briefly, and halving them stalled even the
       first step of the coarse test wing (0.1097 -> 0.1091 -> 0.1089 ...).

    The first two attempts give up once their residual norm exceeds :data:`DIVERGENCE_RATIO`
    times their first one. Every attempt solves the same equations to the same tolerance, so
    the converged step is the same root (to that tolerance) and the adjoint is unaffected; the
    later attempts only run where the one before failed. When all fail, the error carries the
    three residual histories.
    """
    kw = dict(params=gp, frame=frame, external_force=f_ext, tol=tol, step_index=i)
    max_iter = cfg.solver.max_newton_iter
    attempts = (
        ("predictor", dict(u_guess=u_guess, modified=modified, factor=factor, max_iter=max_iter,
                           divergence_ratio=DIVERGENCE_RATIO)),
        ("retry from u_n", dict(u_guess=state.u, modified=False, factor=None, max_iter=max_iter,
                                divergence_ratio=DIVERGENCE_RATIO)),
        ("damped retry from u_n", dict(u_guess=state.u, modified=False, factor=None,
                                       max_iter=2 * max_iter, max_backtracks=12, backtrack_growth=2.0)),
    )
    history: list[float] = []
    for n, (name, extra) in enumerate(attempts):
        try:
            return solvers.gen_alpha_step(model, state, dt, **kw, **extra)
        except solvers.NewtonConvergenceError as exc:
            history += list(exc.residual_history)
            if n + 1 == len(attempts):
                raise solvers.NewtonConvergenceError(
                    i, exc.iterations, history,
                    attempts=", then ".join(a for a, _ in attempts)) from exc
            log.info("step %d: Newton failed (%s, %d iterations); next: %s", i, name,
                     exc.iterations, attempts[n + 1][0])


def simulate_coupled(cfg: Config, thickness=None, case: int | None = None, progress=None,
                     air: bool = True, warm_start: WarmStart | None = None) -> CoupledResult:
    """Time-march the aeroelastic flapping wing of ``cfg`` (paper section 2, Fig. 2).

    Parameters
    ----------
    cfg : run configuration (paper defaults).
    thickness : None (uniform ``cfg.material.thickness``) or (n_el,) m per element.
    case : clamped-boundary case, default ``cfg.case``.
    progress : optional iterable over the step numbers (e.g. a tqdm range), consumed.
    air : False switches the aerodynamic loads off (in-vacuo run through the same driver).
    warm_start : optional :class:`WarmStart` (``CoupledResult.warm_start()`` of a run of the
        same configuration at a nearby design): the first guesses of Newton and of the first
        aerodynamic solve of each step follow it (:func:`_predictor`). Only the starting points
        change: every step is converged to the same tolerances, so the result equals a cold
        run's to those tolerances (and the adjoint, which differentiates the converged
        equations, is unaffected).

    Raises
    ------
    ValueError
        ``warm_start`` of another mesh or number of steps (before any work).
    CouplingConvergenceError, NewtonConvergenceError
        naming the step and the residual history.
    """
    enable_x64()
    case = cfg.case if case is None else case
    mesh = wing_mesh(cfg.wing)
    model = wing_model(cfg, case, thickness)
    frame = flapping_frame(cfg.kinematics, cfg.wing.root_offset)
    gp = solvers.gen_alpha_parameters(cfg.solver.spectral_radius)
    alpha_f = gp[1]
    prm: AeroParams = aero_params(cfg)
    dt, n_steps = cfg.dt, cfg.time.n_steps
    nc, ns = cfg.wing.n_chord, cfg.wing.n_span
    if warm_start is not None:
        warm_start.check(n_steps, mesh.n_nodes)

    state = solvers.initial_state(model, frame=frame)
    wake = Wake.empty(ns)
    gamma_prev = np.zeros((nc, ns))
    f_prev = np.zeros((mesh.n_nodes, 6))
    steps = [CoupledStep(0.0, state.u, state.v, state.a, gamma_prev, wake, np.zeros((mesh.n_nodes, 3)),
                         np.zeros((nc, ns)), np.zeros(3), 0.0, 0, 0)]
    t_aero = t_struct = 0.0
    # a step's first solve is loose (FIRST_SOLVE_TOL) where its loads can change (air of
    # non-zero density) and the sub-iteration limit leaves room for a tight solve and the
    # check after it
    loose_first = air and cfg.flow.density > 0.0 and cfg.solver.max_coupling_iter >= 2
    t_start = time.perf_counter()
    iterator = range(1, n_steps + 1) if progress is None else progress
    for i in iterator:
        t = i * dt
        u_k = _predictor(steps, state, dt, warm_start)
        dp_prev = None
        factor = None
        hist: list[float] = []
        newton_total = 0
        for k in range(cfg.solver.max_coupling_iter + 1):
            v_k, _ = solvers.newmark_update(u_k, state.u, state.v, state.a, dt, gp[2], gp[3])
            t0 = time.perf_counter()
            P, V, R = wing_inertial(mesh, u_k, v_k, t, cfg)
            sol: Solution = solve_circulation(P, V, wake, prm)
            loads: Loads = aero_loads(sol, gamma_prev, V, dt, prm)
            t_aero += time.perf_counter() - t0
            if dp_prev is not None:
                hist.append(_pressure_change(loads.delta_p, dp_prev))
                if (hist[-1] <= cfg.solver.coupling_tol and tight) or not air:
                    break
            if k == cfg.solver.max_coupling_iter:
                raise CouplingConvergenceError(i, hist, cfg.solver.coupling_tol)
            dp_prev = loads.delta_p
            f_body = np.zeros((mesh.n_nodes, 6))
            if air:
                f_body[:, :3] = loads.nodal_forces.reshape(-1, 3) @ R  # R^T f for row vectors
            f_ext = (1.0 - alpha_f) * f_body + alpha_f * f_prev
            t0 = time.perf_counter()
            # Later sub-iterations change the loads a little: modified Newton from the previous
            # sub-iteration's factorization (refreshed whenever convergence slows down).
            tight = not (loose_first and k == 0)
            tol = cfg.solver.newton_tol if tight else max(FIRST_SOLVE_TOL, cfg.solver.newton_tol)
            new_state, rep = _structural_step(model, state, dt, gp, frame, f_ext, cfg, i, u_k, k > 0, factor, tol)
            factor = rep.factor
            t_struct += time.perf_counter() - t0
            newton_total += rep.iterations
            u_k = new_state.u
        state = new_state
        # The step's load is the one of the converged state (the last aerodynamic solve, at
        # u_i): it enters the next step's alpha-weighted force, exactly as the adjoint assumes.
        f_prev = np.zeros((mesh.n_nodes, 6))
        if air:
            f_prev[:, :3] = loads.nodal_forces.reshape(-1, 3) @ R
        steps.append(CoupledStep(t, state.u, state.v, state.a, sol.gamma, wake, f_prev[:, :3].copy(),
                                 loads.delta_p, loads.force if air else np.zeros(3),
                                 loads.power if air else 0.0, k, newton_total, tuple(hist)))
        wake = advance_wake(sol, wake, dt, prm)
        gamma_prev = sol.gamma
    wall = time.perf_counter() - t_start
    log.info("coupled run: %d steps in %.1f s (aero %.1f s, structure %.1f s)", n_steps, wall, t_aero, t_struct)
    return CoupledResult(cfg, steps, wall, t_aero, t_struct, extra={"case": case, "model": model, "mesh": mesh,
                                                                   "frame": frame})


def input_power_from_reactions(res: CoupledResult) -> np.ndarray:
    """Actuator power (n,) W, one wing, from the root reactions and the prescribed rotation.

    The support reactions at the clamped DOFs are the residual there of the equations of
    motion at t_i, R = M a + C u_t + P(u) + r_frame - F_aero (body frame); the clamped nodes
    move with the body frame, translations at Omega x (X + r_o) and rotations at Omega, so
    P_in = sum_clamped R_t . (Omega x (X + r_o)) + R_r . Omega. This is independent of the
    energy bookkeeping of :func:`coupled_histories` and checks it.
    """
    import jax.numpy as jnp

    model, frame = res.extra["model"], res.extra["frame"]
    clamped = np.asarray(model.clamped_dofs)
    nodes = np.unique(clamped // 6)
    offset = np.asarray(frame.offset, dtype=float)
    out = []
    for s in res.steps[1:]:
        om, omd = frame.rates(s.t)
        f = np.zeros_like(s.u)
        f[:, :3] = s.loads_body
        r = np.asarray(solvers.motion_residual(
            jnp.asarray(s.u), jnp.asarray(s.v), jnp.asarray(s.a), jnp.asarray(model.thickness), jnp.asarray(f),
            jnp.asarray(om), jnp.asarray(omd), jnp.asarray(offset), data=model.data, triangles=model.tri_jax,
            damping_alpha=model.damping_alpha))
        vel = np.zeros((nodes.size, 6))
        vel[:, :3] = np.cross(om, model.nodes[nodes] + offset)
        vel[:, 3:] = om
        mask = np.zeros((model.n_nodes, 6), dtype=bool)
        mask.flat[clamped] = True
        out.append(float(np.sum((r[nodes] * vel)[mask[nodes]])))
    return np.array(out)


def coupled_histories(res: CoupledResult) -> dict[str, np.ndarray]:
    """Per-step histories (steps 1..n): coefficients, wingtip deformation, energies, power parts.

    Power (paper section 5, Fig. 6), one wing, W:
    P_aero = -sum F . V (aerodynamic power), SER = d(strain energy)/dt, KER = d(kinetic
    energy)/dt split into rigid and deformational parts, P_damp = u_t . C u_t (damping
    dissipation); the input power is their sum. Rates are backward differences.
    """
    cfg = res.config
    model, mesh, frame = res.extra["model"], res.extra["mesh"], res.extra["frame"]
    m_full = model.mass_matrix_full()
    steps = res.steps
    t = res.t
    se, kt, kr, kd, pdamp = [], [], [], [], []
    for s in steps:
        om, _ = frame.rates(s.t)
        se.append(model.strain_energy(s.u))
        ke = outputs.kinetic_energies(model, s.u, s.v, om, frame.offset, mass_full=m_full)
        kt.append(ke["total"])
        kr.append(ke["rigid"])
        kd.append(ke["deformational"])
        vv = s.v.ravel()
        pdamp.append(model.damping_alpha * float(vv @ (m_full @ vv)))
    se, kt, kr, kd, pdamp = map(np.asarray, (se, kt, kr, kd, pdamp))
    dt = cfg.dt
    ser = np.diff(se) / dt
    ker = np.diff(kt) / dt
    ker_rigid = np.diff(kr) / dt
    ker_def = ker - ker_rigid
    force = np.array([s.force for s in steps[1:]])
    p_aero = np.array([s.power_aero for s in steps[1:]])
    p_input = p_aero + ser + ker + pdamp[1:]
    coef = coefficients(force, p_input, cfg)
    q = 0.5 * cfg.flow.density * cfg.flow.velocity**3 * cfg.wing.chord * cfg.wing.length
    tip = mesh.trailing_edge_tip_node
    tip_u = np.array([s.u[tip] for s in steps[1:]])
    return {
        "step": np.arange(1, len(steps)),
        "t": t[1:],
        "t_over_T": t[1:] / cfg.kinematics.period,
        "beta": beta(t[1:], cfg.kinematics),
        **coef,
        "CP_aero": p_aero / q if q else p_aero,
        "P_input_W": p_input,
        "P_aero_W": p_aero,
        "SER_W": ser,
        "KER_W": ker,
        "KER_rigid_W": ker_rigid,
        "KER_def_W": ker_def,
        "P_damp_W": pdamp[1:],
        "tip_u_m": tip_u[:, 0], "tip_v_m": tip_u[:, 1], "tip_w_m": tip_u[:, 2],
        "tip_rx_rad": tip_u[:, 3], "tip_ry_rad": tip_u[:, 4], "tip_rz_rad": tip_u[:, 5],
        "sub_iterations": np.array([s.sub_iterations for s in steps[1:]]),
        "newton_iterations": np.array([s.newton_iterations for s in steps[1:]]),
    }
