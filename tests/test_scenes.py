"""The scenes of configs/ (README, Scenes): every config in configs/ validates, and a few steps of
each run clean; the fully deformable particles of paper section 5 (``binder.fully_deformable``)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ensemble.cli import main
from ensemble.config import ConfigError, apply_overrides, load_config
from ensemble.packing import pack
from ensemble.realization import make_rng, simulate_realization
from tests.naive import naive_bar_force

CONFIGS = sorted(Path("configs").glob("*.toml"))
SCENES = {"paper-section4", "frenning-pair", "frenning-assembly", "pervious-pc025",
          "pervious-pc030", "smoke"}


def test_every_scene_of_the_design_has_a_config():
    assert SCENES <= {p.stem for p in CONFIGS}


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.stem)
def test_config_validates(path):
    cfg = load_config(path)
    assert cfg.scene.name == path.stem
    result = CliRunner().invoke(main, ["check", str(path)])
    assert result.exit_code == 0, result.output


def _few_steps(path, n_steps=4):
    """The scene as configured (packing, materials, time step) cut to its first ``n_steps`` steps."""
    cfg = load_config(path)
    c = cfg.compaction
    return apply_overrides(cfg, {
        "compaction.displacement_mm": n_steps * c.velocity_mm_s * c.dt_s,
        "output.snapshots_at": [],
        "ensemble.realizations": 1,
    })


# the section-4 box holds ~400 disks and the pervious ones ~160: still about a second each
DRIVEN = [p for p in CONFIGS if load_config(p).loading.mode == "displacement"]
LOADED = [p for p in CONFIGS if load_config(p).loading.mode == "load"]


@pytest.mark.parametrize("path", DRIVEN, ids=lambda p: p.stem)
def test_a_few_steps_run_clean(path):
    cfg = _few_steps(path)
    res = simulate_realization(cfg, seed=1)
    assert res.run["status"] == "ok", res.run["error"]
    # four steps of dt_s, or more when one is cut back into sub-steps (steps counts those too)
    assert res.run["steps"] >= 4
    c = cfg.compaction
    assert res.run["final_compaction_degree"] == pytest.approx(
        4 * c.velocity_mm_s * c.dt_s / cfg.scene.height_mm, rel=1e-9
    )
    assert res.run["n_particles"] >= 2
    numeric = res.steps.select_dtypes("number").to_numpy()
    assert np.isfinite(numeric).all()


@pytest.mark.parametrize("path", LOADED, ids=lambda p: p.stem)
def test_the_first_steps_of_a_load_schedule_run_clean(path):
    """A load-controlled scene (the section-6 tests) cut to its first weight, ramped over four steps
    of dt_s and not held: four fixed steps, the plate carrying no more than the load."""
    cfg = load_config(path)
    dt = cfg.compaction.dt_s
    first = {"loading.loads_kg": [cfg.loading.loads_kg[0]]} if cfg.loading.loads_kg else {
        "loading.loads_N": [cfg.loading.loads_N[0]]}
    cfg = apply_overrides(cfg, {**first, "loading.ramp_s": 4 * dt, "loading.hold_s": 0.0,
                                "compaction.adaptive": False, "output.snapshots_at": [],
                                "ensemble.realizations": 1})  # fmt: skip
    res = simulate_realization(cfg, seed=1)
    assert res.run["status"] == "ok", res.run["error"]
    assert res.run["steps"] >= 4
    steps = res.steps
    assert np.isfinite(steps.select_dtypes("number").to_numpy()).all()
    assert (steps.piston_force_N <= steps.applied_force_N * (1 + 1e-3) + 1e-9).all()
    assert list(steps.event.iloc[[0, -1]]) == ["seated", "held"]


# ---------------------------------------------------------------------------------------------
# binder.fully_deformable (paper section 5: no rigid core)
# ---------------------------------------------------------------------------------------------
def _soft(**over):
    base = load_config(Path("configs/frenning-assembly.toml"))
    return apply_overrides(base, over)


def test_fully_deformable_packs_total_diameters_without_cores():
    cfg = _soft()
    packing = pack(cfg, make_rng(3))
    assert np.all(packing.r_core_mm == 0.0)
    # every radius is half a grading diameter, which is the total diameter
    radii = {d / 2 for d in cfg.grading.diameters_mm}
    assert set(np.round(packing.r_mm, 12)) <= {round(r, 12) for r in radii}


def test_fully_deformable_excludes_a_thickness():
    with pytest.raises(ConfigError) as err:
        _soft(**{"binder.thickness_ratio": 0.25})
    assert err.value.key == "binder.fully_deformable"
    with pytest.raises(ConfigError) as err:
        _soft(**{"binder.core_fraction": 0.5, "binder.binder_fraction": 0.2})
    assert err.value.key == "binder.fully_deformable"


def test_fully_deformable_box_check_uses_the_total_diameter():
    # a box exactly one particle wide is valid (the pair's lateral restraint) ...
    assert _soft(**{"scene.width_mm": 2.0}).scene.width_mm == 2.0
    # ... and one narrower than the largest (total) diameter is not
    with pytest.raises(ConfigError) as err:
        _soft(**{"scene.width_mm": 1.99})
    assert err.value.key == "scene.width_mm"


def test_fully_deformable_must_be_a_boolean():
    with pytest.raises(ConfigError) as err:
        _soft(**{"binder.fully_deformable": 1})
    assert err.value.key == "binder.fully_deformable"


def test_pair_force_is_the_binder_law_of_the_overlap():
    """Two 1 mm particles stacked in a 1 mm wide box: the bottom one sits on the floor (centre at
    0.5 mm) and the top one under the piston (centre at h0 - disp - 0.5), so the bar length is
    d = 1 - disp and the piston force is the bar law at d (Eq. 11-13, no damper), written out in
    tests/naive.py, plus the virtual spring's within-step share kv * v * dt."""
    cfg = apply_overrides(load_config(Path("configs/frenning-pair.toml")), {
        "compaction.displacement_mm": 0.12, "compaction.dt_s": 1e-4, "output.snapshots_at": [],
    })
    res = simulate_realization(cfg, seed=0)
    assert res.run["status"] == "ok", res.run["error"]
    s = res.steps
    m, c = cfg.materials, cfg.compaction
    virtual_share = m.virtual_stiffness_N_per_mm * c.velocity_mm_s * c.dt_s
    late = s[s["displacement_mm"] >= 0.02]  # the piston has met the top particle
    assert len(late) > 10
    for disp, top, base in late[["displacement_mm", "top_reaction_N", "base_reaction_N"]].itertuples(
        index=False
    ):
        d = 1.0 - disp
        n, kind = naive_bar_force(d, d, 0.0, 0.0, 0.5, 0.5, m.core_stiffness_MPa_per_mm,
                                  m.binder_E_MPa, 0.0, c.dt_s, 0.0)
        assert kind == 1  # a binder contact: there is no core
        # Newton stops at a relative force error of 1e-4 (compaction.tolerance); the virtual
        # spring adds at most kv * v * dt (its rest length is the step start)
        assert math.isclose(top, n, rel_tol=2e-4, abs_tol=1.01 * virtual_share)
        # the two-body balance: the base carries what the piston pushes
        assert math.isclose(base, top, rel_tol=1e-4, abs_tol=1e-12)
    assert (s["n_core"] == 0).all()
