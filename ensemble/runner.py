"""The Monte Carlo runner: every case of a sweep times every realization, on a joblib pool.

No physics lives here (the parallel path reuses the single-run function): the runner maps
a realization function, :func:`ensemble.realization.simulate_realization` by default, over
``(case, realization)`` tasks and keeps the books.

Cases
    :func:`ensemble.config.expand_sweep` gives one case per point of the ``[sweep]`` grid, in grid
    order. A case is named after its swept values, ``"binder.thickness_ratio=0.25"``, several keys
    joined by ``","`` in the order of ``[sweep]``. A config without a sweep has one case named
    ``""``: the case name says what varies inside an ensemble, the scene is named in the config and
    metadata, and renaming the scene then changes neither the seeds nor the tables.
Seeds
    Realization ``r`` of case ``c`` gets ``SeedSequence(entropy=ensemble.seed,
    spawn_key=(crc32(c), r))``, turned into a 63-bit integer that is what the realization function
    receives and what ``runs.parquet`` stores in ``seed``. So the seed of a realization depends on
    nothing but (seed, case, realization), not on the number of jobs, the backend or the order of
    completion, and the stored integer alone reproduces the realization.
Resuming
    Each finished realization is written at once, atomically, to ``DIR/parts/<case key>/``
    (``rNNNNNN.steps.parquet``, ``rNNNNNN.snapshots.parquet`` if any, then
    ``rNNNNNN.run.parquet`` last, which marks it finished). The case key hashes the case's resolved
    config (without ``ensemble.realizations``) and name, so a re-run with the same config computes
    only the realizations that have no run part, a run with more realizations adds the missing ones,
    and a changed config starts new parts. Failed realizations are finished too (a seed that fails
    fails again); ``fresh=True`` starts over.
Tables
    When every task has a part, the parts are consolidated, sorted by case (grid order) then
    realization, into ``runs.parquet``, ``steps.parquet``, ``snapshots.parquet`` (when any),
    ``summary.parquet`` (:mod:`ensemble.reducer`) and ``config.toml``. Everything in them but the
    ``wall_s`` timings is identical bit for bit whatever the jobs or backend.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import logging
import shutil
import sys
import time
import traceback
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

import ensemble
from ensemble import io
from ensemble.config import Config, config_hash, config_to_toml, expand_sweep
from ensemble.realization import RealizationResult, simulate_realization
from ensemble.reducer import reduce_holds, reduce_steps
from ensemble.tables import RUNS_COLUMNS, SNAPSHOT_COLUMNS, STEPS_COLUMNS

__all__ = [
    "BACKENDS",
    "SEED_SCHEME",
    "Case",
    "Task",
    "EnsembleResult",
    "case_name",
    "realization_seed",
    "plan_cases",
    "plan_tasks",
    "run_ensemble",
    "consolidate",
    "TABLE_FILES",
]

log = logging.getLogger(__name__)

BACKENDS = ("loky", "dask")
SEED_SCHEME = (
    "SeedSequence(entropy=seed, spawn_key=(zlib.crc32(case.encode()), realization))"
    ".generate_state(1, uint64)[0] >> 1"
)
TABLE_FILES = (
    "runs.parquet",
    "steps.parquet",
    "snapshots.parquet",
    "failures.parquet",
    "summary.parquet",
    "config.toml",
    "holds.parquet",
)

# Types of the runs.parquet columns (nullable: a failed run leaves some out).
_RUN_TYPES = {
    "case": pa.string(),
    "realization": pa.int64(),
    "seed": pa.int64(),
    "status": pa.string(),
    "error": pa.string(),
    "wall_s": pa.float64(),
    "steps": pa.int64(),
    "n_particles": pa.int64(),
    "initial_porosity": pa.float64(),
    "final_compaction_degree": pa.float64(),
    "max_residual": pa.float64(),
    "max_core_overlap_mm": pa.float64(),
    "retriangulations": pa.int64(),
    "failure_degree": pa.float64(),
    "failure_snapshot": pa.string(),
}

# the lattices of the failing steps of failed realizations (one table for the run)
FAILURES_FILE = TABLE_FILES[3]
# the held states of load control averaged over realizations (ensemble.reducer.reduce_holds)
HOLDS_FILE = TABLE_FILES[6]

_EMPTY_STEPS_TYPES = {"case": pa.string(), "realization": pa.int64(), "step": pa.int64()}

RealizationFn = Callable[..., RealizationResult]


# ---------------------------------------------------------------------------------------------
# Planning: cases, seeds, tasks
# ---------------------------------------------------------------------------------------------
def _format_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_format_value(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def case_name(point: dict[str, Any]) -> str:
    """Name of a sweep point: ``"key=value"`` joined by ``","``; ``""`` without a sweep."""
    return ",".join(f"{key}={_format_value(value)}" for key, value in point.items())


def realization_seed(seed: int, case: str, realization: int) -> int:
    """The 63-bit seed of one realization, keyed by (seed, case, realization) only.

    ``SeedSequence(entropy=seed, spawn_key=(crc32(case), realization))`` hashes the three into an
    independent stream; its first 64-bit word, halved to fit a signed int64 column, is the seed.
    """
    ss = np.random.SeedSequence(
        entropy=int(seed), spawn_key=(zlib.crc32(case.encode()), int(realization))
    )
    return int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


@dataclass(frozen=True)
class Case:
    """One point of the sweep: its name, swept values, resolved config and parts directory key."""

    index: int
    name: str
    point: dict[str, Any]
    cfg: Config
    key: str


@dataclass(frozen=True)
class Task:
    """One realization to run."""

    case: Case
    realization: int
    seed: int


def _case_key(cfg: Config, name: str) -> str:
    # ensemble.realizations is left out so that asking for more realizations reuses the first ones.
    neutral = cfg.replace(ensemble=dataclasses.replace(cfg.ensemble, realizations=1))
    text = f"{config_hash(neutral)}|{name}"
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def plan_cases(cfg: Config) -> list[Case]:
    """The cases of ``cfg``: one per point of its ``[sweep]`` grid, in grid order."""
    cases = []
    for index, (point, case_cfg) in enumerate(expand_sweep(cfg)):
        name = case_name(point)
        cases.append(Case(index, name, dict(point), case_cfg, _case_key(case_cfg, name)))
    return cases


def plan_tasks(cases: list[Case], realizations: int, seed: int) -> list[Task]:
    """Every (case, realization) task, sorted by case then realization."""
    return [
        Task(case, r, realization_seed(seed, case.name, r))
        for case in cases
        for r in range(realizations)
    ]


# ---------------------------------------------------------------------------------------------
# Parts: one realization on disk
# ---------------------------------------------------------------------------------------------
def _part_stem(out_dir: Path, task: Task) -> Path:
    return out_dir / "parts" / task.case.key / f"r{task.realization:06d}"


def _run_part(out_dir: Path, task: Task) -> Path:
    return _part_stem(out_dir, task).with_suffix(".run.parquet")


def _steps_part(out_dir: Path, task: Task) -> Path:
    return _part_stem(out_dir, task).with_suffix(".steps.parquet")


def _snapshots_part(out_dir: Path, task: Task) -> Path:
    return _part_stem(out_dir, task).with_suffix(".snapshots.parquet")


def _failure_part(out_dir: Path, task: Task) -> Path:
    return _part_stem(out_dir, task).with_suffix(".failure.parquet")


def _run_table(run: dict[str, Any]) -> pa.Table:
    arrays, names = [], []
    for key in [*RUNS_COLUMNS, *[k for k in run if k not in RUNS_COLUMNS]]:
        value = run.get(key)
        typ = _RUN_TYPES.get(key)
        if typ is not None and value is not None and pa.types.is_integer(typ):
            value = int(value)
        if typ is not None and value is not None and pa.types.is_floating(typ):
            value = float(value)
        arrays.append(pa.array([value], type=typ))
        names.append(key)
    return pa.Table.from_arrays(arrays, names=names)


def _ordered(frame: pd.DataFrame, first: list[str]) -> pd.DataFrame:
    cols = [c for c in first if c in frame.columns] + [c for c in frame.columns if c not in first]
    return frame[cols]


def _write_part(out_dir: Path, task: Task, result: RealizationResult) -> None:
    """Write one realization; the run part goes last and marks the realization finished."""
    steps = result.steps
    if steps is not None and len(steps):
        io.write_table(_steps_part(out_dir, task), _ordered(steps, STEPS_COLUMNS))
    else:
        _steps_part(out_dir, task).unlink(missing_ok=True)
    snaps = result.snapshots
    if snaps is not None and len(snaps):
        io.write_table(_snapshots_part(out_dir, task), _ordered(snaps, SNAPSHOT_COLUMNS))
    else:
        _snapshots_part(out_dir, task).unlink(missing_ok=True)
    run = dict(result.run)
    if result.failure is not None and len(result.failure):
        io.write_table(_failure_part(out_dir, task), _ordered(result.failure, SNAPSHOT_COLUMNS))
        run["failure_snapshot"] = FAILURES_FILE  # where the failing lattice is
    else:
        _failure_part(out_dir, task).unlink(missing_ok=True)
    io.write_table(_run_part(out_dir, task), _run_table(run))


def _failed_result(task: Task, error: str, wall_s: float) -> RealizationResult:
    run = dict.fromkeys(RUNS_COLUMNS)
    run.update(
        case=task.case.name,
        realization=task.realization,
        seed=task.seed,
        status="failed",
        error=error,
        wall_s=wall_s,
    )
    return RealizationResult(run=run, steps=pd.DataFrame())


def _execute(fn: RealizationFn, task: Task) -> tuple[Task, RealizationResult]:
    """Worker side: run one realization; an exception becomes a failed record, not a dead pool."""
    t0 = time.perf_counter()
    try:
        result = fn(task.case.cfg, task.seed, case=task.case.name, realization=task.realization)
    except Exception as exc:  # noqa: BLE001 - one bad realization must not stop the others
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" (at {tb[-1].filename}:{tb[-1].lineno})" if tb else ""
        error = f"{type(exc).__name__}: {exc}{where}"
        return task, _failed_result(task, error, time.perf_counter() - t0)
    # The runner, not the realization, is the authority on the labels.
    result.run.update(case=task.case.name, realization=task.realization, seed=task.seed)
    for frame in (result.steps, result.snapshots):
        if frame is not None and len(frame):
            frame["case"] = task.case.name
            frame["realization"] = task.realization
    result.particles = None  # not a runner table; spare the transfer back
    return task, result


# ---------------------------------------------------------------------------------------------
# Backends
# ---------------------------------------------------------------------------------------------
@contextlib.contextmanager
def _backend(backend: str, jobs: int, scheduler: str | None) -> Iterator[dict[str, Any]]:
    """joblib ``Parallel`` keywords for the backend; a Dask client lives as long as the context."""
    if backend == "loky":
        yield {"n_jobs": jobs, "backend": "loky"}
        return
    if backend != "dask":
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - the dask extra is missing
        raise RuntimeError(
            "--backend dask needs the dask extra: pip install 'granular-lattice[dask]'"
        ) from exc
    import joblib

    if not log.isEnabledFor(logging.INFO):  # distributed logs at INFO through the root handler
        logging.getLogger("distributed").setLevel(logging.WARNING)
    with contextlib.ExitStack() as stack:
        if scheduler:
            client = stack.enter_context(Client(scheduler))
        else:
            cluster = stack.enter_context(
                # ":0": a free port, so that two runs on one machine do not fight over 8787.
                LocalCluster(n_workers=jobs, threads_per_worker=1, dashboard_address=":0")
            )
            client = stack.enter_context(Client(cluster))
        log.info("dask backend on %s", client.scheduler.address)
        with joblib.parallel_config(backend="dask"):
            yield {"n_jobs": -1}


# ---------------------------------------------------------------------------------------------
# The ensemble
# ---------------------------------------------------------------------------------------------
@dataclass
class EnsembleResult:
    """What :func:`run_ensemble` did: the tables it wrote and how many realizations it computed."""

    out_dir: Path
    runs: pd.DataFrame
    summary: pd.DataFrame
    computed: int
    reused: int
    swept_keys: list[str] = field(default_factory=list)

    @property
    def failed(self) -> pd.DataFrame:
        """The runs rows with ``status = "failed"`` (``jammed`` is a result, not a failure)."""
        return self.runs[~self.runs["status"].isin(("ok", "jammed"))]


def _metadata(cfg: Config, cases: list[Case]) -> dict[str, Any]:
    return {
        "version": ensemble.__version__,
        "config_hash": config_hash(cfg),
        "config": config_to_toml(cfg),
        "seeds": {
            "seed": cfg.ensemble.seed,
            "realizations": cfg.ensemble.realizations,
            "scheme": SEED_SCHEME,
            "cases": {c.name: zlib.crc32(c.name.encode()) for c in cases},
        },
    }


def _clear(out_dir: Path) -> None:
    shutil.rmtree(out_dir / "parts", ignore_errors=True)
    for name in TABLE_FILES:
        path = out_dir / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


def run_ensemble(
    cfg: Config,
    out_dir: str | Path,
    *,
    jobs: int = 1,
    backend: str = "loky",
    scheduler: str | None = None,
    fresh: bool = False,
    realization_fn: RealizationFn = simulate_realization,
    progress: bool = False,
) -> EnsembleResult:
    """Run every realization of every case of ``cfg`` and write the tables to ``out_dir``.

    Parameters
    ----------
    cfg : Config
        The resolved config, its ``[sweep]`` included; ``ensemble.realizations`` and
        ``ensemble.seed`` say how many realizations per case and from which seed.
    out_dir : str or Path
        Output directory (created). Finished parts found there are reused unless ``fresh``.
    jobs : int
        Worker processes (loky) or local Dask workers when no ``scheduler`` is given; 1 runs in
        this process.
    backend : {"loky", "dask"}
        joblib backend. ``"dask"`` runs the same joblib calls on a dask.distributed cluster.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); a LocalCluster of ``jobs``
        workers when omitted.
    fresh : bool
        Delete the parts and tables of a previous run in ``out_dir`` first.
    realization_fn : callable
        ``realization_fn(cfg, seed, case=..., realization=...) -> RealizationResult``; default
        :func:`ensemble.realization.simulate_realization`. Must be picklable for a pool.
    progress : bool
        A tqdm bar on stderr: realizations done, failed, elapsed, ETA.

    Returns
    -------
    EnsembleResult
        The runs and summary frames as written; ``failed`` lists the failed realizations.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    out_dir = Path(out_dir)
    if fresh:
        _clear(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cases = plan_cases(cfg)
    tasks = plan_tasks(cases, cfg.ensemble.realizations, cfg.ensemble.seed)
    todo = [t for t in tasks if not _run_part(out_dir, t).exists()]
    reused = len(tasks) - len(todo)
    if reused:
        log.info("resuming: %d of %d realizations already finished", reused, len(tasks))
    _compute(todo, out_dir, jobs, backend, scheduler, realization_fn, progress, len(tasks), reused)
    runs, summary = consolidate(cfg, out_dir, cases, tasks)
    return EnsembleResult(
        out_dir=out_dir,
        runs=runs,
        summary=summary,
        computed=len(todo),
        reused=reused,
        swept_keys=list(cfg.sweep),
    )


def _compute(
    todo: list[Task],
    out_dir: Path,
    jobs: int,
    backend: str,
    scheduler: str | None,
    fn: RealizationFn,
    progress: bool,
    total: int,
    reused: int,
) -> None:
    from joblib import Parallel, delayed
    from tqdm import tqdm

    bar = tqdm(
        total=total,
        initial=reused,
        desc="realizations",
        unit="real",
        file=sys.stderr,
        disable=not progress,
        dynamic_ncols=True,
    )
    failed = 0
    bar.set_postfix(failed=failed)
    try:
        if not todo:
            return
        if jobs == 1 and backend == "loky":
            results = (_execute(fn, t) for t in todo)
        else:
            stack = contextlib.ExitStack()
            kwargs = stack.enter_context(_backend(backend, jobs, scheduler))
            # batch_size=1: a realization is saved as soon as it ends, not with its batch.
            parallel = Parallel(**kwargs, batch_size=1, return_as="generator_unordered")
            results = _closing(parallel(delayed(_execute)(fn, t) for t in todo), stack)
        for task, result in results:
            _write_part(out_dir, task, result)
            if result.run.get("status") not in ("ok", "jammed"):
                failed += 1
                what = f"case {task.case.name!r} " if task.case.name else ""
                message = f"{what}realization {task.realization} failed: {result.run.get('error')}"
                if progress:
                    bar.write(message, file=sys.stderr)  # above the bar, not through it
                else:
                    log.warning(message)
            bar.set_postfix(failed=failed, refresh=False)
            bar.update(1)
    finally:
        bar.close()


def _closing(results: Iterator, stack: contextlib.ExitStack) -> Iterator:
    with stack:
        yield from results


# ---------------------------------------------------------------------------------------------
# Consolidation
# ---------------------------------------------------------------------------------------------
def _sweep_types(cfg: Config) -> dict[str, pa.DataType]:
    return {key: pa.array(list(values)).type for key, values in cfg.sweep.items()}


def _frame_schema(paths: list[Path], first: list[str]) -> pa.Schema | None:
    """Schema of the first part, columns in table order (``first`` then the extras)."""
    for path in paths:
        schema = pq.read_schema(path).remove_metadata()
        names = [c for c in first if c in schema.names] + [
            c for c in schema.names if c not in first
        ]
        return pa.schema([schema.field(n) for n in names])
    return None


def _stream_parts(paths: list[Path]) -> Iterator[pa.Table]:
    for path in paths:
        yield pq.read_table(path)


def consolidate(
    cfg: Config, out_dir: Path, cases: list[Case], tasks: list[Task]
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Gather the parts of ``tasks`` into the tables of ``out_dir``; return (runs, summary)."""
    meta = _metadata(cfg, cases)
    sweep_types = _sweep_types(cfg)
    run_tables = []
    for task in tasks:
        table = pq.read_table(_run_part(out_dir, task)).replace_schema_metadata(None)
        for key, typ in sweep_types.items():
            table = table.append_column(key, pa.array([task.case.point[key]], type=typ))
        run_tables.append(table)
    runs = pa.concat_tables(run_tables, promote_options="permissive")
    known = {*RUNS_COLUMNS, *sweep_types}
    extras = [n for n in runs.column_names if n not in known]
    runs = runs.select([*RUNS_COLUMNS, *sweep_types, *extras])
    io.write_table(out_dir / "runs.parquet", runs, meta)

    status = runs.column("status").to_pylist()
    ok: dict[str, list[int]] = {c.name: [] for c in cases}
    jammed: dict[str, list[int]] = {c.name: [] for c in cases}
    for task, st in zip(tasks, status, strict=True):
        if st == "ok":
            ok[task.case.name].append(task.realization)
        elif st == "jammed":
            jammed[task.case.name].append(task.realization)

    steps_paths = [p for t in tasks if (p := _steps_part(out_dir, t)).exists()]
    steps_path = out_dir / "steps.parquet"
    schema = _frame_schema(steps_paths, STEPS_COLUMNS)
    if schema is None:  # every realization failed before stage 2: an empty table, all columns
        schema = pa.schema([(c, _EMPTY_STEPS_TYPES.get(c, pa.float64())) for c in STEPS_COLUMNS])
    io.write_stream(steps_path, _stream_parts(steps_paths), schema, meta)

    snap_paths = [p for t in tasks if (p := _snapshots_part(out_dir, t)).exists()]
    snap_schema = _frame_schema(snap_paths, SNAPSHOT_COLUMNS)
    if snap_schema is not None:
        io.write_stream(out_dir / "snapshots.parquet", _stream_parts(snap_paths), snap_schema, meta)
    else:
        (out_dir / "snapshots.parquet").unlink(missing_ok=True)
    fail_paths = [p for t in tasks if (p := _failure_part(out_dir, t)).exists()]
    fail_schema = _frame_schema(fail_paths, SNAPSHOT_COLUMNS)
    if fail_schema is not None:
        io.write_stream(out_dir / FAILURES_FILE, _stream_parts(fail_paths), fail_schema, meta)
    else:
        (out_dir / FAILURES_FILE).unlink(missing_ok=True)

    summary = reduce_steps(
        steps_path,
        ok,
        record_every={c.name: c.cfg.output.record_every for c in cases},
        swept={c.name: c.point for c in cases},
        partial=jammed,
    )
    summary_table = pa.Table.from_pandas(summary, preserve_index=False)
    for key, typ in sweep_types.items():
        i = summary_table.schema.get_field_index(key)
        if i >= 0:  # absent when no case has an ok realization
            summary_table = summary_table.set_column(i, key, summary_table.column(key).cast(typ))
    io.write_table(out_dir / "summary.parquet", summary_table, meta)
    if any(c.cfg.loading.mode == "load" for c in cases):  # the held states (load control)
        holds = reduce_holds(runs.to_pandas(), swept={c.name: c.point for c in cases})
        io.write_table(out_dir / HOLDS_FILE, pa.Table.from_pandas(holds, preserve_index=False), meta)
    else:
        (out_dir / HOLDS_FILE).unlink(missing_ok=True)
    io.atomic_write_text(out_dir / "config.toml", config_to_toml(cfg))
    return runs.to_pandas(), summary
