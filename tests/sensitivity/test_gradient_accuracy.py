"""The optimizer's gradients at a thin-root design, warm or cold, against a tightly converged reference (slow).

The design is iterate 33 of flapshell's paper-size case-2 thrust optimization (results/paper,
checkpoint/iterations/iter_0033.npz of git commit 162906b; tests/data), where the
gradients of its evaluations at the solver tolerances then in use were several times off:
its root elements sit at the lower bound 0.3 mm, and the shell's Newton matrix is badly
conditioned there. An evaluation at the optimizer's tolerances (GRADIENT_SOLVER_TOL for
Newton, COUPLING_TOL_RATIO of it for the coupling; adjoint ADJOINT_TOL), cold and warm-started
from the trajectory of iterate 32 as the optimizer does, must give the gradients of C_T and
C_P of a run converged to 1e-12 (adjoint 1e-10) to 1e-4 relative, max-norm over the elements.
"""

from pathlib import Path

import numpy as np
import pytest

from flapshell.config import PAPER_RUNS_AERO, Config, with_overrides
from flapshell.io import read_thickness
from flapshell.optimize.evaluator import default_evaluate, tolerance_schedule, with_tolerances
from flapshell.sensitivity import evaluate

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.mark.slow
def test_gradients_at_a_thin_root_design_warm_or_cold():
    base = with_overrides(Config(), case=2, aero=PAPER_RUNS_AERO)  # the settings of results/paper
    x32 = read_thickness(DATA / "case2_max_thrust_iter032_thickness.csv", 256)
    x33 = read_thickness(DATA / "case2_max_thrust_iter033_thickness.csv", 256)
    assert x33.min() == pytest.approx(0.3e-3, rel=1e-6)
    ref = evaluate(with_overrides(base, solver={"newton_tol": 1e-12, "coupling_tol": 1e-12}), x33,
                   functions=("CT", "CP"), tol=1e-10)
    cfg = with_tolerances(base, tolerance_schedule(base, None, 0, None)[0])
    assert (cfg.solver.newton_tol, cfg.solver.coupling_tol) == (1e-8, 1e-10)
    run = default_evaluate()
    cold = run(cfg, x33, functions=("CT", "CP"))
    warm = run(cfg, x33, functions=("CT", "CP"), warm_start=run(cfg, x32, functions=()).warm_start)
    for name, ev in (("cold", cold), ("warm", warm)):
        for f in ("CT", "CP"):
            g, r = ev.gradients[f], ref.gradients[f]
            err = np.abs(g - r).max() / np.abs(r).max()
            assert err < 1e-4, (name, f, err)
            assert ev.values[f] == pytest.approx(ref.values[f], rel=1e-8), (name, f)
