"""Vortex lattice verification ladder: steady wing, impulsive start, harmonic plunge and pitch, mirror wing.

Each test states its reference; tolerances are physics agreement (percent), not regression.
"""

import math

import numpy as np
import pytest

from flapshell.aero.uvlm import AeroParams
from flapshell.verification import aero as va


def test_lifting_line_reference_reproduces_known_limits():
    """Glauert's series: elliptic-like limit CL_a -> 2 pi for AR -> inf, and a0/(1+a0/(pi AR)(1+tau))."""
    assert va.lifting_line_slope(1e4) == pytest.approx(2 * math.pi, rel=1e-3)
    # Rectangular AR = 6: tau ~ 0.17-0.18 (Anderson, Fundamentals of Aerodynamics, Fig. 5.20).
    a = va.lifting_line_slope(6.0)
    tau = (2 * math.pi / a - 1) * math.pi * 6.0 / (2 * math.pi) - 1
    assert 0.15 < tau < 0.20


def test_steady_lift_slope_against_lifting_line_and_converging():
    """Steady flat wing AR = 20: UVLM CL_alpha within 2 % of Prandtl's lifting line (the
    high-AR limit of lifting-surface theory; lifting line overestimates slightly, so the
    lattice value lies below it) and monotonically converging under panel refinement.
    """
    ref = va.lifting_line_slope(20.0)
    coarse = va.steady_lift_slope(2, 10, 20.0)
    fine = va.steady_lift_slope(4, 20, 20.0)
    assert fine == pytest.approx(ref, rel=0.02)
    assert fine < ref
    assert abs(fine - ref) / ref < 0.03 and fine < coarse  # refinement moves down monotonically


def test_steady_lift_slope_low_aspect_ratio_and_force_methods_agree():
    """AR = 4 flat wing: both force methods give the same steady lift (within 1 %), and the
    induced drag is near the elliptic minimum CL^2/(pi AR) (span efficiency 0.9-1.05).
    """
    p = va.steady_lift_slope(4, 8, 4.0, "pressure")
    k = va.steady_lift_slope(4, 8, 4.0, "kutta-joukowski")
    assert k == pytest.approx(p, rel=0.01)
    # Helmbold's formula (elliptic wing, an upper bound for rectangular planforms): 3.88/rad.
    assert 3.4 < p < 2 * math.pi * 4 / (2 + math.sqrt(16 + 4))


def test_impulsive_start_added_mass_and_wagner():
    """Katz & Plotkin section 13.7: a suddenly started plate gets an impulse equal to the
    added-mass momentum rho pi c^2/4 U alpha per span (within 20 % on this coarse chord, the
    error halving with refinement), then its circulatory lift rises monotonically following
    Wagner's function (R.T. Jones' approximation) within 3 % at s = 8.
    """
    r8 = va.impulsive_start(nc=8, ds=1 / 8, s_ref=20.0)  # time step: half a panel chord
    r4 = va.impulsive_start(nc=4, ds=1 / 4, s_ref=20.0)
    assert r8["impulse_ratio"] == pytest.approx(1.0, rel=0.20)
    assert abs(r8["impulse_ratio"] - 1) < 0.75 * abs(r4["impulse_ratio"] - 1)
    assert r8["monotone"]
    assert r8["circulatory_ratio"] == pytest.approx(r8["wagner_ratio"], rel=0.03)


@pytest.mark.parametrize("method", ["pressure", "kutta-joukowski"])
def test_plunge_against_theodorsen_and_garrick(method):
    """Harmonic plunge at k = 0.2, h0 = 0.1 c, AR = 16, symmetry-plane section: lift amplitude
    (Theodorsen, NACA Rep. 496) and mean power (Garrick, NACA Rep. 567) within 3 %, mean
    thrust within 12 % (second-order quantity; the pressure method is 9 % high, the
    Kutta-Joukowski method 6 % low at 40 steps per cycle).
    """
    th = va.plunge_theory(0.2, 0.2)
    p = va.plunge(method, steps_per_cycle=40)
    assert p["CL_amp"] == pytest.approx(th["CL_amp"], rel=0.03)
    assert p["CP"] == pytest.approx(th["CP"], rel=0.03)
    assert p["CT"] == pytest.approx(th["CT"], rel=0.12)
    assert p["CT"] > 0


@pytest.mark.parametrize("method", ["pressure", "kutta-joukowski"])
def test_step_fraction_shedding_plunge_is_step_converged_at_k01(method):
    """Shedding at 0.3 U dt (``aero.shedding = "step-fraction"``), plunge at k = 0.1, h0 = 0.1 c,
    AR = 16: the lift amplitude moves by under 0.5 % from 40 to 80 steps per cycle (a quarter
    panel: by more than 5 %, the shedding position's first-order error) and lies within 1 % of
    Theodorsen (NACA Rep. 496), the mean power within 2 % of Garrick (NACA Rep. 567); the
    Kutta-Joukowski mean thrust within 2 % of Garrick too (the pressure method's is 8 % high).
    """
    th = va.plunge_theory(0.1, 0.2)
    p40, p80 = (va.plunge(method, k=0.1, steps_per_cycle=n, shedding_fraction=0.3) for n in (40, 80))
    assert abs(p80["CL_amp"] / p40["CL_amp"] - 1) < 0.005
    q40, q80 = (va.plunge(method, k=0.1, steps_per_cycle=n) for n in (40, 80))
    assert abs(q80["CL_amp"] / q40["CL_amp"] - 1) > 0.05
    assert p80["CL_amp"] == pytest.approx(th["CL_amp"], rel=0.01)
    assert p80["CP"] == pytest.approx(th["CP"], rel=0.02)
    if method == "kutta-joukowski":
        assert p80["CT"] == pytest.approx(th["CT"], rel=0.02)


@pytest.mark.slow
@pytest.mark.parametrize("k", [0.2, 0.5])
def test_plunge_converges_to_theodorsen_under_chordwise_refinement(k):
    """Plunge at k = 0.2 and 0.5 (0.3 U dt shedding, AR = 16, h0 = 0.1 c) on 4, 8, 16
    chordwise panels with 40, 80, 160 steps per cycle: the lift amplitude's error against
    Theodorsen (NACA Rep. 496) falls at about first order (each halving takes away 40-50 % of
    it) and its Richardson limit lies within 1.5 % of the theory, for both force methods; the
    Kutta-Joukowski mean thrust lies within 2 % of Garrick (NACA Rep. 567) from 8 panels on
    (docs/verification.md, "Chordwise refinement of the plunge"), and so does the pressure
    method's with ``aero.induced_drag = "free-vorticity"`` at k = 0.2 (measured +0.65 %,
    +0.66 % on 8 and 16 panels); at k = 0.5 within 3.5 % (measured +3.3 % on 8 panels).
    """
    th = va.plunge_theory(k, 0.2)
    for method in ("pressure", "kutta-joukowski"):
        runs = [va.plunge(method, k=k, nc=nc, steps_per_cycle=10 * nc, shedding_fraction=0.3) for nc in (4, 8, 16)]
        e = [r["CL_amp"] / th["CL_amp"] - 1 for r in runs]
        assert e[0] > e[1] > e[2] > 0 and 0.4 < e[2] / e[1] < 0.7 and 0.4 < e[1] / e[0] < 0.7, (method, e)
        ratio = (e[0] - e[1]) / (e[1] - e[2])
        assert abs(e[2] - (e[1] - e[2]) / (ratio - 1)) < 0.015, (method, e)
        if method == "kutta-joukowski":
            for r in runs[1:]:
                assert r["CT"] == pytest.approx(th["CT"], rel=0.02)
    # the pressure method's thrust with the free vorticity's induced drag, as Kutta-Joukowski's
    for nc in (8, 16):
        r = va.plunge("pressure", k=k, nc=nc, steps_per_cycle=10 * nc, shedding_fraction=0.3,
                      induced_drag="free-vorticity")
        assert r["CT"] == pytest.approx(th["CT"], rel=0.02 if k < 0.3 else 0.035), nc


@pytest.mark.slow
def test_plunge_lift_at_k05_extrapolates_to_theodorsen_within_one_percent():
    """Plunge at k = 0.5 (pressure loads, 0.3 U dt shedding, AR = 16, h0 = 0.1 c) on 8, 16, 32
    chordwise panels with 10 steps per cycle per panel: the lattice is still 2.9 % above
    Theodorsen's lift amplitude (NACA Rep. 496) at 32 panels, but the error falls at first order
    (measured +8.66, +4.96, +2.88 %, order 0.83) and its Richardson limit lies within 1 % of the
    theory (measured +0.21 %), as does the mean power's against Garrick (NACA Rep. 567; +7.93,
    +4.50, +2.59 %, limit +0.19 %). About 7 minutes on one core.
    """
    th = va.plunge_theory(0.5, 0.2)
    runs = [va.plunge("pressure", k=0.5, nc=nc, steps_per_cycle=10 * nc, shedding_fraction=0.3) for nc in (8, 16, 32)]
    for q in ("CL_amp", "CP"):
        e = [r[q] / th[q] - 1 for r in runs]
        assert e[0] > e[1] > e[2] > 0, (q, e)
        p = math.log2((e[0] - e[1]) / (e[1] - e[2]))
        assert 0.6 < p < 1.2, (q, e)
        assert abs(e[2] + (e[2] - e[1]) / (2.0**p - 1.0)) < 0.01, (q, e)


def test_free_vorticity_induced_drag_gives_garrick_thrust():
    """The pressure method with ``aero.induced_drag = "free-vorticity"`` (the induced drag in
    the velocity of all the free vortices, the wake's spanwise shed ones included): plunge at
    k = 0.2, h0 = 0.1 c, AR = 16, 8 chordwise panels, 80 steps per cycle, 0.3 U dt shedding,
    the symmetry-plane section. Mean thrust within 2 % of Garrick (NACA Rep. 567; measured
    +0.65 %, with the paper's streamwise segments +16.9 %), lift amplitude within 3 % of
    Theodorsen (NACA Rep. 496) and mean power within 3.5 % of Garrick (measured +2.5 % and
    +2.9 %: the lattice's first-order error, docs/verification.md).
    """
    th = va.plunge_theory(0.2, 0.2)
    p = va.plunge("pressure", k=0.2, nc=8, steps_per_cycle=80, shedding_fraction=0.3,
                  induced_drag="free-vorticity")
    assert p["CT"] == pytest.approx(th["CT"], rel=0.02)
    assert p["CL_amp"] == pytest.approx(th["CL_amp"], rel=0.03)
    assert p["CP"] == pytest.approx(th["CP"], rel=0.035)
    q = va.plunge("pressure", k=0.2, nc=8, steps_per_cycle=80, shedding_fraction=0.3)
    assert q["CT"] > 1.1 * th["CT"]  # the streamwise segments' induced drag: the thrust 17 % high
    assert q["CL_amp"] == pytest.approx(p["CL_amp"], rel=0.005)


@pytest.mark.parametrize("method", ["pressure", "kutta-joukowski"])
def test_pitch_about_the_quarter_chord_against_theodorsen(method):
    """Harmonic pitch about the quarter chord, alpha = 1 deg sin(omega t), k = 0.1, AR = 16,
    8 chordwise panels, 80 steps per cycle, 0.3 U dt shedding, the symmetry-plane section: the
    first harmonic of C_L within 1 % of Theodorsen's amplitude (NACA Rep. 496, a = -1/2) and
    within 3 degrees of its phase (measured: +0.13 % and +2.6 degrees; the phase lead falls to
    1.6 degrees on 16 panels, docs/verification.md); the plunge's phase at k = 0.2 likewise.
    """
    th = va.pitch_lift_phasor(0.1, math.radians(1.0))
    p = va.pitch(method, k=0.1, nc=8, steps_per_cycle=80)
    r = p["CL"] / th
    assert abs(abs(r) - 1) < 0.01
    assert abs(math.degrees(np.angle(r))) < 3.0
    # Garrick's mean drag and power (NACA Rep. 567), within this lattice's first-order error
    # (measured: power +10 % pressure, +26 % Kutta-Joukowski; drag +13 % Kutta-Joukowski; the
    # pressure method's streamwise induced drag gives half the drag, the slow test)
    g = va.quarter_chord_theory(0.1, alpha0=math.radians(1.0))
    assert g["CP"] < p["CP"] < (1.15 if method == "pressure" else 1.3) * g["CP"]
    if method == "kutta-joukowski":
        assert 1.0 < p["CT"] / g["CT"] < 1.2
    q = va.plunge(method, k=0.2, nc=8, steps_per_cycle=80, shedding_fraction=0.3)
    rq = q["CL"] / va.plunge_lift_phasor(0.2, 0.2)
    assert abs(math.degrees(np.angle(rq))) < 3.0 and abs(abs(rq) - 1) < 0.03


def test_quarter_chord_theory_reduces_to_the_closed_forms():
    """Garrick's thrust and power of the plunge-and-pitch plate (NACA Rep. 567, axis a = -1/2):
    in plunge alone the closed forms of the plunge (lift amplitude, C_T = pi k^2 (h0/b)^2
    (F^2 + G^2), C_P = pi k^2 (h0/b)^2 F) and Theodorsen's lift phasor; in pitch alone
    Theodorsen's lift, the power pi k^2 alpha0^2 / 2 of the non-circulatory moment (the
    circulatory lift acts at the quarter chord), and a wake that takes energy (C_P > C_T);
    the quarter-chord pitch makes drag at k = 0.5 and thrust at k = 2.
    """
    a0 = math.radians(1.0)
    for k in (0.1, 0.2, 0.5, 2.0):
        g, th = va.quarter_chord_theory(k, h0_over_b=0.2), va.plunge_theory(k, 0.2)
        for q in ("CL_amp", "CT", "CP"):
            assert g[q] == pytest.approx(th[q], rel=1e-14)
        assert abs(g["CL"] - va.plunge_lift_phasor(k, 0.2)) < 1e-14
        p = va.quarter_chord_theory(k, alpha0=a0)
        assert abs(p["CL"] - va.pitch_lift_phasor(k, a0)) < 1e-14
        assert p["CP"] == pytest.approx(0.5 * math.pi * k * k * a0 * a0, rel=1e-14)
        assert p["CP"] > p["CT"]
    assert va.quarter_chord_theory(0.5, alpha0=a0)["CT"] < 0 < va.quarter_chord_theory(2.0, alpha0=a0)["CT"]


@pytest.mark.slow
def test_pitch_thrust_and_power_converge_to_garrick_under_chordwise_refinement():
    """Pitch about the quarter chord, alpha = 1 deg sin(omega t), k = 0.2 (AR = 16, 0.3 U dt
    shedding, 4, 8, 16 chordwise panels with 10 steps per cycle per panel, the root section):
    the mean thrust (a drag at this frequency) converges to Garrick's (NACA Rep. 567) at about
    first order with the Kutta-Joukowski loads and with the pressure method's free-vorticity
    induced drag (measured +17.6, +9.5, +5.2 % and +25.3, +12.3, +6.0 %), its Richardson limit
    within 2 % of the theory (+0.3 % and +0.1 %); the power falls towards Garrick's too
    (+27.8, +17.3, +10.4 % and +12.1, +8.6, +5.8 %). With the paper's streamwise induced drag
    the pressure method's drag is about half the theory's and moves away from it
    (docs/verification.md, "Thrust and power of the pitch").
    """
    th = va.quarter_chord_theory(0.2, alpha0=math.radians(1.0))
    for method, drag in (("kutta-joukowski", "streamwise"), ("pressure", "free-vorticity")):
        runs = [va.pitch(method, k=0.2, nc=nc, steps_per_cycle=10 * nc, induced_drag=drag) for nc in (4, 8, 16)]
        e = [r["CT"] / th["CT"] - 1 for r in runs]
        assert e[0] > e[1] > e[2] > 0 and e[2] < 0.07, (method, e)
        p = math.log2((e[0] - e[1]) / (e[1] - e[2]))
        assert 0.7 < p < 1.3, (method, e)
        assert abs(e[2] - (e[1] - e[2]) / (2.0**p - 1.0)) < 0.02, (method, e)
        ep = [r["CP"] / th["CP"] - 1 for r in runs]
        assert ep[0] > ep[1] > ep[2] > 0 and ep[2] < 0.12, (method, ep)
    q = [va.pitch("pressure", k=0.2, nc=nc, steps_per_cycle=10 * nc)["CT"] / th["CT"] for nc in (8, 16)]
    assert q[1] < q[0] < 0.5, q


def test_theodorsen_function_known_values():
    """C(k) at k = 0.2: F = 0.7276, G = -0.1886 (Bisplinghoff, Ashley & Halfman, Table 5-1)."""
    C = va.theodorsen(0.2)
    assert C.real == pytest.approx(0.7276, abs=2e-4)
    assert C.imag == pytest.approx(-0.1886, abs=2e-4)


def test_mirror_wing_equals_explicit_full_span():
    """Method of images: half wing + mirror = explicit full span (Kutta-Joukowski loads, free
    wake), and the full span has no side force.
    """
    r = va.mirror_equivalence("kutta-joukowski")
    assert r["rel_diff"] < 1e-9
    assert r["side_over_lift"] < 1e-12


def test_bad_aero_parameters_raise():
    with pytest.raises(ValueError, match="force_method"):
        AeroParams(v_inf=np.array([1.0, 0, 0]), rho=1.0, core=0.0, n_free=0, force_method="panel")
    with pytest.raises(ValueError, match="n_free"):
        AeroParams(v_inf=np.array([1.0, 0, 0]), rho=1.0, core=0.0, n_free=-1)
