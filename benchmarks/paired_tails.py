"""Where the pressure error of a study comes from: the tails of the paired differences.

    python benchmarks/paired_tails.py results/adaptive-bench [--reference dt=1e-05] [--figure PATH]

Reads a finished ``ensemble study`` (or ``benchmarks/adaptive.py``) directory, one subdirectory a
rung, and compares every rung with the reference on the same realizations, record by record (the
rungs record on the same compaction-degree grid, ``output.record_every``), from 0.5 % compaction
as benchmarks/adaptive.py compares them. For each pressure it prints, as fractions of the peak of the reference's mean
curve (and for k0 and the binder share as absolute differences, k0 where the reference's mean
vertical pressure is at least 1 % of its peak, as the study compares it):

- ``mean``: the largest over the grid of the mean paired difference (the study's error) and its
  paired standard error there;
- ``trimmed``: the same with the 5 % trimmed mean (the 5 % largest and smallest differences of
  each grid point left out: Wilcox, *Introduction to Robust Estimation and Hypothesis Testing*,
  3rd ed., 2012, section 3.5) and ``median``: with the median. A step error moves every
  realization and shows in all three; a rare event that one run records and the other does not
  (a load drop at the instant of a record) moves the mean alone;
- ``drops``: the isolated load drops a realization records (a record below 0.8 of both its
  neighbours: a snap-through recorded before the packing reloads), per realization, in the rung
  and paired against the reference (mean ± standard error);
- ``largest``: the one realization and degree with the largest difference, and its share of the
  mean's worst point.

The figure (default ``DIR/paired-tails.png``) shows the mean, trimmed mean and median difference
of the vertical pressure against compaction for each rung, and the two curves of the realization
with the largest single difference.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from adaptive import GRID_START as FROM_DEGREE  # the grid benchmarks/adaptive.py compares on
from scipy import stats

from ensemble.study import Tolerance

PRESSURE_FLOOR = Tolerance().pressure_floor  # k0 where the reference carries 1 % of its peak

PRESSURES = ("vertical_pressure_MPa", "horizontal_pressure_MPa")
SHARES = ("k0", "frac_binder")  # absolute differences (ensemble.study)
TRIM = 0.05
DROP = 0.8  # a record below this fraction of both neighbours is an isolated load drop


def curves(run: Path, column: str) -> pd.DataFrame:
    steps = pd.read_parquet(run / "steps.parquet", columns=["realization", "compaction_degree", column])
    runs = pd.read_parquet(run / "runs.parquet", columns=["realization", "status"])
    ok = set(runs.realization[runs.status == "ok"])
    steps = steps[steps.realization.isin(ok)]
    # the record grid is the same in every rung, up to the last bits of the degree a step ends on
    steps = steps.assign(compaction_degree=steps.compaction_degree.round(9))
    return steps.pivot_table(index="realization", columns="compaction_degree", values=column, aggfunc="last")


def drops(p: pd.DataFrame) -> pd.Series:
    v = p.to_numpy()
    low = np.minimum(v[:, :-2], v[:, 2:])
    return pd.Series((v[:, 1:-1] < DROP * low).sum(axis=1), index=p.index)


def compare(ref: pd.DataFrame, other: pd.DataFrame, scale: float | None = None, where=None) -> dict:
    """The paired differences ``other - ref``, over ``scale`` (default: the peak of ref's mean
    curve), on the grid points ``where`` (default: all from FROM_DEGREE)."""
    common = ref.index.intersection(other.index)
    a, b = ref.loc[common], other.loc[common].reindex(columns=ref.columns)
    peak = float(a.mean().abs().max()) if scale is None else scale
    d = (b - a) / peak
    d = d.loc[:, (d.columns >= FROM_DEGREE) if where is None else where]
    mean = d.mean()
    se = d.std(ddof=1) / np.sqrt(len(d))
    trimmed = d.apply(lambda c: stats.trim_mean(c, TRIM))
    median = d.median()
    k = mean.abs().idxmax()
    r = d[k].abs().idxmax()
    da, db = drops(a), drops(b)
    dr = db - da
    return {
        "n": len(common), "mean": abs(mean[k]), "mean_se": se[k], "at": k,
        "trimmed": trimmed.abs().max(), "median": median.abs().max(),
        "drops": db.mean(), "drops_ref": da.mean(),
        "drops_diff": dr.mean(), "drops_diff_se": dr.std(ddof=1) / np.sqrt(len(dr)),
        "largest_realization": int(r), "largest": d.loc[r, k], "largest_share": d.loc[r, k] / len(d) / mean[k],
        "curves": (mean, trimmed, median, se), "pair": (a.loc[r], b.loc[r], k),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("study", type=Path, help="a study directory (one subdirectory a rung)")
    ap.add_argument("--reference", default=None, help="the reference rung's directory (default: the finest fixed dt)")
    ap.add_argument("--figure", type=Path, default=None, help="default: STUDY/paired-tails.png")
    ap.add_argument("--show", default=None,
                    help="the rung whose largest single difference the figure draws (default: the one with "
                         "the smallest trimmed-mean error)")  # fmt: skip
    args = ap.parse_args()
    rungs = sorted(p.name for p in args.study.iterdir() if (p / "steps.parquet").exists())
    fixed = [n for n in rungs if n.startswith("dt=")]
    if not rungs or (args.reference is None and not fixed):
        ap.error(f"{args.study}: no rung directories with steps.parquet (dt=... or adaptive tol=...)")
    ref = args.reference or min(fixed, key=lambda n: float(n[3:]))
    if ref not in rungs:
        ap.error(f"--reference {ref!r}: not a rung of {args.study} ({', '.join(rungs)})")
    others = [n for n in rungs if n != ref]
    results = {}
    reference = {col: curves(args.study / ref, col) for col in (*PRESSURES, *SHARES)}  # read once
    pressure = reference[PRESSURES[0]].mean()
    loaded = (pressure.index >= FROM_DEGREE) & (pressure.abs() >= PRESSURE_FLOOR * pressure.abs().max()).to_numpy()
    for col in (*PRESSURES, *SHARES):
        a = reference[col]
        rel = col in PRESSURES
        unit = "%" if rel else ""
        x = 100.0 if rel else 1.0
        fmt = ".2f" if rel else ".4f"
        what = "fractions of the reference's peak" if rel else (
            "absolute, where the vertical pressure is >= 1 % of its peak" if col == "k0" else "absolute")  # fmt: skip
        print(f"{col} against {ref} ({len(a)} realizations" + (f", {drops(a).mean():.2f} isolated drops each" if rel
              else "") + f"); {what}")  # fmt: skip
        print("| rung | n | mean (± SE) | at degree | 5 % trimmed mean | median |"
              + (" drops / real. | paired drops |" if rel else "") + " largest single difference |")  # fmt: skip
        print("|---|---|---|---|---|---|" + ("---|---|" if rel else "") + "---|")
        for name in others:
            c = compare(a, curves(args.study / name, col), None if rel else 1.0, None if col != "k0" else loaded)
            results[col, name] = c
            drop = f" {c['drops']:.2f} | {c['drops_diff']:+.2f} ± {c['drops_diff_se']:.2f} |" if rel else ""
            print(f"| {name} | {c['n']} | {x * c['mean']:{fmt}}{unit} ± {x * c['mean_se']:{fmt}} | {c['at']:.3f} | "
                  f"{x * c['trimmed']:{fmt}}{unit} | {x * c['median']:{fmt}}{unit} |{drop} realization "
                  f"{c['largest_realization']}: {x * c['largest']:+{fmt}}{unit} "
                  f"({100 * c['largest_share']:.0f} % of the mean) |")  # fmt: skip
        print()
    if args.show is not None and args.show not in others:
        ap.error(f"--show {args.show!r}: not a rung compared here ({', '.join(others)})")
    show = args.show or min(others, key=lambda n: results[PRESSURES[0], n]["trimmed"])
    plot(results, ref, others, show, args.figure or args.study / "paired-tails.png")


def plot(results: dict, ref: str, others: list[str], show: str, figure: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    col = PRESSURES[0]
    fig, axes = plt.subplots(1, 2, figsize=(12.0, 4.4), constrained_layout=True)
    ax = axes[0]
    from matplotlib.lines import Line2D

    top = 0.0
    for i, name in enumerate(others):
        mean, trimmed, median, se = results[col, name]["curves"]
        x = 100 * mean.index.to_numpy(dtype=float)
        color = f"C{i}"
        ax.fill_between(x, 100 * (mean - 2 * se), 100 * (mean + 2 * se), color=color, alpha=0.12, lw=0)
        ax.plot(x, 100 * mean, color=color, lw=1.0)
        ax.plot(x, 100 * trimmed, color=color, lw=1.6, ls="--")
        ax.plot(x, 100 * median, color=color, lw=1.0, ls=":")
        top = max(top, float(np.nanmax(100 * (mean + 2 * se))))
    ax.axhspan(-2, 2, color="grey", alpha=0.12, lw=0)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_ylim(top=1.45 * top)
    ax.set_xlabel("compaction degree [%]")
    ax.set_ylabel(f"paired difference from {ref} [% of its peak]")
    ax.set_title("vertical pressure: the rung less the reference, realization by realization", fontsize=9)
    rungs = [Line2D([], [], color=f"C{i}", lw=1.6, label=name) for i, name in enumerate(others)]
    styles = [Line2D([], [], color="k", lw=1.0, label="mean (band: ± 2 paired SE)"),
              Line2D([], [], color="k", lw=1.6, ls="--", label="5 % trimmed mean"),
              Line2D([], [], color="k", lw=1.0, ls=":", label="median"),
              Line2D([], [], color="grey", lw=6, alpha=0.3, label="± 2 % (the step issue's target)")]  # fmt: skip
    ax.add_artist(ax.legend(handles=rungs, fontsize=7, loc="upper left"))
    ax.legend(handles=styles, fontsize=7, loc="upper right")
    ax = axes[1]
    worst = show
    a, b, k = results[col, worst]["pair"]
    r = results[col, worst]["largest_realization"]
    near = (a.index >= k - 0.02) & (a.index <= k + 0.02)
    ax.plot(100 * a.index[near], a[near], "o-", ms=3, lw=1.0, label=f"{ref}")
    ax.plot(100 * b.index[near], b.reindex(a.index)[near], "s--", ms=3, lw=1.0, label=f"{worst}")
    ax.axvline(100 * k, color="grey", lw=0.6, ls=":")
    ax.set_xlabel("compaction degree [%]")
    ax.set_ylabel("vertical pressure [MPa]")
    ax.set_title(f"realization {r}: the largest single difference of {worst} (at {100 * k:.1f} %)", fontsize=9)
    ax.legend(fontsize=8)
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(figure, dpi=120)
    print(f"figure: {figure}")


if __name__ == "__main__":
    main()
