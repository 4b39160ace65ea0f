"""One realization: stage 1 (random fall) then stage 2 (compaction), never raising for physics.

This is the single-run function that the Monte Carlo runner maps over its pool (the parallel
path reuses the single-run function). A realization that fails (no convergence, a mechanism that
retriangulation cannot cure, an unreachable porosity) comes back with ``status = "failed"`` and the
reason in ``error``; only programming errors propagate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ensemble.config import Config, ConfigError
from ensemble.errors import Jammed, SimulationError
from ensemble.tables import RUNS_COLUMNS

__all__ = ["RealizationResult", "SimulationError", "simulate_realization", "make_rng"]


@dataclass
class RealizationResult:
    """What one realization hands back to the runner.

    run : dict
        One row of ``runs.parquet`` (the RUNS_COLUMNS keys; the runner adds the swept keys).
    steps : pandas.DataFrame
        The recorded rows of ``steps.parquet`` (STEPS_COLUMNS); empty when the realization failed
        before stage 2.
    snapshots : pandas.DataFrame or None
        Rows of ``snapshots.parquet`` when ``output.snapshots_at`` or ``output.snapshot_every`` asks.
    particles : pandas.DataFrame or None
        The stage-1 packing (PARTICLES_COLUMNS).
    failure : pandas.DataFrame or None
        A realization that failed in stage 2: the particles and bars of the failing step (the
        snapshot columns, and the increments it tried in ``ux_mm``, ``uy_mm``).
    """

    run: dict
    steps: pd.DataFrame
    snapshots: pd.DataFrame | None = None
    particles: pd.DataFrame | None = None
    failure: pd.DataFrame | None = None


def make_rng(seed: int | np.random.SeedSequence) -> np.random.Generator:
    """The realization's generator: one ``SeedSequence`` per realization, kernels never own it."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(int(seed))
    return np.random.Generator(np.random.PCG64(ss))


def _seed_int(seed: int | np.random.SeedSequence) -> int:
    if isinstance(seed, np.random.SeedSequence):
        return int(seed.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))
    return int(seed)


def simulate_realization(
    cfg: Config,
    seed: int | np.random.SeedSequence,
    case: str = "",
    realization: int = 0,
    progress: bool = False,
) -> RealizationResult:
    """Run stage 1 and stage 2 of one realization of ``cfg``.

    Parameters
    ----------
    cfg : Config
        A resolved config with no sweep left (one case).
    seed : int or numpy.random.SeedSequence
        The realization's seed; the same seed gives the same tables bit for bit.
    case, realization : str, int
        Labels copied into every row.
    progress : bool
        Show a progress bar of the compaction on stderr.
    """
    from ensemble.compaction import compact
    from ensemble.packing import pack

    t0 = time.perf_counter()
    run = {c: None for c in RUNS_COLUMNS}
    run.update(case=case, realization=int(realization), seed=_seed_int(seed), status="ok", error="")
    steps = pd.DataFrame()
    snapshots = None
    particles = None
    failure = None
    try:
        rng = make_rng(seed)
        packing = pack(cfg, rng)
        particles = packing.to_frame()
        run["n_particles"] = int(len(packing.x_mm))
        run["initial_porosity"] = float(packing.info["porosity"])
        result = compact(cfg, packing, progress=progress)
        steps = result.steps
        snapshots = result.snapshots
        run.update(result.summary)
    except (SimulationError, ConfigError, FloatingPointError, np.linalg.LinAlgError) as exc:
        # Jammed: the physical end of bare rigid cores, a result up to where they jammed
        jammed = isinstance(exc, Jammed)
        run["status"] = "jammed" if jammed else "failed"
        run["error"] = f"{type(exc).__name__}: {exc}"
        if isinstance(exc, SimulationError):
            # what stage 2 did up to the failure: its counters, its steps, and the lattice of the
            # failing step
            if exc.summary:
                run.update(exc.summary)
            if exc.steps is not None:
                steps = exc.steps
            failure = exc.snapshot
            snapshots = exc.snapshots
            run["failure_degree"] = exc.degree
            if jammed:
                run["final_compaction_degree"] = exc.degree
        if failure is not None:
            failure.insert(0, "realization", int(realization))
            failure.insert(0, "case", case)
    run["wall_s"] = time.perf_counter() - t0
    if len(steps):
        steps.insert(0, "realization", int(realization))
        steps.insert(0, "case", case)
        if snapshots is not None and len(snapshots):
            snapshots.insert(0, "realization", int(realization))
            snapshots.insert(0, "case", case)
    return RealizationResult(
        run=run, steps=steps, snapshots=snapshots, particles=particles, failure=failure
    )
