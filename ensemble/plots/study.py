"""The study figure (``study.png`` of ``ensemble study``): error against run time, standard error
against the number of realizations (docs/performance.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ensemble.tables import (
    PRESSURE_QUANTITY,
    SE_QUANTITIES,
    SHARE_QUANTITIES,
    STUDY_ZERO,
)
from ensemble.tables import STUDY_SHORT_NAMES as _SHORT

__all__ = ["plot_study"]


def plot_study(
    study: pd.DataFrame,
    ensemble_table: pd.DataFrame,
    path: str | Path,
    share_tolerance: float = 0.01,
) -> Path:
    """``study.png``: error against wall time per dt (left), standard error against n (right).

    ``study`` and ``ensemble_table`` are the tables of :func:`ensemble.study.run_study`
    (``study.parquet``, ``study_ensemble.parquet``); ``share_tolerance`` the absolute error of a
    share that the study calls within tolerance (a dashed line).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(dict.fromkeys(study["case"]))
    fig, axes = plt.subplots(
        len(cases), 2, figsize=(12, 4.8 * len(cases)), squeeze=False, constrained_layout=True
    )
    colors = dict(
        zip(SE_QUANTITIES, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False)
    )
    markers = dict(zip(SE_QUANTITIES, "osD^v", strict=True))
    # frac_none = 1 - frac_binder - frac_core: the two errors coincide when there is no core
    # contact, so the earlier lines get larger markers and stay visible under the later ones.
    sizes = dict(zip(SE_QUANTITIES, (11, 10, 6, 7, 7), strict=True))
    from matplotlib.ticker import LogFormatterSciNotation, NullFormatter, NullLocator

    from ensemble.tables import rung_label

    for row_axes, case in zip(axes, cases, strict=True):
        ax, bx = row_axes
        rows = study[(study["case"] == case) & ~study["reference"]]
        ref = study[(study["case"] == case) & study["reference"]]
        columns = {q: f"{q}_err_max" for q in SHARE_QUANTITIES}
        columns[PRESSURE_QUANTITY] = "vertical_pressure_rel_err_max"
        omitted = set(_SHORT[q] for q in columns)
        # fixed dts as solid lines, adaptive tolerances (if any) as dashed lines of open markers
        labelled = []
        for mode, order, ls, face in (
            ("fixed", "dt_s", "-", None), ("adaptive", "step_tolerance", "--", "none"),
        ):  # fmt: skip
            group = rows[rows["mode"] == mode].sort_values(order)
            if not len(group):
                continue
            x = group["wall_per_realization_s"].to_numpy(float)
            top = np.full(len(group), np.nan)
            for q, col in columns.items():
                y = group[col].to_numpy(float)
                good = np.isfinite(x) & np.isfinite(y) & (y > STUDY_ZERO)
                if not good.any():
                    continue
                omitted.discard(_SHORT[q])
                label = _SHORT[q] + (" (rel.)" if q == PRESSURE_QUANTITY else "")
                if mode == "adaptive":
                    label += ", adaptive"
                ax.plot(x[good], y[good], marker=markers[q], ms=sizes[q], color=colors[q], ls=ls,
                        mfc=face, label=label)  # fmt: skip
                top = np.fmax(top, np.where(good, y, np.nan))
            labelled.append((group, x, top))
        for group, x, top in labelled:
            picked = group["recommended"] if "recommended" in group else [False] * len(group)
            for xi, ti, (_, row), rec in zip(x, top, group.iterrows(), picked, strict=True):
                if not (np.isfinite(xi) and np.isfinite(ti)):
                    continue
                text = rung_label(row) + (" (recommended)" if rec else "")
                ax.annotate(
                    text, (xi, ti), textcoords="offset points", xytext=(4, 6), fontsize=8,
                    fontweight="bold" if rec else "normal",
                )  # fmt: skip
        ax.margins(x=0.08, y=0.12)  # room for the labels of the first and last dt
        ax.axhline(
            share_tolerance, color="0.4", ls="--", lw=1, label=f"tolerance {share_tolerance:g}"
        )
        if len(ref) and np.isfinite(ref["wall_per_realization_s"].iloc[0]):
            ax.axvline(
                ref["wall_per_realization_s"].iloc[0], color="0.6", ls=":", lw=1,
                label=f"reference dt={ref['dt_s'].iloc[0]:g} s",
            )  # fmt: skip
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())  # 2x10^-1, 3x10^-1, ... overlap
        # A y range under a decade or two would otherwise show one labelled tick or none.
        ax.yaxis.set_minor_formatter(LogFormatterSciNotation(minor_thresholds=(2, 1)))
        ax.set_xlabel("run time per realization [s]")
        ax.set_ylabel("max error of the mean curve vs. the finest dt")
        title = "error against run time" + (f" ({case})" if case else "")
        if omitted:
            title += f"\n(zero at every dt: {', '.join(sorted(omitted))})"
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="best")

        ens = ensemble_table[ensemble_table["case"] == case]
        anchors = []
        for q in SE_QUANTITIES:
            rows = ens[ens["quantity"] == q].sort_values("n")
            if not len(rows):
                continue
            y = (rows["sem_rel"] if q == PRESSURE_QUANTITY else rows["sem"]).to_numpy(float)
            n = rows["n"].to_numpy(float)
            good = np.isfinite(y) & (y > STUDY_ZERO)
            if not good.any():
                continue
            label = _SHORT[q] + (" (rel.)" if q == PRESSURE_QUANTITY else "")
            bx.plot(n[good], y[good], marker=markers[q], ms=sizes[q], color=colors[q], label=label)
            anchors.append(y[good][0] * np.sqrt(n[good][0]))
        if anchors:
            n_all = np.array(sorted(ens["n"].unique()), dtype=float)
            c = float(np.exp(np.mean(np.log(anchors))))
            bx.plot(n_all, c / np.sqrt(n_all), color="k", ls="--", lw=1, label="∝ 1/sqrt(n)")
        bx.axhline(
            share_tolerance, color="0.4", ls=":", lw=1, label=f"tolerance {share_tolerance:g}"
        )
        bx.set_xscale("log")
        bx.set_yscale("log")
        if anchors:
            bx.set_xticks(n_all, [f"{int(v)}" for v in n_all])
            bx.xaxis.set_minor_locator(NullLocator())  # n ticks are the sizes; y keeps its minors
        bx.yaxis.set_minor_formatter(LogFormatterSciNotation(minor_thresholds=(2, 1)))
        bx.set_xlabel("realizations n")
        bx.set_ylabel("standard error of the mean at the final degree")
        dt_txt = f" at dt={ens['dt_s'].iloc[0]:g} s" if len(ens) else ""
        bx.set_title(f"standard error against n{dt_txt}", fontsize=10)
        bx.grid(True, which="both", alpha=0.3)
        bx.legend(fontsize=8, loc="best")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
