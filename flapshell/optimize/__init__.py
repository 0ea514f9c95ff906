"""Optimization: a caller-driven MMA and the paper's thickness-optimization problems.

Modules, bottom up: ``mma`` (the method of moving asymptotes, ask/tell), ``settings`` (driver
settings and their record), ``checkpoint`` (the per-iteration files of a run), ``driver``
(the MMA loop with failed-evaluation handling and resume), ``problems`` (the paper's problems
and tables, their scaling), ``baseline`` (the uniform design's run), ``evaluator`` (the
evaluate(x) of a problem, with warm starts), ``report`` (a run's summary and tables),
``case`` (one optimization, end to end), ``paper_report`` (Tables 2 and 3 and the paper's
findings), ``reproduce`` (the eight optimizations), ``figures``. See ``docs/optimize.md``.
"""

from flapshell.optimize.driver import EvaluationFailed, MMAResult, OptimizationFailed, run_mma
from flapshell.optimize.mma import (
    MMAInfo,
    MMASettings,
    MMAState,
    SubproblemResult,
    kkt_residual,
    mma_init,
    mma_update,
    solve_subproblem,
    stationarity_residual,
    stopping_reason,
)
from flapshell.optimize.settings import RunSettings, settings_changes, stored_settings

__all__ = [
    "EvaluationFailed", "MMAInfo", "MMAResult", "MMASettings", "MMAState", "OptimizationFailed",
    "RunSettings", "SubproblemResult", "kkt_residual", "mma_init", "mma_update", "run_mma",
    "settings_changes", "solve_subproblem", "stationarity_residual", "stopping_reason",
    "stored_settings",
]
