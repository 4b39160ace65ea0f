"""Issue 14: regular snapshots (``output.snapshot_every``), the ParaView export and the animation.

The schedule is checked against the rule it replaces; one smoke realization (about a second once
compiled) is run with and without regular snapshots to show they change nothing but the snapshots;
the export and the animation are checked on a synthetic directory whose every number is known and
on that smoke realization.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ensemble.config import OutputConfig, config_to_dict, config_to_toml, load_config
from ensemble.snapshots import regular_degrees, snapshot_schedule

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.toml"


# -- the schedule ---------------------------------------------------------------------------------


def _old_schedule(snapshots_at, h0, dz, n_steps):
    """The loop of ensemble.compaction before issue 14, copied: snapshots_at alone."""
    snap_steps = {}
    for s in sorted(set(snapshots_at)):
        k = int(round(s * h0 / dz))
        if k <= n_steps:
            snap_steps.setdefault(k, []).append(s)
    return snap_steps


def test_regular_degrees_run_from_zero_to_the_last_step():
    assert regular_degrees(0.0, 0.3) == []
    # 0.3 / 0.1 is 2.9999999999999996 in floating point: the last multiple is still taken
    assert regular_degrees(0.1, 0.3) == [0.0, 0.1, 0.2, 0.3]
    assert regular_degrees(0.1, 0.25) == [0.0, 0.1, 0.2, 0.25]  # and the final degree
    assert regular_degrees(0.05, 0.15)[-1] == 0.15  # rounded: not 0.15000000000000002
    assert regular_degrees(1.0, 0.3) == [0.0, 0.3]


@pytest.mark.parametrize("snapshots_at", [(), (0.0, 0.15, 0.3), (0.0167, 0.1667, 0.5)])
def test_schedule_without_snapshot_every_is_the_old_one(snapshots_at):
    h0, dz, n = 60.0, 10.0 / 6000, 6000  # paper section 4 at dt 1e-3: 0.1667 lies past the end
    out = OutputConfig(snapshots_at=snapshots_at)
    assert snapshot_schedule(out, h0, dz, n) == _old_schedule(snapshots_at, h0, dz, n)


def test_schedule_adds_regular_steps_and_gathers_none_twice():
    h0, dz, n = 20.0, 0.06, 100  # the smoke scene: 30 % in 100 steps
    out = OutputConfig(snapshots_at=(0.0, 0.15, 0.3), snapshot_every=0.05)
    got = snapshot_schedule(out, h0, dz, n)
    assert sorted(got) == [0, 17, 33, 50, 67, 83, 100]
    # the steps snapshots_at asks for keep its degrees, and no step is listed twice
    assert got[0] == [0.0] and got[50] == [0.15] and got[100] == [0.3]
    assert got[17] == [0.05]
    assert all(len(v) == 1 for v in got.values())


def test_default_interval_leaves_the_resolved_config_as_it_was():
    """The config hash keys resume and provenance: snapshot_every = 0 must not move it."""
    cfg = load_config(SMOKE)
    assert "snapshot_every" not in config_to_dict(cfg)["output"]
    assert config_to_toml(cfg) == config_to_toml(load_config(SMOKE, {"output.snapshot_every": 0.0}))
    asked = load_config(SMOKE, {"output.snapshot_every": 0.05})
    assert config_to_dict(asked)["output"]["snapshot_every"] == 0.05


# -- a real realization ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def smoke_pair():
    """One smoke realization without and with regular snapshots (same seed)."""
    from ensemble.realization import simulate_realization

    plain = simulate_realization(load_config(SMOKE), seed=7)
    film = simulate_realization(load_config(SMOKE, {"output.snapshot_every": 0.05}), seed=7)
    return plain, film


def test_regular_snapshots_change_nothing_but_the_snapshots(smoke_pair):
    plain, film = smoke_pair
    assert plain.run["status"] == "ok" and film.run["status"] == "ok"
    # bit for bit: a snapshot is a gather between two calls of the same kernel
    pd.testing.assert_frame_equal(plain.steps, film.steps, check_exact=True)
    levels = sorted(film.snapshots["snapshot"].unique())
    assert levels == [0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3]
    assert sorted(plain.snapshots["snapshot"].unique()) == [0.0, 0.15, 0.3]
    # the snapshots both runs take are the same rows
    both = film.snapshots[film.snapshots["snapshot"].isin([0.0, 0.15, 0.3])].reset_index(drop=True)
    pd.testing.assert_frame_equal(both, plain.snapshots, check_exact=True)
    degree = film.snapshots.groupby("snapshot")["compaction_degree"].first()
    # each regular snapshot sits at the step nearest its degree: within half a step (0.0015)
    np.testing.assert_allclose(degree.to_numpy(), levels, atol=0.5 * 0.06 / 20.0 + 1e-12)


# -- a synthetic directory: every number known ----------------------------------------------------

WIDTH, H0, VELOCITY = 10.0, 8.0, 2.0
PARTICLES = [(0, 2.0, 2.0, 1.0, 1.5), (1, 4.5, 2.0, 1.0, 1.5), (2, 3.2, 4.5, 0.8, 1.2),
             (3, 6.5, 5.0, 0.0, 1.0)]  # (i, x, y, r_core, r); particle 3 has no core  # fmt: skip
BARS = [(0, 1, "core", False, 2.5), (1, 2, "binder", False, 0.75), (0, 2, "binder", True, -0.1),
        (2, 3, "none", False, 1e-4)]  # (i, j, type, tension, force)  # fmt: skip
LEVELS = (0.0, 0.1, 0.25)


def _pressure(degree):
    """A vertical pressure linear in the degree: interpolation between records must give it."""
    return 3e-4 * degree


def _synthetic_dir(path: Path, realizations=(0, 1)) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    (path / "config.toml").write_text(
        f'[scene]\nname = "hand"\nwidth_mm = {WIDTH}\nheight_mm = {H0}\ndepth_mm = 10.0\n'
        f"[compaction]\nvelocity_mm_s = {VELOCITY}\n"
    )
    snaps, steps = [], []
    for r in realizations:
        for level in LEVELS:
            reached = level + 0.001 * (level > 0)  # the nearest step lies a little past the request
            for i, x, y, rc, rp in PARTICLES:
                snaps.append(dict(case="", realization=r, snapshot=level, compaction_degree=reached,
                                  kind="particle", i=i, j=-1, x_mm=x + r, y_mm=y - 2 * level,
                                  r_core_mm=rc, r_mm=rp, length_mm=np.nan, bar_type="",
                                  force_N=np.nan, tension=False))  # fmt: skip
            for i, j, t, tension, force in BARS:
                snaps.append(dict(case="", realization=r, snapshot=level, compaction_degree=reached,
                                  kind="bar", i=i, j=j, x_mm=np.nan, y_mm=np.nan,
                                  r_core_mm=np.nan, r_mm=np.nan, length_mm=1.0 + i + 0.1 * j,
                                  bar_type=t, force_N=force * (1 + level), tension=tension))  # fmt: skip
        for k, d in enumerate(np.linspace(0.01, 0.3, 30)):
            steps.append(dict(case="", realization=r, step=k + 1, compaction_degree=d,
                              vertical_pressure_MPa=_pressure(d) * (1 + r)))  # fmt: skip
    pd.DataFrame(snaps).to_parquet(path / "snapshots.parquet")
    pd.DataFrame(steps).to_parquet(path / "steps.parquet")
    return path


def _read_pvd(path: Path) -> list[tuple[float, Path]]:
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    assert root.get("type") == "Collection"
    return [(float(d.get("timestep")), path.parent / d.get("file")) for d in root.iter("DataSet")]


def _mesh_tables(mesh):
    """(particles, bars, walls) of an exported .vtu, read back through meshio."""
    points = mesh.points
    ids = mesh.point_data["particle"]
    is_particle = ids >= 0
    parts = pd.DataFrame(
        {
            "i": ids[is_particle],
            "x_mm": points[is_particle, 0],
            "y_mm": points[is_particle, 1],
            "r_core_mm": mesh.point_data["r_core_mm"][is_particle],
            "r_mm": mesh.point_data["r_mm"][is_particle],
        }
    )
    assert np.all(points[:, 2] == 0.0)
    lines = np.concatenate([c.data for c in mesh.cells if c.type == "line"])
    data = {k: np.concatenate(v) for k, v in mesh.cell_data.items()}
    bar = data["kind"] == 0
    bars = pd.DataFrame(
        {
            "i": ids[lines[bar, 0]],
            "j": ids[lines[bar, 1]],
            "length_mm": data["length_mm"][bar],
            "bar_type": data["bar_type"][bar],
            "force_N": data["force_N"][bar],
            "tension": data["tension"][bar],
        }
    )
    walls = {
        int(w): points[lines[k]][:, :2]
        for k, w in zip(np.flatnonzero(~bar), data["wall"][~bar], strict=True)
    }
    return parts, bars, walls


def test_vtk_round_trip_gives_the_snapshot_exactly(tmp_path):
    import meshio

    from ensemble.export import BAR_TYPE_CODES, WALL_CODES, export_vtk
    from ensemble.snapshots import load_frames

    d = _synthetic_dir(tmp_path / "d")
    film = load_frames(d, realization=1)
    pvd = export_vtk(film, tmp_path / "vtk")
    series = _read_pvd(pvd)
    assert len(series) == len(LEVELS)
    table = pd.read_parquet(d / "snapshots.parquet")
    for (time, vtu), level in zip(series, LEVELS, strict=True):
        rows = table[(table["realization"] == 1) & (table["snapshot"] == level)]
        degree = float(rows["compaction_degree"].iloc[0])
        assert time == degree * H0 / VELOCITY  # repr() of a double reads back exactly
        mesh = meshio.read(vtu)
        parts, bars, walls = _mesh_tables(mesh)
        want_p = rows[rows["kind"] == "particle"][["i", "x_mm", "y_mm", "r_core_mm", "r_mm"]]
        pd.testing.assert_frame_equal(parts, want_p.reset_index(drop=True), check_exact=True,
                                      check_dtype=False)  # fmt: skip
        want_b = rows[rows["kind"] == "bar"]
        np.testing.assert_array_equal(bars["i"], want_b["i"])
        np.testing.assert_array_equal(bars["j"], want_b["j"])
        np.testing.assert_array_equal(bars["length_mm"], want_b["length_mm"])
        np.testing.assert_array_equal(bars["force_N"], want_b["force_N"])
        np.testing.assert_array_equal(bars["bar_type"], want_b["bar_type"].map(BAR_TYPE_CODES))
        np.testing.assert_array_equal(bars["tension"], want_b["tension"].astype(int))
        assert mesh.cell_data["tension"][0].dtype == np.int8
        # walls at their places, the piston at h0 (1 - D) (Eq. 14)
        top = H0 * (1 - degree)
        np.testing.assert_array_equal(walls[WALL_CODES["floor"]], [[0, 0], [WIDTH, 0]])
        np.testing.assert_array_equal(walls[WALL_CODES["left"]], [[0, 0], [0, H0]])
        np.testing.assert_array_equal(walls[WALL_CODES["right"]], [[WIDTH, 0], [WIDTH, H0]])
        np.testing.assert_array_equal(walls[WALL_CODES["piston"]], [[0, top], [WIDTH, top]])
        f = mesh.field_data
        assert f["compaction_degree"][0] == degree and f["snapshot"][0] == level
        assert f["TimeValue"][0] == time and f["piston_mm"][0] == top
        # realization 1's pressure is linear (twice _pressure), so the interpolation between its
        # records (and from 0 at degree 0, before the first) is exact but for its round-off
        assert f["vertical_pressure_MPa"][0] == pytest.approx(2 * _pressure(degree), rel=1e-12)


def test_export_cli_writes_the_series_and_refuses_bad_input(tmp_path):
    from click.testing import CliRunner

    from ensemble.cli import main

    d = _synthetic_dir(tmp_path / "d")
    res = CliRunner().invoke(main, ["export", str(d), "--format", "vtk"])
    assert res.exit_code == 0, res.output
    series = _read_pvd(d / "vtk" / "hand_r0.pvd")  # realization 0 by default
    assert [p.name for _, p in series] == [f"hand_r0_{k:04d}.vtu" for k in range(len(LEVELS))]
    assert all(p.exists() for _, p in series)
    empty = tmp_path / "no-snapshots"
    empty.mkdir()
    pd.read_parquet(d / "steps.parquet").to_parquet(empty / "steps.parquet")
    for args, words in [
        (["export", str(d), "--format", "csv"], ["csv", "vtk"]),
        (["export", str(d), "--realization", "5"], ["realization 5", "[0, 1]"]),
        (["export", str(empty)], ["no snapshots.parquet", "snapshot_every"]),
        (["export", str(tmp_path / "nowhere")], ["no such directory"]),
    ]:
        res = CliRunner().invoke(main, args)
        assert res.exit_code == 2, (args, res.output)
        assert res.output.startswith("error: ") and len(res.output.splitlines()) == 1, res.output
        assert all(w in res.output for w in words), res.output


# -- a real smoke realization: export and animate -------------------------------------------------


@pytest.fixture(scope="module")
def smoke_film(tmp_path_factory):
    """``ensemble simulate`` of the smoke scene with a snapshot every 5 % (about a second)."""
    from click.testing import CliRunner

    from ensemble.cli import main

    out = tmp_path_factory.mktemp("film") / "sim"
    res = CliRunner().invoke(
        main,
        ["simulate", str(SMOKE), "--out", str(out), "--no-progress",
         "--set", "output.snapshot_every=0.05"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    return out


def test_smoke_export_round_trip(smoke_film, tmp_path):
    import meshio

    from ensemble.export import BAR_TYPE_CODES, export_vtk
    from ensemble.snapshots import load_frames

    film = load_frames(smoke_film)
    table = pd.read_parquet(smoke_film / "snapshots.parquet")
    assert len(film.frames) == table["snapshot"].nunique() == 7
    series = _read_pvd(export_vtk(film, tmp_path))
    times = [t for t, _ in series]
    assert times == sorted(times) and times[0] == 0.0
    # the last frame is the end of the travel: 6 mm at 30 mm/s (to the round-off of D h0 / v)
    assert times[-1] == pytest.approx(6.0 / 30.0, rel=1e-12)
    for (_, vtu), frame in zip(series, film.frames, strict=True):
        parts, bars, _ = _mesh_tables(meshio.read(vtu))
        rows = table[table["snapshot"] == frame.snapshot]
        want_p = rows[rows["kind"] == "particle"]
        np.testing.assert_array_equal(parts["i"], want_p["i"])
        np.testing.assert_array_equal(parts[["x_mm", "y_mm"]], want_p[["x_mm", "y_mm"]])
        np.testing.assert_array_equal(parts[["r_mm", "r_core_mm"]], want_p[["r_mm", "r_core_mm"]])
        want_b = rows[rows["kind"] == "bar"]
        np.testing.assert_array_equal(bars[["i", "j"]], want_b[["i", "j"]])
        np.testing.assert_array_equal(bars["force_N"], want_b["force_N"])
        np.testing.assert_array_equal(bars["length_mm"], want_b["length_mm"])
        np.testing.assert_array_equal(bars["bar_type"], want_b["bar_type"].map(BAR_TYPE_CODES))
        np.testing.assert_array_equal(bars["tension"].astype(bool), want_b["tension"])


def test_animation_has_one_frame_per_snapshot(smoke_film, tmp_path):
    from click.testing import CliRunner
    from PIL import Image

    from ensemble.cli import main

    gif = tmp_path / "film.gif"
    res = CliRunner().invoke(
        main, ["animate", str(smoke_film), "--out", str(gif), "--fps", "5", "--dpi", "40"]
    )
    assert res.exit_code == 0, res.output
    n_snapshots = pd.read_parquet(smoke_film / "snapshots.parquet")["snapshot"].nunique()
    with Image.open(gif) as image:
        assert image.n_frames == n_snapshots == 7
        assert image.info["duration"] == 200  # 5 fps: 200 ms a frame


def test_animation_frames_carry_degree_and_pressure(smoke_film):
    import matplotlib

    matplotlib.use("Agg")
    from ensemble.plots.animation import frame_figure
    from ensemble.snapshots import load_frames

    film = load_frames(smoke_film)
    fig, draw = frame_figure(film)
    steps = pd.read_parquet(smoke_film / "steps.parquet")
    last = film.frames[-1]
    draw(len(film.frames) - 1)
    corner = fig.axes[0].get_title(loc="left")
    # the last snapshot is the last recorded step: its pressure is that row's, unrounded by
    # interpolation; the corner shows 3 significant digits
    assert last.pressure_MPa == steps["vertical_pressure_MPa"].iloc[-1]
    assert (
        f"{100 * last.compaction_degree:.2f} %" in corner
        and f"{last.pressure_MPa:.3g} MPa" in corner
    )
    piston = next(ln for ln in fig.axes[0].lines if ln.get_gid() == "piston")
    np.testing.assert_allclose(piston.get_ydata(), last.piston_mm, rtol=1e-15)


def test_mp4_without_ffmpeg_says_so_and_suggests_gif(smoke_film, tmp_path, monkeypatch):
    from click.testing import CliRunner
    from matplotlib import animation

    from ensemble.cli import main

    monkeypatch.setattr(animation.writers, "is_available", lambda name: False)
    out = tmp_path / "film.mp4"
    res = CliRunner().invoke(main, ["animate", str(smoke_film), "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert "ffmpeg" in res.output and "film.gif" in res.output
    assert not out.exists() and not list(tmp_path.iterdir())


def test_animate_refuses_bad_input(smoke_film, tmp_path):
    from click.testing import CliRunner

    from ensemble.cli import main

    plain = tmp_path / "plain"
    plain.mkdir()
    pd.read_parquet(smoke_film / "steps.parquet").to_parquet(plain / "steps.parquet")
    for args, words in [
        (
            [str(smoke_film), "--out", str(tmp_path / "film.avi")],
            ["unknown animation format", ".gif"],
        ),
        (
            [str(smoke_film), "--realization", "3", "--out", str(tmp_path / "a.gif")],
            ["realization 3"],
        ),
        ([str(plain), "--out", str(tmp_path / "b.gif")], ["no snapshots.parquet"]),
    ]:
        res = CliRunner().invoke(main, ["animate", *args])
        assert res.exit_code == 2, (args, res.output)
        assert res.output.startswith("error: ") and len(res.output.splitlines()) == 1, res.output
        assert all(w in res.output for w in words), res.output
    assert not list(tmp_path.glob("*.gif")) and not list(tmp_path.glob("*.avi"))
