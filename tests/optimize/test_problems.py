"""The paper's problems (flapshell.optimize.problems) on a fake analytic physics with known optima.

The fake (``fake_physics.py``) has a concave separable thrust and a linear power, so Eq. (28)
has the mass constraint active and Eq. (29) the thrust constraint active and the mass
constraint inactive, as the paper reports (Stanford & Beran 2013, section 6); its optima are
found by bisection on the Lagrange conditions. No test here needs the real adjoint.
"""

import json
import logging
import shutil

import fake_physics
import numpy as np
import pytest
from fake_physics import FakePhysics, Interrupted, ct_cp, max_thrust_optimum, min_power_optimum, stress

from flapshell.config import Config, with_overrides
from flapshell.coupling import CouplingConvergenceError
from flapshell.io import read_thickness
from flapshell.optimize.baseline import run_baseline
from flapshell.optimize.case import optimize_case
from flapshell.optimize.checkpoint import load_iteration
from flapshell.optimize.driver import EvaluationFailed, OptimizationFailed
from flapshell.optimize.evaluator import MMAEvaluate, read_evaluations
from flapshell.optimize.problems import (
    ACTIVE_TOL,
    PAPER_TABLE_2,
    PAPER_TABLE_3,
    constraint_activity,
    describe_active,
    get_problem,
    paper_row,
    paper_run_settings,
    uniform_mass,
    with_stress_limit,
)
from flapshell.sensitivity import AdjointConvergenceError

CFG = with_overrides(Config(), wing={"n_span": 8, "n_chord": 4},
                     time={"steps_per_cycle": 20, "n_cycles": 2})
N_EL = 64


def _baseline(tmp_path, fp, case=1):
    return run_baseline(with_overrides(CFG, case=case), tmp_path / "baseline", forward=fp.forward)


def test_problem_data_are_the_papers_tables():
    thrust, power = get_problem("max-thrust"), get_problem("min-power")
    assert [thrust.bounds_mm(c) for c in (1, 2, 3, 4)] == [(0.3, 2.0), (0.3, 2.0), (0.15, 2.0),
                                                          (0.35, 2.0)]
    assert all(power.bounds_mm(c) == (0.15, 2.0) for c in (1, 2, 3, 4))
    assert thrust.constraints == ("mass",) and power.constraints == ("mass", "thrust")
    assert PAPER_TABLE_2[2].CT == 0.5237 and PAPER_TABLE_3[3].mass_g == 2.1077
    with pytest.raises(ValueError, match="problem = 'max-lift' is not one of"):
        get_problem("max-lift")
    with pytest.raises(ValueError, match="case = 5"):
        thrust.bounds_mm(5)


def test_uniform_mass_is_7_g_for_the_paper_wing():
    """Table 1: 0.05 m x 0.1 m, 0.5 mm, 1400 kg/m^3, two wings: 7 g (Tables 2 and 3)."""
    assert uniform_mass(Config()) == pytest.approx(7e-3, rel=1e-14)
    assert uniform_mass(CFG) == pytest.approx(7e-3, rel=1e-14)


@pytest.mark.parametrize("name", ["max-thrust", "min-power", "max-efficiency"])
def test_scaled_functions_and_their_gradients(tmp_path, name):
    """Baseline values -1/+1 and 0; gradients (per mm) equal central differences of f(x)."""
    fp = FakePhysics()
    base = _baseline(tmp_path, fp)
    fun = MMAEvaluate(CFG, name, base, evaluate=fp.evaluate)
    x0 = np.full(N_EL, 0.5)
    f0, g0, fv, J = fun(x0)
    assert f0 == pytest.approx(1.0 if name == "min-power" else -1.0, abs=1e-14)
    np.testing.assert_allclose(fv, 0.0, atol=1e-14)
    assert fp.requested[-1] == (("CT",) if name == "max-thrust" else ("CT", "CP"))
    rng = np.random.default_rng(6)
    x = rng.uniform(0.3, 1.5, N_EL)
    f0, g0, fv, J = fun(x)
    assert g0.shape == (N_EL,) and J.shape == (len(fv), N_EL)
    h = 1e-5
    for j in rng.choice(N_EL, 5, replace=False):
        e = np.zeros(N_EL)
        e[j] = h
        fp_, _, fvp, _ = fun(x + e)
        fm_, _, fvm, _ = fun(x - e)
        assert g0[j] == pytest.approx((fp_ - fm_) / (2 * h), rel=1e-6, abs=1e-12)
        np.testing.assert_allclose(J[:, j], (fvp - fvm) / (2 * h), rtol=1e-6, atol=1e-12)
    ct, cp, _, _ = ct_cp(CFG, x)
    assert fun.mass_kg(x) == pytest.approx(7e-3 * np.mean(x) / 0.5, rel=1e-12)
    if name == "min-power":
        assert f0 == pytest.approx(cp / base.CP) and fv[1] == pytest.approx(1 - ct / base.CT)
    if name == "max-efficiency":
        assert f0 == pytest.approx(-(ct / cp) / base.eta) and fv[1] == pytest.approx(1 - ct / base.CT)


def test_solver_failures_become_evaluation_failed(tmp_path, caplog):
    fp = FakePhysics(fail_calls={1}, nan_calls={2})
    base = _baseline(tmp_path, fp)
    log = tmp_path / "evaluations.jsonl"
    fun = MMAEvaluate(CFG, "max-thrust", base, evaluate=fp.evaluate, log_path=log)
    x = np.full(N_EL, 0.5)
    with caplog.at_level(logging.WARNING, logger="flapshell.optimize.evaluator"):
        with pytest.raises(EvaluationFailed, match="NewtonConvergenceError: Newton did not converge"):
            fun(x)
        with pytest.raises(EvaluationFailed, match="non-finite CT"):
            fun(x)
    assert "Newton did not converge at time step 17" in caplog.text

    def coupling_fails(cfg, t, **kw):
        raise CouplingConvergenceError(3, [0.1, 0.2], 1e-6)

    with pytest.raises(EvaluationFailed, match="sub-iterations did not converge at step 3"):
        MMAEvaluate(CFG, "min-power", base, evaluate=coupling_fails, log_path=log)(x)

    def adjoint_fails(cfg, t, **kw):
        raise AdjointConvergenceError(91, 1.11e-9, 20, 1e-10)

    with pytest.raises(EvaluationFailed, match="AdjointConvergenceError: adjoint/direct linear "
                                               "solve of step 91 did not converge"):
        MMAEvaluate(CFG, "max-thrust", base, evaluate=adjoint_fails, log_path=log)(x)
    recs = read_evaluations(log)
    assert [r["failed"] for r in recs] == [True, True, True, True]
    fun(x)  # the third call succeeds
    assert read_evaluations(log)[-1]["failed"] is False
    with pytest.raises(ValueError, match="64 elements"):
        fun(np.full(10, 0.5))


def _read(path):
    return (path).read_bytes()


def test_an_active_constraint_is_at_its_limit_and_binds():
    """Activity needs the value within ACTIVE_TOL of the limit and a multiplier above the KKT
    tolerance; the numbers are those of results/paper-2026-12-15 case 1 min-power (mass 0.25 % below its
    limit with multiplier 4e-7, thrust at its limit with multiplier 0.58).
    """
    assert constraint_activity(-2.49e-3, 4.03e-7, 1e-5) == (True, False)
    assert constraint_activity(-5.8e-7, 0.576, 1e-5) == (True, True)
    assert constraint_activity(-0.415, 0.3, 1e-5) == (False, False)  # far from the limit
    assert constraint_activity(-ACTIVE_TOL * 1.01, 0.3, 1e-5) == (False, False)
    assert constraint_activity(1e-6, float("nan"), 1e-5) == (True, True)  # no multiplier yet
    summary = {"constraints": [
        {"name": "mass", "multiplier": 4.03e-7, "at_limit": True, "active": False},
        {"name": "thrust", "multiplier": 0.576, "at_limit": True, "active": True}]}
    assert describe_active(summary) == (
        "thrust; mass at its limit, not binding (multiplier 4.0e-07)")
    summary["constraints"][1]["active"] = False
    assert describe_active(summary).startswith("none; mass at its limit")


@pytest.mark.figures
def test_max_thrust_reaches_the_known_optimum(tmp_path):
    fp = FakePhysics()
    out = optimize_case(CFG, 1, "max-thrust", tmp_path / "run", max_iter=40,
                        evaluate=fp.evaluate, forward=fp.forward)
    s = out.summary
    x_ref = max_thrust_optimum(CFG, 0.3, 2.0)
    ct_ref = ct_cp(CFG, x_ref)[0]
    assert s["converged"] and s["iterations"] <= 40
    assert s["kkt_residual"] <= s["kkt_tol"] or "objective change" in s["stop_reason"]
    assert s["optimum"]["CT_ave"] == pytest.approx(ct_ref, rel=1e-5)
    np.testing.assert_allclose(out.thickness_m * 1e3, x_ref, atol=0.01)
    assert np.all(out.thickness_m >= 0.3e-3) and np.all(out.thickness_m <= 2e-3)
    (mass,) = s["constraints"]
    assert mass["satisfied"] and mass["active"] and mass["at_limit"]
    assert mass["multiplier"] > s["kkt_tol"]
    assert abs(mass["scaled_value"]) <= 1e-4
    assert s["active_constraints"] == ["mass"] and s["active_tolerance"] == ACTIVE_TOL
    assert s["relative_change"]["CT_ave"] > 0.05
    assert s["verification"]["agrees"] and fp.forward_calls == 2  # baseline + verification
    assert s["stress"]["limit_Pa"] == 80e6 and s["stress"]["below_limit"]
    d = tmp_path / "run"
    for name in ("history.csv", "convergence.csv", "convergence.png", "thickness.csv",
                 "thickness_map.png", "summary.json"):
        assert (d / name).is_file(), name
    assert json.loads((d / "summary.json").read_text())["case"] == 1
    np.testing.assert_array_equal(read_thickness(d / "thickness.csv", N_EL), out.thickness_m)
    header = (d / "thickness.csv").read_text().splitlines()[0]
    assert header == "element,x_centroid_m,y_centroid_m,thickness_m"
    conv = (d / "convergence.csv").read_text().splitlines()
    assert conv[0].startswith("iteration,objective_scaled,CT_ave,CP_ave,eta,mass_g")
    assert len(conv) == s["iterations"] + 1
    assert not list(d.rglob("*.tmp")) and not list(d.glob(".*"))
    # The best-multiplier KKT residual: large at the uniform start (the mass constraint is
    # active there too, but the thrust gradient is not parallel to the mass gradient), small at
    # the optimum.
    table = np.genfromtxt(d / "convergence.csv", delimiter=",", names=True)
    assert table["stationarity"][0] > 1e-2
    assert table["stationarity"][-1] == pytest.approx(s["stationarity_residual"], rel=1e-12)
    assert s["stationarity_residual"] <= 1e-4


def test_min_power_has_the_thrust_constraint_active_and_the_mass_inactive(tmp_path):
    fp = FakePhysics()
    out = optimize_case(CFG, 2, "min-power", tmp_path / "run", max_iter=40,
                        evaluate=fp.evaluate, forward=fp.forward)
    s = out.summary
    x_ref = min_power_optimum(CFG, 0.15, 2.0)
    cp_ref = ct_cp(CFG, x_ref)[1]
    # converged on one of the two KKT residuals (mma.stopping_reason)
    assert s["converged"] and min(s["kkt_residual"], s["stationarity_residual"]) <= s["kkt_tol"]
    assert s["optimum"]["CP_ave"] == pytest.approx(cp_ref, rel=1e-5)
    np.testing.assert_allclose(out.thickness_m * 1e3, x_ref, atol=0.02)
    mass, thrust = s["constraints"]
    assert mass["satisfied"] and not mass["active"] and not mass["at_limit"]
    assert mass["scaled_value"] < -0.1
    assert thrust["satisfied"] and thrust["active"] and thrust["multiplier"] > s["kkt_tol"]
    assert describe_active(s) == "thrust"
    assert s["optimum"]["CT_ave"] >= s["baseline"]["CT_ave"] * (1 - 1e-4)
    assert s["active_constraints"] == ["thrust"]
    assert s["relative_change"]["CP_ave"] < 0 and s["relative_change"]["eta"] > 0
    assert s["optimum"]["fraction_at_lower_bound"] > 0.5


def test_resume_through_optimize_case_is_bit_for_bit(tmp_path):
    settings = paper_run_settings(kkt_tol=0.0, f_tol=0.0)
    ref_fp = FakePhysics()
    ref = optimize_case(CFG, 1, "min-power", tmp_path / "ref", max_iter=10,
                        evaluate=ref_fp.evaluate, forward=ref_fp.forward, settings=settings)
    assert ref.summary["iterations"] == 10
    fp = FakePhysics(interrupt_call=5)
    with pytest.raises(Interrupted):
        optimize_case(CFG, 1, "min-power", tmp_path / "run", max_iter=10, evaluate=fp.evaluate,
                      forward=fp.forward, settings=settings)
    assert not (tmp_path / "run" / "summary.json").exists()
    with pytest.raises(ValueError, match="pass resume=True"):
        optimize_case(CFG, 1, "min-power", tmp_path / "run", max_iter=10,
                      evaluate=fp.evaluate, forward=fp.forward, settings=settings)
    fp2 = FakePhysics()
    res = optimize_case(CFG, 1, "min-power", tmp_path / "run", max_iter=10, resume=True,
                        evaluate=fp2.evaluate, forward=fp2.forward, settings=settings)
    assert fp2.calls == 6 and fp2.forward_calls == 1  # baseline reused; verification run
    for k in range(10):
        a = load_iteration(tmp_path / "ref" / "checkpoint", k)
        b = load_iteration(tmp_path / "run" / "checkpoint", k)
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"iteration {k}: {key}")
    for name in ("history.csv", "convergence.csv", "thickness.csv"):
        assert _read(tmp_path / "ref" / name) == _read(tmp_path / "run" / name), name
    strip = lambda s: {k: v for k, v in s.items() if k != "timing"}  # noqa: E731
    assert strip(ref.summary) == strip(res.summary)


def test_gradient_solver_tolerance_can_change_at_a_resume_and_is_recorded(tmp_path):
    """A resume with another solver_tol evaluates the next iterations at it (the baseline keeps
    the config's; the verification uses the last evaluation's); the schedule is in
    problem.json, the summary, the evaluation log and convergence.csv, and a later resume
    without solver_tol keeps it.
    """
    settings = paper_run_settings(kkt_tol=0.0, f_tol=0.0)
    run = tmp_path / "run"
    fp = FakePhysics()
    optimize_case(CFG, 1, "max-thrust", run, max_iter=3, evaluate=fp.evaluate,
                  forward=fp.forward, settings=settings)
    # GRADIENT_SOLVER_TOL, tighter than CFG's 1e-6, with the coupling at COUPLING_TOL_RATIO of it
    assert fp.tolerances == [(1e-8, 1e-10)] * 3
    fp2 = FakePhysics()
    res = optimize_case(CFG, 1, "max-thrust", run, max_iter=5, resume=True, evaluate=fp2.evaluate,
                        forward=fp2.forward, settings=settings, solver_tol=1e-10)
    assert fp2.tolerances == [(1e-10, 1e-12)] * 2
    assert fp2.forward_tolerances == [(1e-10, 1e-12)]  # the verification, as the evaluations
    expected = [{"from_iteration": 0, "newton_tol": 1e-8, "coupling_tol": 1e-10},
                {"from_iteration": 3, "newton_tol": 1e-10, "coupling_tol": 1e-12}]
    assert res.summary["gradient_solver_tolerances"] == expected
    assert json.loads((run / "checkpoint" / "problem.json").read_text())[
        "gradient_solver_tolerances"] == expected
    conv = np.genfromtxt(run / "convergence.csv", delimiter=",", names=True)
    assert conv["gradient_solver_tol"].tolist() == [1e-8] * 3 + [1e-10] * 2
    fp3 = FakePhysics()
    optimize_case(CFG, 1, "max-thrust", run, max_iter=6, resume=True, evaluate=fp3.evaluate,
                  forward=fp3.forward, settings=settings)
    assert fp3.tolerances == [(1e-10, 1e-12)]
    # A resume of the finished run that asks for another tolerance runs no iteration: the
    # last evaluation's tolerance still applies, and the verification is reused.
    fp4 = FakePhysics()
    s4 = optimize_case(CFG, 1, "max-thrust", run, max_iter=6, resume=True, evaluate=fp4.evaluate,
                       forward=fp4.forward, settings=settings, solver_tol=1e-9).summary
    assert fp4.calls == 0 and fp4.forward_calls == 0
    assert s4["gradient_solver_tolerances"][-1] == {"from_iteration": 6, "newton_tol": 1e-9,
                                                    "coupling_tol": 1e-11}
    recs = read_evaluations(run / "checkpoint" / "evaluations.jsonl")
    assert [(r["newton_tol"], r["coupling_tol"]) for r in recs] == (
        [(1e-8, 1e-10)] * 3 + [(1e-10, 1e-12)] * 3)
    assert s4["verification"]["agrees"]


def test_a_new_run_with_a_gradient_solver_tolerance_and_bad_values(tmp_path):
    fp = FakePhysics()
    res = optimize_case(CFG, 1, "max-thrust", tmp_path / "run", max_iter=2, evaluate=fp.evaluate,
                        forward=fp.forward, solver_tol=1e-9)
    assert fp.tolerances == [(1e-9, 1e-11)] * 2
    assert fp.forward_tolerances == [(1e-6, 1e-6), (1e-9, 1e-11)]  # baseline, verification
    assert res.summary["gradient_solver_tolerances"] == [
        {"from_iteration": 0, "newton_tol": 1e-9, "coupling_tol": 1e-11}]
    # A config tighter than GRADIENT_SOLVER_TOL keeps its own Newton tolerance (and baseline),
    # and its coupling tolerance where that is tighter than COUPLING_TOL_RATIO of it.
    fp = FakePhysics()
    tight = with_overrides(CFG, solver={"newton_tol": 1e-10, "coupling_tol": 1e-13})
    res = optimize_case(tight, 1, "max-thrust", tmp_path / "tight", max_iter=2,
                        evaluate=fp.evaluate, forward=fp.forward)
    assert fp.tolerances == [(1e-10, 1e-13)] * 2
    assert res.summary["gradient_solver_tolerances"] == [
        {"from_iteration": 0, "newton_tol": 1e-10, "coupling_tol": 1e-13}]
    for bad in (0.0, 1.0, -1e-8, True, "1e-8"):
        fp = FakePhysics()
        with pytest.raises(ValueError, match=r"solver_tol = .* must be a number in \(0, 1\)"):
            optimize_case(CFG, 1, "max-thrust", tmp_path / "bad", max_iter=2,
                          evaluate=fp.evaluate, forward=fp.forward, solver_tol=bad)
        assert fp.calls == fp.forward_calls == 0 and not (tmp_path / "bad").exists()


def test_mma_settings_can_change_at_a_resume_and_are_recorded(tmp_path):
    """mma_overrides at a resume: the driver records the change in settings.json, the summary
    lists it, a later resume without overrides keeps the changed settings (so that it is bit
    for bit), and asking for the old settings again is a second recorded change.
    """
    run = tmp_path / "run"
    fp = FakePhysics()
    optimize_case(CFG, 1, "max-thrust", run, max_iter=3, evaluate=fp.evaluate,
                  forward=fp.forward, settings=paper_run_settings(kkt_tol=0.0, f_tol=0.0))
    fp2 = FakePhysics()
    res = optimize_case(CFG, 1, "max-thrust", run, max_iter=5, resume=True,
                        evaluate=fp2.evaluate, forward=fp2.forward,
                        mma_overrides={"asymin": 0.01})
    assert fp2.calls == 2
    change = {"from_iteration": 3, "changed": {"mma.asymin": [1e-3, 0.01]}}
    assert res.summary["settings_changes"] == [change]
    assert res.summary["settings"]["mma"]["asymin"] == 0.01
    assert res.summary["settings"]["mma"]["kkt_tol"] == 0.0  # the stored run's, not the paper's
    fp3 = FakePhysics()
    res3 = optimize_case(CFG, 1, "max-thrust", run, max_iter=6, resume=True,
                         evaluate=fp3.evaluate, forward=fp3.forward)
    assert fp3.calls == 1 and res3.summary["settings_changes"] == [change]
    res4 = optimize_case(CFG, 1, "max-thrust", run, max_iter=7, resume=True,
                         evaluate=fp3.evaluate, forward=fp3.forward,
                         mma_overrides={"asymin": 1e-3})
    assert res4.summary["settings_changes"] == [
        change, {"from_iteration": 6, "changed": {"mma.asymin": [0.01, 1e-3]}}]
    finished = optimize_case(CFG, 4, "max-thrust", tmp_path / "done", max_iter=40,
                             evaluate=fp3.evaluate, forward=fp3.forward)
    assert finished.summary["converged"]
    written = (tmp_path / "done" / "summary.json").read_bytes()
    again = optimize_case(CFG, 4, "max-thrust", tmp_path / "done", max_iter=40, resume=True,
                          evaluate=fp3.evaluate, forward=fp3.forward,
                          mma_overrides={"asymin": 0.01})  # finished: nothing runs or changes
    # not even the timing: it stays that of the call that did the work
    assert (tmp_path / "done" / "summary.json").read_bytes() == written
    assert again.summary["settings_changes"] == []
    assert again.summary["settings"] == finished.summary["settings"]
    with pytest.raises(ValueError, match="asymin differ .* change_settings=True"):
        optimize_case(CFG, 1, "max-thrust", run, max_iter=8, resume=True,
                      evaluate=fp3.evaluate, forward=fp3.forward,
                      settings=paper_run_settings(kkt_tol=0.0, f_tol=0.0, asymin=0.01))


@pytest.mark.parametrize("overrides, needle", [
    ({"asymn": 1e-3}, "unknown MMA setting.* asymn; allowed: .*asymin"),
    ({"asymin": 0.0}, r"asymin = 0.0 is outside its allowed range"),
    ({"move": 2.0}, r"move = 2.0 is outside its allowed range"),
])
def test_bad_mma_overrides_are_refused_before_any_work(tmp_path, overrides, needle):
    fp = FakePhysics()
    with pytest.raises(ValueError, match=needle):
        optimize_case(CFG, 1, "max-thrust", tmp_path / "run", max_iter=2, evaluate=fp.evaluate,
                      forward=fp.forward, mma_overrides=overrides)
    assert fp.calls == fp.forward_calls == 0 and not (tmp_path / "run").exists()


def test_a_baseline_beside_the_run_folder_is_reused(tmp_path):
    """Reproduce's layout (case folder with baseline/ and one folder per problem): an optimize
    call into a problem folder reuses the case's baseline of the same config, and runs its own
    for another config.
    """
    fp = FakePhysics()
    run_baseline(with_overrides(CFG, case=1), tmp_path / "case1" / "baseline", forward=fp.forward)
    optimize_case(CFG, 1, "max-thrust", tmp_path / "case1" / "max-thrust", max_iter=2,
                  evaluate=fp.evaluate, forward=fp.forward)
    assert fp.forward_calls == 2  # the baseline, then only the verification
    assert not (tmp_path / "case1" / "max-thrust" / "baseline").exists()
    other = with_overrides(CFG, time={"n_cycles": 3})
    optimize_case(other, 1, "min-power", tmp_path / "case1" / "min-power", max_iter=2,
                  evaluate=fp.evaluate, forward=fp.forward)
    assert (tmp_path / "case1" / "min-power" / "baseline" / "summary.json").is_file()


def test_a_run_keeps_its_own_baseline_beside_a_shared_one(tmp_path, monkeypatch):
    """A run of ``flapshell optimize`` (its baseline inside its folder) resumes with that
    baseline after a study has put a shared one of the same config beside it whose values
    differ in the last bits (a baseline run in another process): not refused, and its CT0
    stays its own; a resume refused for its baseline leaves the run's products as they were.
    """
    fp = FakePhysics()
    run = tmp_path / "case1" / "max-thrust"
    optimize_case(CFG, 1, "max-thrust", run, max_iter=2, evaluate=fp.evaluate, forward=fp.forward)
    own = json.loads((run / "checkpoint" / "problem.json").read_text())
    exact = fake_physics.ct_cp

    def shifted(cfg, x):  # the same physics, its thrust one part in 1e15 off
        ct, *rest = exact(cfg, x)
        return (ct * (1 + 1e-15), *rest)

    monkeypatch.setattr(fake_physics, "ct_cp", shifted)
    shared = run_baseline(with_overrides(CFG, case=1), tmp_path / "case1" / "baseline", forward=fp.forward)
    monkeypatch.setattr(fake_physics, "ct_cp", exact)
    assert shared.CT != own["CT0"]
    res = optimize_case(CFG, 1, "max-thrust", run, max_iter=3, resume=True, evaluate=fp.evaluate, forward=fp.forward)
    assert res.summary["baseline"]["CT_ave"] == own["CT0"] and res.summary["iterations"] == 3
    # without a baseline of its own it takes the shared one: refused, and its products kept
    shutil.rmtree(run / "baseline")
    before = (run / "summary.json").read_bytes()
    with pytest.raises(ValueError, match="CT0 of the baseline differ"):
        optimize_case(CFG, 1, "max-thrust", run, max_iter=4, resume=True, evaluate=fp.evaluate, forward=fp.forward)
    assert (run / "summary.json").read_bytes() == before


def test_resume_of_another_problem_is_refused_before_any_work(tmp_path):
    fp = FakePhysics()
    optimize_case(CFG, 1, "max-thrust", tmp_path / "run", max_iter=2, evaluate=fp.evaluate,
                  forward=fp.forward)
    calls = (fp.calls, fp.forward_calls)
    with pytest.raises(ValueError, match="problem differ"):
        optimize_case(CFG, 1, "min-power", tmp_path / "run", max_iter=2, resume=True,
                      evaluate=fp.evaluate, forward=fp.forward)
    with pytest.raises(ValueError, match="config differ"):
        optimize_case(with_overrides(CFG, time={"n_cycles": 3}), 1, "max-thrust",
                      tmp_path / "run", max_iter=2, resume=True, evaluate=fp.evaluate,
                      forward=fp.forward)
    assert (fp.calls, fp.forward_calls) == calls


def test_failures_of_an_abandoned_attempt_are_counted_after_a_resume(tmp_path):
    """Five failures in a row make the driver give up; the resumed run's summary counts them
    from the evaluation log (the history only holds completed iterations).
    """
    with pytest.raises(OptimizationFailed, match="5 consecutive failed evaluations"):
        optimize_case(CFG, 1, "max-thrust", tmp_path / "run", max_iter=40,
                      evaluate=FakePhysics(fail_calls={4, 5, 6, 7, 8}).evaluate,
                      forward=FakePhysics().forward)
    fp = FakePhysics()
    s = optimize_case(CFG, 1, "max-thrust", tmp_path / "run", max_iter=40, resume=True,
                      evaluate=fp.evaluate, forward=fp.forward).summary
    assert s["converged"]
    assert s["n_failed_evaluations"] == 0 and s["n_failed_evaluations_logged"] == 5


def test_failed_evaluation_steps_back_and_is_reported(tmp_path, caplog):
    fp = FakePhysics(fail_calls={4})
    with caplog.at_level(logging.WARNING):
        out = optimize_case(CFG, 1, "max-thrust", tmp_path / "run", max_iter=40,
                            evaluate=fp.evaluate, forward=fp.forward)
    s = out.summary
    assert s["converged"] and s["n_failed_evaluations"] == 1
    assert s["n_failed_evaluations_logged"] == 1
    assert "evaluation failed (NewtonConvergenceError" in caplog.text
    assert "stepping back" in caplog.text
    conv = np.genfromtxt(tmp_path / "run" / "convergence.csv", delimiter=",", names=True)
    assert conv["n_failed"].tolist().count(1) == 1 and conv["n_failed"][3] == 1
    recs = read_evaluations(tmp_path / "run" / "checkpoint" / "evaluations.jsonl")
    failed = [r for r in recs if r["failed"]]
    assert len(failed) == 1 and "Newton did not converge" in failed[0]["message"]
    assert s["optimum"]["CT_ave"] == pytest.approx(
        ct_cp(CFG, max_thrust_optimum(CFG, 0.3, 2.0))[0], rel=1e-5)


def test_failure_of_the_start_design_is_an_optimization_failure(tmp_path):
    fp = FakePhysics(fail_calls={1})
    with pytest.raises(OptimizationFailed, match="start design failed"):
        optimize_case(CFG, 1, "max-thrust", tmp_path / "run", max_iter=5, evaluate=fp.evaluate,
                      forward=fp.forward)
    assert not (tmp_path / "run" / "summary.json").exists()


@pytest.mark.parametrize("kwargs, needle", [
    ({"case": 5}, "case = 5"),
    ({"problem": "max-lift"}, "problem = 'max-lift'"),
    ({"max_iter": 0}, "max_iter = 0"),
    ({"cfg": with_overrides(CFG, wing={"n_span": 2}), "case": 4}, "needs wing.n_span >= 4"),
    ({"cfg": with_overrides(CFG, material={"thickness": 3e-3})}, "material.thickness"),
])
def test_bad_input_is_an_error_before_any_work(tmp_path, kwargs, needle):
    fp = FakePhysics()
    args = {"cfg": CFG, "case": 1, "problem": "max-thrust", "max_iter": 3, **kwargs}
    with pytest.raises(ValueError, match=needle):
        optimize_case(args["cfg"], args["case"], args["problem"], tmp_path / "run",
                      max_iter=args["max_iter"], evaluate=fp.evaluate, forward=fp.forward)
    assert fp.calls == 0 and fp.forward_calls == 0


def test_resume_of_a_finished_run_repeats_nothing(tmp_path):
    fp = FakePhysics()
    first = optimize_case(CFG, 4, "max-thrust", tmp_path / "run", max_iter=40,
                          evaluate=fp.evaluate, forward=fp.forward)
    calls = (fp.calls, fp.forward_calls)
    again = optimize_case(CFG, 4, "max-thrust", tmp_path / "run", max_iter=40, resume=True,
                          evaluate=fp.evaluate, forward=fp.forward)
    assert (fp.calls, fp.forward_calls) == calls
    strip = lambda s: {k: v for k, v in s.items() if k != "timing"}  # noqa: E731
    assert strip(first.summary) == strip(again.summary)


def test_max_thrust_with_a_stress_limit_reaches_the_constrained_optimum(tmp_path):
    """Eq. (28) with the stress constraint KS / limit - 1 <= 0, the limit between the uniform
    wing's stress and that of the unconstrained optimum: MMA ends at the constrained optimum
    that SciPy's SLSQP finds independently (C_T to 1e-5, the design to 0.01 mm), with the
    stress constraint active and met, and less thrust than without it.
    """
    from scipy.optimize import minimize

    x_free = max_thrust_optimum(CFG, 0.3, 2.0)
    s_free = stress(CFG, x_free)[0]
    limit = 0.5 * (20e6 + s_free)
    assert s_free > limit > 20e6
    problem = with_stress_limit("max-thrust", limit)
    assert problem.constraints == ("mass", "stress") and problem.functions == ("CT", "stress")
    fp = FakePhysics()
    out = optimize_case(CFG, 1, problem, tmp_path / "run", max_iter=60, evaluate=fp.evaluate,
                        forward=fp.forward)
    s = out.summary
    m0 = uniform_mass(CFG)
    ref = minimize(lambda x: -ct_cp(CFG, x)[0], np.full(N_EL, 0.5), jac=lambda x: -ct_cp(CFG, x)[2],
                   bounds=[(0.3, 2.0)] * N_EL, method="SLSQP", options={"ftol": 1e-14, "maxiter": 500},
                   constraints=[{"type": "ineq", "fun": lambda x: 1.0 - stress(CFG, x)[0] / limit,
                                 "jac": lambda x: -stress(CFG, x)[1] / limit},
                                {"type": "ineq", "fun": lambda x: 1.0 - mass_of(x) / m0,
                                 "jac": lambda x: -dmass_of(x) / m0}])
    assert ref.success
    assert s["converged"]
    assert s["optimum"]["CT_ave"] == pytest.approx(ct_cp(CFG, ref.x)[0], rel=1e-5)
    np.testing.assert_allclose(out.thickness_m * 1e3, ref.x, atol=0.01)
    names = [c["name"] for c in s["constraints"]]
    assert names == ["mass", "stress"] and "stress" in s["active_constraints"]
    st = s["constraints"][1]
    assert st["satisfied"] and st["limit_Pa"] == limit and st["value_Pa"] <= limit * (1 + 1e-4)
    assert s["stress_limit_Pa"] == limit and s["stress"]["constrained"]
    assert s["optimum"]["CT_ave"] < ct_cp(CFG, x_free)[0]
    assert set(fp.stress_scales) == {limit}  # the aggregate in units of the limit
    assert set(fp.stress_windows) == {"last-cycle"}
    with pytest.raises(ValueError, match="stress_limit_Pa"):
        optimize_case(CFG, 1, "max-thrust", tmp_path / "run", max_iter=60, resume=True, evaluate=fp.evaluate,
                      forward=fp.forward)
    with pytest.raises(ValueError, match="stress limit"):
        with_stress_limit("max-thrust", -1.0)


def mass_of(x_mm):
    from fake_physics import mass_kg

    return mass_kg(CFG, x_mm)


def dmass_of(x_mm):
    from flapshell.optimize.problems import element_mass_gradient

    return element_mass_gradient(CFG) * 1e-3


@pytest.mark.parametrize("limit", [None, "binding"])
def test_max_efficiency_reaches_the_optimum_slsqp_finds(tmp_path, limit):
    """Maximize eta = CT / CP s.t. mass <= mass0, CT >= CT0 (and a stress limit between the
    uniform wing's stress and that of the unconstrained efficiency optimum): MMA ends at the
    optimum SciPy's SLSQP finds independently from the fake physics' closed forms (eta to
    1e-5, the design to 0.01 mm), every constraint met, eta above the baseline's.
    """
    from scipy.optimize import minimize

    m0, lo = uniform_mass(CFG), 0.15
    ct0 = ct_cp(CFG, np.full(N_EL, 0.5))[0]

    def neg_eta(x):
        ct, cp, dct, dcp = ct_cp(CFG, x)
        return -ct / cp, -(dct * cp - ct * dcp) / cp**2

    cons = [{"type": "ineq", "fun": lambda x: 1.0 - mass_of(x) / m0, "jac": lambda x: -dmass_of(x) / m0},
            {"type": "ineq", "fun": lambda x: ct_cp(CFG, x)[0] / ct0 - 1.0, "jac": lambda x: ct_cp(CFG, x)[2] / ct0}]

    def slsqp(constraints):
        r = minimize(lambda x: neg_eta(x)[0], np.full(N_EL, 0.5), jac=lambda x: neg_eta(x)[1],
                     bounds=[(lo, 2.0)] * N_EL, method="SLSQP", options={"ftol": 1e-15, "maxiter": 1000},
                     constraints=constraints)
        assert r.success, r.message
        return r.x

    problem = get_problem("max-efficiency")
    assert problem.functions == ("CT", "CP") and problem.bounds_mm(2) == (0.15, 2.0)
    if limit is not None:
        s_free = stress(CFG, slsqp(cons))[0]
        limit = 0.5 * (stress(CFG, np.full(N_EL, 0.5))[0] + s_free)
        cons = cons + [{"type": "ineq", "fun": lambda x: 1.0 - stress(CFG, x)[0] / limit,
                        "jac": lambda x: -stress(CFG, x)[1] / limit}]
        problem = with_stress_limit("max-efficiency", limit)
        assert problem.functions == ("CT", "CP", "stress")
    x_ref = slsqp(cons)
    fp = FakePhysics()
    out = optimize_case(CFG, 2, problem, tmp_path / "run", max_iter=80, evaluate=fp.evaluate,
                        forward=fp.forward)
    s = out.summary
    eta_ref = -neg_eta(x_ref)[0]
    assert s["problem"] == "max-efficiency" and s["equation"] == "-"
    assert s["optimum"]["eta"] == pytest.approx(eta_ref, rel=1e-5)
    np.testing.assert_allclose(out.thickness_m * 1e3, x_ref, atol=0.01)
    assert s["relative_change"]["eta"] > 0 and all(c["satisfied"] for c in s["constraints"])
    assert [c["name"] for c in s["constraints"]] == ["mass", "thrust"] + (["stress"] if limit else [])
    if limit is not None:
        assert "stress" in s["active_constraints"]
    conv = np.genfromtxt(tmp_path / "run" / "convergence.csv", delimiter=",", names=True)
    assert conv["objective_scaled"][0] == pytest.approx(-1.0, abs=1e-14)  # -eta / eta0 at the start
    assert conv["eta"][-1] == pytest.approx(s["optimum"]["eta"], rel=1e-9)
    with pytest.raises(ValueError, match="has no table in the paper"):
        paper_row("max-efficiency", 1)


def test_the_stress_window_reaches_the_evaluator_and_the_records(tmp_path, capsys):
    """``--stress-window run``: the evaluator aggregates over the whole run, the label, the
    constraint and problem.json say so, and a resume with the other window is refused before
    any work; ``--stress-window`` without a limit is refused (exit status 2).
    """
    problem = with_stress_limit("max-thrust", 60e6, "run")
    assert problem.label == "max-thrust, stress <= 60 MPa over the whole run"
    fp = FakePhysics()
    out = optimize_case(CFG, 1, problem, tmp_path / "run", max_iter=3, evaluate=fp.evaluate, forward=fp.forward)
    assert set(fp.stress_windows) == {"run"}
    s = out.summary
    assert s["stress_window"] == "run" and s["constraints"][1]["expression"].startswith("KS(von Mises, run)")
    assert json.loads((tmp_path / "run" / "checkpoint" / "problem.json").read_text())["stress_window"] == "run"
    with pytest.raises(ValueError, match="stress_window"):
        optimize_case(CFG, 1, with_stress_limit("max-thrust", 60e6), tmp_path / "run", max_iter=4, resume=True,
                      evaluate=fp.evaluate, forward=fp.forward)
    with pytest.raises(ValueError, match="stress window = 'cycle' is not one of"):
        with_stress_limit("max-thrust", 60e6, "cycle")
    from flapshell.cli import main

    assert main(["optimize", "--case", "1", "--problem", "max-thrust", "--stress-window", "run",
                 "--out", str(tmp_path / "x")]) == 2
    assert "--stress-window needs --stress-limit" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_a_stress_run_recorded_without_its_window_resumes_as_last_cycle(tmp_path):
    """A checkpoint whose problem.json has no ``stress_window`` (written before the choice
    existed) is a last-cycle run: it resumes with the default window, and the resumed run
    equals one that was never interrupted.
    """
    problem = with_stress_limit("max-thrust", 60e6)
    ref = optimize_case(CFG, 1, problem, tmp_path / "ref", max_iter=4, evaluate=FakePhysics().evaluate,
                        forward=FakePhysics().forward)
    fp = FakePhysics()
    optimize_case(CFG, 1, problem, tmp_path / "run", max_iter=2, evaluate=fp.evaluate, forward=fp.forward)
    path = tmp_path / "run" / "checkpoint" / "problem.json"
    rec = json.loads(path.read_text())
    del rec["stress_window"]
    path.write_text(json.dumps(rec))
    out = optimize_case(CFG, 1, problem, tmp_path / "run", max_iter=4, resume=True, evaluate=fp.evaluate,
                        forward=fp.forward)
    np.testing.assert_array_equal(out.thickness_m, ref.thickness_m)
    assert json.loads(path.read_text())["stress_window"] == "last-cycle"
    with pytest.raises(ValueError, match="stress_window"):  # the other window is still refused
        optimize_case(CFG, 1, with_stress_limit("max-thrust", 60e6, "run"), tmp_path / "run", max_iter=5,
                      resume=True, evaluate=fp.evaluate, forward=fp.forward)
