"""Build step: a validated :class:`~geocbf_spec.spec.Spec` (pure data) -> numerical objects.

``spec -> (manifold, constraints, CLF gains, reference)``; the controller is assembled from these
in :mod:`geocbf_spec.controller`. This module also supplies the semantic checks that need the
geometry (initial state inside the safe set, Prop. 2 (i)), which the loader runs at load time.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .manifolds import Manifold
from .manifolds import entry as manifold_entry
from .reference import make_reference
from .rows import CLFParams, ConstraintSet, evaluate_rows
from .tolerances import DEFAULT

__all__ = [
    "build_clf",
    "build_constraints",
    "build_manifold",
    "initial_state",
    "initial_state_problems",
    "input_bounds",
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


def initial_state_problems(spec: Any) -> list[tuple[str, str]]:
    """Prop. 2 (i): the initial state is on the manifold and every ``g_i >= 0``, ``h_i > 0``.

    Returns ``(key path, message)`` problems for the loader (an empty list when all is well).
    """
    man = build_manifold(spec.system)
    q0, v0 = initial_state(spec)
    res = float(man.residual(q0, v0))
    if not res <= max(DEFAULT.unit_vector, DEFAULT.tangent, DEFAULT.rotation):
        return [("initial", f"expected a state on {man.name}, got residual {res:.3g}")]
    if not spec.constraints:
        return []
    cs = build_constraints(spec)
    # Rows at t = 0: g and h do not depend on the reference.
    rows = evaluate_rows(man, cs, build_clf(spec), q0, v0, make_reference(spec.reference)(0.0))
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
