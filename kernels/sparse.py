"""The sparse path's pattern and order for large boxes, and the up-looking L D L^T that was its factor
(docs/performance.md, Scale).

The banded profile Cholesky of :mod:`kernels.solve` costs ``n hb^2`` with a half-band ``hb`` that
grows as ``sqrt(n)`` on a 2D lattice: ``n^2``. Above ``compaction.sparse_min_dof`` degrees of
freedom (400 by default, docs/performance.md, Scale) the tangent is factored instead in a
fill-reducing order (minimum degree on the lattice graph, computed at each rebuild of the
triangulation: :func:`minimum_degree`), on the upper-triangle pattern of :func:`band_pattern`, by
the supernodal ``K = L D L^T`` of :mod:`kernels.supernodal` (since the twenty-fourth session). The
matrix is still assembled into the band (the rest of the solve reads it there); its upper triangle
is gathered into the sparse order before each factorisation.

:func:`ldl_factor` and :func:`ldl_solve` are the up-looking algorithm of QDLDL (Stellato, Banjac,
Goulart, Bemporad and Boyd, OSQP, Math. Prog. Comp. 12, 2020, and github.com/osqp/qdldl), whose
symbolic step (:func:`ldl_etree`) is the elimination tree of Liu (SIAM J. Matrix Anal. Appl. 11,
1990; Davis, Direct Methods for Sparse Linear Systems, SIAM 2006, ch. 4). The supernodal factor
builds on :func:`ldl_etree`, and the simpler up-looking pair is the reference it is tested against
(tests/test_supernodal.py) and timed against (benchmarks/supernodal.py).

The pivot test is the band factor's: a pivot ``D[k]`` below ``PIVOT_RTOL`` of its row's diagonal
marks a mechanism (kernels.solve).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from kernels._jit import kernel


def minimum_degree(n: int, edge_i: np.ndarray, edge_j: np.ndarray) -> np.ndarray:
    """A fill-reducing order of the particles of a lattice: the multiple minimum degree ordering of
    its graph (Liu, ACM TOMS 11, 1985), as SuperLU computes it for ``A + A^T`` (scipy's ``splu``,
    ``permc_spec="MMD_AT_PLUS_A"``), on the particle graph (each particle's D x D block follows).

    The ordering is computed on a diagonally dominant matrix of the graph (its factor, which SuperLU
    makes alongside, is discarded). Returns ``order``: ``order[k]`` is the particle in position
    ``k``. On the 8,400-particle box it leaves 0.61 M entries in L where a geometric nested
    dissection left 1.05 M, in 27 ms against 214 (docs/performance.md, Scale).
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    if n == 0:
        return np.zeros(0, np.int64)
    g = sp.coo_matrix((np.full(len(edge_i), -1.0), (edge_i, edge_j)), shape=(n, n))
    g = sp.csc_matrix(g + g.T + sp.diags(np.full(n, 2.0 * max(1, len(edge_i)))))
    perm_c = splu(g, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options={"SymmetricMode": True}).perm_c  # fmt: skip
    return np.argsort(perm_c).astype(np.int64)  # perm_c[i] is particle i's position


class LdlBuffers(NamedTuple):
    """The arrays of :func:`ldl_factor` and :func:`ldl_solve` for one pattern (:func:`ldl_buffers`)."""

    Lp: np.ndarray  # (n + 1,) column pointers of L
    Li: np.ndarray
    Lx: np.ndarray
    D: np.ndarray
    Dinv: np.ndarray
    Lnz: np.ndarray  # (n,) entries of each column of L below the diagonal
    etree: np.ndarray
    iw: np.ndarray  # (3 n,) int work
    bw: np.ndarray  # (n,) bool work
    fw: np.ndarray  # (n,) float work


def ldl_buffers(n: int, Ap: np.ndarray, Ai: np.ndarray) -> LdlBuffers:
    """:func:`ldl_factor`'s arrays for the upper triangle ``(Ap, Ai)``, its symbolic step done
    (:func:`ldl_etree`)."""
    etree = np.empty(n, np.int64)
    Lnz = np.empty(n, np.int64)
    ldl_etree(n, Ap, Ai, etree, Lnz, np.empty(n, np.int64))
    Lp = np.zeros(n + 1, np.int64)
    Lp[1:] = np.cumsum(Lnz)
    nnz = max(int(Lp[-1]), 1)
    return LdlBuffers(Lp=Lp, Li=np.zeros(nnz, np.int64), Lx=np.zeros(nnz), D=np.zeros(n),
                      Dinv=np.zeros(n), Lnz=Lnz, etree=etree, iw=np.zeros(3 * n, np.int64),
                      bw=np.zeros(n, np.bool_), fw=np.zeros(n))  # fmt: skip


@kernel
def ldl_etree(n, Ap, Ai, etree, Lnz, work):
    """Elimination tree and column counts of ``L`` for the upper triangle ``(Ap, Ai)`` (CSC,
    diagonal included); returns the entries of ``L`` below the diagonal (QDLDL_etree)."""
    for i in range(n):
        work[i] = 0
        Lnz[i] = 0
        etree[i] = -1
    for j in range(n):
        work[j] = j
        for p in range(Ap[j], Ap[j + 1]):
            i = Ai[p]
            while work[i] != j:
                if etree[i] == -1:
                    etree[i] = j
                Lnz[i] += 1
                work[i] = j
                i = etree[i]
    total = 0
    for i in range(n):
        total += Lnz[i]
    return total


@kernel
def ldl_factor(n, Ap, Ai, Ax, Lp, Li, Lx, D, Dinv, Lnz, etree, iwork, bwork, fwork, rtol):
    """``A = L D L^T`` of the upper triangle ``(Ap, Ai, Ax)`` (QDLDL_factor, up-looking).

    ``Lp`` must hold the column pointers from :func:`ldl_etree`'s counts. Returns -1, or the first
    index whose pivot is below ``rtol`` times its diagonal (or not positive): a mechanism.
    """
    y_idx = iwork[:n]
    elim = iwork[n : 2 * n]
    nxt = iwork[2 * n : 3 * n]
    for i in range(n):
        bwork[i] = False
        fwork[i] = 0.0
        D[i] = 0.0
        nxt[i] = Lp[i]
    for k in range(n):
        nnz_y = 0
        akk = 0.0
        for p in range(Ap[k], Ap[k + 1]):
            b = Ai[p]
            if b == k:
                akk = Ax[p]
                D[k] = akk
                continue
            fwork[b] = Ax[p]
            nx = b
            if not bwork[nx]:
                bwork[nx] = True
                elim[0] = nx
                ne = 1
                nx = etree[b]
                while nx != -1 and nx < k:
                    if bwork[nx]:
                        break
                    bwork[nx] = True
                    elim[ne] = nx
                    ne += 1
                    nx = etree[nx]
                while ne > 0:
                    ne -= 1
                    y_idx[nnz_y] = elim[ne]
                    nnz_y += 1
        for q in range(nnz_y - 1, -1, -1):
            c = y_idx[q]
            stop = nxt[c]
            yc = fwork[c]
            for j in range(Lp[c], stop):
                fwork[Li[j]] -= Lx[j] * yc
            Li[stop] = k
            Lx[stop] = yc * Dinv[c]
            D[k] -= yc * Lx[stop]
            nxt[c] += 1
            fwork[c] = 0.0
            bwork[c] = False
        if not D[k] > rtol * abs(akk):
            return k
        Dinv[k] = 1.0 / D[k]
    return -1


@kernel
def ldl_solve(n, Lp, Li, Lx, Dinv, x):
    """``x = (L D L^T)^-1 x`` in place."""
    for i in range(n):
        xi = x[i]
        for j in range(Lp[i], Lp[i + 1]):
            x[Li[j]] -= Lx[j] * xi
    for i in range(n):
        x[i] *= Dinv[i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for j in range(Lp[i], Lp[i + 1]):
            s -= Lx[j] * x[Li[j]]
        x[i] = s


def band_pattern(edge_i, edge_j, perm, hb, dim, order):
    """The upper-triangle CSC pattern, in the sparse order, of the band matrix's non-zeros, and where
    each entry sits in the band.

    Particle ``i`` owns the band rows ``dim perm[i] + a``; ``order`` (:func:`minimum_degree`) puts
    particle ``order[k]`` at sparse rows ``dim k + a``. Returns ``Ap, Ai, br, bk, q``: for entry
    ``s``, ``A[Ai[s], col] = ab[br[s], bk[s]]`` (``bk = hb - (br - c)``, the band's layout, c the
    band column); ``q[r]`` is the sparse row of band row ``r``. Rows ascend within each column.
    """
    n = len(perm)
    edge_i = np.asarray(edge_i, np.int64)
    edge_j = np.asarray(edge_j, np.int64)
    pos = np.empty(n, np.int64)
    pos[order] = np.arange(n)
    # each particle's lattice neighbours, as CSR
    deg = np.bincount(edge_i, minlength=n) + np.bincount(edge_j, minlength=n)
    adj_p = np.zeros(n + 1, np.int64)
    adj_p[1:] = np.cumsum(deg)
    adj_i = np.empty(adj_p[-1], np.int64)
    _fill_adjacency(edge_i, edge_j, adj_p, adj_i, np.zeros(n, np.int64))
    return _band_pattern(n, dim, np.asarray(perm, np.int64), pos, np.asarray(order, np.int64), adj_p, adj_i, hb)


@kernel
def _fill_adjacency(edge_i, edge_j, adj_p, adj_i, fill):
    for e in range(edge_i.shape[0]):
        i = edge_i[e]
        j = edge_j[e]
        adj_i[adj_p[i] + fill[i]] = j
        fill[i] += 1
        adj_i[adj_p[j] + fill[j]] = i
        fill[j] += 1


@kernel
def _band_pattern(n, dim, perm, pos, order, adj_p, adj_i, hb):
    """:func:`band_pattern` on the adjacency ``(adj_p, adj_i)``: for the particle at each sparse
    position, its neighbours earlier in the order (and itself), by position."""
    ndof = dim * n
    q = np.empty(ndof, np.int64)
    for i in range(n):
        for a in range(dim):
            q[dim * perm[i] + a] = dim * pos[i] + a
    # entries: for the column particle j, every neighbour i with pos[i] < pos[j] contributes dim x dim,
    # j itself the upper triangle of its block
    m = 0
    for j in range(n):
        for p in range(adj_p[j], adj_p[j + 1]):
            if pos[adj_i[p]] < pos[j]:
                m += dim * dim
    m += n * (dim * (dim + 1) // 2)
    Ap = np.zeros(ndof + 1, np.int64)
    Ai = np.empty(m, np.int64)
    br = np.empty(m, np.int64)
    bk = np.empty(m, np.int64)
    nb = np.empty(adj_p[n] - adj_p[0] + 1, np.int64)
    s = 0
    for k in range(n):  # the sparse column block of the particle at position k
        j = order[k]
        c = 0
        for p in range(adj_p[j], adj_p[j + 1]):
            if pos[adj_i[p]] < k:
                nb[c] = adj_i[p]
                c += 1
        nbs = nb[:c]
        keys = np.empty(c, np.int64)
        for t in range(c):
            keys[t] = pos[nbs[t]]
        srt = np.argsort(keys)
        for b in range(dim):
            col_band = dim * perm[j] + b
            for t in range(c + 1):  # the earlier neighbours, then the particle's own block
                i = nbs[srt[t]] if t < c else j
                for a in range(dim if t < c else b + 1):  # its own: the upper triangle
                    Ai[s] = dim * pos[i] + a
                    rb = dim * perm[i] + a  # the entry's place in the lower band
                    br[s] = max(rb, col_band)
                    bk[s] = hb - abs(rb - col_band)
                    s += 1
            Ap[dim * k + b + 1] = s
    return Ap, Ai, br, bk, q


@kernel
def sym_matvec(n, Ap, Ai, Ax, x, y):
    """``y = A x`` for the symmetric ``A`` whose upper triangle (diagonal included) is the CSC
    ``(Ap, Ai, Ax)``."""
    for i in range(n):
        y[i] = 0.0
    for j in range(n):
        xj = x[j]
        s = 0.0
        for p in range(Ap[j], Ap[j + 1]):
            i = Ai[p]
            a = Ax[p]
            y[i] += a * xj
            if i != j:
                s += a * x[i]
        y[j] += s
