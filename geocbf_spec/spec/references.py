"""Signals and reference families of a geocbf spec (SPEC.md "reference"): pure, frozen data.

A reference family (``kind``: ``constant``, ``sines``, ``spherical``, ``circle``, ``zyx``,
``spin``) is one model each, chosen by ``kind``; which families a manifold allows is its registry
entry's ``reference_kinds`` (checked by :func:`geocbf_spec.spec.models.check_reference`).
Every name is re-exported by :mod:`geocbf_spec.spec.models`.
"""

import math
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import AfterValidator, BeforeValidator, Field, model_validator

from .models import (
    IDENTITY,
    ZERO_NORM,
    FiniteFloat,
    Rotation,
    SpecModel,
    Vec,
    Vector3,
    fmt_vec,
    is_number,
    plain_value,
    show,
    spec_problem,
)

__all__ = [
    "CircleReference",
    "ConstantReference",
    "Direction",
    "Reference",
    "Signal",
    "SignalField",
    "SinesReference",
    "SphericalReference",
    "SpinReference",
    "Term",
    "ZYXReference",
]


class Term(SpecModel):
    """One sine term ``amplitude * sin(frequency * t + phase)`` (rad/s, rad).

    Attributes
    ----------
    amplitude, frequency
        Amplitude and angular frequency (rad/s).
    phase
        Phase in radians (default 0).
    """

    _WHAT: ClassVar[str] = "a sine term"

    amplitude: FiniteFloat
    frequency: FiniteFloat
    phase: FiniteFloat = 0.0


class Signal(SpecModel):
    """Scalar signal ``offset + rate t + sum_k A_k sin(w_k t + p_k)``; a bare number is a constant.

    Attributes
    ----------
    offset
        Constant term (default 0).
    rate
        Linear rate (default 0).
    terms
        Sine terms (default none).
    """

    _WHAT: ClassVar[str] = "a signal"

    offset: FiniteFloat = 0.0
    rate: FiniteFloat = 0.0
    terms: tuple[Term, ...] = ()

    def evaluate(self, t: Any) -> tuple[Any, Any, Any]:
        """Value and first and second time derivatives at ``t`` (a float or an array).

        Parameters
        ----------
        t
            Time(s); a scalar gives floats, an array gives arrays of its shape.

        Returns
        -------
        tuple
            ``(value, d/dt, d^2/dt^2)``.
        """
        ta = np.asarray(t, dtype=float)
        value = self.offset + self.rate * ta
        d1 = np.full_like(ta, self.rate)
        d2 = np.zeros_like(ta)
        for term in self.terms:
            arg = term.frequency * ta + term.phase
            s = np.sin(arg)
            value = value + term.amplitude * s
            d1 = d1 + term.amplitude * term.frequency * np.cos(arg)
            d2 = d2 - term.amplitude * term.frequency**2 * s
        if ta.ndim == 0:
            return float(value), float(d1), float(d2)
        return value, d1, d2


def _signal_before(v: Any) -> Any:
    v = plain_value(v)
    if is_number(v):
        return {"offset": v}
    if not isinstance(v, dict | Signal):
        raise spec_problem(
            "expected a signal: a number (a constant) or {offset: c, rate: r, terms: "
            f"[{{amplitude: A, frequency: w, phase: p}}, ...]}}, got {show(v)}"
        )
    return v


SignalField = Annotated[
    Signal, BeforeValidator(_signal_before, json_schema_input_type=FiniteFloat | Signal)
]
"""A :class:`Signal`, or a bare number meaning the constant signal."""


def _normalise_direction(v: Vec) -> Vec:
    n = float(np.linalg.norm(v))
    if not n > ZERO_NORM:
        raise spec_problem(f"expected a nonzero direction, got {fmt_vec(v)}")
    return tuple(float(x) / n for x in v)  # type: ignore[return-value]


Direction = Annotated[Vector3, AfterValidator(_normalise_direction)]
"""A nonzero direction, stored normalised."""


class ConstantReference(SpecModel):
    """Constant reference: ``point`` (R3, S2; unit on S2) or ``attitude`` (SO3).

    Attributes
    ----------
    kind
        ``"constant"``.
    point
        The point (R3, S2), else None.
    attitude
        The attitude matrix (SO3), else None.
    """

    _WHAT: ClassVar[str] = "a constant reference"

    kind: Literal["constant"]
    point: Vector3 | None = None
    attitude: Rotation | None = None


class SinesReference(SpecModel):
    """R3 reference ``q_d = (x(t), y(t), z(t))``; each coordinate a :class:`Signal` (default 0)."""

    _WHAT: ClassVar[str] = "a sines reference"

    kind: Literal["sines"]
    x: SignalField = Signal()
    y: SignalField = Signal()
    z: SignalField = Signal()


class SphericalReference(SpecModel):
    """S2 reference ``q_d = R0 (sin th cos ph, sin th sin ph, cos th)``.

    Attributes
    ----------
    theta, phi
        Polar and azimuth angle signals (rad; default 0).
    frame
        The rotation R0 (default identity).
    """

    _WHAT: ClassVar[str] = "a spherical reference"

    kind: Literal["spherical"]
    theta: SignalField = Signal()
    phi: SignalField = Signal()
    frame: Rotation = IDENTITY


class CircleReference(SpecModel):
    """S2 circle: the spherical family with ``theta = half_angle``, ``phi = phase + rate t``.

    Attributes
    ----------
    axis
        The circle's axis (normalised).
    half_angle
        Cone half-angle in radians (``half_angle_deg`` accepted).
    rate
        Angular rate in rad/s about ``axis`` (``rate_deg`` in deg/s accepted; default 0).
    phase
        Initial phase in radians (``phase_deg`` accepted; default 0).
    """

    _WHAT: ClassVar[str] = "a circle reference"
    _DEG_TWINS: ClassVar[tuple[str, ...]] = ("half_angle", "rate", "phase")

    kind: Literal["circle"]
    axis: Direction
    half_angle: FiniteFloat
    rate: FiniteFloat = 0.0
    phase: FiniteFloat = 0.0

    @model_validator(mode="after")
    def _check_half_angle(self) -> "CircleReference":
        if not 0.0 <= self.half_angle <= math.pi:
            raise spec_problem(
                f"expected a circle half-angle in [0, pi] radians ([0, 180] degrees), got "
                f"{self.half_angle:.6g} rad ({math.degrees(self.half_angle):.6g} deg); the "
                "polar angle from the axis (reverse the axis for the other side)",
                "half_angle",
            )
        return self


class ZYXReference(SpecModel):
    """SO3 reference ``R_d = R0 Rz(yaw) Ry(pitch) Rx(roll)``.

    Attributes
    ----------
    yaw, pitch, roll
        Angle signals (rad; default 0).
    frame
        The rotation R0 (default identity).
    """

    _WHAT: ClassVar[str] = "a zyx reference"

    kind: Literal["zyx"]
    yaw: SignalField = Signal()
    pitch: SignalField = Signal()
    roll: SignalField = Signal()
    frame: Rotation = IDENTITY


class SpinReference(SpecModel):
    """SO3 reference ``R_d = R0 exp(t hat(omega))``.

    Attributes
    ----------
    attitude
        R0 (default identity).
    omega
        Constant body rate (rad/s).
    """

    _WHAT: ClassVar[str] = "a spin reference"

    kind: Literal["spin"]
    attitude: Rotation = IDENTITY
    omega: Vector3


Reference = Annotated[
    ConstantReference
    | SinesReference
    | SphericalReference
    | CircleReference
    | ZYXReference
    | SpinReference,
    Field(discriminator="kind"),
]
