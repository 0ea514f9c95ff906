"""Designs that can be built: the thrust problem under stress limits, and the max-efficiency problem.

:func:`stress_study` writes ``results/stress`` (docs/optimize.md, "Designs that can be
built"): for every case the paper's thrust problem (Eq. 28) without a stress constraint and
with the 80 MPa matrix-cracking limit the paper quotes, the max-efficiency problem, and for
one case (2, the partial clamp) the thrust problem at more limits, the trade-off of the best
thrust gain against the limit. Every run is an :func:`~flapshell.optimize.case.optimize_case`
folder (its optimum verified by an independent forward run, its KKT residual checked), run as
independent jobs (:mod:`flapshell.parallel`) after the cases' baselines.

Folder layout (``out_dir``)::

    case{N}/baseline/                     the uniform wing (shared by the case's runs)
    case{N}/max-thrust/                   Eq. (28), no stress constraint
    case{N}/max-thrust-stress{L}MPa/      Eq. (28) with KS(von Mises, last cycle) <= L
    case{N}/max-efficiency/               max eta s.t. mass <= mass0, CT >= CT0
    tradeoff.png                          thrust gain against the limit (the trade-off case)
    thickness_maps.png                    per case: the thrust optimum without and with 80 MPa,
                                          the max-efficiency design
    tradeoff_maps.png                     the trade-off case's thrust optima, by limit
    tables.md, summary.json
"""

from __future__ import annotations

import datetime
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from matplotlib.figure import Figure

from flapshell.config import CASES, Config
from flapshell.io import atomic_write_bytes, json_bytes, read_thickness, replace_file
from flapshell.mesh import clamped_nodes, wing_mesh
from flapshell.optimize import figures
from flapshell.optimize.paper_report import run_digest
from flapshell.optimize.problems import STRESS_LIMIT_PA, Problem, get_problem, with_stress_limit
from flapshell.optimize.reproduce import run_optimizations, run_settings
from flapshell.parallel import Workers
from flapshell.plots import save_figure

#: the limits (MPa) of the trade-off curve, besides the unconstrained run
TRADEOFF_LIMITS_MPA = (40.0, 80.0, 160.0, 320.0)
#: the case of the trade-off curve: the partial clamp, whose thrust optimum is the most stressed
TRADEOFF_CASE = 2


def run_name(problem: Problem) -> str:
    """The folder name of a run: ``max-thrust``, ``max-thrust-stress80MPa``, ``max-efficiency``."""
    if problem.stress_limit_Pa is None:
        return problem.name
    return f"{problem.name}-stress{problem.stress_limit_Pa / 1e6:g}MPa"


def study_runs(cases: Sequence[int], limits_mpa: Sequence[float], tradeoff_case: int,
               tradeoff_only: bool = False) -> list[tuple[int, Problem]]:
    """The (case, problem) pairs of the study, each once: per case the thrust problem without
    and with :data:`~flapshell.optimize.problems.STRESS_LIMIT_PA` and the max-efficiency
    problem; for ``tradeoff_case`` (when among ``cases``) the thrust problem at ``limits_mpa``.
    ``tradeoff_only``: the trade-off curve's runs alone (the thrust problem of ``tradeoff_case``
    without a stress constraint and at ``limits_mpa``).
    """
    runs: dict[tuple[int, str], Problem] = {}
    for c in cases:
        if tradeoff_only and c != tradeoff_case:
            continue
        wanted = [get_problem("max-thrust")]
        if not tradeoff_only:
            wanted += [with_stress_limit("max-thrust", STRESS_LIMIT_PA), get_problem("max-efficiency")]
        if c == tradeoff_case:
            wanted += [with_stress_limit("max-thrust", v * 1e6) for v in limits_mpa]
        for p in wanted:
            runs.setdefault((c, run_name(p)), p)
    return [(c, p) for (c, _), p in runs.items()]


def stress_study(out_dir: str | Path, quick: bool = False, max_iter: int | None = None, *,
                 cfg: Config | None = None, cases: Sequence[int] = CASES,
                 limits_mpa: Sequence[float] = TRADEOFF_LIMITS_MPA, tradeoff_case: int = TRADEOFF_CASE,
                 evaluate=None, forward=None, resume: bool = False, workers: Workers = Workers(),
                 progress: Callable[[str], None] | None = None, tradeoff_only: bool = False) -> dict:
    """Run the study of the module docstring into ``out_dir``; the content of ``summary.json``.

    ``quick``: the coarse configuration and iterations of ``reproduce --quick``. ``max_iter``:
    MMA iterations per run (default that of ``reproduce``). ``tradeoff_only``: only the runs of
    the trade-off curve (:func:`study_runs`; 5 optimizations at the default limits, against 19 of
    the whole study); ``tradeoff_case`` must then be among ``cases``. The other parameters as
    :func:`~flapshell.optimize.reproduce.reproduce`'s. Bad input raises ValueError before any
    work; a run whose solver fails is recorded and the others go on.
    """
    t0 = time.perf_counter()
    cases, run_cfg, n_iter = run_settings(cases, quick, max_iter, cfg)
    limits = [float(v) for v in limits_mpa]
    if any(not (math.isfinite(v) and 0.1 <= v <= 1e4) for v in limits):
        raise ValueError(f"limits_mpa = {list(limits_mpa)!r} must be stresses in [0.1, 1e4] MPa")
    if tradeoff_only:
        if tradeoff_case not in cases:
            raise ValueError(f"tradeoff_only needs tradeoff_case = {tradeoff_case!r} among cases = {list(cases)}")
        cases = (tradeoff_case,)
    out = Path(out_dir)
    plan = study_runs(cases, limits, tradeoff_case, tradeoff_only)
    runs = run_optimizations(out, run_cfg, [(c, p, run_name(p)) for c, p in plan], n_iter, resume, evaluate,
                             forward, workers, progress or (lambda line: None), progress)
    rows = sorted(_gain_kept([_row(c, p, runs[f"case{c}/{run_name(p)}"]) for c, p in plan]),
                  key=lambda r: (r["case"], r["problem"] != "max-thrust", r["problem"],
                                 -1.0 if r["limit_MPa"] is None else r["limit_MPa"]))
    if tradeoff_case in cases:
        _plot_tradeoff([r for r in rows if r["case"] == tradeoff_case and r["problem"] == "max-thrust"],
                       out / "tradeoff.png", tradeoff_case)
    _plot_designs(out, run_cfg, plan, runs, tradeoff_case)
    meta = {"quick": quick, "max_iter": n_iter, "cases": list(cases), "limits_MPa": limits,
            "tradeoff_case": tradeoff_case, "tradeoff_only": tradeoff_only, "workers": workers.describe(),
            "mesh": f"{run_cfg.wing.n_span} x {run_cfg.wing.n_chord} panels",
            "time": f"{run_cfg.time.steps_per_cycle} steps per cycle, {run_cfg.time.n_cycles} cycles",
            "wall_time_s": time.perf_counter() - t0, "date": datetime.date.today().isoformat()}
    atomic_write_bytes(out / "tables.md", _tables(rows, meta).encode())
    summary = {**meta, "rows": rows, "runs": {k: run_digest(s) for k, s in runs.items()},
               "config": run_cfg.to_dict()}
    atomic_write_bytes(out / "summary.json", json_bytes(summary))
    return summary


def _row(case: int, p: Problem, s: dict) -> dict:
    """One row of the table: the run's gains against its baseline and its verified stresses."""
    row = {"case": case, "problem": p.name, "run": run_name(p),
           "limit_MPa": None if p.stress_limit_Pa is None else p.stress_limit_Pa / 1e6}
    if "failed" in s:
        return {**row, "failed": s["failed"]}
    rc, st = s["relative_change"], s["stress"]
    ks = next((c["value_Pa"] for c in s["constraints"] if c["name"] == "stress"), None)
    return {**row, "CT_gain": rc["CT_ave"], "CP_change": rc["CP_ave"], "eta_change": rc["eta"],
            "mass_change": rc["mass_kg"], "stress_ks_MPa": None if ks is None else ks / 1e6,
            "peak_last_cycle_MPa": st["last_cycle_max_von_mises_Pa"] / 1e6,
            "peak_run_MPa": st["max_von_mises_Pa"] / 1e6,
            "meets_limit": None if p.stress_limit_Pa is None else bool(st["last_cycle_max_von_mises_Pa"]
                                                                       <= p.stress_limit_Pa),
            "converged": s["converged"], "kkt": s["kkt_residual"],
            "kkt_best_multipliers": s["stationarity_residual"], "iterations": s["iterations"],
            "verified": s["verification"]["agrees"]}


def _gain_kept(rows: list[dict]) -> list[dict]:
    """The rows with ``CT_gain_kept``: a stress-limited thrust row's C_T gain as a fraction of
    its case's unconstrained thrust optimum's (None for other rows, or without that optimum).
    """
    free = {r["case"]: r["CT_gain"] for r in rows
            if r["problem"] == "max-thrust" and r["limit_MPa"] is None and "failed" not in r}

    def kept(r: dict) -> float | None:
        if r["problem"] != "max-thrust" or r["limit_MPa"] is None or "failed" in r or free.get(r["case"], 0.0) <= 0:
            return None
        return r["CT_gain"] / free[r["case"]]

    return [{**r, "CT_gain_kept": kept(r)} for r in rows]


def _fmt(v, pct: bool = False) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{100 * v:+.2f} %" if pct else f"{v:.3g}"


def _tables(rows: list[dict], meta: dict) -> str:
    """tables.md: one row per run (in the order of ``rows``), each beside its case's
    unconstrained thrust optimum.
    """
    head = ["case", "problem", "stress limit (MPa)", "C_T", "of the unconstrained C_T gain", "C_P", "eta", "mass",
            "KS (MPa)", "peak, last cycle (MPa)", "peak, run (MPa)", "meets limit", "converged (KKT; best multipliers)",
            "iterations", "verified"]
    lines = ["# Designs that can be built: stress limits and maximum efficiency", "",
             f"flapshell {'QUICK run' if meta['quick'] else 'paper-size run'} ({meta['mesh']}, {meta['time']}, "
             f"at most {meta['max_iter']} MMA iterations, {meta['date']}"
             f"{'; the trade-off runs only' if meta['tradeoff_only'] else ''}). Changes against each case's "
             "uniform 0.5 mm wing; peaks from the independent verification run of the optimum; a stress-limited "
             "thrust optimum's C_T gain also as a share of its case's unconstrained one; KKT: MMA's residual at "
             "the last iterate, then the residual with the multipliers that make it smallest (the stopping rule "
             "accepts either at most kkt_tol). Thickness maps: thickness_maps.png, tradeoff_maps.png.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if "failed" in r:
            lines.append(f"| {r['case']} | {r['problem']} | {_fmt(r['limit_MPa'])} | failed: {r['failed']} |")
            continue
        lines.append("| " + " | ".join([
            str(r["case"]), r["problem"], _fmt(r["limit_MPa"]), _fmt(r["CT_gain"], True),
            "-" if r["CT_gain_kept"] is None else f"{100 * r['CT_gain_kept']:.0f} %", _fmt(r["CP_change"], True),
            _fmt(r["eta_change"], True), _fmt(r["mass_change"], True), _fmt(r["stress_ks_MPa"]),
            _fmt(r["peak_last_cycle_MPa"]), _fmt(r["peak_run_MPa"]), _fmt(r["meets_limit"]),
            f"{_fmt(r['converged'])} ({r['kkt']:.1e}; {r['kkt_best_multipliers']:.1e})", str(r["iterations"]),
            _fmt(r["verified"])]) + " |")
    return "\n".join(lines) + "\n"


def _plot_tradeoff(rows: list[dict], path: Path, case: int) -> None:
    """The best thrust gain against the stress limit, the unconstrained optimum as a line."""
    ok = [r for r in rows if "failed" not in r]
    limited = sorted((r for r in ok if r["limit_MPa"] is not None), key=lambda r: r["limit_MPa"])
    free = next((r for r in ok if r["limit_MPa"] is None), None)
    fig = Figure(figsize=(5.5, 3.6), layout="constrained")
    ax = fig.subplots()
    if limited:
        ax.plot([r["limit_MPa"] for r in limited], [100 * r["CT_gain"] for r in limited], "o-",
                label="thrust optimum under the limit")
        for r in limited:
            if not r["converged"]:
                ax.annotate("not converged", (r["limit_MPa"], 100 * r["CT_gain"]), xytext=(6, -9),
                            textcoords="offset points", fontsize=7)
    if free is not None:
        ax.axhline(100 * free["CT_gain"], color="0.4", ls="--",
                   label=f"no stress constraint (last-cycle peak {free['peak_last_cycle_MPa']:.0f} MPa)")
    ax.set_xscale("log")
    if limited:
        ax.set_xticks([r["limit_MPa"] for r in limited], [f"{r['limit_MPa']:g}" for r in limited])
        ax.minorticks_off()
    ax.set_xlabel("limit on the last cycle's von Mises stress (MPa)")
    ax.set_ylabel("C_T gain over the uniform wing (%)")
    ax.set_title(f"Case {case}: thrust against the stress limit")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    tmp = path.with_name(f".{path.name}")
    save_figure(fig, tmp)
    replace_file(tmp, path)


def _plot_designs(out: Path, cfg: Config, plan: list[tuple[int, Problem]], runs: dict, tradeoff_case: int) -> None:
    """``thickness_maps.png`` (one row per case: the thrust optimum without and with
    :data:`~flapshell.optimize.problems.STRESS_LIMIT_PA`, the max-efficiency design) and
    ``tradeoff_maps.png`` (the trade-off case's thrust optima, unconstrained first, then by
    rising limit, three to a row; the other grid's panels in the order of ``plan``), on one
    colour scale from the lowest bound to 2 mm; a failed run leaves its panel empty.
    """
    mesh = wing_mesh(cfg.wing)

    def panel(case: int, p: Problem) -> tuple[str, object]:
        s = runs.get(f"case{case}/{run_name(p)}", {})
        t = None if not s or "failed" in s else read_thickness(out / f"case{case}" / run_name(p) / "thickness.csv",
                                                               mesh.n_elements)
        return f"case {case}, {p.label}", t

    columns = {run_name(p) for p in (get_problem("max-thrust"), with_stress_limit("max-thrust", STRESS_LIMIT_PA),
                                     get_problem("max-efficiency"))}
    grids = {}
    cases = list(dict.fromkeys(c for c, _ in plan))
    rows = [(c, [panel(c, p) for cc, p in plan if cc == c and run_name(p) in columns]) for c in cases]
    rows = [(c, r) for c, r in rows if r]
    if rows:
        grids["thickness_maps.png"] = ([r for _, r in rows], [clamped_nodes(mesh, c) for c, _ in rows],
                                       "Optimal thickness (mm): thrust without and with the stress limit, "
                                       "max efficiency")
    curve = sorted((p for c, p in plan if c == tradeoff_case and p.name == "max-thrust"),
                   key=lambda p: -1.0 if p.stress_limit_Pa is None else p.stress_limit_Pa)
    if len(curve) > 1:
        panels = [panel(tradeoff_case, p) for p in curve]
        grid = [panels[k:k + 3] for k in range(0, len(panels), 3)]
        grids["tradeoff_maps.png"] = (grid, [clamped_nodes(mesh, tradeoff_case)] * len(grid),
                                      f"Case {tradeoff_case}: thrust optima under the stress limit (mm)")
    lo = min(p.bounds_mm(c)[0] for c, p in plan)
    for name, (grid, clamped, title) in grids.items():
        if all(t is None for r in grid for _, t in r):
            continue
        tmp = out / f".{name}"
        figures.plot_thickness_grid(mesh, grid, tmp, bounds_mm=(lo, 2.0), clamped=clamped, title=title)
        replace_file(tmp, out / name)
