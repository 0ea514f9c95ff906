"""Design sensitivities of the coupled flapping-wing run with respect to element thickness.

:func:`evaluate` runs the forward simulation and the discrete adjoint and returns the values
and gradients of CT_ave, CP_ave, CL_ave, eta and mass; :func:`direct_derivatives` is the
direct (forward-mode) method for checks. See :mod:`.adjoint` and :mod:`.timestep`.
"""

from .adjoint import (
    FUNCTIONS, SOLVE_FAILURES, Evaluation, SweepReport, adjoint_gradients, direct_derivatives, evaluate, mass_and_gradient,
    objective_weights,
)
from .timestep import AdjointConvergenceError

__all__ = ["AdjointConvergenceError", "FUNCTIONS", "SOLVE_FAILURES", "Evaluation", "SweepReport", "adjoint_gradients", "direct_derivatives", "evaluate",
           "mass_and_gradient", "objective_weights"]
