"""Constraint shapes (MATH.md section 8): the protocol, the registry and the registered shapes."""

from .ball import Ball
from .base import (
    AmbientShape,
    Picture,
    RegistrationError,
    Shape,
    ShapeEntry,
    SingularComponent,
    register,
    shape_entry,
    shape_names,
)

__all__ = [
    "AmbientShape",
    "Ball",
    "Picture",
    "RegistrationError",
    "Shape",
    "ShapeEntry",
    "SingularComponent",
    "register",
    "shape_entry",
    "shape_names",
]

# the other shapes register after ball (registration order = shape_names() order)
from . import euclid, pointing, speed  # noqa: F401
