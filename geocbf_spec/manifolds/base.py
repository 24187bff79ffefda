"""The manifold protocol: the small set of primitives the generic CLF/CBF construction needs.

Conventions (MATH.md section 1). A configuration ``q`` has shape ``(..., *point_shape)``
(``(3,)`` on R3 and S2, ``(3, 3)`` on SO3); a velocity ``xi`` is a 3-vector in the manifold's
velocity coordinates (``qdot`` on R3/S2 -- embedded on S2 -- and the body rate ``W`` on SO3).
Every primitive broadcasts over leading batch axes, so one state is simply a batch of size 1 and
the constraint rows are evaluated for all ``l`` constraints at once by broadcasting ``q[..., None]``
against the ``l`` centres.

A *reference* ``(p, xi_p, a_p)`` is given in its own representation: on R3 ``(q_d, v_d, a_d)``,
on S2 ``(q_d, v_d, a_d)`` embedded, on SO3 ``(R_d, W_d, Wdot_d)``. Constraint centres are fixed
references (``xi_p = 0``).

The primitives satisfy, for every trajectory ``q(t)`` with velocity ``xi`` and every reference
trajectory ``p(t)`` (checked by the contract tests in ``tests/test_manifold_contract.py``):

* ``d/dt psi(q, p) = error(q, p) . (xi - transport(q, p, xi_p))``   (compatibility)
* ``d/dt error(q, p) = error_rate(q, xi, p, xi_p)``
* ``d/dt transport(q, p, xi_p) = transport_rate(q, xi, p, xi_p, a_p)``
* ``d/dt xi = drift(q, xi) + input_matrix(q) @ u``
* ``input_matrix(q) @ input_pinv(q)`` is the identity on the tangent space.

The constraint shapes' general form (MATH.md section 8) adds three primitives between the
velocity coordinates and the *ambient* space (R^3 on R3/S2, R^{3x3} on SO3): the ambient velocity
``qd = ambient_velocity(q, xi)``, its u-free rate ``ambient_drift(q, xi, a0)`` (so that
``d/dt qd = ambient_drift(q, xi, a0) + ambient_velocity(q, B u)`` along ``xi' = a0 + B u``), and
the covector ``c = covector(q, G)`` of an ambient gradient ``G`` (``<G, qd> = c . xi``, the
Frobenius product on SO3).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

__all__ = ["Array", "Manifold", "cross", "dot", "matvec"]

# Batched kernels. np.vecdot/np.matvec (numpy >= 2.2) are gufuncs: a few times cheaper than
# sum(a * b) or matmul with expand_dims on the tiny arrays of the single-state control path.
dot = np.vecdot
"""Batched dot product over the last axis."""
matvec = np.matvec
"""Batched ``A @ x`` for ``A (..., 3, 3)`` and ``x (..., 3)``."""

_I1 = np.array([1, 2, 0])
_I2 = np.array([2, 0, 1])


def cross(a: Array, b: Array) -> Array:
    """Batched cross product over the last axis (3x cheaper than ``np.cross`` on small arrays)."""
    if a.ndim == 1 and b.ndim == 1:
        # one state (the control loop): Python floats beat seven tiny numpy calls by 6x
        a0, a1, a2 = a.tolist()
        b0, b1, b2 = b.tolist()
        return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    return a[..., _I1] * b[..., _I2] - a[..., _I2] * b[..., _I1]


def stack_last(xs: Sequence[Array]) -> Array:
    """``np.stack(xs, axis=-1)`` for equally shaped arrays (~10x cheaper on 0-d inputs)."""
    out = np.array(xs)
    return out if out.ndim == 1 else np.moveaxis(out, 0, -1)


class Manifold(ABC):
    """A configuration manifold with a fully actuated simple mechanical system on it.

    Subclasses hold the physical parameters (mass, inertia, gravity) and implement the primitives.
    Instances are immutable after construction.
    """

    name: ClassVar[str]
    point_shape: ClassVar[tuple[int, ...]]
    dim: ClassVar[int]
    """Dimension of the manifold (2 for S2, 3 otherwise)."""
    input_dim: ClassVar[int]
    """Number ``n`` of inputs and of velocity coordinates (``u``, ``xi`` and ``a0`` are
    ``(..., n)``, ``B`` is ``(..., n, n)``). No default: every manifold declares it."""

    M: Array
    """Metric in velocity coordinates, ``<<a, b>> = a @ M @ b`` (constant, SPD)."""
    M_inv: Array

    # ------------------------------------------------------------------ geometry
    @abstractmethod
    def psi(self, q: Array, p: Array) -> Array:
        """Configuration error function ``Psi(q, p) >= 0`` (zero iff ``q = p``); shape ``(...)``."""

    @abstractmethod
    def error(self, q: Array, p: Array) -> Array:
        """Differential ``e_q`` of ``Psi(., p)`` at ``q`` in velocity coordinates, ``(..., 3)``."""

    @abstractmethod
    def error_rate(self, q: Array, xi: Array, p: Array, xi_p: Array) -> Array:
        """Total time derivative of ``error(q, p)``.

        ``q`` moves with velocity ``xi`` and ``p`` with ``xi_p``.
        """

    @abstractmethod
    def transport(self, q: Array, p: Array, xi_p: Array) -> Array:
        """Transport ``T(q, p) xi_p`` of the reference velocity to ``q``'s velocity coordinates."""

    @abstractmethod
    def transport_rate(self, q: Array, xi: Array, p: Array, xi_p: Array, a_p: Array) -> Array:
        """Total time derivative of ``transport(q, p, xi_p)``."""

    # ------------------------------------------------------------------ dynamics
    @abstractmethod
    def drift(self, q: Array, xi: Array) -> Array:
        """``a0(q, xi)``: the u-free part of ``d xi / dt``; ``(..., 3)``."""

    @abstractmethod
    def input_matrix(self, q: Array) -> Array:
        """``B(q)``: ``d xi / dt = a0 + B u``; ``(..., 3, 3)``."""

    @abstractmethod
    def input_pinv(self, q: Array) -> Array:
        """A right inverse of ``B(q)`` on the tangent space (``B @ B_pinv = I`` there)."""

    # ------------------------------------------------------------------ ambient form (MATH.md 8)
    @abstractmethod
    def ambient_velocity(self, q: Array, xi: Array) -> Array:
        """``qd = d/dt q`` in the ambient space, ``(..., *point_shape)`` (linear in ``xi``)."""

    @abstractmethod
    def ambient_drift(self, q: Array, xi: Array, a0: Array) -> Array:
        """The u-free part of ``d/dt qd`` when ``xi' = a0 + B u``, ``(..., *point_shape)``; the
        u part is ``ambient_velocity(q, B u)``."""

    @abstractmethod
    def covector(self, q: Array, G: Array) -> Array:
        """``c`` (``(..., n)``) with ``<G, ambient_velocity(q, xi)> = c . xi`` for every ``xi``;
        ``G`` is an ambient gradient ``(..., *point_shape)`` (Frobenius product on SO3)."""

    # ------------------------------------------------------------------ membership and maps
    @abstractmethod
    def residual(self, q: Array, xi: Array) -> Array:
        """Distance-like residual of ``(q, xi)`` from the tangent bundle (0 on it); ``(...)``."""

    @abstractmethod
    def project(self, q: Array, xi: Array) -> tuple[Array, Array]:
        """Closest state on the tangent bundle (re-projection after an integration step)."""

    @abstractmethod
    def retract(self, q: Array, dq: Array) -> Array:
        """Exponential map / retraction: the point reached from ``q`` along ``dq`` (time 1)."""

    @abstractmethod
    def distance(self, q1: Array, q2: Array) -> Array:
        """Geodesic distance (R3: Euclidean; S2: great-circle angle; SO3: rotation angle)."""

    @abstractmethod
    def pairwise_sq_distance(self, q1: Array, q2: Array) -> Array:
        """``distance(q1[i], q2[j])**2`` for all pairs, ``(n1, n2)``, through one matrix product
        (for covering radii over large sample sets)."""

    @abstractmethod
    def tangent_project(self, q: Array, xi: Array) -> Array:
        """Orthogonal projection of a 3-vector onto the velocity space at ``q``."""

    # ------------------------------------------------------------------ sampling
    cube_dim: ClassVar[int]
    """Number of unit-cube coordinates :meth:`point_from_cube` consumes."""

    @abstractmethod
    def point_from_cube(self, U: Array, box: tuple[Array, Array] | None = None) -> Array:
        """Measure-preserving map ``[0, 1)^cube_dim -> manifold``: uniform U gives uniform points
        (Haar on SO3, area on S2, the ``box`` on R3). Low-discrepancy U stay low-discrepancy."""

    @abstractmethod
    def tangent_basis(self, q: Array) -> Array:
        """``(..., dim, 3)`` orthonormal basis of the velocity space at ``q`` (rows)."""

    def tangent_from_cube(self, q: Array, U: Array, radius: float) -> Array:
        """Map ``U in [0, 1)^dim`` to velocities uniform in the tangent ball ``|xi| <= radius``."""
        d = self.dim
        r = radius * U[..., 0] ** (1.0 / d)
        if d == 2:
            ang = 2.0 * np.pi * U[..., 1]
            c = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
        else:
            z = 2.0 * U[..., 1] - 1.0
            ang = 2.0 * np.pi * U[..., 2]
            s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
            c = np.stack([s * np.cos(ang), s * np.sin(ang), z], axis=-1)
        return r[..., None] * np.einsum("...k,...kj->...j", c, self.tangent_basis(q))

    def random_point(
        self, rng: np.random.Generator, n: int, box: tuple[Array, Array] | None = None
    ) -> Array:
        """``n`` points uniform on the manifold (Haar on SO3); R3 needs a ``box`` (lower, upper)."""
        return self.point_from_cube(rng.random((n, self.cube_dim)), box)

    def random_tangent(self, rng: np.random.Generator, q: Array, radius: float) -> Array:
        """Velocities uniform in the tangent ball ``|xi| <= radius`` at each point of ``q``."""
        return self.tangent_from_cube(q, rng.random((q.shape[0], self.dim)), radius)

    @abstractmethod
    def critical_points(self, p: Array, U: Array) -> Array:
        """Points of ``{q : error(q, p) = 0}`` (the singular set of a constraint centred at
        ``p``), parametrised by ``U in [0, 1)^k``: R3 ``{p}``, S2 ``{p, -p}``, SO3 ``{p}`` and
        the sheet ``{p exp(pi hat(a))}``. Returns ``(n, *point_shape)`` for ``U`` of shape
        ``(n, 3)`` (coordinates a manifold does not need are ignored)."""

    # ------------------------------------------------------------------ integration form
    @abstractmethod
    def to_flow(self, q: Array, xi: Array) -> tuple[Array, Array]:
        """State ``(q, xi)`` -> the form that is integrated (MATH.md section 5)."""

    @abstractmethod
    def from_flow(self, x: Array, y: Array) -> tuple[Array, Array]:
        """Inverse of :meth:`to_flow`."""

    @abstractmethod
    def flow(self, x: Array, y: Array, a: Array) -> tuple[Array, Array]:
        """Time derivative of the integrated form, given the acceleration ``a = d xi/dt``.

        ``dy`` is an ordinary derivative; ``dx`` is in the coordinates of :meth:`flow_update`
        (the ordinary derivative for vector-space forms, the body rate on SO3).
        """

    def flow_update(self, x: Array, dx: Array) -> Array:
        """``x`` moved by the increment ``dx`` (``x + dx``; a group action on Lie groups)."""
        return x + dx

    def flow_dexpinv(self, theta: Array, k: Array) -> Array:
        """Inverse differential of :meth:`flow_update` at increment ``theta`` applied to ``k``
        (identity for vector-space forms; the RKMK correction on Lie groups)."""
        return k

    @abstractmethod
    def flow_residual(self, x: Array, y: Array) -> Array:
        """Manifold error of the integrated form (MATH.md section 5); ``(...)``."""

    # ------------------------------------------------------------------ position (products)
    def position_part(self) -> tuple[int, float, bool] | None:
        """Where the body's position in R^3 is in its ambient point (MATH.md 9, ``separation``):
        ``(offset, scale, free)`` with position ``= scale * x[..., offset:offset + 3]`` of the
        flattened ambient point ``x``, ``free`` when those entries may be set independently (a
        point mass; not a pendulum bob on its sphere); None: the body has no position (SO3)."""
        return None

    # ------------------------------------------------------------------ helpers
    def metric_norm2(self, xi: Array) -> Array:
        """``<<xi, xi>>`` (the M-norm squared)."""
        return dot(xi, matvec(self.M, xi))

    @property
    def lambda_min(self) -> float:
        """Smallest eigenvalue of the metric (CLF positivity, MATH.md section 2)."""
        return float(np.linalg.eigvalsh(self.M)[0])
