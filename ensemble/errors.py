"""The errors of a realization, in a module of their own so that every stage can raise them."""

from __future__ import annotations

from typing import Any

__all__ = ["SimulationError", "Jammed"]


class SimulationError(RuntimeError):
    """A realization could not be completed for a physical or numerical reason (named in the text).

    Stage 2 hands over what it did up to the failure: ``steps`` (the rows of ``steps.parquet``
    recorded so far), ``snapshot`` (the particles and bars of the failing step, with the increments
    the step tried in ``ux_mm``, ``uy_mm``) and ``degree`` (the compaction degree the step was to
    reach); ``summary`` the run's counters up to the failure (steps taken, cut-backs, refused
    steps, Newton iterations, ...: the columns of ``runs.parquet``); each is None where the failure
    came before stage 2.
    """

    def __init__(self, message: str, *, steps: Any = None, snapshot: Any = None,
                 snapshots: Any = None, degree: float | None = None,
                 summary: dict | None = None):  # fmt: skip
        super().__init__(message)
        self.steps = steps
        self.snapshot = snapshot
        self.snapshots = snapshots  # the snapshots asked for and taken before the failure
        self.degree = degree
        self.summary = summary


class Jammed(SimulationError):
    """Bare rigid cores that cannot compact further: a chain of core contacts spans the sample
    from the piston to the floor and no sub-step of the cut-back goes on (docs/robustness.md).

    The physical limit of rigid disks, not a solver failure: the realization ends with status
    ``jammed`` at ``degree``, its steps kept and counted by the reducer up to there.
    """
