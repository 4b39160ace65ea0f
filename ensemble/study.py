"""Error against run time: the scene at a ladder of time steps and ensemble sizes (docs/performance.md).

The study runs the same scene, with the same ``ensemble.seed``, at every time step of a ladder, each
as an ordinary ensemble (:func:`ensemble.runner.run_ensemble`) in ``DIR/dt=<value>/``, so a study
that is stopped resumes where it was and a ladder that is extended reuses the rungs it has. The
seed of realization ``r`` depends on (seed, case, realization) only, so realization ``r`` falls into
the same packing at every dt (stage 1 does not depend on dt): the comparison is paired and what
differs between rungs is the time discretisation of stage 2 alone.

Definitions (also in docs/performance.md, "Studies")
    *Mean curves.* At every dt the mean of each quantity is taken over the realizations that are
    ``ok`` at **every** dt of the ladder (paired; a dt at which all of them failed is left out of the
    pairing and reported without errors), on the record grid ``0, record_every, ...`` of
    :mod:`ensemble.reducer`. The finest dt is the reference.
    *Common grid.* The reference grid points that the curve at that dt also covers.
    *Shares and k0* (``frac_core``, ``frac_binder``, ``frac_none``, ``k0``): absolute error
    ``e(x) = |q_dt(x) - q_ref(x)|``; ``<q>_err_max = max e`` and ``<q>_err_rms = sqrt(mean e^2)``
    over the common grid. k0 is a ratio of pressures (Fig. 13) and is 0 or noise while the piston
    barely touches the packing, so its error is taken only where the reference vertical pressure
    is at least :attr:`Tolerance.pressure_floor` (1 %) of its peak.
    *Vertical pressure*: relative to the peak of the reference curve,
    ``e(x) = |p_dt(x) - p_ref(x)| / max |p_ref|`` (``vertical_pressure_rel_err_max`` / ``_rms``).
    A pointwise relative error would divide by ~0 before the piston meets the packing; the peak
    is where the pressure is known best and the scale a user reads the curve at.
    *Paired standard error* (``<q>_err_se``, ``vertical_pressure_rel_err_se``): at the grid point
    of each largest error, ``std_r(q_dt,r - q_ref,r) / sqrt(n)`` over the realizations compared
    (:func:`paired_sems`): any change of the solver's path moves a realization by a few %, so an
    error is only resolved against the tolerance when it is more than ``RESOLVED_SE`` (2) of these
    from it.
    *Within tolerance* (``within_tolerance``): every ``*_err_max`` of the shares and k0 at most
    :attr:`Tolerance.share` (0.01) and ``vertical_pressure_rel_err_max`` at most
    :attr:`Tolerance.pressure_rel` (1 %), and the same for every finer dt of the ladder (so one
    lucky coarse rung does not count). The reference itself has error 0 by construction and is not
    evidence: it never qualifies.
    *Standard error against n* (``study_ensemble.parquet``, one row per case, n and quantity): at
    the chosen dt (the finest by default), the first ``n`` ok realizations (nested subsets) for
    ``n = 2, 4, 8, ...`` and the largest; at the last grid point (the final compaction degree)
    ``sem = std / sqrt(n)`` (ddof = 1) and ``ci95 = t(0.975, n - 1) sem`` from
    :func:`ensemble.reducer.reduce_steps`. ``sem`` within tolerance: at most ``share`` for the
    shares and k0, at most ``pressure_rel |mean|`` for the pressure (``sem_rel``).
    *Recommendation*: the largest dt within tolerance and the smallest n whose standard errors are
    within tolerance, with their cost ``wall_per_realization_s(dt) n``. When no rung is within, it
    says whether some rung's excess is unresolved (all within ``RESOLVED_SE`` paired standard
    errors: more realizations would tell, about ``n (2 se / excess)^2``) or every rung is resolved
    outside (then finer rungs are the advice); when no n of the ladder
    qualifies, ``n_estimate = ceil(max_q (std_q / tol_q)^2)`` from the largest n (the 1/sqrt(n)
    law, an extrapolation).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ensemble import io
from ensemble.config import Config, ConfigError, apply_overrides
from ensemble.realization import simulate_realization
from ensemble.reducer import realization_curves, reduce_steps
from ensemble.runner import EnsembleResult, plan_cases, run_ensemble
from ensemble.tables import (
    PRESSURE_QUANTITY,
    SE_QUANTITIES,
    SHARE_QUANTITIES,
    STUDY_ZERO,
    rung_label,
)
from ensemble.tables import STUDY_SHORT_NAMES as _SHORT

__all__ = [
    "DT_FACTORS",
    "SHARE_QUANTITIES",
    "PRESSURE_QUANTITY",
    "SE_QUANTITIES",
    "Tolerance",
    "Recommendation",
    "StudyResult",
    "dt_ladder",
    "size_ladder",
    "dt_dirname",
    "curve_errors",
    "error_table",
    "standard_error_table",
    "recommend",
    "run_study",
    "format_study",
]

# The default ladder: the config's dt times these (2.5 decades; the last, finest, is the reference).
DT_FACTORS = (10.0, 3.0, 1.0, 0.3, 0.1, 0.03)
_ERROR_COLUMNS = [
    *(f"{q}_err_{s}" for q in SHARE_QUANTITIES for s in ("max", "rms", "se")),
    "vertical_pressure_rel_err_max",
    "vertical_pressure_rel_err_rms",
    "vertical_pressure_rel_err_se",
]
# a rung's excess over the tolerance is resolved when it is more than this many paired standard
# errors (recommend: below it, more realizations, not finer rungs, are what would tell)
RESOLVED_SE = 2.0


@dataclass(frozen=True)
class Tolerance:
    """What "within 1 % of the finest" means (module docstring).

    share : float
        Largest absolute error (and standard error) of a contact share or of k0.
    pressure_rel : float
        Largest error (and standard error) of the vertical pressure relative to its peak (mean).
    pressure_floor : float
        k0 is compared where the reference vertical pressure is at least this share of its peak.
    """

    share: float = 0.01
    pressure_rel: float = 0.01
    pressure_floor: float = 0.01


@dataclass
class Recommendation:
    """The cheapest settings within tolerance for one case; ``None`` where none qualifies."""

    case: str
    dt_s: float | None
    n: int | None
    n_estimate: int | None
    wall_s_estimate: float | None
    reference_dt_s: float
    ensemble_dt_s: float
    text: str
    # "fixed" (dt_s) or "adaptive" (step_tolerance, from dt_s = the reference's dt)
    mode: str = "fixed"
    step_tolerance: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class StudyResult:
    """What :func:`run_study` wrote: the two tables, the recommendations and the ensembles."""

    out_dir: Path
    study: pd.DataFrame
    ensemble: pd.DataFrame
    recommendations: list[Recommendation]
    tolerance: Tolerance
    ensembles: dict[float, EnsembleResult] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------
# Ladders
# ---------------------------------------------------------------------------------------------
def _round(x: float) -> float:
    """12 significant digits: 2e-3 * 0.3 is 6e-4, not 6.000000000000001e-4."""
    return float(f"{x:.12g}")


def dt_ladder(dt_s: float, factors: Sequence[float] = DT_FACTORS) -> list[float]:
    """``dt_s`` times each factor, distinct, coarsest first (the last is the reference)."""
    return sorted({_round(dt_s * f) for f in factors}, reverse=True)


def size_ladder(realizations: int) -> list[int]:
    """``2, 4, 8, ...`` up to ``realizations``, which is always the last."""
    if realizations < 2:
        raise ValueError(f"a standard error needs at least 2 realizations, got {realizations}")
    sizes = [2**k for k in range(1, int(math.log2(realizations)) + 1)]
    if sizes[-1] != realizations:
        sizes.append(realizations)
    return sizes


def dt_dirname(dt_s: float) -> str:
    """The rung's directory, ``dt=0.002``."""
    return f"dt={dt_s:.6g}"


# ---------------------------------------------------------------------------------------------
# Errors of the mean curves
# ---------------------------------------------------------------------------------------------
def rung_mode(key: float | tuple) -> tuple[str, float, float]:
    """A rung's mode, ``dt_s`` and step tolerance: a float key is a fixed dt, a key
    ``("adaptive", dt_s, step_tolerance)`` an adaptive run started at ``dt_s``."""
    if isinstance(key, tuple):
        return "adaptive", float(key[1]), float(key[2])
    return "fixed", float(key), math.nan


def rung_dirname(key: float | tuple) -> str:
    """The rung's directory: ``dt=0.002`` or ``adaptive tol=0.001``."""
    mode, dt_s, tol = rung_mode(key)
    return dt_dirname(dt_s) if mode == "fixed" else f"adaptive tol={tol:.6g}"


def _stats(e: np.ndarray) -> tuple[float, float]:
    e = e[np.isfinite(e)] if np.isfinite(e).any() else e
    if len(e) == 0:
        return math.nan, math.nan
    return float(np.max(e)), float(np.sqrt(np.mean(e**2)))


def curve_errors(
    reference: pd.DataFrame,
    other: pd.DataFrame,
    tolerance: Tolerance = Tolerance(),
    paired_sem: dict[str, np.ndarray] | None = None,
) -> dict[str, float]:
    """Errors of the mean curves of ``other`` against ``reference`` (module docstring).

    Parameters
    ----------
    reference, other : pandas.DataFrame
        Summaries of one case (:func:`ensemble.reducer.reduce_steps`): ``compaction_degree`` and
        ``<q>_mean`` for the shares, k0 and the vertical pressure.
    tolerance : Tolerance
        Only ``pressure_floor`` is used here (where k0 is compared).
    paired_sem : mapping of quantity to array, optional
        The standard error of the paired difference ``other - reference`` over the realizations,
        on the reference's grid (:func:`paired_sems`).

    Returns
    -------
    dict
        ``<q>_err_max``, ``<q>_err_rms`` for the shares and k0, ``vertical_pressure_rel_err_max``
        and ``_rms``, and ``degree_max``, the end of the common grid. NaN when they share no point.
        ``<q>_err_se`` and ``vertical_pressure_rel_err_se``: the paired standard error at the
        grid point of the largest error (the pressure's relative to the peak; NaN without
        ``paired_sem``).
    """
    x_ref = reference["compaction_degree"].to_numpy(float)
    x = other["compaction_degree"].to_numpy(float)
    out: dict[str, float] = dict.fromkeys(_ERROR_COLUMNS, math.nan)
    out["degree_max"] = math.nan
    if len(x_ref) == 0 or len(x) == 0:
        return out
    keep = x_ref <= x.max() * (1 + 1e-9) + 1e-12  # Eq. 14 degrees; the grids share a spacing
    grid = x_ref[keep]
    if len(grid) == 0:
        return out
    out["degree_max"] = float(grid[-1])

    def on_grid(frame: pd.DataFrame, xs: np.ndarray, q: str) -> np.ndarray:
        return np.interp(grid, xs, frame[f"{q}_mean"].to_numpy(float))

    p_ref = reference[f"{PRESSURE_QUANTITY}_mean"].to_numpy(float)[keep]
    peak = float(np.max(np.abs(p_ref))) if len(p_ref) else 0.0
    loaded = (
        np.abs(p_ref) >= tolerance.pressure_floor * peak if peak > 0 else np.zeros_like(grid, bool)
    )
    def sem_at_max(e: np.ndarray, q: str, where: np.ndarray | None = None) -> float:
        if paired_sem is None or q not in paired_sem or not np.isfinite(e).any():
            return math.nan
        sem = np.asarray(paired_sem[q], float)[keep]
        if where is not None:
            sem = sem[where]
        return float(sem[int(np.nanargmax(e))])

    for q in SHARE_QUANTITIES:
        e = np.abs(on_grid(other, x, q) - on_grid(reference, x_ref, q))
        where = loaded if q == "k0" else None
        if where is not None:
            e = e[where]
        out[f"{q}_err_max"], out[f"{q}_err_rms"] = _stats(e)
        out[f"{q}_err_se"] = sem_at_max(e, q, where)
    if peak > 0:
        e = np.abs(on_grid(other, x, PRESSURE_QUANTITY) - p_ref) / peak
        out["vertical_pressure_rel_err_max"], out["vertical_pressure_rel_err_rms"] = _stats(e)
        out["vertical_pressure_rel_err_se"] = sem_at_max(e, PRESSURE_QUANTITY) / peak
    return out


# the quantities whose paired standard errors the study reports (curve_errors)
_PAIRED_QUANTITIES = [*SHARE_QUANTITIES, PRESSURE_QUANTITY]


def paired_sems(
    ref: dict[int, np.ndarray],
    steps_other: Path | str,
    case: str,
    grid: np.ndarray,
) -> dict[str, np.ndarray]:
    """The standard error of the paired difference ``other - reference`` of each quantity on
    ``grid``: ``std_r(q_other,r - q_ref,r) / sqrt(n)`` (ddof 1) over the realizations run at both
    (the same seeds: what differs is the solver's path and its discretisation error). ``ref``:
    the reference's curves on ``grid`` (:func:`ensemble.reducer.realization_curves` of
    ``_PAIRED_QUANTITIES``, read once for every rung); the other rung's are put on the grid the same
    way. NaN with fewer than two realizations."""
    other = realization_curves(steps_other, case, ref, grid, _PAIRED_QUANTITIES)
    both = sorted(set(ref) & set(other))
    if len(both) < 2:
        return {q: np.full(len(grid), math.nan) for q in _PAIRED_QUANTITIES}
    diff = np.stack([other[r] - ref[r] for r in both])  # (n, grid, quantity)
    sem = diff.std(axis=0, ddof=1) / math.sqrt(len(both))
    return {q: sem[:, j] for j, q in enumerate(_PAIRED_QUANTITIES)}


def _within(row: pd.Series | dict, tolerance: Tolerance) -> bool:
    shares = [row[f"{q}_err_max"] for q in SHARE_QUANTITIES]
    pressure = row["vertical_pressure_rel_err_max"]
    values = [*shares, pressure]
    if not all(np.isfinite(v) for v in values):
        return False
    return max(shares) <= tolerance.share and pressure <= tolerance.pressure_rel


def _ok_sets(runs: pd.DataFrame) -> dict[str, set[int]]:
    ok = runs[runs["status"] == "ok"]
    out: dict[str, set[int]] = {c: set() for c in runs["case"].unique()}
    for case, group in ok.groupby("case", sort=False):
        out[case] = set(int(r) for r in group["realization"])
    return out


def _max_or_nan(series: pd.Series) -> float:
    values = pd.to_numeric(series, errors="coerce").dropna()
    return float(values.max()) if len(values) else math.nan


def error_table(
    rungs: dict[float, tuple[Path, pd.DataFrame]],
    record_every: dict[str, float],
    tolerance: Tolerance = Tolerance(),
) -> pd.DataFrame:
    """One row per case and dt: cost, error indicators and errors against the finest dt.

    Parameters
    ----------
    rungs : mapping of dt to (steps.parquet path, runs frame)
        The ensemble of each dt of the ladder (any order; the smallest dt is the reference).
    record_every : mapping of case name to float
        The record grid spacing of each case.
    tolerance : Tolerance

    Returns
    -------
    pandas.DataFrame
        Columns ``case, dt_s, dt_used_s, steps, realizations, ok, compared, wall_s,
        wall_per_realization_s``, the ``*_err_max`` / ``*_err_rms`` columns, ``degree_max``,
        ``max_residual``, ``max_core_overlap_mm``, ``retriangulations``, ``reference``,
        ``within_tolerance``; sorted by case (first seen) then dt, coarsest first.
    """
    fixed = sorted((k for k in rungs if not isinstance(k, tuple)), reverse=True)
    adaptive = sorted((k for k in rungs if isinstance(k, tuple)), key=lambda k: -k[2])
    dts = [*fixed, *adaptive]  # the rungs: fixed dts coarsest first, then adaptive loosest first
    ref_dt = fixed[-1]
    ok_sets = {dt: _ok_sets(runs) for dt, (_, runs) in rungs.items()}
    cases = list(dict.fromkeys(c for dt in dts for c in rungs[dt][1]["case"]))
    rows = []
    for case in cases:
        # A dt at which every realization failed (e.g. a step too coarse for the lattice) is
        # reported with its failures and no error; it does not empty the pairing of the others.
        alive = [dt for dt in dts if ok_sets[dt].get(case)]
        common = (
            set.intersection(*(ok_sets[dt][case] for dt in alive)) if ref_dt in alive else set()
        )
        means: dict[float, pd.DataFrame] = {}
        ref_curves: dict[int, np.ndarray] = {}  # the reference's realizations, for paired_sems
        for dt in dts:
            steps_path, _ = rungs[dt]
            if common and dt in alive:
                means[dt] = reduce_steps(
                    steps_path, {case: sorted(common)}, record_every[case], quantities=SE_QUANTITIES
                )
            else:
                means[dt] = pd.DataFrame()
        for dt in dts:
            runs = rungs[dt][1]
            runs = runs[runs["case"] == case]
            ok_runs = runs[runs["status"] == "ok"]
            wall = pd.to_numeric(runs["wall_s"], errors="coerce")
            mode, dt_s, step_tol = rung_mode(dt)
            row: dict[str, Any] = {
                "case": case,
                "mode": mode,
                "dt_s": dt_s,
                "step_tolerance": step_tol,
                "dt_used_s": float(ok_runs["dt_s"].mean())
                if "dt_s" in ok_runs and len(ok_runs)
                else math.nan,
                "steps": int(ok_runs["steps"].max()) if len(ok_runs) else 0,
                "steps_mean": float(ok_runs["steps"].mean()) if len(ok_runs) else math.nan,
                "realizations": int(len(runs)),
                "ok": int(len(ok_runs)),
                "compared": int(len(common)) if dt in alive else 0,
                "wall_s": float(wall.sum()),
                "wall_per_realization_s": float(wall.mean()) if len(wall) else math.nan,
            }
            if len(means[dt]) and len(means[ref_dt]):
                sems = None  # the reference against itself: no paired difference
                if dt != ref_dt:
                    grid = means[ref_dt]["compaction_degree"].to_numpy(float)
                    if not ref_curves:
                        ref_curves = realization_curves(rungs[ref_dt][0], case, common, grid,
                                                        _PAIRED_QUANTITIES)  # fmt: skip
                    sems = paired_sems(ref_curves, rungs[dt][0], case, grid)
                row.update(curve_errors(means[ref_dt], means[dt], tolerance, sems))
            else:
                row.update(dict.fromkeys([*_ERROR_COLUMNS, "degree_max"], math.nan))
            row["max_residual"] = _max_or_nan(runs["max_residual"])
            row["max_core_overlap_mm"] = _max_or_nan(runs["max_core_overlap_mm"])
            row["retriangulations"] = int(pd.to_numeric(runs["retriangulations"]).fillna(0).sum())
            row["reference"] = dt == ref_dt
            rows.append(row)
    table = pd.DataFrame(rows)
    within = []
    for (_, mode), group in table.groupby(["case", "mode"], sort=False):
        # Finest first: a dt qualifies if it and every finer one (but the reference) are within;
        # an adaptive tolerance if it and every tighter one are.
        ok_so_far = True
        flags = {}
        order = "dt_s" if mode == "fixed" else "step_tolerance"
        for i, row in group.sort_values(order).iterrows():
            if row["reference"]:
                flags[i] = False
                continue
            ok_so_far = ok_so_far and _within(row, tolerance)
            flags[i] = ok_so_far
        within.append(pd.Series(flags))
    table["within_tolerance"] = pd.concat(within).reindex(table.index).astype(bool)
    return table


# ---------------------------------------------------------------------------------------------
# Standard error against the number of realizations
# ---------------------------------------------------------------------------------------------
def standard_error_table(
    steps_path: Path | str,
    runs: pd.DataFrame,
    sizes: Sequence[int],
    record_every: dict[str, float],
    dt_s: float,
    tolerance: Tolerance = Tolerance(),
) -> pd.DataFrame:
    """Standard error of the mean at the final degree against n (first n ok realizations).

    Returns
    -------
    pandas.DataFrame
        One row per case, n and quantity: ``case, dt_s, n, quantity, compaction_degree, mean, std,
        sem, sem_rel, ci95, tolerance, within_tolerance``. ``sem_rel = sem / |mean|``; the
        tolerance is on ``sem`` for the shares and k0 and on ``sem_rel`` for the pressure. Sizes
        larger than the ok realizations of a case are left out.
    """
    rows = []
    for case, ok in _ok_sets(runs).items():
        ordered = sorted(ok)
        for n in sorted(set(int(s) for s in sizes)):
            if n < 2 or n > len(ordered):
                continue
            summary = reduce_steps(
                steps_path, {case: ordered[:n]}, record_every[case], quantities=SE_QUANTITIES
            )
            if not len(summary):
                continue
            last = summary.iloc[-1]
            for q in SE_QUANTITIES:
                mean, std, ci95 = (float(last[f"{q}_{s}"]) for s in ("mean", "std", "ci95"))
                sem = std / math.sqrt(n)
                sem_rel = sem / abs(mean) if mean != 0 else math.inf
                pressure = q == PRESSURE_QUANTITY
                tol = tolerance.pressure_rel if pressure else tolerance.share
                rows.append(
                    {
                        "case": case,
                        "dt_s": dt_s,
                        "n": n,
                        "quantity": q,
                        "compaction_degree": float(last["compaction_degree"]),
                        "mean": mean,
                        "std": std,
                        "sem": sem,
                        "sem_rel": sem_rel,
                        "ci95": ci95,
                        "tolerance": tol,
                        "within_tolerance": bool((sem_rel if pressure else sem) <= tol),
                    }
                )
    columns = [
        "case", "dt_s", "n", "quantity", "compaction_degree", "mean", "std", "sem", "sem_rel",
        "ci95", "tolerance", "within_tolerance",
    ]  # fmt: skip
    return pd.DataFrame(rows, columns=columns)


# ---------------------------------------------------------------------------------------------
# Recommendation
# ---------------------------------------------------------------------------------------------
def _unresolved(group: pd.DataFrame, tolerance: Tolerance) -> list[tuple[str, float]]:
    """The rungs of one case (not the reference) whose every error over the tolerance exceeds it
    by at most RESOLVED_SE paired standard errors, with the realizations that would resolve the
    largest such excess (``n (RESOLVED_SE se / excess)^2``, the 1/sqrt(n) law): ``(label, n)``."""
    out = []
    for _, row in group.iterrows():
        if row["reference"]:
            continue
        checks = [(row[f"{q}_err_max"], row.get(f"{q}_err_se", math.nan), tolerance.share)
                  for q in SHARE_QUANTITIES]  # fmt: skip
        checks.append((row["vertical_pressure_rel_err_max"], row.get("vertical_pressure_rel_err_se", math.nan),
                       tolerance.pressure_rel))  # fmt: skip
        over = [(err - tol, se) for err, se, tol in checks if np.isfinite(err) and err > tol]
        if not over or not all(np.isfinite(se) and excess <= RESOLVED_SE * se for excess, se in over):
            continue
        n = int(row["compared"])
        need = max(n * (RESOLVED_SE * se / excess) ** 2 for excess, se in over)  # excess > 0
        label = (f"dt = {row['dt_s']:g} s" if row["mode"] == "fixed"
                 else f"step_tolerance = {row['step_tolerance']:g}")  # fmt: skip
        out.append((label, math.ceil(need) if np.isfinite(need) else math.inf))
    return out


def recommend(
    study: pd.DataFrame, ensemble_table: pd.DataFrame, tolerance: Tolerance = Tolerance()
) -> list[Recommendation]:
    """The cheapest dt and n within tolerance, per case (module docstring); ``None`` if none."""
    out = []
    for case, group in study.groupby("case", sort=False):
        ref_dt = float(group.loc[group["reference"], "dt_s"].iloc[0])
        ens = ensemble_table[ensemble_table["case"] == case]
        ens_dt = float(ens["dt_s"].iloc[0]) if len(ens) else ref_dt
        # the cheapest of either kind: the coarsest fixed dt and the loosest adaptive tolerance
        # within tolerance, whichever costs less run time a realization
        good = group[group["within_tolerance"]]
        picks = []
        fixed_good = good[good["mode"] == "fixed"]
        if len(fixed_good):
            picks.append(fixed_good.loc[fixed_good["dt_s"].idxmax()])
        adaptive_good = good[good["mode"] == "adaptive"]
        if len(adaptive_good):
            picks.append(adaptive_good.loc[adaptive_good["step_tolerance"].idxmax()])
        pick = min(picks, key=lambda r: r["wall_per_realization_s"]) if picks else None
        dt = float(pick["dt_s"]) if pick is not None else None
        n = None
        n_estimate = None
        if len(ens):
            per_n = ens.groupby("n")["within_tolerance"].all()
            good_n = per_n[per_n]
            n = int(good_n.index.min()) if len(good_n) else None
            if n is None:
                largest = ens[ens["n"] == ens["n"].max()]
                need = []
                for _, row in largest.iterrows():
                    scale = abs(row["mean"]) if row["quantity"] == PRESSURE_QUANTITY else 1.0
                    tol = row["tolerance"] * scale
                    if tol > 0 and np.isfinite(row["std"]):
                        need.append((row["std"] / tol) ** 2)
                    elif row["std"] > 0:
                        need.append(math.inf)
                worst = max(need, default=math.nan)
                n_estimate = int(math.ceil(worst)) if np.isfinite(worst) else None
        share = f"{tolerance.share:g}"
        prel = f"{100 * tolerance.pressure_rel:g} %"
        label = f"case {case!r}: " if case else ""
        lines = []
        if pick is None:
            first = (
                f"{label}no dt coarser than the reference {ref_dt:g} s"
                + (" and no adaptive tolerance" if (group["mode"] == "adaptive").any() else "")
                + f" stays within tolerance (shares and k0 within {share}, vertical pressure "
                f"within {prel} of its peak)"
            )
            unresolved = _unresolved(group, tolerance)
            if unresolved:
                compared = int(group["compared"].max())
                named = ", ".join(
                    f"{name} (about n = {need:,} would resolve it)" if np.isfinite(need) else name
                    for name, need in unresolved
                )
                one = len(unresolved) == 1
                lines.append(
                    f"{first}, but {named} exceed{'s' if one else ''} it by less than "
                    f"{RESOLVED_SE:g} paired standard errors: {compared} realizations do not tell "
                    f"whether {'it is' if one else 'they are'} within (the paired standard error "
                    f"falls as 1/sqrt(n))"
                )
            else:
                lines.append(
                    f"{first}, each by more than {RESOLVED_SE:g} paired standard errors; refine "
                    f"the ladder (smaller dt, tighter compaction.step_tolerance) toward the "
                    f"reference"
                )
        elif pick["mode"] == "fixed":
            lines.append(
                f"{label}dt = {dt:g} s ({pick['steps']} steps, {pick['wall_per_realization_s']:.3g} s "
                f"a realization) is the coarsest whose mean curves stay within {share} (shares, "
                f"k0) and {prel} (vertical pressure, of its peak) of the reference dt = {ref_dt:g} s"
            )
        else:
            lines.append(
                f"{label}adaptive steps at compaction.step_tolerance = {pick['step_tolerance']:g} "
                f"(from dt = {dt:g} s; {pick['steps_mean']:.0f} steps, "
                f"{pick['wall_per_realization_s']:.3g} s a realization) are the cheapest whose mean "
                f"curves stay within {share} (shares, k0) and {prel} (vertical pressure, of its "
                f"peak) of the reference dt = {ref_dt:g} s"
            )
        if n is not None:
            lines.append(
                f"{label}n = {n} realizations: the standard error of every mean at the final "
                f"degree is within {share} (shares, k0) and {prel} (pressure) at dt = {ens_dt:g} s"
            )
        elif len(ens):
            largest_n = int(ens["n"].max())
            est = f"; about n = {n_estimate} by the 1/sqrt(n) law" if n_estimate else ""
            lines.append(
                f"{label}no n up to {largest_n} brings every standard error within {share} "
                f"(shares, k0) and {prel} (pressure){est}"
            )
        wall = None
        n_cost = n if n is not None else n_estimate
        if pick is not None and n_cost is not None:
            per = float(pick["wall_per_realization_s"])
            wall = per * n_cost
            how = "" if n is not None else ", n estimated"
            lines.append(
                f"{label}cost: about {wall:.3g} s of run time ({n_cost} x {per:.3g} s{how})"
            )
        out.append(
            Recommendation(
                case=case,
                dt_s=dt,
                n=n,
                n_estimate=n_estimate,
                wall_s_estimate=wall,
                reference_dt_s=ref_dt,
                ensemble_dt_s=ens_dt,
                text="\n".join(lines),
                mode=str(pick["mode"]) if pick is not None else "fixed",
                step_tolerance=float(pick["step_tolerance"])
                if pick is not None and pick["mode"] == "adaptive"
                else None,
            )
        )
    return out


# ---------------------------------------------------------------------------------------------
# The study
# ---------------------------------------------------------------------------------------------
def run_study(
    cfg: Config,
    out_dir: str | Path,
    *,
    dts: Sequence[float] | None = None,
    tolerances: Sequence[float] = (),
    sizes: Sequence[int] | None = None,
    ensemble_dt_s: float | None = None,
    tolerance: Tolerance = Tolerance(),
    jobs: int = 1,
    fresh: bool = False,
    realization_fn: Callable = simulate_realization,
    progress: bool = False,
    plot: bool = True,
    warm_up: bool = True,
) -> StudyResult:
    """Run the scene at every dt of the ladder and write the study tables, text and plot.

    Parameters
    ----------
    cfg : Config
        The scene; ``[sweep]`` may vary anything but ``compaction.dt_s``.
    out_dir : str or Path
        ``DIR``: ``DIR/dt=<value>/`` holds each ensemble (resumable), ``DIR/study.parquet``,
        ``DIR/study_ensemble.parquet``, ``DIR/recommendation.json``, ``DIR/study.txt`` and
        ``DIR/study.png``.
    dts : sequence of float, optional
        Time steps in s; default :func:`dt_ladder` of the config's dt. At least two.
    tolerances : sequence of float, optional
        Adaptive step tolerances (``compaction.step_tolerance``) run beside the dt ladder on the
        same seeds, each from ``dt_s`` = the finest dt (the reference's equations, docs/model.md)
        with the config's ``compaction.dt_max_s``, in ``DIR/adaptive tol=<value>/``.
    sizes : sequence of int, optional
        Ensemble sizes for the standard error; the study runs ``max(sizes)`` realizations at every
        dt. Default :func:`size_ladder` of ``ensemble.realizations``.
    ensemble_dt_s : float, optional
        The dt (of the ladder) whose realizations give the standard error; default the finest.
    tolerance : Tolerance
    jobs, fresh, realization_fn, progress
        As :func:`ensemble.runner.run_ensemble`.
    plot : bool
        Draw ``study.png``.
    warm_up : bool
        Run one throwaway realization at the coarsest dt on each worker first, so that the first
        rung's ``wall_s`` does not carry the workers' start-up and kernel loading (~0.5-1 s each
        on the smoke scene, more than a whole coarse realization).
    """
    if "compaction.dt_s" in cfg.sweep:
        raise ConfigError(
            "sweep", cfg.sweep["compaction.dt_s"], "the study sets compaction.dt_s itself"
        )
    dts = (
        dt_ladder(cfg.compaction.dt_s)
        if dts is None
        else sorted({_round(float(d)) for d in dts}, reverse=True)
    )
    if len(dts) < 2:
        raise ConfigError("dts", dts, "the study needs at least two time steps")
    for dt in dts:
        if not dt > 0:
            raise ConfigError("dts", dt, "time steps must be positive")
    if sizes is None:
        sizes = size_ladder(cfg.ensemble.realizations)
    sizes = sorted({int(s) for s in sizes})
    if sizes[0] < 2:
        raise ConfigError("sizes", sizes, "a standard error needs at least 2 realizations")
    realizations = sizes[-1]
    ens_dt = dts[-1] if ensemble_dt_s is None else _round(float(ensemble_dt_s))
    if ens_dt not in dts:
        raise ConfigError("ensemble_dt_s", ensemble_dt_s, f"not one of the ladder's dts {dts}")

    tolerances = sorted({float(t) for t in tolerances}, reverse=True)
    rung_keys: list[float | tuple] = [*dts, *(("adaptive", dts[-1], tol) for tol in tolerances)]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if warm_up:
        _warm_up(apply_overrides(cfg, {"compaction.dt_s": dts[0]}), jobs, realization_fn)
    ensembles: dict[float | tuple, EnsembleResult] = {}
    record_every: dict[str, float] = {}
    for dt in rung_keys:
        mode, dt_s, step_tol = rung_mode(dt)
        over: dict[str, Any] = {"compaction.dt_s": dt_s, "ensemble.realizations": realizations}
        if mode == "adaptive":
            over.update({"compaction.adaptive": True, "compaction.step_tolerance": step_tol})
        cfg_dt = apply_overrides(cfg, over)
        for case in plan_cases(cfg_dt):
            record_every[case.name] = case.cfg.output.record_every
        ensembles[dt] = run_ensemble(
            cfg_dt,
            out_dir / rung_dirname(dt),
            jobs=jobs,
            fresh=fresh,
            realization_fn=realization_fn,
            progress=progress,
        )
    rungs = {dt: (res.out_dir / "steps.parquet", res.runs) for dt, res in ensembles.items()}
    study = error_table(rungs, record_every, tolerance)
    ens = standard_error_table(
        rungs[ens_dt][0], ensembles[ens_dt].runs, sizes, record_every, ens_dt, tolerance
    )
    recs = recommend(study, ens, tolerance)
    study["recommended"] = False
    for rec in recs:
        if rec.dt_s is not None:
            at = (study["case"] == rec.case) & (study["mode"] == rec.mode)
            if rec.mode == "fixed":
                at &= study["dt_s"] == rec.dt_s
            else:
                at &= study["step_tolerance"] == rec.step_tolerance
            study.loc[at, "recommended"] = True

    meta = {
        "study": {
            "dts": dts,
            "tolerances": tolerances,
            "sizes": sizes,
            "ensemble_dt_s": ens_dt,
            "tolerance": dataclasses.asdict(tolerance),
            "recommendations": [r.to_dict() for r in recs],
        }
    }
    io.write_table(out_dir / "study.parquet", study, meta)
    io.write_table(out_dir / "study_ensemble.parquet", ens, meta)
    io.atomic_write_text(
        out_dir / "recommendation.json", json.dumps(meta["study"], indent=2) + "\n"
    )
    result = StudyResult(out_dir, study, ens, recs, tolerance, ensembles)
    io.atomic_write_text(out_dir / "study.txt", format_study(result) + "\n")
    if plot:
        from ensemble.plots.study import plot_study  # matplotlib only when a plot is drawn

        plot_study(study, ens, out_dir / "study.png", tolerance.share)
    return result


def _warm(fn: Callable, cfg: Config) -> None:
    # The seed is arbitrary: the result is thrown away, only the loaded kernels stay.
    fn(cfg, 1, case="warm-up", realization=0)


def _warm_up(cfg: Config, jobs: int, fn: Callable) -> None:
    """One throwaway realization per worker (the loky executor is reused by the runner)."""
    case_cfg = plan_cases(cfg)[0].cfg
    if jobs == 1:
        _warm(fn, case_cfg)
        return
    from joblib import Parallel, delayed

    # batch_size=1: a cold realization keeps its worker busy, so the next goes to another one.
    Parallel(n_jobs=jobs, backend="loky", batch_size=1)(
        delayed(_warm)(fn, case_cfg) for _ in range(jobs)
    )


# ---------------------------------------------------------------------------------------------
# Text (the figure: ensemble.plots.study)
# ---------------------------------------------------------------------------------------------


def _fmt(x: float, spec: str = ".2g") -> str:
    if x is None or not np.isfinite(x):
        return "-"
    # errors below STUDY_ZERO are round-off of curves that agree
    return "0" if abs(x) < STUDY_ZERO else format(x, spec)


def format_study(result: StudyResult) -> str:
    """The printed study: the dt table, the standard-error table and the recommendation."""
    tol = result.tolerance
    lines = [
        "Error of the mean curves against the finest dt (max over the grid; shares and k0 "
        "absolute, p_vert relative to its peak);",
        f"within = every error <= {tol.share:g} (p_vert <= {100 * tol.pressure_rel:g} %) here and "
        "at every finer dt",
    ]
    for case, group in result.study.groupby("case", sort=False):
        if case:
            lines.append(f"case {case}")
        head = (
            f"{'rung':>11} {'steps':>6} {'wall/real s':>11} {'wall s':>8} {'ok':>5} "
            + " ".join(f"{_SHORT[q]:>7}" for q in SE_QUANTITIES)
            + f" {'residual':>9} {'overlap mm':>10}  within"
        )
        lines.append(head)
        for _, row in group.iterrows():
            errs = [row[f"{q}_err_max"] for q in SHARE_QUANTITIES]
            errs.append(row["vertical_pressure_rel_err_max"])
            cells = " ".join(f"{_fmt(e):>7}" for e in errs)
            if row["reference"]:
                cells = " ".join(f"{'ref':>7}" for _ in errs)
            flag = "ref" if row["reference"] else ("yes" if row["within_tolerance"] else "no")
            lines.append(
                f"{rung_label(row):>11} {row['steps']:>6d} {row['wall_per_realization_s']:>11.3g} "
                f"{row['wall_s']:>8.3g} {row['ok']:>2d}/{row['realizations']:<2d} {cells} "
                f"{_fmt(row['max_residual']):>9} {_fmt(row['max_core_overlap_mm']):>10}  {flag}"
            )
        lines.append("RMS over the grid of the same errors:")
        lines.append(f"{'rung':>11} " + " ".join(f"{_SHORT[q]:>7}" for q in SE_QUANTITIES))
        for _, row in group[~group["reference"]].iterrows():
            errs = [row[f"{q}_err_rms"] for q in SHARE_QUANTITIES]
            errs.append(row["vertical_pressure_rel_err_rms"])
            lines.append(f"{rung_label(row):>11} " + " ".join(f"{_fmt(e):>7}" for e in errs))
        lines.append(
            "Paired standard error of those max errors (at their grid points; an error within "
            f"{RESOLVED_SE:g} of them of the tolerance is not resolved by these realizations):"
        )
        lines.append(f"{'rung':>11} " + " ".join(f"{_SHORT[q]:>7}" for q in SE_QUANTITIES))
        for _, row in group[~group["reference"]].iterrows():
            errs = [row.get(f"{q}_err_se", math.nan) for q in SHARE_QUANTITIES]
            errs.append(row.get("vertical_pressure_rel_err_se", math.nan))
            lines.append(f"{rung_label(row):>11} " + " ".join(f"{_fmt(e):>7}" for e in errs))
    ens = result.ensemble
    if len(ens):
        lines.append("")
        lines.append(
            "Standard error of the mean at the final degree against n (p_vert: relative to the "
            "mean); (ci95 half-width)"
        )
        for case, group in ens.groupby("case", sort=False):
            first = group.iloc[0]
            label = f"case {case}, " if case else ""
            lines.append(
                f"{label}dt = {first['dt_s']:g} s, degree {first['compaction_degree']:.3g}"
            )
            lines.append(f"{'n':>4} " + " ".join(f"{_SHORT[q]:>17}" for q in SE_QUANTITIES))
            for n, rows in group.groupby("n"):
                cells = []
                for q in SE_QUANTITIES:
                    r = rows[rows["quantity"] == q].iloc[0]
                    pressure = q == PRESSURE_QUANTITY
                    sem = r["sem_rel"] if pressure else r["sem"]
                    ci = r["ci95"] / abs(r["mean"]) if pressure and r["mean"] else r["ci95"]
                    cells.append(f"{_fmt(sem):>8} ({_fmt(ci):>6})")
                lines.append(f"{n:>4} " + " ".join(f"{c:>17}" for c in cells))
    lines.append("")
    lines.append("Recommendation:")
    lines += [f"  {t}" for r in result.recommendations for t in r.text.splitlines()]
    return "\n".join(lines)
