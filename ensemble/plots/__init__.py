"""The paper's figures drawn from the tables of a run or simulate directory (matplotlib, Agg).

Each figure function takes the :class:`Tables` of a directory and returns a
:class:`matplotlib.figure.Figure` (made without pyplot, so no display and no global state), or
raises :class:`FigureSkipped` saying which table or column it lacks. :func:`plot_directory` draws
every figure the tables allow and saves them; ``ensemble plot DIR`` is a thin shell over it.

Every data artist carries a ``gid`` (``"mean:<case>:<quantity>"``, ``"band:..."``, ``"points:..."``,
``"fit:..."``, ``"bars:<type>"``, ...) so that tests and users can find the drawn data again.

Figures (paper numbers): contact-type shares against compaction degree (Fig. 12a), the lattice at
the snapshots (Fig. 4d, 5, 12b/c), k0 against compaction degree (Fig. 13a), vertical and
horizontal pressures against compaction degree (Fig. 13b), force against displacement of a
two-particle scene (Fig. 14b), density against pressure (Fig. 15), stress against strain
(Fig. 17c/d).
"""

from __future__ import annotations

import io
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ensemble.io import atomic_write_bytes
from ensemble.plots._common import (
    _DPI,
    BAR_COLOURS,
    MEASURED_MAX_COMPACTION,
    FigureOutcome,
    FigureSkipped,
    Tables,
    TablesError,
    load_tables,
)
from ensemble.plots.creep import creep_figure
from ensemble.plots.failure import failed_realizations, failure_figure
from ensemble.plots.lattice import lattice_figure
from ensemble.plots.loads import (
    density_pressure_figure,
    k0_figure,
    pair_force_figure,
    parse_measured,
    pressures_figure,
    stress_strain_figure,
)
from ensemble.plots.shares import contact_shares_figure

__all__ = [
    "BAR_COLOURS",
    "FIGURES",
    "MEASURED_MAX_COMPACTION",
    "FigureSkipped",
    "FigureOutcome",
    "Tables",
    "TablesError",
    "load_tables",
    "contact_shares_figure",
    "lattice_figure",
    "failure_figure",
    "k0_figure",
    "pressures_figure",
    "pair_force_figure",
    "density_pressure_figure",
    "stress_strain_figure",
    "creep_figure",
    "parse_measured",
    "save_figure",
    "plot_directory",
]


# ---------------------------------------------------------------------------------------------
# all of them


FIGURES: tuple[tuple[str, str, Callable[..., Figure]], ...] = (
    ("contact-shares", "Fig. 12a", contact_shares_figure),
    ("lattice", "Fig. 4d, 5, 12b/c", lattice_figure),
    ("k0", "Fig. 13a", k0_figure),
    ("pressures", "Fig. 13b", pressures_figure),
    ("pair-force", "Fig. 14b", pair_force_figure),
    ("density-pressure", "Fig. 15", density_pressure_figure),
    ("stress-strain", "Fig. 17c/d", stress_strain_figure),
    ("creep", "Fig. 17a/b", creep_figure),
    ("failure", "why a realization stopped", failure_figure),
)
# failure figures drawn at most (one per failed realization)
MAX_FAILURE_FIGURES = 4


def _slug(case: str) -> str:
    return re.sub(r"[^A-Za-z0-9.=_-]+", "_", case).strip("_") or "case"


def save_figure(fig: Figure, path: str | Path, fmt: str = "png", dpi: int = _DPI) -> Path:
    """Render ``fig`` (Agg) and write it atomically to ``path`` (PNG with a 256-colour palette)."""
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi)
    data = buf.getvalue()
    if fmt == "png":
        data = _palette_png(data)
    return atomic_write_bytes(path, data)


def _palette_png(data: bytes) -> bytes:
    """The same picture with a 256-colour palette, about a third of the size (the smoke lattice:
    330 kB -> 90 kB). The figures are flat colours on an opaque white ground; the max-coverage
    palette keeps every pixel within 9/255 of its colour there (median cut turned the few red
    pixels of a legend brown). If any pixel moves by more than 16/255 the full-colour PNG is kept.
    Pillow comes with matplotlib."""
    from PIL import Image

    with Image.open(io.BytesIO(data)) as image:
        rgb = image.convert("RGB")
    palette = rgb.quantize(colors=256, method=Image.Quantize.MAXCOVERAGE)
    moved = np.abs(np.asarray(palette.convert("RGB"), dtype=np.int16) - np.asarray(rgb, np.int16))
    if moved.max() > 16:
        return data
    out = io.BytesIO()
    palette.save(out, format="PNG", optimize=True)
    return out.getvalue()


def plot_directory(
    directory: str | Path,
    out: str | Path | None = None,
    fmt: str = "png",
    measured: Sequence[tuple[float, float]] = (),
    realization: int | None = None,
    dpi: int = _DPI,
) -> list[FigureOutcome]:
    """Draw every figure the tables of ``directory`` allow and save them under ``out``.

    Parameters
    ----------
    directory : str or Path
        An ``ensemble run`` or ``ensemble simulate`` output directory.
    out : str or Path, optional
        Where the figures go (default ``directory/figures``).
    fmt : str
        File format understood by matplotlib (``png`` by default).
    measured : sequence of (strain, stress_MPa)
        Measured points for the stress-strain figure.
    realization : int, optional
        The realization drawn in the lattice figure (default the lowest-numbered ok one).
    dpi : int
        Resolution of raster formats (dots per inch).

    Returns
    -------
    list of FigureOutcome
        One per figure (the lattice one per case in a sweep): the file written, or why skipped.

    Raises
    ------
    TablesError
        If ``directory`` holds no readable table.
    """
    tables = load_tables(directory)
    out = Path(out) if out is not None else tables.directory / "figures"
    outcomes = []
    for name, paper, function in FIGURES:
        jobs: list[tuple[str, dict[str, Any]]] = [(name, {})]
        if name == "lattice":
            cases = tables.cases()
            jobs = [
                (
                    name if len(cases) == 1 else f"{name}-{_slug(c)}",
                    {"case": c, "realization": realization},
                )
                for c in cases
            ]
        elif name == "stress-strain":
            jobs = [(name, {"measured": measured})]
        elif name == "failure":
            pairs = failed_realizations(tables)[:MAX_FAILURE_FIGURES]
            jobs = [
                (f"failure-{_slug(c) + '-' if c else ''}r{r}", {"case": c, "realization": r})
                for c, r in pairs
            ] or [(name, {})]
        for file_name, kwargs in jobs:
            try:
                fig = function(tables, **kwargs)
            except FigureSkipped as why:
                outcomes.append(FigureOutcome(file_name, paper, reason=str(why)))
                continue
            path = save_figure(fig, out / f"{file_name}.{fmt}", fmt=fmt, dpi=dpi)
            outcomes.append(FigureOutcome(file_name, paper, path=path))
    return outcomes
