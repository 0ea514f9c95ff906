"""Verification cases of the corotational shell: each returns cited Records.

``cases(quick=True)`` runs coarse meshes and few steps (well under a minute on 2 cores);
``quick=False`` the converged meshes. Each function below is also called by the tests in
``tests/structure``; nothing is tuned to match a reference: the numbers are what the model gives.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg as sla

from flapshell.config import WingConfig
from flapshell.mesh import clamped_nodes, wing_mesh
from flapshell.runtime import setup
from flapshell.structure import outputs
from flapshell.structure import rotating as rot
from flapshell.structure.corotational import rotation_matrix
from flapshell.structure.dynamics import initial_state, simulate
from flapshell.structure.model import ShellMaterial, ShellModel, node_dofs
from flapshell.structure.plates import nodes_where, rectangle_mesh
from flapshell.structure.rotating import constant_spin
from flapshell.structure.statics import linear_static, solve_static
from flapshell.verification.records import Record

# Sze, Liu & Lo (2004), section 3.1, cantilever strip under end shear: (P/P_max, -U, W).
SZE_END_SHEAR = np.array([
    [0.05, 0.026, 0.663], [0.10, 0.103, 1.309], [0.15, 0.224, 1.922], [0.20, 0.381, 2.493],
    [0.25, 0.563, 3.015], [0.30, 0.763, 3.488], [0.35, 0.971, 3.912], [0.40, 1.184, 4.292],
    [0.45, 1.396, 4.631], [0.50, 1.604, 4.933], [0.55, 1.807, 5.202], [0.60, 2.002, 5.444],
    [0.65, 2.190, 5.660], [0.70, 2.370, 5.855], [0.75, 2.541, 6.031], [0.80, 2.705, 6.190],
    [0.85, 2.861, 6.335], [0.90, 3.010, 6.467], [0.95, 3.151, 6.588], [1.00, 3.286, 6.698]])
SZE_SOURCE = ("Sze, Liu & Lo (2004), Finite Elem. Anal. Des. 40, 1551-1569, sec. 3.1 "
              "(ABAQUS S4R 16x1 reference)")
BEAM_EIGENVALUES = (3.5160, 22.0345, 61.697)  # clamped-free Euler-Bernoulli: (beta_n L)^2


def strip_model(lx, ly, nx, ny, thickness, e, nu, rho, clamp_axis=0, damping=0.0) -> ShellModel:
    """A rectangular strip [0, lx] x [0, ly] of nx x ny quads (two triangles each), clamped
    along the edge where coordinate ``clamp_axis`` is 0; SI units.
    """
    nodes, tri = rectangle_mesh(lx, ly, nx, ny)
    root = nodes_where(nodes, clamp_axis, 0.0)
    model = ShellModel(nodes, tri, thickness, ShellMaterial(e, nu, rho), node_dofs(root), damping_alpha=damping)
    return model


# ------------------------------------------------------------------------------------------
def patch_test_errors() -> dict:
    """Max nodal errors of membrane and bending patch tests on a distorted 5-node patch.

    The boundary nodes of a unit square split into 8 triangles around an interior node at
    (0.55, 0.38) get the exact DOFs of (membrane) u = 1e-3 (x + 2 y), v = 1e-3 (3 x - y) with
    theta_z = (v_x - u_y)/2, or (bending) w = 1e-3 (x^2 + 3 x y - 2 y^2)/2 with theta_x = w_y,
    theta_y = -w_x; the interior DOFs are solved from K. Passing (MacNeal & Harder 1985;
    Batoz et al. 1980) means the interior node reproduces the field exactly (round-off).
    """
    setup()

    nodes, tri = rectangle_mesh(1.0, 1.0, 2, 2, diagonal="cross")
    nodes[4, :2] = (0.55, 0.38)
    model = ShellModel(nodes, tri, 0.01, ShellMaterial(1e7, 0.3, 1.0))
    k = model.tangent_stiffness(np.zeros((model.n_nodes, 6))).toarray()
    x, y = nodes[:, 0], nodes[:, 1]
    out = {}
    mem = np.zeros((9, 6))
    mem[:, 0], mem[:, 1] = 1e-3 * (x + 2 * y), 1e-3 * (3 * x - y)
    mem[:, 5] = 0.5 * 1e-3 * (3 - 2)
    ben = np.zeros((9, 6))
    ben[:, 2] = 0.5e-3 * (x**2 + 3 * x * y - 2 * y**2)
    ben[:, 3] = 0.5e-3 * (3 * x - 4 * y)  # w_y
    ben[:, 4] = -0.5e-3 * (2 * x + 3 * y)  # -w_x
    inner = np.arange(24, 30)
    outer = np.setdiff1d(np.arange(54), inner)
    for name, field in (("membrane", mem), ("bending", ben)):
        d = field.ravel()
        di = np.linalg.solve(k[np.ix_(inner, inner)], -k[np.ix_(inner, outer)] @ d[outer])
        out[name] = float(np.max(np.abs(di - d[inner])) / np.max(np.abs(d)))
    return out


def rigid_rotation_force() -> float:
    """Internal force after a finite rigid motion of the whole wing mesh, relative to E t l.

    Rotation vector (0.9, -1.3, 0.7) rad (|psi| = 1.73 rad) about an arbitrary point plus a
    translation; exact objectivity of the EICR kinematics (Felippa & Haugen 2005) gives zero.
    """
    setup()

    mesh = wing_mesh(WingConfig(n_span=8, n_chord=4))
    model = ShellModel(mesh.nodes, mesh.triangles, 0.5e-3, ShellMaterial(40e9, 0.3, 1400.0))
    psi = np.array([0.9, -1.3, 0.7])
    q = np.asarray(rotation_matrix(psi))
    c = np.array([0.02, -0.03, 0.01])
    d = np.zeros((model.n_nodes, 6))
    d[:, :3] = (mesh.nodes - c) @ q.T + c + np.array([0.1, 0.2, -0.05]) - mesh.nodes
    d[:, 3:] = psi
    f = model.internal_force(d)
    return float(np.max(np.abs(f)) / (40e9 * 0.5e-3 * 0.1))


def ad_tangent_fd_error(seed: int = 0) -> float:
    """Relative Frobenius difference between the assembled AD tangent and central differences.

    Random deformed state (translations ~ 1 mm, rotation vectors ~ 0.3 rad) of a coarse wing
    mesh, step h = 1e-6 (translations scaled by 1e-3). Independent check of ``jax.jacfwd``.
    """
    setup()

    mesh = wing_mesh(WingConfig(n_span=4, n_chord=2))
    model = ShellModel(mesh.nodes, mesh.triangles, 0.5e-3, ShellMaterial(40e9, 0.3, 1400.0),
                       node_dofs(clamped_nodes(mesh, 1)))
    rng = np.random.default_rng(seed)
    d = np.zeros((model.n_nodes, 6))
    d[:, :3] = 1e-3 * rng.normal(size=(model.n_nodes, 3))
    d[:, 3:] = 0.3 * rng.normal(size=(model.n_nodes, 3))
    d = model.to_full(model.to_free(d))
    kt = model.tangent_stiffness(d).toarray()
    kfd = np.zeros_like(kt)
    for j, dof in enumerate(model.free):
        h = 1e-6 * (1e-3 if dof % 6 < 3 else 1.0)
        dp, dm = d.copy().ravel(), d.copy().ravel()
        dp[dof] += h
        dm[dof] -= h
        fp = model.to_free(model.internal_force(dp.reshape(-1, 6)))
        fm = model.to_free(model.internal_force(dm.reshape(-1, 6)))
        kfd[:, j] = (fp - fm) / (2 * h)
    return float(np.linalg.norm(kt - kfd) / np.linalg.norm(kt))


# ------------------------------------------------------------------------------------------
def linear_cantilever(n_length: int, n_width: int) -> dict:
    """Linear cantilever plate, nu = 0: tip deflection under an end line load and frequencies.

    L = 1 m, b = 0.1 m, h = 0.005 m, E = 1e9 Pa, rho = 1000 kg/m^3. With nu = 0 the plate
    bending modes are exactly the beam's (free edges carry no anticlastic moment), so
    w_tip = P L^3 / (3 D b) and lambda_n = omega_n L^2 sqrt(rho h / D) = (beta_n L)^2.
    Bending modes are picked among the lowest eigenpairs as those dominated by w and
    untwisted across the width.
    """
    setup()

    length, b, h, e, rho = 1.0, 0.1, 0.005, 1e9, 1000.0
    model = strip_model(length, b, n_length, n_width, h, e, 0.0, rho)
    tip = nodes_where(model.nodes, 0, length)
    f = np.zeros((model.n_nodes, 6))
    ys = model.nodes[tip, 1]
    w_edge = np.full(tip.size, b / n_width)
    w_edge[(ys == ys.min()) | (ys == ys.max())] *= 0.5  # consistent line-load lumping
    p = 1.0
    f[tip, 2] = p * w_edge / b
    d = linear_static(model, f)
    dflex = e * h**3 / 12.0
    w_ref = p * length**3 / (3.0 * dflex * b)
    k = model.tangent_stiffness(np.zeros((model.n_nodes, 6))).toarray()
    m = model.mass_matrix().toarray()
    vals, vecs = sla.eigh(k, m, subset_by_index=[0, min(30, model.n_free - 1)])
    lam = []
    wdofs = np.array([i for i, g in enumerate(model.free) if g % 6 == 2])
    tip_lo = [model.full_to_free[6 * n + 2] for n in tip[[np.argmin(ys)]]]
    tip_hi = [model.full_to_free[6 * n + 2] for n in tip[[np.argmax(ys)]]]
    for val, vec in zip(vals, vecs.T, strict=True):
        mv = m @ vec
        frac_w = float(vec[wdofs] @ mv[wdofs] / (vec @ mv))
        twist = abs(vec[tip_lo[0]] - vec[tip_hi[0]]) / max(abs(vec[tip_lo[0]]) + abs(vec[tip_hi[0]]), 1e-300)
        if frac_w > 0.5 and twist < 0.5:
            lam.append(math.sqrt(max(val, 0.0)) * length**2 * math.sqrt(rho * h / dflex))
        if len(lam) == 3:
            break
    return {"w_tip": float(d[tip, 2].mean()), "w_ref": w_ref, "lambda": lam}


def sze_end_shear(n_length: int = 16, n_width: int = 1) -> np.ndarray:
    """Sze (2004) 3.1 cantilever strip under end shear: (n, 3) rows (P/P_max, -U_tip, W_tip).

    L = 10, b = 1, h = 0.1, E = 1.2e6, nu = 0, P_max = 4 (total, dead load, shared equally by
    the tip nodes); 20 equal load steps (the reference table's load levels).
    """
    setup()

    model = strip_model(10.0, 1.0, n_length, n_width, 0.1, 1.2e6, 0.0, 1.0)
    tip = nodes_where(model.nodes, 0, 10.0)
    f = np.zeros((model.n_nodes, 6))
    ys = model.nodes[tip, 1]
    wts = np.ones(tip.size)
    wts[(ys == ys.min()) | (ys == ys.max())] = 0.5
    f[tip, 2] = 4.0 * wts / wts.sum()
    res = solve_static(model, f, n_steps=20)
    return np.column_stack([res.load_factors[1:], -res.displacements[1:, tip, 0].mean(axis=1),
                            res.displacements[1:, tip, 2].mean(axis=1)])


def sze_end_moment(n_length: int = 16, n_width: int = 1, n_steps: int = 40) -> np.ndarray:
    """Sze (2004) 3.2 cantilever under end moment: (n, 5) (M/M_max, -U, -U_exact, W, W_exact).

    L = 12, b = 1, h = 0.1, E = 1.2e6, nu = 0, M_max = 2 pi E I / L (rolls into a full circle);
    exact: -U = L - (EI/M) sin(M L/EI), W = (EI/M)(1 - cos(M L/EI)). The moment (about -y,
    so the tip rises) is conjugate to psi_y, rotations staying about a fixed axis.
    """
    setup()

    length, b, h, e = 12.0, 1.0, 0.1, 1.2e6
    ei = e * b * h**3 / 12.0
    m_max = 2.0 * math.pi * ei / length
    model = strip_model(length, b, n_length, n_width, h, e, 0.0, 1.0)
    tip = nodes_where(model.nodes, 0, length)
    ys = model.nodes[tip, 1]
    wts = np.ones(tip.size)
    wts[(ys == ys.min()) | (ys == ys.max())] = 0.5
    f = np.zeros((model.n_nodes, 6))
    f[tip, 4] = -m_max * wts / wts.sum()
    res = solve_static(model, f, n_steps=n_steps)
    rows = []
    for lam, d in zip(res.load_factors[1:], res.displacements[1:], strict=True):
        mm = lam * m_max
        rows.append([lam, -d[tip, 0].mean(), length - ei / mm * math.sin(mm * length / ei),
                     d[tip, 2].mean(), ei / mm * (1.0 - math.cos(mm * length / ei))])
    return np.array(rows)


# ------------------------------------------------------------------------------------------
def _mode1_plate(n_length=8, damping=0.0):
    """Coarse cantilever strip (L = 1, b = 0.1, h = 0.005, E = 1e9, rho = 1000) and its mode 1."""
    model = strip_model(1.0, 0.1, n_length, 1, 0.005, 1e9, 0.0, 1000.0, damping=damping)
    k = model.tangent_stiffness(np.zeros((model.n_nodes, 6))).toarray()
    m = model.mass_matrix().toarray()
    vals, vecs = sla.eigh(k, m, subset_by_index=[0, 0])
    phi = model.to_full(vecs[:, 0])
    tipw = np.max(np.abs(phi[:, 2]))
    return model, phi / tipw, math.sqrt(vals[0])


def free_decay(alpha_over_omega: float = 0.05, periods: float = 6.0, steps_per_period: int = 40) -> dict:
    """Free decay of mode 1 of a cantilever strip under C = alpha M (started from rest position with
    the mode-1 velocity of a 1e-2 L tip amplitude, so no other mode is excited).

    Each mode of M u'' + alpha M u' + K u = 0 decays as exp(-alpha t / 2) (e.g. Clough &
    Penzien, Dynamics of Structures, ch. 12 Rayleigh damping). Measured: the slope of
    log|peak| of the tip deflection against time, rho_inf = 1 (no numerical dissipation).
    """
    setup()

    model0, phi, omega = _mode1_plate()
    alpha = alpha_over_omega * omega
    model = type(model0)(model0.nodes, model0.triangles, model0.thickness, model0.material,
                         model0.clamped_dofs, damping_alpha=alpha, _data=model0.data)
    period = 2 * math.pi / omega
    dt = period / steps_per_period
    n = int(round(periods * steps_per_period))
    st = initial_state(model, v0=1e-2 * omega * phi)
    res = simulate(model, n, dt, spectral_radius=1.0, initial=st, predictor="constant")
    tip = int(np.argmax(np.abs(phi[:, 2])))
    w = res.u[:, tip, 2]
    pk_t, pk_v = [], []
    for i in range(1, n):
        if abs(w[i]) >= abs(w[i - 1]) and abs(w[i]) > abs(w[i + 1]):
            a, b_, c = abs(w[i - 1]), abs(w[i]), abs(w[i + 1])
            off = 0.5 * (a - c) / (a - 2 * b_ + c)
            pk_t.append(res.t[i] + off * dt)
            pk_v.append(b_ - 0.25 * (a - c) * off)
    slope = np.polyfit(pk_t, np.log(pk_v), 1)[0]
    return {"rate": float(-slope), "rate_ref": alpha / 2.0, "n_peaks": len(pk_t)}


def energy_drift(periods: float = 10.0, steps_per_period: int = 40, amplitude: float = 1e-3) -> dict:
    """Max |E(t) - E0| / E0 of an undamped strip vibrating in mode 1 (initial mode-1 velocity
    for a tip amplitude of ``amplitude`` L; 1e-3: the linear regime).

    rho_inf = 1 (alpha_m = alpha_f = 1/2, beta = 1/4, gamma = 1/2), C = 0; E = strain + kinetic.
    Energy conservation of this generalized-midpoint scheme is exact for linear systems
    (Chung & Hulbert 1993); at larger amplitude the drift measures its nonlinear error
    (measured: 2.6 % over 4 periods at 5 % L, see docs/structure.md).
    """
    setup()

    model, phi, omega = _mode1_plate()
    period = 2 * math.pi / omega
    dt = period / steps_per_period
    n = int(round(periods * steps_per_period))
    st = initial_state(model, v0=amplitude * omega * phi)
    res = simulate(model, n, dt, spectral_radius=1.0, initial=st, predictor="constant")
    mf = model.mass_matrix_full()
    e = np.array([model.strain_energy(u) + outputs.kinetic_energies(model, u, v, mass_full=mf)["total"]
                  for u, v in zip(res.u, res.v, strict=True)])
    return {"drift": float(np.max(np.abs(e - e[0])) / e[0]), "e0": float(e[0])}


def time_convergence_order(steps_per_period=(10, 20, 40), ref_steps: int = 320) -> dict:
    """Observed order of the generalized-alpha integrator (rho_inf = 0.8) in the tip deflection.

    Nonlinear mode-1 vibration (tip amplitude 5 % L) of the strip after one period, errors
    against a run with ``ref_steps`` steps per period; the order is the slope of
    log(error) vs log(dt) (Chung & Hulbert 1993 prove second order).
    """
    setup()

    model, phi, omega = _mode1_plate()
    period = 2 * math.pi / omega
    tip = int(np.argmax(np.abs(phi[:, 2])))

    def run(n):
        st = initial_state(model, v0=0.05 * omega * phi)
        r = simulate(model, n, period / n, spectral_radius=0.8, initial=st)
        return r.u[-1, tip, 2]

    ref = run(ref_steps)
    errs = [abs(run(n) - ref) for n in steps_per_period]
    order = np.polyfit(np.log(1.0 / np.array(steps_per_period)), np.log(errs), 1)[0]
    return {"order": float(order), "errors": errs}


# ------------------------------------------------------------------------------------------
def spinning_bar(n_span: int = 16) -> dict:
    """Static radial stretch of a strip spinning about an axis normal to its span.

    Strip 0.05 x 1 m (span along y), h = 0.01, E = 1e9, nu = 0, rho = 1000, root at distance
    r0 = 0.5 m from the x axis, Omega = 30 rad/s about x. The bar equation in the rotating frame
    E u'' + rho Omega^2 (r0 + y + u) = 0, u(0) = 0, u'(L) = 0 has the solution
    u = r0 cos(k y) + C sin(k y) - (r0 + y), C = (1 + r0 k sin(kL)) / (k cos(kL)),
    k^2 = rho Omega^2 / E (e.g. Meirovitch, Analytical Methods in Vibrations, sec. 5.4).
    """
    setup()

    length, r0, omega, e, rho = 1.0, 0.5, 30.0, 1e9, 1000.0
    model = strip_model(0.05, length, 1, n_span, 0.01, e, 0.0, rho, clamp_axis=1)
    res = solve_static(model, None, n_steps=1, frame=constant_spin((omega, 0, 0), (0, r0, 0)))
    tip = nodes_where(model.nodes, 1, length)
    k = math.sqrt(rho * omega**2 / e)
    c = (1.0 + r0 * k * math.sin(k * length)) / (k * math.cos(k * length))
    u_ref = r0 * math.cos(k * length) + c * math.sin(k * length) - (r0 + length)
    return {"u_tip": float(res.displacements[-1][tip, 1].mean()), "u_ref": u_ref}


def rotating_beam_ritz(omega_bar: float, hub_ratio: float = 0.0, softening: bool = True,
                       n_terms: int = 10) -> float:
    """First bending frequency (omega L^2 sqrt(rho A / EI)) of a rotating Euler-Bernoulli cantilever.

    Rayleigh-Ritz with w = sum c_k (y/L)^(k+1), k = 1..n_terms, on
    EI w'''' - (T w')' - s rho A Omega^2 w = rho A omega^2 w, centrifugal tension
    T(y) = rho A Omega^2 [r0 (L - y) + (L^2 - y^2)/2]; s = 1 for bending in the plane of rotation
    (spin softening) and 0 out of it. Hodges & Rutkowski (AIAA J. 19, 1981) and Wright et al.
    (J. Sound Vib. 1982) tabulate the out-of-plane value 3.6816 at Omega_bar = 1, 4.1373 at 2.
    """
    x = np.polynomial.legendre.leggauss(40)
    xi, wq = 0.5 * (x[0] + 1.0), 0.5 * x[1]
    powers = np.arange(2, n_terms + 2)
    f = xi[None, :] ** powers[:, None]
    f1 = powers[:, None] * xi[None, :] ** (powers[:, None] - 1)
    f2 = powers[:, None] * (powers[:, None] - 1) * xi[None, :] ** (powers[:, None] - 2)
    tension = omega_bar**2 * (hub_ratio * (1.0 - xi) + 0.5 * (1.0 - xi**2))
    kk = (f2 * wq) @ f2.T + (f1 * wq * tension) @ f1.T - (softening * omega_bar**2) * (f * wq) @ f.T
    mm = (f * wq) @ f.T
    return float(math.sqrt(sla.eigh(kk, mm, eigvals_only=True)[0]))


def rotating_cantilever_frequency(omega_bar: float = 2.0, n_span: int = 16) -> dict:
    """First bending frequency of a cantilever strip spinning about an axis in its own plane.

    Strip 0.05 x 1 m along y, h = 0.005, E = 1e9, nu = 0, rho = 1000, root on the spin axis
    (x axis, r0 = 0). z-bending lies in the plane of rotation (y-z): centrifugal stiffening
    (geometric stiffness of the static centrifugal prestress, from the AD tangent at the
    nonlinear static state) plus spin softening M_t (x) W W. Eigenproblem
    (K_T + K_spin) phi = omega^2 M phi (Coriolis coupling with the stiff axial motion left
    out, as in the reference); reference: :func:`rotating_beam_ritz` with s = 1.
    """
    setup()

    length, b, h, e, rho = 1.0, 0.05, 0.005, 1e9, 1000.0
    dflex = e * h**3 / 12.0
    omega = omega_bar / (length**2 * math.sqrt(rho * h / dflex))
    model = strip_model(b, length, 1, n_span, h, e, 0.0, rho, clamp_axis=1)
    frame = constant_spin((omega, 0, 0))
    res = solve_static(model, None, n_steps=1, frame=frame)
    d = res.displacements[-1]
    kt = model.tangent_stiffness(d)
    mt = model.data.mt1 * jnp.asarray(model.thickness)[:, None, None]
    ka, _ = jax.vmap(rot.element_frame_matrices, in_axes=(0, None, None))(mt, jnp.array([omega, 0.0, 0.0]),
                                                                           jnp.zeros(3))
    k = (kt + model.pattern.assemble(ka)).toarray()
    m = model.mass_matrix().toarray()
    vals, vecs = sla.eigh(k, m, subset_by_index=[0, 10])
    wdofs = np.array([i for i, g in enumerate(model.free) if g % 6 == 2])
    for val, vec in zip(vals, vecs.T, strict=True):
        mv = m @ vec
        if vec[wdofs] @ mv[wdofs] / (vec @ mv) > 0.5:
            lam = math.sqrt(val) * length**2 * math.sqrt(rho * h / dflex)
            break
    return {"lambda": lam, "lambda_ref": rotating_beam_ritz(omega_bar, 0.0, softening=True),
            "lambda_nonrotating_ref": BEAM_EIGENVALUES[0]}


# ------------------------------------------------------------------------------------------
def cases(quick: bool = True) -> list[Record]:
    """Verification records of the shell (issue 3). quick: coarse meshes (< ~60 s on 2 cores)."""
    recs: list[Record] = []
    patch = patch_test_errors()
    recs.append(Record("shell patch test, membrane (Allman)", "max nodal error / field", 0.0,
                       patch["membrane"], 1e-10, "MacNeal & Harder (1985) patch test; Allman (1984)"))
    recs.append(Record("shell patch test, bending (DKT)", "max nodal error / field", 0.0,
                       patch["bending"], 1e-10, "Batoz, Bathe & Ho (1980) DKT patch test"))
    recs.append(Record("shell rigid rotation 1.73 rad", "max |f| / (E t l)", 0.0, rigid_rotation_force(), 1e-12,
                       "EICR objectivity, Felippa & Haugen (2005)"))
    recs.append(Record("shell AD tangent vs central FD", "rel. Frobenius diff.", 0.0, ad_tangent_fd_error(), 1e-6,
                       "central finite differences of the internal force"))
    meshes = [(8, 1), (16, 2)] if quick else [(16, 2), (32, 2), (64, 4)]
    for nl, nw in meshes:
        lc = linear_cantilever(nl, nw)
        recs.append(Record(f"cantilever plate nu=0 {nl}x{nw}: tip w", "w_tip / (P L^3/3D)", lc["w_ref"], lc["w_tip"],
                           0.01, "Euler-Bernoulli beam, P L^3 / (3 D b)"))
        for i, (ref, val) in enumerate(zip(BEAM_EIGENVALUES, lc["lambda"], strict=True)):
            tol = (0.01, 0.02, 0.05)[i] if (nl, nw) == meshes[-1] else (0.02, 0.05, 0.15)[i]
            recs.append(Record(f"cantilever plate nu=0 {nl}x{nw}: lambda_{i + 1}", "omega a^2 sqrt(rho h/D)", ref,
                               val, tol, "exact clamped-free beam eigenvalues (Blevins, Table 8-1)"))
    sze = sze_end_shear(16, 1)
    for lf, mu, w in sze:
        ref = SZE_END_SHEAR[np.argmin(np.abs(SZE_END_SHEAR[:, 0] - lf))]
        recs.append(Record(f"Sze end shear P/Pmax={lf:.2f}: -U", "tip -U", ref[1], mu, 0.03 if lf < 0.15 else 0.01,
                           SZE_SOURCE))
        recs.append(Record(f"Sze end shear P/Pmax={lf:.2f}: W", "tip W", ref[2], w, 0.01, SZE_SOURCE))
    mom = sze_end_moment(16 if quick else 32, 1, 40)
    for row in mom[9::10]:
        lam, mu, mu_ex, w, w_ex = row
        recs.append(Record(f"Sze end moment M/Mmax={lam:.2f}: -U/L", "tip -U / L", mu_ex / 12.0, mu / 12.0, 0.005,
                           "Sze et al. (2004) sec. 3.2, exact elastica"))
        recs.append(Record(f"Sze end moment M/Mmax={lam:.2f}: W/L", "tip W / L", w_ex / 12.0, w / 12.0,
                           0.005 if w_ex > 1e-9 else 1e-3, "Sze et al. (2004) sec. 3.2, exact elastica"))
    fd = free_decay(periods=4.0 if quick else 8.0)
    recs.append(Record("free decay under C = alpha M", "envelope decay rate 1/s", fd["rate_ref"], fd["rate"], 0.01,
                       "modal damping of C = alpha M: exp(-alpha t / 2)"))
    ed = energy_drift(periods=4.0 if quick else 20.0)
    recs.append(Record("energy conservation rho_inf=1, 1e-3 L amplitude", "max |E-E0|/E0", 0.0, ed["drift"], 1e-4,
                       "Chung & Hulbert (1993), no dissipation at rho_inf = 1"))
    tc = time_convergence_order((10, 20, 40) if quick else (10, 20, 40, 80), 160 if quick else 640)
    recs.append(Record("generalized-alpha order of accuracy", "observed order", 2.0, tc["order"], 0.1,
                       "Chung & Hulbert (1993): second order"))
    sb = spinning_bar(8 if quick else 32)
    recs.append(Record("spinning bar radial stretch", "tip u_y", sb["u_ref"], sb["u_tip"], 0.005,
                       "rotating bar ODE, analytic (Meirovitch 1967 sec. 5.4)"))
    rc = rotating_cantilever_frequency(2.0, 8 if quick else 32)
    recs.append(Record("rotating cantilever, Omega_bar=2, in-plane spin", "lambda_1", rc["lambda_ref"], rc["lambda"],
                       0.01 if not quick else 0.02,
                       "Rayleigh-Ritz beam (Hodges & Rutkowski 1981 values) with spin softening"))
    return recs
