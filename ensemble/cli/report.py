"""``ensemble report DIR``: the ensemble summary as a table, read from the files alone."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import click
import numpy as np
import pandas as pd

from ensemble.cli.options import fail
from ensemble.io import read_frame, read_metadata
from ensemble.reducer import reduce_holds

__all__ = ["format_summary", "format_report", "format_holds", "command"]

# (summary quantity, column header, number format)
_COLUMNS = [
    ("frac_core", "frac_core", "{:.3f}"),
    ("frac_binder", "frac_binder", "{:.3f}"),
    ("frac_none", "frac_none", "{:.3f}"),
    ("k0", "k0", "{:.3f}"),
    ("vertical_pressure_MPa", "p_vert [MPa]", "{:.3g}"),
    ("horizontal_pressure_MPa", "p_horiz [MPa]", "{:.3g}"),
]


def _pick_degrees(grid: np.ndarray, at: Sequence[float] | None, count: int = 5) -> np.ndarray:
    """Indices of the grid points nearest to ``at`` (default: ``count`` evenly spread)."""
    if len(grid) == 0:
        return np.zeros(0, dtype=int)
    wanted = np.linspace(grid[0], grid[-1], count) if not at else np.asarray(at, dtype=float)
    idx = np.abs(grid[None, :] - wanted[:, None]).argmin(axis=1)
    return np.unique(idx)


def _cell(mean: float, spread: float, fmt: str) -> str:
    if not np.isfinite(spread):
        return fmt.format(mean)
    return f"{fmt.format(mean)} ± {fmt.format(spread)}"


def format_summary(
    summary: pd.DataFrame,
    case: str,
    at: Sequence[float] | None = None,
    spread: str = "ci95",
) -> str:
    """The summary of one case at a few compaction degrees, one line per degree.

    Parameters
    ----------
    summary : pandas.DataFrame
        ``summary.parquet``.
    case : str
        The case to show.
    at : sequence of float, optional
        Compaction degrees (the nearest grid points are shown); five evenly spread by default.
    spread : {"ci95", "std"}
        What follows ``±``: the Student-t 95 % half-width of the mean or the standard deviation.
    """
    rows = summary[summary["case"] == case].sort_values("compaction_degree")
    if rows.empty:
        return "  (no ok realization: no summary)"
    grid = rows["compaction_degree"].to_numpy()
    picked = rows.iloc[_pick_degrees(grid, at)]
    header = ["degree", "n", *[h for _, h, _ in _COLUMNS]]
    body = []
    for _, r in picked.iterrows():
        cells = [f"{r['compaction_degree']:.4f}", f"{int(r['n'])}"]
        for q, _, fmt in _COLUMNS:
            cells.append(_cell(r[f"{q}_mean"], r[f"{q}_{spread}"], fmt))
        body.append(cells)
    widths = [max(len(x) for x in col) for col in zip(header, *body, strict=True)]
    lines = ["  " + "  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True))]
    for cells in body:
        lines.append("  " + "  ".join(c.rjust(w) for c, w in zip(cells, widths, strict=True)))
    return "\n".join(lines)


def format_report(
    runs: pd.DataFrame,
    summary: pd.DataFrame,
    at: Sequence[float] | None = None,
    spread: str = "ci95",
    title: str = "",
) -> str:
    """Per case: realizations ok / failed, run time, and :func:`format_summary`."""
    what = "Student-t 95 % half-width of the mean" if spread == "ci95" else "standard deviation"
    holds = reduce_holds(runs) if "held_load_N" in runs else None
    lines = [title] if title else []
    wall = runs["wall_s"].astype(float)
    n_ok = int((runs["status"] == "ok").sum())
    n_jam = int((runs["status"] == "jammed").sum())
    jam = f", {n_jam} jammed" if n_jam else ""
    lines.append(
        f"{len(runs)} realization(s): {n_ok} ok{jam}, {len(runs) - n_ok - n_jam} failed; "
        f"run time {wall.sum():.3g} s in all (summed over realizations), "
        f"{wall.mean():.3g} s per realization; ± is the {what}"
    )
    for case, group in runs.groupby("case", sort=False):
        ok = group["status"] == "ok"
        jammed = group["status"] == "jammed"
        w = group["wall_s"].astype(float)
        label = case if case else "(no sweep)"
        lines.append("")
        jam = f", {int(jammed.sum())} jammed" if jammed.any() else ""
        lines.append(
            f"case {label}: {int(ok.sum())} ok{jam}, {int((~ok & ~jammed).sum())} failed; "
            f"run time {w.sum():.3g} s, per realization {w.mean():.3g} s "
            f"(min {w.min():.3g}, max {w.max():.3g})"
        )
        for _, bad in group[~ok].iterrows():
            what = "jammed" if bad["status"] == "jammed" else "failed"
            lines.append(f"  {what}: realization {bad['realization']}: {bad['error']}")
        lines.append(format_summary(summary, case, at=at, spread=spread))
        if holds is not None:
            lines.append(format_holds(holds, case, spread=spread))
    return "\n".join(lines)


def format_holds(holds: pd.DataFrame, case: str, spread: str = "ci95") -> str:
    """The held states of load control (holds.parquet) of one case, one line per load."""
    h = holds[holds["case"].astype(str) == str(case)]
    if h.empty:
        return "  held states: none (no ok realization)"
    rows = [f"  held states (load control), {int(h['n'].max())} realization(s):",
            "    load [N]   p_vert [MPa]   compaction degree      time [s]"]  # fmt: skip
    for _, r in h.iterrows():
        rows.append(
            f"    {r['load_N']:8.4g}   {r['vertical_pressure_MPa_mean']:12.4g}   "
            f"{_cell(r['compaction_degree_mean'], r[f'compaction_degree_{spread}'], '{:.4f}'):>17}   "
            f"{_cell(r['time_s_mean'], r[f'time_s_{spread}'], '{:.4g}'):>14}"
        )
    return "\n".join(rows)


@click.command("report")
@click.argument("directory", type=click.Path(path_type=Path))
@click.option(
    "--at",
    "at",
    multiple=True,
    type=float,
    metavar="DEGREE",
    help="Compaction degree to show (repeatable; nearest grid point). Default: five spread out.",
)
@click.option(
    "--spread",
    type=click.Choice(["ci95", "std"]),
    default="ci95",
    show_default=True,
    help="What follows ±: the 95 % half-width of the mean or the standard deviation.",
)
def command(directory: Path, at: tuple[float, ...], spread: str) -> None:
    """Print the summary of the ensemble in DIRECTORY (written by ``ensemble run``)."""
    missing = [n for n in ("runs.parquet", "summary.parquet") if not (directory / n).exists()]
    if missing:
        fail(f"{directory}: no {', '.join(missing)} (not an `ensemble run` output, or unfinished)")
    runs = read_frame(directory / "runs.parquet")
    summary = read_frame(directory / "summary.parquet")
    meta = read_metadata(directory / "runs.parquet")
    seeds = meta.get("seeds", {})
    title = (
        f"{directory}: version {meta.get('version', '?')}, config {meta.get('config_hash', '?')}, "
        f"seed {seeds.get('seed', '?')}"
    )
    click.echo(format_report(runs, summary, at=at, spread=spread, title=title))
