"""The sparse L D L^T of large lattices (kernels.sparse's pattern, kernels.supernodal's factor;
docs/performance.md, Scale) against numpy
and scipy on lattice matrices, the stiff contrasts of docs/robustness.md included, and the band
factor's answers in a compaction."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from ensemble.compaction import _sparse_structure, compact
from ensemble.config import load_config
from ensemble.lattice import triangulate
from ensemble.packing import pack
from kernels.records import new_sparse, new_work
from kernels.solve import band_to_dense
from kernels.sparse import band_pattern, minimum_degree
from kernels.stepper import _factor as _factor_band
from kernels.stepper import _solve
from tests.naive import naive_band_pattern

SMOKE = Path(__file__).resolve().parents[1] / "configs" / "smoke.toml"


def _lattice_matrix(n_side=9, contrast=1.0, seed=0):
    """A jittered grid of disks, its Delaunay lattice, and a band SPD matrix of its pattern:
    2 x 2 blocks ``k n n^T + kv I`` per edge (n the edge direction, kv = 1e-3) and a spring of kv
    on every diagonal, the edge stiffnesses spread log-uniformly over ``contrast`` (core : virtual)."""
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(n_side, dtype=float), np.arange(n_side, dtype=float))
    x = gx.ravel() + 0.2 * rng.standard_normal(gx.size)
    y = gy.ravel() + 0.2 * rng.standard_normal(gx.size)
    tri = triangulate(x, y)
    n = len(x)
    hb = int(tri.hb)
    ab = np.zeros((2 * n, hb + 1))
    k = np.exp(rng.uniform(0.0, np.log(contrast), len(tri.edge_i))) if contrast > 1 else np.ones(len(tri.edge_i))
    for e, (i, j) in enumerate(zip(tri.edge_i, tri.edge_j, strict=True)):
        _add_bar(ab, hb, tri, x, y, i, j, k[e], 1e-3)  # kv = 1e-3: the virtual bars', every direction
    ab[:, hb] += 1e-3  # supports' springs: no rigid-body mode (the walls hold the packing)
    return x, y, tri, ab, hb


def _add_bar(ab, hb, tri, x, y, i, j, k, kv):
    """Add the bar i-j's 2 x 2 blocks ``k n n^T + kv I`` (n its direction) to the lower band ``ab``."""
    d = np.array([x[j] - x[i], y[j] - y[i]])
    d /= np.linalg.norm(d)
    blk = k * np.outer(d, d) + kv * np.eye(2)
    pi, pj = 2 * tri.perm[i], 2 * tri.perm[j]
    for a in range(2):
        for b in range(2):
            for r, c, v in ((pi + a, pi + b, blk[a, b]), (pj + a, pj + b, blk[a, b]),
                            (pi + a, pj + b, -blk[a, b]), (pj + a, pi + b, -blk[a, b])):  # fmt: skip
                if r >= c:
                    ab[r, hb - (r - c)] += v


def _factor(tri, ab, hb):
    """The stepper's own sparse path on ``ab``: the structure compact() builds for a lattice
    (ensemble.compaction._sparse_structure), its records, and kernels.stepper._factor; returns the
    failing band row (-1: none) and the Work and Sparse records holding the factor
    (kernels.stepper._solve)."""
    n = ab.shape[0] // 2
    work = new_work(ab.shape[0], hb)
    sparse = new_sparse(ab.shape[0], _sparse_structure(tri, n))
    return _factor_band(work, sparse, ab.copy(), ab.shape[0], hb, 2), (work, sparse)


def _solve_band(records, ab, hb, b):
    """``K^-1 b`` with the factor held by ``records`` (the Work and Sparse of :func:`_factor`)."""
    x = b.copy()
    _solve(*records, ab, ab.shape[0], hb, x)
    return x


def test_minimum_degree_is_a_permutation_and_cuts_the_fill():
    """Every particle once; on a 30 x 30 grid lattice the factor holds fewer entries than the band
    profile (a minimum on planar lattices is n log n against the band's n^1.5)."""
    x, y, tri, ab, hb = _lattice_matrix(30)
    order = minimum_degree(len(x), tri.edge_i, tri.edge_j)
    assert np.array_equal(np.sort(order), np.arange(len(x)))
    bad, (_, sparse) = _factor(tri, ab, hb)
    assert bad == -1
    assert sparse.sn.Lnz.sum() < 0.6 * (ab.shape[0] * hb)  # the band's entries below the diagonal


@pytest.mark.parametrize("contrast", [1.0, 1e9, 1e11])
def test_the_sparse_factor_solves_lattice_matrices_as_scipy_does(contrast):
    """K x = b with edge stiffnesses spread over 1, 1e9 and 1e11 (core : virtual,
    docs/robustness.md; a compaction raises kv to 1e-11 of the stiffest contact, KV_RTOL, so 1e11
    is the widest spread it factors), against scipy's sparse LU. Bounds: the normwise backward error
    ``|K x - b| / (|K| |x| + |b|)`` below 1e-14 (a backward-stable factor gives a few eps; measured
    9e-17, 3e-17, 3e-17; scipy's 7e-17, 5e-17, 4e-17); and the two solutions within eps times the
    condition number of K (7e3, 2e12, 2e14: the forward error no solver can beat; measured 2e-14,
    1e-5, 5e-4) with a factor 100 of room. At a spread of 1e12 the minimum-degree
    order's last pivot falls below PIVOT_RTOL of its diagonal (a mechanism reported) where the
    band's order does not: the pivot test depends on the order at that contrast."""
    x, y, tri, ab, hb = _lattice_matrix(9, contrast)
    bad, records = _factor(tri, ab, hb)
    assert bad == -1
    K = band_to_dense(ab, hb)
    b = np.random.default_rng(1).standard_normal(K.shape[0])
    mine = _solve_band(records, ab, hb, b)
    ref = sla.spsolve(sp.csc_matrix(K), b)
    norm_k = np.linalg.norm(K, 2)
    for sol in (mine, ref):
        assert np.linalg.norm(K @ sol - b) / (norm_k * np.linalg.norm(sol) + np.linalg.norm(b)) < 1e-14
    cond = np.linalg.cond(K)
    assert np.linalg.norm(mine - ref) / np.linalg.norm(ref) < 100 * np.finfo(float).eps * cond


def test_a_mechanism_is_reported_as_the_band_factor_does():
    """A degree of freedom with no stiffness (an isolated particle's x): the factor stops at it."""
    x, y, tri, ab, hb = _lattice_matrix(6)
    i = 17  # remove every stiffness of particle 17's x
    r = 2 * tri.perm[i]
    for c in range(max(0, r - hb), r + 1):
        ab[r, hb - (r - c)] = 0.0
    for rr in range(r, min(ab.shape[0], r + hb + 1)):
        ab[rr, hb - (rr - r)] = 0.0
    bad, _ = _factor(tri, ab, hb)
    assert bad == r  # the band row, which the stepper turns into the particle and axis named


def test_a_compaction_with_the_sparse_factor_gives_the_band_factor_s_results():
    """The smoke scene with the sparse factor forced (``compaction.sparse_min_dof = 0``) and its
    conjugate gradients off (``krylov_iterations = 0``: a factorisation at each correction, as the
    band) against the band: the same steps, Newton iterations and forces to the factors' round-off
    (measured: 2e-14 of the largest piston force; bound 1e-9 relative)."""
    out = []
    for over in ({}, {"compaction.sparse_min_dof": 0, "compaction.krylov_iterations": 0}):
        cfg = load_config(SMOKE, {"output.snapshots_at": [], **over})
        out.append(compact(cfg, pack(cfg, np.random.default_rng(0))))
    band, sparse = (r.steps for r in out)
    assert len(band) == len(sparse)
    assert (band.newton_iterations.to_numpy() == sparse.newton_iterations.to_numpy()).all()
    np.testing.assert_allclose(sparse.top_reaction_N, band.top_reaction_N, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(sparse.frac_binder, band.frac_binder, rtol=0, atol=0)
    assert out[1].summary["krylov_iterations"] == 0
    # through rebuilds and a reuse of a recent lattice (16 and 1): the band buffers that the sparse
    # lattices share (ensemble.compaction._Bands) hold only the current lattice's entries
    assert out[1].summary["rebuilds"] > 0 and out[1].summary["triangulation_reuses"] > 0


def test_conjugate_gradients_on_the_kept_factor_meet_newton_s_tolerance():
    """The smoke scene on the sparse path with its conjugate gradients (the default
    ``krylov_iterations``) against the band: an inexact Newton method converges to the same
    tolerance, not to the same round-off. Each recorded piston force within ``tol`` (1e-4) of the
    largest one (both solutions meet ``|g| <= tol fref`` with fref the reactions: measured 3e-7 N
    of 0.061 N, 5e-6 relative) and k0, a ratio of two such reactions, within 2 tol of its largest
    (measured 2e-5 of 1.08); the bar types the same. And far fewer factorisations (measured 62
    against 525, with 3,203 conjugate-gradient iterations; asserted: fewer than half)."""
    out = []
    for over in ({}, {"compaction.sparse_min_dof": 0}):
        cfg = load_config(SMOKE, {"output.snapshots_at": [], **over})
        out.append(compact(cfg, pack(cfg, np.random.default_rng(0))))
    band, cg = (r.steps for r in out)
    tol = cfg.compaction.tolerance
    assert len(band) == len(cg)
    top = np.abs(band.top_reaction_N).max()
    assert np.abs(cg.top_reaction_N - band.top_reaction_N).max() <= tol * top
    assert np.abs(cg.k0 - band.k0).max() <= 2 * tol * np.abs(band.k0).max()
    np.testing.assert_array_equal(cg.frac_binder, band.frac_binder)
    assert out[1].summary["krylov_iterations"] > 0
    assert out[1].summary["factorisations"] < 0.5 * out[0].summary["factorisations"]


@pytest.mark.parametrize("contrast, stiff", [(1.0, 1e6), (1e9, 1e6), (1e9, 1e10)])
def test_preconditioned_conjugate_gradients_against_numpy(contrast, stiff):
    """kernels.supernodal.supernodal_pcg on a lattice matrix ``K1`` preconditioned with the factor of a
    nearby ``K0`` (K1 = K0 with five edges ``stiff`` stiffer: contacts closing, a rank-5 change),
    on lattices of edge stiffnesses spread over ``contrast`` (docs/robustness.md), and sym_matvec
    against the dense product. With the exact factor (K0 itself) one iteration solves it (at a
    spread of 1e9, cond 2e12, even the direct solve's residual is above 1e-6 |b|: refused). With K0's
    factor for K1: at most rank + 1 = 6 iterations in exact arithmetic (the preconditioned matrix is
    the identity plus rank 5; measured 6 at contrast 1), 10 allowed for round-off. Whatever it
    returns, an answer is never wrong: either -1 (the stepper then factors K1) or the true
    residual ``|K1 x - b|`` within the 1e-6 |b| asked (at contrast 1e9 the recurrence's residual
    met it while the true one was 1e-5: refused; at 1e10 more stiff no convergence: -1)."""
    from kernels.sparse import sym_matvec
    from kernels.supernodal import supernodal_pcg

    x, y, tri, ab0, hb = _lattice_matrix(9, contrast)
    ab1 = ab0.copy()
    for e in range(5):  # five edges far stiffer: their 2 x 2 blocks along the edge
        _add_bar(ab1, hb, tri, x, y, tri.edge_i[10 * e], tri.edge_j[10 * e], stiff, 0.0)
    K1 = band_to_dense(ab1, hb)
    nd = K1.shape[0]
    bad, (_, sparse) = _factor(tri, ab0, hb)
    assert bad == -1
    q = sparse.q
    A1 = ab1[sparse.br, sparse.bk]  # the stepper's gather
    v = np.random.default_rng(2).standard_normal(nd)
    out = np.empty(nd)
    sym_matvec(nd, sparse.Ap, sparse.Ai, A1, v[np.argsort(q)], out)
    P = np.zeros((nd, nd))
    P[q, np.arange(nd)] = 1.0  # band row r -> sparse row q[r]
    np.testing.assert_allclose(out, (P @ K1 @ P.T) @ v[np.argsort(q)], rtol=1e-12, atol=1e-12 * np.abs(K1).max())
    b = np.random.default_rng(3).standard_normal(nd)
    bs = np.empty(nd)
    bs[q] = b
    atol = 1e-6 * np.linalg.norm(b)

    def pcg(A, max_it):
        xs = np.empty(nd)
        its = supernodal_pcg(nd, sparse.Ap, sparse.Ai, A, sparse.sn, bs, xs, np.zeros((4, nd)),
                             atol, max_it)  # fmt: skip
        return its, xs[q]

    A0 = ab0[sparse.br, sparse.bk]  # the stepper's gather
    its, sol = pcg(A0, 5)  # the exact preconditioner: one iteration, if its answer meets atol at all
    assert its == 1 or (contrast > 1.0 and its == -1)  # a direct solve's residual is eps cond(K0) |b|
    if its == 1:
        assert np.linalg.norm(band_to_dense(ab0, hb) @ sol - b) <= atol
    its, sol = pcg(A1, 10)
    assert its == -1 or (1 < its <= 10 and np.linalg.norm(K1 @ sol - b) <= atol)
    if contrast == 1.0:
        assert its > 0  # the well-conditioned case converges
        # and the answer: a residual of 1e-6 |b| gives 8e-9 of numpy's solution (K1's conditioning)
        assert np.linalg.norm(sol - np.linalg.solve(K1, b)) <= 1e-6 * np.linalg.norm(sol)
    assert pcg(A1, 1)[0] == -1


@pytest.mark.parametrize("dim", [2, 3])
def test_the_compiled_pattern_is_the_numpy_reference_s(dim):
    """kernels.sparse.band_pattern's loops against tests/naive.py's whole-array version (sort and
    unique over every block entry), entry for entry: the same integers, so the same factor."""
    x, y, tri, ab, hb = _lattice_matrix(12)
    n = len(x)
    order = minimum_degree(n, tri.edge_i, tri.edge_j)
    hb_d = dim * (hb + 1) // 2 + dim  # a band wide enough for D x D blocks of this lattice
    mine = band_pattern(tri.edge_i, tri.edge_j, tri.perm, hb_d, dim, order)
    ref = naive_band_pattern(tri.edge_i, tri.edge_j, tri.perm, hb_d, dim, order)
    for a, b in zip(mine, ref, strict=True):
        np.testing.assert_array_equal(a, b)


def test_simulate_reports_the_sparse_solves(tmp_path):
    """``ensemble simulate`` on the sparse path says how its corrections were solved, with the
    counts of runs.parquet; on the band (the smoke scene's default) it says nothing of them."""
    import pandas as pd
    from click.testing import CliRunner

    from ensemble.cli import main

    base = ["simulate", str(SMOKE), "--no-progress", "--set", "compaction.displacement_mm=1.0"]
    res = CliRunner().invoke(main, [*base, "--out", str(tmp_path / "band")])
    assert res.exit_code == 0, res.output
    assert "conjugate-gradient" not in res.output
    out = tmp_path / "sparse"
    res = CliRunner().invoke(main, [*base, "--out", str(out), "--set", "compaction.sparse_min_dof=0"])
    assert res.exit_code == 0, res.output
    r = pd.read_parquet(out / "runs.parquet").iloc[0]
    assert r.krylov_iterations > 0
    assert (f"{r.factorisations} factorisations, {r.krylov_iterations} conjugate-gradient iterations "
            f"on a kept factor, {r.krylov_fallbacks} solves refactored") in res.output  # fmt: skip
