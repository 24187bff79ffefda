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

This module imports only numpy and :mod:`geocbf_spec.errors` (no spec, no matplotlib), so the
spec layer may use it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import GeocbfError, UsageError
from .base import Array, Manifold

__all__ = [
    "ManifoldEntry",
    "RegistrationError",
    "RotationAction",
    "entries",
    "entry",
    "names",
    "register",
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
