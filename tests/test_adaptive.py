"""Adaptive steps (``compaction.adaptive``; docs/model.md, Step control): the error-controlled step
reproduces the equations of fixed steps of ``compaction.dt_s`` with far fewer steps, keeps the
records on the compaction-degree grid and stays within ``dt_max_s`` and the cut-back floor."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from ensemble.cli import main
from ensemble.compaction import compact
from ensemble.config import load_config
from ensemble.particles import Packing

SMOKE = Path(__file__).resolve().parents[1] / "configs" / "smoke.toml"


def _column():
    """Three disks of unequal size stacked on the floor, their binder layers overlapping by
    0.02 mm, the top one under the piston: the middle disk creeps between two Kelvin-Voigt
    contacts of different areas, an ODE in time (Eq. 8, 11-13) with no closed form."""
    r = np.array([1.25, 0.8, 1.05])
    y = np.empty(3)
    y[0] = r[0]
    for k in (1, 2):
        y[k] = y[k - 1] + r[k - 1] + r[k] - 0.02
    h = float(y[-1] + r[-1])
    return Packing(np.full(3, 1.5), y, 0.8 * r, r, 3.0, h), h


def _run_column(**over):
    packing, h = _column()
    cfg = load_config(SMOKE, {
        "scene.width_mm": 3.0, "scene.height_mm": h, "grading.diameters_mm": [1.6],
        "grading.fractions": [1.0], "materials.binder_E_MPa": 0.08,
        "materials.binder_viscosity_MPa_s": 0.02, "compaction.displacement_mm": 0.3,
        "compaction.velocity_mm_s": 10.0, "compaction.tolerance": 1e-8,
        "output.snapshots_at": [], "output.record_every": 0.01, **over,
    })  # fmt: skip
    res = compact(cfg, packing)
    return res.steps, res.summary


def test_adaptive_steps_reproduce_fixed_steps_of_dt_s_with_a_fraction_of_the_steps():
    """The column at fixed steps of 1e-5 s (3000 steps) against the adaptive steps from 1e-5 s up
    to 3e-3 s: the same piston force at every record, in under 1/50 of the steps.

    Bounds. The fixed run's own time-discretisation error is 2.9e-4 of the peak force (measured
    against the Richardson extrapolate 2 F(1e-5) - F(2e-5) of this first-order scheme) and fixed
    steps of 1e-4 s are off by 2.9e-3; the adaptive steps may add at most a tenth of the former
    (measured: 3e-7, the creep between the contacts' start being nearly linear in time)."""
    fixed, s_fixed = _run_column(**{"compaction.dt_s": 1e-5})
    coarse, _ = _run_column(**{"compaction.dt_s": 1e-4})
    adaptive, s_ad = _run_column(**{
        "compaction.dt_s": 1e-5, "compaction.adaptive": True, "compaction.step_tolerance": 1e-3,
        "compaction.dt_max_s": 3e-3,
    })  # fmt: skip
    f0 = fixed.top_reaction_N.to_numpy()
    peak = np.max(np.abs(f0))
    assert peak > 0
    np.testing.assert_allclose(adaptive.compaction_degree, fixed.compaction_degree, rtol=1e-12)
    err = np.max(np.abs(adaptive.top_reaction_N.to_numpy() - f0)) / peak
    err_coarse = np.max(np.abs(coarse.top_reaction_N.to_numpy() - f0)) / peak
    assert err < 2.9e-5, err
    assert err_coarse > 10 * err  # ten times the steps of the adaptive run, fixed: far off
    assert s_ad["steps"] * 50 < s_fixed["steps"]
    assert s_ad["min_dt_s"] == pytest.approx(1e-5, rel=1e-9)  # starts at dt_s
    assert 1e-5 < s_ad["max_dt_s"] <= 3e-3 * (1 + 1e-12)


def test_adaptive_smoke_runs_clean_on_the_record_grid(tmp_path):
    """The smoke scene (a packing with contacts forming, supports released, retriangulations) with
    adaptive steps: the records are those of the fixed run, every step within dt_max_s and above
    the cut-back floor, the residual within compaction.tolerance, and the counters reported."""
    base = ["simulate", str(SMOKE), "--no-progress", "--set", "compaction.displacement_mm=1.2",
            "--set", "compaction.dt_s=2e-4"]  # fmt: skip
    res = CliRunner().invoke(main, [*base, "--out", str(tmp_path / "fixed")])
    assert res.exit_code == 0, res.output
    out = tmp_path / "ad"
    args = [*base, "--out", str(out), "--set", "compaction.adaptive=true",
            "--set", "compaction.dt_max_s=2e-3"]  # fmt: skip
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert "steps refused for their error (adaptive" in res.output
    runs = pd.read_parquet(out / "runs.parquet")
    steps = pd.read_parquet(out / "steps.parquet")
    fixed = pd.read_parquet(tmp_path / "fixed" / "steps.parquet")
    r = runs.iloc[0]
    assert r.status == "ok"
    floor = 2e-4 / 1024  # compaction.min_substep_ratio x dt_s
    assert floor * (1 - 1e-9) <= r.min_dt_s < r.max_dt_s <= 2e-3 * (1 + 1e-12)
    assert r.rejected_steps >= 0 and r.steps == steps.step.iloc[-1]
    assert r.steps < 200  # fewer than the 200 fixed steps of 2e-4 s
    # the record grid of output.record_every, in whole ticks of dt_s: the fixed run's, exactly
    np.testing.assert_array_equal(steps.compaction_degree, fixed.compaction_degree)
    np.testing.assert_array_equal(steps.time_s, fixed.time_s)
    assert (steps.residual <= 1e-4).all()  # compaction.tolerance of the smoke scene
    assert np.isfinite(steps.vertical_pressure_MPa).all()


def test_check_tells_the_adaptive_step_range():
    """``ensemble check`` names the adaptive range and the fewest steps it can take (the piston
    travel over v dt_max_s: 6 mm / (30 mm/s x 2e-2 s) = 10 in the smoke scene)."""
    res = CliRunner().invoke(main, ["check", str(SMOKE), "--set", "compaction.adaptive=true",
                                    "--set", "compaction.dt_max_s=2e-2"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "adaptive steps from dt 0.002 s up to 0.02 s (tolerance 0.001)" in res.output
    assert "at least 10 steps (100 at dt)" in res.output  # 6 mm / (30 mm/s x 2e-3 s) at dt_s


def test_adaptive_steps_above_the_default_dt_max_say_what_to_set():
    """Adaptive steps on the smoke scene (dt_s 2e-3, above dt_max_s's default 1e-3) exit 2 with
    the key, its default and both ways out; the first of them then validates."""
    res = CliRunner().invoke(main, ["check", str(SMOKE), "--set", "compaction.adaptive=true"])
    assert res.exit_code == 2, res.output
    assert "compaction.dt_max_s = 0.001" in res.output and "defaults to 0.001" in res.output
    assert "set compaction.dt_max_s to 0.002 or more, or compaction.dt_s to 0.001 or less" in res.output
    res = CliRunner().invoke(main, ["check", str(SMOKE), "--set", "compaction.adaptive=true",
                                    "--set", "compaction.dt_max_s=0.002"])  # fmt: skip
    assert res.exit_code == 0, res.output
