"""Files: atomic writes, JSON conversion, results folders, thickness files, VTK series.

Every file flapshell writes goes through one of two mechanisms, so that an interruption never
leaves a torn file or a half-written folder:

* :func:`atomic_write_bytes` (and :func:`atomic_savez`, :func:`append_line`) for single files:
  the bytes go to a temporary file in the same folder, are flushed to disk and moved into place
  with :func:`os.replace`, so a reader sees the old file or the new one;
* :func:`results_folder` for a whole results folder: the run writes into a hidden temporary
  folder beside the target, which is renamed into place only when everything is written (an
  existing folder of the same name is replaced only then).

:func:`json_default` converts NumPy values and paths for :func:`json.dumps`;
:func:`read_results` reads a results folder back and :func:`read_thickness` a thickness file.

Failures say where and what to do: a file that cannot be read as what it should hold raises
:class:`DamagedFileError` (a ValueError naming the file and the remedy; :func:`read_json`), a
write that fails raises :class:`WriteError` (an OSError naming the file; the previous file or
folder is left as it was). A results folder whose writer was killed leaves its hidden
temporary folder behind; the next :func:`results_folder` beside it removes it.
"""

from __future__ import annotations

import csv
import errno
import glob
import io
import json
import logging
import os
import re
import shutil
import tempfile
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import meshio
import numpy as np

log = logging.getLogger(__name__)

#: Physical range (m) of an element thickness read from a file.
THICKNESS_RANGE_M = (1e-6, 0.05)


class DamagedFileError(ValueError):
    """A file a run reads cannot be read as what it should hold (truncated, overwritten,
    missing a field). ``path``: the file, ``problem``: what is wrong, ``remedy``: what to do;
    the message says all three.
    """

    def __init__(self, path: str | Path, problem: str, remedy: str):
        self.path, self.problem, self.remedy = Path(path), problem, remedy
        super().__init__(f"{path} {problem}; {remedy}")


class WriteError(OSError):
    """A file or folder could not be written (permission, full disk, ...); what was there
    before is unchanged. ``path``: the file or folder.
    """

    def __init__(self, path: str | Path, exc: OSError):
        self.path = Path(path)
        reason = exc.strerror or str(exc)
        super().__init__(exc.errno or errno.EIO, f"cannot write {path}: {reason}; what was there before is "
                                                  "unchanged")

    def __str__(self) -> str:
        return self.strerror


def read_json(path: str | Path, required: Sequence[str] = (), remedy: str = "restore it or start again") -> dict:
    """The JSON object in ``path`` with at least the keys ``required``; a missing, truncated or
    overwritten file raises :class:`DamagedFileError` naming it and ``remedy``.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise DamagedFileError(path, "does not exist", remedy) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DamagedFileError(path, f"is not a readable JSON file ({exc})", remedy) from None
    if not isinstance(data, dict):
        raise DamagedFileError(path, f"holds a JSON {type(data).__name__}, not an object", remedy)
    missing = [k for k in required if k not in data]
    if missing:
        raise DamagedFileError(path, f"lacks {', '.join(missing)}", remedy)
    return data


def json_default(x: Any) -> Any:
    """``default`` of :func:`json.dumps`: arrays become lists, NumPy scalars Python numbers,
    paths strings; anything else is a TypeError naming its type.
    """
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def json_bytes(obj: Any, indent: int | None = 2) -> bytes:
    """``obj`` as JSON (UTF-8, a newline at the end), NumPy values converted by :func:`json_default`."""
    return (json.dumps(obj, indent=indent, default=json_default) + "\n").encode()


def json_roundtrip(obj: Any) -> Any:
    """``obj`` as it reads back from JSON (NumPy values and paths converted, tuples as lists):
    the form to compare with what a file holds.
    """
    return json.loads(json.dumps(obj, default=json_default))


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: a temporary file in the same folder, flushed to
    disk, then moved into place. On an error the temporary file is removed and ``path`` is left
    as it was.
    """
    path = Path(path)
    try:
        _remove_stale(path)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.tmp-{os.getpid()}-")
    except OSError as exc:
        raise WriteError(path, exc) from exc
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, WriteError):
            raise WriteError(path, exc) from exc
        raise


def replace_file(tmp: str | Path, path: str | Path) -> None:
    """Move the finished file ``tmp`` onto ``path`` (atomic: ``path`` is the old or the new
    file); on failure ``tmp`` is removed and :class:`WriteError` raised.
    """
    try:
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise WriteError(path, exc) from exc


def atomic_savez(path: str | Path, arrays: Mapping[str, Any]) -> None:
    """:func:`numpy.savez` of ``arrays`` to ``path``, atomically (:func:`atomic_write_bytes`)."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def append_line(path: str | Path, record: Any) -> None:
    """Append ``record`` as one JSON line to ``path`` and flush it to disk (a log that an
    interruption can only cut at its last line).
    """
    line = (json.dumps(record, default=json_default) + "\n").encode()
    try:
        with open(path, "a+b") as fh:
            end = fh.seek(0, os.SEEK_END)
            if end:  # a torn last line is ended first, so that it cannot swallow this record
                fh.seek(end - 1)
                if fh.read(1) != b"\n":
                    line = b"\n" + line
            fh.write(line)  # append mode: at the end, wherever the read left the position
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:
        raise WriteError(path, exc) from exc


def read_lines(path: str | Path) -> list[dict]:
    """The records of a JSON-lines file written by :func:`append_line` (none if it does not
    exist); a line that is not a JSON object (a torn last line, from an interruption, or
    garbage) is skipped, with a warning for any but the last.
    """
    path = Path(path)
    if not path.is_file():
        return []
    out, bad = [], []
    lines = path.read_text(errors="replace").splitlines()
    for k, line in enumerate(lines):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            record = None
        if isinstance(record, dict):
            out.append(record)
        elif k < len(lines) - 1:
            bad.append(k + 1)
    if bad and (str(path), tuple(bad)) not in _SKIPPED_LINES:  # said once per process
        _SKIPPED_LINES.add((str(path), tuple(bad)))
        which = ", ".join(map(str, bad[:10])) + (", ..." if len(bad) > 10 else "")
        log.warning("%s: %s", path, f"line {which} is not a record and was skipped" if len(bad) == 1
                    else f"lines {which} are not records and were skipped")
    return out


_SKIPPED_LINES: set[tuple[str, tuple[int, ...]]] = set()


def csv_bytes(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> bytes:
    """A CSV file of ``rows`` under ``header``; floats are written with ``repr`` (exact round
    trip).
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow([repr(float(v)) if isinstance(v, (float, np.floating)) else v for v in r])
    return buf.getvalue().encode()


@contextmanager
def results_folder(out: str | Path) -> Iterator[Path]:
    """Yield a temporary folder to write into; on success it becomes ``out``.

    On an exception the temporary folder is removed and ``out`` is left as it was; a write
    that fails raises :class:`WriteError`. The temporary folder's name holds the process id, so
    that one left behind by a killed writer is removed by the next call beside it.
    """
    out = Path(out).resolve()
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale(out)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-{os.getpid()}-", dir=out.parent))
    except OSError as exc:
        raise WriteError(out, exc) from exc
    try:
        yield tmp
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, OSError) and not isinstance(exc, WriteError):
            raise WriteError(out, exc) from exc
        raise
    old = None
    try:
        if out.exists():
            old = out.parent / f".{out.name}.old-{os.getpid()}"
            os.replace(out, old)
        os.replace(tmp, out)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and not out.exists():  # put the previous folder back
            try:
                os.replace(old, out)
            except OSError:  # left as .<name>.old-<pid>: the next call beside it moves it back
                pass
        raise WriteError(out, exc) from exc
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _remove_stale(out: Path) -> None:
    """Tidy what a killed or failed writer left beside ``out``: its temporary files and
    folders (``.<name>.tmp-<pid>-*``) are removed; its previous folder (``.<name>.old-<pid>``)
    is moved back where ``out`` is missing (the writer stopped between the two renames), else
    removed. What a process that still runs is writing is left alone.
    """
    pattern = re.compile(rf"^\.{re.escape(out.name)}\.(?:tmp-(\d+)-.*|old-(\d+))$")
    for p in sorted(out.parent.glob(f".{glob.escape(out.name)}.*")):
        m = pattern.match(p.name)
        if not m or _running(int(m.group(1) or m.group(2))):
            continue
        if m.group(2) and p.is_dir() and not out.exists():
            os.replace(p, out)
        elif p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)


def _running(pid: int) -> bool:
    """Whether another process ``pid`` runs (this one's folders are never in the middle of a
    swap when a new one starts).
    """
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def write_summary(folder: Path, summary: Mapping[str, Any]) -> None:
    """``summary.json`` of a results folder (indented JSON, :func:`json_default` conversions)."""
    (folder / "summary.json").write_bytes(json_bytes(summary))


def write_history(folder: Path, columns: Mapping[str, np.ndarray]) -> None:
    """history.csv: one row per time step, one column per entry of ``columns``."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[k], dtype=float) for k in names])
    with open(folder / "history.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        for row in data:
            w.writerow([f"{v:.10g}" if k != "step" else str(int(v)) for k, v in zip(names, row, strict=True)])


def write_fields(folder: Path, **arrays: np.ndarray) -> None:
    """``fields.npz`` of a results folder: the full arrays of a run, compressed."""
    np.savez_compressed(folder / "fields.npz", **{k: np.asarray(v) for k, v in arrays.items()})


def read_results(folder: str | Path) -> dict[str, Any]:
    """Read a results folder: {"summary": dict, "history": dict of arrays, "fields": dict}.

    A folder without ``summary.json`` is a FileNotFoundError; a damaged ``summary.json``,
    ``history.csv`` or ``fields.npz`` a :class:`DamagedFileError` naming the file.
    """
    folder = Path(folder)
    if not (folder / "summary.json").is_file():
        raise FileNotFoundError(f"{folder} is not a flapshell results folder (no summary.json)")
    remedy = "run it again (the folder is replaced as a whole)"
    out: dict[str, Any] = {"summary": read_json(folder / "summary.json", ("config",), remedy)}
    hist = folder / "history.csv"
    if hist.is_file():
        try:
            with open(hist, newline="") as f:
                rows = list(csv.reader(f))
            names, body = rows[0], np.array(rows[1:], dtype=float)
            if body.ndim != 2 or body.shape[1] != len(names):
                raise ValueError(f"rows of unequal length or not {len(names)} columns")
            time = out["summary"]["config"].get("time", {})
            n_steps = time.get("steps_per_cycle", 0) * time.get("n_cycles", 0)
            if n_steps and body.shape[0] != n_steps:  # one row per time step
                raise ValueError(f"{body.shape[0]} rows for the run's {n_steps} time steps")
        except (OSError, IndexError, ValueError, csv.Error) as exc:
            raise DamagedFileError(hist, f"is not a readable history table ({exc})", remedy) from None
        out["history"] = {n: body[:, k] for k, n in enumerate(names)}
    fields = folder / "fields.npz"
    if fields.is_file():
        out["fields"] = read_npz(fields, remedy)
    return out


def read_npz(path: str | Path, remedy: str) -> dict[str, np.ndarray]:
    """The arrays of the ``.npz`` file ``path``, each checked against the CRC-32 its zip member
    carries as it is read; a missing, truncated, overwritten or otherwise damaged file is a
    :class:`DamagedFileError` naming it, with ``remedy``.
    """
    path = Path(path)
    if not path.is_file():
        raise DamagedFileError(path, "does not exist", remedy)
    if not zipfile.is_zipfile(path):
        raise DamagedFileError(path, "is not an .npz archive of arrays (truncated or overwritten)", remedy)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k].copy() for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise DamagedFileError(path, f"is damaged ({type(exc).__name__}: {exc})", remedy) from None


def read_thickness(path: str | Path, n_elements: int, lo: float = THICKNESS_RANGE_M[0],
                   hi: float = THICKNESS_RANGE_M[1]) -> np.ndarray:
    """Element thicknesses (n_elements,) m from a CSV (one value per line, or a column named
    ``thickness_m``) or NPY file; a wrong length or a value outside [lo, hi] m is a ValueError
    naming the file, the element and the range.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"thickness file {str(path)!r} does not exist")
    try:
        if path.suffix == ".npy":
            thickness = np.load(path)
        else:
            with open(path, newline="") as f:
                rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")]
    except (OSError, ValueError, EOFError, csv.Error) as exc:  # not text / not an array
        raise DamagedFileError(path, f"is not a readable thickness file ({type(exc).__name__}: {exc})",
                               "give a CSV with a thickness_m column or an NPY array") from None
    try:
        if path.suffix != ".npy":
            if rows and "thickness_m" in rows[0]:
                k = rows[0].index("thickness_m")
                rows = [r[k] for r in rows[1:]]
            else:
                rows = [r[-1] for r in rows]
            thickness = [float(x) for x in rows]
        thickness = np.asarray(thickness, dtype=float).ravel()
    except (ValueError, TypeError, IndexError) as exc:
        raise ValueError(f"thickness file {str(path)!r}: not a number ({exc})") from None
    if thickness.size != n_elements:
        raise ValueError(f"thickness file {str(path)!r} has {thickness.size} values; "
                         f"the mesh has {n_elements} elements")
    bad = ~np.isfinite(thickness) | (thickness < lo) | (thickness > hi)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(f"thickness of element {k} = {thickness[k]!r} m is outside the physical range "
                         f"[{lo}, {hi}] m")
    return thickness


def write_vtk_series(folder: Path, frames: list[dict]) -> None:
    """VTK time series of the wing and the wake for ParaView (``vtk/series_*.pvd``).

    Each frame: {"t": s, "wing_points": (n_nodes, 3), "triangles": (n_tri, 3),
    "thickness": (n_tri,), "pressure": (n_tri,), "wake_grid": (m+1, n+1, 3) or None,
    "wake_gamma": (m, n)}. Wing cells are the shell triangles with thickness (m) and pressure
    jump (Pa); wake cells are quads with their ring circulation (m^2/s).
    """
    vtk = folder / "vtk"
    vtk.mkdir(parents=True, exist_ok=True)
    wing_entries, wake_entries = [], []
    for k, fr in enumerate(frames):
        wing = meshio.Mesh(np.asarray(fr["wing_points"], float), [("triangle", np.asarray(fr["triangles"]))],
                           cell_data={"thickness_m": [np.asarray(fr["thickness"], float)],
                                      "pressure_jump_Pa": [np.asarray(fr["pressure"], float)]})
        name = f"wing_{k:04d}.vtu"
        wing.write(vtk / name)
        wing_entries.append((fr["t"], name))
        G = fr.get("wake_grid")
        if G is not None and fr["wake_gamma"].size:
            m, n = fr["wake_gamma"].shape
            pts = G.reshape(-1, 3)
            i, j = np.meshgrid(np.arange(m), np.arange(n), indexing="ij")
            a = (i * (n + 1) + j).ravel()
            quads = np.stack([a, a + 1, a + n + 2, a + n + 1], axis=1)
            wake = meshio.Mesh(pts, [("quad", quads)], cell_data={"circulation_m2_s": [fr["wake_gamma"].ravel()]})
            wname = f"wake_{k:04d}.vtu"
            wake.write(vtk / wname)
            wake_entries.append((fr["t"], wname))
    for label, entries in (("wing", wing_entries), ("wake", wake_entries)):
        body = "\n".join(f'    <DataSet timestep="{t:.8g}" group="" part="0" file="{f}"/>' for t, f in entries)
        (vtk / f"series_{label}.pvd").write_text(
            '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
            f"{body}\n  </Collection>\n</VTKFile>\n")
