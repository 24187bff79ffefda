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

from collections.abc import Sequence
from typing import Any

import numpy as np

from .errors import UsageError
from .manifolds.base import Array, Manifold
from .manifolds.product import ProductManifold, block_diag
from .reference import ReferenceTrajectory
from .rows import ConstraintSet, Reference, ShapeBlock
from .shapes.base import Shape
from .tolerances import DEFAULT

__all__ = [
    "block_weight",
    "build_product",
    "constraint_set",
    "product_input_bounds",
    "product_reference",
    "stack_bounds",
]


def product_reference(man: ProductManifold, refs: Any) -> ReferenceTrajectory:
    """The stacked reference of the bodies' references (a mapping ``body -> reference`` or a
    sequence in body order). A body that is itself a product (SE3) takes a
    :class:`ReferenceTrajectory` of its own, or a pair / mapping of its parts' references
    (``(position, attitude)``)."""
    parts: list[ReferenceTrajectory] = []
    for j, r in enumerate(man.by_body(refs, "reference")):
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
    # the family carries the bodies' references: the compiled product step reads each body's
    return ReferenceTrajectory("product", fn, varying, ("product", tuple(parts)))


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
        *(_body_box(man.body_manifolds[j], b) for j, b in enumerate(man.by_body(bounds, "bounds"))),
        strict=True,
    )
    return np.concatenate(los), np.concatenate(his)


def block_weight(man: ProductManifold, weights: Any) -> Array:
    """The block-diagonal QP weight ``H`` of per-body weights (each a positive number, a
    diagonal list or a square matrix of the body's input dimension)."""
    blocks = []
    for j, w in enumerate(man.by_body(weights, "H")):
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


# ---------------------------------------------------------------------------------- the spec form
def build_product(spec: Any, kind: str | None = None) -> tuple[Any, Array, Array]:
    """``(controller, q0, v0)`` of a validated :class:`~geocbf_spec.spec.product.ProductSpec`.

    The bodies' manifolds come from the manifold registry: a simple manifold's entry or a
    composite body's (:class:`~geocbf_spec.manifolds.registry.BodyEntry`, e.g. SE3, whose
    reference is one family per part and whose initial state its ``initial_parts`` forms);
    each body constraint is built by its shape's registry entry on the body's manifold (a
    composite body's part factor) and lifted with
    :class:`~geocbf_spec.shapes.product.OnBody`; ``separation`` becomes
    :class:`~geocbf_spec.shapes.product.Separation`. The initial state is checked to be
    on the manifold and in the interior of the safe set (Prop. 2 (i)) and the CLF positive
    (``c1 > 0``); a :class:`~geocbf_spec.errors.SpecError` names the key path otherwise.
    ``kind`` overrides ``controller.kind`` (one of ``CONTROLLER_KINDS``).
    """
    from .controller import Controller
    from .errors import SpecError
    from .manifolds.registry import entry as manifold_entry
    from .manifolds.registry import find_body_entry
    from .reference import make_reference
    from .rows import CLFParams, evaluate_rows
    from .shapes import shape_entry
    from .shapes.product import OnBody, Separation
    from .spec.product import ProductSystem, SeparationConstraint, constraint_part

    integrator = spec.simulation.integrator

    def make_body(b: Any) -> Manifold:
        composite = find_body_entry(b.manifold)
        if composite is not None:
            return composite.build(b, integrator)
        return manifold_entry(b.manifold).build(b, integrator)

    def ref_of(bm: Manifold, r: Any) -> ReferenceTrajectory:
        composite = find_body_entry(bm)
        if composite is not None:  # one reference family per part
            assert isinstance(bm, ProductManifold)
            return product_reference(
                bm, tuple(make_reference(getattr(r, p)) for p in composite.part_names)
            )
        return make_reference(r, input_dim=bm.input_dim)

    def state_of(bm: Manifold, init: Any) -> tuple[Array, Array]:
        composite = find_body_entry(bm)
        if composite is not None:
            assert isinstance(bm, ProductManifold)
            points, vels = composite.initial_parts(init)
            q, v = bm.stack(points, vels)
            return q, v
        return (
            np.asarray(init.q, dtype=float).reshape(-1),
            np.asarray(init.v, dtype=float),
        )

    product = isinstance(spec.system, ProductSystem)
    if product:
        bodies = list(spec.system.bodies)
        man: ProductManifold = ProductManifold([(b.name, make_body(b)) for b in bodies])
        ref = product_reference(
            man,
            {
                b.name: ref_of(man.body_manifolds[j], spec.reference[b.name])
                for j, b in enumerate(bodies)
            },
        )
        parts = [
            state_of(man.body_manifolds[j], spec.initial[b.name]) for j, b in enumerate(bodies)
        ]
        q0, v0 = man.join_vels([p[0] for p in parts]), man.join_vels([p[1] for p in parts])
    else:
        alone = make_body(spec.system)
        assert isinstance(alone, ProductManifold)
        man = alone
        ref = ref_of(alone, spec.reference)
        q0, v0 = state_of(alone, spec.initial)

    items: list[tuple[Sequence[str], Shape, Any, Any]] = []
    for c in spec.constraints:
        if isinstance(c, SeparationConstraint):
            pairs = c.bodies if c.bodies == "all" else [tuple(p) for p in c.bodies]
            sep = Separation(man, pairs, c.distance)
            nm = (
                [str(c.name)]
                if sep.size == 1
                else [f"{c.name}[{a},{b}]" for a, b in sep.body_names]
            )
            items.append((nm, sep, c.gamma, c.mu))
            continue
        inner = c.constraint
        j = man.index(c.body) if product else None
        bm = man.body_manifolds[j] if j is not None else man
        target: Manifold = bm
        part = None
        composite = find_body_entry(bm)
        if composite is not None:
            assert isinstance(bm, ProductManifold)
            part = constraint_part(c, composite.parts)
            target = bm.body_manifolds[bm.index(str(part))]
            assert target.name == composite.part_manifold(str(part))
        block: Shape = shape_entry(inner.shape).build(target, [inner], make_reference)
        if part is not None:
            block = OnBody(bm, str(part), block)
        if j is not None:
            block = OnBody(man, j, block)
        items.append(([str(inner.name)], block, inner.gamma or 0.0, inner.mu))
    cs = constraint_set(items)

    qp = spec.qp
    H: Any = None
    if isinstance(qp.H, dict):
        H = block_weight(man, {k: qp.H[k] for k in man.body_names})
    elif qp.H != "identity":
        H = float(qp.H) * np.eye(man.input_dim)
    bounds = None
    if qp.input_bounds is not None:
        ib = qp.input_bounds

        def box(bb: Any, n: int) -> tuple[Array, Array]:
            if bb.max_abs is not None:
                return np.full(n, -bb.max_abs), np.full(n, bb.max_abs)
            return np.asarray(bb.lower, dtype=float), np.asarray(bb.upper, dtype=float)

        if product:
            per = ib if isinstance(ib, dict) else {k: ib for k in man.body_names}
            bounds = stack_bounds(
                man,
                {
                    k: box(per[k], man.body_manifolds[j].input_dim)
                    for j, k in enumerate(man.body_names)
                },
            )
        else:
            bounds = box(ib, man.input_dim)

    clf = CLFParams(float(spec.clf.alpha), float(spec.clf.eps), float(spec.clf.eta))
    lam_min = float(np.linalg.eigvalsh(man.M)[0])
    if not clf.c1(lam_min) > 0:
        raise SpecError(
            f"clf: the CLF is not positive definite: c1 = {clf.c1(lam_min):.6g} <= 0 with alpha "
            f"= {clf.alpha:g}, eps = {clf.eps:g}, lambda_min(M) = {lam_min:.6g}; increase alpha "
            "or decrease eps",
            path="clf",
        )
    res = float(man.residual(q0, v0))
    if not res <= max(DEFAULT.unit_vector, DEFAULT.tangent, DEFAULT.rotation):
        raise SpecError(
            f"initial: expected a state on the product (every body on its manifold, tangent "
            f"velocities), got residual {res:.3g}",
            path="initial",
        )
    if cs.size:
        rows = evaluate_rows(man, cs, clf, q0, v0, ref(0.0), 0.0)
        for i, name in enumerate(cs.names):
            g, h = float(rows.g[i]), float(rows.h[i])
            if not (g >= 0 and h > 0):
                raise SpecError(
                    f"constraints: initial state is not in the interior of the safe set of "
                    f"{name!r}: g = {g:.6g}, h = {h:.6g} (need g >= 0 and h > 0, Prop. 2 (i)); "
                    "move the initial state or change the constraint",
                    path="constraints",
                )
    ctrl = Controller(
        man,
        cs,
        clf,
        ref,
        kind=spec.controller.kind if kind is None else kind,
        kp=spec.controller.kp,
        kd=spec.controller.kd,
        H=H,
        lam=qp.lambda_,
        bounds=bounds,
        fallback=qp.fallback,
        backend=qp.backend,
    )
    return ctrl, q0, v0


def product_input_bounds(spec: Any) -> tuple[Array, Array] | None:
    """The stacked ``(u_min, u_max)`` of a ProductSpec's ``qp.input_bounds`` (body order), or
    None; the box :func:`build_product` gives the controller."""
    if spec.qp.input_bounds is None:
        return None
    bounds = build_product(spec)[0].bounds
    return None if bounds is None else (np.asarray(bounds[0]), np.asarray(bounds[1]))
