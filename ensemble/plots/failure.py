"""Why a realization stopped: the lattice of its failing step, with the increments it tried."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ensemble.plots._common import FigureSkipped, Tables, _case_label, _need
from ensemble.plots.lattice import draw_lattice, lattice_legend_and_title, lattice_page

__all__ = ["failure_figure", "failed_realizations"]


def failed_realizations(tables: Tables) -> list[tuple[str, int]]:
    """The (case, realization) pairs that have a failing lattice in failures.parquet."""
    f = tables.failures
    if f is None or not len(f):
        return []
    pairs = f[["case", "realization"]].drop_duplicates().sort_values(["case", "realization"])
    return [(str(c), int(r)) for c, r in pairs.itertuples(index=False)]


def failure_figure(tables: Tables, case: str | None = None, realization: int | None = None) -> Figure:
    """The lattice of the step a realization failed in (``failures.parquet``).

    The particles at the start of the failing step and its bars, as in the lattice figure, with
    an arrow for each particle's increment in the last solve of the step, drawn to scale: the
    particle the error names stands out (a circle round it). The error of ``runs.parquet`` is the
    title.
    """
    f = _need(tables, "failures", ["case", "realization", "kind", "i", "x_mm", "y_mm", "ux_mm",
                                   "uy_mm"], why="no realization failed in stage 2")  # fmt: skip
    pairs = failed_realizations(tables)
    if case is None and realization is None:
        case, realization = pairs[0]
    elif case is None:
        case = next((c for c, r in pairs if r == realization), pairs[0][0])
    elif realization is None:
        realization = next((r for c, r in pairs if c == case), None)
    rows = f[(f["case"] == case) & (f["realization"] == realization)]
    if not len(rows):
        raise FigureSkipped(f"no failing lattice of realization {realization} in failures.parquet")
    parts = rows[rows["kind"] == "particle"].set_index("i")
    bars = rows[rows["kind"] == "bar"]
    width = tables.config_value("scene", "width_mm")
    h0 = tables.config_value("scene", "height_mm")
    if width is None or h0 is None:
        width = float((parts["x_mm"] + parts["r_mm"]).max())
        h0 = float((parts["y_mm"] + parts["r_mm"]).max())
    degree = float(rows["compaction_degree"].iloc[0])
    fig = lattice_page(1, 1, float(width), float(h0))
    ax = fig.subplots()
    draw_lattice(ax, parts, bars, float(width), float(h0), degree)
    u = parts[["ux_mm", "uy_mm"]].to_numpy(float)
    ok = np.isfinite(u).all(axis=1)
    ax.quiver(
        parts["x_mm"].to_numpy()[ok], parts["y_mm"].to_numpy()[ok], u[ok, 0], u[ok, 1],
        angles="xy", scale_units="xy", scale=1.0, color="crimson", width=0.004, zorder=6,
        gid="increments",
    )  # fmt: skip
    error = ""
    status = "failed"
    if tables.runs is not None and "error" in tables.runs:
        r = tables.runs[(tables.runs["case"] == case) & (tables.runs["realization"] == realization)]
        if len(r):
            error = str(r["error"].iloc[0])
            status = str(r["status"].iloc[0]) if "status" in r else status
    named = _named_particle(error)
    if named is not None and named in parts.index:
        p = parts.loc[named]
        ax.add_patch(_ring(p["x_mm"], p["y_mm"], 1.6 * p["r_mm"]))
    ax.set_title(f"the failing step, compaction degree {100 * degree:.3f} %", fontsize=10)
    label = f"{_case_label(tables, case)}, " if case else ""
    lattice_legend_and_title(
        fig, 1, f"{tables.scene}: {label}realization {realization} {status}",
        _wrap(error.replace("SimulationError: ", "").replace("Jammed: ", ""), 64)
        + "\n(arrows: the increments the step tried, to scale)",
    )  # fmt: skip
    return fig


def _named_particle(error: str) -> int | None:
    import re

    m = re.search(r"particle (\d+)", error)
    return int(m.group(1)) if m else None


def _ring(x, y, r):
    from matplotlib.patches import Circle

    return Circle((x, y), r, fill=False, edgecolor="crimson", lw=1.5, zorder=7, gid="named")


def _wrap(text: str, width: int) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, width)) if text else ""
