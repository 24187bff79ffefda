"""Constraints on product systems (MATH.md section 9).

* :class:`OnBody` lifts *any* shape block of one body's manifold onto the product, written once:
  it slices the body's configuration, velocity, drift and the body's rows of ``B`` (all input
  columns, so a body that couples its own blocks -- SE3 with a body-frame force -- is handled
  by ``B`` itself) and calls the body shape's own methods. Its rows ``phi0`` therefore have
  zeros in the other bodies' input columns (``B`` is block diagonal across bodies). Nested
  products lift twice: an R3 shape on the position of an SE3 body is
  ``OnBody(product, "sat", OnBody(se3, "position", shape))``.
* :class:`Separation` keeps two bodies' positions apart, ``g = (|p_a - p_b|^2 - d^2) / 2``, in
  the ambient general form (:class:`~geocbf_spec.shapes.base.AmbientShape`): ``G = +-(p_a -
  p_b)`` on the two bodies' position entries, ``Hess g[qd, qd] = |pd_a - pd_b|^2``; ``D = {p_a
  = p_b}``, outside C. A body's position is where its manifold's
  :meth:`~geocbf_spec.manifolds.base.Manifold.position_part` says (a point mass at ``q``, a
  pendulum bob at ``l q``, an SE3 body at its position part).

Neither is in the shape registry yet: a registered shape needs its spec constraint model
(``spec/models.py``), and the product spec is not built yet. Construct them in Python.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import UsageError
from ..manifolds.base import Array, Manifold
from ..manifolds.product import ProductManifold
from .base import (
    SCENE_HALF_WIDTH,
    AmbientShape,
    Picture,
    Shape,
    SingularComponent,
)

__all__ = ["OnBody", "Separation", "separation_pairs"]


def _product(man: Manifold, who: str) -> ProductManifold:
    if not isinstance(man, ProductManifold):
        raise UsageError(
            f"{who}: expected a product manifold (ProductManifold or SE3), got {type(man).__name__}"
        )
    return man


def _home(man: ProductManifold, U: Array) -> Array:
    """Product points from ``U (m, man.cube_dim)`` with unbounded bodies in the scene box."""
    w = SCENE_HALF_WIDTH
    return man.point_from_cube(U, (np.full(3, -w), np.full(3, w)))


class OnBody(Shape):
    """A block of constraints of one body, lifted onto the product.

    Parameters
    ----------
    product
        The product manifold (a :class:`ProductManifold` or :class:`SE3`).
    body
        The body, by name or index.
    inner
        A shape block on that body's manifold (any :class:`Shape`, an :class:`OnBody` of a
        nested product included).
    """

    name = "on_body"

    def __init__(self, product: Manifold, body: int | str, inner: Shape) -> None:
        prod = _product(product, "OnBody")
        if not isinstance(inner, Shape):
            raise UsageError(f"OnBody: inner: expected a Shape, got {type(inner).__name__}")
        self.body = prod.index(body)
        self.body_name = prod.body_names[self.body]
        self.inner = inner
        self.sign = inner.sign
        self.relative_degree = inner.relative_degree  # type: ignore[misc]
        self._frozen = True

    def __setattr__(self, name: str, value: Any) -> None:
        if "_frozen" in self.__dict__:
            raise UsageError(f"OnBody is immutable: cannot set {name!r}")
        object.__setattr__(self, name, value)

    def __repr__(self) -> str:
        return f"OnBody({self.body_name!r}, {self.inner!r})"

    @property
    def size(self) -> int:
        return self.inner.size

    @property
    def moving(self) -> bool:
        return self.inner.moving

    def _body(self, man: Manifold) -> tuple[ProductManifold, Manifold]:
        prod = _product(man, f"OnBody({self.body_name!r})")
        return prod, prod.body_manifolds[self.body]

    def values(self, man: Manifold, t: Any, q: Array) -> Array:
        prod, bm = self._body(man)
        return self.inner.values(bm, t, prod.point_part(q, self.body))

    def rows(
        self, man: Manifold, t: Any, q: Array, xi: Array, a0: Array, B: Array, gamma: Array
    ) -> tuple[Array, Array, Array, Array]:
        prod, bm = self._body(man)
        s = prod.input_slice(self.body)
        # the body's rows of B with every input column: phi0 = B_j^T c has the product's n columns
        return self.inner.rows(
            bm, t, prod.point_part(q, self.body), xi[..., s], a0[..., s], B[..., s, :], gamma
        )

    def singular_components(self, man: Manifold) -> list[SingularComponent]:
        prod, bm = self._body(man)
        j = self.body
        out = []
        for comp in self.inner.singular_components(bm):

            def sample(U: Array, t: Any, comp: SingularComponent = comp) -> Array:
                pts = _home(prod, np.full((np.shape(U)[0], prod.cube_dim), 0.5)).copy()
                pts[..., prod.point_slice(j)] = np.reshape(comp.sample(U, t), (len(pts), -1))
                return pts

            out.append(
                SingularComponent(
                    comp.index,
                    comp.label,
                    comp.codim,
                    comp.in_c,
                    comp.cube_dim,
                    sample,
                    comp.velocity_zero,
                )
            )
        return out

    def singular_distance(self, man: Manifold, t: Any, q: Array) -> Array:
        prod, bm = self._body(man)
        return self.inner.singular_distance(bm, t, prod.point_part(q, self.body))

    def boundary_points(self, man: Manifold, t: Any, index: int, U: Array) -> Array:
        prod, bm = self._body(man)
        U = np.asarray(U, dtype=float)
        pts = _home(prod, U).copy()
        o = sum(m.cube_dim for m in prod.body_manifolds[: self.body])
        bp = self.inner.boundary_points(bm, t, index, U[:, o : o + bm.cube_dim])
        pts[..., prod.point_slice(self.body)] = np.reshape(bp, (len(pts), -1))
        return pts

    def picture(self, man: Manifold, t: float, names: tuple[str, ...]) -> list[Picture]:
        """The body shape's pictures (in the body's plot space)."""
        _, bm = self._body(man)
        return self.inner.picture(bm, t, names)

    def describe(self, index: int) -> str:
        return f"{self.inner.describe(index)} on body {self.body_name!r}"

    def natural_distance(
        self, man: Manifold, t: Any, q: Array, xi: Array | None = None
    ) -> tuple[Array, str]:
        prod, bm = self._body(man)
        xj = None if xi is None else np.asarray(xi)[..., prod.input_slice(self.body)]
        return self.inner.natural_distance(bm, t, prod.point_part(q, self.body), xj)

    def singular_speed_limit(
        self, man: Manifold, component: SingularComponent, gamma: float, mu: float
    ) -> tuple[float, str] | None:
        _, bm = self._body(man)
        for comp in self.inner.singular_components(bm):
            if comp.index == component.index and comp.label == component.label:
                return self.inner.singular_speed_limit(bm, comp, gamma, mu)
        return None


def separation_pairs(man: Manifold, bodies: Any) -> list[tuple[int, int]]:
    """The pairs of body indices a separation names: ``"all"`` (every pair of bodies with a
    position, in body order) or a sequence of pairs ``[a, b]`` (names or indices). A
    :class:`UsageError` names an unknown body, a body without a position, a body paired with
    itself and a pair listed twice."""
    prod = _product(man, "separation")
    with_pos = [j for j in range(prod.size) if prod.body_position(j) is not None]
    if isinstance(bodies, str):
        if bodies != "all":
            raise UsageError(
                f"separation: bodies: expected 'all' or a list of pairs [a, b], got {bodies!r}"
            )
        return list(itertools.combinations(with_pos, 2))
    out: list[tuple[int, int]] = []
    seen: set[frozenset[int]] = set()
    for i, pair in enumerate(bodies):
        if isinstance(pair, str) or not isinstance(pair, Sequence) or len(pair) != 2:
            raise UsageError(f"separation: bodies[{i}]: expected a pair [a, b] of body names")
        a, b = (prod.index(x) for x in pair)
        for x in (a, b):
            if prod.body_position(x) is None:
                raise UsageError(
                    f"separation: bodies[{i}]: body {prod.body_names[x]!r} "
                    f"({prod.body_manifolds[x].name}) has no position; separation needs bodies "
                    "with a position (R3, S2 bob, SE3)"
                )
        if a == b:
            raise UsageError(
                f"separation: bodies[{i}]: body {prod.body_names[a]!r} is paired with itself"
            )
        key = frozenset((a, b))
        if key in seen:
            raise UsageError(
                f"separation: bodies[{i}]: the pair ({prod.body_names[a]!r}, "
                f"{prod.body_names[b]!r}) is listed twice"
            )
        seen.add(key)
        out.append((a, b))
    return out


def _position(prod: ProductManifold, j: int) -> tuple[int, float, bool]:
    pos = prod.body_position(j)
    if pos is None:  # separation_pairs has refused it
        raise UsageError(f"separation: body {prod.body_names[j]!r} has no position")
    return pos


class Separation(AmbientShape):
    """``k`` separations ``g_i = (|p_a - p_b|^2 - d_i^2) / 2 >= 0`` between body positions.

    Parameters
    ----------
    product
        The product manifold.
    pairs
        ``[(a, b), ...]`` body pairs (names or indices; see :func:`separation_pairs`) or
        ``"all"``.
    distance
        ``(k,)`` (or one) separation distances ``d_i > 0`` (metres).
    """

    name = "separation"

    def __init__(self, product: Manifold, pairs: Any, distance: Any) -> None:
        prod = _product(product, "Separation")
        pr = separation_pairs(prod, pairs)
        k = len(pr)
        d = np.array(np.broadcast_to(np.asarray(distance, dtype=float), (k,)))
        if not (np.isfinite(d).all() and (d > 0).all()):
            raise UsageError(f"separation: distance: expected positive numbers, got {d.tolist()}")
        pos = [(_position(prod, a), _position(prod, b)) for a, b in pr]
        self.pairs = tuple(pr)
        self.body_names = tuple((prod.body_names[a], prod.body_names[b]) for a, b in pr)
        self.offsets: Any = np.array([[a[0], b[0]] for a, b in pos], dtype=np.intp).reshape(k, 2)
        self.scales: Any = np.array([[a[1], b[1]] for a, b in pos], dtype=np.float64).reshape(k, 2)
        self.free: Any = np.array([[a[2], b[2]] for a, b in pos], dtype=np.bool_).reshape(k, 2)
        self.distance = d
        self.sign = np.ones(k)
        self.P = int(prod.point_shape[0])
        for a in (self.offsets, self.scales, self.free, self.distance, self.sign):
            a.setflags(write=False)

    @property
    def size(self) -> int:
        return len(self.pairs)

    def _positions(self, x: Array) -> tuple[Array, Array]:
        """``(p_a, p_b)`` of every pair, ``(*S, k, 3)``, of a flat ambient vector ``x``."""
        x = np.asarray(x, dtype=float)
        r = np.arange(3)
        pa = x[..., self.offsets[:, 0, None] + r] * self.scales[:, 0, None]
        pb = x[..., self.offsets[:, 1, None] + r] * self.scales[:, 1, None]
        return pa, pb

    def ambient(self, t: Any, q: Array) -> tuple[Array, Array, Array, Array, Array]:
        pa, pb = self._positions(q)
        diff = pa - pb
        g = 0.5 * ((diff * diff).sum(-1) - self.distance**2)
        S = g.shape[:-1]
        k = self.size
        G = np.zeros((*S, k, self.P))
        r = np.arange(3)
        rows = np.arange(k)[:, None]
        G[..., rows, self.offsets[:, 0, None] + r] += self.scales[:, 0, None] * diff
        G[..., rows, self.offsets[:, 1, None] + r] -= self.scales[:, 1, None] * diff
        zero = np.zeros_like(g)
        return g, zero, zero, G, np.zeros_like(G)

    def hessian(self, t: Any, q: Array, qd: Array) -> Array:
        va, vb = self._positions(qd)
        dv = va - vb
        return (dv * dv).sum(-1)

    def singular_components(self, man: Manifold) -> list[SingularComponent]:
        """``D = {p_a = p_b}`` of each pair (outside C), sampled where one of the two bodies'
        positions is free (a point mass or SE3 body: it is put on the other's position); a pair
        of two pendulum bobs is not sampled (its D is not listed)."""
        prod = _product(man, "separation")
        out = []
        for i in range(self.size):
            if not self.free[i].any():
                continue
            mover = 1 if self.free[i, 1] else 0

            def sample(U: Array, t: Any, i: int = i, mover: int = mover) -> Array:
                pts = _home(prod, np.asarray(U, dtype=float)).copy()
                pa, pb = self._positions(pts)
                other = pa[:, i] if mover == 1 else pb[:, i]
                o = self.offsets[i, mover]
                pts[:, o : o + 3] = other / self.scales[i, mover]
                return pts

            out.append(SingularComponent(i, "coincident", 3, False, prod.cube_dim, sample))
        return out

    def singular_distance(self, man: Manifold, t: Any, q: Array) -> Array:
        pa, pb = self._positions(q)
        # the product-metric distance to {p_a = p_b} for two point masses: |p_a - p_b| / sqrt 2
        return np.linalg.norm(pa - pb, axis=-1) / np.sqrt((self.scales**2).sum(-1))

    def boundary_points(self, man: Manifold, t: Any, index: int, U: Array) -> Array:
        prod = _product(man, "separation")
        pts = _home(prod, np.asarray(U, dtype=float)).copy()
        i = index
        if not self.free[i].any():
            return pts  # two bobs: any configurations (the boundary is not parametrised here)
        mover = 1 if self.free[i, 1] else 0
        pa, pb = self._positions(pts)
        fixed = pa[:, i] if mover == 1 else pb[:, i]
        moving = pb[:, i] if mover == 1 else pa[:, i]
        dvec = moving - fixed
        n = np.linalg.norm(dvec, axis=-1, keepdims=True)
        unit = np.where(n > 0, dvec / np.where(n > 0, n, 1.0), np.array([1.0, 0.0, 0.0]))
        o = self.offsets[i, mover]
        pts[:, o : o + 3] = (fixed + self.distance[i] * unit) / self.scales[i, mover]
        return pts

    def picture(self, man: Manifold, t: float, names: tuple[str, ...]) -> list[Picture]:
        """Nothing to draw in one body's space (a pairwise distance panel is the picture)."""
        return [Picture("none", names[i], "outside", float(t)) for i in range(self.size)]

    def describe(self, index: int) -> str:
        a, b = self.body_names[index]
        return f"separation of bodies {a!r} and {b!r} by {float(self.distance[index]):.4g} m"

    def natural_distance(
        self, man: Manifold, t: Any, q: Array, xi: Array | None = None
    ) -> tuple[Array, str]:
        pa, pb = self._positions(q)
        return np.linalg.norm(pa - pb, axis=-1) - self.distance, "m"
