"""``ensemble animate``: the lattice of one realization over the compaction, one frame a snapshot.

Each frame is drawn by :func:`ensemble.plots.lattice.draw_lattice`, the code of the lattice figure,
with the compaction degree and the piston pressure in the corner. matplotlib.animation writes the
file: pillow for a GIF, ffmpeg for an MP4 when ffmpeg is installed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

from matplotlib.figure import Figure

from ensemble.plots.lattice import draw_lattice, lattice_legend_and_title, lattice_page
from ensemble.snapshots import Film

__all__ = ["AnimationError", "FORMATS", "frame_figure", "animate"]

FORMATS = (".gif", ".mp4")


class AnimationError(ValueError):
    """An output the animation cannot write: an unknown suffix, or MP4 without ffmpeg."""


def _corner(frame) -> str:
    p = frame.pressure_MPa
    pressure = f"{p:.3g} MPa" if math.isfinite(p) else "n/a (no steps.parquet)"
    return f"compaction degree {100 * frame.compaction_degree:.2f} %\npiston pressure {pressure}"


def frame_figure(film: Film) -> tuple[Figure, Callable[[int], None]]:
    """The page of the film and a function that draws frame ``k`` on it.

    The frame's compaction degree and piston pressure are the panel's title in its upper left
    corner (gid ``corner``), where they hide no particle.
    """
    fig = lattice_page(1, 1, film.width_mm, film.h0_mm)
    ax = fig.add_subplot()
    case = f"case {film.case}, " if film.case else ""
    lattice_legend_and_title(
        fig,
        1,
        f"{film.scene}: compaction of {case}realization {film.realization}",
        f"({len(film.frames)} snapshots; cf. paper Fig. 4d, 5, 12b/c)",
    )

    def draw(k: int) -> None:
        frame = film.frames[k]
        ax.clear()
        draw_lattice(
            ax, frame.particles, frame.bars, film.width_mm, film.h0_mm, frame.compaction_degree
        )
        title = ax.set_title(_corner(frame), loc="left", fontsize=9)
        title.set_gid("corner")

    draw(0)
    return fig, draw


def _writer(path: Path, fps: float):
    from matplotlib import animation

    suffix = path.suffix.lower()
    if suffix == ".gif":
        return animation.PillowWriter(fps=fps)
    if suffix == ".mp4":
        if not animation.writers.is_available("ffmpeg"):
            raise AnimationError(
                f"{path}: writing MP4 needs ffmpeg, which is not installed (not on PATH); "
                f"install it (e.g. `conda install ffmpeg` or `apt install ffmpeg`) or write a "
                f"GIF instead: --out {path.with_suffix('.gif')}"
            )
        return animation.FFMpegWriter(fps=fps)
    raise AnimationError(
        f"{path}: unknown animation format {path.suffix or '(no suffix)'!r} "
        f"(known: {', '.join(FORMATS)})"
    )


def animate(
    film: Film,
    out: str | Path,
    fps: float = 4.0,
    dpi: int = 100,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Write the film to ``out`` (``.gif`` or ``.mp4``), one frame per snapshot; return the path.

    The file is written under a temporary name and renamed when complete, so an interrupted
    export leaves no torn file. ``progress(k, n)`` is called after each frame.

    Raises
    ------
    AnimationError
        ``out`` has an unknown suffix, or is an MP4 and ffmpeg is not installed.
    """
    from matplotlib import animation
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    out = Path(out)
    writer = _writer(out, fps)
    if not film.frames:
        raise AnimationError(f"{out}: no snapshot to animate")
    fig, draw = frame_figure(film)
    FigureCanvasAgg(fig)
    anim = animation.FuncAnimation(
        fig, draw, frames=len(film.frames), repeat=False, cache_frame_data=False
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    try:
        anim.save(tmp, writer=writer, dpi=dpi, progress_callback=progress)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    return out
