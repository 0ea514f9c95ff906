"""The paper's eight optimizations (4 cases x Eqs. 28/29), the comparison figures and tables.md.

:func:`reproduce` runs :func:`~flapshell.optimize.problems.optimize_case` for every case and
problem (the two problems of a case share one baseline run), draws per case the thickness
maps of both optima (Figs. 9, 12, 13, 15), the phase plots (Fig. 10) and the wingtip
histories (Figs. 11, 14) of baseline, thrust-optimal and power-optimal designs, and writes
``tables.md``: the paper's Tables 2 and 3 beside flapshell's values, followed by checks of the
paper's findings computed from both sets of numbers.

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

from dataclasses import replace
import datetime
import json
import logging
import math
import os
from pathlib import Path
import time
from typing import Callable

from flapshell.config import CASES, Config, with_overrides
from .driver import OptimizationFailed, describe_change
from .problems import (
    ACTIVE_TOL, GRADIENT_SOLVER_TOL, PAPER_TABLE_2, PAPER_TABLE_3, PROBLEMS, STRESS_LIMIT_PA,
    VERIFY_TOL, PaperRow, _atomic_write, _check_case, _check_resume, _json_default, describe_active, optimize_case,
    run_baseline,
)

logger = logging.getLogger(__name__)

__all__ = ["QUICK_MAX_ITER", "FULL_MAX_ITER", "quick_config", "reproduce", "tables_markdown"]

#: MMA iterations of ``reproduce(quick=True)`` and of the paper-size runs, unless given.
QUICK_MAX_ITER = 3
FULL_MAX_ITER = 150

CITATION = ('B. Stanford and P. Beran, "Optimal thickness distributions of aeroelastic flapping '
            'shells" (2013), section 6, Tables 2 and 3')


def quick_config(cfg: Config | None = None) -> Config:
    """The coarse configuration of ``reproduce --quick``.

    8 x 4 panels (64 elements; cases 2 and 4 then clamp 2 and 3 nodes, the fewest that still
    form an edge: 4 chordwise panels put a node on c/4, 4 spanwise panels one on l/4), 30 steps
    per cycle (20 diverged in case 2 at step 9 on this mesh), and the paper's 4 cycles.

    Fewer cycles are not enough, even for a pipeline check. With 2 cycles (until 2026-12-17),
    the last-cycle average sits right after the start-up. Its C_P is then mostly the change
    of strain and kinetic energy over that cycle, not the power of a periodic response.
    - The optimizer drove case 2's thrust design to C_P = -1.39 in 3 iterations.
    - There, a Newton tolerance of 1e-8 fixed C_P only to 2.8e-5 (against 1e-10). So a cold
      verification run differed from the warm-started evaluation by 4.7e-5 to 7.2e-5, above
      ``VERIFY_TOL``, or diverged.
    - The same design over 3 cycles: 1.7e-5; over 4 cycles: 2.9e-6.

    A forward run takes 5-8 s on the 2-core development machine at the uniform wing
    (tolerance 1e-6), 7-18 s in the optimization (1e-8). The numbers check the
    pipeline and are not comparable with the paper's.
    """
    cfg = Config() if cfg is None else cfg
    return with_overrides(cfg, wing={"n_span": 8, "n_chord": 4},
                          time={"steps_per_cycle": 30, "n_cycles": 4})


def _run_dir(out: Path, case: int, problem: str) -> Path:
    return out / f"case{case}" / problem


def reproduce(out_dir: str | Path, quick: bool = False, max_iter: int | None = None,
              evaluate=None, *, forward=None, cfg: Config | None = None,
              cases=CASES, resume: bool = False,
              progress: Callable[[str], None] | None = None) -> dict:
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
        Called with one line of text per stage.

    Returns
    -------
    dict
        The content of ``summary.json``: per run the key numbers (or the failure), the total
        wall time and the checks of ``tables.md``. A failed optimization (its solver diverged)
        is recorded and the others still run.
    """
    t_start = time.perf_counter()
    cases = tuple(_check_case(c) for c in cases)
    if not cases:
        raise ValueError("cases must name at least one of the boundary-condition cases 1-4")
    if max_iter is not None and (isinstance(max_iter, bool) or not isinstance(max_iter, int)
                                 or max_iter < 1):
        raise ValueError(f"max_iter = {max_iter!r} must be an integer >= 1")
    base_cfg = Config() if cfg is None else cfg
    run_cfg = quick_config(base_cfg) if quick else base_cfg
    n_iter = max_iter if max_iter is not None else (QUICK_MAX_ITER if quick else FULL_MAX_ITER)
    out = Path(out_dir)
    for c in cases:  # refuse before any work
        for p in PROBLEMS:
            _check_resume(_run_dir(out, c, p) / "checkpoint", resume)
    if evaluate is None:
        from .problems import default_evaluate

        evaluate = default_evaluate()
    out.mkdir(parents=True, exist_ok=True)

    def say(line: str) -> None:
        logger.info(line)
        if progress is not None:
            progress(line)

    runs: dict[str, dict] = {}
    k = 0
    for c in cases:
        cfg_c = replace(run_cfg, case=c)
        try:
            baseline = run_baseline(cfg_c, out / f"case{c}" / "baseline", forward=forward,
                                    progress=progress)
        except RuntimeError as exc:  # the solver failed on the uniform wing
            for p in PROBLEMS:
                runs[f"case{c}/{p}"] = {"case": c, "problem": p,
                                        "failed": f"baseline: {type(exc).__name__}: {exc}"}
            say(f"case {c}: baseline failed: {exc}")
            continue
        for p in PROBLEMS:
            k += 1
            say(f"[{k}/{len(cases) * len(PROBLEMS)}] case {c}, {p}")
            try:
                res = optimize_case(cfg_c, c, p, _run_dir(out, c, p), max_iter=n_iter,
                                    resume=resume, evaluate=evaluate, progress=progress,
                                    forward=forward, baseline=baseline)
                runs[f"case{c}/{p}"] = res.summary
            except (OptimizationFailed, RuntimeError) as exc:
                runs[f"case{c}/{p}"] = {"case": c, "problem": p,
                                        "failed": f"{type(exc).__name__}: {exc}"}
                say(f"case {c}, {p} failed: {exc}")
        _case_figures(out, c, run_cfg, runs)
    wall = time.perf_counter() - t_start
    checks = _checks(runs, cases)
    meta = {"quick": quick, "max_iter": n_iter, "cases": list(cases),
            "mesh": f"{run_cfg.wing.n_span} x {run_cfg.wing.n_chord} panels "
                    f"({2 * run_cfg.wing.n_span * run_cfg.wing.n_chord} elements)",
            "time": f"{run_cfg.time.steps_per_cycle} steps per cycle, "
                    f"{run_cfg.time.n_cycles} cycles",
            "wall_time_s": wall,
            "resumed": resume,
            "evaluations_s_all_sessions": float(sum(
                r.get("timing", {}).get("evaluations_s_all_sessions", 0.0)
                for r in runs.values() if "failed" not in r)),
            "date": datetime.date.today().isoformat()}
    _atomic_write(out / "tables.md", tables_markdown(runs, meta, checks).encode())
    summary = {**meta, "checks": checks, "runs": {
        key: _run_digest(s) for key, s in runs.items()}, "config": run_cfg.to_dict()}
    _atomic_write(out / "summary.json",
                  (json.dumps(summary, indent=2, default=_json_default) + "\n").encode())
    say(f"reproduce: {sum('failed' not in s for s in runs.values())} of {len(runs)} "
        f"optimizations finished in {wall:.1f} s; tables in {out / 'tables.md'}")
    return summary


def _changes_note(s: dict) -> str:
    """``; gradients at solver tol T from iteration K`` for each change of the run's gradient
    solver tolerance from the default of a new run (the tighter of the config's and
    ``GRADIENT_SOLVER_TOL``), and ``; MMA settings mma.asymin 0.001 from iteration K`` for each
    recorded change of its MMA settings (empty when neither changed)."""
    sched = s.get("gradient_solver_tolerances") or []
    own = (s.get("config") or {}).get("solver", {}).get("newton_tol")
    default = GRADIENT_SOLVER_TOL if own is None else min(own, GRADIENT_SOLVER_TOL)
    changed = [e for k, e in enumerate(sched) if k > 0 or e["newton_tol"] != default]
    return "".join(f"; gradients at solver tol {e['newton_tol']:g} from iteration "
                   f"{e['from_iteration']}" for e in changed) + "".join(
        f"; MMA settings {describe_change(c)} from iteration {c['from_iteration']}"
        for c in s.get("settings_changes") or [])


def _run_digest(s: dict) -> dict:
    if "failed" in s:
        return s
    return {k: s[k] for k in ("case", "problem", "baseline", "optimum", "relative_change",
                              "active_constraints", "kkt_residual", "stationarity_residual",
                              "gradient_solver_tolerances", "settings_changes", "iterations",
                              "converged",
                              "stop_reason", "n_failed_evaluations", "stress", "timing")} | {
        "verification_agrees": s["verification"]["agrees"]}


# ----------------------------------------------------------------------------------------
# Figures per case
# ----------------------------------------------------------------------------------------


def _case_figures(out: Path, case: int, cfg: Config, runs: dict) -> None:
    from flapshell.mesh import clamped_nodes, wing_mesh
    from flapshell.runs import read_thickness
    from . import figures

    folder = out / f"case{case}"
    mesh = wing_mesh(cfg.wing)
    designs, histories = {}, {}
    if (folder / "baseline" / "summary.json").is_file():
        histories["baseline"] = figures.load_run(folder / "baseline")
    for p in PROBLEMS:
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
        os.replace(tmp, folder / "thickness_maps.png")
    if histories:
        tmp = folder / ".phase.png"
        figures.plot_phase(histories, tmp, title=f"Time-periodic C_T and C_P phase plots, case {case}")
        os.replace(tmp, folder / "phase.png")
        tmp = folder / ".tip.png"
        figures.plot_tip_comparison(histories, tmp,
                                    title=f"Trailing-edge wingtip, last cycle, case {case}")
        os.replace(tmp, folder / "tip.png")


# ----------------------------------------------------------------------------------------
# Checks of the paper's findings and tables.md
# ----------------------------------------------------------------------------------------


def _paper_change(row: PaperRow) -> dict:
    return {"mass": row.mass_g / row.mass0_g - 1.0, "CT": row.CT / row.CT0 - 1.0,
            "CP": row.CP / row.CP0 - 1.0,
            "eta": (row.CT / row.CP) / (row.CT0 / row.CP0) - 1.0}


def _paper_active(problem: str, row: PaperRow) -> list[str]:
    act = ["mass"] if abs(row.mass_g / row.mass0_g - 1.0) <= ACTIVE_TOL else []
    if problem == "min-power" and abs(row.CT / row.CT0 - 1.0) <= ACTIVE_TOL:
        act.append("thrust")
    return act


def _pct(v: float) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{100 * v:+.1f} %"


def _range(vals) -> str:
    vals = [v for v in vals if v is not None and math.isfinite(v)]
    if not vals:
        return "n/a"
    return _pct(min(vals)) if len(vals) == 1 else f"{_pct(min(vals))} to {_pct(max(vals))}"


def _checks(runs: dict, cases) -> list[dict]:
    """The paper's findings (section 6 and conclusions 3-6), each judged on the paper's
    tables and on flapshell's results."""
    ok = {key: s for key, s in runs.items() if "failed" not in s}
    checks = []

    def add(claim, paper_holds, paper_text, fl_holds, fl_text):
        checks.append({"claim": claim, "paper": paper_text, "paper_holds": paper_holds,
                       "flapshell": fl_text, "flapshell_holds": fl_holds,
                       "agrees": (None if fl_holds is None else bool(fl_holds == paper_holds))})

    def per_case(problem, fn):
        return {c: fn(ok[f"case{c}/{problem}"]) for c in cases if f"case{c}/{problem}" in ok}

    def table(problem):
        return PAPER_TABLE_2 if problem == "max-thrust" else PAPER_TABLE_3

    def listing(d):
        return ", ".join(f"case {c}: {v}" for c, v in d.items()) or "no finished run"

    # 1. mass constraint active for every thrust optimum
    pa = {c: "mass" in _paper_active("max-thrust", table("max-thrust")[c]) for c in cases}
    fa = per_case("max-thrust", lambda s: "mass" in s["active_constraints"])
    add("mass constraint active for every thrust optimum (Eq. 28)", all(pa.values()),
        listing({c: "active" if v else "inactive" for c, v in pa.items()}),
        all(fa.values()) if fa else None,
        listing({c: "active" if v else "inactive" for c, v in fa.items()}))
    # 2. mass constraint never active for power optima
    pa = {c: "mass" in _paper_active("min-power", table("min-power")[c]) for c in cases}
    fa = per_case("min-power", lambda s: "mass" in s["active_constraints"])
    add("mass constraint inactive for every power optimum (Eq. 29)", not any(pa.values()),
        listing({c: "active" if v else "inactive" for c, v in pa.items()}),
        (not any(fa.values())) if fa else None,
        listing({c: "active" if v else "inactive" for c, v in fa.items()}))
    # 3. thrust constraint active for the power optima except case 3
    pa = {c: "thrust" in _paper_active("min-power", table("min-power")[c]) for c in cases}
    fa = per_case("min-power", lambda s: "thrust" in s["active_constraints"])
    expect = {c: c != 3 for c in cases}
    add("thrust constraint active for the power optima except case 3", pa == expect,
        listing({c: "active" if v else "inactive" for c, v in pa.items()}),
        (fa == {c: expect[c] for c in fa}) if fa else None,
        listing({c: "active" if v else "inactive" for c, v in fa.items()}))
    # 4. thrust optima: more thrust, more power, lower efficiency
    pc = {c: _paper_change(table("max-thrust")[c]) for c in cases}
    fc = per_case("max-thrust", lambda s: {k.replace("_ave", ""): v for k, v in
                                           s["relative_change"].items()})
    add("thrust optima: thrust up (paper: up to 30 %), power up, efficiency down",
        all(v["CT"] > 0 and v["CP"] > 0 and v["eta"] < 0 for v in pc.values()),
        f"CT {_range(v['CT'] for v in pc.values())}, CP {_range(v['CP'] for v in pc.values())}, "
        f"eta {_range(v['eta'] for v in pc.values())}",
        all(v["CT"] > 0 and v["CP"] > 0 and v["eta"] < 0 for v in fc.values()) if fc else None,
        f"CT {_range(v['CT'] for v in fc.values())}, CP {_range(v['CP'] for v in fc.values())}, "
        f"eta {_range(v['eta'] for v in fc.values())}")
    # 5. power optima: less power, higher efficiency, thrust kept
    pc = {c: _paper_change(table("min-power")[c]) for c in cases}
    fc = per_case("min-power", lambda s: {k.replace("_ave", ""): v for k, v in
                                          s["relative_change"].items()})
    add("power optima: power down (paper: ~1-6 %), efficiency up, thrust not below CT0",
        all(v["CP"] < 0 and v["eta"] > 0 and v["CT"] >= 0 for v in pc.values()),
        f"CP {_range(v['CP'] for v in pc.values())}, eta {_range(v['eta'] for v in pc.values())}, "
        f"CT {_range(v['CT'] for v in pc.values())}",
        all(v["CP"] < 0 and v["eta"] > 0 and v["CT"] >= -1e-4 for v in fc.values())
        if fc else None,
        f"CP {_range(v['CP'] for v in fc.values())}, eta {_range(v['eta'] for v in fc.values())}, "
        f"CT {_range(v['CT'] for v in fc.values())}")
    # 6. topology of the thrust optima: thin root, heavy tip (case 3: thin leading edge,
    #    heavy trailing edge)
    def thrust_topology(s):
        f = s["optimum"]["distribution"]
        return (f["leading_edge_mm"] < f["trailing_edge_mm"] if s["case"] == 3
                else f["root_mm"] < f["tip_mm"])

    ft = per_case("max-thrust", thrust_topology)
    add("thrust optima: thin root and heavy tip (case 3: thin leading edge, heavy trailing "
        "edge; Figs. 9, 12, 13, 15)", True, "all cases (figures)",
        all(ft.values()) if ft else None,
        listing({c: "yes" if v else "no" for c, v in ft.items()}))
    # 7. case 3 power optimum at the lower bound everywhere
    if 3 in cases:
        s = ok.get("case3/min-power")
        frac = s["optimum"]["fraction_at_lower_bound"] if s else None
        add("case 3 power optimum: every element at the lower bound 0.15 mm (Fig. 13)", True,
            "100 % of the elements", None if frac is None else frac >= 0.999,
            "n/a" if frac is None else f"{100 * frac:.0f} % of the elements")
    # 8. stress
    for label, field in (("whole run, start-up from rest included", "max_von_mises_Pa"),
                         ("last cycle, the periodic response", "last_cycle_max_von_mises_Pa")):
        vm = {key: s["stress"].get(field, math.nan) for key, s in ok.items()}
        vm = {k: v for k, v in vm.items() if math.isfinite(v)}  # absent in older runs
        above = [k for k, v in vm.items() if v >= STRESS_LIMIT_PA]
        detail = "n/a"
        if vm:
            detail = f"{min(vm.values()) / 1e6:.1f} to {max(vm.values()) / 1e6:.1f} MPa"
            if above:
                detail += f"; above the limit: {', '.join(above)}"
        add(f"peak von Mises stress of every optimum below {STRESS_LIMIT_PA / 1e6:.0f} MPa "
            f"({label})", True, "at most 25 MPa (section 6)", not above if vm else None, detail)
    return checks


def _fmt(v, spec=".4f") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def tables_markdown(runs: dict, meta: dict, checks: list[dict]) -> str:
    """``tables.md``: Tables 2 and 3, paper / flapshell in each cell, and the checks."""
    lines = [
        "# Tables 2 and 3: the paper beside flapshell",
        "",
        f"Paper values copied from {CITATION}. flapshell values from this run "
        f"({meta['date']}; {'QUICK run' if meta['quick'] else 'paper discretization'}: "
        f"{meta['mesh']}, {meta['time']}, at most {meta['max_iter']} MMA iterations; "
        + (f"this resumed call's wall time {meta['wall_time_s']:.0f} s; the function and "
           f"gradient evaluations of all sessions took "
           f"{meta.get('evaluations_s_all_sessions', math.nan):.0f} s"
           if meta.get("resumed") else f"total wall time {meta['wall_time_s']:.0f} s")
        + ").",
        "",
        "Each cell is *paper / flapshell*. Mass in g for both wings; C_T and C_P are last-cycle "
        "averages (paper Eq. 27); flapshell's optimum values are those of the independent "
        "verification run of the saved thickness file. flapshell's baseline (C_T0, C_P0) is "
        "its own uniform 0.5 mm wing, which is also its thrust constraint C_T0.",
    ]
    if meta["quick"]:
        lines += ["", "**Quick run**: coarse mesh, short time history and few iterations. "
                  "The flapshell numbers check the pipeline; they are not converged optima and "
                  "are not comparable with the paper's."]
    for problem, table, title in (("max-thrust", PAPER_TABLE_2,
                                   "Table 2: peak-thrust designs (Eq. 28)"),
                                  ("min-power", PAPER_TABLE_3,
                                   "Table 3: minimum-power designs (Eq. 29)")):
        lines += ["", f"## {title}", "",
                  "| case | x_min (mm) | x_max (mm) | mass0 (g) | C_T0 | C_P0 | mass (g) | C_T,ave "
                  "| C_P,ave | change C_T | change C_P | change eta | active constraints | "
                  "flapshell: iterations, KKT (best multipliers), converged | peak von Mises, "
                  "whole run / last "
                  "cycle (MPa) |",
                  "|" + "---|" * 15]
        for c in meta["cases"]:
            row = table[c]
            pch = _paper_change(row)
            s = runs.get(f"case{c}/{problem}", {})
            pact = ", ".join(_paper_active(problem, row)) or "none"
            if "failed" in s or not s:
                msg = s.get("failed", "not run").replace("|", "/").splitlines()[0][:120]
                lines.append(
                    f"| {c} | {row.xmin_mm} | {row.xmax_mm} | {row.mass0_g:g} / - | {row.CT0:.4f} / - "
                    f"| {row.CP0:.4f} / - | {row.mass_g} / - | {row.CT:.4f} / - | {row.CP:.4f} / - | "
                    f"{_pct(pch['CT'])} / - | {_pct(pch['CP'])} / - | {_pct(pch['eta'])} / - | "
                    f"{pact} / - | failed: {msg} | - |")
                continue
            b, o, r = s["baseline"], s["optimum"], s["relative_change"]
            act = describe_active(s)
            lines.append(
                f"| {c} | {row.xmin_mm} | {row.xmax_mm} | {row.mass0_g:g} / {b['mass_kg'] * 1e3:.4g} "
                f"| {row.CT0:.4f} / {_fmt(b['CT_ave'])} | {row.CP0:.4f} / {_fmt(b['CP_ave'])} "
                f"| {row.mass_g} / {o['mass_kg'] * 1e3:.4f} | {row.CT:.4f} / {_fmt(o['CT_ave'])} "
                f"| {row.CP:.4f} / {_fmt(o['CP_ave'])} | {_pct(pch['CT'])} / {_pct(r['CT_ave'])} "
                f"| {_pct(pch['CP'])} / {_pct(r['CP_ave'])} | {_pct(pch['eta'])} / "
                f"{_pct(r['eta'])} | {pact} / {act} | {s['iterations']}, "
                f"{s['kkt_residual']:.1e} ({s.get('stationarity_residual', math.nan):.1e}), "
                f"{'yes' if s['converged'] else 'no'}{_changes_note(s)} "
                f"| - / {s['stress']['max_von_mises_Pa'] / 1e6:.1f} / "
                f"{_fmt(s['stress'].get('last_cycle_max_von_mises_Pa', math.nan) / 1e6, '.1f')} |")
    lines += ["", f"A constraint counts as active when it is within {100 * ACTIVE_TOL:g} % of its "
              "limit (the same test applied to the paper's numbers, which give no multipliers) "
              "and, for flapshell, binds: its multiplier exceeds the KKT tolerance. A flapshell "
              "constraint within the band whose multiplier does not is named as not binding. "
              "The paper's change columns "
              "are computed from its table entries. The stress column gives the peak over the whole "
              "run, whose first cycle is the start-up from rest, and over the last (periodic) "
              "cycle. KKT is MMA's residual at the last iterate (with the multipliers of the "
              "subproblem that produced it); in brackets the residual with the multipliers "
              "that make it smallest (flapshell.optimize.mma.stationarity_residual). The "
              "stopping rule accepts either at most the KKT tolerance (runs before 2026-12-16: "
              "MMA's alone). A solver tolerance named in that column is the one the "
              "gradient evaluations used from the iteration given on (the config's before); "
              "MMA settings named there are those changed at a resume, used from the "
              "iteration given on (paper_run_settings before)."]
    # Baseline offsets (computed).
    offs = {}
    for c in meta["cases"]:
        s = next((runs[k] for k in (f"case{c}/max-thrust", f"case{c}/min-power")
                  if k in runs and "failed" not in runs[k]), None)
        if s is not None:
            offs[c] = (s["baseline"]["CT_ave"] / PAPER_TABLE_2[c].CT0 - 1.0,
                       s["baseline"]["CP_ave"] / PAPER_TABLE_2[c].CP0 - 1.0)
    lines += ["", "## Agreement with the paper's findings", ""]
    if offs:
        lines.append(
            f"- Baseline: flapshell's C_T0 differs from the paper's by "
            f"{_range(v[0] for v in offs.values())} and C_P0 by "
            f"{_range(v[1] for v in offs.values())} (docs/baseline.md gives the account of the "
            "baseline differences). Relative changes are compared below, not absolute values.")
    for ch in checks:
        verdict = ("not checked (no finished run)" if ch["agrees"] is None
                   else "agrees" if ch["agrees"] else "**differs**")
        lines.append(f"- {ch['claim']}: paper {ch['paper']}; flapshell {ch['flapshell']} "
                     f"-> {verdict}.")
    ver = [s for s in runs.values() if "failed" not in s]
    if ver:
        n_ok = sum(s["verification"]["agrees"] for s in ver)
        worst = max(max(s["verification"]["relative_difference"].values()) for s in ver)
        n_conv = sum(s["converged"] for s in ver)
        lines.append(
            f"- Verification: {n_ok} of {len(ver)} optima reproduced by an independent forward "
            f"run of the saved thickness file to {VERIFY_TOL:g} (largest relative difference "
            f"{worst:.1e}); {n_conv} of {len(ver)} optimizations met the stopping rule.")
    failed = [k for k, s in runs.items() if "failed" in s]
    if failed:
        lines.append(f"- Failed: {', '.join(failed)} (see summary.json for the solver messages).")
    lines += ["", "Why flapshell differs where it does (baseline offset, case 3's power design, the "
              "stress, convergence): docs/optimize.md, section \"Paper-size runs\"."]
    return "\n".join(lines) + "\n"
