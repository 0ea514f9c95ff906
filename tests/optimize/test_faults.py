"""Fault injection on the files a resume reads (docs/optimize.md, "What survives what").

Each file of a run folder is truncated, overwritten with random bytes or deleted, and the
resume (``flapshell optimize --resume``, on the fake physics) must end in one of two ways:
a documented recovery whose result equals the uninterrupted run (bit for bit: the checkpoint,
every iteration file, the thickness file, the convergence table, the summary less its
timing), or a one-line error naming the file and what to do, with exit status 2, before any
evaluation. A write that fails is reported with exit status 4 and leaves nothing torn; the
resume after it equals the uninterrupted run.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import logging
import math
import os
import shutil

import numpy as np
import pytest
from fake_physics import WarmFakePhysics
from fault_tools import (
    damage,
    fingerprint,
    last_iteration_file,
    make_runs,
    optimize_argv,
    placeholder_figures,
    run_cli,
)

from flapshell.cli import main
from flapshell.io import DamagedFileError, read_json, read_results, read_thickness
from flapshell.optimize.checkpoint import design_key, iteration_files, load_iteration

HOW = ("truncate", "garbage", "delete")
N_ELEMENTS = 64  # the coarse mesh of fault_tools: 8 x 4 panels, two triangles each


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return make_runs(tmp_path_factory.mktemp("faults"))


def _copy(runs, which, tmp_path):
    run_dir = tmp_path / which
    shutil.copytree(runs[which], run_dir)
    return run_dir


def _resume(runs, run_dir, caplog, capsys):
    fp = WarmFakePhysics()
    with caplog.at_level(logging.WARNING):
        rc = run_cli(optimize_argv(run_dir, runs["config"], resume=True), fp)
    return rc, fp, capsys.readouterr().err


def _target(run_dir, name):
    """The path of ``name`` in ``run_dir``; "last-iteration": the last iteration file,
    "warm-start": the trajectory of its design, from which the resume's first evaluation starts.
    """
    if name == "last-iteration":
        return last_iteration_file(run_dir)
    if name == "warm-start":
        x = load_iteration(run_dir / "checkpoint", iteration_files(run_dir / "checkpoint")[-1][0])["x"]
        return run_dir / "checkpoint" / "warm_start" / f"{design_key(x)}.npz"
    return run_dir / name


# (state, file, warning of a truncated or overwritten file; None: silently made again).
# "part": a run stopped after 4 of 7 iterations; "ref": the finished run, resumed as it is.
RECOVERED = [
    ("part", "last-iteration", "is skipped and the run continues from iteration 3"),
    ("ref", "last-iteration", "is skipped and the run continues from iteration 6"),
    ("part", "checkpoint/history.csv", "rebuilt from the iteration files"),
    ("part", "baseline/summary.json", "the run of"),
    ("part", "baseline/history.csv", "the run of"),
    ("part", "baseline", None),
    ("part", "summary.json", None),
    ("part", "thickness.csv", None),
    ("part", "convergence.csv", None),
    ("ref", "checkpoint/verification.json", "the verification run is made again"),
    ("ref", "optimum/summary.json", "the run of"),
    ("ref", "optimum/history.csv", "the run of"),
    ("ref", "summary.json", None),
]


RECOVERED_CASES = [pytest.param(state, name, warning, how, id=f"{state}-{name}-{how}")
                   for state, name, warning in RECOVERED for how in HOW
                   if how == "delete" or name != "baseline"]  # a folder is only deleted


@pytest.mark.parametrize(("state", "name", "warning", "how"), RECOVERED_CASES)
def test_a_damaged_file_is_recovered_to_the_uninterrupted_run(runs, tmp_path, caplog, capsys, state, name,
                                                              warning, how):
    run_dir = _copy(runs, state, tmp_path)
    target = _target(run_dir, name)
    damage(target, how)
    rc, fp, err = _resume(runs, run_dir, caplog, capsys)
    assert rc == 0, err
    assert fingerprint(run_dir) == fingerprint(runs["ref"])
    if warning is not None and how != "delete":
        assert warning in caplog.text and target.name in caplog.text
    if state == "part":  # the resumed evaluations started from the uninterrupted run's trajectories
        assert fp.received == runs["received"][-len(fp.received):]


@pytest.mark.parametrize("how", HOW)
def test_a_damaged_warm_start_means_a_cold_start_equal_within_tolerances(runs, tmp_path, caplog, capsys,
                                                                         how):
    """The trajectory the first resumed evaluation starts from, damaged or lost: that evaluation
    starts cold (a warning names the file), and the run equals the uninterrupted one within
    the solver tolerances (here the fake physics' 1e-12 dependence on the start), not bit for
    bit.
    """
    run_dir = _copy(runs, "part", tmp_path)
    target = _target(run_dir, "warm-start")
    damage(target, how)
    rc, fp, _ = _resume(runs, run_dir, caplog, capsys)
    assert rc == 0
    assert fp.received[0] is None and fp.received[1:] == runs["received"][-len(fp.received) + 1:]
    assert ("warm-start trajectory" in caplog.text
            and (target.name if how != "delete" else "warm_start") in caplog.text)
    got, want = fingerprint(run_dir), fingerprint(runs["ref"])
    assert got["history.csv"] != want["history.csv"]  # the cold start is seen ...
    n = N_ELEMENTS
    x_got = read_thickness(run_dir / "thickness.csv", n)
    x_want = read_thickness(runs["ref"] / "thickness.csv", n)
    np.testing.assert_allclose(x_got, x_want, rtol=1e-9)  # ... at round-off level
    assert got["summary.json"]["optimum"]["CT_ave"] == pytest.approx(want["summary.json"]["optimum"]["CT_ave"],
                                                                      rel=1e-9)


def _table(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return {k: np.array([float(r[i]) for r in rows[1:]]) for i, k in enumerate(rows[0])}


@pytest.mark.parametrize(("state", "how"), [
    pytest.param(state, how, id=f"{state}-{how}",
                 marks=[pytest.mark.figures] if (state, how) == ("part", "truncate") else [])
    for state in ("part", "ref") for how in HOW])
def test_a_damaged_evaluation_log_leaves_the_optimization_unchanged(runs, tmp_path, caplog, capsys, state, how):
    """evaluations.jsonl is a record, not a state: lost records change no iterate. The
    checkpoint and the design equal the uninterrupted run's; the convergence table's values
    that only the log held (C_P, eta and stress of a max-thrust run) are empty for the lost
    records, the rest equal; the summary's verification compares the values it still has.
    One case draws the figures, from a convergence table with empty values.
    """
    run_dir = _copy(runs, state, tmp_path)
    damage(run_dir / "checkpoint" / "evaluations.jsonl", how)
    rc, _, err = _resume(runs, run_dir, caplog, capsys)
    assert rc == 0, err
    got, want = fingerprint(run_dir), fingerprint(runs["ref"])
    for key in set(want) - {"convergence.csv", "summary.json"}:
        assert got[key] == want[key], key
    t_got, t_want = _table(run_dir / "convergence.csv"), _table(runs["ref"] / "convergence.csv")
    only_logged = {"CP_ave", "eta", "CP_ratio", "max_von_mises_MPa"}
    for k, v in t_want.items():
        if k in only_logged:
            assert np.all((t_got[k] == v) | np.isnan(t_got[k])), k
        else:
            assert np.array_equal(t_got[k], v), k
    s_got, s_want = got["summary.json"], want["summary.json"]
    assert {k: v for k, v in s_got.items() if k != "verification"} == \
        {k: v for k, v in s_want.items() if k != "verification"}
    ver = s_got["verification"]
    assert ver["agrees"] and set(ver.get("not_compared", [])) <= {"CP_ave", "eta"}
    if state == "part":  # the last evaluation is one of the resumed session: all compared
        assert s_got == s_want


@pytest.mark.parametrize("how", HOW)
@pytest.mark.parametrize("name", ["checkpoint/problem.json", "checkpoint/settings.json"])
def test_a_damaged_run_record_is_a_one_line_error_before_any_work(runs, tmp_path, caplog, capsys, name, how):
    """problem.json and settings.json hold what the run is (its problem, baseline scaling,
    tolerance schedule, bounds and settings segments) and cannot be rebuilt: the resume stops
    with exit status 2 and one line naming the file and what to do, before any evaluation,
    and leaves the folder as it was.
    """
    run_dir = _copy(runs, "part", tmp_path)
    damage(run_dir / name, how)
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    rc, fp, err = _resume(runs, run_dir, caplog, capsys)
    assert rc == 2
    line = err.strip()
    assert "\n" not in line and "Traceback" not in line
    assert str(run_dir / name) in line and "start the run again" in line
    assert fp.calls == 0 and fp.forward_calls == 0
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before


def test_the_paper_run_with_a_truncated_checkpoint_names_it_and_recovers(tmp_path, caplog):
    """The committed case-4 max-thrust run with iter_0020.npz truncated to 1000 bytes: the
    file is found damaged and named, and the resume continues from iteration 19 (here only
    planned: the paper mesh's evaluation is a slow run).
    """
    from flapshell.optimize.checkpoint import last_intact_iteration

    src = os.path.join(os.path.dirname(__file__), "..", "..", "results", "paper", "case4", "max-thrust",
                       "checkpoint")
    ckpt = tmp_path / "checkpoint"
    shutil.copytree(src, ckpt)
    path = ckpt / "iterations" / "iter_0020.npz"
    path.write_bytes(path.read_bytes()[:1000])
    last, damaged = last_intact_iteration(ckpt)
    assert int(last["iteration"]) == 19
    assert len(damaged) == 1 and damaged[0].path == path
    assert "iter_0020.npz is not an .npz archive of arrays (truncated or overwritten)" in str(damaged[0])


@pytest.mark.parametrize("state", ["part", "ref"])
def test_an_iteration_file_with_one_byte_changed_is_found_by_its_checksum(runs, tmp_path, caplog, capsys,
                                                                          state):
    """One byte of the design array of the last iteration file changed (the file is still a
    well-formed zip): the CRC-32 of the member finds it; the file is named and skipped, and the
    resume recovers the uninterrupted run.
    """
    import zipfile

    run_dir = _copy(runs, state, tmp_path)
    path = last_iteration_file(run_dir)
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("x.npy")
    data = bytearray(path.read_bytes())
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)  # the member's bytes
    data[start + info.file_size - 8] ^= 0x01  # a bit of the last design value
    path.write_bytes(bytes(data))
    with pytest.raises(DamagedFileError, match="Bad CRC-32"):
        load_iteration(run_dir / "checkpoint", int(path.stem.split("_")[1]))
    rc, _, err = _resume(runs, run_dir, caplog, capsys)
    assert rc == 0, err
    assert f"{path} is damaged (BadZipFile: Bad CRC-32" in caplog.text
    assert fingerprint(run_dir) == fingerprint(runs["ref"])


@pytest.mark.parametrize("how", HOW)
def test_a_damaged_thickness_file_is_a_one_line_error(tmp_path, capsys, how):
    """``simulate --thickness`` / ``gradient --thickness`` with a damaged thickness file:
    exit status 2, one line naming the file, before any work (no results folder).
    """
    good = os.path.join(os.path.dirname(__file__), "..", "data", "case2_max_thrust_iter033_thickness.csv")
    path = tmp_path / "thickness.csv"
    shutil.copyfile(good, path)
    damage(path, how)
    for command in ("simulate", "gradient"):
        rc = main([command, "--thickness", str(path), "--out", str(tmp_path / command), "--quiet"])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and "\n" not in err and str(path) in err, err
        assert not (tmp_path / command).exists()


def test_read_results_names_a_damaged_file(runs, tmp_path):
    folder = tmp_path / "optimum"
    shutil.copytree(runs["ref"] / "optimum", folder)
    read_results(folder)
    for name in ("history.csv", "summary.json"):
        damage(folder / name, "garbage")
        with pytest.raises(ValueError, match=rf"{name} is not a readable"):
            read_results(folder)
        shutil.copyfile(runs["ref"] / "optimum" / name, folder / name)


# ----------------------------------------------------------------------------------------
# A write that fails
# ----------------------------------------------------------------------------------------


class DiskFull:
    """``os.replace`` and ``os.fsync`` (the commit points of every write) fail from the
    ``at``-th call on with ENOSPC; ``replaced`` records the target and its content before a
    failed replace.
    """

    def __init__(self, at: int):
        self.at, self.n, self.failed = at, 0, None
        self._replace, self._fsync = os.replace, os.fsync

    def _tick(self, what):
        self.n += 1
        if self.n > self.at:
            self.failed = what
            raise OSError(errno.ENOSPC, "No space left on device")

    def replace(self, src, dst, *a, **k):
        before = open(dst, "rb").read() if os.path.isfile(dst) else None
        self._tick(("replace", str(dst), before))
        return self._replace(src, dst, *a, **k)

    def fsync(self, fd):
        self._tick(("fsync", os.readlink(f"/proc/self/fd/{fd}"), None))
        return self._fsync(fd)


def _hidden(run_dir):
    return [p for p in run_dir.rglob(".*") if ".tmp" in p.name or ".old-" in p.name]


def _intact(run_dir):
    """No torn file: every file of the folder reads back as what it is; no temporary is left
    but the previous results folder of a failed swap, where that folder is missing (the next
    write beside it moves it back).
    """
    for p in _hidden(run_dir):
        assert ".old-" in p.name and not (p.parent / p.name[1:].split(".old-")[0]).exists(), p
    for p in run_dir.rglob("*"):
        if any(".old-" in q.name for q in p.parents):
            continue
        if p.suffix == ".npz":
            with np.load(p) as z:
                [z[k] for k in z.files]
        elif p.suffix == ".json":
            json.loads(p.read_text())
        elif p.suffix == ".csv":
            list(csv.reader(io.StringIO(p.read_text())))


@pytest.mark.parametrize("stride", [pytest.param(5, id="every-5th-write"),
                                    pytest.param(1, id="every-write", marks=pytest.mark.slow)])
def test_a_write_that_fails_keeps_the_previous_state_and_names_the_path(runs, tmp_path, capsys, stride):
    """The resume of a stopped run, with the disk full from the k-th write on, for k = 0,
    stride, 2 stride, ... until the run finishes: exit status 4 with one line naming the path,
    the file that could not be replaced unchanged, nothing torn; the resume after it equals the
    uninterrupted run.
    """
    k = 0
    while True:
        run_dir = tmp_path / f"k{k}"
        shutil.copytree(runs["part"], run_dir)
        fault = DiskFull(k)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(os, "replace", fault.replace)
            mp.setattr(os, "fsync", fault.fsync)
            rc = run_cli(optimize_argv(run_dir, runs["config"], resume=True), WarmFakePhysics())
        if fault.failed is None:
            assert rc == 0
            break
        err = capsys.readouterr().err.strip()
        what, path, before = fault.failed
        assert rc == 4 and "\n" not in err and "No space left on device" in err, err
        assert str(run_dir) in err, err
        if what == "replace" and not path.endswith(".png"):
            assert (open(path, "rb").read() if os.path.isfile(path) else None) == before
        _intact(run_dir)
        assert run_cli(optimize_argv(run_dir, runs["config"], resume=True), WarmFakePhysics()) == 0
        assert fingerprint(run_dir) == fingerprint(runs["ref"]), k
        assert not _hidden(run_dir)
        shutil.rmtree(run_dir)
        k += stride
    assert k > 10  # the resume makes more than ten writes, each of which was reached
    assert math.isfinite(read_json(run_dir / "summary.json")["optimum"]["CT_ave"])


# ----------------------------------------------------------------------------------------
# reproduce --resume
# ----------------------------------------------------------------------------------------


def _reproduce_argv(out, max_iter):
    return ["reproduce", "--quick", "--max-iter", str(max_iter), "--case", "2", "--resume",
            "--out", str(out), "--quiet"]


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    """``reproduce --quick --case 2`` on the fake physics: ``ref`` of 3 iterations per run,
    ``part`` stopped after 2 (figures as placeholders).
    """
    root = tmp_path_factory.mktemp("reproduce")
    mp = pytest.MonkeyPatch()
    placeholder_figures(mp.setattr)
    assert run_cli(_reproduce_argv(root / "ref", 3), WarmFakePhysics()) == 0
    assert run_cli(_reproduce_argv(root / "part", 2), WarmFakePhysics()) == 0
    mp.undo()
    return root


REPRODUCE_DAMAGE = [
    ("case2/baseline/summary.json", "garbage"),
    ("case2/baseline", "delete"),
    ("case2/max-thrust/last-iteration", "truncate"),
    ("case2/min-power/checkpoint/history.csv", "garbage"),
    ("case2/min-power/checkpoint/evaluations.jsonl", "delete"),
]


@pytest.mark.parametrize(("name", "how"), REPRODUCE_DAMAGE, ids=[f"{n}-{h}" for n, h in REPRODUCE_DAMAGE])
def test_reproduce_resume_recovers_a_damaged_file(reproduced, tmp_path, caplog, capsys, name,
                                                  how):
    """Each of the two runs, resumed to 3 iterations by ``reproduce --resume`` after the damage,
    equals the uninterrupted runs (a lost evaluation log: the checkpoint and design).
    """
    out = tmp_path / "part"
    shutil.copytree(reproduced / "part", out)
    run, _, rest = name.partition("/")[2].partition("/")
    target = last_iteration_file(out / "case2" / run) if rest == "last-iteration" else out / name
    damage(target, how)
    with caplog.at_level(logging.WARNING):
        rc = run_cli(_reproduce_argv(out, 3), WarmFakePhysics())
    assert rc == 0, capsys.readouterr().err
    for run in ("max-thrust", "min-power"):
        got, want = fingerprint(out / "case2" / run), fingerprint(reproduced / "ref" / "case2" / run)
        if name.endswith("evaluations.jsonl") and run == "min-power":
            got = {k: v for k, v in got.items() if k not in ("convergence.csv", "summary.json")}
            want = {k: v for k, v in want.items() if k in got}
        assert got == want, run


def test_reproduce_resume_with_a_damaged_run_record_stops_before_any_work(reproduced, tmp_path, capsys):
    """A damaged problem.json of the second run: exit status 2, one line naming it, before
    the first run is resumed.
    """
    out = tmp_path / "part"
    shutil.copytree(reproduced / "part", out)
    path = out / "case2" / "min-power" / "checkpoint" / "problem.json"
    damage(path, "garbage")
    fp = WarmFakePhysics()
    rc = run_cli(_reproduce_argv(out, 3), fp)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and str(path) in err, err
    assert fp.calls == 0 and fp.forward_calls == 0
