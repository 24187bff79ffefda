"""SO3 ``pointing`` (MATH.md section 8): a body axis kept inside or outside a cone.

With the (unit) body axis ``b``, the (unit) inertial direction ``r`` and the half-angle ``theta``:
``g = s (r.(R b) - cos theta)``, ``G = dg/dR = s r b^T``, ``c = s b x (R^T r)``, ``Hess = 0``
(``g`` is linear in ``R``). The direction may move along an S2 reference ``r(t)`` with
``(r, rdot, rddot)``: ``g_t = s rdot.(R b)``, ``g_tt = s rddot.(R b)``, ``G_t = s rdot b^T``.

``D_CBF = {R b = r} u {R b = -r}`` (each a circle of rotations about ``b``: codim 2). ``g`` is
``s (1 - cos theta)`` on the aligned set and ``-s (1 + cos theta)`` on the anti-aligned one, for
every ``t``: the aligned set lies in ``C`` iff keep inside, the anti-aligned set iff keep outside.
On the anti-aligned set of a keep-outside cone ``phi0 = 0`` and, for a fixed direction,
``h = gamma g`` and ``phi1 = s |W x b|^2 < 0``: the hard row ``phi1 + mu h^3 >= 0`` fails once the
body rate across ``b`` exceeds ``(mu (gamma (1 + cos theta))^3)^(1/2)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from ..errors import UsageError
from ..lie import exp_so3
from ..manifolds.base import Array, Manifold, cross, dot, matvec
from ..tolerances import DEFAULT, SAMPLING_SET_PAD
from .base import (
    AmbientShape,
    Picture,
    SamplingSet,
    ShapeEntry,
    SingularComponent,
    keep_sign,
    keep_word,
    parameter,
    read_only,
    register,
    signs,
    unit_rows,
    vec,
)

__all__ = ["Pointing"]

CIRCLE_POINTS = 97
"""Points of a drawn cone circle."""


def _frame(n: Array) -> Array:
    """``(..., 3, 3)`` rotations with columns ``(e1, e2, n)`` for unit ``n (..., 3)``."""
    base = np.where((np.abs(n[..., 0]) > 0.9)[..., None], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])
    e1 = base - dot(base, n)[..., None] * n
    e1 = e1 / np.linalg.norm(e1, axis=-1, keepdims=True)
    return np.stack([e1, cross(n, e1), n], axis=-1)


def _fresh(x: Array, S: tuple[int, ...]) -> Array:
    """``x`` broadcast to ``S`` as a writable array (a copy only when the shape grows)."""
    return x if x.shape == S else np.broadcast_to(x, S).copy()


def align(b: Array, d: Array) -> Array:
    """A rotation ``R`` with ``R b = d`` (unit ``b (3,)``, ``d (..., 3)``)."""
    return _frame(d) @ _frame(b).T


class Pointing(AmbientShape):
    """``k`` pointing constraints on SO3.

    Parameters
    ----------
    body_axis, direction
        ``(k, 3)`` nonzero body axes ``b`` and inertial directions ``r`` (unit-normalised).
    half_angle
        ``(k,)`` cone half-angles ``theta`` in ``(0, pi)`` (radians).
    sign
        ``(k,)`` ``+1``: keep ``R b`` inside the cone around ``r``; ``-1``: keep it outside.
    motion
        ``None`` or one S2 :class:`~geocbf_spec.reference.ReferenceTrajectory`-or-``None`` per
        constraint: the moving direction ``r(t)`` (its ``direction`` row is then unused).
    """

    name: ClassVar[str] = "pointing"

    def __init__(
        self,
        body_axis: Any,
        direction: Any,
        half_angle: Any,
        sign: Any,
        motion: Sequence[Any] | None = None,
    ) -> None:
        b = parameter(self.name, "body_axis", body_axis, (3,), None)
        k = b.shape[0]
        self.body_axis = unit_rows(self.name, "body_axis", b)
        r = parameter(self.name, "direction", direction, (3,), k)
        self.direction = unit_rows(self.name, "direction", r)
        th = parameter(self.name, "half_angle", half_angle, (), k)
        if not ((th > 0.0) & (th < np.pi)).all():
            raise UsageError(
                f"{self.name}: every half_angle must be in (0, pi) radians (0 < deg < 180); "
                f"got {th.tolist()}"
            )
        self.half_angle = th
        self.cos = np.cos(th)
        self.sign = signs(self.name, sign, k)
        mo = tuple(motion) if motion is not None else (None,) * k
        if len(mo) != k:
            raise UsageError(
                f"{self.name}: motion must give one trajectory or None per constraint "
                f"({k}); got {len(mo)}"
            )
        for i, m in enumerate(mo):
            if m is None:
                continue
            r0 = np.asarray(m(0.0).p, dtype=float)
            if r0.shape != (3,) or not abs(float(np.linalg.norm(r0)) - 1.0) <= DEFAULT.unit_vector:
                raise UsageError(
                    f"{self.name}: motion[{i}] must be an S2 reference (unit directions r(t)); "
                    f"got r(0) of shape {r0.shape} and norm {float(np.linalg.norm(r0)):.6g}: "
                    "use an S2 family (constant, circle, spherical)"
                )
        self.motion = mo
        read_only(self.body_axis, self.direction, self.half_angle, self.cos, self.sign)

    @property
    def size(self) -> int:
        return int(self.body_axis.shape[0])

    @property
    def moving(self) -> bool:
        return any(m is not None for m in self.motion)

    def directions(self, t: Any) -> tuple[Array, Array, Array]:
        """``r, rdot, rddot`` of every constraint at ``t``: ``(*T, k, 3)`` for ``t`` of shape
        ``T`` (``(k, 3)`` and zeros for a fixed block)."""
        if not self.moving:
            z = np.zeros_like(self.direction)
            return self.direction, z, z
        tt = np.asarray(t, dtype=float)
        cols: list[tuple[Array, Array, Array]] = []
        for i, m in enumerate(self.motion):
            if m is None:
                r = np.broadcast_to(self.direction[i], (*tt.shape, 3))
                z = np.zeros((*tt.shape, 3))
                cols.append((r, z, z))
            else:
                ref = m(tt)
                cols.append((ref.p, ref.xi, ref.a))
        r, rd, rdd = (np.stack([c[j] for c in cols], axis=-2) for j in range(3))
        return r, rd, rdd

    def ambient(self, t: Any, q: Array) -> tuple[Array, Array, Array, Array, Array]:
        r, rd, rdd = self.directions(t)
        s = self.sign
        Rb = matvec(q[..., None, :, :], self.body_axis)  # (*S, k, 3)
        S = np.broadcast_shapes(Rb.shape, r.shape)[:-1]
        g = s * (dot(r, Rb) - self.cos)
        g_t = s * dot(rd, Rb)
        g_tt = s * dot(rdd, Rb)
        b = self.body_axis[:, None, :]  # (k, 1, 3)
        G = np.broadcast_to(s[:, None, None] * r[..., :, None] * b, (*S, 3, 3))
        G_t = np.broadcast_to(s[:, None, None] * rd[..., :, None] * b, (*S, 3, 3))
        return _fresh(g, S), _fresh(g_t, S), _fresh(g_tt, S), G, G_t

    def hessian(self, t: Any, q: Array, qd: Array) -> Array:
        return np.zeros((*q.shape[:-2], self.size))

    def _direction_at(self, i: int, t: Any) -> Array:
        """``r_i(t)``: ``(3,)`` for a fixed direction, ``(*T, 3)`` for a moving one."""
        m = self.motion[i]
        return self.direction[i] if m is None else m(np.asarray(t, dtype=float)).p

    def singular_components(self, man: Manifold) -> list[SingularComponent]:
        out = []
        for i in range(self.size):
            for label, sgn in (("aligned", 1.0), ("anti-aligned", -1.0)):

                def sample(U: Array, t: Any, i: int = i, sgn: float = sgn) -> Array:
                    d = sgn * np.broadcast_to(self._direction_at(i, t), (U.shape[0], 3))
                    b = self.body_axis[i]
                    return align(b, d) @ exp_so3(2.0 * np.pi * U[:, 0:1] * b)

                # g = s (sgn - cos theta) there, whatever t: in C iff s sgn > 0
                in_c = bool(self.sign[i] * sgn > 0)
                out.append(SingularComponent(i, label, 2, in_c, 1, sample))
        return out

    def singular_distance(self, man: Manifold, t: Any, q: Array) -> Array:
        r = self.directions(t)[0]
        Rb = matvec(q[..., None, :, :], self.body_axis)
        ang = np.arctan2(np.linalg.norm(cross(Rb, r), axis=-1), dot(Rb, r))
        return np.minimum(ang, np.pi - ang)  # to {R b = r} or {R b = -r}

    def _cone(self, i: int, r: Array, ang: Array) -> Array:
        """Unit vectors at angle ``theta_i`` from ``r (..., 3)``, azimuth ``ang``."""
        F = _frame(r)
        th = self.half_angle[i]
        rad = np.cos(ang)[..., None] * F[..., :, 0] + np.sin(ang)[..., None] * F[..., :, 1]
        return np.cos(th) * r + np.sin(th) * rad

    def boundary_points(self, man: Manifold, t: Any, index: int, U: Array) -> Array:
        m = U.shape[0]
        r = np.broadcast_to(self._direction_at(index, t), (m, 3))
        d = self._cone(index, r, 2.0 * np.pi * U[:, 0])
        b = self.body_axis[index]
        return align(b, d) @ exp_so3(2.0 * np.pi * U[:, 1:2] * b)

    def picture(self, man: Manifold, t: float, names: tuple[str, ...]) -> list[Picture]:
        ang = np.linspace(0.0, 2.0 * np.pi, CIRCLE_POINTS)
        out = []
        for i in range(self.size):
            r = np.asarray(self._direction_at(i, float(t)), dtype=float).reshape(3)
            P = self._cone(i, np.broadcast_to(r, (CIRCLE_POINTS, 3)), ang)
            data = {
                "X": P[:, 0],
                "Y": P[:, 1],
                "Z": P[:, 2],
                "direction": r.copy(),
                "body_axis": self.body_axis[i].copy(),
                "half_angle": np.array(self.half_angle[i]),
            }
            out.append(Picture("curve", names[i], keep_word(self.sign[i]), float(t), data))
        return out

    def sampling_sets(self, man: Manifold, box: tuple[Array, Array] | None) -> list[SamplingSet]:
        """Per fixed direction and body axis: the attitudes whose axis ``R b`` makes an angle in
        ``[lo, hi]`` with ``r`` (``[0, theta]`` keep inside, ``[theta, pi]`` keep outside; the
        constraints that share ``b`` and ``r`` intersect their ranges). Sampled as ``R = A(d)
        exp(phi b)`` with ``d`` area-uniform in that band of the sphere, ``phi`` uniform in
        ``[0, 2 pi)`` and ``A(d) b = d``: under Haar measure ``R b`` is uniform on the sphere and,
        given ``R b = d``, ``R`` is uniform on the circle ``A(d) exp(phi b)`` (Haar measure is
        invariant under the rotations about ``b`` on the right), so the map is measure-preserving
        onto the set; its share is ``(cos lo - cos hi) / 2``."""
        groups: list[list[Any]] = []  # [b, r, lo, hi]
        for i in range(self.size):
            if self.motion[i] is not None:
                continue
            b, r, th = self.body_axis[i], self.direction[i], float(self.half_angle[i])
            lo, hi = (0.0, th) if self.sign[i] > 0 else (th, float(np.pi))
            for grp in groups:
                if np.array_equal(grp[0], b) and np.array_equal(grp[1], r):
                    grp[2], grp[3] = max(grp[2], lo), min(grp[3], hi)
                    break
            else:
                groups.append([b, r, lo, hi])
        out = []
        for b, r, lo, hi in groups:
            pad = SAMPLING_SET_PAD * np.pi
            lo, hi = max(0.0, lo - pad), min(float(np.pi), hi + pad)
            if not hi > lo:
                continue
            c_lo, c_hi = float(np.cos(lo)), float(np.cos(hi))
            F = _frame(r)

            def sample(
                U: Array, b: Array = b, F: Array = F, c_lo: float = c_lo, c_hi: float = c_hi
            ) -> Array:
                z = c_hi + (c_lo - c_hi) * U[:, 0]
                az = 2.0 * np.pi * U[:, 1]
                sz = np.sqrt(np.maximum(0.0, 1.0 - z * z))
                d = (sz * np.cos(az))[:, None] * F[:, 0] + (sz * np.sin(az))[:, None] * F[:, 1]
                d = d + z[:, None] * F[:, 2]
                return align(b, d) @ exp_so3(2.0 * np.pi * U[:, 2:3] * b)

            def contains(
                q: Array, b: Array = b, r: Array = r, lo: float = lo, hi: float = hi
            ) -> Array:
                Rb = matvec(q, b)
                ang = np.arctan2(np.linalg.norm(cross(Rb, r), axis=-1), dot(Rb, r))
                return np.asarray((ang >= lo) & (ang <= hi))

            frac = (c_lo - c_hi) / 2.0
            label = (
                f"attitudes with the body axis {vec(b)} at {np.degrees(lo):.4g}.."
                f"{np.degrees(hi):.4g} deg from {vec(r)}"
            )
            out.append(SamplingSet(label, frac, int(man.cube_dim), sample, contains))
        return out

    def kernel_params(self) -> tuple[Array, Array] | None:
        if type(self) is not Pointing:
            return None
        from ..fast import kernels as K
        from ..fast import motion_params

        rows = []
        for i, m in enumerate(self.motion):
            ref = [float(K.REF_NONE)] if m is None else motion_params(m)
            if ref is None:  # a user-made direction trajectory
                return None
            head = [self.sign[i], self.cos[i], *self.body_axis[i], *self.direction[i]]
            rows.append(head + ref)
        return np.full(self.size, K.SH_POINTING), _padded(rows)

    def describe(self, index: int) -> str:
        i = index
        m = self.motion[i]
        r = (
            f"moving direction ({m.kind})"
            if m is not None
            else f"direction {vec(self.direction[i])}"
        )
        return (
            f"pointing keep body axis {vec(self.body_axis[i])} {keep_word(self.sign[i])} the "
            f"{float(np.degrees(self.half_angle[i])):.4g} deg cone around the {r}"
        )

    def rotated(self, action: Any, Qw: Array, Qb: Array) -> Pointing:
        """The cones moved by ``R -> Qw R Qb``: the inertial direction (and a moving direction's
        path) by ``Qw``, the body axis by ``Qb^T``; ``g`` is unchanged."""
        motion = tuple(None if m is None else _rotated_path(m, Qw) for m in self.motion)
        return Pointing(
            self.body_axis @ Qb, self.direction @ Qw.T, self.half_angle, self.sign, motion
        )

    def natural_distance(
        self, man: Manifold, t: Any, q: Array, xi: Array | None = None
    ) -> tuple[Array, str]:
        """``s (theta - angle(R b, r))`` in degrees: the angle by which the body axis is inside
        (keep inside) or outside (keep outside) the cone."""
        q = np.asarray(q, dtype=float)
        r = self.directions(t)[0]
        Rb = matvec(q[..., None, :, :], self.body_axis)
        ang = np.arctan2(np.linalg.norm(cross(Rb, r), axis=-1), dot(Rb, r))
        return np.degrees(self.sign * (self.half_angle - ang)), "deg"


def _rotated_path(m: Any, Qw: Array) -> Any:
    """An S2 direction path moved by the world rotation ``Qw`` (point and rates)."""
    from ..reference import ReferenceTrajectory

    def fn(t: Array) -> tuple[Array, Array, Array]:
        r = m(t)
        return (np.asarray(r.p) @ Qw.T, np.asarray(r.xi) @ Qw.T, np.asarray(r.a) @ Qw.T)

    return ReferenceTrajectory(getattr(m, "kind", "rotated"), fn, True)


def _padded(rows: list[list[float]]) -> Array:
    """Rows of different lengths as one zero-padded ``(k, w)`` array."""
    out = np.zeros((len(rows), max(len(r) for r in rows)))
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out


# ---------------------------------------------------------------------------------- registration
def _build(man: Manifold, models: list[Any], make_reference: Any) -> Pointing:
    motion: list[Any] = []
    dirs = []
    for m in models:
        if hasattr(m.direction, "kind"):
            traj = make_reference(m.direction)
            motion.append(traj)
            dirs.append(np.asarray(traj(0.0).p, dtype=float).reshape(3))
        else:
            motion.append(None)
            dirs.append(m.direction)
    return Pointing(
        [m.body_axis for m in models],
        dirs,
        [m.half_angle for m in models],
        [keep_sign(m.keep) for m in models],
        motion=tuple(motion),
    )


POINTING = register(ShapeEntry("pointing", Pointing, frozenset({"SO3"}), _build))
