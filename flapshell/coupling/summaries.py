"""What a coupled run's history adds up to: the power breakdown, cycle averages, peak stress.

:func:`coupled_histories` gives the per-step coefficients, wingtip deformation, energies and
power parts of a :class:`~flapshell.coupling.march.CoupledResult`;
:func:`input_power_from_reactions` computes the actuator power independently (root
reactions times the prescribed rotation), the check of that breakdown;
:func:`coefficient_summary` and :func:`von_mises_summary` are the summaries of a run that
``flapshell simulate`` reports and the optimizer records.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from flapshell.aero.march import coefficients, last_cycle_average
from flapshell.config import Config
from flapshell.coupling.march import CoupledResult
from flapshell.kinematics import beta
from flapshell.structure import outputs
from flapshell.structure.residuals import compiled_motion_residual


def input_power_from_reactions(res: CoupledResult) -> np.ndarray:
    """Actuator power (n,) W, one wing, from the root reactions and the prescribed rotation.

    The support reactions at the clamped DOFs are the residual there of the equations of
    motion at t_i, R = M a + C u_t + P(u) + r_frame - F_aero (body frame); the clamped nodes
    move with the body frame, translations at Omega x (X + r_o) and rotations at Omega, so
    P_in = sum_clamped R_t . (Omega x (X + r_o)) + R_r . Omega. This is independent of the
    energy bookkeeping of :func:`coupled_histories` and checks it.
    """
    model, frame = res.model, res.frame
    clamped = np.asarray(model.clamped_dofs)
    nodes = np.unique(clamped // 6)
    offset = np.asarray(frame.offset, dtype=float)
    out = []
    for s in res.steps[1:]:
        om, omd = frame.rates(s.t)
        f = np.zeros_like(s.u)
        f[:, :3] = s.loads_body
        r = np.asarray(compiled_motion_residual(
            jnp.asarray(s.u), jnp.asarray(s.v), jnp.asarray(s.a), jnp.asarray(model.thickness), jnp.asarray(f),
            jnp.asarray(om), jnp.asarray(omd), jnp.asarray(offset), data=model.data, triangles=model.tri_jax,
            damping_alpha=model.damping_alpha))
        vel = np.zeros((nodes.size, 6))
        vel[:, :3] = np.cross(om, model.nodes[nodes] + offset)
        vel[:, 3:] = om
        mask = np.zeros((model.n_nodes, 6), dtype=bool)
        mask.flat[clamped] = True
        out.append(float(np.sum((r[nodes] * vel)[mask[nodes]])))
    return np.array(out)


def coupled_histories(res: CoupledResult) -> dict[str, np.ndarray]:
    """Per-step histories (steps 1..n): coefficients, wingtip deformation, energies, power parts.

    Power (paper section 5, Fig. 6), one wing, W:
    P_aero = -sum F . V (aerodynamic power), SER = d(strain energy)/dt, KER = d(kinetic
    energy)/dt split into rigid and deformational parts, P_damp = u_t . C u_t (damping
    dissipation); the input power is their sum. Rates are backward differences.
    """
    cfg = res.config
    model, mesh, frame = res.model, res.mesh, res.frame
    m_full = model.mass_matrix_full()
    steps = res.steps
    t = res.t
    se, kt, kr, kd, pdamp = [], [], [], [], []
    for s in steps:
        om, _ = frame.rates(s.t)
        se.append(model.strain_energy(s.u))
        ke = outputs.kinetic_energies(model, s.u, s.v, om, frame.offset, mass_full=m_full)
        kt.append(ke["total"])
        kr.append(ke["rigid"])
        kd.append(ke["deformational"])
        vv = s.v.ravel()
        pdamp.append(model.damping_alpha * float(vv @ (m_full @ vv)))
    se, kt, kr, kd, pdamp = map(np.asarray, (se, kt, kr, kd, pdamp))
    dt = cfg.dt
    ser = np.diff(se) / dt
    ker = np.diff(kt) / dt
    ker_rigid = np.diff(kr) / dt
    ker_def = ker - ker_rigid
    force = np.array([s.force for s in steps[1:]])
    p_aero = np.array([s.power_aero for s in steps[1:]])
    p_input = p_aero + ser + ker + pdamp[1:]
    coef = coefficients(force, p_input, cfg)
    q = 0.5 * cfg.flow.density * cfg.flow.velocity**3 * cfg.wing.chord * cfg.wing.length
    tip = mesh.trailing_edge_tip_node
    tip_u = np.array([s.u[tip] for s in steps[1:]])
    return {
        "step": np.arange(1, len(steps)),
        "t": t[1:],
        "t_over_T": t[1:] / cfg.kinematics.period,
        "beta": beta(t[1:], cfg.kinematics),
        **coef,
        "CP_aero": p_aero / q if q else p_aero,
        "P_input_W": p_input,
        "P_aero_W": p_aero,
        "SER_W": ser,
        "KER_W": ker,
        "KER_rigid_W": ker_rigid,
        "KER_def_W": ker_def,
        "P_damp_W": pdamp[1:],
        "tip_u_m": tip_u[:, 0], "tip_v_m": tip_u[:, 1], "tip_w_m": tip_u[:, 2],
        "tip_rx_rad": tip_u[:, 3], "tip_ry_rad": tip_u[:, 4], "tip_rz_rad": tip_u[:, 5],
        "sub_iterations": np.array([s.sub_iterations for s in steps[1:]]),
        "newton_iterations": np.array([s.newton_iterations for s in steps[1:]]),
    }


def coefficient_summary(coef: dict[str, np.ndarray], steps_per_cycle: int) -> dict[str, float]:
    """Last-cycle averages CL_ave, CT_ave, CP_ave and eta = CT_ave / CP_ave (paper Eq. 27)."""
    out = {f"{k}_ave": last_cycle_average(v, steps_per_cycle) for k, v in coef.items()}
    out["eta"] = out["CT_ave"] / out["CP_ave"] if out["CP_ave"] != 0.0 else float("nan")
    return out


def von_mises_summary(res: CoupledResult, cfg: Config, u_hist: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Peak von Mises stress of a coupled run ``res`` (:func:`~flapshell.coupling.simulate_coupled`).

    ``u_hist`` : the run's displacement history (n_t, n_nodes, 6), if the caller has it.
    Returns the (n_el,) peak per element over the run (Pa) and ``max_von_mises_Pa``,
    ``max_von_mises_t_over_T``, ``max_von_mises_last_cycle_Pa`` and
    ``max_von_mises_last_cycle_t_over_T``: over the whole run and over its last cycle, the
    periodic response (the first cycle carries the start-up transient from rest).
    """
    if u_hist is None:
        u_hist = np.array([s.u for s in res.steps])
    n = cfg.time.steps_per_cycle
    vm_hist = outputs.von_mises_history(res.model, u_hist)  # (n_t, n_el), computed once
    vm_el, vm_max, k_vm = outputs.peak_of(vm_hist)
    _, vm_last, k_last = outputs.peak_of(vm_hist[-n:])
    k_last += len(u_hist) - n
    period = cfg.kinematics.period
    return vm_el, {"max_von_mises_Pa": vm_max,
                   "max_von_mises_t_over_T": float(res.steps[k_vm].t / period),
                   "max_von_mises_last_cycle_Pa": vm_last,
                   "max_von_mises_last_cycle_t_over_T": float(res.steps[k_last].t / period)}
