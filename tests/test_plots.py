"""``ensemble plot``: the figures draw what the tables hold, skip what they lack, refuse a bad DIR.

Most tests build a small directory by hand (known numbers, two swept cases, a failed realization,
a four-particle lattice) and compare the data of the returned Figure's artists (found by their
``gid``) with the tables; one test runs the whole command on the smoke scene.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.image as mpimg  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402
from click.testing import CliRunner  # noqa: E402
from matplotlib.collections import LineCollection, PatchCollection  # noqa: E402

from ensemble.cli import main  # noqa: E402
from ensemble.plots import (  # noqa: E402
    BAR_COLOURS,
    FigureSkipped,
    TablesError,
    contact_shares_figure,
    density_pressure_figure,
    k0_figure,
    lattice_figure,
    load_tables,
    pair_force_figure,
    parse_measured,
    plot_directory,
    pressures_figure,
    stress_strain_figure,
)
from ensemble.tables import SUMMARY_QUANTITIES  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.toml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CASES = ("a=1", "a=2")
DEGREES = np.array([0.0, 0.1, 0.2, 0.3])
WIDTH, HEIGHT = 10.0, 8.0
# Snapshot lattice: four particles and one bar of each kind, one binder bar in tension.
PARTICLES = [
    (0, 2.0, 2.0, 1.0, 1.5),
    (1, 4.5, 2.0, 1.0, 1.5),
    (2, 3.2, 4.5, 0.8, 1.2),
    (3, 6.5, 5.0, 0.0, 1.0),
]  # (i, x, y, r_core, r); particle 3 has no core
BARS = [
    (0, 1, "core", False),
    (1, 2, "binder", False),
    (0, 2, "binder", True),
    (2, 3, "none", False),
]


def _k0(degree):
    """An exactly linear k0 = 0.8 - 0.5 D: the least-squares line must be this line."""
    return 0.8 - 0.5 * degree


def _write_dir(
    path: Path,
    scene: str = "hand",
    n_particles: int = 4,
    summary: bool = True,
    snapshots: bool = True,
    cases: tuple[str, ...] = CASES,
) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    (path / "config.toml").write_text(
        textwrap.dedent(
            f"""
            [scene]
            name = "{scene}"
            width_mm = {WIDTH}
            height_mm = {HEIGHT}
            depth_mm = 10.0
            [output]
            record_every = 0.1
            """
        )
    )
    runs, steps, summ, snaps = [], [], [], []
    for c, case in enumerate(cases):
        for r in range(3):
            failed = c == 0 and r == 2  # this one's rows must not be drawn
            runs.append(
                {
                    "case": case,
                    "realization": r,
                    "status": "failed" if failed else "ok",
                    "error": "made to fail" if failed else "",
                    "n_particles": n_particles,
                }
            )
            for k, d in enumerate(DEGREES):
                vertical = 0.0 if d == 0 else (1 + r + c) * d**2
                k0 = 0.0 if d == 0 else _k0(d)
                core = 0.1 * d * (1 + r)
                binder = 0.5 + 0.2 * d
                steps.append(
                    {
                        "case": case,
                        "realization": r,
                        "step": k,
                        "compaction_degree": d,
                        "displacement_mm": d * HEIGHT,
                        "top_reaction_N": 3.0 * vertical + r,
                        "frac_core": core,
                        "frac_binder": binder,
                        "frac_none": 1 - core - binder,
                        "k0": k0,
                        "vertical_pressure_MPa": vertical,
                        "horizontal_pressure_MPa": k0 * vertical,
                        "density_kg_m3": 1500.0 + 1000.0 * d + 10 * r,
                        "compactness": 0.6 + d / 3,
                    }
                )
        for d in DEGREES:
            row = {"case": case, "compaction_degree": d, "n": 2 if c == 0 else 3}
            for j, q in enumerate(SUMMARY_QUANTITIES):
                row[f"{q}_mean"] = 0.1 + 0.2 * d + 0.01 * j + 0.05 * c
                row[f"{q}_std"] = 0.02
                row[f"{q}_ci95"] = 0.01 + 0.03 * d
            summ.append(row)
        for level in (0.0, 0.2):
            for i, x, y, rc, rp in PARTICLES:
                snaps.append(
                    {
                        "case": case,
                        "realization": 0,
                        "snapshot": level,
                        "compaction_degree": level,
                        "kind": "particle",
                        "i": i,
                        "j": -1,
                        "x_mm": x,
                        "y_mm": y - level,
                        "r_core_mm": rc,
                        "r_mm": rp,
                        "length_mm": np.nan,
                        "bar_type": "",
                        "force_N": np.nan,
                        "tension": False,
                    }
                )
            for i, j, t, tension in BARS:
                snaps.append(
                    {
                        "case": case,
                        "realization": 0,
                        "snapshot": level,
                        "compaction_degree": level,
                        "kind": "bar",
                        "i": i,
                        "j": j,
                        "x_mm": np.nan,
                        "y_mm": np.nan,
                        "r_core_mm": np.nan,
                        "r_mm": np.nan,
                        "length_mm": 1.0,
                        "bar_type": t,
                        "force_N": 0.1,
                        "tension": tension,
                    }
                )
    pd.DataFrame(runs).to_parquet(path / "runs.parquet")
    pd.DataFrame(steps).to_parquet(path / "steps.parquet")
    if summary:
        pd.DataFrame(summ).to_parquet(path / "summary.parquet")
    if snapshots:
        pd.DataFrame(snaps).to_parquet(path / "snapshots.parquet")
    return path


@pytest.fixture
def hand(tmp_path):
    return load_tables(_write_dir(tmp_path / "hand"))


def _artist(fig, gid):
    found = [a for ax in fig.axes for a in [*ax.lines, *ax.collections] if a.get_gid() == gid]
    assert len(found) == 1, f"{gid}: {len(found)} artists"
    return found[0]


def _band_has(poly, xs, ys, atol=1e-12):
    """Every (x, y) is a vertex of the band polygon (default 1e-12: the points are copied from the
    table, only added or subtracted)."""
    v = np.concatenate([p.vertices for p in poly.get_paths()])
    for x, y in zip(xs, ys, strict=True):
        near = np.isclose(v[:, 0], x, atol=1e-12) & np.isclose(v[:, 1], y, atol=atol)
        assert near.any(), (x, y)


# -- Fig. 12a -------------------------------------------------------------------------------------


def test_contact_shares_are_the_summary_stacked_with_bands(hand):
    fig = contact_shares_figure(hand)
    s = hand.summary
    assert len([ax for ax in fig.axes if ax.get_visible()]) == 2  # a panel per case
    for case in CASES:
        c = s[s["case"] == case]
        x = 100 * c["compaction_degree"].to_numpy()
        lower = _artist(fig, f"mean:{case}:core|binder")
        upper = _artist(fig, f"mean:{case}:binder|none")
        np.testing.assert_array_equal(lower.get_xdata(), x)
        np.testing.assert_allclose(lower.get_ydata(), c["frac_core_mean"], rtol=1e-15)
        np.testing.assert_allclose(
            upper.get_ydata(), c["frac_core_mean"] + c["frac_binder_mean"], rtol=1e-15
        )
        # core/binder boundary carries the core half-width; binder/none that of the none share.
        core_band = _artist(fig, f"band:{case}:core|binder")
        _band_has(core_band, x, c["frac_core_mean"] - c["frac_core_ci95"])
        _band_has(core_band, x, c["frac_core_mean"] + c["frac_core_ci95"])
        top = c["frac_core_mean"] + c["frac_binder_mean"]
        _band_has(_artist(fig, f"band:{case}:binder|none"), x, top + c["frac_none_ci95"])
        area = _artist(fig, f"area:{case}:core")
        assert matplotlib.colors.same_color(area.get_facecolor()[0][:3], BAR_COLOURS["core"])
    assert "Fig. 12a" in fig._suptitle.get_text() and "n = 2-3 per case" in fig._suptitle.get_text()
    assert fig.axes[0].get_xlabel().endswith("[%]")


def test_contact_shares_without_summary_reduce_the_ok_steps(tmp_path):
    tables = load_tables(_write_dir(tmp_path / "d", summary=False, cases=("",)))
    fig = contact_shares_figure(tables)
    # Realizations 0, 1 are ok (2 failed): the mean core share at D is 0.1 D (1 + 2) / 2.
    line = _artist(fig, "mean::core|binder")
    np.testing.assert_allclose(line.get_ydata(), 0.15 * DEGREES, rtol=1e-12, atol=1e-15)
    assert "no summary.parquet" in fig.axes[0].get_title()
    # At D = 0.1 the two core shares are 0.01 and 0.02: std / sqrt(2) = 0.005, and the Student-t
    # quantile t(0.975, 1) = 12.71 from a printed table (4 digits: 5e-4 relative, 3e-5 here).
    _band_has(_artist(fig, "band::core|binder"), [10.0], [0.015 + 12.71 * 0.005], atol=1e-4)


# -- Fig. 4d, 5, 12b/c ------------------------------------------------------------------------------


def test_lattice_draws_particles_bars_box_and_piston(hand):
    fig = lattice_figure(hand, case="a=2")
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert len(panels) == 2  # one per snapshot
    xy = {i: (x, y) for i, x, y, _, _ in PARTICLES}
    for ax, level in zip(panels, (0.0, 0.2), strict=True):
        assert ax.get_aspect() == 1.0
        bars = {c.get_gid(): c for c in ax.collections if isinstance(c, LineCollection)}
        for t in ("core", "binder", "none"):
            want = [
                ((xy[i][0], xy[i][1] - level), (xy[j][0], xy[j][1] - level))
                for i, j, tt, _ in BARS
                if tt == t
            ]
            np.testing.assert_allclose(np.array(bars[f"bars:{t}"].get_segments()), want)
            assert matplotlib.colors.same_color(bars[f"bars:{t}"].get_colors()[0], BAR_COLOURS[t])
        # the tension bar (second binder bar) is dashed, the other solid
        dashes = [d[1] for d in bars["bars:binder"].get_linestyles()]
        assert dashes[0] is None and dashes[1] is not None
        circles = {c.get_gid(): c for c in ax.collections if isinstance(c, PatchCollection)}
        assert len(circles["particles:binder"].get_paths()) == 4
        assert len(circles["particles:core"].get_paths()) == 3  # particle 3 has no core
        piston = next(ln for ln in ax.lines if ln.get_gid() == "piston")
        np.testing.assert_allclose(piston.get_ydata(), HEIGHT * (1 - level))  # Eq. 14
        box = next(ln for ln in ax.lines if ln.get_gid() == "box")
        np.testing.assert_allclose(box.get_xdata(), [0, 0, WIDTH, WIDTH])
    assert "realization 0" in fig._suptitle.get_text()


def test_lattice_asks_for_a_realization_that_is_there(hand):
    with pytest.raises(FigureSkipped, match="no realization 5"):
        lattice_figure(hand, case="a=1", realization=5)


@pytest.mark.parametrize("n_levels", [1, 2])
def test_lattice_title_and_legend_lie_on_the_page(tmp_path, n_levels):
    """Issue 14, item 5: a page of one or two snapshots clipped its title and legend."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    tables = load_tables(_write_dir(tmp_path / "d", scene="paper-section4", cases=("",)))
    s = tables.snapshots
    tables.snapshots = s[s["snapshot"].isin([0.0, 0.2][:n_levels])]
    fig = lattice_figure(tables)
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    page = fig.bbox
    for artist in (fig._suptitle, *fig.legends):
        box = artist.get_window_extent(renderer)
        assert page.x0 <= box.x0 and box.x1 <= page.x1, artist
        assert page.y0 <= box.y0 and box.y1 <= page.y1, artist


def test_lattice_of_a_film_shows_what_snapshots_at_asked_or_nine():
    from ensemble.plots.lattice import MAX_PANELS, _panel_levels

    film = [round(0.01 * k, 12) for k in range(31)]
    assert _panel_levels(film[:9], []) == film[:9]
    assert _panel_levels(film, [0.0, 0.15, 0.3]) == [0.0, 0.15, 0.3]
    spread = _panel_levels(film, [])
    assert len(spread) == MAX_PANELS and spread[0] == 0.0 and spread[-1] == 0.3


# -- Fig. 13a -------------------------------------------------------------------------------------


def test_k0_points_are_the_ok_rows_and_the_fit_is_the_line(hand):
    fig = k0_figure(hand)
    steps = hand.steps
    for case in CASES:
        ok = [0, 1] if case == "a=1" else [0, 1, 2]
        s = steps[(steps["case"] == case) & steps["realization"].isin(ok)]
        loaded = s[s["vertical_pressure_MPa"] > 0]
        pts = _artist(fig, f"points:{case}").get_offsets()
        np.testing.assert_allclose(pts, np.c_[100 * loaded["compaction_degree"], loaded["k0"]])
        assert len(_artist(fig, f"unloaded:{case}").get_offsets()) == len(s) - len(loaded)
        fit = _artist(fig, f"fit:{case}")
        # the data lie on k0 = 0.8 - 0.5 D exactly, so the least-squares line is that line
        np.testing.assert_allclose(fit.get_ydata(), _k0(fit.get_xdata() / 100), rtol=1e-10)
        assert "slope -0.005 per %" in fit.get_label()


# -- Fig. 13b, 17c/d ------------------------------------------------------------------------------


def test_pressures_are_the_summary_means_one_colour_per_case(hand):
    fig = pressures_figure(hand)
    s = hand.summary
    colours = set()
    for case in CASES:
        c = s[s["case"] == case]
        for q in ("vertical_pressure_MPa", "horizontal_pressure_MPa"):
            line = _artist(fig, f"mean:{case}:{q}")
            np.testing.assert_allclose(line.get_ydata(), c[f"{q}_mean"], rtol=1e-15)
            _band_has(
                _artist(fig, f"band:{case}:{q}"),
                100 * c["compaction_degree"],
                c[f"{q}_mean"] + c[f"{q}_ci95"],
            )
            colours.add((case, line.get_color()))
    assert len({col for _, col in colours}) == 2
    assert fig.axes[0].get_ylabel() == "pressure [MPa]"


def test_stress_strain_marks_measured_points_and_the_paper_maximum(tmp_path):
    tables = load_tables(_write_dir(tmp_path / "pc", scene="pervious-pc025", cases=("",)))
    fig = stress_strain_figure(tables, measured=[(0.02, 0.1), (0.035, 0.3)])
    np.testing.assert_allclose(_artist(fig, "measured").get_offsets(), [[2.0, 0.1], [3.5, 0.3]])
    # paper section 6: PC0.25 reached about 3.5 % compaction
    np.testing.assert_allclose(_artist(fig, "measured-max").get_xdata(), [3.5, 3.5])
    s = tables.summary
    np.testing.assert_allclose(
        _artist(fig, "mean::vertical_pressure_MPa").get_ydata(), s["vertical_pressure_MPa_mean"]
    )
    other = stress_strain_figure(load_tables(_write_dir(tmp_path / "x", cases=("",))))
    assert not [ln for ln in other.axes[0].lines if ln.get_gid() == "measured-max"]


@pytest.mark.parametrize(
    ("text", "value"), [("0.035=0.12", (0.035, 0.12)), ("3.5%=0.12", (0.035, 0.12))]
)
def test_parse_measured(text, value):
    np.testing.assert_allclose(parse_measured(text), value)


# -- Fig. 14b, 15 ---------------------------------------------------------------------------------


def test_pair_force_only_for_two_particles(tmp_path, hand):
    with pytest.raises(FigureSkipped, match="4 particles, not 2"):
        pair_force_figure(hand)
    tables = load_tables(_write_dir(tmp_path / "pair", n_particles=2, cases=("",)))
    fig = pair_force_figure(tables)
    s = tables.steps[tables.steps["realization"] == 1]
    line = _artist(fig, "curve::1")
    np.testing.assert_allclose(line.get_xdata(), s["displacement_mm"])
    np.testing.assert_allclose(line.get_ydata(), s["top_reaction_N"])
    assert fig.axes[0].get_xlabel().endswith("[mm]") and fig.axes[0].get_ylabel().endswith("[N]")


def test_density_against_pressure_per_realization_and_mean(hand):
    fig = density_pressure_figure(hand)
    s = hand.steps
    r = s[(s["case"] == "a=2") & (s["realization"] == 2)]
    line = _artist(fig, "curve:a=2:2")
    np.testing.assert_allclose(line.get_xdata(), r["vertical_pressure_MPa"])
    np.testing.assert_allclose(line.get_ydata(), r["density_kg_m3"])
    assert not [a for a in fig.axes[0].lines if a.get_gid() == "curve:a=1:2"]  # failed one
    m = hand.summary[hand.summary["case"] == "a=1"]
    mean = _artist(fig, "mean:a=1:density")
    np.testing.assert_allclose(mean.get_xdata(), m["vertical_pressure_MPa_mean"])
    np.testing.assert_allclose(mean.get_ydata(), m["density_kg_m3_mean"])


# -- the directory and the command ----------------------------------------------------------------


def _valid_png(path: Path) -> None:
    assert path.read_bytes()[:8] == PNG_MAGIC
    image = mpimg.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100


def test_plot_directory_writes_pngs_and_skips_what_is_missing(tmp_path):
    d = _write_dir(tmp_path / "d", snapshots=False)
    outcomes = plot_directory(d, out=tmp_path / "figs")
    made = {o.name: o for o in outcomes if o.path}
    skipped = {o.name: o.reason for o in outcomes if not o.path}
    assert set(made) == {"contact-shares", "k0", "pressures", "density-pressure", "stress-strain"}
    for o in made.values():
        _valid_png(o.path)
    assert "snapshots.parquet" in skipped["lattice-a=1"]
    assert "not 2" in skipped["pair-force"]


def test_cli_prints_made_and_skipped(tmp_path):
    d = _write_dir(tmp_path / "d", cases=("",))
    res = CliRunner().invoke(main, ["plot", str(d), "--measured", "3%=0.2"])
    assert res.exit_code == 0, res.output
    assert "made     lattice" in res.output and "skipped  pair-force" in res.output
    _valid_png(d / "figures" / "lattice.png")


@pytest.mark.parametrize("kind", ["missing", "file", "empty", "corrupt"])
def test_cli_bad_directory_exits_2(tmp_path, kind):
    d = tmp_path / "d"
    if kind == "file":
        d.write_text("x")
    elif kind in ("empty", "corrupt"):
        d.mkdir()
    if kind == "corrupt":
        (d / "steps.parquet").write_bytes(b"not parquet")
    res = CliRunner().invoke(main, ["plot", str(d)])
    assert res.exit_code == 2
    assert res.output.startswith("error: ") and str(d) in res.output
    assert not res.exception or isinstance(res.exception, SystemExit)
    with pytest.raises(TablesError):
        load_tables(d)


def test_cli_bad_measured_exits_2(tmp_path):
    d = _write_dir(tmp_path / "d", cases=("",))
    res = CliRunner().invoke(main, ["plot", str(d), "--measured", "0.03"])
    assert res.exit_code == 2 and "STRAIN=STRESS" in res.output


def test_smoke_simulate_end_to_end(tmp_path):
    """The real tables of one smoke realization (a few seconds) give every figure but Fig. 14b."""
    sim = tmp_path / "sim"
    res = CliRunner().invoke(main, ["simulate", str(SMOKE), "--out", str(sim), "--no-progress"])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(main, ["plot", str(sim)])
    assert res.exit_code == 0, res.output
    for name in (
        "contact-shares",
        "lattice",
        "k0",
        "pressures",
        "density-pressure",
        "stress-strain",
    ):
        _valid_png(sim / "figures" / f"{name}.png")
    tables = load_tables(sim)
    fig = lattice_figure(tables)
    snaps = tables.snapshots
    n_bars = (snaps["kind"] == "bar").groupby(snaps["snapshot"]).sum()
    for ax, (_, n) in zip(fig.axes, n_bars.items(), strict=False):
        drawn = sum(len(c.get_segments()) for c in ax.collections if isinstance(c, LineCollection))
        assert drawn == n  # every bar of the snapshot, none twice
