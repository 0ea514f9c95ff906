"""MMA driver: evaluation loop, failed-evaluation handling, per-iteration checkpoints, resume.

The loop is the ask/tell pair of :mod:`flapshell.optimize.mma`: evaluate ``state.x``, call
:func:`~flapshell.optimize.mma.mma_update`, write the iteration to disk, continue from the
returned state.

Checkpoint format (``out_dir``)
-------------------------------
``settings.json``
    The bounds ``xmin``, ``xmax`` of the run and its :class:`RunSettings` as ``segments``:
    ``[{"from_iteration": 0, ...}, {"from_iteration": k, ...}, ...]``, one more for each
    resume that changed the settings (``change_settings``); other bounds are always refused.
``iterations/iter_KKKK.npz``
    One file per completed iteration ``K``: ``x`` (the evaluated design), ``f0``, ``df0dx``,
    ``fval``, ``dfdx`` (unscaled functions and gradients at ``x``), ``kkt``, ``stationarity``
    (the KKT residual with the best multipliers; absent in checkpoints written before
    2026-12-16), ``rel_change``,
    ``step``, ``max_violation``, ``n_failed`` (failed evaluations before this one succeeded),
    ``converged``, ``low``/``upp``/``move`` (asymptotes and move limit that produced the next
    design) and the full next :class:`~flapshell.optimize.mma.MMAState` as ``state_<field>``.
``history.csv``
    One row per completed iteration: ``iteration, objective, constraint_1..m, max_violation,
    kkt, rel_change, step, move, n_failed``.

Every file is written to a temporary name in the same folder and moved into place with
:func:`os.replace`, so an interruption leaves either the old or the new file, never a torn one.
"""

from __future__ import annotations

import csv
import dataclasses
from dataclasses import dataclass, field, replace
import io
import json
import logging
import math
import os
from pathlib import Path
import re
import tempfile
from typing import Callable

import numpy as np

from .mma import MMAInfo, MMASettings, MMAState, mma_init, mma_update, scaled_violation, stopping_reason

logger = logging.getLogger(__name__)

__all__ = [
    "EvaluationFailed",
    "OptimizationFailed",
    "RunSettings",
    "MMAResult",
    "run_mma",
    "read_history",
    "load_iteration",
    "stored_settings",
    "settings_changes",
    "describe_change",
]


class EvaluationFailed(Exception):
    """Raised by an ``evaluate`` callable when the design could not be evaluated.

    Example: the Newton iteration of the nonlinear structural solve diverged at a thin design.
    The driver steps back toward the last accepted design and shrinks the move limit.
    """


class OptimizationFailed(RuntimeError):
    """Raised by :func:`run_mma` when it gives up (too many consecutive failed evaluations)."""


@dataclass(frozen=True)
class RunSettings:
    """Settings of one driver run.

    Parameters
    ----------
    mma : MMASettings
        The MMA iteration parameters.
    max_iter : int
        Maximum number of completed iterations (evaluations that succeeded). >= 1.
    max_failures : int
        Consecutive failed evaluations after which :class:`OptimizationFailed` is raised. >= 1.
    step_back : float
        After a failure the trial design becomes ``x_acc + step_back (x_trial - x_acc)``, with
        ``x_acc`` the last accepted design. (0, 1).
    move_shrink : float
        After a failure the move limit is multiplied by this. (0, 1).
    move_regrow : float
        After an iteration whose design was evaluated at the first try, a move limit below
        ``mma.move`` is multiplied by this (capped at ``mma.move``) before the next step, so a
        run recovers its step length once it has left the region that failed. 1 keeps a reduced
        move limit for good (the rule of flapshell before 2026-12-15, under which the case-2
        thrust run of ``results/paper-2026-12-15`` stalled at a move limit of 0.0016 after seven
        failures). [1, 10].
    move_adapt : bool
        Also shrink the move limit by ``move_shrink`` after an iteration whose objective is
        worse than the previous iteration's while both are feasible (``feas_tol``): an
        oscillating objective means the step is longer than the MMA approximation can follow
        (a move-limit rule of the trust-region kind; Wujek & Renaud, AIAA J. 36 (1998)
        1911-1921). The move limit then regrows by ``move_regrow`` after each iteration that
        improves. False (the default) shrinks only after failed evaluations. Tried on the paper
        problems (docs/optimize.md, "Fresh runs, session 10"): it kept case 1's thrust run out
        of its early oscillation but not out of the slow tail, and near case 2's power optimum
        it shortened steps that were still making progress.
    move_adapt_tol : float
        With ``move_adapt``, an objective counts as worse only when it exceeds the previous
        one by more than ``move_adapt_tol`` times its magnitude, so that the noise of the
        evaluations (C_P carries about 5e-6 relative at solver tolerance 1e-8; the power runs'
        objectives wobbled by 1e-5 to 2e-5 near their optima) does not shrink the steps of a
        run that is still making progress. [0, 1); 0 counts any increase.
    """

    mma: MMASettings = field(default_factory=MMASettings)
    max_iter: int = 100
    max_failures: int = 5
    step_back: float = 0.5
    move_shrink: float = 0.5
    move_regrow: float = 2.0
    move_adapt: bool = False
    move_adapt_tol: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.mma, MMASettings):
            raise ValueError(f"mma must be an MMASettings, got {type(self.mma).__name__}")
        for name in ("max_iter", "max_failures"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} = {v!r} must be an integer >= 1")
        for name in ("step_back", "move_shrink"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 < v < 1.0):
                raise ValueError(f"{name} = {v!r} is outside its allowed range (0, 1)")
        v = self.move_regrow
        if not (isinstance(v, (int, float)) and 1.0 <= v <= 10.0):
            raise ValueError(f"move_regrow = {v!r} is outside its allowed range [1, 10]")
        if not isinstance(self.move_adapt, (bool, np.bool_)):
            raise ValueError(f"move_adapt = {self.move_adapt!r} must be True or False")
        v = self.move_adapt_tol
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and 0.0 <= v < 1.0):
            raise ValueError(f"move_adapt_tol = {v!r} is outside its allowed range [0, 1)")

    def to_dict(self) -> dict:
        """JSON-serialisable form (tuples become lists)."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class MMAResult:
    """Outcome of :func:`run_mma`.

    ``x`` is the last evaluated (accepted) design, with its unscaled objective ``f0`` and
    constraints ``fval``; ``kkt`` its KKT residual (see
    :func:`flapshell.optimize.mma.kkt_residual`); ``iterations`` the number of completed
    iterations; ``converged``/``reason`` the stopping test; ``n_failed_total`` the failed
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


_ITER_RE = re.compile(r"^iter_(\d{4,})\.npz$")


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _atomic_savez(path: Path, arrays: dict) -> None:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    _atomic_write_bytes(path, buf.getvalue())


def _history_header(m: int) -> list[str]:
    return (["iteration", "objective"] + [f"constraint_{i + 1}" for i in range(m)]
            + ["max_violation", "kkt", "rel_change", "step", "move", "n_failed"])


def _history_row(rec) -> list[str]:
    return ([str(int(rec["iteration"])), repr(float(rec["f0"]))]
            + [repr(float(v)) for v in np.atleast_1d(rec["fval"])]
            + [repr(float(rec[k])) for k in ("max_violation", "kkt", "rel_change", "step", "move")]
            + [str(int(rec["n_failed"]))])


def _write_history(out_dir: Path, records: list) -> None:
    """Rewrite ``history.csv`` atomically from checkpoint records (ascending iteration)."""
    m = np.atleast_1d(records[0]["fval"]).size if records else 0
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(_history_header(m))
    for rec in records:
        w.writerow(_history_row(rec))
    _atomic_write_bytes(out_dir / "history.csv", buf.getvalue().encode())


def _iteration_files(out_dir: Path) -> list[tuple[int, Path]]:
    d = out_dir / "iterations"
    if not d.is_dir():
        return []
    out = []
    for p in d.iterdir():
        mt = _ITER_RE.match(p.name)
        if mt:
            out.append((int(mt.group(1)), p))
    return sorted(out)


def load_iteration(out_dir, iteration: int) -> dict[str, np.ndarray]:
    """Arrays of the checkpoint ``iterations/iter_KKKK.npz`` of a run folder.

    Parameters
    ----------
    out_dir : path-like
    iteration : int

    Returns
    -------
    dict
        Keys as in the module docstring; scalars are 0-d arrays.
    """
    path = Path(out_dir) / "iterations" / f"iter_{iteration:04d}.npz"
    with np.load(path) as data:
        return {k: data[k].copy() for k in data.files}


def read_history(out_dir) -> dict[str, np.ndarray]:
    """Columns of ``history.csv`` of a run folder as float arrays (``iteration`` as int)."""
    with open(Path(out_dir) / "history.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    cols = {h: np.array([float(r[i]) for r in body]) for i, h in enumerate(header)}
    for k in ("iteration", "n_failed"):
        cols[k] = cols[k].astype(int)
    return cols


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


def _settings_record(settings: RunSettings) -> dict:
    """The JSON form of ``settings`` stored in a segment of ``settings.json`` (without
    ``max_iter``, which may be raised on any resume)."""
    d = json.loads(json.dumps(settings.to_dict()))
    d.pop("max_iter")
    return d


def _read_settings_file(path: Path) -> tuple[dict, list[dict]]:
    """``settings.json`` as ``(bounds, segments)``. A file written before settings changes
    existed holds one flat record; it becomes one segment from iteration 0."""
    stored = json.loads(path.read_text())
    bounds = {k: stored.pop(k) for k in ("xmin", "xmax")}
    segments = stored.pop("segments", None) or [{"from_iteration": 0, **stored}]
    return bounds, segments


def _settings_of(segment: dict, max_iter: int) -> RunSettings:
    """The :class:`RunSettings` of a ``settings.json`` segment (lists become tuples)."""
    d = {k: v for k, v in segment.items() if k != "from_iteration"}
    mma = {k: tuple(v) if isinstance(v, list) else v for k, v in d.pop("mma").items()}
    return RunSettings(mma=MMASettings(**mma), max_iter=max_iter, **d)


def stored_settings(out_dir, max_iter: int) -> RunSettings | None:
    """The settings of the last segment of the run in ``out_dir`` (those a plain resume
    continues with), with ``max_iter``; None when ``out_dir`` holds no ``settings.json``."""
    path = Path(out_dir) / "settings.json"
    return _settings_of(_read_settings_file(path)[1][-1], max_iter) if path.is_file() else None


def settings_changes(out_dir) -> list[dict]:
    """The recorded settings changes of the run in ``out_dir``, oldest first:
    ``[{"from_iteration": k, "changed": {"mma.asymin": [0.01, 0.001], ...}}, ...]``."""
    path = Path(out_dir) / "settings.json"
    if not path.is_file():
        return []
    segments = _read_settings_file(path)[1]
    return [{"from_iteration": b["from_iteration"], "changed": _changed(a, b)}
            for a, b in zip(segments, segments[1:])]


def describe_change(change: dict) -> str:
    """One entry of :func:`settings_changes` as text: ``"mma.asymin 0.001, mma.f_tol 0"``."""
    def fmt(v):
        return f"{v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)
    return ", ".join(f"{k} {fmt(new)}" for k, (_, new) in change["changed"].items())


def _flat(record: dict) -> dict:
    out = {f"mma.{k}": v for k, v in record.get("mma", {}).items()}
    out.update({k: v for k, v in record.items() if k not in ("mma", "from_iteration")})
    return out


def _changed(old: dict, new: dict) -> dict:
    """``{name: [old, new]}`` of the settings that differ (None for one that is missing)."""
    a, b = _flat(old), _flat(new)
    return {k: [a.get(k), b.get(k)] for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


def _resume_segments(path: Path, bounds: dict, record: dict, n_done: int,
                     change_settings: bool) -> list[dict]:
    """The settings segments of a run resumed after ``n_done`` completed iterations.

    Other bounds are always refused (they make another problem). Other settings are refused
    unless ``change_settings``; then they apply from iteration ``n_done`` on, as a new
    segment. A setting missing from the stored record (written before the setting existed,
    e.g. ``move_regrow``) is taken with the requested value from ``n_done`` on, with a
    warning.
    """
    stored_bounds, segments = _read_settings_file(path)
    if stored_bounds != bounds:
        raise ValueError(f"resume: the bounds xmin, xmax differ from those stored in {path}")
    changed = _changed(segments[-1], record)
    added = sorted(k for k, (old, _) in changed.items() if old is None)
    other = sorted(k for k in changed if k not in added)
    if other and not change_settings:
        raise ValueError(
            f"resume: settings {', '.join(other)} differ from those stored in {path}; pass "
            f"change_settings=True to apply them from iteration {n_done} on")
    if not changed:
        return segments
    if other:
        logger.warning("resume: settings changed from iteration %d on: %s", n_done, ", ".join(
            f"{k} {changed[k][0]!r} -> {changed[k][1]!r}" for k in other))
    if added:
        logger.warning(
            "resume: %s predates the driver settings %s; iterations from %d on use %s",
            path, ", ".join(added), n_done, ", ".join(f"{k} = {changed[k][1]!r}" for k in added))
    entry = {"from_iteration": int(n_done), **record}
    if segments[-1]["from_iteration"] == n_done:  # no iteration ran with the last segment
        return segments[:-1] + [entry]
    return segments + [entry]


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
        checked) but the design comes from the checkpoint.
    change_settings : bool
        On a resume, let ``settings`` differ from the stored ones (the bounds may not). They
        apply from the next iteration ``k`` on: its failure handling, MMA step and stopping
        test (the design evaluated at ``k`` is the last step's under the old settings).
        ``settings.json`` records each change as a segment ``{"from_iteration": k, ...}``
        (:func:`settings_changes`); within a segment a resume is still bit for bit. A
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
    iter_dir = out_dir / "iterations"
    iter_dir.mkdir(parents=True, exist_ok=True)
    record = _settings_record(settings)
    bounds = {"xmin": [float(v) for v in xmin], "xmax": [float(v) for v in xmax]}
    segments = [{"from_iteration": 0, **record}]
    existing = _iteration_files(out_dir)
    records: list[dict] = []
    if resume:
        settings_path = out_dir / "settings.json"
        if settings_path.exists():
            segments = _resume_segments(settings_path, bounds, record, len(existing),
                                        change_settings)
        for _, p in existing:
            with np.load(p) as data:
                records.append({k: data[k].copy() for k in data.files})
        if records:
            last = records[-1]
            state = MMAState.from_arrays(
                {k[len("state_"):]: v for k, v in last.items() if k.startswith("state_")})
            if state.x.size != x0.size:
                raise ValueError(
                    f"resume: checkpoint has n = {state.x.size} variables, x0 has {x0.size}")
            logger.info("resuming from iteration %d in %s", int(last["iteration"]), out_dir)
            _write_history(out_dir, records)
            if bool(last["converged"]):
                # checkpoints written before the best multipliers' residual entered the
                # rule do not hold it: their test is MMA's residual alone
                stat = float(last["stationarity"]) if "stationarity" in last else math.inf
                if stopping_reason(settings.mma, float(last["max_violation"]), float(last["kkt"]),
                                   stat, float(last["rel_change"]), float(last["step"])):
                    if len(segments) > 1 and segments[-1]["from_iteration"] == len(existing):
                        logger.warning("resume: the run is finished (%s); the settings change "
                                       "is not applied", str(last["reason"]))
                    return _result(last, out_dir, 0)
                logger.warning(
                    "resume: iteration %d met the stopping rule of the stored settings (%s) "
                    "but not that of the changed ones; continuing", int(last["iteration"]),
                    str(last["reason"]))
    elif existing:
        raise ValueError(f"out_dir {out_dir} already holds iterations; pass resume=True")
    _atomic_write_bytes(out_dir / "settings.json",
                        json.dumps({**bounds, "segments": segments}, indent=1).encode())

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
        if (n_failed == 0 and settings.move_adapt and records
                and _worse(f0, fval, records[-1], settings.mma, settings.move_adapt_tol)):
            move = state.move * settings.move_shrink
            logger.info("iteration %d: objective %.10g worse than %.10g at a feasible pair, move "
                        "limit %.3g -> %.3g", state.iteration, f0, float(records[-1]["f0"]),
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
        _atomic_savez(iter_dir / f"iter_{state.iteration:04d}.npz", rec)
        records.append(rec)
        _write_history(out_dir, records)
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
    if not records:
        raise ValueError(f"max_iter = {settings.max_iter} leaves nothing to run in {out_dir}")
    return _result(records[-1], out_dir, n_failed_total)


def _worse(f0: float, fval, prev: dict, mma: MMASettings, tol: float = 0.0) -> bool:
    """True when ``f0`` exceeds the previous record's objective by more than ``tol`` times its
    magnitude and both iterates are feasible."""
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
