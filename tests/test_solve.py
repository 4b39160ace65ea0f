"""Profile Cholesky (kernels/solve.py) against dense numpy.linalg on random SPD band matrices.

The matrices have the lattice's layout: two degrees of freedom per node, nodes coupled up to ``m``
apart in the band order (half-band ``hb = 2 m + 1`` degrees of freedom), rows of unequal profile.
"""

import numpy as np
import pytest

from kernels.solve import PIVOT_RTOL, band_cholesky, band_solve


def _to_band(A, hb):
    n = len(A)
    ab = np.zeros((n, hb + 1))
    for i in range(n):
        for k in range(min(i, hb) + 1):
            ab[i, hb - k] = A[i, i - k]
    return ab


def _random_lattice_spd(nodes, m, rng, ratio=1.0, density=0.5):
    """SPD, 2 x 2 blocks, node couplings drawn at random within ``m`` of each other (a profile)."""
    n = 2 * nodes
    A = np.zeros((n, n))
    for a in range(nodes):
        for b in range(max(0, a - m), a):
            if rng.random() < density:  # a bar between nodes a and b: k n n^T
                t = rng.uniform(0, np.pi)
                v = np.array([np.cos(t), np.sin(t)])
                blk = np.exp(rng.normal()) * np.outer(v, v)
                for r, c, sg in ((a, a, 1), (b, b, 1), (a, b, -1), (b, a, -1)):
                    A[2 * r : 2 * r + 2, 2 * c : 2 * c + 2] += sg * blk
    A += 0.1 * np.eye(n)  # supports: positive definite
    if ratio != 1.0:
        s = np.exp(rng.uniform(0, np.log(ratio), n))
        A = A * np.sqrt(np.outer(s, s))
    return A


@pytest.mark.parametrize("nodes,m", [(1, 0), (3, 1), (15, 2), (30, 5), (40, 12)])
def test_factor_and_solve_match_dense(nodes, m):
    rng = np.random.default_rng(nodes)
    n, hb = 2 * nodes, 2 * m + 1
    A = _random_lattice_spd(nodes, m, rng)
    ab = _to_band(A, hb)
    first = np.zeros(n, np.int64)
    assert band_cholesky(ab, n, hb, PIVOT_RTOL, first) == -1
    L = np.linalg.cholesky(A)
    # the factor of a well conditioned matrix (shift 0.1 against O(1) bar stiffnesses):
    # entries agree to round-off; every entry of L left of a row's profile is zero
    for i in range(n):
        assert np.all(L[i, : first[i]] == 0.0) or np.abs(L[i, : first[i]]).max() < 1e-12
        for j in range(max(first[i], i - hb), i + 1):
            assert ab[i, hb - (i - j)] == pytest.approx(L[i, j], rel=1e-9, abs=1e-11)
    b = rng.normal(size=n)
    x = b.copy()
    band_solve(ab, n, hb, x, first)
    # round-off with margin: the condition number is below ~1e3
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)


def test_stiffness_ratio_1e9():
    """Row scales spread over nine decades (core : virtual 1e9): the solve stays accurate."""
    rng = np.random.default_rng(7)
    nodes, m = 20, 3
    n, hb = 2 * nodes, 2 * m + 1
    A = _random_lattice_spd(nodes, m, rng, ratio=1e9)
    ab = _to_band(A, hb)
    first = np.zeros(n, np.int64)
    assert band_cholesky(ab, n, hb, PIVOT_RTOL, first) == -1
    b = A @ rng.normal(size=n)
    x = b.copy()
    band_solve(ab, n, hb, x, first)
    # symmetric diagonal scaling leaves the scaled condition number small, so the backward error is
    # at round-off: compare residuals relative to |A||x|
    r = A @ x - b
    assert np.linalg.norm(r) <= 1e-10 * np.linalg.norm(A) * np.linalg.norm(x)


def test_flags_mechanism():
    """A matrix with a zero-stiffness degree of freedom is reported singular at that row."""
    A = np.diag([2.0, 1.0, 0.0, 3.0])
    A[0, 1] = A[1, 0] = 0.5
    first = np.zeros(4, np.int64)
    assert band_cholesky(_to_band(A, 3), 4, 3, PIVOT_RTOL, first) == 2
    # the y row repeats the x row (a rank-deficient pair)
    A = np.array([[1.0, 1.0], [1.0, 1.0]])
    assert band_cholesky(_to_band(A, 1), 2, 1, PIVOT_RTOL, first) == 1
    # a mechanism in the second row of a pair, with a coupling to the row before
    A = _random_lattice_spd(4, 1, np.random.default_rng(3))
    A[5, :] = A[4, :] * 2.0
    A[:, 5] = A[:, 4] * 2.0  # y of node 2 moves with x of node 2: singular
    assert band_cholesky(_to_band(A, 3), 8, 3, PIVOT_RTOL, np.zeros(8, np.int64)) == 5


def test_refuses_a_layout_it_does_not_handle():
    first = np.zeros(4, np.int64)
    with pytest.raises(ValueError, match="even"):
        band_cholesky(np.ones((3, 2)), 3, 1, PIVOT_RTOL, first)
    with pytest.raises(ValueError, match="even"):
        band_cholesky(np.ones((4, 3)), 4, 2, PIVOT_RTOL, first)
    A = np.eye(4) * 4.0
    A[2, 1] = A[1, 2] = 1.0  # hb = 1 would split particle pairs: x of 1 coupled to y of 0 only
    with pytest.raises(ValueError, match="two dofs"):
        band_cholesky(_to_band(A, 1), 4, 1, PIVOT_RTOL, first)


def _random_block_spd(nodes, m, dim, rng, density=0.5):
    """SPD with ``dim x dim`` blocks k n n^T (a lattice in ``dim`` dimensions) plus supports."""
    n = dim * nodes
    A = np.zeros((n, n))
    for a in range(nodes):
        for b in range(max(0, a - m), a):
            if rng.random() < density:
                v = rng.normal(size=dim)
                v /= np.linalg.norm(v)
                blk = np.exp(rng.normal()) * np.outer(v, v)
                for r, c, sg in ((a, a, 1), (b, b, 1), (a, b, -1), (b, a, -1)):
                    A[dim * r : dim * r + dim, dim * c : dim * c + dim] += sg * blk
    return A + 0.1 * np.eye(n)


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("nodes,m", [(1, 0), (7, 2), (25, 6)])
def test_dim_blocks_match_dense(dim, nodes, m):
    """The profile Cholesky in dim x dim blocks (the general kernel for dim != 2, the 2 x 2
    register kernel for dim = 2) solves like numpy on lattice matrices of 1, 2 and 3 dofs a node."""
    rng = np.random.default_rng(10 * dim + nodes)
    n, hb = dim * nodes, dim * m + dim - 1
    A = _random_block_spd(nodes, m, dim, rng)
    ab = _to_band(A, hb)
    first = np.zeros(n, np.int64)
    assert band_cholesky(ab, n, hb, PIVOT_RTOL, first, dim) == -1
    assert np.all(first % dim == 0)  # each node's rows start at a node boundary
    b = rng.normal(size=n)
    x = b.copy()
    band_solve(ab, n, hb, x, first)
    # round-off with margin: the 0.1 shift keeps the condition number below ~1e3
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)


def test_general_blocks_equal_the_2x2_kernel():
    """The general kernel with dim = 2 gives the 2 x 2 kernel's factor to round-off (the sums run
    in another order)."""
    from kernels.solve import _cholesky_blocks

    rng = np.random.default_rng(3)
    A = _random_block_spd(20, 5, 2, rng)
    hb = 2 * 5 + 1
    a1, a2 = _to_band(A, hb), _to_band(A, hb)
    f1, f2 = np.zeros(40, np.int64), np.zeros(40, np.int64)
    assert band_cholesky(a1, 40, hb, PIVOT_RTOL, f1, 2) == -1
    assert _cholesky_blocks(a2, 40, hb, PIVOT_RTOL, f2, 2) == -1
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_allclose(a1, a2, rtol=1e-12, atol=1e-14)


def test_general_blocks_find_a_mechanism():
    """A node with no stiffness in one direction fails the pivot test at its row (dim = 3)."""
    A = np.eye(6)
    A[5, 5] = 0.0  # node 1 has no z stiffness
    assert band_cholesky(_to_band(A, 5), 6, 5, PIVOT_RTOL, np.zeros(6, np.int64), 3) == 5
