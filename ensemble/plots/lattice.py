"""Fig. 4d, 5, 12b/c: the lattice at the snapshots."""

from __future__ import annotations

import math

import numpy as np
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch

from ensemble.plots._common import (
    _BAR_LABELS,
    _BINDER_FACE,
    _CORE_FACE,
    BAR_COLOURS,
    FigureSkipped,
    Tables,
    _case_label,
    _need,
)

# ---------------------------------------------------------------------------------------------
# Fig. 4d, 5, 12b/c


def _snapshot_realization(tables: Tables, case: str, realization: int | None) -> int:
    s = tables.snapshots
    have = sorted(int(r) for r in s.loc[s["case"] == case, "realization"].unique())
    if not have:
        raise FigureSkipped(f"snapshots.parquet has no rows of case {case!r}")
    if realization is not None:
        if realization not in have:
            raise FigureSkipped(
                f"snapshots.parquet has no realization {realization} of case {case!r} (has {have})"
            )
        return realization
    ok = [r for r in have if r in set(tables.ok_realizations(case))]
    return (ok or have)[0]


# A film (output.snapshot_every) has dozens of snapshots: a page shows at most this many panels.
MAX_PANELS = 9


def _panel_levels(levels: list[float], snapshots_at) -> list[float]:
    """All snapshots, or for a film those that ``output.snapshots_at`` asked for (when there are
    at most MAX_PANELS of them), else MAX_PANELS spread evenly from the first to the last."""
    if len(levels) <= MAX_PANELS:
        return levels
    asked = [x for x in levels if x in set(snapshots_at or ())]
    if 0 < len(asked) <= MAX_PANELS:
        return asked
    picks = np.unique(np.round(np.linspace(0, len(levels) - 1, MAX_PANELS)).astype(int))
    return [levels[k] for k in picks]


def lattice_figure(
    tables: Tables, case: str | None = None, realization: int | None = None
) -> Figure:
    """The lattice at each snapshot of one realization (paper Fig. 4d, 5, 12b/c).

    Particles are drawn as binder circles (radius ``r_mm``) over which the core circles
    (``r_core_mm``) sit; bars join the centres, coloured by type (core red, binder blue, no contact
    green, as in Fig. 4d and 12b/c); a contact in tension (which acts as a virtual bar, section 3.3)
    is dashed. The box is drawn up to the initial height h0 and the piston at
    ``h0 (1 - D)`` (Eq. 14, D the compaction degree reached). One panel per snapshot; of the many
    snapshots of a film (``output.snapshot_every``), those ``output.snapshots_at`` asked for, or
    nine spread evenly (``ensemble animate`` shows them all).

    Parameters
    ----------
    case : str, optional
        Which case (default: the first).
    realization : int, optional
        Which realization (default: the lowest-numbered ok one with snapshots).
    """
    snaps = _need(
        tables,
        "snapshots",
        [
            "case",
            "realization",
            "snapshot",
            "compaction_degree",
            "kind",
            "i",
            "j",
            "x_mm",
            "y_mm",
            "r_core_mm",
            "r_mm",
            "bar_type",
        ],
        why="output.snapshots_at and output.snapshot_every ask for none",
    )
    case = tables.cases()[0] if case is None else case
    r = _snapshot_realization(tables, case, realization)
    rows = snaps[(snaps["case"] == case) & (snaps["realization"] == r)]
    levels = _panel_levels(
        sorted(rows["snapshot"].unique()), tables.config_value("output", "snapshots_at", [])
    )
    width = tables.config_value("scene", "width_mm")
    h0 = tables.config_value("scene", "height_mm")
    parts = rows[rows["kind"] == "particle"]
    if width is None or h0 is None:  # no config: the box the particles span
        width = float((parts["x_mm"] + parts["r_mm"]).max())
        h0 = float((parts["y_mm"] + parts["r_mm"]).max())
    width, h0 = float(width), float(h0)
    ncol = min(len(levels), 3)
    nrow = math.ceil(len(levels) / ncol)
    fig = lattice_page(ncol, nrow, width, h0)
    axes = fig.subplots(nrow, ncol, squeeze=False).ravel()
    for ax, level in zip(axes, levels, strict=False):
        at = rows[rows["snapshot"] == level]
        degree = float(at["compaction_degree"].iloc[0])
        draw_lattice(
            ax,
            at[at["kind"] == "particle"].set_index("i"),
            at[at["kind"] == "bar"],
            width,
            h0,
            degree,
        )
        ax.set_title(f"compaction degree {100 * degree:.2f} %", fontsize=10)
    for ax in axes[len(levels) :]:
        ax.set_visible(False)
    label = f"{_case_label(tables, case)}, " if case else ""
    lattice_legend_and_title(
        fig,
        ncol,
        f"{tables.scene}: lattice of {label}realization {r}",
        f"({tables.n_label([case])}; cf. paper Fig. 4d, 5, 12b/c)",
    )
    return fig


# ---------------------------------------------------------------------------------------------
# the drawing, shared by the figure and the frames of ``ensemble animate``

# A one-panel page must still hold the legend and the title: below this width their text ran past
# the page edge and was clipped (the single snapshot of the paper-section4 figure, issue 14).
_MIN_PAGE_WIDTH_IN = 6.4
_PANEL_IN = 4.2


def lattice_page(ncol: int, nrow: int, width_mm: float, h0_mm: float) -> Figure:
    """An empty page for ``ncol`` x ``nrow`` lattice panels of a ``width_mm`` x ``h0_mm`` box
    with the legend below and a title above (constrained layout)."""
    aspect = (1.12 * h0_mm) / (1.1 * width_mm)
    legend_in = 0.9 if ncol >= 2 else 1.3  # four legend columns on two rows, or two on four
    return Figure(
        figsize=(
            max(_PANEL_IN * ncol, _MIN_PAGE_WIDTH_IN),
            (_PANEL_IN - 0.7) * aspect * nrow + 0.9 + legend_in,
        ),
        layout="constrained",
    )


def lattice_legend_handles() -> list:
    """What the colours, dashes and fills of :func:`draw_lattice` mean."""
    handles = [
        Line2D([], [], color=BAR_COLOURS[t], lw=1.5, label=_BAR_LABELS[t]) for t in BAR_COLOURS
    ]
    handles += [
        Line2D([], [], color="gray", lw=1.2, ls="--", label="contact in tension (acts as virtual)"),
        Patch(facecolor=_CORE_FACE, label="core"),
        Patch(facecolor=_BINDER_FACE, edgecolor="#a08c6a", label="binder"),
        Line2D([], [], color="dimgray", lw=3.0, label="piston"),
    ]
    return handles


def lattice_legend_and_title(fig: Figure, ncol: int, what: str, note: str) -> None:
    """The legend below the panels and the title above, laid out to fit the page: on a page of
    one or two panels the legend takes two columns and the title two lines."""
    narrow = ncol < 3
    fig.legend(
        handles=lattice_legend_handles(),
        loc="outside lower center",
        ncol=2 if narrow else 4,
        fontsize=8,
    )
    fig.suptitle(f"{what}\n{note}" if narrow else f"{what}  {note}", fontsize=11)


def draw_lattice(ax, particles, bars, width_mm: float, h0_mm: float, degree: float) -> None:
    """Draw one snapshot into ``ax``: binder and core circles, bars by type, box and piston.

    Parameters
    ----------
    particles : pandas.DataFrame
        Particle rows of the snapshot indexed by the particle id (``x_mm``, ``y_mm``, ``r_mm``,
        ``r_core_mm``).
    bars : pandas.DataFrame
        Bar rows (``i``, ``j``, ``bar_type``, optionally ``tension``).
    width_mm, h0_mm : float
        The box: width and initial height.
    degree : float
        The compaction degree reached: the piston is drawn at ``h0 (1 - degree)`` (Eq. 14).
    """
    p, b = particles, bars
    binder = PatchCollection(
        [Circle((x, y), rad) for x, y, rad in zip(p["x_mm"], p["y_mm"], p["r_mm"], strict=True)],
        facecolor=_BINDER_FACE,
        edgecolor="#a08c6a",
        linewidth=0.4,
        alpha=0.8,  # overlapping binder (a compressed contact) shows darker
        zorder=1,
    )
    binder.set_gid("particles:binder")
    ax.add_collection(binder)
    cored = p[p["r_core_mm"] > 0]
    core = PatchCollection(
        [
            Circle((x, y), rad)
            for x, y, rad in zip(cored["x_mm"], cored["y_mm"], cored["r_core_mm"], strict=True)
        ],
        facecolor=_CORE_FACE,
        edgecolor="none",
        zorder=2,
    )
    core.set_gid("particles:core")
    ax.add_collection(core)
    tension = b["tension"].to_numpy(bool) if "tension" in b else np.zeros(len(b), bool)
    for t in ("core", "binder", "none"):
        sel = (b["bar_type"] == t).to_numpy()
        if not sel.any():
            continue
        bi, bj = b["i"].to_numpy()[sel], b["j"].to_numpy()[sel]
        segs = np.stack(
            [p.loc[bi, ["x_mm", "y_mm"]].to_numpy(), p.loc[bj, ["x_mm", "y_mm"]].to_numpy()],
            axis=1,
        )
        styles = ["--" if x else "-" for x in tension[sel]]
        lc = LineCollection(
            segs, colors=BAR_COLOURS[t], linewidths=1.1, linestyles=styles, zorder=3
        )
        lc.set_gid(f"bars:{t}")
        ax.add_collection(lc)
    top = h0_mm * (1.0 - degree)  # Eq. 14: the piston has travelled D h0
    ax.plot(
        [0, 0, width_mm, width_mm], [h0_mm, 0, 0, h0_mm], color="black", lw=1.5, gid="box", zorder=4
    )
    ax.plot(
        [0, width_mm],
        [top, top],
        color="dimgray",
        lw=3.0,
        solid_capstyle="butt",
        gid="piston",
        zorder=4,
    )
    ax.set_aspect("equal")
    ax.set_xlim(-0.05 * width_mm, 1.05 * width_mm)
    ax.set_ylim(-0.04 * h0_mm, 1.08 * h0_mm)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
