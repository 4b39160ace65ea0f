"""Tables, styles and helpers shared by the figures (ensemble.plots)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser as a package
    import tomli as tomllib
from matplotlib.figure import Figure

from ensemble.io import read_frame, read_metadata
from ensemble.reducer import reduce_steps

# Fig. 4d / 12b,c: real contacts red (core) and blue (binder), 'no contact' (virtual) green.
BAR_COLOURS = {"core": "tab:red", "binder": "tab:blue", "none": "tab:green"}
_BAR_LABELS = {
    "core": "core contact",
    "binder": "binder contact",
    "none": "no contact (virtual bar)",
}
_CORE_FACE = "#7f7f7f"
_BINDER_FACE = "#eadfc8"

# Paper section 6 (Fig. 17c/d): maximum compaction reached in the tests, "approximately 3.5 %"
# for PC0.25 and "approximately 6.0 %" for PC0.30; keyed by the scene names of configs/.
MEASURED_MAX_COMPACTION = {
    "pervious-pc025": 0.035, "pervious-pc030": 0.060,
    "pervious-pc025-test": 0.035, "pervious-pc030-test": 0.060,  # the same tests under load control
}

# A point of k0 whose vertical pressure is below this fraction of the realization's largest is
# before the piston loads the packing: k0 is then a ratio of round-off forces (1e-12 MPa in the
# smoke scene against 1e-4 at the end), drawn hollow and left out of the Fig. 13a fit.
K0_LOADED_FRACTION = 1e-6

_TABLES = ("runs", "steps", "summary", "snapshots", "failures", "holds")
_DPI = 110


class TablesError(ValueError):
    """The directory holds no readable table (not a run or simulate output, or a broken file)."""


class FigureSkipped(Exception):
    """A figure whose data is absent; the message says which table or column and why."""


@dataclass(frozen=True)
class FigureOutcome:
    """What :func:`plot_directory` did with one figure: saved to ``path``, or skipped and why."""

    name: str
    paper: str
    path: Path | None = None
    reason: str | None = None


@dataclass
class Tables:
    """The tables of one directory and what the figures need from its config.

    Attributes
    ----------
    directory : Path
    runs, steps, summary, snapshots, failures : pandas.DataFrame or None
        The Parquet tables present (None when the file is absent).
    config : dict
        The resolved config (``config.toml``, else the Parquet provenance), empty if neither.
    missing : dict
        Table name to the reason it is absent.
    """

    directory: Path
    runs: pd.DataFrame | None = None
    steps: pd.DataFrame | None = None
    summary: pd.DataFrame | None = None
    snapshots: pd.DataFrame | None = None
    failures: pd.DataFrame | None = None  # the lattices of failing steps (failures.parquet)
    holds: pd.DataFrame | None = None  # load control: the held states (holds.parquet)
    config: dict[str, Any] = field(default_factory=dict)
    missing: dict[str, str] = field(default_factory=dict)

    @property
    def scene(self) -> str:
        return str(self.config.get("scene", {}).get("name") or self.directory.name)

    def config_value(self, section: str, key: str, default: Any = None) -> Any:
        return self.config.get(section, {}).get(key, default)

    def cases(self) -> list[str]:
        """The cases in the order of the first table that has them."""
        for frame in (self.runs, self.summary, self.steps, self.snapshots):
            if frame is not None and "case" in frame:
                return list(dict.fromkeys(frame["case"].astype(str)))
        return [""]

    def ok_realizations(self, case: str) -> list[int]:
        """Realizations of ``case`` with status ok (all those in steps when runs is absent)."""
        if self.runs is not None and {"case", "realization", "status"} <= set(self.runs):
            r = self.runs[(self.runs["case"] == case) & (self.runs["status"] == "ok")]
            return sorted(int(x) for x in r["realization"])
        if self.steps is not None:
            return sorted(
                int(x) for x in self.steps.loc[self.steps["case"] == case, "realization"].unique()
            )
        if self.snapshots is not None:
            s = self.snapshots
            return sorted(int(x) for x in s.loc[s["case"] == case, "realization"].unique())
        return []

    def n_label(self, cases: Sequence[str] | None = None) -> str:
        """``n = 4`` (realizations ok), or ``n = 3-4 per case`` when the cases differ."""
        ns = sorted({len(self.ok_realizations(c)) for c in (cases or self.cases())})
        if len(ns) == 1:
            return f"n = {ns[0]}"
        return f"n = {ns[0]}-{ns[-1]} per case"


def _read_optional(path: Path) -> pd.DataFrame | None:
    if not path.exists():
        return None
    try:
        return read_frame(path)
    except Exception as exc:  # pyarrow raises several types for a torn or foreign file
        raise TablesError(f"{path}: not a readable Parquet table ({exc})") from exc


def load_tables(directory: str | Path) -> Tables:
    """Read the tables of an ``ensemble run`` or ``ensemble simulate`` directory.

    Parameters
    ----------
    directory : str or Path
        The directory holding ``runs.parquet``, ``steps.parquet``, ``summary.parquet`` and/or
        ``snapshots.parquet`` (and ``config.toml``).

    Raises
    ------
    TablesError
        If ``directory`` is not a directory, holds none of the tables, or a table cannot be read.
    """
    directory = Path(directory)
    if not directory.exists():
        raise TablesError(f"{directory}: no such directory")
    if not directory.is_dir():
        raise TablesError(
            f"{directory}: not a directory (give the output directory of run/simulate)"
        )
    tables = Tables(directory=directory)
    for name in _TABLES:
        frame = _read_optional(directory / f"{name}.parquet")
        if frame is None:
            tables.missing[name] = f"no {name}.parquet in {directory}"
        else:
            if "case" in frame:
                frame["case"] = frame["case"].fillna("").astype(str)
            setattr(tables, name, frame)
    if len(tables.missing) == len(_TABLES):
        raise TablesError(
            f"{directory}: none of {', '.join(n + '.parquet' for n in _TABLES)} "
            "(not an `ensemble run` or `ensemble simulate` output)"
        )
    tables.config = _read_config(directory, tables)
    return tables


def _read_config(directory: Path, tables: Tables) -> dict[str, Any]:
    path = directory / "config.toml"
    if path.exists():
        try:
            return tomllib.loads(path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError):
            pass
    for name in _TABLES:
        if getattr(tables, name) is not None:
            text = read_metadata(directory / f"{name}.parquet").get("config")
            if isinstance(text, str):
                try:
                    return tomllib.loads(text)
                except tomllib.TOMLDecodeError:
                    continue
    return {}


# ---------------------------------------------------------------------------------------------
# helpers


def _need(tables: Tables, name: str, columns: Iterable[str] = (), why: str = "") -> pd.DataFrame:
    frame = getattr(tables, name)
    if frame is None:
        raise FigureSkipped(
            tables.missing.get(name, f"no {name}.parquet") + (f" ({why})" if why else "")
        )
    absent = [c for c in columns if c not in frame]
    if absent:
        raise FigureSkipped(f"{name}.parquet has no column {', '.join(absent)}")
    if frame.empty:
        raise FigureSkipped(f"{name}.parquet has no rows")
    return frame


def _mean_curves(tables: Tables, quantities: Sequence[str]) -> tuple[pd.DataFrame, str]:
    """``summary.parquet``, or the reducer run on ``steps.parquet`` when there is no summary.

    Returns the frame (columns ``case``, ``compaction_degree``, ``n``, ``<q>_mean``, ``<q>_ci95``)
    and a note on its source for the figure.
    """
    wanted = [f"{q}_{s}" for q in quantities for s in ("mean", "ci95")]
    if tables.summary is not None and set(wanted) <= set(tables.summary) and len(tables.summary):
        return tables.summary, "mean and 95 % CI of the mean (summary.parquet)"
    steps = _need(
        tables,
        "steps",
        ["case", "realization", "step", "compaction_degree", *quantities],
        why="and no summary.parquet",
    )
    ok = {c: tables.ok_realizations(c) for c in tables.cases()}
    record_every = float(tables.config_value("output", "record_every", 0.001))
    reduced = reduce_steps(steps, ok, record_every, quantities=quantities)
    if reduced.empty:
        raise FigureSkipped("steps.parquet holds no ok realization")
    if int(reduced["n"].max()) == 1:
        return reduced, "one realization (steps.parquet)"
    return reduced, "mean and 95 % CI of the mean (from steps.parquet; no summary.parquet)"


def _case_label(tables: Tables, case: str) -> str:
    return case if case else tables.scene


def _case_colours(cases: Sequence[str]) -> dict[str, str]:
    return {c: f"C{k % 10}" for k, c in enumerate(cases)}


def _title(
    fig: Figure, tables: Tables, what: str, paper: str, cases: Sequence[str] | None = None
) -> None:
    fig.suptitle(
        f"{tables.scene}: {what}  ({tables.n_label(cases)}; cf. paper {paper})", fontsize=11
    )


def _band(ax, x, mean, half, colour, gid, alpha=0.25, **kw):
    """Shade ``mean ± half`` where the half-width is finite (n = 1 has none)."""
    half = np.asarray(half, dtype=float)
    if not np.isfinite(half).any():
        return None
    half = np.where(np.isfinite(half), half, 0.0)
    poly = ax.fill_between(x, mean - half, mean + half, color=colour, alpha=alpha, lw=0, **kw)
    poly.set_gid(gid)
    return poly


def _legend(fig: Figure, ax, cases: Sequence[str], handles=None) -> None:
    """In the axes for one case; below them for a sweep, where it would hide the data."""
    if handles is None:
        handles, _ = ax.get_legend_handles_labels()
    if len(cases) > 1:
        longest = max((len(h.get_label()) for h in handles), default=0)
        ncol = 2 if longest <= 55 else 1
        fig.legend(handles=handles, loc="outside lower center", ncol=ncol, fontsize=8)
    else:
        ax.legend(handles=handles, fontsize=8)


def _sci(ax, axis: str = "y") -> None:
    """Pressures of 1e-4 MPa read as 1.5 x 10^-4, not 0.00015."""
    ax.ticklabel_format(axis=axis, style="sci", scilimits=(-2, 4), useMathText=True)


def _percent(x) -> np.ndarray:
    return 100.0 * np.asarray(x, dtype=float)
