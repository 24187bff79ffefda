"""Product systems (MATH.md section 9): ``Q = Q_1 x ... x Q_k``, one controller for all bodies.

:class:`ProductManifold` composes its bodies' primitives; every primitive of the product is the
stacked (or summed) body primitive, written once here:

* a configuration is the concatenation of the bodies' configurations, each *flattened* (an SO3
  part is its 9 entries, row-major): ``point_shape = (sum_j prod(point_shape_j),)``; the
  ambient space of the product is the same flat vector space, so the ambient primitives
  (``ambient_velocity``, ``ambient_drift``, ``covector``) of MATH.md 8 stack too;
* velocities, accelerations and inputs stack in body order: ``input_dim = sum_j n_j`` (an
  instance value on a product);
* ``psi`` sums, ``error``/``transport``/their rates stack; ``M`` and ``B`` are block diagonal
  (except where a body couples its own blocks: :class:`SE3`), so the CLF of the product is
  ``sum_j V_j`` with one CLF row and one delta;
* the integrated form is each body's own (structure-preserving per body: S2 as ``(q, w)``, SO3
  on R's entries or by RKMK4), flattened and stacked the same way.

:class:`SE3` is ``R3 x SO3`` (a rigid body in space: position, attitude; world velocity, body
rate; force, torque) with the coupling of ``force_frame: body`` (``B``'s force block ``R/m``)
written once, in :meth:`SE3.input_matrix` / :meth:`SE3.input_pinv`.

States per body by name: :meth:`ProductManifold.stack` takes a mapping ``body -> q_j`` (an SE3
entry is the pair ``(position (3,), attitude (3, 3))``) and returns the stacked vector;
:meth:`ProductManifold.split` does the inverse.

:class:`SE3` is registered as a composite body (:class:`~geocbf_spec.manifolds.registry.BodyEntry`,
``"SE3"``: parts ``position`` (R3) and ``attitude`` (SO3), built from a spec body, its initial
state and its body frames); the product itself is assembled from its bodies by
:func:`geocbf_spec.products.build_product`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from ..errors import UsageError
from .base import Array, Manifold
from .r3 import R3
from .registry import BodyEntry, register_body
from .so3 import SO3

__all__ = ["SE3", "SE3_ENTRY", "ProductManifold", "block_diag"]


def block_diag(blocks: Sequence[Array]) -> Array:
    """The block-diagonal matrix of square ``blocks`` (``(n_j, n_j)`` each)."""
    n = sum(int(b.shape[-1]) for b in blocks)
    out = np.zeros((n, n))
    o = 0
    for b in blocks:
        k = int(b.shape[-1])
        out[o : o + k, o : o + k] = b
        o += k
    return out


def _split_last(x: Array, sizes: Sequence[int]) -> list[Array]:
    out, o = [], 0
    for k in sizes:
        out.append(x[..., o : o + k])
        o += k
    return out


class ProductManifold(Manifold):
    """The product of named bodies, each a :class:`Manifold` (a product or SE3 included).

    Parameters
    ----------
    bodies
        ``[(name, manifold), ...]`` in body order (names unique, non-empty text).

    Attributes
    ----------
    body_names, body_manifolds
        The bodies, in order.
    point_sizes, input_sizes
        Flattened configuration size and input dimension of each body.
    """

    name: ClassVar[str] = "product"
    dim: int  # type: ignore[misc]  # instance values on a product
    input_dim: int  # type: ignore[misc]
    point_shape: tuple[int, ...]  # type: ignore[misc]
    cube_dim: int  # type: ignore[misc]

    def __init__(self, bodies: Sequence[tuple[str, Manifold]]) -> None:
        if isinstance(bodies, Mapping):
            bodies = list(bodies.items())
        pairs = list(bodies)
        if not pairs:
            raise UsageError("ProductManifold: bodies: expected at least one (name, manifold)")
        names: list[str] = []
        mans: list[Manifold] = []
        for i, pair in enumerate(pairs):
            if not (isinstance(pair, tuple | list) and len(pair) == 2):
                raise UsageError(
                    f"ProductManifold: bodies[{i}]: expected a pair (name, manifold), got "
                    f"{type(pair).__name__}"
                )
            nm, man = pair
            if not isinstance(nm, str) or not nm:
                raise UsageError(f"ProductManifold: bodies[{i}]: the name must be non-empty text")
            if nm in names:
                raise UsageError(
                    f"ProductManifold: bodies[{i}]: name {nm!r} is given twice; body names must "
                    "be unique"
                )
            if not isinstance(man, Manifold):
                raise UsageError(
                    f"ProductManifold: bodies[{i}] ({nm!r}): expected a Manifold, got "
                    f"{type(man).__name__}"
                )
            names.append(nm)
            mans.append(man)
        self.body_names: tuple[str, ...] = tuple(names)
        self.body_manifolds: tuple[Manifold, ...] = tuple(mans)
        self.point_sizes = tuple(math.prod(m.point_shape) for m in mans)
        self.input_sizes = tuple(int(m.input_dim) for m in mans)
        self.point_shape = (sum(self.point_sizes),)
        self.input_dim = sum(self.input_sizes)
        self.dim = sum(int(m.dim) for m in mans)
        self.cube_dim = sum(int(m.cube_dim) for m in mans)
        self._dims = tuple(int(m.dim) for m in mans)
        self._cubes = tuple(int(m.cube_dim) for m in mans)
        self.point_offsets = tuple(int(x) for x in np.cumsum((0, *self.point_sizes))[:-1])
        self.input_offsets = tuple(int(x) for x in np.cumsum((0, *self.input_sizes))[:-1])
        self.M = block_diag([m.M for m in mans])
        self.M_inv = block_diag([m.M_inv for m in mans])
        for A in (self.M, self.M_inv):
            A.setflags(write=False)
        # sizes of each body's flow-form increment (RKMK on SO3 moves R by a 3-vector)
        self._flow_sizes = tuple(self._probe_flow_size(m) for m in mans)

    @staticmethod
    def _probe_flow_size(man: Manifold) -> int:
        q = man.point_from_cube(np.full((1, man.cube_dim), 0.5), (np.zeros(3), np.ones(3)))
        x, y = man.to_flow(q, np.zeros((1, man.input_dim)))
        dx, _ = man.flow(x, y, np.zeros((1, man.input_dim)))
        return int(np.prod(np.shape(dx)[1:]))

    def __repr__(self) -> str:
        inner = ", ".join(
            f"{n}: {m.name}" for n, m in zip(self.body_names, self.body_manifolds, strict=True)
        )
        return f"{type(self).__name__}({inner})"

    # ------------------------------------------------------------------ parts
    @property
    def size(self) -> int:
        """Number of bodies ``k``."""
        return len(self.body_manifolds)

    def index(self, body: int | str) -> int:
        """The position of a body given by name or index (a :class:`UsageError` otherwise)."""
        if isinstance(body, str):
            if body in self.body_names:
                return self.body_names.index(body)
            raise UsageError(f"unknown body {body!r}: expected one of {', '.join(self.body_names)}")
        if isinstance(body, int | np.integer) and 0 <= int(body) < self.size:
            return int(body)
        raise UsageError(f"body index {body!r} out of range 0..{self.size - 1}")

    def point_slice(self, j: int) -> slice:
        """Body ``j``'s entries in a (flat) configuration or ambient vector."""
        o = self.point_offsets[j]
        return slice(o, o + self.point_sizes[j])

    def input_slice(self, j: int) -> slice:
        """Body ``j``'s entries in a velocity, acceleration or input vector."""
        o = self.input_offsets[j]
        return slice(o, o + self.input_sizes[j])

    def point_part(self, q: Array, j: int) -> Array:
        """Body ``j``'s configuration ``(*S, *point_shape_j)`` of a product point ``(*S, P)``."""
        q = np.asarray(q)
        return q[..., self.point_slice(j)].reshape(
            (*q.shape[:-1], *self.body_manifolds[j].point_shape)
        )

    def point_parts(self, q: Array) -> list[Array]:
        """Every body's configuration (:meth:`point_part`)."""
        return [self.point_part(q, j) for j in range(self.size)]

    def vel_parts(self, x: Array) -> list[Array]:
        """Every body's part of a velocity-coordinate vector ``(*S, n)``."""
        return _split_last(np.asarray(x), self.input_sizes)

    def join_points(self, parts: Sequence[Array]) -> Array:
        """Concatenate body configurations (or ambient vectors) into product points."""
        flat = []
        for man, p in zip(self.body_manifolds, parts, strict=True):
            p = np.asarray(p, dtype=float)
            nd = len(man.point_shape)
            flat.append(p if nd == 1 else p.reshape((*p.shape[: p.ndim - nd], -1)))
        return self.join_vels(flat)

    @staticmethod
    def join_vels(parts: Sequence[Array]) -> Array:
        """Concatenate body velocity-coordinate vectors (batch axes broadcast)."""
        arrs = [np.asarray(p, dtype=float) for p in parts]
        lead = arrs[0].shape[:-1]
        if all(a.shape[:-1] == lead for a in arrs):
            return np.concatenate(arrs, axis=-1)
        S = np.broadcast_shapes(*(a.shape[:-1] for a in arrs))
        return np.concatenate([np.broadcast_to(a, (*S, a.shape[-1])) for a in arrs], axis=-1)

    # ------------------------------------------------------------------ states by name
    def pack_point(self, j: int, value: Any) -> Array:
        """Body ``j``'s configuration, flattened (an SE3 entry may be ``(position, attitude)``)."""
        man = self.body_manifolds[j]
        if isinstance(man, ProductManifold) and isinstance(value, tuple | list):
            if len(value) == man.size and not np.isscalar(value[0]):
                return man.join_points([man.pack_point(i, v) for i, v in enumerate(value)])
        return np.asarray(value, dtype=float).reshape(
            (*np.shape(value)[: np.ndim(value) - len(man.point_shape)], -1)
        )

    def pack_vel(self, j: int, value: Any) -> Array:
        """Body ``j``'s velocity (an SE3 entry may be ``(velocity, omega)``)."""
        man = self.body_manifolds[j]
        if isinstance(man, ProductManifold) and isinstance(value, tuple | list):
            if len(value) == man.size and not np.isscalar(value[0]):
                return man.join_vels([man.pack_vel(i, v) for i, v in enumerate(value)])
        return np.asarray(value, dtype=float)

    def by_body(self, x: Any, what: str) -> list[Any]:
        """``x`` (a mapping ``body -> value``, or a sequence in body order) as a list in body
        order; a UsageError names unknown and missing bodies or a wrong count."""
        if isinstance(x, Mapping):
            extra = [k for k in x if k not in self.body_names]
            missing = [n for n in self.body_names if n not in x]
            if extra or missing:
                raise UsageError(
                    f"{what}: expected one entry per body ({', '.join(self.body_names)}); "
                    f"unknown {extra or 'none'}, missing {missing or 'none'}"
                )
            return [x[n] for n in self.body_names]
        seq = list(x)
        if len(seq) != self.size:
            raise UsageError(f"{what}: expected {self.size} entries (one per body), got {len(seq)}")
        return seq

    def stack(self, q: Any, v: Any = None) -> Any:
        """Stacked state from per-body values: ``q`` a mapping ``body -> q_j`` (or a sequence in
        body order), ``v`` likewise (optional). An SE3 body's entries may be the pairs
        ``(position, attitude)`` / ``(velocity, omega)``. Returns ``q`` or ``(q, v)``."""

        qs = self.join_points([self.pack_point(j, x) for j, x in enumerate(self.by_body(q, "q"))])
        if v is None:
            return qs
        vs = self.join_vels([self.pack_vel(j, x) for j, x in enumerate(self.by_body(v, "v"))])
        return qs, vs

    def split(self, q: Array, v: Array | None = None) -> Any:
        """Per-body ``{name: q_j}`` (and ``{name: v_j}``) of a stacked state."""
        qd = dict(zip(self.body_names, self.point_parts(q), strict=True))
        if v is None:
            return qd
        return qd, dict(zip(self.body_names, self.vel_parts(v), strict=True))

    # ------------------------------------------------------------------ geometry
    def _map_q(self, f: str, q: Array, *rest: Sequence[Array]) -> list[Any]:
        qs = self.point_parts(q)
        return [
            getattr(m, f)(qs[j], *(r[j] for r in rest)) for j, m in enumerate(self.body_manifolds)
        ]

    def psi(self, q: Array, p: Array) -> Array:
        return np.sum(self._map_q("psi", q, self.point_parts(p)), axis=0)

    def error(self, q: Array, p: Array) -> Array:
        return self.join_vels(self._map_q("error", q, self.point_parts(p)))

    def error_rate(self, q: Array, xi: Array, p: Array, xi_p: Array) -> Array:
        return self.join_vels(
            self._map_q(
                "error_rate", q, self.vel_parts(xi), self.point_parts(p), self.vel_parts(xi_p)
            )
        )

    def transport(self, q: Array, p: Array, xi_p: Array) -> Array:
        return self.join_vels(
            self._map_q("transport", q, self.point_parts(p), self.vel_parts(xi_p))
        )

    def transport_rate(self, q: Array, xi: Array, p: Array, xi_p: Array, a_p: Array) -> Array:
        return self.join_vels(
            self._map_q(
                "transport_rate",
                q,
                self.vel_parts(xi),
                self.point_parts(p),
                self.vel_parts(xi_p),
                self.vel_parts(a_p),
            )
        )

    # ------------------------------------------------------------------ dynamics
    def drift(self, q: Array, xi: Array) -> Array:
        return self.join_vels(self._map_q("drift", q, self.vel_parts(xi)))

    def _block(self, f: str, q: Array) -> Array:
        mats = self._map_q(f, q)
        S = np.shape(q)[:-1]
        out = np.zeros((*S, self.input_dim, self.input_dim))
        for j, A in enumerate(mats):
            s = self.input_slice(j)
            out[..., s, s] = A
        return out

    def input_matrix(self, q: Array) -> Array:
        return self._block("input_matrix", q)

    def input_pinv(self, q: Array) -> Array:
        return self._block("input_pinv", q)

    # ------------------------------------------------------------------ ambient form
    def ambient_velocity(self, q: Array, xi: Array) -> Array:
        return self.join_points(self._map_q("ambient_velocity", q, self.vel_parts(xi)))

    def ambient_drift(self, q: Array, xi: Array, a0: Array) -> Array:
        return self.join_points(
            self._map_q("ambient_drift", q, self.vel_parts(xi), self.vel_parts(a0))
        )

    def covector(self, q: Array, G: Array) -> Array:
        return self.join_vels(self._map_q("covector", q, self.point_parts(G)))

    # ------------------------------------------------------------------ membership and maps
    def residual(self, q: Array, xi: Array) -> Array:
        r = self._map_q("residual", q, self.vel_parts(xi))
        return np.maximum.reduce([np.asarray(x, dtype=float) for x in r])

    def project(self, q: Array, xi: Array) -> tuple[Array, Array]:
        pairs = self._map_q("project", q, self.vel_parts(xi))
        return self.join_points([a for a, _ in pairs]), self.join_vels([b for _, b in pairs])

    def retract(self, q: Array, dq: Array) -> Array:
        return self.join_points(self._map_q("retract", q, self.vel_parts(dq)))

    def distance(self, q1: Array, q2: Array) -> Array:
        d = self._map_q("distance", q1, self.point_parts(q2))
        return np.sqrt(sum(np.asarray(x) ** 2 for x in d))

    def pairwise_sq_distance(self, q1: Array, q2: Array) -> Array:
        p2 = self.point_parts(q2)
        return sum(  # type: ignore[return-value]
            m.pairwise_sq_distance(self.point_part(q1, j), p2[j])
            for j, m in enumerate(self.body_manifolds)
        )

    def tangent_project(self, q: Array, xi: Array) -> Array:
        return self.join_vels(self._map_q("tangent_project", q, self.vel_parts(xi)))

    # ------------------------------------------------------------------ sampling
    def _box(self, box: Any, j: int) -> Any:
        if box is None:
            return None
        if isinstance(box, Mapping):
            return box.get(self.body_names[j])
        if len(box) == 2 and np.ndim(box[0]) == 1 and np.shape(box[0])[0] == 3:
            return box  # one (lower, upper) for every unbounded body
        return box[j]

    def point_from_cube(self, U: Array, box: Any = None) -> Array:
        """Product of the bodies' maps; ``box`` is None, one ``(lower, upper)`` for every
        unbounded body, a sequence of per-body boxes (None for compact bodies) or a mapping
        ``body -> box``."""
        Us = _split_last(np.asarray(U), self._cubes)
        return self.join_points(
            [m.point_from_cube(Us[j], self._box(box, j)) for j, m in enumerate(self.body_manifolds)]
        )

    def tangent_basis(self, q: Array) -> Array:
        bases = self._map_q("tangent_basis", q)
        S = np.shape(q)[:-1]
        out = np.zeros((*S, self.dim, self.input_dim))
        r = 0
        for j, E in enumerate(bases):
            d = self._dims[j]
            out[..., r : r + d, self.input_slice(j)] = E
            r += d
        return out

    def tangent_from_cube(self, q: Array, U: Array, radius: float) -> Array:
        """Per body: velocities uniform in the body's tangent ball ``|xi_j| <= radius`` (the
        product of the bodies' balls; ``U`` splits by the bodies' dimensions)."""
        Us = _split_last(np.asarray(U), self._dims)
        return self.join_vels(
            [
                m.tangent_from_cube(self.point_part(q, j), Us[j], radius)
                for j, m in enumerate(self.body_manifolds)
            ]
        )

    def random_tangent(self, rng: np.random.Generator, q: Array, radius: float) -> Array:
        """Per-body tangent balls of ``radius`` (see :meth:`tangent_from_cube`)."""
        return self.tangent_from_cube(q, rng.random((q.shape[0], self.dim)), radius)

    def critical_points(self, p: Array, U: Array) -> Array:
        """The product of the bodies' critical sets of ``p`` (``U (m, 3)`` used by every body)."""
        return self.join_points(
            [
                m.critical_points(pj, U)
                for m, pj in zip(self.body_manifolds, self.point_parts(p), strict=True)
            ]
        )

    # ------------------------------------------------------------------ integration form
    def to_flow(self, q: Array, xi: Array) -> tuple[Array, Array]:
        pairs = self._map_q("to_flow", q, self.vel_parts(xi))
        return self.join_points([a for a, _ in pairs]), self.join_vels([b for _, b in pairs])

    def _flow_x(self, x: Array) -> list[Array]:
        return self.point_parts(x)  # the flow x of every built-in body has its point's shape

    def from_flow(self, x: Array, y: Array) -> tuple[Array, Array]:
        xs, ys = self._flow_x(x), self.vel_parts(y)
        pairs = [m.from_flow(xs[j], ys[j]) for j, m in enumerate(self.body_manifolds)]
        return self.join_points([a for a, _ in pairs]), self.join_vels([b for _, b in pairs])

    def flow(self, x: Array, y: Array, a: Array) -> tuple[Array, Array]:
        xs, ys, As = self._flow_x(x), self.vel_parts(y), self.vel_parts(a)
        dxs, dys = [], []
        for j, m in enumerate(self.body_manifolds):
            dx, dy = m.flow(xs[j], ys[j], As[j])
            dxs.append(np.reshape(dx, (*np.shape(ys[j])[:-1], -1)))  # flattened per body
            dys.append(dy)
        return self.join_vels(dxs), self.join_vels(dys)

    def flow_update(self, x: Array, dx: Array) -> Array:
        xs, dxs = self._flow_x(x), _split_last(np.asarray(dx), self._flow_sizes)
        out = []
        for j, m in enumerate(self.body_manifolds):
            d = dxs[j]
            if self._flow_sizes[j] == self.point_sizes[j]:
                d = d.reshape(xs[j].shape)  # an increment of the point's own entries
            out.append(m.flow_update(xs[j], d))  # else a group increment (RKMK on SO3)
        return self.join_points(out)

    def flow_dexpinv(self, theta: Array, k: Array) -> Array:
        ths = _split_last(np.asarray(theta), self._flow_sizes)
        ks = _split_last(np.asarray(k), self._flow_sizes)
        return self.join_vels(
            [m.flow_dexpinv(ths[j], ks[j]) for j, m in enumerate(self.body_manifolds)]
        )

    def flow_residual(self, x: Array, y: Array) -> Array:
        xs, ys = self._flow_x(x), self.vel_parts(y)
        r = [m.flow_residual(xs[j], ys[j]) for j, m in enumerate(self.body_manifolds)]
        return np.maximum.reduce([np.asarray(v, dtype=float) for v in r])

    # ------------------------------------------------------------------ positions
    def position_part(self) -> tuple[int, float, bool] | None:
        """A product has no single position (its bodies do: :meth:`body_position`)."""
        return None

    def body_position(self, j: int) -> tuple[int, float, bool] | None:
        """Body ``j``'s position in R^3 within the product's flat ambient vector:
        ``(offset, scale, free)`` (position ``= scale * x[offset:offset + 3]``), or None."""
        part = self.body_manifolds[j].position_part()
        if part is None:
            return None
        off, scale, free = part
        return self.point_offsets[j] + off, scale, free


class SE3(ProductManifold):
    """A rigid body in space: ``R3 x SO3`` (position, attitude) with mass ``m`` and inertia ``J``.

    Velocity coordinates ``(v, W)``: the world-frame velocity and the body rate; the input is
    ``(f, tau)``: a force and a body torque. With ``force_frame="world"`` ``B = blockdiag(I/m,
    J^-1)``; with ``"body"`` the force is in the body frame, ``qdd = R f / m + g_vec``, so the
    force block of ``B`` is ``R / m`` (and ``B^+``'s is ``m R^T``: ``u_ff``'s force part is
    ``m R^T (a_d - g_vec)``, MATH.md 9).

    Parameters
    ----------
    mass, inertia
        ``m > 0`` and ``J`` (SPD 3x3 or its diagonal).
    force_frame
        ``"world"`` or ``"body"``.
    gravity
        The gravity vector ``g_vec`` acting on the position (default 0).
    lie_group_flow
        Integrate the attitude by RKMK4 (as :class:`SO3`).
    """

    name: ClassVar[str] = "SE3"
    FORCE_FRAMES: ClassVar[tuple[str, ...]] = ("world", "body")

    def __init__(
        self,
        mass: float,
        inertia: ArrayLike,
        force_frame: str = "world",
        gravity: ArrayLike = (0.0, 0.0, 0.0),
        *,
        lie_group_flow: bool = False,
    ) -> None:
        if force_frame not in self.FORCE_FRAMES:
            raise UsageError(f"SE3: force_frame: expected 'world' or 'body', got {force_frame!r}")
        self.force_frame = force_frame
        self.mass = float(mass)
        self.position = R3(mass, gravity)
        self.attitude = SO3(inertia, lie_group_flow=lie_group_flow)
        super().__init__([("position", self.position), ("attitude", self.attitude)])

    def __repr__(self) -> str:
        return f"SE3(mass={self.mass:g}, force_frame={self.force_frame!r})"

    def _force_block(self, q: Array, scale_by_mass: bool) -> Array | None:
        if self.force_frame == "world":
            return None
        R = self.point_part(q, 1)
        # B's force block is R/m; B^+'s is m R^T
        return R / self.mass if not scale_by_mass else self.mass * np.swapaxes(R, -1, -2)

    def input_matrix(self, q: Array) -> Array:
        out = super().input_matrix(q)
        blk = self._force_block(q, False)
        if blk is not None:
            out[..., 0:3, 0:3] = blk
        return out

    def input_pinv(self, q: Array) -> Array:
        out = super().input_pinv(q)
        blk = self._force_block(q, True)
        if blk is not None:
            out[..., 0:3, 0:3] = blk
        return out

    def position_part(self) -> tuple[int, float, bool] | None:
        return 0, 1.0, True


def _se3_build(body: Any, integrator: str) -> SE3:
    return SE3(
        body.mass,
        np.asarray(body.inertia, dtype=float),
        body.force_frame,
        body.gravity,
        lie_group_flow=integrator == "rkmk4",
    )


def _se3_initial(init: Any) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    return (init.position, init.attitude), (init.velocity, init.omega)


def _se3_frames(man: Any, q: Array) -> Array:
    return np.asarray(man.point_part(np.asarray(q, dtype=float), man.index("attitude")))


SE3_ENTRY = register_body(
    BodyEntry(
        name=SE3.name,
        cls=SE3,
        parts=(("position", R3.name), ("attitude", SO3.name)),
        build=_se3_build,
        initial_parts=_se3_initial,
        frames=_se3_frames,
        position="position",
        spec_module="geocbf_spec.spec.se3",
    )
)
"""The registry entry of SE3 (a rigid body: position in R3, attitude in SO3)."""
