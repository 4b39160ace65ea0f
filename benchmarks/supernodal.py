"""Supernodal L D L^T (kernels.supernodal) against the up-looking one of the sparse path
(kernels.sparse.ldl_factor / ldl_solve) on real lattice tangents.

Run from the repository root::

    python benchmarks/supernodal.py                      # widths 120 and 240 mm
    python benchmarks/supernodal.py --widths 120 240 480 # 480 mm: 8,400 particles

Per box of paper-section4 (benchmarks/fill_orderings.py's ``tangent``: realization seed 3, the
tangent of one uniform compression increment, its diagonal regularised for want of supports):
the structure the package builds for its sparse path (ensemble.compaction's sparse structure: the
minimum-degree order of the particle graph, kernels.sparse.band_pattern, and the Sparse record of
kernels.records.new_sparse), the values gathered from the band as the stepper's gather does, then
ldl_factor and ldl_solve (the sparse path's factor until the twenty-fourth session) against supernodal_factor and
supernodal_solve in three symbolic variants: fundamental supernodes in the matrix's own order,
fundamental supernodes in a postorder of its elimination tree, and the default (postorder and
relaxed amalgamation). Times are the best of 5 after a warm-up, the kernels taking turns in each
round (the machine is shared: best-of and ratios, not single runs); a round of a kernel is a
factorisation, the first solve after it, and 5 solves back to back (the conjugate gradients on a
kept factor, kernels.supernodal.supernodal_pcg, solve with one factor many times). The table shows the
entries of L, the supernodes and their mean width, the explicit zeros amalgamation stores, the
symbolic step's time, and whether the two factors agree (the same pivot failure, the solutions'
relative difference, and each one's normwise backward error ``|A x - b| / (|A| |x| + |b|)``,
infinity norms).

480 mm needs a stage-1 packing of 8,400 particles, which can take minutes (the packing kernels
compile on a cold Numba cache; a few seconds on a warm one).

Exit status 2 on bad arguments, 1 if a factor fails its pivot test on a tangent, the two disagree
on it, or a backward error is above 1e-10.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time

import fill_orderings  # benchmarks/, the script's own directory
import numpy as np
import scipy.sparse as sp

from ensemble.compaction import _sparse_structure
from kernels.records import new_sparse
from kernels.solve import PIVOT_RTOL
from kernels.sparse import ldl_buffers, ldl_factor, ldl_solve, sym_matvec
from kernels.supernodal import (
    supernodal_factor,
    supernodal_solve,
    supernodal_stats,
    supernodal_symbolic,
)

VARIANTS = {
    "fundamental, own order": {"relax": False, "postorder": False},
    "fundamental, postorder": {"relax": False},
    "relaxed, postorder": {},
}
REPEATS = 5

# tangent() packs and triangulates the box through scene(); the pattern needs the same
# triangulation: one packing serves both
fill_orderings.scene = functools.lru_cache(maxsize=1)(fill_orderings.scene)


def lattice_system(width: float):
    """The sparse path's record for one box and its values: ``(particles, sparse)``, with
    ``sparse.Ax`` the tangent's upper triangle in the sparse order."""
    ab, hb, n = fill_orderings.tangent(width)
    tri = fill_orderings.scene(width)[4]
    assert int(tri.hb) == hb
    sparse = new_sparse(2 * n, _sparse_structure(tri, n))
    sparse.Ax[:] = ab[sparse.br, sparse.bk]  # the stepper's gather
    return n, sparse


def _ldl_args(sparse, q, ndof):
    return (ndof, sparse.Ap, sparse.Ai, sparse.Ax, q.Lp, q.Li, q.Lx, q.D, q.Dinv, q.Lnz, q.etree,
            q.iw, q.bw, q.fw, PIVOT_RTOL)  # fmt: skip


def _backward_error(A, ndof, sparse, x, b):
    y = np.empty(ndof)
    sym_matvec(ndof, sparse.Ap, sparse.Ai, sparse.Ax, x, y)
    norm_a = abs(A).sum(axis=1).max()
    return np.abs(y - b).max() / (norm_a * np.abs(x).max() + np.abs(b).max())


def _timed(fn, *args, **kw):
    """``fn(*args, **kw)`` and its time [s]."""
    t = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t


def _round(factor, solve, x, b, times):
    """One round: a factorisation, the solve right after it, then REPEATS solves back to back (as
    the conjugate gradients on a kept factor use it); each one's time into ``times``."""
    times["factor"].append(_timed(factor)[1])
    x[:] = b
    times["first"].append(_timed(solve, x)[1])
    for _ in range(REPEATS):
        x[:] = b
        times["solve"].append(_timed(solve, x)[1])


def bench(width: float) -> tuple[list[str], bool]:
    """The table's rows for one box, and whether the factors agreed."""
    n, sparse = lattice_system(width)
    ndof = 2 * n
    U = sp.csc_matrix((sparse.Ax, sparse.Ai, sparse.Ap), shape=(ndof, ndof))
    A = U + sp.triu(U, 1).T
    b = np.random.default_rng(0).standard_normal(ndof)
    qd = ldl_buffers(ndof, sparse.Ap, sparse.Ai)
    args = _ldl_args(sparse, qd, ndof)
    kernels = {
        "ldl_factor (up-looking CSC)": (
            functools.partial(ldl_factor, *args),
            functools.partial(ldl_solve, ndof, qd.Lp, qd.Li, qd.Lx, qd.Dinv),
            None,
            0.0,
        )
    }
    supernodal_symbolic(ndof, sparse.Ap, sparse.Ai)  # warm-up: compile or load
    for name, kw in VARIANTS.items():
        sn, t_sym = _timed(supernodal_symbolic, ndof, sparse.Ap, sparse.Ai, **kw)
        kernels[name] = (functools.partial(supernodal_factor, sn, sparse.Ax, PIVOT_RTOL),
                         functools.partial(supernodal_solve, sn), sn, t_sym)  # fmt: skip
    times = {name: {"factor": [], "first": [], "solve": []} for name in kernels}
    x = b.copy()
    for factor, solve, _, _ in kernels.values():  # warm-up: compile or load
        factor()
        solve(x)
    for _ in range(REPEATS):  # the kernels take turns, REPEATS rounds
        for name, (factor, solve, _, _) in kernels.items():
            _round(factor, solve, x, b, times[name])
    rows = []
    agree = True
    ref = None
    for name, (factor, solve, sn, t_sym) in kernels.items():
        bad = factor()
        x = b.copy()
        solve(x)
        be = _backward_error(A, ndof, sparse, x, b)
        tf, t1, ts = (min(times[name][k]) for k in ("factor", "first", "solve"))
        if ref is None:
            ref = (bad, x, tf, t1, ts)
            cols = f"{width:.0f} | {n} | {ndof} | {int(qd.Lp[-1])} | {name} | - | - | - | -"
            check = f"pivot {bad}, backward error {be:.0e}"
        else:
            s = supernodal_stats(sn)
            zeros = s["explicit_zeros"]
            cols = (f"| | | | {name} | {s['supernodes']} | {s['mean_width']:.2f} | "
                    f"{zeros} ({zeros / max(s['nnz_L'], 1):.0%}) | {t_sym * 1e3:.1f}")  # fmt: skip
            diff = np.linalg.norm(x - ref[1]) / np.linalg.norm(ref[1])
            check = f"pivot {bad}, backward error {be:.0e}, x differs by {diff:.0e}"
        agree = agree and bad == ref[0] == -1 and be <= 1e-10
        rows.append(f"| {cols} | {tf * 1e3:.2f} | {ref[2] / tf:.2f} | {t1 * 1e6:.0f} | "
                    f"{ref[3] / t1:.2f} | {ts * 1e6:.0f} | {ref[4] / ts:.2f} | {check} |")  # fmt: skip
    return rows, agree


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--widths", type=float, nargs="+", default=[120.0, 240.0], metavar="MM",
                    help="box widths [mm] (default: 120 240; 480 packs 8,400 particles)")  # fmt: skip
    opts = ap.parse_args(argv)
    bad = [w for w in opts.widths if not (np.isfinite(w) and 20.0 <= w <= 2000.0)]
    if bad:
        ap.error(f"--widths: box widths must lie within 20 and 2000 mm, got {bad}")
    print(
        "| width [mm] | particles | n | nnz(L) | factor | supernodes | mean width | explicit "
        "zeros | symbolic [ms] | factor [ms] | speed-up | first solve [us] | speed-up | "
        "solve, repeated [us] | speed-up | agreement |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    ok = True
    for width in opts.widths:
        rows, agree = bench(width)
        ok = ok and agree
        print("\n".join(rows), flush=True)
    if not ok:
        print("the supernodal factor disagrees with ldl_factor", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
