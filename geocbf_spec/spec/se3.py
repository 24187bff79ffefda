"""The spec models of an SE3 body (a rigid body in space, MATH.md 9), registered as a composite
body (:mod:`geocbf_spec.spec.bodies`; its manifold entry is
:data:`geocbf_spec.manifolds.product.SE3_ENTRY`).

``system: {manifold: SE3, mass, inertia, force_frame, gravity}`` alone, or the same with a
``name`` as a body of a product; its reference is ``{position: <R3 family>, attitude: <SO3
family>}`` and its initial state ``{position, velocity, attitude, omega}``. Pure data.
"""

from typing import ClassVar, Literal, get_args

from pydantic import Field

from .bodies import BodyModels, register_body_models
from .models import (
    IDENTITY,
    ZERO3,
    Inertia,
    Name,
    PositiveFloat,
    Reference,
    Rotation,
    SpecModel,
    Vector3,
)

__all__ = ["SE3_MODELS", "SE3Body", "SE3Initial", "SE3Reference", "SE3System"]


class SE3System(SpecModel):
    """A rigid body in space, ``R3 x SO3`` (MATH.md 9), force and torque.

    Attributes
    ----------
    manifold
        ``"SE3"``.
    mass, inertia
        Mass m > 0 and inertia J (positive diagonal or SPD 3x3).
    force_frame
        ``world`` (``B = blockdiag(I/m, J^-1)``) or ``body`` (the force block is ``R/m``).
    gravity
        Gravity vector on the position (default 0).
    """

    _WHAT: ClassVar[str] = "an SE3 system"

    manifold: Literal["SE3"] = Field(description="SE3: a rigid body in space (position, attitude)")
    mass: PositiveFloat = Field(description="mass m > 0 (kg)")
    inertia: Inertia = Field(description="inertia J: a positive diagonal or an SPD 3x3 matrix")
    force_frame: Literal["world", "body"] = Field(
        default="world", description="frame of the force input: world or body"
    )
    gravity: Vector3 = Field(default=ZERO3, description="gravity vector on the position (m/s^2)")


class SE3Body(SE3System):
    """An SE3 body (a rigid body in space)."""

    _WHAT: ClassVar[str] = "an SE3 body"
    name: Name = Field(description="the body's name (unique in the product)")


class SE3Reference(SpecModel):
    """The reference of an SE3 body: an R3 family for the position and an SO3 family for the
    attitude.

    Attributes
    ----------
    position, attitude
        Reference families of R3 and SO3.
    """

    _WHAT: ClassVar[str] = "an SE3 reference {position, attitude}"

    position: Reference = Field(description="R3 reference family of the position")
    attitude: Reference = Field(description="SO3 reference family of the attitude")


class SE3Initial(SpecModel):
    """The initial state of an SE3 body.

    Attributes
    ----------
    position, velocity
        Position and world-frame velocity.
    attitude, omega
        Attitude (a rotation in any form) and body rate.
    """

    _WHAT: ClassVar[str] = "an SE3 initial state"

    position: Vector3 = Field(description="initial position (m)")
    velocity: Vector3 = Field(default=ZERO3, description="initial world-frame velocity (m/s)")
    attitude: Rotation = Field(default=IDENTITY, description="initial attitude (a rotation)")
    omega: Vector3 = Field(default=ZERO3, description="initial body rate (rad/s)")


SE3_MODELS = register_body_models(
    BodyModels(
        name=get_args(SE3System.model_fields["manifold"].annotation)[0],
        system=SE3System,
        body=SE3Body,
        reference=SE3Reference,
        initial=SE3Initial,
    )
)
"""The registered spec models of SE3."""
