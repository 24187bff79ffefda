"""SO(3): rigid body / 3D pendulum ``J Wdot = J W x W + u + tau_g(R)`` (MATH.md section 3, SO3).

Configurations are rotation matrices ``R`` (``(..., 3, 3)``), velocities the body rate ``W``.
``Psi(R, P) = 1/2 tr(I - P^T R)``; its differential is ``e_R = 1/2 vee(E - E^T)``, ``E = P^T R``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from ..lie import exp_so3, hat, log_so3, project_so3, quaternion_to_matrix, rotation_angle, vee
from ..lie import rotation_residual as _rotation_residual
from .base import Array, Manifold, cross, matvec
from .registry import ManifoldEntry, RotationAction, register

_E3 = np.array([0.0, 0.0, 1.0])
_I3 = np.eye(3)
_I3.setflags(write=False)


def _T(A: Array) -> Array:
    return A.swapaxes(-1, -2)


def _C(E: Array) -> Array:
    """``C = 1/2 (tr(E) I - E^T)``: ``d/dt e_R = C e_W``."""
    tr = E.trace(axis1=-2, axis2=-1)
    return 0.5 * (tr[..., None, None] * _I3 - _T(E))


class SO3(Manifold):
    """Rigid body with inertia ``J`` and gravity torque ``tau_g(R) = (R^T e3) x mgrho``.

    Parameters
    ----------
    inertia
        Symmetric positive definite 3x3 inertia ``J`` (or its diagonal).
    gravity_torque
        ``mgrho``: m g times the body-frame centre of mass (0 for the free rigid body).
    """

    name: ClassVar[str] = "SO3"
    point_shape: ClassVar[tuple[int, ...]] = (3, 3)
    dim: ClassVar[int] = 3
    input_dim: ClassVar[int] = 3

    def __init__(
        self,
        inertia: ArrayLike,
        gravity_torque: ArrayLike = (0.0, 0.0, 0.0),
        *,
        lie_group_flow: bool = False,
    ) -> None:
        J = np.array(inertia, dtype=float)  # a copy: frozen below
        self.J = np.diag(J) if J.ndim == 1 else J
        self.J_inv = np.linalg.inv(self.J)
        self.mgrho = np.asarray(gravity_torque, dtype=float).reshape(3)
        for A in (self.J, self.J_inv):
            A.setflags(write=False)  # handed out without copies on the single-state path
        self.M = self.J
        self.M_inv = self.J_inv
        self.lie_group_flow = bool(lie_group_flow)

    def psi(self, q: Array, p: Array) -> Array:
        E = _T(p) @ q
        return 0.5 * (3.0 - E.trace(axis1=-2, axis2=-1))

    def error(self, q: Array, p: Array) -> Array:
        return vee(_T(p) @ q)

    def error_rate(self, q: Array, xi: Array, p: Array, xi_p: Array) -> Array:
        E = _T(p) @ q
        e_W = xi - matvec(_T(E), xi_p)
        return matvec(_C(E), e_W)

    def transport(self, q: Array, p: Array, xi_p: Array) -> Array:
        return matvec(_T(q) @ p, xi_p)  # E^T W_d

    def transport_rate(self, q: Array, xi: Array, p: Array, xi_p: Array, a_p: Array) -> Array:
        Et = _T(q) @ p
        W_T = matvec(Et, xi_p)
        return matvec(Et, a_p) - cross(xi, W_T)

    def gravity_torque(self, q: Array) -> Array:
        """``tau_g(R) = (R^T e3) x mgrho``."""
        return cross(q[..., 2, :], self.mgrho)  # R^T e3 is the third row of R

    def drift(self, q: Array, xi: Array) -> Array:
        JW = matvec(self.J, xi)
        return matvec(self.J_inv, cross(JW, xi) + self.gravity_torque(q))

    def input_matrix(self, q: Array) -> Array:
        if np.ndim(q) == 2:
            return self.J_inv
        return np.broadcast_to(self.J_inv, (*np.shape(q)[:-2], 3, 3))

    def input_pinv(self, q: Array) -> Array:
        if np.ndim(q) == 2:
            return self.J
        return np.broadcast_to(self.J, (*np.shape(q)[:-2], 3, 3))

    def ambient_velocity(self, q: Array, xi: Array) -> Array:
        return q @ hat(xi)  # Rdot = R hat(W)

    def ambient_drift(self, q: Array, xi: Array, a0: Array) -> Array:
        K = hat(xi)
        return q @ (K @ K + hat(a0))  # Rddot = R hat(W)^2 + R hat(Wdot), u-free part

    def covector(self, q: Array, G: Array) -> Array:
        # <G, R hat(W)> = tr(A^T hat(W)) = vee(A - A^T) . W with A = R^T G (lie.vee halves the
        # skew part, so vee(A - A^T) = 2 vee(A))
        return 2.0 * vee(_T(q) @ G)

    def residual(self, q: Array, xi: Array) -> Array:
        r = _rotation_residual(q)
        ok = np.isfinite(r) & np.isfinite(xi).all(axis=-1)
        return np.where(ok, r, np.inf)

    def project(self, q: Array, xi: Array) -> tuple[Array, Array]:
        return project_so3(q), xi

    def retract(self, q: Array, dq: Array) -> Array:
        return q @ exp_so3(dq)

    def distance(self, q1: Array, q2: Array) -> Array:
        return rotation_angle(_T(q1) @ q2)

    def pairwise_sq_distance(self, q1: Array, q2: Array) -> Array:
        # cos(angle) = (tr(R1^T R2) - 1) / 2, and tr(R1^T R2) = sum(R1 * R2)
        c = (q1.reshape(-1, 9) @ q2.reshape(-1, 9).T - 1.0) / 2.0
        return np.arccos(np.clip(c, -1.0, 1.0)) ** 2

    def tangent_project(self, q: Array, xi: Array) -> Array:
        return xi

    cube_dim: ClassVar[int] = 3

    def point_from_cube(self, U: Array, box: tuple[Array, Array] | None = None) -> Array:
        # Shoemake's uniform quaternion: Haar measure on SO(3).
        u1, u2, u3 = U[..., 0], U[..., 1], U[..., 2]
        a, b = np.sqrt(1.0 - u1), np.sqrt(u1)
        t2, t3 = 2.0 * np.pi * u2, 2.0 * np.pi * u3
        quat = np.stack([b * np.cos(t3), a * np.sin(t2), a * np.cos(t2), b * np.sin(t3)], axis=-1)
        return quaternion_to_matrix(quat)

    def tangent_basis(self, q: Array) -> Array:
        return np.broadcast_to(np.eye(3), (*np.shape(q)[:-2], 3, 3))

    def critical_points(self, p: Array, U: Array) -> Array:
        # U[:, 0] < 1/4: the centre itself; otherwise the pi-sheet p exp(pi hat(a)), a uniform.
        z = 2.0 * U[..., 1] - 1.0
        ang = 2.0 * np.pi * U[..., 2]
        s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
        axis = np.stack([s * np.cos(ang), s * np.sin(ang), z], axis=-1)
        pis = np.where((U[..., 0] < 0.25)[..., None], 0.0, np.pi)
        return p @ exp_so3(pis * axis)

    # Integrated form: (R, W). By default (MATH.md section 5) classical RK4 on R's nine entries,
    # Rdot = R hat(W). With ``lie_group_flow`` R is advanced by the group action R exp(hat(theta))
    # (RKMK4, a Lie-group Runge-Kutta method): R stays on SO(3) to rounding whatever the
    # smoothness of u, while nine-entry RK4 drifts by O(dt^4) per step (~1e-13 over 20 s in the
    # example specs at dt = 1e-3; the two agree to ~2e-9 there).
    def to_flow(self, q: Array, xi: Array) -> tuple[Array, Array]:
        return q, xi

    def from_flow(self, x: Array, y: Array) -> tuple[Array, Array]:
        return x, y

    def flow(self, x: Array, y: Array, a: Array) -> tuple[Array, Array]:
        if self.lie_group_flow:
            return y, a  # the body rate is the derivative in group coordinates
        return x @ hat(y), a

    def flow_update(self, x: Array, dx: Array) -> Array:
        return x @ exp_so3(dx) if self.lie_group_flow else x + dx

    def flow_dexpinv(self, theta: Array, k: Array) -> Array:
        if not self.lie_group_flow:
            return k
        # R exp(Theta(t)): Theta' = dexp_{-Theta}^{-1}(W)
        #                       = W + 1/2 Theta x W + 1/12 Theta x (Theta x W)
        # + O(|Theta|^4): enough for order 4 (Munthe-Kaas).
        tk = cross(theta, k)
        return k + 0.5 * tk + cross(theta, tk) / 12.0

    def flow_residual(self, x: Array, y: Array) -> Array:
        return _rotation_residual(x)


# ---------------------------------------------------------------------------------- registration
def _build(system: Any, integrator: str) -> SO3:
    return SO3(
        np.asarray(system.inertia, dtype=float),
        system.gravity_torque,
        lie_group_flow=integrator == "rkmk4",
    )


def _lambda_min(system: Any) -> float:
    j = np.array(system.inertia)
    return float(np.linalg.eigvalsh(0.5 * (j + j.T))[0])


def _geodesic(man: Manifold, q0: Array, q1: Array, s: float) -> Array:
    return q0 @ exp_so3(s * log_so3(q0.T @ q1))


def special_rotations() -> list[Array]:
    """The identity, half-turns about five axes and a quarter-turn (test strategies' firsts)."""
    out = [np.eye(3)]
    for ax in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 1, 1]):
        a = np.asarray(ax, dtype=float)
        out.append(exp_so3(np.pi * a / np.linalg.norm(a)))
    out.append(exp_so3(np.array([0.0, 0.0, np.pi / 2])))
    return out


def _special_points(centers: Array) -> list[Array]:
    pts = special_rotations()
    for c in centers:
        pts.append(c.copy())
        pts.extend(c @ R for R in special_rotations()[1:4])
    return pts


def _plot_motion(ax: Any, draw: Any, cons: Sequence[Any], runs: Sequence[Any]) -> None:
    # the traces of the body axes R e_k on the unit sphere (o start, s end) and the reference
    # attitude's axes R_d e_k (thin black); the constraints' pictures are drawn by
    # geocbf_spec.plots from their shapes (``cons`` is not used here)
    draw.sphere_wire(ax, np.zeros(3), 1.0, "gray")
    styles = ["-", "--", ":"]
    for r in runs:
        for k, ls in enumerate(styles):
            lab = (
                f"{draw.literal(r.controller)}: body axis {k + 1} ({ls})"
                if len(runs) == 1
                else (draw.literal(r.controller) if k == 0 else None)
            )
            ax.plot(*r.q[:, :, k].T, ls, color=draw.color(r.controller), label=lab)
            if len(r.q):
                ax.plot(*r.q[:1, :, k].T, "ko", ms=4)
                ax.plot(*r.q[-1:, :, k].T, "ks", ms=4)
    qr = runs[0].q_ref if runs else np.zeros((0, 3, 3))
    if len(qr) and np.allclose(qr, qr[0]):  # a constant goal attitude: its axes as markers
        for k, mk in enumerate("*PX"):
            ax.plot(*qr[0, :, k], "k" + mk, ms=11, label=f"goal attitude: axis {k + 1}")
    elif len(qr):
        for k, ls in enumerate(styles):
            lab = "reference attitude: axes 1-3 (-, --, :)" if k == 0 else None
            ax.plot(*qr[:, :, k].T, ls, color="k", lw=0.8, label=lab)


def _fold(theta: Array) -> Array:
    # the centre and the pi-sheet: the rotation angle of R_i^T R folded about pi/2
    return np.minimum(theta, np.pi - theta)


ROTATION = RotationAction(
    body_frame=True,
    fixes_e3=lambda man, bounded: bool(np.any(man.mgrho != 0.0)),
    # R -> Qw R Qb, W -> Qb^T W, J -> Qb^T J Qb, mgrho -> Qb^T mgrho
    manifold=lambda man, Qw, Qb: SO3(
        Qb.T @ man.J @ Qb, Qb.T @ man.mgrho, lie_group_flow=man.lie_group_flow
    ),
    point=lambda R, Qw, Qb: Qw @ R @ Qb,
    velocity=lambda x, Qw, Qb: x @ Qb,
    weight=lambda H, Qw, Qb: Qb.T @ H @ Qb,
)


def _haar_angle_cdf(theta: Any) -> Any:
    """``P(angle <= theta)`` of a Haar rotation: ``(theta - sin theta) / pi``."""
    return (theta - np.sin(theta)) / np.pi


def _annulus(c: Array, r_lo: float, r_hi: float, U: Array) -> Array:
    # R = C exp(theta hat(a)): the Haar angle law (density (1 - cos theta)/pi) restricted to
    # [r_lo, r_hi] by inverting its CDF (bisection, to rounding), the axis uniform
    p = _haar_angle_cdf(np.float64(r_lo)) + (
        _haar_angle_cdf(np.float64(r_hi)) - _haar_angle_cdf(np.float64(r_lo))
    ) * np.asarray(U[..., 0], dtype=float)
    lo = np.full(p.shape, float(r_lo))
    hi = np.full(p.shape, float(r_hi))
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        below = _haar_angle_cdf(mid) < p
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    theta = 0.5 * (lo + hi)
    z = 2.0 * U[..., 1] - 1.0
    ang = 2.0 * np.pi * U[..., 2]
    s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    axis = np.stack([s * np.cos(ang), s * np.sin(ang), z], axis=-1)
    return np.asarray(c) @ exp_so3(theta[..., None] * axis)


ENTRY = register(
    ManifoldEntry(
        name=SO3.name,
        cls=SO3,
        build=_build,
        metric_lambda_min=_lambda_min,
        point_form="rotation",
        unit_points=False,
        tangent_velocity=False,
        level_form="half_angle",
        level_max=2.0,
        level_radius=lambda b: float(np.arccos(np.clip(1.0 - b, -1.0, 1.0))),
        constraint_word="rotation cone",
        reference_kinds=("constant", "zyx", "spin"),
        compact=True,
        sampling_note="Haar on SO3",
        singular_components=(("centre", 3), ("pi-sheet", 1)),
        clf_codim=3,
        singular_distance=_fold,
        rotation_action=ROTATION,
        geodesic=_geodesic,
        special_points=_special_points,
        plot_motion=_plot_motion,
        annulus_from_cube=_annulus,
        annulus_measure=lambda r_lo, r_hi: float(
            _haar_angle_cdf(np.float64(r_hi)) - _haar_angle_cdf(np.float64(r_lo))
        ),
        input_unit="N m",
    )
)
