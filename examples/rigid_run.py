"""A rigid flapping wing: the paper's wing, aerodynamics only, and its force histories.

The rigid wing flaps with the paper's motion (Eq. 26: beta(t) = beta_m (1 - exp(beta_o t^2))
sin(omega t), 45 degrees amplitude, 40 rad/s, 5 m/s free stream). The vortex lattice alone
gives the lift, thrust and aerodynamic power; ``run_rigid`` writes the same results folder as
``flapshell simulate --rigid``.

    python examples/rigid_run.py --out results/examples/rigid
    python examples/rigid_run.py --quick        # a coarse lattice and few steps (seconds)
"""

import argparse
from pathlib import Path

from matplotlib.figure import Figure

from flapshell.config import Config, with_overrides
from flapshell.runs import run_rigid

#: the coarse settings of --quick: 4 x 2 panels, 2 cycles of 12 steps
QUICK = {"wing": {"n_span": 4, "n_chord": 2}, "time": {"n_cycles": 2, "steps_per_cycle": 12}}


def main(argv=None) -> dict:
    """Run the rigid wing, draw C_L and C_T against t/T; the run's summary."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/examples/rigid", help="results folder")
    ap.add_argument("--quick", action="store_true", help="coarse lattice and few steps")
    args = ap.parse_args(argv)

    # The paper's parameters (Table 1); any field can be replaced, e.g. the frequency:
    cfg = Config()
    if args.quick:
        cfg = with_overrides(cfg, **QUICK)
    res = run_rigid(cfg, out=args.out)   # summary.json, history.csv, figures in args.out

    # The coefficients of paper Eq. (27), averaged over the last (periodic) cycle:
    s = res.summary
    print(f"C_T = {s['CT_ave']:.4f}, C_P = {s['CP_ave']:.4f}, eta = {s['eta']:.3f}, "
          f"C_L = {s['CL_ave']:.2e} (zero on average for a symmetric stroke)")

    # The history has one entry per time step: draw the last cycle's C_L and C_T.
    h, n = res.history, cfg.time.steps_per_cycle
    fig = Figure(figsize=(6, 3.2), layout="constrained")
    ax = fig.subplots()
    for key in ("CL", "CT"):
        ax.plot(h["t_over_T"][-n:], h[key][-n:], label=key)
    ax.set_xlabel("t / T")
    ax.set_ylabel("coefficient")
    ax.legend()
    path = Path(args.out) / "example_last_cycle.png"
    fig.savefig(path, dpi=110)
    print(f"results in {args.out}, the last cycle drawn in {path}")
    return s


if __name__ == "__main__":
    main()
