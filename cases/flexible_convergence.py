"""Time-step and mesh convergence of CT_ave and CP_ave for the baseline flexible wing, case 1,
in the discretization of results/paper (``config.PAPER_RUNS_AERO``; docs/baseline.md).

.venv/bin/python cases/flexible_convergence.py    # writes results/flexible_convergence/
"""

from __future__ import annotations

import json
from pathlib import Path

from flapshell.config import PAPER_RUNS_AERO, Config, with_overrides
from flapshell.runs import run_flexible
from flapshell.runtime import setup

RUNS = [((16, 8), 100), ((8, 4), 50), ((24, 12), 50), ((16, 8), 25)]  # (16 x 8, 50): the baseline run


def main() -> None:
    setup()
    out = Path("results/flexible_convergence")
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for (ns, nc), spc in RUNS:
        cfg = with_overrides(Config(), wing={"n_span": ns, "n_chord": nc}, time={"steps_per_cycle": spc},
                             aero=PAPER_RUNS_AERO)
        try:
            s = run_flexible(cfg).summary
        except RuntimeError as exc:  # a failed solve is reported, not hidden
            print(f"| {ns} x {nc} | {spc} | failed: {str(exc)[:120]} |", flush=True)
            continue
        rows.append({"n_span": ns, "n_chord": nc, "steps_per_cycle": spc, **{k: s[k] for k in
                     ("CT_ave", "CP_ave", "eta", "tip_w_max_chords", "sub_iterations_mean", "wall_time_s")}})
        r = rows[-1]
        print(f"| {ns} x {nc} | {spc} | {r['CT_ave']:.4f} | {r['CP_ave']:.4f} | {r['eta']:.4f} | "
              f"{r['tip_w_max_chords']:.3f} | {r['sub_iterations_mean']:.2f} | {r['wall_time_s']:.0f} |", flush=True)
        (out / "convergence.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
