"""Implicit aeroelastic coupling of the shell and the vortex lattice (paper section 2, Fig. 2).

``step`` (one implicit time step: predictor, sub-iterations, Newton with retries), ``march``
(the time march that stores every converged step), ``summaries`` (power breakdown, cycle
averages, peak stress of a run).
"""

from flapshell.coupling.march import CoupledResult, CoupledStep, simulate_coupled
from flapshell.coupling.step import CouplingConvergenceError, WarmStart, wing_inertial
from flapshell.coupling.summaries import (
    coefficient_summary,
    coupled_histories,
    input_power_from_reactions,
    von_mises_summary,
)

__all__ = [
    "CoupledResult", "CoupledStep", "CouplingConvergenceError", "WarmStart", "coefficient_summary",
    "coupled_histories", "input_power_from_reactions", "simulate_coupled", "von_mises_summary",
    "wing_inertial",
]
