"""The baseline of a paper problem: the uniform design, its forward run and its values.

``mass0`` (closed form), ``CT0`` and ``CP0`` scale the problems
(:mod:`flapshell.optimize.problems`); they are flapshell's own last-cycle averages of the
uniform wing, not the paper's numbers. A baseline folder that holds the run of the same
configuration is reused, so that a resumed optimization sees bit-identical values.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flapshell.config import Config, complete_record
from flapshell.io import DamagedFileError, json_roundtrip, read_results
from flapshell.mesh import wing_mesh
from flapshell.optimize.problems import uniform_mass
from flapshell.runs import run_flexible

logger = logging.getLogger(__name__)

#: ``forward(cfg, thickness_m, out) -> summary``: a forward run writing a results folder.
Forward = Callable[[Config, np.ndarray, Path], dict]


def default_forward(cfg: Config, thickness: np.ndarray, out: Path) -> dict:
    """Forward run of ``thickness`` (n_el,) m writing a results folder ``out``; its summary.

    :func:`flapshell.runs.run_flexible` (the ``flapshell simulate`` folder: summary.json,
    history.csv, fields.npz, figures).
    """
    return run_flexible(cfg, out=out, thickness=thickness).summary


@dataclass(frozen=True)
class Baseline:
    """The uniform design of one case: ``mass0`` (kg, closed form), ``CT0``, ``CP0``, ``eta0``.

    ``summary`` is the forward run's summary; ``folder`` its results folder.
    """

    case: int
    thickness_m: float
    mass_kg: float
    CT: float
    CP: float
    eta: float
    max_von_mises_Pa: float
    folder: Path
    summary: dict

    def to_dict(self) -> dict:
        """The baseline as a JSON-ready dict (``CT_ave``, ``CP_ave`` as in run summaries; ``folder``
        a string), without ``summary``.
        """
        return {"case": self.case, "thickness_m": self.thickness_m, "mass_kg": self.mass_kg,
                "CT_ave": self.CT, "CP_ave": self.CP, "eta": self.eta,
                "max_von_mises_Pa": self.max_von_mises_Pa, "folder": str(self.folder)}


def config_record(cfg: Config) -> dict:
    """``cfg`` as it reads back from a JSON file (the form stored in summaries and checkpoints)."""
    return json_roundtrip(cfg.to_dict())


def stored_summary(out: Path) -> dict | None:
    """The summary of the results folder ``out``, its config completed by
    :func:`~flapshell.config.complete_record`, or None where there is none or the folder cannot
    be read back whole (the damaged file is named in a warning: the folder's run is then made
    again).
    """
    if not (Path(out) / "summary.json").is_file():
        return None
    try:
        res = read_results(out)
        if "history" not in res:  # every forward run writes one
            raise DamagedFileError(Path(out) / "history.csv", "does not exist", "run it again")
        summary = res["summary"]
        if "config" in summary:
            summary = {**summary, "config": complete_record(summary["config"])}
        return summary
    except DamagedFileError as exc:
        logger.warning("%s %s; the run of %s is made again", exc.path, exc.problem, out)
        return None


def stored_baseline(cfg: Config, out: Path) -> dict | None:
    """The summary of the results folder ``out`` if it is a baseline run of ``cfg``."""
    stored = stored_summary(out)
    return stored if stored is not None and stored.get("config") == config_record(cfg) else None


def baseline_folder(cfg: Config, out_dir: Path) -> Path:
    """The baseline folder of the optimization in ``out_dir``: its own ``out_dir/baseline``
    when that holds this config's baseline (a run of ``flapshell optimize``, whose CT0 and CP0
    its checkpoint was scaled with, also where a study later puts a shared baseline beside it:
    a baseline run in another process can differ in the last bits), else ``out_dir/../baseline``
    when that holds it (the layout of :func:`flapshell.optimize.reproduce.reproduce`, one
    baseline per case), else ``out_dir/baseline``.
    """
    own = out_dir / "baseline"
    if stored_baseline(cfg, own) is not None:
        return own
    shared = out_dir.parent / "baseline"
    return shared if stored_baseline(cfg, shared) is not None else own


def run_baseline(cfg: Config, out: str | Path, forward: Forward | None = None,
                 progress: Callable[[str], None] | None = None) -> Baseline:
    """Forward run of the uniform design of ``cfg`` (case ``cfg.case``) into ``out``.

    A results folder already at ``out`` whose summary holds the same config is reused (so a
    resumed optimization sees bit-identical ``CT0``/``CP0``). Raises the solver's
    ``NewtonConvergenceError``/``CouplingConvergenceError`` if the uniform design fails.
    """
    out = Path(out)
    forward = default_forward if forward is None else forward
    summary = stored_baseline(cfg, out)
    if summary is not None:
        logger.info("baseline of case %d reused from %s", cfg.case, out)
    else:
        if progress is not None:
            progress(f"case {cfg.case}: baseline forward run (uniform "
                     f"{cfg.material.thickness * 1e3:.3g} mm) -> {out}")
        n = wing_mesh(cfg.wing).n_elements
        summary = json_roundtrip(forward(cfg, np.full(n, cfg.material.thickness), out))
    base = Baseline(case=cfg.case, thickness_m=cfg.material.thickness, mass_kg=uniform_mass(cfg),
                    CT=float(summary["CT_ave"]), CP=float(summary["CP_ave"]),
                    eta=float(summary["eta"]), max_von_mises_Pa=float(summary["max_von_mises_Pa"]),
                    folder=out, summary=summary)
    for name in ("CT", "CP"):
        v = getattr(base, name)
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"baseline {name}_ave = {v!r} of case {cfg.case} must be positive "
                             "to scale the problem")
    return base
