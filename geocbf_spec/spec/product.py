"""The YAML form of product systems (SPEC.md "Product systems", MATH.md section 9): pure data.

A product spec has ``system.manifold: product`` with named ``bodies`` (each an R3, S2, SO3 or SE3
body), or ``system.manifold: SE3`` alone. It is read by :func:`load_product_spec` /
:func:`loads_product_spec` (a spec of the single manifolds stays with
:func:`geocbf_spec.load_spec`) and built by :func:`geocbf_spec.spec.product_build.build_product`.

```yaml
system:
  manifold: product
  bodies:
    - {name: a, manifold: R3, mass: 1.0}
    - {name: sat, manifold: SE3, mass: 20.0, inertia: [2, 2.5, 1.5], force_frame: body}
reference:
  a: {kind: constant, point: [1, 0, 0]}
  sat: {position: {kind: constant, point: [0, 0, 0]}, attitude: {kind: constant, attitude: ...}}
initial:
  a: {q: [-1, 0, 0]}
  sat: {position: [3, 0, 0], velocity: [0, 0, 0], attitude: {axis: [0, 0, 1], angle: 0}}
constraints:
  - {name: wall, body: a, shape: halfspace, normal: [1, 0, 0], offset: 5, gamma: 2, mu: 10}
  - {name: sun, body: sat, shape: pointing, ...}          # SE3: part chosen by the shape
  - {name: apart, shape: separation, bodies: all, distance: 0.5, gamma: 2, mu: 10}
clf: {alpha: 4, eps: 1, eta: 1}
qp: {H: identity, input_bounds: {a: {max_abs: 5}, sat: {max_abs: 2}}}
```

On an SE3 body a constraint applies to its ``part``: ``position`` (R3 shapes) or ``attitude``
(SO3 shapes). Shapes defined on one of them only choose it (``halfspace`` -> position,
``pointing`` -> attitude); a ``ball`` chooses by its centre (a point or a rotation); ``speed``
needs ``part``. Every model is frozen with ``extra="forbid"``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any, ClassVar, Literal

from pydantic import ConfigDict, Discriminator, Field, Tag, ValidationError, model_validator

from .loader import _path_text, _raise, parse_yaml, read_spec_bytes, validation_problems
from .models import (
    CLF,
    IDENTITY,
    ZERO3,
    AnyConstraint,
    Constraint,
    Controller,
    FiniteFloat,
    Inertia,
    Initial,
    Loc,
    Name,
    PositiveFloat,
    R3System,
    Reference,
    Rotation,
    S2System,
    Simulation,
    SO3System,
    Vector3,
    _check_constraint,
    _check_initial,
    _check_reference,
    _Model,
    _problem,
    _problems,
    _shape_problem,
)

__all__ = [
    "BodyBounds",
    "BodyConstraint",
    "ProductQP",
    "ProductSpec",
    "ProductSystem",
    "SE3Initial",
    "SE3Reference",
    "SE3System",
    "SeparationConstraint",
    "body_manifold_name",
    "constraint_part",
    "load_product_spec",
    "loads_product_spec",
]

PARTS = ("position", "attitude")
PART_MANIFOLD = {"position": "R3", "attitude": "SO3"}
"""The manifold of each part of an SE3 body."""


class SE3System(_Model):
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


_BODY_NAME = Field(description="the body's name (unique in the product)")


class R3Body(R3System):
    """An R3 body of a product (a point mass; :class:`~geocbf_spec.spec.models.R3System`)."""

    _WHAT: ClassVar[str] = "an R3 body"
    name: Name = _BODY_NAME


class S2Body(S2System):
    """An S2 body (a spherical pendulum, pivot at the origin: its bob is at ``l q``)."""

    _WHAT: ClassVar[str] = "an S2 body"
    name: Name = _BODY_NAME


class SO3Body(SO3System):
    """An SO3 body (a rigid body that only turns)."""

    _WHAT: ClassVar[str] = "an SO3 body"
    name: Name = _BODY_NAME


class SE3Body(SE3System):
    """An SE3 body (a rigid body in space)."""

    _WHAT: ClassVar[str] = "an SE3 body"
    name: Name = _BODY_NAME


Body = Annotated[R3Body | S2Body | SO3Body | SE3Body, Field(discriminator="manifold")]


class ProductSystem(_Model):
    """A product of named bodies.

    Attributes
    ----------
    manifold
        ``"product"``.
    bodies
        The bodies, in order (names unique); the state, velocity and input stack in this order.
    """

    _WHAT: ClassVar[str] = "a product system"

    manifold: Literal["product"] = Field(description="product: several bodies, one controller")
    bodies: tuple[Body, ...] = Field(
        min_length=1, description="the bodies (R3, S2, SO3, SE3), each with a unique name"
    )

    @model_validator(mode="after")
    def _unique(self) -> ProductSystem:
        seen: dict[str, int] = {}
        for i, b in enumerate(self.bodies):
            if b.name in seen:
                raise _problem(
                    f"body name {b.name!r} is used twice (also bodies[{seen[b.name]}]); body "
                    "names must be unique",
                    "bodies",
                    i,
                    "name",
                )
            seen[b.name] = i
        return self


def body_manifold_name(body: Any) -> str:
    """The manifold name of a body model (``R3``, ``S2``, ``SO3``, ``SE3``)."""
    return str(body.manifold)


class SE3Reference(_Model):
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


class SE3Initial(_Model):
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


def _pair_tag(v: Any) -> str:
    if isinstance(v, SE3Reference | SE3Initial):
        return "se3"
    if isinstance(v, dict) and ("position" in v or "attitude" in v) and "kind" not in v:
        return "se3"
    return "plain"


RefOrSE3 = Annotated[
    Annotated[Reference, Tag("plain")] | Annotated[SE3Reference, Tag("se3")],
    Discriminator(_pair_tag),
]
InitialOrSE3 = Annotated[
    Annotated[Initial, Tag("plain")] | Annotated[SE3Initial, Tag("se3")],
    Discriminator(_pair_tag),
]


class BodyConstraint(_Model):
    """A constraint of one body (any shape of the body's manifold, or of an SE3 part).

    In YAML it is one flat mapping: ``body`` (and ``part``) next to the shape's own keys.

    Attributes
    ----------
    body
        The body's name (absent for a standalone SE3 system).
    part
        On an SE3 body: ``position`` or ``attitude`` (see the module doc for the default).
    constraint
        The shape's model (as in a single-manifold spec).
    """

    _WHAT: ClassVar[str] = "a body constraint"

    body: Name | None = Field(default=None, description="the body the constraint applies to")
    part: Literal["position", "attitude"] | None = Field(
        default=None, description="SE3 bodies: the part (position: R3 shapes, attitude: SO3)"
    )
    constraint: AnyConstraint = Field(description="the shape's own keys")


class SeparationConstraint(_Model):
    """``g = (|p_a - p_b|^2 - d^2) / 2 >= 0`` between body positions (MATH.md 9).

    Attributes
    ----------
    name, shape
        Name and ``"separation"``.
    bodies
        ``all`` (every pair of bodies with a position) or a list of pairs ``[a, b]``.
    distance, gamma, mu
        The separation distance and the CBF gains, all > 0.
    """

    _WHAT: ClassVar[str] = "a separation"

    name: Name | None = Field(default=None, description="constraint name")
    shape: Literal["separation"] = Field(description="separation between two body positions")
    bodies: Literal["all"] | tuple[tuple[Name, Name], ...] = Field(
        description="all, or a list of body pairs [a, b]"
    )
    distance: PositiveFloat = Field(description="separation distance d > 0 (m)")
    gamma: PositiveFloat = Field(description="gain of the extended constraint, > 0")
    mu: PositiveFloat = Field(description="CBF gain, > 0")


def _constraint_wrap(v: Any) -> Any:
    if isinstance(v, dict) and v.get("shape") != "separation" and "constraint" not in v:
        inner = {k: x for k, x in v.items() if k not in ("body", "part")}
        out: dict[str, Any] = {"constraint": inner}
        for k in ("body", "part"):
            if k in v:
                out[k] = v[k]
        return out
    return v


def _constraint_kind(v: Any) -> str:
    if isinstance(v, SeparationConstraint):
        return "separation"
    if isinstance(v, dict) and v.get("shape") == "separation":
        return "separation"
    return "body"


ProductConstraint = Annotated[
    Annotated[BodyConstraint, Tag("body")] | Annotated[SeparationConstraint, Tag("separation")],
    Discriminator(_constraint_kind),
]


class BodyBounds(_Model):
    """Input bounds of one body (or of every body): ``{max_abs: m}`` or ``{lower, upper}``
    (lists of the body's input dimension: 3, or 6 on SE3 -- force then torque).

    Attributes
    ----------
    max_abs
        The symmetric bound ``|u_j| <= max_abs``.
    lower, upper
        Per-component bounds.
    """

    _WHAT: ClassVar[str] = "input bounds {max_abs} or {lower, upper}"

    max_abs: PositiveFloat | None = Field(default=None, description="|u_j| <= max_abs")
    lower: tuple[FiniteFloat, ...] | None = Field(default=None, description="lower bounds")
    upper: tuple[FiniteFloat, ...] | None = Field(default=None, description="upper bounds")

    @model_validator(mode="after")
    def _one_form(self) -> BodyBounds:
        pair = self.lower is not None or self.upper is not None
        if (self.max_abs is None) == (not pair):
            raise _problem("give either max_abs, or lower and upper")
        if pair:
            if self.lower is None or self.upper is None or len(self.lower) != len(self.upper):
                raise _problem("lower and upper must both be given, of equal length", "upper")
            if not all(a < b for a, b in zip(self.lower, self.upper, strict=True)):
                raise _problem("expected lower < upper in every component", "upper")
        return self


class ProductQP(_Model):
    """The QP of a product.

    Attributes
    ----------
    H
        ``identity``, a positive number, or a mapping ``body -> positive number or list of
        positive diagonal entries`` (block diagonal).
    lambda_
        Relaxation weight of delta (YAML ``lambda``).
    input_bounds
        None, one :class:`BodyBounds` for every body, or a mapping ``body -> BodyBounds``.
    fallback, backend
        As in a single-manifold spec.
    """

    model_config = ConfigDict(
        validate_by_name=True, validate_by_alias=True, serialize_by_alias=True
    )
    _WHAT: ClassVar[str] = "qp"

    H: (
        Literal["identity"] | PositiveFloat | dict[Name, PositiveFloat | tuple[PositiveFloat, ...]]
    ) = Field(default="identity", description="identity, a positive number, or per body")
    lambda_: PositiveFloat = Field(
        default=1000.0, alias="lambda", description="relaxation weight of delta"
    )
    input_bounds: BodyBounds | dict[Name, BodyBounds] | None = Field(
        default=None, description="bounds for every body, or per body"
    )
    fallback: Literal["zero", "least_violation"] = Field(
        default="zero", description="what an infeasible QP does"
    )
    backend: Literal["daqp", "cvxpy"] = Field(default="daqp", description="QP backend")


class ProductSpec(_Model):
    """A spec of a product system or of a standalone SE3 body (pure data).

    Attributes
    ----------
    name
        Free text.
    system
        :class:`ProductSystem` or :class:`SE3System`.
    reference, initial
        Per body (a mapping by body name); a standalone SE3 takes one :class:`SE3Reference`
        and one :class:`SE3Initial`.
    constraints
        :class:`BodyConstraint` and :class:`SeparationConstraint` entries.
    clf, qp, controller, simulation
        As in a single-manifold spec (``qp`` per body: :class:`ProductQP`).
    """

    _WHAT: ClassVar[str] = "the product spec (top level)"

    name: Name = Field(description="free text")
    system: Annotated[ProductSystem | SE3System, Field(discriminator="manifold")] = Field(
        description="product (bodies) or SE3"
    )
    reference: Annotated[
        Annotated[dict[Name, RefOrSE3], Tag("plain")] | Annotated[SE3Reference, Tag("se3")],
        Discriminator(_pair_tag),
    ] = Field(description="per body (product) or {position, attitude} (SE3)")
    initial: Annotated[
        Annotated[dict[Name, InitialOrSE3], Tag("plain")] | Annotated[SE3Initial, Tag("se3")],
        Discriminator(_pair_tag),
    ] = Field(description="per body (product) or {position, velocity, attitude, omega} (SE3)")
    constraints: tuple[ProductConstraint, ...] = Field(default=(), description="constraints")
    clf: CLF = Field(description="CLF gains (one CLF: the sum of the bodies' CLFs)")
    qp: ProductQP = Field(default_factory=ProductQP, description="QP settings")
    controller: Controller = Field(default_factory=Controller, description="controller")
    simulation: Simulation = Field(default_factory=Simulation, description="simulation")

    @classmethod
    def _prepare_input(cls, data: dict[str, Any]) -> dict[str, Any]:
        cons = data.get("constraints")
        if isinstance(cons, list | tuple):
            filled = []
            for i, c in enumerate(cons):
                c = _constraint_wrap(c)
                if isinstance(c, dict):
                    inner = c.get("constraint", c)
                    if isinstance(inner, dict) and inner.get("name") is None:
                        inner = {**inner, "name": f"c{i}"}
                        c = {**c, "constraint": inner} if "constraint" in c else inner
                filled.append(c)
            data["constraints"] = filled
        elif cons is None and "constraints" in data:
            data["constraints"] = ()
        return data

    # ------------------------------------------------------------------ structure
    @property
    def bodies(self) -> dict[str, str]:
        """``{body name: manifold name}`` (empty for a standalone SE3)."""
        if isinstance(self.system, ProductSystem):
            return {b.name: body_manifold_name(b) for b in self.system.bodies}
        return {}

    @model_validator(mode="after")
    def _check(self) -> ProductSpec:
        items: list[tuple[Loc, str]] = []
        bodies = self.bodies
        standalone = not isinstance(self.system, ProductSystem)
        # reference and initial: one per body, of the body's manifold
        for key, value in (("reference", self.reference), ("initial", self.initial)):
            if standalone:
                if isinstance(value, dict):
                    items.append(((key,), f"an SE3 system takes one {key} (not per body)"))
                continue
            if not isinstance(value, dict):
                items.append(((key,), f"expected a mapping body -> {key} for a product"))
                continue
            for b in value:
                if b not in bodies:
                    items.append(((key, b), f"unknown body {b!r}: bodies are {_names(bodies)}"))
            for b in bodies:
                if b not in value:
                    items.append(((key,), f"missing the {key} of body {b!r}"))
        if standalone:
            items += _check_se3_reference(("reference",), self.reference)
            items += _check_se3_initial(("initial",), self.initial)
        else:
            assert isinstance(self.reference, dict) and isinstance(self.initial, dict)
            for b, m in bodies.items():
                if b in self.reference:
                    items += _check_body_reference(b, m, self.reference[b])
                if b in self.initial:
                    items += _check_body_initial(b, m, self.initial[b])
        names: dict[str, int] = {}
        for i, c in enumerate(self.constraints):
            nm = c.name if isinstance(c, SeparationConstraint) else c.constraint.name
            if nm in names:
                items.append(
                    (("constraints", i, "name"), f"duplicate constraint name {nm!r} (also "
                     f"constraints[{names[nm]}]); names must be unique")
                )  # fmt: skip
            names.setdefault(nm or "", i)
            if isinstance(c, SeparationConstraint):
                items += _check_separation(i, c, self, bodies, standalone)
            else:
                items += _check_body_constraint(i, c, bodies, standalone)
        items += _check_qp(self, bodies, standalone)
        if items:
            raise _problems(items)
        return self


def _names(bodies: Mapping[str, str]) -> str:
    return ", ".join(bodies) or "(none)"


def _shift(prefix: Loc, items: list[tuple[Loc, str]], drop: int = 1) -> list[tuple[Loc, str]]:
    return [((*prefix, *loc[drop:]), msg) for loc, msg in items]


def _check_se3_reference(loc: Loc, ref: Any) -> list[tuple[Loc, str]]:
    if not isinstance(ref, SE3Reference):
        return [(loc, "an SE3 body takes {position: <R3 family>, attitude: <SO3 family>}")]
    return _shift((*loc, "position"), _check_reference("R3", ref.position)) + _shift(
        (*loc, "attitude"), _check_reference("SO3", ref.attitude)
    )


def _check_se3_initial(loc: Loc, init: Any) -> list[tuple[Loc, str]]:
    if not isinstance(init, SE3Initial):
        return [(loc, "an SE3 body takes {position, velocity, attitude, omega}")]
    return []


def _check_body_reference(b: str, m: str, ref: Any) -> list[tuple[Loc, str]]:
    if m == "SE3":
        return _check_se3_reference(("reference", b), ref)
    if isinstance(ref, SE3Reference):
        return [(("reference", b), f"body {b!r} is {m}: give one reference family, not a pair")]
    return _shift(("reference", b), _check_reference(m, ref))


def _check_body_initial(b: str, m: str, init: Any) -> list[tuple[Loc, str]]:
    if m == "SE3":
        return _check_se3_initial(("initial", b), init)
    if isinstance(init, SE3Initial):
        return [(("initial", b), f"body {b!r} is {m}: give {{q, v}}")]
    return _shift(("initial", b), _check_initial(m, init))


def constraint_part(c: BodyConstraint) -> str | None:
    """The SE3 part a body constraint applies to, from ``part`` or the shape (None: unknown)."""
    if c.part is not None:
        return c.part
    inner = c.constraint
    on = type(inner).ON_MANIFOLDS
    if on is not None:
        parts = [p for p, m in PART_MANIFOLD.items() if m in on]
        return parts[0] if len(parts) == 1 else None
    if isinstance(inner, Constraint) and not inner.moving:
        return "attitude" if _shape_problem("SO3", inner.center) is None else "position"
    return None


def _check_body_constraint(
    i: int, c: BodyConstraint, bodies: Mapping[str, str], standalone: bool
) -> list[tuple[Loc, str]]:
    if standalone:
        if c.body is not None:
            return [(("constraints", i, "body"), "an SE3 system has no bodies: remove body")]
        m = "SE3"
    else:
        if c.body is None:
            return [(("constraints", i), f"missing body: one of {_names(bodies)}")]
        if c.body not in bodies:
            return [
                (
                    ("constraints", i, "body"),
                    f"unknown body {c.body!r}: bodies are {_names(bodies)}",
                )
            ]
        m = bodies[c.body]
    where = "the SE3 system" if standalone else f"body {c.body!r}"
    if m == "SE3":
        part = constraint_part(c)
        if part is None:
            return [
                (("constraints", i, "part"), f"{c.constraint.shape} on {where} (SE3) needs part: "
                 "position or attitude")
            ]  # fmt: skip
        m = PART_MANIFOLD[part]
        where += f" ({part}, {m})"
    elif c.part is not None:
        return [(("constraints", i, "part"), f"part is for SE3 bodies; {where} is {m}")]
    items = _check_constraint(m, i, c.constraint)
    return [
        (loc, f"{msg} [on {where}]") if loc[2:3] == ("shape",) else (loc, msg) for loc, msg in items
    ]


def _check_separation(
    i: int, c: SeparationConstraint, spec: ProductSpec, bodies: Mapping[str, str], standalone: bool
) -> list[tuple[Loc, str]]:
    if standalone:
        return [(("constraints", i, "shape"), "separation needs a product of bodies")]
    items: list[tuple[Loc, str]] = []
    with_pos = [b for b, m in bodies.items() if m != "SO3"]
    if c.bodies == "all":
        if len(with_pos) < 2:
            items.append(
                (("constraints", i, "bodies"), "bodies: all needs two bodies with a position")
            )
        return items
    seen: dict[frozenset[str], int] = {}
    for j, (a, b) in enumerate(c.bodies):
        loc: Loc = ("constraints", i, "bodies", j)
        for x in (a, b):
            if x not in bodies:
                items.append((loc, f"unknown body {x!r}: bodies are {_names(bodies)}"))
            elif x not in with_pos:
                items.append((loc, f"body {x!r} ({bodies[x]}) has no position for a separation"))
        if a == b:
            items.append((loc, f"body {a!r} is paired with itself"))
        key = frozenset((a, b))
        if key in seen:
            items.append(
                (loc, f"the pair ({a!r}, {b!r}) is listed twice (also bodies[{seen[key]}])")
            )
        seen.setdefault(key, j)
    return items


def body_input_dim(m: str) -> int:
    """Inputs of a body of manifold ``m`` (6 on SE3: force and torque)."""
    return 6 if m == "SE3" else 3


def _check_qp(
    spec: ProductSpec, bodies: Mapping[str, str], standalone: bool
) -> list[tuple[Loc, str]]:
    items: list[tuple[Loc, str]] = []
    dims = {"": 6} if standalone else {b: body_input_dim(m) for b, m in bodies.items()}
    H = spec.qp.H
    if isinstance(H, dict):
        if standalone:
            items.append((("qp", "H"), "an SE3 system takes one H (identity or a number)"))
        for b, w in H.items():
            if b not in dims:
                items.append((("qp", "H", b), f"unknown body {b!r}: bodies are {_names(bodies)}"))
            elif isinstance(w, tuple) and len(w) != dims[b]:
                items.append(
                    (
                        ("qp", "H", b),
                        f"expected {dims[b]} diagonal entries for body {b!r}, got {len(w)}",
                    )
                )
        for b in dims:
            if b not in H and not standalone:
                items.append((("qp", "H"), f"missing the weight of body {b!r}"))
    ib = spec.qp.input_bounds
    per = ib if isinstance(ib, dict) else ({b: ib for b in dims} if ib is not None else {})
    if isinstance(ib, dict):
        for b in ib:
            if b not in dims:
                items.append(
                    (("qp", "input_bounds", b), f"unknown body {b!r}: bodies are {_names(bodies)}")
                )
        for b in dims:
            if b not in ib:
                items.append((("qp", "input_bounds"), f"missing the bounds of body {b!r}"))
    for b, bb in per.items():
        if b in dims and bb is not None and bb.lower is not None and len(bb.lower) != dims[b]:
            loc: Loc = ("qp", "input_bounds", b) if isinstance(ib, dict) else ("qp", "input_bounds")
            items.append((loc, f"expected lower/upper of length {dims[b]}, got {len(bb.lower)}"))
    return items


# ---------------------------------------------------------------------------------- loading
def loads_product_spec(text: str | bytes, source: str = "<string>") -> ProductSpec:
    """Parse and validate a product spec from YAML text (a :class:`SpecError` on a problem,
    naming the key path and line, as :func:`geocbf_spec.loads_spec`)."""
    data, lines = parse_yaml(text, source=source)
    try:
        return ProductSpec.model_validate(data)
    except ValidationError as err:
        _raise(validation_problems(err, data, lines), source)
        raise  # unreachable: _raise raises


def load_product_spec(path: Any) -> ProductSpec:
    """Read and validate a product spec file (:func:`loads_product_spec`)."""
    source = _path_text(path)
    return loads_product_spec(read_spec_bytes(path), source)
