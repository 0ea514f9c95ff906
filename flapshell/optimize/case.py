"""One of the paper's optimizations for one case: baseline, MMA, verification, products.

:func:`optimize_case` validates everything before any solve (:func:`plan_case`), runs or
reuses the baseline, runs the MMA driver on :class:`~flapshell.optimize.evaluator.MMAEvaluate`,
verifies the saved optimum by an independent forward run and writes the products.

Run folder
----------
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
``thickness_map.png``, ``thickness_history.mp4`` (the map over the iterations; ``.gif``
without imageio-ffmpeg), ``summary.json``
    The products, each written to a temporary file and moved into place; ``summary.json`` is
    removed when a run starts and written last, so its presence means a finished run whose
    other products belong to it.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from flapshell.config import Config, complete_record
from flapshell.io import (
    DamagedFileError,
    atomic_write_bytes,
    csv_bytes,
    json_bytes,
    json_roundtrip,
    read_json,
    read_thickness,
    replace_file,
)
from flapshell.mesh import WingMesh, clamped_nodes, wing_mesh
from flapshell.optimize import figures
from flapshell.optimize.baseline import (
    Baseline,
    Forward,
    baseline_folder,
    config_record,
    default_forward,
    run_baseline,
    stored_summary,
)
from flapshell.optimize.checkpoint import design_key, iteration_files, last_intact_iteration, load_iteration
from flapshell.optimize.driver import MMAResult, run_mma
from flapshell.optimize.evaluator import (
    MMAEvaluate,
    check_solver_tol,
    default_evaluate,
    read_evaluations,
    tolerance_schedule,
    tolerances_at,
    with_tolerances,
)
from flapshell.optimize.mma import MMASettings
from flapshell.optimize.problems import Problem, check_case, get_problem, paper_run_settings
from flapshell.optimize.report import convergence_table, run_summary, thickness_csv_bytes
from flapshell.optimize.settings import (
    RECORD_REMEDY,
    RunSettings,
    describe_change,
    settings_changes,
    stored_settings,
)

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class OptimizationOutcome:
    """What :func:`optimize_case` produced: the summary (as in summary.json), the driver's
    result, the optimal thickness (n_el,) m and the run folder.
    """

    summary: dict
    result: MMAResult
    thickness_m: np.ndarray
    out_dir: Path


@dataclass(frozen=True)
class CasePlan:
    """A validated optimization run, before any solve: the configuration (with its case), the
    problem, the folders, the mesh, the bounds (mm), the driver settings, the gradient-solver
    tolerance schedule, the stored problem record of a resume, the number of completed
    iterations (up to the last intact iteration file) and the design of the last of them, and
    the timings of a finished run's summary (kept when a resume does no work).
    """

    cfg: Config
    problem: Problem
    out_dir: Path
    ckpt: Path
    mesh: WingMesh
    bounds: tuple[float, float]
    settings: RunSettings
    schedule: list
    stored_problem: dict | None
    n_done: int
    last_x: np.ndarray | None
    resume: bool
    change_settings: bool
    old_timing: dict | None


def checkpoint_started(ckpt: Path) -> bool:
    """Whether the checkpoint ``ckpt`` holds an optimization: its iterations folder is not
    empty (finished iterations, or the temporary file of one being written).
    """
    return (ckpt / "iterations").is_dir() and any((ckpt / "iterations").iterdir())


def check_resume(ckpt: Path, resume: bool) -> None:
    """ValueError unless the checkpoint ``ckpt`` is empty or ``resume`` is asked for. A resume
    reads the run's records (``problem.json``, ``settings.json``), so that a damaged one is a
    :class:`~flapshell.io.DamagedFileError` before any work (of every run of ``reproduce``).
    """
    if checkpoint_started(ckpt) and not resume:
        raise ValueError(f"out_dir {ckpt.parent} already holds an optimization "
                         f"({ckpt / 'iterations'}); pass resume=True (--resume) or choose another "
                         "out_dir")
    if resume:
        stored_problem_record(ckpt)
        stored_settings(ckpt, 1)


def stored_problem_record(ckpt: Path) -> dict | None:
    """``problem.json`` of the run in ``ckpt``; None for a run not started. It is written before
    the first iteration, so iterations without it are damage (a DamagedFileError).
    """
    if not (ckpt / "problem.json").is_file() and not iteration_files(ckpt):
        return None
    rec = read_json(ckpt / "problem.json", ("problem", "case", "config", "mass0_kg", "CT0", "CP0"), RECORD_REMEDY)
    if "stress_window" not in rec:  # a record from before the choice: the last cycle
        rec["stress_window"] = "last-cycle" if rec.get("stress_limit_Pa") is not None else None
    rec["config"] = complete_record(rec["config"])
    return rec


def check_stored_problem(ckpt: Path, cfg: Config, p: Problem, case: int) -> dict | None:
    """The problem record of the run stored in ``ckpt`` (None for a run not started), checked
    against this run's problem, case and configuration: ValueError naming what differs.
    """
    stored = stored_problem_record(ckpt)
    if stored is not None:
        window = p.stress_window if p.stress_limit_Pa is not None else None
        mine = {"problem": p.name, "stress_limit_Pa": p.stress_limit_Pa, "stress_window": window, "case": case,
                "config": config_record(replace(cfg, case=case))}
        theirs = {k: stored.get(k) for k in mine}
        if theirs != mine:
            diff = [k for k in mine if theirs[k] != mine[k]]
            raise ValueError(f"resume: {', '.join(diff)} differ(s) from the run stored in {ckpt}")
    return stored


def _run_settings(settings: RunSettings | None, max_iter: int, ckpt: Path | None,
                  mma_overrides: dict | None) -> RunSettings:
    """The driver settings: ``settings``, else the run's stored ones (a resume from ``ckpt``),
    else :func:`~flapshell.optimize.problems.paper_run_settings`; then ``max_iter`` and
    ``mma_overrides``.
    """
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


def problem_record(cfg: Config, problem: Problem, baseline: Baseline) -> dict:
    """The ``checkpoint/problem.json`` of a run (without its tolerance schedule)."""
    return {"problem": problem.name, "stress_limit_Pa": problem.stress_limit_Pa,
            "stress_window": problem.stress_window if problem.stress_limit_Pa is not None else None,
            "case": cfg.case,
            "config": config_record(cfg),
            "mass0_kg": baseline.mass_kg, "CT0": baseline.CT, "CP0": baseline.CP}


def plan_case(cfg: Config, case: int, problem: str | Problem, out_dir: str | Path, max_iter, resume: bool,
              baseline: Baseline | None, settings: RunSettings | None, solver_tol: float | None,
              mma_overrides: dict | None) -> CasePlan:
    """Validate the arguments of :func:`optimize_case` against each other and the stored run
    (ValueError naming what is wrong, before any solve) and read what a resume continues.
    """
    case = check_case(case)
    p = get_problem(problem)
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter = {max_iter!r} must be an integer >= 1")
    if solver_tol is not None:
        solver_tol = check_solver_tol(solver_tol)
    cfg = replace(cfg, case=case)
    if baseline is not None and (baseline.case != case or baseline.summary.get("config")
                                 != config_record(cfg)):
        raise ValueError("baseline belongs to another case or config than this optimization")
    out_dir = Path(out_dir)
    ckpt = out_dir / "checkpoint"
    check_resume(ckpt, resume)
    settings = _run_settings(settings, int(max_iter), ckpt if resume else None, mma_overrides)
    stored_problem = check_stored_problem(ckpt, cfg, p, case) if resume else None
    last = last_intact_iteration(ckpt)[0] if resume else None  # the driver names damaged files
    n_done = int(last["iteration"]) + 1 if last is not None else 0
    stored_schedule = (stored_problem or {}).get("gradient_solver_tolerances")
    schedule = tolerance_schedule(cfg, stored_schedule, n_done, solver_tol)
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
    old_summary = out_dir / "summary.json"
    try:
        old_timing = read_json(old_summary).get("timing") if resume and old_summary.is_file() else None
    except DamagedFileError:  # a product, written again at the end
        old_timing = None
    return CasePlan(cfg, p, out_dir, ckpt, mesh, (xmin, xmax), settings, schedule, stored_problem, n_done,
                    None if last is None else last["x"], resume, bool(mma_overrides), old_timing)


def _reporter(progress: Callable[[str], None] | None) -> Callable[[str], None]:
    def say(line: str) -> None:
        logger.info(line)
        if progress is not None:
            progress(line)
    return say


def _record_problem(plan: CasePlan, baseline: Baseline, say) -> None:
    """Check a resume's baseline against the stored one and write ``checkpoint/problem.json``."""
    rec = problem_record(plan.cfg, plan.problem, baseline)
    stored = plan.stored_problem
    if stored is not None:
        mine = json_roundtrip(rec)
        diff = sorted(k for k in (set(mine) | set(stored)) - {"gradient_solver_tolerances"}
                      if stored.get(k) != mine.get(k))
        if diff:
            raise ValueError(f"resume: {', '.join(diff)} of the baseline differ(s) from the one stored in "
                             f"{plan.ckpt / 'problem.json'}")
    stored_schedule = (stored or {}).get("gradient_solver_tolerances")
    before = stored_schedule[-1] if stored_schedule else plan.schedule[0]  # the config's
    tols = plan.schedule[-1]
    if plan.n_done and before != tols:
        say(f"resume: gradient evaluations from iteration {plan.n_done} on use newton_tol = "
            f"{tols['newton_tol']:g}, coupling_tol = {tols['coupling_tol']:g} (before: "
            f"{before['newton_tol']:g}, {before['coupling_tol']:g})")
    rec["gradient_solver_tolerances"] = plan.schedule
    plan.ckpt.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(plan.ckpt / "problem.json", json.dumps(rec, indent=1).encode())


def _optimize(plan: CasePlan, baseline: Baseline, evaluate, progress) -> tuple[MMAResult, MMAEvaluate]:
    """The MMA run on the scaled problem, from the uniform design or the checkpoint."""
    fun = MMAEvaluate(with_tolerances(plan.cfg, plan.schedule[-1]), plan.problem, baseline,
                      evaluate=evaluate, log_path=plan.ckpt / "evaluations.jsonl", progress=progress,
                      warm_start_dir=plan.ckpt / "warm_start")
    if plan.last_x is not None:
        fun.restore_warm_start(plan.last_x)
    x0 = np.full(plan.mesh.n_elements, plan.cfg.material.thickness * 1e3)
    result = run_mma(fun, x0, *plan.bounds, plan.settings, plan.ckpt, resume=plan.resume,
                     change_settings=plan.change_settings)
    return result, fun


def _verify(plan: CasePlan, result: MMAResult, thickness: np.ndarray, forward: Forward | None,
            say) -> tuple[dict, bool]:
    """The independent forward run of the thickness file as written, at the solver tolerances
    of the optimizer's last evaluation (so that it reproduces its values to
    :data:`~flapshell.optimize.report.VERIFY_TOL`), or its record when this design and config
    were verified before; its summary and whether it was reused.
    """
    ver_cfg = with_tolerances(plan.cfg, tolerances_at(plan.schedule, result.iterations - 1))
    ver_config = config_record(ver_cfg)
    marker = plan.ckpt / "verification.json"  # reuse on a resume of a finished run
    out = plan.out_dir / "optimum"
    key = design_key(result.x)
    try:
        stored = read_json(marker, ("x_sha1", "config", "summary")) if marker.is_file() else {}
        reused = (stored.get("x_sha1") == key and complete_record(stored.get("config")) == ver_config
                  and stored_summary(out) is not None)
    except DamagedFileError as exc:  # a record of a run that can be made again
        logger.warning("%s %s; the verification run is made again", exc.path, exc.problem)
        reused = False
    case, name = plan.cfg.case, plan.problem.label
    if reused:
        say(f"case {case}, {name}: verification run of this design reused from {out}")
        return stored["summary"], True
    say(f"case {case}, {name}: verification forward run of thickness.csv -> {out}")
    ver = json_roundtrip((default_forward if forward is None else forward)(ver_cfg, thickness, out))
    atomic_write_bytes(marker, json_bytes({"x_sha1": key, "config": ver_config, "summary": ver}, indent=None))
    return ver, False


def _write_figures(plan: CasePlan, conv: dict, baseline: Baseline, thickness: np.ndarray,
                   changes: list[dict]) -> None:
    p, case, out_dir = plan.problem, plan.cfg.case, plan.out_dir
    figures.plot_convergence(conv, p.name, baseline.CT, baseline.CP, out_dir / ".convergence.png",
                             title=f"Case {case}, {p.label} ({p.source})",
                             changes=[(c["from_iteration"] + 0.5, describe_change(c))
                                      for c in changes])
    replace_file(out_dir / ".convergence.png", out_dir / "convergence.png")
    figures.plot_thickness_maps(plan.mesh, {p.name: thickness}, out_dir / ".thickness_map.png",
                                bounds_mm=plan.bounds, clamped=clamped_nodes(plan.mesh, case),
                                title=f"Case {case}: {p.label} thickness (mm)")
    replace_file(out_dir / ".thickness_map.png", out_dir / "thickness_map.png")


def _write_thickness_history(plan: CasePlan, result: MMAResult) -> None:
    """``thickness_history.mp4`` (``.gif`` without imageio-ffmpeg): the thickness map at every
    iteration in the checkpoint (iteration 0 the uniform start, the last the optimum; a
    damaged or pruned iteration file is left out), written to a temporary name and moved
    into place.
    """
    designs = []
    for k, _ in iteration_files(plan.ckpt):
        if k >= result.iterations:
            continue
        try:
            designs.append((k, np.asarray(load_iteration(plan.ckpt, k)["x"], float) * 1e-3))
        except DamagedFileError as exc:
            logger.warning("%s %s; left out of thickness_history", exc.path, exc.problem)
    if not designs:
        return
    out_dir, case, p = plan.out_dir, plan.cfg.case, plan.problem
    tmp = out_dir / ".thickness_history.mp4"
    try:
        info = figures.animate_thickness_history(plan.mesh, designs, tmp, bounds_mm=plan.bounds,
                                                 clamped=clamped_nodes(plan.mesh, case),
                                                 title=f"Case {case}, {p.label}: thickness over the iterations")
    except BaseException:
        for suffix in (".mp4", ".gif"):
            tmp.with_suffix(suffix).unlink(missing_ok=True)
        raise
    final = out_dir / info.file.lstrip(".")
    replace_file(out_dir / info.file, final)
    final.with_suffix(".gif" if info.format == "mp4" else ".mp4").unlink(missing_ok=True)  # an older run's
    logger.info("%s: %d frames of %d x %d in %.2f s%s", final, info.frames, *info.size, info.write_time_s,
                f" ({info.note})" if info.note else "")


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
        (default :func:`~flapshell.optimize.evaluator.default_evaluate`); see
        :class:`~flapshell.optimize.evaluator.MMAEvaluate`.
    progress : callable, optional
        Called with one line of text per stage and per evaluation.
    forward : callable, optional
        ``forward(cfg, thickness_m, out) -> summary`` writing a results folder; default
        :func:`~flapshell.optimize.baseline.default_forward` (``run_flexible``). Used for the
        baseline and the verification.
    baseline : Baseline, optional
        A baseline of the same config and case (e.g. shared by both problems of a case);
        default: :func:`~flapshell.optimize.baseline.run_baseline` into ``out_dir/baseline``, or the folder beside
        ``out_dir`` (``out_dir/../baseline``, the layout of ``reproduce``) when it holds the
        baseline of this config.
    settings : RunSettings, optional
        Default: :func:`~flapshell.optimize.problems.paper_run_settings` for a new run, the
        run's stored (last) settings on a resume; ``max_iter`` replaces its ``max_iter``.
    mma_overrides : dict, optional
        :class:`~flapshell.optimize.mma.MMASettings` fields to replace in ``settings``, e.g.
        ``{"asymin": 1e-3}``. On a resume the changed settings apply from the next iteration
        on, and ``checkpoint/settings.json`` and the summary (``settings_changes``) record
        from which iteration (:func:`flapshell.optimize.driver.run_mma`, ``change_settings``).
    solver_tol : float, optional
        Newton and coupling tolerance of the gradient evaluations, in (0, 1); default: for a
        new run the tighter of ``cfg.solver``'s and
        :data:`~flapshell.optimize.evaluator.GRADIENT_SOLVER_TOL` (1e-8), the run's stored ones on a resume. On a resume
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
    OptimizationFailed
        The driver gave up (failed start design, too many consecutive failed evaluations).
    NewtonConvergenceError, CouplingConvergenceError
        The baseline or the verification forward run failed.
    """
    t_start = time.perf_counter()
    plan = plan_case(cfg, case, problem, out_dir, max_iter, resume, baseline, settings, solver_tol,
                     mma_overrides)
    cfg, p, out_dir, ckpt = plan.cfg, plan.problem, plan.out_dir, plan.ckpt
    evaluate = default_evaluate() if evaluate is None else evaluate
    say = _reporter(progress)
    out_dir.mkdir(parents=True, exist_ok=True)

    # Baseline: mass0, CT0, CP0.
    t0 = time.perf_counter()
    if baseline is None:
        baseline = run_baseline(cfg, baseline_folder(cfg, out_dir), forward=forward, progress=progress)
    t_baseline = time.perf_counter() - t0
    _record_problem(plan, baseline, say)  # a resume refused here has changed nothing of the run
    (out_dir / "summary.json").unlink(missing_ok=True)  # products of an older run are stale
    xmin, xmax = plan.bounds
    say(f"case {cfg.case}, {p.label} ({p.source}): mass0 = {baseline.mass_kg * 1e3:.5g} g, "
        f"CT0 = {baseline.CT:.6g}, CP0 = {baseline.CP:.6g}; bounds [{xmin}, {xmax}] mm, "
        f"{plan.mesh.n_elements} design variables")

    # MMA.
    t0 = time.perf_counter()
    result, fun = _optimize(plan, baseline, evaluate, progress)
    settings = stored_settings(ckpt, plan.settings.max_iter)  # a finished run keeps its own
    changes = settings_changes(ckpt)
    t_opt = time.perf_counter() - t0
    say(f"case {cfg.case}, {p.label}: {result.iterations} iterations, "
        f"{'converged' if result.converged else 'not converged'} ({result.reason}), "
        f"kkt = {result.kkt:.3e}")

    # Products that do not need the verification run.
    atomic_write_bytes(out_dir / "thickness.csv", thickness_csv_bytes(plan.mesh, result.x * 1e-3))
    atomic_write_bytes(out_dir / "history.csv", (ckpt / "history.csv").read_bytes())
    conv = convergence_table(ckpt, p, baseline, plan.schedule)
    names = list(conv)
    atomic_write_bytes(out_dir / "convergence.csv",
                       csv_bytes(names, [list(r) for r in zip(*(conv[k] for k in names), strict=True)]))

    # Independent verification: a forward run of the thickness file as written.
    t0 = time.perf_counter()
    thickness = read_thickness(out_dir / "thickness.csv", plan.mesh.n_elements)
    if not np.array_equal(thickness, result.x * 1e-3):
        raise RuntimeError("thickness.csv does not read back the optimal design exactly")
    ver, reused = _verify(plan, result, thickness, forward, say)
    t_ver = time.perf_counter() - t0

    summary = run_summary(cfg, p, baseline, result, ckpt, fun.mass_kg(result.x), thickness, ver, settings,
                          plan.mesh, conv["stationarity"][-1])
    summary["gradient_solver_tolerances"] = plan.schedule
    summary["settings_changes"] = changes
    _write_figures(plan, conv, baseline, thickness, changes)
    _write_thickness_history(plan, result)
    if plan.old_timing is not None and reused and fun.n_calls == 0:
        # A resume of a finished run that evaluated and verified nothing: the times stay
        # those of the call that did the work, so that the summary does not change.
        summary["timing"] = plan.old_timing
    else:
        summary["timing"] = {
            "wall_time_s": time.perf_counter() - t_start, "baseline_s": t_baseline,
            "optimization_s": t_opt, "verification_s": t_ver,
            "evaluations_s_all_sessions": float(sum(
                r.get("forward_time_s", 0.0) + r.get("adjoint_time_s", 0.0)
                for r in read_evaluations(ckpt / "evaluations.jsonl") if not r.get("failed"))),
            "note": "wall_time_s is this call's (a resumed run counts from the restart)"}
    atomic_write_bytes(out_dir / "summary.json", json_bytes(summary))
    say(f"case {cfg.case}, {p.label}: results written to {out_dir}")
    return OptimizationOutcome(summary=summary, result=result, thickness_m=thickness, out_dir=out_dir)
