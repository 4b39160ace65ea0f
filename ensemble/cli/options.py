"""Options and error handling shared by the commands."""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import Any

import click

from ensemble.config import Config, ConfigError, load_config, parse_override


def fail(message: str, status: int = 2) -> None:
    """Print one line on stderr and exit (2 = bad input, README, Commands)."""
    click.echo(f"error: {message}", err=True)
    sys.exit(status)


def set_option(f):
    return click.option(
        "--set",
        "overrides",
        multiple=True,
        metavar="KEY=VALUE",
        help="Override a dotted config key with a TOML value, e.g. --set compaction.dt_s=1e-4.",
    )(f)


def config_argument(f):
    return click.argument("config", type=click.Path(path_type=Path))(f)


def load(path: Path, overrides: tuple[str, ...] = (), **extra: Any) -> Config:
    """Load a config with ``--set`` overrides; exit 2 with the key named on any bad input."""
    try:
        parsed = dict(parse_override(o) for o in overrides)
        for key, value in extra.items():
            if value is not None:
                parsed[key] = value
        return load_config(path, parsed)
    except ConfigError as exc:
        fail(str(exc))
        raise  # unreachable


def config_errors_exit(f):
    """Turn a ConfigError raised anywhere in a command into exit status 2 and one line."""

    @functools.wraps(f)
    def wrapper(*args, **kwargs):
        try:
            return f(*args, **kwargs)
        except ConfigError as exc:
            fail(str(exc))

    return wrapper


def progress_bar(total: int, desc: str, enabled: bool = True):
    """A tqdm bar of frames on stderr that shows only once the work has taken a second, so a
    short export prints nothing but its result."""
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=desc,
        unit="frame",
        file=sys.stderr,
        leave=False,
        delay=1.0,
        disable=not enabled,
    )
