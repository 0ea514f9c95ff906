"""Design gradients: how thrust and power change with the thickness of every element.

One forward run and one adjoint sweep per function give d C_T / d h_e and d C_P / d h_e for
every element e at once (paper section 3, Fig. 7); ``run_gradient`` writes them as
``gradient.csv`` and draws the maps. A finite-difference check along a random direction
(``check_fd=1``) confirms them: its forward runs are converged tightly, so that the difference
measures the gradient and not the solver.

    python examples/gradient_map.py --out results/examples/gradient
    python examples/gradient_map.py --quick     # a coarse mesh and few steps (seconds)
"""

import argparse

import numpy as np

from flapshell.config import Config, with_overrides
from flapshell.runs import run_gradient

QUICK = {"wing": {"n_span": 4, "n_chord": 2}, "time": {"n_cycles": 2, "steps_per_cycle": 12}}


def main(argv=None) -> dict:
    """Gradients of C_T and C_P with a finite-difference check; the summary."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/examples/gradient", help="results folder")
    ap.add_argument("--quick", action="store_true", help="coarse mesh and few steps")
    args = ap.parse_args(argv)

    cfg = Config()
    if args.quick:
        cfg = with_overrides(cfg, **QUICK)
    s = run_gradient(cfg, out=args.out, functions=("CT", "CP"), check_fd=1)

    g = s["gradients"]
    for f in ("CT", "CP"):
        print(f"{f} = {s['values'][f]:.5f}; d{f}/dh from {g[f].min():+.3g} to {g[f].max():+.3g} per m "
              f"(thicker where positive: {np.mean(g[f] > 0):.0%} of the elements)")
    for f, row in s["finite_difference_check"]["directions"][0].items():
        if isinstance(row, dict):
            print(f"check of d{f}: adjoint {row['adjoint']:+.6e}, finite difference "
                  f"{row['finite_difference']:+.6e}, relative error {row['relative_error']:.1e}")
    print(f"forward {s['forward_time_s']:.1f} s, adjoint {s['adjoint_time_s']:.1f} s; maps in {args.out}")
    return s


if __name__ == "__main__":
    main()
