"""The Monte Carlo runner: seeds, determinism across jobs and backends, resuming, sweeps, failures.

The runner's mechanics are tested with :class:`Double`, a cheap deterministic stand-in for
``simulate_realization`` (a function of the seed that produces plausible ``steps`` rows with every
column and fails on demand); the end-to-end tests at the bottom run the real stages on the smoke
scene.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import cloudpickle
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from ensemble.cli import main
from ensemble.config import config_hash, load_config
from ensemble.errors import SimulationError
from ensemble.io import read_metadata
from ensemble.realization import RealizationResult
from ensemble.runner import case_name, plan_cases, realization_seed, run_ensemble
from ensemble.tables import RUNS_COLUMNS, STEPS_COLUMNS, SUMMARY_QUANTITIES

# Loky workers cannot import this test module by name: ship the double by value.
cloudpickle.register_pickle_by_value(sys.modules[__name__])

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.toml"


@dataclass(frozen=True)
class Double:
    """Deterministic stand-in for ``simulate_realization``: steps rows as a function of the seed.

    ``fail_cases`` / ``fail_realizations`` select realizations that fail, by raising
    (``fail_mode="raise"``, like a programming error) or by returning ``status = "failed"``
    (``fail_mode="status"``, like a non-converged step). ``sleep_s`` slows each realization down.
    """

    fail_cases: tuple[str, ...] = ()
    fail_realizations: tuple[int, ...] = ()
    fail_mode: str = "raise"
    sleep_s: float = 0.0

    def __call__(self, cfg, seed, case="", realization=0, progress=False):
        if self.sleep_s:
            time.sleep(self.sleep_s)
        failing = case in self.fail_cases or realization in self.fail_realizations
        if failing and self.fail_mode == "raise":
            raise SimulationError(f"made to fail: case {case!r} realization {realization}")
        rng = np.random.default_rng(seed)
        c = cfg.compaction
        h0 = cfg.scene.height_mm
        dz = c.velocity_mm_s * c.dt_s
        n_steps = int(round(c.displacement_mm / dz))
        every = max(1, int(round(cfg.output.record_every * h0 / dz)))
        step = np.unique(np.r_[np.arange(0, n_steps + 1, every), n_steps])
        disp = step * dz
        degree = disp / h0
        n = len(step)
        n_bars = rng.integers(40, 60, n)
        core_share = np.clip(0.1 + 2.0 * degree + 0.02 * rng.standard_normal(n), 0.0, 0.5)
        binder_share = np.clip(cfg.binder.ratio + 0.02 * rng.standard_normal(n), 0.0, 0.4)
        n_core = np.floor(core_share * n_bars).astype(np.int64)
        n_binder = np.floor(binder_share * n_bars).astype(np.int64)
        n_none = n_bars - n_core - n_binder
        base = 10.0 * degree * (1.0 + 0.1 * rng.random(n))
        wall = 0.4 * base * (1.0 + 0.1 * rng.random(n))
        width, depth = cfg.scene.width_mm, cfg.scene.depth_mm
        v_p = base / (width * depth)
        h_p = wall / ((h0 - disp) * depth)
        with np.errstate(invalid="ignore", divide="ignore"):
            k0 = np.where(v_p > 0, h_p / np.where(v_p > 0, v_p, 1.0), 0.0)
        compactness = 0.7 / (1.0 - degree)
        steps = pd.DataFrame(
            {
                "case": case,
                "realization": realization,
                "step": step.astype(np.int64),
                "time_s": step * c.dt_s,
                "displacement_mm": disp,
                "compaction_degree": degree,
                "compactness": compactness,
                "density_kg_m3": 2300.0 * compactness,
                "porosity": 1.0 - compactness,
                "n_bars": n_bars.astype(np.int64),
                "n_core": n_core,
                "n_binder": n_binder,
                "n_none": n_none,
                "frac_core": n_core / n_bars,
                "frac_binder": n_binder / n_bars,
                "frac_none": n_none / n_bars,
                "base_reaction_N": base,
                "left_wall_reaction_N": wall,
                "right_wall_reaction_N": wall,
                "top_reaction_N": base,
                "left_wall_shear_N": 0.0 * base,
                "right_wall_shear_N": 0.0 * base,
                "base_shear_N": 0.0 * base,
                "piston_shear_N": 0.0 * base,
                "vertical_pressure_MPa": v_p,
                "horizontal_pressure_MPa": h_p,
                "k0": k0,
                "newton_iterations": rng.integers(1, 6, n).astype(np.int64),
                "residual": 1e-6 * rng.random(n),
            }
        )
        run = dict.fromkeys(RUNS_COLUMNS)
        run.update(
            case=case,
            realization=realization,
            seed=int(seed),
            status="ok",
            error="",
            wall_s=0.001,
            steps=n,
            n_particles=int(rng.integers(20, 30)),
            initial_porosity=0.3,
            final_compaction_degree=float(degree[-1]),
            max_residual=float(steps["residual"].max()),
            max_core_overlap_mm=0.0,
            retriangulations=0,
        )
        if failing:  # fail_mode == "status": what simulate_realization returns on a physics failure
            run.update(status="failed", error="SimulationError: made to fail")
            steps = pd.DataFrame()
        return RealizationResult(run=run, steps=steps)


def smoke(realizations: int = 4, **overrides):
    return load_config(SMOKE, {"ensemble.realizations": realizations, **overrides})


SWEEP_2X2 = {
    "sweep.binder.thickness_ratio": [0.25, 0.3],
    "sweep.compaction.dt_s": [1e-3, 5e-4],
}


def tables(out: Path) -> dict[str, pd.DataFrame]:
    """The consolidated tables; ``wall_s`` dropped, the one column that times the run."""
    out = Path(out)
    t = {name: pd.read_parquet(out / f"{name}.parquet") for name in ("runs", "steps", "summary")}
    t["runs"] = t["runs"].drop(columns="wall_s")
    return t


def assert_same_tables(a: Path, b: Path) -> None:
    ta, tb = tables(a), tables(b)
    for name in ta:
        pd.testing.assert_frame_equal(ta[name], tb[name], check_exact=True)
    # Beyond equal values: the same bytes on disk, metadata included.
    for name in ("steps.parquet", "summary.parquet", "config.toml"):
        assert (Path(a) / name).read_bytes() == (Path(b) / name).read_bytes(), name


# ---------------------------------------------------------------------------------------------
# Planning
# ---------------------------------------------------------------------------------------------
def test_case_names():
    assert case_name({}) == ""
    assert case_name({"binder.thickness_ratio": 0.25}) == "binder.thickness_ratio=0.25"
    two = {"binder.thickness_ratio": 0.3, "grading.fractions": [0.5, 0.5]}
    assert case_name(two) == "binder.thickness_ratio=0.3,grading.fractions=[0.5,0.5]"


def test_seed_is_keyed_by_seed_case_realization():
    ss = np.random.SeedSequence(entropy=7, spawn_key=(zlib.crc32(b"a=1"), 3))
    expected = int(ss.generate_state(1, dtype=np.uint64)[0]) >> 1  # halved into an int64
    assert realization_seed(7, "a=1", 3) == expected
    seeds = {realization_seed(s, c, r) for s in (7, 8) for c in ("", "a=1") for r in range(5)}
    assert len(seeds) == 20  # every key gives its own stream
    assert all(0 <= s < 2**63 for s in seeds)


def test_plan_cases_of_a_sweep():
    cases = plan_cases(smoke(**SWEEP_2X2))
    assert [c.name for c in cases] == [
        "binder.thickness_ratio=0.25,compaction.dt_s=0.001",
        "binder.thickness_ratio=0.25,compaction.dt_s=0.0005",
        "binder.thickness_ratio=0.3,compaction.dt_s=0.001",
        "binder.thickness_ratio=0.3,compaction.dt_s=0.0005",
    ]
    assert cases[2].cfg.binder.thickness_ratio == 0.3 and cases[3].cfg.compaction.dt_s == 5e-4
    assert len({c.key for c in cases}) == 4
    assert all(not c.cfg.sweep for c in cases)


# ---------------------------------------------------------------------------------------------
# Tables and determinism
# ---------------------------------------------------------------------------------------------
def test_tables_columns_order_and_metadata(tmp_path):
    cfg = smoke(3)
    res = run_ensemble(cfg, tmp_path, realization_fn=Double())
    t = tables(tmp_path)
    assert list(t["runs"].columns) == [c for c in RUNS_COLUMNS if c != "wall_s"]
    assert list(t["steps"].columns) == STEPS_COLUMNS
    assert list(t["runs"]["realization"]) == [0, 1, 2]
    assert list(t["runs"]["case"]) == ["", "", ""]
    assert list(t["runs"]["seed"]) == [realization_seed(cfg.ensemble.seed, "", r) for r in range(3)]
    for q in SUMMARY_QUANTITIES:
        for s in ("mean", "std", "ci95"):
            assert f"{q}_{s}" in t["summary"]
    assert (t["summary"]["n"] == 3).all()
    assert res.computed == 3 and res.reused == 0 and res.failed.empty
    import ensemble

    for name in ("runs", "steps", "summary"):
        meta = read_metadata(tmp_path / f"{name}.parquet")
        assert meta["version"] == ensemble.__version__
        assert meta["config_hash"] == config_hash(cfg)
        assert meta["seeds"]["seed"] == cfg.ensemble.seed
    assert load_config(tmp_path / "config.toml") == cfg
    assert not (tmp_path / "snapshots.parquet").exists()  # the double gathers none


def test_one_and_two_jobs_give_identical_tables(tmp_path):
    cfg = smoke(5, **{"sweep.binder.thickness_ratio": [0.25, 0.3]})
    run_ensemble(cfg, tmp_path / "one", jobs=1, realization_fn=Double())
    run_ensemble(cfg, tmp_path / "two", jobs=2, realization_fn=Double())
    assert_same_tables(tmp_path / "one", tmp_path / "two")


def test_dask_local_cluster_gives_identical_tables(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    cfg = smoke(4, **{"sweep.binder.thickness_ratio": [0.25, 0.3]})
    run_ensemble(cfg, tmp_path / "loky", jobs=1, realization_fn=Double())
    # In-process workers keep the test light; the address is passed as --scheduler would be.
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        run_ensemble(
            cfg,
            tmp_path / "dask",
            backend="dask",
            scheduler=cluster.scheduler_address,
            realization_fn=Double(),
        )
    assert_same_tables(tmp_path / "loky", tmp_path / "dask")


def test_sweep_2x2_gives_four_cases_with_swept_columns(tmp_path):
    cfg = smoke(2, **SWEEP_2X2)
    run_ensemble(cfg, tmp_path, realization_fn=Double())
    t = tables(tmp_path)
    runs, summary = t["runs"], t["summary"]
    assert runs["case"].nunique() == 4 and len(runs) == 8
    assert summary["case"].nunique() == 4
    for frame in (runs, summary):
        assert {"binder.thickness_ratio", "compaction.dt_s"} <= set(frame.columns)
        pairs = set(zip(frame["binder.thickness_ratio"], frame["compaction.dt_s"], strict=True))
        assert pairs == {(0.25, 1e-3), (0.25, 5e-4), (0.3, 1e-3), (0.3, 5e-4)}
        for case, group in frame.groupby("case"):
            ratio, dt = group[["binder.thickness_ratio", "compaction.dt_s"]].iloc[0]
            assert case == f"binder.thickness_ratio={ratio!r},compaction.dt_s={dt!r}"
    # Sorted by case in grid order, then realization.
    assert list(runs["realization"]) == [0, 1] * 4
    assert list(runs["case"].drop_duplicates()) == [c.name for c in plan_cases(cfg)]


# ---------------------------------------------------------------------------------------------
# Failures
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["raise", "status"])
def test_failed_case_is_recorded_and_the_rest_finish(tmp_path, mode):
    cfg = smoke(3, **{"sweep.binder.thickness_ratio": [0.25, 0.3]})
    bad = "binder.thickness_ratio=0.3"
    res = run_ensemble(
        cfg, tmp_path, jobs=2, realization_fn=Double(fail_cases=(bad,), fail_mode=mode)
    )
    runs = pd.read_parquet(tmp_path / "runs.parquet")
    assert len(runs) == 6
    failed = runs[runs["status"] == "failed"]
    assert set(failed["case"]) == {bad} and len(failed) == 3
    assert failed["error"].str.contains("made to fail").all()
    assert (runs.loc[runs["case"] != bad, "status"] == "ok").all()
    assert list(res.failed["realization"]) == [0, 1, 2]
    summary = pd.read_parquet(tmp_path / "summary.parquet")
    assert set(summary["case"]) == {"binder.thickness_ratio=0.25"} and (summary["n"] == 3).all()


def test_failed_realization_is_not_averaged(tmp_path):
    run_ensemble(smoke(4), tmp_path, realization_fn=Double(fail_realizations=(1,)))
    summary = pd.read_parquet(tmp_path / "summary.parquet")
    assert (summary["n"] == 3).all()
    steps = pd.read_parquet(tmp_path / "steps.parquet")
    assert sorted(steps["realization"].unique()) == [0, 2, 3]


def test_all_failed_still_writes_tables(tmp_path):
    run_ensemble(smoke(2), tmp_path, realization_fn=Double(fail_realizations=(0, 1)))
    assert (pd.read_parquet(tmp_path / "runs.parquet")["status"] == "failed").all()
    steps = pd.read_parquet(tmp_path / "steps.parquet")
    assert steps.empty and list(steps.columns) == STEPS_COLUMNS
    assert pd.read_parquet(tmp_path / "summary.parquet").empty


# ---------------------------------------------------------------------------------------------
# Resuming
# ---------------------------------------------------------------------------------------------
def test_resume_computes_only_the_missing(tmp_path):
    first = run_ensemble(smoke(3), tmp_path / "a", realization_fn=Double())
    assert (first.computed, first.reused) == (3, 0)
    again = run_ensemble(smoke(3), tmp_path / "a", realization_fn=Double())
    assert (again.computed, again.reused) == (0, 3)
    more = run_ensemble(smoke(5), tmp_path / "a", realization_fn=Double())
    assert (more.computed, more.reused) == (2, 3)
    run_ensemble(smoke(5), tmp_path / "b", realization_fn=Double())
    assert_same_tables(tmp_path / "a", tmp_path / "b")
    fresh = run_ensemble(smoke(5), tmp_path / "a", fresh=True, realization_fn=Double())
    assert (fresh.computed, fresh.reused) == (5, 0)


def test_changed_config_does_not_reuse_parts(tmp_path):
    run_ensemble(smoke(2), tmp_path, realization_fn=Double())
    other = run_ensemble(
        smoke(2, **{"binder.thickness_ratio": 0.3}), tmp_path, realization_fn=Double()
    )
    assert (other.computed, other.reused) == (2, 0)
    seeds = run_ensemble(smoke(2, **{"ensemble.seed": 1}), tmp_path, realization_fn=Double())
    assert (seeds.computed, seeds.reused) == (2, 0)


_KILLED_RUN = """
import sys
sys.path.insert(0, {tests!r})
import test_runner
from ensemble.runner import run_ensemble
cfg = test_runner.smoke({n}, **{sweep!r})
run_ensemble(cfg, {out!r}, jobs=2, realization_fn=test_runner.Double(sleep_s=0.25))
"""


def test_sigkill_halfway_then_resume_loses_and_duplicates_nothing(tmp_path):
    n, sweep = 8, {"sweep.binder.thickness_ratio": [0.25, 0.3]}
    out = tmp_path / "killed"
    script = _KILLED_RUN.format(tests=str(ROOT / "tests"), n=n, sweep=sweep, out=str(out))
    proc = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(script)],
        cwd=ROOT,
        start_new_session=True,  # its own process group: the kill takes its pool workers too
        stderr=subprocess.PIPE,
    )
    parts = out / "parts"
    try:
        deadline = time.monotonic() + 120
        while len(list(parts.glob("*/*.run.parquet"))) < 4:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the run made no progress"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    done = len(list(parts.glob("*/*.run.parquet")))
    assert 4 <= done < 2 * n, "killed after the end, not halfway"
    assert not (out / "runs.parquet").exists()

    resumed = run_ensemble(smoke(n, **sweep), out, realization_fn=Double())
    assert resumed.reused == done and resumed.computed == 2 * n - done
    run_ensemble(smoke(n, **sweep), tmp_path / "whole", realization_fn=Double())
    assert_same_tables(out, tmp_path / "whole")
    runs = pd.read_parquet(out / "runs.parquet")
    assert not runs.duplicated(["case", "realization"]).any() and len(runs) == 2 * n


_INTERRUPTED_CLI = """
import functools, sys
sys.path.insert(0, {tests!r})
import test_runner
import ensemble.cli.run as cli_run
from ensemble.runner import run_ensemble
double = test_runner.Double(sleep_s=0.25)
cli_run.run_ensemble = functools.partial(run_ensemble, realization_fn=double)
from ensemble.cli import main
main(["run", {smoke!r}, "--jobs", "2", "--realizations", "12", "--out", {out!r}])
"""


@pytest.mark.slow
def test_ctrl_c_keeps_the_finished_and_says_how_to_resume(tmp_path):
    out = tmp_path / "interrupted"
    script = _INTERRUPTED_CLI.format(tests=str(ROOT / "tests"), smoke=str(SMOKE), out=str(out))
    proc = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(script)],
        cwd=ROOT,
        start_new_session=True,
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while len(list((out / "parts").glob("*/*.run.parquet"))) < 3:
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "the run made no progress"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C sends to the terminal's process group
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "run the same command again" in err
    done = len(list((out / "parts").glob("*/*.run.parquet")))
    assert 3 <= done < 12
    resumed = run_ensemble(smoke(12), out, realization_fn=Double())
    assert (resumed.reused, resumed.computed) == (done, 12 - done)


def test_cli_several_configs_go_to_their_own_directories(tmp_path, monkeypatch):
    import functools
    import shutil

    import ensemble.cli.run as cli_run

    monkeypatch.setattr(
        cli_run, "run_ensemble", functools.partial(run_ensemble, realization_fn=Double())
    )
    for stem in ("a", "b"):
        shutil.copy(SMOKE, tmp_path / f"{stem}.toml")
    args = ["run", str(tmp_path / "a.toml"), str(tmp_path / "b.toml"), "--out", str(tmp_path / "o")]
    r = CliRunner().invoke(main, [*args, "--realizations", "2"])
    assert r.exit_code == 0, r.output
    for stem in ("a", "b"):
        assert len(pd.read_parquet(tmp_path / "o" / stem / "runs.parquet")) == 2


# ---------------------------------------------------------------------------------------------
# Command line (bad input; the real stages are exercised end to end below)
# ---------------------------------------------------------------------------------------------
def test_cli_run_bad_input_exits_2_naming_the_key(tmp_path):
    r = CliRunner().invoke(
        main, ["run", str(SMOKE), "--out", str(tmp_path), "--set", "scene.nope=1"]
    )
    assert r.exit_code == 2 and "scene.nope" in r.output
    r = CliRunner().invoke(main, ["run", str(SMOKE), "--out", str(tmp_path), "--realizations", "0"])
    assert r.exit_code == 2 and "ensemble.realizations" in r.output
    r = CliRunner().invoke(main, ["run", str(tmp_path / "missing.toml")])
    assert r.exit_code == 2 and "missing.toml" in r.output
    r = CliRunner().invoke(main, ["run", str(SMOKE), "--backend", "spark"])
    assert r.exit_code == 2
    assert not list(tmp_path.iterdir())  # nothing written on bad input


def test_cli_run_reports_failures_and_exits_1(tmp_path, monkeypatch):
    import functools

    import ensemble.cli.run as cli_run

    double = Double(fail_realizations=(1,))
    monkeypatch.setattr(
        cli_run, "run_ensemble", functools.partial(run_ensemble, realization_fn=double)
    )
    args = ["run", str(SMOKE), "--out", str(tmp_path), "--realizations", "3", "--jobs", "2"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1, r.output
    assert "realization 1: SimulationError: made to fail" in r.output
    assert "frac_core" in r.output  # the summary table of the two ok ones
    assert len(pd.read_parquet(tmp_path / "runs.parquet")) == 3


def test_cli_report(tmp_path):
    cfg = smoke(3, **{"sweep.binder.thickness_ratio": [0.25, 0.3]})
    run_ensemble(cfg, tmp_path, realization_fn=Double(fail_realizations=(2,), fail_mode="status"))
    r = CliRunner().invoke(main, ["report", str(tmp_path), "--at", "0.05", "--at", "0.1"])
    assert r.exit_code == 0, r.output
    assert "6 realization(s): 4 ok, 2 failed" in r.output
    assert "case binder.thickness_ratio=0.25: 2 ok, 1 failed" in r.output
    assert "p_vert [MPa]" in r.output and " ± " in r.output
    summary = pd.read_parquet(tmp_path / "summary.parquet")
    rows = summary[summary["case"] == "binder.thickness_ratio=0.3"]
    row = rows.iloc[(rows["compaction_degree"] - 0.1).abs().argmin()]  # the --at 0.1 line
    assert f"{row['frac_core_mean']:.3f} ± {row['frac_core_ci95']:.3f}" in r.output
    r = CliRunner().invoke(main, ["report", str(tmp_path / "nothing")])
    assert r.exit_code == 2 and "runs.parquet" in r.output


# ---------------------------------------------------------------------------------------------
# End to end: the real stages on the smoke scene
# ---------------------------------------------------------------------------------------------
def _real_stages():
    pytest.importorskip("ensemble.packing")
    pytest.importorskip("ensemble.compaction")


def _drop_timings(frame: pd.DataFrame) -> pd.DataFrame:
    # wall_s and any other *_wall_s column time the run: the only values allowed to differ.
    return frame.drop(columns=[c for c in frame.columns if c.endswith("wall_s")])


def assert_same_real_tables(a: Path, b: Path) -> None:
    for name in ("runs", "steps", "summary", "snapshots"):
        fa, fb = Path(a) / f"{name}.parquet", Path(b) / f"{name}.parquet"
        assert fa.exists() == fb.exists(), name
        if fa.exists():
            pd.testing.assert_frame_equal(
                _drop_timings(pd.read_parquet(fa)),
                _drop_timings(pd.read_parquet(fb)),
                check_exact=True,
            )
    for name in ("steps.parquet", "summary.parquet", "snapshots.parquet", "config.toml"):
        if (Path(a) / name).exists():
            assert (Path(a) / name).read_bytes() == (Path(b) / name).read_bytes(), name


def test_smoke_real_one_two_jobs_and_dask_identical(tmp_path):
    _real_stages()
    distributed = pytest.importorskip("dask.distributed")
    cfg = smoke(3)
    one = run_ensemble(cfg, tmp_path / "one", jobs=1)
    run_ensemble(cfg, tmp_path / "two", jobs=2)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        run_ensemble(cfg, tmp_path / "dask", backend="dask", scheduler=cluster.scheduler_address)
    assert_same_real_tables(tmp_path / "one", tmp_path / "two")
    assert_same_real_tables(tmp_path / "one", tmp_path / "dask")
    assert len(one.runs) == 3 and one.computed == 3


def test_smoke_real_cli_jobs_2_and_report(tmp_path):
    _real_stages()
    out = tmp_path / "smoke"
    r = CliRunner().invoke(main, ["run", str(SMOKE), "--jobs", "2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "frac_core" in r.output and "4 realization(s): 4 ok, 0 failed" in r.output
    # The CI's own table checks (columns, fractions summing to 1, counts, no NaN).
    check = subprocess.run(
        [sys.executable, str(ROOT / ".ci" / "check_smoke.py"), str(out)],
        capture_output=True,
        text=True,
    )
    assert check.returncode == 0, check.stdout + check.stderr
    runs = pd.read_parquet(out / "runs.parquet")
    assert list(runs["realization"]) == [0, 1, 2, 3] and (runs["case"] == "").all()
    summary = pd.read_parquet(out / "summary.parquet")
    assert (summary["n"] == 4).all()
    cfg = smoke()
    final = cfg.compaction.displacement_mm / cfg.scene.height_mm  # Eq. 14 at the end of the travel
    # The grid is k * record_every up to the final degree, so it ends within one record_every.
    assert final - cfg.output.record_every < summary["compaction_degree"].iloc[-1] <= final + 1e-12
    r = CliRunner().invoke(main, ["report", str(out)])
    assert r.exit_code == 0 and "case (no sweep): 4 ok, 0 failed" in r.output


@pytest.mark.slow
def test_smoke_real_sigkill_and_resume_equals_uninterrupted(tmp_path):
    _real_stages()
    n = 24
    out = tmp_path / "killed"
    cli = "from ensemble.cli import main; main()"  # the `ensemble` console script
    cmd = [sys.executable, "-c", cli, "run", str(SMOKE), "--jobs", "2"]
    cmd += ["--realizations", str(n), "--out", str(out)]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, start_new_session=True, stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL
    )
    try:
        deadline = time.monotonic() + 300
        while len(list((out / "parts").glob("*/*.run.parquet"))) < 3:
            assert proc.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() < deadline
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    done = len(list((out / "parts").glob("*/*.run.parquet")))
    assert 3 <= done < n
    resumed = run_ensemble(smoke(n), out, jobs=2)
    assert (resumed.reused, resumed.computed) == (done, n - done)
    run_ensemble(smoke(n), tmp_path / "whole", jobs=2)
    assert_same_real_tables(out, tmp_path / "whole")
