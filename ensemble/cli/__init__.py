"""The ``ensemble`` command line: a thin click shell over the library, one module per command."""

from __future__ import annotations

import logging

import click

from ensemble import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="ensemble")
@click.option("-v", "--verbose", count=True, help="More log output (repeatable).")
@click.option("-q", "--quiet", is_flag=True, help="Only errors.")
def main(verbose: int, quiet: bool) -> None:
    """Compaction of deformable granular media by an evolutionary lattice, as a Monte Carlo ensemble."""
    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


def _register() -> None:
    from importlib import import_module

    for name in COMMANDS:
        module = import_module(f"ensemble.cli.{name}")
        main.add_command(module.command)


# One module per command; each defines ``command``.
COMMANDS = ["check", "simulate", "pack", "run", "report", "plot", "study", "export", "animate"]
_register()
