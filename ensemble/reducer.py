"""The reducer: ensemble statistics of the step curves on a common compaction-degree grid.

Each realization records its observables at its own compaction degrees (a row each
``output.record_every``, quantised to time steps, plus the first and last; Eq. 14 gives the degree).
To average across realizations every curve is interpolated linearly onto one grid per case, the
record grid ``0, record_every, 2 record_every, ...`` up to the smallest final degree reached by an
``ok`` realization of that case, so no curve is extrapolated. On that grid, for every quantity
``q`` of :data:`ensemble.tables.SUMMARY_QUANTITIES`::

    q_mean = sum(q_r) / n
    q_std  = sqrt(sum((q_r - q_mean)^2) / (n - 1))          (ddof = 1)
    q_ci95 = t_{0.975, n-1} * q_std / sqrt(n)               (Student-t 95 % half-width)

with ``n`` the number of realizations averaged; ``q_std`` and ``q_ci95`` are NaN for ``n = 1``.

The steps are streamed with a pyarrow dataset, one case at a time and one realization at a time,
into running (Welford) sums, so memory holds one realization's rows and one grid per case whatever
the number of realizations. A realization whose curve holds a NaN makes the statistics at the
grid points it touches NaN: a missing value is shown, not averaged away.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
from scipy.special import stdtrit

from ensemble.tables import SUMMARY_QUANTITIES

__all__ = ["summary_grid", "summary_columns", "reduce_steps", "reduce_holds", "HOLD_QUANTITIES"]

# A grid point within this relative distance of the final degree still belongs to the grid: the
# record grid is k * record_every and the final degree is reached to within float rounding.
_GRID_SLACK = 1e-9


def summary_grid(record_every: float, final_degree: float) -> np.ndarray:
    """The common grid ``0, record_every, ..., <= final_degree`` (compaction degrees, Eq. 14)."""
    if not record_every > 0:
        raise ValueError(f"record_every must be positive, got {record_every!r}")
    if not np.isfinite(final_degree) or final_degree < 0:
        return np.zeros(1)
    count = int(np.floor(final_degree / record_every * (1.0 + _GRID_SLACK) + _GRID_SLACK))
    return record_every * np.arange(count + 1, dtype=np.float64)


def summary_columns(quantities: Iterable[str] = SUMMARY_QUANTITIES) -> list[str]:
    """``case, compaction_degree, n`` then ``<q>_mean, <q>_std, <q>_ci95`` for each quantity."""
    cols = ["case", "compaction_degree", "n"]
    for q in quantities:
        cols += [f"{q}_mean", f"{q}_std", f"{q}_ci95"]
    return cols


class _Welford:
    """Running mean and sum of squared deviations over realizations (Welford 1962), per grid
    point: a realization that ended early (jammed) counts only where it got to."""

    def __init__(self, shape: tuple[int, ...]):
        self.n = np.zeros(shape[0], np.int64)  # realizations averaged at each grid point
        self.mean = np.zeros(shape)
        self.m2 = np.zeros(shape)

    def add(self, x: np.ndarray, upto: int | None = None) -> None:
        """Add one curve; only its first ``upto`` grid points when given."""
        k = len(self.n) if upto is None else upto
        self.n[:k] += 1
        n = self.n[:k, None].astype(np.float64)
        delta = x[:k] - self.mean[:k]
        self.mean[:k] += delta / n
        self.m2[:k] += delta * (x[:k] - self.mean[:k])

    def result(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.n[:, None].astype(np.float64)
        nan = np.full_like(self.mean, np.nan)
        with np.errstate(invalid="ignore", divide="ignore"):
            std = np.where(n >= 2, np.sqrt(self.m2 / (n - 1)), nan)
            # Student-t 97.5 % quantile (scipy.special.stdtrit = stats.t.ppf without importing
            # scipy.stats, ~50 MB of resident memory in every worker)
            ci95 = np.where(n >= 2, stdtrit(np.maximum(n - 1, 1), 0.975) * std / np.sqrt(n), nan)
        return self.mean.copy(), std, ci95


def _dataset(steps: str | Path | pa.Table | pd.DataFrame) -> ds.Dataset:
    if isinstance(steps, pd.DataFrame):
        steps = pa.Table.from_pandas(steps, preserve_index=False)
    if isinstance(steps, pa.Table):
        return ds.dataset(steps)
    return ds.dataset(steps, format="parquet")


def _realization_groups(
    dataset: ds.Dataset, case: str, columns: list[str]
) -> Iterator[tuple[int, pa.Table]]:
    """Yield (realization, rows) of one case, reading batch by batch in file order.

    The runner writes steps sorted by (case, realization), so a realization's rows are contiguous;
    rows of a realization seen again after another one mean an unsorted input, which is refused
    rather than silently split into two curves.
    """
    seen: set[int] = set()
    current: int | None = None
    buffer: list[pa.RecordBatch] = []
    batches = dataset.to_batches(
        columns=["realization", *columns], filter=pc.field("case") == case, use_threads=False
    )
    for batch in batches:
        if batch.num_rows == 0:
            continue
        real = batch.column("realization").to_numpy(zero_copy_only=False)
        cuts = np.flatnonzero(np.diff(real)) + 1
        for start, stop in zip(np.r_[0, cuts], np.r_[cuts, len(real)], strict=True):
            r = int(real[start])
            if r != current:
                if current is not None:
                    yield current, pa.Table.from_batches(buffer)
                if r in seen:
                    raise ValueError(
                        f"steps of case {case!r} are not sorted by realization ({r} seen twice)"
                    )
                seen.add(r)
                current, buffer = r, []
            buffer.append(batch.slice(start, stop - start))
    if current is not None:
        yield current, pa.Table.from_batches(buffer)


def _final_degrees(dataset: ds.Dataset, case: str) -> dict[int, float]:
    """Largest compaction degree reached by each realization of ``case`` (streamed)."""
    final: dict[int, float] = {}
    batches = dataset.to_batches(
        columns=["realization", "compaction_degree"],
        filter=pc.field("case") == case,
        use_threads=False,
    )
    for batch in batches:
        if batch.num_rows == 0:
            continue
        grouped = (
            pa.Table.from_batches([batch])
            .group_by("realization")
            .aggregate([("compaction_degree", "max")])
        )
        for r, d in zip(
            grouped.column("realization").to_pylist(),
            grouped.column("compaction_degree_max").to_pylist(),
            strict=True,
        ):
            final[r] = max(final.get(r, -np.inf), d)
    return final


def _curve_on_grid(rows: pa.Table, grid: np.ndarray, quantities: list[str]) -> np.ndarray:
    """One realization's quantities at the grid's compaction degrees, interpolated linearly.

    Under displacement control the degree grows from record to record. Under load control it may
    not (an unloading, a rebound): the curve is then the loading path's first passage through each
    degree, the records at which the degree reaches a new maximum.
    """
    order = np.argsort(rows.column("step").to_numpy(zero_copy_only=False), kind="stable")
    x = rows.column("compaction_degree").to_numpy(zero_copy_only=False)[order].astype(np.float64)
    first = x > np.maximum.accumulate(np.concatenate([[-np.inf], x[:-1]]))
    if not first.all():
        order = order[first]
        x = x[first]
    out = np.empty((len(grid), len(quantities)))
    for j, q in enumerate(quantities):
        y = rows.column(q).to_numpy(zero_copy_only=False)[order].astype(np.float64)
        out[:, j] = np.interp(grid, x, y)
    return out


def reduce_steps(
    steps: str | Path | pa.Table | pd.DataFrame,
    ok: Mapping[str, Iterable[int]],
    record_every: float | Mapping[str, float],
    swept: Mapping[str, Mapping[str, Any]] | None = None,
    quantities: Iterable[str] = SUMMARY_QUANTITIES,
    partial: Mapping[str, Iterable[int]] | None = None,
) -> pd.DataFrame:
    """Mean, standard deviation and Student-t 95 % half-width of the step curves, per case.

    Parameters
    ----------
    steps : path, pyarrow.Table or pandas.DataFrame
        ``steps.parquet`` (a file or a directory dataset) or the same rows in memory; needs the
        columns ``case``, ``realization``, ``step``, ``compaction_degree`` and the quantities.
    ok : mapping of case name to realization numbers
        The realizations to average (those with ``status = "ok"``), in the order the cases are
        wanted in the output. Rows of other realizations are skipped.
    record_every : float or mapping of case name to float
        Spacing of the compaction-degree grid (``output.record_every`` of each case).
    swept : mapping of case name to {dotted key: value}, optional
        The swept values of each case, added as one column per key.
    quantities : iterable of str
        Columns to average (default :data:`ensemble.tables.SUMMARY_QUANTITIES`).
    partial : mapping of case name to realization numbers, optional
        Realizations that ended early for a physical reason (``status = "jammed"``): averaged at
        the grid points up to the degree they reached, so ``n`` falls past it. The grid ends at
        the smallest final degree of the ``ok`` realizations (the largest of these when none is).

    Returns
    -------
    pandas.DataFrame
        One row per case and grid point: :func:`summary_columns` then the swept keys. Cases with
        no ok realization that recorded steps are left out.
    """
    quantities = list(quantities)
    dataset = _dataset(steps)
    frames = []
    swept = swept or {}
    partial = partial or {}
    for case in dict.fromkeys([*ok, *partial]):
        full = set(int(r) for r in ok.get(case, ()))
        early = set(int(r) for r in partial.get(case, ())) - full
        if not full and not early:
            continue
        degrees = _final_degrees(dataset, case)
        final = {r: d for r, d in degrees.items() if r in full}
        final_early = {r: d for r, d in degrees.items() if r in early}
        if not final and not final_early:
            continue
        step = record_every[case] if isinstance(record_every, Mapping) else record_every
        end = min(final.values()) if final else max(final_early.values())
        grid = summary_grid(float(step), end)
        acc = _Welford((len(grid), len(quantities)))
        for r, rows in _realization_groups(
            dataset, case, ["step", "compaction_degree", *quantities]
        ):
            if r in full:
                acc.add(_curve_on_grid(rows, grid, quantities))
            elif r in final_early:
                # no extrapolation past the degree where it jammed
                upto = int(np.searchsorted(grid, final_early[r] * (1.0 + _GRID_SLACK) + _GRID_SLACK, side="right"))
                acc.add(_curve_on_grid(rows, grid, quantities), upto)
        mean, std, ci95 = acc.result()
        frame = {
            "case": [case] * len(grid),
            "compaction_degree": grid,
            "n": acc.n.copy(),
        }
        for j, q in enumerate(quantities):
            frame[f"{q}_mean"] = mean[:, j]
            frame[f"{q}_std"] = std[:, j]
            frame[f"{q}_ci95"] = ci95[:, j]
        frame = pd.DataFrame(frame)
        for key, value in swept.get(case, {}).items():
            frame[key] = [value] * len(frame)
        frames.append(frame)
    if not frames:
        return pd.DataFrame(
            {c: pd.Series(dtype=_empty_dtype(c)) for c in summary_columns(quantities)}
        )
    return pd.concat(frames, ignore_index=True)


def realization_curves(
    steps: str | Path | pa.Table | pd.DataFrame,
    case: str,
    realizations: Iterable[int],
    grid: np.ndarray,
    quantities: Iterable[str],
) -> dict[int, np.ndarray]:
    """Each listed realization's quantities on ``grid``, as :func:`reduce_steps` averages them:
    ``{realization: array (len(grid), len(quantities))}`` (for paired comparisons, where the
    spread of a difference between two runs of the same realizations is wanted)."""
    quantities = list(quantities)
    wanted = set(int(r) for r in realizations)
    out = {}
    for r, rows in _realization_groups(_dataset(steps), case, ["step", "compaction_degree", *quantities]):
        if r in wanted:
            out[r] = _curve_on_grid(rows, grid, quantities)
    return out


def _empty_dtype(column: str) -> str:
    return {"case": "object", "n": "int64"}.get(column, "float64")


# the held states of load control averaged over realizations (holds.parquet): runs.parquet's lists
HOLD_QUANTITIES = ("compaction_degree", "time_s", "piston_force_N", "vertical_pressure_MPa")


def reduce_holds(runs: pd.DataFrame, swept: Mapping[str, Mapping[str, Any]] | None = None) -> pd.DataFrame:
    """Mean, standard deviation and Student-t 95 % half-width of the held states, per case and load.

    ``runs`` is runs.parquet of a load-controlled run: each ``ok`` realization lists, in
    ``held_<q>``, the value of ``q`` at the end of each hold (:data:`HOLD_QUANTITIES`). One row per
    case and load: ``case, load_level, load_N, n`` and ``<q>_mean, <q>_std, <q>_ci95`` (the
    formulas of the module docstring), then the swept keys. Failed realizations are left out.
    """
    swept = swept or {}
    frames = []
    if "held_load_N" not in runs:
        return pd.DataFrame(columns=["case", "load_level", "load_N", "n"])
    ok = runs[(runs["status"] == "ok") & runs["held_load_N"].notna()]
    for case, group in ok.groupby("case", sort=False):
        loads = np.asarray(group["held_load_N"].iloc[0], np.float64)
        frame: dict[str, Any] = {
            "case": [case] * len(loads),
            "load_level": np.arange(1, len(loads) + 1, dtype=np.int64),
            "load_N": loads,
            "n": np.full(len(loads), len(group), np.int64),
        }
        acc = _Welford((len(loads), len(HOLD_QUANTITIES)))
        for _, run in group.iterrows():  # one realization: its held states, (loads, quantities)
            acc.add(np.column_stack([np.asarray(run[f"held_{q}"], np.float64) for q in HOLD_QUANTITIES]))
        mean, std, ci95 = acc.result()
        for j, q in enumerate(HOLD_QUANTITIES):
            frame[f"{q}_mean"], frame[f"{q}_std"], frame[f"{q}_ci95"] = mean[:, j], std[:, j], ci95[:, j]
        frame = pd.DataFrame(frame)
        for key, value in swept.get(str(case), {}).items():
            frame[key] = [value] * len(frame)
        frames.append(frame)
    if not frames:
        return pd.DataFrame(columns=["case", "load_level", "load_N", "n"])
    return pd.concat(frames, ignore_index=True)
