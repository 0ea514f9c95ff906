"""Lattice refinement of the paper wing's cycle averages at 50 steps per cycle, rigid and
flexible (case 1, uniform 0.5 mm), both force methods and both shedding positions (the
pressure method with the streamwise induced drag), with the observed order and the Richardson
limit of each three-level sequence.

Writes results/lattice_refinement/refinement.json and prints the markdown tables recorded in
docs/verification.md. Usage: .venv/bin/python cases/lattice_refinement.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from flapshell.config import Config, with_overrides
from flapshell.runs import run_flexible, run_rigid
from flapshell.runtime import setup

LATTICES = ((8, 4), (16, 8), (32, 16))  # span x chord panels, each halving the panel size
SHEDDING = ("step-fraction", "quarter-panel")
METHODS = ("pressure", "kutta-joukowski")


def richardson(f: list[float]) -> tuple[float, float]:
    """Observed order p and limit of a sequence on panels halved at each level (coarse first).

    The limit is NaN where the sequence shows no asymptotic range: differences that change
    sign, or an observed order below 1/2 (the extrapolation then amplifies the differences
    more than twofold); the order is NaN only where it is undefined.
    """
    d1, d2 = f[1] - f[0], f[2] - f[1]
    if d1 == 0.0 or d2 == 0.0 or d2 / d1 <= 0.0:
        return math.nan, math.nan
    p = math.log2(d1 / d2)
    if p < 0.5:
        return p, math.nan
    return p, f[2] + d2 / (2.0**p - 1.0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="2 cycles and the two coarse lattices only")
    args = ap.parse_args()
    setup()
    out = Path("results/lattice_refinement")
    out.mkdir(parents=True, exist_ok=True)
    lattices = LATTICES[:2] if args.quick else LATTICES
    rows = []
    for wing, run in (("rigid", run_rigid), ("flexible", run_flexible)):
        for shedding in SHEDDING:
            for method in METHODS:
                seq = {"CT_ave": [], "CP_ave": []}
                for ns, nc in lattices:
                    cfg = with_overrides(Config(), wing={"n_span": ns, "n_chord": nc},
                                         time={"n_cycles": 2 if args.quick else 4},
                                         aero={"force_method": method, "shedding": shedding,
                                               "induced_drag": "streamwise"})
                    t0 = time.perf_counter()
                    s = run(cfg).summary
                    rows.append({"wing": wing, "shedding": shedding, "method": method, "n_span": ns, "n_chord": nc,
                                 "CT_ave": s["CT_ave"], "CP_ave": s["CP_ave"], "wall_s": time.perf_counter() - t0})
                    for k in seq:
                        seq[k].append(s[k])
                    print(f"| {wing} | {shedding} | {method} | {ns} x {nc} | {s['CT_ave']:.5f} | {s['CP_ave']:.5f} | "
                          f"{rows[-1]['wall_s']:.0f} s |", flush=True)
                    (out / "refinement.json").write_text(json.dumps(rows, indent=2) + "\n")
                if len(lattices) == 3:
                    for k, f in seq.items():
                        p, lim = richardson(f)
                        rows.append({"wing": wing, "shedding": shedding, "method": method, "quantity": k,
                                     "observed_order": p, "limit": lim, "finest": f[-1],
                                     "paper_lattice_error": (f[1] / lim - 1.0) if math.isfinite(lim) else math.nan})
                        print(f"|   {k}: order {p:.2f}, limit {lim:.5f}, 16 x 8 off by "
                              f"{100 * rows[-1]['paper_lattice_error']:+.2f} % |", flush=True)
                    (out / "refinement.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
