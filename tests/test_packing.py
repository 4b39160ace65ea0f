"""Stage 1 end to end (docs/model.md, Stage 1): determinism, targets, invariants, the CLI."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from ensemble.cli import main
from ensemble.config import ConfigError, apply_overrides, load_config
from ensemble.packing import number_probabilities, pack, sphericity_target
from ensemble.particles import Packing
from ensemble.realization import make_rng
from ensemble.runner import realization_seed
from tests import naive as nv

SMOKE = "configs/smoke.toml"
SECTION4 = "configs/paper-section4.toml"


@pytest.fixture(scope="module")
def smoke():
    return load_config(SMOKE)


def _check_invariants(pk: Packing):
    x, y, r, rc = pk.x_mm, pk.y_mm, pk.r_mm, pk.r_core_mm
    hertz = pk.info["max_hertz_overlap_mm"]
    # inside the box (trimming by the top): rounding only
    assert np.all(x - r >= -1e-9) and np.all(x + r <= pk.width_mm + 1e-9)
    assert np.all(y - r >= -1e-9) and np.all(y + r <= pk.height_mm + 1e-9)
    # cores never overlap, but for bare cores (r == r_core) the Hertz overlap is a core overlap
    bare = np.array_equal(r, rc)
    assert nv.naive_core_overlap(x, y, rc) <= (hertz * (1 + 1e-6) + 1e-9 if bare else 0.0)
    # overlaps are the self-weight Hertz ones only (Eq. 1): bounded by the largest of them
    worst = max((o for *_, o in nv.naive_overlaps(x, y, r)), default=0.0)
    assert worst <= hertz * (1 + 1e-6) + 1e-9
    # every disk rests on the floor, a wall or compressive contacts (checked with scipy's NNLS)
    assert all(nv.naive_stable(i, x, y, r, pk.width_mm) for i in range(len(x)))


def test_same_seed_same_packing_and_different_seeds_differ(smoke):
    a = pack(smoke, np.random.default_rng(1))
    b = pack(smoke, np.random.default_rng(1))
    c = pack(smoke, np.random.default_rng(2))
    pd.testing.assert_frame_equal(a.to_frame(), b.to_frame())
    assert not (len(a) == len(c) and np.allclose(a.x_mm, c.x_mm))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_smoke_meets_target_and_invariants(smoke, seed):
    pk = pack(smoke, np.random.default_rng(seed))
    # the correction stops within half the smallest disk's area of the target (a 2 mm core:
    # pi 1.25^2 / 400 / 2 = 0.006); 0.01 is the issue's check
    assert abs(pk.info["porosity"] - smoke.packing.target_porosity) <= 0.01
    _check_invariants(pk)
    # porosity as defined: void fraction of the box w.r.t. sum(pi Rp^2)
    assert pk.info["porosity"] == pytest.approx(1 - np.sum(np.pi * pk.r_mm**2) / 400.0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(5))
def test_section4_as_the_issue_checks(seed):
    cfg = load_config(SECTION4)
    pk = pack(cfg, np.random.default_rng(seed))
    assert abs(pk.info["porosity"] - 0.265) <= 0.01
    for d, f in pk.info["grading_asked"].items():
        assert abs(pk.info["grading_reached"][d] - f) <= 0.05
    _check_invariants(pk)



def test_section4_seed_16_has_no_coincident_particles():
    """Regression: realization 16 of paper-section4 packed two particles at the same centre.

    A disk rolled to a bigger disk's equator exactly on top of a small disk (radii 1:3) and the
    fall from there skipped that disk as "level with the start", landing through it on the floor.
    """
    cfg = load_config(SECTION4)
    pk = pack(cfg, make_rng(realization_seed(cfg.ensemble.seed, "", 16)))
    _check_invariants(pk)


def test_section4_seed_95_sink_stops_at_a_disk_it_does_not_rest_on():
    """Regression: realization 95 of paper-section4 had a pair overlapping 0.0159 mm > 0.0149 mm.

    A disk resting on the right wall and one disk sank (Eq. 1) by 0.020 mm straight down and went
    0.016 mm into a third disk that was 0.0037 mm below it but not a support; the sink now stops
    where it meets that disk.
    """
    cfg = load_config(SECTION4)
    pk = pack(cfg, make_rng(realization_seed(cfg.ensemble.seed, "", 95)))
    _check_invariants(pk)  # brute-force overlaps (tests/naive.py) <= max_hertz_overlap_mm


@pytest.mark.parametrize("path", [SECTION4, SMOKE])
def test_seed_sweep_overlaps_are_hertz_only(path):
    """60 realization seeds (12 of the first 400 of section 4 had coincident centres before)."""
    cfg = load_config(path)
    for i in range(60):
        pk = pack(cfg, make_rng(realization_seed(cfg.ensemble.seed, "", i)))
        x, y, r, rc = pk.x_mm, pk.y_mm, pk.r_mm, pk.r_core_mm
        worst = max((o for *_, o in nv.naive_overlaps(x, y, r)), default=0.0)
        # Eq. 1 overlaps only; the relative 1e-6 and 1e-9 mm are round-off of the sink solve
        assert worst <= pk.info["max_hertz_overlap_mm"] * (1 + 1e-6) + 1e-9, i
        assert nv.naive_core_overlap(x, y, rc) <= 0.0, i  # binder 1/6 of Ric >> Hertz overlap


def test_no_target_keeps_the_fall_and_removes_nothing(smoke):
    cfg = apply_overrides(smoke, {})
    cfg = cfg.replace(packing=type(cfg.packing)(target_porosity=None))
    pk = pack(cfg, np.random.default_rng(3))
    assert pk.info["n_removed"] == 0 and pk.info["target_porosity"] is None
    assert pk.info["porosity"] == pytest.approx(pk.info["porosity_fall"])


def test_unreachable_target_raises_config_error(smoke):
    cfg = apply_overrides(smoke, {"packing.target_porosity": 0.05})
    with pytest.raises(ConfigError) as exc:
        pack(cfg, np.random.default_rng(0))
    assert exc.value.key == "packing.target_porosity" and "cannot be reached" in str(exc.value)
    cfg = apply_overrides(smoke, {"packing.target_porosity": 0.95})
    with pytest.raises(ConfigError, match="cannot be reached"):
        pack(cfg, np.random.default_rng(0))


def test_bare_cores_pack(smoke):
    cfg = apply_overrides(smoke, {"binder.thickness_ratio": 0.0})
    pk = pack(cfg, np.random.default_rng(0))
    assert np.array_equal(pk.r_mm, pk.r_core_mm)
    _check_invariants(pk)


def test_sphericity_raises_the_target(smoke):
    assert sphericity_target(0.3, 1.0) == pytest.approx(0.3)
    assert sphericity_target(0.3, 0.8) > 0.3
    cfg = apply_overrides(smoke, {"packing.sphericity": 0.9})
    pk = pack(cfg, np.random.default_rng(0))
    asked = smoke.packing.target_porosity
    assert pk.info["target_porosity"] == pytest.approx(sphericity_target(asked, 0.9))
    assert abs(pk.info["porosity"] - pk.info["target_porosity"]) <= 0.01


def test_number_probabilities_give_area_fractions():
    d = np.array([10.0, 5.0])
    p = number_probabilities(d, [0.5, 0.5])
    area = p * d**2
    assert area / area.sum() == pytest.approx([0.5, 0.5])


def test_frame_round_trip(smoke):
    pk = pack(smoke, np.random.default_rng(0))
    df = pk.to_frame()
    assert list(df.columns) == ["particle", "x_mm", "y_mm", "r_core_mm", "r_mm"]
    back = Packing.from_frame(df.sample(frac=1.0, random_state=0), pk.width_mm, pk.height_mm)
    assert np.array_equal(back.x_mm, pk.x_mm) and np.array_equal(back.r_mm, pk.r_mm)


def test_cli_pack_writes_the_table(tmp_path):
    out = tmp_path / "p.parquet"
    res = CliRunner().invoke(main, ["pack", SMOKE, "--seed", "4", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "porosity" in res.output and "asked" in res.output
    df = pd.read_parquet(out)
    ref = pack(load_config(SMOKE), __import__("ensemble.realization").realization.make_rng(4))
    pd.testing.assert_frame_equal(df, ref.to_frame())
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_cli_pack_unreachable_exits_2_and_keeps_old_file(tmp_path):
    out = tmp_path / "p.parquet"
    out.write_bytes(b"old")
    res = CliRunner().invoke(
        main, ["pack", SMOKE, "--out", str(out), "--set", "packing.target_porosity=0.05"]
    )
    assert res.exit_code == 2
    assert "packing.target_porosity" in res.output and "Traceback" not in res.output
    assert out.read_bytes() == b"old"


def test_a_stuck_porosity_correction_is_redone_with_a_new_fall():
    """Smoke scene at porosity 0.5, realization 3 of the ensemble: its first fall cannot reach the
    target (no particle left whose removal keeps the others stable); the next fall of the same
    generator does. With packing.max_falls = 1 the realization stops with a ConfigError naming the
    key. A realization whose first fall reaches the target is unchanged (falls = 1)."""
    from ensemble.runner import realization_seed

    cfg = load_config(SMOKE, {"packing.target_porosity": 0.5})
    seed = realization_seed(cfg.ensemble.seed, "", 3)
    p = pack(cfg, make_rng(seed))
    assert p.info["falls"] > 1
    assert abs(p.info["porosity"] - 0.5) <= 0.005  # POROSITY_TOLERANCE of step 8 (ensemble.packing)
    once = load_config(SMOKE, {"packing.target_porosity": 0.5, "packing.max_falls": 1})
    with pytest.raises(ConfigError, match="packing.target_porosity.*packing.max_falls"):
        pack(once, make_rng(seed))
    first = pack(cfg, make_rng(realization_seed(cfg.ensemble.seed, "", 0)))
    again = pack(once, make_rng(realization_seed(cfg.ensemble.seed, "", 0)))
    assert first.info["falls"] == 1 and np.array_equal(first.x_mm, again.x_mm)
