"""Manifolds behind one protocol: :class:`R3`, :class:`S2`, :class:`SO3`."""

from .base import Array, Manifold, cross, dot, matvec
from .r3 import R3
from .s2 import S2
from .so3 import SO3

__all__ = ["R3", "S2", "SO3", "Array", "Manifold", "cross", "dot", "matvec"]
