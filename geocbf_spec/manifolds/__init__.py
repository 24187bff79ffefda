"""Manifolds behind one protocol: :class:`R3`, :class:`S2`, :class:`SO3`.

Each manifold module registers its :class:`~geocbf_spec.manifolds.registry.ManifoldEntry` on
import; the imports below are the list of registered manifolds.
"""

from .base import Array, Manifold, cross, dot, matvec
from .r3 import R3
from .registry import ManifoldEntry, entry
from .s2 import S2
from .so3 import SO3

__all__ = [
    "R3",
    "S2",
    "SO3",
    "Array",
    "Manifold",
    "ManifoldEntry",
    "cross",
    "dot",
    "entry",
    "matvec",
]
