"""Tests of the MMA driver (flapshell.optimize.driver) and its checkpoint
(flapshell.optimize.checkpoint, .settings): resume, failures, inputs.
"""

import json
import logging
import shutil
from dataclasses import replace

import numpy as np
import pytest
from mma_problems import (
    BEAM_BOUNDS,
    BEAM_F_STAR,
    BEAM_X0,
    TOY_BOUNDS,
    TOY_F_STAR,
    TOY_X0,
    TOY_X_STAR,
    beam,
    beam_x_star,
    toy,
)

from flapshell.io import DamagedFileError
from flapshell.optimize.checkpoint import FORMAT, design_key, iteration_files, load_iteration, prune, read_history
from flapshell.optimize.driver import EvaluationFailed, OptimizationFailed, run_mma
from flapshell.optimize.mma import MMASettings, MMAState, mma_update
from flapshell.optimize.settings import RunSettings, settings_changes, stored_settings


class Interrupted(BaseException):
    """Stands in for KeyboardInterrupt / a killed job: not an EvaluationFailed."""


def _interrupted_after(n: int):
    """The toy problem, interrupted (not a failed evaluation) at its call n + 1."""
    calls = {"n": 0}

    def interrupted(x):
        if calls["n"] == n:
            raise Interrupted()
        calls["n"] += 1
        return toy(x)

    return interrupted


def test_run_writes_every_iteration(tmp_path):
    res = run_mma(beam, BEAM_X0, *BEAM_BOUNDS, RunSettings(max_iter=15), tmp_path)
    assert res.converged
    assert res.iterations <= 15
    assert abs(res.f0 - BEAM_F_STAR) / BEAM_F_STAR < 1e-8
    np.testing.assert_allclose(res.x, beam_x_star(), atol=1e-5)
    hist = read_history(tmp_path)
    np.testing.assert_array_equal(hist["iteration"], np.arange(res.iterations))
    assert list(hist) == ["iteration", "objective", "constraint_1", "max_violation", "kkt",
                          "stationarity", "rel_change", "step", "move", "n_failed", "x_sha1"]
    files = sorted(p.name for p in (tmp_path / "iterations").iterdir())
    assert files == [f"iter_{k:04d}.npz" for k in range(res.iterations)]
    for k in range(res.iterations):
        rec = load_iteration(tmp_path, k)
        f0, g, fv, J = beam(rec["x"])
        assert float(rec["f0"]) == f0 and hist["objective"][k] == f0
        assert hist["stationarity"][k] == float(rec["stationarity"])
        assert hist["x_sha1"][k] == design_key(rec["x"])
        np.testing.assert_array_equal(rec["df0dx"], g)
        np.testing.assert_array_equal(rec["dfdx"], J)
        np.testing.assert_array_equal(rec["fval"], fv)
        assert rec["low"].shape == rec["upp"].shape == (5,)
        assert np.all(rec["low"] < rec["x"]) and np.all(rec["x"] < rec["upp"])
        if k > 0:  # the next design is the checkpointed state's x, evaluated next
            np.testing.assert_array_equal(load_iteration(tmp_path, k - 1)["state_x"], rec["x"])
    assert bool(load_iteration(tmp_path, res.iterations - 1)["converged"])
    assert not list(tmp_path.rglob("*.tmp"))


def test_resume_is_bit_for_bit(tmp_path):
    """Interrupt at iteration 4, resume, and compare every checkpoint with an uninterrupted run."""
    settings = RunSettings(mma=MMASettings(kkt_tol=0.0, f_tol=0.0), max_iter=12)
    ref = run_mma(toy, TOY_X0, *TOY_BOUNDS, settings, tmp_path / "ref")
    assert ref.iterations == 12
    assert not ref.converged and ref.reason == "max_iter = 12 reached without meeting the stopping rule"

    interrupted = _interrupted_after(4)
    run_dir = tmp_path / "run"
    with pytest.raises(Interrupted):
        run_mma(interrupted, TOY_X0, *TOY_BOUNDS, settings, run_dir)
    assert len(list((run_dir / "iterations").iterdir())) == 4
    assert len(read_history(run_dir)["iteration"]) == 4
    with pytest.raises(ValueError, match="resume=True"):
        run_mma(toy, TOY_X0, *TOY_BOUNDS, settings, run_dir)
    res = run_mma(toy, TOY_X0, *TOY_BOUNDS, settings, run_dir, resume=True)
    assert res.iterations == 12
    for k in range(12):
        a, b = load_iteration(tmp_path / "ref", k), load_iteration(run_dir, k)
        assert a.keys() == b.keys()
        for key in a:
            assert np.array_equal(a[key], b[key]), (k, key)
    assert (run_dir / "history.csv").read_text() == (tmp_path / "ref" / "history.csv").read_text()
    np.testing.assert_allclose(res.x, TOY_X_STAR, atol=1e-6)
    # Resuming a finished run with a larger budget continues from the last iterate.
    more = run_mma(toy, TOY_X0, *TOY_BOUNDS, RunSettings(mma=settings.mma, max_iter=13),
                   run_dir, resume=True)
    assert more.iterations == 13 and more.reason.startswith("max_iter = 13 reached")


def test_resume_refuses_other_settings(tmp_path):
    run_mma(toy, TOY_X0, *TOY_BOUNDS, RunSettings(max_iter=3), tmp_path)
    with pytest.raises(ValueError, match=r"settings mma\.move differ .* change_settings=True "
                                         r"to apply them from iteration 3 on"):
        run_mma(toy, TOY_X0, *TOY_BOUNDS, RunSettings(mma=MMASettings(move=0.2), max_iter=5),
                tmp_path, resume=True)
    for change in (False, True):  # other bounds make another problem
        with pytest.raises(ValueError, match="bounds xmin, xmax differ"):
            run_mma(toy, TOY_X0, 0.0, 6.0, RunSettings(max_iter=5), tmp_path, resume=True,
                    change_settings=change)
    assert len(read_history(tmp_path)["iteration"]) == 3  # nothing ran
    assert settings_changes(tmp_path) == []


def _checkpoints_equal(dir_a, dir_b, iterations) -> None:
    for k in iterations:
        a, b = load_iteration(dir_a, k), load_iteration(dir_b, k)
        assert a.keys() == b.keys()
        for key in a:
            assert np.array_equal(a[key], b[key]), (k, key)


def test_settings_change_at_a_resume_is_recorded_and_applies_from_there(tmp_path, caplog):
    """A resume with change_settings: the iterations before the change are those of the old
    settings, the step of the first new iteration is MMA's with the new settings from the
    checkpointed state, the change is recorded, and a later resume is bit for bit again.
    """
    old = RunSettings(mma=MMASettings(kkt_tol=0.0, f_tol=0.0), max_iter=10)
    new = RunSettings(mma=MMASettings(kkt_tol=0.0, f_tol=0.0, asymin=1e-3, asyincr=1.1),
                      max_iter=10)
    run_mma(toy, TOY_X0, *TOY_BOUNDS, replace(old, max_iter=4), tmp_path / "run")
    with caplog.at_level(logging.WARNING, logger="flapshell.optimize"):
        run_mma(toy, TOY_X0, *TOY_BOUNDS, new, tmp_path / "run", resume=True,
                change_settings=True)
    assert any("settings changed from iteration 4 on: mma.asyincr 1.2 -> 1.1, "
               "mma.asymin 0.01 -> 0.001" in r.getMessage() for r in caplog.records)
    assert settings_changes(tmp_path / "run") == [
        {"from_iteration": 4, "changed": {"mma.asyincr": [1.2, 1.1], "mma.asymin": [0.01, 1e-3]}}]
    assert stored_settings(tmp_path / "run", 10) == new
    # Before the change: the old settings' iterates.
    ref_old = run_mma(toy, TOY_X0, *TOY_BOUNDS, old, tmp_path / "old")
    _checkpoints_equal(tmp_path / "old", tmp_path / "run", range(4))
    # From the change on: MMA with the new settings from the state of iteration 3.
    state = MMAState.from_arrays({k[len("state_"):]: v for k, v in
                                  load_iteration(tmp_path / "run", 3).items()
                                  if k.startswith("state_")})
    step, _ = mma_update(state, *toy(state.x), TOY_BOUNDS, new.mma)
    np.testing.assert_array_equal(load_iteration(tmp_path / "run", 4)["state_x"], step.x)
    step_old, _ = mma_update(state, *toy(state.x), TOY_BOUNDS, old.mma)
    assert not np.array_equal(step.x, step_old.x)  # the change is not a no-op
    assert ref_old.iterations == 10
    # Interrupted after the change and resumed with the stored settings: bit for bit.
    interrupted = _interrupted_after(2)
    run_mma(toy, TOY_X0, *TOY_BOUNDS, replace(old, max_iter=4), tmp_path / "again")
    with pytest.raises(Interrupted):
        run_mma(interrupted, TOY_X0, *TOY_BOUNDS, new, tmp_path / "again", resume=True,
                change_settings=True)
    with pytest.raises(ValueError, match="mma.asymin"):  # the old settings are now the change
        run_mma(toy, TOY_X0, *TOY_BOUNDS, old, tmp_path / "again", resume=True)
    run_mma(toy, TOY_X0, *TOY_BOUNDS, stored_settings(tmp_path / "again", 10),
            tmp_path / "again", resume=True)
    _checkpoints_equal(tmp_path / "run", tmp_path / "again", range(10))
    assert settings_changes(tmp_path / "again") == settings_changes(tmp_path / "run")


def test_a_finished_run_continues_only_if_the_changed_settings_reject_its_stop(tmp_path,
                                                                               caplog):
    """A run stopped on the objective-change branch, resumed with f_tol = 0, goes on from its
    stored state to the KKT stop; a change that its last iterate still satisfies runs nothing.
    """
    loose = RunSettings(mma=MMASettings(kkt_tol=1e-8, f_tol=1e-1, x_tol=1.0), max_iter=30)
    first = run_mma(toy, TOY_X0, *TOY_BOUNDS, loose, tmp_path)
    assert first.converged and first.reason.startswith("relative objective change")
    n = first.iterations
    seen = []

    def counted(x):
        seen.append(x.copy())
        return toy(x)

    with caplog.at_level(logging.WARNING, logger="flapshell.optimize"):
        same = run_mma(counted, TOY_X0, *TOY_BOUNDS, replace(loose, mma=replace(loose.mma,
                       asymin=1e-3)), tmp_path, resume=True, change_settings=True)
    assert seen == [] and same.iterations == n and settings_changes(tmp_path) == []
    assert any("the run is finished" in r.getMessage() and "is not applied" in r.getMessage()
               for r in caplog.records)
    caplog.clear()
    strict = replace(loose, mma=replace(loose.mma, f_tol=0.0))
    with caplog.at_level(logging.WARNING, logger="flapshell.optimize"):
        res = run_mma(counted, TOY_X0, *TOY_BOUNDS, strict, tmp_path, resume=True,
                      change_settings=True)
    assert any(f"iteration {n - 1} met the stopping rule of the stored settings" in
               r.getMessage() for r in caplog.records)
    np.testing.assert_array_equal(seen[0], load_iteration(tmp_path, n - 1)["state_x"])
    assert res.converged and res.reason.startswith("kkt residual") and res.iterations > n
    assert abs(res.f0 - TOY_F_STAR) / TOY_F_STAR < 1e-8
    assert settings_changes(tmp_path) == [
        {"from_iteration": n, "changed": {"mma.f_tol": [0.1, 0.0]}}]
    assert bool(load_iteration(tmp_path, n - 1)["converged"])  # its own settings' verdict


def test_a_second_change_before_any_iteration_replaces_the_first(tmp_path):
    run_mma(toy, TOY_X0, *TOY_BOUNDS, RunSettings(max_iter=3), tmp_path)

    def refuse(x):
        raise Interrupted()

    for asymin in (1e-3, 2e-3):
        with pytest.raises(Interrupted):
            run_mma(refuse, TOY_X0, *TOY_BOUNDS, RunSettings(mma=MMASettings(asymin=asymin),
                    max_iter=5), tmp_path, resume=True, change_settings=True)
    assert settings_changes(tmp_path) == [
        {"from_iteration": 3, "changed": {"mma.asymin": [0.01, 2e-3]}}]
    assert stored_settings(tmp_path, 5).mma.asymin == 2e-3


def test_failed_evaluation_steps_back_and_shrinks_move(tmp_path, caplog):
    """Two failures at iteration 2 (calls 3 and 4): two step-backs, move limit halved twice."""
    calls = {"n": 0, "fail_at": {3, 4}}
    trials = []

    def flaky(x):
        trials.append(x.copy())
        calls["n"] += 1
        if calls["n"] in calls["fail_at"]:
            raise EvaluationFailed("Newton iteration diverged")
        return toy(x)

    settings = RunSettings(max_iter=30)
    with caplog.at_level(logging.WARNING, logger="flapshell.optimize"):
        res = run_mma(flaky, TOY_X0, *TOY_BOUNDS, settings, tmp_path)
    warnings = [r for r in caplog.records if "evaluation failed" in r.getMessage()]
    assert len(warnings) == 2
    assert "Newton iteration diverged" in warnings[0].getMessage()
    hist = read_history(tmp_path)
    np.testing.assert_array_equal(hist["n_failed"][:4], [0, 0, 2, 0])
    # Iteration 2 was first tried at trials[2], then at the halved step trials[3] and
    # trials[4]; trials[4] was accepted.
    x_acc = load_iteration(tmp_path, 1)["x"]
    np.testing.assert_array_equal(trials[3], x_acc + 0.5 * (trials[2] - x_acc))
    np.testing.assert_array_equal(trials[4], x_acc + 0.5 * (trials[3] - x_acc))
    rec = load_iteration(tmp_path, 2)
    np.testing.assert_array_equal(rec["x"], trials[4])
    assert float(rec["move"]) == 0.5 * 0.5 * 0.5
    assert hist["move"][1] == 0.5 and hist["move"][2] == 0.125
    # Iterations 3 and 4 were evaluated at the first try: the move limit regrows by
    # move_regrow = 2 up to mma.move = 0.5.
    np.testing.assert_array_equal(hist["move"][3:5], [0.25, 0.5])
    assert set(hist["move"][5:]) <= {0.5}
    # The failed trial designs never appear as accepted iterates.
    accepted = [load_iteration(tmp_path, k)["x"] for k in range(res.iterations)]
    assert not any(np.array_equal(a, trials[2]) or np.array_equal(a, trials[3])
                   for a in accepted)
    assert res.converged
    assert abs(res.f0 - TOY_F_STAR) / TOY_F_STAR < 1e-8
    assert res.n_failed_total == 2


def test_move_regrow_one_keeps_the_reduced_move_limit(tmp_path):
    """move_regrow = 1: the old rule, a reduced move limit stays reduced."""
    calls = {"n": 0}

    def flaky(x):
        calls["n"] += 1
        if calls["n"] == 3:
            raise EvaluationFailed("diverged")
        return toy(x)

    run_mma(flaky, TOY_X0, *TOY_BOUNDS, RunSettings(max_iter=8, move_regrow=1.0), tmp_path)
    hist = read_history(tmp_path)
    np.testing.assert_array_equal(hist["move"], [0.5, 0.5] + [0.25] * 6)


def test_move_adapt_shrinks_after_a_worse_feasible_objective(tmp_path, caplog):
    """move_adapt: an iteration whose (feasible) objective is worse than the previous one's
    halves the move limit before its step; improving iterations regrow it; without the
    option the same evaluations keep the full move limit.
    """
    def bumped(x):
        f0, df0, fv, dfv = toy(x)
        calls["n"] += 1
        return (f0 + 5.0 if calls["n"] == 5 else f0), df0, fv, dfv

    calls = {"n": 0}
    mma = MMASettings(feas_tol=1e-4)
    run_mma(bumped, TOY_X0, *TOY_BOUNDS, RunSettings(mma=mma, max_iter=6), tmp_path / "plain")
    assert set(read_history(tmp_path / "plain")["move"]) == {0.5}
    calls["n"] = 0
    with caplog.at_level(logging.INFO, logger="flapshell.optimize"):
        run_mma(bumped, TOY_X0, *TOY_BOUNDS, RunSettings(mma=mma, max_iter=6, move_adapt=True),
                tmp_path / "adapt")
    hist = read_history(tmp_path / "adapt")
    assert hist["max_violation"][3] <= 1e-4 and hist["max_violation"][4] <= 1e-4
    np.testing.assert_array_equal(hist["move"], [0.5, 0.5, 0.5, 0.5, 0.25, 0.5])
    assert any("iteration 4: objective" in r.getMessage() and "move limit 0.5 -> 0.25" in r.getMessage()
               for r in caplog.records)
    with pytest.raises(ValueError, match="move_adapt = 1 must be True or False"):
        RunSettings(move_adapt=1)
    with pytest.raises(ValueError, match=r"move_adapt_tol = 1.0 is outside its allowed range \[0, 1\)"):
        RunSettings(move_adapt_tol=1.0)


def test_move_adapt_tol_ignores_a_worsening_below_it(tmp_path):
    """move_adapt_tol: the same bump (5 on an objective of size 1-10) shrinks the move limit
    under a tolerance of 0.01, not under one of 0.9 (a worsening within the evaluations' noise
    leaves the step alone).
    """
    def bumped(x):
        f0, df0, fv, dfv = toy(x)
        calls["n"] += 1
        return (f0 + 5.0 if calls["n"] == 5 else f0), df0, fv, dfv

    mma = MMASettings(feas_tol=1e-4)
    moves = {}
    for tol in (0.01, 0.9):
        calls = {"n": 0}
        run_mma(bumped, TOY_X0, *TOY_BOUNDS,
                RunSettings(mma=mma, max_iter=6, move_adapt=True, move_adapt_tol=tol),
                tmp_path / f"tol{tol}")
        hist = read_history(tmp_path / f"tol{tol}")
        moves[tol] = list(hist["move"])
        bump = (hist["objective"][4] - hist["objective"][3]) / abs(hist["objective"][3])
        assert 0.01 < bump < 0.9
    assert moves[0.01] == [0.5, 0.5, 0.5, 0.5, 0.25, 0.5]
    assert moves[0.9] == [0.5] * 6


def test_a_checkpoint_of_another_format_is_refused(tmp_path):
    """A settings.json without this code's checkpoint format (an older one) is refused with a
    message naming the file and the format, before anything runs.
    """
    run_mma(toy, TOY_X0, *TOY_BOUNDS, RunSettings(max_iter=3), tmp_path)
    path = tmp_path / "settings.json"
    stored = json.loads(path.read_text())
    assert stored["format"] == FORMAT
    del stored["format"]
    path.write_text(json.dumps(stored))
    with pytest.raises(ValueError, match=rf"settings.json is a checkpoint of format None; this "
                                         rf"flapshell reads format {FORMAT} only"):
        run_mma(toy, TOY_X0, *TOY_BOUNDS, RunSettings(max_iter=5), tmp_path, resume=True)
    assert len(read_history(tmp_path)["iteration"]) == 3


def test_a_pruned_checkpoint_resumes_bit_for_bit(tmp_path):
    """With all but the last two iteration files removed (checkpoint.prune), a resume computes
    what the full checkpoint does: the history and the later iteration files are equal.
    """
    settings = RunSettings(mma=MMASettings(kkt_tol=0.0, f_tol=0.0), max_iter=10)
    ref = tmp_path / "ref"
    run_mma(toy, TOY_X0, *TOY_BOUNDS, settings, ref)
    run_dir = tmp_path / "run"
    run_mma(toy, TOY_X0, *TOY_BOUNDS, replace(settings, max_iter=6), run_dir)
    removed = prune(run_dir)
    assert [k for k, _ in iteration_files(run_dir)] == [4, 5] and len(removed) == 4
    with pytest.raises(ValueError, match="keep = 1"):
        prune(run_dir, keep=1)
    run_mma(toy, TOY_X0, *TOY_BOUNDS, settings, run_dir, resume=True)
    assert (run_dir / "history.csv").read_text() == (ref / "history.csv").read_text()
    _checkpoints_equal(ref, run_dir, range(4, 10))


def test_a_history_one_row_short_is_completed_from_the_last_iteration(tmp_path):
    """An interruption between an iteration file and its history row: the resume takes the
    row from the file, and the run continues as an uninterrupted one.
    """
    settings = RunSettings(mma=MMASettings(kkt_tol=0.0, f_tol=0.0), max_iter=8)
    ref = tmp_path / "ref"
    run_mma(toy, TOY_X0, *TOY_BOUNDS, settings, ref)
    run_dir = tmp_path / "run"
    run_mma(toy, TOY_X0, *TOY_BOUNDS, replace(settings, max_iter=5), run_dir)
    lines = (run_dir / "history.csv").read_text().splitlines(keepends=True)
    (run_dir / "history.csv").write_text("".join(lines[:-1]))
    run_mma(toy, TOY_X0, *TOY_BOUNDS, settings, run_dir, resume=True)
    assert (run_dir / "history.csv").read_text() == (ref / "history.csv").read_text()


def test_a_damaged_history_is_rebuilt_from_the_iteration_files(tmp_path, caplog):
    """Rows lost before the last iteration file (a truncated or overwritten history.csv) are
    rebuilt from the iteration files, with a warning; with those pruned the resume stops with
    an error naming history.csv and what to do.
    """
    settings = RunSettings(mma=MMASettings(kkt_tol=0.0, f_tol=0.0), max_iter=8)
    ref = tmp_path / "ref"
    run_mma(toy, TOY_X0, *TOY_BOUNDS, settings, ref)
    want = (ref / "history.csv").read_text()
    lines = want.splitlines(keepends=True)
    run_dir = tmp_path / "run"
    shutil.copytree(ref, run_dir)
    for damaged in ("".join(lines[:2]), "garbage\n" + "".join(lines[1:]), "\x00\xff" * 50):
        (run_dir / "history.csv").write_text(damaged)
        with caplog.at_level(logging.WARNING):
            run_mma(toy, TOY_X0, *TOY_BOUNDS, settings, run_dir, resume=True)
        assert "rebuilt from the iteration files" in caplog.text
        assert (run_dir / "history.csv").read_text() == want
    prune(run_dir)
    (run_dir / "history.csv").write_text("".join(lines[:2]))
    with pytest.raises(DamagedFileError, match=r"history.csv holds 1 of the 7 rows before iteration 7, and the "
                                               r"iteration files cannot replace it \(iter_0000.npz does not "
                                               r"exist\); restore history.csv from a copy of the run, or start"):
        run_mma(toy, TOY_X0, *TOY_BOUNDS, settings, run_dir, resume=True)


def test_gives_up_after_consecutive_failures(tmp_path, caplog):
    calls = {"n": 0}

    def breaks(x):
        calls["n"] += 1
        if calls["n"] > 2:
            raise EvaluationFailed("diverged")
        return toy(x)

    with caplog.at_level(logging.WARNING):
        with pytest.raises(OptimizationFailed, match="3 consecutive failed evaluations"):
            run_mma(breaks, TOY_X0, *TOY_BOUNDS, RunSettings(max_failures=3), tmp_path)
    assert calls["n"] == 2 + 3
    assert len(read_history(tmp_path)["iteration"]) == 2


def test_failure_at_start_design(tmp_path):
    def never(x):
        raise EvaluationFailed("bad start")

    with pytest.raises(OptimizationFailed, match="start design"):
        run_mma(never, TOY_X0, *TOY_BOUNDS, RunSettings(), tmp_path)


@pytest.mark.parametrize("kwargs,name", [
    (dict(max_iter=0), "max_iter"), (dict(max_failures=0), "max_failures"),
    (dict(step_back=1.0), "step_back"), (dict(move_shrink=0.0), "move_shrink"),
    (dict(move_regrow=0.5), "move_regrow"), (dict(move_regrow=11.0), "move_regrow"),
])
def test_bad_run_settings(kwargs, name):
    with pytest.raises(ValueError, match=name):
        RunSettings(**kwargs)


def test_bad_inputs(tmp_path):
    s = RunSettings(max_iter=3)
    with pytest.raises(ValueError, match="move"):
        run_mma(toy, TOY_X0, *TOY_BOUNDS, RunSettings(mma=MMASettings(move=-0.5)), tmp_path)
    with pytest.raises(ValueError, match="xmin must be < xmax"):
        run_mma(toy, TOY_X0, 5.0, 0.0, s, tmp_path / "a")
    with pytest.raises(ValueError, match="x0 must lie in"):
        run_mma(toy, [4.0, 3.0, 7.0], *TOY_BOUNDS, s, tmp_path / "b")
    with pytest.raises(ValueError, match="xmin and xmax"):
        run_mma(toy, TOY_X0, [0.0, 0.0], 5.0, s, tmp_path / "c")

    def bad_grad(x):
        f0, g, fv, J = toy(x)
        return f0, g, fv, J[:, :2]

    with pytest.raises(ValueError, match=r"dfdx has shape \(2, 2\); expected \(m, n\) = \(2, 3\)"):
        run_mma(bad_grad, TOY_X0, *TOY_BOUNDS, s, tmp_path / "d")
    with pytest.raises(ValueError, match="RunSettings"):
        run_mma(toy, TOY_X0, *TOY_BOUNDS, MMASettings(), tmp_path / "e")
