"""The errors of a realization, in a module of their own so that every stage can raise them."""

from __future__ import annotations

__all__ = ["SimulationError"]


class SimulationError(RuntimeError):
    """A realization could not be completed for a physical or numerical reason (named in the text)."""
