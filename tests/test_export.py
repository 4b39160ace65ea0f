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
