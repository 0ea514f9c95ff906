"""Independent jobs side by side: in this process, on local processes, or on a Dask cluster.

A job (:class:`Job`) is a call of a module-level function that writes one results folder and
returns a small JSON-ready record. A job must be safe to run again after an interruption: it
resumes from what its folder holds (an optimization from its checkpoint, a forward run from
scratch, since its folder is written atomically or not at all). That is what makes a lost
worker harmless: its job is submitted again and picks up where the folder stands.

:func:`run_jobs` runs a list of jobs on the workers a :class:`Workers` names:

* ``Workers()`` (one worker, no scheduler): one after the other in this process, exactly as
  a loop would;
* ``Workers(n)``: ``n`` local processes. They are started with ``spawn`` (a forked child of a
  process that has started JAX's or OpenMP's threads can deadlock), and each is pinned: the
  thread counts of OpenMP, OpenBLAS, MKL and Numba are set to its share of the cores before
  it loads those libraries, and its CPU affinity to its own cores, so that ``n`` processes
  share the machine instead of each starting a thread per core and fighting over them (XLA
  sizes its thread pool by the affinity). A worker that dies (killed, out of memory) breaks
  the pool: the pool is started again and the unfinished jobs are submitted again, each at
  most ``retries`` more times;
* ``Workers(n, scheduler="local")``: a ``distributed.LocalCluster`` of ``n`` single-threaded
  worker processes with the same pinning; ``Workers(scheduler="tcp://host:8786")``: the
  workers of a running Dask scheduler (their threads are set where they are started, e.g.
  ``dask worker --nthreads 1``; docs/parallel.md). Dask submits the job of a lost worker
  again by itself (``distributed.scheduler.allowed-failures``, 3 by default). Dask is the
  optional extra ``flapshell[dask]``; the other modes need nothing beyond the standard
  library.

Each job's result is returned under its key, in the order the jobs were given; an exception
a job raises is raised by :func:`run_jobs` once the running jobs have finished (the jobs not
yet started are cancelled), so a job that wants a failure recorded and the others run on
returns a record of it instead.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from flapshell.runtime import setup

log = logging.getLogger(__name__)

#: the environment variables that fix a process's thread counts (read when each library loads)
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
#: the scheduler addresses Dask accepts besides "local"
SCHEDULER_PROTOCOLS = ("tcp://", "tls://", "inproc://", "ucx://", "ws://", "wss://")


class JobLost(RuntimeError):
    """A job whose worker was lost more often than its retries allow."""


@dataclass(frozen=True)
class Job:
    """One unit of work: ``fn(*args, **kwargs)`` under the name ``key``.

    ``fn`` must be a module-level function and the arguments picklable when the job runs on
    another process.
    """

    key: str
    fn: Callable
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)

    def __call__(self):
        """Run the job here; its result."""
        return self.fn(*self.args, **self.kwargs)


@dataclass(frozen=True)
class Workers:
    """Where :func:`run_jobs` runs its jobs (module docstring).

    workers : int >= 1, local processes or LocalCluster workers (1 with no scheduler: this
        process). scheduler : None (local processes), "local" (a Dask LocalCluster of
        ``workers`` workers) or the address of a running Dask scheduler. retries : int >= 0,
        how often a job of a dead local process is submitted again.
    """

    workers: int = 1
    scheduler: str | None = None
    retries: int = 2

    def __post_init__(self) -> None:
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise ValueError(f"workers = {self.workers!r} must be an integer >= 1")
        if isinstance(self.retries, bool) or not isinstance(self.retries, int) or self.retries < 0:
            raise ValueError(f"retries = {self.retries!r} must be an integer >= 0")
        s = self.scheduler
        if s is not None and not (s == "local" or s.startswith(SCHEDULER_PROTOCOLS)):
            raise ValueError(f"scheduler = {s!r} must be 'local' (a Dask LocalCluster) or a Dask scheduler "
                             f"address starting with one of {', '.join(SCHEDULER_PROTOCOLS)}")

    @property
    def serial(self) -> bool:
        """True when the jobs run one after the other in this process."""
        return self.scheduler is None and self.workers == 1

    def describe(self) -> str:
        """One line naming where the jobs run."""
        if self.serial:
            return "this process"
        if self.scheduler is None:
            return f"{self.workers} local processes"
        if self.scheduler == "local":
            return f"a Dask LocalCluster of {self.workers} workers"
        return f"the Dask scheduler at {self.scheduler}"


def core_shares(n_workers: int, cores: Sequence[int] | None = None) -> list[list[int]]:
    """The cores of each of ``n_workers`` workers: the available cores (``os.sched_getaffinity``)
    dealt out in contiguous blocks, one block per worker, or worker k on core k mod n_cores when
    there are more workers than cores.
    """
    cores = sorted(os.sched_getaffinity(0) if cores is None else cores)
    if n_workers >= len(cores):
        return [[cores[k % len(cores)]] for k in range(n_workers)]
    size, extra = divmod(len(cores), n_workers)
    out, start = [], 0
    for k in range(n_workers):
        stop = start + size + (1 if k < extra else 0)
        out.append(cores[start:stop])
        start = stop
    return out


def thread_environment(threads: int) -> dict[str, str]:
    """The environment that sets every threaded library of a worker to ``threads`` threads."""
    return {name: str(threads) for name in THREAD_VARIABLES}


def _pin(shares: list[list[int]], counter) -> None:
    """Process-pool initializer: the next share of the cores becomes this process's affinity,
    and the process is set up for it (:func:`flapshell.runtime.setup`, which reads the
    affinity) before its first job.
    """
    with counter.get_lock():
        k = counter.value
        counter.value += 1
    os.sched_setaffinity(0, shares[k % len(shares)])
    setup()


def pin_worker(cores: Sequence[int]) -> int:
    """Pin the calling process to ``cores`` and set it up for them (for a Dask worker, before
    its first job); its pid.
    """
    os.sched_setaffinity(0, list(cores))
    setup()
    return os.getpid()


@contextmanager
def _environment(values: dict[str, str]):
    """``os.environ`` with ``values`` set, for the processes started inside the block."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_jobs(jobs: Sequence[Job], workers: Workers = Workers(),
             done: Callable[[str, Any], None] | None = None) -> dict[str, Any]:
    """Run ``jobs`` on ``workers``; their results by key, in the order of ``jobs``.

    ``done(key, result)`` is called in this process as each job finishes (in the order they
    finish). Raises the first exception a job raised, after the running jobs have finished;
    :class:`JobLost` when a job's local process died more than ``workers.retries`` times.
    """
    keys = [j.key for j in jobs]
    if len(set(keys)) != len(keys):
        raise ValueError(f"job keys must be unique, got {keys}")
    if not jobs:
        return {}
    if workers.serial:
        results = {}
        for j in jobs:
            results[j.key] = j()
            if done is not None:
                done(j.key, results[j.key])
        return results
    if workers.scheduler is None:
        results = _run_local(jobs, workers, done)
    else:
        results = _run_dask(jobs, workers, done)
    return {k: results[k] for k in keys}


def _run_local(jobs: Sequence[Job], workers: Workers, done) -> dict[str, Any]:
    """The jobs on a pool of pinned spawned processes, the pool started again when one dies."""
    n = min(workers.workers, len(jobs))
    shares = core_shares(n)
    ctx = multiprocessing.get_context("spawn")
    pending = list(jobs)
    attempts = {j.key: 0 for j in jobs}
    results: dict[str, Any] = {}
    error: BaseException | None = None
    while pending and error is None:
        counter = ctx.Value("i", 0)
        # the pool starts its processes as jobs are submitted: the environment stays set meanwhile
        with (_environment(thread_environment(max(1, min(len(s) for s in shares)))),
              cf.ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_pin,
                                     initargs=(shares, counter)) as pool):
            futures = {pool.submit(j.fn, *j.args, **j.kwargs): j for j in pending}
            for j in pending:
                attempts[j.key] += 1
            broken = []
            for fut in cf.as_completed(futures):
                j = futures[fut]
                try:
                    results[j.key] = fut.result()
                except BrokenProcessPool:
                    broken.append(j)
                    continue
                except BaseException as exc:  # the job's own failure: finish the others, then raise
                    if error is None:
                        error = exc
                        for f in futures:
                            f.cancel()
                    continue
                if done is not None:
                    done(j.key, results[j.key])
        lost = [j for j in broken if j.key not in results]
        for j in lost:
            if attempts[j.key] > workers.retries:
                raise JobLost(f"job {j.key!r}: its worker process died {attempts[j.key]} times "
                              f"(retries = {workers.retries})")
            log.warning("job %s: its worker process died; submitting it again (attempt %d)",
                        j.key, attempts[j.key] + 1)
        pending = lost
    if error is not None:
        raise error
    return results


def _run_dask(jobs: Sequence[Job], workers: Workers, done) -> dict[str, Any]:
    """The jobs on a Dask LocalCluster or a running scheduler."""
    try:
        import distributed
    except ImportError as exc:
        raise ValueError(f"scheduler = {workers.scheduler!r} needs Dask: pip install 'flapshell[dask]'") from exc
    if workers.scheduler == "local":
        shares = core_shares(workers.workers)
        threads = max(1, min(len(s) for s in shares))
        cluster = distributed.LocalCluster(n_workers=workers.workers, threads_per_worker=1, processes=True,
                                           env=thread_environment(threads), dashboard_address=None,
                                           silence_logs=logging.WARNING)
        client = distributed.Client(cluster)
        try:
            for addr, cores in zip(sorted(client.scheduler_info()["workers"]), shares, strict=False):
                client.run(pin_worker, cores, workers=[addr])
            return _gather(distributed, client, jobs, done)
        finally:
            client.close()
            cluster.close()
    with distributed.Client(workers.scheduler) as client:
        return _gather(distributed, client, jobs, done)


def _gather(distributed, client, jobs: Sequence[Job], done) -> dict[str, Any]:
    """Submit ``jobs`` to a Dask ``client`` (never cached: pure=False) and collect them."""
    futures = {client.submit(j.fn, *j.args, key=f"flapshell-{j.key}", pure=False, **j.kwargs): j
               for j in jobs}
    results: dict[str, Any] = {}
    error: BaseException | None = None
    for fut in distributed.as_completed(futures):
        j = futures[fut]
        try:
            results[j.key] = fut.result()
        except BaseException as exc:
            if error is None:
                error = exc
                for f in futures:
                    if not f.done():
                        f.cancel()
            continue
        if done is not None:
            done(j.key, results[j.key])
    if error is not None:
        raise error
    return results
