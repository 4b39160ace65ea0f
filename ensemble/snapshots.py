"""Snapshots: when they are taken, and reading them back as the frames of a film.

:func:`snapshot_schedule` turns ``output.snapshots_at`` and ``output.snapshot_every`` into the steps
at which :func:`ensemble.compaction.compact` gathers particles and bars. :func:`load_frames` reads
the snapshots of one realization from a run or simulate directory and stamps each with what a film
needs beside the lattice: its time, the piston height and the piston pressure
(``ensemble export`` and ``ensemble animate`` draw from them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ensemble.config import OutputConfig

__all__ = ["snapshot_schedule", "regular_degrees", "Frame", "Film", "SnapshotsError", "load_frames"]

# a multiple of snapshot_every within this relative distance of the final degree is still taken
# (0.3 / 0.01 is 29.999999999999996 in floating point)
_ROUND_OFF = 1e-9


def regular_degrees(every: float, final_degree: float) -> list[float]:
    """``0, every, 2 every, ...`` up to ``final_degree``, and ``final_degree`` itself.

    The degrees are rounded to 12 digits so that ``3 x 0.05`` reads as 0.15 in the ``snapshot``
    column, not 0.15000000000000002.
    """
    if not every > 0.0:
        return []
    count = int(math.floor(final_degree / every + _ROUND_OFF))
    degrees = [round(k * every, 12) for k in range(count + 1)]
    if final_degree - degrees[-1] > _ROUND_OFF * every:
        degrees.append(final_degree)
    return degrees


def snapshot_schedule(
    output: OutputConfig, h0: float, dz: float, n_steps: int
) -> dict[int, list[float]]:
    """The steps at which a snapshot is gathered, each with the requested degrees it stands for.

    ``output.snapshots_at`` first, as always (each degree at the nearest step; a degree beyond the
    last step is dropped), then the regular snapshots of ``output.snapshot_every`` at the steps that
    ``snapshots_at`` does not already take, so no lattice is gathered twice. With
    ``snapshot_every = 0`` the schedule is exactly that of ``snapshots_at`` alone.

    Parameters
    ----------
    output : OutputConfig
    h0 : float
        Initial sample height [mm].
    dz : float
        Piston step [mm].
    n_steps : int
        Number of steps.
    """
    steps: dict[int, list[float]] = {}
    for s in sorted(set(output.snapshots_at)):
        k = int(round(s * h0 / dz))
        if k <= n_steps:
            steps.setdefault(k, []).append(s)
    for s in regular_degrees(output.snapshot_every, n_steps * dz / h0):
        k = min(int(round(s * h0 / dz)), n_steps)
        if k not in steps:
            steps[k] = [s]
    return steps


# ---------------------------------------------------------------------------------------------
# reading snapshots back as frames


class SnapshotsError(ValueError):
    """A directory without snapshots, or without the realization or case asked for."""


@dataclass(frozen=True)
class Frame:
    """One snapshot of one realization, with what places it in time.

    Attributes
    ----------
    snapshot : float
        The requested compaction degree (the ``snapshot`` column).
    compaction_degree : float
        The degree reached (Eq. 14).
    time_s : float
        ``compaction_degree h0 / velocity`` (the piston moves at constant speed).
    piston_mm : float
        Piston height ``h0 (1 - compaction_degree)``.
    pressure_MPa : float
        Vertical (piston) pressure from ``steps.parquet`` interpolated at the degree; NaN without
        steps.
    particles : pandas.DataFrame
        Rows of kind ``particle`` indexed by the particle id ``i``.
    bars : pandas.DataFrame
        Rows of kind ``bar``.
    """

    snapshot: float
    compaction_degree: float
    time_s: float
    piston_mm: float
    pressure_MPa: float
    particles: pd.DataFrame
    bars: pd.DataFrame


@dataclass(frozen=True)
class Film:
    """The frames of one realization in time order, and the box they stand in."""

    scene: str
    case: str
    realization: int
    width_mm: float
    h0_mm: float
    frames: list[Frame]


def _choose(have: Sequence[Any], wanted: Any, what: str, where: str) -> Any:
    if wanted is None:
        return have[0]
    if wanted not in have:
        raise SnapshotsError(
            f"{where}: no {what} {wanted!r} in snapshots.parquet (has {list(have)})"
        )
    return wanted


def load_frames(
    directory: str | Path, realization: int | None = None, case: str | None = None
) -> Film:
    """The snapshots of one realization of ``directory`` as a :class:`Film`.

    Parameters
    ----------
    directory : str or Path
        An ``ensemble run`` or ``ensemble simulate`` output directory.
    realization : int, optional
        Default: the lowest-numbered ok realization that has snapshots (else the lowest).
    case : str, optional
        Default: the first case.

    Raises
    ------
    SnapshotsError
        No such directory, no ``snapshots.parquet``, or no such case or realization in it.
    """
    from ensemble.plots._common import TablesError, load_tables

    directory = Path(directory)
    try:
        tables = load_tables(directory)
    except TablesError as exc:
        raise SnapshotsError(str(exc)) from None
    snaps = tables.snapshots
    if snaps is None or snaps.empty:
        raise SnapshotsError(
            f"{directory}: no snapshots.parquet (the run asked for none: set output.snapshot_every "
            "or output.snapshots_at)"
        )
    cases = list(dict.fromkeys(snaps["case"].astype(str))) if "case" in snaps else [""]
    case = _choose(cases, case, "case", str(directory))
    rows = snaps[snaps["case"] == case] if "case" in snaps else snaps
    have = sorted(int(r) for r in rows["realization"].unique()) if "realization" in rows else [0]
    if realization is None:
        ok = [r for r in have if r in set(tables.ok_realizations(case))]
        realization = (ok or have)[0]
    realization = _choose(have, realization, "realization", str(directory))
    if "realization" in rows:
        rows = rows[rows["realization"] == realization]
    width, h0, velocity = _box(tables.config, rows)
    pressure = _pressure_curve(tables.steps, case, realization)
    frames = []
    for level, at in rows.groupby("snapshot", sort=True):
        degree = float(at["compaction_degree"].iloc[0])
        parts = at[at["kind"] == "particle"].set_index("i").sort_index()
        frames.append(
            Frame(
                snapshot=float(level),
                compaction_degree=degree,
                time_s=degree * h0 / velocity if velocity else math.nan,
                piston_mm=h0 * (1.0 - degree),
                pressure_MPa=pressure(degree),
                particles=parts,
                bars=at[at["kind"] == "bar"].reset_index(drop=True),
            )
        )
    frames.sort(key=lambda f: (f.compaction_degree, f.snapshot))
    return Film(tables.scene, case, int(realization), width, h0, frames)


def _box(config: Mapping[str, Any], rows: pd.DataFrame) -> tuple[float, float, float]:
    """Width, h0 and piston speed from the resolved config; the box the particles span without."""
    scene = config.get("scene", {})
    width, h0 = scene.get("width_mm"), scene.get("height_mm")
    velocity = config.get("compaction", {}).get("velocity_mm_s")
    if width is None or h0 is None:
        parts = rows[rows["kind"] == "particle"]
        width = float((parts["x_mm"] + parts["r_mm"]).max())
        h0 = float((parts["y_mm"] + parts["r_mm"]).max())
    return float(width), float(h0), (float(velocity) if velocity is not None else math.nan)


def _pressure_curve(steps: pd.DataFrame | None, case: str, realization: int):
    """Degree -> vertical pressure of the realization by linear interpolation (NaN without)."""
    need = {"compaction_degree", "vertical_pressure_MPa"}
    if steps is None or not need <= set(steps):
        return lambda degree: math.nan
    sel = np.ones(len(steps), bool)
    if "case" in steps:
        sel &= (steps["case"] == case).to_numpy()
    if "realization" in steps:
        sel &= (steps["realization"] == realization).to_numpy()
    s = steps[sel].sort_values("compaction_degree")
    if s.empty:
        return lambda degree: math.nan
    d = s["compaction_degree"].to_numpy(float)
    p = s["vertical_pressure_MPa"].to_numpy(float)
    if d[0] > 0.0:  # before the first recorded step (a snapshot at degree 0) nothing pushes yet
        d, p = np.concatenate([[0.0], d]), np.concatenate([[0.0], p])
    return lambda degree: float(np.interp(degree, d, p))
