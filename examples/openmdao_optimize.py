"""Maximize the thrust of a coarse flexible wing with OpenMDAO, at no more than the uniform mass.

The paper's problem (28) (Stanford & Beran 2013; ``flapshell optimize --problem max-thrust``
solves it with flapshell's own MMA driver) posed as an OpenMDAO problem on a coarse lattice::

    maximize CT_ave(h)  s.t.  mass(h) <= mass0,  x_min <= h_e <= x_max,

with ``mass0`` the mass of the uniform 0.5 mm wing and the element bounds of the paper's
Table 2 (0.3 mm to 2 mm for case 1). :class:`flapshell.openmdao.FlapshellComponent` gives the
values and their adjoint partials, SciPy's SLSQP takes a few iterations, and an
``om.SqliteRecorder`` keeps every driver case in ``DIR/cases.sql``::

    .venv/bin/python examples/openmdao_optimize.py --out results/openmdao --max-iter 3

Read the history back with ``om.CaseReader("results/openmdao/cases.sql")`` (docs/openmdao.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import openmdao.api as om

from flapshell.config import Config, with_overrides
from flapshell.openmdao import FlapshellComponent
from flapshell.optimize.problems import PROBLEMS, uniform_mass

#: the recorder's file inside the output folder
CASES_FILE = "cases.sql"


def parse_args(argv=None) -> argparse.Namespace:
    """The command line: output folder, iterations and the (coarse) size of the case."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True, help="output folder (created): the recorder's cases.sql")
    p.add_argument("--max-iter", type=int, default=3, help="SLSQP iterations (default 3)")
    p.add_argument("--case", type=int, default=1, choices=(1, 2, 3, 4), help="clamped-boundary case")
    p.add_argument("--n-span", type=int, default=8, help="panels along the span (the paper's: 16)")
    p.add_argument("--n-chord", type=int, default=4, help="panels along the chord (the paper's: 8)")
    p.add_argument("--steps-per-cycle", type=int, default=20, help="time steps per flapping cycle")
    p.add_argument("--cycles", type=int, default=2, help="flapping cycles (the last one is averaged)")
    p.add_argument("--solver-tol", type=float, default=1e-10,
                   help="Newton and coupling tolerance (tight: the gradient is that of the converged equations)")
    args = p.parse_args(argv)
    if args.max_iter < 1:
        p.error(f"--max-iter {args.max_iter}: at least 1")
    return args


def build_problem(cfg: Config, out: Path, max_iter: int) -> tuple[om.Problem, FlapshellComponent, float]:
    """The OpenMDAO problem of the thrust maximization, its flapshell component and the mass
    limit ``mass0`` (kg).
    """
    # the paper's bounds for this case (Table 2), in mm, and the mass of the uniform design
    lo_mm, hi_mm = PROBLEMS["max-thrust"].bounds_mm(cfg.case)
    mass0 = uniform_mass(cfg)

    # reports off, and anything OpenMDAO writes goes below the output folder
    prob = om.Problem(reports=False, work_dir=str(out))
    # CT (the objective) and mass (the constraint) only: the adjoint sweeps for CT alone
    wing = prob.model.add_subsystem("wing", FlapshellComponent(cfg=cfg, outputs=("CT", "mass")), promotes=["*"])

    # thickness in m, seen by SLSQP in mm (ref = 1e-3): O(1) variables, as in flapshell's MMA
    prob.model.add_design_var("thickness", lower=lo_mm * 1e-3, upper=hi_mm * 1e-3, ref=1e-3)
    # maximize CT: minimize -CT (CT is O(0.1-1), no further scaling)
    prob.model.add_objective("CT", scaler=-1.0)
    # mass <= mass0, seen as mass / mass0 <= 1
    prob.model.add_constraint("mass", upper=mass0, ref=mass0)

    prob.driver = om.ScipyOptimizeDriver(optimizer="SLSQP", maxiter=max_iter, tol=1e-8, disp=True)
    # every driver iteration: design variables, objective, constraint
    prob.driver.add_recorder(om.SqliteRecorder(str(out / CASES_FILE)))
    prob.driver.recording_options["record_desvars"] = True
    prob.driver.recording_options["record_objectives"] = True
    prob.driver.recording_options["record_constraints"] = True
    prob.setup()
    return prob, wing, mass0


def main(argv=None) -> dict:
    """Run the optimization of the command line ``argv``; the start and final C_T and mass,
    the recorder's path and the forward and adjoint counts of the component.
    """
    args = parse_args(argv)
    cfg = with_overrides(Config(), case=args.case, wing={"n_span": args.n_span, "n_chord": args.n_chord},
                         time={"steps_per_cycle": args.steps_per_cycle, "n_cycles": args.cycles},
                         solver={"newton_tol": args.solver_tol, "coupling_tol": args.solver_tol})
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    prob, wing, mass0 = build_problem(cfg, out, args.max_iter)

    # the uniform start: one forward run, kept by the component for the first partials
    prob.run_model()
    start = {"CT": float(prob.get_val("CT")[0]), "mass": float(prob.get_val("mass")[0])}
    print(f"start: CT = {start['CT']:.6f}, mass = {start['mass'] * 1e3:.6f} g (limit {mass0 * 1e3:.6f} g)")

    prob.run_driver()
    final = {"CT": float(prob.get_val("CT")[0]), "mass": float(prob.get_val("mass")[0])}
    h = prob.get_val("thickness")
    print(f"final: CT = {final['CT']:.6f} ({final['CT'] / start['CT'] - 1:+.2%}), "
          f"mass = {final['mass'] * 1e3:.6f} g, thickness {h.min() * 1e3:.3f}-{h.max() * 1e3:.3f} mm")
    stats = wing.stats
    print(f"{stats['forward_runs']} forward runs ({stats['forward_time']:.1f} s), "
          f"{stats['gradient_sweeps']} adjoint sweeps ({stats['adjoint_time']:.1f} s); "
          f"cases in {out / CASES_FILE}")
    prob.cleanup()
    return {"start": start, "final": final, "mass0": mass0, "thickness": np.array(h),
            "cases": out / CASES_FILE, "stats": dict(stats)}


if __name__ == "__main__":
    main()
