"""Optimization: a caller-driven MMA (:mod:`.mma`) and a checkpointing driver (:mod:`.driver`).

See ``docs/optimize.md`` for the formulation, tolerances and checkpoint format.
"""

from .driver import (
    EvaluationFailed, MMAResult, OptimizationFailed, RunSettings, load_iteration, read_history,
    run_mma, settings_changes, stored_settings,
)
from .mma import (
    MMAInfo, MMASettings, MMAState, SubproblemResult, kkt_residual, mma_init, mma_update,
    solve_subproblem, stationarity_residual, stopping_reason,
)

__all__ = [
    "EvaluationFailed", "MMAInfo", "MMAResult", "MMASettings", "MMAState", "OptimizationFailed",
    "RunSettings", "SubproblemResult", "kkt_residual", "load_iteration", "mma_init", "mma_update",
    "read_history", "run_mma", "settings_changes", "solve_subproblem", "stationarity_residual",
    "stopping_reason", "stored_settings",
]
