"""Paper section 6 (Fig. 17c/d) with the wall laws: piston pressure against compaction for PC0.25
and PC0.30 under six combinations of side, floor and piston laws (docs/validation.md).

    python benchmarks/pervious_walls.py [--realizations 10] [--jobs 2] [--out results/pervious-walls]
                                        [--walls smooth,fixed,...]

Every combination runs each mix's config as shipped with the adaptive steps (``compaction.dt_s =
0.05``, ``adaptive = true``, ``dt_max_s = 1.0``, ``max_verification_loops = 60``), on the same seeds,
as an ordinary ensemble in ``OUT/<mix>-<combination>/`` (re-running resumes). It prints, per mix and
combination: realizations ok, the median run time, the mean ± standard deviation of the piston
pressure at the measured maximum compaction (3.5 % and 6.0 %) and at 10, 12 and 16 %, and the share
of the piston load the floor carries at 16 % (1 with smooth side walls, section 4.2), the compaction
at which each realization first carries the measured 0.0999 MPa (mean ± Student-t 95 % CI: the
number to set beside the measured 3.5 and 6.0 %), and the largest error of the vertical balance
over the recorded steps (relative to the piston force), and draws
``docs/figures/validation/pervious-walls/pressure.png``: the mean pressure curves (log scale) beside
the measured maxima, 80 kg on the 100 mm piston (0.0999 MPa).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from initial_contact_share import ci95

from ensemble.config import apply_overrides, load_config
from ensemble.runner import run_ensemble

ROOT = Path(__file__).resolve().parents[1]
FIGURE = ROOT / "docs" / "figures" / "validation" / "pervious-walls" / "pressure.png"
STEPS = {"compaction.dt_s": 0.05, "compaction.adaptive": True, "compaction.dt_max_s": 1.0,
         "compaction.max_verification_loops": 60}  # fmt: skip
MU = 0.5  # steel on cement paste: the middle of the 0.2-0.7 usually quoted (docs/validation.md)
# the slide drag of the Coulomb walls [N s/mm] (docs/model.md, Wall laws: without it no realization
# of these scenes runs; docs/validation.md measures 0.05 against 0.005)
DRAG = 0.05
COMBINATIONS = {
    "smooth": {},
    "sidemu05": {"walls.side": "friction", "walls.side_friction": MU, "walls.slide_drag_N_s_per_mm": DRAG},
    "allmu05": {"walls.side": "friction", "walls.side_friction": MU, "walls.floor": "friction",
                "walls.floor_friction": MU, "walls.piston": "friction", "walls.piston_friction": MU,
                "walls.slide_drag_N_s_per_mm": DRAG},
    "fixed": {"walls.side": "fixed", "walls.floor": "fixed", "walls.piston": "fixed"},
    "endsfixed": {"walls.floor": "fixed", "walls.piston": "fixed"},
    "sidefixed": {"walls.side": "fixed"},
}  # fmt: skip
LABELS = {"smooth": "smooth (roller) walls", "sidemu05": f"side walls Coulomb mu={MU}, drag {DRAG} N s/mm",
          "allmu05": f"all walls Coulomb mu={MU}, drag {DRAG} N s/mm", "fixed": "all walls fixed",
          "endsfixed": "floor and piston fixed, smooth sides",
          "sidefixed": "side walls fixed, smooth floor and piston"}  # fmt: skip
MIXES = {"pc025": 0.035, "pc030": 0.060}  # the measured maximum compaction at 80 kg
MEASURED_MPA = 80 * 9.81 / (np.pi * 50.0**2)  # 0.0999 MPa (docs/validation.md)
DEGREES = (0.035, 0.060, 0.10, 0.12, 0.16)


def run(mix: str, name: str, out: Path, realizations: int, jobs: int):
    cfg = load_config(ROOT / "configs" / f"pervious-{mix}.toml")
    cfg = apply_overrides(cfg, {**STEPS, **COMBINATIONS[name], "ensemble.realizations": realizations})
    res = run_ensemble(cfg, out / f"{mix}-{name}", jobs=jobs, progress=True)
    return pd.read_parquet(res.out_dir / "steps.parquet"), res.runs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--realizations", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "pervious-walls")
    ap.add_argument("--walls", default=",".join(COMBINATIONS),
                    help=f"comma-separated combinations to run, of {', '.join(COMBINATIONS)}")
    args = ap.parse_args()
    names = [w.strip() for w in args.walls.split(",") if w.strip()]
    unknown = sorted(set(names) - set(COMBINATIONS))
    if unknown:
        ap.error(f"--walls: unknown combination(s) {', '.join(unknown)}; choose from {', '.join(COMBINATIONS)}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), constrained_layout=True, sharey=True)
    head = ["mix", "walls", "ok", "s/real.", *[f"p at {100 * d:g} %" for d in DEGREES], "floor/piston at 16 %",
            "first 0.0999 MPa at [%]", "max balance error"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for ax, (mix, measured_at) in zip(axes, MIXES.items(), strict=True):
        for name in names:
            steps, runs = run(mix, name, args.out, args.realizations, args.jobs)
            ok = runs[runs.status == "ok"]
            if ok.empty:
                print(f"| {mix} | {LABELS[name]} | 0/{len(runs)} | " + " | ".join(["-"] * (len(head) - 3)) + " |")
                continue
            grid = np.arange(0.0, 0.16 + 1e-9, 0.001)
            curves, floor = [], []
            first = []  # the compaction degree at which each realization first carries 80 kg
            for r in ok.realization:
                g = steps[steps.realization == r].sort_values("compaction_degree")
                curves.append(np.interp(grid, g.compaction_degree, g.vertical_pressure_MPa))
                last = g.iloc[-1]
                floor.append(last.base_reaction_N / last.top_reaction_N if last.top_reaction_N else np.nan)
                above = g.compaction_degree[g.vertical_pressure_MPa >= MEASURED_MPA]
                if len(above):
                    first.append(100 * above.iloc[0])
            curves = np.array(curves)
            mean, sd = curves.mean(axis=0), curves.std(axis=0, ddof=1)
            cells = [mix, LABELS[name], f"{len(ok)}/{len(runs)}", f"{ok.compaction_wall_s.median():.0f}"]
            for d in DEGREES:
                k = int(round(d / 0.001))
                cells.append(f"{mean[k]:.2g} ± {sd[k]:.1g}")
            cells.append(f"{np.nanmean(floor):.2f}")
            if len(first) > 1:
                cells.append(f"{np.mean(first):.2f} ± {ci95(np.array(first)):.2f} (n {len(first)})")
            else:
                cells.append(f"{first[0]:.2f}" if first else "-")
            # the vertical balance of every recorded step (docs/model.md, Wall laws; no self-weight
            # in these configs): base - top + left shear + right shear = 0, over the piston force
            s = steps[steps.realization.isin(ok.realization) & (steps.top_reaction_N > 0)]
            bal = (s.base_reaction_N - s.top_reaction_N + s.left_wall_shear_N + s.right_wall_shear_N).abs()
            cells.append(f"{(bal / s.top_reaction_N).max():.1g}")
            print("| " + " | ".join(cells) + " |")
            ax.plot(100 * grid, np.where(mean > 0, mean, np.nan), label=LABELS[name])
        ax.plot([100 * measured_at], [MEASURED_MPA], "k*", ms=14, label="measured maximum (80 kg)")
        ax.axhline(MEASURED_MPA, color="0.5", ls=":", lw=1)
        ax.set_yscale("log")
        ax.set_xlabel("compaction degree [%]")
        ax.set_title(f"pervious-{mix}: piston pressure, mean of {args.realizations} realizations")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("vertical (piston) pressure [MPa]")
    axes[0].legend(fontsize=8, loc="lower right")
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=110)
    print(f"\nfigure: {FIGURE.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
