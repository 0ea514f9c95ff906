"""Figures of the optimization study (Stanford & Beran 2013, section 6).

* :func:`plot_convergence`: objective and constraints against the MMA iteration (Fig. 8);
* :func:`plot_thickness_maps`: element-wise thickness (mm) on the planform (Figs. 9, 12, 13, 15);
  :func:`plot_thickness_grid`: such maps in rows and columns on one scale;
  :func:`animate_thickness_history`: the same map over the MMA iterations, an MP4 (or GIF);
* :func:`plot_phase`: ``C_T`` and ``C_P`` against the flapping angle over the last cycle,
  baseline against thrust- and power-optimal designs (Fig. 10);
* :func:`plot_tip_comparison`: trailing-edge wingtip out-of-plane displacement ``w / c`` and
  twist (rotation about the spanwise body axis y, degrees) over the last cycle (Figs. 11, 14).

The last two read the per-step histories of ``flapshell simulate`` results folders
(``history.csv`` columns ``t_over_T``, ``beta`` (rad), ``CT``, ``CP``, ``tip_w_m``,
``tip_ry_rad``; :func:`load_run` reads one). Matplotlib's object API on an Agg canvas, as
:mod:`flapshell.plots`: no pyplot state.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from flapshell import animation
from flapshell.io import read_results
from flapshell.plots import save_figure

__all__ = ["load_run", "last_cycle", "plot_convergence", "plot_thickness_maps", "plot_thickness_grid",
           "draw_thickness_map", "animate_thickness_history", "plot_phase", "plot_tip_comparison"]

_STYLES = {"baseline": dict(color="0.2", ls="-"), "max-thrust": dict(color="tab:red", ls="--"),
           "min-power": dict(color="tab:blue", ls="-.")}


def _save(fig: Figure, path: str | Path) -> None:
    save_figure(fig, path, dpi=100)


def load_run(folder: str | Path) -> dict:
    """``{"history": columns, "steps_per_cycle": int, "chord": m, "summary": dict}`` of a
    ``flapshell simulate`` results folder.
    """
    res = read_results(folder)
    cfg = res["summary"]["config"]
    return {"history": res["history"], "summary": res["summary"],
            "steps_per_cycle": int(cfg["time"]["steps_per_cycle"]),
            "chord": float(cfg["wing"]["chord"])}


def last_cycle(history: Mapping[str, np.ndarray], steps_per_cycle: int) -> dict[str, np.ndarray]:
    """The columns of ``history`` restricted to the last ``steps_per_cycle`` steps."""
    return {k: np.asarray(v)[-steps_per_cycle:] for k, v in history.items()}


def plot_convergence(conv: Mapping[str, Sequence[float]], problem: str, CT0: float, CP0: float,
                     path: str | Path, title: str = "",
                     changes: Sequence[tuple[float, str]] = ()) -> None:
    """Convergence history (paper Fig. 8) from the columns of ``convergence.csv``.

    Top: the objective in physical units (``CT_ave`` for max-thrust, ``CP_ave`` for min-power,
    ``eta`` for max-efficiency) with its baseline value. Middle: the constraint functions as
    ratios to their limits (``mass / mass0`` and, for min-power and max-efficiency,
    ``CT_ave / CT0``), feasible side below/above 1.
    Bottom: KKT residual (MMA's, and with the best multipliers when the ``stationarity``
    column is present) and maximum violation (log scale). A dashed line marks an iteration
    from which the gradient evaluations used another solver tolerance
    (``gradient_solver_tol`` column, when present), and each of ``changes``, ``(iteration,
    label)`` (e.g. a change of the MMA settings, :func:`~flapshell.optimize.driver.settings_changes`).
    """
    it = np.asarray(conv["iteration"])
    fig = Figure(figsize=(6.5, 7.5))
    ax = fig.subplots(3, 1, sharex=True)
    key, ref, label = {"max-thrust": ("CT_ave", CT0, "$C_{T,ave}$"),
                       "min-power": ("CP_ave", CP0, "$C_{P,ave}$"),
                       "max-efficiency": ("eta", CT0 / CP0, r"$\eta$")}[problem]
    ax[0].plot(it, conv[key], "o-", ms=3, label=f"objective {label}")
    ax[0].axhline(ref, color="0.5", ls=":", label="baseline")
    ax[0].set_ylabel(label)
    ax[1].plot(it, conv["mass_ratio"], "s-", ms=3, label="mass / mass$_0$ (<= 1)")
    if problem in ("min-power", "max-efficiency"):
        ax[1].plot(it, conv["CT_ratio"], "^-", ms=3, label="$C_{T,ave}$ / $C_{T_0}$ (>= 1)")
    ax[1].axhline(1.0, color="k", lw=0.6)
    ax[1].set_ylabel("constraint ratio")
    kkt = np.asarray(conv["kkt"], dtype=float)
    finite = np.isfinite(kkt) & (kkt > 0)
    if finite.any():
        ax[2].semilogy(it[finite], kkt[finite], "o-", ms=3, label="KKT residual")
    stat = np.asarray(conv.get("stationarity", []), dtype=float)
    if stat.size == it.size and (shown := np.isfinite(stat) & (stat > 0)).any():
        ax[2].semilogy(it[shown], stat[shown], ".-", ms=2, lw=0.8,
                       label="KKT residual, best multipliers")
    viol = np.asarray(conv["max_violation"], dtype=float)
    pos = viol > 0
    if pos.any():
        ax[2].semilogy(it[pos], viol[pos], "x", label="max violation (scaled)")
    ax[2].set_ylabel("residual")
    ax[2].set_xlabel("MMA iteration")
    tol = np.asarray(conv.get("gradient_solver_tol", []), dtype=float)
    marks = [(it[k] - 0.5, f"solver tol {tol[k]:g}")  # the solver tolerance changed
             for k in np.flatnonzero(tol[1:] != tol[:-1]) + 1] + list(changes)
    for x, label in marks:
        for a in ax:
            a.axvline(x, color="C3", ls="--", lw=0.8)
        ax[2].annotate(label, (x, 0.95), color="C3", fontsize=7,
                       xycoords=("data", "axes fraction"), ha="right", va="top", rotation=90)
    for a in ax:
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8)
    if title:
        ax[0].set_title(title)
    _save(fig, path)


def plot_thickness_maps(mesh, designs: Mapping[str, np.ndarray], path: str | Path,
                        bounds_mm: tuple[float, float] | None = None, clamped=None,
                        title: str = "") -> None:
    """Element-wise thickness maps (mm) on the wing planform (paper Figs. 9, 12, 13, 15).

    mesh : :class:`flapshell.mesh.WingMesh`; designs : label -> (n_el,) thickness in m, one
    panel each, sharing one colour scale (``bounds_mm`` if given). Span (y) runs to the right
    from the root, chord (x) downwards from the leading edge; ``clamped`` node indices are
    marked.
    """
    plot_thickness_grid(mesh, [list(designs.items())], path, bounds_mm, [clamped], title)


def plot_thickness_grid(mesh, rows: Sequence[Sequence[tuple[str, np.ndarray | None]]], path: str | Path,
                        bounds_mm: tuple[float, float] | None = None, clamped: Sequence | None = None,
                        title: str = "") -> None:
    """Thickness maps (mm) in a grid on one colour scale: ``rows`` of ``(label, thickness in
    m)`` panels (a thickness of None leaves its panel empty, with the label), ``clamped[i]``
    the clamped node indices marked in row ``i`` (None: none). The scale is ``bounds_mm`` if
    given, else the designs' range. Each panel is drawn by :func:`draw_thickness_map`.
    """
    n_rows, n_cols = len(rows), max(len(r) for r in rows)
    clamped = list(clamped) if clamped is not None else [None] * n_rows
    if len(clamped) != n_rows:
        raise ValueError(f"clamped has {len(clamped)} entries for {n_rows} rows")
    fig = Figure(figsize=(5.2 * n_cols + 0.8, 3.0 * n_rows + 0.4), layout="constrained")
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    designs = [np.asarray(t, dtype=float) for r in rows for _, t in r if t is not None]
    if not designs:
        raise ValueError("plot_thickness_grid: no design to draw")
    if bounds_mm is None:
        all_mm = np.concatenate(designs) * 1e3
        bounds_mm = (float(all_mm.min()), float(all_mm.max()))
    vmin, vmax = bounds_mm
    pc = None
    for i, row in enumerate(rows):
        for j in range(n_cols):
            ax = axes[i, j]
            if j >= len(row):
                ax.set_axis_off()
                continue
            label, t = row[j]
            if t is None:
                ax.set_axis_off()
                ax.set_title(f"{label}: not run", fontsize=9)
                continue
            pc, _ = draw_thickness_map(ax, mesh, t, vmin, vmax, clamped[i])
            t_mm = np.asarray(t, dtype=float) * 1e3
            ax.set_title(f"{label}: {t_mm.min():.3g}-{t_mm.max():.3g} mm", fontsize=9)
    fig.colorbar(pc, ax=axes.ravel().tolist(), label="thickness (mm)", shrink=0.9)
    if title:
        fig.suptitle(title)
    _save(fig, path)


def draw_thickness_map(ax, mesh, thickness_m: np.ndarray, vmin: float, vmax: float, clamped=None,
                       legend: bool = True, fontsize: float | None = None):
    """Draw one thickness map (mm) on ``ax``, as :func:`plot_thickness_maps` does: span (y) to
    the right, chord (x) downwards, ``clamped`` nodes marked (``legend``: with a legend).
    Returns the map (its ``set_array`` takes another design in mm) and the line of the clamped
    nodes (None without them).
    """
    x, y = mesh.nodes[:, 0], mesh.nodes[:, 1]
    t_mm = np.asarray(thickness_m, dtype=float) * 1e3
    pc = ax.tripcolor(y * 1e3, x * 1e3, mesh.triangles, facecolors=t_mm, vmin=vmin, vmax=vmax,
                      cmap="viridis", edgecolors="0.3", linewidth=0.15)
    marks = None
    if clamped is not None and len(clamped):
        (marks,) = ax.plot(y[clamped] * 1e3, x[clamped] * 1e3, "rs", ms=3, label="clamped nodes")
        if legend:
            ax.legend(loc="lower right", fontsize=7)
    ax.set_aspect("equal")
    ax.invert_yaxis()  # leading edge at the top
    ax.set_xlabel("span y (mm)", fontsize=fontsize)
    ax.set_ylabel("chord x (mm)", fontsize=fontsize)
    return pc, marks


#: the frame of a thickness history: 4.0 x 2.4 in at 80 dpi = 320 x 192 pixels
HISTORY_FIGSIZE, HISTORY_DPI = (4.0, 2.4), 80


def animate_thickness_history(mesh, designs: Sequence[tuple[int, np.ndarray]], path: str | Path,
                              bounds_mm: tuple[float, float], clamped=None, title: str = "",
                              fps: float = animation.HISTORY_FPS) -> animation.AnimationInfo:
    """The thickness map over the MMA iterations: one frame per ``(iteration, thickness in
    m)`` of ``designs``, drawn by :func:`draw_thickness_map` on one colour scale
    (``bounds_mm``), small frames (320 x 192), written by
    :func:`flapshell.animation.write_animation` to ``path`` (suffix ``.mp4``, or ``.gif``
    without imageio-ffmpeg).
    """
    if not designs:
        raise ValueError("animate_thickness_history: no designs")
    fig = Figure(figsize=HISTORY_FIGSIZE, dpi=HISTORY_DPI)
    ax = fig.add_axes((0.14, 0.2, 0.66, 0.62))
    cax = fig.add_axes((0.84, 0.2, 0.03, 0.62))
    pc, marks = draw_thickness_map(ax, mesh, designs[0][1], *bounds_mm, clamped, legend=False, fontsize=7)
    ax.tick_params(labelsize=6)
    cb = fig.colorbar(pc, cax=cax)
    cb.set_label("thickness (mm)", fontsize=7)
    cb.ax.tick_params(labelsize=6)
    if title:
        fig.suptitle(title, fontsize=8, y=0.98)
    label = ax.set_title("", fontsize=7)
    blit = animation.Blit(fig, [pc] + ([marks] if marks is not None else []) + [label])
    last = designs[-1][0]

    def frames():
        for it, t in designs:
            t_mm = np.asarray(t, dtype=float) * 1e3
            pc.set_array(t_mm)
            label.set_text(f"iteration {it} of {last}: {t_mm.min():.3g}-{t_mm.max():.3g} mm")
            yield blit.frame()

    return animation.write_animation(frames(), path, fps)


def _arrow(ax, x: np.ndarray, y: np.ndarray, color) -> None:
    """An arrow along the curve where beta changes fastest (mid-stroke): the loop's direction."""
    if x.size < 2:
        return
    k = int(np.argmax(np.abs(np.diff(x)))) + 1
    ax.annotate("", xy=(x[k], y[k]), xytext=(x[k - 1], y[k - 1]),
                arrowprops=dict(arrowstyle="->", color=color, lw=1.5))


def plot_phase(runs: Mapping[str, Mapping], path: str | Path, title: str = "") -> None:
    """Time-periodic phase plots (paper Fig. 10): ``C_T`` and ``C_P`` against beta (deg).

    runs : label -> :func:`load_run` dict (or any dict with ``history`` and
    ``steps_per_cycle``); only the last cycle is drawn, closed, with an arrow for the
    direction of the loop.
    """
    fig = Figure(figsize=(10, 4))
    ax = fig.subplots(1, 2)
    for label, run in runs.items():
        h = last_cycle(run["history"], run["steps_per_cycle"])
        b = np.degrees(np.asarray(h["beta"]))
        style = _STYLES.get(label, {})
        for a, key in zip(ax, ("CT", "CP"), strict=True):
            v = np.asarray(h[key])
            line, = a.plot(np.append(b, b[0]), np.append(v, v[0]), label=label, **style)
            _arrow(a, b, v, line.get_color())
    for a, key in zip(ax, ("$C_T$", "$C_P$"), strict=True):
        a.set_xlabel(r"flapping angle $\beta$ (deg)")
        a.set_ylabel(key)
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    _save(fig, path)


def plot_tip_comparison(runs: Mapping[str, Mapping], path: str | Path, title: str = "") -> None:
    """Trailing-edge wingtip over the last cycle (paper Figs. 11, 14): deformational
    out-of-plane displacement ``w / c`` (left) and twist, the rotation about the spanwise body
    axis, in degrees (right), against t/T.
    """
    fig = Figure(figsize=(10, 4))
    ax = fig.subplots(1, 2)
    for label, run in runs.items():
        h = last_cycle(run["history"], run["steps_per_cycle"])
        t = np.asarray(h["t_over_T"])
        style = _STYLES.get(label, {})
        ax[0].plot(t, np.asarray(h["tip_w_m"]) / run["chord"], label=label, **style)
        ax[1].plot(t, np.degrees(np.asarray(h["tip_ry_rad"])), label=label, **style)
    ax[0].set_ylabel("w / c")
    ax[1].set_ylabel(r"twist $\theta_y$ (deg)")
    for a in ax:
        a.axhline(0.0, color="k", lw=0.5)
        a.set_xlabel("t / T")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    _save(fig, path)
