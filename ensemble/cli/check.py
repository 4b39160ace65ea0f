"""``ensemble check CONFIG``: validate a config without running it."""

from __future__ import annotations

import math
from pathlib import Path

import click

from ensemble.cli.options import config_argument, load, set_option
from ensemble.config import expand_sweep


@click.command("check")
@config_argument
@set_option
def command(config: Path, overrides: tuple[str, ...]) -> None:
    """Validate CONFIG (and every point of its sweep) without running it."""
    cfg = load(config, overrides)
    cases = expand_sweep(cfg)
    g = cfg.grading
    click.echo(f"{config}: ok ({cfg.scene.name})")
    click.echo(
        f"  box {cfg.scene.width_mm:g} x {cfg.scene.height_mm:g} mm, depth {cfg.scene.depth_mm:g} mm; "
        f"grading {list(g.diameters_mm)} mm at {list(g.fractions)}; t/Ric = {cfg.binder.ratio:.4g}"
    )
    c = cfg.compaction
    steps = int(round(c.displacement_mm / (c.velocity_mm_s * c.dt_s)))
    fewest = int(math.ceil(c.displacement_mm / (c.velocity_mm_s * c.dt_max_s)))
    timing = (
        f"adaptive steps from dt {c.dt_s:g} s up to {c.dt_max_s:g} s (tolerance {c.step_tolerance:g}) "
        f"-> at least {fewest} steps ({steps} at dt)"
        if c.adaptive
        else f"dt {c.dt_s:g} s -> {steps} steps"
    )
    click.echo(
        f"  piston {c.displacement_mm:g} mm at {c.velocity_mm_s:g} mm/s, {timing}; "
        f"{len(cases)} case(s) x {cfg.ensemble.realizations} realization(s)"
    )
