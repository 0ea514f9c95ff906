"""Baseline columns of the paper's Tables 2 and 3: uniform 0.5 mm wing, four clamped cases.

Runs (or reads, if present) results/baseline/case{1..4} and prints a markdown table with the
paper's values beside flapshell's; also the rigid wing for comparison.

    .venv/bin/python cases/baseline.py            # runs what is missing (about 2-3 min a case)
"""

from __future__ import annotations

import json
from pathlib import Path

from flapshell.config import Config, with_overrides
from flapshell.runs import run_flexible, run_rigid
from flapshell.runtime import setup

# Stanford & Beran (2013), Tables 2 and 3, baseline columns (both wings).
PAPER = {1: (0.3894, 0.8813), 2: (0.4008, 0.9060), 3: (0.3782, 0.8519), 4: (0.3860, 0.8701)}
PAPER_MASS_G = 7.0


def main() -> None:
    setup()
    root = Path("results/baseline")
    rows = []
    for case in (1, 2, 3, 4):
        folder = root / f"case{case}"
        if not (folder / "summary.json").is_file():
            run_flexible(with_overrides(Config(), case=case), out=folder)
        s = json.loads((folder / "summary.json").read_text())
        rows.append((case, s))
    rigid = run_rigid(Config()).summary
    print("| case | paper CT0 | flapshell CT_ave | diff | paper CP0 | flapshell CP_ave | diff "
          "| eta (paper / flapshell) | mass (g) | tip w max (chords) | max von Mises (MPa) | sub-it. mean | wall (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for case, s in rows:
        ct0, cp0 = PAPER[case]
        print(f"| {case} | {ct0:.4f} | {s['CT_ave']:.4f} | {100 * (s['CT_ave'] / ct0 - 1):+.1f} % | {cp0:.4f} | "
              f"{s['CP_ave']:.4f} | {100 * (s['CP_ave'] / cp0 - 1):+.1f} % | {ct0 / cp0:.4f} / {s['eta']:.4f} | "
              f"{1e3 * s['mass_kg']:.3f} | {s['tip_w_max_chords']:.3f} | {s['max_von_mises_Pa'] / 1e6:.1f} | "
              f"{s['sub_iterations_mean']:.2f} | {s['wall_time_s']:.0f} |")
    print(f"| rigid | - | {rigid['CT_ave']:.4f} | | - | {rigid['CP_ave']:.4f} (aero) | | "
          f"- / {rigid['eta']:.4f} | | | | | |")
    out = root / "table.json"
    out.write_text(json.dumps({"paper": PAPER, "flapshell": {c: s for c, s in rows}, "rigid": rigid}, indent=2,
                              default=str) + "\n")


if __name__ == "__main__":
    main()
