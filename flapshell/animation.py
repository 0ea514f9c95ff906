"""Animations: the last flapping cycle of a run, and a thickness map over the MMA iterations.

:func:`animate_cycle` draws one frame per time step of the last cycle of a run: the wing and
its mirror wing (reflected about the body's symmetry plane, the X-Z plane) at true scale,
deformed, coloured by the pressure jump or by the surface von Mises stress, the newest wake
rings coloured by their circulation, and beside them the C_T and C_L traces of the cycle with
a marker at the frame's time. :func:`write_animation` encodes frames (RGB arrays) as an MP4
(H.264, yuv420p) with imageio and the ffmpeg executable that imageio-ffmpeg ships (the
optional extra ``flapshell[animate]``) or, when that is not installed, as a GIF through Pillow
(which Matplotlib already needs). :func:`figure_frame` turns a Matplotlib figure into a frame,
for animations drawn elsewhere (:func:`flapshell.optimize.figures.animate_thickness_history`).

Frames are drawn with Matplotlib's object API on an Agg canvas (no pyplot state, no display),
at a fixed pixel size whose width and height are multiples of 16 (H.264 needs even sizes and
encodes macroblocks of 16 pixels). The colour scales are fixed over an animation (the
largest magnitude over its frames), and so are the axes, so that the pictures compare.
docs/animation.md has what is drawn, the options and the measured write times.
"""

from __future__ import annotations

import importlib.util
import logging
import time
import warnings
from collections.abc import Iterable, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from mpl_toolkits.mplot3d.art3d import Poly3DCollection
from PIL import Image

from flapshell.config import ConfigError

log = logging.getLogger(__name__)

#: the colourings of the wing that :func:`animate_cycle` draws (``--animate-color``)
COLORS = ("pressure", "von-mises")
#: frames per second of a cycle animation (a 50-step cycle plays in 2.5 s) and of a thickness history
CYCLE_FPS = 20
HISTORY_FPS = 4
#: the frame of a cycle animation: 8 x 4.4 in at 80 dpi = 640 x 352 pixels
CYCLE_FIGSIZE, CYCLE_DPI = (8.0, 4.4), 80
#: what a GIF fallback is reported with
GIF_NOTE = ("imageio-ffmpeg is not installed: the animation is a GIF (Pillow); "
            "pip install 'flapshell[animate]' for an MP4")


@dataclass(frozen=True)
class AnimationInfo:
    """What :func:`write_animation` wrote: the file's name (in its folder), its format ("mp4"
    or "gif"), the number of frames, the frame size (width, height) in pixels, the frame rate,
    the seconds spent drawing and encoding, and a note (the GIF fallback's, else empty).
    """

    file: str
    format: str
    frames: int
    size: tuple[int, int]
    fps: float
    write_time_s: float
    note: str = ""

    def record(self) -> dict:
        """The info as a JSON-ready dict (for a summary)."""
        d = asdict(self)
        d["size"] = list(self.size)
        return d


def check_color(color: str, name: str = "animate_color") -> str:
    """``color`` if it is one of :data:`COLORS`, else a :class:`~flapshell.config.ConfigError`
    (a ValueError) naming the parameter ``name`` and the allowed values.
    """
    if color not in COLORS:
        raise ConfigError(f"{name} = {color!r} is not one of {', '.join(map(repr, COLORS))}")
    return color


def mp4_available() -> bool:
    """Whether an MP4 can be written: imageio and imageio-ffmpeg with its ffmpeg executable."""
    if importlib.util.find_spec("imageio") is None or importlib.util.find_spec("imageio_ffmpeg") is None:
        return False
    import imageio_ffmpeg

    try:
        with _ffmpeg_child():  # the first call runs ``ffmpeg -version``
            imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError:  # the package without its binary (and no ffmpeg on the PATH)
        return False
    return True


@contextmanager
def _ffmpeg_child():
    """Silence JAX's warning that os.fork() was called from a process with threads: ffmpeg is
    started by fork + exec, and the child runs no Python before its exec.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        yield


def figure_frame(fig: Figure) -> np.ndarray:
    """The (height, width, 3) uint8 RGB picture of ``fig`` drawn on its Agg canvas, cropped to
    even width and height.
    """
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    return _even_rgb(canvas)


class Blit:
    """Frames of a figure of which only ``artists`` change: the rest is drawn once.

    The ``artists`` are marked animated (left out of a full draw), the figure is drawn once
    and its picture kept; :meth:`frame` restores that picture, draws the artists onto it in
    their order and returns the result as :func:`figure_frame` does. Drawing the static text
    (tick labels, colour bars) is most of the time of a full draw.
    """

    def __init__(self, fig: Figure, artists: Sequence):
        self.fig, self.artists = fig, list(artists)
        self.canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
        for a in self.artists:
            a.set_animated(True)
        self.canvas.draw()
        self.background = self.canvas.copy_from_bbox(fig.bbox)

    def frame(self) -> np.ndarray:
        """The picture with the artists as they are now: (h, w, 3) uint8, even h and w."""
        self.canvas.restore_region(self.background)
        for a in self.artists:
            self.fig.draw_artist(a)
        return _even_rgb(self.canvas)


def _even_rgb(canvas: FigureCanvasAgg) -> np.ndarray:
    rgb = np.asarray(canvas.buffer_rgba())[..., :3]
    h, w = rgb.shape[:2]
    return np.ascontiguousarray(rgb[: h - h % 2, : w - w % 2])


def write_animation(frames: Iterable[np.ndarray], path: str | Path, fps: float) -> AnimationInfo:
    """Encode ``frames`` ((h, w, 3) uint8 RGB arrays of one size) into ``path``.

    With imageio-ffmpeg (:func:`mp4_available`): an MP4 (H.264, yuv420p) at ``path`` with the
    suffix ``.mp4``; without it a looping GIF through Pillow with the suffix ``.gif`` (logged
    as a warning, and said in the returned note). ``frames`` may be a generator: an MP4 is
    streamed to the encoder frame by frame. The time counted includes drawing the frames
    when ``frames`` draws them lazily. Writes ``path`` directly: the caller writes into a
    temporary folder or name and moves it into place.
    """
    t0 = time.perf_counter()
    path = Path(path)
    mp4 = mp4_available()
    path = path.with_suffix(".mp4" if mp4 else ".gif")
    n, size = 0, None
    if mp4:
        import imageio.v2 as imageio

        # macro_block_size=2: even sizes are encoded as they are (the frames are cropped to even)
        with _ffmpeg_child(), imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                                 pixelformat="yuv420p", macro_block_size=2,
                                                 ffmpeg_log_level="error") as w:
            for frame in frames:
                size = _check_size(frame, size)
                w.append_data(frame)
                n += 1
    else:
        images = []
        for frame in frames:
            size = _check_size(frame, size)
            images.append(Image.fromarray(frame))
        if images:
            # Pillow merges a frame identical to the one before into it (a longer duration):
            # the callers' frames always differ (a moving marker, an iteration number)
            images[0].save(path, format="GIF", save_all=True, append_images=images[1:],
                           duration=max(int(round(1000.0 / fps)), 20), loop=0)
        n = len(images)
        log.warning("%s (%s)", GIF_NOTE, path.name)
    if n == 0:
        raise ValueError("write_animation: no frames")
    return AnimationInfo(file=path.name, format="mp4" if mp4 else "gif", frames=n, size=size, fps=float(fps),
                         write_time_s=time.perf_counter() - t0, note="" if mp4 else GIF_NOTE)


def _check_size(frame: np.ndarray, size: tuple[int, int] | None) -> tuple[int, int]:
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"a frame must be an (h, w, 3) uint8 array, got {frame.shape} {frame.dtype}")
    this = (int(frame.shape[1]), int(frame.shape[0]))
    if size is not None and this != size:
        raise ValueError(f"frames differ in size: {this} after {size}")
    return this


def _quads(G: np.ndarray) -> np.ndarray:
    """(n_rows * n_cols, 4, 3) quadrilaterals of a (n_rows + 1, n_cols + 1, 3) grid."""
    return np.stack([G[:-1, :-1], G[:-1, 1:], G[1:, 1:], G[1:, :-1]], axis=2).reshape(-1, 4, 3)


def _limit_wake(frame: Mapping, max_rows: int | None) -> tuple[np.ndarray | None, np.ndarray]:
    wake, gamma = frame.get("wake"), np.asarray(frame.get("wake_gamma", np.zeros((0, 0))))
    if wake is None or gamma.size == 0:
        return None, np.zeros((0, 0))
    if max_rows is not None:
        wake, gamma = wake[: max_rows + 1], gamma[:max_rows]
    return np.asarray(wake), gamma


def animate_cycle(folder: str | Path, triangles: np.ndarray, frames: Sequence[Mapping],
                  traces: Mapping[str, np.ndarray], color: str = "pressure", title: str = "",
                  max_wake_rows: int | None = None, fps: float = CYCLE_FPS,
                  name: str = "animation") -> AnimationInfo:
    """Write the animation of a cycle, one frame per entry of ``frames``, to ``folder/name.mp4``
    (``name.gif`` without imageio-ffmpeg, :func:`write_animation`).

    Parameters
    ----------
    folder : the (temporary) results folder to write into.
    triangles : (n_tri, 3) node indices of the wing's triangles (:attr:`flapshell.mesh.WingMesh.triangles`).
    frames : per step {"t": s, "points": (n_nodes, 3) inertial wing nodes (m), "values":
        (n_tri,) colour of each triangle (Pa), "wake": (n_rows + 1, ns + 1, 3) or None,
        "wake_gamma": (n_rows, ns) ring circulation (m^2/s)}; the newest wake row first (as
        the wake's ``grid`` gives it).
    traces : {"t_over_T", "CT", "CL"}: (n,) the cycle's coefficient histories, one value per frame.
    color : "pressure" (the pressure jump, a diverging scale symmetric about 0) or
        "von-mises" (the surface von Mises stress, MPa from 0).
    max_wake_rows : the newest wake rows drawn (None: all).

    Returns the :class:`AnimationInfo`. The mirror wing and its wake are the reflections
    y -> -y of the wing and its wake.
    """
    check_color(color, "color")
    if not frames:
        raise ValueError("animate_cycle: no frames")
    t_over_T = np.asarray(traces["t_over_T"], float)
    if t_over_T.size != len(frames):
        raise ValueError(f"traces have {t_over_T.size} values for {len(frames)} frames")
    triangles = np.asarray(triangles)
    tri_idx = np.concatenate([triangles, triangles[:, 2:]], axis=1)  # a triangle as a degenerate quad
    wakes = [_limit_wake(f, max_wake_rows) for f in frames]

    # Fixed colour scales and axes over the whole animation.
    values = [np.asarray(f["values"], float) for f in frames]
    vmax = max(float(np.max(np.abs(v))) for v in values) or 1.0
    if color == "pressure":
        wing_norm, wing_cmap, scale, wing_label = Normalize(-vmax, vmax), colormaps["PuOr_r"], 1.0, r"$\Delta p$ (Pa)"
    else:
        wing_norm, wing_cmap, scale = Normalize(0.0, vmax * 1e-6), colormaps["inferno"], 1e-6
        wing_label = "von Mises (MPa)"
    gmax = max([float(np.max(np.abs(g))) for _, g in wakes if g.size] or [0.0]) or 1.0
    wake_cmap = colormaps["coolwarm"]
    pts = [np.asarray(f["points"], float) for f in frames] + [w.reshape(-1, 3) for w, _ in wakes if w is not None]
    P = np.concatenate(pts)
    xlo, xhi = float(P[:, 0].min()), float(P[:, 0].max())
    ymax = float(np.abs(P[:, 1]).max())
    zlo, zhi = float(P[:, 2].min()), float(P[:, 2].max())
    pad = 0.02 * max(xhi - xlo, 2 * ymax, zhi - zlo)
    xlo, xhi, ymax, zlo, zhi = xlo - pad, xhi + pad, ymax + pad, zlo - pad, zhi + pad

    fig = Figure(figsize=CYCLE_FIGSIZE, dpi=CYCLE_DPI)
    FigureCanvasAgg(fig)
    ax3 = fig.add_axes((0.0, 0.17, 0.62, 0.76), projection="3d")
    ax3.set_xlim(xlo, xhi)
    ax3.set_ylim(-ymax, ymax)
    ax3.set_zlim(zlo, zhi)
    ax3.set_box_aspect((xhi - xlo, 2 * ymax, zhi - zlo), zoom=1.2)  # true scale
    ax3.view_init(elev=25, azim=-125)
    ax3.set_xlabel("X (m)", fontsize=7, labelpad=-4)
    ax3.set_ylabel("Y (m)", fontsize=7, labelpad=-4)
    ax3.set_zlabel("Z (m)", fontsize=7, labelpad=-4)
    ax3.tick_params(labelsize=5, pad=-2)
    for axis in (ax3.xaxis, ax3.yaxis, ax3.zaxis):
        axis.set_major_locator(MaxNLocator(3))
    cax = fig.add_axes((0.08, 0.12, 0.46, 0.025))
    cb = fig.colorbar(ScalarMappable(norm=wing_norm, cmap=wing_cmap), cax=cax, orientation="horizontal")
    cb.set_label(f"wing: {wing_label};  wake (blue-red): circulation, |max| {gmax:.3g} m$^2$/s", fontsize=7)
    cb.ax.tick_params(labelsize=6)
    axc = fig.subplots(2, 1, sharex=True, gridspec_kw=dict(left=0.69, right=0.98, top=0.86, bottom=0.12,
                                                            hspace=0.15))
    markers = []
    for ax, key, label in zip(axc, ("CT", "CL"), ("$C_T$", "$C_L$"), strict=True):
        v = np.asarray(traces[key], float)
        ax.plot(t_over_T, v, color="C0" if key == "CT" else "C1", lw=1.2)
        ax.axhline(0.0, color="k", lw=0.5)
        (m,) = ax.plot(t_over_T[:1], v[:1], "o", color="C3", ms=5)
        markers.append((m, v))
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=6)
    axc[-1].set_xlabel("t / T", fontsize=8)
    clock = fig.text(0.69, 0.93, "", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9, x=0.33, y=0.98)

    mirror = np.array([1.0, -1.0, 1.0])
    edge_wing = np.array([0.0, 0.0, 0.0, 0.35])
    edge_none = np.zeros(4)

    blit = Blit(fig, [ax3, clock] + [m for m, _ in markers])

    def draw():
        coll = None
        for k, f in enumerate(frames):
            if coll is not None:
                coll.remove()
            X = np.asarray(f["points"], float)
            faces = [X[tri_idx]]
            fc = [wing_cmap(wing_norm(values[k] * scale))]
            ec = [np.tile(edge_wing, (len(tri_idx), 1))]
            wake, gamma = wakes[k]
            if wake is not None:
                faces.append(_quads(wake))
                wc = wake_cmap(0.5 + 0.5 * gamma.ravel() / gmax)
                wc[:, 3] = 0.6
                fc.append(wc)
                ec.append(np.tile(edge_none, (len(wc), 1)))
            faces = np.concatenate(faces)
            fc, ec = np.concatenate(fc), np.concatenate(ec)
            # One collection for both wings and wakes: Matplotlib orders the faces of a collection
            # by depth, not those of different collections.
            coll = Poly3DCollection(np.concatenate([faces, faces * mirror]), facecolors=np.concatenate([fc, fc]),
                                    edgecolors=np.concatenate([ec, ec]), linewidths=0.15)
            ax3.add_collection3d(coll)
            for m, v in markers:
                m.set_data(t_over_T[k: k + 1], v[k: k + 1])
            clock.set_text(f"t = {float(f['t']) * 1e3:.2f} ms,  t/T = {t_over_T[k]:.3f}")
            yield blit.frame()

    return write_animation(draw(), Path(folder) / f"{name}.mp4", fps)
