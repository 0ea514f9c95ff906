"""Benchmark: the start-up of a `flapshell simulate --case 1` process, cold and warm caches.

Each run is a fresh process of the command line (``flapshell.cli.main``) on the paper wing
(case 1, 16 x 8 panels) with 4 time steps, so that the time is the start-up: the imports, the
shell model and its initial state, and the compilation (or the loading from the caches) of
the kernels the first steps need. The child notes when its first time step starts and when
it ends; the parent measures from the launch of the process. Three runs share one empty
compile-cache folder (``FLAPSHELL_CACHE_DIR``): the first compiles and fills it, the second and
third load from it. Numba's kernels are cached beside their source and are not reset.

Prints and saves benchmarks/results/bench_startup.json.

    .venv/bin/python benchmarks/bench_startup.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _report import machine, save

_CHILD = """
import json, sys, time
from flapshell.cli import main
import flapshell.coupling.march as march
marks = {}
step = march.coupled_step
def timed(i, *args, **kwargs):
    if i == 1:
        marks["first_step_start"] = time.time()
    out = step(i, *args, **kwargs)
    if i == 1:
        marks["first_step_end"] = time.time()
    return out
march.coupled_step = timed
rc = main(["simulate", "--case", "1", "--cycles", "1", "--steps-per-cycle", "4", "--out", sys.argv[1], "--quiet"])
marks["end"] = time.time()
print("MARKS", json.dumps(marks))
"""


def run_once(env: dict, out: Path) -> dict:
    t0 = time.time()
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(out)], env=env, capture_output=True, text=True,
                          check=True)
    t_exit = time.time()
    marks = json.loads(next(ln for ln in proc.stdout.splitlines() if ln.startswith("MARKS"))[6:])
    return {"before_first_step_s": round(marks["first_step_start"] - t0, 2),
            "first_step_done_s": round(marks["first_step_end"] - t0, 2),
            "whole_command_s": round(t_exit - t0, 2)}


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
        env["FLAPSHELL_CACHE_DIR"] = str(Path(tmp) / "cache")
        runs = [run_once(env, Path(tmp) / f"run{k}") for k in range(3)]
        size_mb = sum(p.stat().st_size for p in (Path(tmp) / "cache").rglob("*") if p.is_file()) / 2**20
    out = {
        "machine": machine(),
        "command": "flapshell simulate --case 1 --cycles 1 --steps-per-cycle 4 (16 x 8 panels)",
        "cold_cache": runs[0],
        "warm_cache": runs[1:],
        "cache_size_MiB": round(size_mb, 1),
        "load_average_1min": os.getloadavg()[0],
    }
    save("bench_startup", out)


if __name__ == "__main__":
    main()
