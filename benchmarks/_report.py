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
