"""The scripts in examples/ run, at their coarse ``--quick`` size, and give what they say."""

import importlib.util
import math
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SPLIT_ACROSS_WORKERS = True


def _main(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_every_example_is_run_by_a_test():
    tested = {"rigid_run", "flexible_vtk", "gradient_map", "openmdao_optimize"}
    assert {p.stem for p in EXAMPLES.glob("*.py")} == tested  # openmdao_optimize: tests/test_openmdao.py


def test_rigid_run(tmp_path, capsys):
    s = _main("rigid_run")(["--quick", "--out", str(tmp_path / "rigid")])
    assert s["kind"] == "rigid" and s["CT_ave"] > 0 and math.isfinite(s["CP_ave"])
    assert (tmp_path / "rigid" / "example_last_cycle.png").stat().st_size > 1000
    assert f"C_T = {s['CT_ave']:.4f}" in capsys.readouterr().out


def test_flexible_vtk(tmp_path, capsys):
    s = _main("flexible_vtk")(["--quick", "--out", str(tmp_path / "flex")])
    vtk = tmp_path / "flex" / "vtk"
    assert len(list(vtk.glob("wing_*.vtu"))) == s["n_steps"] == 24
    assert (vtk / "series_wing.pvd").is_file() and (vtk / "series_wake.pvd").is_file()
    assert s["mass_kg"] > 0 and "24 wing frames" in capsys.readouterr().out


def test_gradient_map(tmp_path, capsys):
    s = _main("gradient_map")(["--quick", "--out", str(tmp_path / "grad")])
    row = s["finite_difference_check"]["directions"][0]
    for f in ("CT", "CP"):  # the adjoint against central differences of tightly converged runs
        assert row[f]["relative_error"] < 1e-4, (f, row[f])
    assert (tmp_path / "grad" / "gradient.csv").is_file() and (tmp_path / "grad" / "gradient_maps.png").is_file()
    assert "relative error" in capsys.readouterr().out


@pytest.mark.parametrize("name", ["rigid_run", "flexible_vtk", "gradient_map"])
def test_examples_refuse_bad_arguments(name):
    with pytest.raises(SystemExit):
        _main(name)(["--no-such-flag"])
