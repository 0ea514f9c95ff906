"""In-vacuo flapping driver (paper section 4 wing, inertial loads only)."""

import dataclasses

import numpy as np
import pytest

from flapshell.config import Config, TimeConfig
from flapshell.structure.flapping import simulate_in_vacuo, wing_model


def test_bad_case_raises():
    with pytest.raises(ValueError, match="case"):
        wing_model(Config(), case=5)


@pytest.mark.slow
def test_short_run_quasi_static_estimate():
    """First 10 steps of the in-vacuo case 1: the flap is far below the first bending frequency
    (~270 rad/s vs 40 rad/s), so the tip deflection stays of the order of the quasi-static
    beam estimate of the Euler load rho t c beta_dd (r0 l^4/8 + 11 l^5/120) / EI (< 10 mm),
    and the body-frame response is finite, with few Newton iterations.
    """
    cfg = dataclasses.replace(Config(), time=TimeConfig(steps_per_cycle=50, n_cycles=1))
    res = simulate_in_vacuo(dataclasses.replace(cfg, time=TimeConfig(steps_per_cycle=50, n_cycles=1)))
    assert res.u.shape == (51, 153, 6)
    assert np.all(np.isfinite(res.u))
    assert 1e-3 < res.peak_tip_w < 1e-2
    assert np.max(res.newton_iterations) <= 8
    assert np.all(res.u[:, wing_model(cfg).clamped_dofs // 6, :] == 0.0)
