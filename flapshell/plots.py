"""Figures like the paper's: force histories (Fig. 4), wing and wake snapshots (Fig. 3).

Figures are drawn with Matplotlib's object API on an Agg canvas (no pyplot state, no
display needed) and saved as PNG.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection


def save_figure(fig: Figure, path: str | Path, dpi: int = 130) -> None:
    """Draw ``fig`` on an Agg canvas and save it as PNG at ``path``."""
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=dpi, bbox_inches="tight", format="png")


def downstroke_instants(t_over_T: np.ndarray, n: int = 4) -> list[int]:
    """Indices of ``n`` instants spread over the last complete downstroke (t/T in [k-1/4, k+1/4]).

    For the paper's motion (beta_m < 0) the downstroke runs from the top of the stroke at
    t/T = k - 1/4 to the bottom at k + 1/4 (Fig. 3 shows k = 1). Falls back to the last
    half cycle of the run when no complete downstroke exists.
    """
    t_end = float(t_over_T[-1])
    k = np.floor(t_end - 0.25)
    start, stop = (k - 0.25, k + 0.25) if k >= 1 else (max(t_end - 0.5, 0.0), t_end)
    targets = np.linspace(start, stop, n)
    return [int(np.argmin(np.abs(t_over_T - x))) for x in targets]


def plot_force_history(t_over_T: np.ndarray, series: dict[str, np.ndarray], path: str | Path,
                       marks: Sequence[int] = (), title: str = "") -> None:
    """Lift and thrust coefficient histories (paper Fig. 4); ``series`` maps label -> values."""
    fig = Figure(figsize=(7.5, 5.0))
    axes = fig.subplots(2, 1, sharex=True)
    for ax, key in zip(axes, ("CL", "CT"), strict=True):
        for label, values in series.items():
            if label.endswith(key):
                ax.plot(t_over_T, values, label=label)
        for m in marks:
            ax.axvline(t_over_T[m], color="0.7", lw=0.8, ls="--")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel({"CL": "$C_L$", "CT": "$C_T$"}[key])
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t / T")
    if title:
        axes[0].set_title(title)
    save_figure(fig, path)


def plot_wing_wake(snapshots: Sequence[dict], path: str | Path, title: str = "", max_rows: int = 25) -> None:
    """Wing and near wake at several instants (paper Fig. 3), wake coloured by ring circulation.

    Each snapshot: {"label": str, "wing": (nc+1, ns+1, 3), "wake": (n_rows+1, ns+1, 3) or None,
    "wake_gamma": (n_rows, ns)}; the mirror wing is drawn by reflection about the X-Z plane.
    Only the newest ``max_rows`` wake rows are drawn.
    """
    snapshots = [
        {**s, "wake": None if s["wake"] is None else s["wake"][: max_rows + 1],
         "wake_gamma": s["wake_gamma"][:max_rows]}
        for s in snapshots
    ]
    g_all = np.concatenate([s["wake_gamma"].ravel() for s in snapshots if s["wake_gamma"].size] or [np.zeros(1)])
    gmax = float(np.max(np.abs(g_all))) or 1.0
    fig = Figure(figsize=(11, 8))
    n = len(snapshots)
    cols = 2
    rows = int(np.ceil(n / cols))
    cmap = colormaps["coolwarm"]
    for k, snap in enumerate(snapshots):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        for sign in (1.0, -1.0):
            m = np.array([1.0, sign, 1.0])
            W = snap["wing"] * m
            quads = np.stack([W[:-1, :-1], W[:-1, 1:], W[1:, 1:], W[1:, :-1]], axis=2).reshape(-1, 4, 3)
            ax.add_collection3d(Poly3DCollection(quads, facecolor="0.55", edgecolor="k", linewidths=0.2))
            if snap["wake"] is not None and snap["wake_gamma"].size:
                G = snap["wake"] * m
                wq = np.stack([G[:-1, :-1], G[:-1, 1:], G[1:, 1:], G[1:, :-1]], axis=2).reshape(-1, 4, 3)
                colors = cmap(0.5 + 0.5 * snap["wake_gamma"].ravel() / gmax)
                ax.add_collection3d(Poly3DCollection(wq, facecolors=colors, edgecolor="none", alpha=0.8))
        pts = [snap["wing"].reshape(-1, 3)]
        if snap["wake"] is not None:
            pts.append(snap["wake"].reshape(-1, 3))
        P = np.concatenate(pts)
        span = np.abs(P[:, 1]).max()
        ax.set_xlim(P[:, 0].min(), P[:, 0].max())
        ax.set_ylim(-span, span)
        ax.set_zlim(-span, span)
        ax.set_box_aspect((max(float(np.ptp(P[:, 0])), 1e-9), 2 * span, 2 * span))
        ax.view_init(elev=25, azim=-125)
        ax.set_title(snap["label"], fontsize=9)
        ax.set_xlabel("X (m)", fontsize=7)
        ax.set_ylabel("Y (m)", fontsize=7)
        ax.set_zlabel("Z (m)", fontsize=7)
        ax.tick_params(labelsize=6)
    if title:
        fig.suptitle(f"{title}   (wake colour: ring circulation, |max| = {gmax:.3g} m$^2$/s)")
    save_figure(fig, path)


def plot_tip_history(t_over_T: np.ndarray, tip: np.ndarray, chord: float, path: str | Path,
                     title: str = "", series: dict[str, np.ndarray] | None = None) -> None:
    """Trailing-edge wingtip deformation (paper Fig. 5): u, v, w in chords and rotations in degrees.

    tip : (n, 6) body-frame displacements (m) and rotation-vector components (rad).
    ``series`` optionally adds more tip histories {label: (n, 6)} to compare (Fig. 11).
    """
    fig = Figure(figsize=(10, 4))
    ax = fig.subplots(1, 2)
    curves = {"": tip} if not series else series
    for label, tp in curves.items():
        for i, name in enumerate(("u", "v", "w")):
            ax[0].plot(t_over_T, tp[:, i] / chord, label=f"{label} {name}".strip())
        for i, name in enumerate((r"$\theta_x$", r"$\theta_y$", r"$\theta_z$")):
            ax[1].plot(t_over_T, np.degrees(tp[:, 3 + i]), label=f"{label} {name}".strip())
    ax[0].set_ylabel("displacement / chord")
    ax[1].set_ylabel("rotation (deg)")
    for a in ax:
        a.set_xlabel("t / T")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    save_figure(fig, path)


def plot_power_parts(t_over_T: np.ndarray, parts: dict[str, np.ndarray], path: str | Path, title: str = "") -> None:
    """Input power and its contributions (paper Fig. 6), as power coefficients."""
    fig = Figure(figsize=(7.5, 4))
    ax = fig.subplots()
    for label, values in parts.items():
        ax.plot(t_over_T, values, label=label)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("t / T")
    ax.set_ylabel("power coefficient")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    save_figure(fig, path)


def plot_gradient_maps(mesh, gradients: dict[str, np.ndarray], path: str | Path, clamped=None, title: str = "") -> None:
    """Element-wise design gradients on the wing planform (paper Fig. 7), one panel per function.

    mesh : :class:`flapshell.mesh.WingMesh`; gradients : name -> (n_el,) derivative per mm of
    thickness. Each panel has its own symmetric (diverging) colour scale, so the sign pattern
    reads as in the paper; span runs to the right from the root, the leading edge at the top.
    """
    n = max(len(gradients), 1)
    fig = Figure(figsize=(5.0 * n + 0.8, 3.4))
    axes = np.atleast_1d(fig.subplots(1, n, squeeze=False)[0])
    x, y = mesh.nodes[:, 0] * 1e3, mesh.nodes[:, 1] * 1e3
    for ax, (name, g) in zip(axes, gradients.items(), strict=True):
        g = np.asarray(g, dtype=float)
        lim = float(np.max(np.abs(g))) or 1.0
        pc = ax.tripcolor(y, x, mesh.triangles, facecolors=g, vmin=-lim, vmax=lim, cmap="RdBu_r",
                          edgecolors="0.4", linewidth=0.15)
        if clamped is not None and len(clamped):
            ax.plot(y[clamped], x[clamped], "ks", ms=3)
        ax.set_aspect("equal")
        ax.invert_yaxis()
        ax.set_xlabel("span y (mm)")
        ax.set_ylabel("chord x (mm)")
        ax.set_title(f"d {name} / d x (per mm)", fontsize=9)
        fig.colorbar(pc, ax=ax, shrink=0.8)
    if title:
        fig.suptitle(title)
    save_figure(fig, path)
