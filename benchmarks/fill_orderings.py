"""Fill and factor time of the stage-2 tangent (docs/performance.md, Scale): the profile Cholesky
in its band order against SuperLU with a minimum-degree ordering (scipy), on boxes of paper-section4.

Run: python benchmarks/fill_orderings.py 60 120 240 480   (box widths in mm)"""
import sys, time
import numpy as np, scipy.sparse as sp, scipy.sparse.linalg as sla
sys.path.insert(0, "benchmarks")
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
for w in map(float, sys.argv[1:]):
    cfg = load_config("configs/paper-section4.toml", {"scene.width_mm": w, "scene.height_mm": w, "compaction.dt_s": 1e-3})
    p = pack(cfg, make_rng(realization_seed(cfg.ensemble.seed, "", 3)))
    x, y, rc, rp = p.x_mm, p.y_mm, p.r_core_mm, p.r_mm
    n = len(x); tri = triangulate(x, y); pos = np.column_stack([x, y])
    keep = np.zeros(len(tri.edge_i), np.int64)
    nb = filter_bars(pos, rp, tri.edge_i, tri.edge_j, 1.5, keep)
    bars = new_bars(nb); bars.i[:nb] = tri.edge_i[keep[:nb]]; bars.j[:nb] = tri.edge_j[keep[:nb]]; bars.w[:] = -1.0
    hb = tri.hb; ab = np.zeros((2 * n, hb + 1)); g = np.zeros(2 * n)
    m = cfg.materials; _, dz, dt = step_schedule(cfg)
    u = np.zeros((n, 2)); u[:, 1] = -dz * y / y.max()
    assemble(pos, u, bars, nb, tri.perm, hb, particles_record(rc, rp), materials_record(m.core_stiffness_MPa_per_mm, m.binder_E_MPa, m.binder_viscosity_MPa_s, m.virtual_stiffness_N_per_mm), dt, np.full((n, 2), NO_WALL, np.int64), False, True, ab, g)
    for r in range(2 * n):
        ab[r, hb] += 1e-6 * max(ab[r, hb], 1e-12) + 1e-9
    nd = 2 * n
    rows, cols, vals = [], [], []
    for r in range(nd):
        for k in range(hb + 1):
            c = r - hb + k
            if c >= 0 and ab[r, k] != 0.0:
                rows.append(r); cols.append(c); vals.append(ab[r, k])
                if c != r:
                    rows.append(c); cols.append(r); vals.append(ab[r, k])
    K = sp.csc_matrix((vals, (rows, cols)), shape=(nd, nd))
    work = ab.copy(); first = np.zeros(nd, np.int64)
    band_cholesky(work, nd, hb, PIVOT_RTOL, first, 2)  # warm
    ts = []
    for _ in range(3):
        work[:] = ab; t = time.perf_counter(); band_cholesky(work, nd, hb, PIVOT_RTOL, first, 2); ts.append(time.perf_counter() - t)
    prof = int(sum(r - first[r] + 1 for r in range(nd)))
    tl = []
    for _ in range(3):
        t = time.perf_counter(); lu = sla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}); tl.append(time.perf_counter() - t)
    print(f"{w:.0f} mm: {n} particles, {nd} dof, half-band {hb}; profile Cholesky nnz(L) {prof}, {min(ts) * 1e3:.1f} ms; "
          f"SuperLU (MMD on A+A^T) nnz(L) {lu.L.nnz}, {min(tl) * 1e3:.1f} ms", flush=True)
