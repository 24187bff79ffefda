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

Nothing here compares a manifold name: a body kind's parts, input dimension and position come
from the manifold registry (:func:`~geocbf_spec.manifolds.registry.body_kind_parts`, ...), a
composite body's spec models from :data:`~geocbf_spec.spec.product_models.COMPOSITE_MODELS`; the
messages name the body kind as registered.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import ValidationError

from ..manifolds.registry import (
    body_entry,
    body_kind_has_position,
    body_kind_input_dim,
    body_kind_parts,
)
from .loader import parse_yaml, path_text, raise_problems, read_spec_bytes, validation_problems
from .models import Constraint, Loc, check_constraint, check_initial, check_reference, point_problem
from .product_models import (
    COMPOSITE_MODELS,
    PART_MANIFOLD,
    PARTS,
    BodyBounds,
    BodyConstraint,
    ProductQP,
    ProductSpec,
    ProductSystem,
    SeparationConstraint,
    body_manifold_name,
)
from .se3 import SE3Initial, SE3Reference, SE3System

__all__ = [
    "PARTS",
    "PART_MANIFOLD",
    "BodyBounds",
    "BodyConstraint",
    "ProductQP",
    "ProductSpec",
    "ProductSystem",
    "SE3Initial",
    "SE3Reference",
    "SE3System",
    "SeparationConstraint",
    "body_input_dim",
    "body_manifold_name",
    "constraint_part",
    "load_product_spec",
    "loads_product_spec",
    "product_spec_problems",
]


def product_spec_problems(spec: ProductSpec) -> list[tuple[Loc, str]]:
    """The rules of a product spec that depend on its bodies' manifolds (``(key path,
    message)`` problems; :class:`ProductSpec` raises them)."""
    items: list[tuple[Loc, str]] = []
    bodies = spec.bodies
    standalone = not isinstance(spec.system, ProductSystem)
    kind = body_manifold_name(spec.system)  # a standalone composite body's kind
    # reference and initial: one per body, of the body's manifold
    for key, value in (("reference", spec.reference), ("initial", spec.initial)):
        if standalone:
            if isinstance(value, dict):
                items.append(((key,), f"an {kind} system takes one {key} (not per body)"))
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
        items += _check_composite_reference(kind, ("reference",), spec.reference)
        items += _check_composite_initial(kind, ("initial",), spec.initial)
    else:
        assert isinstance(spec.reference, dict) and isinstance(spec.initial, dict)
        for b, m in bodies.items():
            if b in spec.reference:
                items += _check_body_reference(b, m, spec.reference[b])
            if b in spec.initial:
                items += _check_body_initial(b, m, spec.initial[b])
    names: dict[str, int] = {}
    for i, c in enumerate(spec.constraints):
        nm = c.name if isinstance(c, SeparationConstraint) else c.constraint.name
        if nm in names:
            items.append(
                (("constraints", i, "name"), f"duplicate constraint name {nm!r} (also "
                 f"constraints[{names[nm]}]); names must be unique")
            )  # fmt: skip
        names.setdefault(nm or "", i)
        if isinstance(c, SeparationConstraint):
            items += _check_separation(i, c, spec, bodies, standalone)
        else:
            items += _check_body_constraint(i, c, bodies, kind if standalone else None)
    items += _check_qp(spec, bodies, kind if standalone else None)
    return items


def _names(bodies: Mapping[str, str]) -> str:
    return ", ".join(bodies) or "(none)"


def _shift(prefix: Loc, items: list[tuple[Loc, str]], drop: int = 1) -> list[tuple[Loc, str]]:
    return [((*prefix, *loc[drop:]), msg) for loc, msg in items]


def _is_composite_value(v: Any) -> bool:
    """``v`` is a composite body's reference or initial state (a family per part)."""
    return any(isinstance(v, m.reference | m.initial) for m in COMPOSITE_MODELS.values())


def _check_composite_reference(kind: str, loc: Loc, ref: Any) -> list[tuple[Loc, str]]:
    parts = body_entry(kind).parts
    if not isinstance(ref, COMPOSITE_MODELS[kind].reference):
        shown = ", ".join(f"{p}: <{m} family>" for p, m in parts)
        return [(loc, f"an {kind} body takes {{{shown}}}")]
    items: list[tuple[Loc, str]] = []
    for p, m in parts:
        items += _shift((*loc, p), check_reference(m, getattr(ref, p)))
    return items


def _check_composite_initial(kind: str, loc: Loc, init: Any) -> list[tuple[Loc, str]]:
    model = COMPOSITE_MODELS[kind].initial
    if not isinstance(init, model):
        return [(loc, f"an {kind} body takes {{{', '.join(model.model_fields)}}}")]
    return []


def _check_body_reference(b: str, m: str, ref: Any) -> list[tuple[Loc, str]]:
    if body_kind_parts(m):
        return _check_composite_reference(m, ("reference", b), ref)
    if _is_composite_value(ref):
        return [(("reference", b), f"body {b!r} is {m}: give one reference family, not a pair")]
    return _shift(("reference", b), check_reference(m, ref))


def _check_body_initial(b: str, m: str, init: Any) -> list[tuple[Loc, str]]:
    if body_kind_parts(m):
        return _check_composite_initial(m, ("initial", b), init)
    if _is_composite_value(init):
        return [(("initial", b), f"body {b!r} is {m}: give {{q, v}}")]
    return _shift(("initial", b), check_initial(m, init))


def constraint_part(
    c: BodyConstraint, parts: tuple[tuple[str, str], ...] | None = None
) -> str | None:
    """The part of a composite body a body constraint applies to, from ``part`` or the shape
    (None: unknown). ``parts`` are the body's ``(part, manifold)`` pairs (default: every
    registered part, :data:`PART_MANIFOLD`): a shape defined on one part's manifold only chooses
    it; a fixed ball chooses the part whose manifold takes its centre's form."""
    if c.part is not None:
        return c.part
    pairs = tuple(PART_MANIFOLD.items()) if parts is None else parts
    inner = c.constraint
    on = type(inner).ON_MANIFOLDS
    if on is not None:
        found = [p for p, m in pairs if m in on]
        return found[0] if len(found) == 1 else None
    if isinstance(inner, Constraint) and not inner.moving:
        found = [p for p, m in pairs if point_problem(m, inner.center) is None]
        return found[0] if len(found) == 1 else None
    return None


def _composite_names() -> str:
    return ", ".join(COMPOSITE_MODELS)


def _check_body_constraint(
    i: int, c: BodyConstraint, bodies: Mapping[str, str], standalone: str | None
) -> list[tuple[Loc, str]]:
    if standalone is not None:
        if c.body is not None:
            return [
                (("constraints", i, "body"), f"an {standalone} system has no bodies: remove body")
            ]
        m = standalone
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
    where = f"the {standalone} system" if standalone is not None else f"body {c.body!r}"
    parts = body_kind_parts(m)
    if parts:
        names = [p for p, _m in parts]
        part = constraint_part(c, parts)
        if part is None:
            return [
                (("constraints", i, "part"), f"{c.constraint.shape} on {where} ({m}) needs part: "
                 f"{' or '.join(names)}")
            ]  # fmt: skip
        if part not in names:
            return [
                (("constraints", i, "part"), f"part {part!r} is not a part of {where} ({m}): "
                 f"expected {' or '.join(names)}")
            ]  # fmt: skip
        m = dict(parts)[part]
        where += f" ({part}, {m})"
    elif c.part is not None:
        return [
            (("constraints", i, "part"), f"part is for {_composite_names()} bodies; {where} is {m}")
        ]
    items = check_constraint(m, i, c.constraint)
    return [
        (loc, f"{msg} [on {where}]") if loc[2:3] == ("shape",) else (loc, msg) for loc, msg in items
    ]


def _check_separation(
    i: int, c: SeparationConstraint, spec: ProductSpec, bodies: Mapping[str, str], standalone: bool
) -> list[tuple[Loc, str]]:
    if standalone:
        return [(("constraints", i, "shape"), "separation needs a product of bodies")]
    items: list[tuple[Loc, str]] = []
    with_pos = [b for b, m in bodies.items() if body_kind_has_position(m)]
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
    """Inputs of a body of manifold ``m``, from the registry (6 on SE3: force and torque)."""
    return body_kind_input_dim(m)


def _check_qp(
    spec: ProductSpec, bodies: Mapping[str, str], standalone: str | None
) -> list[tuple[Loc, str]]:
    items: list[tuple[Loc, str]] = []
    dims = (
        {"": body_input_dim(standalone)}
        if standalone is not None
        else {b: body_input_dim(m) for b, m in bodies.items()}
    )
    H = spec.qp.H
    if isinstance(H, dict):
        if standalone is not None:
            items.append(
                (("qp", "H"), f"an {standalone} system takes one H (identity or a number)")
            )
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
            if b not in H and standalone is None:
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
        raise_problems(validation_problems(err, data, lines), source)
        raise  # unreachable: _raise raises


def load_product_spec(path: Any) -> ProductSpec:
    """Read and validate a product spec file (:func:`loads_product_spec`)."""
    source = path_text(path)
    return loads_product_spec(read_spec_bytes(path), source)
