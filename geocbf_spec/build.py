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

import math
import weakref
from dataclasses import dataclass
from functools import cached_property, partial
from typing import Any

import numpy as np

from .manifolds import Manifold
from .manifolds import entry as manifold_entry
from .reference import ReferenceTrajectory, make_reference
from .rows import CLFParams, ConstraintSet, Rows, ShapeBlock, clf_rows, evaluate_rows
from .shapes import shape_entry
from .spec.models import DEFAULT_SHAPE, Spec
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
    "moving_reference_conflicts",
    "take_built",
]


def build_manifold(system: Any, integrator: str = "rk4") -> Manifold:
    """The manifold (with its physical parameters) of ``spec.system``.

    ``integrator`` (``spec.simulation.integrator``) selects the integrated form on SO3:
    ``"rkmk4"`` advances R by the group action (Lie-group RK), ``"rk4"`` R's nine entries.
    """
    return manifold_entry(system.manifold).build(system, integrator)


def build_constraints(spec: Any, man: Manifold | None = None) -> ConstraintSet:
    """The :class:`ConstraintSet` of ``spec.constraints`` (levels resolved by the spec layer).

    The constraints are grouped by shape, one :class:`ShapeBlock` per shape in the order of first
    appearance, each built by its registry entry (``shape_entry(name).build``) from the spec's
    validated constraint models; the set keeps the user's order (``names``, ``sign``, ``gamma``,
    ``mu``; ``gamma`` is 0 for a shape without one, ``speed``). ``man`` is the system's manifold
    (built from ``spec.system`` when not given).
    """
    cons = list(spec.constraints)
    if man is None:
        man = build_manifold(spec.system)
    groups: dict[str, list[int]] = {}
    for i, c in enumerate(cons):
        groups.setdefault(getattr(c, "shape", DEFAULT_SHAPE), []).append(i)
    blocks = tuple(
        ShapeBlock(
            shape_entry(name).build(man, [cons[i] for i in index], make_reference),
            np.array(index, dtype=np.intp),
        )
        for name, index in groups.items()
    )
    return ConstraintSet(
        names=tuple(c.name or f"c{i}" for i, c in enumerate(cons)),
        sign=np.array([1.0 if c.keep == "inside" else -1.0 for c in cons]),
        gamma=np.array([0.0 if c.gamma is None else c.gamma for c in cons], dtype=float),
        mu=np.array([c.mu for c in cons], dtype=float),
        blocks=blocks,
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
        # numpy on purpose: one state, read at load time before any controller exists (also for
        # compiled=False and `geocbf validate`); the compiled rows would load their kernels for
        # it (a cold compile: seconds) and gain nothing on one state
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
    cs = build_constraints(spec, manifold)
    bounds = input_bounds(spec)
    q0, v0 = initial_state(spec)
    for a in (q0, v0, *(bounds or ())):
        a.setflags(write=False)  # fresh arrays, shared by the checks and the controller
    return BuiltSpec(
        manifold,
        cs,
        build_clf(spec),
        make_reference(spec.reference, input_dim=manifold.input_dim),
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
    degree = np.full(cs.size, 2)
    for blk in cs.blocks:
        degree[blk.index] = blk.shape.relative_degree
    problems = []
    for i, (name, c) in enumerate(zip(cs.names, spec.constraints, strict=True)):
        g, h = float(rows.g[i]), float(rows.h[i])
        shape = getattr(c, "shape", DEFAULT_SHAPE)
        what = f"{name!r}" if shape == DEFAULT_SHAPE else f"{name!r} ({shape})"
        if g < 0 and degree[i] == 1:
            problems.append(
                (
                    f"constraints[{i}]",
                    f"initial state violates constraint {what}: g = {g:.6g} < 0 (initial.v is "
                    "outside the velocity set it must keep inside); lower initial.v or change "
                    "the constraint",
                )
            )
        elif g < 0:
            problems.append(
                (
                    f"constraints[{i}]",
                    f"initial state violates constraint {what}: g = {g:.6g} < 0 (q0 is "
                    f"{'outside' if cs.sign[i] > 0 else 'inside'} the region it must keep "
                    f"{'inside' if cs.sign[i] > 0 else 'outside'}); move initial.q or change "
                    "the constraint",
                )
            )
        elif not h > 0 and degree[i] == 1:
            problems.append(
                (
                    f"constraints[{i}]",
                    f"initial state is not in the interior of C for constraint {what}: "
                    f"h = g = {h:.6g} <= 0 (on the boundary; Prop. 2 (i)); lower initial.v",
                )
            )
        elif not h > 0:
            problems.append(
                (
                    f"constraints[{i}]",
                    f"initial state is not in the interior of C for constraint {what}: "
                    f"h = gamma g + <dg, v> = {h:.6g} <= 0 (Prop. 2 (i)); reduce the initial "
                    "velocity towards the boundary or raise gamma",
                )
            )
    return problems


MOVING_CHECK_MAX_SAMPLES = 100_001
"""Most times :func:`moving_reference_conflicts` samples in ``[0, t_final]`` (it samples at the
simulation step ``dt`` when that gives fewer)."""


def moving_reference_conflicts(
    spec: Any, man: Manifold, cs: ConstraintSet, reference: ReferenceTrajectory
) -> list[str]:
    """Warnings for ``geocbf check``: moving constraints whose unsafe set meets the reference.

    For every moving constraint (a ball centre or a pointing direction that follows a family),
    ``g(t, q_d(t))`` is sampled over ``[0, t_final]`` (step ``simulation.dt``, at most
    :data:`MOVING_CHECK_MAX_SAMPLES` samples). Where it is negative, tracking the reference
    would violate the constraint: the controller must leave the reference there. One line per
    such constraint, naming it, its shape and the first sampled time. Not an error: a moving
    obstacle crossing the path is what the CBF is for.
    """
    if not cs.moving:
        return []
    t_final, dt = float(spec.simulation.t_final), float(spec.simulation.dt)
    n = min(MOVING_CHECK_MAX_SAMPLES, math.ceil(t_final / dt) + 1)
    t = np.linspace(0.0, t_final, n)
    p = reference(t).p
    out = []
    for blk in cs.blocks:
        if not blk.shape.moving:
            continue
        g = np.asarray(blk.shape.values(man, t, p))  # (n, k)
        for j, i in enumerate(blk.index):
            c = spec.constraints[i]
            if not getattr(c, "moving", False):
                continue
            bad = np.flatnonzero(~(g[:, j] >= 0))
            if bad.size:
                k = int(bad[0])
                rel = "<" if g[k, j] < 0 else "is not >="  # (nan: not a number)
                out.append(
                    f"moving constraint {cs.names[i]!r} ({blk.shape.name}) meets the reference "
                    f"at t = {t[k]:.6g} (g(t, q_d(t)) = {g[k, j]:.3g} {rel} 0; first of "
                    f"{bad.size} of {n} sampled times in [0, {t_final:g}]): the reference is "
                    "not safe there, so the controller must leave it"
                )
    return out


def feedforward_bound_conflicts(
    spec: Any, man: Manifold, clf: CLFParams, reference: ReferenceTrajectory
) -> list[str]:
    """Warnings for ``geocbf check``: where the feed-forward ``u_ff`` along the reference leaves
    the input box ``qp.input_bounds``.

    ``u_ff(t)`` is the input that holds the state on the reference (``q = q_d(t)``, the
    reference velocity), e.g. ``-m g`` for a point mass hovering in gravity. It is sampled over
    ``[0, t_final]`` (step ``simulation.dt``, at most :data:`MOVING_CHECK_MAX_SAMPLES`
    samples). Where a component leaves the box no admissible input tracks the reference: the
    run falls behind, and falls back or falls. One line per offending component, with the first
    sampled time, the worst excess (input units) and its time. Not an error: a transient
    manoeuvre may ask more than the box allows.
    """
    if spec.qp.input_bounds is None:
        return []
    lo, hi = input_bounds(spec)  # type: ignore[misc]
    t_final, dt = float(spec.simulation.t_final), float(spec.simulation.dt)
    n = min(MOVING_CHECK_MAX_SAMPLES, math.ceil(t_final / dt) + 1)
    t = np.linspace(0.0, t_final, n)
    ref = reference(t)
    q = np.asarray(ref.p, dtype=float)
    xi = np.asarray(man.transport(q, q, ref.xi), dtype=float)  # the reference velocity at q_d
    u_ff = np.asarray(
        clf_rows(man, clf, q, xi, ref, man.drift(q, xi), man.input_matrix(q))[3], dtype=float
    )  # (n, input_dim)
    excess = np.maximum(u_ff - hi, lo - u_ff)  # > 0 outside the box
    out = []
    for j in range(u_ff.shape[-1]):
        bad = np.flatnonzero(excess[:, j] > 0)
        if not bad.size:
            continue
        k, w = int(bad[0]), int(bad[np.argmax(excess[bad, j])])
        out.append(
            f"u_ff[{j}] along the reference leaves the input box [{lo[j]:g}, {hi[j]:g}] from "
            f"t = {t[k]:.6g} (u_ff = {u_ff[k, j]:.4g}; worst {u_ff[w, j]:.4g} at t = {t[w]:.6g}, "
            f"{excess[w, j]:.4g} outside; {bad.size} of {n} sampled times): no admissible input "
            "tracks the reference there; widen qp.input_bounds or change the reference"
        )
    return out
