"""One design evaluation: the forward run and the adjoint gradients of the chosen functions.

:func:`evaluate` is what the optimizer, the ``gradient`` command and the verification call:
values of C_T, C_P, C_L (last-cycle averages, paper Eq. 27), eta = C_T / C_P and the mass, and
their gradients with respect to every element thickness, from one forward run
(:func:`flapshell.coupling.simulate_coupled`) and one adjoint sweep per linear function
(:func:`~flapshell.sensitivity.adjoint.adjoint_gradients`); eta by the quotient rule, the mass
in closed form. It is :func:`forward_run` (the run and every value) followed by
:func:`design_gradients` (the sweeps over that run), the two halves for callers that ask for
the gradients of a design after its values, such as :mod:`flapshell.openmdao`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from flapshell.config import Config, ConfigError, with_overrides
from flapshell.coupling import (
    CouplingConvergenceError,
    coefficient_summary,
    coupled_histories,
    simulate_coupled,
    von_mises_summary,
)
from flapshell.mesh import wing_mesh
from flapshell.runtime import setup
from flapshell.sensitivity.adjoint import LINEAR, SweepReport, adjoint_sweeps, check_gradient_config, linear_specs
from flapshell.sensitivity.linearization import AdjointConvergenceError
from flapshell.sensitivity.stress import stress_aggregate, stress_spec
from flapshell.structure.newton import NewtonConvergenceError

#: functions with gradients: the three linear last-cycle averages, efficiency, mass and the
#: KS aggregate of the surface von Mises stress over the last cycle ("stress", Pa,
#: :data:`STRESS_AGGREGATE`)
FUNCTIONS = ("CT", "CP", "CL", "eta", "mass", "stress")
#: the settings of the "stress" function (:func:`flapshell.sensitivity.stress.stress_aggregate`):
#: the stresses in units of the 80 MPa matrix-cracking limit the paper quotes, rho = 100 (the
#: aggregate exceeds the peak by at most ln(n) / rho of the scale, far less where few values
#: sit near the peak: docs/sensitivity.md), the periodic last cycle
STRESS_AGGREGATE = {"rho": 100.0, "scale": 80e6, "window": "last-cycle"}
#: The failed solves of an evaluation, each naming the time step and the residuals: the shell
#: Newton, the coupling sub-iterations, and a gradient's step solve. The command line reports
#: them (exit code 3) and the optimizer counts them as failed evaluations.
SOLVE_FAILURES = (NewtonConvergenceError, CouplingConvergenceError, AdjointConvergenceError)


def mass_and_gradient(cfg: Config, thickness: np.ndarray) -> tuple[float, np.ndarray]:
    """Mass of both wings (kg) and its gradient (kg/m), closed form 2 rho A_e."""
    areas = wing_mesh(cfg.wing).element_areas()
    g = 2.0 * cfg.material.density * areas
    return float(g @ thickness), g


@dataclass
class Evaluation:
    """Function values and design gradients of one design (what the optimizer consumes).

    values : {"CT", "CP", "CL", "eta", "mass"} -> float (last-cycle averages, paper Eq. 27;
        mass in kg, both wings). gradients : {name: (n_el,)} derivative with respect to each
        element thickness (per m) for the requested functions. summary : the forward run's
        summary (coefficients, peak stress, mass). forward_time, adjoint_time : s.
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


@dataclass
class ForwardRun:
    """One design's forward run with what its gradients need (:func:`forward_run`).

    cfg : the configuration of the run (the case applied). thickness : (n_el,) m, the design.
    run : the forward :class:`~flapshell.coupling.CoupledResult`. values : {"CT", "CP", "CL",
    "eta", "mass", "stress"} -> float, as :attr:`Evaluation.values`. summary : as
    :attr:`Evaluation.summary`. g_mass : (n_el,) kg/m, the mass gradient (closed form).
    ks_weights, window : the stress aggregate's softmax weights and its steps, the input of
    the stress sweep. forward_time : s.
    """

    cfg: Config
    thickness: np.ndarray
    run: object
    values: dict
    summary: dict
    g_mass: np.ndarray
    ks_weights: np.ndarray
    window: object
    forward_time: float


def check_functions(functions) -> tuple[str, ...]:
    """``functions`` as a tuple, or a :class:`ConfigError` naming the allowed ``FUNCTIONS``."""
    functions = tuple(functions)
    bad = [f for f in functions if f not in FUNCTIONS]
    if bad:
        raise ConfigError(f"functions {bad} are not among {FUNCTIONS}")
    return functions


def forward_run(cfg: Config, thickness=None, *, case: int | None = None, warm_start=None,
                stress_scale: float | None = None, stress_window: str | None = None) -> ForwardRun:
    """The forward run of ``thickness`` and every function value, without gradients.

    The first half of :func:`evaluate`, for callers that ask for the gradients later, or not
    at all (:func:`design_gradients` takes the result). Parameters as :func:`evaluate`'s.

    Raises
    ------
    ConfigError for unsupported settings or bad thickness (before any work);
    NewtonConvergenceError / CouplingConvergenceError when the forward run fails.
    """
    setup()
    if case is not None:
        cfg = with_overrides(cfg, case=case)
    check_gradient_config(cfg)
    mesh = wing_mesh(cfg.wing)
    thickness = (np.full(mesh.n_elements, cfg.material.thickness) if thickness is None
                 else np.asarray(thickness, float))
    if (thickness.shape != (mesh.n_elements,) or not np.all(np.isfinite(thickness))
            or np.any(thickness <= 0)):
        raise ConfigError(f"thickness must be {mesh.n_elements} positive finite values (m), "
                          f"got shape {thickness.shape}")
    t0 = time.perf_counter()
    run = simulate_coupled(cfg, thickness=thickness, warm_start=warm_start)
    t_fwd = time.perf_counter() - t0
    hist = coupled_histories(run)
    summary = coefficient_summary({k: hist[k] for k in ("CL", "CT", "CP")}, cfg.time.steps_per_cycle)
    mass, g_mass = mass_and_gradient(cfg, thickness)
    ks_settings = dict(STRESS_AGGREGATE)
    if stress_scale is not None:
        ks_settings["scale"] = float(stress_scale)
    if stress_window is not None:
        ks_settings["window"] = stress_window
    agg, ks_weights, window = stress_aggregate(run, **ks_settings)
    values = {"CT": summary["CT_ave"], "CP": summary["CP_ave"], "CL": summary["CL_ave"], "eta": summary["eta"],
              "mass": mass, "stress": agg.value}
    summary = {**summary, **von_mises_summary(run, cfg)[1], "mass_kg": mass, "case": cfg.case,
               "n_steps": cfg.time.n_steps}
    return ForwardRun(cfg, thickness, run, values, summary, g_mass, ks_weights, window, t_fwd)


def design_gradients(fwd: ForwardRun, functions=("CT", "CP", "eta", "mass"), *, progress=None,
                     tol: float = 1e-10) -> tuple[dict, SweepReport]:
    """Gradients of ``functions`` at the design of ``fwd``: ({name: (n_el,)}, the sweep's report).

    The second half of :func:`evaluate`: one adjoint sweep over the stored run for the linear
    functions and the stress together (none when only "mass" is asked for), eta by the
    quotient rule, the mass in closed form. Parameters as :func:`evaluate`'s.

    Raises
    ------
    ConfigError for a name not in ``FUNCTIONS``;
    AdjointConvergenceError when a step's linear solve stays above ``tol``.
    """
    functions = check_functions(functions)
    cfg, run, values = fwd.cfg, fwd.run, fwd.values
    need = [f for f in LINEAR if f in functions or (f in ("CT", "CP") and "eta" in functions)]
    specs = linear_specs(cfg, need)
    if "stress" in functions:
        specs["stress"], t_bar = stress_spec(run, fwd.ks_weights, fwd.window)
    grads: dict = {}
    report = SweepReport(0.0)
    if specs:
        cb = (lambda i: progress("adjoint", i)) if progress is not None else None
        grads, report = adjoint_sweeps(run, specs, tol=tol, progress=cb)
    if "stress" in functions:
        grads["stress"] = grads["stress"] + t_bar
    if "eta" in functions:
        ct, cp = values["CT"], values["CP"]
        grads["eta"] = (grads["CT"] * cp - ct * grads["CP"]) / cp**2
    if "mass" in functions:
        grads["mass"] = fwd.g_mass
    return {k: grads[k] for k in functions}, report


def evaluate(cfg: Config, thickness=None, *, case: int | None = None, functions=("CT", "CP", "eta", "mass"),
             progress=None, tol: float = 1e-10, keep_run: bool = False, warm_start=None,
             stress_scale: float | None = None, stress_window: str | None = None) -> Evaluation:
    """Forward run of ``thickness`` and the adjoint gradients of ``functions``.

    :func:`forward_run` followed by :func:`design_gradients`.

    Parameters
    ----------
    cfg : run configuration (either force method).
    thickness : (n_el,) m, or None for the uniform ``cfg.material.thickness``.
    case : clamped-boundary case (default ``cfg.case``).
    functions : any of ``FUNCTIONS``; "eta" needs the CT and CP sweeps, "mass" none.
    progress : optional callable(stage: str, i: int) for progress reports.
    tol : relative tolerance of the per-step linear solves of the adjoint.
    keep_run : keep the forward CoupledResult in ``Evaluation.run``.
    stress_scale : Pa, the scale of the "stress" aggregate in place of
        ``STRESS_AGGREGATE["scale"]`` (a stress constraint uses its limit, so that the
        aggregate's excess over the peak is a fraction of the limit).
    stress_window : the steps of the "stress" aggregate in place of ``STRESS_AGGREGATE["window"]``:
        "last-cycle" or "run" (:data:`~flapshell.sensitivity.stress.WINDOWS`).
    warm_start : optional :class:`~flapshell.coupling.WarmStart` of a nearby design (e.g. the
        previous optimization iterate's ``Evaluation.warm_start``): the forward run's starting
        points (:func:`~flapshell.coupling.simulate_coupled`); the values and gradients are
        those of a cold run to the solver tolerances.

    Raises
    ------
    ConfigError for unsupported settings or bad thickness (before any work);
    NewtonConvergenceError / CouplingConvergenceError when the forward run fails.
    """
    setup()
    functions = check_functions(functions)
    fwd = forward_run(cfg, thickness, case=case, warm_start=warm_start, stress_scale=stress_scale,
                      stress_window=stress_window)
    grads, report = design_gradients(fwd, functions, progress=progress, tol=tol)
    return Evaluation(fwd.values, grads, fwd.summary, fwd.forward_time, report.wall_time, report,
                      fwd.run if keep_run else None, fwd.run.warm_start())
