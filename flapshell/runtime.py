"""Process set-up of the public drivers: float64 JAX, a machine-wide compile cache, thread policy.

:func:`setup` is called by every public driver (and the command line) before any JAX or
Numba work; importing a flapshell module changes nothing. It is idempotent and does five
things:

* switches JAX to float64: JAX computes in float32 unless told otherwise (a float64 NumPy
  input is silently truncated);
* points JAX's persistent compilation cache at ``<cache>/jax`` (below), so that a compiled
  XLA executable is written once per machine and read back by every later process instead
  of being compiled again. Every executable is cached, however short its compilation: the
  start of a run compiles a few hundred small ones. JAX's own setting
  (``JAX_COMPILATION_CACHE_DIR``) is left alone when the user made one;
* sets ``OMP_WAIT_POLICY=PASSIVE`` unless the user has set it. Numba's parallel kernels run
  on GNU OpenMP, whose idle threads otherwise spin after each kernel; a coupled run
  alternates every few hundred microseconds between these kernels and JAX / SuperLU work,
  which the spinning threads starve (docs/performance.md, "Thread wait policy"). libgomp
  reads the variable when it is loaded, at the first parallel kernel call;
* gives the BLAS libraries (the OpenBLAS copies of NumPy and SciPy) one thread unless the user
  has set a BLAS thread count (``OPENBLAS_NUM_THREADS``, ``GOTO_NUM_THREADS``,
  ``MKL_NUM_THREADS`` or ``OMP_NUM_THREADS``). flapshell's BLAS work is small (SuperLU's
  supernodes, the 128 x 128 circulation solves, small dense products), and an idle OpenBLAS
  thread spins after each call, taking a core from the Numba and XLA threads that run next:
  with one BLAS thread every result is the same bit for bit, and as whole processes the
  coupled march took 0.91 of the time, an evaluation with its adjoint 0.86 and the rigid run
  0.60-0.79 (docs/performance.md, "Thread wait policy"). The libraries already
  loaded are limited through ``threadpoolctl``; ``OPENBLAS_NUM_THREADS=1`` in the environment
  covers those loaded later and the processes started from this one;
* runs XLA's operations on the calling thread (``--xla_cpu_multi_thread_eigen=false`` added to
  ``XLA_FLAGS``) when the process may use only one core (its CPU affinity, as in the pinned
  workers of :mod:`flapshell.parallel`, or a one-core machine), unless the user's ``XLA_FLAGS``
  names the setting. On one core XLA's thread pool only adds a hand-over per operation: the
  element tangents took 13.3 ms a call with it and 8.7 ms without, the coupled march 1.06x
  as long (docs/performance.md, "Thread wait policy"). With two cores the pool pays its way and
  stays. XLA reads the variable when JAX starts its CPU backend, at the first computation.

The cache folder is ``$FLAPSHELL_CACHE_DIR`` if set (``none`` switches the cache off), else
``$XDG_CACHE_HOME/flapshell``, else ``~/.cache/flapshell``. Numba keeps its own disk cache
of the Biot-Savart kernels beside their source (``cache=True``). A cached executable computes
the same bits as a freshly compiled one (tests/test_runtime.py).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import jax
import threadpoolctl

log = logging.getLogger(__name__)


def cache_dir() -> Path | None:
    """The flapshell cache folder (module docstring), or None when ``FLAPSHELL_CACHE_DIR=none``."""
    env = os.environ.get("FLAPSHELL_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "none") else Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "flapshell"


def thread_policy() -> None:
    """``OMP_WAIT_POLICY=PASSIVE`` unless the user has set it (module docstring); the
    Biot-Savart kernels call it before their first parallel run.
    """
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


#: the variables by which a user sets the BLAS libraries' thread count (OpenBLAS reads the
#: first three in turn, MKL its own)
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def blas_policy() -> None:
    """One BLAS thread unless the user has set a BLAS thread count (module docstring)."""
    if any(name in os.environ for name in BLAS_THREAD_VARIABLES):
        return
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    threadpoolctl.threadpool_limits(limits=1, user_api="blas")


#: the XLA setting that runs its CPU operations on a thread pool (true) or inline (false)
XLA_POOL_FLAG = "--xla_cpu_multi_thread_eigen"


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the system has one): what
    :func:`xla_policy` reads, and the command line's default number of workers.
    """
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def xla_policy() -> None:
    """XLA's operations on the calling thread when the process has one core, unless the user's
    ``XLA_FLAGS`` names the setting (module docstring).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if XLA_POOL_FLAG in flags or available_cores() != 1:
        return
    os.environ["XLA_FLAGS"] = f"{flags} {XLA_POOL_FLAG}=false".strip()


def setup() -> None:
    """Float64 JAX, the persistent compilation cache, the OpenMP wait policy, one BLAS thread
    and, on one core, XLA without its thread pool (module docstring). Idempotent; call it
    before the first JAX computation of a process.
    """
    thread_policy()
    blas_policy()
    xla_policy()
    if not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    folder = cache_dir()
    if (folder is not None and not os.environ.get("JAX_COMPILATION_CACHE_DIR")
            and jax.config.jax_compilation_cache_dir is None):
        try:
            (folder / "jax").mkdir(parents=True, exist_ok=True)
        except OSError as exc:  # a read-only home: run without the cache
            log.warning("compile cache %s is not writable (%s); compiling in every process",
                        folder / "jax", exc)
        else:
            jax.config.update("jax_compilation_cache_dir", str(folder / "jax"))
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
            jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
