"""Public drivers: one call runs a case and (optionally) writes its results folder.

``run_rigid`` (the rigid flapping wing, aerodynamics only), ``run_in_vacuo`` (the shell with
inertial loads only), ``run_flexible`` (the aeroelastic wing) and ``run_gradient`` (values and
adjoint gradients); the command line's ``flapshell simulate`` and ``flapshell gradient`` are
thin wrappers around them. Each folder is written atomically (:func:`flapshell.io.results_folder`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from flapshell import __version__, animation
from flapshell.aero.lattice import ring_corners
from flapshell.aero.march import (
    AeroHistory,
    aero_params,
    coefficients,
    flapping_motion,
    last_cycle_average,
    march,
    shedding_fraction,
)
from flapshell.config import Config, ConfigError, with_overrides
from flapshell.coupling import (
    coefficient_summary,
    coupled_histories,
    simulate_coupled,
    von_mises_summary,
    wing_inertial,
)
from flapshell.io import results_folder, write_fields, write_history, write_summary, write_vtk_series
from flapshell.kinematics import beta
from flapshell.mesh import clamped_nodes, wing_mesh
from flapshell.plots import (
    downstroke_instants,
    plot_force_history,
    plot_gradient_maps,
    plot_power_parts,
    plot_tip_history,
    plot_wing_wake,
)
from flapshell.runtime import setup
from flapshell.sensitivity import FUNCTIONS, evaluate
from flapshell.sensitivity.adjoint import check_gradient_config
from flapshell.structure.flapping import simulate_in_vacuo
from flapshell.structure.outputs import von_mises_history

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunResult:
    """Summary scalars, per-step history columns and the raw history of a run."""

    summary: dict[str, Any]
    history: dict[str, np.ndarray]
    aero: AeroHistory | None


def _progress(n_steps: int, enabled: bool, desc: str):
    if not enabled:
        return None
    return tqdm(range(1, n_steps + 1), desc=desc, unit="step", leave=False)


def run_rigid(cfg: Config, out: str | Path | None = None, progress: bool = False, animate: bool = False,
              animate_color: str = "pressure") -> RunResult:
    """Simulate the paper's rigid flapping wing (aerodynamics only) for ``cfg``.

    Returns the summary (last-cycle averages of the coefficients, paper Eq. 27), the history
    and the raw per-step results; if ``out`` is given, writes summary.json, history.csv,
    fields.npz and the figures there (atomically). ``animate``: also ``animation.mp4`` (or
    ``animation.gif``) of the last cycle (:mod:`flapshell.animation`), the wing coloured by
    the pressure jump (``animate_color`` "pressure"; a rigid wing has no stress).
    """
    _check_animate(animate_color, rigid=True)
    setup()
    n_steps = cfg.time.n_steps
    if n_steps < cfg.time.steps_per_cycle:
        raise ValueError("time.n_cycles must be >= 1")
    t0 = time.perf_counter()
    hist = march(flapping_motion(cfg), n_steps, cfg.dt, aero_params(cfg), cfg.wing.n_span,
                 progress=_progress(n_steps, progress, "rigid UVLM"))
    wall = time.perf_counter() - t0
    coef = coefficients(hist.force, hist.power, cfg)
    T = cfg.kinematics.period
    history = {
        "step": np.arange(1, n_steps + 1),
        "t": hist.t,
        "t_over_T": hist.t / T,
        "beta": beta(hist.t, cfg.kinematics),
        **coef,
        "Fx_N": hist.force[:, 0],
        "Fy_N": hist.force[:, 1],
        "Fz_N": hist.force[:, 2],
        "P_aero_W": hist.power,
    }
    summary: dict[str, Any] = {
        "kind": "rigid",
        **coefficient_summary(coef, cfg.time.steps_per_cycle),
        "n_steps": n_steps,
        "wall_time_s": wall,
        "time_per_step_s": wall / n_steps,
        "force_method": cfg.aero.force_method,
        "coefficients": "paper Eq. (27): force and power of one wing over 0.5 rho U^2 c l "
                        "(equal to the wing pair over the pair's area); CP is aerodynamic power",
        "averaging": f"mean over the last cycle ({cfg.time.steps_per_cycle} steps)",
        "version": __version__,
        "config": cfg.to_dict(),
    }
    log.info("rigid run: CT_ave=%.4f CP_ave=%.4f in %.2f s", summary["CT_ave"], summary["CP_ave"], wall)
    if out is not None:
        write_rigid_results(out, cfg, summary, history, hist, animate=animate)
    return RunResult(summary=summary, history=history, aero=hist)


def write_rigid_results(out: str | Path, cfg: Config, summary: dict, history: dict, hist: AeroHistory,
                        animate: bool = False) -> None:
    """Write the results folder of a rigid run (summary, history, fields, Fig. 3/4-style plots;
    ``animate``: the last cycle's animation, recorded in the summary as ``animation``).
    """
    t_over_T = history["t_over_T"]
    marks = downstroke_instants(t_over_T)
    with results_folder(out) as tmp:
        if animate:
            n = cfg.time.steps_per_cycle
            frames = [{"t": hist.t[k], "points": hist.wing_nodes[k].reshape(-1, 3),
                       "values": _per_triangle(hist.delta_p[k]),
                       "wake": _wake_grid(hist.wakes[k], hist.wing_nodes[k], cfg),
                       "wake_gamma": hist.wakes[k].strengths} for k in range(len(hist.t) - n, len(hist.t))]
            summary["animation"] = _write_animation(tmp, cfg, frames, history, "pressure", "Rigid wing")
        write_summary(tmp, summary)
        write_history(tmp, history)
        write_fields(tmp, t=hist.t, gamma=hist.gamma, delta_p=hist.delta_p, wing_nodes=hist.wing_nodes,
                     nodal_forces=hist.nodal_forces)
        plot_force_history(t_over_T, {"rigid CL": history["CL"], "rigid CT": history["CT"]},
                           tmp / "force_history.png", marks=marks,
                           title=f"Rigid wing, {cfg.aero.force_method} loads")
        snaps = []
        for m in marks:
            wake = hist.wakes[m]
            snaps.append({"label": f"t/T = {t_over_T[m]:.2f}", "wing": hist.wing_nodes[m],
                          "wake": _wake_grid(wake, hist.wing_nodes[m], cfg), "wake_gamma": wake.strengths})
        plot_wing_wake(snaps, tmp / "wing_wake.png", title="Rigid wing and wake")


def run_in_vacuo(cfg: Config, out: str | Path | None = None, progress: bool = False, thickness=None) -> RunResult:
    """Flexible wing with inertial loads only (no air): the shell in the flapping frame.

    Writes summary.json (peak wingtip deflection, peak von Mises stress, Newton iterations,
    timings), history.csv (wingtip DOFs and energies per step), fields.npz (DOF history) and
    tip_history.png (paper Fig. 5 style) to ``out`` if given.
    """
    setup()
    res = simulate_in_vacuo(cfg, thickness=thickness)
    T = cfg.kinematics.period
    history = {
        "step": np.arange(res.t.size), "t": res.t, "t_over_T": res.t / T, "beta": res.beta,
        "tip_u_m": res.tip[:, 0], "tip_v_m": res.tip[:, 1], "tip_w_m": res.tip[:, 2],
        "tip_rx_rad": res.tip[:, 3], "tip_ry_rad": res.tip[:, 4], "tip_rz_rad": res.tip[:, 5],
        "strain_energy_J": res.strain_energy, "kinetic_J": res.kinetic_total,
        "kinetic_rigid_J": res.kinetic_rigid, "kinetic_def_J": res.kinetic_deformational,
        "newton_iterations": np.concatenate([[0], res.newton_iterations]),
    }
    summary = {"kind": "in-vacuo", **res.summary(), "tip_w_max_m": res.peak_tip_w,
               "max_von_mises_Pa": res.von_mises_max, "version": __version__, "config": cfg.to_dict()}
    if out is not None:
        with results_folder(out) as tmp:
            write_summary(tmp, summary)
            write_history(tmp, history)
            write_fields(tmp, t=res.t, u=res.u, v=res.v, von_mises_peak_Pa=res.von_mises_peak)
            plot_tip_history(history["t_over_T"], res.tip, cfg.wing.chord, tmp / "tip_history.png",
                             title=f"Trailing-edge wingtip, in vacuo, case {cfg.case}")
    return RunResult(summary=summary, history=history, aero=None)


def run_flexible(cfg: Config, out: str | Path | None = None, progress: bool = False, thickness=None,
                 vtk: bool = False, animate: bool = False, animate_color: str = "pressure") -> RunResult:
    """The paper's aeroelastic flapping wing (shell + vortex lattice, implicit coupling).

    Summary: CT_ave, CP_ave (input power), CL_ave, eta, CP_aero_ave, mass_kg (both wings, as
    the paper's tables), max_von_mises_Pa, tip_w_max_m, sub-iteration and Newton counts,
    timings. History per step: coefficients, power parts, wingtip deformation. ``vtk``: also
    a VTK time series of the deformed wing (thickness, pressure) and the wake (circulation).
    ``animate``: also ``animation.mp4`` (``animation.gif`` without imageio-ffmpeg) of the last
    cycle, the wing coloured by ``animate_color``, "pressure" (the pressure jump) or
    "von-mises" (the surface von Mises stress) (:mod:`flapshell.animation`, docs/animation.md).
    """
    _check_animate(animate_color, rigid=False)
    setup()
    mesh = wing_mesh(cfg.wing)
    thickness = (np.full(mesh.n_elements, cfg.material.thickness) if thickness is None
                 else np.asarray(thickness, float))
    if thickness.shape != (mesh.n_elements,):
        raise ValueError(f"thickness has shape {thickness.shape}; the mesh has {mesh.n_elements} elements")
    res = simulate_coupled(cfg, thickness=thickness, progress=_progress(cfg.time.n_steps, progress, "aeroelastic"))
    hist = coupled_histories(res)
    n = cfg.time.steps_per_cycle
    u_hist = np.array([s.u for s in res.steps])  # the stress and the VTK fields share it
    vm_el, stress = von_mises_summary(res, cfg, u_hist)
    mass_pair = 2.0 * float(np.sum(mesh.element_areas() * thickness) * cfg.material.density)
    coef = {k: hist[k] for k in ("CL", "CT", "CP")}
    summary: dict[str, Any] = {
        "kind": "flexible",
        "case": res.case,
        **coefficient_summary(coef, n),
        "CP_aero_ave": last_cycle_average(hist["CP_aero"], n),
        "mass_kg": mass_pair,
        **stress,
        "tip_w_max_m": float(np.max(np.abs(hist["tip_w_m"]))),
        "tip_w_max_chords": float(np.max(np.abs(hist["tip_w_m"])) / cfg.wing.chord),
        "sub_iterations_mean": float(np.mean(hist["sub_iterations"])),
        "sub_iterations_max": int(np.max(hist["sub_iterations"])),
        "newton_iterations_per_step_mean": float(np.mean(hist["newton_iterations"])),
        "n_steps": cfg.time.n_steps,
        "wall_time_s": res.wall_time,
        "time_aero_s": res.time_aero,
        "time_structure_s": res.time_structure,
        "force_method": cfg.aero.force_method,
        "coefficients": "paper Eq. (27), one wing over its area c l (= the pair over the pair's area); "
                        "CP from the input power (aero + strain-energy rate + kinetic-energy rate + damping); "
                        "mass_kg is both wings",
        "averaging": f"mean over the last cycle ({n} steps)",
        "version": __version__,
        "config": cfg.to_dict(),
    }
    if out is not None:
        tt = hist["t_over_T"]
        marks = downstroke_instants(tt)
        q = 0.5 * cfg.flow.density * cfg.flow.velocity**3 * cfg.wing.chord * cfg.wing.length
        with results_folder(out) as tmp:
            if animate:
                last_steps = res.steps[-n:]
                if animate_color == "von-mises":  # the stresses of von_mises_summary, per step
                    colours = von_mises_history(res.model, u_hist[-n:])
                else:
                    colours = [_per_triangle(s.delta_p) for s in last_steps]
                frames = []
                for s, c in zip(last_steps, colours, strict=True):
                    P, grid = _step_geometry(mesh, s, cfg)
                    frames.append({"t": s.t, "points": P.reshape(-1, 3), "values": c, "wake": grid,
                                   "wake_gamma": s.wake.strengths})
                summary["animation"] = _write_animation(tmp, cfg, frames, hist, animate_color,
                                                        f"Flexible wing, case {res.case}")
            write_summary(tmp, summary)
            write_history(tmp, hist)
            write_fields(tmp, t=res.t, u=u_hist, gamma=np.array([s.gamma for s in res.steps]),
                         thickness=thickness, von_mises_peak_Pa=vm_el)
            plot_force_history(tt, {"flexible CL": hist["CL"], "flexible CT": hist["CT"]}, tmp / "force_history.png",
                               marks=marks, title=f"Flexible wing, case {res.case}")
            tip = np.stack([hist[k] for k in ("tip_u_m", "tip_v_m", "tip_w_m",
                                              "tip_rx_rad", "tip_ry_rad", "tip_rz_rad")], 1)
            plot_tip_history(tt, tip, cfg.wing.chord, tmp / "tip_history.png",
                             title=f"Trailing-edge wingtip, case {res.case}")
            last = slice(-n, None)
            if q > 0:
                parts = {"input": hist["P_input_W"][last] / q, "aerodynamic": hist["P_aero_W"][last] / q,
                         "strain-energy rate": hist["SER_W"][last] / q, "KER rigid": hist["KER_rigid_W"][last] / q,
                         "KER deformational": hist["KER_def_W"][last] / q, "damping": hist["P_damp_W"][last] / q}
                plot_power_parts(tt[last], parts, tmp / "power_parts.png",
                                 title="Input power and its parts (last cycle)")
            snaps = []
            for m in marks:
                s = res.steps[m + 1]
                P, grid = _step_geometry(mesh, s, cfg)
                snaps.append({"label": f"t/T = {tt[m]:.2f}", "wing": P, "wake": grid, "wake_gamma": s.wake.strengths})
            plot_wing_wake(snaps, tmp / "wing_wake.png", title="Flexible wing and wake")
            if vtk:
                frames = []
                for s in res.steps[1:]:
                    P, grid = _step_geometry(mesh, s, cfg)
                    frames.append({"t": s.t, "wing_points": P.reshape(-1, 3), "triangles": mesh.triangles,
                                   "thickness": thickness, "pressure": _per_triangle(s.delta_p),
                                   "wake_grid": grid, "wake_gamma": s.wake.strengths})
                write_vtk_series(tmp, frames)
    return RunResult(summary=summary, history=hist, aero=None)


def _check_animate(color: str, rigid: bool) -> None:
    """A ConfigError (a ValueError) naming ``animate_color`` unless it is one of
    :data:`flapshell.animation.COLORS` (and "pressure" for a rigid run): before any work.
    """
    animation.check_color(color, "animate_color")
    if rigid and color != "pressure":
        raise ConfigError(f"animate_color = {color!r} needs a flexible run: a rigid wing has no stress; "
                          "use 'pressure'")


def _write_animation(tmp: Path, cfg: Config, frames: list[dict], hist: dict, color: str, what: str) -> dict:
    """Write ``animation.mp4`` (or ``.gif``) of the last cycle's ``frames`` into ``tmp``; its
    record for the summary.
    """
    n = len(frames)
    traces = {k: np.asarray(hist[k])[-n:] for k in ("t_over_T", "CT", "CL")}
    label = {"pressure": "pressure jump", "von-mises": "von Mises stress"}[color]
    info = animation.animate_cycle(tmp, wing_mesh(cfg.wing).triangles, frames, traces, color=color,
                                   title=f"{what}, last cycle: {label}", max_wake_rows=max(n // 2, 1))
    log.info("animation: %s, %d frames of %d x %d in %.2f s", info.file, info.frames, *info.size,
             info.write_time_s)
    scale = max(float(np.max(np.abs(f["values"]))) for f in frames)  # the colour scale's |max|
    return {**info.record(), "color": color, "color_scale_max_Pa": scale,
            "shows": f"the last cycle, one frame per time step; wing and mirror wing at true scale, coloured "
                     f"by the {label}; the newest {max(n // 2, 1)} wake rows, coloured by circulation; "
                     "C_T and C_L of the cycle"}


def _step_geometry(mesh, step, cfg: Config) -> tuple[np.ndarray, np.ndarray | None]:
    """The inertial wing nodes (nc+1, ns+1, 3) of a coupled step and its wake grid (None
    before the first row): what the figures, the animation and the VTK frames draw.
    """
    P, _, _ = wing_inertial(mesh, step.u, step.v, step.t, cfg)
    return P, _wake_grid(step.wake, P, cfg)


def _wake_grid(wake, P: np.ndarray, cfg: Config) -> np.ndarray | None:
    """The corner grid of ``wake`` shed from the wing nodes ``P``, or None when it has no rows."""
    return wake.grid(_te_corners(P, cfg)) if wake.n_rows else None


def _per_triangle(delta_p: np.ndarray) -> np.ndarray:
    """A per-panel field (nc, ns) as one value per triangle: quad q -> triangles 2q, 2q + 1."""
    return np.repeat(np.asarray(delta_p).ravel(), 2)


def _te_corners(P: np.ndarray, cfg: Config) -> np.ndarray:
    """(ns+1, 3) trailing-edge ring corners of the wing nodes P (nc+1, ns+1, 3) under ``cfg``'s
    shedding: where the wake grid of a figure or a VTK frame closes.
    """
    return ring_corners(P, shedding_fraction(cfg))[-1]


#: Newton and coupling tolerance of the forward runs of a finite-difference check: there the values
#: are converged to about 1e-13 relative, far below the change a step of ``fd_step`` makes (about
#: 1e-6 of C_T), so the difference measures the gradient and not the solver (at 1e-6, without
#: the final Newton update, the solver's own noise is a large part of such a change).
FD_SOLVER_TOL = 1e-10


def run_gradient(cfg: Config, out: str | Path | None = None, functions=("CT", "CP", "eta", "mass"), thickness=None,
                 check_fd: int = 0, fd_step: float = 1e-3, seed: int = 0, progress: bool = False,
                 fd_solver_tol: float = FD_SOLVER_TOL) -> dict[str, Any]:
    """Values and adjoint design gradients of ``functions`` for ``thickness`` (paper section 3, Fig. 7).

    Writes (atomically) ``gradient.csv`` (element, centroid x and y in m, d function / d
    thickness per m for each function), ``summary.json`` (function values, wall times of the
    forward run and of the adjoint, linear-solve iterations; with ``check_fd = K`` the
    comparison with central finite differences along K seeded random directions d,
    |d_e| ~ 1e-4 m, thickness +/- fd_step d, whose forward runs converge to ``fd_solver_tol``
    (the tighter of it and the config's) so that the difference is the gradient's and not the
    solvers') and ``gradient_maps.png`` (Fig. 7 style, per mm). The adjoint gradient is that of
    the config's own solver tolerances: the check measures the gradient a run at those
    settings gives.
    Returns the summary.
    """
    setup()
    functions = tuple(functions)
    bad = [f for f in functions if f not in FUNCTIONS]
    if bad:
        raise ConfigError(f"--function {bad[0]!r} is not one of {FUNCTIONS}")
    if check_fd < 0:
        raise ConfigError(f"check_fd = {check_fd} must be >= 0")
    if not 0.0 < fd_solver_tol < 1.0:
        raise ConfigError(f"fd_solver_tol = {fd_solver_tol!r} must lie in (0, 1)")
    check_gradient_config(cfg)
    mesh = wing_mesh(cfg.wing)
    thickness = (np.full(mesh.n_elements, cfg.material.thickness) if thickness is None
                 else np.asarray(thickness, float))
    bar = _progress(cfg.time.n_steps, progress, "adjoint")
    cb = None if bar is None else (lambda stage, i: bar.update(1))
    ev = evaluate(cfg, thickness, functions=functions, progress=cb)
    if bar is not None:
        bar.close()
    rep = ev.report
    summary: dict[str, Any] = {
        "kind": "gradient",
        "case": cfg.case,
        "values": ev.values,
        "functions": list(functions),
        "forward_time_s": ev.forward_time,
        "adjoint_time_s": ev.adjoint_time,
        "adjoint_over_forward": ev.adjoint_time / ev.forward_time if ev.forward_time else float("nan"),
        "linear_solve": {"method": "GMRES, K_eff / C1 block-diagonal preconditioner", "relative_tolerance": 1e-10,
                         "iterations_mean": rep.mean_iterations, "iterations_max": rep.max_iterations,
                         "relative_residual_max": rep.max_residual},
        "n_elements": mesh.n_elements,
        "gradient_units": "d function / d element thickness, per m (maps: per mm)",
        "version": __version__,
        "config": cfg.to_dict(),
    }
    if check_fd:
        rng = np.random.default_rng(seed)
        fd_tol = min(fd_solver_tol, cfg.solver.newton_tol, cfg.solver.coupling_tol)
        fd_cfg = with_overrides(cfg, solver={"newton_tol": fd_tol, "coupling_tol": fd_tol})
        checks = []
        for k in range(check_fd):
            d = 1e-4 * rng.standard_normal(mesh.n_elements)
            vp = evaluate(fd_cfg, thickness + fd_step * d, functions=()).values
            vm = evaluate(fd_cfg, thickness - fd_step * d, functions=()).values
            row = {"direction": k, "seed": seed, "step": fd_step}
            for f in functions:
                adj = float(ev.gradients[f] @ d)
                fd = (vp[f] - vm[f]) / (2.0 * fd_step)
                row[f] = {"adjoint": adj, "finite_difference": fd,
                          "relative_error": abs(adj - fd) / abs(fd) if fd else float("nan")}
            checks.append(row)
        summary["finite_difference_check"] = {
            "directions": checks,
            "step": fd_step,
            "solver_tolerance": fd_tol,
            "gradient_solver_tolerance": {"newton_tol": cfg.solver.newton_tol,
                                          "coupling_tol": cfg.solver.coupling_tol},
            "description": f"central differences of the full coupled run along {check_fd} seeded random "
                           f"directions d (|d_e| ~ 1e-4 m), thickness +/- {fd_step:g} d, forward runs "
                           f"at Newton and coupling tolerance {fd_tol:g}; the adjoint gradient at the "
                           f"config's tolerances",
        }
    if out is not None:
        cent = mesh.element_centroids()
        with results_folder(out) as tmp:
            write_summary(tmp, summary)
            header = "element,x_m,y_m," + ",".join(f"d{f}_dh_per_m" for f in functions)
            cols = [np.arange(mesh.n_elements), cent[:, 0], cent[:, 1]] + [ev.gradients[f] for f in functions]
            np.savetxt(tmp / "gradient.csv", np.column_stack(cols), delimiter=",", header=header, comments="",
                       fmt=["%d", "%.6e", "%.6e"] + ["%.10e"] * len(functions))
            plot_gradient_maps(mesh, {f: ev.gradients[f] * 1e-3 for f in functions if f != "mass"} or
                               {"mass": ev.gradients["mass"] * 1e-3}, tmp / "gradient_maps.png",
                               clamped=clamped_nodes(mesh, cfg.case),
                               title=f"Design gradients, case {cfg.case}, thickness "
                                     f"{thickness.min() * 1e3:.3g}-{thickness.max() * 1e3:.3g} mm")
    summary["gradients"] = ev.gradients
    return summary
