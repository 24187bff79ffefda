"""Constraint shapes (MATH.md section 8): the protocol, the registry and the registered shapes."""

# The shape modules register their shapes on import, in this order (ball first).
from . import ball, euclid, pointing, speed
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
    "ball",
    "euclid",
    "pointing",
    "register",
    "shape_entry",
    "shape_names",
    "speed",
]
