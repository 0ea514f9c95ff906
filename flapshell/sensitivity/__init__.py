"""Design sensitivities of the coupled flapping-wing run with respect to element thickness.

:func:`evaluate` runs the forward simulation and the discrete adjoint and returns the values
and gradients of CT_ave, CP_ave, CL_ave, eta and mass; :func:`direct_derivatives` is the
direct (forward-mode) method for checks. Modules: ``relations`` (the step's relations in
JAX), ``linearization`` (one converged step's tangent and transpose maps), ``adjoint`` (the
sweeps over the time history), ``evaluate`` (values and gradients of one design).
"""

from flapshell.sensitivity.adjoint import (
    SweepReport,
    adjoint_gradients,
    direct_derivatives,
    objective_weights,
    step_relations,
)
from flapshell.sensitivity.evaluate import FUNCTIONS, SOLVE_FAILURES, Evaluation, evaluate, mass_and_gradient
from flapshell.sensitivity.linearization import AdjointConvergenceError

__all__ = [
    "AdjointConvergenceError", "Evaluation", "FUNCTIONS", "SOLVE_FAILURES", "SweepReport", "adjoint_gradients",
    "direct_derivatives", "evaluate", "mass_and_gradient", "objective_weights", "step_relations",
]
