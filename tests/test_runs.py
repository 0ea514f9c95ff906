"""The rigid flapping wing of the paper: qualitative findings of section 5, results folder."""

import csv
import json

import numpy as np
import pytest

from flapshell.config import PAPER_RUNS_AERO, Config, with_overrides
from flapshell.io import read_results
from flapshell.kinematics import beta_dot
from flapshell.runs import run_rigid


@pytest.fixture(scope="module")
def coarse_run(tmp_path_factory):
    """Paper wing on a coarse lattice (8 x 4), 3 cycles of 24 steps."""
    cfg = with_overrides(Config(), wing={"n_span": 8, "n_chord": 4}, time={"steps_per_cycle": 24, "n_cycles": 3})
    out = tmp_path_factory.mktemp("rigid") / "run"
    return cfg, run_rigid(cfg, out=out), out


def test_paper_findings_hold_on_coarse_lattice(coarse_run):
    """Paper section 5 (Fig. 4): time-averaged lift ~ 0 (mirror-symmetric reciprocating motion),
    positive mean thrust in both half strokes, peak lift at mid-downstroke, periodic after the
    start-up (the exp(beta_o t^2) ramp is gone after the first cycle).
    """
    cfg, res, _ = coarse_run
    s, h = res.summary, res.history
    n = cfg.time.steps_per_cycle
    assert abs(s["CL_ave"]) < 1e-3 * np.max(np.abs(h["CL"]))
    assert s["CT_ave"] > 0 and s["CP_ave"] > 0 and 0 < s["eta"] < 1
    last = slice(-n, None)
    ct, cl, tt = h["CT"][last], h["CL"][last], h["t_over_T"][last]
    half = n // 2
    assert ct[:half].mean() > 0 and ct[half:].mean() > 0
    # Peak positive lift in the middle of the downstroke (t/T integer), negative mid-upstroke.
    assert abs(tt[np.argmax(cl)] % 1.0 - 0.0) < 0.1 or abs(tt[np.argmax(cl)] % 1.0 - 1.0) < 0.1
    assert abs(tt[np.argmin(cl)] % 1.0 - 0.5) < 0.1
    prev = slice(-2 * n, -n)
    assert np.max(np.abs(h["CT"][last] - h["CT"][prev])) < 0.02 * np.max(np.abs(ct))


def test_aerodynamic_power_equals_torque_times_rate(coarse_run):
    """Rigid rotation about X: the power -sum F.V of the consistent nodal loads equals
    -M_X beta_dot, with M_X the moment of the same loads about the flapping axis.
    """
    cfg, res, _ = coarse_run
    a = res.aero
    r = a.wing_nodes
    M_x = np.einsum("nijk,nijk->n", np.cross(r, a.nodal_forces)[..., :1], np.ones_like(r[..., :1]))
    P = -M_x * beta_dot(a.t, cfg.kinematics)
    np.testing.assert_allclose(a.power, P, rtol=1e-10, atol=1e-12 * np.abs(P).max())


def test_results_folder_contents(coarse_run):
    cfg, res, out = coarse_run
    for name in ("summary.json", "history.csv", "fields.npz", "force_history.png", "wing_wake.png"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    for key in ("CL_ave", "CT_ave", "CP_ave", "eta", "n_steps", "wall_time_s", "config", "version"):
        assert key in summary
    assert summary["n_steps"] == 72
    with open(out / "history.csv") as f:
        header = next(csv.reader(f))
    assert (header[:6] == ["step", "t", "t_over_T", "beta", "CL", "CT"]
            or {"step", "t", "beta", "CL", "CT", "CP"} <= set(header))
    back = read_results(out)
    assert back["summary"]["CT_ave"] == pytest.approx(res.summary["CT_ave"], rel=1e-12)
    np.testing.assert_allclose(back["history"]["CT"], res.history["CT"], rtol=1e-9)
    assert Config.from_dict(back["summary"]["config"]) == cfg


@pytest.mark.parametrize("aero, method, ct, cp", [
    ("paper-runs", "pressure", 0.3076363216125035, 0.7973804209394914),
    ("paper-runs", "kutta-joukowski", 0.5274783028401848, 0.9977746828871789),
    ("defaults", "pressure", 0.32054564025811627, 0.8402629635303259),
    ("defaults", "kutta-joukowski", 0.5525426804204422, 1.0408302161313159),
])
def test_regression_coarse_paper_wing(aero, method, ct, cp):
    """Regression (not verification): CT_ave and CP_ave of the coarse paper wing (8 x 4, two
    cycles of 24 steps), in the vortex lattice of results/paper (PAPER_RUNS_AERO, as computed
    on 2026-12-14) and at the package's defaults (step-fraction shedding, free-vorticity
    induced drag; 2026-12-25); a change flags a change of the model. The Kutta-Joukowski loads
    are larger at this motion's large effective angles of attack (see docs/verification.md).
    """
    lattice = PAPER_RUNS_AERO if aero == "paper-runs" else {}
    cfg = with_overrides(Config(), wing={"n_span": 8, "n_chord": 4}, time={"steps_per_cycle": 24, "n_cycles": 2},
                         aero={**lattice, "force_method": method})
    s = run_rigid(cfg).summary
    assert s["CT_ave"] == pytest.approx(ct, rel=1e-8)
    assert s["CP_ave"] == pytest.approx(cp, rel=1e-8)
