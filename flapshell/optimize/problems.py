"""The paper's two thickness-optimization problems, scaled for MMA, and one optimization run.

Stanford & Beran (2013), "Optimal thickness distributions of aeroelastic flapping shells",
section 6:

* Eq. (28), ``"max-thrust"``: maximize ``CT_ave`` s.t. ``mass <= mass0`` and the element-wise
  bounds of Table 2 (``x_min`` = 0.3, 0.3, 0.15, 0.35 mm for cases 1-4, ``x_max`` = 2 mm);
* Eq. (29), ``"min-power"``: minimize ``CP_ave`` s.t. ``mass <= mass0``, ``CT_ave >= CT0`` and
  the bounds of Table 3 (0.15 mm to 2 mm).

``mass0`` is the mass of the uniform design ``cfg.material.thickness`` (0.5 mm; both wings, in
closed form from the element areas) and ``CT0``/``CP0`` are flapshell's own last-cycle
averages of that uniform design (a forward run; not the paper's numbers).

Scaling (what MMA sees)
-----------------------
* design variable ``x_j`` = thickness of element ``j`` in **mm** (so the bounds are the
  tables' numbers and every span ``x_max - x_min`` is 1.65-1.85: MMA's move limit and
  asymptote fractions act on O(1) numbers);
* objective ``f0 = -CT_ave / CT0`` (Eq. 28) or ``f0 = CP_ave / CP0`` (Eq. 29): -1 or +1 at
  the baseline;
* constraints ``g_1 = mass / mass0 - 1 <= 0`` and (Eq. 29) ``g_2 = 1 - CT_ave / CT0 <= 0``:
  fractions of the limit, so ``feas_tol = 1e-4`` means 0.01 % of ``mass0`` or ``CT0``;
* gradients by the chain rule, ``d/dx_j = 1e-3 d/dt_j`` (``t_j`` in m).

MMA's own scaling is therefore off (``MMASettings.scaling = "none"``); see
:func:`paper_run_settings` for the settings used.

Run folder of :func:`optimize_case`
-----------------------------------
``checkpoint/``
    The driver's folder (:func:`flapshell.optimize.driver.run_mma`: ``settings.json``,
    ``iterations/``, ``history.csv``), plus ``problem.json`` (problem, case, config, baseline
    values; a resume with another problem is refused) and ``evaluations.jsonl`` (one line
    per evaluation, failed ones included, with the physical values). It survives an
    interruption, for ``resume``.
``baseline/``, ``optimum/``
    ``flapshell simulate`` results folders (:func:`flapshell.runs.run_flexible`) of the
    uniform design and of the independent verification run of the saved optimum.
``history.csv``, ``convergence.csv``, ``convergence.png``, ``thickness.csv``,
``thickness_map.png``, ``summary.json``
    The products, each written to a temporary file and moved into place; ``summary.json`` is
    removed when a run starts and written last, so its presence means a finished run whose
    other products belong to it.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
from dataclasses import dataclass, replace
import hashlib
import inspect
import io
import json
import logging
import math
import os
from pathlib import Path
import shutil
import time
from typing import Any, Callable

import numpy as np

from flapshell.config import CASES, Config
from .driver import _atomic_savez, _atomic_write_bytes as _atomic_write, _iteration_files, EvaluationFailed, MMAResult, RunSettings, load_iteration, read_history, run_mma, settings_changes, stored_settings, describe_change
from .mma import MMASettings, stationarity_residual

logger = logging.getLogger(__name__)

__all__ = [
    "PROBLEMS", "Problem", "get_problem", "PaperRow", "PAPER_TABLE_2", "PAPER_TABLE_3",
    "paper_row", "STRESS_LIMIT_PA", "ACTIVE_TOL", "VERIFY_TOL", "constraint_activity",
    "describe_active", "Baseline", "uniform_mass",
    "element_mass_gradient", "run_baseline", "default_evaluate", "default_forward", "paper_run_settings",
    "GRADIENT_SOLVER_TOL",
    "MMAEvaluate", "OptimizationOutcome", "optimize_case", "read_evaluations", "design_features",
    "thickness_csv_bytes",
]

#: Matrix-cracking stress of carbon-fibre plain weave quoted in section 6 of the paper (Pa).
STRESS_LIMIT_PA = 80e6
#: A constraint is at its limit when its scaled value ``|g_i|`` is at most this (0.5 % of
#: ``mass0`` or ``CT0``), and active when it is also binding (:func:`constraint_activity`).
#: The paper's Table 2 masses sit 0.04-0.27 % below ``mass0`` and its Table 3 thrusts
#: 0.02-0.05 % above ``CT0`` (case 3, reported inactive: 0.93 %).
ACTIVE_TOL = 5e-3
#: Newton and coupling tolerance of the gradient evaluations of a new run (unless the config's
#: are tighter or ``solver_tol`` is given). At thin-root designs the default 1e-6 leaves the
#: converged states of ill-conditioned bending modes (condition number near 2e11) inaccurate
#: enough to make gradients wrong by a factor of two (docs/optimize.md, "Gradient outliers").
#: Measured at case 2's thrust design of iteration 63: dCT/dh of root element 32 is -0.1365 per
#: mm at 1e-6, -0.073202 at 1e-8 and -0.073202 at 1e-10 (central differences: -0.07298), for
#: a forward run 1.23x (1e-8) or 2.3x (1e-10) as long as at 1e-6 (at the uniform wing of
#: case 1: 1.35x at 1e-8).
GRADIENT_SOLVER_TOL = 1e-8
#: Relative residual of the adjoint's per-step linear solves in the optimization evaluations
#: (:func:`default_evaluate`; the adjoint's own default is 1e-10). Measured at case 2's thrust
#: design of iteration 63, one forward run, the C_T gradient at 1e-9 is within 1.2e-10 (max-norm,
#: relative) of that at 1e-10, below the Newton tolerance 1e-8 of the states it is taken at
#: (C_T there moves by 6e-8 between Newton tolerances 1e-8 and 1e-10), with 12.1 GMRES
#: iterations per step against 17.6.
ADJOINT_TOL = 1e-9
#: Relative agreement required between the optimizer's last evaluation and the independent
#: verification run of the saved thickness file. The verification run starts cold, the
#: evaluation from the previous iterate's trajectory (:class:`MMAEvaluate`, warm start), so
#: they agree to the solver tolerances, not to round-off: at Newton tolerance 1e-8, C_T to
#: about 1e-7 and C_P, which differentiates the strain energy in time, to about 5e-6 (case 2's
#: thrust iterate 63: 1.3259469 at 1e-10 against 1.3259463, 1.3259444 and 1.3259401 at 1e-8 by
#: three ways of converging the steps). A wrong design, unit or scaling is off by far more.
VERIFY_TOL = 1e-5


def constraint_activity(scaled_value: float, multiplier: float, kkt_tol: float) -> tuple[bool, bool]:
    """``(at_limit, active)`` of one constraint of an optimum.

    ``at_limit``: the scaled value is within :data:`ACTIVE_TOL` of zero (the only test the
    paper's tables allow, since they give values and no multipliers). ``active``: at the limit
    *and* binding, i.e. its multiplier exceeds ``kkt_tol``, the stopping rule's KKT tolerance; a
    smaller multiplier cannot be told from zero at the accuracy to which the optimum satisfies
    its KKT conditions, so such a constraint only happens to lie near its limit. A NaN multiplier
    (no subproblem solved yet) leaves the value test alone.

    Parameters
    ----------
    scaled_value : float
        ``g_i`` at the optimum (``<= 0`` feasible).
    multiplier : float
        Its Lagrange multiplier from the subproblem whose solution is the optimum; may be NaN.
    kkt_tol : float
        The KKT tolerance of the run, >= 0.
    """
    at_limit = abs(float(scaled_value)) <= ACTIVE_TOL
    lam = float(multiplier)
    return at_limit, bool(at_limit and (math.isnan(lam) or lam > kkt_tol))


def describe_active(summary: dict) -> str:
    """The active constraints of an optimization summary in words, e.g. ``"thrust"``, with any
    constraint at its limit that does not bind named after them:
    ``"thrust; mass at its limit, not binding (multiplier 4.0e-07)"``."""
    cons = summary.get("constraints", [])
    text = ", ".join(c["name"] for c in cons if c["active"]) or "none"
    loose = [f"{c['name']} at its limit, not binding (multiplier {c['multiplier']:.1e})"
             for c in cons if c.get("at_limit", c["active"]) and not c["active"]]
    return "; ".join([text] + loose)


# ----------------------------------------------------------------------------------------
# The problems and the paper's tables
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Problem:
    """One of the paper's optimization problems.

    name : ``"max-thrust"`` (Eq. 28) or ``"min-power"`` (Eq. 29).
    objective : ``"CT"`` or ``"CP"`` (last-cycle averages, paper Eq. 27).
    maximize : True for Eq. (28).
    constraints : ``("mass",)`` or ``("mass", "thrust")``, in the order of MMA's ``f_i``.
    """

    name: str
    equation: str
    objective: str
    maximize: bool
    constraints: tuple[str, ...]
    description: str

    def bounds_mm(self, case: int) -> tuple[float, float]:
        """``(x_min, x_max)`` in mm for ``case`` (paper Table 2 or 3)."""
        row = paper_row(self.name, case)
        return row.xmin_mm, row.xmax_mm

    @property
    def functions(self) -> tuple[str, ...]:
        """Functions whose gradients the evaluator must return (mass is closed form here)."""
        return ("CT",) if self.name == "max-thrust" else ("CT", "CP")


PROBLEMS = {
    "max-thrust": Problem("max-thrust", "(28)", "CT", True, ("mass",),
                          "maximize CT_ave s.t. mass <= mass0, x_min <= x <= x_max"),
    "min-power": Problem("min-power", "(29)", "CP", False, ("mass", "thrust"),
                         "minimize CP_ave s.t. mass <= mass0, CT_ave >= CT0, x_min <= x <= x_max"),
}


def get_problem(name: str | Problem) -> Problem:
    """The :class:`Problem` called ``name``; a ValueError names the allowed values."""
    if isinstance(name, Problem):
        return name
    if name not in PROBLEMS:
        raise ValueError(f"problem = {name!r} is not one of {tuple(PROBLEMS)}")
    return PROBLEMS[name]


def _check_case(case) -> int:
    if isinstance(case, bool) or not isinstance(case, (int, np.integer)) or int(case) not in CASES:
        raise ValueError(f"case = {case!r} is not one of the boundary-condition cases {CASES}")
    return int(case)


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's Table 2 or 3 (both wings; mass in g)."""

    xmin_mm: float
    xmax_mm: float
    mass0_g: float
    CT0: float
    CP0: float
    mass_g: float
    CT: float
    CP: float


#: Table 2 of Stanford & Beran (2013): peak-thrust designs, Eq. (28).
PAPER_TABLE_2 = {
    1: PaperRow(0.3, 2.0, 7.0, 0.3894, 0.8813, 6.997, 0.4568, 1.0749),
    2: PaperRow(0.3, 2.0, 7.0, 0.4008, 0.9060, 6.981, 0.5237, 1.2463),
    3: PaperRow(0.15, 2.0, 7.0, 0.3782, 0.8519, 6.992, 0.3884, 0.8947),
    4: PaperRow(0.35, 2.0, 7.0, 0.3860, 0.8701, 6.981, 0.4071, 0.9233),
}
#: Table 3 of Stanford & Beran (2013): minimum-power designs, Eq. (29).
PAPER_TABLE_3 = {
    1: PaperRow(0.15, 2.0, 7.0, 0.3894, 0.8813, 4.5611, 0.3896, 0.8531),
    2: PaperRow(0.15, 2.0, 7.0, 0.4008, 0.9060, 3.6321, 0.4009, 0.8533),
    3: PaperRow(0.15, 2.0, 7.0, 0.3782, 0.8519, 2.1077, 0.3817, 0.8396),
    4: PaperRow(0.15, 2.0, 7.0, 0.3860, 0.8701, 3.4785, 0.3861, 0.8467),
}


def paper_row(problem: str | Problem, case: int) -> PaperRow:
    """The paper's table row of ``problem`` (Table 2 or 3) and ``case``."""
    p = get_problem(problem)
    case = _check_case(case)
    return (PAPER_TABLE_2 if p.name == "max-thrust" else PAPER_TABLE_3)[case]


# ----------------------------------------------------------------------------------------
# Mass (closed form) and the baseline
# ----------------------------------------------------------------------------------------


def element_mass_gradient(cfg: Config) -> np.ndarray:
    """``d mass / d t_j`` (n_el,) in kg/m: ``2 rho A_j`` (both wings, areas of the mesh)."""
    from flapshell.mesh import wing_mesh

    return 2.0 * cfg.material.density * wing_mesh(cfg.wing).element_areas()


def uniform_mass(cfg: Config) -> float:
    """Mass (kg, both wings) of the uniform design ``cfg.material.thickness``: ``mass0``."""
    return float(np.sum(element_mass_gradient(cfg)) * cfg.material.thickness)


Forward = Callable[[Config, np.ndarray, Path], dict]


def default_evaluate():
    """:func:`flapshell.sensitivity.evaluate`, the adjoint evaluator, with the adjoint tolerance
    :data:`ADJOINT_TOL`; an ImportError that says so when it is not available (resolved before
    any solve, not after the baseline run)."""
    try:
        from flapshell.sensitivity import evaluate
    except ImportError as exc:
        raise ImportError(f"the adjoint evaluator flapshell.sensitivity.evaluate is not "
                          f"available ({exc}); pass evaluate=...") from exc
    return functools.partial(evaluate, tol=ADJOINT_TOL)


def default_forward(cfg: Config, thickness: np.ndarray, out: Path) -> dict:
    """Forward run of ``thickness`` (n_el,) m writing a results folder ``out``; its summary.

    :func:`flapshell.runs.run_flexible` (the ``flapshell simulate`` folder: summary.json,
    history.csv, fields.npz, figures).
    """
    from flapshell.runs import run_flexible

    return run_flexible(cfg, out=out, thickness=thickness).summary


@dataclass(frozen=True)
class Baseline:
    """The uniform design of one case: ``mass0`` (kg, closed form), ``CT0``, ``CP0``, ``eta0``.

    ``summary`` is the forward run's summary; ``folder`` its results folder.
    """

    case: int
    thickness_m: float
    mass_kg: float
    CT: float
    CP: float
    eta: float
    max_von_mises_Pa: float
    folder: Path
    summary: dict

    def to_dict(self) -> dict:
        return {"case": self.case, "thickness_m": self.thickness_m, "mass_kg": self.mass_kg,
                "CT_ave": self.CT, "CP_ave": self.CP, "eta": self.eta,
                "max_von_mises_Pa": self.max_von_mises_Pa, "folder": str(self.folder)}


def _jsonable_config(cfg: Config) -> Any:
    return json.loads(json.dumps(cfg.to_dict()))


def _stored_baseline(cfg: Config, out: Path) -> dict | None:
    """The summary of the results folder ``out`` if it is a baseline run of ``cfg``."""
    path = out / "summary.json"
    if not path.is_file():
        return None
    stored = json.loads(path.read_text())
    return stored if stored.get("config") == _jsonable_config(cfg) else None


def run_baseline(cfg: Config, out: str | Path, forward: Forward | None = None,
                 progress: Callable[[str], None] | None = None) -> Baseline:
    """Forward run of the uniform design of ``cfg`` (case ``cfg.case``) into ``out``.

    A results folder already at ``out`` whose summary holds the same config is reused (so a
    resumed optimization sees bit-identical ``CT0``/``CP0``). Raises the solver's
    ``NewtonConvergenceError``/``CouplingConvergenceError`` if the uniform design fails.
    """
    from flapshell.mesh import wing_mesh

    out = Path(out)
    forward = default_forward if forward is None else forward
    summary = _stored_baseline(cfg, out)
    if summary is not None:
        logger.info("baseline of case %d reused from %s", cfg.case, out)
    else:
        if progress is not None:
            progress(f"case {cfg.case}: baseline forward run (uniform "
                     f"{cfg.material.thickness * 1e3:.3g} mm) -> {out}")
        n = wing_mesh(cfg.wing).n_elements
        summary = forward(cfg, np.full(n, cfg.material.thickness), out)
        summary = json.loads(json.dumps(summary, default=_json_default))
    base = Baseline(case=cfg.case, thickness_m=cfg.material.thickness, mass_kg=uniform_mass(cfg),
                    CT=float(summary["CT_ave"]), CP=float(summary["CP_ave"]),
                    eta=float(summary["eta"]), max_von_mises_Pa=float(summary["max_von_mises_Pa"]),
                    folder=out, summary=summary)
    for name in ("CT", "CP"):
        v = getattr(base, name)
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"baseline {name}_ave = {v!r} of case {cfg.case} must be positive "
                             "to scale the problem")
    return base


def _json_default(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def paper_run_settings(max_iter: int = 50, **mma_overrides) -> RunSettings:
    """Driver settings used for the paper problems (scaled as in the module docstring).

    ``move = 0.2`` (at most 0.33-0.37 mm per iteration, which keeps the nonlinear solves of the
    next design close to converged ones), ``kkt_tol = 1e-5``, ``f_tol = 1e-5`` with ``x_tol =
    1e-3`` (0.002 mm), ``feas_tol = 1e-4``; ``asymin = 1e-3`` (since 2026-12-17; Svanberg's
    0.01 before): the asymptotes may come within 0.1 % of a variable's span of it, so that MMA's
    approximation of an oscillating variable can become as curved as it needs. At 0.01 (0.0185
    mm) four thin root elements of case 3's thrust run cycled with period 2 for 28 iterations
    until a resume lowered it to 1e-3; the floor binds only for variables whose asymptotes keep
    contracting, and 1e-3 gave case 1's thrust run the same iterates through iteration 23
    (docs/optimize.md). ``move_adapt = True`` with ``move_adapt_tol = 1e-4`` (since
    2026-12-17): an objective worse than the last one's by more than 1e-4 of its magnitude, at
    two feasible iterates, halves the move limit for that step (it regrows by 2 after each
    first-try iteration that is not worse). With full 0.2 steps from the start, case 1's
    thrust run oscillated (C_T/C_T0 1.0668, 1.0375, 1.0717, 1.0550, 1.0731 at iterations
    1-5) into a slow climb (1.0794 at iteration 31, KKT 5e-4, where the committed run was at
    1.0950); with the rule one halving at iteration 2 kept it out of that (1.09495 at 31). The
    threshold lies between that oscillation (1e-2 to 3e-2) and the wobble of the power runs'
    objectives near their optima (1e-5 to 2e-5, the noise of C_P at solver tolerance 1e-8),
    which without it halved case 2's power run's steps six times near its optimum. The
    evaluations use the solver tolerance :data:`GRADIENT_SOLVER_TOL`
    unless :func:`optimize_case` gets ``solver_tol``. ``mma_overrides`` replace any
    :class:`~flapshell.optimize.mma.MMASettings` field.
    """
    mma = MMASettings(**{"move": 0.2, "kkt_tol": 1e-5, "f_tol": 1e-5, "x_tol": 1e-3,
                         "feas_tol": 1e-4, "asymin": 1e-3, **mma_overrides})
    return RunSettings(mma=mma, max_iter=max_iter, move_adapt=True, move_adapt_tol=1e-4)


def _run_settings(settings: RunSettings | None, max_iter: int, ckpt: Path | None,
                  mma_overrides: dict | None) -> RunSettings:
    """The driver settings of :func:`optimize_case`: ``settings``, else the run's stored ones
    (a resume from ``ckpt``), else :func:`paper_run_settings`; then ``max_iter`` and
    ``mma_overrides``."""
    if settings is None and ckpt is not None:
        settings = stored_settings(ckpt, max_iter)
    settings = replace(settings or paper_run_settings(), max_iter=max_iter)
    if not mma_overrides:
        return settings
    fields = {f.name for f in dataclasses.fields(MMASettings)}
    unknown = sorted(set(mma_overrides) - fields)
    if unknown:
        raise ValueError(f"mma_overrides: unknown MMA setting(s) {', '.join(unknown)}; "
                         f"allowed: {', '.join(sorted(fields))}")
    return replace(settings, mma=replace(settings.mma, **mma_overrides))


def _check_solver_tol(tol) -> float:
    """``solver_tol`` of :func:`optimize_case` as a float in (0, 1), or ValueError."""
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not 0.0 < tol < 1.0:
        raise ValueError(f"solver_tol = {tol!r} must be a number in (0, 1)")
    return float(tol)


def _with_tolerances(cfg: Config, entry: dict) -> Config:
    """``cfg`` with the Newton and coupling tolerances of a schedule entry."""
    return replace(cfg, solver=replace(cfg.solver, newton_tol=entry["newton_tol"],
                                       coupling_tol=entry["coupling_tol"]))


def _tolerances_at(schedule: list[dict], iteration: int) -> dict:
    """The entry of :func:`_tolerance_schedule`'s list that applies at ``iteration``."""
    return [e for e in schedule if e["from_iteration"] <= iteration][-1]


def _tolerance_schedule(cfg: Config, stored: list | None, n_done: int,
                        solver_tol: float | None) -> list[dict]:
    """Solver tolerances of the gradient evaluations by iteration: ``[{"from_iteration",
    "newton_tol", "coupling_tol"}, ...]``. A new run starts at the tighter of ``cfg.solver``'s
    and :data:`GRADIENT_SOLVER_TOL`. A resume keeps the stored last entry unless ``solver_tol``
    asks for another tolerance, which then applies from iteration ``n_done``."""
    schedule = [dict(e) for e in stored] if stored else [
        {"from_iteration": 0, "newton_tol": min(cfg.solver.newton_tol, GRADIENT_SOLVER_TOL),
         "coupling_tol": min(cfg.solver.coupling_tol, GRADIENT_SOLVER_TOL)}]
    if solver_tol is None:
        return schedule
    tol = float(solver_tol)  # at thin-root designs 1e-6 can give wrong gradients (docs)
    last = schedule[-1]
    if (last["newton_tol"], last["coupling_tol"]) == (tol, tol):
        return schedule
    entry = {"from_iteration": int(n_done), "newton_tol": tol, "coupling_tol": tol}
    if last["from_iteration"] == n_done:  # no iteration ran with the previous entry
        schedule[-1] = entry
    else:
        schedule.append(entry)
    return schedule


# ----------------------------------------------------------------------------------------
# The evaluate(x) of run_mma
# ----------------------------------------------------------------------------------------


def _x_key(x: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(x, dtype=np.float64).tobytes()).hexdigest()


def _append_line(path: Path, record: dict) -> None:
    with open(path, "a") as fh:
        fh.write(json.dumps(record, default=_json_default) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def read_evaluations(path: str | Path) -> list[dict]:
    """Records of ``evaluations.jsonl`` (a torn last line, from an interruption, is skipped)."""
    path = Path(path)
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


class MMAEvaluate:
    """``evaluate(x_mm) -> (f0, df0dx, fval, dfdx)`` of one paper problem, for :func:`run_mma`.

    Parameters
    ----------
    cfg : Config
        Run configuration; ``cfg.case`` is the boundary-condition case.
    problem : str or Problem
    baseline : Baseline
        ``mass0``, ``CT0``, ``CP0`` of the scaling (module docstring).
    evaluate : callable, optional
        ``evaluate(cfg, thickness_m, case=..., functions=...)`` returning an object with
        ``values`` (dict with "CT", "CP", optionally "eta"), ``gradients`` (dict name ->
        (n_el,) per m), ``summary`` (dict, optionally ``max_von_mises_Pa``), ``forward_time``
        and ``adjoint_time`` (s). Default :func:`flapshell.sensitivity.evaluate` (imported on
        the first call).
    log_path : path-like, optional
        ``evaluations.jsonl`` to append one record per evaluation to (failed ones included).
    progress : callable, optional
        Called with one line of text per evaluation.
    warm_start_dir : path-like, optional
        Folder for the warm-start trajectories (below); without one they are kept in memory
        only.

    Warm start: an evaluator that accepts a ``warm_start`` keyword (the default one does) is
    given the trajectory of the last successful evaluation, which is the design of the last
    completed MMA iteration, as the forward run's starting points
    (:func:`flapshell.coupling.simulate_coupled`). Successive iterates are close, so Newton
    starts near its root: between committed iterates of the paper-size runs the forward run
    took 19-69 % fewer factorizations and 15-46 % less time (``benchmarks/bench_warm_start.py``). The values and
    gradients are those of a cold run to the solver tolerances (C_T to about 1e-7, C_P, which
    differentiates the strain energy in time, to about 5e-6 at 1e-8); the verification run of
    the optimum is cold. With ``warm_start_dir``, each trajectory is written there as
    ``<sha1 of the design>.npz`` (the last two kept), and :meth:`restore_warm_start` reloads
    the one of a checkpoint's last iteration, so that a resumed run equals an uninterrupted
    one bit for bit.

    Returns of ``__call__``: ``f0`` float, ``df0dx`` (n,), ``fval`` (m,), ``dfdx`` (m, n),
    the scaled functions of the module docstring at ``x`` (mm), ``n = n_el``.

    A failed solve (:data:`flapshell.sensitivity.SOLVE_FAILURES`: the shell Newton, the
    coupling sub-iterations, or a gradient's step solve), or a non-finite value or gradient,
    becomes
    :class:`~flapshell.optimize.driver.EvaluationFailed` (message logged at WARNING and kept in
    the log file); the driver then steps back.
    """

    def __init__(self, cfg: Config, problem: str | Problem, baseline: Baseline, evaluate=None,
                 log_path: str | Path | None = None,
                 progress: Callable[[str], None] | None = None,
                 warm_start_dir: str | Path | None = None) -> None:
        self.cfg = cfg
        self.problem = get_problem(problem)
        self.baseline = baseline
        self._evaluate = evaluate
        self.log_path = None if log_path is None else Path(log_path)
        self.progress = progress
        self.warm_start_dir = None if warm_start_dir is None else Path(warm_start_dir)
        self.warm_start = None  # flapshell.coupling.WarmStart of the last successful evaluation
        self._warm_key: str | None = None
        self._pending_key: str | None = None
        self._accepts: bool | None = None
        self.dmass_dt = element_mass_gradient(cfg)  # (n,) kg/m
        self.n = self.dmass_dt.size
        self.n_calls = 0

    def _keep_warm_start(self, x: np.ndarray, warm) -> None:
        """Hold ``warm`` for the next evaluation; write it to ``warm_start_dir`` (keeping the
        previous one, which a resume needs if the interruption came before the iteration of
        ``x`` was written)."""
        self.warm_start = warm
        key, prev = _x_key(x), self._warm_key
        self._warm_key = key
        if self.warm_start_dir is None:
            return
        self.warm_start_dir.mkdir(parents=True, exist_ok=True)
        _atomic_savez(self.warm_start_dir / f"{key}.npz", {"u": warm.u, "v_start": warm.v_start})
        for old in self.warm_start_dir.glob("*.npz"):
            if old.stem not in (key, prev):
                old.unlink(missing_ok=True)

    def restore_warm_start(self, x_mm) -> None:
        """Resume: the next evaluation starts from the stored trajectory of the design ``x_mm``
        (a checkpoint's last completed iteration), read from ``warm_start_dir`` when that
        evaluation comes (a finished run reads nothing). Where it is not there, the evaluation
        starts cold, with a warning: its iterates then equal the uninterrupted ones within the
        solver tolerances, not bit for bit."""
        self.warm_start, self._warm_key = None, None
        self._pending_key = _x_key(np.asarray(x_mm, dtype=float))

    def _load_pending_warm_start(self) -> None:
        from flapshell.coupling import WarmStart

        key, self._pending_key = self._pending_key, None
        path = None if self.warm_start_dir is None else self.warm_start_dir / f"{key}.npz"
        if path is None or not path.is_file():
            logger.warning("resume: no warm-start trajectory of the last iteration's design in "
                           "%s; this evaluation starts cold (equal within the solver "
                           "tolerances, not bit for bit)", self.warm_start_dir)
            return
        with np.load(path) as data:
            self.warm_start = WarmStart(data["u"].copy(), data["v_start"].copy())
        self._warm_key = key

    def _accepts_warm_start(self, evaluate) -> bool:
        if self._accepts is None:
            try:
                params = inspect.signature(evaluate).parameters.values()
            except (TypeError, ValueError):
                params = ()
            self._accepts = any(q.name == "warm_start" or q.kind is q.VAR_KEYWORD for q in params)
        return self._accepts

    def thickness_m(self, x_mm: np.ndarray) -> np.ndarray:
        """Element thicknesses (n,) m of the design (n,) mm."""
        return np.asarray(x_mm, dtype=float) * 1e-3

    def mass_kg(self, x_mm: np.ndarray) -> float:
        """Mass (kg, both wings) of the design (n,) mm, closed form."""
        return float(self.dmass_dt @ self.thickness_m(x_mm))

    def _fail(self, x: np.ndarray, message: str) -> EvaluationFailed:
        logger.warning("evaluation %d failed: %s", self.n_calls, message)
        if self.log_path is not None:
            _append_line(self.log_path, {"call": self.n_calls, "x_sha1": _x_key(x), "failed": True,
                                         "message": message})
        if self.progress is not None:
            self.progress(f"  evaluation {self.n_calls} failed: {message}")
        return EvaluationFailed(message)

    def __call__(self, x_mm):
        from flapshell.sensitivity import SOLVE_FAILURES

        x = np.array(x_mm, dtype=float)
        if x.shape != (self.n,):
            raise ValueError(f"design has shape {x.shape}; the mesh has {self.n} elements")
        self.n_calls += 1
        evaluate = default_evaluate() if self._evaluate is None else self._evaluate
        p, b = self.problem, self.baseline
        t = self.thickness_m(x)
        warm = self._accepts_warm_start(evaluate)
        if warm and self._pending_key is not None:
            self._load_pending_warm_start()
        extra = {"warm_start": self.warm_start} if warm else {}
        try:
            ev = evaluate(self.cfg, t, case=self.cfg.case, functions=p.functions, **extra)
        except SOLVE_FAILURES as exc:
            raise self._fail(x, f"{type(exc).__name__}: {exc}") from exc
        ct, cp = float(ev.values["CT"]), float(ev.values["CP"])
        eta = float(ev.values.get("eta", ct / cp if cp else math.nan))
        grads = {}
        for name in p.functions:
            g = np.asarray(ev.gradients[name], dtype=float)
            if g.shape != (self.n,):
                raise ValueError(f"gradient of {name} has shape {g.shape}; expected ({self.n},)")
            grads[name] = g * 1e-3  # per mm
        bad = [k for k, v in (("CT", ct), ("CP", cp)) if not math.isfinite(v)]
        bad += [f"d{k}/dx" for k, g in grads.items() if not np.all(np.isfinite(g))]
        if bad:
            raise self._fail(x, f"non-finite {', '.join(bad)} at this design")
        mass = self.mass_kg(x)
        dmass = self.dmass_dt * 1e-3  # kg/mm
        ev_mass = ev.values.get("mass")
        if ev_mass is not None and not math.isclose(float(ev_mass), mass, rel_tol=1e-9):
            logger.warning("evaluator mass %.12g kg differs from the closed form %.12g kg",
                           float(ev_mass), mass)
        if p.name == "max-thrust":
            f0, df0 = -ct / b.CT, -grads["CT"] / b.CT
            fval = np.array([mass / b.mass_kg - 1.0])
            dfdx = (dmass / b.mass_kg)[None, :]
        else:
            f0, df0 = cp / b.CP, grads["CP"] / b.CP
            fval = np.array([mass / b.mass_kg - 1.0, 1.0 - ct / b.CT])
            dfdx = np.stack([dmass / b.mass_kg, -grads["CT"] / b.CT])
        summary = getattr(ev, "summary", None) or {}
        vm = summary.get("max_von_mises_Pa", math.nan)
        rec = {"call": self.n_calls, "x_sha1": _x_key(x), "failed": False, "CT_ave": ct,
               "CP_ave": cp, "eta": eta, "mass_kg": mass, "max_von_mises_Pa": float(vm),
               "newton_tol": self.cfg.solver.newton_tol,
               "coupling_tol": self.cfg.solver.coupling_tol,
               "forward_time_s": float(getattr(ev, "forward_time", math.nan)),
               "adjoint_time_s": float(getattr(ev, "adjoint_time", math.nan)),
               "warm_start": self.warm_start is not None}
        if self.log_path is not None:
            _append_line(self.log_path, rec)
        if warm and getattr(ev, "warm_start", None) is not None:
            self._keep_warm_start(x, ev.warm_start)
        if self.progress is not None:
            self.progress(f"  evaluation {self.n_calls}: CT_ave = {ct:.6g} ({ct / b.CT - 1:+.2%}), "
                          f"CP_ave = {cp:.6g} ({cp / b.CP - 1:+.2%}), mass = {mass * 1e3:.5g} g")
        return float(f0), df0, fval, dfdx


# ----------------------------------------------------------------------------------------
# One optimization: baseline, MMA, verification, products
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class OptimizationOutcome:
    """What :func:`optimize_case` produced: the summary (as in summary.json), the driver's
    result, the optimal thickness (n_el,) m and the run folder."""

    summary: dict
    result: MMAResult
    thickness_m: np.ndarray
    out_dir: Path


def _csv_bytes(header: list[str], rows: list[list]) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow([repr(float(v)) if isinstance(v, (float, np.floating)) else v for v in r])
    return buf.getvalue().encode()


def thickness_csv_bytes(cfg: Config, thickness_m: np.ndarray) -> bytes:
    """``thickness.csv``: element, x_centroid_m, y_centroid_m, thickness_m (exact round trip;
    readable by :func:`flapshell.runs.read_thickness` and ``flapshell simulate --thickness``)."""
    from flapshell.mesh import wing_mesh

    c = wing_mesh(cfg.wing).element_centroids()
    rows = [[k, float(c[k, 0]), float(c[k, 1]), float(t)] for k, t in enumerate(thickness_m)]
    return _csv_bytes(["element", "x_centroid_m", "y_centroid_m", "thickness_m"], rows)


def _problem_record(cfg: Config, problem: Problem, baseline: Baseline) -> dict:
    return {"problem": problem.name, "case": cfg.case, "config": _jsonable_config(cfg),
            "mass0_kg": baseline.mass_kg, "CT0": baseline.CT, "CP0": baseline.CP}


def _baseline_folder(cfg: Config, out_dir: Path) -> Path:
    """``out_dir/../baseline`` when it holds this config's baseline (the layout of
    :func:`flapshell.optimize.reproduce.reproduce`, one baseline per case), else
    ``out_dir/baseline``."""
    shared = out_dir.parent / "baseline"
    try:
        found = _stored_baseline(cfg, shared) is not None
    except (json.JSONDecodeError, OSError):  # not a results folder: keep out_dir's own
        found = False
    return shared if found else out_dir / "baseline"


def _check_resume(ckpt: Path, resume: bool) -> None:
    has_iterations = (ckpt / "iterations").is_dir() and any((ckpt / "iterations").iterdir())
    if has_iterations and not resume:
        raise ValueError(f"out_dir {ckpt.parent} already holds an optimization "
                         f"({ckpt / 'iterations'}); pass resume=True (--resume) or choose another "
                         "out_dir")


def _convergence_table(ckpt: Path, problem: Problem, baseline: Baseline, mass_of,
                       schedule: list[dict], bounds: tuple[float, float]) -> dict:
    """Per-iteration values in physical units, from the checkpoints and the evaluation log;
    ``gradient_solver_tol``: the Newton tolerance of the iteration's evaluation (``schedule``,
    :func:`_tolerance_schedule`); ``stationarity``: the KKT residual with the best multipliers
    (:func:`~flapshell.optimize.mma.stationarity_residual`) beside MMA's ``kkt``, the value
    the stopping test used (recomputed for checkpoints from before the driver recorded it)."""
    hist = read_history(ckpt)
    evals = {r["x_sha1"]: r for r in read_evaluations(ckpt / "evaluations.jsonl")
             if not r.get("failed")}
    cols: dict[str, list] = {k: [] for k in (
        "iteration", "objective_scaled", "CT_ave", "CP_ave", "eta", "mass_g", "mass_ratio",
        "CT_ratio", "CP_ratio", "max_von_mises_MPa", "max_violation", "kkt", "rel_change",
        "step", "move", "n_failed", "gradient_solver_tol", "stationarity")}
    for k, it in enumerate(hist["iteration"]):
        rec = load_iteration(ckpt, int(it))
        x, f0, fval = rec["x"], float(rec["f0"]), np.atleast_1d(rec["fval"])
        e = evals.get(_x_key(x), {})
        if problem.name == "max-thrust":
            ct = e.get("CT_ave", -f0 * baseline.CT)
            cp = e.get("CP_ave", math.nan)
        else:
            ct = e.get("CT_ave", (1.0 - float(fval[1])) * baseline.CT)
            cp = e.get("CP_ave", f0 * baseline.CP)
        mass = mass_of(x)
        vals = {"iteration": int(it), "objective_scaled": f0, "CT_ave": float(ct),
                "CP_ave": float(cp), "eta": float(e.get("eta", ct / cp if cp else math.nan)),
                "mass_g": mass * 1e3, "mass_ratio": mass / baseline.mass_kg,
                "CT_ratio": float(ct) / baseline.CT, "CP_ratio": float(cp) / baseline.CP,
                "max_von_mises_MPa": float(e.get("max_von_mises_Pa", math.nan)) * 1e-6}
        for key in ("max_violation", "kkt", "rel_change", "step", "move"):
            vals[key] = float(hist[key][k])
        vals["n_failed"] = int(hist["n_failed"][k])
        vals["gradient_solver_tol"] = float(_tolerances_at(schedule, int(it))["newton_tol"])
        if "stationarity" in rec:  # the stopping test's value (scaled problem)
            vals["stationarity"] = float(rec["stationarity"])
        else:  # a checkpoint from before the driver recorded it
            vals["stationarity"] = stationarity_residual(
                x, rec["df0dx"], fval, rec["dfdx"], np.full(x.size, bounds[0]),
                np.full(x.size, bounds[1]), lam0=rec.get("state_lam"))[0]
        for key, v in vals.items():
            cols[key].append(v)
    return cols


def design_features(thickness_m: np.ndarray, cfg: Config) -> dict:
    """Where the material sits: area-weighted mean thickness (mm) of the inner and outer
    quarter of the span (``root_mm``, ``tip_mm``) and of the chord (``leading_edge_mm``,
    ``trailing_edge_mm``); thickness_m (n_el,) m."""
    from flapshell.mesh import wing_mesh

    mesh = wing_mesh(cfg.wing)
    c, a = mesh.element_centroids(), mesh.element_areas()
    t = np.asarray(thickness_m, dtype=float) * 1e3
    s, q = c[:, 1] / cfg.wing.length, c[:, 0] / cfg.wing.chord

    def mean(sel):
        return float(np.sum(a[sel] * t[sel]) / np.sum(a[sel])) if sel.any() else math.nan

    return {"root_mm": mean(s <= 0.25), "tip_mm": mean(s >= 0.75),
            "leading_edge_mm": mean(q <= 0.25), "trailing_edge_mm": mean(q >= 0.75)}


def _rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-300)


def optimize_case(cfg: Config, case: int, problem: str | Problem, out_dir: str | Path,
                  max_iter: int = 50, resume: bool = False, evaluate=None,
                  progress: Callable[[str], None] | None = None, *,
                  forward: Forward | None = None, baseline: Baseline | None = None,
                  settings: RunSettings | None = None,
                  solver_tol: float | None = None,
                  mma_overrides: dict | None = None) -> OptimizationOutcome:
    """Solve the paper's Eq. (28) or (29) for one boundary-condition case with MMA.

    Parameters
    ----------
    cfg : Config
        Run configuration (mesh, time steps, material); its ``case`` is replaced by ``case``.
    case : int
        Boundary-condition case, 1-4 (paper section 5).
    problem : {"max-thrust", "min-power"} or Problem
    out_dir : path-like
        Run folder (layout in the module docstring).
    max_iter : int
        Maximum MMA iterations (evaluations that succeeded), >= 1; may be raised on resume.
    resume : bool
        Continue the optimization in ``out_dir/checkpoint`` (bit-identical iterates).
    evaluate : callable, optional
        Function/gradient evaluator, signature of :func:`flapshell.sensitivity.evaluate`
        (the default, imported before any solve); see :class:`MMAEvaluate`.
    progress : callable, optional
        Called with one line of text per stage and per evaluation.
    forward : callable, optional
        ``forward(cfg, thickness_m, out) -> summary`` writing a results folder; default
        :func:`default_forward` (``run_flexible``). Used for the baseline and the verification.
    baseline : Baseline, optional
        A baseline of the same config and case (e.g. shared by both problems of a case);
        default: :func:`run_baseline` into ``out_dir/baseline``, or the folder beside
        ``out_dir`` (``out_dir/../baseline``, the layout of ``reproduce``) when it holds the
        baseline of this config.
    settings : RunSettings, optional
        Default: :func:`paper_run_settings` for a new run, the run's stored (last) settings on
        a resume; ``max_iter`` replaces its ``max_iter``.
    mma_overrides : dict, optional
        :class:`~flapshell.optimize.mma.MMASettings` fields to replace in ``settings``, e.g.
        ``{"asymin": 1e-3}``. On a resume the changed settings apply from the next iteration
        on, and ``checkpoint/settings.json`` and the summary (``settings_changes``) record
        from which iteration (:func:`flapshell.optimize.driver.run_mma`, ``change_settings``).
    solver_tol : float, optional
        Newton and coupling tolerance of the gradient evaluations (:class:`MMAEvaluate`),
        in (0, 1); default: for a new run the tighter of ``cfg.solver``'s and
        :data:`GRADIENT_SOLVER_TOL` (1e-8), the run's stored ones on a resume. On a resume
        another value applies from the next iteration on, and
        ``checkpoint/problem.json`` and the summary record from which iteration
        (``gradient_solver_tolerances``). The baseline keeps ``cfg.solver``; the verification
        run uses the tolerances of the last iteration's evaluation.

    Returns
    -------
    OptimizationOutcome

    Raises
    ------
    ValueError
        Bad ``case``, ``problem``, ``max_iter``, ``solver_tol`` or ``mma_overrides`` (an
        unknown name or a value outside its range), an existing run without ``resume``, or a
        resume of another problem/config, or with other ``settings`` than the stored ones
        and no ``mma_overrides``; all before any solve.
    ImportError
        ``evaluate`` is None and :mod:`flapshell.sensitivity` has no ``evaluate``.
    OptimizationFailed
        The driver gave up (failed start design, too many consecutive failed evaluations).
    NewtonConvergenceError, CouplingConvergenceError
        The baseline or the verification forward run failed.
    """
    t_start = time.perf_counter()
    case = _check_case(case)
    p = get_problem(problem)
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter = {max_iter!r} must be an integer >= 1")
    if solver_tol is not None:
        solver_tol = _check_solver_tol(solver_tol)
    cfg = replace(cfg, case=case)
    if baseline is not None and (baseline.case != case or baseline.summary.get("config")
                                 != _jsonable_config(cfg)):
        raise ValueError("baseline belongs to another case or config than this optimization")
    out_dir = Path(out_dir)
    ckpt = out_dir / "checkpoint"
    _check_resume(ckpt, resume)
    settings = _run_settings(settings, int(max_iter), ckpt if resume else None, mma_overrides)
    stored_problem = None
    if resume and (ckpt / "problem.json").is_file():
        stored_problem = json.loads((ckpt / "problem.json").read_text())
        mine = {"problem": p.name, "case": case, "config": _jsonable_config(cfg)}
        theirs = {k: stored_problem.get(k) for k in mine}
        if theirs != mine:
            diff = [k for k in mine if theirs[k] != mine[k]]
            raise ValueError(f"resume: {', '.join(diff)} differ(s) from the run stored in {ckpt}")
    n_done = len(_iteration_files(ckpt)) if resume else 0
    stored_schedule = (stored_problem or {}).get("gradient_solver_tolerances")
    schedule = _tolerance_schedule(cfg, stored_schedule, n_done, solver_tol)
    tols = schedule[-1]
    from flapshell.mesh import clamped_nodes, wing_mesh

    mesh = wing_mesh(cfg.wing)
    n_clamped = clamped_nodes(mesh, case).size
    if n_clamped < 2:
        need = {2: "wing.n_chord >= 4", 4: "wing.n_span >= 4"}.get(case, "a finer mesh")
        raise ValueError(f"case {case} clamps only {n_clamped} node on the wing.n_span x "
                         f"wing.n_chord = {cfg.wing.n_span} x {cfg.wing.n_chord} mesh (a point "
                         f"support, not the paper's clamped edge); needs {need}")
    xmin, xmax = p.bounds_mm(case)
    x0_mm = cfg.material.thickness * 1e3
    if not xmin <= x0_mm <= xmax:
        raise ValueError(f"material.thickness = {cfg.material.thickness!r} m lies outside the "
                         f"bounds [{xmin}, {xmax}] mm of {p.name}, case {case}")
    evaluate = default_evaluate() if evaluate is None else evaluate
    out_dir.mkdir(parents=True, exist_ok=True)
    old_summary = out_dir / "summary.json"
    old_timing = (json.loads(old_summary.read_text()).get("timing")
                  if resume and old_summary.is_file() else None)
    old_summary.unlink(missing_ok=True)  # products of an older run are stale

    def say(line: str) -> None:
        logger.info(line)
        if progress is not None:
            progress(line)

    # Baseline: mass0, CT0, CP0.
    t0 = time.perf_counter()
    if baseline is None:
        baseline = run_baseline(cfg, _baseline_folder(cfg, out_dir), forward=forward,
                                progress=progress)
    t_baseline = time.perf_counter() - t0
    rec = _problem_record(cfg, p, baseline)
    if stored_problem is not None and {k: v for k, v in stored_problem.items()
                                       if k != "gradient_solver_tolerances"} != json.loads(
                                           json.dumps(rec)):
        raise ValueError(f"resume: the baseline (mass0, CT0, CP0) differs from the one stored in "
                         f"{ckpt / 'problem.json'}")
    before = stored_schedule[-1] if stored_schedule else schedule[0]  # the config's
    if n_done and before != tols:
        say(f"resume: gradient evaluations from iteration {n_done} on use newton_tol = "
            f"{tols['newton_tol']:g}, coupling_tol = {tols['coupling_tol']:g} (before: "
            f"{before['newton_tol']:g}, {before['coupling_tol']:g})")
    rec["gradient_solver_tolerances"] = schedule
    ckpt.mkdir(parents=True, exist_ok=True)
    _atomic_write(ckpt / "problem.json", json.dumps(rec, indent=1).encode())
    say(f"case {case}, {p.name} (Eq. {p.equation}): mass0 = {baseline.mass_kg * 1e3:.5g} g, "
        f"CT0 = {baseline.CT:.6g}, CP0 = {baseline.CP:.6g}; bounds [{xmin}, {xmax}] mm, "
        f"{mesh.n_elements} design variables")

    # MMA.
    t0 = time.perf_counter()
    fun = MMAEvaluate(_with_tolerances(cfg, tols), p, baseline, evaluate=evaluate,
                      log_path=ckpt / "evaluations.jsonl", progress=progress,
                      warm_start_dir=ckpt / "warm_start")
    if n_done:
        fun.restore_warm_start(load_iteration(ckpt, n_done - 1)["x"])
    result = run_mma(fun, np.full(mesh.n_elements, x0_mm), xmin, xmax, settings, ckpt,
                     resume=resume, change_settings=bool(mma_overrides))
    settings = stored_settings(ckpt, settings.max_iter)  # a finished run keeps its own
    changes = settings_changes(ckpt)
    t_opt = time.perf_counter() - t0
    say(f"case {case}, {p.name}: {result.iterations} iterations, "
        f"{'converged' if result.converged else 'not converged'} ({result.reason}), "
        f"kkt = {result.kkt:.3e}")

    # Products that do not need the verification run.
    t_opt_m = result.x * 1e-3
    _atomic_write(out_dir / "thickness.csv", thickness_csv_bytes(cfg, t_opt_m))
    shutil.copyfile(ckpt / "history.csv", out_dir / ".history.csv.tmp")
    os.replace(out_dir / ".history.csv.tmp", out_dir / "history.csv")
    conv = _convergence_table(ckpt, p, baseline, fun.mass_kg, schedule, (xmin, xmax))
    names = list(conv)
    _atomic_write(out_dir / "convergence.csv",
                  _csv_bytes(names, [list(r) for r in zip(*(conv[k] for k in names))]))

    # Independent verification: a forward run of the thickness file as written.
    from flapshell.runs import read_thickness

    t0 = time.perf_counter()
    t_file = read_thickness(out_dir / "thickness.csv", mesh.n_elements)
    if not np.array_equal(t_file, t_opt_m):
        raise RuntimeError("thickness.csv does not read back the optimal design exactly")
    # At the solver tolerances of the optimizer's last evaluation, so that it reproduces its
    # values to VERIFY_TOL.
    ver_cfg = _with_tolerances(cfg, _tolerances_at(schedule, result.iterations - 1))
    ver_config = _jsonable_config(ver_cfg)
    marker = ckpt / "verification.json"  # reuse on a resume of a finished run
    stored = json.loads(marker.read_text()) if marker.is_file() else {}
    reused = (stored.get("x_sha1") == _x_key(result.x) and stored.get("config") == ver_config
              and (out_dir / "optimum" / "summary.json").is_file())
    if reused:
        ver = stored["summary"]
        say(f"case {case}, {p.name}: verification run of this design reused from "
            f"{out_dir / 'optimum'}")
    else:
        say(f"case {case}, {p.name}: verification forward run of thickness.csv -> "
            f"{out_dir / 'optimum'}")
        fwd = default_forward if forward is None else forward
        ver = json.loads(json.dumps(fwd(ver_cfg, t_file, out_dir / "optimum"),
                                    default=_json_default))
        _atomic_write(marker, json.dumps({"x_sha1": _x_key(result.x), "config": ver_config,
                                          "summary": ver}, default=_json_default).encode())
    t_ver = time.perf_counter() - t0

    summary = _summary(cfg, p, baseline, result, ckpt, fun, t_file, ver, settings, mesh,
                       conv["stationarity"][-1])
    summary["gradient_solver_tolerances"] = schedule
    summary["settings_changes"] = changes
    from . import figures

    figures.plot_convergence(conv, p.name, baseline.CT, baseline.CP, out_dir / ".convergence.png",
                             title=f"Case {case}, {p.name} (Eq. {p.equation})",
                             changes=[(c["from_iteration"] + 0.5, describe_change(c))
                                      for c in changes])
    os.replace(out_dir / ".convergence.png", out_dir / "convergence.png")
    figures.plot_thickness_maps(mesh, {p.name: t_file}, out_dir / ".thickness_map.png",
                                bounds_mm=(xmin, xmax), clamped=clamped_nodes(mesh, case),
                                title=f"Case {case}: {p.name} thickness (mm)")
    os.replace(out_dir / ".thickness_map.png", out_dir / "thickness_map.png")
    if old_timing is not None and reused and fun.n_calls == 0:
        # A resume of a finished run that evaluated and verified nothing: the times stay
        # those of the call that did the work, so that the summary does not change.
        summary["timing"] = old_timing
    else:
        summary["timing"] = {
            "wall_time_s": time.perf_counter() - t_start, "baseline_s": t_baseline,
            "optimization_s": t_opt, "verification_s": t_ver,
            "evaluations_s_all_sessions": float(sum(
                r.get("forward_time_s", 0.0) + r.get("adjoint_time_s", 0.0)
                for r in read_evaluations(ckpt / "evaluations.jsonl") if not r.get("failed"))),
            "note": "wall_time_s is this call's (a resumed run counts from the restart)"}

    _atomic_write(out_dir / "summary.json",
                  (json.dumps(summary, indent=2, default=_json_default) + "\n").encode())
    say(f"case {case}, {p.name}: results written to {out_dir}")
    return OptimizationOutcome(summary=summary, result=result, thickness_m=t_file, out_dir=out_dir)


def _summary(cfg, p: Problem, baseline: Baseline, result: MMAResult, ckpt: Path,
             fun: MMAEvaluate, t_m: np.ndarray, ver: dict, settings: RunSettings, mesh,
             stationarity: float) -> dict:
    last = load_iteration(ckpt, result.iterations - 1)
    prev = load_iteration(ckpt, result.iterations - 2) if result.iterations >= 2 else None
    lam = np.atleast_1d(prev["state_lam"]) if prev is not None else np.full(len(p.constraints),
                                                                            math.nan)
    evals = read_evaluations(ckpt / "evaluations.jsonl")
    last_eval = next((r for r in reversed(evals)
                      if not r.get("failed") and r["x_sha1"] == _x_key(result.x)), None)
    fval = np.atleast_1d(result.fval)
    mass = fun.mass_kg(result.x)
    if p.name == "max-thrust":
        ct_opt = -result.f0 * baseline.CT
        cp_opt = last_eval["CP_ave"] if last_eval else math.nan
    else:
        ct_opt = (1.0 - float(fval[1])) * baseline.CT
        cp_opt = result.f0 * baseline.CP
    eta_opt = last_eval["eta"] if last_eval else ct_opt / cp_opt
    optimizer = {"mass_kg": mass, "CT_ave": float(ct_opt), "CP_ave": float(cp_opt),
                 "eta": float(eta_opt),
                 "max_von_mises_Pa": last_eval["max_von_mises_Pa"] if last_eval else math.nan}
    constraints = []
    for i, name in enumerate(p.constraints):
        g = float(fval[i])
        if name == "mass":
            c = {"name": "mass", "expression": "mass / mass0 - 1 <= 0", "value_g": mass * 1e3,
                 "limit_g": baseline.mass_kg * 1e3}
        else:
            c = {"name": "thrust", "expression": "1 - CT_ave / CT0 <= 0", "value": float(ct_opt),
                 "limit": baseline.CT}
        lam_i = float(lam[i]) if i < lam.size else math.nan
        at_limit, active = constraint_activity(g, lam_i, settings.mma.kkt_tol)
        c.update({"scaled_value": g, "multiplier": lam_i, "at_limit": at_limit, "active": active,
                  "satisfied": g <= settings.mma.feas_tol})
        constraints.append(c)
    verified = {k: float(ver[k]) for k in ("CT_ave", "CP_ave", "eta", "mass_kg", "max_von_mises_Pa")}
    vm_last = float(ver.get("max_von_mises_last_cycle_Pa", math.nan))  # absent in older runs
    rel = {k: _rel(verified[k], optimizer[k]) for k in ("CT_ave", "CP_ave", "eta", "mass_kg")}
    xmin, xmax = p.bounds_mm(cfg.case)
    t_mm = t_m * 1e3
    tol_b = 1e-3 * (xmax - xmin)
    base = {"mass_kg": baseline.mass_kg, "CT_ave": baseline.CT, "CP_ave": baseline.CP,
            "eta": baseline.eta, "max_von_mises_Pa": baseline.max_von_mises_Pa}
    opt = {**{k: verified[k] for k in ("CT_ave", "CP_ave", "eta", "max_von_mises_Pa")},
           "mass_kg": mass, "thickness_min_mm": float(t_mm.min()),
           "thickness_max_mm": float(t_mm.max()),
           "fraction_at_lower_bound": float(np.mean(t_mm <= xmin + tol_b)),
           "fraction_at_upper_bound": float(np.mean(t_mm >= xmax - tol_b)),
           "distribution": design_features(t_m, cfg), "x_sha1": _x_key(result.x)}
    return {
        "problem": p.name, "equation": p.equation, "description": p.description,
        "case": cfg.case, "n_design_variables": mesh.n_elements, "bounds_mm": [xmin, xmax],
        "units": "mass in kg (both wings); CT_ave, CP_ave, eta last-cycle averages (paper Eq. 27, "
                 "from the verification run); stress in Pa",
        "scaling": "x = thickness in mm; f0 = -CT/CT0 (max-thrust) or CP/CP0 (min-power); "
                   "g_mass = mass/mass0 - 1; g_thrust = 1 - CT/CT0",
        "baseline": base,
        "optimum": opt,
        "relative_change": {k: opt[k] / base[k] - 1.0 for k in ("mass_kg", "CT_ave", "CP_ave", "eta")},
        "constraints": constraints,
        "active_constraints": [c["name"] for c in constraints if c["active"]],
        "active_tolerance": ACTIVE_TOL,
        "active_rule": "active = |scaled value| <= active_tolerance and multiplier > kkt_tol; "
                       "at_limit = the value test alone",
        "feasible": bool(float(last["max_violation"]) <= settings.mma.feas_tol),
        "kkt_residual": result.kkt, "kkt_tol": settings.mma.kkt_tol,
        "stationarity_residual": stationarity,
        "stationarity_note": "KKT residual at the last iterate with the multipliers that make it "
                             "smallest (flapshell.optimize.mma.stationarity_residual); "
                             "kkt_residual uses MMA's multipliers, which lag the iterate",
        "iterations": result.iterations, "converged": result.converged,
        "stop_reason": result.reason,
        "n_failed_evaluations": int(read_history(ckpt)["n_failed"].sum()),
        # The history counts the failures of completed iterations; the log also holds those of
        # an attempt the driver gave up on (max_failures in a row) before a resume.
        "n_failed_evaluations_logged": sum(bool(r.get("failed")) for r in evals),
        "stress": {"max_von_mises_Pa": verified["max_von_mises_Pa"],
                   "last_cycle_max_von_mises_Pa": vm_last,
                   "baseline_max_von_mises_Pa": baseline.max_von_mises_Pa,
                   "baseline_last_cycle_max_von_mises_Pa": float(
                       baseline.summary.get("max_von_mises_last_cycle_Pa", math.nan)),
                   "limit_Pa": STRESS_LIMIT_PA,
                   "below_limit": bool(verified["max_von_mises_Pa"] < STRESS_LIMIT_PA),
                   "last_cycle_below_limit": (bool(vm_last < STRESS_LIMIT_PA)
                                              if math.isfinite(vm_last) else None),
                   "note": "matrix cracking of carbon-fibre plain weave (paper section 6); "
                           "not a constraint of Eqs. (28)/(29), monitored only. "
                           "max_von_mises_Pa: over the whole run, whose first cycle is the "
                           "start-up from rest; last_cycle: the periodic response"},
        "verification": {"values": verified, "optimizer_last_evaluation": optimizer,
                         "relative_difference": rel, "tolerance": VERIFY_TOL,
                         "agrees": bool(all(v <= VERIFY_TOL for v in rel.values())),
                         "thickness_file": "thickness.csv", "folder": "optimum"},
        "settings": settings.to_dict(),
        "config": _jsonable_config(cfg),
    }
