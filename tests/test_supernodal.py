"""The supernodal L D L^T (kernels.supernodal) against numpy/scipy and against the up-looking factor
it can replace (kernels.sparse.ldl_factor / ldl_solve): random sparse SPD matrices, 2D lattices of
2 x 2 node blocks in fill-reducing orders, the stiff contrasts of docs/robustness.md, mechanisms
(the pivot test's index), re-factorisation on the same pattern, the edge cases n = 0 and 1, and
the numeric factor's and solve's freedom from allocation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import example, given, settings
from hypothesis import strategies as st
from numba import njit
from numba.core.runtime import _nrt_python, rtsys
from scipy.sparse.csgraph import reverse_cuthill_mckee

from kernels.solve import PIVOT_RTOL
from kernels.sparse import ldl_buffers, ldl_etree, ldl_factor, ldl_solve, minimum_degree
from kernels.supernodal import (
    supernodal_factor,
    supernodal_solve,
    supernodal_stats,
    supernodal_symbolic,
)

EPS = np.finfo(float).eps
# the symbolic variants: the default (postorder, relaxed amalgamation), fundamental supernodes in the
# postorder, and fundamental supernodes in the matrix's own order
VARIANTS = [{}, {"relax": False}, {"relax": False, "postorder": False}]


def _upper(A) -> tuple:
    """``(n, Ap, Ai, Ax)``: the upper triangle (diagonal included, explicit zeros kept, rows
    ascending) of the symmetric ``A`` (dense or scipy sparse) in CSC."""
    U = sp.triu(sp.csc_matrix(A), format="csc")
    U.sort_indices()
    return U.shape[0], U.indptr.astype(np.int64), U.indices.astype(np.int64), U.data.copy()


def _ldl(n, Ap, Ai, Ax):
    """kernels.sparse's factor of the upper triangle: ``(bad, D, solve)``."""
    q = ldl_buffers(n, Ap, Ai)
    bad = ldl_factor(n, Ap, Ai, Ax, q.Lp, q.Li, q.Lx, q.D, q.Dinv, q.Lnz, q.etree, q.iw, q.bw,
                     q.fw, PIVOT_RTOL)  # fmt: skip

    def solve(b):
        x = np.array(b, dtype=float)
        ldl_solve(n, q.Lp, q.Li, q.Lx, q.Dinv, x)
        return x

    return bad, q.D, solve


def _sn(n, Ap, Ai, Ax, **kw):
    """The supernodal factor: ``(bad, sn, solve)``."""
    sn = supernodal_symbolic(n, Ap, Ai, **kw)
    bad = supernodal_factor(sn, Ax, PIVOT_RTOL)

    def solve(b):
        x = np.array(b, dtype=float)
        supernodal_solve(sn, x)
        return x

    return bad, sn, solve


def _random_spd(n, density, seed):
    """A random sparse symmetric matrix made strictly diagonally dominant (so SPD, cond of order 10)
    in a random order (no fill-reducing one: more fill, wider supernodes)."""
    rng = np.random.default_rng(seed)
    B = sp.random(n, n, density=density, random_state=rng, data_rvs=lambda k: rng.uniform(-1, 1, k))
    A = (B + B.T).toarray()
    A += np.diag(np.abs(A).sum(axis=1) + rng.uniform(0.5, 2.0, n))
    return A


def _grid(nx, ny, contrast=1.0, seed=0, kv=1e-3, support=1e-3):
    """A triangulated ``nx x ny`` grid of nodes (jittered), two degrees of freedom each, with the
    bar blocks ``k d d^T + kv I`` of every edge (``d`` its direction; ``k`` log-uniform over
    ``contrast``: the core : virtual spread of docs/robustness.md) and a spring ``support`` on every
    diagonal. Returns the dense matrix (node ``i``'s rows ``2 i, 2 i + 1``), the edges and their
    node positions."""
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float))
    xy = np.column_stack([gx.ravel(), gy.ravel()]) + 0.15 * rng.standard_normal((nx * ny, 2))
    node = np.arange(nx * ny).reshape(ny, nx)
    edges = [(node[j, i], node[j, i + 1]) for j in range(ny) for i in range(nx - 1)]
    edges += [(node[j, i], node[j + 1, i]) for j in range(ny - 1) for i in range(nx)]
    edges += [(node[j, i], node[j + 1, i + 1]) for j in range(ny - 1) for i in range(nx - 1)]
    edges = np.array(edges, np.int64)
    k = np.exp(rng.uniform(0.0, np.log(max(contrast, 1.0)), len(edges)))
    A = np.zeros((2 * nx * ny, 2 * nx * ny))
    for (i, j), ke in zip(edges, k, strict=True):
        d = xy[j] - xy[i]
        d /= np.linalg.norm(d)
        blk = ke * np.outer(d, d) + kv * np.eye(2)
        for a, b, s in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            A[2 * a : 2 * a + 2, 2 * b : 2 * b + 2] += s * blk
    A += support * np.eye(len(A))
    return A, edges


def _dof_order(node_order):
    """The degrees of freedom of the nodes in ``node_order``, two a node."""
    return (2 * np.asarray(node_order)[:, None] + np.arange(2)).ravel()


def _orders(A, edges):
    """``A`` in two fill-reducing orders of its node graph: reverse Cuthill-McKee and the package's
    minimum degree (kernels.sparse.minimum_degree)."""
    nn = len(A) // 2
    g = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(nn, nn)).tocsr()
    rcm = reverse_cuthill_mckee(g + g.T, symmetric_mode=True)
    md = minimum_degree(nn, edges[:, 0], edges[:, 1])
    return [A[np.ix_(p, p)] for p in (_dof_order(rcm), _dof_order(md))]


def _cases():
    """The SPD test matrices: random patterns of several sizes and densities, and grids."""
    out = [_random_spd(n, d, s) for n, d, s in ((5, 0.4, 0), (30, 0.1, 1), (120, 0.03, 2))]
    out.append(_random_spd(60, 0.5, 3))  # nearly dense: few, wide supernodes
    A, edges = _grid(7, 6)
    out += _orders(A, edges)
    return out


CASES = _cases()


@pytest.mark.parametrize("kw", VARIANTS)
@pytest.mark.parametrize("case", range(len(CASES)))
def test_solves_spd_matrices_as_numpy_and_matches_ldl_factor(case, kw):
    """``A x = b`` against numpy's dense solve, and D and x against kernels.sparse's factor.

    Bounds: LDL^T without pivoting of an SPD matrix is backward stable (Higham, Accuracy and
    Stability of Numerical Algorithms, 2nd ed., Thm 10.3/10.4 for Cholesky, LDL^T alike), so each
    solution's forward error is at most a small multiple of ``n eps cond(A)``; ``10 n eps cond``
    is allowed against numpy and between the two factors (the random matrices have cond < 20, the
    grid's 1e4). The pivots of these matrices are well conditioned (diagonally dominant, or of a
    grid with springs on the diagonal): the two factors' D agree to 1e-12 relative, the
    round-off of their different summation orders (measured: 1e-15 on the random matrices, 8e-14
    on the grid, cond 6.5e3); forward errors at most 0.07 n eps cond."""
    A = CASES[case]
    n, Ap, Ai, Ax = _upper(A)
    b = np.random.default_rng(case).standard_normal(n)
    bad, sn, solve = _sn(n, Ap, Ai, Ax, **kw)
    assert bad == -1
    x = solve(b)
    ref = np.linalg.solve(A, b)
    bound = 10 * n * EPS * np.linalg.cond(A)
    assert np.linalg.norm(x - ref) <= bound * np.linalg.norm(ref)
    bad0, D0, solve0 = _ldl(n, Ap, Ai, Ax)
    assert bad0 == -1
    np.testing.assert_allclose(sn.D, D0, rtol=1e-12, atol=0)
    np.testing.assert_allclose(sn.Dinv, 1.0 / D0, rtol=1e-12, atol=0)
    x0 = solve0(b)
    assert np.linalg.norm(x - x0) <= bound * np.linalg.norm(x0)


def test_the_symbolic_factor_holds_the_pattern_s_fill():
    """The blocks hold every entry of L (the structural count of ldl_etree) and amalgamation's
    explicit zeros; the supernodes partition the columns, and postorder plus amalgamation leaves
    fewer, wider supernodes than the fundamental ones on the grid in minimum-degree order."""
    A = CASES[-1]
    n, Ap, Ai, _ = _upper(A)
    etree = np.empty(n, np.int64)
    Lnz = np.empty(n, np.int64)
    nnz_l = ldl_etree(n, Ap, Ai, etree, Lnz, np.empty(n, np.int64))
    stats = {}
    for i, kw in enumerate(VARIANTS):
        sn = supernodal_symbolic(n, Ap, Ai, **kw)
        s = supernodal_stats(sn)
        assert s["nnz_L"] == nnz_l
        assert s["stored"] == nnz_l + s["explicit_zeros"] and s["explicit_zeros"] >= 0
        assert sn.super_ptr[0] == 0 and sn.super_ptr[-1] == n and np.all(np.diff(sn.super_ptr) > 0)
        assert np.array_equal(np.sort(sn.perm), np.arange(n))
        stats[i] = s
    assert stats[0]["supernodes"] < stats[1]["supernodes"]
    assert stats[1]["explicit_zeros"] == stats[2]["explicit_zeros"] == 0


@pytest.mark.parametrize("contrast", [1e9, 1e11])
def test_stiff_contrasts_solve_to_the_stiff_scale(contrast):
    """A grid whose bars' stiffnesses spread over 1e9 and 1e11 (with kv = 1e-3 virtual bars and
    supports; docs/robustness.md: 1e11 is the widest spread a compaction factors), in minimum-degree
    order. The normwise backward error ``|A x - b| / (|A| |x| + |b|)``, the residual relative to
    the stiff scale ``|A| ~ contrast``, below 1e-14: a backward-stable factor gives a small multiple
    of eps (measured 1e-17 to 1e-16; tests/test_sparse.py bounds ldl_factor's the same). Against
    ldl_factor: no pivot fails in either, and the two solutions agree within ``100 eps cond(A)``
    (cond 1e12 to 1e15 here: the forward error no solver can beat, with a factor 100 of room)."""
    A, edges = _grid(8, 7, contrast=contrast, seed=4)
    A = _orders(A, edges)[1]
    n, Ap, Ai, Ax = _upper(A)
    b = np.random.default_rng(5).standard_normal(n)
    bad, sn, solve = _sn(n, Ap, Ai, Ax)
    bad0, D0, solve0 = _ldl(n, Ap, Ai, Ax)
    assert bad == -1 and bad0 == -1
    x = solve(b)
    norm_a = np.linalg.norm(A, 2)
    assert norm_a > 0.1 * contrast  # the stiff scale is there
    assert np.linalg.norm(A @ x - b) / (norm_a * np.linalg.norm(x) + np.linalg.norm(b)) < 1e-14
    x0 = solve0(b)
    assert np.linalg.norm(x - x0) <= 100 * EPS * np.linalg.cond(A) * np.linalg.norm(x0)
    # the soft pivots (the last ones, Schur complements of stiff clusters cancelling down to kv)
    # carry round-off of the stiff scale, not of their own: each factor's within a small multiple
    # of n eps |A| (Higham, Thm 10.3: |dA| <= gamma_n |L| |D| |L^T|, for SPD bounded by |A|), so
    # the two agree to 10 n eps |A| (measured 30 eps |A|: 1e-5 relative on a pivot of 0.04 at 1e9)
    assert np.abs(sn.D - D0).max() <= 10 * n * EPS * norm_a


def _mechanism(kind, seed=6):
    """A singular grid matrix (minimum-degree order): ``"free"``, a node with every stiffness of its
    own removed (its 2 x 2 block and couplings zero, the entries kept in the pattern); ``"line"``,
    a node held by bars along one direction only (kv = 0 and no support on it: its 2 x 2 block
    ``k d d^T`` of rank one, a mode across the bars); ``"several"``, three free nodes;
    ``"stiff free"``, a free node in a grid of stiffnesses spread over 1e11."""
    A, edges = _grid(7, 7, contrast=1e11 if kind == "stiff free" else 1.0, seed=seed)
    nn = len(A) // 2
    pattern = np.abs(A) > 0
    rng = np.random.default_rng(seed)
    if kind == "line":
        i = 24  # the middle node: its bars are rebuilt along one direction d, without kv
        d = np.array([1.0, 1.0]) / np.sqrt(2.0)
        blk = np.outer(d, d)
        A[2 * i : 2 * i + 2, :] = 0.0
        A[:, 2 * i : 2 * i + 2] = 0.0
        for a, c in edges[(edges[:, 0] == i) | (edges[:, 1] == i)]:
            j = c if a == i else a
            A[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] += blk
            A[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] += blk
            A[2 * i : 2 * i + 2, 2 * j : 2 * j + 2] -= blk
            A[2 * j : 2 * j + 2, 2 * i : 2 * i + 2] -= blk
    else:
        for i in rng.choice(nn, 3 if kind == "several" else 1, replace=False):
            A[2 * i : 2 * i + 2, :] = 0.0
            A[:, 2 * i : 2 * i + 2] = 0.0
    A = _orders(A, edges)[1]
    # keep the removed entries as explicit zeros: the pattern of the lattice, not of the values
    P = _orders(pattern.astype(float), edges)[1] > 0
    return A, sp.csc_matrix((A[P], np.nonzero(P)), shape=A.shape)


@pytest.mark.parametrize("kw", VARIANTS)
@pytest.mark.parametrize("kind", ["free", "line", "several", "stiff free"])
def test_a_mechanism_fails_at_ldl_factor_s_index(kind, kw):
    """The pivot test fails, at the column ldl_factor returns (in the matrix's order), for a free
    node, a node held along one line only (a rank-deficient 2 x 2 block with both diagonals
    positive), three free nodes (the postorder meets them in another order than the matrix's) and
    a free node among bars of stiffnesses spread over 1e11 (its pivot exactly 0 in both)."""
    A, U = _mechanism(kind)
    n, Ap, Ai, Ax = _upper(U)
    assert np.linalg.eigvalsh(A)[0] < 1e-10 * np.abs(A).max()  # singular indeed
    bad0, _, _ = _ldl(n, Ap, Ai, Ax)
    bad, sn, _ = _sn(n, Ap, Ai, Ax, **kw)
    assert bad0 >= 0
    assert bad == bad0
    # and the factor is reusable: the same pattern with the mechanism held gives no failure
    Ax2 = Ax + np.where(Ai == np.repeat(np.arange(n), np.diff(Ap)), 1.0, 0.0)
    assert supernodal_factor(sn, Ax2, PIVOT_RTOL) == -1


def test_the_least_failing_column_wins_over_the_first_eliminated():
    """Two failing pivots, 0 and 1, in different subtrees: column 0's parent is 2, column 1 is a
    root. The postorder eliminates 1 before 0 (the roots in order); ldl_factor stops at 0, and so
    must the supernodal factor, in each variant."""
    # the upper triangle of [[0, 0, 1], [0, 0, 0], [1, 0, 5]], its zero diagonals explicit
    n = 3
    Ap, Ai = np.array([0, 1, 2, 4], np.int64), np.array([0, 1, 0, 2], np.int64)
    Ax = np.array([0.0, 0.0, 1.0, 5.0])
    bad0, _, _ = _ldl(n, Ap, Ai, Ax)
    assert bad0 == 0
    for kw in VARIANTS:
        bad, sn, _ = _sn(n, Ap, Ai, Ax, **kw)
        assert bad == 0, kw
    assert not np.array_equal(supernodal_symbolic(n, Ap, Ai).perm, np.arange(n))  # reordered


def test_refactoring_new_values_on_the_same_pattern():
    """A second factorisation on the same record (new values, same pattern) is the factor of the
    new values: the blocks are cleared and rescattered (D to round-off of a fresh record's)."""
    A, edges = _grid(6, 5)
    A = _orders(A, edges)[1]
    n, Ap, Ai, Ax = _upper(A)
    sn = supernodal_symbolic(n, Ap, Ai)
    assert supernodal_factor(sn, Ax, PIVOT_RTOL) == -1
    Ax2 = Ax * np.random.default_rng(7).uniform(0.5, 2.0, len(Ax))
    Ax2[Ai == np.repeat(np.arange(n), np.diff(Ap))] += 10.0  # diagonally dominant again
    assert supernodal_factor(sn, Ax2, PIVOT_RTOL) == -1
    _, D0, solve0 = _ldl(n, Ap, Ai, Ax2)
    np.testing.assert_allclose(sn.D, D0, rtol=1e-12, atol=0)
    b = np.ones(n)
    x = b.copy()
    supernodal_solve(sn, x)
    np.testing.assert_allclose(x, solve0(b), rtol=1e-10, atol=0)  # cond < 1e3: 1e-10 is loose


def test_n_0_and_n_1():
    """The empty matrix (nothing to factor or solve) and 1 x 1 matrices: positive, zero and
    negative pivots (ldl_factor's answers: -1, 0, 0), and a 1 x 1 pattern without its diagonal."""
    sn = supernodal_symbolic(0, np.zeros(1, np.int64), np.zeros(0, np.int64))
    assert supernodal_factor(sn, np.zeros(0), PIVOT_RTOL) == -1
    x = np.zeros(0)
    supernodal_solve(sn, x)
    one = np.array([0, 1], np.int64), np.array([0], np.int64)
    for a, want in ((4.0, -1), (0.0, 0), (-1.0, 0)):
        Ax = np.array([a])
        assert _ldl(1, *one, Ax)[0] == want
        bad, sn, solve = _sn(1, *one, Ax)
        assert bad == want
        if want == -1:
            assert sn.D[0] == a and solve([2.0])[0] == 0.5
    empty = np.array([0, 0], np.int64), np.zeros(0, np.int64)
    assert _ldl(1, *empty, np.zeros(0))[0] == 0
    assert _sn(1, *empty, np.zeros(0))[0] == 0


def test_the_factor_and_the_solve_allocate_nothing():
    """Numba's allocation counters (NRT statistics) over 1 and 5 factorisations and solves run
    from compiled code: the same count (the boxing of the arguments only), none per call."""

    @njit
    def repeat(sn, Ax, x, k):
        for _ in range(k):
            supernodal_factor(sn, Ax, PIVOT_RTOL)
            supernodal_solve(sn, x)

    A, edges = _grid(5, 4)
    n, Ap, Ai, Ax = _upper(_orders(A, edges)[1])
    sn = supernodal_symbolic(n, Ap, Ai)
    x = np.ones(n)
    was = _nrt_python.memsys_stats_enabled()
    _nrt_python.memsys_enable_stats()
    try:
        repeat(sn, Ax, x, 1)  # compile
        counts = []
        for k in (1, 5):
            before = rtsys.get_allocation_stats().alloc
            repeat(sn, Ax, x, k)
            counts.append(rtsys.get_allocation_stats().alloc - before)
    finally:
        if not was:
            _nrt_python.memsys_disable_stats()
    assert counts[0] == counts[1]


@settings(max_examples=30, deadline=None)
@example(n=22, density=0.1015625, seed=0, zero_nodes=2)  # the postorder meets 2 failures unsorted
@given(n=st.integers(2, 24), density=st.floats(0.0, 0.6), seed=st.integers(0, 2**31 - 1),
       zero_nodes=st.integers(0, 3))  # fmt: skip
def test_property_matches_ldl_factor(n, density, seed, zero_nodes):
    """Any pattern (random density, in a random order), SPD or with up to three rows and columns
    of zeros (mechanisms, met by the postorder in another order than the matrix's): the same pivot
    failure as ldl_factor and, without one, D to 1e-12 relative and the solution within
    ``10 n eps cond`` of ldl_solve's (the bounds of the first test)."""
    A = _random_spd(n, density, seed)
    P = np.abs(A) > 0  # the pattern, its zeros explicit below
    for i in np.random.default_rng(seed).choice(n, min(zero_nodes, n), replace=False):
        A[i, :] = 0.0
        A[:, i] = 0.0
    n, Ap, Ai, Ax = _upper(sp.csc_matrix((A[P], np.nonzero(P)), shape=A.shape))
    bad0, D0, solve0 = _ldl(n, Ap, Ai, Ax)
    bad, sn, solve = _sn(n, Ap, Ai, Ax)
    assert bad == bad0
    assert (bad0 == -1) == (zero_nodes == 0)
    if bad0 == -1:
        np.testing.assert_allclose(sn.D, D0, rtol=1e-12, atol=0)
        b = np.arange(n, dtype=float)
        x0 = solve0(b)
        bound = 10 * n * EPS * np.linalg.cond(A)
        assert np.linalg.norm(solve(b) - x0) <= bound * np.linalg.norm(x0)
