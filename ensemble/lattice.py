"""Delaunay triangulation of the particle centres and the band ordering of the lattice (Fig. 4).

Called at the start of stage 2 and whenever :func:`kernels.lattice.delaunay_still_valid` says the
previous triangulation has stopped being Delaunay. Degenerate input must work (docs/robustness.md): Qhull's
default options for 2D (``Qbb Qc Qz Q12``) triangulate co-circular centres of regular packings, and
where they leave a centre out as "coplanar" the input is joggled (``QJ``) so every centre is in; fewer
than three centres, or all of them on a line, have no triangulation, and then every pair (up to
three centres) or the chain of neighbours along the line is the lattice, rebuilt every step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import reverse_cuthill_mckee
from scipy.spatial import Delaunay, QhullError

from kernels.lattice import lawson_flips

__all__ = ["Triangulation", "repair", "triangulate"]

# Flips allowed in a repair before Qhull takes over: a step moves each centre by a small fraction of
# its radius, so a repair flips a handful of edges, and a long run of flips means a triangulation far
# from the new one, which Qhull rebuilds in one call
MAX_REPAIR_FLIPS_PER_TRIANGLE = 1


@dataclass
class Triangulation:
    triangles: np.ndarray  # (m, 3) int64, counter-clockwise
    neighbors: np.ndarray  # (m, 3) int64: the triangle across the edge opposite each vertex, -1 on the hull
    quads: np.ndarray  # (q, 4) int64: interior edge (a, b), c opposite in one triangle, d in the other
    hull: np.ndarray  # (h,) int64, counter-clockwise hull loop
    edge_i: np.ndarray  # (e,) int64, i < j
    edge_j: np.ndarray
    perm: np.ndarray  # particle -> position in the band ordering
    hb: int  # half-bandwidth of the stiffness matrix in degrees of freedom
    always_rebuild: bool  # degenerate input: no triangulation to check, rebuild every step


def _band(n: int, ei: np.ndarray, ej: np.ndarray) -> tuple[np.ndarray, int]:
    if len(ei) == 0:
        return np.arange(n, dtype=np.int64), 1
    adj = coo_matrix((np.ones(len(ei)), (ei, ej)), shape=(n, n)).tocsr()
    adj = adj + adj.T
    order = reverse_cuthill_mckee(adj, symmetric_mode=True)
    perm = np.empty(n, dtype=np.int64)
    perm[order] = np.arange(n)
    hb = int(2 * np.max(np.abs(perm[ei] - perm[ej])) + 1)
    return perm, hb


def triangulate(x: np.ndarray, y: np.ndarray) -> Triangulation:
    """Delaunay triangulation of the centres, with the edge list and band ordering for the kernels."""
    n = len(x)
    pts = np.column_stack([x, y])
    empty3 = np.zeros((0, 3), dtype=np.int64)
    empty4 = np.zeros((0, 4), dtype=np.int64)
    tri = None
    if n >= 3:
        try:
            tri = Delaunay(pts)
            if len(tri.coplanar):
                # Qhull leaves out centres it finds degenerate (co-circular with a triangle within
                # round-off, common on the floor row of equal disks): joggle so every centre is a
                # vertex; the result is a Delaunay triangulation up to ties of those centres
                tri = Delaunay(pts, qhull_options="QJ Qbb")
        except QhullError:
            tri = None
    if tri is None or len(tri.simplices) == 0:
        if n <= 3:
            ii, jj = np.triu_indices(n, 1)
        else:  # collinear: chain of neighbours along the line
            axis = np.argmax(np.ptp(pts, axis=0))
            order = np.argsort(pts[:, axis], kind="stable")
            ii, jj = np.minimum(order[:-1], order[1:]), np.maximum(order[:-1], order[1:])
        ei, ej = ii.astype(np.int64), jj.astype(np.int64)
        perm, hb = _band(n, ei, ej)
        return Triangulation(empty3, empty3, empty4, np.zeros(0, np.int64), ei, ej, perm, hb, True)

    simp = tri.simplices.astype(np.int64)
    # make every triangle counter-clockwise
    a, b, c = simp[:, 0], simp[:, 1], simp[:, 2]
    o = (x[b] - x[a]) * (y[c] - y[a]) - (y[b] - y[a]) * (x[c] - x[a])
    cw = o < 0
    simp[cw] = simp[cw][:, [0, 2, 1]]
    nbrs = tri.neighbors.astype(np.int64)
    nbrs[cw] = nbrs[cw][:, [0, 2, 1]]
    return _from_triangles(n, simp, nbrs)


def repair(tri: Triangulation, pos: np.ndarray, scale: float) -> Triangulation | None:
    """The Delaunay triangulation of the moved centres ``pos`` (n, 2), by flipping the edges of
    ``tri`` that have stopped being Delaunay (:func:`kernels.lattice.lawson_flips`), or None where
    flips cannot give it (a triangle turned over, the hull changed, a degenerate flip): then
    :func:`triangulate` calls Qhull. In general position the Delaunay triangulation is unique, so
    the edges, and the band ordering built from them, are those Qhull would give; only the order
    of the triangles differs, which no result depends on."""
    if tri.always_rebuild:
        return None
    simp = tri.triangles.copy()
    nbrs = tri.neighbors.copy()
    flips = lawson_flips(pos, simp, nbrs, tri.hull, scale, MAX_REPAIR_FLIPS_PER_TRIANGLE * len(simp))
    if flips < 0:
        return None
    return _from_triangles(len(pos), simp, nbrs)


def _from_triangles(n: int, simp: np.ndarray, nbrs: np.ndarray) -> Triangulation:
    """The lattice of counter-clockwise triangles ``simp`` with their ``nbrs`` (Qhull's convention)."""
    m = len(simp)
    t_idx = np.repeat(np.arange(m, dtype=np.int64), 3)
    k_idx = np.tile(np.arange(3, dtype=np.int64), m)
    u_idx = nbrs.ravel()
    # the edge opposite vertex k of triangle t runs from vertex k+1 to k+2, so (a, b, c) with c the
    # vertex k stays counter-clockwise
    av = simp[t_idx, (k_idx + 1) % 3]
    bv = simp[t_idx, (k_idx + 2) % 3]
    cv = simp[t_idx, k_idx]
    inner = u_idx > t_idx  # each interior edge once, from its lower-numbered triangle
    u_in = u_idx[inner]
    dv = simp[u_in].sum(axis=1) - av[inner] - bv[inner]  # the vertex of u off the edge
    quads = np.column_stack([av[inner], bv[inner], cv[inner], dv]).astype(np.int64)
    boundary = u_idx == -1
    # boundary edges a -> b of counter-clockwise triangles run counter-clockwise round the hull
    hull = _hull_loop(av[boundary], bv[boundary])
    ei = np.concatenate([np.minimum(av[inner], bv[inner]), np.minimum(av[boundary], bv[boundary])])
    ej = np.concatenate([np.maximum(av[inner], bv[inner]), np.maximum(av[boundary], bv[boundary])])
    order = np.lexsort((ej, ei))
    ei, ej = ei[order].copy(), ej[order].copy()
    perm, hb = _band(n, ei, ej)
    return Triangulation(simp, nbrs, quads, hull, ei, ej, perm, hb, False)


def _hull_loop(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """The hull vertices in counter-clockwise order, from the directed boundary edges."""
    nxt = dict(zip(start.tolist(), end.tolist(), strict=True))
    first = int(start[0])
    loop = [first]
    cur = nxt[first]
    while cur != first and len(loop) <= len(start):
        loop.append(cur)
        cur = nxt[cur]
    return np.array(loop, dtype=np.int64)
