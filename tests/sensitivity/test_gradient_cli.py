"""`flapshell gradient`: results folder, CSV layout, summary with the finite-difference check."""

import json

import numpy as np

from flapshell import runs
from flapshell.cli import main
from flapshell.sensitivity import AdjointConvergenceError

from .conftest import coarse_config


def test_gradient_command_writes_folder(tmp_path):
    cfg_file = tmp_path / "coarse.toml"
    cfg_file.write_text(coarse_config().to_toml())
    out = tmp_path / "grad"
    rc = main(["gradient", "--config", str(cfg_file), "--function", "CT", "--function", "mass", "--check-fd", "1",
               "--out", str(out), "--quiet"])
    assert rc == 0
    data = np.loadtxt(out / "gradient.csv", delimiter=",", skiprows=1)
    assert data.shape == (16, 5)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["functions"] == ["CT", "mass"]
    check = summary["finite_difference_check"]
    row = check["directions"][0]
    assert row["CT"]["relative_error"] < 1e-5
    assert row["mass"]["relative_error"] < 1e-8
    assert check["solver_tolerance"] == 1e-12 and check["step"] == 1e-3  # the config's, tighter
    assert (out / "gradient_maps.png").stat().st_size > 0
    assert np.all(np.isfinite(data))


def test_gradient_command_with_kutta_joukowski_loads(tmp_path):
    """The Kutta-Joukowski loads are differentiable from the command line too: the summary
    names the force method and the finite-difference check agrees to 1e-5.
    """
    cfg_file = tmp_path / "kj.toml"
    cfg_file.write_text(coarse_config().to_toml().replace('force_method = "pressure"',
                                                          'force_method = "kutta-joukowski"'))
    out = tmp_path / "g"
    rc = main(["gradient", "--config", str(cfg_file), "--function", "CT", "--check-fd", "1", "--out", str(out),
               "--quiet"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["aero"]["force_method"] == "kutta-joukowski"
    assert summary["finite_difference_check"]["directions"][0]["CT"]["relative_error"] < 1e-5


def test_gradient_command_reports_a_failed_step_solve_as_exit_3(tmp_path, monkeypatch, capsys):
    """An adjoint step solve that misses its tolerance is a failed solve like a Newton one: a
    one-line error naming the step and residual, exit code 3 (not a traceback).
    """
    def fails(*args, **kw):
        raise AdjointConvergenceError(91, 1.11e-9, 20, 1e-10)

    monkeypatch.setattr(runs, "run_gradient", fails)
    cfg_file = tmp_path / "coarse.toml"
    cfg_file.write_text(coarse_config().to_toml())
    rc = main(["gradient", "--config", str(cfg_file), "--out", str(tmp_path / "g"), "--quiet"])
    assert rc == 3
    assert "solve of step 91 did not converge: relative residual 1.11e-09" in capsys.readouterr().err


def test_the_finite_difference_check_measures_the_gradient_at_default_tolerances():
    """At the default solver tolerances (1e-6) the adjoint gradient is checked against central
    differences of forward runs converged to FD_SOLVER_TOL (1e-10), so the figure is the
    gradient's error, not the solvers' noise: agreement to 1e-4 (measured about 1e-7 for C_T
    and 4e-6 for C_P on this coarse wing).
    """
    cfg = coarse_config(newton_tol=1e-6, coupling_tol=1e-6)
    check = runs.run_gradient(cfg, functions=("CT", "CP"), check_fd=1)["finite_difference_check"]
    assert check["solver_tolerance"] == runs.FD_SOLVER_TOL == 1e-10
    assert check["gradient_solver_tolerance"] == {"newton_tol": 1e-6, "coupling_tol": 1e-6}
    row = check["directions"][0]
    for f in ("CT", "CP"):
        assert row[f]["relative_error"] < 1e-4, (f, row[f])
