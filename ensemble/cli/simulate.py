"""``ensemble simulate CONFIG``: one realization, both stages, with a progress bar."""

from __future__ import annotations

import logging
import traceback
from pathlib import Path

import click

import ensemble
from ensemble.cli.options import config_argument, fail, load, set_option
from ensemble.compaction import wall_laws
from ensemble.config import config_hash, config_to_toml
from ensemble.io import atomic_write_text, write_table
from ensemble.realization import simulate_realization
from ensemble.runner import FAILURES_FILE, realization_seed
from ensemble.tables import RUNS_COLUMNS
from kernels.records import FRICTION


@click.command("simulate")
@config_argument
@click.option("--seed", type=int, help="Override ensemble.seed (the realization is number 0).")
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    help="Output directory (default results/<config stem>-simulate/).",
)
@click.option("--progress/--no-progress", default=True, help="Progress bar on stderr.")
@set_option
def command(
    config: Path, seed: int | None, out: Path | None, progress: bool, overrides: tuple[str, ...]
) -> None:
    """Run stage 1 and stage 2 of one realization of CONFIG.

    The realization is number 0 of the ensemble that ``ensemble run`` would make with the same
    config and seed, so its tables are the same rows. Writes steps.parquet, runs.parquet (one row),
    snapshots.parquet (when output.snapshots_at or output.snapshot_every asks), particles.parquet and config.toml.
    A realization that fails keeps its steps up to the failure and writes failures.parquet: the
    particles and bars of the failing step (``ensemble plot`` draws it).
    """
    cfg = load(config, overrides, **{"ensemble.seed": seed})
    if cfg.sweep:
        keys = ", ".join(cfg.sweep)
        fail(f"sweep = {{{keys}}}: simulate runs one case; pick a point with --set KEY=VALUE")
    out = out if out is not None else Path("results") / f"{config.stem}-simulate"
    seed_used = realization_seed(cfg.ensemble.seed, "", 0)
    try:
        result = simulate_realization(cfg, seed_used, case="", realization=0, progress=progress)
    except Exception as exc:  # a bug, not bad input: one line, and the traceback only with -v
        logging.getLogger(__name__).debug("simulate failed", exc_info=True)
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        fail(f"internal error {type(exc).__name__}{where}: {exc} (please report it; -vv shows the "
             "traceback)", status=1)
    meta = {
        "version": ensemble.__version__,
        "config_hash": config_hash(cfg),
        "config": config_to_toml(cfg),
        "seeds": {"seed": cfg.ensemble.seed, "realization": 0, "realization_seed": seed_used},
    }
    run = dict(result.run)
    import pandas as pd

    if result.failure is not None and len(result.failure):
        write_table(out / FAILURES_FILE, result.failure, meta)
        run["failure_snapshot"] = FAILURES_FILE
    columns = RUNS_COLUMNS + [k for k in run if k not in RUNS_COLUMNS]

    write_table(out / "runs.parquet", pd.DataFrame([run], columns=columns), meta)
    if len(result.steps):
        write_table(out / "steps.parquet", result.steps, meta)
    if result.snapshots is not None and len(result.snapshots):
        write_table(out / "snapshots.parquet", result.snapshots, meta)
    if result.particles is not None:
        write_table(out / "particles.parquet", result.particles, meta)
    atomic_write_text(out / "config.toml", config_to_toml(cfg))
    if run["status"] == "jammed":
        click.echo(f"{cfg.scene.name}: jammed at compaction degree {run['final_compaction_degree']:.4%}: "
                   f"{run['error']} (tables in {out}/)")
        return
    if run["status"] != "ok":
        # bad input found only once the scene is built (an unreachable porosity, a piston step too
        # coarse for the particles) exits 2 like any other bad input (README, Commands)
        status = 2 if str(run["error"]).startswith("ConfigError") else 1
        fail(f"realization failed: {run['error']} (tables in {out}/)", status=status)
    s = result.steps
    last = s.iloc[-1]
    click.echo(
        f"{cfg.scene.name}: {run['n_particles']} particles, initial porosity "
        f"{run['initial_porosity']:.4f}; {run['steps']} "
        + (f"adaptive steps (mean {last.time_s / max(run['steps'], 1):.3g} s)"
           if cfg.compaction.adaptive else f"steps of {run['dt_s']:.3g} s")
        + f" in "
        f"{run['wall_s']:.2f} s ({run['compaction_wall_s'] / max(run['steps'], 1) * 1e6:.0f} us/step)"
    )
    click.echo(
        f"  final compaction degree {run['final_compaction_degree']:.4%}; bars core/binder/none "
        f"{last.frac_core:.3f}/{last.frac_binder:.3f}/{last.frac_none:.3f}; k0 {last.k0:.3f}; "
        f"vertical pressure {last.vertical_pressure_MPa:.4g} MPa"
    )
    click.echo(
        f"  Newton iterations {run['newton_iterations']} ({run['newton_iterations'] / run['steps']:.2f}"
        f"/step), max residual {run['max_residual']:.2g}, retriangulations "
        f"{run['retriangulations']}, triangulation rebuilds {run['rebuilds']}, max core overlap "
        f"{run['max_core_overlap_mm']:.3g} mm"
    )
    click.echo(
        f"  step control: {run['substeps']} sub-steps, {run['cutbacks']} cut-backs, steps from "
        f"{run['min_dt_s']:.3g} to {run['max_dt_s']:.3g} s, {run['rearrangements']} rearrangement "
        f"passes"
        + (f", {run['trust_clips']} Newton corrections shortened to the trust region"
           if run.get("trust_clips", 0) else "")
        + (f", {run['rejected_steps']} steps refused for their error (adaptive, tolerance "
           f"{cfg.compaction.step_tolerance:g})" if cfg.compaction.adaptive else "")
    )
    if run.get("krylov_iterations", 0) or run.get("krylov_fallbacks", 0):
        click.echo(
            f"  linear solves (sparse factor, compaction.sparse_min_dof): {run['factorisations']} "
            f"factorisations, {run['krylov_iterations']} conjugate-gradient iterations on a kept factor, "
            f"{run['krylov_fallbacks']} solves refactored after compaction.krylov_iterations"
        )
    if FRICTION in wall_laws(cfg)[0]:  # the walls the kernels ran as Coulomb's (mu > 0)
        click.echo(
            f"  Coulomb walls: a sticking contact held at most {run['max_coulomb_excess_N']:.3g} N past "
            f"mu N; {run['coulomb_violations']} accepted solves past the force tolerance (contacts "
            f"held after a slide that went back, docs/model.md, Wall laws); a sliding contact "
            f"moved back against its slide by at most {run['max_coulomb_backslide_mm']:.3g} mm, "
            f"its Coulomb force doing at most {run['max_coulomb_backslide_work_mJ']:.3g} mJ along it"
        )
    if "held_load_N" in run:
        held = ", ".join(
            f"{f:.4g} N: {d:.3%}" for f, d in zip(run["held_load_N"], run["held_compaction_degree"], strict=True)
        )
        click.echo(
            f"  load control: compaction at the end of each hold {held} ({run['capped_steps']} steps "
            f"with the plate at its speed limit, compaction.velocity_mm_s)"
        )
    click.echo(f"tables in {out}/")
