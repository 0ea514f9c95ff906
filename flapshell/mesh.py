"""Structured wing mesh and the clamped-boundary cases (paper sections 4 and 5).

The wing is a flat rectangle in the body frame: x chordwise (leading edge x = 0, trailing edge
x = c), y spanwise (root y = 0, tip y = l), z normal. Node (i, j), with i = 0..n_chord
chordwise and j = 0..n_span spanwise, has index ``i * (n_span + 1) + j``. Each quad
(i, j) -> (i+1, j+1) is two triangles, counter-clockwise seen from +z; quad q = i * n_span + j
holds triangles 2q and 2q + 1. The vortex lattice uses the node grid, the shell the triangles:
one mesh serves both solvers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flapshell.config import CASES, ConfigError, WingConfig

CASE_DESCRIPTIONS = {
    1: "clamped along the whole root (y = 0)",
    2: "clamped along the first quarter-chord of the root (y = 0, x <= c/4)",
    3: "clamped along the whole leading edge (x = 0)",
    4: "clamped along the first quarter-length of the leading edge (x = 0, y <= l/4)",
}


@dataclass(frozen=True)
class WingMesh:
    """A structured triangle mesh of the wing in the body frame.

    nodes : (n_nodes, 3) m, undeformed body-frame coordinates.
    triangles : (n_tri, 3) int, node indices, counter-clockwise seen from +z.
    n_chord, n_span : panels chordwise and spanwise.
    chord, length : m.
    """

    nodes: np.ndarray
    triangles: np.ndarray
    n_chord: int
    n_span: int
    chord: float
    length: float

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return self.nodes.shape[0]

    @property
    def n_elements(self) -> int:
        """Number of triangles."""
        return self.triangles.shape[0]

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(n_chord + 1, n_span + 1): the node grid, chordwise first."""
        return (self.n_chord + 1, self.n_span + 1)

    def node_index(self, i: int, j: int) -> int:
        """Index of the node in chordwise row ``i`` and spanwise column ``j`` of the grid."""
        return i * (self.n_span + 1) + j

    def grid(self, points: np.ndarray) -> np.ndarray:
        """Reshape a (n_nodes, 3) array of nodal points into the (n_chord+1, n_span+1, 3) grid."""
        return np.asarray(points).reshape(self.n_chord + 1, self.n_span + 1, 3)

    def element_centroids(self) -> np.ndarray:
        """(n_tri, 3) m, centroids of the undeformed triangles."""
        return self.nodes[self.triangles].mean(axis=1)

    def element_areas(self) -> np.ndarray:
        """(n_tri,) m^2, areas of the undeformed triangles."""
        p = self.nodes[self.triangles]
        return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)

    @property
    def trailing_edge_tip_node(self) -> int:
        """Index of the trailing-edge wingtip node (x = c, y = l), the node of paper Fig. 5."""
        return self.node_index(self.n_chord, self.n_span)


def wing_mesh(wing: WingConfig) -> WingMesh:
    """Build the structured mesh of ``wing`` (paper: 16 x 8 quads, 17 x 9 nodes, 256 triangles)."""
    nc, ns = wing.n_chord, wing.n_span
    x = np.linspace(0.0, wing.chord, nc + 1)
    y = np.linspace(0.0, wing.length, ns + 1)
    X, Y = np.meshgrid(x, y, indexing="ij")  # (nc+1, ns+1)
    nodes = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    i, j = np.meshgrid(np.arange(nc), np.arange(ns), indexing="ij")
    a = (i * (ns + 1) + j).ravel()
    b = ((i + 1) * (ns + 1) + j).ravel()
    c = ((i + 1) * (ns + 1) + j + 1).ravel()
    d = (i * (ns + 1) + j + 1).ravel()
    tri = np.empty((2 * a.size, 3), dtype=np.int64)
    tri[0::2] = np.stack([a, b, c], axis=1)
    tri[1::2] = np.stack([a, c, d], axis=1)
    return WingMesh(nodes=nodes, triangles=tri, n_chord=nc, n_span=ns, chord=wing.chord, length=wing.length)


def clamped_nodes(mesh: WingMesh, case: int) -> np.ndarray:
    """Node indices clamped in the body frame for boundary-condition ``case`` (paper section 5).

    1: the whole root; 2: root nodes within a quarter-chord of the leading edge; 3: the whole
    leading edge; 4: leading-edge nodes within a quarter wing length of the root. A tolerance of
    1e-9 of the chord admits nodes that sit exactly on c/4 or l/4.
    """
    if isinstance(case, bool) or case not in CASES:
        raise ConfigError(f"case = {case!r} is not one of the boundary-condition cases {CASES}")
    x, y = mesh.nodes[:, 0], mesh.nodes[:, 1]
    tol = 1e-9 * mesh.chord
    root, le = np.abs(y) <= tol, np.abs(x) <= tol
    sel = {
        1: root,
        2: root & (x <= 0.25 * mesh.chord + tol),
        3: le,
        4: le & (y <= 0.25 * mesh.length + tol),
    }[case]
    return np.flatnonzero(sel)
