"""The constraint-shape protocol (MATH.md section 8, general form) and its registry.

A *shape* is a smooth ``g(t, q)`` of time and the ambient point whose safe set is ``g >= 0``. One
:class:`Shape` instance holds the stacked parameters of ``k`` constraints of that shape (a
*block*); a :class:`ConstraintSet` is an ordered list of blocks, each with the positions of its
constraints in the user's order. Everything downstream (rows, QP, verify, strategies, plots) is
generic over shapes: it only calls the methods below.

Shapes of relative degree 2 written in the ambient general form subclass :class:`AmbientShape`
and supply ``g, g_t, g_tt, G, G_t`` and ``Hess g[qd, qd]``; the rows ``h, phi0, phi1`` are then
assembled once, in :meth:`AmbientShape.rows`, from three manifold primitives
(``ambient_velocity``, ``ambient_drift``, ``covector``). The paper's ``ball`` keeps its own
(equivalent, cheaper) form through ``error``/``error_rate``/``transport``, and ``speed`` has
relative degree 1.

Array conventions: ``q`` has shape ``(*S, *point_shape)``, ``xi`` and ``a0`` ``(*S, n)`` with
``n = man.input_dim``, ``B`` ``(*S, n, n)``; ``t`` is a float or an array broadcastable to ``S``.
A block's outputs have shapes ``(*S, k)`` (``phi0``: ``(*S, k, n)``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..errors import GeocbfError, UsageError
from ..manifolds.base import Array, Manifold

__all__ = [
    "AmbientShape",
    "Picture",
    "RegistrationError",
    "SamplingSet",
    "Shape",
    "ShapeEntry",
    "SingularComponent",
    "register",
    "shape_entry",
    "shape_names",
]


@dataclass(frozen=True)
class SingularComponent:
    """One component of ``D_CBF,i = {B^T c_i = 0}`` of one constraint of a block.

    Attributes
    ----------
    index
        The constraint's position inside its block (``0 <= index < k``).
    label
        Short name printed by ``verify`` (``"centre"``, ``"pi-sheet"``, ``"axis"``,
        ``"aligned"``, ``"anti-aligned"``, ``"rest"``).
    codim
        Codimension of the component in Q (in TQ for ``speed``: the velocity part).
    in_c
        ``True`` if the component lies in the safe set ``C`` (there the hard row reduces to
        ``phi1 + mu h^3 >= 0`` and may fail), ``False`` if outside, ``None`` if it depends on
        ``t`` (moving shapes: ``verify`` then evaluates ``g`` on the samples).
    cube_dim
        Number of unit-cube coordinates :attr:`sample` consumes (0 for a single point).
    sample
        ``(U, t) -> points``: ``U`` of shape ``(m, cube_dim)`` in ``[0, 1)`` and a time ``t``
        (float or ``(m,)``) give ``m`` configurations ``(m, *point_shape)`` on the component.
    velocity_zero
        The component is in the velocity (``speed``: ``v = 0``), any configuration.
    """

    index: int
    label: str
    codim: int
    in_c: bool | None
    cube_dim: int
    sample: Callable[[Array, Any], Array]
    velocity_zero: bool = False


PICTURE_KINDS = ("surface", "curve", "attitude", "none")
"""The drawing primitives of :mod:`geocbf_spec.plots` a :class:`Picture` may name."""


@dataclass(frozen=True)
class Picture:
    """What a plot draws for one constraint (in the manifold's plot space at time ``t``).

    ``kind`` is a drawing primitive of :mod:`geocbf_spec.plots` (:data:`PICTURE_KINDS`):
    ``"surface"``: ``X, Y, Z`` mesh arrays in ``data``; ``"curve"``: ``X, Y, Z`` polylines;
    ``"attitude"``: a set of attitudes, ``R`` (its centre) and ``half_angle`` in ``data``, drawn
    as the cones of the body axes; ``"none"``: nothing to draw, e.g. ``speed``. ``label`` is
    literal text (the constraint's name: data, never markup); ``keep`` is ``"inside"`` or
    ``"outside"``. Any other kind or keep is refused here, where the shape makes it, rather than
    drawn as nothing.
    """

    kind: str
    label: str
    keep: str
    t: float = 0.0
    data: dict[str, Array] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in PICTURE_KINDS:
            raise RegistrationError(
                f"Picture: kind {self.kind!r} is not a drawing primitive; use one of "
                f"{', '.join(PICTURE_KINDS)}"
            )
        if self.keep not in ("inside", "outside"):
            raise RegistrationError(
                f"Picture: keep must be 'inside' or 'outside', got {self.keep!r}"
            )


@dataclass(frozen=True)
class SamplingSet:
    """A configuration set that contains the safe set ``g_i >= 0`` of one fixed constraint within
    K's configurations, with a measure-preserving sampler (``verify`` samples inside C with it).

    Attributes
    ----------
    label
        The set in words, numbers only (never user text): ``"the ellipsoid ..."``.
    fraction
        Its share of K's configurations (the manifold's measure on a compact manifold, the
        position box's volume otherwise), in ``(0, 1]``.
    cube_dim
        Unit-cube coordinates :attr:`sample` consumes (the manifold's ``cube_dim``).
    sample
        ``U (m, cube_dim) -> (m, *point_shape)``: uniform ``U`` in ``[0, 1)`` gives points uniform
        in the set (the manifold's measure restricted to it, normalised).
    contains
        ``q (m, *point_shape) -> (m,)`` bool: ``q`` is in the set (closed; tests check that every
        configuration of the safe set is).
    box
        ``(lo, hi)`` when the set is exactly this axis-aligned box (``verify`` intersects such
        boxes of several constraints), else None.
    """

    label: str
    fraction: float
    cube_dim: int
    sample: Callable[[Array], Array]
    contains: Callable[[Array], Array]
    box: tuple[Array, Array] | None = None


class Shape(ABC):
    """A block of ``k`` constraints of one registered shape (stacked parameters).

    Subclasses set :attr:`name` (the spec's ``shape:`` keyword) and implement the abstract
    methods. Instances are immutable (arrays read-only).
    """

    name: ClassVar[str]
    relative_degree: ClassVar[int] = 2
    """2 for configuration constraints (``h = gamma g + gdot``), 1 for ``speed`` (``h = g``)."""

    sign: Array
    """``(k,)`` ``+1`` keep inside, ``-1`` keep outside (``+1`` for one-sided shapes)."""

    @property
    @abstractmethod
    def size(self) -> int:
        """Number of constraints ``k`` in the block."""

    @property
    def moving(self) -> bool:
        """``g`` depends on ``t`` (a moving centre or direction)."""
        return False

    @abstractmethod
    def values(self, man: Manifold, t: Any, q: Array) -> Array:
        """``g`` only, ``(*S, k)`` (sampling the safe set; cheaper than :meth:`rows`)."""

    @abstractmethod
    def rows(
        self, man: Manifold, t: Any, q: Array, xi: Array, a0: Array, B: Array, gamma: Array
    ) -> tuple[Array, Array, Array, Array]:
        """``g, h, phi0, phi1`` of the block (MATH.md section 8); ``gamma`` is ``(k,)``.

        ``dh/dt = phi0 . u + phi1`` along ``xi' = a0 + B u``; ``phi1`` excludes ``mu h^3``.
        """

    @abstractmethod
    def singular_components(self, man: Manifold) -> list[SingularComponent]:
        """The components of ``D_CBF,i`` of every constraint of the block (may be empty)."""

    @abstractmethod
    def singular_distance(self, man: Manifold, t: Any, q: Array) -> Array:
        """``(*S, k)`` distance of ``q`` to each constraint's configuration part of ``D_CBF``
        (geodesic on the manifold; ``inf`` where the set is empty or in the velocity)."""

    @abstractmethod
    def boundary_points(self, man: Manifold, t: Any, index: int, U: Array) -> Array:
        """``(m, *point_shape)`` configurations on ``{g_index = 0}`` from ``U (m, man.cube_dim)``
        in ``[0, 1)`` (test strategies and verify start near the boundary from these). A
        relative-degree-1 shape returns any configurations (its boundary is in the velocity)."""

    @abstractmethod
    def picture(self, man: Manifold, t: float, names: tuple[str, ...]) -> list[Picture]:
        """One :class:`Picture` per constraint of the block at time ``t``."""

    def describe(self, index: int) -> str:
        """One line for ``geocbf check`` (shape, keep, parameters in natural units)."""
        return self.name

    def singular_speed_limit(
        self, man: Manifold, component: SingularComponent, gamma: float, mu: float
    ) -> tuple[float, str] | None:
        """On a component of D in C, where ``phi0 = 0`` and the hard row reduces to
        ``phi1 + mu h^3 >= 0`` for every input: the speed above which it fails and the reduced
        row in words, for ``verify``'s report. None (the default) when there is no closed form;
        ``verify`` samples the component either way."""
        return None

    def rotated(self, action: Any, Qw: Array, Qb: Array) -> Shape | None:
        """The block moved by a rotation of the whole problem, or None: no such symmetry.

        ``action`` is the manifold's :class:`~geocbf_spec.manifolds.registry.RotationAction`
        (``point``/``velocity`` map configurations and velocity coordinates; ``Qw`` world,
        ``Qb`` body rotation). The rotated block must satisfy ``g'(t, action.point(q)) =
        g(t, q)`` for every ``q`` and ``t`` (and likewise ``h`` with the velocity mapped): the
        property tests then check that the rotated problem has the rotated solution. The default
        None makes that check report "not applicable" for a spec with this shape.
        """
        return None

    def natural_distance(
        self, man: Manifold, t: Any, q: Array, xi: Array | None = None
    ) -> tuple[Array, str]:
        """``(values (*S, k), unit)``: each constraint's signed distance to its boundary in
        natural units, ``>= 0`` on the safe side and 0 on the boundary (plots: metres of
        clearance, degrees of angle to a direction); ``unit`` is a short label (``"m"``,
        ``"deg"``, ``"m/s"``, or ``""`` for ``g`` itself).

        The default is ``g`` itself (unit ``""``): :meth:`values` for a configuration shape, the
        ``g`` of :meth:`rows` at the velocity ``xi`` (0 when None) for a relative-degree-1 one.
        """
        q = np.asarray(q, dtype=float)
        if self.relative_degree == 2:
            return np.asarray(self.values(man, t, q)), ""
        basis = man.tangent_basis(q)
        v = np.zeros(basis.shape[:-2] + basis.shape[-1:]) if xi is None else np.asarray(xi)
        B = man.input_matrix(q)
        g = self.rows(man, t, q, v, man.drift(q, v), B, np.zeros(self.size))[0]
        return np.asarray(g), ""

    def sampling_box(self, man: Manifold) -> tuple[Array, Array] | None:
        """An axis-aligned box ``(lo, hi)`` (``+-inf`` where unbounded) that contains the safe
        set of every fixed constraint of the block whose safe set bounds a coordinate, for
        ``verify``'s sampling box on a non-compact manifold; None (the default) when the block
        bounds nothing (moving constraints never do: the box must not depend on t)."""
        return None

    def sampling_regions(self, man: Manifold) -> list[tuple[Array, float, float]]:
        """Geodesic annuli ``(centre, r_lo, r_hi)`` (``dist(q, centre)`` in ``[r_lo, r_hi]``),
        each containing the safe set ``g_i >= 0`` of one fixed constraint of the block, for
        ``verify``'s sampling inside C (the manifold's ``annulus_from_cube``). The default: none
        (the shape gives no such region; verify samples all of K for it)."""
        return []

    def sampling_sets(self, man: Manifold, box: tuple[Array, Array] | None) -> list[SamplingSet]:
        """Sets that each contain the safe set ``g_i >= 0`` of one fixed constraint of the block
        inside K's configurations (``box``: K's position box on a non-compact manifold, None on
        a compact one), each with a measure-preserving sampler (:class:`SamplingSet`), for
        ``verify``'s sampling inside C. On a boxed manifold every set lies inside ``box``.
        Moving constraints give none (the set must not depend on t). The default: none (the
        geodesic annuli of :meth:`sampling_regions` and the boxes of :meth:`sampling_box` are
        used as they are)."""
        return []

    def sampling_speed(self, man: Manifold) -> float | None:
        """The largest speed ``|v|`` (the norm of the velocity coordinates, as K's velocity ball
        measures it) of every state of the safe set of the block's fixed constraints, or None
        (the default: the block does not bound the velocity). ``verify`` then draws the
        velocities in that ball when it is smaller than K's."""
        return None

    def kernel_params(self) -> tuple[Array, Array] | None:
        """The block for the compiled step: ``(codes (k,), rows (k, w))`` -- each constraint's
        shape code and float parameter row (``geocbf_spec.fast.kernels``: ``SH_*`` and their
        layouts) -- or None: the kernel does not compute this block (the default; the controller
        then runs the numpy path). A subclass that changes the mathematics must return None
        (the built-in shapes return None for any subclass)."""
        return None


class AmbientShape(Shape):
    """A relative-degree-2 shape in the ambient general form of MATH.md section 8.

    Subclasses implement :meth:`ambient` and :meth:`hessian`; :meth:`rows` is written once here.
    """

    @abstractmethod
    def ambient(self, t: Any, q: Array) -> tuple[Array, Array, Array, Array, Array]:
        """``g, g_t, g_tt`` of shape ``(*S, k)`` and ``G = dg/dq``, ``G_t`` of shape
        ``(*S, k, *point_shape)``. Time derivatives are *partial* (at fixed ``q``): ``G_t =
        d/dt G`` of MATH.md 8 is ``dG/dt`` at fixed ``q`` -- the ``q``-motion enters ``phi1``
        through ``Hess g[qd, qd]`` (and ``<d g_t/dq, qd> = <G_t, qd>`` gives the factor 2)."""

    @abstractmethod
    def hessian(self, t: Any, q: Array, qd: Array) -> Array:
        """``Hess g[qd, qd]`` ``(*S, k)`` for the ambient velocity ``qd`` ``(*S, *point_shape)``."""

    def values(self, man: Manifold, t: Any, q: Array) -> Array:
        return self.ambient(t, q)[0]

    def rows(
        self, man: Manifold, t: Any, q: Array, xi: Array, a0: Array, B: Array, gamma: Array
    ) -> tuple[Array, Array, Array, Array]:
        """The general form of MATH.md section 8, once for every ambient shape.

        ``qd = ambient_velocity``, ``gdot = g_t + <G, qd>``, ``h = gamma g + gdot``,
        ``phi0 = B^T c`` with ``c = covector(q, G)``, ``phi1 = gamma gdot + g_tt + 2 <G_t, qd> +
        Hess g[qd, qd] + <G, ambient_drift(q, xi, a0)>`` (``<,>`` summed over the point axes:
        the Frobenius product on SO3).
        """
        nd = len(man.point_shape)
        qd = man.ambient_velocity(q, xi)
        qdd0 = man.ambient_drift(q, xi, a0)
        g, g_t, g_tt, G, G_t = self.ambient(t, q)
        # (*S, *ps) -> (*S, 1, *ps) against the block's (*S, k, *ps)
        qdb = qd.reshape((*qd.shape[: qd.ndim - nd], 1, *qd.shape[qd.ndim - nd :]))
        qddb = qdd0.reshape((*qdd0.shape[: qdd0.ndim - nd], 1, *qdd0.shape[qdd0.ndim - nd :]))
        qb = q.reshape((*q.shape[: q.ndim - nd], 1, *q.shape[q.ndim - nd :]))
        axes = tuple(range(-nd, 0))
        gdot = g_t + (G * qdb).sum(axis=axes)
        h = gamma * g + gdot
        c = man.covector(qb, G)  # (*S, k, n)
        phi0 = np.matmul(c, B)  # rows c^T B  <=>  B^T c
        phi1 = (
            gamma * gdot
            + g_tt
            + 2.0 * (G_t * qdb).sum(axis=axes)
            + self.hessian(t, q, qd)
            + (G * qddb).sum(axis=axes)
        )
        return g, h, phi0, phi1


class RegistrationError(GeocbfError, TypeError):
    """A :class:`ShapeEntry` that is incomplete or inconsistent (a programming error)."""


@dataclass(frozen=True)
class ShapeEntry:
    """A registered shape.

    Attributes
    ----------
    name
        The spec keyword (``shape: ...``).
    cls
        The :class:`Shape` subclass (``cls.name == name``).
    manifolds
        Names of the manifolds the shape is defined on (``None``: every registered manifold).
    build
        ``(man, constraints, families) -> Shape``: the block of the validated spec constraint
        models ``constraints`` (all of this shape, in order); ``families`` maps a moving
        centre/direction model to its :class:`~geocbf_spec.reference.ReferenceTrajectory`.
    """

    name: str
    cls: type[Shape]
    manifolds: frozenset[str] | None
    build: Callable[[Manifold, list[Any], Callable[[Any], Any]], Shape]

    def __post_init__(self) -> None:
        if getattr(self.cls, "name", None) != self.name:
            raise RegistrationError(
                f"shape entry {self.name!r}: its class {self.cls.__name__} has name "
                f"{getattr(self.cls, 'name', None)!r}; they must agree"
            )


_REGISTRY: dict[str, ShapeEntry] = {}


def register(e: ShapeEntry) -> ShapeEntry:
    """Add a shape to the registry (once per name)."""
    if e.name in _REGISTRY:
        raise RegistrationError(f"shape {e.name!r} is registered twice")
    _REGISTRY[e.name] = e
    return e


def shape_names() -> tuple[str, ...]:
    """Registered shape names, in registration order."""
    return tuple(_REGISTRY)


def shape_entry(name: str) -> ShapeEntry:
    """The entry of a registered shape (a :class:`UsageError` naming the known ones otherwise)."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise UsageError(
            f"unknown constraint shape {name!r}; registered shapes: {', '.join(_REGISTRY)}"
        ) from None


def box_set(
    man: Manifold, label: str, sub: tuple[Array, Array], box: tuple[Array, Array]
) -> SamplingSet | None:
    """The :class:`SamplingSet` of the axis-aligned box ``sub`` (cut to K's box ``box`` and
    padded outward by ``SAMPLING_SET_PAD``), sampled by the manifold's ``point_from_cube``; None
    when it is empty (no volume) or is all of ``box``."""
    from ..tolerances import SAMPLING_SET_PAD

    blo, bhi = np.asarray(box[0], dtype=float), np.asarray(box[1], dtype=float)
    pad = SAMPLING_SET_PAD * (bhi - blo)
    lo = np.maximum(blo, np.asarray(sub[0], dtype=float) - pad)
    hi = np.minimum(bhi, np.asarray(sub[1], dtype=float) + pad)
    if not (hi > lo).all():
        return None
    frac = float(np.prod((hi - lo) / (bhi - blo)))
    if frac >= 1.0:
        return None
    lo.setflags(write=False)
    hi.setflags(write=False)

    def sample(U: Array) -> Array:
        return man.point_from_cube(U, (lo, hi))

    def contains(q: Array) -> Array:
        return np.asarray(((q >= lo) & (q <= hi)).all(axis=-1))

    return SamplingSet(label, frac, int(man.cube_dim), sample, contains, (lo, hi))


def read_only(*arrays: Array) -> None:
    """Mark fresh parameter arrays read-only (blocks are shared by controllers and checks)."""
    for a in arrays:
        np.asarray(a).setflags(write=False)


# ------------------------------------------------------------------ constructor helpers
SCENE_HALF_WIDTH = 5.0
"""Half-width (m) of what is drawn and sampled of an unbounded shape on R3: a halfspace's plane
patch around the foot of the origin, a cylinder's length either side of its point, the box of
configurations a ``speed`` constraint samples (plots clip the drawings to their scene)."""


def parameter(shape: str, field: str, value: Any, tail: tuple[int, ...], k: int | None) -> Array:
    """A fresh finite float array ``(k, *tail)`` of a shape's parameter (``k`` from the first
    parameter when ``None``); a :class:`UsageError` naming the shape and field otherwise."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise UsageError(
            f"{shape}: {field} must be numbers of shape (k, {', '.join(map(str, tail))}); "
            f"got a value of type {type(value).__name__}"
        ) from None
    want = "(k" + "".join(f", {d}" for d in tail) + ")"
    if a.ndim != 1 + len(tail) or a.shape[1:] != tail or (k is not None and a.shape[0] != k):
        raise UsageError(
            f"{shape}: {field} must have shape {want}"
            + (f" with k = {k}" if k is not None else "")
            + f"; got shape {a.shape}"
        )
    if not np.isfinite(a).all():
        raise UsageError(f"{shape}: {field} must be finite; got a NaN or infinite entry")
    return a


def positive(shape: str, field: str, a: Array) -> Array:
    """``a`` itself if every entry is ``> 0`` (a :class:`UsageError` otherwise)."""
    if not (a > 0.0).all():
        raise UsageError(
            f"{shape}: every {field} must be > 0; got {float(a[~(a > 0.0)].flat[0])!r}"
        )
    return a


def unit_rows(shape: str, field: str, a: Array) -> Array:
    """Rows of ``a`` (``(k, 3)``) normalised to unit length (a zero row: a :class:`UsageError`)."""
    m, nb = row_scale(shape, field, a)
    return (a / m[:, None]) / nb[:, None]


def row_scale(shape: str, field: str, a: Array) -> tuple[Array, Array]:
    """``(m, nb)`` with ``|a_i| = m_i nb_i`` for nonzero rows, computed without overflow or
    underflow (``m`` the largest entry's magnitude, ``nb`` in ``[1, sqrt(3)]``)."""
    m = np.abs(a).max(axis=-1)
    if not (m > 0.0).all():
        raise UsageError(f"{shape}: every {field} must be a nonzero vector; got [0, 0, 0]")
    return m, np.linalg.norm(a / m[:, None], axis=-1)


def finite_square(shape: str, field: str, a: Array) -> Array:
    """``a`` itself if ``a**2`` (or ``1/a**2``) stays finite (a :class:`UsageError` otherwise)."""
    with np.errstate(over="ignore", divide="ignore"):
        ok = np.isfinite(a * a) & np.isfinite(1.0 / (a * a))
    if not ok.all():
        raise UsageError(
            f"{shape}: {field} {float(a[~ok].flat[0])!r} is out of range (its square over- or "
            "underflows); give it in natural units, between 1e-150 and 1e150"
        )
    return a


def signs(shape: str, sign: Any, k: int) -> Array:
    """``(k,)`` signs, each ``+1`` (keep inside) or ``-1`` (keep outside)."""
    s = parameter(shape, "sign", sign, (), k)
    if not np.isin(s, (-1.0, 1.0)).all():
        raise UsageError(
            f"{shape}: sign must be +1 (keep inside) or -1 (keep outside); got {s.tolist()}"
        )
    return s


def keep_word(s: float) -> str:
    """``"inside"`` for ``s = +1``, ``"outside"`` for ``-1``."""
    return "inside" if s > 0 else "outside"


def keep_sign(keep: str) -> float:
    """``+1.0`` for ``keep: inside``, ``-1.0`` for ``keep: outside`` (a spec model's ``keep``)."""
    return 1.0 if keep == "inside" else -1.0


def batch_shape(man: Manifold, q: Array) -> tuple[int, ...]:
    """``S`` of ``q (*S, *point_shape)``."""
    return q.shape[: q.ndim - len(man.point_shape)]


def vec(x: Array) -> str:
    """A 3-vector in natural units for :meth:`Shape.describe` (numbers only, never user text)."""
    return "(" + ", ".join(f"{float(v):.4g}" for v in x) + ")"
