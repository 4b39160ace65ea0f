"""Rebuilding the triangulation: Lawson flips of the last one against a Qhull triangulation (the scale issue).

Run (docs/performance.md)::

    python benchmarks/lattice_repair.py --widths 60 240 480

Paper-section4's grading and materials, realization seed 3, boxes scaled as in bench_scale.py, the
first 0.5 mm at dt = 1e-3 s. Each time the compaction needs a new triangulation, both ways are
timed on the same centres, one right after the other (so a shared host's drift, which moves a whole
run by up to 1.5 x, moves both alike): ``ensemble.lattice.repair`` (with the Qhull call that
follows where it declines) and ``ensemble.lattice.triangulate`` (Qhull and the lattice's edges and
band ordering), best of 3 each. The compaction itself goes on with the repair's lattice, as the
package does. Prints per size: rebuilds, the share that flips gave, the median time of each way
and what a step pays for them on average.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _best(f, repeat=3):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t)
    return best, out


def one(width: float, seed: int, dt: float, travel: float) -> dict:
    import ensemble.compaction as C
    from ensemble.config import load_config
    from ensemble.lattice import repair, triangulate
    from ensemble.packing import pack
    from ensemble.realization import make_rng
    from ensemble.runner import realization_seed

    over = {"scene.width_mm": width, "scene.height_mm": width, "compaction.dt_s": dt,
            "compaction.displacement_mm": travel, "output.snapshots_at": []}  # fmt: skip
    cfg = load_config(ROOT / "configs" / "paper-section4.toml", over)
    packing = pack(cfg, make_rng(realization_seed(cfg.ensemble.seed, "", seed)))
    calls = []  # (repair's time with Qhull where it declined, Qhull's time, repaired?)

    def timed_repair(tri, pos, scale):
        x, y = pos[:, 0].copy(), pos[:, 1].copy()
        t_r, new = _best(lambda: repair(tri, pos, scale))
        t_q, fresh = _best(lambda: triangulate(x, y))
        calls.append((t_r + (t_q if new is None else 0.0), t_q, new is not None))
        return new if new is not None else fresh

    repair(triangulate(np.arange(4.0), np.array([0.0, 1.0, 0.0, 1.0])), np.zeros((4, 2)), 1.0)  # compile
    C.repair = timed_repair
    try:
        res = C.compact(cfg, packing)
    finally:
        C.repair = repair
    steps = res.summary["steps"]
    a = np.array(calls, dtype=float).reshape(-1, 3)
    if len(a) == 0:  # no rebuild in this travel
        a = np.zeros((1, 3))
    return {"width_mm": width, "particles": len(packing), "steps": steps, "rebuilds": len(calls),
            "repaired": int(a[:, 2].sum()), "repair_ms": 1e3 * np.median(a[:, 0]),
            "qhull_ms": 1e3 * np.median(a[:, 1]), "repair_us_step": 1e6 * a[:, 0].sum() / steps,
            "qhull_us_step": 1e6 * a[:, 1].sum() / steps}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--widths", type=float, nargs="+", default=[60.0, 240.0, 480.0])
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--travel", type=float, default=0.5, help="piston travel [mm]")
    args = ap.parse_args()
    print("| box | particles | rebuilds | by flips | flips (median ms) | Qhull (median ms) | flips, us a step | Qhull, us a step |")
    print("|---|---|---|---|---|---|---|---|")
    for w in args.widths:
        r = one(w, args.seed, args.dt, args.travel)
        print(f"| {r['width_mm']:.0f} mm | {r['particles']:,} | {r['rebuilds']} | {r['repaired']} | "
              f"{r['repair_ms']:.2f} | {r['qhull_ms']:.2f} | {r['repair_us_step']:.0f} | {r['qhull_us_step']:.0f} |",
              flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
