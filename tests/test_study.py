"""The error-against-run-time study: ladders, error figures, standard errors, recommendation.

The study's bookkeeping is tested with :func:`linear_realization`, a stand-in for
``simulate_realization`` whose curves carry an error exactly proportional to dt plus per-realization
noise drawn from the seed, so every error figure and every standard error is known in closed form.
One small real run on the smoke scene closes the file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from ensemble.cli import main
from ensemble.config import Config, ConfigError, apply_overrides
from ensemble.realization import RealizationResult
from ensemble.runner import realization_seed
from ensemble.study import (
    Tolerance,
    curve_errors,
    dt_dirname,
    dt_ladder,
    run_study,
    size_ladder,
)
from ensemble.tables import RUNS_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.toml"

# The stand-in's scene: compaction to X = 0.3 over T = 0.3 s, so steps = T / dt.
X_FINAL = 0.3
DURATION_S = 0.3
RECORD_EVERY = 0.01
C_BINDER = 1.0  # frac_binder error per second of dt (at the final degree)
C_K0 = 0.5  # k0 error per second of dt (everywhere)
C_PRESSURE = 0.5  # relative pressure error per second of dt
SIGMA_BINDER = 0.02
SIGMA_K0 = 0.01
SIGMA_PRESSURE = 0.01  # relative
P0_MPA = 1e-3
WALL_PER_STEP_S = 1e-3
DTS = [0.1, 0.03, 0.01, 0.003, 0.001]


def noise(seed: int) -> np.ndarray:
    """The three standard normal draws of a realization (binder, k0, pressure)."""
    return np.random.default_rng(seed).standard_normal(3)


def linear_realization(cfg, seed, case="", realization=0, fail_at_dt=None, fail_realization=None):
    """Curves linear in the degree x whose error against dt -> 0 is proportional to dt.

    frac_core = 0.1 x, frac_binder = 0.5 + 0.3 x + C_BINDER dt x / X + SIGMA_BINDER z0,
    frac_none = 1 - the two, k0 = 0.5 + C_K0 dt + SIGMA_K0 z1,
    p = P0 (1 + SIGMA_PRESSURE z2) (x / X) (1 + C_PRESSURE dt). Linear in x, so the reducer's linear
    interpolation onto the record grid is exact at any step count.
    """
    dt = cfg.compaction.dt_s
    cheaper = 1.0
    if cfg.compaction.adaptive:
        # adaptive steps at tolerance tol: the error of fixed steps of tol, a third of the steps
        dt = cfg.compaction.step_tolerance
        cheaper = 3.0
    if fail_at_dt is not None and math.isclose(dt, fail_at_dt) and realization == fail_realization:
        run = dict.fromkeys(RUNS_COLUMNS)
        run.update(case=case, realization=realization, seed=seed, status="failed", error="test")
        run["wall_s"] = 0.0
        return RealizationResult(run=run, steps=pd.DataFrame())
    steps = int(round(DURATION_S / dt / cheaper))
    z = noise(seed)
    k = np.arange(steps + 1)
    x = X_FINAL * k / steps
    frac_core = 0.1 * x
    frac_binder = 0.5 + 0.3 * x + C_BINDER * dt * x / X_FINAL + SIGMA_BINDER * z[0]
    frame = pd.DataFrame(
        {
            "step": k,
            "compaction_degree": x,
            "frac_core": frac_core,
            "frac_binder": frac_binder,
            "frac_none": 1.0 - frac_core - frac_binder,
            "k0": np.full(len(k), 0.5 + C_K0 * dt + SIGMA_K0 * z[1]),
            "vertical_pressure_MPa": P0_MPA
            * (1 + SIGMA_PRESSURE * z[2])
            * (x / X_FINAL)
            * (1 + C_PRESSURE * dt),
            "horizontal_pressure_MPa": 0.0,
            "compactness": 0.6,
            "density_kg_m3": 2000.0,
        }
    )
    run = dict.fromkeys(RUNS_COLUMNS)
    run.update(
        case=case,
        realization=realization,
        seed=seed,
        status="ok",
        error="",
        wall_s=WALL_PER_STEP_S * steps,  # synthetic: a cost proportional to the steps
        steps=steps,
        final_compaction_degree=X_FINAL,
        max_residual=1e-6 * dt,
        max_core_overlap_mm=0.0,
        retriangulations=0,
        dt_s=dt,
    )
    return RealizationResult(run=run, steps=frame)


def failing_realization(cfg, seed, case="", realization=0):
    """Realization 1 fails at the coarsest dt only."""
    return linear_realization(cfg, seed, case, realization, fail_at_dt=DTS[0], fail_realization=1)


def base_config() -> Config:
    return apply_overrides(Config(), {"output.record_every": RECORD_EVERY, "ensemble.seed": 7})


def rms_shape() -> float:
    """sqrt(mean((x / X)^2)) over the record grid 0, 0.01, ..., 0.3: the RMS of an error ∝ x."""
    grid = RECORD_EVERY * np.arange(31)
    return float(np.sqrt(np.mean((grid / X_FINAL) ** 2)))


# ---------------------------------------------------------------------------------------------
# Ladders
# ---------------------------------------------------------------------------------------------
def test_dt_ladder_spans_two_decades_coarsest_first():
    ladder = dt_ladder(2e-3)
    assert ladder == sorted(ladder, reverse=True)
    assert len(ladder) >= 4
    assert ladder[0] / ladder[-1] >= 100
    assert 2e-3 in ladder
    assert 6e-4 in ladder  # 2e-3 * 0.3 rounded to 12 digits, so the directory name is clean
    assert dt_dirname(6e-4) == "dt=0.0006"


def test_size_ladder():
    assert size_ladder(8) == [2, 4, 8]
    assert size_ladder(6) == [2, 4, 6]
    assert size_ladder(2) == [2]
    with pytest.raises(ValueError):
        size_ladder(1)


# ---------------------------------------------------------------------------------------------
# Error figures on hand-made curves
# ---------------------------------------------------------------------------------------------
def _summary(x, **curves):
    frame = {"compaction_degree": np.asarray(x, float)}
    for q, y in curves.items():
        frame[f"{q}_mean"] = np.asarray(y, float)
    return pd.DataFrame(frame)


def test_curve_errors_common_grid_and_k0_where_loaded():
    ref = _summary(
        [0.0, 0.1, 0.2, 0.3],
        frac_core=[0, 0, 0, 0],
        frac_binder=[0.5, 0.5, 0.5, 0.5],
        frac_none=[0.5, 0.5, 0.5, 0.5],
        k0=[0.0, 0.5, 0.5, 0.5],
        vertical_pressure_MPa=[0.0, 0.005, 1.0, 2.0],
    )
    # Shorter: the common grid is 0, 0.1, 0.2, where the reference peak is 1.0. k0 is wild where
    # the reference pressure is below 1 % of that peak (0.01) and off by 0.03 at 0.2.
    other = _summary(
        [0.0, 0.1, 0.2],
        frac_core=[0, 0, 0],
        frac_binder=[0.5, 0.52, 0.46],
        frac_none=[0.5, 0.48, 0.54],
        k0=[5.0, 3.0, 0.53],
        vertical_pressure_MPa=[0.0, 0.05, 1.2],
    )
    e = curve_errors(ref, other)
    assert e["degree_max"] == pytest.approx(0.2)
    assert e["frac_core_err_max"] == 0.0
    assert e["frac_binder_err_max"] == pytest.approx(0.04)
    assert e["frac_binder_err_rms"] == pytest.approx(math.sqrt((0.02**2 + 0.04**2) / 3))
    assert e["k0_err_max"] == pytest.approx(0.03)  # only the loaded point 0.2 counts
    assert e["k0_err_rms"] == pytest.approx(0.03)
    # Relative to the reference peak over the common grid, 1.0: |0.05 - 0.005| and |1.2 - 1.0|.
    assert e["vertical_pressure_rel_err_max"] == pytest.approx(0.2)
    assert e["vertical_pressure_rel_err_rms"] == pytest.approx(math.sqrt((0.045**2 + 0.2**2) / 3))


# ---------------------------------------------------------------------------------------------
# The study on the stand-in
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def linear_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    result = run_study(
        base_config(),
        out,
        dts=DTS,
        sizes=[2, 4, 8],
        realization_fn=linear_realization,
        plot=True,
    )
    return out, result


def test_study_table_error_figures_are_the_analytic_ones(linear_study):
    out, result = linear_study
    study = pd.read_parquet(out / "study.parquet")
    assert list(study["dt_s"]) == DTS  # coarsest first
    ref_dt = DTS[-1]
    assert study["reference"].tolist() == [False] * 4 + [True]
    for _, row in study.iterrows():
        dt = row["dt_s"]
        steps = round(DURATION_S / dt)
        assert row["steps"] == steps
        assert row["realizations"] == row["ok"] == row["compared"] == 8
        # Synthetic wall time: exactly proportional to the steps.
        assert row["wall_per_realization_s"] == pytest.approx(WALL_PER_STEP_S * steps)
        assert row["wall_s"] == pytest.approx(8 * WALL_PER_STEP_S * steps)
        # The noise is the same at every dt (same seeds): it cancels in the paired difference, so
        # the error is the dt term alone; 1e-12 absorbs float rounding of the means.
        binder = C_BINDER * (dt - ref_dt)
        assert row["frac_binder_err_max"] == pytest.approx(binder, abs=1e-12)
        assert row["frac_binder_err_rms"] == pytest.approx(binder * rms_shape(), abs=1e-12)
        assert row["frac_none_err_max"] == pytest.approx(binder, abs=1e-12)
        assert row["frac_core_err_max"] == pytest.approx(0.0, abs=1e-12)
        assert row["k0_err_max"] == pytest.approx(C_K0 * (dt - ref_dt), abs=1e-12)
        assert row["k0_err_rms"] == pytest.approx(C_K0 * (dt - ref_dt), abs=1e-12)
        rel = C_PRESSURE * (dt - ref_dt) / (1 + C_PRESSURE * ref_dt)
        assert row["vertical_pressure_rel_err_max"] == pytest.approx(rel, abs=1e-12)
        assert row["vertical_pressure_rel_err_rms"] == pytest.approx(rel * rms_shape(), abs=1e-12)
        assert row["max_residual"] == pytest.approx(1e-6 * dt)
        assert row["degree_max"] == pytest.approx(X_FINAL)
    # The error falls with dt while the run time rises.
    assert study["frac_binder_err_max"].is_monotonic_decreasing
    assert study["wall_per_realization_s"].is_monotonic_increasing
    # Binder error 0.099, 0.029, 0.009, 0.002: within 0.01 from dt = 0.01 down, not above.
    assert study["within_tolerance"].tolist() == [False, False, True, True, False]


def expected_standard_errors(n: int, dt: float) -> dict[str, float]:
    """sem of the stand-in's means at the final degree over realizations 0..n-1, from the seeds."""
    z = np.array([noise(realization_seed(7, "", r)) for r in range(n)])
    p = P0_MPA * (1 + SIGMA_PRESSURE * z[:, 2]) * (1 + C_PRESSURE * dt)
    return {
        "frac_binder": SIGMA_BINDER * z[:, 0].std(ddof=1) / math.sqrt(n),
        "frac_none": SIGMA_BINDER * z[:, 0].std(ddof=1) / math.sqrt(n),
        "frac_core": 0.0,
        "k0": SIGMA_K0 * z[:, 1].std(ddof=1) / math.sqrt(n),
        "vertical_pressure_MPa": p.std(ddof=1) / math.sqrt(n) / abs(p.mean()),
    }


def test_standard_error_against_n_from_the_seeds(linear_study):
    out, result = linear_study
    ens = pd.read_parquet(out / "study_ensemble.parquet")
    assert sorted(ens["n"].unique()) == [2, 4, 8]
    assert (ens["dt_s"] == DTS[-1]).all()  # the finest by default
    for n in (2, 4, 8):
        want = expected_standard_errors(n, DTS[-1])
        rows = ens[ens["n"] == n].set_index("quantity")
        for q, sem in want.items():
            got = rows.loc[q, "sem_rel" if q == "vertical_pressure_MPa" else "sem"]
            assert got == pytest.approx(sem, rel=1e-9, abs=1e-15)
        # ci95 is the Student-t half-width of the same mean.
        from scipy import stats

        t = stats.t.ppf(0.975, n - 1)
        assert rows.loc["k0", "ci95"] == pytest.approx(t * rows.loc["k0", "sem"], rel=1e-9)


def test_recommendation_is_the_cheapest_within_tolerance(linear_study):
    out, result = linear_study
    (rec,) = result.recommendations
    assert rec.dt_s == 0.01
    # The smallest n of the ladder whose every standard error is within the tolerance.
    wanted_n = None
    for n in (2, 4, 8):
        sem = expected_standard_errors(n, DTS[-1])
        if all(v <= 0.01 for v in sem.values()):
            wanted_n = n
            break
    assert wanted_n is not None, "the stand-in's noise should be small enough for n <= 8"
    assert rec.n == wanted_n
    assert rec.wall_s_estimate == pytest.approx(WALL_PER_STEP_S * 30 * wanted_n)
    stored = json.loads((out / "recommendation.json").read_text())
    assert stored["recommendations"][0]["dt_s"] == 0.01
    assert stored["recommendations"][0]["n"] == wanted_n
    study = pd.read_parquet(out / "study.parquet")
    assert study.loc[study["recommended"], "dt_s"].tolist() == [0.01]
    text = (out / "study.txt").read_text()
    assert "dt = 0.01 s" in text and f"n = {wanted_n} realizations" in text
    assert (out / "study.png").stat().st_size > 0
    for dt in DTS:
        assert (out / dt_dirname(dt) / "runs.parquet").exists()


def test_adaptive_tolerances_sit_beside_the_ladder_and_the_cheaper_kind_is_recommended(tmp_path):
    """The stand-in's adaptive steps at tolerance tol have the error of fixed steps of tol at a
    third of their steps: tol = 0.01 (10 steps, binder error 0.009) beats the coarsest fixed dt
    within tolerance, 0.01 (30 steps); tol = 0.03 (error 0.029) is not within."""
    result = run_study(
        base_config(), tmp_path, dts=DTS, tolerances=[0.03, 0.01], sizes=[2, 4],
        realization_fn=linear_realization, plot=True,
    )  # fmt: skip
    study = pd.read_parquet(tmp_path / "study.parquet")
    assert study["mode"].tolist() == ["fixed"] * 5 + ["adaptive"] * 2
    ad = study[study["mode"] == "adaptive"].set_index("step_tolerance")
    assert (ad["dt_s"] == DTS[-1]).all()  # each from dt_s = the reference's dt
    for tol in (0.03, 0.01):
        assert ad.loc[tol, "steps"] == round(DURATION_S / tol / 3)
        assert ad.loc[tol, "frac_binder_err_max"] == pytest.approx(C_BINDER * (tol - DTS[-1]), abs=1e-12)
    assert ad["within_tolerance"].tolist() == [False, True]
    (rec,) = result.recommendations
    assert rec.mode == "adaptive" and rec.step_tolerance == 0.01 and rec.dt_s == DTS[-1]
    assert study.loc[study["recommended"], "step_tolerance"].tolist() == [0.01]
    text = (tmp_path / "study.txt").read_text()
    assert "tol=0.01" in text and "compaction.step_tolerance = 0.01" in text
    assert (tmp_path / "adaptive tol=0.01" / "runs.parquet").exists()
    assert (tmp_path / "study.png").stat().st_size > 0


def test_none_qualifies_is_said_and_the_study_resumes(linear_study):
    out, _ = linear_study
    strict = Tolerance(share=1e-4, pressure_rel=1e-4)
    result = run_study(
        base_config(),
        out,
        dts=DTS,
        sizes=[2, 4, 8],
        tolerance=strict,
        realization_fn=linear_realization,
        plot=False,
    )
    assert all(r.computed == 0 for r in result.ensembles.values())  # every part reused
    (rec,) = result.recommendations
    assert rec.dt_s is None and rec.n is None
    assert "no dt coarser than the reference" in rec.text
    # the stand-in's noise is the same at every dt (same seeds): the paired standard error is
    # round-off, every excess is resolved, and finer rungs are the advice
    assert (result.study.loc[~result.study["reference"], "frac_binder_err_se"] < 1e-12).all()
    assert "each by more than 2 paired standard errors; refine the ladder" in rec.text
    assert "no n up to 8" in rec.text
    # The 1/sqrt(n) estimate from n = 8: the worst (std / tol)^2.
    sem8 = expected_standard_errors(8, DTS[-1])
    worst = max(sem8.values()) * math.sqrt(8)
    assert rec.n_estimate == math.ceil((worst / 1e-4) ** 2)
    assert not result.study["within_tolerance"].any()


def test_a_failed_realization_is_left_out_of_every_rung(tmp_path):
    result = run_study(
        base_config(),
        tmp_path,
        dts=[DTS[0], DTS[-1]],
        sizes=[2, 3],
        realization_fn=failing_realization,
        plot=False,
    )
    study = result.study
    assert study["ok"].tolist() == [2, 3]
    assert study["compared"].tolist() == [2, 2]  # paired: realizations 0 and 2 only
    binder = C_BINDER * (DTS[0] - DTS[-1])
    assert study["frac_binder_err_max"].iloc[0] == pytest.approx(binder, abs=1e-12)


def test_bad_ladders_are_config_errors(tmp_path):
    cfg = base_config()
    with pytest.raises(ConfigError, match="dts"):
        run_study(cfg, tmp_path, dts=[1e-3], realization_fn=linear_realization)
    with pytest.raises(ConfigError, match="sizes"):
        run_study(cfg, tmp_path, dts=DTS[:2], sizes=[1, 2], realization_fn=linear_realization)
    with pytest.raises(ConfigError, match="ensemble_dt_s"):
        run_study(cfg, tmp_path, dts=DTS[:2], ensemble_dt_s=0.5, realization_fn=linear_realization)


def test_cli_bad_input_exits_2(tmp_path):
    runner = CliRunner()
    res = runner.invoke(main, ["study", str(SMOKE), "--dts", "1e-3,abc", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "--dts" in res.output
    res = runner.invoke(main, ["study", str(SMOKE), "--dts", "1e-3", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "dts" in res.output
    res = runner.invoke(main, ["study", str(SMOKE), "--sizes", "2.5", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "--sizes" in res.output


# ---------------------------------------------------------------------------------------------
# The real stages
# ---------------------------------------------------------------------------------------------
def test_smoke_study_two_dts_two_realizations(tmp_path):
    runner = CliRunner()
    args = ["study", str(SMOKE), "--dts", "4e-3,2e-3", "--sizes", "2", "--out", str(tmp_path)]
    res = runner.invoke(main, args)
    assert res.exit_code == 0, res.output
    study = pd.read_parquet(tmp_path / "study.parquet")
    assert study["dt_s"].tolist() == [4e-3, 2e-3]
    # 6 mm at 30 mm/s: 0.2 s of piston travel, 50 and 100 steps.
    assert study["steps"].tolist() == [50, 100]
    coarse = study.iloc[0]
    for col in ("frac_binder_err_max", "k0_err_max", "vertical_pressure_rel_err_max"):
        assert np.isfinite(coarse[col]) and coarse[col] >= 0
    assert study["realizations"].tolist() == [2, 2]
    ens = pd.read_parquet(tmp_path / "study_ensemble.parquet")
    assert set(ens["n"]) == {2}
    assert (tmp_path / "study.png").stat().st_size > 0
    assert "Recommendation:" in res.output


def all_fail_coarsest(cfg, seed, case="", realization=0):
    """Every realization fails at the coarsest dt."""
    if math.isclose(cfg.compaction.dt_s, DTS[0]):
        return linear_realization(cfg, seed, case, realization, DTS[0], realization)
    return linear_realization(cfg, seed, case, realization)


def test_a_rung_with_no_ok_realization_has_no_error_and_leaves_the_others_compared(tmp_path):
    result = run_study(
        base_config(),
        tmp_path,
        dts=[DTS[0], DTS[2], DTS[-1]],
        sizes=[2],
        realization_fn=all_fail_coarsest,
        plot=True,  # the plot copes with NaN rows
    )
    study = result.study
    assert study["ok"].tolist() == [0, 2, 2]
    # the failed rung is left out of the pairing, so the other two stay compared
    assert study["compared"].tolist() == [0, 2, 2]
    assert math.isnan(study["frac_binder_err_max"].iloc[0])
    # the binder share's error is C_BINDER (dt - dt_ref) at the final degree, exactly (linear curves)
    assert study["frac_binder_err_max"].iloc[1] == pytest.approx(C_BINDER * (DTS[2] - DTS[-1]))
    assert not study["within_tolerance"].iloc[0]
    (rec,) = result.recommendations
    assert rec.dt_s == DTS[2]  # as in the full ladder: 0.01 is within tolerance
    assert len(result.ensemble)  # the finest rung still gives standard errors


def test_sweep_cases_are_studied_apart(tmp_path):
    cfg = base_config()
    cfg = cfg.replace(sweep={"binder.thickness_ratio": [0.2, 0.3]})
    result = run_study(
        cfg, tmp_path, dts=DTS[1:4], sizes=[2], realization_fn=linear_realization, plot=True
    )
    study = result.study
    cases = ["binder.thickness_ratio=0.2", "binder.thickness_ratio=0.3"]
    assert list(dict.fromkeys(study["case"])) == cases
    for case in cases:
        rows = study[study["case"] == case]
        want = [C_BINDER * (dt - DTS[3]) for dt in DTS[1:4]]
        assert rows["frac_binder_err_max"].tolist() == pytest.approx(want, abs=1e-12)
    assert [r.case for r in result.recommendations] == cases
    assert set(result.ensemble["case"]) == set(cases)


def test_a_sweep_over_dt_is_refused(tmp_path):
    cfg = base_config().replace(sweep={"compaction.dt_s": [1e-3, 2e-3]})
    with pytest.raises(ConfigError, match="sweep"):
        run_study(cfg, tmp_path, realization_fn=linear_realization)


def test_ensemble_dt_picks_the_rung_of_the_standard_error(tmp_path):
    result = run_study(
        base_config(),
        tmp_path,
        dts=DTS[2:],
        sizes=[2, 4],
        ensemble_dt_s=DTS[2],
        realization_fn=linear_realization,
        plot=False,
    )
    assert (result.ensemble["dt_s"] == DTS[2]).all()
    rows = result.ensemble[(result.ensemble["n"] == 4)].set_index("quantity")
    want = expected_standard_errors(4, DTS[2])
    assert rows.loc["vertical_pressure_MPa", "sem_rel"] == pytest.approx(
        want["vertical_pressure_MPa"], rel=1e-9
    )


SIGMA_PATH = 0.05  # the binder share's noise that differs from dt to dt (a solver path's)


def path_noise_realization(cfg, seed, case="", realization=0):
    """The stand-in with a noise on the binder share drawn from (seed, dt): what a change of the
    solver's path does to a realization (docs/performance.md), which the pairing does not cancel."""
    res = linear_realization(cfg, seed, case, realization)
    z = np.random.default_rng([seed, int(round(1e6 * cfg.compaction.dt_s))]).standard_normal()
    res.steps["frac_binder"] += SIGMA_PATH * z
    res.steps["frac_none"] -= SIGMA_PATH * z
    return res


def test_an_excess_within_its_paired_noise_asks_for_realizations_not_finer_rungs(tmp_path):
    """With a path noise of 0.05 on the binder share and 8 realizations, the paired standard error
    of a rung's binder error is 0.05 std(z_dt - z_ref) / sqrt(8) (exact from the seeds; the noise
    is constant along the curve, so it is the same at every grid point). The rungs whose excess
    over the 0.01 tolerance is within two of those are said to be unresolved, with the n that
    would resolve them, instead of the advice to refine the ladder."""
    result = run_study(base_config(), tmp_path, dts=DTS, sizes=[8],
                       realization_fn=path_noise_realization, plot=False)  # fmt: skip
    study = result.study.set_index("dt_s")
    seeds = [realization_seed(7, "", r) for r in range(8)]

    def z(dt):
        return np.array([np.random.default_rng([sd, int(round(1e6 * dt))]).standard_normal() for sd in seeds])

    for dt in DTS[:-1]:
        want = SIGMA_PATH * (z(dt) - z(DTS[-1])).std(ddof=1) / math.sqrt(8)
        assert study.loc[dt, "frac_binder_err_se"] == pytest.approx(want, rel=1e-9)
    (rec,) = result.recommendations
    assert rec.dt_s is None
    assert "paired standard errors: 8 realizations do not tell" in rec.text
    assert "refine the ladder" not in rec.text
