"""Bad input (issue 2, item 2): exit 2, one line naming the key and the value, no traceback."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from ensemble.cli import main
from ensemble.config import ConfigError, load_config

SMOKE = Path("configs/smoke.toml")

# A valid scene of our own, so that edits to configs/ do not move these cases.
BASE = """
[scene]
name = "base"
width_mm = 20.0
height_mm = 20.0
depth_mm = 20.0

[grading]
diameters_mm = [4.0, 3.0, 2.0]
fractions = [0.3, 0.4, 0.3]

[binder]
thickness_ratio = 0.25

[materials]
core_stiffness_MPa_per_mm = 65.0
hertz_modulus_MPa = 10.0

[packing]
target_porosity = 0.36

[compaction]
displacement_mm = 2.0
"""

# (replacement of a line of smoke.toml or appended text, key named, value shown)
CASES = [
    ("unknown key", ("[packing]", "[packing]\nporosity_target = 0.3"), "packing.porosity_target",
     "0.3"),
    ("unknown section", ("[scene]", "[scenery]\nx = 1\n[scene]"), "scenery", "'x'"),
    ("wrong type", ("width_mm = 20.0", 'width_mm = "wide"'), "scene.width_mm", "'wide'"),
    ("non-positive size", ("width_mm = 20.0", "width_mm = -20.0"), "scene.width_mm", "-20.0"),
    ("non-positive diameter", ("diameters_mm = [4.0, 3.0, 2.0]", "diameters_mm = [4.0, 0.0, 2.0]"),
     "grading.diameters_mm[1]", "0.0"),
    ("non-positive stiffness", ("hertz_modulus_MPa = 10.0", "hertz_modulus_MPa = 0.0"),
     "materials.hertz_modulus_MPa", "0.0"),
    ("negative stiffness", ("core_stiffness_MPa_per_mm = 65.0", "core_stiffness_MPa_per_mm = -1.0"),
     "materials.core_stiffness_MPa_per_mm", "-1.0"),
    ("fractions not summing to 1", ("fractions = [0.3, 0.4, 0.3]", "fractions = [0.3, 0.4, 0.4]"),
     "grading.fractions", "0.4"),
    ("porosity of 1", ("target_porosity = 0.36", "target_porosity = 1.0"),
     "packing.target_porosity", "1.0"),
    ("negative porosity", ("target_porosity = 0.36", "target_porosity = -0.1"),
     "packing.target_porosity", "-0.1"),
    ("box narrower than a particle", ("width_mm = 20.0", "width_mm = 4.5"), "scene.width_mm",
     "4.5"),
    ("broken TOML", ("[grading]", "[grading"), "CONFIG", "bad.toml"),
    ("negative snapshot interval", ("[compaction]", "[output]\nsnapshot_every = -0.01\n[compaction]"),
     "output.snapshot_every", "-0.01"),
    ("infinite snapshot interval", ("[compaction]", "[output]\nsnapshot_every = inf\n[compaction]"),
     "output.snapshot_every", "inf"),
    ("NaN snapshot interval", ("[compaction]", "[output]\nsnapshot_every = nan\n[compaction]"),
     "output.snapshot_every", "nan"),
]


def _write(tmp_path, old_new):
    old, new = old_new
    text = BASE
    assert old in text, old
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def test_base_is_valid(tmp_path):
    path = tmp_path / "base.toml"
    path.write_text(BASE)
    assert load_config(path).scene.name == "base"


@pytest.mark.parametrize("name, edit, key, value", CASES, ids=[c[0] for c in CASES])
def test_bad_config_through_load_config(tmp_path, name, edit, key, value):
    path = _write(tmp_path, edit)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    assert exc.value.key == key
    assert value in str(exc.value)


@pytest.mark.parametrize("command", ["check", "pack"])
@pytest.mark.parametrize("name, edit, key, value", CASES, ids=[c[0] for c in CASES])
def test_bad_config_through_the_cli(tmp_path, command, name, edit, key, value):
    path = _write(tmp_path, edit)
    args = [command, str(path)]
    if command == "pack":
        args += ["--out", str(tmp_path / "p.parquet")]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and key in lines[0] and value in lines[0], res.output
    assert "Traceback" not in res.output
    assert not (tmp_path / "p.parquet").exists()


@pytest.mark.parametrize(
    "override, key",
    [
        ("scene.width_mm=-1", "scene.width_mm"),
        ("grading.fractions=[0.5,0.6,0.1]", "grading.fractions"),
        ("packing.target_porosity=1.5", "packing.target_porosity"),
        ("scene.nonsense=1", "scene.nonsense"),
        ("materials.binder_E_MPa=true", "materials.binder_E_MPa"),
        ("compaction.gravity_ramp_s=-0.5", "compaction.gravity_ramp_s"),
        ("compaction.gravity_ramp_s=nan", "compaction.gravity_ramp_s"),
        ("compaction.krylov_iterations=-1", "compaction.krylov_iterations"),
        ("compaction.krylov_iterations=2.5", "compaction.krylov_iterations"),
        ("compaction.sparse_min_dof=-3", "compaction.sparse_min_dof"),
    ],
)
def test_bad_override_exits_2(override, key):
    res = CliRunner().invoke(main, ["check", str(SMOKE), "--set", override])
    assert res.exit_code == 2 and key in res.output and "Traceback" not in res.output


def test_set_overrides_apply(tmp_path):
    cfg = load_config(SMOKE, {"scene.width_mm": 25.0, "grading.fractions": [0.5, 0.25, 0.25]})
    assert cfg.scene.width_mm == 25.0 and cfg.grading.fractions == (0.5, 0.25, 0.25)
    out = tmp_path / "p.parquet"
    res = CliRunner().invoke(
        main, ["pack", str(SMOKE), "--out", str(out), "--set", "scene.width_mm=25.0"]
    )
    assert res.exit_code == 0, res.output
    import pandas as pd

    df = pd.read_parquet(out)
    assert (df.x_mm + df.r_mm).max() <= 25.0 + 1e-9 and (df.x_mm + df.r_mm).max() > 20.0
