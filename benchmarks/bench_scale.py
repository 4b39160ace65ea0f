"""Stage-2 cost against the number of particles (the scale issue): boxes of 60 to 480 mm.

Run (docs/performance.md)::

    python benchmarks/bench_scale.py                       # 60, 120, 240, 480 mm
    python benchmarks/bench_scale.py --widths 60 240       # the check's pair: their ratio

Paper-section4's grading and materials, realization seed 3, the box scaled with
``scene.width_mm = scene.height_mm = W``, the first 0.5 mm of piston travel at dt = 1e-3 s (300
steps). Each size runs in a process of its own (its peak resident memory is its own, the JIT cache
warm). Prints per size: particles, us a step (stage-2 time ``compaction_wall_s`` over the steps),
Newton corrections and factorisations a step, the half-bandwidth and peak memory; then the exponent
of a least-squares fit of log(us a step) on log(particles), the ratio of the largest to the
smallest box against (N_large / N_small)^1.2, and the cost split at the largest size
(benchmarks/bench_compaction.py's unit costs times the run's counts; the sparse factor's above
``compaction.sparse_min_dof``).
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TARGET_EXPONENT = 1.2


def one(width: float, seed: int, dt: float, travel: float, split: bool, sparse_min_dof=None) -> dict:
    """Pack and compact one box; the figures of the run (in this process)."""
    sys.path.insert(0, str(HERE))
    from bench_compaction import unit_costs

    from ensemble.compaction import compact
    from ensemble.config import load_config
    from ensemble.packing import pack
    from ensemble.realization import make_rng
    from ensemble.runner import realization_seed

    over = {"scene.width_mm": width, "scene.height_mm": width, "compaction.dt_s": dt,
            "compaction.displacement_mm": travel, "output.snapshots_at": []}  # fmt: skip
    if sparse_min_dof is not None:
        over["compaction.sparse_min_dof"] = sparse_min_dof
    cfg = load_config(ROOT / "configs" / "paper-section4.toml", over)
    # warm the JIT cache (compile or load) on a small box, outside the timing: the band path and
    # the sparse one (forced: the small box is below sparse_min_dof)
    for smd in (None, 0):
        extra = {} if smd is None else {"compaction.sparse_min_dof": smd}
        warm = load_config(ROOT / "configs" / "paper-section4.toml", {**over, "scene.width_mm": 30.0,
                           "scene.height_mm": 30.0, "compaction.displacement_mm": 10 * dt, **extra})  # fmt: skip
        compact(warm, pack(warm, make_rng(realization_seed(warm.ensemble.seed, "", seed))))
    packing = pack(cfg, make_rng(realization_seed(cfg.ensemble.seed, "", seed)))
    cpu = time.process_time()  # the process's CPU time: less moved than wall time by a shared host
    res = compact(cfg, packing)
    cpu = time.process_time() - cpu
    s = res.summary
    steps = s["steps"]
    out = {
        "width_mm": width,
        "particles": len(packing),
        "steps": steps,
        "us_per_step": s["compaction_wall_s"] / steps * 1e6,
        "cpu_us_per_step": cpu / steps * 1e6,
        "krylov_per_step": s.get("krylov_iterations", 0) / steps,
        "newton_per_step": s["newton_iterations"] / steps,
        "factorisations_per_step": s["factorisations"] / steps,
        "assemblies_per_step": s["assemblies"] / steps,
        "rebuilds": s["rebuilds"],  # new triangulations (Lawson flips or Qhull), reuses of a recent one
        "qhull_rebuilds": s.get("qhull_rebuilds", s["rebuilds"]),  # a tree before the flips: all Qhull
        "reuses": s["triangulation_reuses"],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }
    if split:
        u = unit_costs(cfg, packing.x_mm, packing.y_mm, packing.r_core_mm, packing.r_mm)
        cg = 0.0
        if 2 * len(packing) >= cfg.compaction.sparse_min_dof:  # the run factored sparse: time that
            u["factor"], u["solve"], matvec = sparse_costs(packing)
            # the conjugate gradients' iterations, the fallbacks' included (krylov_iterations each)
            its = s["krylov_iterations"] + s["krylov_fallbacks"] * cfg.compaction.krylov_iterations
            cg = its / steps * (u["solve"] + matvec)
        parts = {
            "triangulation check": u["check"],
            "bar laws + assembly": s["assemblies"] / steps * u["assemble"],
            "factorisation": s["factorisations"] / steps * u["factor"],
            "solve": s["newton_iterations"] / steps * u["solve"],
            "conjugate gradients": cg,
        }
        parts["rest"] = max(0.0, s["compaction_wall_s"] / steps - sum(parts.values()))
        out["split_us"] = {k: v * 1e6 for k, v in parts.items()}
        out["half_band"] = int(u["hb"])
    return out


def sparse_costs(packing) -> tuple[float, float, float]:
    """Best-of-5 time [s] of one sparse factorisation (gather included), one solve and one product
    with the tangent (a conjugate-gradient iteration is a solve and a product) of the packing's
    tangent, through the stepper's own path (ensemble.compaction._sparse_structure,
    kernels.stepper._factor and _solve, kernels.sparse.sym_matvec) as it runs above sparse_min_dof."""

    from fill_orderings import tangent

    from ensemble.compaction import _sparse_structure
    from ensemble.lattice import triangulate
    from kernels.records import new_sparse, new_work
    from kernels.sparse import sym_matvec
    from kernels.stepper import _factor, _solve

    ab, hb, n = tangent(float(packing.width_mm))
    nd = 2 * n
    work = new_work(nd, hb)
    sparse = new_sparse(nd, _sparse_structure(triangulate(packing.x_mm, packing.y_mm), n))
    x = np.ones(nd)
    y = np.empty(nd)
    best = []
    for f in (lambda: _factor(work, sparse, ab, nd, hb, 2), lambda: _solve(work, sparse, ab, nd, hb, x),
              lambda: sym_matvec(nd, sparse.Ap, sparse.Ai, sparse.Ax, x, y)):  # fmt: skip
        f()
        ts = []
        for _ in range(5):
            t = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t)
        best.append(min(ts))
    return best[0], best[1], best[2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--widths", type=float, nargs="+", default=[60.0, 120.0, 240.0, 480.0])
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--travel", type=float, default=0.5, help="piston travel [mm]")
    ap.add_argument("--sparse-min-dof", type=int, default=None,
                    help="compaction.sparse_min_dof (default the config's; a large value: the band)")  # fmt: skip
    ap.add_argument("--one", type=float, help=argparse.SUPPRESS)  # internal: one size, JSON out
    ap.add_argument("--split", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one is not None:
        print(json.dumps(one(args.one, args.seed, args.dt, args.travel, args.split, args.sparse_min_dof)))
        return
    rows = []
    for k, w in enumerate(args.widths):
        cmd = [sys.executable, __file__, "--one", str(w), "--seed", str(args.seed), "--dt", str(args.dt),
               "--travel", str(args.travel)] + (["--split"] if k == len(args.widths) - 1 else [])  # fmt: skip
        if args.sparse_min_dof is not None:
            cmd += ["--sparse-min-dof", str(args.sparse_min_dof)]
        done = subprocess.run(cmd, capture_output=True, text=True, check=True)
        row = json.loads(done.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(
            f"{row['width_mm']:5.0f} mm  {row['particles']:6d} particles  {row['us_per_step']:10.0f} us a step "
            f"(CPU {row['cpu_us_per_step']:.0f})  Newton {row['newton_per_step']:.2f}  "
            f"factorisations {row['factorisations_per_step']:.2f}  CG {row['krylov_per_step']:.1f}  "
            f"rebuilds {row['rebuilds']} (Qhull {row['qhull_rebuilds']}), reuses {row['reuses']}  "
            f"peak {row['peak_rss_mb']:.0f} MB",
            flush=True,
        )
    n = np.array([r["particles"] for r in rows], float)
    t = np.array([r["us_per_step"] for r in rows], float)
    if len(rows) > 1:
        slope = np.polyfit(np.log(n), np.log(t), 1)[0]
        ratio = t[-1] / t[0]
        target = (n[-1] / n[0]) ** TARGET_EXPONENT
        print(f"fitted exponent {slope:.2f} (target <= {TARGET_EXPONENT}); "
              f"{rows[-1]['width_mm']:.0f} mm / {rows[0]['width_mm']:.0f} mm: {ratio:.1f} x against "
              f"({n[-1]:.0f}/{n[0]:.0f})^{TARGET_EXPONENT} = {target:.1f}")  # fmt: skip
        for a, b in zip(rows, rows[1:], strict=False):
            print(f"  {a['particles']} -> {b['particles']}: local exponent "
                  f"{math.log(b['us_per_step'] / a['us_per_step']) / math.log(b['particles'] / a['particles']):.2f}")  # fmt: skip
    last = rows[-1]
    if "split_us" in last:
        total = sum(last["split_us"].values())
        print(f"cost split at {last['particles']} particles (half-band {last['half_band']} dof): "
              + ", ".join(f"{k} {v:.0f} us ({v / total:.0%})" for k, v in last["split_us"].items()))  # fmt: skip


if __name__ == "__main__":
    main()
