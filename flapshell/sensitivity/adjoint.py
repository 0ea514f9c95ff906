"""Design gradients of the cycle-averaged coefficients: discrete adjoint and direct method.

The objectives (paper Eq. 27, last-cycle averages over the m = steps_per_cycle steps
i = N-m+1..N of an N-step run) are linear in per-step quantities of the converged steps:

    CT_ave = -1/(q m) sum_i F_x,i             CL_ave = 1/(q m) sum_i F_z,i
    CP_ave = 1/(q U m) [ sum_i (P_aero,i + P_damp,i) + (SE_N - SE_{N-m} + KE_N - KE_{N-m}) / dt ]

(q = rho U^2 c l / 2; the strain- and kinetic-energy rates of
:func:`flapshell.coupling.coupled_histories` telescope over the cycle), eta = CT_ave / CP_ave
by the quotient rule, and the mass 2 rho sum_e A_e h_e (both wings) in closed form.

* :func:`adjoint_gradients` sweeps backward over the stored steps (one sweep per linear
  objective, every step's linearization shared by all objectives): the cost does not depend on
  the number of design variables.
* :func:`direct_derivatives` is the paper's direct method (forward mode, section 3, Eq. 23):
  one forward sweep per design direction, for checks.

Both solve, at every step, the coupled linear system of the step (structure and vortex
lattice; transposed for the adjoint) by GMRES preconditioned with the two factorized
diagonal blocks (the structural Newton matrix K_eff and the wing influence matrix C1), to a
relative residual ``tol`` (default 1e-10); the iteration counts are reported.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse.linalg as spla

from flapshell import enable_x64
from flapshell.config import Config, ConfigError, with_overrides
from flapshell.coupling import CouplingConvergenceError
from flapshell.mesh import wing_mesh
from flapshell.sensitivity.timestep import (
    AdjointConvergenceError, SolveStats, StepLinearization, StepRelations,
)
from flapshell.structure import solvers

#: functions with gradients: the three linear last-cycle averages, efficiency and mass
FUNCTIONS = ("CT", "CP", "CL", "eta", "mass")
LINEAR = ("CT", "CP", "CL")
#: The failed solves of an evaluation, each naming the time step and the residuals: the shell
#: Newton, the coupling sub-iterations, and a gradient's step solve. The command line reports
#: them (exit code 3) and the optimizer counts them as failed evaluations.
SOLVE_FAILURES = (solvers.NewtonConvergenceError, CouplingConvergenceError, AdjointConvergenceError)


def check_gradient_config(cfg: Config) -> None:
    """Raise :class:`ConfigError` for settings the gradients do not support (before any work)."""
    if cfg.aero.force_method != "pressure":
        raise ConfigError(f"aero.force_method = {cfg.aero.force_method!r}: design gradients are implemented for "
                          "'pressure' (the paper's load model) only")
    if cfg.time.n_steps < cfg.time.steps_per_cycle:
        raise ConfigError(f"time.n_cycles = {cfg.time.n_cycles}: the averages need at least one full cycle")


def objective_weights(name: str, cfg: Config, i: int) -> dict:
    """Weights of step i's quantities (force (3,), power, SE, KE, PD) in the linear objective ``name``."""
    N, m, dt = cfg.time.n_steps, cfg.time.steps_per_cycle, cfg.dt
    q = 0.5 * cfg.flow.density * cfg.flow.velocity**2 * cfg.wing.chord * cfg.wing.length
    w = {"force": np.zeros(3), "power": 0.0, "SE": 0.0, "KE": 0.0, "PD": 0.0}
    in_cycle = N - m < i <= N
    if name == "CT":
        if in_cycle:
            w["force"][0] = -1.0 / (q * m)
    elif name == "CL":
        if in_cycle:
            w["force"][2] = 1.0 / (q * m)
    elif name == "CP":
        qp = q * cfg.flow.velocity
        if in_cycle:
            w["power"] = w["PD"] = 1.0 / (qp * m)
        if i == N:
            w["SE"] = w["KE"] = 1.0 / (qp * m * dt)
        elif i == N - m:
            w["SE"] = w["KE"] = -1.0 / (qp * m * dt)
    else:
        raise ValueError(f"objective {name!r} is not one of {LINEAR}")
    return w


def mass_and_gradient(cfg: Config, thickness: np.ndarray) -> tuple[float, np.ndarray]:
    """Mass of both wings (kg) and its gradient (kg/m), closed form 2 rho A_e."""
    areas = wing_mesh(cfg.wing).element_areas()
    g = 2.0 * cfg.material.density * areas
    return float(g @ thickness), g


@dataclass
class SweepReport:
    """Cost and solver record of a sweep."""

    wall_time: float
    linear_iterations: list = field(default_factory=list)
    linear_residuals: list = field(default_factory=list)

    @property
    def mean_iterations(self) -> float:
        return float(np.mean(self.linear_iterations)) if self.linear_iterations else 0.0

    @property
    def max_iterations(self) -> int:
        return int(np.max(self.linear_iterations)) if self.linear_iterations else 0

    @property
    def max_residual(self) -> float:
        return float(np.max(self.linear_residuals)) if self.linear_residuals else 0.0


_RELATIONS: dict = {}


def _relations(run) -> StepRelations:
    """The run's :class:`StepRelations`, cached per mesh, material, flow, lattice and time step.

    Its jitted products compile once per process for a given problem (a new instance would
    compile them again: about 8 s per evaluation on the paper wing); the thickness is an
    argument of every product, never a constant.
    """
    cfg = run.config
    key = (cfg.wing, cfg.material, cfg.flow, cfg.aero, cfg.solver.spectral_radius, cfg.dt, cfg.case)
    rel = _RELATIONS.get(key)
    if rel is None:
        gp = solvers.gen_alpha_parameters(cfg.solver.spectral_radius)
        rel = StepRelations(run.extra["model"], cfg.wing.n_chord, cfg.wing.n_span, cfg.dt, gp,
                            np.array([cfg.flow.velocity, 0.0, 0.0]), cfg.flow.density, cfg.aero.core_radius, True,
                            run.extra["frame"].offset)
        if len(_RELATIONS) >= 8:
            _RELATIONS.pop(next(iter(_RELATIONS)))
        _RELATIONS[key] = rel
    return rel


def _zero_state(model, nc, ns, rows):
    n = model.n_nodes
    return {"u": np.zeros((n, 6)), "v": np.zeros((n, 6)), "a": np.zeros((n, 6)), "f": np.zeros((n, 3)),
            "gamma": np.zeros((nc, ns)), "W": np.zeros((rows, ns + 1, 3)), "Gw": np.zeros((rows, ns))}


def _initial_residual(rel: StepRelations, run):
    """The t = 0 relation that fixes a_0: M a_0 + C v_0 + P(u_0) + r_frame = 0 (free DOFs)."""
    model, frame = run.extra["model"], run.extra["frame"]
    om, omd = frame.rates(run.steps[0].t)
    s0 = run.steps[0]

    def res(a0, h):
        return solvers.motion_residual(jnp.asarray(s0.u), jnp.asarray(s0.v), a0, h, jnp.zeros_like(a0), jnp.asarray(om),
                                       jnp.asarray(omd), rel.offset, data=model.data, triangles=model.tri_jax,
                                       damping_alpha=model.damping_alpha)
    return res, s0


def adjoint_gradients(run, functions=LINEAR, tol: float = 1e-10, progress=None) -> tuple[dict, SweepReport]:
    """Gradients d(function)/dh (n_el,) of the linear objectives by one backward sweep each.

    Parameters
    ----------
    run : a :class:`~flapshell.coupling.CoupledResult` (every converged step is stored).
    functions : subset of ("CT", "CP", "CL").
    tol : relative residual of each step's transposed coupled linear solve.
    progress : optional callable(i) called once per step (i counts down from N).
    """
    cfg = run.config
    check_gradient_config(cfg)
    t0 = time.perf_counter()
    rel = _relations(run)
    model = run.extra["model"]
    h = np.asarray(model.thickness, dtype=float)
    N, nc, ns = cfg.time.n_steps, cfg.wing.n_chord, cfg.wing.n_span
    functions = tuple(functions)
    sbar = {k: _zero_state(model, nc, ns, N) for k in functions}
    h_bar = {k: np.zeros_like(h) for k in functions}
    stats = SolveStats([], [])
    for i in range(N, 0, -1):
        lin = StepLinearization(rel, run, i, jnp.asarray(h), cfg, tol)
        for k in functions:
            sbar[k], hb = lin.vjp(sbar[k], objective_weights(k, cfg, i), stats)
            h_bar[k] += hb
        if progress is not None:
            progress(i)
    # step 0: the rest state; its quantities and the initial acceleration depend on h
    res0, s0 = _initial_residual(rel, run)
    om0 = jnp.asarray(run.extra["frame"].rates(s0.t)[0])
    m_free = model.mass_matrix()
    lu = spla.splu(m_free.tocsc())
    for k in functions:
        w0 = objective_weights(k, cfg, 0)
        _, _, hq = rel.quantities_vjp(jnp.asarray(s0.u), jnp.asarray(s0.v), jnp.asarray(h), om0,
                                      (jnp.asarray(w0["SE"]), jnp.asarray(w0["KE"]), jnp.asarray(w0["PD"])))
        h_bar[k] += np.asarray(hq)
        a_bar = model.to_free(sbar[k]["a"])
        if np.any(a_bar):
            lam0 = model.to_full(lu.solve(-a_bar))  # M symmetric
            _, f = jax.vjp(res0, jnp.asarray(s0.a), jnp.asarray(h))
            h_bar[k] += np.asarray(f(jnp.asarray(lam0))[1])
    report = SweepReport(time.perf_counter() - t0, stats.iterations, stats.residuals)
    return h_bar, report


def direct_derivatives(run, directions, functions=LINEAR, tol: float = 1e-10) -> tuple[dict, SweepReport]:
    """Directional derivatives (paper's direct method, Eq. 23): one forward sweep per direction.

    directions : (k, n_el) thickness perturbation directions (m). Returns {function: (k,)}.
    """
    cfg = run.config
    check_gradient_config(cfg)
    t0 = time.perf_counter()
    rel = _relations(run)
    model = run.extra["model"]
    h = np.asarray(model.thickness, dtype=float)
    D = np.atleast_2d(np.asarray(directions, dtype=float))
    N, nc, ns = cfg.time.n_steps, cfg.wing.n_chord, cfg.wing.n_span
    functions = tuple(functions)
    res0, s0 = _initial_residual(rel, run)
    m_lu = spla.splu(model.mass_matrix().tocsc())
    om0 = jnp.asarray(run.extra["frame"].rates(s0.t)[0])
    states, out = [], {k: np.zeros(D.shape[0]) for k in functions}
    for j, d in enumerate(D):
        st = _zero_state(model, nc, ns, 0)
        # a_0 tangent from M a_0 + r(h) = 0
        r_h = np.asarray(jax.jvp(lambda hh: res0(jnp.asarray(s0.a), hh), (jnp.asarray(h),), (jnp.asarray(d),))[1])
        st["a"] = model.to_full(m_lu.solve(-model.to_free(r_h)))
        q0 = jax.jvp(lambda hh: rel.quantities(jnp.asarray(s0.u), jnp.asarray(s0.v), hh, om0), (jnp.asarray(h),),
                     (jnp.asarray(d),))[1]
        for k in functions:
            w = objective_weights(k, cfg, 0)
            out[k][j] += w["SE"] * float(q0[0]) + w["KE"] * float(q0[1]) + w["PD"] * float(q0[2])
        states.append(st)
    stats = SolveStats([], [])
    for i in range(1, N + 1):
        lin = StepLinearization(rel, run, i, jnp.asarray(h), cfg, tol)
        for j, d in enumerate(D):
            states[j], q = lin.jvp(states[j], d, stats)
            for k in functions:
                w = objective_weights(k, cfg, i)
                out[k][j] += (float(w["force"] @ q["force"]) + w["power"] * q["power"] + w["SE"] * q["SE"]
                              + w["KE"] * q["KE"] + w["PD"] * q["PD"])
    return out, SweepReport(time.perf_counter() - t0, stats.iterations, stats.residuals)


@dataclass
class Evaluation:
    """Function values and design gradients of one design (what the optimizer consumes).

    values : {"CT", "CP", "CL", "eta", "mass"} -> float (last-cycle averages, paper Eq. 27;
        mass in kg, both wings). gradients : {name: (n_el,)} derivative with respect to each
        element thickness (per m) for the requested functions. summary : the forward run's
        summary (as :func:`flapshell.runs.run_flexible`). forward_time, adjoint_time : s.
    report : the adjoint sweep's :class:`SweepReport`. run : the forward CoupledResult.
    warm_start : the forward run's :class:`~flapshell.coupling.WarmStart` (its trajectory, the
        starting points of a run at a nearby design).
    """

    values: dict
    gradients: dict
    summary: dict
    forward_time: float
    adjoint_time: float
    report: SweepReport
    run: object = None
    warm_start: object = None


def evaluate(cfg: Config, thickness=None, *, case: int | None = None, functions=("CT", "CP", "eta", "mass"),
             progress=None, tol: float = 1e-10, keep_run: bool = False, warm_start=None) -> Evaluation:
    """Forward run of ``thickness`` and the adjoint gradients of ``functions``.

    Parameters
    ----------
    cfg : run configuration (``force_method`` must be "pressure").
    thickness : (n_el,) m, or None for the uniform ``cfg.material.thickness``.
    case : clamped-boundary case (default ``cfg.case``).
    functions : any of ``FUNCTIONS``; "eta" needs the CT and CP sweeps, "mass" none.
    progress : optional callable(stage: str, i: int) for progress reports.
    tol : relative tolerance of the per-step linear solves of the adjoint.
    keep_run : keep the forward CoupledResult in ``Evaluation.run``.
    warm_start : optional :class:`~flapshell.coupling.WarmStart` of a nearby design (e.g. the
        previous optimization iterate's ``Evaluation.warm_start``): the forward run's starting
        points (:func:`~flapshell.coupling.simulate_coupled`); the values and gradients are
        those of a cold run to the solver tolerances.

    Raises
    ------
    ConfigError for unsupported settings or bad thickness (before any work);
    NewtonConvergenceError / CouplingConvergenceError when the forward run fails.
    """
    from flapshell.coupling import coupled_histories, simulate_coupled
    from flapshell.runs import coefficient_summary, von_mises_summary

    enable_x64()
    functions = tuple(functions)
    bad = [f for f in functions if f not in FUNCTIONS]
    if bad:
        raise ConfigError(f"functions {bad} are not among {FUNCTIONS}")
    if case is not None:
        cfg = with_overrides(cfg, case=case)
    check_gradient_config(cfg)
    mesh = wing_mesh(cfg.wing)
    h = np.full(mesh.n_elements, cfg.material.thickness) if thickness is None else np.asarray(thickness, float)
    if h.shape != (mesh.n_elements,) or not np.all(np.isfinite(h)) or np.any(h <= 0):
        raise ConfigError(f"thickness must be {mesh.n_elements} positive finite values (m), got shape {h.shape}")
    t0 = time.perf_counter()
    run = simulate_coupled(cfg, thickness=h, warm_start=warm_start)
    t_fwd = time.perf_counter() - t0
    hist = coupled_histories(run)
    summary = coefficient_summary({k: hist[k] for k in ("CL", "CT", "CP")}, cfg.time.steps_per_cycle)
    mass, g_mass = mass_and_gradient(cfg, h)
    values = {"CT": summary["CT_ave"], "CP": summary["CP_ave"], "CL": summary["CL_ave"], "eta": summary["eta"],
              "mass": mass}
    summary = {**summary, **von_mises_summary(run, cfg)[1], "mass_kg": mass, "case": cfg.case,
               "n_steps": cfg.time.n_steps}
    need = [f for f in LINEAR if f in functions or (f in ("CT", "CP") and "eta" in functions)]
    grads: dict = {}
    report = SweepReport(0.0)
    if need:
        cb = (lambda i: progress("adjoint", i)) if progress is not None else None
        grads, report = adjoint_gradients(run, need, tol=tol, progress=cb)
    if "eta" in functions:
        ct, cp = values["CT"], values["CP"]
        grads["eta"] = (grads["CT"] * cp - ct * grads["CP"]) / cp**2
    if "mass" in functions:
        grads["mass"] = g_mass
    grads = {k: grads[k] for k in functions}
    return Evaluation(values, grads, summary, t_fwd, report.wall_time, report, run if keep_run else None,
                      run.warm_start())
