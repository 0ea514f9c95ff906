"""Total derivative on the paper case (slow): adjoint . d against a central finite difference.

Paper wing, 16 x 8 panels (256 elements), 200 steps (4 cycles), case 1, uniform 0.5 mm, each
force method;
d a seeded random direction with |d_e| ~ 1e-4 m, thickness +/- 1e-3 d; forward runs converged
to 1e-10 (Newton and sub-iterations). Required agreement: 1e-4 relative. A second test does
the same at an ill-conditioned thin-root design of case 2 (tests/data), along one element.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from flapshell.config import with_overrides
from flapshell.io import read_thickness
from flapshell.sensitivity import evaluate
from flapshell.verification.sensitivity import fd_check, paper_config


@pytest.mark.slow
@pytest.mark.parametrize("force_method", ["pressure", "kutta-joukowski"])
def test_paper_case_gradient_matches_finite_difference(force_method):
    cfg = with_overrides(paper_config(), aero={"force_method": force_method})
    r = fd_check(cfg, np.full(256, cfg.material.thickness), seed=11, functions=("CT", "CP"))
    for f in ("CT", "CP"):
        assert r[f]["adjoint"] == pytest.approx(r[f]["fd"], rel=1e-4), (f, r[f])


THIN_ROOT = Path(__file__).resolve().parents[1] / "data" / "case2_max_thrust_iter63_thickness.csv"


@pytest.mark.slow
def test_gradient_at_a_thin_root_design_matches_finite_differences():
    """Case 2, the design of iteration 63 of the paper-size thrust run (results/paper-2026-12-15; a
    flapshell design, used here only as the point of the check): root elements at 0.3 mm, where
    the shell's Newton matrix has a condition number near 2e11. Converged to the default
    solver tolerance 1e-6 there, the adjoint gave dCT/dt_32 = -146.3 per m, twice the finite
    difference (docs/optimize.md, "Gradient outliers"). Converged to 1e-10 (paper_config), the
    adjoint must match a central difference of the forward runs, +-2e-8 m on element 32, to
    1e-3 relative.
    """
    cfg = replace(paper_config(), case=2)
    thickness = read_thickness(THIN_ROOT, 256)
    assert thickness.min() == pytest.approx(0.3e-3, rel=1e-6)
    ev = evaluate(cfg, thickness, case=2, functions=("CT",))
    e = np.zeros(256)
    e[32] = 2e-8
    ct_p = evaluate(cfg, thickness + e, case=2, functions=()).values["CT"]
    ct_m = evaluate(cfg, thickness - e, case=2, functions=()).values["CT"]
    fd = (ct_p - ct_m) / 4e-8
    assert ev.gradients["CT"][32] == pytest.approx(fd, rel=1e-3), (ev.gradients["CT"][32], fd)
