"""Triangulation (ensemble/lattice.py, kernels/lattice.py) against a fresh scipy Delaunay."""

import numpy as np
from scipy.spatial import Delaunay

from ensemble.lattice import repair, triangulate
from kernels.lattice import (
    delaunay_still_valid,
    edges_from_triangles,
    filter_bars,
    lattice_edges,
    lawson_flips,
)
from tests.naive import naive_lattice_edges


def _edge_set(tri_simplices):
    return {tuple(e) for e in edges_from_triangles(np.asarray(tri_simplices, dtype=np.int64))}


def test_validity_check_equals_rebuild_under_random_motion():
    """Kept while valid, the stored triangulation has exactly the edges of a fresh rebuild."""
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 20, size=(80, 2))
    tri = triangulate(pts[:, 0], pts[:, 1])
    checked = 0
    for _ in range(300):
        pts = pts + rng.normal(scale=0.004, size=pts.shape)
        x, y = pts[:, 0].copy(), pts[:, 1].copy()
        if delaunay_still_valid(np.column_stack([x, y]), tri.triangles, tri.quads, tri.hull, 1.0):
            stored = {(int(a), int(b)) for a, b in zip(tri.edge_i, tri.edge_j, strict=True)}
            assert stored == _edge_set(Delaunay(pts).simplices)
            checked += 1
        else:
            tri = triangulate(x, y)
    assert checked > 50  # the check is exercised, not just the rebuild


def test_invalid_after_a_flip_is_detected():
    # a convex quadrilateral whose diagonal must flip once one vertex moves in
    x = np.array([0.0, 2.0, 1.0, 1.0])
    y = np.array([0.0, 0.0, 1.5, -0.3])
    tri = triangulate(x, y)
    assert delaunay_still_valid(np.column_stack([x, y]), tri.triangles, tri.quads, tri.hull, 1.0)
    y2 = y.copy()
    y2[2] = 0.4  # now (0,0),(2,0),(1,0.4) circle contains (1,-0.3)? flip needed
    valid = delaunay_still_valid(np.column_stack([x, y2]), tri.triangles, tri.quads, tri.hull, 1.0)
    fresh = _edge_set(Delaunay(np.column_stack([x, y2])).simplices)
    stored = {(int(a), int(b)) for a, b in zip(tri.edge_i, tri.edge_j, strict=True)}
    assert valid == (fresh == stored)


def test_regular_lattice_and_collinear_and_tiny_inputs():
    # co-circular centres of a square lattice: Qhull triangulates, every cell split once
    gx, gy = np.meshgrid(np.arange(6.0), np.arange(5.0))
    tri = triangulate(gx.ravel(), gy.ravel())
    assert len(tri.triangles) == 2 * 5 * 4
    assert delaunay_still_valid(np.column_stack([gx.ravel(), gy.ravel()]), tri.triangles, tri.quads, tri.hull, 1.0)
    # a row: the chain of neighbours
    tri = triangulate(np.array([0.0, 3.0, 1.0, 2.0]), np.zeros(4))
    assert tri.always_rebuild
    assert {(int(a), int(b)) for a, b in zip(tri.edge_i, tri.edge_j, strict=True)} == {
        (0, 2), (2, 3), (1, 3)
    }
    # one and two particles
    assert len(triangulate(np.array([1.0]), np.array([1.0])).edge_i) == 0
    assert len(triangulate(np.array([1.0, 2.0]), np.array([1.0, 1.0])).edge_i) == 1


def test_filter_bars_cutoff():
    x = np.array([0.0, 2.0, 5.0])
    y = np.zeros(3)
    rp = np.array([1.0, 1.0, 1.0])
    ei = np.array([0, 1, 0])
    ej = np.array([1, 2, 2])
    keep = np.zeros(3, np.int64)
    # d = 2, 3, 5 against 1.5 * 2 = 3: only the first is strictly below
    assert filter_bars(np.column_stack([x, y]), rp, ei, ej, 1.5, keep) == 1 and keep[0] == 0
    assert filter_bars(np.column_stack([x, y]), rp, ei, ej, 2.0, keep) == 2


def test_every_centre_is_a_vertex_on_a_floor_row():
    """Equal disks on the floor are collinear; no centre may be left out of the lattice."""
    rng = np.random.default_rng(5)
    x = np.concatenate([np.arange(1.25, 40, 2.6), rng.uniform(0, 40, 60)])
    y = np.concatenate([np.full(len(np.arange(1.25, 40, 2.6)), 1.25), rng.uniform(3, 30, 60)])
    tri = triangulate(x, y)
    assert set(np.concatenate([tri.edge_i, tri.edge_j]).tolist()) == set(range(len(x)))


def _same_lattice(a, b):
    return (np.array_equal(a.edge_i, b.edge_i) and np.array_equal(a.edge_j, b.edge_j)
            and np.array_equal(a.perm, b.perm) and a.hb == b.hb)  # fmt: skip


def _rebuild(tri, pts):
    """As a compaction step does: keep ``tri`` while valid (None), else the repair (checked equal to
    Qhull's lattice and valid), or Qhull's where the repair declines. Returns (next, how)."""
    if delaunay_still_valid(pts, tri.triangles, tri.quads, tri.hull, 1.0):
        return tri, None
    fresh = triangulate(pts[:, 0].copy(), pts[:, 1].copy())
    new = repair(tri, pts, 1.0)
    if new is None:
        return fresh, "qhull"
    assert _same_lattice(new, fresh)
    assert set(new.hull.tolist()) == set(fresh.hull.tolist())
    assert delaunay_still_valid(pts, new.triangles, new.quads, new.hull, 1.0)
    return new, "flips"


def test_repair_by_flips_gives_qhulls_lattice_under_random_motion():
    """Each time the stored triangulation stops being Delaunay, flipping its edges gives exactly
    the edges and band ordering of a fresh Qhull triangulation, or declines (None) and Qhull runs.

    The packing-like cloud (a jittered grid, with a floor row and a wall column of centres held on
    one line, as supports hold them) moves by random steps of 0.5-3 % of the spacing."""
    rng = np.random.default_rng(11)
    gx, gy = np.meshgrid(np.arange(1.0, 12.0), np.arange(1.0, 10.0))
    pts = np.column_stack([gx.ravel(), gy.ravel()]) + rng.uniform(-0.3, 0.3, size=(99, 2))
    on_floor = pts[:, 1] < 1.5
    on_wall = pts[:, 0] < 1.5
    pts[on_floor, 1] = 0.7
    pts[on_wall, 0] = 0.7
    tri = triangulate(pts[:, 0].copy(), pts[:, 1].copy())
    repaired = declined = 0
    for _ in range(400):
        step = rng.normal(scale=rng.choice([0.005, 0.03]), size=pts.shape)
        step[on_floor, 1] = 0.0  # held on their lines, exactly collinear
        step[on_wall, 0] = 0.0
        pts = pts + step
        new, how = _rebuild(tri, pts)
        declined += how == "qhull"
        repaired += how == "flips"
        if how != "flips":
            tri = new
            continue
        # the neighbours stay consistent: t's k-th neighbour has t across the same two vertices
        for t in range(len(new.triangles)):
            for k in range(3):
                u = new.neighbors[t, k]
                if u >= 0:
                    edge = {new.triangles[t, (k + 1) % 3], new.triangles[t, (k + 2) % 3]}
                    assert edge <= set(new.triangles[u].tolist()) and t in new.neighbors[u]
        tri = new
    assert repaired > 100  # the flips are exercised, not only Qhull
    assert declined > 0  # and so is the hand-over (a centre crossing the hull, or a tie)


def test_repair_follows_centres_onto_and_off_the_floor_line():
    """Centres that reach the floor line are held on it exactly (as a support holds them), and
    some lift off again: the hull gains and loses vertices, and the repair still gives Qhull's
    lattice, or declines."""
    rng = np.random.default_rng(12)
    gx, gy = np.meshgrid(np.arange(1.0, 12.0), np.arange(1.0, 8.0))
    pts = np.column_stack([gx.ravel(), gy.ravel()]) + rng.uniform(-0.3, 0.3, size=(77, 2))
    floor = 0.85
    pts[pts[:, 1] < 1.0, 1] = floor
    tri = triangulate(pts[:, 0].copy(), pts[:, 1].copy())
    repaired = declined = joined = left = 0
    for _ in range(600):
        on = pts[:, 1] == floor
        step = rng.normal(scale=0.01, size=pts.shape)
        step[:, 1] -= 0.004  # a settling drift down onto the floor
        lift = on & (rng.random(len(pts)) < 0.02)
        step[on & ~lift, 1] = 0.0
        step[lift, 1] = np.abs(step[lift, 1]) + 0.005
        pts = pts + step
        pts[pts[:, 1] < floor, 1] = floor  # held on the line, exactly collinear
        new, how = _rebuild(tri, pts)
        declined += how == "qhull"
        if how == "flips":
            repaired += 1
            joined += len(set(new.hull.tolist()) - set(tri.hull.tolist()))
            left += len(set(tri.hull.tolist()) - set(new.hull.tolist()))
        tri = new
    assert repaired > 50 and joined > 5 and left > 5  # both hull changes are exercised


def test_flips_decline_what_they_cannot_repair():
    """A turned-over triangle and a co-circular tie go back to Qhull (-1); hulls that change are
    exercised by the two random-motion tests above."""
    # the circle through (0,0), (2,0), (1,1.5) has centre (1, 5/12) and radius 13/12: a fourth
    # vertex at (1,-1) lies outside it, so the diagonal is (0,0)-(2,0)
    x = np.array([0.0, 2.0, 1.0, 1.0])
    y = np.array([0.0, 0.0, 1.5, -1.0])
    tri = triangulate(x, y)

    def flips(xs, ys):
        return lawson_flips(np.column_stack([xs, ys]), tri.triangles.copy(), tri.neighbors.copy(),
                            tri.hull, 1.0, 10)  # fmt: skip

    assert flips(x, y) == 0  # already Delaunay
    y2 = y.copy()
    y2[3] = -0.3  # inside the circle now: one flip, to the diagonal (1,1.5)-(1,-0.3)
    assert flips(x, y2) == 1
    y3 = y.copy()
    y3[3] = 0.3  # above the diagonal: the bottom triangle turns over
    assert flips(x, y3) == -1
    y4 = y.copy()
    y4[3] = -2.0 / 3.0  # on the circle, up to round-off: a tie
    assert flips(x, y4) == -1


def test_lattice_edges_equal_the_numpy_twin():
    """Quads, hull loop and sorted edges of Qhull triangulations, compiled and in numpy, equal."""
    rng = np.random.default_rng(4)
    for n in (3, 4, 7, 60, 300):
        pts = rng.uniform(0, 10, size=(n, 2))
        tri = triangulate(pts[:, 0].copy(), pts[:, 1].copy())
        got = lattice_edges(tri.triangles, tri.neighbors, n)
        want = naive_lattice_edges(tri.triangles, tri.neighbors)
        for g, w in zip(got, want, strict=True):
            assert np.array_equal(g, w)
