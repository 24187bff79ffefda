"""Pydantic models of a geocbf spec (SPEC.md): pure, frozen data.

Every model forbids unknown keys and is immutable. Values are resolved at load time into one
canonical form, so downstream code never re-interprets user input:

* vectors are ``tuple[float, float, float]``, matrices a tuple of 3 row tuples;
* every rotation input (a 3x3 matrix, ``{axis, angle | angle_deg}``, ``{quaternion}``) is stored as
  its 3x3 matrix;
* ``_deg`` twins (``half_angle_deg``, ``angle_deg``, the circle's ``phase_deg`` / ``rate_deg``)
  are converted and stored in radians under the name without ``_deg``;
* a constraint is one model per shape (:data:`SHAPES`, chosen by ``shape``; ``ball`` when it is
  absent); a ball's level is stored as ``b`` whatever form (``b``, ``radius``, ``half_angle``) was
  given; normals, axes and directions are stored as given (nonzero; the shapes normalise them);
* input bounds are stored as ``lower`` / ``upper`` (``max_abs`` gives ``-max_abs, +max_abs``).

Validation problems are raised as pydantic errors. Problems found by this module's own
validators are :class:`pydantic_core.PydanticCustomError` of type :data:`PROBLEM` whose
``ctx["problems"]`` list carries the exact key path of each problem relative to the failing
model; the loader (:mod:`geocbf_spec.spec.loader`) turns them into one
:class:`~geocbf_spec.errors.SpecError` with file and line.
"""

import difflib
import math
import sys
from collections.abc import Callable, Iterable, Sequence
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, get_args

import numpy as np
from pydantic import (
    AfterValidator,
    AllowInfNan,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Strict,
    Tag,
    TypeAdapter,
    ValidationError,
    model_validator,
)
from pydantic_core import PydanticCustomError

from ..lie import exp_so3, quaternion_to_matrix, rotation_residual
from ..manifolds.registry import RegistrationError
from ..manifolds.registry import entry as manifold_entry
from ..manifolds.registry import names as manifold_names
from ..tolerances import DEFAULT, MAX_CERTIFY_CELLS

__all__ = [
    "BODY_MODELS",
    "CLF",
    "COMPOSITE_MODELS",
    "PARTS",
    "PART_MANIFOLD",
    "PROBLEM",
    "QP",
    "SHAPES",
    "SIMPLE_BODIES",
    "AnyConstraint",
    "AxisAngle",
    "BallConstraint",
    "Body",
    "BodyBounds",
    "BodyConstraint",
    "Box",
    "CircleReference",
    "ConstantReference",
    "Constraint",
    "Controller",
    "CylinderConstraint",
    "Direction",
    "EllipsoidConstraint",
    "HalfSpaceConstraint",
    "Initial",
    "InitialOrComposite",
    "InitialOrSE3",
    "InputBounds",
    "Matrix3",
    "PointingConstraint",
    "ProductConstraint",
    "ProductQP",
    "ProductSpec",
    "ProductSystem",
    "QuaternionRotation",
    "R3Body",
    "R3System",
    "RefOrComposite",
    "RefOrSE3",
    "Reference",
    "S2Body",
    "S2System",
    "SE3Body",
    "SE3Initial",
    "SE3Reference",
    "SE3System",
    "SO3Body",
    "SO3System",
    "SeparationConstraint",
    "Signal",
    "SignalField",
    "Simulation",
    "SinesReference",
    "Spec",
    "SpeedConstraint",
    "SphericalReference",
    "SpinReference",
    "System",
    "Term",
    "Vector3",
    "Verification",
    "ZYXReference",
    "body_manifold_name",
    "clf_c1",
    "format_path",
    "lambda_min_metric",
]

PROBLEM = "geocbf_problem"
"""pydantic error type of the problems raised by this module (``ctx["problems"]`` has the paths)."""

# Tolerances of the spec layer (SPEC.md).
UNIT_TOL = DEFAULT.unit_vector
TANGENT_TOL = DEFAULT.tangent
ROTATION_TOL = DEFAULT.rotation
SYMMETRY_RTOL = 1e-9
"""Relative tolerance on ``max|A - A^T| / max|A|`` for symmetric matrices (inertia, H)."""
ZERO_NORM = 1e-12
"""A direction / quaternion with a norm below this is "zero"."""

Loc = tuple[str | int, ...]
Vec = tuple[float, float, float]
Mat = tuple[Vec, Vec, Vec]

IDENTITY: Mat = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
ZERO3: Vec = (0.0, 0.0, 0.0)

MANIFOLDS = manifold_names()
"""The registered manifold names (:mod:`geocbf_spec.manifolds.registry`)."""
REFERENCE_KINDS: dict[str, tuple[str, ...]] = {
    m: manifold_entry(m).reference_kinds for m in MANIFOLDS
}
"""The reference families allowed on each manifold (from its registry entry)."""
ROTATION_FORMS = (
    "a 3x3 matrix (a list of 3 rows), {axis: [x, y, z], angle: radians} (or angle_deg), "
    "or {quaternion: [w, x, y, z]}"
)


# --------------------------------------------------------------------------------------------
# problems (errors with exact key paths)
# --------------------------------------------------------------------------------------------


def format_path(loc: Iterable[str | int]) -> str:
    """Format a key path the YAML way: ``("constraints", 1, "c")`` -> ``constraints[1].c``."""
    out = ""
    for part in loc:
        if isinstance(part, int) and not isinstance(part, bool):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def _problems(items: Sequence[tuple[Loc, str]]) -> PydanticCustomError:
    """One pydantic error carrying several problems, each with a path relative to the model."""
    text = "; ".join(f"{format_path(loc)}: {msg}" if loc else msg for loc, msg in items)
    problems = [{"type": PROBLEM, "loc": tuple(loc), "msg": msg} for loc, msg in items]
    return PydanticCustomError(PROBLEM, "{message}", {"message": text, "problems": problems})


def _problem(message: str, *loc: str | int) -> PydanticCustomError:
    return _problems([(tuple(loc), message)])


def _forward(err: ValidationError, prefix: Loc = ()) -> PydanticCustomError:
    """Re-raise the errors of a nested validation (their paths kept) from inside a validator."""
    problems: list[dict[str, Any]] = []
    for e in err.errors(include_url=False):
        p: dict[str, Any] = dict(e)
        p["loc"] = prefix + tuple(e["loc"])
        problems.append(p)
    text = "; ".join(
        f"{format_path(p['loc'])}: {p['msg']}" if p["loc"] else p["msg"] for p in problems
    )
    return PydanticCustomError(PROBLEM, "{message}", {"message": text, "problems": problems})


def _digits(v: int) -> int:
    return int(abs(v).bit_length() * 0.30102999566398120) + 1


def show(value: Any, limit: int = 60) -> str:
    """A short YAML-like rendering of a user value for messages (truncated to ``limit``)."""
    budget = [limit + 10]

    def r(v: Any) -> str:
        if budget[0] <= 0:
            return "..."
        if v is None:
            s = "null"
        elif isinstance(v, bool):
            s = "true" if v else "false"
        elif isinstance(v, float):
            s = (
                ".nan"
                if math.isnan(v)
                else (".inf" if v > 0 else "-.inf")
                if math.isinf(v)
                else repr(v)
            )
        elif isinstance(v, int):
            # (str() of an int beyond 4300 digits raises ValueError: estimate the length)
            s = repr(v) if abs(v) < 10**30 else f"an integer of ~{_digits(v)} digits"
        elif isinstance(v, str | bytes):
            s = repr(v[: limit + 10])
        elif isinstance(v, list | tuple):
            parts = []
            for x in v:
                parts.append(r(x))
                if budget[0] <= 0:
                    break
            s = "[" + ", ".join(parts) + "]"
        elif isinstance(v, dict):
            parts = []
            for k, x in v.items():
                parts.append(f"{r(k) if not isinstance(k, str) else k}: {r(x)}")
                if budget[0] <= 0:
                    break
            s = "{" + ", ".join(parts) + "}"
        else:
            s = repr(v)
        budget[0] -= len(s)
        return s

    s = r(value)
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _fmt_vec(v: Iterable[float]) -> str:
    return "[" + ", ".join(f"{x:.10g}" for x in v) + "]"


# --------------------------------------------------------------------------------------------
# scalar, vector, matrix types
# --------------------------------------------------------------------------------------------


def _unnumpy(v: Any) -> Any:
    """Accept numpy arrays / scalars from Python callers (YAML never produces them)."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _is_finite_number(v: Any) -> bool:
    if not _is_number(v):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an int beyond the float range (YAML ints are unbounded)
        return False


def _is_flat_list(v: Any) -> bool:
    return isinstance(v, list | tuple) and not any(isinstance(x, list | tuple) for x in v)


MAX_MAGNITUDE = 1e12
"""Largest magnitude of any number in a spec. Spec values are physical quantities in SI units;
beyond this the CLF/CBF rows (quadratic in the state, cubic in h) overflow double precision."""
MIN_POSITIVE = 1e-12
"""Smallest accepted value of a positive quantity (mass, gains, H, dt, ...): below it the
quantity is numerically zero and its inverse (``B = I/m``, ``H^-1``) overflows."""
MAX_SAMPLES = 10**9
"""Most verification samples (beyond it the sample arrays cannot be allocated)."""
MAX_STEPS = 10**9
"""Most integration steps ``t_final / dt`` of one simulation."""
MAX_NAME_LENGTH = 200
"""Longest spec or constraint name, in characters (names label the terminal output and figures;
laying out a figure title of tens of kB took minutes)."""
INTERACTIVE_MAX_STEPS = 2 * 10**7
"""Most integration steps (``t_final / dt`` times the number of controllers) ``geocbf simulate``
runs without ``--max-steps``: at ~50-200 us a step that is up to about an hour."""
MAX_RECORDS = 5 * 10**6
"""Most recorded states ``geocbf simulate`` keeps in memory over all its runs (a recorded state
takes ~1.5 kB while the run lasts, so this is several GB); ``--record-every`` lowers the count."""


def _not_tiny(x: float) -> float:
    if x < MIN_POSITIVE:
        raise _problem(
            f"expected a number >= {MIN_POSITIVE:g} (a positive quantity this small is "
            f"numerically zero), got {x!r}"
        )
    return x


FiniteFloat = Annotated[
    float,
    Strict(),
    AllowInfNan(False),
    Field(ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE),
    BeforeValidator(_unnumpy),
]
"""A finite float with ``|x| <= MAX_MAGNITUDE``; ints are accepted, bools and strings are not
(``True`` never becomes 1.0)."""
# (the before-validator goes last so that the bounds stay JSON-Schema keywords)
PositiveFloat = Annotated[
    float,
    Strict(),
    AllowInfNan(False),
    Field(gt=0, le=MAX_MAGNITUDE),
    AfterValidator(_not_tiny),
    BeforeValidator(_unnumpy),
]
NonNegativeFloat = Annotated[
    float, Strict(), AllowInfNan(False), Field(ge=0, le=MAX_MAGNITUDE), BeforeValidator(_unnumpy)
]
PositiveInt = Annotated[int, Strict(), Field(gt=0), BeforeValidator(_unnumpy)]
NonNegativeInt = Annotated[int, Strict(), Field(ge=0), BeforeValidator(_unnumpy)]
StrictBool = Annotated[bool, Strict(), BeforeValidator(_unnumpy)]
StrictStr = Annotated[str, Strict()]


def _short_name(s: str) -> str:
    if len(s) > MAX_NAME_LENGTH:
        raise _problem(
            f"expected a name of at most {MAX_NAME_LENGTH} characters, got {len(s)} characters "
            f"(starting {s[:20]!r}); shorten it"
        )
    if not s.isprintable():
        bad = next((ch for ch in s if "\ud800" <= ch <= "\udfff"), None)
        if bad is not None:  # not text: cannot be written as UTF-8 (JSON, YAML, reports)
            raise _problem(
                f"expected text, got a lone surrogate {bad!r} (half of a UTF-16 pair, not a "
                f"character) at position {s.index(bad)}; remove it"
            )
    return s


Name = Annotated[
    str,
    Strict(),
    AfterValidator(_short_name),
    Field(json_schema_extra={"maxLength": MAX_NAME_LENGTH}),
]
"""A spec or constraint name: free text of at most ``MAX_NAME_LENGTH`` characters."""

Vector3 = Annotated[tuple[FiniteFloat, FiniteFloat, FiniteFloat], BeforeValidator(_unnumpy)]
"""A 3-vector, a list ``[x, y, z]`` in YAML, stored as a tuple of floats."""
PositiveVector3 = Annotated[
    tuple[PositiveFloat, PositiveFloat, PositiveFloat], BeforeValidator(_unnumpy)
]
Matrix3 = Annotated[tuple[Vector3, Vector3, Vector3], BeforeValidator(_unnumpy)]
"""A 3x3 matrix, a list of 3 rows in YAML, stored as a tuple of 3 row tuples."""

_POSITIVE_DIAGONAL = TypeAdapter(PositiveVector3)


def _spd_problem(m: Mat, what: str) -> str | None:
    """Why ``m`` is not symmetric positive definite (None if it is)."""
    a = np.array(m, dtype=float)
    scale = float(np.max(np.abs(a)))
    asym = float(np.max(np.abs(a - a.T)))
    if asym > SYMMETRY_RTOL * scale:
        return (
            f"expected a symmetric {what} matrix, got max|A - A^T| = {asym:.3g} "
            f"(> {SYMMETRY_RTOL:g} * max|A|); make it symmetric (or give its diagonal as a list)"
        )
    eig = np.linalg.eigvalsh(0.5 * (a + a.T))
    if not eig[0] > 0:
        return (
            f"expected a positive definite {what} matrix, got eigenvalues {_fmt_vec(eig)}; "
            "every eigenvalue must be > 0"
        )
    return None


def _check_spd(what: str) -> Callable[[Mat], Mat]:
    def check(m: Mat) -> Mat:
        msg = _spd_problem(m, what)
        if msg:
            raise _problem(msg)
        return m

    return check


def _diagonal_or_matrix(what: str) -> Callable[[Any], Any]:
    """Before-validator: a flat list is the diagonal (entries > 0), else a 3x3 matrix."""

    def before(v: Any) -> Any:
        v = _unnumpy(v)
        if _is_flat_list(v):
            try:
                d = _POSITIVE_DIAGONAL.validate_python(v)
            except ValidationError as e:
                raise _forward(e) from None
            return ((d[0], 0.0, 0.0), (0.0, d[1], 0.0), (0.0, 0.0, d[2]))
        if not isinstance(v, list | tuple):
            raise _problem(
                f"expected {what}: a list of 3 positive diagonal entries or a symmetric positive "
                f"definite 3x3 matrix (list of 3 rows), got {show(v)}"
            )
        return v

    return before


Inertia = Annotated[
    Matrix3,
    BeforeValidator(
        _diagonal_or_matrix("an inertia"), json_schema_input_type=PositiveVector3 | Matrix3
    ),
    AfterValidator(_check_spd("inertia")),
]
"""Inertia: a positive diagonal list or an SPD 3x3 matrix, stored as the 3x3 matrix."""


# --------------------------------------------------------------------------------------------
# base model: unknown keys with hints, _deg twins, schema hooks
# --------------------------------------------------------------------------------------------


def _unknown_key_message(what: str, key: Any, allowed: list[str]) -> str:
    msg = f"unknown key {key!r} for {what}"
    close = difflib.get_close_matches(str(key), allowed, n=1)
    if close:
        msg += f" (did you mean {close[0]!r}?)"
    return msg + f"; allowed keys: {', '.join(allowed)}"


def _schema_extra(schema: dict[str, Any], cls: type["_Model"]) -> None:
    cls._json_schema_hook(schema)


class _Model(BaseModel):
    """Frozen, extra="forbid" base of every spec model."""

    model_config = ConfigDict(extra="forbid", frozen=True, json_schema_extra=_schema_extra)

    _WHAT: ClassVar[str] = "this mapping"
    """How messages name this mapping ("an S2 system", "a constraint", ...)."""
    _DEG_TWINS: ClassVar[tuple[str, ...]] = ()
    """Fields (radians) that also accept a ``<name>_deg`` twin (degrees)."""
    FILLED_KEYS: ClassVar[frozenset[str]] = frozenset()
    """Keys the model's own preparation fills in, never written in the YAML form (the loader
    leaves them out of key paths; :func:`all_keys`)."""

    @classmethod
    def allowed_keys(cls) -> list[str]:
        """The YAML keys of this mapping (aliases and ``_deg`` twins), in declaration order."""
        keys: list[str] = []
        for name, field in cls.model_fields.items():
            keys.append(field.alias or name)
            if name in cls._DEG_TWINS:
                keys.append(f"{name}_deg")
        return keys

    @classmethod
    def _accepted_keys(cls) -> set[str]:
        return set(cls.allowed_keys()) | set(cls.model_fields)

    @model_validator(mode="before")
    @classmethod
    def _prepare(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        accepted = cls._accepted_keys()
        unknown = [k for k in data if k not in accepted]
        if unknown:
            allowed = cls.allowed_keys()
            raise _problems([((k,), cls._unknown_key(k, allowed)) for k in unknown])
        data = dict(data)
        for name in cls._DEG_TWINS:
            twin = f"{name}_deg"
            if twin in data:
                if name in data:
                    raise _problem(
                        f"both {name!r} (radians) and {twin!r} (degrees) are given; "
                        f"keep only one of them",
                        twin,
                    )
                v = _unnumpy(data.pop(twin))
                # An invalid value passes through unchanged and fails the field's own validation
                # (the loader reports it under the key the user wrote).
                data[name] = math.radians(v) if _is_finite_number(v) else v
        return cls._prepare_input(data)

    @classmethod
    def _unknown_key(cls, key: Any, allowed: list[str]) -> str:
        """The message for a key this mapping does not take (``allowed``: its keys)."""
        return _unknown_key_message(cls._WHAT, key, allowed)

    @classmethod
    def _prepare_input(cls, data: dict[str, Any]) -> dict[str, Any]:
        """Hook: resolve alternative input forms (``data`` is a fresh dict)."""
        return data

    @classmethod
    def _json_schema_hook(cls, schema: dict[str, Any]) -> None:
        props = schema.setdefault("properties", {})
        required = schema.get("required", [])
        for name in cls._DEG_TWINS:
            key = cls.model_fields[name].alias or name
            twin = f"{key}_deg"
            unit = "deg/s" if name == "rate" else "degrees"
            props[twin] = {"type": "number", "title": twin, "description": f"{key} in {unit}"}
            schema.setdefault("allOf", []).append({"not": {"required": [key, twin]}})
            if key in required:
                required.remove(key)
                schema["allOf"].append({"anyOf": [{"required": [key]}, {"required": [twin]}]})
        if "required" in schema and not schema["required"]:
            del schema["required"]


# --------------------------------------------------------------------------------------------
# rotations
# --------------------------------------------------------------------------------------------


def _as_mat(a: np.ndarray) -> Mat:
    return tuple(tuple(float(x) for x in row) for row in a)  # type: ignore[return-value]


class AxisAngle(_Model):
    """A rotation input ``{axis: [x, y, z], angle: rad}`` (or ``angle_deg``).

    Attributes
    ----------
    axis
        Rotation axis; any nonzero vector (normalised here).
    angle
        Rotation angle in radians (right-hand rule).
    """

    _WHAT: ClassVar[str] = "an axis-angle rotation"
    _DEG_TWINS: ClassVar[tuple[str, ...]] = ("angle",)

    axis: Vector3
    angle: FiniteFloat

    @model_validator(mode="after")
    def _check_axis(self) -> "AxisAngle":
        n = float(np.linalg.norm(self.axis))
        if not n > ZERO_NORM:
            raise _problem(f"expected a nonzero rotation axis, got {_fmt_vec(self.axis)}", "axis")
        return self

    def matrix(self) -> Mat:
        """The rotation matrix ``exp(angle hat(axis / |axis|))``."""
        a = np.array(self.axis) / np.linalg.norm(self.axis)
        return _as_mat(exp_so3(a * self.angle))


class QuaternionRotation(_Model):
    """A rotation input ``{quaternion: [w, x, y, z]}`` (scalar first; normalised here).

    Attributes
    ----------
    quaternion
        ``[w, x, y, z]``, any nonzero 4-vector.
    """

    _WHAT: ClassVar[str] = "a quaternion rotation"

    quaternion: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]

    @model_validator(mode="after")
    def _check_norm(self) -> "QuaternionRotation":
        if not float(np.linalg.norm(self.quaternion)) > ZERO_NORM:
            raise _problem(
                f"expected a nonzero quaternion [w, x, y, z], got {_fmt_vec(self.quaternion)}; "
                "the identity is [1, 0, 0, 0]",
                "quaternion",
            )
        return self

    def matrix(self) -> Mat:
        """The rotation matrix of the normalised quaternion."""
        return _as_mat(quaternion_to_matrix(np.array(self.quaternion)))


def _rotation_before(v: Any) -> Any:
    v = _unnumpy(v)
    if isinstance(v, dict):
        cls: type[AxisAngle] | type[QuaternionRotation] = (
            QuaternionRotation if "quaternion" in v else AxisAngle
        )
        try:
            return cls.model_validate(v).matrix()
        except ValidationError as e:
            raise _forward(e) from None
    if isinstance(v, list | tuple) and len(v) > 0 and _is_flat_list(v):
        raise _problem(f"expected a rotation ({ROTATION_FORMS}), got the flat list {show(v)}")
    if not isinstance(v, list | tuple):
        raise _problem(f"expected a rotation ({ROTATION_FORMS}), got {show(v)}")
    return v


def _rotation_after(m: Mat) -> Mat:
    res = float(rotation_residual(np.array(m)))
    if not res <= ROTATION_TOL:
        a = np.array(m)
        raise _problem(
            f"expected a rotation matrix (R^T R = I, det R = +1), got residual "
            f"max(||R^T R - I||, |det R - 1|) = {res:.3g} > {ROTATION_TOL:g} "
            f"(det R = {np.linalg.det(a):.6g}); rotations are never silently fixed: give the rows "
            "with more digits, or use {axis, angle} or {quaternion}"
        )
    return m


RotationInput = Matrix3 | AxisAngle | QuaternionRotation
Rotation = Annotated[
    Matrix3,
    BeforeValidator(_rotation_before, json_schema_input_type=RotationInput),
    AfterValidator(_rotation_after),
]
"""A rotation in any accepted form, stored as its 3x3 matrix (rows)."""


def _vector_or_rotation(v: Any) -> str | None:
    if isinstance(v, np.ndarray):
        return "3-vector" if v.ndim == 1 else "rotation-input"
    if isinstance(v, dict | BaseModel):
        return "rotation-input"
    if isinstance(v, list | tuple):
        return "3-vector" if _is_flat_list(v) else "rotation-input"
    return None


PointOrRotation = Annotated[
    Annotated[Vector3, Tag("3-vector")] | Annotated[Rotation, Tag("rotation-input")],
    Discriminator(
        _vector_or_rotation,
        custom_error_type="geocbf_point_or_rotation",
        custom_error_message=(
            f"expected a 3-vector [x, y, z] (R3, S2) or a rotation (SO3: {ROTATION_FORMS})"
        ),
    ),
]
"""A point (R3, S2: a 3-vector) or a rotation (SO3); which one is checked against the manifold."""


def _is_matrix(value: Any) -> bool:
    return isinstance(value, tuple) and len(value) > 0 and isinstance(value[0], tuple)


# --------------------------------------------------------------------------------------------
# systems
# --------------------------------------------------------------------------------------------


class R3System(_Model):
    """Point mass on R^3: ``m qddot = u + m g_vec``.

    Attributes
    ----------
    manifold
        ``"R3"``.
    mass
        Mass m > 0.
    gravity
        Gravity vector ``g_vec`` (default 0).
    """

    _WHAT: ClassVar[str] = "an R3 system"

    manifold: Literal["R3"]
    mass: PositiveFloat
    gravity: Vector3 = ZERO3


class S2System(_Model):
    """Spherical pendulum on S^2.

    Attributes
    ----------
    manifold
        ``"S2"``.
    mass
        Mass m > 0.
    length
        Pendulum length l > 0.
    gravity
        Gravity g >= 0 along ``-e3`` (default 9.81).
    """

    _WHAT: ClassVar[str] = "an S2 system"

    manifold: Literal["S2"]
    mass: PositiveFloat
    length: PositiveFloat
    gravity: NonNegativeFloat = 9.81


class SO3System(_Model):
    """Rigid body / 3D pendulum on SO(3): ``J Wdot = J W x W + u + tau_g(R)``.

    Attributes
    ----------
    manifold
        ``"SO3"``.
    inertia
        Inertia J, given as a positive diagonal list or an SPD 3x3 matrix; stored as the 3x3
        matrix.
    gravity_torque
        ``mgrho`` = m g times the centre of mass in the body frame (default 0).
    """

    _WHAT: ClassVar[str] = "an SO3 system"

    manifold: Literal["SO3"]
    inertia: Inertia
    gravity_torque: Vector3 = ZERO3


System = Annotated[R3System | S2System | SO3System, Field(discriminator="manifold")]

# pydantic needs one literal tag per system model (the discriminated union above); everything
# else about a manifold comes from its registry entry. The tags must be the registered names.
SYSTEM_MODELS: dict[str, type[_Model]] = {
    get_args(cls.model_fields["manifold"].annotation)[0]: cls
    for cls in (R3System, S2System, SO3System)
}
"""The spec system model of each registered manifold (by its ``manifold`` tag)."""
if set(SYSTEM_MODELS) != set(MANIFOLDS):
    raise RegistrationError(
        f"spec system models {sorted(SYSTEM_MODELS)} do not match the registered manifolds "
        f"{sorted(MANIFOLDS)}: add the manifold's system model to spec/models.py System"
    )


def lambda_min_metric(system: R3System | S2System | SO3System) -> float:
    """Smallest eigenvalue of the metric M: ``mass`` on R3, 1 on S2, ``lambda_min(J)`` on SO3."""
    return manifold_entry(system.manifold).metric_lambda_min(system)


# --------------------------------------------------------------------------------------------
# signals and references: geocbf_spec.spec.references (re-exported here)
# --------------------------------------------------------------------------------------------
SpecModel = _Model
"""The base of every spec model (frozen, ``extra="forbid"``, unknown keys named)."""
spec_problem = _problem
"""One validation problem at a key path (a pydantic custom error in the loader's words)."""
spec_problems = _problems
"""Several ``(key path, message)`` problems as one validation error."""
plain_value = _unnumpy
"""A numpy scalar or array as the plain Python value (floats, lists); anything else as is."""
is_number = _is_number
"""Whether a value is a real number (not a bool)."""
fmt_vec = _fmt_vec
"""A vector as ``[x, y, z]`` with short numbers (for messages)."""

from .references import (  # noqa: E402
    CircleReference,
    ConstantReference,
    Direction,
    Reference,
    Signal,
    SignalField,
    SinesReference,
    SphericalReference,
    SpinReference,
    Term,
    ZYXReference,
)

# --------------------------------------------------------------------------------------------
# constraints
# --------------------------------------------------------------------------------------------


def _center_tag(v: Any) -> str | None:
    if isinstance(v, dict) and "kind" in v:
        return "family"
    if isinstance(v, BaseModel) and "kind" in type(v).model_fields:
        return "family"
    return _vector_or_rotation(v)


Center = Annotated[
    Annotated[Vector3, Tag("3-vector")]
    | Annotated[Rotation, Tag("rotation-input")]
    | Annotated[Reference, Tag("family")],
    Discriminator(
        _center_tag,
        custom_error_type="geocbf_point_or_rotation",
        custom_error_message=(
            f"expected a 3-vector [x, y, z] (R3, S2) or a rotation (SO3: {ROTATION_FORMS})"
        ),
    ),
]
"""A ball's centre: a fixed point / rotation (as :data:`PointOrRotation`) or a reference family
of the manifold (a mapping with ``kind``: a moving centre)."""

ShapePositive = Annotated[
    float,
    Strict(),
    AllowInfNan(False),
    Field(le=MAX_MAGNITUDE, json_schema_extra={"exclusiveMinimum": 0}),
    BeforeValidator(_unnumpy),
]
"""A positive shape parameter (semi-axis, radius, max): checked > 0 by the shape's model, whose
message names the shape (the schema says ``> 0`` too)."""
ShapePositiveVector3 = Annotated[
    tuple[ShapePositive, ShapePositive, ShapePositive], BeforeValidator(_unnumpy)
]


class _ConstraintModel(_Model):
    """Common base of the constraint models (one per registered shape, see :data:`SHAPES`).

    Every model has ``name``, ``shape``, ``keep`` (``"inside"`` for one-sided shapes), ``gamma``
    (None for ``speed``) and ``mu``; the shape's own keys follow its class.
    """

    SHAPE_NAME: ClassVar[str] = ""
    """The ``shape:`` keyword of the model."""
    ON_MANIFOLDS: ClassVar[tuple[str, ...] | None] = None
    """The manifolds the shape is defined on (None: every manifold)."""
    ONE_SIDED: ClassVar[str] = ""
    """Why the shape takes no ``keep`` (its one side), empty when it has two sides."""
    NO_GAMMA: ClassVar[str] = ""
    """Why the shape takes no ``gamma``, empty when it takes one."""

    if TYPE_CHECKING:  # fields of every subclass (declared there, in the YAML key order)
        name: str | None
        shape: str
        mu: float

        @property
        def keep(self) -> str: ...  # a field, or "inside" on one-sided shapes

        @property
        def gamma(self) -> float | None: ...  # a field, or None on speed

    @property
    def delta(self) -> int:
        """0 for ``keep: inside``, 1 for ``keep: outside``."""
        return 0 if self.keep == "inside" else 1

    @property
    def sign(self) -> int:
        """``s = (-1)**delta``: +1 inside, -1 outside."""
        return 1 if self.keep == "inside" else -1

    @property
    def moving(self) -> bool:
        """The constraint depends on time (a moving centre or direction)."""
        return False

    @classmethod
    def _unknown_key(cls, key: Any, allowed: list[str]) -> str:
        hint = ""
        if key == "keep" and cls.ONE_SIDED:
            hint = f" ({cls.ONE_SIDED})"
        elif key == "gamma" and cls.NO_GAMMA:
            hint = f" ({cls.NO_GAMMA})"
        else:
            owners = [
                s for s, m in SHAPES.items() if s != cls.SHAPE_NAME and key in m.allowed_keys()
            ]
            if owners:
                hint = f" ({key!r} is a key of {', '.join(owners)})"
        if not hint:
            close = difflib.get_close_matches(str(key), allowed, n=1)
            if close:
                hint = f" (did you mean {close[0]!r}?)"
        return f"{cls.SHAPE_NAME} does not take {key!r}{hint}; its keys are {', '.join(allowed)}"

    def check(self, m: str) -> list[tuple[Loc, str]]:
        """Problems that depend on the system's manifold ``m`` (paths relative to the model)."""
        return []


def _positive_problems(shape: str, key: str, values: Any, what: str) -> list[tuple[Loc, str]]:
    """``values`` (a float or a 3-tuple) must be >= MIN_POSITIVE, with messages naming the shape."""
    items: list[tuple[Loc, str]] = []
    many = isinstance(values, tuple)
    for j, x in enumerate(values if many else (values,)):
        if not x >= MIN_POSITIVE:
            loc: Loc = (key, j) if many else (key,)
            tiny = " (a positive quantity this small is numerically zero)" if x > 0 else ""
            items.append(
                (loc, f"expected {shape} {what} > 0 (>= {MIN_POSITIVE:g}), got {x!r}{tiny}")
            )
    return items


def _nonzero_problem(shape: str, key: str, v: Vec, what: str) -> list[tuple[Loc, str]]:
    if float(np.linalg.norm(v)) > ZERO_NORM:
        return []
    return [
        (
            (key,),
            f"expected a nonzero {what} for {shape} (any length above {ZERO_NORM:g}: it is "
            f"normalised), got {_fmt_vec(v)}",
        )
    ]


def _check_family(m: str, family: Any, key: str, what: str) -> list[tuple[Loc, str]]:
    """A moving centre / direction ``family`` must be a reference family of manifold ``m``."""
    allowed = REFERENCE_KINDS[m]
    if family.kind not in allowed:
        owners = [n for n in MANIFOLDS if family.kind in REFERENCE_KINDS[n]]
        return [
            (
                (key, "kind"),
                f"{what} follows a reference family of {m} ({', '.join(allowed)}); got "
                f"{family.kind!r}, a family of {' and '.join(owners)}",
            )
        ]
    return [(((key, *loc[1:])), msg) for loc, msg in _check_reference(m, family)]


class Constraint(_ConstraintModel):
    """One ``ball`` constraint (the paper's shape, the default) ``g = s (b - Psi(q, center))``.

    Attributes
    ----------
    name
        Name (default ``c<index>``, filled by :class:`Spec`).
    shape
        ``"ball"`` (the default when ``shape`` is absent; not serialised).
    center
        R3/S2: the centre point (unit on S2); SO3: the centre rotation (3x3 matrix); or a
        reference family model of the manifold (a moving centre, has ``kind``).
    keep
        ``"inside"`` (delta = 0) or ``"outside"`` (delta = 1) the region ``Psi <= b``.
    b
        The resolved level (from ``b``, ``radius`` -> ``r^2/2`` or ``half_angle`` ->
        ``1 - cos(half_angle)``).
    radius
        The ball radius if it was given (R3 only; not serialised: ``b`` is canonical).
    half_angle
        The half-angle in radians if it was given (S2, SO3; not serialised).
    gamma, mu
        Gains of the extended constraint and of the CBF, both > 0.
    """

    _WHAT: ClassVar[str] = "a constraint"
    SHAPE_NAME: ClassVar[str] = "ball"
    _DEG_TWINS: ClassVar[tuple[str, ...]] = ("half_angle",)
    _LEVELS: ClassVar[tuple[str, ...]] = ("b", "radius", "half_angle")

    name: Name | None = None
    shape: Literal["ball"] = Field(default="ball", exclude=True)
    center: Center
    keep: Literal["inside", "outside"]
    b: FiniteFloat
    radius: PositiveFloat | None = Field(default=None, exclude=True)
    half_angle: FiniteFloat | None = Field(default=None, exclude=True)
    gamma: PositiveFloat
    mu: PositiveFloat

    @property
    def moving(self) -> bool:
        """The centre follows a reference family (``center`` has ``kind``)."""
        return not isinstance(self.center, tuple)

    @classmethod
    def _unknown_key(cls, key: Any, allowed: list[str]) -> str:
        msg = _unknown_key_message(cls._WHAT, key, allowed)
        owners = [s for s, m in SHAPES.items() if s != "ball" and key in m.allowed_keys()]
        if owners:  # a key of another shape on a constraint without (or with a wrong) shape
            msg += (
                f" ({key!r} is a key of {', '.join(owners)}: this constraint is a ball, the "
                f"shape of a constraint without shape; give shape: {owners[0]})"
            )
        return msg

    @classmethod
    def _prepare_input(cls, data: dict[str, Any]) -> dict[str, Any]:
        given = [k for k in cls._LEVELS if data.get(k) is not None]
        if len(given) > 1:
            raise _problem(
                f"{' and '.join(repr(k) for k in given)} are both given; give exactly one level: "
                "b, radius (R3 ball) or half_angle / half_angle_deg (S2, SO3 cone)",
                given[-1],
            )
        if not given:
            raise _problem(
                "the level is missing; give exactly one of: b, radius (R3 ball: b = r^2/2), "
                "half_angle or half_angle_deg (S2, SO3: b = 1 - cos(half_angle))",
                "b",
            )
        level = given[0]
        v = _unnumpy(data[level])
        if level == "radius":
            if _is_finite_number(v) and 0.5 * v * v > MAX_MAGNITUDE:
                raise _problem(
                    f"expected a radius <= {math.sqrt(2 * MAX_MAGNITUDE):.6g} (b = r^2/2 <= "
                    f"{MAX_MAGNITUDE:g}), got {v!r}",
                    "radius",
                )
            data["b"] = 0.5 * v * v if _is_finite_number(v) else 0.0  # else: radius fails itself
        elif level == "half_angle":
            data["b"] = 1.0 - math.cos(v) if _is_finite_number(v) else 0.0
        return data

    def check(self, m: str) -> list[tuple[Loc, str]]:
        if self.moving:
            return _check_family(m, self.center, "center", f"a moving centre on {m}")
        msg = _shape_problem(m, self.center)
        return [(("center",), msg)] if msg else []

    @classmethod
    def _json_schema_hook(cls, schema: dict[str, Any]) -> None:
        super()._json_schema_hook(schema)
        req = schema.get("required", [])
        if "b" in req:
            req.remove("b")
        schema.setdefault("allOf", []).append(
            {"anyOf": [{"required": [k]} for k in ("b", "radius", "half_angle", "half_angle_deg")]}
        )


BallConstraint = Constraint


class HalfSpaceConstraint(_ConstraintModel):
    """A ``halfspace`` constraint (R3): keep ``normal . q <= offset``.

    Attributes
    ----------
    normal
        The outward normal N (any nonzero length; the shape normalises it and scales the offset
        with it, so ``g = (offset - N.q)/|N|`` is in metres).
    offset
        The offset.
    keep
        Always ``"inside"`` (one side; flip the normal for the other).
    gamma, mu
        Gains, > 0.
    """

    _WHAT: ClassVar[str] = "a halfspace constraint"
    SHAPE_NAME: ClassVar[str] = "halfspace"
    ON_MANIFOLDS: ClassVar[tuple[str, ...] | None] = ("R3",)
    ONE_SIDED: ClassVar[str] = (
        "a half-space has one side: it keeps normal.q <= offset; for the other side negate "
        "normal and offset"
    )

    name: Name | None = None
    shape: Literal["halfspace"]
    normal: Vector3
    offset: FiniteFloat
    gamma: PositiveFloat
    mu: PositiveFloat

    @property
    def keep(self) -> str:
        """``"inside"``: a half-space has one side."""
        return "inside"

    @model_validator(mode="after")
    def _check_values(self) -> "HalfSpaceConstraint":
        items = _nonzero_problem("halfspace", "normal", self.normal, "normal")
        if items:
            raise _problems(items)
        return self


class EllipsoidConstraint(_ConstraintModel):
    """An ``ellipsoid`` constraint (R3): ``(q - c)^T A (q - c) <= 1``, ``A = Q diag(1/a^2) Q^T``.

    Attributes
    ----------
    center
        The centre c.
    semi_axes
        The semi-axes a (> 0), along the columns of the orientation Q.
    orientation
        Q as given (any rotation form, stored as its matrix), or None; see
        :attr:`orientation_matrix`.
    keep
        ``"inside"`` or ``"outside"``.
    gamma, mu
        Gains, > 0.
    """

    _WHAT: ClassVar[str] = "an ellipsoid constraint"
    SHAPE_NAME: ClassVar[str] = "ellipsoid"
    ON_MANIFOLDS: ClassVar[tuple[str, ...] | None] = ("R3",)

    name: Name | None = None
    shape: Literal["ellipsoid"]
    center: Vector3
    semi_axes: ShapePositiveVector3
    orientation: Rotation | None = None
    keep: Literal["inside", "outside"]
    gamma: PositiveFloat
    mu: PositiveFloat

    @property
    def orientation_matrix(self) -> Mat:
        """Q (identity when ``orientation`` is omitted)."""
        return IDENTITY if self.orientation is None else self.orientation

    @model_validator(mode="after")
    def _check_values(self) -> "EllipsoidConstraint":
        items = _positive_problems("ellipsoid", "semi_axes", self.semi_axes, "semi-axes")
        if items:
            raise _problems(items)
        return self


class CylinderConstraint(_ConstraintModel):
    """A ``cylinder`` constraint (R3): the infinite cylinder ``|P_n (q - point)| <= radius``.

    Attributes
    ----------
    point
        A point on the axis.
    axis
        The axis direction n (any nonzero length; normalised by the shape).
    radius
        The radius (> 0).
    keep
        ``"inside"`` or ``"outside"``.
    gamma, mu
        Gains, > 0.
    """

    _WHAT: ClassVar[str] = "a cylinder constraint"
    SHAPE_NAME: ClassVar[str] = "cylinder"
    ON_MANIFOLDS: ClassVar[tuple[str, ...] | None] = ("R3",)

    name: Name | None = None
    shape: Literal["cylinder"]
    point: Vector3
    axis: Vector3
    radius: ShapePositive
    keep: Literal["inside", "outside"]
    gamma: PositiveFloat
    mu: PositiveFloat

    @model_validator(mode="after")
    def _check_values(self) -> "CylinderConstraint":
        items = _nonzero_problem("cylinder", "axis", self.axis, "axis")
        items += _positive_problems("cylinder", "radius", self.radius, "radius")
        if items:
            raise _problems(items)
        return self


def _direction_tag(v: Any) -> str | None:
    if isinstance(v, dict) or (isinstance(v, BaseModel) and "kind" in type(v).model_fields):
        return "family"
    if isinstance(v, list | tuple | np.ndarray):
        return "3-vector"
    return None


PointingDirection = Annotated[
    Annotated[Vector3, Tag("3-vector")] | Annotated[Reference, Tag("family")],
    Discriminator(
        _direction_tag,
        custom_error_type="geocbf_direction",
        custom_error_message=(
            "expected a direction: a nonzero 3-vector [x, y, z] or an S2 reference family "
            "(a mapping with kind: circle, spherical or constant)"
        ),
    ),
]
"""A pointing direction: a fixed vector or an S2 reference family (a moving direction)."""

POINTING_FAMILY_MANIFOLD = "S2"
"""A moving pointing direction is a unit vector: it follows a reference family of S2."""


class PointingConstraint(_ConstraintModel):
    """A ``pointing`` constraint (SO3): ``g = s (r . (R b) - cos(half_angle))``.

    Attributes
    ----------
    body_axis
        The body-frame axis b (any nonzero length; normalised by the shape).
    direction
        The inertial direction r: a nonzero 3-vector (normalised by the shape) or an S2
        reference family model (a moving direction, has ``kind``).
    half_angle
        Cone half-angle in radians, in (0, pi) (``half_angle_deg`` accepted).
    keep
        ``"inside"`` (keep b within half_angle of r) or ``"outside"`` (keep it away).
    gamma, mu
        Gains, > 0.
    """

    _WHAT: ClassVar[str] = "a pointing constraint"
    SHAPE_NAME: ClassVar[str] = "pointing"
    ON_MANIFOLDS: ClassVar[tuple[str, ...] | None] = ("SO3",)
    _DEG_TWINS: ClassVar[tuple[str, ...]] = ("half_angle",)

    name: Name | None = None
    shape: Literal["pointing"]
    body_axis: Vector3
    direction: PointingDirection
    half_angle: FiniteFloat
    keep: Literal["inside", "outside"]
    gamma: PositiveFloat
    mu: PositiveFloat

    @property
    def moving(self) -> bool:
        """The direction follows an S2 reference family."""
        return not isinstance(self.direction, tuple)

    @model_validator(mode="after")
    def _check_values(self) -> "PointingConstraint":
        items = _nonzero_problem("pointing", "body_axis", self.body_axis, "body_axis")
        if isinstance(self.direction, tuple):
            items += _nonzero_problem("pointing", "direction", self.direction, "direction")
        if not 0.0 < self.half_angle < math.pi:
            items.append(
                (
                    ("half_angle",),
                    f"expected a pointing half-angle in (0, pi) radians ((0, 180) degrees), got "
                    f"{self.half_angle:.6g} rad ({math.degrees(self.half_angle):.6g} deg)",
                )
            )
        if items:
            raise _problems(items)
        return self

    def check(self, m: str) -> list[tuple[Loc, str]]:
        if not self.moving:
            return []
        fm = POINTING_FAMILY_MANIFOLD
        return _check_family(fm, self.direction, "direction", "a moving pointing direction")


class SpeedConstraint(_ConstraintModel):
    """A ``speed`` constraint (every manifold): ``|v| <= max`` (``|W|`` on SO3).

    Relative degree 1: ``h = g = max^2 - |v|^2``, so there is no ``gamma`` (:attr:`gamma` is
    None) and no ``keep`` (always ``"inside"``).

    Attributes
    ----------
    max
        The speed bound (> 0; rad/s on SO3).
    mu
        CBF gain, > 0.
    """

    _WHAT: ClassVar[str] = "a speed constraint"
    SHAPE_NAME: ClassVar[str] = "speed"
    ONE_SIDED: ClassVar[str] = "a speed limit has one side: |v| <= max"
    NO_GAMMA: ClassVar[str] = (
        "speed is a velocity constraint of relative degree 1: h = g = max^2 - |v|^2, no gamma"
    )

    name: Name | None = None
    shape: Literal["speed"]
    max: ShapePositive
    mu: PositiveFloat

    @property
    def keep(self) -> str:
        """``"inside"``: a speed limit has one side."""
        return "inside"

    @property
    def gamma(self) -> None:
        """None: a relative-degree-1 constraint has no gamma."""
        return None

    @model_validator(mode="after")
    def _check_values(self) -> "SpeedConstraint":
        items = _positive_problems("speed", "max", self.max, "max")
        if items:
            raise _problems(items)
        return self


SHAPES: dict[str, type[_ConstraintModel]] = {
    cls.SHAPE_NAME: cls
    for cls in (
        Constraint,
        HalfSpaceConstraint,
        EllipsoidConstraint,
        CylinderConstraint,
        PointingConstraint,
        SpeedConstraint,
    )
}
"""The constraint model of each shape, by its ``shape:`` keyword (the spec layer's list of
shapes; it must equal the shape registry's :func:`geocbf_spec.shapes.shape_names`)."""
DEFAULT_SHAPE = "ball"
"""The shape of a constraint without ``shape``."""


def _constraint_tag(v: Any) -> str | None:
    if isinstance(v, _ConstraintModel):
        return v.shape
    if isinstance(v, dict):
        s = v.get("shape", DEFAULT_SHAPE)
        return s if isinstance(s, str) and s in SHAPES else None
    return None


def _constraint_before(v: Any) -> Any:
    if isinstance(v, _ConstraintModel):
        return v
    if not isinstance(v, dict):
        raise _problem(f"expected a mapping (key: value, ...), got {show(v)}")
    s = v.get("shape", DEFAULT_SHAPE)
    if not isinstance(s, str) or s not in SHAPES:
        msg = (
            f"unknown constraint shape {show(s)}"
            if isinstance(s, str)
            else f"expected a constraint shape name (text), got {show(s)}"
        )
        close = difflib.get_close_matches(str(s), list(SHAPES), n=1)
        if close:
            msg += f" (did you mean {close[0]!r}?)"
        raise _problem(
            msg + f"; registered shapes: {', '.join(SHAPES)} (without shape: {DEFAULT_SHAPE})",
            "shape",
        )
    return v


AnyConstraint = Annotated[
    Annotated[
        Annotated[Constraint, Tag("ball")]
        | Annotated[HalfSpaceConstraint, Tag("halfspace")]
        | Annotated[EllipsoidConstraint, Tag("ellipsoid")]
        | Annotated[CylinderConstraint, Tag("cylinder")]
        | Annotated[PointingConstraint, Tag("pointing")]
        | Annotated[SpeedConstraint, Tag("speed")],
        Discriminator(
            _constraint_tag,
            custom_error_type="geocbf_constraint",
            custom_error_message="expected a constraint mapping with a registered shape",
        ),
    ],
    BeforeValidator(_constraint_before),
]
"""A constraint of any shape, chosen by its ``shape`` key (``ball`` when absent)."""


# --------------------------------------------------------------------------------------------
# clf, qp, controller, initial, simulation, verification
# --------------------------------------------------------------------------------------------


class CLF(_Model):
    """CLF ``V = alpha Psi + 1/2 <<e_v, e_v>> + eps <e_q, e_v>`` and its decay rate.

    Attributes
    ----------
    alpha
        Weight of Psi, > 0.
    eps
        Cross-term weight, >= 0.
    eta
        Decay rate in ``Vdot + eta V <= delta``, > 0.
    """

    _WHAT: ClassVar[str] = "clf"

    alpha: PositiveFloat
    eps: NonNegativeFloat
    eta: PositiveFloat


def _H_tag(v: Any) -> str | None:
    v = _unnumpy(v)
    if isinstance(v, str):
        return "H-name" if v == "identity" else None
    if _is_number(v):
        return "H-scalar"
    if isinstance(v, list | tuple):
        return "H-diagonal" if _is_flat_list(v) else "H-matrix"
    return None


HField = Annotated[
    Annotated[Literal["identity"], Tag("H-name")]
    | Annotated[PositiveFloat, Tag("H-scalar")]
    | Annotated[PositiveVector3, Tag("H-diagonal")]
    | Annotated[Matrix3, AfterValidator(_check_spd("H")), Tag("H-matrix")],
    Discriminator(
        _H_tag,
        custom_error_type="geocbf_H",
        custom_error_message=(
            "expected H: identity, a positive number, a list of 3 positive diagonal entries, "
            "or a symmetric positive definite 3x3 matrix"
        ),
    ),
]


class Box(_Model):
    """A box ``lower < upper`` (componentwise).

    Attributes
    ----------
    lower, upper
        The corners.
    """

    _WHAT: ClassVar[str] = "a box {lower, upper}"

    lower: Vector3
    upper: Vector3

    @model_validator(mode="after")
    def _check_order(self) -> "Box":
        bad = [i for i in range(3) if not self.lower[i] < self.upper[i]]
        if bad:
            raise _problem(
                f"expected lower < upper in every component, got lower {_fmt_vec(self.lower)}, "
                f"upper {_fmt_vec(self.upper)} (component {', '.join(map(str, bad))})",
                "upper",
            )
        return self


class InputBounds(Box):
    """Box bounds on the total input u: ``{max_abs: m}`` or ``{lower: [..], upper: [..]}``.

    Attributes
    ----------
    max_abs
        The symmetric bound if it was given (not serialised: ``lower``/``upper`` are canonical).
    lower, upper
        The resolved bounds (``max_abs`` gives ``-max_abs`` and ``+max_abs``).
    """

    _WHAT: ClassVar[str] = "input_bounds"

    max_abs: PositiveFloat | None = Field(default=None, exclude=True)

    @classmethod
    def _prepare_input(cls, data: dict[str, Any]) -> dict[str, Any]:
        if "max_abs" in data:
            if "lower" in data or "upper" in data:
                raise _problem(
                    "give either max_abs or lower and upper, not both",
                    "max_abs",
                )
            m = _unnumpy(data["max_abs"])
            m = float(m) if _is_finite_number(m) and m > 0 else 1.0  # else: max_abs fails itself
            data["lower"] = (-m, -m, -m)
            data["upper"] = (m, m, m)
        elif "lower" not in data and "upper" not in data:
            raise _problem(
                "expected {max_abs: m} or {lower: [..], upper: [..]} (or input_bounds: null)"
            )
        return data

    @classmethod
    def _json_schema_hook(cls, schema: dict[str, Any]) -> None:
        super()._json_schema_hook(schema)
        schema.pop("required", None)
        schema["oneOf"] = [
            {
                "required": ["max_abs"],
                "not": {"anyOf": [{"required": ["lower"]}, {"required": ["upper"]}]},
            },
            {"required": ["lower", "upper"], "not": {"required": ["max_abs"]}},
        ]


class QP(_Model):
    """The CLF-CBF QP settings.

    Attributes
    ----------
    H
        Cost matrix as given: ``"identity"``, a positive scalar, a positive diagonal or an SPD 3x3
        matrix; see :meth:`H_matrix`.
    lambda_
        Relaxation weight of delta (YAML key ``lambda``), > 0.
    input_bounds
        Box bounds on u, or None.
    fallback
        ``"zero"`` (the paper) or ``"least_violation"`` when the QP is infeasible.
    backend
        ``"daqp"`` (default) or ``"cvxpy"``.
    """

    model_config = ConfigDict(
        validate_by_name=True, validate_by_alias=True, serialize_by_alias=True
    )
    _WHAT: ClassVar[str] = "qp"

    H: HField = "identity"
    lambda_: PositiveFloat = Field(default=1000.0, alias="lambda")
    input_bounds: InputBounds | None = None
    fallback: Literal["zero", "least_violation"] = "zero"
    backend: Literal["daqp", "cvxpy"] = "daqp"

    def H_matrix(self) -> Mat:
        """``H`` as a 3x3 matrix (tuple of rows)."""
        H = self.H
        if isinstance(H, str):
            return IDENTITY
        if isinstance(H, float | int):
            return _as_mat(float(H) * np.eye(3))
        if not isinstance(H[0], tuple):
            return _as_mat(np.diag(np.array(H, dtype=float)))
        return H


class Controller(_Model):
    """Controller selection and PD gains.

    Attributes
    ----------
    kind
        ``geometric_pd``, ``clf_min_norm``, ``clf_qp``, ``clf_cbf_qp`` (default) or
        ``safety_filter``.
    kp, kd
        PD gains (> 0) of ``geometric_pd`` and ``safety_filter``.
    """

    _WHAT: ClassVar[str] = "controller"

    kind: Literal["geometric_pd", "clf_min_norm", "clf_qp", "clf_cbf_qp", "safety_filter"] = (
        "clf_cbf_qp"
    )
    kp: PositiveFloat = 4.0
    kd: PositiveFloat = 3.0


class Initial(_Model):
    """Initial state.

    Attributes
    ----------
    q
        R3: a point; S2: a unit vector; SO3: a rotation (stored as its 3x3 matrix).
    v
        R3, S2: the velocity qdot (tangent on S2); SO3: the body rate W. Default 0.
    """

    _WHAT: ClassVar[str] = "initial"

    q: PointOrRotation
    v: Vector3 = ZERO3


class Simulation(_Model):
    """Simulation settings.

    Attributes
    ----------
    t_final
        Final time (> 0, default 10).
    dt
        Integration step (> 0, <= t_final, default 1e-3).
    control_period
        Zero-order-hold period (>= dt), or None for a continuous closed loop.
    project
        Re-project the state onto the manifold after each step.
    integrator
        ``rk4`` (MATH.md section 5: classical RK4; on SO3 on R's nine entries) or ``rkmk4``
        (on SO3 the Runge-Kutta-Munthe-Kaas Lie-group method: R stays on SO(3) to rounding;
        elsewhere the same as rk4).
    jump_threshold
        Input jump threshold of the summary (input units, > 0), or None: a tenth of the input
        box's widest component (else of the run's widest input range).
    """

    _WHAT: ClassVar[str] = "simulation"

    t_final: PositiveFloat = 10.0
    dt: PositiveFloat = 1e-3
    control_period: PositiveFloat | None = None
    project: StrictBool = False
    integrator: Literal["rk4", "rkmk4"] = "rk4"
    jump_threshold: PositiveFloat | None = None

    @model_validator(mode="after")
    def _check_steps(self) -> "Simulation":
        items: list[tuple[Loc, str]] = []
        if self.dt > self.t_final:
            items.append(
                (("dt",), f"expected dt <= t_final = {self.t_final:g}, got dt = {self.dt:g}")
            )
        elif self.t_final / self.dt > MAX_STEPS:
            items.append(
                (
                    ("dt",),
                    f"expected at most {MAX_STEPS:g} steps t_final/dt, got "
                    f"{self.t_final / self.dt:.3g} (t_final = {self.t_final:g}, dt = "
                    f"{self.dt:g}); increase dt or shorten t_final",
                )
            )
        if self.control_period is not None and self.control_period < self.dt:
            items.append(
                (
                    ("control_period",),
                    f"expected control_period >= dt = {self.dt:g}, got {self.control_period:g}; "
                    "the controller cannot be sampled faster than the integration step "
                    "(use null for a continuous closed loop)",
                )
            )
        if items:
            raise _problems(items)
        return self


class Verification(_Model):
    """Settings of ``geocbf verify``.

    Attributes
    ----------
    samples
        Number of sampled states (> 0).
    seed
        Random seed (>= 0).
    velocity_bound
        Bound on ``|v|`` (``|W|`` on SO3) of sampled states, > 0.
    input_bound
        Per-component bound on u when ``qp.input_bounds`` is null, > 0.
    position_bounds
        R3 only: a box sampled for q when no keep-inside ball bounds it.
    certify_cells
        Cell budget of ``geocbf verify --certify`` for this spec (``--cells`` overrides it;
        None: the CLI's default, ``CERTIFY_CELLS``).
    """

    _WHAT: ClassVar[str] = "verification"

    samples: Annotated[int, Strict(), Field(gt=0, le=MAX_SAMPLES), BeforeValidator(_unnumpy)] = (
        20000
    )
    seed: NonNegativeInt = 0
    velocity_bound: PositiveFloat = 3.0
    input_bound: PositiveFloat = 50.0
    position_bounds: Box | None = None
    certify_cells: (
        Annotated[int, Strict(), Field(gt=0, le=MAX_CERTIFY_CELLS), BeforeValidator(_unnumpy)]
        | None
    ) = None


# --------------------------------------------------------------------------------------------
# root
# --------------------------------------------------------------------------------------------


def clf_c1(spec: "Spec") -> float:
    """``c1 = (alpha+1)/2 - sqrt(((alpha-1)/2)^2 + eps^2/lambda_min(M))`` (MATH.md section 2).

    ``V >= c1 (Psi + 1/2 ||e_v||_M^2)``; the spec is valid only if ``c1 > 0``.
    """
    return _c1(spec.clf.alpha, spec.clf.eps, lambda_min_metric(spec.system))


def _c1(alpha: float, eps: float, lam: float) -> float:
    return (alpha + 1.0) / 2.0 - math.sqrt(((alpha - 1.0) / 2.0) ** 2 + eps * eps / lam)


class Spec(_Model):
    """A geocbf spec: system, reference, constraints, controller and run settings (SPEC.md).

    Attributes
    ----------
    name
        Free text.
    system
        :class:`R3System`, :class:`S2System` or :class:`SO3System` (by ``manifold``).
    reference
        One of the reference families allowed on the manifold.
    constraints
        The CBF constraints, one model of its shape each (:data:`AnyConstraint`; names filled as
        ``c<index>`` when absent).
    clf, qp, controller, initial, simulation, verification
        See the submodels.
    """

    _WHAT: ClassVar[str] = "the spec (top level)"

    name: Name
    system: System
    reference: Reference
    constraints: tuple[AnyConstraint, ...] = ()
    clf: CLF
    qp: QP = Field(default_factory=QP)
    controller: Controller = Field(default_factory=Controller)
    initial: Initial
    simulation: Simulation = Field(default_factory=Simulation)
    verification: Verification = Field(default_factory=Verification)

    @property
    def manifold(self) -> str:
        """The registry name of the system's manifold (one of :data:`MANIFOLDS`)."""
        return self.system.manifold

    @classmethod
    def _prepare_input(cls, data: dict[str, Any]) -> dict[str, Any]:
        # A reference kind of another manifold would otherwise surface as a list of unknown keys.
        system, ref = data.get("system"), data.get("reference")
        if isinstance(system, dict) and isinstance(ref, dict):
            m, kind = system.get("manifold"), ref.get("kind")
            # m may be any YAML value; the isinstance tests stay inline so that mypy narrows m.
            if (
                isinstance(m, str)
                and m in REFERENCE_KINDS
                and isinstance(kind, str)
                and kind not in REFERENCE_KINDS[m]
            ):
                if any(kind in kinds for kinds in REFERENCE_KINDS.values()):
                    raise _problems(_check_reference_kind(m, kind))
        cons = data.get("constraints")
        if cons is None and "constraints" in data:
            data["constraints"] = ()
        elif isinstance(cons, list | tuple):
            filled = []
            for i, c in enumerate(cons):
                if isinstance(c, dict) and c.get("name") is None:
                    c = {**c, "name": f"c{i}"}
                elif isinstance(c, _ConstraintModel) and c.name is None:
                    c = c.model_copy(update={"name": f"c{i}"})
                filled.append(c)
            data["constraints"] = filled
        return data

    @model_validator(mode="after")
    def _check_manifold(self) -> "Spec":
        items: list[tuple[Loc, str]] = []
        m = self.system.manifold
        items += _check_reference(m, self.reference)
        names: dict[str, int] = {}
        for i, c in enumerate(self.constraints):
            items += _check_constraint(m, i, c)
            if c.name in names:
                items.append(
                    (
                        ("constraints", i, "name"),
                        f"duplicate constraint name {c.name!r} (also constraints[{names[c.name]}]);"
                        " names must be unique",
                    )
                )
            names.setdefault(c.name or "", i)
        items += _check_initial(m, self.initial)
        c1 = _c1(self.clf.alpha, self.clf.eps, lambda_min_metric(self.system))
        if not c1 > 0:
            lam = lambda_min_metric(self.system)
            need = self.clf.eps**2 / lam
            items.append(
                (
                    ("clf",),
                    f"the CLF is not positive definite: c1 = {c1:.6g} <= 0 with alpha = "
                    f"{self.clf.alpha:g}, eps = {self.clf.eps:g}, lambda_min(M) = {lam:.6g}; "
                    f"c1 > 0 needs alpha > eps^2/lambda_min(M) = {need:.6g}: increase alpha or "
                    f"decrease eps below sqrt(alpha lambda_min(M)) = "
                    f"{math.sqrt(self.clf.alpha * lam):.6g}",
                )
            )
        if manifold_entry(m).compact and self.verification.position_bounds is not None:
            items.append(
                (
                    ("verification", "position_bounds"),
                    f"position_bounds applies to R3 only (the {m} configuration space is compact); "
                    "remove it or set it to null",
                )
            )
        if items:
            raise _problems(items)
        return self


def _unit_problem(v: Vec, m: str) -> str | None:
    n = float(np.linalg.norm(v))
    if abs(n - 1.0) <= UNIT_TOL:
        return None
    hint = f"use {_fmt_vec(np.array(v) / n)}" if n > ZERO_NORM else "give a unit vector"
    return (
        f"expected a unit vector on {m} (| |q| - 1 | <= {UNIT_TOL:g}), got norm {n:.12g}; points "
        f"on {m} are never renormalised: {hint}"
    )


def _is_rotation_point(m: str) -> bool:
    """Points of ``m`` are rotations (attitudes), not 3-vectors."""
    return manifold_entry(m).point_form == "rotation"


def _shape_problem(m: str, value: Any) -> str | None:
    rotation = _is_rotation_point(m)
    if rotation and not _is_matrix(value):
        return f"expected a rotation on {m} ({ROTATION_FORMS}), got the 3-vector {_fmt_vec(value)}"
    if not rotation and _is_matrix(value):
        return f"expected a 3-vector [x, y, z] on {m}, got a rotation (3x3 matrix)"
    if manifold_entry(m).unit_points:
        return _unit_problem(value, m)
    return None


def _level_owners(form: str) -> str:
    """The manifolds whose level form is ``form`` (``"S2 and SO3"``), for messages."""
    return " and ".join(n for n in MANIFOLDS if manifold_entry(n).level_form == form)


def _check_reference_kind(m: str, kind: str) -> list[tuple[Loc, str]]:
    allowed = REFERENCE_KINDS[m]
    if kind in allowed:
        return []
    return [
        (
            ("reference", "kind"),
            f"reference kind {kind!r} is not available on {m}; allowed kinds on {m}: "
            f"{', '.join(allowed)}",
        )
    ]


def _check_reference(m: str, ref: Any) -> list[tuple[Loc, str]]:
    bad_kind = _check_reference_kind(m, ref.kind)
    if bad_kind:
        return bad_kind
    items: list[tuple[Loc, str]] = []
    if isinstance(ref, ConstantReference):
        rotation = _is_rotation_point(m)
        want, other = ("attitude", "point") if rotation else ("point", "attitude")
        if getattr(ref, other) is not None:
            items.append(
                (
                    ("reference", other),
                    f"a constant reference on {m} takes {want!r} "
                    + ("(a rotation)" if rotation else "(a point [x, y, z])")
                    + f", not {other!r}",
                )
            )
        elif getattr(ref, want) is None:
            items.append(
                (
                    ("reference", want),
                    f"missing required key {want!r}: a constant reference on {m} needs "
                    + ("an attitude (a rotation)" if rotation else "a point [x, y, z]"),
                )
            )
        elif manifold_entry(m).unit_points:
            assert ref.point is not None  # want == "point" here: the branch above saw it set
            msg = _unit_problem(ref.point, m)
            if msg:
                items.append((("reference", "point"), msg))
    return items


def _check_constraint(m: str, i: int, c: "_ConstraintModel") -> list[tuple[Loc, str]]:
    on = c.ON_MANIFOLDS
    if on is not None and m not in on:
        here = [s for s, cls in SHAPES.items() if cls.ON_MANIFOLDS is None or m in cls.ON_MANIFOLDS]
        return [
            (
                ("constraints", i, "shape"),
                f"{c.SHAPE_NAME} is for {' and '.join(on)}; this system is {m} (shapes on {m}: "
                f"{', '.join(here)})",
            )
        ]
    items = [(("constraints", i, *loc), msg) for loc, msg in c.check(m)]
    if isinstance(c, Constraint):
        items += _check_ball_level(m, i, c, bool(items))
    return items


def _check_ball_level(m: str, i: int, c: Constraint, seen: bool) -> list[tuple[Loc, str]]:
    """The level rules of a ball (``seen``: a problem with its centre was already found)."""
    items: list[tuple[Loc, str]] = []
    level_key = (
        "radius" if c.radius is not None else "half_angle" if c.half_angle is not None else "b"
    )
    e = manifold_entry(m)
    if e.level_form == "radius" and c.half_angle is not None:
        items.append(
            (
                ("constraints", i, "half_angle"),
                f"half_angle is for cones on {_level_owners('half_angle')}; on {m} give radius "
                f"(a {e.constraint_word}: b = r^2/2) or b",
            )
        )
        return items
    if e.level_form == "half_angle" and c.radius is not None:
        items.append(
            (
                ("constraints", i, "radius"),
                f"radius is for balls on {_level_owners('radius')}; on {m} give half_angle (or "
                "half_angle_deg: b = 1 - cos(half_angle)) or b",
            )
        )
        return items
    what = e.constraint_word
    if not c.b > 0:
        effect = "the safe set is empty" if c.keep == "inside" else "the constraint is vacuous"
        items.append(
            (
                ("constraints", i, level_key),
                f"expected a level b > 0, got b = {c.b:.6g}: {effect} (keep {c.keep}); "
                f"give a positive b (or a {e.level_form} > 0)",
            )
        )
    elif math.isfinite(e.level_max) and not c.b < e.level_max:
        effect = (
            "the constraint is vacuous (the whole manifold)"
            if c.keep == "inside"
            else "the safe set is empty"
        )
        items.append(
            (
                ("constraints", i, level_key),
                f"expected a level b < {e.level_max:g} on {m} (Psi <= {e.level_max:g} "
                f"everywhere), got b = {c.b:.6g}: "
                f"{effect} (keep {c.keep}); give a {what} half-angle below 180 degrees",
            )
        )
    if c.half_angle is not None and not 0 < c.half_angle < math.pi and not (items or seen):
        items.append(
            (
                ("constraints", i, "half_angle"),
                f"expected a half-angle in (0, pi) radians, got {c.half_angle:.6g}",
            )
        )
    return items


def _check_initial(m: str, init: Initial) -> list[tuple[Loc, str]]:
    msg = _shape_problem(m, init.q)
    if msg:
        return [(("initial", "q"), msg)]
    if manifold_entry(m).tangent_velocity:
        q = np.array(init.q)
        v = np.array(init.v)
        d = float(q @ v)
        if abs(d) > TANGENT_TOL:
            return [
                (
                    ("initial", "v"),
                    f"expected a velocity tangent to {m} at q (|q.v| <= {TANGENT_TOL:g}), got "
                    f"q.v = {d:.6g}; remove the normal part: v - (q.v) q = "
                    f"{_fmt_vec(v - d * q)}",
                )
            ]
    return []


def all_keys() -> set[str]:
    """Every YAML key of every spec model (used by the loader to tell keys from union tags);
    a model's ``FILLED_KEYS`` (keys its own preparation fills in, which a user's flat form
    does not write) are not counted."""
    keys: set[str] = set()
    filled: set[str] = set()
    todo: list[type[_Model]] = [_Model]
    while todo:
        cls = todo.pop()
        todo.extend(cls.__subclasses__())
        if cls is not _Model:
            keys |= cls._accepted_keys()
            filled |= cls.FILLED_KEYS
    return keys - filled


# --------------------------------------------------------------------------------------------
# the building blocks other spec forms reuse (geocbf_spec.spec.product: product systems)
# --------------------------------------------------------------------------------------------
check_reference = _check_reference
"""``(manifold, reference) -> problems``: a reference family checked against a manifold."""
check_constraint = _check_constraint
"""``(manifold, index, constraint) -> problems``: a constraint checked against a manifold."""
check_initial = _check_initial
"""``(manifold, initial) -> problems``: an initial state checked against a manifold."""
point_problem = _shape_problem
"""``(manifold, value) -> message | None``: a point of the wrong form for the manifold."""

# --------------------------------------------------------------------------------------------
# product systems (SPEC.md "Product systems", MATH.md 9): their models are in
# geocbf_spec.spec.product_models (composite bodies: spec/bodies.py, spec/se3.py), their
# manifold-dependent rules and the loader in geocbf_spec.spec.product; re-exported here
# --------------------------------------------------------------------------------------------
from .product_models import (  # noqa: E402
    BODY_MODELS,
    COMPOSITE_MODELS,
    PART_MANIFOLD,
    PARTS,
    SIMPLE_BODIES,
    Body,
    BodyBounds,
    BodyConstraint,
    InitialOrComposite,
    InitialOrSE3,
    ProductConstraint,
    ProductQP,
    ProductSpec,
    ProductSystem,
    R3Body,
    RefOrComposite,
    RefOrSE3,
    S2Body,
    SeparationConstraint,
    SO3Body,
    body_manifold_name,
)
from .se3 import SE3Body, SE3Initial, SE3Reference, SE3System  # noqa: E402


def _definition_order() -> dict[str, Any]:
    """This module's names with the models of the modules split from it in those modules'
    definition order: the references where their import stands, the product models (composite
    bodies first) last. The field docs rebuild a model after every model it contains."""
    from . import product_models, references, se3

    def classes(mod: Any) -> dict[str, Any]:
        own = mod.__name__
        return {k: v for k, v in vars(mod).items() if isinstance(v, type) and v.__module__ == own}

    composites = [sys.modules[b.system.__module__] for b in COMPOSITE_MODELS.values()]
    last = list(dict.fromkeys([se3, *composites, product_models]))
    refs = classes(references)
    skip = set(refs) | {k for mod in last for k in classes(mod)}
    ns: dict[str, Any] = {}
    for k, v in globals().items():
        if k in refs and refs.keys() - ns.keys():  # where the references' import stands
            ns.update(refs)
        if k not in skip:
            ns[k] = v
    for mod in last:
        ns.update(classes(mod))
    return ns


# Descriptions, units and examples of every field (docs and JSON Schema): spec/fielddocs.py
from .fielddocs import apply_field_docs  # noqa: E402

apply_field_docs(_definition_order())
