"""The optimization pipeline end to end on the real physics (coupled solver and adjoint).

The other tests of this folder drive the optimizer with fake physics (fake_physics.py), whose
optima are known. This one runs ``flapshell optimize`` itself, with the default evaluator
(:func:`flapshell.sensitivity.evaluate`) and forward runner, on a coarse wing (8 x 4 panels,
one cycle of 30 steps), so that a break between the layers (units, scaling, signs of the
objective or the constraints, the results folder) fails here and not in a paper-size run.
Checks against independent computations:

* the start design's CT and CP in the evaluator equal the independent baseline forward run
  (``run_flexible``) to 1e-10;
* the mass of every iterate equals the closed form ``2 rho sum A_j t_j``;
* the optimum's values are reproduced by the independent verification run of thickness.csv;
* the optimizer's scaled objective gradient (``-CT/CT0`` per mm) along its own first step
  equals central differences of independent forward runs (catches a sign, unit or scaling
  error between the adjoint and the MMA driver).

Cost: about a minute on the 2-core machine (three coarse forward runs, one adjoint, compile).

Slow tests below: the full ``reproduce --quick`` (eight optimizations, about 13 minutes), and
an interrupted optimization resumed in a new process, bit for bit (about 5 minutes).
"""

import csv
import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from flapshell.cli import main
from flapshell.config import Config
from flapshell.mesh import wing_mesh
from flapshell.optimize.baseline import run_baseline
from flapshell.optimize.case import optimize_case
from flapshell.optimize.checkpoint import load_iteration
from flapshell.optimize.evaluator import default_evaluate
from flapshell.runs import run_flexible

SPLIT_ACROSS_WORKERS = True  # long tests without module fixtures (tests/conftest.py)


@pytest.fixture
def coarse_toml(tmp_path):
    path = tmp_path / "coarse.toml"
    # solver tolerances at the evaluations' own (GRADIENT_SOLVER_TOL and COUPLING_TOL_RATIO
    # of it), so that the baseline and the verification run converge as tightly as they do
    path.write_text("[wing]\nn_span = 8\nn_chord = 4\n[time]\nsteps_per_cycle = 30\n"
                    "n_cycles = 1\n[solver]\nnewton_tol = 1e-8\ncoupling_tol = 1e-10\n")
    return path


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.figures
def test_optimize_max_thrust_real_physics(tmp_path, coarse_toml, capsys):
    out = tmp_path / "opt"
    rc = main(["optimize", "--case", "1", "--problem", "max-thrust", "--max-iter", "1",
               "--config", str(coarse_toml), "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    base = json.loads((out / "baseline" / "summary.json").read_text())
    evals = [json.loads(line) for line in
             (out / "checkpoint" / "evaluations.jsonl").read_text().splitlines()]
    assert len(evals) == 1 and not evals[0]["failed"]
    # The evaluator's start design against the independent baseline run (same tolerances).
    assert evals[0]["newton_tol"] == base["config"]["solver"]["newton_tol"] == 1e-8
    assert evals[0]["CT_ave"] == pytest.approx(base["CT_ave"], rel=1e-10)
    assert evals[0]["CP_ave"] == pytest.approx(base["CP_ave"], rel=1e-10)
    # Its peak stress is logged (regression: the same von_mises_summary as the baseline run).
    assert evals[0]["max_von_mises_Pa"] == pytest.approx(base["max_von_mises_Pa"], rel=1e-10)
    conv = np.genfromtxt(out / "convergence.csv", delimiter=",", names=True)
    assert np.isfinite(np.atleast_1d(conv["max_von_mises_MPa"])).all()
    # Mass of the saved design in closed form; the verification run reproduces its values.
    cfg = Config.from_toml(coarse_toml)
    areas = wing_mesh(cfg.wing).element_areas()
    thick = np.array([float(r["thickness_m"]) for r in _rows(out / "thickness.csv")])
    assert thick.shape == areas.shape
    assert s["optimum"]["mass_kg"] == pytest.approx(
        2.0 * cfg.material.density * float(areas @ thick), rel=1e-12)
    assert s["verification"]["agrees"]
    for name in ("convergence.csv", "convergence.png", "thickness_map.png", "history.csv"):
        assert (out / name).is_file()

    # The optimizer's scaled gradient (f0 = -CT/CT0, x in mm) along its own first step,
    # against central differences of independent forward runs.
    with np.load(out / "checkpoint" / "iterations" / "iter_0000.npz") as rec:
        x0, df0dx, x1 = rec["x"], rec["df0dx"], rec["state_x"]
    d = x1 - x0
    assert np.abs(d).max() > 0.1  # a real step (move limit 0.2 of the 1.7 mm range)
    eps = 1e-2

    def f0(x_mm):
        return -run_flexible(cfg, thickness=x_mm * 1e-3).summary["CT_ave"] / base["CT_ave"]

    fd = (f0(x0 + eps * d) - f0(x0 - eps * d)) / (2 * eps)
    assert df0dx @ d == pytest.approx(fd, rel=1e-3)


class _Interrupted(BaseException):
    """Stands in for a killed job."""


def test_resume_with_warm_starts_is_bit_for_bit(tmp_path, coarse_toml, caplog):
    """The evaluations start from the previous iterate's trajectory (MMAEvaluate, warm start).
    A run interrupted during its second evaluation (the first warm one) and resumed gives the
    uninterrupted run's iterates bit for bit (the trajectory of the last completed iteration
    is read back from checkpoint/warm_start); without that file the resume warns and starts
    cold, equal to the tolerance.
    """
    cfg = Config.from_toml(coarse_toml)

    def forward(c, thickness, out):  # the default one without its figures
        return run_flexible(c, thickness=thickness).summary

    base = run_baseline(replace(cfg, case=1), tmp_path / "baseline", forward=forward)
    kw = dict(max_iter=2, baseline=base, forward=forward)
    ref = optimize_case(cfg, 1, "max-thrust", tmp_path / "ref", **kw)
    assert ref.summary["iterations"] == 2 and ref.summary["verification"]["agrees"]
    assert len(list((tmp_path / "ref" / "checkpoint" / "warm_start").glob("*.npz"))) == 2
    inner, calls = default_evaluate(), [0]

    def interrupted(*args, **kwargs):
        calls[0] += 1
        assert (kwargs["warm_start"] is None) == (calls[0] == 1)
        if calls[0] == 2:
            raise _Interrupted
        return inner(*args, **kwargs)

    run = tmp_path / "run"
    with pytest.raises(_Interrupted):
        optimize_case(cfg, 1, "max-thrust", run, evaluate=interrupted, **kw)
    shutil.copytree(run, tmp_path / "cold")
    optimize_case(cfg, 1, "max-thrust", run, resume=True, **kw)
    for k in range(2):
        a = load_iteration(tmp_path / "ref" / "checkpoint", k)
        b = load_iteration(run / "checkpoint", k)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"iteration {k}: {key}")
    shutil.rmtree(tmp_path / "cold" / "checkpoint" / "warm_start")
    with caplog.at_level("WARNING", logger="flapshell.optimize.evaluator"):
        optimize_case(cfg, 1, "max-thrust", tmp_path / "cold", resume=True, **kw)
    assert "no warm-start trajectory" in caplog.text
    a = load_iteration(tmp_path / "ref" / "checkpoint", 1)
    b = load_iteration(tmp_path / "cold" / "checkpoint", 1)
    assert float(b["f0"]) == pytest.approx(float(a["f0"]), rel=1e-6)


@pytest.mark.slow
def test_reproduce_quick_real_physics(tmp_path, capsys):
    """``flapshell reproduce --quick``: all eight optimizations on the coarse wing."""
    out = tmp_path / "r"
    rc = main(["reproduce", "--quick", "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert len(s["runs"]) == 8 and not any("failed" in r for r in s["runs"].values())
    assert all(r["verification_agrees"] for r in s["runs"].values())
    assert (out / "tables.md").read_text().count("\n| ") >= 10


_RESUME_CHILD = """
import sys
from flapshell.config import Config, with_overrides
from flapshell.optimize.case import optimize_case
from flapshell.optimize.reproduce import quick_config
cfg = with_overrides(quick_config(Config()), time={"n_cycles": 1})
optimize_case(cfg, 1, "max-thrust", sys.argv[1], max_iter=int(sys.argv[2]),
              resume=sys.argv[3] == "resume")
"""


@pytest.mark.slow
def test_resume_in_a_new_process_is_bit_for_bit_real_physics(tmp_path):
    """The issue's exact resume, on the real physics and across processes: a run stopped after
    2 iterations by a process that compiled the Numba kernels, resumed to 3 by another that
    loads them from the disk cache, equals an uninterrupted 3-iteration run in every array of
    every checkpoint (the kernels once gave other round-off when loaded; docs/performance.md,
    "Fast-math flags and the disk cache").
    """
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba_cache")}  # empty: compiles

    def child(folder, max_iter, mode):
        subprocess.run([sys.executable, "-c", _RESUME_CHILD, str(tmp_path / folder),
                        str(max_iter), mode], env=env, check=True, capture_output=True)

    child("resumed", 2, "new")
    child("resumed", 3, "resume")
    child("straight", 3, "new")
    files = {k: sorted((tmp_path / k / "checkpoint" / "iterations").glob("*.npz"))
             for k in ("resumed", "straight")}
    assert [f.name for f in files["resumed"]] == [f.name for f in files["straight"]]
    assert len(files["resumed"]) == 3
    for fa, fb in zip(files["resumed"], files["straight"], strict=True):
        a, b = np.load(fa), np.load(fb)
        assert a.files == b.files
        for key in a.files:
            assert np.array_equal(a[key], b[key]), f"{fa.name}: {key}"
    assert ((tmp_path / "resumed" / "thickness.csv").read_bytes()
            == (tmp_path / "straight" / "thickness.csv").read_bytes())


@pytest.mark.slow
def test_reproduce_quick_on_two_workers_is_the_serial_run(tmp_path, capsys):
    """``reproduce --quick --workers 2`` and ``--workers 1``: the same optima, histories and
    verification runs, bit for bit (measured in docs/performance.md, "Many runs side by side").
    """
    for name, n in (("serial", "1"), ("two", "2")):
        assert main(["reproduce", "--quick", "--workers", n, "--out", str(tmp_path / name), "--quiet"]) == 0
    for c in (1, 2, 3, 4):
        for p in ("max-thrust", "min-power"):
            a, b = tmp_path / "serial" / f"case{c}" / p, tmp_path / "two" / f"case{c}" / p
            for f in ("thickness.csv", "history.csv", "convergence.csv"):
                assert (a / f).read_bytes() == (b / f).read_bytes(), (c, p, f)
            sa, sb = (json.loads((x / "summary.json").read_text()) for x in (a, b))
            assert sa["optimum"] == sb["optimum"] and sa["verification"] == sb["verification"]
