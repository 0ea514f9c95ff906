"""Total derivative on the paper case (slow): adjoint . d against a central finite difference.

Paper wing, 16 x 8 panels (256 elements), 200 steps (4 cycles), case 1, uniform 0.5 mm;
d a seeded random direction with |d_e| ~ 1e-4 m, thickness +/- 1e-3 d; forward runs converged
to 1e-10 (Newton and sub-iterations). Required agreement: 1e-4 relative.
"""

import numpy as np
import pytest

from flapshell.verification.sensitivity import fd_check, paper_config


@pytest.mark.slow
def test_paper_case_gradient_matches_finite_difference():
    cfg = paper_config()
    r = fd_check(cfg, np.full(256, cfg.material.thickness), seed=11, functions=("CT", "CP"))
    for f in ("CT", "CP"):
        assert r[f]["adjoint"] == pytest.approx(r[f]["fd"], rel=1e-4), (f, r[f])
