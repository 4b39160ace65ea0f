"""Stage 2 cost: one realization of a scene, per-step time, Newton work, memory and the cost split.

Run (docs/performance.md)::

    python benchmarks/bench_compaction.py                       # paper-section4 at dt = 1e-4 s
    python benchmarks/bench_compaction.py --dt 1e-3 --seeds 3   # quicker
    python benchmarks/bench_compaction.py --config configs/smoke.toml --dt 2e-3

Prints, per seed, the wall time of the compaction (stage 2 only, JIT cache warm), microseconds per
step, Newton iterations per step, verification re-solves, retriangulations (cut-off widenings on a
singular matrix) and full triangulation rebuilds, and the peak resident memory of the process; then the
median over seeds, and the split of a step's cost between the triangulation check, the bar laws and
assembly, and the banded factorisation and solve, measured on the final state of the last seed
(unit costs times the counts of the run).
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time
import timeit

import numpy as np

from ensemble.compaction import compact, step_schedule
from ensemble.config import load_config
from ensemble.lattice import triangulate
from ensemble.packing import pack
from ensemble.realization import make_rng
from ensemble.runner import realization_seed
from kernels.assembly import assemble, constrain, materials_record, particles_record
from kernels.lattice import delaunay_still_valid, filter_bars
from kernels.records import NO_WALL, new_bars
from kernels.solve import PIVOT_RTOL, band_cholesky, band_solve


def unit_costs(cfg, x, y, rc, rp):
    """Median cost [s] of one validity check, one force+stiffness assembly, one factor and solve."""
    tri = triangulate(x, y)
    pos = np.column_stack([x, y])
    n = len(x)
    ne = len(tri.edge_i)
    keep = np.zeros(ne, np.int64)
    nb = filter_bars(pos, rp, tri.edge_i, tri.edge_j, cfg.compaction.bar_cutoff, keep)
    bars = new_bars(nb)
    bars.i[:nb] = tri.edge_i[keep[:nb]]
    bars.j[:nb] = tri.edge_j[keep[:nb]]
    bars.w[:] = -1.0  # warm angles: after the first call, each bar starts from its last
    ab = np.zeros((2 * n, tri.hb + 1))
    g = np.zeros(2 * n)
    virtual = np.full((n, 2), NO_WALL, np.int64)
    m = cfg.materials
    _, dz, dt = step_schedule(cfg)
    particles = particles_record(rc, rp)
    materials = materials_record(m.core_stiffness_MPa_per_mm, m.binder_E_MPa,
                                 m.binder_viscosity_MPa_s, m.virtual_stiffness_N_per_mm)
    us = []
    for f in (1 - 1e-4, 1 + 1e-4):  # two iterates: the bar lengths change between calls
        u = np.zeros((n, 2))
        u[:, 1] = -dz * y / y.max() * f  # a uniform compression increment: realistic bar states
        us.append(u)
    calls = [0]

    def asm():
        calls[0] += 1
        assemble(pos, us[calls[0] % 2], bars, nb, tri.perm, tri.hb, particles, materials, dt,
                 virtual, False, False, True, True, ab, g)  # fmt: skip

    asm()
    fixed = np.zeros(2 * n, np.bool_)
    ab0 = ab.copy()  # none fixed: regularise the diagonal instead
    for r in range(2 * n):
        ab0[r, tri.hb] += 1e-6 * max(ab0[r, tri.hb], 1e-12) + 1e-9
    work = ab0.copy()
    first = np.zeros(2 * n, np.int64)

    def fac():
        work[:] = ab0
        band_cholesky(work, 2 * n, tri.hb, PIVOT_RTOL, first, 2)

    def copy():
        work[:] = ab0

    b = g.copy()

    def sol():
        b[:] = g
        band_solve(work, 2 * n, tri.hb, b, first)

    def chk():
        delaunay_still_valid(pos, tri.triangles, tri.quads, tri.hull, float(np.mean(rp)))

    def rep(f, number=30):
        return min(timeit.repeat(f, number=number, repeat=7)) / number

    fac()
    constrain(ab, tri.hb, g, fixed)
    t_copy = rep(copy)
    return {
        "check": rep(chk),
        "assemble": rep(asm),
        "factor": rep(fac) - t_copy,
        "solve": rep(sol),
        "hb": tri.hb,
        "bars": nb,
        "binder_bars": int(np.sum(bars.law[:nb] == 1)),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="configs/paper-section4.toml")
    ap.add_argument("--dt", type=float, default=1e-4)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--displacement", type=float, default=None, help="shorten the piston travel [mm]")
    args = ap.parse_args()
    over = {"compaction.dt_s": args.dt}
    if args.displacement is not None:
        over["compaction.displacement_mm"] = args.displacement
    cfg = load_config(args.config, over)
    # warm the JIT cache on a short run
    warm = load_config(args.config, {"compaction.dt_s": args.dt, "compaction.displacement_mm": cfg.compaction.displacement_mm / 50})
    p0 = pack(warm, make_rng(realization_seed(cfg.ensemble.seed, "", 0)))
    compact(warm, p0)
    per_step = []
    last = None
    for r in range(args.seeds):
        p = pack(cfg, make_rng(realization_seed(cfg.ensemble.seed, "", r)))
        t0 = time.perf_counter()
        res = compact(cfg, p)
        wall = time.perf_counter() - t0
        s = res.summary
        us = wall / s["steps"] * 1e6
        per_step.append(us)
        print(
            f"seed {r}: {len(p)} particles, {s['steps']} steps in {wall:.2f} s = {us:.0f} us/step; "
            f"Newton {s['newton_iterations'] / s['steps']:.2f}/step (assemblies "
            f"{s['assemblies'] / s['steps']:.2f}, factorisations {s['factorisations'] / s['steps']:.2f}), "
            f"verification re-solves "
            f"{s['verification_resolves'] / s['steps']:.3f}/step, retriangulations "
            f"{s['retriangulations']}, rebuilds {s['rebuilds']}"
        )
        last = (p, res)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"median {statistics.median(per_step):.0f} us/step over {args.seeds} seeds; peak RSS {rss_mb:.0f} MB")
    p, res = last
    snap = res.snapshots
    if snap is not None and len(snap):
        parts = snap[(snap.kind == "particle") & (snap.snapshot == snap.snapshot.max())]
        x, y = parts.x_mm.to_numpy(), parts.y_mm.to_numpy()
    else:
        x, y = p.x_mm, p.y_mm
    u = unit_costs(cfg, x, y, p.r_core_mm, p.r_mm)
    s = res.summary
    steps = s["steps"]
    newton = s["newton_iterations"] / steps
    # per step: one validity check, the counted assemblies and factorisations, Newton solves; the
    # rest of the measured time (Python between calls, bar filter, verifications, records) apart
    split = {
        "triangulation check": u["check"],
        "bar laws + assembly": s["assemblies"] / steps * u["assemble"],
        "factorisation": s["factorisations"] / steps * u["factor"],
        "solve": newton * u["solve"],
    }
    split["rest"] = max(0.0, res.summary["compaction_wall_s"] / steps - sum(split.values()))
    total = sum(split.values())
    print(
        f"cost split at the final state ({u['bars']} bars, {u['binder_bars']} binder, half-band "
        f"{u['hb']}): " + ", ".join(f"{k} {v * 1e6:.0f} us ({v / total:.0%})" for k, v in split.items())
    )
    print(f"unit costs: check {u['check'] * 1e6:.1f} us, assembly {u['assemble'] * 1e6:.1f} us, factor {u['factor'] * 1e6:.1f} us, solve {u['solve'] * 1e6:.1f} us")


if __name__ == "__main__":
    main()
