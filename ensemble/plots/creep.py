"""Fig. 17a/b and 17c/d under load control: the creep at each weight, and the held states."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from ensemble.plots._common import (
    MEASURED_MAX_COMPACTION,
    FigureSkipped,
    Tables,
    _case_colours,
    _case_label,
    _legend,
    _need,
    _percent,
    _sci,
    _title,
)
from ensemble.reducer import reduce_holds

__all__ = ["creep_figure", "held_states", "held_stress_strain_figure"]

# realizations drawn as lines in the creep figure, per case (more make a grey mass)
MAX_CREEP_LINES = 20


def held_states(tables: Tables) -> pd.DataFrame:
    """holds.parquet, or the reducer run on runs.parquet's held lists; FigureSkipped if neither."""
    if tables.holds is not None and len(tables.holds):
        return tables.holds
    runs = tables.runs
    if runs is None or "held_load_N" not in runs:
        raise FigureSkipped("not a load-controlled run (no held states in runs.parquet)")
    holds = reduce_holds(runs)
    if holds.empty:
        raise FigureSkipped("runs.parquet holds no ok load-controlled realization")
    return holds


def creep_figure(tables: Tables) -> Figure:
    """Piston displacement against time, each weight's fast settlement and slow creep (Fig. 17a/b).

    One line per ok realization (at most MAX_CREEP_LINES a case), the held states marked; above
    it the applied force of the schedule.
    """
    steps = _need(tables, "steps", ["time_s", "piston_displacement_mm", "applied_force_N"],
                  why="a load-controlled run")  # fmt: skip
    cases = tables.cases()
    colours = _case_colours(cases)
    fig = Figure(figsize=(7.2, 5.6), layout="constrained")
    top, ax = fig.subplots(2, 1, sharex=True, height_ratios=(1, 3))
    for case in cases:
        rows = steps[steps["case"] == case] if "case" in steps else steps
        ok = tables.ok_realizations(case)
        for k, r in enumerate(ok[:MAX_CREEP_LINES]):
            one = rows[rows["realization"] == r] if "realization" in rows else rows
            one = one.sort_values("step")
            label = _case_label(tables, case) if k == 0 else None
            ax.plot(one["time_s"], one["piston_displacement_mm"], color=colours[case], lw=0.9,
                    alpha=0.7, gid=f"creep:{case}:{r}", label=label)  # fmt: skip
            held = one[one["event"] == "held"] if "event" in one else one.iloc[:0]
            ax.plot(held["time_s"], held["piston_displacement_mm"], "o", ms=3, color=colours[case],
                    gid=f"held:{case}:{r}")  # fmt: skip
            if k == 0:
                top.plot(one["time_s"], one["applied_force_N"], color=colours[case], lw=1.2,
                         gid=f"applied:{case}")  # fmt: skip
    ax.set_xlabel("time [s]")
    ax.set_ylabel("piston displacement [mm]")
    top.set_ylabel("applied force [N]")
    ax.invert_yaxis()  # the piston goes down, as in the test's records
    ax.set_title("dots: the end of each hold (runs.parquet held_*)", fontsize=9)
    _legend(fig, ax, cases)
    _title(fig, tables, "creep under the weights", "Fig. 17a/b", cases)
    return fig


def held_stress_strain_figure(tables: Tables, measured: Sequence[tuple[float, float]] = ()) -> Figure:
    """Compaction stress against strain at the end of each hold (Fig. 17c/d under load control).

    The mean compaction degree of the ok realizations at each load with its 95 % CI (horizontal
    bars), against the mean vertical pressure of the held state; each realization's held states
    faint behind.
    """
    holds = held_states(tables)
    cases = list(dict.fromkeys(holds["case"].astype(str)))
    colours = _case_colours(cases)
    fig = Figure(figsize=(6.8, 4.8), layout="constrained")
    ax = fig.subplots()
    runs = tables.runs
    for case in cases:
        h = holds[holds["case"].astype(str) == case]
        if runs is not None and "held_compaction_degree" in runs:
            mine = runs[(runs["case"].astype(str) == case) & (runs["status"] == "ok")]
            for deg, p in zip(mine["held_compaction_degree"], mine["held_vertical_pressure_MPa"], strict=True):
                if deg is not None:
                    ax.plot(_percent(deg), p, color=colours[case], lw=0.6, alpha=0.25)
        x = _percent(h["compaction_degree_mean"])
        xerr = _percent(h["compaction_degree_ci95"].fillna(0.0))
        n = int(h["n"].max())
        tag = _case_label(tables, case) if len(cases) > 1 else ("simulated" if n == 1 else f"simulated, mean of {n} (95 % CI)")
        ax.errorbar(x, h["vertical_pressure_MPa_mean"], xerr=xerr, fmt="o-", color=colours[case],
                    capsize=3, lw=1.6, gid=f"held:{case}", label=tag)  # fmt: skip
    if measured:
        m = np.asarray(measured, dtype=float).reshape(-1, 2)
        ax.scatter(_percent(m[:, 0]), m[:, 1], marker="X", s=60, color="black", zorder=5,
                   gid="measured", label="measured (--measured)")  # fmt: skip
    limit = MEASURED_MAX_COMPACTION.get(tables.scene)
    if limit is not None:
        ax.axvline(100 * limit, color="tab:red", lw=1.5, ls="--", gid="measured-max",
                   label=f"paper: measured maximum compaction ≈ {100 * limit:.1f} %")  # fmt: skip
    ax.set_xlabel("compaction strain = compaction degree Δh/h0 [%]")
    ax.set_ylabel("compaction stress = vertical pressure [MPa]")
    _sci(ax)
    ax.set_title("held states: the end of each hold (holds.parquet)", fontsize=9)
    _legend(fig, ax, cases)
    _title(fig, tables, "stress against strain, held states", "Fig. 17c/d", cases)
    return fig
