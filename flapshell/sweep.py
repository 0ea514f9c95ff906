"""Parameter sweeps: the Cartesian product of config overrides, one run per point.

``flapshell sweep --case 1 --set kinematics.omega=30,40,50 --set flow.velocity=4,5,6`` runs
the nine combinations, each a ``flapshell simulate`` (flexible by default, rigid with
``rigid=True``) or, with ``gradient=True``, a ``flapshell gradient`` run into its own results
folder, and collects one row per point into ``sweep.csv`` with a figure of C_T, C_P and eta
against each swept key. Every point's configuration is built and validated before any run,
so a bad key or value is one error naming it and its allowed range.

Folder layout (``out``)::

    points/<k>_<key>=<value>_.../   the results folder of point k (as `simulate` or `gradient`)
    sweep.csv                       one row per point: the swept values, then the results
    sweep_<key>.png                 C_T, C_P, eta against each swept key
    summary.json                    the settings, the rows, where the runs ran

The points are independent jobs (:mod:`flapshell.parallel`): local processes or a Dask cluster
run them side by side. A point whose folder already holds the run of the same configuration
is read back instead of run again, so an interrupted sweep is resumed by running it again.
"""

from __future__ import annotations

import itertools
import logging
import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

from matplotlib.figure import Figure

from flapshell.config import Config, ConfigError
from flapshell.io import atomic_write_bytes, csv_bytes, json_bytes, json_roundtrip, read_thickness, replace_file
from flapshell.mesh import wing_mesh
from flapshell.optimize.baseline import stored_summary
from flapshell.parallel import Job, Workers, run_jobs
from flapshell.plots import save_figure
from flapshell.runs import run_flexible, run_gradient, run_rigid
from flapshell.sensitivity import FUNCTIONS
from flapshell.sensitivity.adjoint import check_gradient_config

log = logging.getLogger(__name__)

#: the results of a point that go into sweep.csv (those its run has), after the swept values
COLUMNS = ("CT_ave", "CP_ave", "eta", "CL_ave", "mass_kg", "max_von_mises_last_cycle_Pa", "stress_ks_Pa",
           "tip_w_max_m", "wall_time_s")
#: the quantities drawn against each swept key
PLOTTED = (("CT_ave", "C_T"), ("CP_ave", "C_P"), ("eta", "eta"))
KINDS = ("flexible", "rigid", "gradient")


@dataclass(frozen=True)
class Setting:
    """One swept config key (``section.name``, or ``case``) and its values, in the given order."""

    key: str
    values: tuple

    @property
    def label(self) -> str:
        """The key as a file-name part: ``kinematics.omega`` -> ``kinematics.omega``."""
        return re.sub(r"[^A-Za-z0-9_.-]", "_", self.key)


def _field_type(key: str):
    """The Python type of the config field ``key`` ("section.name" or "case"); ConfigError
    naming the allowed keys otherwise.
    """
    if key == "case":
        return int
    allowed = sorted(f"{s.name}.{f.name}" for s in fields(Config) if s.name != "case"
                     for f in fields(type(getattr(Config(), s.name))))
    section, _, name = key.partition(".")
    if key not in allowed:
        raise ConfigError(f"--set {key!r} is not a configuration key; allowed: case, {', '.join(allowed)}")
    return type(getattr(getattr(Config(), section), name))


def parse_setting(text: str) -> Setting:
    """``KEY=V1,V2,...`` as a :class:`Setting`, each value converted to the key's type.

    Raises ConfigError naming the key (unknown key, a value that is not of its type, a value
    given twice, no value).
    """
    key, sep, rest = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set takes KEY=V1,V2,... (e.g. kinematics.omega=30,40,50), got {text!r}")
    kind = _field_type(key)
    raw = [v.strip() for v in rest.split(",")]
    if not rest.strip() or any(not v for v in raw):
        raise ConfigError(f"--set {key}: give one or more comma-separated values, got {rest!r}")
    values = []
    for v in raw:
        try:
            values.append(int(v) if kind is int else float(v) if kind is float else v)
        except ValueError:
            raise ConfigError(f"--set {key}: {v!r} is not {'an integer' if kind is int else 'a number'}") from None
    if len(set(values)) != len(values):
        raise ConfigError(f"--set {key}: a value is given twice in {raw}")
    return Setting(key, tuple(values))


def point_configs(cfg: Config, settings: Sequence[Setting]) -> list[tuple[dict, Config]]:
    """Every combination of the settings' values (the first key varies slowest), each with its
    validated Config; ConfigError naming the key and value of the first invalid point.
    """
    keys = [s.key for s in settings]
    if not settings:
        raise ConfigError("a sweep needs at least one --set KEY=V1,V2,...")
    if len(set(keys)) != len(keys):
        raise ConfigError(f"--set: each key may be swept once, got {keys}")
    out = []
    base = cfg.to_dict()
    for combo in itertools.product(*(s.values for s in settings)):
        data = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
        for key, value in zip(keys, combo, strict=True):
            if key == "case":
                data["case"] = value
            else:
                section, name = key.split(".")
                data[section][name] = value
        try:
            point = Config.from_dict(data)
        except ConfigError as exc:
            where = ", ".join(f"{k}={v}" for k, v in zip(keys, combo, strict=True))
            raise ConfigError(f"sweep point {where}: {exc}") from None
        out.append((dict(zip(keys, combo, strict=True)), point))
    return out


def point_folder(out: Path, k: int, values: dict) -> Path:
    """The results folder of point ``k``: ``points/<k>_<key>=<value>_...``."""
    parts = "_".join(f"{key}={value}" for key, value in values.items())
    return out / "points" / re.sub(r"[^A-Za-z0-9_.=+-]", "_", f"{k:03d}_{parts}")


def point_job(cfg: Config, kind: str, folder: Path, thickness=None, functions: Sequence[str] = ()) -> dict:
    """Run one sweep point into ``folder`` (or read back the run of ``cfg`` it holds); the row's
    results: the ``COLUMNS`` its summary has (a gradient run's function values under the same
    names), ``reused`` True when it was read back, or ``failed`` naming the solver failure.
    """
    stored = stored_summary(folder)
    if stored is not None and stored.get("config") == json_roundtrip(cfg.to_dict()):
        return {**_row(stored), "reused": True}
    try:
        if kind == "rigid":
            summary = run_rigid(cfg, out=folder).summary
        elif kind == "flexible":
            summary = run_flexible(cfg, out=folder, thickness=thickness).summary
        else:
            summary = run_gradient(cfg, out=folder, functions=functions, thickness=thickness)
    except RuntimeError as exc:  # a failed solve (Newton, the coupling, an adjoint step)
        return {"failed": f"{type(exc).__name__}: {exc}", "reused": False}
    return {**_row(json_roundtrip({k: v for k, v in summary.items() if k != "gradients"})), "reused": False}


def _row(summary: dict) -> dict:
    """The ``COLUMNS`` a run's summary has; a gradient summary's ``values`` under those names
    (the stress aggregate as ``stress_ks_Pa``).
    """
    flat = dict(summary)
    names = {"CT": "CT_ave", "CP": "CP_ave", "CL": "CL_ave", "eta": "eta", "mass": "mass_kg", "stress": "stress_ks_Pa"}
    for f, v in summary.get("values", {}).items():
        if f in names:
            flat[names[f]] = v
    return {k: flat[k] for k in COLUMNS if k in flat}


def sweep(cfg: Config, settings: Sequence[Setting], out: str | Path, kind: str = "flexible", *,
          thickness_file: str | Path | None = None, functions: Sequence[str] = ("CT", "CP", "eta", "mass"),
          workers: Workers = Workers(), progress: Callable[[str], None] | None = None) -> dict:
    """Run every point of the sweep (module docstring) and write ``sweep.csv``, the figures and
    ``summary.json`` into ``out``; the summary.

    kind : "flexible" (``simulate``), "rigid" (``simulate --rigid``) or "gradient"
        (``gradient``, values and adjoint gradients of ``functions``).
    thickness_file : element thicknesses (m) of a flexible or gradient sweep (default uniform).
    workers : where the points run (:mod:`flapshell.parallel`).

    Raises ConfigError before any run for a bad key, value, kind or thickness file. A point
    whose solver fails is a row with ``failed`` set; the other points still run.
    """
    if kind not in KINDS:
        raise ConfigError(f"kind = {kind!r} is not one of {KINDS}")
    points = point_configs(cfg, settings)
    if kind == "gradient":
        bad = [f for f in functions if f not in FUNCTIONS]
        if bad or not functions:
            raise ConfigError(f"functions {list(functions)} must be one or more of {FUNCTIONS}")
        for _, p in points:
            check_gradient_config(p)
    out = Path(out)
    thickness = None
    if thickness_file is not None:
        if kind == "rigid":
            raise ConfigError("--thickness has no meaning for a rigid sweep")
        sizes = {wing_mesh(p.wing).n_elements for _, p in points}
        if len(sizes) != 1:
            raise ConfigError("--thickness needs every point on the same mesh; the sweep changes the mesh")
        try:
            thickness = read_thickness(thickness_file, sizes.pop())
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    t0 = time.perf_counter()
    jobs = [Job(str(k), point_job, (p, kind, point_folder(out, k, values), thickness, tuple(functions)))
            for k, (values, p) in enumerate(points)]
    n_done = 0

    def finished(key: str, row: dict) -> None:
        nonlocal n_done
        n_done += 1
        if progress is not None:
            values = ", ".join(f"{k}={v}" for k, v in points[int(key)][0].items())
            what = (f"failed: {row['failed']}" if "failed" in row else
                    ", ".join(f"{k} {row[k]:.6g}" for k in ("CT_ave", "CP_ave", "eta") if k in row))
            progress(f"[{n_done}/{len(jobs)}] {values}: {what}{' (read back)' if row.get('reused') else ''}")

    results = run_jobs(jobs, workers, done=finished)
    rows = [{"point": k, **values, **results[str(k)], "folder": str(point_folder(out, k, values).relative_to(out))}
            for k, (values, _) in enumerate(points)]
    keys = [s.key for s in settings]
    header = ["point", *keys, *COLUMNS, "failed", "folder"]
    atomic_write_bytes(out / "sweep.csv", csv_bytes(header, [[r.get(h, "") for h in header] for r in rows]))
    for s in settings:
        if len(s.values) > 1 and all(isinstance(v, (int, float)) for v in s.values):
            _plot_against(rows, s, [k for k in keys if k != s.key], out / f"sweep_{s.label}.png")
    summary = {"kind": kind, "settings": {s.key: list(s.values) for s in settings}, "n_points": len(rows),
               "failed": sum("failed" in r for r in rows), "workers": workers.describe(),
               "wall_time_s": time.perf_counter() - t0, "rows": rows, "config": cfg.to_dict()}
    atomic_write_bytes(out / "summary.json", json_bytes(summary))
    return summary


def _plot_against(rows: list[dict], setting: Setting, others: list[str], path: Path) -> None:
    """C_T, C_P and eta against ``setting``'s key, one line per combination of the other keys."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in others), []).append(r)
    fig = Figure(figsize=(4.2 * len(PLOTTED), 3.4), layout="constrained")
    axes = fig.subplots(1, len(PLOTTED))
    for ax, (col, label) in zip(axes, PLOTTED, strict=True):
        for group, members in groups.items():
            pts = [(r[setting.key], r.get(col, math.nan)) for r in members]
            name = ", ".join(f"{k}={v}" for k, v in zip(others, group, strict=True)) or None
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=name)
        ax.set_xlabel(setting.key)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if others:
        axes[0].legend(fontsize=7)
    fig.suptitle(f"Sweep of {setting.key} (last-cycle averages)")
    tmp = path.with_name(f".{path.name}")
    save_figure(fig, tmp)
    replace_file(tmp, path)
