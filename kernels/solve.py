"""Banded symmetric positive-definite linear algebra for ``K u = F`` (paper Eq. 7).

The lattice stiffness matrix is sparse with the pattern of the Delaunay graph. With the particles
numbered by reverse Cuthill-McKee (done at each rebuild of the triangulation), its non-zeros lie in a
narrow band; its profile (each row from its first non-zero) holds about half of it. A profile
Cholesky factorisation in 2 x 2 blocks costs ~55 us for the paper's section-4 scene (266 degrees
of freedom, half-band 51), with no allocation and no trip through Python (docs/performance.md).

Storage: ``ab[i, hb - (i - j)] = K[i, j]`` for ``j = i - hb .. i`` (row ``i`` of the lower band, the
diagonal in the last column), so that the inner products of the factorisation run over contiguous,
increasing memory and vectorise.
The factorisation checks each pivot against the row's own diagonal (equivalent to a Cholesky of the
Jacobi-scaled matrix ``D^-1/2 K D^-1/2``, whose diagonal is one), so stiffness ratios of 1e9 and more
between core and virtual bars do not trip it, while a true mechanism (a degree of freedom with no
stiffness left after elimination) does.
"""

from __future__ import annotations

import math

from kernels._jit import compiled_only, kernel

# A pivot below this fraction of its row's diagonal marks a mechanism (singular K, section 2.2.3).
PIVOT_RTOL = 1e-13


# Re-association lets LLVM vectorise the inner products; no NaN/inf assumptions are made.
_FAST = {"reassoc", "contract", "arcp"}


@kernel
def band_cholesky(ab, n, hb, rtol, first, dim=2):
    """Factor the SPD band matrix in place (``ab`` becomes L). Returns -1, or the failing row.

    The lattice layout of ``dim`` degrees of freedom a particle: rows ``dim k .. dim k + dim - 1``
    belong to particle ``k`` of the band order, and each block of rows is factored from the first
    non-zero of the block, aligned to a particle ("skyline" or profile). ``dim = 2`` runs the 2 x 2
    register-blocked kernel :func:`_cholesky_2x2`, any other the plain :func:`_cholesky_blocks`; the
    two give the same factor (to round-off: the 2 x 2 kernel sums in another order).
    ``first[r]`` (int64, length ``n``) receives the first column of row ``r``'s profile, for
    :func:`band_solve`.
    """
    if dim == 2:
        return _cholesky_2x2(ab, n, hb, rtol, first)
    return _cholesky_blocks(ab, n, hb, rtol, first, dim)


@kernel(fastmath=_FAST)
def _cholesky_blocks(ab, n, hb, rtol, first, dim):
    """Profile Cholesky in ``dim x dim`` blocks, one entry at a time (any ``dim``)."""
    if n % dim != 0 or hb % dim != dim - 1:
        raise ValueError("band_cholesky: n must be a multiple of dim and hb + 1 of dim")
    for a in range(0, n, dim):
        lo = a - hb + dim - 1 if a - hb + dim - 1 > 0 else 0  # the first column of the block's band
        f = a
        for r in range(a, a + dim):
            orow = hb - r
            for j in range(lo, a):
                if ab[r, orow + j] != 0.0:
                    if j - j % dim < f:
                        f = j - j % dim
                    break
        for r in range(a, a + dim):
            first[r] = f
        for r in range(a, a + dim):
            rr = ab[r]
            orow = hb - r
            for c in range(f, r):
                rcol = ab[c]
                oc = hb - c
                p0 = f if f > first[c] else first[c]
                s = 0.0
                for p in range(p0, c):
                    s += rr[orow + p] * rcol[oc + p]
                rr[orow + c] = (rr[orow + c] - s) / rcol[hb]
            s = 0.0
            for p in range(f, r):
                s += rr[orow + p] * rr[orow + p]
            diag = rr[hb]
            piv = diag - s
            if not (piv > rtol * diag) or not (diag > 0.0):
                return r
            rr[hb] = math.sqrt(piv)
    return -1


@compiled_only(fastmath=_FAST)
def _cholesky_2x2(ab, n, hb, rtol, first):
    """:func:`band_cholesky` for two degrees of freedom a particle, in 2 x 2 register blocks.

    The lattice layout: ``n`` even (the x and y degrees of freedom of a particle are rows ``2k`` and
    ``2k + 1``) and ``hb`` odd (``2 m + 1`` for particles at most ``m`` apart in the band order).
    Rows are factored two at a time against columns two at a time (2 x 2 register blocks: four
    inner products share their loads), and each pair of rows starts at its first non-zero
    ("skyline" or profile): fill-in never reaches left of it, so the zeros of the band before it
    are skipped exactly. With reverse Cuthill-McKee the profile holds about half the band's
    entries, and the factorisation costs ~0.4 of the band's ``n hb^2 / 2`` flops.
    ``first[r]`` (int64, length ``n``) receives the first column of row ``r``'s profile, for
    :func:`band_solve`.
    """
    if n % 2 != 0 or hb % 2 != 1:
        raise ValueError("band_cholesky: n must be even and hb odd (two dofs per particle)")
    for a in range(0, n, 2):
        b = a + 1
        ra = ab[a]
        rb = ab[b]
        oa = hb - a  # ra[oa + j] = K[a, j]
        ob = hb - b
        if a >= hb and ra[0] != 0.0:
            raise ValueError("band_cholesky: K[2k, 2k - hb] != 0: not two dofs per particle")
        lo = a - hb + 1 if a - hb + 1 > 0 else 0  # even: the first column of both rows' band
        f = a
        for j in range(lo, a):
            if ra[oa + j] != 0.0 or rb[ob + j] != 0.0:
                f = j - (j & 1)
                break
        first[a] = f
        first[b] = f
        for c in range(f, a, 2):
            d = c + 1
            rc = ab[c]
            rd = ab[d]
            oc = hb - c
            od = hb - d
            fc = first[c]
            p0 = f if f > fc else fc
            sac = 0.0
            sad = 0.0
            sbc = 0.0
            sbd = 0.0
            for p in range(p0, c):
                xa = ra[oa + p]
                xb = rb[ob + p]
                yc = rc[oc + p]
                yd = rd[od + p]
                sac += xa * yc
                sad += xa * yd
                sbc += xb * yc
                sbd += xb * yd
            lac = (ra[oa + c] - sac) / rc[hb]
            lbc = (rb[ob + c] - sbc) / rc[hb]
            ldc = rd[od + c]
            ra[oa + c] = lac
            rb[ob + c] = lbc
            ra[oa + d] = (ra[oa + d] - sad - lac * ldc) / rd[hb]
            rb[ob + d] = (rb[ob + d] - sbd - lbc * ldc) / rd[hb]
        # the 2 x 2 diagonal block
        saa = 0.0
        sba = 0.0
        sbb = 0.0
        for p in range(f, a):
            xa = ra[oa + p]
            xb = rb[ob + p]
            saa += xa * xa
            sba += xb * xa
            sbb += xb * xb
        diag = ra[hb]
        s = diag - saa
        if not (s > rtol * diag) or not (diag > 0.0):
            return a
        laa = math.sqrt(s)
        ra[hb] = laa
        lba = (rb[ob + a] - sba) / laa
        rb[ob + a] = lba
        diag = rb[hb]
        s = diag - sbb - lba * lba
        if not (s > rtol * diag) or not (diag > 0.0):
            return b
        rb[hb] = math.sqrt(s)
    return -1


@kernel(fastmath=_FAST)
def band_solve(ab, n, hb, x, first):
    """Solve ``L L^T y = x`` in place in ``x`` with the factor and profile of :func:`band_cholesky`.

    Forward by rows of L, backward by columns of L^T (rows of L again): both sweep contiguous
    memory over each row's profile only.
    """
    for i in range(n):
        oi = hb - i
        ri = ab[i]
        acc = 0.0
        for j in range(first[i], i):
            acc += ri[oi + j] * x[j]
        x[i] = (x[i] - acc) / ri[hb]
    for i in range(n - 1, -1, -1):
        ri = ab[i]
        xi = x[i] / ri[hb]
        x[i] = xi
        oi = hb - i
        for j in range(first[i], i):
            x[j] -= ri[oi + j] * xi


def band_to_dense(ab, hb):
    """The full symmetric matrix of a lower band ``ab`` (for tests and condition estimates)."""
    import numpy as np

    n = ab.shape[0]
    K = np.zeros((n, n))
    for i in range(n):
        for k in range(min(i, hb) + 1):
            K[i, i - k] = K[i - k, i] = ab[i, hb - k]
    return K
