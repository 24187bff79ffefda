"""The shapes of issue 13 register themselves on import (``shapes/__init__.py`` imports this)."""

from . import euclid, pointing, speed

__all__ = ["euclid", "pointing", "speed"]
