"""R^3: a point mass ``m qddot = u + m g_vec`` (MATH.md section 3, R3)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from .base import Array, Manifold, dot
from .registry import ManifoldEntry, RotationAction, register, world_point, world_weight


class R3(Manifold):
    """Point mass in R^3 with metric ``m I`` and a constant gravity vector.

    Parameters
    ----------
    mass
        Mass ``m > 0``.
    gravity
        Gravity acceleration vector ``g_vec`` (default zero).
    """

    name: ClassVar[str] = "R3"
    point_shape: ClassVar[tuple[int, ...]] = (3,)
    dim: ClassVar[int] = 3
    input_dim: ClassVar[int] = 3

    def __init__(self, mass: float, gravity: ArrayLike = (0.0, 0.0, 0.0)) -> None:
        self.mass = float(mass)
        self.gravity = np.asarray(gravity, dtype=float).reshape(3)
        self.M = self.mass * np.eye(3)
        self.M_inv = np.eye(3) / self.mass
        self._B = np.eye(3) / self.mass
        self._Bp = self.mass * np.eye(3)

    def psi(self, q: Array, p: Array) -> Array:
        d = q - p
        return 0.5 * dot(d, d)

    def error(self, q: Array, p: Array) -> Array:
        return q - p

    def error_rate(self, q: Array, xi: Array, p: Array, xi_p: Array) -> Array:
        return xi - xi_p

    def transport(self, q: Array, p: Array, xi_p: Array) -> Array:
        return np.broadcast_to(xi_p, np.broadcast_shapes(np.shape(q), np.shape(xi_p)))

    def transport_rate(self, q: Array, xi: Array, p: Array, xi_p: Array, a_p: Array) -> Array:
        return np.broadcast_to(a_p, np.broadcast_shapes(np.shape(q), np.shape(a_p)))

    def drift(self, q: Array, xi: Array) -> Array:
        return np.broadcast_to(self.gravity, np.shape(xi))

    def input_matrix(self, q: Array) -> Array:
        return np.broadcast_to(self._B, (*np.shape(q)[:-1], 3, 3))

    def input_pinv(self, q: Array) -> Array:
        return np.broadcast_to(self._Bp, (*np.shape(q)[:-1], 3, 3))

    def ambient_velocity(self, q: Array, xi: Array) -> Array:
        return xi

    def ambient_drift(self, q: Array, xi: Array, a0: Array) -> Array:
        return a0

    def covector(self, q: Array, G: Array) -> Array:
        return G

    def residual(self, q: Array, xi: Array) -> Array:
        ok = np.isfinite(q).all(axis=-1) & np.isfinite(xi).all(axis=-1)
        return np.where(ok, 0.0, np.inf)

    def project(self, q: Array, xi: Array) -> tuple[Array, Array]:
        return q, xi

    def retract(self, q: Array, dq: Array) -> Array:
        return q + dq

    def distance(self, q1: Array, q2: Array) -> Array:
        return np.linalg.norm(q1 - q2, axis=-1)

    def pairwise_sq_distance(self, q1: Array, q2: Array) -> Array:
        d2 = (q1 * q1).sum(-1)[:, None] + (q2 * q2).sum(-1)[None, :] - 2.0 * q1 @ q2.T
        return np.maximum(d2, 0.0)

    def tangent_project(self, q: Array, xi: Array) -> Array:
        return xi

    cube_dim: ClassVar[int] = 3

    def point_from_cube(self, U: Array, box: tuple[Array, Array] | None = None) -> Array:
        if box is None:
            raise ValueError("R3 sampling needs a box (lower, upper): R^3 is unbounded")
        lo, hi = (np.asarray(b, dtype=float) for b in box)
        return lo + (hi - lo) * U[..., :3]

    def tangent_basis(self, q: Array) -> Array:
        return np.broadcast_to(np.eye(3), (*np.shape(q)[:-1], 3, 3))

    def critical_points(self, p: Array, U: Array) -> Array:
        return np.broadcast_to(p, (U.shape[0], 3)).copy()

    def position_part(self) -> tuple[int, float, bool] | None:
        return 0, 1.0, True  # the point mass is at q

    def to_flow(self, q: Array, xi: Array) -> tuple[Array, Array]:
        return q, xi

    def from_flow(self, x: Array, y: Array) -> tuple[Array, Array]:
        return x, y

    def flow(self, x: Array, y: Array, a: Array) -> tuple[Array, Array]:
        return y, a

    def flow_residual(self, x: Array, y: Array) -> Array:
        return self.residual(x, y)


# ---------------------------------------------------------------------------------- registration
def _build(system: Any, integrator: str) -> R3:
    return R3(system.mass, system.gravity)


def _line(man: Manifold, q0: Array, q1: Array, s: float) -> Array:
    return q0 + s * (q1 - q0)


def _special_points(centers: Array) -> list[Array]:
    return [np.zeros(3), *(c.copy() for c in centers)]


def _plot_motion(ax: Any, draw: Any, cons: Sequence[Any], runs: Sequence[Any]) -> None:
    # the trajectories (o start, s end) and the reference; the constraints' pictures are drawn
    # by geocbf_spec.plots from their shapes (``cons`` is not used here)
    for r in runs:
        ax.plot(*r.q.T, color=draw.color(r.controller), label=draw.literal(r.controller))
        if len(r.q):
            ax.plot(*r.q[:1].T, "ko", ms=4)
            ax.plot(*r.q[-1:].T, "ks", ms=4)
    qr = runs[0].q_ref if runs else np.zeros((0, 3))
    if len(qr) and np.allclose(qr, qr[0]):  # a constant goal: a marker, not a 0-length line
        ax.plot(*qr[:1].T, "k*", ms=12, label="goal (constant reference)")
    elif len(qr):
        ax.plot(*qr.T, "k--", lw=1, label="reference")


ROTATION = RotationAction(
    body_frame=False,
    fixes_e3=lambda man, bounded: False,  # gravity is a vector parameter: it rotates too
    manifold=lambda man, Qw, Qb: R3(man.mass, Qw @ man.gravity),
    point=world_point,
    velocity=world_point,
    weight=world_weight,
)


def _unit_from_cube(U: Array) -> Array:
    """Uniform directions on the unit sphere from ``U (m, 2)`` (Archimedes)."""
    z = 2.0 * U[..., 0] - 1.0
    ang = 2.0 * np.pi * U[..., 1]
    s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.stack([s * np.cos(ang), s * np.sin(ang), z], axis=-1)


def _annulus(c: Array, r_lo: float, r_hi: float, U: Array) -> Array:
    # the spherical shell: r^3 uniform in [r_lo^3, r_hi^3], the direction uniform
    r = np.cbrt(r_lo**3 + (r_hi**3 - r_lo**3) * U[..., 0])
    return np.asarray(c) + r[..., None] * _unit_from_cube(U[..., 1:3])


ENTRY = register(
    ManifoldEntry(
        name=R3.name,
        cls=R3,
        build=_build,
        metric_lambda_min=lambda system: float(system.mass),
        point_form="vector",
        unit_points=False,
        tangent_velocity=False,
        level_form="radius",
        level_max=math.inf,
        level_radius=lambda b: float(np.sqrt(2.0 * b)),
        constraint_word="ball",
        reference_kinds=("constant", "sines"),
        compact=False,
        sampling_note="",
        singular_components=(("centre", 3),),
        clf_codim=3,
        singular_distance=lambda theta: theta,
        rotation_action=ROTATION,
        geodesic=_line,
        special_points=_special_points,
        plot_motion=_plot_motion,
        annulus_from_cube=_annulus,
        annulus_measure=lambda r_lo, r_hi: 4.0 / 3.0 * math.pi * (r_hi**3 - r_lo**3),
        input_unit="N",
    )
)
