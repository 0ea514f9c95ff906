"""Settings of an MMA driver run and their record in a checkpoint's ``settings.json``.

:class:`RunSettings` holds the MMA parameters and the driver's failure and move-limit rules.
A run may change its settings at a resume; ``settings.json`` then holds one *segment* per
setting in force, ``{"from_iteration": k, ...}``, beside the run's bounds and the checkpoint
format (:data:`flapshell.optimize.checkpoint.FORMAT`). :func:`stored_settings`,
:func:`settings_changes` and :func:`describe_change` read it back; :func:`resume_segments`
decides what a resume with given settings may do.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flapshell.io import read_json
from flapshell.optimize.checkpoint import iteration_files
from flapshell.optimize.mma import MMASettings

log = logging.getLogger(__name__)

#: what to do about a damaged ``settings.json`` or ``problem.json``: the records of a run that
#: cannot be rebuilt from its other files
RECORD_REMEDY = "restore it from a copy of the run, or start the run again in another folder"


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
        Consecutive failed evaluations after which the driver gives up. >= 1.
    step_back : float
        After a failure the trial design becomes ``x_acc + step_back (x_trial - x_acc)``, with
        ``x_acc`` the last accepted design. (0, 1).
    move_shrink : float
        After a failure the move limit is multiplied by this. (0, 1).
    move_regrow : float
        After an iteration whose design was evaluated at the first try, a move limit below
        ``mma.move`` is multiplied by this (capped at ``mma.move``) before the next step, so a
        run recovers its step length once it has left the region that failed. 1 keeps a reduced
        move limit for good, which can stall a run at a tiny step after a few failures
        (docs/optimize.md, "Failed evaluations"). [1, 10].
    move_adapt : bool
        Also shrink the move limit by ``move_shrink`` after an iteration whose objective is
        worse than the previous iteration's while both are feasible (``feas_tol``): an
        oscillating objective means the step is longer than the MMA approximation can follow
        (a move-limit rule of the trust-region kind; Wujek & Renaud, AIAA J. 36 (1998)
        1911-1921). The move limit then regrows by ``move_regrow`` after each iteration that
        improves. False (the default) shrinks only after failed evaluations.
    move_adapt_tol : float
        With ``move_adapt``, an objective counts as worse only when it exceeds the previous
        one by more than ``move_adapt_tol`` times its magnitude, so that the noise of the
        evaluations (the solver tolerances leave C_P a few 1e-6 of noise) does not shrink the
        steps of a run that is still making progress. [0, 1); 0 counts any increase.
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


def settings_record(settings: RunSettings) -> dict:
    """The JSON form of ``settings`` stored in a segment of ``settings.json`` (without
    ``max_iter``, which may be raised on any resume).
    """
    d = json.loads(json.dumps(settings.to_dict()))
    d.pop("max_iter")
    return d


def read_settings_file(path: Path) -> tuple[dict, dict, list[dict]]:
    """``settings.json`` as ``(header, bounds, segments)``: ``header`` holds the checkpoint
    format, ``bounds`` the ``xmin``, ``xmax`` lists.
    """
    stored = read_json(path, ("xmin", "xmax", "segments"), RECORD_REMEDY)
    header = {"format": stored.get("format")}
    bounds = {k: stored[k] for k in ("xmin", "xmax")}
    return header, bounds, stored["segments"]


def settings_of(segment: dict, max_iter: int) -> RunSettings:
    """The :class:`RunSettings` of a ``settings.json`` segment (lists become tuples)."""
    d = {k: v for k, v in segment.items() if k != "from_iteration"}
    mma = {k: tuple(v) if isinstance(v, list) else v for k, v in d.pop("mma").items()}
    return RunSettings(mma=MMASettings(**mma), max_iter=max_iter, **d)


def stored_settings(out_dir, max_iter: int) -> RunSettings | None:
    """The settings of the last segment of the run in ``out_dir`` (those a plain resume
    continues with), with ``max_iter``; None when ``out_dir`` holds no ``settings.json`` and no
    iterations (a missing one beside iterations is a DamagedFileError).
    """
    path = Path(out_dir) / "settings.json"
    if not path.is_file() and not iteration_files(out_dir):
        return None
    return settings_of(read_settings_file(path)[2][-1], max_iter)


def settings_changes(out_dir) -> list[dict]:
    """The recorded settings changes of the run in ``out_dir``, oldest first:
    ``[{"from_iteration": k, "changed": {"mma.asymin": [0.01, 0.001], ...}}, ...]``.
    """
    path = Path(out_dir) / "settings.json"
    if not path.is_file():
        return []
    segments = read_settings_file(path)[2]
    return [{"from_iteration": b["from_iteration"], "changed": _changed(a, b)}
            for a, b in zip(segments, segments[1:], strict=False)]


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
    """``{name: [old, new]}`` of the settings that differ."""
    a, b = _flat(old), _flat(new)
    return {k: [a.get(k), b.get(k)] for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


def resume_segments(segments: list[dict], record: dict, n_done: int, change_settings: bool,
                    path: Path) -> list[dict]:
    """The settings segments of a run resumed after ``n_done`` completed iterations with the
    settings ``record`` (:func:`settings_record`).

    Other settings than the stored last segment's are refused unless ``change_settings``;
    then they apply from iteration ``n_done`` on, as a new segment (replacing a last segment
    under which no iteration ran).
    """
    changed = _changed(segments[-1], record)
    if not changed:
        return segments
    if not change_settings:
        raise ValueError(
            f"resume: settings {', '.join(sorted(changed))} differ from those stored in {path}; pass "
            f"change_settings=True to apply them from iteration {n_done} on")
    log.warning("resume: settings changed from iteration %d on: %s", n_done, ", ".join(
        f"{k} {changed[k][0]!r} -> {changed[k][1]!r}" for k in sorted(changed)))
    entry = {"from_iteration": int(n_done), **record}
    if segments[-1]["from_iteration"] == n_done:  # no iteration ran with the last segment
        return segments[:-1] + [entry]
    return segments + [entry]
