"""Triangulation checks and bar filtering (paper section 2.2.1, Fig. 4).

The lattice is the Delaunay triangulation of the particle centres, rebuilt every time step. A full
rebuild (Qhull, in :mod:`ensemble.lattice`) is only needed when the triangulation of the previous step
has stopped being Delaunay: by the Delaunay lemma a triangulation of the convex hull whose interior
edges are all locally Delaunay *is* the Delaunay triangulation. So each step first runs
:func:`delaunay_still_valid` (a few hundred orientation and in-circle predicates) and rebuilds only
when it fails; the bars of the step are then exactly those of a fresh triangulation (up to ties of
co-circular centres, where every triangulation is Delaunay).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from kernels._jit import compiled_only, kernel


@njit(cache=True, inline="always")
def orient2d(ax, ay, bx, by, cx, cy):
    """Twice the signed area of triangle (a, b, c): positive when counter-clockwise."""
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@njit(cache=True, inline="always")
def incircle(ax, ay, bx, by, cx, cy, dx, dy):
    """Positive when d lies inside the circle through the counter-clockwise triangle (a, b, c)."""
    adx = ax - dx
    ady = ay - dy
    bdx = bx - dx
    bdy = by - dy
    cdx = cx - dx
    cdy = cy - dy
    ad = adx * adx + ady * ady
    bd = bdx * bdx + bdy * bdy
    cd = cdx * cdx + cdy * cdy
    return (
        adx * (bdy * cd - bd * cdy)
        - ady * (bdx * cd - bd * cdx)
        + ad * (bdx * cdy - bdy * cdx)
    )


@compiled_only
def _covers_hull(pos, triangles, hull, tol_o, strict):
    """Is every triangle counter-clockwise and the hull convex, within ``tol_o``?

    Not ``strict`` (the check of :func:`delaunay_still_valid`): a triangle or a turn of the hull
    fails below ``-tol_o``. ``strict`` (:func:`lawson_flips`, which must not decide a tie): a
    triangle fails at or below ``+tol_o``, a turn too unless exactly 0 (centres on one wall line
    are exactly collinear, a support holding each at its radius from the wall, and Qhull keeps
    them all on the hull)."""
    for t in range(triangles.shape[0]):
        a = triangles[t, 0]
        b = triangles[t, 1]
        c = triangles[t, 2]
        o = orient2d(pos[a, 0], pos[a, 1], pos[b, 0], pos[b, 1], pos[c, 0], pos[c, 1])
        if (o <= tol_o) if strict else (o < -tol_o):
            return False
    nh = hull.shape[0]
    if nh >= 3:
        for k in range(nh):
            p = hull[(k - 1) % nh]
            v = hull[k]
            q = hull[(k + 1) % nh]
            turn = orient2d(pos[p, 0], pos[p, 1], pos[v, 0], pos[v, 1], pos[q, 0], pos[q, 1])
            if (turn != 0.0 and turn <= tol_o) if strict else (turn < -tol_o):
                return False
    return True


@kernel
def delaunay_still_valid(pos, triangles, quads, hull, scale):
    """Is the stored triangulation still the Delaunay triangulation of the moved centres?

    Parameters
    ----------
    pos : float64 array (n, 2)
        Current centres [mm].
    triangles : int64 array (m, 3)
        Counter-clockwise triangles of the last rebuild.
    quads : int64 array (q, 4)
        One row per interior edge: ``a, b, c, d`` with ``(a, b, c)`` counter-clockwise and ``d`` the
        vertex opposite the edge ``(a, b)`` in the neighbouring triangle.
    hull : int64 array (h,)
        The convex-hull vertices in counter-clockwise order.
    scale : float
        A length that sets the round-off tolerance of the predicates (the mean particle size).

    Returns
    -------
    bool
        False when a triangle has turned over, the hull has become concave, or an interior edge is no
        longer locally Delaunay (beyond a relative tolerance of 1e-10, so that co-circular ties of
        regular packings do not force rebuilds).
    """
    tol_o = 1e-10 * scale * scale
    tol_c = 1e-10 * scale * scale * scale * scale
    if not _covers_hull(pos, triangles, hull, tol_o, False):
        return False
    for e in range(quads.shape[0]):
        a = quads[e, 0]
        b = quads[e, 1]
        c = quads[e, 2]
        d = quads[e, 3]
        if incircle(pos[a, 0], pos[a, 1], pos[b, 0], pos[b, 1], pos[c, 0], pos[c, 1], pos[d, 0], pos[d, 1]) > tol_c:
            return False
    return True


@kernel
def filter_bars(pos, rp, edge_i, edge_j, cutoff, keep):
    """Keep the Delaunay edges shorter than ``cutoff * (Rp_i + Rp_j)`` (section 2.2.1: c = 1.5).

    ``pos`` is ``(n, D)``. Writes the kept edge indices into ``keep`` and returns how many there are.
    """
    n = 0
    for e in range(edge_i.shape[0]):
        i = edge_i[e]
        j = edge_j[e]
        s = 0.0
        for a in range(pos.shape[1]):
            da = pos[j, a] - pos[i, a]
            s += da * da
        lim = cutoff * (rp[i] + rp[j])
        if s < lim * lim:
            keep[n] = e
            n += 1
    return n


def edges_from_triangles(triangles: np.ndarray) -> np.ndarray:
    """Unique undirected edges (i < j) of a triangle list, sorted."""
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    e.sort(axis=1)
    return np.unique(e, axis=0)


@kernel
def brace_bars(pos, edge_i, edge_j, keep, nb, min_bracing, m, poor, kept):
    """Virtual bars for particles that the cut-off leaves without a lattice (section 3.3).

    Virtual bars are there to keep the lattice solvable (section 3.3). The cut-off of section 2.2.1
    can leave a particle in a large pore with one bar, or with bars nearly on one line: its
    stiffness across that line is then the virtual stiffness times the square of a small angle,
    and the Newton solve flings it across the lattice to satisfy the lengths of its bars (the
    mismatch of its neighbours' increments divided by that angle). A particle whose bar directions
    ``n`` give ``lambda_min(sum n n^T) < min_bracing * (number of bars)`` keeps all its Delaunay
    edges (the paper's widening of the cut-off on a mechanism, section 2.2.3, for that particle
    alone). The added bars are appended to ``keep[nb:]`` in edge order; they are virtual (longer
    than the cut-off), store no load, and are not counted as bars of the lattice. Returns the new
    number of bars. ``m`` (n, 3), ``poor`` (n,) and ``kept`` (edges,) are work arrays.
    """
    n = pos.shape[0]
    for i in range(n):
        m[i, 0] = 0.0
        m[i, 1] = 0.0
        m[i, 2] = 0.0
    for e in range(edge_i.shape[0]):
        kept[e] = False
    for k in range(nb):
        e = keep[k]
        kept[e] = True
        i = edge_i[e]
        j = edge_j[e]
        dx = pos[j, 0] - pos[i, 0]
        dy = pos[j, 1] - pos[i, 1]
        q = dx * dx + dy * dy
        if not q > 0.0:
            continue
        for p in (i, j):
            m[p, 0] += dx * dx / q
            m[p, 1] += dx * dy / q
            m[p, 2] += dy * dy / q
    any_poor = False
    for i in range(n):
        tr = m[i, 0] + m[i, 2]
        half = 0.5 * tr
        det = m[i, 0] * m[i, 2] - m[i, 1] * m[i, 1]
        lam = half - np.sqrt(max(half * half - det, 0.0))
        poor[i] = lam < min_bracing * tr or tr == 0.0
        any_poor = any_poor or poor[i]
    if not any_poor:
        return nb
    total = nb
    for e in range(edge_i.shape[0]):
        if not kept[e] and (poor[edge_i[e]] or poor[edge_j[e]]):
            keep[total] = e
            total += 1
    return total


@njit(cache=True, inline="always")
def _quad(triangles, neighbors, t, k, u):
    """The edge of triangle ``t`` opposite its vertex ``k``, with ``u`` across it, as the
    quadrilateral ``a, b, c, d`` (``(a, b, c)`` counter-clockwise, ``c`` that vertex, ``d`` the
    vertex of ``u`` off the edge), and ``d``'s index in ``u``."""
    c = triangles[t, k]
    a = triangles[t, (k + 1) % 3]
    b = triangles[t, (k + 2) % 3]
    lu = 0
    while neighbors[u, lu] != t:
        lu += 1
    return a, b, c, triangles[u, lu], lu


@njit(cache=True, inline="always")
def _set_triangle(triangles, neighbors, t, v0, v1, v2, n0, n1, n2):
    """Triangle ``t`` becomes ``(v0, v1, v2)``, with ``n_k`` across the edge opposite ``v_k``."""
    triangles[t, 0] = v0
    triangles[t, 1] = v1
    triangles[t, 2] = v2
    neighbors[t, 0] = n0
    neighbors[t, 1] = n1
    neighbors[t, 2] = n2


@njit(cache=True, inline="always")
def _repoint(neighbors, x, old, new):
    """Triangle ``x`` (none if negative) borders ``new`` where it bordered ``old``."""
    if x >= 0:
        for j in range(3):
            if neighbors[x, j] == old:
                neighbors[x, j] = new


@njit(cache=True, inline="always")
def _incircle_at(pos, a, b, c, d):
    """:func:`incircle` of the centres ``a, b, c, d``."""
    return incircle(pos[a, 0], pos[a, 1], pos[b, 0], pos[b, 1], pos[c, 0], pos[c, 1], pos[d, 0], pos[d, 1])


@kernel
def lawson_flips(pos, triangles, neighbors, hull, scale, max_flips):
    """Repair a triangulation whose edges have stopped being Delaunay by flipping them (Lawson 1977).

    By the Delaunay lemma (see the module's docstring) a triangulation of the convex hull whose
    interior edges are all locally Delaunay is the Delaunay triangulation, and flipping the edges
    that are not, one at a time, reaches it from any triangulation of the same hull (C. L. Lawson,
    "Software for C1 surface interpolation", 1977; de Berg et al., *Computational Geometry*, 3rd ed.,
    section 9.1). The centres move little between two rebuilds, so a few flips replace a Qhull
    triangulation of all of them. The predicates and their tolerances are those of
    :func:`delaunay_still_valid`, so the repaired triangulation passes it.

    Parameters
    ----------
    pos : float64 array (n, 2)
        Current centres [mm].
    triangles, neighbors : int64 arrays (m, 3), changed in place
        Counter-clockwise triangles, and for each the triangle across the edge opposite its
        vertex ``k`` (-1 on the hull), as Qhull gives them (:func:`ensemble.lattice.triangulate`).
    hull : int64 array (h,)
        The convex-hull vertices in counter-clockwise order (flips do not change the hull).
    scale : float
        The length of the predicates' round-off tolerance (the mean particle size).
    max_flips : int
        Give up after this many flips.

    Returns
    -------
    int
        The number of flips, or -1 when flips cannot give the one Delaunay triangulation that Qhull
        would: a triangle has turned over or the hull has become concave (the triangulation is no
        longer one of the hull), an edge to flip lies in a quadrilateral that is not convex, or
        ``max_flips`` were not enough; or the answer is a tie within the tolerances (a triangle
        flat, a turn of the hull near flat but not exactly, an edge co-circular), where every
        choice is Delaunay and Qhull's own round-off makes it. The arrays are then partly
        flipped, and the caller triangulates afresh: where the answer is unique the lattice is
        the one a Qhull rebuild gives (tests/test_lattice.py compares them).
    """
    tol_o = 1e-10 * scale * scale
    tol_c = 1e-10 * scale * scale * scale * scale
    m = triangles.shape[0]
    if not _covers_hull(pos, triangles, hull, tol_o, True):
        return -1
    # the slots (t, k) to check, each at most once in the stack: an edge seen from triangle t,
    # opposite its vertex k; a flip queues the four outer edges of its quadrilateral
    stack = np.empty(3 * m, dtype=np.int64)
    queued = np.ones(3 * m, dtype=np.bool_)
    for s in range(3 * m):
        stack[s] = 3 * m - 1 - s  # popped in the order of the triangles
    top = 3 * m
    flips = 0
    while top > 0:
        top -= 1
        s = stack[top]
        queued[s] = False
        t = s // 3
        k = s % 3
        u = neighbors[t, k]
        if u < 0:
            continue
        a, b, c, d, lu = _quad(triangles, neighbors, t, k, u)
        if _incircle_at(pos, a, b, c, d) <= tol_c:
            continue
        # (c, a, b) and (d, b, a) counter-clockwise: the quadrilateral c, a, d, b; the new diagonal
        # c-d makes (c, a, d) and (d, b, c), which must both be counter-clockwise
        if (orient2d(pos[c, 0], pos[c, 1], pos[a, 0], pos[a, 1], pos[d, 0], pos[d, 1]) <= tol_o
                or orient2d(pos[d, 0], pos[d, 1], pos[b, 0], pos[b, 1], pos[c, 0], pos[c, 1]) <= tol_o):  # fmt: skip
            return -1
        flips += 1
        if flips > max_flips:
            return -1
        n_bc = neighbors[t, (k + 1) % 3]  # across b-c, opposite a in t
        n_ca = neighbors[t, (k + 2) % 3]  # across c-a, opposite b in t
        n_ad = neighbors[u, (lu + 1) % 3]  # across a-d, opposite b in u
        n_db = neighbors[u, (lu + 2) % 3]  # across d-b, opposite a in u
        _set_triangle(triangles, neighbors, t, c, a, d, n_ad, u, n_ca)
        _set_triangle(triangles, neighbors, u, d, b, c, n_bc, t, n_db)
        _repoint(neighbors, n_ad, u, t)  # a-d now borders t
        _repoint(neighbors, n_bc, t, u)  # b-c now borders u
        for s2 in (3 * t, 3 * t + 2, 3 * u, 3 * u + 2):
            if not queued[s2]:
                queued[s2] = True
                stack[top] = s2
                top += 1
    for t in range(m):  # no tie left: every interior edge strictly Delaunay
        for k in range(3):
            u = neighbors[t, k]
            if u > t:
                a, b, c, d, lu = _quad(triangles, neighbors, t, k, u)
                if _incircle_at(pos, a, b, c, d) >= -tol_c:
                    return -1
    return flips


@kernel
def lattice_edges(triangles, neighbors, n):
    """The quadrilaterals, hull loop and sorted edges of counter-clockwise ``triangles`` and their
    ``neighbors`` (Qhull's convention) for :func:`delaunay_still_valid` and the bars.

    Returns ``quads`` (q, 4): each interior edge once, from its lower-numbered triangle, as
    ``a, b, c, d`` with ``(a, b, c)`` counter-clockwise and ``d`` across the edge; ``hull`` (h,):
    the hull vertices counter-clockwise from the first boundary edge, which runs ``a -> b`` in a
    counter-clockwise triangle; ``edge_i < edge_j`` (e,): every edge once, sorted by ``(i, j)``.
    """
    m = triangles.shape[0]
    nq = 0
    nh = 0
    for t in range(m):
        for k in range(3):
            u = neighbors[t, k]
            if u > t:
                nq += 1
            elif u < 0:
                nh += 1
    quads = np.empty((nq, 4), dtype=np.int64)
    start = np.empty(nh, dtype=np.int64)
    nxt = np.full(n, -1, dtype=np.int64)
    ne = nq + nh
    key = np.empty(ne, dtype=np.int64)
    q = 0
    h = 0
    for t in range(m):
        for k in range(3):
            u = neighbors[t, k]
            # the edge opposite vertex k runs from vertex k+1 to k+2: (a, b, c) counter-clockwise
            a = triangles[t, (k + 1) % 3]
            b = triangles[t, (k + 2) % 3]
            if u > t:
                quads[q, 0] = a
                quads[q, 1] = b
                quads[q, 2] = triangles[t, k]
                quads[q, 3] = triangles[u, 0] + triangles[u, 1] + triangles[u, 2] - a - b
                key[q] = min(a, b) * n + max(a, b)
                q += 1
            elif u < 0:
                start[h] = a
                nxt[a] = b
                key[nq + h] = min(a, b) * n + max(a, b)
                h += 1
    order = np.argsort(key)
    edge_i = np.empty(ne, dtype=np.int64)
    edge_j = np.empty(ne, dtype=np.int64)
    for e in range(ne):
        edge_i[e] = key[order[e]] // n
        edge_j[e] = key[order[e]] % n
    hull = np.empty(nh, dtype=np.int64)
    if nh == 0:
        return quads, hull, edge_i, edge_j
    hull[0] = start[0]
    cur = nxt[start[0]]
    size = 1
    while cur != start[0] and size < nh:
        hull[size] = cur
        size += 1
        cur = nxt[cur]
    return quads, hull[:size].copy(), edge_i, edge_j
