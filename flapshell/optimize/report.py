"""The products of one optimization run: the thickness file, the convergence table, the summary.

:func:`run_summary` is the content of a run's ``summary.json`` (baseline, optimum from the
independent verification run, constraints and their activity, KKT figures, stress, settings);
:func:`convergence_table` the per-iteration values in physical units of ``convergence.csv``;
:func:`thickness_csv_bytes` the optimal design as ``thickness.csv``.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from flapshell.config import Config
from flapshell.io import DamagedFileError, csv_bytes
from flapshell.mesh import WingMesh
from flapshell.optimize.baseline import Baseline, config_record
from flapshell.optimize.checkpoint import design_key, load_iteration, read_history
from flapshell.optimize.driver import MMAResult
from flapshell.optimize.evaluator import read_evaluations, tolerances_at
from flapshell.optimize.problems import ACTIVE_TOL, STRESS_LIMIT_PA, Problem, constraint_activity
from flapshell.optimize.settings import RunSettings

#: Relative agreement required between the optimizer's last evaluation and the independent
#: verification run of the saved thickness file. The verification run starts cold, the
#: evaluation from the previous iterate's trajectory (warm start), so they agree to the solver
#: tolerances, not to round-off: at Newton tolerance 1e-8, C_T to about 1e-7 and C_P, which
#: differentiates the strain energy in time, to a few 1e-6 (docs/optimize.md, "Verification
#: of an optimum"). A wrong design, unit or scaling is off by far more.
VERIFY_TOL = 1e-5

logger = logging.getLogger(__name__)


def thickness_csv_bytes(mesh: WingMesh, thickness: np.ndarray) -> bytes:
    """``thickness.csv``: element, x_centroid_m, y_centroid_m, thickness_m (exact round trip;
    readable by :func:`flapshell.io.read_thickness` and ``flapshell simulate --thickness``).
    """
    c = mesh.element_centroids()
    rows = [[k, float(c[k, 0]), float(c[k, 1]), float(t)] for k, t in enumerate(thickness)]
    return csv_bytes(["element", "x_centroid_m", "y_centroid_m", "thickness_m"], rows)


def convergence_table(ckpt: Path, problem: Problem, baseline: Baseline, schedule: list[dict]) -> dict:
    """Per-iteration values in physical units, from the checkpoint's history and the
    evaluation log; ``gradient_solver_tol``: the Newton tolerance of the iteration's
    evaluation (``schedule``, :func:`flapshell.optimize.evaluator.tolerance_schedule`);
    ``stationarity``: the KKT residual with the best multipliers
    (:func:`~flapshell.optimize.mma.stationarity_residual`) beside MMA's ``kkt``, the value
    the stopping test used. The physical values of an iteration are those of its record in
    the evaluation log (found by the design's key); without one they are recovered from the
    scaled functions.
    """
    hist = read_history(ckpt)
    evals = {r["x_sha1"]: r for r in read_evaluations(ckpt / "evaluations.jsonl")
             if not r.get("failed")}
    cols: dict[str, list] = {k: [] for k in (
        "iteration", "objective_scaled", "CT_ave", "CP_ave", "eta", "mass_g", "mass_ratio",
        "CT_ratio", "CP_ratio", "max_von_mises_MPa", "max_violation", "kkt", "rel_change",
        "step", "move", "n_failed", "gradient_solver_tol", "stationarity")}
    for k, it in enumerate(hist["iteration"]):
        f0 = float(hist["objective"][k])
        e = evals.get(str(hist["x_sha1"][k]), {})
        if problem.objective == "CT":
            ct = e.get("CT_ave", -f0 * baseline.CT)
            cp = e.get("CP_ave", math.nan)
        else:  # the thrust constraint is g_2
            ct = e.get("CT_ave", (1.0 - float(hist["constraint_2"][k])) * baseline.CT)
            cp = e.get("CP_ave", f0 * baseline.CP if problem.objective == "CP" else ct / (-f0 * baseline.eta))
        mass = float(e.get("mass_kg", (1.0 + float(hist["constraint_1"][k])) * baseline.mass_kg))
        vals = {"iteration": int(it), "objective_scaled": f0, "CT_ave": float(ct),
                "CP_ave": float(cp), "eta": float(e.get("eta", ct / cp if cp else math.nan)),
                "mass_g": mass * 1e3, "mass_ratio": mass / baseline.mass_kg,
                "CT_ratio": float(ct) / baseline.CT, "CP_ratio": float(cp) / baseline.CP,
                "max_von_mises_MPa": float(e.get("max_von_mises_Pa", math.nan)) * 1e-6}
        for key in ("max_violation", "kkt", "rel_change", "step", "move"):
            vals[key] = float(hist[key][k])
        vals["n_failed"] = int(hist["n_failed"][k])
        vals["gradient_solver_tol"] = float(tolerances_at(schedule, int(it))["newton_tol"])
        vals["stationarity"] = float(hist["stationarity"][k])
        for key, v in vals.items():
            cols[key].append(v)
    return cols


def design_features(mesh: WingMesh, thickness: np.ndarray) -> dict:
    """Where the material sits: area-weighted mean thickness (mm) of the inner and outer
    quarter of the span (``root_mm``, ``tip_mm``) and of the chord (``leading_edge_mm``,
    ``trailing_edge_mm``) of the wing ``mesh``; thickness (n_el,) m.
    """
    c, a = mesh.element_centroids(), mesh.element_areas()
    thickness_mm = np.asarray(thickness, dtype=float) * 1e3
    s, q = c[:, 1] / mesh.length, c[:, 0] / mesh.chord

    def mean(sel):
        return float(np.sum(a[sel] * thickness_mm[sel]) / np.sum(a[sel])) if sel.any() else math.nan

    return {"root_mm": mean(s <= 0.25), "tip_mm": mean(s >= 0.75),
            "leading_edge_mm": mean(q <= 0.25), "trailing_edge_mm": mean(q >= 0.75)}


def relative_difference(a: float, b: float) -> float:
    """|a - b| / |b| (b at least 1e-300)."""
    return abs(a - b) / max(abs(b), 1e-300)


def run_summary(cfg: Config, p: Problem, baseline: Baseline, result: MMAResult, ckpt: Path,
                mass_kg: float, thickness: np.ndarray, ver: dict, settings: RunSettings, mesh: WingMesh,
                stationarity: float) -> dict:
    """The content of a run's ``summary.json``: ``result`` of the driver on checkpoint ``ckpt``,
    ``mass_kg`` and ``thickness`` (n_el,) m of its design, ``ver`` the verification run's
    summary, ``stationarity`` the best-multiplier KKT residual of the last iteration.
    """
    last = load_iteration(ckpt, result.iterations - 1)
    prev = None
    if result.iterations >= 2:
        try:
            prev = load_iteration(ckpt, result.iterations - 2)
        except DamagedFileError as exc:  # the multipliers are then unknown, the rest is not
            logger.warning("%s %s; the constraint multipliers of the summary are left unknown",
                           exc.path, exc.problem)
    lam = np.atleast_1d(prev["state_lam"]) if prev is not None else np.full(len(p.constraints),
                                                                            math.nan)
    evals = read_evaluations(ckpt / "evaluations.jsonl")
    last_eval = next((r for r in reversed(evals)
                      if not r.get("failed") and r["x_sha1"] == design_key(result.x)), None)
    fval = np.atleast_1d(result.fval)
    mass = mass_kg
    if p.objective == "CT":
        ct_opt = -result.f0 * baseline.CT
        cp_opt = last_eval["CP_ave"] if last_eval else math.nan
    else:  # the thrust constraint is g_2
        ct_opt = (1.0 - float(fval[1])) * baseline.CT
        cp_opt = result.f0 * baseline.CP if p.objective == "CP" else ct_opt / (-result.f0 * baseline.eta)
    eta_opt = last_eval["eta"] if last_eval else ct_opt / cp_opt
    optimizer = {"mass_kg": mass, "CT_ave": float(ct_opt), "CP_ave": float(cp_opt),
                 "eta": float(eta_opt),
                 "max_von_mises_Pa": last_eval["max_von_mises_Pa"] if last_eval else math.nan}
    limit_pa = STRESS_LIMIT_PA if p.stress_limit_Pa is None else p.stress_limit_Pa
    constraints = []
    for i, name in enumerate(p.constraints):
        g = float(fval[i])
        if name == "mass":
            c = {"name": "mass", "expression": "mass / mass0 - 1 <= 0", "value_g": mass * 1e3,
                 "limit_g": baseline.mass_kg * 1e3}
        elif name == "stress":
            c = {"name": "stress", "expression": f"KS(von Mises, {p.stress_window}) / limit - 1 <= 0",
                 "value_Pa": (1.0 + g) * p.stress_limit_Pa, "limit_Pa": p.stress_limit_Pa}
        else:
            c = {"name": "thrust", "expression": "1 - CT_ave / CT0 <= 0", "value": float(ct_opt),
                 "limit": baseline.CT}
        lam_i = float(lam[i]) if i < lam.size else math.nan
        at_limit, active = constraint_activity(g, lam_i, settings.mma.kkt_tol)
        c.update({"scaled_value": g, "multiplier": lam_i, "at_limit": at_limit, "active": active,
                  "satisfied": g <= settings.mma.feas_tol})
        constraints.append(c)
    verified = {k: float(ver[k]) for k in ("CT_ave", "CP_ave", "eta", "mass_kg", "max_von_mises_Pa")}
    vm_last = float(ver["max_von_mises_last_cycle_Pa"])
    # A value the optimizer's evaluation log no longer holds (a deleted or damaged log) is not
    # compared, and named as such.
    rel = {k: relative_difference(verified[k], optimizer[k]) for k in ("CT_ave", "CP_ave", "eta", "mass_kg")
           if math.isfinite(optimizer[k])}
    not_compared = [k for k in ("CT_ave", "CP_ave", "eta", "mass_kg") if k not in rel]
    xmin, xmax = p.bounds_mm(cfg.case)
    thickness_mm = thickness * 1e3
    tol_b = 1e-3 * (xmax - xmin)
    base = {"mass_kg": baseline.mass_kg, "CT_ave": baseline.CT, "CP_ave": baseline.CP,
            "eta": baseline.eta, "max_von_mises_Pa": baseline.max_von_mises_Pa}
    opt = {**{k: verified[k] for k in ("CT_ave", "CP_ave", "eta", "max_von_mises_Pa")},
           "mass_kg": mass, "thickness_min_mm": float(thickness_mm.min()),
           "thickness_max_mm": float(thickness_mm.max()),
           "fraction_at_lower_bound": float(np.mean(thickness_mm <= xmin + tol_b)),
           "fraction_at_upper_bound": float(np.mean(thickness_mm >= xmax - tol_b)),
           "distribution": design_features(mesh, thickness), "x_sha1": design_key(result.x)}
    return {
        "problem": p.name, "equation": p.equation, "description": p.description,
        "stress_limit_Pa": p.stress_limit_Pa,
        "stress_window": p.stress_window if p.stress_limit_Pa is not None else None,
        "case": cfg.case, "n_design_variables": mesh.n_elements, "bounds_mm": [xmin, xmax],
        "units": "mass in kg (both wings); CT_ave, CP_ave, eta last-cycle averages (paper Eq. 27, "
                 "from the verification run); stress in Pa",
        "scaling": "x = thickness in mm; f0 = -CT/CT0 (max-thrust), CP/CP0 (min-power) or -eta/eta0 "
                   "(max-efficiency); g_mass = mass/mass0 - 1; g_thrust = 1 - CT/CT0",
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
                       baseline.summary["max_von_mises_last_cycle_Pa"]),
                   "limit_Pa": limit_pa,
                   "below_limit": bool(verified["max_von_mises_Pa"] < limit_pa),
                   "last_cycle_below_limit": bool(vm_last < limit_pa),
                   "constrained": p.stress_limit_Pa is not None,
                   "note": (f"the stress aggregate over the {p.stress_window} window is constrained to the "
                            "limit; the verification run's peaks are checked against it. "
                            if p.stress_limit_Pa is not None else
                            "matrix cracking of carbon-fibre plain weave (paper section 6); "
                            "not a constraint of Eqs. (28)/(29), monitored only. ")
                           + "max_von_mises_Pa: over the whole run, whose first cycle is the "
                             "start-up from rest; last_cycle: the periodic response"},
        "verification": {"values": verified, "optimizer_last_evaluation": optimizer,
                         "relative_difference": rel, "tolerance": VERIFY_TOL,
                         **({"not_compared": not_compared} if not_compared else {}),
                         "agrees": bool(all(v <= VERIFY_TOL for v in rel.values())),
                         "thickness_file": "thickness.csv", "folder": "optimum"},
        "settings": settings.to_dict(),
        "config": config_record(cfg),
    }
