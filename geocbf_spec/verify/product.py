"""Sampling verification of the hard CBF rows on a product system (issue 14, MATH.md 6 and 9).

``geocbf verify`` is driven by a spec and the manifold registry, which products are not in yet;
:func:`sample_feasibility` is the same check from Python for any controller whose manifold is
a :class:`~geocbf_spec.manifolds.product.ProductManifold` (or SE3): states are sampled on the
product (each body uniformly: Haar on SO3, area on S2, a box on R3; velocities uniform in each
body's tangent ball of ``velocity_bound``), those in the extended safe set (every ``g_i >= 0``
and ``h_i >= 0``) are kept, and the exact margin of the hard rows over the input box
(:func:`geocbf_spec.verify.margin.box_margin`, any input dimension) is computed for each. A
negative margin is a counterexample: no input in the box satisfies every hard row there.
Feasibility is a property of the state alone for fixed constraints (MATH.md 6), so ``t = 0``;
moving constraints are sampled over ``[0, t_final]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import UsageError
from ..manifolds.product import ProductManifold
from ..rows import evaluate_rows
from ..tolerances import DEFAULT
from .margin import box_margin, scaled_rows

__all__ = ["ProductFeasibility", "sample_feasibility"]


@dataclass(frozen=True)
class ProductFeasibility:
    """The result of :func:`sample_feasibility`.

    Attributes
    ----------
    drawn
        States sampled.
    samples
        States in the extended safe set that were checked.
    infeasible
        Checked states with a negative margin.
    min_margin
        The smallest margin (input units; ``inf`` when nothing was checked).
    counterexamples
        Up to ``keep`` of the worst states: ``{"t", "q", "v", "margin"}`` with ``q``, ``v``
        mappings body -> its part (stacked per body as :meth:`ProductManifold.split`).
    """

    drawn: int
    samples: int
    infeasible: int
    min_margin: float
    counterexamples: list[dict[str, Any]] = field(default_factory=list)


def sample_feasibility(
    ctrl: Any,
    samples: int,
    *,
    velocity_bound: float,
    position_box: tuple[Any, Any] | None = None,
    input_bound: float | None = None,
    t_final: float = 0.0,
    seed: int = 0,
    keep: int = 5,
    degenerate: float = DEFAULT.degenerate_row,
) -> ProductFeasibility:
    """Sample ``samples`` states of ``ctrl``'s product and check the hard rows' feasibility.

    Parameters
    ----------
    ctrl
        A :class:`~geocbf_spec.controller.Controller` on a product manifold.
    samples
        Number of states drawn (those outside the extended safe set are dropped).
    velocity_bound
        Radius of each body's tangent ball.
    position_box
        ``(lower, upper)`` 3-vectors for the unbounded bodies (R3, SE3 positions); required
        when the product has one.
    input_bound
        ``|u_j| <= input_bound`` when the controller has no input bounds.
    t_final
        Moving constraints: ``t`` is sampled in ``[0, t_final]``.
    seed, keep, degenerate
        Random seed, counterexamples kept, and the row norm below which a row is a point of D.
    """
    man = ctrl.manifold
    if not isinstance(man, ProductManifold):
        raise UsageError(
            f"sample_feasibility: expected a controller on a product manifold, got "
            f"{type(man).__name__} (use geocbf verify for R3, S2 and SO3 specs)"
        )
    if ctrl.bounds is not None:
        lo, hi = (np.asarray(b, dtype=float) for b in ctrl.bounds)
    elif input_bound is not None and input_bound > 0:
        lo, hi = np.full(man.input_dim, -float(input_bound)), np.full(man.input_dim, input_bound)
    else:
        raise UsageError(
            "sample_feasibility: input_bound: expected a positive number (the controller has no "
            "input bounds)"
        )
    rng = np.random.default_rng(seed)
    n = int(samples)
    try:
        q = man.point_from_cube(rng.random((n, man.cube_dim)), position_box)
    except (TypeError, ValueError) as exc:
        raise UsageError(
            f"sample_feasibility: position_box: expected (lower, upper) 3-vectors for the "
            f"unbounded bodies ({exc})"
        ) from None
    v = man.tangent_from_cube(q, rng.random((n, man.dim)), float(velocity_bound))
    cs = ctrl.constraints
    t = rng.uniform(0.0, t_final, n) if (cs.moving and t_final > 0) else np.zeros(n)
    ref = ctrl.reference(t)
    rows = evaluate_rows(man, cs, ctrl.clf, q, v, ref, t)
    inside = np.all(rows.g >= 0.0, axis=-1) & np.all(rows.h >= 0.0, axis=-1)
    idx = np.flatnonzero(inside)
    if idx.size == 0:
        return ProductFeasibility(n, 0, 0, float("inf"))
    a, b, _ = scaled_rows(rows.phi0[idx], rows.phi1[idx], rows.h[idx], cs.mu, degenerate)
    m = box_margin(a, b, lo, hi).margin
    bad = np.flatnonzero(m < 0.0)
    worst = idx[np.argsort(m)[: min(keep, bad.size)]]
    cex = []
    for i in worst:
        qs, vs = man.split(q[i], v[i])
        j = int(np.flatnonzero(idx == i)[0])
        cex.append(
            {
                "t": float(t[i]),
                "q": {k: x.tolist() for k, x in qs.items()},
                "v": {k: x.tolist() for k, x in vs.items()},
                "margin": float(m[j]),
            }
        )
    return ProductFeasibility(n, int(idx.size), int(bad.size), float(m.min()), cex)
