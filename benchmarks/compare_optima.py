"""Check: the optima of two ``reproduce`` results folders, run by run.

For every optimization that both folders hold (``caseN/<problem>/summary.json``), the scaled
objective of the optimum (f0 = -C_T/C_T0 for max-thrust, C_P/C_P0 for min-power, from the
run's own baseline), its relative difference between the folders, the largest difference of
a thickness (mm, ``thickness.csv``), the iterations, the KKT residuals and whether both runs
converged. A run that only one folder holds is listed as missing. Used to compare a rerun of
the paper's optimizations by newer code with the committed ``results/paper``
(docs/performance.md, "The speed targets").

Prints and saves benchmarks/results/compare_optima.json (``--save NAME`` to change).

    .venv/bin/python benchmarks/compare_optima.py results/paper OTHER_FOLDER [--tol 1e-4]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from _report import save

from flapshell.optimize.problems import PAPER_PROBLEMS, get_problem

#: the summary entry of each objective
ENTRY = {"CT": "CT_ave", "CP": "CP_ave", "eta": "eta"}


def scaled_objective(summary: dict) -> float:
    """The run's scaled objective at its optimum, the optimizer's f0: -f/f_0 where the problem
    maximizes f, f/f_0 where it minimizes it (``flapshell.optimize.problems``).
    """
    problem = get_problem(summary["problem"])
    key = ENTRY[problem.objective]
    ratio = summary["optimum"][key] / summary["baseline"][key]
    return -ratio if problem.maximize else ratio


def thickness_mm(folder: Path) -> np.ndarray:
    """The optimum's element thicknesses in mm (``thickness.csv``, column ``thickness_m``)."""
    rows = np.genfromtxt(folder / "thickness.csv", delimiter=",", names=True)
    return 1e3 * np.atleast_1d(rows["thickness_m"]).astype(float)


def compare(reference: Path, other: Path, tol: float) -> dict:
    """The comparison record of the two folders (module docstring)."""
    runs, missing = [], []
    for case in range(1, 5):
        for problem in PAPER_PROBLEMS:
            name = f"case{case}/{problem}"
            a, b = reference / name, other / name
            if not ((a / "summary.json").is_file() and (b / "summary.json").is_file()):
                missing.append(name)
                continue
            sa, sb = (json.loads((f / "summary.json").read_text()) for f in (a, b))
            fa, fb = scaled_objective(sa), scaled_objective(sb)
            ta, tb = thickness_mm(a), thickness_mm(b)
            runs.append({
                "run": name,
                "f0_reference": fa,
                "f0_other": fb,
                "f0_relative_difference": abs(fb - fa) / abs(fa),
                "within_tol": abs(fb - fa) <= tol * abs(fa),
                "thickness_max_difference_mm": float(np.max(np.abs(tb - ta))),
                "iterations": [sa["iterations"], sb["iterations"]],
                "kkt_residual": [sa["kkt_residual"], sb["kkt_residual"]],
                "converged": [sa["converged"], sb["converged"]],
            })
    return {"reference": str(reference), "other": str(other), "tol": tol, "runs": runs, "missing": missing,
            "all_within_tol": bool(runs) and not missing and all(r["within_tol"] for r in runs)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("reference", type=Path)
    ap.add_argument("other", type=Path)
    ap.add_argument("--tol", type=float, default=1e-4, help="relative tolerance on f0 (default 1e-4)")
    ap.add_argument("--save", default="compare_optima")
    args = ap.parse_args()
    out = compare(args.reference, args.other, args.tol)
    for r in out["runs"]:
        print(f"{r['run']:20s} f0 {r['f0_reference']:.8f} / {r['f0_other']:.8f}  rel {r['f0_relative_difference']:.1e}"
              f"  max |dt| {r['thickness_max_difference_mm']:.2e} mm  iterations {r['iterations']}")
    save(args.save, out)


if __name__ == "__main__":
    main()
