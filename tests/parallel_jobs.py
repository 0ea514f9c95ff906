"""Jobs of tests/test_parallel.py, in a module of their own: a spawned worker imports only
this (and flapshell.parallel), not the test module's imports.
"""

import os
import signal
from pathlib import Path


def square(k):
    return k * k


def where(k):
    """The job's process, its affinity and its thread variables."""
    return {"k": k, "pid": os.getpid(), "cores": sorted(os.sched_getaffinity(0)),
            "omp": os.environ.get("OMP_NUM_THREADS"), "numba": os.environ.get("NUMBA_NUM_THREADS"),
            "xla": os.environ.get("XLA_FLAGS")}


def die_once(marker: str, k: int):
    """Kill this process the first time (a lost worker), return k the second."""
    if not Path(marker).exists():
        Path(marker).write_text("killed")
        os.kill(os.getpid(), signal.SIGKILL)
    return k


def fail(k):
    raise ValueError(f"job {k} fails")
