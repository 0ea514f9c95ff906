"""The ``optimize`` and ``reproduce`` subcommands (flapshell.cli.optimize) on the fake physics.

The parser is built here with ``add_parsers`` (as flapshell.cli does) so that the fake
evaluator and forward runner can be injected.
"""

import argparse
import json

import pytest
from fake_physics import FakePhysics

from flapshell.cli.optimize import add_parsers
from flapshell.config import RECORD_FILL, Config, complete_record
from flapshell.structure.newton import NewtonConvergenceError


def run(argv, fp):
    parser = argparse.ArgumentParser(prog="flapshell")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parsers(sub, evaluate=fp.evaluate, forward=fp.forward)
    args = parser.parse_args(argv)
    return args.func(args)


@pytest.fixture
def coarse(tmp_path):
    path = tmp_path / "coarse.toml"
    path.write_text("[wing]\nn_span = 8\nn_chord = 4\n[time]\nsteps_per_cycle = 20\n"
                    "n_cycles = 2\n")
    return str(path)


@pytest.mark.figures
def test_optimize_command_writes_the_run_folder(tmp_path, coarse, capsys):
    fp = FakePhysics()
    out = tmp_path / "run"
    rc = run(["optimize", "--case", "1", "--problem", "min-power", "--max-iter", "30",
              "--config", coarse, "--out", str(out)], fp)
    assert rc == 0
    text = capsys.readouterr().out
    assert "min-power (Eq. (29))" in text and "CP_ave" in text and "active" in text
    assert "evaluation 1:" in text  # progress lines without --quiet
    for name in ("summary.json", "thickness.csv", "convergence.csv", "convergence.png",
                 "thickness_map.png", "history.csv"):
        assert (out / name).is_file()
    rc = run(["optimize", "--case", "1", "--problem", "min-power", "--config", coarse,
              "--out", str(out), "--quiet"], fp)
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--resume" in err
    rc = run(["optimize", "--case", "1", "--problem", "min-power", "--max-iter", "31",
              "--config", coarse, "--out", str(out), "--quiet", "--resume"], fp)
    assert rc == 0
    assert set(fp.tolerances) == {(1e-8, 1e-10)}  # GRADIENT_SOLVER_TOL and 1/100 of it for the coupling


def _assert_usage_errors(fp, flag, cases, tmp_path, capsys):
    """Each ``(value, needle)`` of ``flag`` is a usage error (exit 2, ``needle`` in stderr)
    before any work: no evaluation and no run folder.
    """
    calls = fp.calls
    for bad, needle in cases:
        with pytest.raises(SystemExit) as e:
            run(["optimize", "--case", "1", "--problem", "max-thrust", "--out",
                 str(tmp_path / "bad"), flag, bad], fp)
        assert e.value.code == 2 and needle in capsys.readouterr().err
    assert fp.calls == calls and not (tmp_path / "bad").exists()


def test_optimize_command_gradient_solver_tol(tmp_path, coarse, capsys):
    fp = FakePhysics()
    rc = run(["optimize", "--case", "1", "--problem", "max-thrust", "--max-iter", "2",
              "--config", coarse, "--out", str(tmp_path / "run"), "--quiet",
              "--gradient-solver-tol", "1e-9"], fp)
    assert rc == 0 and fp.tolerances == [(1e-9, 1e-11)] * 2
    _assert_usage_errors(fp, "--gradient-solver-tol", (
        ("2", "--gradient-solver-tol must lie in (0, 1), got 2"),
        ("tight", "--gradient-solver-tol must be a number, got 'tight'")), tmp_path, capsys)
    assert fp.calls == 2


def test_optimize_mma_settings_at_a_resume(tmp_path, coarse, capsys):
    """--mma NAME=VALUE on --resume changes the run's MMA settings from the next iteration and
    the summary records it; bad names and values are usage errors before any work.
    """
    fp = FakePhysics()
    base = ["optimize", "--case", "1", "--problem", "max-thrust", "--config", coarse, "--out",
            str(tmp_path / "run"), "--quiet"]
    assert run(base + ["--max-iter", "2"], fp) == 0
    assert run(base + ["--max-iter", "3", "--resume", "--mma", "asymin=5e-3", "--mma",
                       "asyincr=1.1"], fp) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["settings_changes"] == [{"from_iteration": 2, "changed": {
        "mma.asyincr": [1.2, 1.1], "mma.asymin": [1e-3, 5e-3]}}]
    assert fp.calls == 3
    _assert_usage_errors(fp, "--mma", (
        ("asymin=0", "--mma asymin: asymin = 0.0 is outside its allowed range"),
        ("asymin", "--mma takes NAME=VALUE"),
        ("asymn=1e-3", "NAME one of a, a0, albefa"),
        ("move=big", "--mma move: could not convert")), tmp_path, capsys)
    assert fp.calls == 3


@pytest.mark.parametrize("argv, needle", [
    (["optimize", "--case", "5", "--problem", "max-thrust"], "--case"),
    (["optimize", "--case", "1", "--problem", "max-lift"], "--problem"),
    (["optimize", "--case", "1", "--problem", "max-thrust", "--max-iter", "0"],
     "--max-iter must be >= 1"),
    (["reproduce", "--max-iter", "x"], "--max-iter must be an integer"),
])
def test_bad_flags_are_usage_errors(argv, needle, capsys):
    with pytest.raises(SystemExit) as e:
        run(argv, FakePhysics())
    assert e.value.code == 2
    assert needle in capsys.readouterr().err


def test_bad_config_is_exit_2_before_any_work(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[wing]\nspan = 1.0\n")
    fp = FakePhysics()
    rc = run(["optimize", "--case", "2", "--problem", "max-thrust", "--config", str(bad),
              "--out", str(tmp_path / "never")], fp)
    assert rc == 2 and "span" in capsys.readouterr().err
    assert fp.calls == fp.forward_calls == 0 and not (tmp_path / "never").exists()


def test_failed_solves_are_exit_3(tmp_path, coarse, capsys):

    fp = FakePhysics(fail_calls={1})
    rc = run(["optimize", "--case", "1", "--problem", "max-thrust", "--config", coarse,
              "--out", str(tmp_path / "a"), "--quiet"], fp)
    assert rc == 3 and "OptimizationFailed" in capsys.readouterr().err

    class Diverging(FakePhysics):
        def forward(self, cfg, thickness, out):
            raise NewtonConvergenceError(3, 25, [1.0, 10.0])

    rc = run(["optimize", "--case", "1", "--problem", "max-thrust", "--config", coarse,
              "--out", str(tmp_path / "b"), "--quiet"], Diverging())
    assert rc == 3 and "Newton did not converge" in capsys.readouterr().err


class _RecordingPhysics(FakePhysics):
    """The fake physics, recording the vortex-lattice settings of every run it is given."""

    def __init__(self):
        super().__init__()
        self.aero = []

    def evaluate(self, cfg, thickness, *, case=None, functions=("CT", "CP", "eta", "mass"),
                 progress=None, stress_scale=None, stress_window=None):
        self.aero.append(cfg.aero)
        return super().evaluate(cfg, thickness, case=case, functions=functions, progress=progress,
                                stress_scale=stress_scale, stress_window=stress_window)

    def forward(self, cfg, thickness, out):
        self.aero.append(cfg.aero)
        return super().forward(cfg, thickness, out)


def test_vortex_lattice_flags_reach_every_run_of_optimize_and_reproduce(tmp_path, coarse, capsys):
    """--force-method, --induced-drag, --shedding and --shedding-fraction set the aero section
    of the baseline, the evaluations and the verification of ``optimize`` and of every job of
    ``reproduce`` (beside a --config file); without them the runs keep the configuration's.
    """
    flags = ["--force-method", "kutta-joukowski", "--induced-drag", "free-vorticity",
             "--shedding", "step-fraction", "--shedding-fraction", "0.25"]
    fp = _RecordingPhysics()
    rc = run(["optimize", "--case", "1", "--problem", "max-thrust", "--max-iter", "3", "--config", coarse,
              "--out", str(tmp_path / "o"), "--quiet", *flags], fp)
    assert rc == 0 and len(fp.aero) >= 3
    assert {(a.force_method, a.induced_drag, a.shedding, a.shedding_fraction) for a in fp.aero} == {
        ("kutta-joukowski", "free-vorticity", "step-fraction", 0.25)}
    # the settings are the run's: a resume with other lattice settings is refused before any work
    fp = _RecordingPhysics()
    rc = run(["optimize", "--case", "1", "--problem", "max-thrust", "--max-iter", "4", "--config", coarse,
              "--out", str(tmp_path / "o"), "--quiet", "--resume"], fp)
    assert rc == 2 and "config" in capsys.readouterr().err and fp.calls == 0
    fp = _RecordingPhysics()
    rc = run(["reproduce", "--quick", "--max-iter", "2", "--case", "3", "--out", str(tmp_path / "r"), "--quiet",
              "--shedding", "step-fraction", "--induced-drag", "free-vorticity"], fp)
    assert rc == 0 and len(fp.aero) >= 4
    assert {(a.force_method, a.induced_drag, a.shedding) for a in fp.aero} == {
        ("pressure", "free-vorticity", "step-fraction")}
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["config"]["aero"]["shedding"] == "step-fraction"
    fp = _RecordingPhysics()
    rc = run(["optimize", "--case", "1", "--problem", "max-thrust", "--max-iter", "2", "--config", coarse,
              "--out", str(tmp_path / "d"), "--quiet"], fp)
    assert rc == 0 and {a for a in fp.aero} == {Config.from_toml(coarse).aero}


def _strip_lattice_keys(folder):
    """Remove the lattice keys added to the configuration later from every record in
    ``folder``, as a run stored before them has them; returns the number of records changed.
    """
    n = 0
    for path in folder.rglob("*.json"):
        data = json.loads(path.read_text())
        aero = (data.get("config") or {}).get("aero") if isinstance(data, dict) else None
        if isinstance(aero, dict) and "shedding" in aero:
            for key in RECORD_FILL["aero"]:
                aero.pop(key)
            path.write_text(json.dumps(data))
            n += 1
    return n


def test_a_run_stored_without_the_lattice_keys_resumes_with_the_settings_it_had(tmp_path, coarse, capsys):
    """Records written before aero.shedding, aero.shedding_fraction and aero.induced_drag
    existed (results/paper) are read with the values every run then had (RECORD_FILL): the
    run resumes with those settings and is refused with others.
    """
    paper = ["--shedding", "quarter-panel", "--induced-drag", "streamwise"]
    base = ["optimize", "--case", "1", "--problem", "min-power", "--config", coarse, "--out",
            str(tmp_path / "o"), "--quiet"]
    assert run([*base, "--max-iter", "2", *paper], FakePhysics()) == 0
    assert _strip_lattice_keys(tmp_path / "o") >= 2  # the problem record and the baseline's summary at least
    assert complete_record({"aero": {"force_method": "pressure"}})["aero"] == {
        "force_method": "pressure", **RECORD_FILL["aero"]}
    fp = FakePhysics()
    assert run([*base, "--max-iter", "3", "--resume"], fp) == 2  # the defaults are not those settings
    assert "config" in capsys.readouterr().err and fp.calls == 0
    fp = FakePhysics()
    assert run([*base, "--max-iter", "3", "--resume", *paper], fp) == 0
    assert fp.calls >= 1 and fp.forward_calls <= 1  # the stored baseline reused, one verification run


def test_reproduce_resume_with_other_settings_is_refused_before_the_baselines(tmp_path, capsys):
    """A resume of reproduce whose lattice settings are not the stored runs' is exit status 2
    before any work: no baseline runs again, none of the stored folders changes.
    """
    out = tmp_path / "r"
    argv = ["reproduce", "--quick", "--max-iter", "2", "--case", "3", "--out", str(out), "--quiet"]
    assert run([*argv, "--shedding", "quarter-panel", "--induced-drag", "streamwise"], FakePhysics()) == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    fp = FakePhysics()
    assert run([*argv, "--resume"], fp) == 2
    assert "config differ" in capsys.readouterr().err
    assert fp.calls == fp.forward_calls == 0
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_shedding_fraction_without_step_fraction_is_exit_2_before_any_work(tmp_path, capsys):
    """The fraction applies to the step-fraction shedding only: for optimize and reproduce,
    as for simulate, an error naming both flags, with no evaluation and no results folder.
    """
    for argv in (["optimize", "--case", "1", "--problem", "max-thrust"], ["reproduce", "--quick"]):
        fp = FakePhysics()
        out = tmp_path / argv[0]
        rc = run([*argv, "--shedding", "quarter-panel", "--shedding-fraction", "0.2", "--out", str(out),
                  "--quiet"], fp)
        err = capsys.readouterr().err
        assert rc == 2 and "--shedding-fraction" in err and "--shedding step-fraction" in err
        assert fp.calls == fp.forward_calls == 0 and not out.exists()


def test_reproduce_command_quick(tmp_path, capsys):
    fp = FakePhysics()
    rc = run(["reproduce", "--quick", "--max-iter", "2", "--case", "3", "--out",
              str(tmp_path / "r"), "--quiet"], fp)
    assert rc == 0
    out = capsys.readouterr().out
    assert "2 of 2 optimizations finished" in out and "mass constraint active" in out
    assert (tmp_path / "r" / "tables.md").is_file()
