"""``ensemble study CONFIG``: error against run time over a ladder of time steps and ensemble sizes."""

from __future__ import annotations

from pathlib import Path

import click

from ensemble.cli.options import fail, load, set_option
from ensemble.config import ConfigError
from ensemble.study import DT_FACTORS, Tolerance, format_study, run_study


def _floats(text: str | None, name: str) -> list[float] | None:
    if text is None:
        return None
    try:
        values = [float(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        fail(f"{name} = {text!r}: expected numbers separated by commas, e.g. 2e-2,6e-3,2e-3")
    if not values:
        fail(f"{name} = {text!r}: empty list")
    return values


def _ints(text: str | None, name: str) -> list[int] | None:
    values = _floats(text, name)
    if values is None:
        return None
    if any(v != int(v) for v in values):
        fail(f"{name} = {text!r}: expected whole numbers, e.g. 2,4,8")
    return [int(v) for v in values]


@click.command("study")
@click.argument("config", type=click.Path(path_type=Path))
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    help="Output directory (default results/<config stem>-study/).",
)
@click.option("-j", "--jobs", type=int, default=1, show_default=True, help="Parallel workers.")
@click.option(
    "--dts",
    metavar="LIST",
    help="Time steps in s, comma-separated (default: the config's dt times "
    + ", ".join(f"{f:g}" for f in DT_FACTORS)
    + "). The finest is the reference.",
)
@click.option(
    "--tolerances",
    metavar="LIST",
    help="Adaptive step tolerances (compaction.step_tolerance), comma-separated, run beside the "
    "dt ladder on the same seeds, from dt_s = the finest dt up to compaction.dt_max_s; the "
    "recommendation picks the cheapest of either kind.",
)
@click.option(
    "--sizes",
    metavar="LIST",
    help="Ensemble sizes for the standard error, e.g. 2,4,8; the study runs the largest at every "
    "dt (default 2, 4, 8, ... up to ensemble.realizations).",
)
@click.option("--realizations", type=int, help="Override ensemble.realizations.")
@click.option(
    "--ensemble-dt",
    type=float,
    help="The dt of the ladder whose realizations give the standard error (default the finest).",
)
@click.option(
    "--tolerance",
    type=float,
    default=0.01,
    show_default=True,
    help="Largest error of the shares and k0 (absolute) and of the vertical pressure (relative).",
)
@set_option
@click.option("--fresh", is_flag=True, help="Discard finished realizations and start over.")
@click.option("--no-plot", is_flag=True, help="Do not draw study.png.")
def command(
    config: Path,
    out: Path | None,
    jobs: int,
    dts: str | None,
    tolerances: str | None,
    sizes: str | None,
    realizations: int | None,
    ensemble_dt: float | None,
    tolerance: float,
    overrides: tuple[str, ...],
    fresh: bool,
    no_plot: bool,
) -> None:
    """Run CONFIG at a ladder of time steps with the same seeds and tell the cheapest settings.

    Each dt is an ordinary ensemble in DIR/dt=<value>/, each adaptive tolerance one in
    DIR/adaptive tol=<value>/ (re-running resumes). Writes
    DIR/study.parquet (one row per dt: steps, run time, error of the mean curves against the finest
    dt, error indicators), DIR/study_ensemble.parquet (standard error against n),
    DIR/recommendation.json, DIR/study.txt and DIR/study.png, and prints the tables and the
    recommendation. Exits 1 if a realization failed, 2 on bad input.
    """
    if jobs < 1:
        fail(f"--jobs = {jobs}: must be at least 1")
    if not tolerance > 0:
        fail(f"--tolerance = {tolerance}: must be positive")
    dt_list = _floats(dts, "--dts")
    tol_list = _floats(tolerances, "--tolerances") or []
    size_list = _ints(sizes, "--sizes")
    cfg = load(config, overrides, **{"ensemble.realizations": realizations})
    if cfg.loading.mode == "load":
        fail(
            'loading.mode = "load": the study measures the error of the compaction-degree curves '
            "of displacement control; under load control the results are the held states "
            "(holds.parquet): compare those of two `ensemble run`s at different settings instead"
        )
    out_dir = out if out is not None else Path("results") / f"{config.stem}-study"
    click.echo(f"{config} -> {out_dir}", err=True)
    try:
        result = run_study(
            cfg,
            out_dir,
            dts=dt_list,
            tolerances=tol_list,
            sizes=size_list,
            ensemble_dt_s=ensemble_dt,
            tolerance=Tolerance(share=tolerance, pressure_rel=tolerance),
            jobs=jobs,
            fresh=fresh,
            progress=True,
            plot=not no_plot,
        )
    except ConfigError as exc:
        fail(str(exc))
        raise  # unreachable
    except KeyboardInterrupt:
        click.echo(
            f"interrupted: the finished realizations are kept under {out_dir}; run the same "
            "command again to compute only the missing ones",
            err=True,
        )
        raise SystemExit(130) from None
    click.echo(format_study(result))
    click.echo(f"tables and plot in {out_dir}", err=True)
    failed = sum(int((~r.runs["status"].isin(("ok", "jammed"))).sum()) for r in result.ensembles.values())
    if failed:
        click.echo(f"{failed} realization(s) failed (see the runs.parquet of each rung under DIR)", err=True)
        raise SystemExit(1)
