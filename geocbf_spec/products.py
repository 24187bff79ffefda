"""Assembling a controller for a product system in Python (MATH.md section 9).

The spec form of products (SPEC.md "Product systems") is not built yet; these helpers give the
same pieces from Python, and :class:`~geocbf_spec.controller.Controller` does the rest (it is
generic in the input dimension ``n``; on a product it runs the numpy path, see
``Controller.fast_reason``)::

    import numpy as np
    from geocbf_spec.controller import Controller
    from geocbf_spec.manifolds import R3
    from geocbf_spec.manifolds.product import SE3, ProductManifold
    from geocbf_spec.products import constraint_set, product_reference, stack_bounds
    from geocbf_spec.reference import constant_reference
    from geocbf_spec.rows import CLFParams
    from geocbf_spec.shapes.product import Separation

    man = ProductManifold([("a", R3(1.0)), ("b", R3(1.0))])
    ref = product_reference(man, {"a": constant_reference([1, 0, 0], 3),
                                  "b": constant_reference([-1, 0, 0], 3)})
    cs = constraint_set([(["apart"], Separation(man, "all", 0.5), 2.0, 10.0)])
    ctrl = Controller(man, cs, CLFParams(4.0, 1.0, 1.0), ref,
                      bounds=stack_bounds(man, {"a": 5.0, "b": 5.0}))
    q, v = man.stack({"a": [-1, 0, 0], "b": [1, 0.01, 0]}, {"a": [0, 0, 0], "b": [0, 0, 0]})
    res = ctrl.step(0.0, q, v)          # res.u is the stacked (n,) input, body order

States: ``Controller.step``/``evaluate`` take the *stacked* ``q`` ``(P,)`` and ``v`` ``(n,)``;
:meth:`ProductManifold.stack <geocbf_spec.manifolds.product.ProductManifold.stack>` builds them
from per-body mappings (an SE3 entry is ``(position, attitude)`` / ``(velocity, omega)``), and
:meth:`~geocbf_spec.manifolds.product.ProductManifold.split` goes back.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .errors import UsageError
from .manifolds.base import Array, Manifold
from .manifolds.product import ProductManifold, block_diag
from .reference import ReferenceTrajectory
from .rows import ConstraintSet, Reference, ShapeBlock
from .shapes.base import Shape

__all__ = [
    "block_weight",
    "constraint_set",
    "product_reference",
    "stack_bounds",
]


def _by_body(man: ProductManifold, x: Any, what: str) -> list[Any]:
    if isinstance(x, Mapping):
        extra = [k for k in x if k not in man.body_names]
        missing = [n for n in man.body_names if n not in x]
        if extra or missing:
            raise UsageError(
                f"{what}: expected one entry per body ({', '.join(man.body_names)}); unknown "
                f"{extra or 'none'}, missing {missing or 'none'}"
            )
        return [x[n] for n in man.body_names]
    seq = list(x)
    if len(seq) != man.size:
        raise UsageError(f"{what}: expected {man.size} entries (one per body), got {len(seq)}")
    return seq


def product_reference(man: ProductManifold, refs: Any) -> ReferenceTrajectory:
    """The stacked reference of the bodies' references (a mapping ``body -> reference`` or a
    sequence in body order). A body that is itself a product (SE3) takes a
    :class:`ReferenceTrajectory` of its own, or a pair / mapping of its parts' references
    (``(position, attitude)``)."""
    parts: list[ReferenceTrajectory] = []
    for j, r in enumerate(_by_body(man, refs, "reference")):
        bm = man.body_manifolds[j]
        if isinstance(r, ReferenceTrajectory):
            parts.append(r)
        elif isinstance(bm, ProductManifold):
            parts.append(product_reference(bm, r))
        else:
            raise UsageError(
                f"reference[{man.body_names[j]!r}]: expected a ReferenceTrajectory, got "
                f"{type(r).__name__}"
            )

    def fn(t: Array) -> tuple[Array, Array, Array]:
        rs = [p(t) for p in parts]
        return (
            man.join_points([r.p for r in rs]),
            man.join_vels([r.xi for r in rs]),
            man.join_vels([r.a for r in rs]),
        )

    varying = any(p.time_varying for p in parts)
    return ReferenceTrajectory("product", fn, varying, None)


def constraint_set(items: Sequence[tuple[Sequence[str], Shape, Any, Any]]) -> ConstraintSet:
    """A :class:`ConstraintSet` of shape blocks ``[(names, block, gamma, mu), ...]`` in order
    (``gamma``, ``mu``: a number or one per constraint of the block; ``gamma`` is 0 for a
    relative-degree-1 block)."""
    names: list[str] = []
    sign: list[Array] = []
    gam: list[Array] = []
    mus: list[Array] = []
    blocks: list[ShapeBlock] = []
    for i, (nm, shp, g, m) in enumerate(items):
        k = shp.size
        nm = list(nm)
        if len(nm) != k:
            raise UsageError(f"constraint_set: items[{i}]: {len(nm)} names for {k} constraints")
        idx = np.arange(len(names), len(names) + k)
        names += nm
        sign.append(np.asarray(shp.sign, dtype=float))
        g = 0.0 if shp.relative_degree == 1 else g
        gam.append(np.broadcast_to(np.asarray(g, dtype=float), (k,)))
        mus.append(np.broadcast_to(np.asarray(m, dtype=float), (k,)))
        blocks.append(ShapeBlock(shp, idx))
    cat = (lambda a: np.concatenate(a)) if blocks else (lambda a: np.zeros(0))
    return ConstraintSet(
        tuple(names), sign=cat(sign), gamma=cat(gam), mu=cat(mus), blocks=tuple(blocks)
    )


def _body_box(man: Manifold, b: Any) -> tuple[Array, Array]:
    n = man.input_dim
    if isinstance(b, tuple | list) and len(b) == 2 and np.ndim(b[0]) == 1:
        lo, hi = (np.asarray(x, dtype=float).reshape(n) for x in b)
        return lo, hi
    a = np.asarray(b, dtype=float)
    a = np.broadcast_to(a, (n,))
    return -a, a.copy()


def stack_bounds(man: ProductManifold, bounds: Any) -> tuple[Array, Array]:
    """``(u_min, u_max)`` of the stacked input from per-body bounds: each a ``max_abs`` number,
    a per-component ``max_abs`` vector or a pair ``(lower, upper)`` of the body's inputs."""
    los, his = zip(
        *(
            _body_box(man.body_manifolds[j], b)
            for j, b in enumerate(_by_body(man, bounds, "bounds"))
        ),
        strict=True,
    )
    return np.concatenate(los), np.concatenate(his)


def block_weight(man: ProductManifold, weights: Any) -> Array:
    """The block-diagonal QP weight ``H`` of per-body weights (each a positive number, a
    diagonal list or a square matrix of the body's input dimension)."""
    blocks = []
    for j, w in enumerate(_by_body(man, weights, "H")):
        n = man.body_manifolds[j].input_dim
        a = np.asarray(w, dtype=float)
        blocks.append(a * np.eye(n) if a.ndim == 0 else (np.diag(a) if a.ndim == 1 else a))
    return block_diag(blocks)


def reference_sample(man: ProductManifold, samples: Sequence[Reference]) -> Reference:
    """One stacked :class:`Reference` of per-body samples (body order)."""
    return Reference(
        man.join_points([r.p for r in samples]),
        man.join_vels([r.xi for r in samples]),
        man.join_vels([r.a for r in samples]),
    )
