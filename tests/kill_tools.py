"""SIGKILL for the kill tests: a child process, started with ``python -c``, that is killed at
a chosen moment or kills itself at a chosen commit point of its writes.

A commit point is a call of ``os.replace`` or ``os.fsync`` on a path in the folder watched or
beside it (where its temporary and previous versions are):
every write of flapshell's results and checkpoints is made durable and put in place by these
two calls, so a kill just before the k-th one, for each k, stops the writer at each place
where a file or folder is complete in its temporary place and not yet moved.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def arm(kill_at: int, under: str | Path) -> None:
    """Make this process send itself SIGKILL just before its ``kill_at``-th commit point (counted
    from 0) in the folder ``under`` or beside it.
    """
    under, calls = str(Path(under).resolve().parent), [0]

    def touches(args) -> bool:
        paths = [os.readlink(f"/proc/self/fd/{a}") if isinstance(a, int) else os.fspath(a) for a in args]
        return any(os.path.abspath(p).startswith(under) for p in paths)

    def wrap(f):
        def commit(*args, **kwargs):
            if touches(args[:2]):
                if calls[0] == kill_at:
                    os.kill(os.getpid(), signal.SIGKILL)
                calls[0] += 1
            return f(*args, **kwargs)
        return commit

    os.replace, os.fsync = wrap(os.replace), wrap(os.fsync)


def ready() -> None:
    """Tell the parent that the set-up (imports, runtime) is done and the work starts."""
    print("ready", flush=True)


def spawn(code: str) -> subprocess.Popen:
    """``python -c code`` with the test folders on its path; returns once it says ready."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), str(TESTS / "optimize")]))
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if line.strip() != "ready":
        proc.wait()
        raise RuntimeError(f"the child did not start: {line}{proc.stderr.read()}")
    return proc


def finish(proc: subprocess.Popen, kill_after: float | None = None, timeout: float = 300) -> int:
    """Wait for ``proc`` (SIGKILL it after ``kill_after`` s if given); its return code."""
    if kill_after is not None:
        time.sleep(kill_after)
        proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=timeout)
    return proc.returncode


def run_main_in_child(argv: list[str], kill_at: int | None, under: str, aero_only: bool = False) -> None:
    """The child's work for a ``flapshell`` command: ``main(argv)``, killed at commit point
    ``kill_at`` under ``under``; ``aero_only``: ``verify`` runs the aero cases only.
    """
    from flapshell.runtime import setup

    setup()
    from flapshell.cli import main
    if aero_only:
        from flapshell.verification import aero, suite
        suite.CAPABILITIES = {"aero": aero}
    if kill_at is not None:
        arm(kill_at, under)
    ready()
    sys.exit(main(argv))
