"""Verification cases of the aeroelastic coupling (independent references: the in-vacuo shell,
the rigid-wing lattice, the energy balance from root reactions).
"""

from __future__ import annotations

import numpy as np

from flapshell.config import Config, with_overrides
from flapshell.coupling import coupled_histories, input_power_from_reactions, simulate_coupled
from flapshell.runs import run_rigid
from flapshell.structure.flapping import simulate_in_vacuo
from flapshell.verification.records import Record


def coarse_config(spc: int, n_cycles: int = 1, **over) -> Config:
    """The paper wing on a 4 x 2 mesh (fast cases)."""
    return with_overrides(Config(), wing={"n_span": 4, "n_chord": 2},
                          time={"steps_per_cycle": spc, "n_cycles": n_cycles}, **over)


def work_balance_error(cfg: Config) -> float:
    """max_t |W_in - W_parts| / max_t |W_in| over the run, works integrated from t = 0.

    W_in: trapezoidal integral of the actuator power from the root reactions
    (:func:`~flapshell.coupling.input_power_from_reactions`); W_parts: the change of strain and
    kinetic energy plus the integrals of aerodynamic power and damping dissipation.
    """
    r = simulate_coupled(cfg)
    h = coupled_histories(r)
    dt = cfg.dt
    p_in = np.concatenate([[0.0], input_power_from_reactions(r)])

    def trap(p):
        return np.concatenate([[0.0], np.cumsum(0.5 * dt * (p[1:] + p[:-1]))])

    p_aero = np.concatenate([[0.0], h["P_aero_W"]])
    p_damp = np.concatenate([[0.0], h["P_damp_W"]])
    w_in = trap(p_in)
    w_parts = np.concatenate([[0.0], np.cumsum((h["SER_W"] + h["KER_W"]) * dt)]) + trap(p_aero) + trap(p_damp)
    return float(np.max(np.abs(w_in - w_parts)) / np.max(np.abs(w_in)))


def zero_density_difference(spc: int = 40) -> float:
    """Max |u_coupled - u_in_vacuo| / max |w| with rho_air = 0."""
    cfg = coarse_config(spc, flow={"density": 0.0}, solver={"newton_tol": 1e-10})
    r = simulate_coupled(cfg)
    iv = simulate_in_vacuo(cfg)
    u_c = np.array([s.u for s in r.steps])
    return float(np.max(np.abs(u_c - iv.u)) / np.max(np.abs(iv.u[..., 2])))


def stiff_wing_vs_rigid(spc: int = 20, factor: float = 20.0) -> dict[str, float]:
    """Last-cycle CT_ave of a wing ``factor`` times thicker and of the rigid wing."""
    cfg = coarse_config(spc)
    n_el = 2 * cfg.wing.n_span * cfg.wing.n_chord
    h = coupled_histories(simulate_coupled(cfg, thickness=np.full(n_el, factor * cfg.material.thickness)))
    rig = run_rigid(cfg).history
    return {"CT_flexible": float(np.mean(h["CT"][-spc:])), "CT_rigid": float(np.mean(rig["CT"][-spc:])),
            "CL_max_diff": float(np.max(np.abs(h["CL"] - rig["CL"])) / np.max(np.abs(rig["CL"])))}


def cases(quick: bool = True) -> list[Record]:
    """Coupling verification records (coarse 4 x 2 wing; quick and full alike, the full adds
    the energy balance at two time steps).
    """
    recs = []
    recs.append(Record("coupled, rho_air = 0 vs in-vacuo shell", "max |du| / max |w|", 0.0,
                       zero_density_difference(), 1e-5, "the in-vacuo shell (flapshell.structure)"))
    s = stiff_wing_vs_rigid()
    recs.append(Record("very stiff wing (20 t) vs rigid wing", "CT_ave", s["CT_rigid"], s["CT_flexible"], 0.01,
                       "rigid-wing vortex lattice (flapshell.aero)"))
    steps = (40,) if quick else (40, 80)
    for spc in steps:
        recs.append(Record(f"energy balance, {spc} steps/cycle", "max |W_in - W_parts| / max |W_in|", 0.0,
                           work_balance_error(coarse_config(spc)), 0.15 if spc == 40 else 0.08,
                           "input work from root reactions x prescribed rotation"))
    return recs
