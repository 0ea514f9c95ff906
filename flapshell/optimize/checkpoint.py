"""The checkpoint of an MMA run: one file per completed iteration and the history table.

Checkpoint format (``out_dir``), version :data:`FORMAT`
--------------------------------------------------------
``settings.json``
    ``{"format": 2, "xmin": [...], "xmax": [...], "segments": [...]}``: the bounds of the run
    and its driver settings, one segment per setting in force
    (:mod:`flapshell.optimize.settings`).
``iterations/iter_KKKK.npz``
    The arrays of completed iteration ``K``: ``x`` (the evaluated design), ``f0``,
    ``df0dx``, ``fval``, ``dfdx`` (unscaled functions and gradients at ``x``), ``kkt``,
    ``stationarity`` (the KKT residual with the best multipliers), ``rel_change``, ``step``,
    ``max_violation``, ``n_failed`` (failed evaluations before this one succeeded),
    ``converged``, ``reason``, ``low``/``upp``/``move`` (asymptotes and move limit that
    produced the next design), the subproblem's residual and convergence, and the full next
    :class:`~flapshell.optimize.mma.MMAState` as ``state_<field>``.
``history.csv``
    One row per completed iteration (:data:`history_header`): ``iteration, objective,
    constraint_1..m, max_violation, kkt, stationarity, rel_change, step, move, n_failed,
    x_sha1`` (the SHA-1 of the design's bytes, :func:`design_key`, the key of the evaluation
    log). Floats are written with ``repr``, so the table reads back exactly.

A resume needs ``settings.json``, ``history.csv`` and the file of the last completed
iteration; the history rows stand for the iterations before it, so the earlier iteration
files may be removed (:func:`prune`) without changing what a resume computes. Every file is
written atomically (:func:`flapshell.io.atomic_write_bytes`): an interruption leaves either
the old or the new file, never a torn one. The iteration file is written before the history
row, so a history one row short of the last iteration file is completed from that file.

Damage from outside (a truncated copy, a disk error, an edit) is found on reading: every
array of an iteration file carries the CRC-32 of its zip member, checked as it is read, and
the file must hold every field of the format; :func:`load_iteration` raises
:class:`~flapshell.io.DamagedFileError` naming the file, and :func:`last_intact_iteration`
skips damaged last files (the resume then continues from the last intact iteration and
computes the skipped ones again). A damaged ``history.csv`` is rebuilt from the iteration
files when they are all there (:func:`history_rows`).
"""

from __future__ import annotations

import csv
import hashlib
import io
import logging
import re
from pathlib import Path

import numpy as np

from flapshell.io import DamagedFileError, atomic_savez, atomic_write_bytes, read_npz

log = logging.getLogger(__name__)

#: The checkpoint format this code writes and reads.
FORMAT = 2

_ITER_RE = re.compile(r"^iter_(\d{4,})\.npz$")
_INT_COLUMNS = ("iteration", "n_failed")
#: the arrays every iteration file holds (besides the ``state_<field>`` of the MMA state)
ITERATION_FIELDS = ("iteration", "x", "f0", "df0dx", "fval", "dfdx", "kkt", "stationarity", "rel_change",
                    "step", "max_violation", "n_failed", "converged", "reason", "low", "upp", "move",
                    "state_x", "state_lam")
_REMEDY = ("the resume continues from the last intact iteration; or start the run again in "
           "another folder")


def design_key(x: np.ndarray) -> str:
    """SHA-1 hex digest of a design's float64 bytes: the key that ties an iteration to its
    evaluation record.
    """
    return hashlib.sha1(np.ascontiguousarray(x, dtype=np.float64).tobytes()).hexdigest()


def iteration_path(out_dir, iteration: int) -> Path:
    """``out_dir/iterations/iter_KKKK.npz``."""
    return Path(out_dir) / "iterations" / f"iter_{iteration:04d}.npz"


def iteration_files(out_dir) -> list[tuple[int, Path]]:
    """``(K, path)`` of the iteration files present, ascending."""
    d = Path(out_dir) / "iterations"
    if not d.is_dir():
        return []
    out = []
    for p in d.iterdir():
        mt = _ITER_RE.match(p.name)
        if mt:
            out.append((int(mt.group(1)), p))
    return sorted(out)


def save_iteration(out_dir, record: dict) -> None:
    """Write the arrays of a completed iteration (``record["iteration"]``), atomically."""
    atomic_savez(iteration_path(out_dir, int(record["iteration"])), record)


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

    Raises
    ------
    DamagedFileError
        The file is missing, is not a complete zip of arrays (a CRC-32 differs), lacks a
        field, or holds another iteration.
    """
    path = iteration_path(out_dir, iteration)
    record = read_npz(path, _REMEDY)
    missing = [k for k in ITERATION_FIELDS if k not in record]
    if missing:
        raise DamagedFileError(path, f"lacks the arrays {', '.join(missing)}", _REMEDY)
    if int(record["iteration"]) != iteration:
        raise DamagedFileError(path, f"holds iteration {int(record['iteration'])}", _REMEDY)
    return record


def last_intact_iteration(out_dir) -> tuple[dict | None, list[DamagedFileError]]:
    """The arrays of the last iteration file of ``out_dir`` that reads back intact (None when
    there is none), and the damage found in the later ones (newest first).
    """
    damaged = []
    for k, _ in reversed(iteration_files(out_dir)):
        try:
            return load_iteration(out_dir, k), damaged
        except DamagedFileError as exc:
            damaged.append(exc)
    return None, damaged


def history_header(m: int) -> list[str]:
    """Columns of ``history.csv`` for ``m`` constraints."""
    return (["iteration", "objective"] + [f"constraint_{i + 1}" for i in range(m)]
            + ["max_violation", "kkt", "stationarity", "rel_change", "step", "move", "n_failed",
               "x_sha1"])


def history_row(record: dict) -> list[str]:
    """The ``history.csv`` row of an iteration record (the arrays of its iteration file)."""
    return ([str(int(record["iteration"])), repr(float(record["f0"]))]
            + [repr(float(v)) for v in np.atleast_1d(record["fval"])]
            + [repr(float(record[k])) for k in ("max_violation", "kkt", "stationarity", "rel_change",
                                                "step", "move")]
            + [str(int(record["n_failed"])), design_key(record["x"])])


def write_history(out_dir, header: list[str], rows: list[list[str]]) -> None:
    """Rewrite ``history.csv`` atomically."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    atomic_write_bytes(Path(out_dir) / "history.csv", buf.getvalue().encode())


def read_history_rows(out_dir) -> tuple[list[str], list[list[str]]]:
    """``history.csv`` as its header and rows of text (none when it does not exist); a table
    that is not this format's (another header, a row of another length, an iteration out of
    order) raises :class:`~flapshell.io.DamagedFileError`.
    """
    path = Path(out_dir) / "history.csv"
    if not path.is_file():
        return [], []
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DamagedFileError(path, f"cannot be read ({exc})", _REMEDY) from None
    if not rows:
        return [], []
    header, body = rows[0], rows[1:]
    m = len(header) - len(history_header(0))
    if m < 0 or header != history_header(m):
        raise DamagedFileError(path, "does not start with the history columns of this format", _REMEDY)
    for k, row in enumerate(body):
        if len(row) != len(header) or row[0] != str(k):
            raise DamagedFileError(path, f"row {k + 1} is not the record of iteration {k}", _REMEDY)
    return header, body


def history_rows(out_dir, n: int) -> list[list[str]]:
    """The first ``n`` rows of ``history.csv``, the iterations before a resume point; where the
    table is damaged or short they are rebuilt from the iteration files (with a warning), and
    where those are pruned too a :class:`~flapshell.io.DamagedFileError` says so.
    """
    path = Path(out_dir) / "history.csv"
    try:
        rows = read_history_rows(out_dir)[1][:n]
        problem = f"holds {len(rows)} of the {n} rows before iteration {n}"
    except DamagedFileError as exc:
        rows, problem = [], exc.problem
    if len(rows) == n:
        return rows
    try:
        rebuilt = [history_row(load_iteration(out_dir, k)) for k in range(n)]
    except DamagedFileError as exc:
        raise DamagedFileError(path, f"{problem}, and the iteration files cannot replace it "
                                     f"({exc.path.name} {exc.problem})",
                               "restore history.csv from a copy of the run, or start the run "
                               "again in another folder") from None
    log.warning("%s %s; its rows of iterations 0 to %d are rebuilt from the iteration files",
                path, problem, n - 1)
    return rebuilt


def read_history(out_dir) -> dict[str, np.ndarray]:
    """Columns of ``history.csv`` of a run folder: floats, ``iteration`` and ``n_failed`` as
    int, ``x_sha1`` as text.
    """
    header, body = read_history_rows(out_dir)
    cols = {}
    for i, h in enumerate(header):
        values = [r[i] for r in body]
        if h == "x_sha1":
            cols[h] = np.array(values, dtype=str)
        elif h in _INT_COLUMNS:
            cols[h] = np.array([int(v) for v in values], dtype=int)
        else:
            cols[h] = np.array([float(v) for v in values])
    return cols


def prune(out_dir, keep: int = 2) -> list[Path]:
    """Remove all but the last ``keep`` (>= 2) iteration files of a run; a resume and the run's
    summary need only those (module docstring). Returns the removed paths.
    """
    if keep < 2:
        raise ValueError(f"keep = {keep!r} must be >= 2 (the summary reads the last two iterations)")
    files = iteration_files(out_dir)
    removed = [p for _, p in files[:-keep]]
    for p in removed:
        p.unlink()
    return removed
