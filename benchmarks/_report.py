"""Shared output of the benchmark scripts: print a record and save it as JSON."""

from __future__ import annotations

import json
import platform
from pathlib import Path


def machine() -> str:
    """The processor and system the figures were measured on."""
    return f"{platform.processor() or platform.machine()}, {platform.system()}"


def save(name: str, out: dict) -> Path:
    """Print ``out`` one field per line and write it to ``benchmarks/results/<name>.json``."""
    for k, v in out.items():
        print(f"{k:34s} {v}")
    path = Path(__file__).parent / "results" / f"{name}.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"saved {path}")
    return path


def paper_runs_aero() -> dict:
    """The ``aero`` overrides of the recorded figures (``flapshell.config.PAPER_RUNS_AERO``);
    empty for a flapshell without the lattice options (an old commit in an A/B run), whose only
    discretization that is.
    """
    try:
        from flapshell.config import PAPER_RUNS_AERO
    except ImportError:
        return {}
    return dict(PAPER_RUNS_AERO)
