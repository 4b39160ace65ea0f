"""Janssen (1895) against the column of configs/janssen.toml (docs/validation.md, "Janssen").

    python benchmarks/janssen.py [--realizations 4] [--jobs 2] [--out results/janssen-study]

Runs the column with smooth side walls, Coulomb side walls of mu = 0.2, 0.5, 1.0 and fixed side
walls (the same seeds for each), and prints per law, as mean ± standard error over the
realizations at the last step:

- ``base share``: the floor's load over the weight (``base_reaction_N - top_reaction_N``: the
  piston does not touch; its virtual wall bar is all it carries);
- ``K``: the ratio of horizontal to vertical stress, as the mean wall pressure ``N / H`` over the
  mean vertical stress of a column that the walls do not hold, ``G / (2 W)`` (``N`` the mean normal
  reaction of the two side walls, ``H`` the column's height, ``G`` its weight, ``W`` its width);
- ``Janssen``: the share Janssen's law gives for a 2D column with that K and mu,
  ``(W / (2 mu K H)) (1 - exp(-2 mu K H / W))``;
- ``mobilised``: the walls' shear over ``mu`` times their normal reactions (1 in Janssen's
  column, which slides down its walls everywhere);
- ``balance``: ``(base + wall shear) / G - 1``.

It draws ``docs/figures/validation/janssen/base-share.png``. Finished realizations in ``--out``
are reused (``ensemble run`` resumes).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from ensemble.compaction import particle_weights_N
from ensemble.config import apply_overrides, load_config
from ensemble.runner import run_ensemble

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "janssen.toml"
LAWS = [("smooth", "smooth", 0.0), ("mu 0.2", "friction", 0.2), ("mu 0.5", "friction", 0.5),
        ("mu 1.0", "friction", 1.0), ("fixed", "fixed", np.inf)]  # fmt: skip
FIGURE = ROOT / "docs" / "figures" / "validation" / "janssen" / "base-share.png"


def janssen_share(mu, k, h, w):
    """Janssen's base share of the weight for a 2D column (mu K H / W -> 0: all of it)."""
    x = 2.0 * mu * k * h / w
    if not np.isfinite(x):
        return 0.0
    return 1.0 if x == 0.0 else (1.0 - np.exp(-x)) / x


def measure(out: Path, cfg) -> pd.DataFrame:
    runs = pd.read_parquet(out / "runs.parquet").set_index("realization")
    steps = pd.read_parquet(out / "steps.parquet")
    snaps = pd.read_parquet(out / "snapshots.parquet")
    parts = snaps[(snaps.kind == "particle") & (snaps.snapshot == snaps.snapshot.max())]
    w = cfg.scene.width_mm
    mu = cfg.walls.side_friction if cfg.walls.side == "friction" else (
        0.0 if cfg.walls.side == "smooth" else np.inf)  # fmt: skip
    rows = []
    for r in runs.index:
        if runs.status[r] != "ok":
            rows.append({"realization": r, "status": runs.status[r]})
            continue
        p = parts[parts.realization == r]
        g = float(particle_weights_N(cfg, p.r_core_mm.to_numpy(), p.r_mm.to_numpy()).sum())
        h = float((p.y_mm + p.r_mm).max())
        last = steps[steps.realization == r].iloc[-1]
        n = 0.5 * (last.left_wall_reaction_N + last.right_wall_reaction_N)
        shear = last.left_wall_shear_N + last.right_wall_shear_N
        base = last.base_reaction_N - last.top_reaction_N
        k = 2.0 * w * n / (h * g)
        rows.append({
            "realization": r, "status": "ok", "base_share": base / g, "K": k,
            "janssen": janssen_share(mu, k, h, w),
            "mobilised": shear / (2.0 * mu * n) if 0.0 < mu < np.inf else np.nan,
            "balance": (base + shear) / g - 1.0,
        })  # fmt: skip
    return pd.DataFrame(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--realizations", type=int, default=4)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "janssen-study")
    args = ap.parse_args()
    base = load_config(CONFIG)
    table = []
    for name, law, mu in LAWS:
        over = {"walls.side": law, "ensemble.realizations": args.realizations}
        if law == "friction":
            over["walls.side_friction"] = mu
        cfg = apply_overrides(base, over)
        out = args.out / name.replace(" ", "")
        run_ensemble(cfg, out, jobs=args.jobs)
        m = measure(out, cfg)
        ok = m[m.status == "ok"]
        row = {"walls": name, "ok": f"{len(ok)}/{len(m)}"}
        for col in ("base_share", "janssen", "K", "mobilised", "balance"):
            v = ok[col].to_numpy(dtype=float)
            row[col] = v.mean()
            row[col + "_se"] = v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else np.nan
        table.append(row)
    t = pd.DataFrame(table)
    with pd.option_context("display.width", 200):
        print(t.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    plot(t)


def plot(t: pd.DataFrame) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fric = t[t.walls.str.startswith("mu")]
    mus = fric.walls.str.split().str[1].astype(float).to_numpy()
    fig, ax = plt.subplots(figsize=(6.0, 4.0), constrained_layout=True)
    ax.errorbar(mus, fric.base_share, yerr=fric.base_share_se, fmt="o-", capsize=3,
                label="model, Coulomb side walls (mean ± SE)")  # fmt: skip
    ax.errorbar(mus, fric.janssen, yerr=fric.janssen_se, fmt="s--", capsize=3,
                label="Janssen (1895) with the measured K")  # fmt: skip
    for name, style in (("smooth", ":"), ("fixed", "-.")):
        row = t[t.walls == name].iloc[0]
        ax.axhline(row.base_share, ls=style, color="grey", label=f"model, {name} side walls")
    ax.set_xlabel("side-wall friction coefficient mu")
    ax.set_ylabel("base load / weight")
    ax.set_ylim(0.0, 1.05)
    ax.set_title("Column 20 x 80 mm under its own weight (configs/janssen.toml)")
    ax.legend(fontsize=8, loc="lower left")
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=120)
    print(f"figure: {FIGURE.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
