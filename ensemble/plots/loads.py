"""Fig. 13a/b, 14b, 15, 17c/d: k0, pressures, pair force, density, stress-strain."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from ensemble.plots._common import (
    K0_LOADED_FRACTION,
    MEASURED_MAX_COMPACTION,
    FigureSkipped,
    Tables,
    _band,
    _case_colours,
    _case_label,
    _legend,
    _mean_curves,
    _need,
    _percent,
    _sci,
    _title,
)
from ensemble.plots.creep import held_stress_strain_figure

# ---------------------------------------------------------------------------------------------
# Fig. 13a


def k0_figure(tables: Tables) -> Figure:
    """k0 against compaction degree: every realization's points and a least-squares line (Fig. 13a).

    The points are the rows of ``steps.parquet`` of the ok realizations; a line
    ``k0 = a + b D`` is fitted by least squares per case to the points where the piston loads
    the packing (vertical pressure above :data:`K0_LOADED_FRACTION` of that realization's largest);
    the others are drawn hollow and not fitted. The slope ``b`` is given per percent of compaction.
    """
    steps = _need(
        tables, "steps", ["case", "realization", "compaction_degree", "k0", "vertical_pressure_MPa"]
    )
    cases = tables.cases()
    colours = _case_colours(cases)
    fig = Figure(figsize=(6.8, 4.8), layout="constrained")
    ax = fig.subplots()
    drawn = 0
    for case in cases:
        ok = tables.ok_realizations(case)
        s = steps[(steps["case"] == case) & steps["realization"].isin(ok)]
        if s.empty:
            continue
        pmax = s.groupby("realization")["vertical_pressure_MPa"].transform("max")
        loaded = (s["vertical_pressure_MPa"] > K0_LOADED_FRACTION * pmax).to_numpy() & np.isfinite(
            s["k0"].to_numpy(float)
        )
        x = _percent(s["compaction_degree"])
        y = s["k0"].to_numpy(float)
        colour = colours[case]
        tag = f" {_case_label(tables, case)}" if len(cases) > 1 else ""
        ax.scatter(
            x[loaded],
            y[loaded],
            s=12,
            color=colour,
            alpha=0.55,
            gid=f"points:{case}",
            label=f"{tag.strip() or 'realizations'} (n = {len(ok)})",
        )
        if (~loaded).any():
            ax.scatter(
                x[~loaded],
                y[~loaded],
                s=14,
                facecolors="none",
                edgecolors=colour,
                alpha=0.6,
                gid=f"unloaded:{case}",
                label=f"piston not yet loading{tag} (not fitted)" if len(cases) == 1 else None,
            )
        if loaded.sum() >= 2 and np.ptp(x[loaded]) > 0:
            slope, intercept = np.polyfit(x[loaded], y[loaded], 1)  # least squares, per %
            xs = np.array([x[loaded].min(), x[loaded].max()])
            ax.plot(
                xs,
                intercept + slope * xs,
                color=colour,
                lw=2.0,
                gid=f"fit:{case}",
                label=f"least-squares fit{tag}: slope {slope:+.3g} per %"
                if len(cases) == 1
                else f"fit, slope {slope:+.3g} per %",
            )
        drawn += 1
    if not drawn:
        raise FigureSkipped("steps.parquet holds no ok realization")
    handles, _ = ax.get_legend_handles_labels()
    if len(cases) > 1 and any(c.get_gid().startswith("unloaded:") for c in ax.collections):
        handles.append(
            Line2D(
                [],
                [],
                ls="",
                marker="o",
                mfc="none",
                mec="gray",
                label="hollow: piston not yet loading (not fitted)",
            )
        )
    ax.set_xlabel("compaction degree Δh/h0 [%]")
    ax.set_ylabel("k0 = horizontal / vertical pressure [-]")
    _legend(fig, ax, cases, handles)
    _title(fig, tables, "k0 against compaction degree", "Fig. 13a", cases)
    return fig


# ---------------------------------------------------------------------------------------------
# Fig. 13b and 17c/d


def pressures_figure(tables: Tables) -> Figure:
    """Vertical and horizontal pressures against compaction degree, mean with 95 % band (Fig. 13b)."""
    quantities = ["vertical_pressure_MPa", "horizontal_pressure_MPa"]
    curves, source = _mean_curves(tables, quantities)
    cases = list(dict.fromkeys(curves["case"]))
    colours = _case_colours(cases)
    fig = Figure(figsize=(6.8, 4.8), layout="constrained")
    ax = fig.subplots()
    for case in cases:
        c = curves[curves["case"] == case].sort_values("compaction_degree")
        x = _percent(c["compaction_degree"])
        tag = f" {_case_label(tables, case)}" if len(cases) > 1 else ""
        for q, name, ls, single in (
            ("vertical_pressure_MPa", "vertical", "-", "C0"),
            ("horizontal_pressure_MPa", "horizontal", "--", "C3"),
        ):
            colour = colours[case] if len(cases) > 1 else single
            mean = c[f"{q}_mean"].to_numpy(float)
            ax.plot(
                x,
                mean,
                color=colour,
                ls=ls,
                lw=1.6,
                gid=f"mean:{case}:{q}",
                label=f"{name} pressure{tag}",
            )
            alpha = 0.2 if len(cases) == 1 else 0.12
            _band(ax, x, mean, c[f"{q}_ci95"], colour, f"band:{case}:{q}", alpha=alpha)
    handles, _ = ax.get_legend_handles_labels()
    if any(curves[f"{q}_ci95"].notna().any() for q in quantities):
        handles.append(Patch(facecolor="gray", alpha=0.3, label="95 % CI of the mean"))
    ax.set_xlabel("compaction degree Δh/h0 [%]")
    ax.set_ylabel("pressure [MPa]")
    _sci(ax)
    ax.set_title(source, fontsize=9)
    _legend(fig, ax, cases, handles)
    _title(fig, tables, "wall pressures against compaction degree", "Fig. 13b", cases)
    return fig


def _parse_strain(text: str) -> float:
    text = text.strip()
    return float(text[:-1]) / 100.0 if text.endswith("%") else float(text)


def parse_measured(text: str) -> tuple[float, float]:
    """``STRAIN=STRESS`` as (compaction degree, MPa); STRAIN a fraction (0.035) or a percent (3.5%).

    Raises
    ------
    ValueError
        If the text is not of that form.
    """
    strain, sep, stress = text.partition("=")
    if not sep:
        raise ValueError(f"{text!r}: expected STRAIN=STRESS, e.g. 0.035=0.12 or 3.5%=0.12")
    try:
        return _parse_strain(strain), float(stress)
    except ValueError:
        raise ValueError(
            f"{text!r}: STRAIN and STRESS must be numbers (STRAIN may end in %)"
        ) from None


def stress_strain_figure(tables: Tables, measured: Sequence[tuple[float, float]] = ()) -> Figure:
    """Compaction stress (vertical pressure) against compaction strain (degree) (paper Fig. 17c/d).

    The mean curve with its 95 % band per case; ``measured`` points (strain, stress in MPa) are
    marked; for the scenes ``pervious-pc025`` / ``pervious-pc030`` the maximum compaction the
    paper measured (about 3.5 % and 6.0 %, :data:`MEASURED_MAX_COMPACTION`) is a vertical line.
    """
    if tables.runs is not None and "held_load_N" in tables.runs:  # load control: the held states
        return held_stress_strain_figure(tables, measured)
    curves, source = _mean_curves(tables, ["vertical_pressure_MPa"])
    cases = list(dict.fromkeys(curves["case"]))
    colours = _case_colours(cases)
    fig = Figure(figsize=(6.8, 4.8), layout="constrained")
    ax = fig.subplots()
    q = "vertical_pressure_MPa"
    for case in cases:
        c = curves[curves["case"] == case].sort_values("compaction_degree")
        x = _percent(c["compaction_degree"])
        mean = c[f"{q}_mean"].to_numpy(float)
        if len(cases) > 1:
            tag = _case_label(tables, case)
        else:
            tag = "simulated" if int(c["n"].max()) == 1 else "simulated (mean)"
        ax.plot(x, mean, color=colours[case], lw=1.8, gid=f"mean:{case}:{q}", label=tag)
        _band(ax, x, mean, c[f"{q}_ci95"], colours[case], f"band:{case}:{q}", alpha=0.2)
    if measured:
        m = np.asarray(measured, dtype=float).reshape(-1, 2)
        ax.scatter(
            _percent(m[:, 0]),
            m[:, 1],
            marker="X",
            s=60,
            color="black",
            zorder=5,
            gid="measured",
            label="measured (--measured)",
        )
    limit = MEASURED_MAX_COMPACTION.get(tables.scene)
    if limit is not None:
        ax.axvline(
            100 * limit,
            color="tab:red",
            lw=1.5,
            ls="--",
            gid="measured-max",
            label=f"paper: measured maximum compaction ≈ {100 * limit:.1f} %",
        )
    ax.set_xlabel("compaction strain = compaction degree Δh/h0 [%]")
    ax.set_ylabel("compaction stress = vertical pressure [MPa]")
    _sci(ax)
    ax.set_title(source, fontsize=9)
    _legend(fig, ax, cases)
    _title(fig, tables, "stress against strain", "Fig. 17c/d", cases)
    return fig


# ---------------------------------------------------------------------------------------------
# Fig. 14b and 15


def _particle_counts(tables: Tables) -> set[int]:
    if tables.runs is not None and "n_particles" in tables.runs:
        return {int(n) for n in tables.runs["n_particles"]}
    if tables.snapshots is not None:
        p = tables.snapshots[tables.snapshots["kind"] == "particle"]
        return {int(n) for n in p.groupby(["case", "realization", "snapshot"]).size()}
    raise FigureSkipped("neither runs.parquet nor snapshots.parquet says how many particles")


def pair_force_figure(tables: Tables) -> Figure:
    """Piston force against piston displacement of a two-particle scene (paper Fig. 14b)."""
    counts = _particle_counts(tables)
    if counts != {2}:
        raise FigureSkipped(
            f"the scene has {', '.join(str(n) for n in sorted(counts))} particles, not 2"
        )
    steps = _need(tables, "steps", ["case", "realization", "displacement_mm", "top_reaction_N"])
    cases = tables.cases()
    colours = _case_colours(cases)
    fig = Figure(figsize=(6.8, 4.8), layout="constrained")
    ax = fig.subplots()
    for case in cases:
        for k, r in enumerate(tables.ok_realizations(case)):
            s = steps[(steps["case"] == case) & (steps["realization"] == r)].sort_values(
                "displacement_mm"
            )
            if s.empty:
                continue
            tag = f"{_case_label(tables, case)}" if len(cases) > 1 else "simulated"
            ax.plot(
                s["displacement_mm"],
                s["top_reaction_N"],
                color=colours[case],
                lw=1.5,
                marker=".",
                ms=3,
                gid=f"curve:{case}:{r}",
                label=tag if k == 0 else None,
            )
    ax.set_xlabel("piston displacement [mm]")
    ax.set_ylabel("force on the piston [N]")
    _sci(ax)
    _legend(fig, ax, cases)
    _title(fig, tables, "force against displacement, two particles", "Fig. 14b", cases)
    return fig


def density_pressure_figure(tables: Tables) -> Figure:
    """Density against vertical pressure (paper Fig. 15): each realization thin, the mean bold.

    The mean curve pairs the mean density with the mean pressure at each compaction degree of the
    summary grid (both are functions of the degree), so it is the ensemble's curve, not a mean
    over pressures.
    """
    steps = _need(
        tables, "steps", ["case", "realization", "density_kg_m3", "vertical_pressure_MPa"]
    )
    cases = tables.cases()
    colours = _case_colours(cases)
    fig = Figure(figsize=(6.8, 4.8), layout="constrained")
    ax = fig.subplots()
    for case in cases:
        single = len(tables.ok_realizations(case)) == 1  # drawn as the curve, not a thin trace
        tag = f" {_case_label(tables, case)}" if len(cases) > 1 else ""
        for k, r in enumerate(tables.ok_realizations(case)):
            s = steps[(steps["case"] == case) & (steps["realization"] == r)].sort_values(
                "compaction_degree"
            )
            ax.plot(
                s["vertical_pressure_MPa"],
                s["density_kg_m3"],
                color=colours[case],
                lw=1.8 if single else 0.8,
                alpha=1.0 if single else 0.45,
                gid=f"curve:{case}:{r}",
                label=(f"realizations{tag}" if not single else f"simulated{tag}")
                if k == 0
                else None,
            )
    try:
        curves, _ = _mean_curves(tables, ["vertical_pressure_MPa", "density_kg_m3"])
    except FigureSkipped:
        curves = None
    if curves is not None:
        for case in dict.fromkeys(curves["case"]):
            c = curves[curves["case"] == case].sort_values("compaction_degree")
            if int(c["n"].max()) < 2:
                continue  # one realization: the mean is that curve
            tag = f" {_case_label(tables, case)}" if len(cases) > 1 else ""
            ax.plot(
                c["vertical_pressure_MPa_mean"],
                c["density_kg_m3_mean"],
                color=colours[case],
                lw=2.2,
                gid=f"mean:{case}:density",
                label=f"ensemble mean{tag}",
            )
    ax.set_xlabel("vertical (compaction) pressure [MPa]")
    _sci(ax, "x")
    ax.set_ylabel("density [kg/m³]")
    _legend(fig, ax, cases)
    _title(fig, tables, "density against pressure", "Fig. 15", cases)
    return fig
