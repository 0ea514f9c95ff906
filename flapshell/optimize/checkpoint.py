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
"""

from __future__ import annotations

import csv
import hashlib
import io
import re
from pathlib import Path

import numpy as np

from flapshell.io import atomic_savez, atomic_write_bytes

#: The checkpoint format this code writes and reads.
FORMAT = 2

_ITER_RE = re.compile(r"^iter_(\d{4,})\.npz$")
_INT_COLUMNS = ("iteration", "n_failed")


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
    """
    with np.load(iteration_path(out_dir, iteration)) as data:
        return {k: data[k].copy() for k in data.files}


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
    """``history.csv`` as its header and rows of text (none when it does not exist)."""
    path = Path(out_dir) / "history.csv"
    if not path.is_file():
        return [], []
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return (rows[0], rows[1:]) if rows else ([], [])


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
