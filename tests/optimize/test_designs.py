"""The study of buildable designs (flapshell.optimize.designs) on the fake physics: the runs it
plans, the table, the trade-off figure, and the thrust lost to tighter stress limits.
"""

import json

import numpy as np
import pytest
from fake_physics import FakePhysics, max_thrust_optimum, stress

from flapshell.mesh import wing_mesh
from flapshell.optimize import figures
from flapshell.optimize.case import optimize_case
from flapshell.optimize.designs import run_name, stress_study, study_runs
from flapshell.optimize.problems import with_stress_limit
from flapshell.optimize.reproduce import quick_config

SPLIT_ACROSS_WORKERS = True


def test_the_study_plans_each_run_once():
    runs = study_runs((1, 2), (40.0, 80.0), 2)
    names = [(c, run_name(p)) for c, p in runs]
    assert names == [(1, "max-thrust"), (1, "max-thrust-stress80MPa"), (1, "max-efficiency"),
                     (2, "max-thrust"), (2, "max-thrust-stress80MPa"), (2, "max-efficiency"),
                     (2, "max-thrust-stress40MPa")]
    assert run_name(with_stress_limit("max-efficiency", 55e6)) == "max-efficiency-stress55MPa"
    only = [(c, run_name(p)) for c, p in study_runs((1, 2), (40.0, 80.0), 2, tradeoff_only=True)]
    assert only == [(2, "max-thrust"), (2, "max-thrust-stress40MPa"), (2, "max-thrust-stress80MPa")]


@pytest.mark.figures
def test_thickness_grid_draws_ragged_rows_and_missing_runs(tmp_path):
    """The study's map grid: a short row and a run without a design (a failed one) leave their
    panels empty; two rows draw about twice as tall as one row of the same width; no design is
    an error.
    """
    from PIL import Image

    mesh = wing_mesh(quick_config().wing)
    t = np.linspace(3e-4, 2e-3, mesh.n_elements)
    figures.plot_thickness_grid(mesh, [[("a", t), ("b", None)], [("c", 0.5 * t)]], tmp_path / "two.png",
                                clamped=[None, [0, 1]])
    figures.plot_thickness_maps(mesh, {"a": t, "b": 0.5 * t}, tmp_path / "one.png")
    (w2, h2), (w1, h1) = Image.open(tmp_path / "two.png").size, Image.open(tmp_path / "one.png").size
    assert abs(w2 - w1) < 0.1 * w1 and 1.7 < h2 / h1 < 2.3
    with pytest.raises(ValueError, match="clamped has 1 entries for 2 rows"):
        figures.plot_thickness_grid(mesh, [[("a", t)], [("c", t)]], tmp_path / "x.png", clamped=[None])
    with pytest.raises(ValueError, match="no design to draw"):
        figures.plot_thickness_grid(mesh, [[("a", None)]], tmp_path / "y.png")
    assert not (tmp_path / "x.png").exists() and not (tmp_path / "y.png").exists()


def test_tradeoff_only_runs_the_curve_alone(tmp_path):
    """--tradeoff-only: the trade-off case's thrust runs, unconstrained and at each limit, and
    their table and figure; no max-efficiency run and no other case.
    """
    cfg = quick_config()
    s_free = stress(cfg, max_thrust_optimum(cfg, 0.3, 2.0))[0] / 1e6
    fp = FakePhysics()
    s = stress_study(tmp_path, quick=True, max_iter=40, cases=(1, 2), limits_mpa=(0.5 * (22.0 + s_free),),
                     evaluate=fp.evaluate, forward=fp.forward, tradeoff_only=True)
    rows = {r["run"]: r for r in s["rows"]}
    assert set(rows) == {"max-thrust", f"max-thrust-stress{0.5 * (22.0 + s_free):g}MPa"}
    assert all(r["case"] == 2 and r["verified"] for r in rows.values())
    assert s["cases"] == [2] and s["tradeoff_only"] and not (tmp_path / "case1").exists()
    assert (tmp_path / "tradeoff.png").stat().st_size > 1000
    assert "the trade-off runs only" in (tmp_path / "tables.md").read_text()


def test_tradeoff_only_needs_its_case_and_writes_nothing_without_it(tmp_path):
    with pytest.raises(ValueError, match="tradeoff_only needs tradeoff_case = 2"):
        stress_study(tmp_path / "t", cases=(1, 3), tradeoff_only=True)
    assert not (tmp_path / "t").exists()


@pytest.mark.figures
def test_stress_study_tables_and_tradeoff(tmp_path):
    """Case 2 on the fake physics, limits between the uniform wing's aggregate (20 MPa) and the
    unconstrained thrust optimum's: every run finishes and is verified, the constrained optima
    meet their limits, and the thrust gain grows with the limit up to the unconstrained one.
    """
    cfg = quick_config()
    s_free = stress(cfg, max_thrust_optimum(cfg, 0.3, 2.0))[0] / 1e6
    limits = (22.0, 0.5 * (22.0 + s_free))
    fp = FakePhysics()
    s = stress_study(tmp_path, quick=True, max_iter=40, cases=(2,), limits_mpa=limits,
                     evaluate=fp.evaluate, forward=fp.forward)
    rows = {r["run"]: r for r in s["rows"]}
    assert set(rows) == {"max-thrust", "max-thrust-stress80MPa", "max-efficiency",
                         "max-thrust-stress22MPa", f"max-thrust-stress{limits[1]:g}MPa"}
    assert all("failed" not in r and r["verified"] for r in rows.values())
    gains = [rows[f"max-thrust-stress{v:g}MPa"]["CT_gain"] for v in limits] + [rows["max-thrust"]["CT_gain"]]
    assert gains[0] < gains[1] < gains[2] and gains[0] > 0
    for v in limits:
        assert rows[f"max-thrust-stress{v:g}MPa"]["stress_ks_MPa"] <= v * (1 + 1e-4)
    assert rows["max-efficiency"]["eta_change"] > 0
    for v in limits:
        r = rows[f"max-thrust-stress{v:g}MPa"]
        assert r["CT_gain_kept"] == pytest.approx(r["CT_gain"] / gains[2], rel=1e-12) and 0 < r["CT_gain_kept"] < 1
    assert rows["max-thrust"]["CT_gain_kept"] is None and rows["max-efficiency"]["CT_gain_kept"] is None
    for name in ("tradeoff.png", "thickness_maps.png", "tradeoff_maps.png"):
        assert (tmp_path / name).stat().st_size > 1000, name
    assert not list(tmp_path.glob(".*.png"))
    text = (tmp_path / "tables.md").read_text()
    assert text.count("\n| 2 |") == 5 and "QUICK run" in text
    kept = f"{100 * rows['max-thrust-stress22MPa']['CT_gain_kept']:.0f} %"
    assert f"| {100 * gains[0]:+.2f} % | {kept} |" in text
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["rows"] == json.loads(json.dumps(s["rows"]))
    with pytest.raises(ValueError, match="already holds an optimization"):
        stress_study(tmp_path, quick=True, max_iter=2, cases=(2,), evaluate=fp.evaluate, forward=fp.forward)
    with pytest.raises(ValueError, match="limits_mpa"):
        stress_study(tmp_path / "x", limits_mpa=(np.nan,))
    assert not (tmp_path / "x").exists()


def test_a_run_of_optimize_in_the_study_layout_is_picked_up_by_resume(tmp_path):
    """A folder written by ``flapshell optimize`` (its own baseline inside) at the study's
    place of that run (results/stress/case2/max-thrust-stress80MPa is one) is continued by
    ``--resume``, not repeated: the study asks the physics for no stress evaluation of it.
    """
    cfg = quick_config()
    alone = optimize_case(cfg, 2, with_stress_limit("max-thrust", 80e6), tmp_path / "case2" / "max-thrust-stress80MPa",
                          max_iter=5, evaluate=FakePhysics().evaluate, forward=FakePhysics().forward)
    fp = FakePhysics()
    s = stress_study(tmp_path, quick=True, max_iter=5, cases=(2,), limits_mpa=(80.0,), evaluate=fp.evaluate,
                     forward=fp.forward, resume=True)
    assert fp.stress_windows and set(fp.stress_windows) == {None}  # only the two runs without a stress limit
    row = next(r for r in s["rows"] if r["run"] == "max-thrust-stress80MPa")
    assert row["iterations"] == alone.summary["iterations"] == 5 and row["verified"]
