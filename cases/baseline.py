"""Baseline columns of the paper's Tables 2 and 3: uniform 0.5 mm wing, four clamped cases.

Runs (or reads, if present with the same configuration) results/baseline/case{1..4} and prints
a markdown table with the paper's values beside flapshell's; also the rigid wing for comparison.
The vortex-lattice flags of ``flapshell simulate`` choose the discretization:

    .venv/bin/python cases/baseline.py            # runs what is missing (about 2-3 min a case)
    .venv/bin/python cases/baseline.py --shedding step-fraction --induced-drag free-vorticity \
        --out results/baseline-converged
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from flapshell.cli.options import add_aero_options, base_config
from flapshell.config import ConfigError, complete_record, with_overrides
from flapshell.optimize.baseline import config_record
from flapshell.runs import run_flexible, run_rigid
from flapshell.runtime import setup

# Stanford & Beran (2013), Tables 2 and 3, baseline columns (both wings).
PAPER = {1: (0.3894, 0.8813), 2: (0.4008, 0.9060), 3: (0.3782, 0.8519), 4: (0.3860, 0.8701)}
PAPER_MASS_G = 7.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/baseline", help="results folder (default results/baseline)")
    add_aero_options(ap)
    ap.add_argument("--config", metavar="FILE", help="TOML file of parameters (keys as in Config.to_toml())")
    args = ap.parse_args(argv)
    try:
        base = base_config(args)
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    setup()
    root = Path(args.out)
    rows = []
    for case in (1, 2, 3, 4):
        folder = root / f"case{case}"
        cfg = with_overrides(base, case=case)
        if not (folder / "summary.json").is_file():
            run_flexible(cfg, out=folder)
        s = json.loads((folder / "summary.json").read_text())
        if complete_record(s.get("config")) != config_record(cfg):
            print(f"error: {folder} holds a run of another configuration; remove it or choose another --out",
                  file=sys.stderr)
            return 2
        rows.append((case, s))
    rigid = run_rigid(base).summary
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
