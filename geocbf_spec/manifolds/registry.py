"""The manifold registry: one :class:`ManifoldEntry` per manifold name.

Everything that used to be switched on a manifold's name outside :mod:`geocbf_spec.manifolds`
(``if name == "S2"``) is a field of its entry: the class and how a spec system builds it, the
point form and its checks, the level form, the reference families, the singular-set components
and their codimensions, the geodesic, the special points, the symmetry that folds a distance onto
the singular set, the sampling rule and the motion picture. Code outside this package looks the
entry up with :func:`entry` (one clear :class:`~geocbf_spec.errors.UsageError` for an unknown
name) and never compares names.

Each manifold module registers its own entry (``register(ManifoldEntry(...))`` at import);
importing :mod:`geocbf_spec.manifolds` imports them all. A new manifold is one module with its
entry plus its import in ``manifolds/__init__.py``; ``tests/test_manifold_registry.py`` then runs
the registry contract over it. The spec layer's pydantic system models (``spec/models.py``) stay
there (pydantic needs a literal tag per model); ``spec/models.py`` checks at import that their
tags are exactly the registered names.

Composite bodies (SE3 = R3 x SO3) are registered separately, one :class:`BodyEntry` each
(:func:`register_body`): a composite is made of *parts* that are registered manifolds, so the
fields of :class:`ManifoldEntry` (level form, singular set, geodesic, sampling) belong to its
parts and not to it, and the registry contract (``tests/test_manifold_registry.py``) runs over the
simple manifolds only. A :class:`BodyEntry` says what the product layer needs: the parts, how a
validated spec body builds the manifold, how its initial state is formed (its reference is one
family per part, under the part's name), which part is its position and what frame the plots
draw. A new composite body is one module with its ``register_body(BodyEntry(...))`` plus its
module name in :data:`BODY_MODULES`, and one spec module (named by the entry's ``spec_module``)
that registers its spec models (:mod:`geocbf_spec.spec.bodies`).
:func:`body_kind_input_dim`, :func:`body_kind_has_position` and :func:`body_kind_parts` answer
for any body kind name, simple or composite, so the spec layer never compares names.

This module imports only numpy and :mod:`geocbf_spec.errors` (no spec, no matplotlib), so the
spec layer may use it.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import GeocbfError, UsageError
from .base import Array, Manifold

__all__ = [
    "BODY_MODULES",
    "BodyEntry",
    "ManifoldEntry",
    "RegistrationError",
    "RotationAction",
    "body_entry",
    "body_kind_has_position",
    "body_kind_input_dim",
    "body_kind_parts",
    "body_names",
    "entries",
    "entry",
    "find_body_entry",
    "names",
    "register",
    "register_body",
    "unregister_body",
]


class RegistrationError(GeocbfError, TypeError):
    """A :class:`ManifoldEntry` that is incomplete or inconsistent (a programming error)."""


class _Missing:
    def __repr__(self) -> str:
        return "<missing>"


MISSING: Any = _Missing()
"""Default of every field: a field left at it fails :func:`register` (and construction)."""


def _missing_fields(obj: Any, who: str) -> None:
    missing = [f.name for f in dataclasses.fields(obj) if getattr(obj, f.name) is MISSING]
    if missing:
        raise RegistrationError(
            f"{who} is missing the field(s) {', '.join(missing)}: every field of "
            f"{type(obj).__name__} must be given (see geocbf_spec/manifolds/registry.py)"
        )


@dataclass(frozen=True)
class RotationAction:
    """How rotations act on a whole problem on the manifold (the symmetry the property tests
    check: rotating the problem rotates the solution).

    A world rotation ``Qw`` (and on a manifold with a body frame also a body rotation ``Qb``)
    maps the physical parameters, the points (centres, reference, state), the velocities (state,
    reference rates, the input) and the QP weight ``H``. The maps take row-stacked arrays
    (``(..., 3)`` or ``(..., 3, 3)``).

    Attributes
    ----------
    body_frame
        A body rotation ``Qb`` acts too (configurations ``R -> Qw R Qb``).
    fixes_e3
        ``(man, bounded) -> bool``: the world rotation must fix ``e3`` (gravity along e3 is a
        parameter the action does not move; ``bounded``: the spec has input bounds).
    manifold
        ``(man, Qw, Qb) -> man``: the manifold with its parameters rotated.
    point, velocity, weight
        ``(x, Qw, Qb) -> x``: a point, a velocity-coordinate vector, the weight matrix ``H``.
    """

    body_frame: bool = MISSING
    fixes_e3: Callable[[Any, bool], bool] = MISSING
    manifold: Callable[[Any, Array, Array], Manifold] = MISSING
    point: Callable[[Array, Array, Array], Array] = MISSING
    velocity: Callable[[Array, Array, Array], Array] = MISSING
    weight: Callable[[Array, Array, Array], Array] = MISSING

    def __post_init__(self) -> None:
        _missing_fields(self, "rotation action")


def world_point(x: Array, Qw: Array, Qb: Array) -> Array:
    """``x -> Qw x`` on row-stacked 3-vectors (a world rotation of points and velocities)."""
    return x @ Qw.T


def world_weight(H: Array, Qw: Array, Qb: Array) -> Array:
    """``H -> Qw H Qw^T``."""
    return Qw @ H @ Qw.T


POINT_FORMS = ("vector", "rotation")
LEVEL_FORMS = ("radius", "half_angle")


@dataclass(frozen=True)
class ManifoldEntry:
    """Everything the rest of the package needs to know about one manifold.

    Attributes
    ----------
    name
        The registry name (the spec's ``system.manifold`` tag), e.g. ``"S2"``.
    cls
        The :class:`~geocbf_spec.manifolds.base.Manifold` subclass (``cls.name == name``).
    build
        ``(system, integrator) -> Manifold``: the manifold of a validated spec system model
        (``integrator`` is ``spec.simulation.integrator``).
    metric_lambda_min
        ``system -> lambda_min(M)``, from the spec data alone (the spec layer's CLF check).
    point_form
        ``"vector"`` (a point ``[x, y, z]``) or ``"rotation"`` (an attitude, a 3x3 matrix).
    unit_points
        Points must be unit vectors (checked, never renormalised).
    tangent_velocity
        Velocities must be tangent to the embedded point (``|q . v| <= tol``).
    level_form
        The geometric level key besides ``b``: ``"radius"`` (``b = r^2/2``) or ``"half_angle"``
        (``b = 1 - cos(half_angle)``).
    level_max
        Supremum of ``Psi`` (``b`` must be below it; ``inf`` on a non-compact manifold).
    level_radius
        ``b -> theta``: the geodesic radius of the level set ``{Psi(., p) = b}``.
    constraint_word
        What a constraint's safe set is called in messages (``"ball"``, ``"cone"``, ...).
    reference_kinds
        The reference families allowed (``reference.kind`` values).
    compact
        The configuration space is compact (uniform sampling); otherwise sampling needs a box
        (``verification.position_bounds``).
    sampling_note
        How points are drawn on a compact manifold (``"uniform on S2"``); ``""`` when boxed.
    singular_components
        ``((label, codimension), ...)`` of ``D_CBF,i`` in Q; the first is ``"centre"`` (the
        constraint centre), an optional second the rest of ``critical_points``.
    clf_codim
        Codimension of ``D_CLF`` (the CLF singular set) in Q.
    singular_distance
        The fold: ``theta -> `` distance to ``D_CBF,i`` given the geodesic distance ``theta``
        to its centre (identity, or the fold ``min(theta, pi - theta)``).
    rotation_action
        The :class:`RotationAction` (the symmetry of the whole problem under rotations).
    geodesic
        ``(man, q0, q1, s) -> q``: the point at fraction ``s`` of a shortest path.
    special_points
        ``centres -> [points]``: configurations the test strategies try first (axes, antipodes,
        half-turns); the strategies add the initial state, the reference and, on a boxed
        manifold, the box corners.
    plot_motion
        ``(ax, draw, constraints, runs) -> None``: the 3-D motion picture (``draw`` is the
        plotting toolkit of :mod:`geocbf_spec.plots`: ``sphere_wire``, ``cone_circle``,
        ``color``, ``literal``).
    annulus_from_cube
        Optional ``(centre, r_lo, r_hi, U) -> points``: a measure-preserving map of ``U`` in
        ``[0, 1)^cube_dim`` onto the geodesic annulus ``{r_lo <= dist(q, centre) <= r_hi}``
        (uniform U gives points uniform in it); ``verify`` samples inside C with it. None: not
        available (verify samples all of K).
    annulus_measure
        Optional ``(r_lo, r_hi) -> measure`` of that annulus: its fraction of the manifold on a
        compact one, its volume otherwise (``r_hi`` finite).

    input_unit
        The unit of an input component ``u_j`` in plots and messages (``"N"``, ``"N m"``).
    """

    name: str = MISSING
    cls: type[Manifold] = MISSING
    build: Callable[[Any, str], Manifold] = MISSING
    metric_lambda_min: Callable[[Any], float] = MISSING
    point_form: str = MISSING
    unit_points: bool = MISSING
    tangent_velocity: bool = MISSING
    level_form: str = MISSING
    level_max: float = MISSING
    level_radius: Callable[[float], float] = MISSING
    constraint_word: str = MISSING
    reference_kinds: tuple[str, ...] = MISSING
    compact: bool = MISSING
    sampling_note: str = MISSING
    singular_components: tuple[tuple[str, int], ...] = MISSING
    clf_codim: int = MISSING
    singular_distance: Callable[[Array], Array] = MISSING
    rotation_action: RotationAction = MISSING
    geodesic: Callable[[Manifold, Array, Array, float], Array] = MISSING
    special_points: Callable[[Array], Sequence[Array]] = MISSING
    plot_motion: Callable[[Any, Any, Sequence[Any], Sequence[Any]], None] = MISSING
    annulus_from_cube: Callable[[Array, float, float, Array], Array] | None = None
    annulus_measure: Callable[[float, float], float] | None = None
    input_unit: str = MISSING

    def __post_init__(self) -> None:
        _missing_fields(
            self, f"manifold entry {self.name if self.name is not MISSING else '<unnamed>'!r}"
        )
        problems = self._problems()
        if problems:
            raise RegistrationError(f"manifold entry {self.name!r}: " + "; ".join(problems))

    def _problems(self) -> list[str]:
        out = []
        if getattr(self.cls, "name", None) != self.name:
            out.append(f"cls.name is {getattr(self.cls, 'name', None)!r}, expected {self.name!r}")
        if self.point_form not in POINT_FORMS:
            out.append(f"point_form must be one of {POINT_FORMS}, got {self.point_form!r}")
        if self.level_form not in LEVEL_FORMS:
            out.append(f"level_form must be one of {LEVEL_FORMS}, got {self.level_form!r}")
        if not isinstance(self.rotation_action, RotationAction):
            out.append("rotation_action must be a RotationAction")
        if not self.reference_kinds:
            out.append("reference_kinds is empty")
        comps = self.singular_components
        if not 1 <= len(comps) <= 2 or comps[0][0] != "centre":
            out.append(
                "singular_components must be ('centre', codim) and at most one other component"
            )
        dim = getattr(self.cls, "dim", 0)
        for label, codim in (*comps, ("D_CLF", self.clf_codim)):
            if not 1 <= codim <= dim:
                out.append(f"codimension of {label!r} must be in 1..{dim}, got {codim!r}")
        if self.compact == (self.sampling_note == ""):
            out.append("sampling_note must be given exactly when the manifold is compact")
        return out

    @property
    def singular_labels(self) -> tuple[str, ...]:
        """Labels of the components of ``D_CBF,i`` (``"centre"`` first)."""
        return tuple(label for label, _ in self.singular_components)

    @property
    def cbf_codim(self) -> int:
        """Codimension of ``D_CBF,i``: its largest component's (the smallest codimension)."""
        return min(c for _, c in self.singular_components)

    @property
    def point_shape(self) -> tuple[int, ...]:
        """Shape of one configuration."""
        return self.cls.point_shape


_REGISTRY: dict[str, ManifoldEntry] = {}


def register(e: ManifoldEntry) -> ManifoldEntry:
    """Add ``e`` to the registry (a name registers once)."""
    if not isinstance(e, ManifoldEntry):
        raise RegistrationError(f"register() takes a ManifoldEntry, got {type(e).__name__}")
    if e.name in _REGISTRY and _REGISTRY[e.name] is not e:
        raise RegistrationError(f"manifold {e.name!r} is already registered")
    _REGISTRY[e.name] = e
    return e


def names() -> tuple[str, ...]:
    """The registered manifold names, in registration order."""
    return tuple(_REGISTRY)


def entries() -> Mapping[str, ManifoldEntry]:
    """A read-only view of the registry."""
    return dict(_REGISTRY)


def entry(name: object) -> ManifoldEntry:
    """The entry of ``name`` (a name or a :class:`Manifold` instance); a :class:`UsageError`
    naming the registered manifolds when there is none."""
    key = getattr(name, "name", name)
    if isinstance(key, str) and key in _REGISTRY:
        return _REGISTRY[key]
    shown = repr(key) if isinstance(key, str) and len(key) <= 40 else type(key).__name__
    raise UsageError(
        f"unknown manifold {shown}: expected one of {', '.join(_REGISTRY)} (register a "
        "ManifoldEntry in geocbf_spec/manifolds/ to add one)"
    )


# ------------------------------------------------------------------------------------------------
# composite bodies
# ------------------------------------------------------------------------------------------------
BODY_MODULES: tuple[str, ...] = ("geocbf_spec.manifolds.product",)
"""The modules that register a :class:`BodyEntry` (imported on the first body lookup)."""


@dataclass(frozen=True)
class BodyEntry:
    """A composite body kind: a manifold made of parts that are registered manifolds.

    Attributes
    ----------
    name
        The registry name (the spec's ``manifold`` tag of the body), e.g. ``"SE3"``.
    cls
        The manifold class (``cls.name == name``); its instances are products of the parts.
    parts
        ``((part, manifold name), ...)`` in the body's stacking order, e.g.
        ``(("position", "R3"), ("attitude", "SO3"))``. A constraint on the body names a part
        and takes that manifold's shapes; the body's reference is one reference family per part
        (the spec reference model has one field per part name).
    build
        ``(body, integrator) -> Manifold``: the manifold of a validated spec body (or standalone
        system) model (``integrator`` is ``spec.simulation.integrator``).
    initial_parts
        ``initial -> (points, velocities)``: a validated spec initial state as one point and one
        velocity per part, in part order (:meth:`ProductManifold.stack
        <geocbf_spec.manifolds.product.ProductManifold.stack>` takes them).
    frames
        ``(man, q) -> R``: the body frames ``(N, 3, 3)`` (columns: the body axes in the world)
        drawn along a path of flat points ``q (N, P)``; None: the body has no frame to draw.
    position
        The part that is the body's position (separations, the 3-D scene), or None.
    spec_module
        The module that defines and registers the body's spec models
        (:func:`geocbf_spec.spec.bodies.register_body_models`), e.g. ``"geocbf_spec.spec.se3"``;
        the spec layer imports it (this package never does).
    """

    name: str = MISSING
    cls: type[Manifold] = MISSING
    parts: tuple[tuple[str, str], ...] = MISSING
    build: Callable[[Any, str], Manifold] = MISSING
    initial_parts: Callable[[Any], tuple[tuple[Any, ...], tuple[Any, ...]]] = MISSING
    frames: Callable[[Any, Array], Array] | None = MISSING
    position: str | None = MISSING
    spec_module: str = MISSING

    def __post_init__(self) -> None:
        _missing_fields(
            self, f"body entry {self.name if self.name is not MISSING else '<unnamed>'!r}"
        )
        problems = []
        if getattr(self.cls, "name", None) != self.name:
            problems.append(
                f"cls.name is {getattr(self.cls, 'name', None)!r}, expected {self.name!r}"
            )
        part_names = [p for p, _m in self.parts]
        if not part_names or len(set(part_names)) != len(part_names):
            problems.append(f"parts must be non-empty with unique names, got {part_names}")
        if self.position is not None and self.position not in part_names:
            problems.append(f"position {self.position!r} is not one of the parts {part_names}")
        if problems:
            raise RegistrationError(f"body entry {self.name!r}: " + "; ".join(problems))

    @property
    def part_names(self) -> tuple[str, ...]:
        """The part names, in order."""
        return tuple(p for p, _m in self.parts)

    def part_manifold(self, part: str) -> str:
        """The manifold name of ``part``."""
        return dict(self.parts)[part]

    @property
    def input_groups(self) -> tuple[tuple[str, int, str], ...]:
        """``(part, input size, unit)`` per part (from the parts' manifold entries)."""
        return tuple((p, int(entry(m).cls.input_dim), entry(m).input_unit) for p, m in self.parts)

    @property
    def input_dim(self) -> int:
        """The body's input dimension: the sum of its parts' (6 on SE3: force, torque)."""
        return sum(k for _p, k, _u in self.input_groups)

    @property
    def input_units(self) -> tuple[str, ...]:
        """The unit of each input component, in order (``N, N, N, N m, N m, N m`` on SE3)."""
        return tuple(u for _p, k, u in self.input_groups for _ in range(k))


_BODIES: dict[str, BodyEntry] = {}
_BODIES_LOADED: list[bool] = []


def register_body(e: BodyEntry) -> BodyEntry:
    """Add the composite body ``e`` (a name registers once; its parts must be registered
    manifolds and its name must not be one)."""
    if not isinstance(e, BodyEntry):
        raise RegistrationError(f"register_body() takes a BodyEntry, got {type(e).__name__}")
    if e.name in _REGISTRY:
        raise RegistrationError(f"body {e.name!r} is already a registered manifold")
    unknown = [m for _p, m in e.parts if m not in _REGISTRY]
    if unknown:
        raise RegistrationError(
            f"body entry {e.name!r}: its parts' manifolds {unknown} are not registered"
        )
    if e.name in _BODIES and _BODIES[e.name] is not e:
        raise RegistrationError(f"body {e.name!r} is already registered")
    _BODIES[e.name] = e
    return e


def unregister_body(name: str) -> None:
    """Remove a composite body (for tests that register a fake one)."""
    _BODIES.pop(name, None)


def _load_bodies() -> None:
    if not _BODIES_LOADED:
        _BODIES_LOADED.append(True)
        for mod in BODY_MODULES:
            importlib.import_module(mod)


def body_names() -> tuple[str, ...]:
    """The registered composite body names, in registration order."""
    _load_bodies()
    return tuple(_BODIES)


def find_body_entry(name: object) -> BodyEntry | None:
    """The :class:`BodyEntry` of ``name`` (a name or a manifold instance), or None when it is
    not a composite body (a simple manifold, a product of bodies)."""
    _load_bodies()
    key = getattr(name, "name", name)
    return _BODIES.get(key) if isinstance(key, str) else None


def body_entry(name: object) -> BodyEntry:
    """The :class:`BodyEntry` of ``name``; a :class:`UsageError` naming the registered bodies
    when there is none."""
    e = find_body_entry(name)
    if e is not None:
        return e
    key = getattr(name, "name", name)
    shown = repr(key) if isinstance(key, str) and len(key) <= 40 else type(key).__name__
    raise UsageError(
        f"unknown composite body {shown}: expected one of {', '.join(_BODIES) or '(none)'} "
        "(register a BodyEntry in geocbf_spec/manifolds/ to add one)"
    )


def body_kind_parts(name: str) -> tuple[tuple[str, str], ...]:
    """The parts of a body kind (``()`` for a simple manifold)."""
    e = find_body_entry(name)
    return () if e is None else e.parts


def body_kind_input_dim(name: str) -> int:
    """The input dimension of a body kind, simple or composite, from its class or parts."""
    e = find_body_entry(name)
    return e.input_dim if e is not None else int(entry(name).cls.input_dim)


def body_kind_has_position(name: str) -> bool:
    """Whether a body kind has a position in R^3 (a separation may take it): a composite by its
    ``position`` part, a simple manifold when its class defines
    :meth:`~geocbf_spec.manifolds.base.Manifold.position_part`."""
    e = find_body_entry(name)
    if e is not None:
        return e.position is not None
    return entry(name).cls.position_part is not Manifold.position_part
