"""Geometrically nonlinear corotational triangular shell (6 DOF per node), pure-JAX kernels.

Modules: ``elements`` (Allman membrane + DKT bending, mass), ``corotational`` (EICR element
force, rotation maps), ``assembly`` (vmapped forces / AD tangents, sparse pattern, Q map),
``rotating`` (flapping-frame inertial loads), ``model`` (``ShellModel``), ``residuals`` (the
equations of motion and the generalized-alpha step residual, with their compiled tangents),
``newton`` (Newton settings, factorization, failure), ``statics`` (load-stepped Newton),
``dynamics`` (generalized-alpha time stepping), ``outputs`` (energies, von Mises),
``flapping`` (the paper's wing and its in-vacuo run), ``plates`` (rectangular test meshes).
Import has no side effects; drivers call :func:`flapshell.runtime.setup` before computing.
"""

from flapshell.structure.dynamics import DynamicState, gen_alpha_step, initial_state, simulate
from flapshell.structure.model import ShellMaterial, ShellModel, node_dofs
from flapshell.structure.newton import NewtonConvergenceError, NewtonSettings
from flapshell.structure.residuals import gen_alpha_parameters, gen_alpha_residual, motion_residual
from flapshell.structure.statics import linear_static, solve_static

__all__ = [
    "DynamicState",
    "NewtonConvergenceError",
    "NewtonSettings",
    "ShellMaterial",
    "ShellModel",
    "gen_alpha_parameters",
    "gen_alpha_residual",
    "gen_alpha_step",
    "initial_state",
    "linear_static",
    "motion_residual",
    "node_dofs",
    "simulate",
    "solve_static",
]
