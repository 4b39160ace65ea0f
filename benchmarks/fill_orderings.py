"""Fill and factor time of the stage-2 tangent (docs/performance.md, Scale): our profile Cholesky
in its band order against scipy's SuperLU with a minimum-degree ordering, on boxes of paper-section4.

Run::

    python benchmarks/fill_orderings.py 60 120 240 480      # box widths [mm]

Per box (realization seed 3): the tangent of a uniform compression increment at the packing, its
half-band, the entries of the profile Cholesky factor (``kernels.solve.band_cholesky``) and its
factor time, and the entries of L and the factor time of SuperLU with the multiple-minimum-degree
ordering of ``A + A^T`` and no pivoting (symmetric mode), best of 3.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from ensemble.compaction import step_schedule
from ensemble.config import load_config
from ensemble.lattice import triangulate
from ensemble.packing import pack
from ensemble.realization import make_rng
from ensemble.runner import realization_seed
from kernels.assembly import assemble, materials_record, particles_record
from kernels.lattice import filter_bars
from kernels.records import NO_WALL, new_bars
from kernels.solve import PIVOT_RTOL, band_cholesky

ROOT = Path(__file__).resolve().parents[1]


def scene(width: float):
    """Paper-section4's packing (realization seed 3) in a square box of ``width`` mm, its bars, and
    a uniform compression increment of one step: ``(pos, u, bars, nb, tri, particles, materials,
    dt)``, the arguments of kernels.assembly.assemble."""
    cfg = load_config(ROOT / "configs" / "paper-section4.toml",
                      {"scene.width_mm": width, "scene.height_mm": width, "compaction.dt_s": 1e-3})  # fmt: skip
    p = pack(cfg, make_rng(realization_seed(cfg.ensemble.seed, "", 3)))
    x, y, rc, rp = p.x_mm, p.y_mm, p.r_core_mm, p.r_mm
    n = len(x)
    tri = triangulate(x, y)
    pos = np.column_stack([x, y])
    keep = np.zeros(len(tri.edge_i), np.int64)
    nb = filter_bars(pos, rp, tri.edge_i, tri.edge_j, cfg.compaction.bar_cutoff, keep)
    bars = new_bars(nb)
    bars.i[:nb] = tri.edge_i[keep[:nb]]
    bars.j[:nb] = tri.edge_j[keep[:nb]]
    bars.w[:] = -1.0
    _, dz, dt = step_schedule(cfg)
    u = np.zeros((n, 2))
    u[:, 1] = -dz * y / y.max()
    m = cfg.materials
    materials = materials_record(m.core_stiffness_MPa_per_mm, m.binder_E_MPa,
                                 m.binder_viscosity_MPa_s, m.virtual_stiffness_N_per_mm)  # fmt: skip
    return pos, u, bars, nb, tri, particles_record(rc, rp), materials, dt


def tangent(width: float):
    """The banded tangent (lower band, diagonal last) of one box, and its half-band."""
    pos, u, bars, nb, tri, particles, materials, dt = scene(width)
    n = pos.shape[0]
    hb = tri.hb
    ab = np.zeros((2 * n, hb + 1))
    g = np.zeros(2 * n)
    assemble(pos, u, bars, nb, tri.perm, hb, particles, materials, dt,
             np.full((n, 2), NO_WALL, np.int64), False, False, True, True, ab, g)  # fmt: skip
    ab[:, hb] += 1e-6 * np.maximum(ab[:, hb], 1e-12) + 1e-9  # no supports: regularise the diagonal
    return ab, hb, n


def to_csc(ab: np.ndarray, hb: int) -> sp.csc_matrix:
    """The full symmetric matrix of a lower band."""
    nd = ab.shape[0]
    r, k = np.nonzero(ab)
    c = r - hb + k
    ok = c >= 0
    r, c, v = r[ok], c[ok], ab[r[ok], k[ok]]
    off = r != c
    rows = np.concatenate([r, c[off]])
    cols = np.concatenate([c, r[off]])
    vals = np.concatenate([v, v[off]])
    return sp.csc_matrix((vals, (rows, cols)), shape=(nd, nd))


def main() -> None:
    for width in map(float, sys.argv[1:] or ["60", "240"]):
        ab, hb, n = tangent(width)
        nd = ab.shape[0]
        work = ab.copy()
        first = np.zeros(nd, np.int64)
        band_cholesky(work, nd, hb, PIVOT_RTOL, first, 2)  # compile or load, outside the timing
        times = []
        for _ in range(3):
            work[:] = ab
            t = time.perf_counter()
            band_cholesky(work, nd, hb, PIVOT_RTOL, first, 2)
            times.append(time.perf_counter() - t)
        profile = int(np.sum(np.arange(nd) - first + 1))
        K = to_csc(ab, hb)
        lu_times = []
        for _ in range(3):
            t = time.perf_counter()
            lu = sla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                          options={"SymmetricMode": True})  # fmt: skip
            lu_times.append(time.perf_counter() - t)
        print(f"{width:.0f} mm: {n} particles, {nd} dof, half-band {hb}; profile Cholesky nnz(L) "
              f"{profile}, {min(times) * 1e3:.1f} ms; SuperLU (MMD on A+A^T) nnz(L) {lu.L.nnz}, "
              f"{min(lu_times) * 1e3:.1f} ms", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
