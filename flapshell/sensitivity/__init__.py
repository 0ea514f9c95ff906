"""Design sensitivities of the coupled flapping-wing run with respect to element thickness.

:func:`evaluate` runs the forward simulation and the discrete adjoint and returns the values
and gradients of CT_ave, CP_ave, CL_ave, eta, mass and the stress aggregate, in two halves
for callers that want the values first (:func:`forward_run`, then :func:`design_gradients`
over the same run); :func:`direct_derivatives` is the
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
from flapshell.sensitivity.evaluate import (
    FUNCTIONS,
    SOLVE_FAILURES,
    Evaluation,
    ForwardRun,
    design_gradients,
    evaluate,
    forward_run,
    mass_and_gradient,
)
from flapshell.sensitivity.linearization import AdjointConvergenceError

__all__ = [
    "AdjointConvergenceError", "Evaluation", "FUNCTIONS", "ForwardRun", "SOLVE_FAILURES", "SweepReport",
    "adjoint_gradients", "design_gradients", "direct_derivatives", "evaluate", "forward_run", "mass_and_gradient",
    "objective_weights", "step_relations",
]
