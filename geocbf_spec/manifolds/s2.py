"""S^2: the spherical pendulum ``qdot = w x q``, ``wdot = q x (F/(m l) - (g/l) e3)``.

See MATH.md section 3, S2.

States are embedded: ``q`` a unit 3-vector, ``xi = qdot`` with ``q . xi = 0``. The metric is the
dot product (non-dimensionalised, as in the paper). The tangency constraint lives in the dynamics:
``drift`` contains the centripetal term ``-|v|^2 q`` and ``B = P(q)/(m l)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from .base import Array, Manifold, cross, dot
from .registry import ManifoldEntry, RotationAction, register, world_point, world_weight

_E3 = np.array([0.0, 0.0, 1.0])
_I3 = np.eye(3)


def _proj(q: Array) -> Array:
    """``P(q) = I - q q^T`` batched."""
    return _I3 - q[..., :, None] * q[..., None, :]


class S2(Manifold):
    """Spherical pendulum of mass ``m``, length ``l`` under gravity ``g`` along ``-e3``.

    Parameters
    ----------
    mass, length
        Positive mass and rod length.
    gravity
        Gravity magnitude ``g >= 0`` (acting along ``-e3``).
    """

    name: ClassVar[str] = "S2"
    point_shape: ClassVar[tuple[int, ...]] = (3,)
    dim: ClassVar[int] = 2
    input_dim: ClassVar[int] = 3

    def __init__(self, mass: float, length: float, gravity: float = 9.81) -> None:
        self.mass = float(mass)
        self.length = float(length)
        self.gravity = float(gravity)
        self.M = np.eye(3)
        self.M_inv = np.eye(3)
        self._ml = self.mass * self.length

    def psi(self, q: Array, p: Array) -> Array:
        return 1.0 - dot(q, p)

    def error(self, q: Array, p: Array) -> Array:
        return dot(q, p)[..., None] * q - p

    def error_rate(self, q: Array, xi: Array, p: Array, xi_p: Array) -> Array:
        return (dot(xi, p) + dot(q, xi_p))[..., None] * q + dot(q, p)[..., None] * xi - xi_p

    def transport(self, q: Array, p: Array, xi_p: Array) -> Array:
        w_p = cross(p, xi_p)
        return cross(w_p, q)

    def transport_rate(self, q: Array, xi: Array, p: Array, xi_p: Array, a_p: Array) -> Array:
        w_p = cross(p, xi_p)
        wdot_p = cross(p, a_p)
        return cross(wdot_p, q) + cross(w_p, xi)

    def drift(self, q: Array, xi: Array) -> Array:
        # a0 = -|v|^2 q - (g/l) P(q) e3
        gl = self.gravity / self.length
        return -dot(xi, xi)[..., None] * q - gl * (_E3 - q[..., 2:3] * q)

    def input_matrix(self, q: Array) -> Array:
        return _proj(q) / self._ml

    def input_pinv(self, q: Array) -> Array:
        return _proj(q) * self._ml

    # embedded: the ambient velocity is v itself (a0 already holds the centripetal term)
    def ambient_velocity(self, q: Array, xi: Array) -> Array:
        return xi

    def ambient_drift(self, q: Array, xi: Array, a0: Array) -> Array:
        return a0

    def covector(self, q: Array, G: Array) -> Array:
        return G

    def residual(self, q: Array, xi: Array) -> Array:
        r = np.maximum(np.abs(np.linalg.norm(q, axis=-1) - 1.0), np.abs(dot(q, xi)))
        return np.where(np.isfinite(r), r, np.inf)

    def project(self, q: Array, xi: Array) -> tuple[Array, Array]:
        qn = q / np.linalg.norm(q, axis=-1, keepdims=True)
        return qn, xi - dot(qn, xi)[..., None] * qn

    def retract(self, q: Array, dq: Array) -> Array:
        th = np.linalg.norm(dq, axis=-1, keepdims=True)
        small = th < 1e-8
        ths = np.where(small, 1.0, th)
        sinc = np.where(small, 1.0 - th * th / 6.0, np.sin(ths) / ths)
        return np.cos(th) * q + sinc * dq

    def distance(self, q1: Array, q2: Array) -> Array:
        return np.arctan2(np.linalg.norm(cross(q1, q2), axis=-1), dot(q1, q2))

    def pairwise_sq_distance(self, q1: Array, q2: Array) -> Array:
        return np.arccos(np.clip(q1 @ q2.T, -1.0, 1.0)) ** 2

    def tangent_project(self, q: Array, xi: Array) -> Array:
        return xi - dot(q, xi)[..., None] * q

    cube_dim: ClassVar[int] = 2

    def point_from_cube(self, U: Array, box: tuple[Array, Array] | None = None) -> Array:
        # Archimedes: z uniform in [-1, 1] and longitude uniform give the area measure.
        z = 2.0 * U[..., 0] - 1.0
        ang = 2.0 * np.pi * U[..., 1]
        s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
        return np.stack([s * np.cos(ang), s * np.sin(ang), z], axis=-1)

    def tangent_basis(self, q: Array) -> Array:
        # Any orthonormal frame of the tangent plane; e1 is chosen away from q.
        ref = np.where((np.abs(q[..., 0]) > 0.9)[..., None], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])
        e1 = ref - dot(ref, q)[..., None] * q
        e1 = e1 / np.linalg.norm(e1, axis=-1, keepdims=True)
        return np.stack([e1, cross(q, e1)], axis=-2)

    def critical_points(self, p: Array, U: Array) -> Array:
        sign = np.where(U[..., 0] < 0.5, 1.0, -1.0)
        return sign[..., None] * p

    def position_part(self) -> tuple[int, float, bool] | None:
        return 0, self.length, False  # the bob is at l q (pivot at the origin)

    # Integrated form (q, w), w = q x v: |q| and q.w are invariants of this ODE.
    def to_flow(self, q: Array, xi: Array) -> tuple[Array, Array]:
        return q, cross(q, xi)

    def from_flow(self, x: Array, y: Array) -> tuple[Array, Array]:
        return x, cross(y, x)

    def flow(self, x: Array, y: Array, a: Array) -> tuple[Array, Array]:
        # qdot = w x q, wdot = q x a (v x v = 0).
        return cross(y, x), cross(x, a)

    def flow_residual(self, x: Array, y: Array) -> Array:
        return np.maximum(np.abs(np.linalg.norm(x, axis=-1) - 1.0), np.abs(dot(x, y)))


# ---------------------------------------------------------------------------------- registration
def _build(system: Any, integrator: str) -> S2:
    return S2(system.mass, system.length, system.gravity)


def _great_circle(man: Manifold, q0: Array, q1: Array, s: float) -> Array:
    w = q1 - dot(q0, q1) * q0
    nw = float(np.linalg.norm(w))
    if nw < 1e-12:
        w, nw = man.tangent_basis(q0)[0], 1.0
    return man.retract(q0, s * float(man.distance(q0, q1)) * w / nw)


def _special_points(centers: Array) -> list[Array]:
    pts = [sgn * np.eye(3)[k] for k in range(3) for sgn in (1.0, -1.0)]
    for c in centers:
        pts.extend([c.copy(), -c])
    return pts


def _plot_motion(ax: Any, draw: Any, cons: Sequence[Any], runs: Sequence[Any]) -> None:
    # the path on the unit sphere (o start, s end) and the reference; the constraints' pictures
    # are drawn by geocbf_spec.plots from their shapes (``cons`` is not used here)
    draw.sphere_wire(ax, np.zeros(3), 1.0, "gray")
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


def _fold(theta: Array) -> Array:
    # the centre and its antipode: x -> -x maps one onto the other
    return np.minimum(theta, np.pi - theta)


ROTATION = RotationAction(
    body_frame=False,
    # gravity acts along -e3 (not a parameter that rotates); with input bounds only the
    # signed permutations fixing e3 keep the problem's box (as before the registry)
    fixes_e3=lambda man, bounded: man.gravity != 0.0 or bounded,
    manifold=lambda man, Qw, Qb: man,
    point=world_point,
    velocity=world_point,
    weight=world_weight,
)


def _annulus(c: Array, r_lo: float, r_hi: float, U: Array) -> Array:
    # the band about c: z = c.q uniform in [cos r_hi, cos r_lo] (Archimedes), longitude uniform
    c = np.asarray(c, dtype=float)
    z = np.cos(r_hi) + (np.cos(r_lo) - np.cos(r_hi)) * U[..., 0]
    ang = 2.0 * np.pi * U[..., 1]
    s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    e1, e2 = S2(1.0, 1.0).tangent_basis(c)  # the frame depends on c only
    return z[..., None] * c + (s * np.cos(ang))[..., None] * e1 + (s * np.sin(ang))[..., None] * e2


ENTRY = register(
    ManifoldEntry(
        name=S2.name,
        cls=S2,
        build=_build,
        metric_lambda_min=lambda system: 1.0,
        point_form="vector",
        unit_points=True,
        tangent_velocity=True,
        level_form="half_angle",
        level_max=2.0,
        level_radius=lambda b: float(np.arccos(np.clip(1.0 - b, -1.0, 1.0))),
        constraint_word="cone",
        reference_kinds=("constant", "spherical", "circle"),
        compact=True,
        sampling_note="uniform on S2",
        singular_components=(("centre", 2), ("antipode", 2)),
        clf_codim=2,
        singular_distance=_fold,
        rotation_action=ROTATION,
        geodesic=_great_circle,
        special_points=_special_points,
        plot_motion=_plot_motion,
        annulus_from_cube=_annulus,
        annulus_measure=lambda r_lo, r_hi: (float(np.cos(r_lo)) - float(np.cos(r_hi))) / 2.0,
        input_unit="N",
    )
)
