"""``ensemble export DIR --format vtk``: a realization's snapshots as a ParaView time series."""

from __future__ import annotations

from pathlib import Path

import click

from ensemble.cli.options import fail, progress_bar

__all__ = ["command"]


@click.command("export")
@click.argument("directory", type=click.Path(path_type=Path))
@click.option(
    "--format",
    "fmt",
    default="vtk",
    show_default=True,
    metavar="vtk",
    help="What to write: vtk (a ParaView .pvd collection with one .vtu per snapshot).",
)
@click.option(
    "--realization", type=int, help="Which realization (default: the lowest-numbered ok one)."
)
@click.option("--case", help="Which case of a sweep (default: the first).")
@click.option("--out", type=click.Path(path_type=Path), help="Output directory (default DIR/vtk/).")
@click.option("--progress/--no-progress", default=True, help="Progress bar on stderr.")
def command(
    directory: Path,
    fmt: str,
    realization: int | None,
    case: str | None,
    out: Path | None,
    progress: bool,
) -> None:
    """Write the snapshots of one realization in DIRECTORY as a ParaView time series.

    Open the .pvd in ParaView; the README says how to draw the disks (a Glyph filter scaled by
    r_mm) and colour the bars by type. A run takes snapshots when output.snapshot_every or
    output.snapshots_at asks for them.
    """
    from ensemble.snapshots import SnapshotsError, load_frames

    if fmt.lower() != "vtk":
        fail(f"--format {fmt!r}: unknown format (known: vtk)")
    try:
        film = load_frames(directory, realization=realization, case=case)
    except SnapshotsError as exc:
        fail(str(exc))
        return
    from ensemble.export import export_vtk

    out = out if out is not None else directory / "vtk"
    with progress_bar(len(film.frames), "export", progress) as bar:
        pvd = export_vtk(film, out, progress=lambda k: bar.update(k - bar.n))
    click.echo(
        f"{pvd}: {len(film.frames)} snapshot(s) of realization {film.realization}"
        f"{f' of case {film.case}' if film.case else ''}, compaction degree "
        f"{film.frames[0].compaction_degree:.4g} to {film.frames[-1].compaction_degree:.4g}"
    )
