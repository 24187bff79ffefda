"""Build step: a validated :class:`~geocbf_spec.spec.Spec` (pure data) -> numerical objects.

``spec -> (manifold, constraints, CLF gains, reference)``; the controller is assembled from these
in :mod:`geocbf_spec.controller`. This module also supplies the semantic checks that need the
geometry (initial state inside the safe set, Prop. 2 (i)), which the loader runs at load time.

Built once: :func:`build_spec` builds the objects of a spec a single time. The load-time checks
build them (and the rows at the initial state) through it, and :func:`take_built` hands those very
objects to :func:`~geocbf_spec.compile_spec`, so ``load_spec`` + ``compile_spec`` build each object
exactly once. The record is kept per spec *object* (a :class:`Spec` is frozen, so its objects
cannot go stale) and dropped with the spec.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from functools import cached_property, partial
from typing import Any

import numpy as np

from .manifolds import Manifold
from .manifolds import entry as manifold_entry
from .reference import ReferenceTrajectory, make_reference
from .rows import CLFParams, ConstraintSet, Rows, evaluate_rows
from .spec.models import Spec
from .tolerances import DEFAULT

__all__ = [
    "BuiltSpec",
    "build_clf",
    "build_constraints",
    "build_manifold",
    "build_spec",
    "initial_state",
    "initial_state_problems",
    "input_bounds",
    "take_built",
]


def build_manifold(system: Any, integrator: str = "rk4") -> Manifold:
    """The manifold (with its physical parameters) of ``spec.system``.

    ``integrator`` (``spec.simulation.integrator``) selects the integrated form on SO3:
    ``"rkmk4"`` advances R by the group action (Lie-group RK), ``"rk4"`` R's nine entries.
    """
    return manifold_entry(system.manifold).build(system, integrator)


def build_constraints(spec: Any) -> ConstraintSet:
    """The :class:`ConstraintSet` of ``spec.constraints`` (levels resolved by the spec layer)."""
    cons = list(spec.constraints)
    man_shape = manifold_entry(spec.system.manifold).point_shape
    centers = np.array([np.asarray(c.center, dtype=float) for c in cons]).reshape(
        len(cons), *man_shape
    )
    return ConstraintSet(
        names=tuple(c.name or f"c{i}" for i, c in enumerate(cons)),
        centers=centers,
        b=np.array([c.b for c in cons], dtype=float),
        sign=np.array([1.0 if c.keep == "inside" else -1.0 for c in cons]),
        gamma=np.array([c.gamma for c in cons], dtype=float),
        mu=np.array([c.mu for c in cons], dtype=float),
    )


def build_clf(spec: Any) -> CLFParams:
    """CLF gains ``(alpha, eps, eta)``."""
    return CLFParams(float(spec.clf.alpha), float(spec.clf.eps), float(spec.clf.eta))


def input_bounds(spec: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """``(u_min, u_max)`` of ``spec.qp.input_bounds`` or None."""
    ib = spec.qp.input_bounds
    if ib is None:
        return None
    return np.asarray(ib.lower, dtype=float), np.asarray(ib.upper, dtype=float)


def initial_state(spec: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(q0, v0)`` as arrays."""
    return np.asarray(spec.initial.q, dtype=float), np.asarray(spec.initial.v, dtype=float)


@dataclass(frozen=True, eq=False)
class BuiltSpec:
    """The numerical objects of one spec, built once by :func:`build_spec`.

    Attributes
    ----------
    manifold
        :func:`build_manifold` of ``spec.system`` with ``spec.simulation.integrator``.
    constraints, clf, reference, bounds
        :func:`build_constraints`, :func:`build_clf`, the reference trajectory and
        :func:`input_bounds`.
    q0, v0
        :func:`initial_state`.
    """

    manifold: Manifold
    constraints: ConstraintSet
    clf: CLFParams
    reference: ReferenceTrajectory
    bounds: tuple[np.ndarray, np.ndarray] | None
    q0: np.ndarray
    v0: np.ndarray

    @cached_property
    def initial_residual(self) -> float:
        """The tangent-bundle residual of ``(q0, v0)``."""
        return float(self.manifold.residual(self.q0, self.v0))

    @cached_property
    def initial_rows(self) -> Rows:
        """The rows at ``(t = 0, q0, v0)`` (evaluated once, for the load-time checks)."""
        return evaluate_rows(
            self.manifold, self.constraints, self.clf, self.q0, self.v0, self.reference(0.0)
        )


_BUILT: dict[int, tuple[weakref.ref[Any], BuiltSpec]] = {}
"""``id(spec) -> (weak reference to spec, its objects)``, for :class:`Spec` objects only."""


def _forget(key: int, ref: weakref.ref[Any]) -> None:
    entry = _BUILT.get(key)
    if entry is not None and entry[0] is ref:  # the id may be reused by a newer spec
        del _BUILT[key]


def _build(spec: Any) -> BuiltSpec:
    manifold = build_manifold(spec.system, spec.simulation.integrator)
    cs = build_constraints(spec)
    bounds = input_bounds(spec)
    q0, v0 = initial_state(spec)
    for a in (cs.centers, cs.b, cs.sign, cs.gamma, cs.mu, q0, v0, *(bounds or ())):
        a.setflags(write=False)  # fresh arrays, shared by the checks and the controller
    return BuiltSpec(
        manifold,
        cs,
        build_clf(spec),
        make_reference(spec.reference),
        bounds,
        q0,
        v0,
    )


def build_spec(spec: Any) -> BuiltSpec:
    """The numerical objects of ``spec``, built once per :class:`Spec` object (then reused).

    A :class:`Spec` is frozen, so the record cannot go stale; it is dropped with the spec, or
    handed over by :func:`take_built`. Other spec-like objects are built on every call.
    """
    key = id(spec)
    entry = _BUILT.get(key)
    if entry is not None and entry[0]() is spec:
        return entry[1]
    built = _build(spec)
    if isinstance(spec, Spec):
        _BUILT[key] = (weakref.ref(spec, partial(_forget, key)), built)
    return built


def take_built(spec: Any) -> BuiltSpec:
    """The objects :func:`build_spec` built for ``spec``, handed over (or built now).

    The record is removed (one atomic ``dict.pop``: of two threads, one takes it), so the next
    call builds afresh: :func:`~geocbf_spec.compile_spec` takes the objects the load-time checks
    built, and every compiled controller owns its objects (as if built just for it).
    """
    entry = _BUILT.pop(id(spec), None)
    if entry is not None and entry[0]() is spec:
        return entry[1]
    return _build(spec)  # (an entry under a reused id belonged to a dead spec: dropped)


def initial_state_problems(spec: Any) -> list[tuple[str, str]]:
    """Prop. 2 (i): the initial state is on the manifold and every ``g_i >= 0``, ``h_i > 0``.

    Returns ``(key path, message)`` problems for the loader (an empty list when all is well).
    The objects are built by :func:`build_spec` (once per spec).
    """
    built = build_spec(spec)
    man = built.manifold
    res = built.initial_residual
    if not res <= max(DEFAULT.unit_vector, DEFAULT.tangent, DEFAULT.rotation):
        return [("initial", f"expected a state on {man.name}, got residual {res:.3g}")]
    if not spec.constraints:
        return []
    cs = built.constraints
    # Rows at t = 0: g and h do not depend on the reference.
    rows = built.initial_rows
    problems = []
    for i, name in enumerate(cs.names):
        g, h = float(rows.g[i]), float(rows.h[i])
        if g < 0:
            problems.append(
                (
                    f"constraints[{i}]",
                    f"initial state violates constraint {name!r}: g = {g:.6g} < 0 (q0 is "
                    f"{'outside' if cs.sign[i] > 0 else 'inside'} the region it must keep "
                    f"{'inside' if cs.sign[i] > 0 else 'outside'}); move initial.q or change "
                    "the constraint",
                )
            )
        elif not h > 0:
            problems.append(
                (
                    f"constraints[{i}]",
                    f"initial state is not in the interior of C for constraint {name!r}: "
                    f"h = gamma g + <dg, v> = {h:.6g} <= 0 (Prop. 2 (i)); reduce the initial "
                    "velocity towards the boundary or raise gamma",
                )
            )
    return problems
