"""A flexible wing and its VTK time series for ParaView.

The aeroelastic run of the paper's case 1 (root clamped, uniform 0.5 mm carbon-fibre shell):
the corotational shell and the vortex lattice sub-iterated to convergence at every step.
``vtk=True`` adds a ParaView time series of the deformed wing (thickness, pressure jump) and
of the wake (ring circulation) to the results folder's ``vtk/``; open ``series_wing.pvd`` and
``series_wake.pvd`` in ParaView and press play.

    python examples/flexible_vtk.py --out results/examples/flexible
    python examples/flexible_vtk.py --quick     # a coarse mesh and few steps (seconds)
"""

import argparse
from pathlib import Path

from flapshell.config import Config, with_overrides
from flapshell.mesh import wing_mesh
from flapshell.runs import run_flexible

QUICK = {"wing": {"n_span": 4, "n_chord": 2}, "time": {"n_cycles": 2, "steps_per_cycle": 12}}


def main(argv=None) -> dict:
    """Run the flexible wing with VTK output; the run's summary."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/examples/flexible", help="results folder")
    ap.add_argument("--case", type=int, default=1, choices=(1, 2, 3, 4), help="clamped-boundary case")
    ap.add_argument("--quick", action="store_true", help="coarse mesh and few steps")
    args = ap.parse_args(argv)

    cfg = with_overrides(Config(), case=args.case)
    if args.quick:
        cfg = with_overrides(cfg, **QUICK)

    # One thickness per triangle (m): here thicker at the root, thinner at the tip.
    mesh = wing_mesh(cfg.wing)
    y = mesh.element_centroids()[:, 1] / cfg.wing.length
    thickness = 0.6e-3 - 0.2e-3 * y          # 0.6 mm at the root to 0.4 mm at the tip

    res = run_flexible(cfg, out=args.out, thickness=thickness, vtk=True)
    s = res.summary
    print(f"C_T = {s['CT_ave']:.4f}, C_P = {s['CP_ave']:.4f} (input power), eta = {s['eta']:.3f}")
    print(f"mass of both wings {s['mass_kg'] * 1e3:.2f} g, wingtip deflection up to "
          f"{s['tip_w_max_chords']:.2f} chords, peak von Mises stress "
          f"{s['max_von_mises_last_cycle_Pa'] / 1e6:.1f} MPa in the last cycle")
    vtk = Path(args.out) / "vtk"
    frames = sorted(vtk.glob("wing_*.vtu"))
    print(f"{len(frames)} wing frames in {vtk}: open series_wing.pvd and series_wake.pvd in ParaView")
    return s


if __name__ == "__main__":
    main()
