"""In-vacuo flapping of the paper's wing: inertial (frame) loads only, no air.

The wing of paper section 4 (Table 1) is clamped in the body frame according to ``case``
(paper section 5) and driven by the prescribed flapping beta(t) of Eq. (26) about the inertial
X axis, with the root ``root_offset`` from the axis. The structural equations are solved in the
body frame with the Euler, centrifugal and Coriolis loads of that motion
(:mod:`~flapshell.structure.rotating`), Rayleigh damping C = alpha M and generalized-alpha.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from flapshell import kinematics
from flapshell.mesh import clamped_nodes, wing_mesh
from flapshell.runtime import setup
from flapshell.structure import outputs
from flapshell.structure.dynamics import simulate
from flapshell.structure.model import ShellMaterial, ShellModel, node_dofs
from flapshell.structure.newton import NewtonSettings
from flapshell.structure.rotating import flapping_frame

log = logging.getLogger(__name__)


def wing_model(config, case: int | None = None, thickness=None) -> ShellModel:
    """ShellModel of the paper's wing for ``config`` (Table 1) clamped as in ``case`` (1..4).

    Parameters
    ----------
    config : :class:`flapshell.config.Config`.
    case : boundary-condition case 1..4 (default ``config.case``).
    thickness : None (uniform ``config.material.thickness``) or (n_el,) m per element.
    """
    case = config.case if case is None else case
    if isinstance(case, bool) or case not in (1, 2, 3, 4):
        raise ValueError(f"case = {case!r} must be one of 1, 2, 3, 4")
    mesh = wing_mesh(config.wing)
    mat = config.material
    t = mat.thickness if thickness is None else thickness
    return ShellModel(mesh.nodes, mesh.triangles, t,
                      ShellMaterial(mat.youngs_modulus, mat.poisson_ratio, mat.density),
                      clamped_dofs=node_dofs(clamped_nodes(mesh, case)), damping_alpha=mat.damping_alpha)


@dataclass
class InVacuoResult:
    """Time histories of an in-vacuo flapping run (SI units, body frame).

    t : (n+1,) s. beta : (n+1,) rad flap angle. u : (n+1, n_nodes, 6) DOFs (m, rad).
    tip_node : trailing-edge wingtip node (paper Fig. 5). tip : (n+1, 6) its DOFs.
    newton_iterations : (n,) per step. strain_energy, kinetic_total, kinetic_rigid,
    kinetic_deformational : (n+1,) J. von_mises_peak : (n_el,) Pa, max over time and surfaces.
    von_mises_max : Pa, with its time von_mises_time (s). wall_time : s (solve only).
    case : the clamped-boundary case; chord : m; period : s, of the flapping.
    """

    t: np.ndarray
    beta: np.ndarray
    u: np.ndarray
    v: np.ndarray
    tip_node: int
    tip: np.ndarray
    newton_iterations: np.ndarray
    strain_energy: np.ndarray
    kinetic_total: np.ndarray
    kinetic_rigid: np.ndarray
    kinetic_deformational: np.ndarray
    von_mises_peak: np.ndarray
    von_mises_max: float
    von_mises_time: float
    wall_time: float
    assembly_time: float
    factor_time: float
    case: int
    chord: float
    period: float

    @property
    def peak_tip_w(self) -> float:
        """m, largest |w| of the trailing-edge wingtip over the run."""
        return float(np.max(np.abs(self.tip[:, 2])))

    def summary(self) -> dict:
        """Scalars with units (for summary.json)."""
        k = int(np.argmax(np.abs(self.tip[:, 2])))
        return {
            "case": self.case,
            "n_steps": int(self.t.size - 1),
            "peak_tip_w_m": self.peak_tip_w,
            "peak_tip_w_chords": self.peak_tip_w / self.chord,
            "peak_tip_w_time_over_T": float(self.t[k] / self.period),
            "min_tip_u_m": float(self.tip[:, 0].min()),
            "peak_tip_theta_x_rad": float(np.max(np.abs(self.tip[:, 3]))),
            "peak_tip_theta_y_rad": float(np.max(np.abs(self.tip[:, 4]))),
            "von_mises_max_Pa": self.von_mises_max,
            "von_mises_time_s": self.von_mises_time,
            "newton_iterations_mean": float(np.mean(self.newton_iterations)),
            "newton_iterations_max": int(np.max(self.newton_iterations)),
            "wall_time_s": self.wall_time,
        }


def simulate_in_vacuo(config, case: int | None = None, thickness=None) -> InVacuoResult:
    """Run the paper's flapping wing with inertial loads only (no aerodynamics).

    Parameters
    ----------
    config : :class:`flapshell.config.Config` (wing, material, kinematics, time, solver).
    case : 1..4, default ``config.case``.
    thickness : None or (n_el,) m.

    Returns
    -------
    :class:`InVacuoResult`.
    """
    setup()
    case = config.case if case is None else case
    model = wing_model(config, case, thickness)
    frame = flapping_frame(config.kinematics, config.wing.root_offset)
    dt, n_steps = config.dt, config.time.n_steps
    t0 = time.perf_counter()
    newton = NewtonSettings(tol=config.solver.newton_tol, max_iter=config.solver.max_newton_iter)
    res = simulate(model, n_steps, dt, spectral_radius=config.solver.spectral_radius, frame=frame,
                   newton=newton, predictor="constant")  # robust start (dynamics.gen_alpha_step)
    wall = time.perf_counter() - t0
    log.info("in-vacuo case %d: %d steps in %.2f s, mean %.2f Newton iterations", case, n_steps, wall,
             float(np.mean(res.newton_iterations)))
    tip = wing_mesh(config.wing).trailing_edge_tip_node  # the node of paper Fig. 5
    m_full = model.mass_matrix_full()
    se, kt, kr, kd = [], [], [], []
    for k in range(res.t.size):
        om, _ = frame.rates(res.t[k])
        se.append(model.strain_energy(res.u[k]))
        ke = outputs.kinetic_energies(model, res.u[k], res.v[k], om, frame.offset, mass_full=m_full)
        kt.append(ke["total"])
        kr.append(ke["rigid"])
        kd.append(ke["deformational"])
    vm_el, vm_max, k_vm = outputs.peak_von_mises(model, res.u)
    return InVacuoResult(
        t=res.t, beta=np.asarray(kinematics.beta(res.t, config.kinematics)), u=res.u, v=res.v, tip_node=tip,
        tip=res.u[:, tip, :], newton_iterations=res.newton_iterations, strain_energy=np.array(se),
        kinetic_total=np.array(kt), kinetic_rigid=np.array(kr), kinetic_deformational=np.array(kd),
        von_mises_peak=vm_el, von_mises_max=vm_max, von_mises_time=float(res.t[k_vm]), wall_time=wall,
        assembly_time=res.assembly_time, factor_time=res.factor_time, case=case, chord=config.wing.chord,
        period=config.kinematics.period)
