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
    if cfg.loading.mode == "load":
        _echo_loading(cfg, len(cases))
        return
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


def _echo_loading(cfg, n_cases: int) -> None:
    """The load schedule of a load-controlled config (docs/model.md, Load control)."""
    from ensemble.compaction import load_levels_N

    c, lo = cfg.compaction, cfg.loading
    levels = load_levels_N(cfg)
    given = f"{list(lo.loads_kg)} kg" if lo.loads_kg else f"{list(lo.loads_N)} N"
    area = cfg.scene.width_mm * cfg.scene.depth_mm
    on = f" on a {lo.piston_diameter_mm:g} mm piston" if lo.piston_diameter_mm is not None else ""
    click.echo(
        f"  load control: {len(levels)} load(s) {given}{on} -> {levels[0]:.4g} ... {levels[-1]:.4g} N "
        f"on the model's piston ({levels[-1] / area:.4g} MPa at the last), each over "
        f"{lo.ramp_s:g} s, held until slower than {lo.settle_rate_mm_s:g} mm/s or {lo.hold_s:g} s; "
        f"piston travel at most {c.displacement_mm:g} mm"
    )
    timing = (
        f"adaptive steps from dt {c.dt_s:g} s up to {c.dt_max_s:g} s (tolerance {c.step_tolerance:g})"
        if c.adaptive
        else f"fixed steps of dt {c.dt_s:g} s: up to {len(levels) * (lo.ramp_s + lo.hold_s) / c.dt_s:.3g} steps"
    )
    click.echo(f"  {timing}; {n_cases} case(s) x {cfg.ensemble.realizations} realization(s)")
