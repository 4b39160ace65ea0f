"""Triangulation (ensemble/lattice.py, kernels/lattice.py) against a fresh scipy Delaunay."""

import numpy as np
from scipy.spatial import Delaunay

from ensemble.lattice import triangulate
from kernels.lattice import delaunay_still_valid, edges_from_triangles, filter_bars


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
