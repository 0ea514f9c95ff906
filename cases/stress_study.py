"""Designs that can be built: results/stress (flapshell.optimize.designs.stress_study).

Per case the paper's thrust problem without a stress constraint and with the 80 MPa limit, the
max-efficiency problem, and for case 2 the thrust problem at 40, 80, 160 and 320 MPa (the
trade-off figure); tables.md, tradeoff.png, summary.json. At paper size this is 19
optimizations (hours on one worker per core: run it where there is time, --resume continues
it); --tradeoff-only runs the trade-off curve's 5 of them; --quick is the coarse pipeline
check (minutes).

    .venv/bin/python cases/stress_study.py [--quick] [--tradeoff-only] [--out results/stress] [--workers N] [--resume]
                                           [--config FILE] [--force-method M] [--induced-drag D]
                                           [--shedding S] [--shedding-fraction F]

The configuration flags are those of ``flapshell reproduce``; a resume with other settings
than the stored runs' is refused.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flapshell.cli.options import add_aero_options, base_config
from flapshell.config import ConfigError
from flapshell.optimize.designs import stress_study
from flapshell.parallel import Workers
from flapshell.runtime import available_cores, setup


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="coarse mesh, few steps and iterations")
    ap.add_argument("--max-iter", type=int, help="MMA iterations per run (default as reproduce)")
    ap.add_argument("--tradeoff-only", action="store_true",
                    help="only the trade-off case's thrust runs (unconstrained and at each limit)")
    ap.add_argument("--out", default="results/stress", help="output folder")
    ap.add_argument("--workers", type=int, default=available_cores(), help="pinned local processes")
    ap.add_argument("--resume", action="store_true", help="continue the runs in --out")
    ap.add_argument("--config", metavar="FILE", help="TOML file of base parameters (--quick coarsens it)")
    add_aero_options(ap)
    args = ap.parse_args(argv)
    try:
        cfg = base_config(args)
        setup()
        s = stress_study(args.out, quick=args.quick, max_iter=args.max_iter, resume=args.resume, cfg=cfg,
                         workers=Workers(args.workers), progress=print,
                         tradeoff_only=args.tradeoff_only)
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(Path(args.out, "tables.md").read_text())
    print(f"{len(s['rows'])} runs in {s['wall_time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
