"""The paper's Tables 2 and 3 beside flapshell's optima, and the checks of the paper's findings.

:func:`paper_checks` judges each finding of the paper's section 6 (and conclusions 3-6) on the
paper's tables and on flapshell's results; :func:`tables_markdown` writes ``tables.md``;
:func:`run_digest` is the entry of one run in ``reproduce``'s ``summary.json``.
"""

from __future__ import annotations

import math

from flapshell.optimize.evaluator import GRADIENT_SOLVER_TOL
from flapshell.optimize.problems import (
    ACTIVE_TOL,
    PAPER_TABLE_2,
    PAPER_TABLE_3,
    STRESS_LIMIT_PA,
    PaperRow,
    describe_active,
)
from flapshell.optimize.report import VERIFY_TOL
from flapshell.optimize.settings import describe_change

CITATION = ('B. Stanford and P. Beran, "Optimal thickness distributions of aeroelastic flapping '
            'shells" (2013), section 6, Tables 2 and 3')


def changes_note(s: dict) -> str:
    """``; gradients at solver tol T from iteration K`` for each change of the run's gradient
    (Newton) solver tolerance from the default of a new run (the tighter of the config's and
    ``GRADIENT_SOLVER_TOL``), and ``; MMA settings mma.asymin 0.001 from iteration K`` for each
    recorded change of its MMA settings (empty when neither changed).
    """
    sched = s.get("gradient_solver_tolerances") or []
    own = (s.get("config") or {}).get("solver", {}).get("newton_tol")
    default = GRADIENT_SOLVER_TOL if own is None else min(own, GRADIENT_SOLVER_TOL)
    changed = [e for k, e in enumerate(sched) if k > 0 or e["newton_tol"] != default]
    return "".join(f"; gradients at solver tol {e['newton_tol']:g} from iteration "
                   f"{e['from_iteration']}" for e in changed) + "".join(
        f"; MMA settings {describe_change(c)} from iteration {c['from_iteration']}"
        for c in s.get("settings_changes") or [])


def run_digest(s: dict) -> dict:
    """The entry of the run summary ``s`` in ``reproduce``'s ``summary.json``: its results and
    ``verification_agrees``; a failed run's ``s`` unchanged.
    """
    if "failed" in s:
        return s
    return {k: s[k] for k in ("case", "problem", "baseline", "optimum", "relative_change",
                              "active_constraints", "kkt_residual", "stationarity_residual",
                              "gradient_solver_tolerances", "settings_changes", "iterations",
                              "converged",
                              "stop_reason", "n_failed_evaluations", "stress", "timing")} | {
        "verification_agrees": s["verification"]["agrees"]}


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


def paper_checks(runs: dict, cases) -> list[dict]:
    """The paper's findings (section 6 and conclusions 3-6), each judged on the paper's
    tables and on flapshell's results.
    """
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
        vm = {key: s["stress"][field] for key, s in ok.items()}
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
                f"{'yes' if s['converged'] else 'no'}{changes_note(s)} "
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
              "stopping rule accepts either at most the KKT tolerance. A solver tolerance named "
              "in that column is the one the "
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
              "stress, convergence): docs/results.md, section \"Against the paper\"."]
    return "\n".join(lines) + "\n"
