"""Verification cases of the vortex lattice method, each against an independent reference.

The functions here compute one case each and return plain numbers; the tests
(``tests/aero/``) assert on them and :func:`cases` turns them into records for
``flapshell verify``. References:

* Biot-Savart closed forms: straight segment and square ring (Katz & Plotkin,
  *Low-Speed Aerodynamics*, 2nd ed., section 2.9, Eq. 2.68).
* Steady flat rectangular wing: Prandtl's lifting-line theory solved by Glauert's series
  (Katz & Plotkin section 8.1; Anderson, *Fundamentals of Aerodynamics*, section 5.3), the
  high-aspect-ratio limit of lifting-surface theory.
* Impulsively started wing: the added-mass impulse rho pi c^2/4 U alpha per unit span of the
  sudden start and Wagner's indicial lift (Katz & Plotkin section 13.7; R.T. Jones'
  approximation of Wagner's function, NACA Report 681).
* Harmonic plunge and pitch about the quarter chord: Theodorsen (NACA Report 496) lift and
  Garrick (NACA Report 567) mean thrust and power in the two-dimensional limit.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.special import hankel2

from flapshell.aero.biot_savart import segment_velocities
from flapshell.aero.lattice import QUARTER_PANEL
from flapshell.aero.march import march, step_fraction
from flapshell.aero.uvlm import AeroParams
from flapshell.verification.records import Record

KP = "Katz & Plotkin, Low-Speed Aerodynamics, 2nd ed. (2001)"

# Core radius of the verification lattices (chord 1 m): 1e-5 chord. Its physical effect is
# (eps/h)^2 < 1e-7 at the nearest collocation distance; a much smaller core would let the
# round-off of r1 x r2 on a segment's own axis (Kutta-Joukowski loads evaluate the velocity at
# segment midpoints) be amplified by |r0|^2/eps^2.
CORE = 1e-5


# ------------------------------------------------------------------ closed-form kernels
def square_ring_centre_speed(side: float = 1.0, gamma: float = 1.0) -> tuple[float, float]:
    """(computed, exact) speed at the centre of a square vortex ring: 2 sqrt(2) Gamma / (pi a)."""
    a = side
    c = np.array([[0, 0, 0], [a, 0, 0], [a, a, 0], [0, a, 0]], dtype=float)
    v = segment_velocities(np.array([[a / 2, a / 2, 0.0]]), c, np.roll(c, -1, axis=0), np.full(4, gamma), 0.0)
    return float(np.linalg.norm(v[0])), 2.0 * math.sqrt(2.0) * gamma / (math.pi * a)


def segment_midplane_speed(length: float = 2.0, h: float = 0.3, gamma: float = 1.0) -> tuple[float, float]:
    """(computed, exact) speed at distance h from the midpoint of a straight segment.

    Exact: Gamma / (4 pi h) * L / sqrt(h^2 + L^2 / 4).
    """
    a = np.array([[-length / 2, 0, 0]])
    b = np.array([[length / 2, 0, 0]])
    v = segment_velocities(np.array([[0.0, h, 0.0]]), a, b, np.array([gamma]), 0.0)
    return float(np.linalg.norm(v[0])), gamma / (4 * math.pi * h) * length / math.sqrt(h * h + length * length / 4)


# ------------------------------------------------------------------ wings
def flat_wing(nc: int, ns: int, chord: float, half_span: float, alpha: float = 0.0) -> np.ndarray:
    """Panel nodes (nc+1, ns+1, 3) of a flat rectangular half wing, root at Y = 0, pitched by alpha."""
    x = np.linspace(0.0, chord, nc + 1)
    y = np.linspace(0.0, half_span, ns + 1)
    X, Y = np.meshgrid(x, y, indexing="ij")
    return np.stack([X * math.cos(alpha), Y, -X * math.sin(alpha)], axis=-1)


def lifting_line_slope(aspect_ratio: float, n_terms: int = 60, a0: float = 2.0 * math.pi) -> float:
    """Lift-curve slope (1/rad) of a rectangular wing by Prandtl's lifting line (Glauert's series).

    Monoplane equation sum_n A_n sin(n th) (mu n + sin th) = mu alpha sin th, mu = a0 c / (4 b),
    odd n only (symmetric loading), collocated at th_k = k pi / (2 N); C_L = pi AR A_1.
    """
    n = 2 * np.arange(n_terms) + 1
    th = np.arange(1, n_terms + 1) * math.pi / (2 * n_terms)
    mu = a0 / (4.0 * aspect_ratio)
    A = np.sin(np.outer(th, n)) * (mu * n[None, :] + np.sin(th)[:, None])
    coef = np.linalg.solve(A, mu * np.sin(th))  # alpha = 1
    return float(math.pi * aspect_ratio * coef[0])


def steady_lift_slope(nc: int, ns: int, aspect_ratio: float, force_method: str = "pressure",
                      wake_chords: int = 40) -> float:
    """Lift-curve slope (1/rad) of a flat rectangular wing from the UVLM run to a steady state.

    The half wing (root on the symmetry plane, mirror wing on) has span AR c / 2; the wing
    starts impulsively at alpha = 1 degree with a rigid wake (n_free = 0). Once the flow is
    steady all wake rings of a strip have one strength, so only the straight trailing
    segments act and the row spacing does not matter: the time step is one chord per step,
    and the run lasts until the starting vortex is ``wake_chords`` chords downstream.
    """
    chord, U, alpha = 1.0, 1.0, math.radians(1.0)
    half = aspect_ratio * chord / 2.0
    P = flat_wing(nc, ns, chord, half, alpha)
    V = np.zeros_like(P)
    prm = AeroParams(v_inf=np.array([U, 0.0, 0.0]), rho=1.0, core=CORE, n_free=0, force_method=force_method)
    h = march(lambda t: (P, V), wake_chords, chord / U, prm, ns)
    CL = h.force[-1, 2] / (0.5 * U * U * chord * half)
    return float(CL / alpha)


def wagner(s: np.ndarray) -> np.ndarray:
    """R.T. Jones' approximation of Wagner's indicial lift function, s = 2 U t / c."""
    return 1.0 - 0.165 * np.exp(-0.0455 * s) - 0.335 * np.exp(-0.3 * s)


def impulsive_start(nc: int = 16, ns: int = 10, half_span: float = 10.0, ds: float = 0.125,
                    s_end: float = 8.0, s_ref: float = 20.0) -> dict[str, float]:
    """Impulsively started flat wing (AR = 20, alpha = 5 deg): added-mass impulse and Wagner lift.

    Returns the first-step lift impulse per unit span at the symmetry plane divided by the
    2-D added-mass impulse rho pi c^2/4 U alpha, and the circulatory lift rho U Gamma_TE at the
    symmetry plane at s = s_end relative to its value at s = s_ref, with Wagner's ratio
    Phi(s_end)/Phi(s_ref) for comparison.
    """
    chord, U, alpha = 1.0, 1.0, math.radians(5.0)
    P = flat_wing(nc, ns, chord, half_span, alpha)
    V = np.zeros_like(P)
    dt = ds * chord / (2 * U)  # ds in units of s = 2 U t / c
    n_steps = int(round(s_ref / ds))
    prm = AeroParams(v_inf=np.array([U, 0.0, 0.0]), rho=1.0, core=CORE, n_free=0)
    h = march(lambda t: (P, V), n_steps, dt, prm, ns)
    db = half_span / ns
    # Root node column: half of the first strip's load (the other half is the mirror wing's).
    lift_root = 2.0 * h.nodal_forces[:, :, 0, 2].sum(axis=1) / db
    impulse = lift_root[0] * dt / (math.pi * chord**2 / 4 * U * alpha)
    s = 2 * U * h.t / chord
    circ = h.gamma[:, -1, 0]
    k = int(np.argmin(np.abs(s - s_end)))
    return {
        "impulse_ratio": float(impulse),
        "circulatory_ratio": float(circ[k] / circ[-1]),
        "wagner_ratio": float(wagner(s[k]) / wagner(s[-1])),
        "monotone": bool(np.all(np.diff(circ) > 0.0)),
    }


def theodorsen(k: float) -> complex:
    """Theodorsen's function C(k) = H1(k) / (H1(k) + i H0(k)), Hankel functions of the 2nd kind."""
    h0, h1 = hankel2(0, k), hankel2(1, k)
    return complex(h1 / (h1 + 1j * h0))


def plunge_theory(k: float, h0_over_b: float) -> dict[str, float]:
    """2-D harmonic plunge: lift amplitude (Theodorsen), mean thrust and power (Garrick).

    With h = h0 sin(omega t), k = omega b / U, C = F + iG:
    |C_L| = pi k (h0/b) sqrt((k + 2G)^2 + 4F^2), C_T = pi k^2 (h0/b)^2 (F^2 + G^2),
    C_P = pi k^2 (h0/b)^2 F (coefficients on the chord c = 2b).
    """
    C = theodorsen(k)
    F, G = C.real, C.imag
    return {
        "CL_amp": math.pi * k * h0_over_b * math.hypot(k + 2 * G, 2 * F),
        "CT": math.pi * k**2 * h0_over_b**2 * (F**2 + G**2),
        "CP": math.pi * k**2 * h0_over_b**2 * F,
    }


def first_harmonic(t: np.ndarray, x: np.ndarray, omega: float) -> complex:
    """The complex amplitude X of x(t) ~ Re(X e^(i omega t)) over whole periods of ``t`` (a
    discrete Fourier coefficient of equally spaced samples).
    """
    return complex(2.0 * np.mean(np.asarray(x) * np.exp(-1j * omega * np.asarray(t))))


def plunge_lift_phasor(k: float, h0_over_b: float) -> complex:
    """Theodorsen's 2-D lift of the plunge h = h0 sin(omega t) (h and the lift positive up) as
    the complex amplitude of C_L on the chord: (pi k^2 - 2 pi i k C(k)) (-i h0 / b).
    """
    return (math.pi * k * k - 2j * math.pi * k * theodorsen(k)) * (-1j * h0_over_b)


def pitch_lift_phasor(k: float, alpha0: float) -> complex:
    """Theodorsen's 2-D lift of the pitch alpha = alpha0 sin(omega t) about the quarter chord
    (a = -1/2, nose up positive) as the complex amplitude of C_L on the chord:
    (pi (i k - k^2 / 2) + 2 pi C(k) (1 + i k)) (-i alpha0)
    (NACA Report 496: L = pi rho b^2 (U alpha' - b a alpha'') + 2 pi rho U b C(k) (U alpha + b (1/2 - a) alpha')).
    """
    return (math.pi * (1j * k - 0.5 * k * k) + 2.0 * math.pi * theodorsen(k) * (1.0 + 1j * k)) * (-1j * alpha0)


def quarter_chord_theory(k: float, h0_over_b: float = 0.0, alpha0: float = 0.0) -> dict[str, complex | float]:
    """2-D flat plate in plunge h = h0 sin(omega t) (up positive) and pitch
    alpha = alpha0 sin(omega t) about the quarter chord (nose up positive): Theodorsen's lift
    (NACA Report 496) and Garrick's mean thrust and power (NACA Report 567), coefficients on the
    chord c = 2b, k = omega b / U.

    Theodorsen's axis is a = -1/2 here. Garrick's propulsive force is the leading-edge suction
    pi rho b S^2, with S = (sqrt 2 / 2) (2 C(k) Q - b alpha'), less the normal force's component
    against the flight direction, L alpha; Q = U alpha - h' + b (1/2 - a) alpha' is the
    quasi-steady normal velocity at the three-quarter chord. The power is -L h' - M alpha',
    with the moment about the quarter chord M = -pi rho b^3 (U alpha' + 3/8 b alpha'' - h''/2)
    (the circulatory lift acts at the quarter chord and has no moment there). The mean of a
    product of two harmonics X, Y (complex amplitudes) is Re(X conj(Y)) / 2.

    Returns ``CL`` (the complex amplitude of C_L), ``CL_amp``, ``CT`` and ``CP``; in plunge
    alone they are :func:`plunge_theory`'s, in pitch alone ``CL`` is :func:`pitch_lift_phasor`
    and ``CP`` = pi k^2 alpha0^2 / 2.
    """
    C = theodorsen(k)
    # b = U = rho = 1; X = Re(x e^(i omega t)), omega = k
    h, al = -1j * h0_over_b, -1j * alpha0
    h_dot, al_dot = 1j * k * h, 1j * k * al
    h_ddot, al_ddot = 1j * k * h_dot, 1j * k * al_dot
    Q = al - h_dot + al_dot
    lift = math.pi * (-h_ddot + al_dot + 0.5 * al_ddot) + 2.0 * math.pi * C * Q    # L / (rho U^2 b)
    moment = -math.pi * (al_dot + 0.375 * al_ddot - 0.5 * h_ddot)                 # M / (rho U^2 b^2)
    s = (math.sqrt(2.0) / 2.0) * (2.0 * C * Q - al_dot)
    thrust = 0.5 * math.pi * abs(s) ** 2 - 0.5 * (lift * np.conj(al)).real
    power = -0.5 * (lift * np.conj(h_dot)).real - 0.5 * (moment * np.conj(al_dot)).real
    return {"CL": complex(lift), "CL_amp": abs(lift), "CT": float(thrust), "CP": float(power)}


def pitch(force_method: str = "pressure", k: float = 0.2, alpha0_deg: float = 1.0, nc: int = 8, ns: int = 16,
          half_span: float = 8.0, steps_per_cycle: int = 80, n_cycles: int = 4,
          shedding_fraction: float | None = 0.3, induced_drag: str = "streamwise") -> dict[str, complex | float]:
    """Small-amplitude harmonic pitch about the quarter chord of an AR = 16 flat wing; the loads
    of the section at the symmetry plane, as for :func:`plunge`.

    Returns ``CL`` (the complex amplitude of C_L on the chord, :func:`first_harmonic` of the
    last cycle, referred to alpha = alpha0 sin(omega t)), its amplitude ``CL_amp``, and the
    last cycle's mean thrust ``CT`` and power ``CP`` (the rate of work of the section's nodal
    forces on the fluid) on the chord.
    """
    chord, U = 1.0, 1.0
    a0 = math.radians(alpha0_deg)
    omega = 2 * k * U / chord
    T = 2 * math.pi / omega
    P0 = flat_wing(nc, ns, chord, half_span)
    xp = 0.25 * chord
    dx = P0[..., 0] - xp

    def motion(t: float):
        al, al_dot = a0 * math.sin(omega * t), a0 * omega * math.cos(omega * t)
        P = P0.copy()
        P[..., 0] = xp + dx * math.cos(al)
        P[..., 2] = -dx * math.sin(al)
        V = np.zeros_like(P)
        V[..., 0] = -dx * math.sin(al) * al_dot
        V[..., 2] = -dx * math.cos(al) * al_dot
        return P, V

    t, f_root, f_nodes = _root_section_loads(motion, force_method, nc, ns, half_span, T / steps_per_cycle,
                                             steps_per_cycle * n_cycles, shedding_fraction, induced_drag,
                                             nodes=True)
    V_root = np.stack([motion(ti)[1][:, 0, :] for ti in t])
    cp = -np.einsum("tik,tik->t", f_nodes, V_root) / U
    last = slice(-steps_per_cycle, None)
    X = first_harmonic(t[last], f_root[last, 2], omega)
    return {"CL": X, "CL_amp": abs(X), "CT": float(-f_root[last, 0].mean()), "CP": float(cp[last].mean())}


def _root_section_loads(motion, force_method: str, nc: int, ns: int, half_span: float, dt: float, n: int,
                        shedding_fraction: float | None, induced_drag: str = "streamwise",
                        nodes: bool = False):
    """The times (n,) and the force coefficients (n, 3) per unit span, on the chord, of the
    symmetry-plane section of the unit-chord flat wing moved by ``motion`` in a unit free stream
    (no free wake rows; ``shedding_fraction`` None sheds a quarter panel behind the trailing
    edge, a number that fraction of U dt; ``induced_drag`` as ``aero.induced_drag``). With
    ``nodes``, also the section's nodal forces (n, nc+1, 3) in the same units (summed over the
    nodes, the second array).
    """
    chord, U = 1.0, 1.0
    te = QUARTER_PANEL if shedding_fraction is None else step_fraction(shedding_fraction, U, dt, chord / nc)
    prm = AeroParams(v_inf=np.array([U, 0.0, 0.0]), rho=1.0, core=CORE, n_free=0, force_method=force_method,
                     te_fraction=te, induced_drag=induced_drag)
    h = march(motion, n, dt, prm, ns)
    db = half_span / ns
    q = 0.5 * U * U
    f_section = h.nodal_forces[:, :, 0, :]
    f_root = 2.0 * f_section.sum(axis=1) / (q * chord * db)
    return (h.t, f_root, 2.0 * f_section / (q * chord * db)) if nodes else (h.t, f_root)


def plunge(force_method: str = "pressure", k: float = 0.2, h0_over_c: float = 0.1, nc: int = 4,
           ns: int = 16, half_span: float = 8.0, steps_per_cycle: int = 40, n_cycles: int = 4,
           shedding_fraction: float | None = None, induced_drag: str = "streamwise") -> dict[str, float]:
    """Small-amplitude harmonic plunge of an AR = 16 flat wing; section loads at the symmetry plane.

    Returns the last-cycle mean thrust and power coefficients, the lift amplitude of the root
    section (the most two-dimensional one), per unit span, on the chord, and the complex
    amplitude ``CL`` of its first harmonic (:func:`first_harmonic`, against h0 sin(omega t)).
    ``shedding_fraction`` None sheds a quarter panel behind the trailing edge, a number that
    fraction of U dt (``aero.shedding``); ``induced_drag`` as ``aero.induced_drag`` (the
    pressure method's).
    """
    chord, U = 1.0, 1.0
    h0 = h0_over_c * chord
    omega = 2 * k * U / chord
    T = 2 * math.pi / omega
    P0 = flat_wing(nc, ns, chord, half_span)

    def motion(t: float):
        P = P0.copy()
        P[..., 2] += h0 * math.sin(omega * t)
        V = np.zeros_like(P)
        V[..., 2] = h0 * omega * math.cos(omega * t)
        return P, V

    t, f_root = _root_section_loads(motion, force_method, nc, ns, half_span, T / steps_per_cycle,
                                    steps_per_cycle * n_cycles, shedding_fraction, induced_drag)
    vz = h0 * omega * np.cos(omega * t)
    cp = -f_root[:, 2] * vz / U
    last = slice(-steps_per_cycle, None)
    cl = f_root[last, 2]
    return {"CT": float(-f_root[last, 0].mean()), "CP": float(cp[last].mean()),
            "CL_amp": float(0.5 * (cl.max() - cl.min())), "CL": first_harmonic(t[last], cl, omega)}


def mirror_equivalence(force_method: str = "kutta-joukowski", n_free: int = 3) -> dict[str, float]:
    """A plunging wing with its root on the symmetry plane: half wing + mirror vs the full span.

    Returns the largest relative difference of the force histories and the side force of
    the full span relative to its lift.
    """
    nc, ns, chord, half = 3, 4, 1.0, 2.0
    P_half = flat_wing(nc, ns, chord, half, math.radians(3.0))
    x = np.linspace(0.0, chord, nc + 1)
    y = np.linspace(-half, half, 2 * ns + 1)
    X, Y = np.meshgrid(x, y, indexing="ij")
    a = math.radians(3.0)
    P_full = np.stack([X * math.cos(a), Y, -X * math.sin(a)], axis=-1)
    omega, h0 = 0.6, 0.1

    def motion(P0):
        def m(t):
            P = P0.copy()
            P[..., 2] += h0 * math.sin(omega * t)
            V = np.zeros_like(P)
            V[..., 2] = h0 * omega * math.cos(omega * t)
            return P, V
        return m

    base = AeroParams(v_inf=np.array([1.0, 0.0, 0.0]), rho=1.0, core=CORE, n_free=n_free, force_method=force_method)
    h_half = march(motion(P_half), 30, 0.25, base, ns)
    h_full = march(motion(P_full), 30, 0.25, replace(base, mirror=False), 2 * ns)
    pair = 2.0 * h_half.force[:, [0, 2]]
    full = h_full.force[:, [0, 2]]
    rel = float(np.max(np.abs(pair - full)) / np.max(np.abs(full)))
    side = float(np.max(np.abs(h_full.force[:, 1])) / np.max(np.abs(full[:, 1])))
    return {"rel_diff": rel, "side_over_lift": side}


# ------------------------------------------------------------------ records
def cases(quick: bool = True) -> list[Record]:
    """Verification records of the vortex lattice method (quick: coarse lattices)."""
    recs: list[Record] = []
    c, e = square_ring_centre_speed()
    recs.append(Record("biot-savart square ring centre", "|v| (m/s)", e, c, 1e-12, KP + ", Eq. 2.68"))
    c, e = segment_midplane_speed()
    recs.append(Record("biot-savart finite segment", "|v| (m/s)", e, c, 1e-12, KP + ", section 2.9"))

    AR = 20.0
    nc, ns = (4, 20) if quick else (8, 40)
    recs.append(Record(f"steady wing AR={AR:g} lift slope", "CL_alpha (1/rad)", lifting_line_slope(AR),
                       steady_lift_slope(nc, ns, AR), 0.02,
                       "Prandtl lifting line (Glauert series), " + KP + " section 8.1"))

    imp = impulsive_start(nc=8 if quick else 16)
    recs.append(Record("impulsive start added-mass impulse", "L dt / (rho pi c^2 U a / 4)", 1.0,
                       imp["impulse_ratio"], 0.20 if quick else 0.12, KP + " section 13.7"))
    recs.append(Record("impulsive start circulatory lift s=8", "L(8)/L(20)", imp["wagner_ratio"],
                       imp["circulatory_ratio"], 0.03, "Wagner function (R.T. Jones, NACA Rep. 681)"))

    th = plunge_theory(0.2, 0.2)
    for fm, tol_t in (("pressure", 0.12), ("kutta-joukowski", 0.12)):
        p = plunge(fm, steps_per_cycle=40)
        src = "Theodorsen NACA Rep. 496 / Garrick NACA Rep. 567"
        recs.append(Record(f"plunge k=0.2 {fm} lift amplitude", "CL_amp", th["CL_amp"], p["CL_amp"], 0.03, src))
        recs.append(Record(f"plunge k=0.2 {fm} mean thrust", "CT", th["CT"], p["CT"], tol_t, src))
        recs.append(Record(f"plunge k=0.2 {fm} mean power", "CP", th["CP"], p["CP"], 0.03, src))

    if not quick:
        thp = quarter_chord_theory(0.2, alpha0=math.radians(1.0))
        src = "Theodorsen NACA Rep. 496 / Garrick NACA Rep. 567 (pitch about the quarter chord)"
        for fm, drag in (("kutta-joukowski", "streamwise"), ("pressure", "free-vorticity")):
            p = pitch(fm, k=0.2, nc=16, steps_per_cycle=160, induced_drag=drag)
            name = f"pitch k=0.2 {fm}" + (", free-vorticity drag" if fm == "pressure" else "")
            recs.append(Record(f"{name} lift amplitude", "CL_amp", thp["CL_amp"], p["CL_amp"], 0.02, src))
            recs.append(Record(f"{name} mean thrust", "CT", thp["CT"], p["CT"], 0.07, src))
            recs.append(Record(f"{name} mean power", "CP", thp["CP"], p["CP"], 0.12, src))

    mir = mirror_equivalence()
    recs.append(Record("mirror wing = explicit full span", "max rel. force diff", 0.0, mir["rel_diff"], 1e-9,
                       "symmetry about the X-Z plane (method of images)"))
    return recs
