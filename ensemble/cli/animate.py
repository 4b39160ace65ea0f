"""``ensemble animate DIR``: the lattice of a realization over the compaction, as a GIF or MP4."""

from __future__ import annotations

from pathlib import Path

import click

from ensemble.cli.options import fail, progress_bar

__all__ = ["command"]


@click.command("animate")
@click.argument("directory", type=click.Path(path_type=Path))
@click.option(
    "--realization", type=int, help="Which realization (default: the lowest-numbered ok one)."
)
@click.option("--case", help="Which case of a sweep (default: the first).")
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    help="FILE.gif (pillow) or FILE.mp4 (needs ffmpeg); default DIR/animation.gif.",
)
@click.option(
    "--fps", type=click.FloatRange(min=0.1), default=4.0, show_default=True, help="Frames a second."
)
@click.option(
    "--dpi", type=click.IntRange(min=20), default=100, show_default=True, help="Frame resolution."
)
@click.option("--progress/--no-progress", default=True, help="Progress bar on stderr.")
def command(
    directory: Path,
    realization: int | None,
    case: str | None,
    out: Path | None,
    fps: float,
    dpi: int,
    progress: bool,
) -> None:
    """Animate the compaction of one realization in DIRECTORY: one frame per snapshot.

    Each frame is the lattice figure's drawing, with the compaction degree and the piston
    pressure in the corner. A run takes snapshots for a film with output.snapshot_every.
    """
    import matplotlib

    matplotlib.use("Agg")  # no display, whatever the environment says
    from ensemble.plots.animation import AnimationError, _writer, animate
    from ensemble.snapshots import SnapshotsError, load_frames

    out = out if out is not None else directory / "animation.gif"
    try:
        _writer(out, fps)  # an unknown suffix or a missing ffmpeg fails before any reading
        film = load_frames(directory, realization=realization, case=case)
    except (SnapshotsError, AnimationError) as exc:
        fail(str(exc))
        return
    with progress_bar(len(film.frames), "animate", progress) as bar:
        path = animate(film, out, fps=fps, dpi=dpi, progress=lambda k, n: bar.update(1))
    click.echo(
        f"{path}: {len(film.frames)} frame(s) of realization {film.realization}"
        f"{f' of case {film.case}' if film.case else ''} at {fps:g} fps"
    )
