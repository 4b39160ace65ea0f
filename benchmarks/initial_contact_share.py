"""Initial contact share at 0 % compaction under several readings of what is counted (issue 11.7).

    python benchmarks/initial_contact_share.py [CONFIG] [--seeds 16] [--set KEY=VALUE]... [--no-target]

Packs ``--seeds`` packings of the scene (``ensemble pack --seed s`` for s = 0 .. seeds-1), builds
the Delaunay lattice of the centres exactly as stage 2 does before its first step
(``ensemble.lattice.triangulate``, bars with ``d < bar_cutoff (Rp_i + Rp_j)``) and prints, as
mean ± Student-t 95 % half-width over the seeds, the shares of core / binder / none under:

- ``cutoff``: the bars kept below the cut-off, typed by length (Fig. 8): what ``steps.parquet``
  and the snapshot at 0 % count;
- ``all-edges``: every Delaunay edge, no cut-off;
- ``interior``: the kept bars without the convex-hull edges;
- ``pairs``: every particle pair closer than the cut-off (not only Delaunay neighbours);
- with ``--first-steps K``: the records of stage-2 steps 1 and K (dt 1e-3 s), as counted in
  ``steps.parquet`` and with the contacts in tension (``n_tension``) counted as none (section 3.3);
- ``overlap>tol``: the kept bars with binder only where the overlap ``Rp_i + Rp_j - d`` exceeds
  ``tol`` mm (a contact that merely touches counts as none), for a ladder of ``tol``.

It also prints the mean number of binder contacts per particle and the overlap quantiles of the
binder bars. ``--no-target`` drops ``packing.target_porosity`` (the fall's porosity, no removal).
``--unset KEY`` drops any other dotted key (``binder.core_fraction`` with ``--set
binder.thickness_ratio=...``). A plain script (docs/validation.md, "Initial contact share at 0 % compaction: readings tried").
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import tomllib

ROOT = Path(__file__).resolve().parents[1]
TOLS_MM = (1e-9, 1e-6, 1e-4, 1e-3, 3e-3)


def shares(types: np.ndarray) -> np.ndarray:
    n = max(len(types), 1)
    return np.array([np.sum(types == 2), np.sum(types == 1), np.sum(types == 0)]) / n


def classify(d, rcs, rps, tol=0.0):
    return np.where((rcs > 0) & (d <= rcs), 2, np.where(d < rps - tol, 1, 0))


def measure(x, y, rc, rp, cutoff):
    from scipy.spatial import cKDTree

    from ensemble.lattice import triangulate

    tri = triangulate(x, y)
    bi, bj = tri.edge_i, tri.edge_j
    d = np.hypot(x[bj] - x[bi], y[bj] - y[bi])
    rps, rcs = rp[bi] + rp[bj], rc[bi] + rc[bj]
    keep = d < cutoff * rps
    out = {}
    t_all = classify(d, rcs, rps)
    out["all-edges"] = shares(t_all)
    out["cutoff"] = shares(t_all[keep])
    hull = set()
    h = tri.hull
    for k in range(len(h)):
        a, b = int(h[k]), int(h[(k + 1) % len(h)])
        hull.add((min(a, b), max(a, b)))
    on_hull = np.array([(int(a), int(b)) in hull for a, b in zip(bi, bj, strict=True)])
    out["interior"] = shares(t_all[keep & ~on_hull])
    tree = cKDTree(np.column_stack([x, y]))
    pi, pj = np.array(sorted(tree.query_pairs(cutoff * 2.0 * rp.max()))).T
    dp = np.hypot(x[pj] - x[pi], y[pj] - y[pi])
    sp = rp[pi] + rp[pj]
    kp = dp < cutoff * sp
    out["pairs"] = shares(classify(dp[kp], (rc[pi] + rc[pj])[kp], sp[kp]))
    for tol in TOLS_MM:
        out[f"overlap>{tol:g}"] = shares(classify(d[keep], rcs[keep], rps[keep], tol))
    tb = t_all[keep] == 1
    delta = (rps - d)[keep][tb]
    extra = {
        "n": len(x),
        "bars": int(keep.sum()),
        "binder_per_particle": 2.0 * tb.sum() / len(x),
        "overlap_q": np.quantile(delta, [0.0, 0.1, 0.5, 0.9, 1.0]) if len(delta) else np.zeros(5),
    }
    return out, extra


def first_steps(cfg, packing, k: int) -> dict[str, np.ndarray]:
    """Shares in the records of stage-2 steps 1 and ``k``, tension counted as the length's type
    (``steps.parquet``) and as none (section 3.3, from ``n_tension``)."""
    from ensemble.compaction import compact
    from ensemble.config import apply_overrides

    c = cfg.compaction
    over = {
        "compaction.dt_s": 1e-3,
        "compaction.displacement_mm": k * c.velocity_mm_s * 1e-3,
        "output.record_every": 0.1 * c.velocity_mm_s * 1e-3 / cfg.scene.height_mm,
        "output.snapshots_at": [],
    }
    st = compact(apply_overrides(cfg, over), packing).steps
    out = {}
    for label, row in (("step 1", st.iloc[0]), (f"step {k}", st.iloc[-1])):
        nb = row.n_bars
        out[label] = np.array([row.n_core, row.n_binder, row.n_none]) / nb
        t = row.n_tension  # real contacts acting virtual; all binder here (no core contact forms)
        out[label + " tens=none"] = np.array([row.n_core, row.n_binder - t, row.n_none + t]) / nb
    return out


def ci95(v: np.ndarray) -> float:
    from scipy.stats import t

    return float(t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else 0.0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("config", nargs="?", default=str(ROOT / "configs/paper-section4.toml"))
    ap.add_argument("--seeds", type=int, default=16)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--no-target", action="store_true", help="drop packing.target_porosity")
    ap.add_argument("--unset", action="append", default=[], metavar="KEY",
                    help="drop a dotted key of the config (e.g. binder.core_fraction)")
    ap.add_argument("--first-steps", type=int, default=0, metavar="K",
                    help="also run K stage-2 steps (dt 1e-3 s) and count the records of step 1 and K")
    args = ap.parse_args()

    from ensemble.config import apply_raw_overrides, config_from_dict, parse_override
    from ensemble.packing import pack
    from ensemble.realization import make_rng

    raw = tomllib.loads(Path(args.config).read_text())
    raw = apply_raw_overrides(raw, dict(parse_override(s) for s in args.sets))
    if args.no_target:
        args.unset.append("packing.target_porosity")
    for key in args.unset:
        section, _, name = key.partition(".")
        raw.get(section, {}).pop(name, None)
    cfg = config_from_dict(raw)
    rows: dict[str, list] = {}
    ext: list[dict] = []
    por = []
    for s in range(args.first_seed, args.first_seed + args.seeds):
        p = pack(cfg, make_rng(s))
        out, extra = measure(p.x_mm, p.y_mm, p.r_core_mm, p.r_mm, cfg.compaction.bar_cutoff)
        for k, v in out.items():
            rows.setdefault(k, []).append(v)
        ext.append(extra)
        por.append(p.info["porosity"])
        if args.first_steps:
            for k, v in first_steps(cfg, p, args.first_steps).items():
                rows.setdefault(k, []).append(v)
    n = np.array([e["n"] for e in ext])
    print(f"{args.config} {' '.join(args.sets)} unset: {' '.join(args.unset)}")
    print(f"seeds {args.first_seed}..{args.first_seed + args.seeds - 1}: particles "
          f"{n.min()}-{n.max()}, porosity {np.mean(por):.4f} ± {ci95(np.array(por)):.4f}, "
          f"bars {np.mean([e['bars'] for e in ext]):.1f}")
    bpp = np.array([e["binder_per_particle"] for e in ext])
    print(f"binder contacts per particle {bpp.mean():.3f} ± {ci95(bpp):.3f}")
    q = np.mean([e["overlap_q"] for e in ext], axis=0)
    print("binder-bar overlap [mm] min/10/50/90 %/max (seed mean): "
          + " ".join(f"{v:.2e}" for v in q))
    print(f"{'reading':<16} {'core':>16} {'binder':>16} {'none':>16}")
    for k, v in rows.items():
        a = np.array(v)
        cells = [f"{a[:, c].mean():.3f} ± {ci95(a[:, c]):.3f}" for c in range(3)]
        print(f"{k:<16} " + " ".join(f"{c:>16}" for c in cells))


if __name__ == "__main__":
    main()
