"""MMA driver: evaluation loop, failed-evaluation handling, per-iteration checkpoints, resume.

The loop is the ask/tell pair of :mod:`flapshell.optimize.mma`: evaluate ``state.x``, call
:func:`~flapshell.optimize.mma.mma_update`, write the iteration to the checkpoint
(:mod:`flapshell.optimize.checkpoint`), continue from the returned state. A failed evaluation
steps back toward the last accepted design with a shorter move limit; the settings of these
rules are :class:`~flapshell.optimize.settings.RunSettings`.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from flapshell.io import atomic_write_bytes
from flapshell.optimize.checkpoint import (
    FORMAT,
    history_header,
    history_row,
    history_rows,
    iteration_files,
    last_intact_iteration,
    save_iteration,
    write_history,
)
from flapshell.optimize.mma import (
    MMAInfo,
    MMASettings,
    MMAState,
    mma_init,
    mma_update,
    scaled_violation,
    stopping_reason,
)
from flapshell.optimize.settings import (
    RunSettings,
    read_settings_file,
    resume_segments,
    settings_record,
)

logger = logging.getLogger(__name__)


class EvaluationFailed(Exception):
    """Raised by an ``evaluate`` callable when the design could not be evaluated.

    Example: the Newton iteration of the nonlinear structural solve diverged at a thin design.
    The driver steps back toward the last accepted design and shrinks the move limit.
    """


class OptimizationFailed(RuntimeError):
    """Raised by :func:`run_mma` when it gives up (too many consecutive failed evaluations)."""


@dataclass(frozen=True)
class MMAResult:
    """Outcome of :func:`run_mma`.

    ``x`` is the last evaluated (accepted) design, with its unscaled objective ``f0`` and
    constraints ``fval``; ``kkt`` its KKT residual (see
    :func:`flapshell.optimize.mma.kkt_residual`); ``iterations`` the number of completed
    iterations; ``converged``/``reason`` the stopping test (at ``max_iter`` without convergence,
    the reason says so); ``n_failed_total`` the failed
    evaluations of this call (a resumed run counts from its restart).
    """

    x: np.ndarray
    f0: float
    fval: np.ndarray
    kkt: float
    iterations: int
    converged: bool
    reason: str
    n_failed_total: int
    out_dir: Path


def _validate_inputs(x0, xmin, xmax) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x0 = np.array(x0, dtype=float).ravel()
    if x0.size == 0 or not np.all(np.isfinite(x0)):
        raise ValueError("x0 must be a non-empty finite vector")
    n = x0.size
    try:
        xmin = np.broadcast_to(np.asarray(xmin, dtype=float), (n,)).copy()
        xmax = np.broadcast_to(np.asarray(xmax, dtype=float), (n,)).copy()
    except ValueError:
        raise ValueError(f"xmin and xmax must be scalars or shape (n,) = ({n},)") from None
    # mma_init checks xmin < xmax and xmin <= x0 <= xmax with messages naming the parameter.
    return x0, xmin, xmax


def run_mma(evaluate: Callable, x0, xmin, xmax, settings: RunSettings, out_dir,
            resume: bool = False, change_settings: bool = False) -> MMAResult:
    """Run MMA to convergence, writing every completed iteration to ``out_dir``.

    Parameters
    ----------
    evaluate : callable
        ``evaluate(x) -> (f0, df0dx, fvals, dfdx)`` with ``x`` shape (n,), ``f0`` float,
        ``df0dx`` shape (n,), ``fvals`` shape (m,) (feasible when ``<= 0``), ``dfdx`` shape
        (m, n). It may raise :class:`EvaluationFailed`; any other exception (including
        ``KeyboardInterrupt``) propagates, leaving the completed iterations on disk.
    x0, xmin, xmax : array_like, shape (n,)
        Start design and bounds (bounds may be scalars); ``xmin < xmax``, ``xmin <= x0 <= xmax``.
    settings : RunSettings
    out_dir : path-like
        Run folder (created). Without ``resume`` it must not already hold iterations.
    resume : bool
        Continue from the last completed iteration in ``out_dir``; the resumed iterates equal
        those of an uninterrupted run bit for bit. ``x0`` must still be given (its shape is
        checked) but the design comes from the checkpoint (format
        :data:`~flapshell.optimize.checkpoint.FORMAT`; another format is refused).
    change_settings : bool
        On a resume, let ``settings`` differ from the stored ones (the bounds may not). They
        apply from the next iteration ``k`` on: its failure handling, MMA step and stopping
        test (the design evaluated at ``k`` is the last step's under the old settings).
        ``settings.json`` records each change as a segment ``{"from_iteration": k, ...}``
        (:func:`~flapshell.optimize.settings.settings_changes`); within a segment a resume is
        still bit for bit. A
        converged run is finished and does not resume, unless its last iterate fails the
        stopping test of the changed settings (e.g. ``f_tol = 0`` where it stopped on the
        objective change); then it continues from the stored state (its checkpoint keeps the
        flag and reason of its own settings).

    Returns
    -------
    MMAResult

    Raises
    ------
    ValueError
        On bad inputs (bounds, start design, settings, gradient shapes) or an inconsistent
        resume (other bounds; other settings without ``change_settings``; existing
        iterations without ``resume``).
    OptimizationFailed
        After ``settings.max_failures`` consecutive failed evaluations, or a failure of the
        very first evaluation (no accepted design to step back to).

    Notes
    -----
    Failed evaluation: with ``x_acc = state.xold1`` the last accepted design, the trial design
    becomes ``x_acc + step_back (x_trial - x_acc)`` and the move limit ``move * move_shrink``;
    each failure is logged at WARNING level and counted in the ``n_failed`` column of the
    iteration that finally succeeds. An iteration evaluated at the first try regrows a reduced
    move limit by ``move_regrow`` (up to ``mma.move``) before its step.
    """
    if not isinstance(settings, RunSettings):
        raise ValueError(f"settings must be a RunSettings, got {type(settings).__name__}")
    x0, xmin, xmax = _validate_inputs(x0, xmin, xmax)
    state = mma_init(x0, xmin, xmax, settings.mma)
    out_dir = Path(out_dir)
    (out_dir / "iterations").mkdir(parents=True, exist_ok=True)
    record = settings_record(settings)
    bounds = {"xmin": [float(v) for v in xmin], "xmax": [float(v) for v in xmax]}
    segments = [{"from_iteration": 0, **record}]
    existing = iteration_files(out_dir)
    rows: list[list[str]] = []
    prev: dict | None = None  # the arrays of the last completed iteration
    if resume:
        prev, damaged = last_intact_iteration(out_dir)
        n_done = int(prev["iteration"]) + 1 if prev is not None else 0
        for exc in damaged:
            logger.warning("resume: %s %s; it is skipped and the run continues from iteration %d",
                           exc.path, exc.problem, n_done)
        settings_path = out_dir / "settings.json"
        if settings_path.exists() or existing:  # written before the first iteration
            header, stored_bounds, stored_segments = read_settings_file(settings_path)
            if header["format"] != FORMAT:
                raise ValueError(
                    f"resume: {settings_path} is a checkpoint of format {header['format']}; this "
                    f"flapshell reads format {FORMAT} only: start the run again in another folder")
            if stored_bounds != bounds:
                raise ValueError(f"resume: the bounds xmin, xmax differ from those stored in {settings_path}")
            segments = resume_segments(stored_segments, record, n_done, change_settings, settings_path)
        if prev is not None:
            state = MMAState.from_arrays(
                {k[len("state_"):]: v for k, v in prev.items() if k.startswith("state_")})
            if state.x.size != x0.size:
                raise ValueError(
                    f"resume: checkpoint has n = {state.x.size} variables, x0 has {x0.size}")
            rows = history_rows(out_dir, n_done - 1)
            rows.append(history_row(prev))
            logger.info("resuming from iteration %d in %s", n_done - 1, out_dir)
            write_history(out_dir, history_header(np.atleast_1d(prev["fval"]).size), rows)
            if bool(prev["converged"]):
                if stopping_reason(settings.mma, float(prev["max_violation"]), float(prev["kkt"]),
                                   float(prev["stationarity"]), float(prev["rel_change"]),
                                   float(prev["step"])):
                    if len(segments) > 1 and segments[-1]["from_iteration"] == n_done:
                        logger.warning("resume: the run is finished (%s); the settings change "
                                       "is not applied", str(prev["reason"]))
                    return _result(prev, out_dir, 0)
                logger.warning(
                    "resume: iteration %d met the stopping rule of the stored settings (%s) "
                    "but not that of the changed ones; continuing", int(prev["iteration"]),
                    str(prev["reason"]))
    elif existing:
        raise ValueError(f"out_dir {out_dir} already holds iterations; pass resume=True")
    atomic_write_bytes(out_dir / "settings.json", json.dumps(
        {"format": FORMAT, **bounds, "segments": segments}, indent=1).encode())

    n_failed_total = 0
    info: MMAInfo | None = None
    while state.iteration < settings.max_iter:
        n_failed = 0
        while True:
            try:
                f0, df0dx, fval, dfdx = evaluate(state.x.copy())
                break
            except EvaluationFailed as exc:
                n_failed += 1
                n_failed_total += 1
                if state.iteration == 0:
                    raise OptimizationFailed(
                        f"evaluation of the start design failed ({exc}); no accepted design "
                        "to step back to") from exc
                if n_failed >= settings.max_failures:
                    raise OptimizationFailed(
                        f"iteration {state.iteration}: {n_failed} consecutive failed "
                        f"evaluations (max_failures = {settings.max_failures}); last: {exc}"
                    ) from exc
                x_acc = state.xold1
                x_trial = x_acc + settings.step_back * (state.x - x_acc)
                move = state.move * settings.move_shrink
                logger.warning(
                    "iteration %d: evaluation failed (%s); failure %d of %d allowed: stepping "
                    "back to %.3g of the step from the last accepted design, move limit "
                    "%.3g -> %.3g", state.iteration, exc, n_failed, settings.max_failures,
                    settings.step_back, state.move, move,
                )
                state = replace(state, x=x_trial, move=move)
        if (n_failed == 0 and settings.move_adapt and prev is not None
                and _worse(f0, fval, prev, settings.mma, settings.move_adapt_tol)):
            move = state.move * settings.move_shrink
            logger.info("iteration %d: objective %.10g worse than %.10g at a feasible pair, move "
                        "limit %.3g -> %.3g", state.iteration, f0, float(prev["f0"]),
                        state.move, move)
            state = replace(state, move=move)
        elif n_failed == 0 and state.move < settings.mma.move and settings.move_regrow > 1.0:
            move = min(settings.mma.move, state.move * settings.move_regrow)
            logger.info("iteration %d: move limit %.3g -> %.3g (evaluated at the first try)",
                        state.iteration, state.move, move)
            state = replace(state, move=move)
        new_state, info = mma_update(state, f0, df0dx, fval, dfdx, (xmin, xmax), settings.mma)
        rec = {
            "iteration": np.asarray(state.iteration), "x": state.x,
            "f0": np.asarray(info.objective), "df0dx": np.asarray(df0dx, dtype=float),
            "fval": info.constraints,
            "dfdx": np.asarray(dfdx, dtype=float).reshape(info.constraints.size, -1),
            "kkt": np.asarray(info.kkt), "stationarity": np.asarray(info.stationarity),
            "rel_change": np.asarray(info.rel_change),
            "step": np.asarray(info.step), "max_violation": np.asarray(info.max_violation),
            "n_failed": np.asarray(n_failed), "converged": np.asarray(info.converged),
            "reason": np.asarray(info.reason),
            "low": new_state.low, "upp": new_state.upp, "move": np.asarray(new_state.move),
            "subproblem_residual": np.asarray(info.subproblem.residual),
            "subproblem_converged": np.asarray(info.subproblem.converged),
        }
        rec.update({f"state_{k}": v for k, v in new_state.to_arrays().items()})
        save_iteration(out_dir, rec)
        rows.append(history_row(rec))
        write_history(out_dir, history_header(info.constraints.size), rows)
        prev = rec
        logger.info(
            "iteration %d: f0 = %.10g, max violation = %.3e, kkt = %.3e (best multipliers "
            "%.3e), change = %.3e%s", state.iteration, info.objective, info.max_violation,
            info.kkt, info.stationarity, info.rel_change,
            f" ({n_failed} failed evaluations)" if n_failed else "",
        )
        if info.converged:
            logger.info("converged at iteration %d: %s", state.iteration, info.reason)
            return _result(rec, out_dir, n_failed_total)
        state = new_state
    logger.warning("stopped at max_iter = %d without convergence", settings.max_iter)
    if prev is None:
        raise ValueError(f"max_iter = {settings.max_iter} leaves nothing to run in {out_dir}")
    return replace(_result(prev, out_dir, n_failed_total),
                   reason=f"max_iter = {settings.max_iter} reached without meeting the stopping rule")


def _worse(f0: float, fval, prev: dict, mma: MMASettings, tol: float = 0.0) -> bool:
    """True when ``f0`` exceeds the previous record's objective by more than ``tol`` times its
    magnitude and both iterates are feasible.
    """
    f_prev = float(prev["f0"])
    return (f0 > f_prev + tol * abs(f_prev) and scaled_violation(fval, mma) <= mma.feas_tol
            and float(prev["max_violation"]) <= mma.feas_tol)


def _result(rec: dict, out_dir: Path, n_failed_total: int) -> MMAResult:
    return MMAResult(
        x=np.array(rec["x"]), f0=float(rec["f0"]), fval=np.array(rec["fval"]),
        kkt=float(rec["kkt"]), iterations=int(rec["iteration"]) + 1,
        converged=bool(rec["converged"]), reason=str(rec["reason"]),
        n_failed_total=n_failed_total, out_dir=out_dir,
    )
