"""Adaptive steps against the paper's fixed dt on paper-section4 (docs/performance.md, "Adaptive
steps").

    python benchmarks/adaptive.py [--realizations 12] [--jobs 2] [--out results/adaptive-bench]
                                  [--tolerances 1e-2,1e-3] [--coarse 1e-3] [--reference 1e-5]

Runs, on the same seeds, the reference at fixed steps of ``--reference`` (the paper's 1e-5 s),
fixed steps of ``--coarse`` and the adaptive steps (``compaction.adaptive``, from dt_s = the
reference's dt up to the config's ``compaction.dt_max_s``) at each tolerance, as the rungs of one
``ensemble study`` in ``--out`` (re-running resumes: finished realizations are kept). It prints per
rung: the mean steps and the median run time of a realization, their ratios to the reference, and
the error of the ensemble-mean curves against the reference's (max over the record grid from 0.5 %
compaction; shares and k0 absolute, k0 where the reference pressure is at least 1 % of its peak,
pressures relative to the reference's peak), each with the paired standard error of that difference,
``std_r(q_r - q_ref,r) / sqrt(n)`` at the grid point of the largest error: a difference within about
two of those is not resolved by this many realizations (any change of the solver path moves single
realizations by a few %, docs/performance.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from ensemble.config import load_config
from ensemble.study import Tolerance, run_study, rung_dirname

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "paper-section4.toml"
GRID_START = 0.005  # below 0.5 % compaction the piston has not met the packing: no pressure
QUANTITIES = ("frac_binder", "frac_none", "k0", "vertical_pressure_MPa", "horizontal_pressure_MPa")
SHORT = {"frac_binder": "binder", "frac_none": "none", "k0": "k0",
         "vertical_pressure_MPa": "p_vert", "horizontal_pressure_MPa": "p_horiz"}  # fmt: skip


def _curves(rung_dir: Path, grid: np.ndarray) -> dict[int, dict[str, np.ndarray]]:
    """Each ok realization's curves on ``grid``."""
    steps = pd.read_parquet(rung_dir / "steps.parquet")
    runs = pd.read_parquet(rung_dir / "runs.parquet")
    ok = set(runs.loc[runs.status == "ok", "realization"])
    out = {}
    for r, g in steps.groupby("realization"):
        if r in ok:
            g = g.sort_values("compaction_degree")
            out[int(r)] = {q: np.interp(grid, g.compaction_degree, g[q]) for q in QUANTITIES}
    return out


def paired_errors(ref, other, realizations):
    """Max error of the mean curve and the paired standard error at its grid point, per quantity."""
    rows = {}
    peak = {q: np.max(np.mean([ref[r][q] for r in realizations], axis=0)) for q in QUANTITIES}
    pv = np.mean([ref[r]["vertical_pressure_MPa"] for r in realizations], axis=0)
    for q in QUANTITIES:
        diff = np.array([other[r][q] - ref[r][q] for r in realizations])
        mean = diff.mean(axis=0)
        sem = diff.std(axis=0, ddof=1) / np.sqrt(len(realizations))
        where = np.ones_like(mean, bool)
        scale = 1.0
        if q == "k0":
            where = pv >= 0.01 * pv.max()
        if "pressure" in q:
            scale = peak[q]
        k = int(np.argmax(np.where(where, np.abs(mean), -np.inf)))
        rows[q] = (abs(mean[k]) / scale, sem[k] / scale)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--realizations", type=int, default=12)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "adaptive-bench")
    ap.add_argument("--tolerances", default="1e-2,1e-3")
    ap.add_argument("--coarse", type=float, default=1e-3)
    ap.add_argument("--reference", type=float, default=1e-5)
    ap.add_argument("--config", type=Path, default=CONFIG)
    args = ap.parse_args()
    cfg = load_config(args.config)
    tols = [float(t) for t in args.tolerances.split(",") if t]
    result = run_study(
        cfg, args.out, dts=[args.coarse, args.reference], tolerances=tols,
        sizes=[2, args.realizations], tolerance=Tolerance(share=0.01, pressure_rel=0.02),
        jobs=args.jobs, progress=True, plot=True,
    )  # fmt: skip
    record_every = cfg.output.record_every
    top = cfg.compaction.displacement_mm / cfg.scene.height_mm
    grid = np.arange(GRID_START, top + 1e-12, record_every)
    keys = [args.reference, args.coarse, *[("adaptive", args.reference, t) for t in sorted(tols, reverse=True)]]
    curves = {k: _curves(args.out / rung_dirname(k), grid) for k in keys}
    shared = sorted(set.intersection(*(set(c) for c in curves.values())))
    runs = {k: pd.read_parquet(args.out / rung_dirname(k) / "runs.parquet") for k in keys}
    ref_runs = runs[args.reference]
    ref_runs = ref_runs[ref_runs.realization.isin(shared)]
    ref_steps = ref_runs.steps.mean()
    ref_wall = ref_runs.compaction_wall_s.median()
    print(f"\n{args.config.name}: {len(shared)} realizations ok at every rung (paired), "
          f"reference dt = {args.reference:g} s ({ref_steps:.0f} steps, median "
          f"{ref_wall:.1f} s a realization)")  # fmt: skip
    head = ["rung", "steps", "x fewer", "s/real.", "x faster"] + [SHORT[q] for q in QUANTITIES]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for k in keys[1:]:
        r = runs[k][runs[k].realization.isin(shared)]
        steps = r.steps.mean()
        wall = r.compaction_wall_s.median()
        errs = paired_errors(curves[args.reference], curves[k], shared)
        label = f"dt {k:g}" if not isinstance(k, tuple) else f"adaptive tol {k[2]:g}"
        cells = [label, f"{steps:.0f}", f"{ref_steps / steps:.0f}", f"{wall:.2f}", f"{ref_wall / wall:.0f}"]
        for q in QUANTITIES:
            e, se = errs[q]
            cells.append(f"{100 * e:.1f} % ± {100 * se:.1f}" if "pressure" in q else f"{e:.4f} ± {se:.4f}")
        print("| " + " | ".join(cells) + " |")
    print(f"\nstudy tables and plot in {args.out}/ ({len(result.study)} rungs)")


if __name__ == "__main__":
    main()
