"""The paper's eight optimizations (4 cases x Eqs. 28/29), the comparison figures and tables.md.

:func:`reproduce` runs :func:`~flapshell.optimize.case.optimize_case` for every case and
problem (the two problems of a case share one baseline run), draws per case the thickness
maps of both optima (Figs. 9, 12, 13, 15), the phase plots (Fig. 10) and the wingtip
histories (Figs. 11, 14) of baseline, thrust-optimal and power-optimal designs, and writes
``tables.md`` (:mod:`~flapshell.optimize.paper_report`): the paper's Tables 2 and 3 beside
flapshell's values, followed by checks of the paper's findings computed from both sets of
numbers.

Folder layout (``out_dir``)::

    case{N}/baseline/            forward run of the uniform 0.5 mm wing (flapshell simulate)
    case{N}/max-thrust/          optimize_case folder (checkpoint/, optimum/, summary.json, ...)
    case{N}/min-power/
    case{N}/thickness_maps.png   both optima (paper Figs. 9, 12, 13, 15)
    case{N}/phase.png            C_T, C_P against beta, last cycle (Fig. 10)
    case{N}/tip.png              wingtip w/c and twist, last cycle (Figs. 11, 14)
    tables.md, summary.json
"""

from __future__ import annotations

import datetime
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

from flapshell.config import CASES, Config, with_overrides
from flapshell.io import atomic_write_bytes, json_bytes, read_thickness, replace_file
from flapshell.mesh import clamped_nodes, wing_mesh
from flapshell.optimize import figures
from flapshell.optimize.baseline import run_baseline
from flapshell.optimize.case import check_resume, check_stored_problem, checkpoint_started, optimize_case
from flapshell.optimize.checkpoint import iteration_files
from flapshell.optimize.driver import OptimizationFailed
from flapshell.optimize.evaluator import default_evaluate
from flapshell.optimize.paper_report import paper_checks, run_digest, tables_markdown
from flapshell.optimize.problems import PAPER_PROBLEMS, PROBLEMS, Problem, check_case, get_problem
from flapshell.parallel import Job, Workers, run_jobs

logger = logging.getLogger(__name__)

__all__ = ["QUICK_MAX_ITER", "FULL_MAX_ITER", "quick_config", "reproduce", "tables_markdown"]

#: MMA iterations of ``reproduce(quick=True)`` and of the paper-size runs, unless given.
QUICK_MAX_ITER = 3
FULL_MAX_ITER = 150

def quick_config(cfg: Config | None = None) -> Config:
    """The coarse configuration of ``reproduce --quick``.

    8 x 4 panels (64 elements; cases 2 and 4 then clamp 2 and 3 nodes, the fewest that still
    form an edge: 4 chordwise panels put a node on c/4, 4 spanwise panels one on l/4), 30 steps
    per cycle (20 diverged in case 2 at step 9 on this mesh), and the paper's 4 cycles.

    Fewer cycles are not enough, even for a pipeline check: with 2, the last-cycle average
    sits right after the start-up, its C_P is mostly the change of strain and kinetic energy
    over that cycle, and the solver tolerance fixes it too loosely for the verification run
    to reproduce it to ``VERIFY_TOL`` (docs/optimize.md, "The quick run"). The numbers check
    the pipeline and are not comparable with the paper's.
    """
    cfg = Config() if cfg is None else cfg
    return with_overrides(cfg, wing={"n_span": 8, "n_chord": 4},
                          time={"steps_per_cycle": 30, "n_cycles": 4})


def _run_dir(out: Path, case: int, problem: str) -> Path:
    return out / f"case{case}" / problem


def reproduce(out_dir: str | Path, quick: bool = False, max_iter: int | None = None,
              evaluate=None, *, forward=None, cfg: Config | None = None,
              cases=CASES, resume: bool = False,
              progress: Callable[[str], None] | None = None, workers: Workers = Workers()) -> dict:
    """Run the eight optimizations of the paper's section 6 and write the comparison.

    Parameters
    ----------
    out_dir : path-like
        Output folder (layout in the module docstring).
    quick : bool
        Coarse mesh and time steps (:func:`quick_config`) and ``QUICK_MAX_ITER`` iterations.
    max_iter : int, optional
        MMA iterations per optimization, >= 1 (default ``QUICK_MAX_ITER`` or ``FULL_MAX_ITER``).
    evaluate : callable, optional
        Function/gradient evaluator (default :func:`flapshell.sensitivity.evaluate`).
    forward : callable, optional
        Forward runner of the baselines and verifications (default ``run_flexible``).
    cfg : Config, optional
        Base configuration (default the paper's Table 1); ``quick`` coarsens it.
    cases : iterable of int
        Subset of the cases 1-4.
    resume : bool
        Continue interrupted optimizations (finished ones are not repeated).
    progress : callable, optional
        Called with one line of text per stage (with ``workers`` other than this process:
        one line per finished job).
    workers : Workers, optional
        Where the twelve jobs (four baselines, then eight optimizations) run
        (:mod:`flapshell.parallel`): this process by default, local processes or a Dask
        cluster. Every job is one results folder; a job whose worker is lost runs again and
        resumes from its checkpoint. ``evaluate`` and ``forward`` must then be picklable.

    Returns
    -------
    dict
        The content of ``summary.json``: per run the key numbers (or the failure), the total
        wall time and the checks of ``tables.md``. A failed optimization (its solver diverged)
        is recorded and the others still run.
    """
    t_start = time.perf_counter()
    cases, run_cfg, n_iter = run_settings(cases, quick, max_iter, cfg)
    out = Path(out_dir)

    def say(line: str) -> None:
        logger.info(line)
        if progress is not None:
            progress(line)

    runs = run_optimizations(out, run_cfg, [(c, p, p) for c in cases for p in PAPER_PROBLEMS], n_iter, resume,
                             evaluate, forward, workers, say, progress)
    for c in cases:
        _case_figures(out, c, run_cfg, runs)
    wall = time.perf_counter() - t_start
    checks = paper_checks(runs, cases)
    meta = {"quick": quick, "max_iter": n_iter, "cases": list(cases),
            "mesh": f"{run_cfg.wing.n_span} x {run_cfg.wing.n_chord} panels "
                    f"({2 * run_cfg.wing.n_span * run_cfg.wing.n_chord} elements)",
            "time": f"{run_cfg.time.steps_per_cycle} steps per cycle, "
                    f"{run_cfg.time.n_cycles} cycles",
            "wall_time_s": wall,
            "resumed": resume,
            "workers": workers.describe(),
            "evaluations_s_all_sessions": float(sum(
                r.get("timing", {}).get("evaluations_s_all_sessions", 0.0)
                for r in runs.values() if "failed" not in r)),
            "date": datetime.date.today().isoformat()}
    atomic_write_bytes(out / "tables.md", tables_markdown(runs, meta, checks).encode())
    summary = {**meta, "checks": checks, "runs": {
        key: run_digest(s) for key, s in runs.items()}, "config": run_cfg.to_dict()}
    atomic_write_bytes(out / "summary.json", json_bytes(summary))
    say(f"reproduce: {sum('failed' not in s for s in runs.values())} of {len(runs)} "
        f"optimizations finished in {wall:.1f} s; tables in {out / 'tables.md'}")
    return summary


def run_settings(cases, quick: bool, max_iter: int | None, cfg: Config | None) -> tuple[tuple[int, ...], Config, int]:
    """The checked cases, the run configuration (``quick``: :func:`quick_config` of ``cfg``) and
    the MMA iterations per run of a set of optimizations; ValueError naming a bad argument.
    """
    cases = tuple(check_case(c) for c in cases)
    if not cases:
        raise ValueError("cases must name at least one of the boundary-condition cases 1-4")
    if max_iter is not None and (isinstance(max_iter, bool) or not isinstance(max_iter, int)
                                 or max_iter < 1):
        raise ValueError(f"max_iter = {max_iter!r} must be an integer >= 1")
    base_cfg = Config() if cfg is None else cfg
    run_cfg = quick_config(base_cfg) if quick else base_cfg
    return cases, run_cfg, max_iter if max_iter is not None else (QUICK_MAX_ITER if quick else FULL_MAX_ITER)


def run_optimizations(out: Path, cfg: Config, plan: Sequence[tuple[int, str | Problem, str]], max_iter: int,
                      resume: bool, evaluate, forward, workers: Workers, say: Callable[[str], None],
                      progress: Callable[[str], None] | None) -> dict[str, dict]:
    """The optimizations of ``plan`` (case, problem, folder name) as jobs on ``workers``; their
    summaries or failure records under ``"case{N}/{name}"``, in the order of ``plan``.

    Two rounds of jobs, each one results folder: the baselines of the plan's cases
    (``out/case{N}/baseline``), then the optimizations of the cases whose baseline ran, into
    ``out/case{N}/{name}`` (each finds its case's baseline beside its own folder). A folder
    that already holds an optimization is refused before any work unless ``resume``. ``say``
    gets one line per finished optimization, ``progress`` (in this process only) every stage.
    """
    for c, p, name in plan:  # every stored run's records and settings, before any work
        ckpt = out / f"case{c}" / name / "checkpoint"
        check_resume(ckpt, resume)
        if resume:
            check_stored_problem(ckpt, cfg, get_problem(p), c)
    if evaluate is None:
        evaluate = default_evaluate()
    out.mkdir(parents=True, exist_ok=True)
    cases = list(dict.fromkeys(c for c, _, _ in plan))
    serial_progress = progress if workers.serial else None
    say(f"{len(cases)} baselines and {len(plan)} optimizations on {workers.describe()}")
    bases = run_jobs([Job(f"case{c}/baseline", baseline_job,
                          (replace(cfg, case=c), out / f"case{c}" / "baseline", forward, serial_progress))
                      for c in cases], workers)
    runs: dict[str, dict] = {}
    jobs = []
    for c, p, name in plan:
        failure = bases[f"case{c}/baseline"].get("failed")
        if failure is not None:
            runs[f"case{c}/{name}"] = {"case": c, "problem": get_problem(p).name, "failed": f"baseline: {failure}"}
            continue
        jobs.append(Job(f"case{c}/{name}", optimize_job, (replace(cfg, case=c), c, p, out / f"case{c}" / name,
                                                          max_iter, resume, evaluate, forward, serial_progress)))
    for c in cases:
        failure = bases[f"case{c}/baseline"].get("failed")
        if failure is not None:
            say(f"case {c}: baseline failed: {failure}")
    n_done = 0

    def finished(key: str, record: dict) -> None:
        nonlocal n_done
        n_done += 1
        what = f"failed: {record['failed']}" if "failed" in record else "done"
        if record.get("resumed_from_iteration"):
            what += f" (resumed after iteration {record['resumed_from_iteration']})"
        say(f"[{n_done}/{len(jobs)}] {key.replace('/', ', ')}: {what}")

    runs.update(run_jobs(jobs, workers, done=finished))
    return {f"case{c}/{name}": runs[f"case{c}/{name}"] for c, _, name in plan}


def baseline_job(cfg: Config, out: Path, forward=None, progress=None) -> dict:
    """The baseline run of ``cfg``'s case into ``out`` (reused when it is there): ``{}``, or
    ``{"failed": message}`` when the solver failed on the uniform wing.
    """
    try:
        run_baseline(cfg, out, forward=forward, progress=progress)
    except RuntimeError as exc:
        return {"failed": f"{type(exc).__name__}: {exc}"}
    return {}


def optimize_job(cfg: Config, case: int, problem: str | Problem, out: Path, max_iter: int, resume: bool,
                 evaluate=None, forward=None, progress=None) -> dict:
    """One optimization of :func:`reproduce` into ``out``: its summary, or a record of its failure.

    A checkpoint whose iterations folder is not empty (finished iterations, or the temporary
    file of one that was being written) is resumed: ``reproduce`` has refused such a folder
    before any work unless ``resume`` was asked for, so here it is the work of an earlier
    attempt of this same job (a lost worker's). ``resumed_from_iteration`` records how many
    iterations it had finished (the number after the last iteration file: a finished run's
    checkpoint keeps only its last two).
    """
    files = iteration_files(out / "checkpoint")
    done_before = files[-1][0] + 1 if files else 0
    try:
        res = optimize_case(cfg, case, problem, out, max_iter=max_iter,
                            resume=resume or checkpoint_started(out / "checkpoint"),
                            evaluate=evaluate, progress=progress, forward=forward)
    except (OptimizationFailed, RuntimeError) as exc:
        return {"case": case, "problem": problem, "failed": f"{type(exc).__name__}: {exc}",
                "resumed_from_iteration": done_before}
    return {**res.summary, "resumed_from_iteration": done_before}


# ----------------------------------------------------------------------------------------
# Figures per case
# ----------------------------------------------------------------------------------------


def _case_figures(out: Path, case: int, cfg: Config, runs: dict) -> None:
    """The thickness maps of both optima, the phase plots and the wingtip histories of case
    ``case`` (paper Figs. 9-15).
    """
    folder = out / f"case{case}"
    mesh = wing_mesh(cfg.wing)
    designs, histories = {}, {}
    if (folder / "baseline" / "summary.json").is_file():
        histories["baseline"] = figures.load_run(folder / "baseline")
    for p in PAPER_PROBLEMS:
        s = runs.get(f"case{case}/{p}", {})
        if "failed" in s or not s:
            continue
        designs[p] = read_thickness(_run_dir(out, case, p) / "thickness.csv", mesh.n_elements)
        histories[p] = figures.load_run(_run_dir(out, case, p) / "optimum")
    if designs:
        lo = min(PROBLEMS[p].bounds_mm(case)[0] for p in designs)
        tmp = folder / ".thickness_maps.png"
        figures.plot_thickness_maps(mesh, designs, tmp, bounds_mm=(lo, 2.0),
                                    clamped=clamped_nodes(mesh, case),
                                    title=f"Optimal thickness distributions (mm), case {case}")
        replace_file(tmp, folder / "thickness_maps.png")
    if histories:
        tmp = folder / ".phase.png"
        figures.plot_phase(histories, tmp, title=f"Time-periodic C_T and C_P phase plots, case {case}")
        replace_file(tmp, folder / "phase.png")
        tmp = folder / ".tip.png"
        figures.plot_tip_comparison(histories, tmp,
                                    title=f"Trailing-edge wingtip, last cycle, case {case}")
        replace_file(tmp, folder / "tip.png")
