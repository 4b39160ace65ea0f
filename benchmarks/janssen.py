"""Janssen (1895) against the column of configs/janssen.toml (docs/validation.md, "Janssen").

    python benchmarks/janssen.py [--realizations 4] [--jobs 2] [--out results/janssen-study]
                                 [--side-velocities 0,1] [--duration 3] [--laws mu0.2,fixed]
                                 [--mus 0.2,0.5,1.0] [--set scene.height_mm=40 ...]

Runs the column with smooth side walls, Coulomb side walls of mu = 0.2, 0.5, 1.0 (``--mus``) and
fixed side walls (the same seeds for each), and prints per law, as mean ± standard error over the
realizations at the last step. ``--set KEY=VALUE`` changes the column as ``ensemble run --set``
does (a taller or wider column: ``scene.height_mm``, ``scene.width_mm``); the walls' law and mu
are the script's. With ``--side-velocities`` the gripping side walls (Coulomb and
fixed) also run moving up along their planes at each speed [mm/s] (``walls.side_velocity_mm_s``:
the column made to slide down its walls, as Janssen's law assumes), for ``--duration`` seconds
(the config's 1 s when 0 is the only speed); the smooth walls do not feel it and run once.

- ``base share``: the floor's load over the weight (``base_reaction_N - top_reaction_N``: the
  piston does not touch; its virtual wall bar is all it carries);
- ``K``: the ratio of horizontal to vertical stress, as the mean wall pressure ``N / H`` over the
  mean vertical stress of a column that the walls do not hold, ``G / (2 W)`` (``N`` the mean normal
  reaction of the two side walls, ``H`` the column's height, ``G`` its weight, ``W`` its width);
- ``Janssen``: the share Janssen's law gives for a 2D column with that K and mu,
  ``(W / (2 mu K H)) (1 - exp(-2 mu K H / W))``;
- ``K_stress`` and ``Janssen_stress``: the same with the column's own mean vertical stress in
  place of ``G / (2 W)`` (:func:`mean_vertical_stress`: the walls that hold the column lower it, so
  ``G / (2 W)`` overstates it and understates K);
- ``mobilised``: the walls' shear over ``mu`` times their normal reactions (1 in Janssen's
  column, which slides down its walls everywhere);
- ``janssen_mobilised``: Janssen's share with the friction the walls carry, ``mobilised x mu``, in
  place of mu, and ``K_stress`` (his law for a column whose walls hold what they hold: it tests the
  shape of his pressure profile, as the share is ``1 - (wall shear) / G`` whatever the profile);
- ``balance``: ``(base + wall shear) / G - 1``.

It draws ``docs/figures/validation/janssen/base-share.png`` when every law of the defaults ran on
the shipped column, and ``OUT/base-share.png`` for another column or other mu. Finished
realizations in ``--out`` are reused (``ensemble run`` resumes); give another ``--out`` for another
column.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from ensemble.compaction import particle_weights_N
from ensemble.config import ConfigError, apply_overrides, load_config, parse_override, surface_law
from ensemble.runner import run_ensemble

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "janssen.toml"
MUS = (0.2, 0.5, 1.0)  # the Coulomb side walls of the defaults


def laws_for(mus) -> list[tuple[str, str, float]]:
    """(name, side-wall law, mu): smooth, Coulomb at each mu, fixed."""
    return [("smooth", "smooth", 0.0), *((f"mu {float(m)}", "friction", float(m)) for m in mus),
            ("fixed", "fixed", np.inf)]  # fmt: skip

FIGURE = ROOT / "docs" / "figures" / "validation" / "janssen" / "base-share.png"


def janssen_share(mu, k, h, w):
    """Janssen's base share of the weight for a 2D column (mu K H / W -> 0: all of it)."""
    x = 2.0 * mu * k * h / w
    if not np.isfinite(x):
        return 0.0
    return 1.0 if x == 0.0 else (1.0 - np.exp(-x)) / x


def mean_vertical_stress(cfg, parts: pd.DataFrame, bars: pd.DataFrame) -> tuple[float, float, float]:
    """The column's mean vertical stress [N/mm per unit depth, compressive], from one snapshot.

    Static equilibrium of the whole column (div sigma + b = 0, integrated against y over the box
    ``W x H``; the floor is at y = 0 and the top is free): ``W H <sigma_yy> = sum_k w_k y_k - sum_k
    T_k y_k``, with ``w_k`` the weights and ``T_k`` the upward forces of the side walls on their
    particles at heights ``y_k``. ``T_k`` is read from each wall particle's vertical balance against
    its bars (``T_k = w_k - F_k``, ``F_k`` the bars' upward force on it). Returns the stress, the
    walls' summed ``T_k`` (to be checked against the steps' shear columns) and the same stress by
    the Love-Weber sum over the bars and floor contacts (Christoffersen, Mehrabadi and Nemat-Nasser
    1981), a second route to the same number.
    """
    p = parts.set_index("i").sort_index()
    x, y, rad = p.x_mm.to_numpy(), p.y_mm.to_numpy(), p.r_mm.to_numpy()
    w = particle_weights_N(cfg, p.r_core_mm.to_numpy(), rad)
    i, j, f = bars.i.to_numpy(int), bars.j.to_numpy(int), bars.force_N.to_numpy()  # compressive +
    dy = y[i] - y[j]
    d = np.hypot(x[i] - x[j], dy)
    up = np.zeros(len(x))  # the bars' vertical force on each particle (a compressed bar pushes apart)
    np.add.at(up, i, f * dy / d)
    np.add.at(up, j, -f * dy / d)
    tol = 1e-9 * rad.mean()
    side = (x - rad <= tol) | (x + rad >= cfg.scene.width_mm - tol)
    floor = y - rad <= tol
    t = np.where(side & ~floor, w - up, 0.0)  # a corner particle has no tangential contact
    area = cfg.scene.width_mm * float((y + rad).max())
    love_weber = (np.sum(f * dy * dy / d) + np.sum(np.where(floor, w - up, 0.0) * rad)) / area
    return (float(np.sum(w * y) - np.sum(t * y)) / area, float(t.sum()), float(love_weber))


def measure(out: Path, cfg) -> pd.DataFrame:
    runs = pd.read_parquet(out / "runs.parquet").set_index("realization")
    steps = pd.read_parquet(out / "steps.parquet")
    snaps = pd.read_parquet(out / "snapshots.parquet")
    end = snaps[snaps.snapshot == snaps.snapshot.max()]
    parts = end[end.kind == "particle"]
    w = cfg.scene.width_mm
    # the side walls' mu as the run reads them (ensemble.config.surface_law): smooth 0, fixed inf
    law = surface_law(cfg.walls, "side")
    mu = {"smooth": 0.0, "fixed": np.inf}.get(law, cfg.walls.side_friction)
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
        bars = end[(end.kind == "bar") & (end.realization == r)]
        syy, _, _ = mean_vertical_stress(cfg, p, bars)
        k_stress = n / h / syy
        coulomb = 0.0 < mu < np.inf
        mobilised = shear / (2.0 * mu * n) if coulomb else np.nan
        rows.append({
            "realization": r, "status": "ok", "base_share": base / g, "K": k,
            "janssen": janssen_share(mu, k, h, w), "K_stress": k_stress,
            "janssen_stress": janssen_share(mu, k_stress, h, w),
            "mobilised": mobilised,
            "janssen_mobilised": janssen_share(mobilised * mu, k_stress, h, w) if coulomb else np.nan,
            "balance": (base + shear) / g - 1.0,
        })  # fmt: skip
    return pd.DataFrame(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--realizations", type=int, default=4)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "janssen-study")
    ap.add_argument("--side-velocities", default="0", help="comma-separated speeds [mm/s] (+ up)")
    ap.add_argument("--duration", type=float, default=None, help="seconds (default: the config's)")
    ap.add_argument("--mus", default=",".join(f"{m:g}" for m in MUS),
                    help="comma-separated mu of the Coulomb side walls (default: 0.2,0.5,1.0)")  # fmt: skip
    ap.add_argument("--laws", default=None,
                    help="comma-separated subset of the laws, e.g. smooth,mu0.5,fixed (default: all)")  # fmt: skip
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a key of configs/janssen.toml, e.g. scene.height_mm=40 (repeatable)")  # fmt: skip
    args = ap.parse_args()
    try:
        mus = [float(m) for m in args.mus.split(",") if m.strip()]
    except ValueError:
        ap.error(f"--mus = {args.mus!r}: must be comma-separated numbers")
    if not mus or not all(np.isfinite(m) and m > 0.0 for m in mus):
        ap.error(f"--mus = {args.mus!r}: every mu must be positive and finite")
    all_laws = laws_for(mus)
    names = [n.replace(" ", "") for n, _, _ in all_laws]
    laws = names if args.laws is None else [w.strip() for w in args.laws.split(",") if w.strip()]
    unknown = sorted(set(laws) - set(names))
    if unknown:
        ap.error(f"--laws: unknown law(s) {', '.join(unknown)}; choose from {', '.join(names)}")
    try:
        base = load_config(CONFIG, dict(parse_override(o) for o in args.overrides))
    except ConfigError as exc:
        ap.error(str(exc))
    speeds = [float(v) for v in args.side_velocities.split(",")]
    if args.duration is not None:  # the piston (1e-4 mm/s, clear of the column) sets the clock
        base = apply_overrides(base, {"compaction.displacement_mm": base.compaction.velocity_mm_s * args.duration})
    end = base.compaction.displacement_mm / base.scene.height_mm
    table = []
    for v in speeds:
        for name, law, mu in all_laws:
            if name.replace(" ", "") not in laws:
                continue
            if law == "smooth" and v != speeds[0]:
                continue  # smooth walls hold nothing along their planes: the same run
            over = {"walls.side": law, "ensemble.realizations": args.realizations,
                    "walls.side_velocity_mm_s": v,
                    # a snapshot at the last step, which measure() reads (the config's own, 1.25e-6)
                    "output.snapshots_at": [0.0, end]}  # fmt: skip
            if law == "friction":
                over["walls.side_friction"] = mu
            cfg = apply_overrides(base, over)
            tag = "" if v == 0.0 else f"-v{v:g}"
            if args.duration is not None:
                tag += f"-{args.duration:g}s"
            out = args.out / (name.replace(" ", "") + tag)
            run_ensemble(cfg, out, jobs=args.jobs)
            m = measure(out, cfg)
            ok = m[m.status == "ok"]
            row = {"walls": name, "v_mm_s": v if law != "smooth" else 0.0, "ok": f"{len(ok)}/{len(m)}"}
            for col in ("base_share", "janssen", "K", "janssen_stress", "K_stress", "mobilised",
                        "janssen_mobilised", "balance"):  # fmt: skip
                x = ok[col].to_numpy(dtype=float)
                row[col] = x.mean()
                row[col + "_se"] = x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else np.nan
            table.append(row)
    t = pd.DataFrame(table)
    with pd.option_context("display.width", 250):
        print(t.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    if len(laws) < len(all_laws):
        print("no figure: a subset of the laws ran")
        return
    shipped = not args.overrides and mus == list(MUS)
    plot(t, args.duration if args.duration is not None else base.compaction.displacement_mm
         / base.compaction.velocity_mm_s, base, FIGURE if shipped else args.out / "base-share.png")  # fmt: skip


def plot(t: pd.DataFrame, duration_s: float, cfg, figure: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    speeds = sorted(t.v_mm_s.unique())
    fig, axes = plt.subplots(1, len(speeds), figsize=(6.0 * len(speeds), 4.2), sharey=True,
                             constrained_layout=True, squeeze=False)  # fmt: skip
    for ax, v in zip(axes[0], speeds, strict=True):
        here = t[(t.v_mm_s == v) | (t.walls == "smooth")]
        fric = here[here.walls.str.startswith("mu")]
        mus = fric.walls.str.split().str[1].astype(float).to_numpy()
        ax.errorbar(mus, fric.base_share, yerr=fric.base_share_se, fmt="o-", capsize=3,
                    label="model, Coulomb side walls (mean ± SE)")  # fmt: skip
        ax.errorbar(mus, fric.janssen, yerr=fric.janssen_se, fmt="s--", capsize=3,
                    label="Janssen (1895), K over G / (2 W)")  # fmt: skip
        ax.errorbar(mus, fric.janssen_stress, yerr=fric.janssen_stress_se, fmt="^:", capsize=3,
                    label="Janssen (1895), K over the column's own stress")  # fmt: skip
        ax.plot(mus, fric.janssen_mobilised, "kx", ms=7,
                label="Janssen with the friction mobilised and that K")  # fmt: skip
        for name, style in (("smooth", ":"), ("fixed", "-.")):
            rows = here[here.walls == name]
            if rows.empty:
                continue
            row = rows.iloc[0]
            ax.axhline(row.base_share, ls=style, color="grey", label=f"model, {name} side walls")
        for m, f, k in zip(mus, fric.mobilised, fric.base_share, strict=True):
            ax.annotate(f"{f:.2f}", (m, k), textcoords="offset points", xytext=(4, 6), fontsize=7)
        ax.set_xlabel("side-wall friction coefficient mu (labels: friction mobilised)")
        ax.set_ylim(0.0, max(1.05, float((here.base_share + here.base_share_se.fillna(0.0)).max()) + 0.05))
        walls = "standing side walls" if v == 0.0 else f"side walls moving up {v:g} mm/s for {duration_s:g} s"
        ax.set_title(f"Column {cfg.scene.width_mm:g} x {cfg.scene.height_mm:g} mm under its own weight: {walls}",
                     fontsize=9)  # fmt: skip
        ax.legend(fontsize=7, loc="lower left")
    axes[0][0].set_ylabel("base load / weight")
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(figure, dpi=120)
    print(f"figure: {figure}")


if __name__ == "__main__":
    main()
