"""The packing handed from stage 1 to stage 2: disk centres and radii in a box (docs/model.md, Stage 1)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ensemble.tables import PARTICLES_COLUMNS

__all__ = ["Packing"]


@dataclass(frozen=True)
class Packing:
    """Biphasic disks at rest in a ``width_mm x height_mm`` box with a rigid floor and side walls.

    Attributes
    ----------
    x_mm, y_mm : float64 arrays
        Centres; the floor is ``y = 0``, the left wall ``x = 0``.
    r_core_mm : float64 array
        Rigid inner core radius ``Ric`` (0 for a fully deformable disk).
    r_mm : float64 array
        Total radius ``Rp = Ric + t`` (core plus binder).
    width_mm, height_mm : float
        Box width and sample height (the compaction line).
    info : dict
        What stage 1 reports: ``porosity``, ``target_porosity``, ``grading_asked`` and
        ``grading_reached`` (area fractions by core diameter), ``n_removed``, ``n_dropped``,
        ``wall_s`` and more (see :func:`ensemble.packing.pack`).
    """

    x_mm: np.ndarray
    y_mm: np.ndarray
    r_core_mm: np.ndarray
    r_mm: np.ndarray
    width_mm: float
    height_mm: float
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("x_mm", "y_mm", "r_core_mm", "r_mm"):
            arr = np.ascontiguousarray(getattr(self, name), dtype=np.float64)
            object.__setattr__(self, name, arr)
        n = len(self.x_mm)
        if not all(len(getattr(self, a)) == n for a in ("y_mm", "r_core_mm", "r_mm")):
            raise ValueError("x_mm, y_mm, r_core_mm and r_mm must have the same length")
        object.__setattr__(self, "width_mm", float(self.width_mm))
        object.__setattr__(self, "height_mm", float(self.height_mm))

    def __len__(self) -> int:
        return len(self.x_mm)

    def to_frame(self) -> pd.DataFrame:
        """The particles table (``ensemble pack``): ``particle, x_mm, y_mm, r_core_mm, r_mm``."""
        return pd.DataFrame(
            {
                "particle": np.arange(len(self.x_mm), dtype=np.int64),
                "x_mm": self.x_mm,
                "y_mm": self.y_mm,
                "r_core_mm": self.r_core_mm,
                "r_mm": self.r_mm,
            },
            columns=PARTICLES_COLUMNS,
        )

    @classmethod
    def from_frame(cls, df: pd.DataFrame, width_mm: float, height_mm: float) -> Packing:
        """Rebuild a packing from a particles table (ordered by ``particle``); ``info`` is empty."""
        missing = [c for c in PARTICLES_COLUMNS if c not in df.columns]
        if missing:
            raise ValueError(f"particles table lacks columns {missing}")
        df = df.sort_values("particle")
        return cls(
            x_mm=df["x_mm"].to_numpy(np.float64),
            y_mm=df["y_mm"].to_numpy(np.float64),
            r_core_mm=df["r_core_mm"].to_numpy(np.float64),
            r_mm=df["r_mm"].to_numpy(np.float64),
            width_mm=width_mm,
            height_mm=height_mm,
        )
