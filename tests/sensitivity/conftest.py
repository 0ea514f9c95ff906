"""A coarse coupled run shared by the sensitivity tests (2 x 4 panels, one 20-step cycle)."""

import numpy as np
import pytest

from flapshell.config import PAPER_RUNS_AERO, Config, with_overrides
from flapshell.coupling import simulate_coupled
from flapshell.sensitivity import step_relations


def coarse_config(**solver):
    """2 x 4 panels (16 triangles), one cycle of 20 steps, tight solver tolerances (the
    finite-difference checks need the forward run converged well below the FD step effect), in
    the vortex lattice of results/paper (PAPER_RUNS_AERO: quarter-panel shedding, streamwise
    induced drag). The package's defaults and each option on its own are checked by their own
    tests (``default_lattice_config``, the step-fraction and free-vorticity tests).
    """
    return with_overrides(Config(), wing={"n_chord": 2, "n_span": 4}, time={"n_cycles": 1, "steps_per_cycle": 20},
                          solver={"newton_tol": 1e-12, "coupling_tol": 1e-12, **solver}, aero=PAPER_RUNS_AERO)


def default_lattice_config():
    """:func:`coarse_config` with the package's vortex-lattice defaults (step-fraction shedding,
    free-vorticity induced drag).
    """
    defaults = Config().aero
    return with_overrides(coarse_config(), aero={"shedding": defaults.shedding, "induced_drag": defaults.induced_drag})


def coarse_thickness(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return 8e-4 * (1.0 + 0.2 * rng.standard_normal(16))


@pytest.fixture(scope="session")
def coarse_run():
    return stored_run(coarse_config())


def stored_run(cfg):
    """The coupled run of ``cfg`` at :func:`coarse_thickness` and its step relations."""
    run = simulate_coupled(cfg, thickness=coarse_thickness())
    return {"run": run, "relations": step_relations(run)}


@pytest.fixture(scope="session")
def direction():
    """The seeded direction of the gradient checks, |d_e| ~ 1e-4 m on the 16 elements."""
    return 1e-4 * np.random.default_rng(3).standard_normal(16)


def kutta_joukowski_config():
    """:func:`coarse_config` with the Kutta-Joukowski loads."""
    return with_overrides(coarse_config(), aero={"force_method": "kutta-joukowski"})


@pytest.fixture(scope="session")
def coarse_run_kj():
    return stored_run(kutta_joukowski_config())


def free_vorticity_config():
    """:func:`coarse_config` with the pressure method's induced drag from all the free vorticity."""
    return with_overrides(coarse_config(), aero={"induced_drag": "free-vorticity"})


@pytest.fixture(scope="session")
def coarse_run_fv():
    return stored_run(free_vorticity_config())
