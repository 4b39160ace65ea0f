"""``ensemble pack CONFIG [--seed N] [--out FILE] [--set KEY=VALUE]...``: stage 1 alone."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import click

from ensemble.cli.options import config_argument, fail, load, set_option
from ensemble.config import ConfigError


def write_parquet_atomic(df, path: Path) -> None:
    """Write ``df`` with pyarrow to a temporary file beside ``path``, then rename it into place."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        pq.write_table(pa.Table.from_pandas(df, preserve_index=False), tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


@click.command("pack")
@config_argument
@click.option("--seed", type=int, default=None, help="Generator seed (default: ensemble.seed).")
@click.option(
    "--out",
    type=click.Path(path_type=Path, dir_okay=False),
    default=Path("particles.parquet"),
    show_default=True,
    help="Particles table to write.",
)
@set_option
def command(config: Path, seed: int | None, out: Path, overrides: tuple[str, ...]) -> None:
    """Pack the particles of CONFIG by random fall (stage 1) and write the particles table."""
    from ensemble.errors import SimulationError
    from ensemble.packing import pack
    from ensemble.realization import make_rng

    cfg = load(config, overrides)
    seed = cfg.ensemble.seed if seed is None else seed
    if seed < 0:
        fail(f"--seed = {seed}: must not be negative")
    t0 = time.perf_counter()
    try:
        packing = pack(cfg, make_rng(seed))
    except ConfigError as exc:
        fail(str(exc))
    except SimulationError as exc:
        fail(f"stage 1 failed: {exc}", status=1)
    elapsed = time.perf_counter() - t0
    write_parquet_atomic(packing.to_frame(), out)
    info = packing.info
    target = info["target_porosity"]
    asked = "none (kept what the fall gives)" if target is None else f"{target:.4f}"
    click.echo(f"{out}: {len(packing)} particles, seed {seed}")
    click.echo(
        f"  porosity {info['porosity']:.4f} (asked {asked}; the fall gave "
        f"{info['porosity_fall']:.4f})"
    )
    click.echo("  grading (area fractions)   diameter_mm   reached   asked")
    for d, f_asked in info["grading_asked"].items():
        click.echo(f"  {'':26} {d:11.4g} {info['grading_reached'][d]:9.3f} {f_asked:7.3f}")
    click.echo(
        f"  removed {info['n_removed']} for porosity, struck off {info['n_trimmed']} at the line, "
        f"dropped {info['n_dropped']}; max Hertz overlap {info['max_hertz_overlap_mm']:.3g} mm"
    )
    click.echo(f"  time {elapsed:.3f} s")
