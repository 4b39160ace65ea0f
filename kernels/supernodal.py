"""Supernodal ``A = L D L^T`` (no pivoting) of a sparse symmetric matrix, a drop-in for
:func:`kernels.sparse.ldl_factor` / :func:`kernels.sparse.ldl_solve` (benchmarks/supernodal.py).

The up-looking factor of kernels.sparse walks the CSC indices of ``L`` one entry at a time, and so
do its triangular solves (about 1.3 ns an entry of ``L`` on the lattice tangents: memory traffic,
not arithmetic). Here the columns of ``L`` that share their row structure below the diagonal are
stored together as one dense column-major block (a *supernode*), so that an update or a solve
reads each row index once per supernode instead of once per entry, and the inner loops run over
contiguous doubles.

Symbolic step (:func:`supernodal_symbolic`, once per pattern):

- the elimination tree and the column counts of ``L`` (Liu, SIAM J. Matrix Anal. Appl. 11, 1990;
  Davis, Direct Methods for Sparse Linear Systems, SIAM 2006, ch. 4), by
  :func:`kernels.sparse.ldl_etree`;
- a postorder of that tree (Davis, ch. 4.3), each node's heaviest child (most entries in its
  column of ``L``) last, next to its parent, as CHOLMOD's weighted postorder does. A postorder is
  a topological order of the tree, so it is an *equivalent* order (Liu 1990): the same fill, and
  every pivot computed from the same descendants. The caller's fill-reducing order is kept up to
  this; it is what makes a supernode contiguous with its parent, which amalgamation needs (in the
  minimum-degree order of the lattice tangents 0.2-0.7 % of the supernodes are);
- the supernode partition: the *fundamental* supernodes of Liu, Ng and Peyton (SIAM J. Matrix
  Anal. Appl. 14, 1993): column ``j + 1`` joins ``j`` when it is ``j``'s parent, its only child,
  and ``L[:, j]``'s structure is ``L[:, j + 1]``'s plus ``j + 1``; then, unless ``relax`` is
  False, *relaxed amalgamation* (Ashcraft and Grimes, ACM TOMS 15, 1989), which merges a
  supernode into its parent when the parent's first column follows its last one and the explicit
  zeros the merged block stores stay few, with CHOLMOD's rule and defaults (Chen, Davis, Hager and
  Rajamanickam, ACM TOMS 35, 2008; :data:`NRELAX`, :data:`ZRELAX`);
- each supernode's rows: its own columns, then the structure of ``L`` below them, which is that of
  its last column (every column of a supernode descends from its last in the tree), found by the
  row subtrees of ``A`` (Davis, ch. 4.2) walked a supernode at a time;
- the dense blocks' offsets in one flat array, the place in those blocks of every entry of ``A``
  (so that a factorisation is a scatter of ``Ax`` and the dense work), and every work array of the
  numeric factor and of the solve: neither allocates.

Numeric factor (:func:`supernodal_factor`): the left-looking supernodal scheme of Ng and Peyton
("Block sparse Cholesky algorithms on advanced uniprocessor computers", SIAM J. Sci. Comput. 14,
1993), in its ``L D L^T`` form: the values are scattered into the blocks, then for each supernode
``J`` in column order, each earlier supernode ``K`` whose rows meet ``J``'s columns (kept in
linked lists by the next supernode each will update, Ng and Peyton's ``link``) subtracts
``L_K[r, :] D_K L_K[c, :]^T`` (rows ``r`` at and below ``J``'s first column, columns ``c`` in
``J``), scattered through relative indices; then ``J``'s diagonal block is factored in its column
order and the rows below divided by it. The pivot test is :func:`kernels.sparse.ldl_factor`'s,
and the column it returns is the one ldl_factor returns (:func:`supernodal_factor`).

Solve (:func:`supernodal_solve`): forward ``L``, ``D^-1``, backward ``L^T`` a block at a time;
the rows below a block are gathered (or scattered) once per supernode.

Dense kernels: loops written here, four columns a pass, over array views indexed from 0 (see the
note above :func:`_sn_update`). Measured on the lattice tangents (benchmarks/supernodal.py), dgemm
through ``np.dot`` on contiguous copies for the wide supernodes' updates and diagonal blocks (up
to 238 columns at 8,400 particles) did not pay: the copies and the full rectangles it computes
cost what it saved: the supernodes are narrow (mean width 7), and the cost is the per-supernode
work and the scatter more than the flops. A multifrontal scheme (Liu, SIAM Review 34, 1992) was
not tried: left-looking needs no stack of update matrices and scatters each update once.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from kernels._jit import compiled_only, kernel
from kernels.sparse import ldl_etree, sym_matvec

# CHOLMOD's relaxed amalgamation (cholmod_super.c; its defaults, Common->nrelax and ->zrelax): two
# adjacent supernodes merge if the merged one adds no explicit zero, or has at most NRELAX[0]
# columns, or at most NRELAX[1] and a share of explicit zeros below ZRELAX[0], or at most NRELAX[2]
# and below ZRELAX[1], or any width and below ZRELAX[2]
NRELAX = (4, 16, 48)
ZRELAX = (0.8, 0.1, 0.05)
# Re-association lets LLVM vectorise the dense loops' sums (kernels.solve's flags); no NaN/inf
# assumptions are made, so the pivot test still sees a NaN
_FAST = {"reassoc", "contract", "arcp"}


class Supernodes(NamedTuple):
    """The symbolic supernodal ``L D L^T`` of one pattern, and the arrays its numeric factor fills.

    The factor is of ``P A P^T`` with ``P`` a postorder of ``A``'s elimination tree (an equivalent
    order: the same fill and the same pivots, each column's computed from the same descendants;
    Liu 1990), so that a supernode and its parent are contiguous and can be amalgamated.
    *Internal* column ``t`` is the matrix's column ``perm[t]``; ``D``, ``Dinv``, the solve's ``x``
    and the index the factor returns are in the matrix's order, the rest in the internal one.

    Supernode ``J`` holds the internal columns ``super_ptr[J] .. super_ptr[J + 1] - 1`` (``w`` of
    them) and the rows ``rows[rows_ptr[J] : rows_ptr[J + 1]]`` (``m``, ascending, its own columns
    first); its dense block, column-major ``m x w``, is ``Lx[blk_ptr[J] : blk_ptr[J + 1]]``: entry
    ``(r, c)`` at ``blk_ptr[J] + c m + r`` is ``L[rows[rows_ptr[J] + r], super_ptr[J] + c]`` for
    ``r > c`` (the unit diagonal and the strict upper triangle of the diagonal block are kept 0).
    """

    perm: np.ndarray  # (n,) int64 internal column -> the matrix's column
    tail_min: np.ndarray  # (n + 1,) int64 min(perm[t:]), n at the end: whether a failure is first
    etree: np.ndarray  # (n,) int64 elimination tree (internal): parent of each column, -1 a root
    Lnz: np.ndarray  # (n,) int64 entries of L's column below the diagonal (internal, structural)
    super_ptr: np.ndarray  # (ns + 1,) int64 first internal column of each supernode
    snode: np.ndarray  # (n,) int64 supernode of each internal column
    sparent: np.ndarray  # (ns,) int64 supernodal elimination tree: parent supernode, -1 at a root
    rows_ptr: np.ndarray  # (ns + 1,) int64 start of each supernode's rows in ``rows``
    rows: np.ndarray  # (rows_ptr[-1],) int64 internal row indices of each supernode, ascending
    blk_ptr: np.ndarray  # (ns + 1,) int64 offset of each supernode's block in Lx
    ax_map: np.ndarray  # (nnz(A),) int64 place in Lx of each entry of Ax
    diag_ax: np.ndarray  # (n,) int64 place in Ax of internal column t's diagonal, -1 if none
    Lx: np.ndarray  # (blk_ptr[-1],) float64 the dense blocks of L
    D: np.ndarray  # (n,) float64 the pivots, in the matrix's order
    Dinv: np.ndarray  # (n,) float64 their reciprocals, in the matrix's order
    link: np.ndarray  # (ns,) int64 work: next supernode in the same update list
    head: np.ndarray  # (ns,) int64 work: first supernode that will update each supernode, -1
    nextrow: np.ndarray  # (ns,) int64 work: each supernode's first row not yet used in updates
    relpos: np.ndarray  # (n,) int64 work: row -> its place among the current supernode's rows
    rel: np.ndarray  # (max m,) int64 work: relative indices of one update
    fw: np.ndarray  # (max m + max w,) float64 work: one update column, and -D_K L_K[r, :]
    xp: np.ndarray  # (n,) float64 work of the solve: x in the internal order
    xw: np.ndarray  # (max m,) float64 work of the solve: a block's rows of x


def supernodal_symbolic(n, Ap, Ai, relax: bool = True, postorder: bool = True, nrelax=NRELAX,
                        zrelax=ZRELAX, etree=None, Lnz=None) -> Supernodes:  # fmt: skip
    """The symbolic factor of the upper triangle ``(Ap, Ai)`` (CSC, diagonal included, rows
    ascending in each column), in its own fill-reducing order up to a postorder of its elimination
    tree (``postorder=False``: exactly its order; few supernodes are then contiguous with their
    parents), with relaxed amalgamation (CHOLMOD's rule, module docstring) unless ``relax`` is False
    (fundamental supernodes only). ``etree`` and ``Lnz``: the pattern's elimination tree and column
    counts of :func:`kernels.sparse.ldl_etree` if the caller has them (read, not changed)."""
    n = int(n)
    Ap = np.ascontiguousarray(Ap, np.int64)
    Ai = np.ascontiguousarray(Ai, np.int64)
    if etree is None or Lnz is None:
        etree, Lnz = np.empty(n, np.int64), np.empty(n, np.int64)
        ldl_etree(n, Ap, Ai, etree, Lnz, np.empty(n, np.int64))
    etree0, Lnz0 = etree, Lnz
    if postorder:
        # the heaviest child last, next to its parent (cholmod_postorder's weights: column counts)
        perm = _postorder(etree0, np.argsort(Lnz0, kind="stable"))
    else:
        perm = np.arange(n, dtype=np.int64)
    iperm = np.empty(n, np.int64)
    iperm[perm] = np.arange(n)
    etree = np.where(etree0[perm] >= 0, iperm[np.maximum(etree0[perm], 0)], -1)
    Lnz = Lnz0[perm]
    Cp, Ci, Cs = _permuted_upper(n, Ap, Ai, iperm)
    fs_ptr = _fundamental_supernodes(n, etree, Lnz)
    if relax and n > 0:
        nr = np.asarray(nrelax, np.int64)
        zr = np.asarray(zrelax, np.float64)
        super_ptr = _amalgamate(fs_ptr, etree, Lnz, nr, zr)
    else:
        super_ptr = fs_ptr
    ns = len(super_ptr) - 1
    snode = np.repeat(np.arange(ns, dtype=np.int64), np.diff(super_ptr))
    sparent = np.full(ns, -1, np.int64)
    if ns:
        last_parent = etree[super_ptr[1:] - 1]
        has = last_parent >= 0
        sparent[has] = snode[last_parent[has]]
    rows_ptr, rows = _supernode_rows(n, Cp, Ci, super_ptr, snode, sparent)
    m = np.diff(rows_ptr)
    w = np.diff(super_ptr)
    blk_ptr = np.zeros(ns + 1, np.int64)
    blk_ptr[1:] = np.cumsum(m * w)
    ax_map, diag_ax = _entry_map(n, Cp, Ci, Cs, super_ptr, snode, rows_ptr, rows, blk_ptr)
    tail_min = np.full(n + 1, n, np.int64)
    if n:
        tail_min[:n] = np.minimum.accumulate(perm[::-1])[::-1]
    max_m = int(m.max()) if ns else 0
    max_w = int(w.max()) if ns else 0
    return Supernodes(
        perm=perm, tail_min=tail_min, etree=etree, Lnz=Lnz, super_ptr=super_ptr, snode=snode,
        sparent=sparent, rows_ptr=rows_ptr, rows=rows, blk_ptr=blk_ptr, ax_map=ax_map,
        diag_ax=diag_ax, Lx=np.zeros(blk_ptr[-1]), D=np.zeros(n), Dinv=np.zeros(n),
        link=np.zeros(ns, np.int64), head=np.zeros(ns, np.int64), nextrow=np.zeros(ns, np.int64),
        relpos=np.zeros(n, np.int64), rel=np.zeros(max_m, np.int64),
        fw=np.zeros(max_m + max_w), xp=np.zeros(n), xw=np.zeros(max_m),
    )  # fmt: skip


def supernodal_stats(sn: Supernodes) -> dict:
    """Sizes of a symbolic factor: ``n``, supernodes, their mean and largest width, the entries of
    ``L`` below the diagonal that the pattern implies (``nnz_L``, as
    :func:`kernels.sparse.ldl_etree` counts them), the ones the blocks hold below their diagonals
    (``stored``), the explicit zeros that amalgamation added (``stored - nnz_L``) and the length of
    ``Lx`` (with the diagonal blocks' unused upper triangles)."""
    w = np.diff(sn.super_ptr)
    m = np.diff(sn.rows_ptr)
    stored = int(np.sum(w * m - w * (w + 1) // 2))
    nnz_l = int(sn.Lnz.sum())
    ns = len(w)
    return {"n": len(sn.snode), "supernodes": ns, "mean_width": float(w.mean()) if ns else 0.0,
            "max_width": int(w.max()) if ns else 0, "nnz_L": nnz_l, "stored": stored,
            "explicit_zeros": stored - nnz_l, "Lx": len(sn.Lx)}  # fmt: skip


@kernel
def _postorder(parent, by_weight):
    """A postorder of the forest ``parent`` (Davis 2006, ch. 4.3, cs_post, iteratively), each node's
    children taken in the order of ``by_weight`` (the last, heaviest, next to its parent). Returns
    ``post``: ``post[t]`` is the node in place ``t``."""
    n = parent.shape[0]
    head = np.full(n, -1, np.int64)
    nxt = np.full(n, -1, np.int64)
    for q in range(n - 1, -1, -1):
        v = by_weight[q]
        if parent[v] >= 0:
            nxt[v] = head[parent[v]]
            head[parent[v]] = v
    post = np.empty(n, np.int64)
    stack = np.empty(n, np.int64)
    k = 0
    for r in range(n):
        if parent[r] != -1:
            continue
        top = 0
        stack[0] = r
        while top >= 0:
            v = stack[top]
            c = head[v]
            if c == -1:
                top -= 1
                post[k] = v
                k += 1
            else:
                head[v] = nxt[c]
                top += 1
                stack[top] = c
    return post


@kernel
def _permuted_upper(n, Ap, Ai, iperm):
    """The upper triangle of ``P A P^T`` by columns (rows unsorted within a column), from the upper
    triangle ``(Ap, Ai)`` of ``A``: ``(Cp, Ci, Cs)``, ``Cs`` each entry's place in ``Ai``."""
    cnt = np.zeros(n + 1, np.int64)
    for j in range(n):
        for p in range(Ap[j], Ap[j + 1]):
            cnt[max(iperm[Ai[p]], iperm[j]) + 1] += 1
    for j in range(n):
        cnt[j + 1] += cnt[j]
    Cp = cnt.copy()
    Ci = np.empty(Ap[n], np.int64)
    Cs = np.empty(Ap[n], np.int64)
    for j in range(n):
        for p in range(Ap[j], Ap[j + 1]):
            a = iperm[Ai[p]]
            b = iperm[j]
            hi = max(a, b)
            q = cnt[hi]
            Ci[q] = min(a, b)
            Cs[q] = p
            cnt[hi] = q + 1
    return Cp, Ci, Cs


@kernel
def _fundamental_supernodes(n, etree, Lnz):
    """First column of each fundamental supernode (Liu, Ng and Peyton 1993), and ``n`` last."""
    nchild = np.zeros(n + 1, np.int64)
    for j in range(n):
        if etree[j] >= 0:
            nchild[etree[j]] += 1
    ptr = np.empty(n + 1, np.int64)
    ns = 0
    for j in range(n):
        if j == 0 or not (etree[j - 1] == j and Lnz[j - 1] == Lnz[j] + 1 and nchild[j] == 1):
            ptr[ns] = j
            ns += 1
    ptr[ns] = n
    return ptr[: ns + 1].copy()


@kernel
def _amalgamate(fs_ptr, etree, Lnz, nrelax, zrelax):
    """Relaxed amalgamation (Ashcraft and Grimes 1989) of the fundamental supernodes ``fs_ptr``,
    CHOLMOD's rule (cholmod_super.c): from the last supernode down, supernode ``j`` merges into the
    group that starts with supernode ``j + 1`` if that group holds ``j``'s parent column first
    (contiguous in the order: the merged columns stay a chain of the tree, and the rows of the
    merged block are the group's) and the merge's columns and share of explicit zeros pass the
    thresholds. Returns the merged partition's first columns."""
    nfs = fs_ptr.shape[0] - 1
    # per fundamental supernode: columns, rows below its columns, true entries of its columns
    ncol = np.empty(nfs, np.int64)
    nbelow = np.empty(nfs, np.int64)
    ntrue = np.empty(nfs, np.int64)
    for s in range(nfs):
        f = fs_ptr[s]
        e = fs_ptr[s + 1]
        ncol[s] = e - f
        nbelow[s] = Lnz[e - 1]
        t = 0
        for c in range(f, e):
            t += Lnz[c] + 1
        ntrue[s] = t
    # the group that starts with supernode j + 1 (groups grow downwards, so j + 1 heads one)
    gcol = ncol.copy()  # a group's columns, rows below them and true entries (valid at its head)
    gbelow = nbelow.copy()
    gtrue = ntrue.copy()
    keep = np.ones(nfs, np.bool_)  # keep[s]: s starts a group
    for j in range(nfs - 2, -1, -1):
        g = j + 1
        if etree[fs_ptr[g] - 1] != fs_ptr[g]:
            continue  # j's parent is not the next column: not contiguous
        w = ncol[j] + gcol[g]
        below = gbelow[g]
        stored = w * (w + 1) // 2 + w * below
        zeros = stored - ntrue[j] - gtrue[g]
        frac = zeros / stored
        merge = zeros == 0 or w <= nrelax[0]
        if not merge:
            merge = ((w <= nrelax[1] and frac < zrelax[0]) or (w <= nrelax[2] and frac < zrelax[1])
                     or frac < zrelax[2])  # fmt: skip
        if merge:
            keep[g] = False
            gcol[j] = w
            gbelow[j] = below
            gtrue[j] = ntrue[j] + gtrue[g]
    ns = 0
    for s in range(nfs):
        if keep[s]:
            ns += 1
    ptr = np.empty(ns + 1, np.int64)
    k = 0
    for s in range(nfs):
        if keep[s]:
            ptr[k] = fs_ptr[s]
            k += 1
    ptr[ns] = fs_ptr[nfs]
    return ptr


@kernel
def _supernode_rows(n, Ap, Ai, super_ptr, snode, sparent):
    """Each supernode's rows (its columns, then the structure of L below them, ascending): row ``j``
    of ``L`` holds the supernodes of the row subtree of ``j`` (Davis 2006, ch. 4.2), walked up the
    supernodal tree from each ``i`` with ``A[i, j] != 0`` to ``j``'s own supernode. Two passes of
    :func:`_row_subtrees`: the counts, then the rows."""
    ns = super_ptr.shape[0] - 1
    mark = np.full(ns, -1, np.int64)
    cnt = np.zeros(ns, np.int64)
    _row_subtrees(n, Ap, Ai, snode, sparent, mark, cnt, cnt[:0], False)
    rows_ptr = np.zeros(ns + 1, np.int64)
    for s in range(ns):
        rows_ptr[s + 1] = rows_ptr[s] + (super_ptr[s + 1] - super_ptr[s]) + cnt[s]
    rows = np.empty(rows_ptr[ns], np.int64)
    fill = np.empty(ns, np.int64)
    for s in range(ns):
        mark[s] = -1
        k = rows_ptr[s]
        for c in range(super_ptr[s], super_ptr[s + 1]):
            rows[k] = c
            k += 1
        fill[s] = k
    _row_subtrees(n, Ap, Ai, snode, sparent, mark, fill, rows, True)
    return rows_ptr, rows


@kernel
def _row_subtrees(n, Ap, Ai, snode, sparent, mark, at, rows, write):
    """For each row ``j``, the supernodes of its row subtree (each once, ``mark``): ``at[s]`` counts
    them, and with ``write`` ``rows[at[s]] = j`` first (``at`` then each supernode's next free
    place)."""
    for j in range(n):
        sj = snode[j]
        for p in range(Ap[j], Ap[j + 1]):
            s = snode[Ai[p]]
            while s != sj and mark[s] != j:
                mark[s] = j
                if write:
                    rows[at[s]] = j
                at[s] += 1
                s = sparent[s]


@kernel
def _entry_map(n, Cp, Ci, Cs, super_ptr, snode, rows_ptr, rows, blk_ptr):
    """The place in Lx of each entry of Ax: the upper triangle's ``C[i, j]`` (``i <= j``, internal,
    :func:`_permuted_upper`) is ``L``'s ``(j, i)`` in the block of ``i``'s supernode; and the place
    in Ax of each internal column's diagonal entry (-1: none)."""
    ax_map = np.empty(Cp[n], np.int64)
    diag_ax = np.full(n, -1, np.int64)
    for j in range(n):
        for p in range(Cp[j], Cp[j + 1]):
            i = Ci[p]
            s = snode[i]
            f = super_ptr[s]
            w = super_ptr[s + 1] - f
            r0 = rows_ptr[s]
            m = rows_ptr[s + 1] - r0
            if j < f + w:
                r = j - f
            else:
                r = w + np.searchsorted(rows[r0 + w : r0 + m], j)
            ax_map[Cs[p]] = blk_ptr[s] + (i - f) * m + r
            if i == j:
                diag_ax[j] = Cs[p]
    return ax_map, diag_ax


@kernel
def supernodal_factor(sn, Ax, rtol):
    """``A = L D L^T`` of the values ``Ax`` on ``sn``'s pattern (:func:`supernodal_symbolic`) into
    ``sn.Lx``, ``sn.D`` and ``sn.Dinv``; left-looking supernodal (Ng and Peyton 1993). Returns -1,
    or the first column ``k`` (of the matrix's order) whose pivot fails ``D[k] > rtol |A[k, k]|``
    (not positive, or below ``rtol`` of its diagonal): :func:`kernels.sparse.ldl_factor`'s test and
    index.

    The postorder eliminates the columns in another order than ldl_factor, so a failure is not
    necessarily the first of the matrix's order when it shows. A pivot is computed from its
    descendants in the elimination tree alone, the same columns in both orders, and a failed one
    can spoil only its ancestors (later in both orders): so the factor goes on past a failure,
    leaving the failed supernode's updates out (which changes its ancestors alone, among them the
    rest of its own columns and of its parent's from the failure's parent on), and returns the
    least failing column once every column before it in the matrix's order is done
    (``tail_min``). That column has no failed descendant (they precede it in the matrix's order),
    so its pivot is the one ldl_factor computes, and every column before it passed there too.
    """
    Lx = sn.Lx
    ns = sn.super_ptr.shape[0] - 1
    n = sn.perm.shape[0]
    if Ax.shape[0] != sn.ax_map.shape[0]:
        raise ValueError("supernodal_factor: Ax does not hold the pattern's entries")
    for p in range(Lx.shape[0]):
        Lx[p] = 0.0
    for p in range(Ax.shape[0]):
        Lx[sn.ax_map[p]] = Ax[p]
    for s in range(ns):
        sn.head[s] = -1
    first = n  # the least failing column so far (the matrix's order), n: none
    for J in range(ns):
        f = sn.super_ptr[J]
        if first < sn.tail_min[f]:
            return first  # every column left comes after it
        w = sn.super_ptr[J + 1] - f
        r0 = sn.rows_ptr[J]
        m = sn.rows_ptr[J + 1] - r0
        base = sn.blk_ptr[J]
        for r in range(m):
            sn.relpos[sn.rows[r0 + r]] = r
        K = sn.head[J]
        while K != -1:
            nxt = sn.link[K]
            _sn_update(sn, K, f + w, base, m)
            K = nxt
        bad = _sn_dense_ldl(sn, Ax, f, w, m, base, rtol)
        if bad >= 0:  # J's columns from bad on are not factored, and J updates nothing
            first = min(first, sn.perm[bad])
            continue
        if w < m:  # J's first update is of the supernode of its first row below
            sn.nextrow[J] = w
            T = sn.snode[sn.rows[r0 + w]]
            sn.link[J] = sn.head[T]
            sn.head[T] = J
    return first if first < n else -1


# The inner loops below run over array views indexed from 0 (``v[i]`` for ``i in range(k)``): Numba
# then knows the index is not negative and leaves out the wrap-around of negative indices, which
# otherwise keeps LLVM from vectorising them (measured: 4 x on the solve's dense loops).


@njit(cache=True, inline="always")
def _supernode(sn, J):
    """Supernode ``J``: its first column ``f``, width ``w``, first place in ``rows`` ``r0``, rows
    ``m`` and its dense block (column-major ``m x w``, a view of ``sn.Lx``)."""
    f = sn.super_ptr[J]
    w = sn.super_ptr[J + 1] - f
    r0 = sn.rows_ptr[J]
    m = sn.rows_ptr[J + 1] - r0
    return f, w, r0, m, sn.Lx[sn.blk_ptr[J] : sn.blk_ptr[J] + m * w]


@compiled_only(fastmath=_FAST)
def _sn_update(sn, K, end, base, m):
    """Subtract supernode ``K``'s update ``L_K[r, :] D_K L_K[c, :]^T`` from the current supernode's
    block (at ``base``, ``m`` rows, its rows' places in ``sn.relpos``): ``c`` the rows of ``K``
    among the current supernode's columns (before ``end``), ``r`` those rows and every row below,
    scattered through relative indices (Ng and Peyton 1993); then link ``K`` to the next supernode
    it updates."""
    Lx = sn.Lx
    fK, wK, r0K, mK, blk = _supernode(sn, K)
    p = sn.nextrow[K]
    q = p
    while q < mK and sn.rows[r0K + q] < end:
        q += 1
    k = mK - p
    rk = sn.rows[r0K + p : r0K + mK]
    rel = sn.rel[:k]
    for i in range(k):
        rel[i] = sn.relpos[rk[i]]
    nt = sn.rel.shape[0]
    t = sn.fw[:nt]
    wd = sn.fw[nt : nt + wK]
    for jj in range(q - p):
        r = p + jj
        for c in range(wK):
            wd[c] = -blk[c * mK + r] * sn.D[sn.perm[fK + c]]
        # t = -L_K[r:, :] D_K L_K[r, :]^T, then added into the target column
        _sn_gemv(blk, mK, wK, r, mK, wd, t, False)
        tgt = Lx[base + rel[jj] * m : base + rel[jj] * m + m]
        rr = rel[jj:]
        for i in range(mK - r):
            tgt[rr[i]] += t[i]
    sn.nextrow[K] = q
    if q < mK:
        T = sn.snode[sn.rows[r0K + q]]
        sn.link[K] = sn.head[T]
        sn.head[T] = K


@compiled_only(fastmath=_FAST)
def _sn_gemv(blk, ld, nc, lo, hi, a, out, acc):
    """``out[:hi - lo] (+)= sum_c blk[c ld + lo : c ld + hi] a[c]`` over the ``nc`` columns of the
    column-major ``blk`` (leading dimension ``ld``), four columns a pass; ``acc`` False: ``=``."""
    k = hi - lo
    o = out[:k]
    if not acc:
        for i in range(k):
            o[i] = 0.0
    c = 0
    while c + 4 <= nc:
        a0 = a[c]
        a1 = a[c + 1]
        a2 = a[c + 2]
        a3 = a[c + 3]
        x0 = blk[c * ld + lo : c * ld + hi]
        x1 = blk[(c + 1) * ld + lo : (c + 1) * ld + hi]
        x2 = blk[(c + 2) * ld + lo : (c + 2) * ld + hi]
        x3 = blk[(c + 3) * ld + lo : (c + 3) * ld + hi]
        for i in range(k):
            o[i] += (x0[i] * a0 + x1[i] * a1) + (x2[i] * a2 + x3[i] * a3)
        c += 4
    left = nc - c
    if left == 3:
        a0 = a[c]
        a1 = a[c + 1]
        a2 = a[c + 2]
        x0 = blk[c * ld + lo : c * ld + hi]
        x1 = blk[(c + 1) * ld + lo : (c + 1) * ld + hi]
        x2 = blk[(c + 2) * ld + lo : (c + 2) * ld + hi]
        for i in range(k):
            o[i] += x0[i] * a0 + x1[i] * a1 + x2[i] * a2
    elif left == 2:
        a0 = a[c]
        a1 = a[c + 1]
        x0 = blk[c * ld + lo : c * ld + hi]
        x1 = blk[(c + 1) * ld + lo : (c + 1) * ld + hi]
        for i in range(k):
            o[i] += x0[i] * a0 + x1[i] * a1
    elif left == 1:
        a0 = a[c]
        x0 = blk[c * ld + lo : c * ld + hi]
        for i in range(k):
            o[i] += x0[i] * a0


@compiled_only(fastmath=_FAST)
def _sn_gemvt(blk, ld, nc, lo, hi, v, out):
    """``out[c] -= blk[c ld + lo : c ld + hi] . v[:hi - lo]`` for the ``nc`` columns of ``blk``,
    four columns a pass (four independent sums)."""
    k = hi - lo
    vv = v[:k]
    c = 0
    while c + 4 <= nc:
        x0 = blk[c * ld + lo : c * ld + hi]
        x1 = blk[(c + 1) * ld + lo : (c + 1) * ld + hi]
        x2 = blk[(c + 2) * ld + lo : (c + 2) * ld + hi]
        x3 = blk[(c + 3) * ld + lo : (c + 3) * ld + hi]
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        s3 = 0.0
        for i in range(k):
            e = vv[i]
            s0 += x0[i] * e
            s1 += x1[i] * e
            s2 += x2[i] * e
            s3 += x3[i] * e
        out[c] -= s0
        out[c + 1] -= s1
        out[c + 2] -= s2
        out[c + 3] -= s3
        c += 4
    while c < nc:
        x0 = blk[c * ld + lo : c * ld + hi]
        s0 = 0.0
        for i in range(k):
            s0 += x0[i] * vv[i]
        out[c] -= s0
        c += 1


@compiled_only(fastmath=_FAST)
def _sn_dense_ldl(sn, Ax, f, w, m, base, rtol):
    """``L D L^T`` of the diagonal block of the supernode at ``base`` (``m`` rows, internal columns
    ``f .. f + w - 1``) in its column order, and ``L`` of its rows below: left-looking within the
    block, each column updated by the earlier ones (four a pass), its pivot tested, and divided by
    it. Returns -1 or the first failing internal column (ldl_factor's test)."""
    blk = sn.Lx[base : base + m * w]
    nt = sn.rel.shape[0]
    wd = sn.fw[nt : nt + w]
    for c in range(w):
        t = f + c
        k = sn.perm[t]
        if c > 0:
            for b in range(c):
                wd[b] = -blk[b * m + c] * sn.D[sn.perm[f + b]]
            _sn_gemv(blk, m, c, c, m, wd, blk[c * m + c : (c + 1) * m], True)
        col = blk[c * m : (c + 1) * m]
        d = col[c]
        akk = Ax[sn.diag_ax[t]] if sn.diag_ax[t] >= 0 else 0.0
        sn.D[k] = d
        if not d > rtol * abs(akk):
            return t
        dinv = 1.0 / d
        sn.Dinv[k] = dinv
        col[c] = 0.0  # the unit diagonal is implicit; its place is kept at 0
        below = col[c + 1 :]
        for i in range(m - c - 1):
            below[i] *= dinv
    return -1


@kernel(fastmath=_FAST)
def supernodal_solve(sn, x):
    """``x = (L D L^T)^-1 x`` in place (the matrix's order) with the factor of
    :func:`supernodal_factor`: forward ``L``, ``D^-1`` and backward ``L^T`` a supernode at a time,
    the rows below each block scattered (gathered) once."""
    perm = sn.perm
    ns = sn.super_ptr.shape[0] - 1
    n = perm.shape[0]
    if x.shape[0] != n:
        raise ValueError("supernodal_solve: x is not of the matrix's size")
    y = sn.xp
    t = sn.xw
    for k in range(n):
        y[k] = x[perm[k]]
    for J in range(ns):  # forward: L z = y
        f, w, r0, m, blk = _supernode(sn, J)
        yd = y[f : f + w]
        for c in range(w - 1):
            yc = yd[c]
            src = blk[c * m + c + 1 : c * m + w]
            dst = yd[c + 1 :]
            for i in range(w - c - 1):
                dst[i] -= src[i] * yc
        if m > w:
            _sn_gemv(blk, m, w, w, m, yd, t, False)
            rr = sn.rows[r0 + w : r0 + m]
            for i in range(m - w):
                y[rr[i]] -= t[i]
    for k in range(n):
        y[k] *= sn.Dinv[perm[k]]
    for J in range(ns - 1, -1, -1):  # backward: L^T x = z
        f, w, r0, m, blk = _supernode(sn, J)
        yd = y[f : f + w]
        if m > w:
            rr = sn.rows[r0 + w : r0 + m]
            for i in range(m - w):
                t[i] = y[rr[i]]
            _sn_gemvt(blk, m, w, w, m, t, yd)
        for c in range(w - 2, -1, -1):
            src = blk[c * m + c + 1 : c * m + w]
            yv = yd[c + 1 :]
            s = yd[c]
            for i in range(w - c - 1):
                s -= src[i] * yv[i]
            yd[c] = s
    for k in range(n):
        x[perm[k]] = y[k]


@kernel
def supernodal_pcg(n, Ap, Ai, Ax, sn, b, x, cg, atol, max_it):
    """``A x = b`` by conjugate gradients preconditioned with the supernodal factor ``sn`` of a
    nearby matrix (:func:`supernodal_factor`; Hestenes and Stiefel 1952; the preconditioned form:
    Saad, Iterative Methods for Sparse Linear Systems, 2nd ed., SIAM 2003, Algorithm 9.1). ``A`` is the upper triangle ``(Ap, Ai, Ax)``
    (symmetric positive definite), ``cg`` (4, n) work space; ``x`` starts at 0.

    Returns the iterations that brought ``|b - A x|`` (the true residual, recomputed when the
    recurrence's meets ``atol``) to ``atol`` or below, or -1 if ``max_it`` did not, the true
    residual did not follow the recurrence's, or a direction of non-positive curvature showed
    (``A`` is not positive definite).
    """
    r = cg[0]
    z = cg[1]
    p = cg[2]
    q = cg[3]
    rr = 0.0
    for i in range(n):
        x[i] = 0.0
        r[i] = b[i]
        rr += b[i] * b[i]
    if np.sqrt(rr) <= atol:
        return 0
    for i in range(n):
        z[i] = r[i]
    supernodal_solve(sn, z)
    rz = 0.0
    for i in range(n):
        p[i] = z[i]
        rz += r[i] * z[i]
    for it in range(1, max_it + 1):
        sym_matvec(n, Ap, Ai, Ax, p, q)
        pq = 0.0
        for i in range(n):
            pq += p[i] * q[i]
        if not pq > 0.0:
            return -1
        alpha = rz / pq
        rr = 0.0
        for i in range(n):
            x[i] += alpha * p[i]
            r[i] -= alpha * q[i]
            rr += r[i] * r[i]
        if np.sqrt(rr) <= atol:
            # the recurrence's residual drifts from the true one by round-off times the condition
            # number (1e-5 against 1e-6 asked at a 1e9 stiffness spread): accept on the true one
            sym_matvec(n, Ap, Ai, Ax, x, q)
            rt = 0.0
            for i in range(n):
                rt += (b[i] - q[i]) ** 2
            return it if np.sqrt(rt) <= atol else -1
        for i in range(n):
            z[i] = r[i]
        supernodal_solve(sn, z)
        rz_new = 0.0
        for i in range(n):
            rz_new += r[i] * z[i]
        beta = rz_new / rz
        rz = rz_new
        for i in range(n):
            p[i] = z[i] + beta * p[i]
    return -1
