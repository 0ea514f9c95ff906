"""Vortex-ring lattice geometry from wing node positions (Katz & Plotkin, sections 12.3, 13.11).

The wing is a grid of panel corner nodes ``P`` of shape (n_chord + 1, n_span + 1, 3), chordwise
index first (leading edge row 0). Every relation here is linear in ``P`` or a smooth function
of it, so a deformed wing needs no change and velocities follow by the same linear maps.

* Ring corners: the leading segment of ring (i, j) lies on the quarter-chord line of panel
  (i, j); the trailing rings extend ``te_fraction`` of the last panel behind the trailing edge
  (a quarter panel by default, :data:`QUARTER_PANEL`). That row is where the newest wake row
  is shed (:func:`flapshell.aero.uvlm.advance_wake`).
* Collocation points: at the three-quarter chord, mid-span of each panel.
* Normals: cross product of the panel diagonals (unit).

Ring (i, j) has corners R[i, j] -> R[i, j+1] -> R[i+1, j+1] -> R[i+1, j] in the sense of its
circulation: clockwise seen from the normal side, so that the potential jump across the sheet
is phi(+n side) - phi(-n side) = +Gamma and positive Gamma lifts toward +n.

A lattice of rings is represented by its segments (adjacent rings share one): spanwise
segments R[i, j] -> R[i, j+1] first (row-major over (n_rows + 1) x n_cols), then chordwise
(streamwise) segments R[i, j] -> R[i+1, j] (row-major over n_rows x (n_cols + 1)).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np


def array_namespace(*arrays):
    """``jax.numpy`` if any argument is a JAX array (traced or concrete), else ``numpy``.

    The lattice and load relations are written once against this namespace, so that the
    forward solver runs them on NumPy arrays and the sensitivity code differentiates the same
    functions with JAX.
    """
    for x in arrays:
        if type(x).__module__.startswith("jax"):
            return jnp
    return np


@dataclass(frozen=True)
class PanelGeometry:
    """Lattice quantities of one wing configuration (all inertial frame, SI units).

    corners : (nc+1, ns+1, 3) ring corner points
    collocation : (nc, ns, 3) three-quarter-chord collocation points
    normals : (nc, ns, 3) unit normals
    areas : (nc, ns) panel areas
    tau_chord, tau_span : (nc, ns, 3) unit chordwise / spanwise panel directions
    d_chord, d_span : (nc, ns) panel chord and span lengths (mid-lines)
    """

    corners: np.ndarray
    collocation: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    tau_chord: np.ndarray
    tau_span: np.ndarray
    d_chord: np.ndarray
    d_span: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """(nc, ns): the panel grid, chordwise first."""
        return self.areas.shape


#: the trailing ring row a quarter of the last panel behind the trailing edge (the lattice's
#: quarter-chord rule continued; the default)
QUARTER_PANEL = 0.25


def ring_corners(P: np.ndarray, te_fraction: float = QUARTER_PANEL) -> np.ndarray:
    """(nc+1, ns+1, 3) ring corners: panel quarter-chord lines, the trailing row
    ``te_fraction`` of the last panel aft of the trailing edge, along its chord line (linear in P).
    """
    xp = array_namespace(P)
    inner = P[:-1] + 0.25 * (P[1:] - P[:-1])
    last = P[-1] + te_fraction * (P[-1] - P[-2])
    return xp.concatenate([inner, last[None]], axis=0)


def collocation_points(P: np.ndarray) -> np.ndarray:
    """(nc, ns, 3) points at three-quarter chord and mid-span of each panel (bilinear in P)."""
    Q = P[:-1] + 0.75 * (P[1:] - P[:-1])  # (nc, ns+1, 3)
    return 0.5 * (Q[:, :-1] + Q[:, 1:])


def panel_geometry(P: np.ndarray, te_fraction: float = QUARTER_PANEL) -> PanelGeometry:
    """All lattice quantities of the wing whose panel corner nodes are ``P`` (nc+1, ns+1, 3);
    ``te_fraction`` places the trailing ring row (:func:`ring_corners`).
    """
    xp = array_namespace(P)
    P = xp.asarray(P, dtype=float)
    if P.ndim != 3 or P.shape[2] != 3 or P.shape[0] < 2 or P.shape[1] < 2:
        raise ValueError(f"panel nodes must have shape (n_chord+1, n_span+1, 3), got {P.shape}")
    d1 = P[1:, 1:] - P[:-1, :-1]
    d2 = P[:-1, 1:] - P[1:, :-1]
    cr = xp.cross(d1, d2)
    norm = xp.linalg.norm(cr, axis=-1)
    normals = cr / norm[..., None]
    areas = 0.5 * norm
    lead_mid = 0.5 * (P[:-1, :-1] + P[:-1, 1:])
    trail_mid = 0.5 * (P[1:, :-1] + P[1:, 1:])
    inb_mid = 0.5 * (P[:-1, :-1] + P[1:, :-1])
    outb_mid = 0.5 * (P[:-1, 1:] + P[1:, 1:])
    tc = trail_mid - lead_mid
    ts = outb_mid - inb_mid
    d_chord = xp.linalg.norm(tc, axis=-1)
    d_span = xp.linalg.norm(ts, axis=-1)
    return PanelGeometry(
        corners=ring_corners(P, te_fraction),
        collocation=collocation_points(P),
        normals=normals,
        areas=areas,
        tau_chord=tc / d_chord[..., None],
        tau_span=ts / d_span[..., None],
        d_chord=d_chord,
        d_span=d_span,
    )


def lattice_segments(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segment end points (a, b), each (n_seg, 3), of the ring lattice on corner grid R (m+1, n+1, 3).

    n_seg = (m+1) n spanwise segments followed by m (n+1) chordwise segments.
    """
    xp = array_namespace(R)
    a_span = R[:, :-1].reshape(-1, 3)
    b_span = R[:, 1:].reshape(-1, 3)
    a_chord = R[:-1, :].reshape(-1, 3)
    b_chord = R[1:, :].reshape(-1, 3)
    return xp.concatenate([a_span, a_chord]), xp.concatenate([b_span, b_chord])


def n_spanwise_segments(m: int, n: int) -> int:
    """Number of spanwise segments of an m x n ring lattice (they come first in the ordering)."""
    return (m + 1) * n


def segment_strengths(g: np.ndarray) -> np.ndarray:
    """Net circulation (n_seg,) of each lattice segment from ring strengths g (m, n).

    Spanwise segment at corner row i: g[i, j] - g[i-1, j]; chordwise segment at column j:
    g[i, j-1] - g[i, j] (rings outside the lattice have zero strength).
    """
    xp = array_namespace(g)
    span = pad_zeros(g, 0, 1, 0, 0) - pad_zeros(g, 1, 0, 0, 0)
    chord = pad_zeros(g, 0, 0, 1, 0) - pad_zeros(g, 0, 0, 0, 1)
    return xp.concatenate([span.ravel(), chord.ravel()])


def pad_zeros(x, top: int, bottom: int, left: int, right: int):
    """``x`` (m, n, ...) with ``top``/``bottom`` zero rows and ``left``/``right`` zero columns
    added: ``numpy.pad`` with zeros on the first two axes, by concatenation (a fraction of
    numpy.pad's cost on the small arrays of a lattice). NumPy or JAX.
    """
    xp = array_namespace(x)
    if top or bottom:
        z = xp.zeros((1,) + x.shape[1:], dtype=x.dtype)
        x = xp.concatenate([z] * top + [x] + [z] * bottom, axis=0)
    if left or right:
        z = xp.zeros((x.shape[0], 1) + x.shape[2:], dtype=x.dtype)
        x = xp.concatenate([z] * left + [x] + [z] * right, axis=1)
    return x


def incidence_matrix(m: int, n: int) -> np.ndarray:
    """(n_seg, m n) matrix T with segment_strengths(g) = T @ g.ravel()."""
    eye = np.eye(m * n).reshape(m * n, m, n)
    return np.stack([segment_strengths(e) for e in eye], axis=1)
