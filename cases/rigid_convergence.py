"""Convergence of the rigid paper case's cycle averages with time step and panel count.

Writes results/rigid_convergence/convergence.json and prints a markdown table (recorded in
docs/verification.md), in the discretization of results/paper (``config.PAPER_RUNS_AERO``).
Usage: .venv/bin/python cases/rigid_convergence.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from flapshell.config import PAPER_RUNS_AERO, Config, with_overrides
from flapshell.runs import run_rigid
from flapshell.runtime import setup


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--joint-only", action="store_true", help="only the joint panel + time-step refinement")
    args = ap.parse_args()
    setup()
    panels = [(8, 4), (16, 8)] if args.quick else [(8, 4), (16, 8), (24, 12), (32, 16)]
    steps = [25, 50] if args.quick else [25, 50, 100]
    only_joint = args.joint_only
    rows = []
    for method in () if only_joint else ("pressure", "kutta-joukowski"):
        for ns, nc in panels:
            for spc in steps if (ns, nc) == (16, 8) else [50]:
                cfg = with_overrides(Config(), wing={"n_span": ns, "n_chord": nc},
                                     time={"steps_per_cycle": spc}, aero={**PAPER_RUNS_AERO, "force_method": method})
                t0 = time.perf_counter()
                s = run_rigid(cfg).summary
                rows.append({"method": method, "n_span": ns, "n_chord": nc, "steps_per_cycle": spc,
                             "CT_ave": s["CT_ave"], "CP_ave": s["CP_ave"], "CL_ave": s["CL_ave"],
                             "eta": s["eta"], "wall_s": time.perf_counter() - t0})
                r = rows[-1]
                print(f"| {method} | {ns} x {nc} | {spc} | {r['CT_ave']:.4f} | {r['CP_ave']:.4f} | "
                      f"{r['eta']:.4f} | {r['CL_ave']:.1e} | {r['wall_s']:.1f} |", flush=True)
    # Joint refinement: panels and time step together (wake row spacing / panel chord fixed).
    joint = [(8, 4, 25), (16, 8, 50)] if args.quick else [(8, 4, 25), (16, 8, 50), (32, 16, 100)]
    for method in ("pressure", "kutta-joukowski"):
        for ns, nc, spc in joint:
            cfg = with_overrides(Config(), wing={"n_span": ns, "n_chord": nc},
                                 time={"steps_per_cycle": spc}, aero={**PAPER_RUNS_AERO, "force_method": method})
            t0 = time.perf_counter()
            s = run_rigid(cfg).summary
            rows.append({"method": method, "n_span": ns, "n_chord": nc, "steps_per_cycle": spc, "joint": True,
                         "CT_ave": s["CT_ave"], "CP_ave": s["CP_ave"], "CL_ave": s["CL_ave"],
                         "eta": s["eta"], "wall_s": time.perf_counter() - t0})
            r = rows[-1]
            print(f"| {method} (joint) | {ns} x {nc} | {spc} | {r['CT_ave']:.4f} | {r['CP_ave']:.4f} | "
                  f"{r['eta']:.4f} | {r['CL_ave']:.1e} | {r['wall_s']:.1f} |", flush=True)
    out = Path("results/rigid_convergence")
    out.mkdir(parents=True, exist_ok=True)
    (out / "convergence.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
