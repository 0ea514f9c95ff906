"""reproduce(): the eight optimizations on the fake analytic physics, figures and tables.md.

The fake (``fake_physics.py``) has the paper's active sets except for case 3's power optimum
(its thrust constraint stays active), so the generated discussion must report that
difference; the paper's values are those of Stanford & Beran (2013), Tables 2 and 3.
"""

import json

import pytest
from fake_physics import FakePhysics

from flapshell.mesh import clamped_nodes, wing_mesh
from flapshell.optimize.paper_report import changes_note, tables_markdown
from flapshell.optimize.problems import PAPER_TABLE_2, PAPER_TABLE_3
from flapshell.optimize.reproduce import quick_config, reproduce


def test_quick_config_keeps_an_edge_clamped_in_every_case():
    cfg = quick_config()
    mesh = wing_mesh(cfg.wing)
    assert mesh.n_elements == 64
    assert [clamped_nodes(mesh, c).size for c in (1, 2, 3, 4)] == [5, 2, 9, 3]
    # the paper's 4 cycles: with 2, the last-cycle C_P of the quick designs was start-up
    # energy and not fixed to VERIFY_TOL by the solver tolerance (quick_config's docstring)
    assert (cfg.time.steps_per_cycle, cfg.time.n_cycles) == (30, 4)


@pytest.mark.figures
def test_reproduce_writes_tables_figures_and_checks(tmp_path):
    fp = FakePhysics()
    s = reproduce(tmp_path, quick=True, max_iter=6, evaluate=fp.evaluate, forward=fp.forward)
    assert fp.forward_calls == 4 + 8  # one baseline per case, one verification per optimum
    assert len(s["runs"]) == 8 and all("failed" not in r for r in s["runs"].values())
    assert s["quick"] and s["max_iter"] == 6 and s["wall_time_s"] > 0
    for c in (1, 2, 3, 4):
        for name in ("thickness_maps.png", "phase.png", "tip.png"):
            assert (tmp_path / f"case{c}" / name).is_file()
        for p in ("max-thrust", "min-power"):
            run = tmp_path / f"case{c}" / p
            assert (run / "summary.json").is_file() and (run / "optimum" / "history.csv").is_file()
            assert not (run / "baseline").exists()  # the case's shared baseline is used
    text = (tmp_path / "tables.md").read_text()
    assert "Stanford and P. Beran" in text and "Table 2" in text and "Table 3" in text
    assert "QUICK run" in text
    for table in (PAPER_TABLE_2, PAPER_TABLE_3):
        for row in table.values():
            assert f"{row.CT:.4f} / " in text and f"{row.CP:.4f} / " in text
    for key, r in s["runs"].items():
        assert f"{r['optimum']['CT_ave']:.4f} |" in text, key
        assert (f"{r['kkt_residual']:.1e} ({r['stationarity_residual']:.1e}), "
                f"{'yes' if r['converged'] else 'no'} |") in text, key
    assert "gradients at solver tol" not in text  # the default tolerance throughout
    checks = {c["claim"]: c for c in s["checks"]}
    mass_thrust = checks["mass constraint active for every thrust optimum (Eq. 28)"]
    assert mass_thrust["paper_holds"] and mass_thrust["flapshell_holds"] and mass_thrust["agrees"]
    assert checks["mass constraint inactive for every power optimum (Eq. 29)"]["agrees"]
    case3 = checks["thrust constraint active for the power optima except case 3"]
    assert case3["paper_holds"] and case3["flapshell_holds"] is False and not case3["agrees"]
    assert "case 3: inactive" in case3["paper"] and "case 3: active" in case3["flapshell"]
    assert "**differs**" in text and "-> agrees." in text
    assert "+30.7 %" in text  # the paper's case 2 thrust gain, computed from Table 2
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["runs"].keys() == s["runs"].keys()


def test_reproduce_records_a_failed_optimization_and_goes_on(tmp_path):
    fp = FakePhysics(fail_calls={1})  # the first start design (case 1, max-thrust) fails
    s = reproduce(tmp_path, quick=True, max_iter=2, evaluate=fp.evaluate, forward=fp.forward,
                  cases=(1,))
    assert "start design failed" in s["runs"]["case1/max-thrust"]["failed"]
    assert "failed" not in s["runs"]["case1/min-power"]
    text = (tmp_path / "tables.md").read_text()
    assert "failed: OptimizationFailed" in text and "Failed: case1/max-thrust" in text


def test_reproduce_refuses_existing_runs_and_bad_input_before_work(tmp_path):
    fp = FakePhysics()
    reproduce(tmp_path, quick=True, max_iter=2, evaluate=fp.evaluate, forward=fp.forward,
              cases=(2,))
    n = (fp.calls, fp.forward_calls)
    with pytest.raises(ValueError, match="resume"):
        reproduce(tmp_path, quick=True, max_iter=2, evaluate=fp.evaluate, forward=fp.forward,
                  cases=(2,))
    with pytest.raises(ValueError, match="case = 7"):
        reproduce(tmp_path / "x", quick=True, evaluate=fp.evaluate, forward=fp.forward,
                  cases=(7,))
    with pytest.raises(ValueError, match="max_iter = 0"):
        reproduce(tmp_path / "x", quick=True, max_iter=0, evaluate=fp.evaluate,
                  forward=fp.forward)
    assert (fp.calls, fp.forward_calls) == n
    s = reproduce(tmp_path, quick=True, max_iter=3, resume=True, evaluate=fp.evaluate,
                  forward=fp.forward, cases=(2,))
    assert s["runs"]["case2/min-power"]["iterations"] == 3
    assert fp.forward_calls == n[1] + 2  # baseline reused; two verification runs
    # A resumed call's wall time is not the optimizations' cost: the header says so and gives
    # the evaluations' time summed over the sessions.
    header = (tmp_path / "tables.md").read_text().splitlines()[2]
    assert "this resumed call's wall time" in header
    assert s["evaluations_s_all_sessions"] == pytest.approx(sum(
        r["timing"]["evaluations_s_all_sessions"] for r in s["runs"].values()))


def test_tables_markdown_without_results_shows_the_paper():
    meta = {"quick": False, "max_iter": 50, "cases": [1, 2, 3, 4], "mesh": "16 x 8",
            "time": "50 steps", "wall_time_s": 0.0, "date": "today"}
    text = tables_markdown({}, meta, [])
    assert "| 2 | 0.3 | 2.0 | 7 / - | 0.4008 / - |" in text
    assert "not run" in text


def test_tables_name_a_changed_gradient_solver_tolerance_and_mma_settings():
    cfg = {"solver": {"newton_tol": 1e-6}}
    first = {"from_iteration": 0, "newton_tol": 1e-8, "coupling_tol": 1e-8}  # a new run's default
    later = {"from_iteration": 75, "newton_tol": 1e-10, "coupling_tol": 1e-10}
    assert changes_note({"config": cfg, "gradient_solver_tolerances": [first]}) == ""
    assert changes_note({"config": {"solver": {"newton_tol": 1e-10}}, "gradient_solver_tolerances": [
        {**later, "from_iteration": 0}]}) == ""  # the config's, tighter than the default
    assert changes_note({"config": cfg, "gradient_solver_tolerances": [  # the runs before 1e-8
        {**first, "newton_tol": 1e-6, "coupling_tol": 1e-6}]}) == (
        "; gradients at solver tol 1e-06 from iteration 0")
    assert changes_note({"config": cfg, "gradient_solver_tolerances": [first, later]}) == (
        "; gradients at solver tol 1e-10 from iteration 75")
    assert changes_note({"config": cfg, "gradient_solver_tolerances": [
        {**later, "from_iteration": 0}]}) == "; gradients at solver tol 1e-10 from iteration 0"
    changes = [{"from_iteration": 128, "changed": {"mma.asymin": [0.01, 1e-3]}},
               {"from_iteration": 134, "changed": {"mma.f_tol": [1e-5, 0.0],
                                                   "mma.scaling": ["none", "initial"]}}]
    assert changes_note({"config": cfg, "gradient_solver_tolerances": [first, later],
                            "settings_changes": changes}) == (
        "; gradients at solver tol 1e-10 from iteration 75; MMA settings mma.asymin 0.001 from "
        "iteration 128; MMA settings mma.f_tol 0, mma.scaling initial from iteration 134")
