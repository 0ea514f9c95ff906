"""The pressure method's induced drag, streamwise segments (the paper) against all the free
vorticity (``aero.induced_drag = "free-vorticity"``): the tables of docs/verification.md, "The
pressure method's induced drag".

* the plunge (AR = 16, h0 = 0.1 c, the root section, 0.3 U dt shedding, 10 steps per cycle per
  chordwise panel) at k = 0.1, 0.2, 0.5 on 8 and 16 chordwise panels: errors of the mean
  thrust against Garrick (NACA Rep. 567), of the lift amplitude against Theodorsen (NACA Rep.
  496), of the mean power against Garrick, for both settings and the Kutta-Joukowski method;
* the pitch about the quarter chord (alpha0 = 1 deg, the same wing and shedding) at k = 0.1,
  0.2, 0.5, 2 on 4, 8, 16 chordwise panels: the same errors against Garrick and Theodorsen;
* the rigid paper wing (16 x 8, 0.3 U dt) at 25, 50, 100, 200 steps per cycle, and on the
  lattices 8 x 4, 16 x 8, 32 x 16 at 50; the flexible wing (case 1) at 25-200 steps per cycle;
  all with the free vorticity's induced drag.

Prints markdown rows as they come and writes results/induced_drag/study.json once, at the
end (an interrupted study leaves no partial file). Usage:
.venv/bin/python cases/induced_drag_study.py [--quick]   (--quick: k = 0.2 on 8 panels, plunge
and pitch, the rigid wing at 25 and 50 steps only)
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from flapshell.config import Config, with_overrides
from flapshell.io import atomic_write_bytes
from flapshell.runs import run_flexible, run_rigid
from flapshell.runtime import setup
from flapshell.verification import aero as va

FREE = {"shedding": "step-fraction", "induced_drag": "free-vorticity"}
VARIANTS = (("pressure", "streamwise"), ("pressure", "free-vorticity"), ("kutta-joukowski", "streamwise"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true",
                    help="k = 0.2 on 8 panels (plunge, pitch); the rigid wing at 25 and 50 steps")
    args = ap.parse_args()
    setup()
    rows: list[dict] = []
    keep = rows.append

    for k in (0.2,) if args.quick else (0.1, 0.2, 0.5):
        th = va.plunge_theory(k, 0.2)
        for nc in (8,) if args.quick else (8, 16):
            for method, drag in VARIANTS:
                r = va.plunge(method, k=k, nc=nc, steps_per_cycle=10 * nc, shedding_fraction=0.3, induced_drag=drag)
                err = {q: r[q] / th[q] - 1.0 for q in ("CT", "CL_amp", "CP")}
                keep({"case": "plunge", "k": k, "n_chord": nc, "force_method": method, "induced_drag": drag,
                      **{f"{q}_error": e for q, e in err.items()}})
                print(f"| plunge k = {k} | {nc} | {method}, {drag} | C_T {100 * err['CT']:+.2f} % | "
                      f"C_L amplitude {100 * err['CL_amp']:+.2f} % | C_P {100 * err['CP']:+.2f} % |", flush=True)
    a0 = math.radians(1.0)
    for k in (0.2,) if args.quick else (0.1, 0.2, 0.5, 2.0):
        th = va.quarter_chord_theory(k, alpha0=a0)
        for nc in (8,) if args.quick else (4, 8, 16):
            for method, drag in VARIANTS:
                r = va.pitch(method, k=k, nc=nc, steps_per_cycle=10 * nc, induced_drag=drag)
                err = {q: r[q] / th[q] - 1.0 for q in ("CT", "CL_amp", "CP")}
                keep({"case": "pitch", "k": k, "n_chord": nc, "force_method": method, "induced_drag": drag,
                      "CT": r["CT"], "CT_garrick": th["CT"], **{f"{q}_error": e for q, e in err.items()}})
                print(f"| pitch k = {k} | {nc} | {method}, {drag} | C_T {100 * err['CT']:+.2f} % | "
                      f"C_L amplitude {100 * err['CL_amp']:+.2f} % | C_P {100 * err['CP']:+.2f} % |", flush=True)
    runs = [("rigid", run_rigid, {"time": {"steps_per_cycle": spc}}) for spc in
            ((25, 50) if args.quick else (25, 50, 100, 200))]
    if not args.quick:
        runs += [("rigid", run_rigid, {"wing": {"n_span": ns, "n_chord": nc}}) for ns, nc in ((8, 4), (32, 16))]
        runs += [("flexible", run_flexible, {"time": {"steps_per_cycle": spc}}) for spc in (25, 50, 100, 200)]
    for wing, run, over in runs:
        cfg = with_overrides(Config(), aero=FREE, **over)
        t0 = time.perf_counter()
        s = run(cfg).summary
        keep({"case": wing, "n_span": cfg.wing.n_span, "n_chord": cfg.wing.n_chord,
              "steps_per_cycle": cfg.time.steps_per_cycle, "CT_ave": s["CT_ave"], "CP_ave": s["CP_ave"],
              "wall_s": time.perf_counter() - t0})
        print(f"| {wing} | {cfg.wing.n_span} x {cfg.wing.n_chord} | {cfg.time.steps_per_cycle} | "
              f"{s['CT_ave']:.5f} | {s['CP_ave']:.5f} |", flush=True)
    out = Path("results/induced_drag")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "study.json", (json.dumps(rows, indent=2) + "\n").encode())


if __name__ == "__main__":
    main()
