"""SIGKILL during a short optimization, then ``--resume``: equal to the uninterrupted run bit
for bit (docs/optimize.md, "What survives what").

The child process (kill_tools) runs the coarse fault run of fault_tools on the fake physics
and is killed at a random moment (seeded), or kills itself just before its k-th commit point
(the k-th ``os.replace``/``os.fsync`` of its writes). The resume, in this process, must give
the uninterrupted run's checkpoint, iteration files, thickness file, convergence table and
summary (less its timing), from the same warm starts, and leave no temporary file behind.
"""

from __future__ import annotations

import logging
import random

import pytest
from fake_physics import WarmFakePhysics
from fault_tools import fingerprint, make_runs, optimize_argv, run_cli
from kill_tools import finish, spawn

DELAY = 0.15  # s per evaluation of the child: its evaluations span about 1 s
N_COMMITS = 66  # commit points of the coarse run from an empty folder (checked below)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return make_runs(tmp_path_factory.mktemp("kill"))


def _child(runs, out, kill_at=None):
    return spawn(f"import fault_tools; fault_tools.resume_in_child({str(out)!r}, "
                 f"{str(runs['config'])!r}, {DELAY}, {kill_at})")


def _resume_equals_the_uninterrupted_run(runs, out, caplog):
    fp = WarmFakePhysics()
    with caplog.at_level(logging.WARNING):
        assert run_cli(optimize_argv(out, runs["config"], resume=True), fp) == 0
    assert fingerprint(out) == fingerprint(runs["ref"])
    n = len(fp.received)
    assert n == 0 or fp.received == runs["received"][-n:]
    assert not [p for p in out.parent.rglob(".*") if ".tmp-" in p.name or ".old-" in p.name]


@pytest.mark.parametrize("seed", [0, 1, *(pytest.param(s, marks=pytest.mark.slow) for s in range(2, 12))])
def test_a_run_killed_at_a_random_moment_resumes_to_the_uninterrupted_run(runs, tmp_path, caplog, seed):
    """Killed once (twice for odd seeds: the resume is killed too) at a moment drawn uniformly
    over the span of its evaluations.
    """
    rng, out = random.Random(seed), tmp_path / "run"
    span = DELAY * len(runs["received"])
    for _ in range(1 + seed % 2):
        assert finish(_child(runs, out), kill_after=rng.uniform(0.0, span)) == -9
    _resume_equals_the_uninterrupted_run(runs, out, caplog)


@pytest.mark.parametrize("kill_at", [
    N_COMMITS // 2, *(pytest.param(k, marks=pytest.mark.slow) for k in range(N_COMMITS - 1) if k != N_COMMITS // 2)])
def test_a_run_killed_at_each_commit_point_resumes_to_the_uninterrupted_run(runs, tmp_path, caplog, kill_at):
    out = tmp_path / "run"
    assert finish(_child(runs, out, kill_at)) == -9
    _resume_equals_the_uninterrupted_run(runs, out, caplog)


@pytest.mark.slow
def test_a_run_killed_at_its_last_commit_point_resumes_and_there_is_no_later_one(runs, tmp_path, caplog):
    """The last commit point, N_COMMITS - 1 (so the sweep above covers the whole run): killed
    there, the run resumes to the uninterrupted run; with the kill set beyond it, the child
    finishes as the uninterrupted run.
    """
    assert finish(_child(runs, tmp_path / "a" / "run", N_COMMITS - 1)) == -9
    _resume_equals_the_uninterrupted_run(runs, tmp_path / "a" / "run", caplog)
    assert finish(_child(runs, tmp_path / "b", N_COMMITS)) == 0
    assert fingerprint(tmp_path / "b") == fingerprint(runs["ref"])
