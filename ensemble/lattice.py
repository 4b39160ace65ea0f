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

from kernels.lattice import lattice_edges, lawson_flips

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
    mended = _mend_hull(tri, pos, 1e-10 * scale * scale)
    if mended is None:
        return None
    simp, nbrs, hull = mended
    flips = lawson_flips(pos, simp, nbrs, hull, scale, MAX_REPAIR_FLIPS_PER_TRIANGLE * len(simp))
    if flips < 0:
        return None
    return _from_triangles(len(pos), simp, nbrs)


def _orient(pos, a, b, c):
    """kernels.lattice.orient2d of index arrays, in the same order of operations."""
    return (pos[b, 0] - pos[a, 0]) * (pos[c, 1] - pos[a, 1]) - (pos[b, 1] - pos[a, 1]) * (pos[c, 0] - pos[a, 0])


def _mend_hull(tri: Triangulation, pos: np.ndarray, tol_o: float):
    """Copies of ``tri``'s triangles, neighbours and hull with the hull brought up to date, or None.

    A support holds a centre at exactly its radius from a wall, so the centres on one wall line are
    exactly collinear, and Qhull puts them all on the hull. A centre that reaches the line inside a
    hull edge ``a -> b`` leaves its triangle with that edge flat (orientation exactly 0): the
    triangle goes and the centre joins the hull between ``a`` and ``b``. A hull centre ``v`` that
    moves inward (a turn of the hull below ``-tol_o``) leaves the hull: the triangle of its two
    hull neighbours and itself fills the notch. Anything else that is flat or near-flat is left to
    :func:`kernels.lattice.lawson_flips`, which declines it (a tie), as it declines a hull that is
    still not convex."""
    simp, nbrs, hull = tri.triangles.copy(), tri.neighbors.copy(), tri.hull
    o = _orient(pos, simp[:, 0], simp[:, 1], simp[:, 2])
    flat = np.flatnonzero(o == 0.0)
    turn = _orient(pos, np.roll(hull, 1), hull, np.roll(hull, -1))
    inward = hull[turn < -tol_o].tolist()
    if len(flat) == 0 and len(inward) == 0:
        return simp, nbrs, hull.copy()
    hull = hull.tolist()  # a short list: the hull's centres
    gone = []
    for t in flat.tolist():
        # the flat vertex k of t lies on the edge opposite it, which must be on the hull
        ks = np.flatnonzero(nbrs[t] < 0)
        if len(ks) != 1:
            return None
        k = int(ks[0])
        c, a, b = int(simp[t, k]), int(simp[t, (k + 1) % 3]), int(simp[t, (k + 2) % 3])
        at = hull.index(a)
        if hull[(at + 1) % len(hull)] != b or np.dot(pos[a] - pos[c], pos[b] - pos[c]) >= 0.0:
            return None  # not a hull edge, or c not strictly between its ends
        for j in ((k + 1) % 3, (k + 2) % 3):  # the two edges at c become hull edges
            u = nbrs[t, j]
            if u >= 0:
                nbrs[u, nbrs[u] == t] = -1
        gone.append(t)
        hull.insert(at + 1, c)
    for v in inward:
        at = hull.index(v)
        p, q = hull[at - 1], hull[(at + 1) % len(hull)]
        if not _orient(pos, p, q, v) > tol_o:
            return None
        # the triangles of the hull edges p -> v and v -> q, among those of v
        around = [t for t in np.flatnonzero((simp == v).any(axis=1)).tolist() if t not in gone]
        t1 = _with_hull_edge(simp, nbrs, around, p, v)
        t2 = _with_hull_edge(simp, nbrs, around, v, q)
        if t1 is None or t2 is None:
            return None
        new = len(simp)
        nbrs[t1[0], t1[1]] = new
        nbrs[t2[0], t2[1]] = new
        # opposite p: q-v (t2), opposite q: v-p (t1), opposite v: the hull
        simp = np.vstack([simp, np.array([[p, q, v]], dtype=np.int64)])
        nbrs = np.vstack([nbrs, np.array([[t2[0], t1[0], -1]], dtype=np.int64)])
        hull.pop(at)
    if gone:
        keep = np.ones(len(simp), dtype=bool)
        keep[gone] = False
        new_index = np.cumsum(keep) - 1
        simp = simp[keep]
        nbrs = nbrs[keep]
        nbrs = np.where(nbrs >= 0, new_index[np.maximum(nbrs, 0)], -1)
    return simp, nbrs, np.array(hull, dtype=np.int64)


def _with_hull_edge(simp, nbrs, candidates, x, y):
    """The triangle of ``candidates`` with the hull edge ``x -> y`` (counter-clockwise, nothing
    across), and the slot of that edge: ``(t, k)``, or None."""
    for t in candidates:
        for k in range(3):
            if simp[t, (k + 1) % 3] == x and simp[t, (k + 2) % 3] == y and nbrs[t, k] < 0:
                return t, k
    return None


def _from_triangles(n: int, simp: np.ndarray, nbrs: np.ndarray) -> Triangulation:
    """The lattice of counter-clockwise triangles ``simp`` with their ``nbrs`` (Qhull's convention)."""
    quads, hull, ei, ej = lattice_edges(simp, nbrs, n)
    perm, hb = _band(n, ei, ej)
    return Triangulation(simp, nbrs, quads, hull, ei, ej, perm, hb, False)
