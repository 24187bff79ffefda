"""The pydantic models of product systems (SPEC.md "Product systems", MATH.md 9): pure data.

Their manifold-dependent rules and the loader are in :mod:`geocbf_spec.spec.product`; the models
of composite bodies (SE3) are registered by their own spec modules
(:mod:`geocbf_spec.spec.bodies`, :mod:`geocbf_spec.spec.se3`) and joined here into the unions of
bodies, systems, references and initial states. Every name is re-exported by
:mod:`geocbf_spec.spec.models`.
"""

from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, Union, get_args

from pydantic import ConfigDict, Discriminator, Field, Tag, model_validator

from ..manifolds.registry import RegistrationError
from ..manifolds.registry import names as manifold_names
from .bodies import BodyModels, body_models
from .models import (
    CLF,
    AnyConstraint,
    Controller,
    FiniteFloat,
    Initial,
    Name,
    PositiveFloat,
    R3System,
    Reference,
    S2System,
    Simulation,
    SO3System,
    SpecModel,
    spec_problem,
    spec_problems,
)

__all__ = [
    "BODY_MODELS",
    "COMPOSITE_MODELS",
    "PARTS",
    "PART_MANIFOLD",
    "SIMPLE_BODIES",
    "Body",
    "BodyBounds",
    "BodyConstraint",
    "InitialOrComposite",
    "InitialOrSE3",
    "ProductConstraint",
    "ProductQP",
    "ProductSpec",
    "ProductSystem",
    "R3Body",
    "RefOrComposite",
    "RefOrSE3",
    "S2Body",
    "SO3Body",
    "SeparationConstraint",
    "body_manifold_name",
]


def _tag(cls: type[Any]) -> str:
    return str(get_args(cls.model_fields["manifold"].annotation)[0])


def _parts() -> tuple[tuple[str, str], ...]:
    from ..manifolds.registry import body_entry

    out: dict[str, str] = {}
    for m in body_models():
        for p, man in body_entry(m.name).parts:
            out.setdefault(p, man)
    return tuple(out.items())


PARTS: tuple[str, ...] = tuple(p for p, _m in _parts())
"""Every part name of the registered composite bodies (``position``, ``attitude``)."""
PART_MANIFOLD: dict[str, str] = dict(_parts())
"""The manifold of each part name (from the composite bodies' registry entries; a part name
means one manifold in every body that has it)."""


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


_COMPOSITES = body_models()
SIMPLE_BODIES: tuple[type[SpecModel], ...] = (R3Body, S2Body, SO3Body)
"""The body models of the simple manifolds (a system model with a ``name``)."""
if set(_tag(c) for c in SIMPLE_BODIES) != set(manifold_names()):
    raise RegistrationError(
        f"product body models {sorted(_tag(c) for c in SIMPLE_BODIES)} do not match the "
        f"registered manifolds {sorted(manifold_names())}: add the manifold's body model to "
        "spec/product_models.py SIMPLE_BODIES"
    )
BODY_MODELS: dict[str, type[SpecModel]] = {
    _tag(c): c for c in (*SIMPLE_BODIES, *(m.body for m in _COMPOSITES))
}
"""The body model of every body kind (simple manifolds and composite bodies), by tag."""
COMPOSITE_MODELS: dict[str, BodyModels] = {m.name: m for m in _COMPOSITES}
"""The spec models of each composite body kind (:mod:`geocbf_spec.spec.bodies`)."""

if TYPE_CHECKING:
    Body = Any
else:
    Body = Annotated[Union[tuple(BODY_MODELS.values())], Field(discriminator="manifold")]  # noqa: UP007


class ProductSystem(SpecModel):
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
    def _unique(self) -> "ProductSystem":
        seen: dict[str, int] = {}
        for i, b in enumerate(self.bodies):
            if b.name in seen:
                raise spec_problem(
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


def _pair_tag(v: Any) -> str:
    """The tag of a reference or initial state: a composite body's kind when ``v`` is (or has
    a part's key and no ``kind``, as) its model, else ``"plain"``."""
    for m in _COMPOSITES:
        if isinstance(v, m.reference | m.initial):
            return m.name
    if isinstance(v, dict) and "kind" not in v:
        for m in _COMPOSITES:
            if any(p in v for p in m.part_names):
                return m.name
    return "plain"


if TYPE_CHECKING:
    RefOrComposite = Any
    InitialOrComposite = Any
    SpecReference = Any
    SpecInitial = Any
    CompositeSystem = Any
    PartName = str
else:
    RefOrComposite = Annotated[
        Union[
            Annotated[Reference, Tag("plain")],
            *(Annotated[m.reference, Tag(m.name)] for m in _COMPOSITES),
        ],
        Discriminator(_pair_tag),
    ]
    InitialOrComposite = Annotated[
        Union[
            Annotated[Initial, Tag("plain")],
            *(Annotated[m.initial, Tag(m.name)] for m in _COMPOSITES),
        ],
        Discriminator(_pair_tag),
    ]
    SpecReference = Annotated[  # per body, or a standalone composite body's own
        Union[
            Annotated[dict[Name, RefOrComposite], Tag("plain")],
            *(Annotated[m.reference, Tag(m.name)] for m in _COMPOSITES),
        ],
        Discriminator(_pair_tag),
    ]
    SpecInitial = Annotated[
        Union[
            Annotated[dict[Name, InitialOrComposite], Tag("plain")],
            *(Annotated[m.initial, Tag(m.name)] for m in _COMPOSITES),
        ],
        Discriminator(_pair_tag),
    ]
    CompositeSystem = Union[tuple(m.system for m in _COMPOSITES)]  # noqa: UP007
    PartName = Literal[PARTS]
RefOrSE3 = RefOrComposite
InitialOrSE3 = InitialOrComposite


class BodyConstraint(SpecModel):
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
    # the YAML form is flat: the loader does not name the wrapper key in a key path
    FILLED_KEYS: ClassVar[frozenset[str]] = frozenset({"constraint"})

    body: Name | None = Field(default=None, description="the body the constraint applies to")
    part: PartName | None = Field(
        default=None, description="SE3 bodies: the part (position: R3 shapes, attitude: SO3)"
    )
    constraint: AnyConstraint = Field(description="the shape's own keys")


class SeparationConstraint(SpecModel):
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
    return "one_body"


ProductConstraint = Annotated[
    Annotated[BodyConstraint, Tag("one_body")] | Annotated[SeparationConstraint, Tag("separation")],
    Discriminator(_constraint_kind),
]


class BodyBounds(SpecModel):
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
    def _one_form(self) -> "BodyBounds":
        pair = self.lower is not None or self.upper is not None
        if (self.max_abs is None) == (not pair):
            raise spec_problem("give either max_abs, or lower and upper")
        if pair:
            if self.lower is None or self.upper is None or len(self.lower) != len(self.upper):
                raise spec_problem("lower and upper must both be given, of equal length", "upper")
            if not all(a < b for a, b in zip(self.lower, self.upper, strict=True)):
                raise spec_problem("expected lower < upper in every component", "upper")
        return self


class ProductQP(SpecModel):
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


class ProductSpec(SpecModel):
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
    system: Annotated[ProductSystem | CompositeSystem, Field(discriminator="manifold")] = Field(
        description="product (bodies) or SE3"
    )
    reference: SpecReference = Field(description="per body (product) or {position, attitude} (SE3)")
    initial: SpecInitial = Field(
        description="per body (product) or {position, velocity, attitude, omega} (SE3)"
    )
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
    def _check(self) -> "ProductSpec":
        # the rules that need the bodies' manifolds live with the product form's loader
        from .product import product_spec_problems

        items = product_spec_problems(self)
        if items:
            raise spec_problems(items)
        return self
