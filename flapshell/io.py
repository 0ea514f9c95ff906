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
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import meshio
import numpy as np

#: Physical range (m) of an element thickness read from a file.
THICKNESS_RANGE_M = (1e-6, 0.05)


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


def atomic_savez(path: str | Path, arrays: Mapping[str, Any]) -> None:
    """:func:`numpy.savez` of ``arrays`` to ``path``, atomically (:func:`atomic_write_bytes`)."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def append_line(path: str | Path, record: Any) -> None:
    """Append ``record`` as one JSON line to ``path`` and flush it to disk (a log that an
    interruption can only cut at its last line).
    """
    with open(path, "a") as fh:
        fh.write(json.dumps(record, default=json_default) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def read_lines(path: str | Path) -> list[dict]:
    """The records of a JSON-lines file written by :func:`append_line` (none if it does not
    exist); a torn last line, from an interruption, is skipped.
    """
    path = Path(path)
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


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

    On an exception the temporary folder is removed and ``out`` is left as it was.
    """
    out = Path(out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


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
    """Read a results folder: {"summary": dict, "history": dict of arrays, "fields": dict}."""
    folder = Path(folder)
    if not (folder / "summary.json").is_file():
        raise FileNotFoundError(f"{folder} is not a flapshell results folder (no summary.json)")
    out: dict[str, Any] = {"summary": json.loads((folder / "summary.json").read_text())}
    hist = folder / "history.csv"
    if hist.is_file():
        with open(hist) as f:
            rows = list(csv.reader(f))
        names, body = rows[0], np.array(rows[1:], dtype=float)
        out["history"] = {n: body[:, k] for k, n in enumerate(names)}
    fields = folder / "fields.npz"
    if fields.is_file():
        with np.load(fields) as z:
            out["fields"] = {k: z[k] for k in z.files}
    return out


def read_thickness(path: str | Path, n_elements: int, lo: float = THICKNESS_RANGE_M[0],
                   hi: float = THICKNESS_RANGE_M[1]) -> np.ndarray:
    """Element thicknesses (n_elements,) m from a CSV (one value per line, or a column named
    ``thickness_m``) or NPY file; a wrong length or a value outside [lo, hi] m is a ValueError
    naming the file, the element and the range.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"thickness file {str(path)!r} does not exist")
    if path.suffix == ".npy":
        thickness = np.load(path)
    else:
        with open(path) as f:
            rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")]
        if rows and "thickness_m" in rows[0]:
            k = rows[0].index("thickness_m")
            rows = [r[k] for r in rows[1:]]
        else:
            rows = [r[-1] for r in rows]
        try:
            thickness = np.array([float(x) for x in rows])
        except ValueError as exc:
            raise ValueError(f"thickness file {str(path)!r}: not a number ({exc})") from None
    thickness = np.asarray(thickness, dtype=float).ravel()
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
