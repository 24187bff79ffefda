"""Euclidean shapes on R3 (MATH.md section 8): ``halfspace``, ``ellipsoid``, ``cylinder``.

All three are fixed (``g`` does not depend on ``t``) and written in the ambient general form
(:class:`~geocbf_spec.shapes.base.AmbientShape`): each supplies ``g``, ``G = dg/dq`` and
``Hess g[qd, qd]``; the rows come from :meth:`AmbientShape.rows`.

* ``halfspace``: keep ``N.q <= offset``; ``g = (offset - N.q) / |N| = d - n.q`` with ``n = N/|N|``
  and ``d = offset/|N|`` (g in metres), ``G = -n``, ``Hess = 0``; ``D_CBF`` is empty.
* ``ellipsoid``: ``g = s (1 - (q - c)^T A (q - c)) / 2``, ``A = Q diag(1/a_k^2) Q^T``;
  ``G = -s A (q - c)``, ``Hess = -s qd^T A qd``; ``D_CBF = {q = c}`` (codim 3).
* ``cylinder`` (infinite, axis ``n`` through ``p``, radius ``r``):
  ``g = s (r^2 - |P_n (q - p)|^2) / 2``; ``G = -s P_n (q - p)``, ``Hess = -s |P_n qd|^2``;
  ``D_CBF`` = the axis line (codim 2).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ..errors import UsageError
from ..lie import rotation_residual
from ..manifolds.base import Array, Manifold, cross, dot, matvec
from ..tolerances import DEFAULT, SAMPLING_SET_PAD
from .base import (
    SCENE_HALF_WIDTH,
    AmbientShape,
    Picture,
    SamplingSet,
    ShapeEntry,
    SingularComponent,
    box_set,
    finite_square,
    keep_sign,
    keep_word,
    parameter,
    positive,
    read_only,
    register,
    row_scale,
    signs,
    unit_rows,
    vec,
)

__all__ = ["Cylinder", "Ellipsoid", "HalfSpace"]

MESH = 25
"""Grid points per direction of a drawn surface."""

_R3 = frozenset({"R3"})


def _perp_frame(n: Array) -> tuple[Array, Array]:
    """Two unit vectors ``e1, e2`` with ``(e1, e2, n)`` a right-handed orthonormal frame
    (``n (..., 3)`` unit)."""
    base = np.where((np.abs(n[..., 0]) > 0.9)[..., None], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])
    e1 = base - dot(base, n)[..., None] * n
    e1 = e1 / np.linalg.norm(e1, axis=-1, keepdims=True)
    return e1, cross(n, e1)


def _sphere_dirs(U: Array) -> Array:
    """Area-uniform unit vectors from ``U (m, >= 2)``."""
    z = 2.0 * U[:, 0] - 1.0
    ang = 2.0 * np.pi * U[:, 1]
    s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.stack([s * np.cos(ang), s * np.sin(ang), z], axis=-1)


def _full(x: Array, S: tuple[int, ...]) -> Array:
    return np.broadcast_to(x, (*S, *x.shape))


def _ball_from_cube(U: Array) -> Array:
    """Points uniform in the unit ball from ``U (m, 3)`` (radius ``U_0^(1/3)``, an area-uniform
    direction from ``U_1, U_2``: the map preserves the measure up to the ball's volume)."""
    return np.cbrt(U[:, 0:1]) * _sphere_dirs(U[:, 1:3])


def _box_note(lo: Array, hi: Array) -> str:
    return f"{np.round(lo, 6).tolist()}..{np.round(hi, 6).tolist()}"


class _R3Shape(AmbientShape):
    """Common parts of the fixed R3 shapes (``g`` has no ``t``)."""

    def _zeros(self, q: Array) -> Array:
        return np.zeros((*q.shape[:-1], self.size))


class HalfSpace(_R3Shape):
    """``k`` halfspaces: keep ``normal_i . q <= offset_i`` (``normal`` need not be unit).

    ``g = (offset - N.q) / |N|`` is the signed distance to the plane in metres.
    """

    name: ClassVar[str] = "halfspace"

    def __init__(self, normal: Any, offset: Any) -> None:
        N = parameter(self.name, "normal", normal, (3,), None)
        k = N.shape[0]
        off = parameter(self.name, "offset", offset, (), k)
        m, nb = row_scale(self.name, "normal", N)  # |N| = m nb (no overflow for huge N)
        self.normal = (N / m[:, None]) / nb[:, None]
        self.offset = (off / m) / nb  # the plane n.q = offset in metres
        self.sign = np.ones(k)
        read_only(self.normal, self.offset, self.sign)

    @property
    def size(self) -> int:
        return int(self.normal.shape[0])

    def ambient(self, t: Any, q: Array) -> tuple[Array, Array, Array, Array, Array]:
        g = self.offset - dot(q[..., None, :], self.normal)
        z = self._zeros(q)
        G = _full(-self.normal, q.shape[:-1])
        return g, z, z, G, np.zeros_like(G)

    def hessian(self, t: Any, q: Array, qd: Array) -> Array:
        return self._zeros(q)

    def singular_components(self, man: Manifold) -> list[SingularComponent]:
        return []  # B^T G = -n/m never vanishes

    def singular_distance(self, man: Manifold, t: Any, q: Array) -> Array:
        return np.full((*q.shape[:-1], self.size), np.inf)

    def _foot(self, i: int) -> Array:
        return self.offset[i] * self.normal[i]

    def boundary_points(self, man: Manifold, t: Any, index: int, U: Array) -> Array:
        # the plane patch of half-width SCENE_HALF_WIDTH around the foot of the origin
        e1, e2 = _perp_frame(self.normal[index])
        a = SCENE_HALF_WIDTH * (2.0 * U[:, 0:1] - 1.0)
        b = SCENE_HALF_WIDTH * (2.0 * U[:, 1:2] - 1.0)
        return self._foot(index) + a * e1 + b * e2

    def picture(self, man: Manifold, t: float, names: tuple[str, ...]) -> list[Picture]:
        out = []
        for i in range(self.size):
            e1, e2 = _perp_frame(self.normal[i])
            ab = SCENE_HALF_WIDTH * np.array([-1.0, 1.0])
            P = self._foot(i) + ab[:, None, None] * e1 + ab[None, :, None] * e2  # (2, 2, 3)
            data = {
                "X": P[..., 0],
                "Y": P[..., 1],
                "Z": P[..., 2],
                "normal": self.normal[i].copy(),
                "point": self._foot(i),
            }
            out.append(Picture("surface", names[i], "inside", float(t), data))
        return out

    def sampling_box(self, man: Manifold) -> tuple[Array, Array] | None:
        # an axis-aligned wall bounds its coordinate: n = +e_j gives q_j <= offset
        lo, hi = np.full(3, -np.inf), np.full(3, np.inf)
        for n, off in zip(self.normal, self.offset, strict=True):
            j = int(np.argmax(np.abs(n)))
            if np.count_nonzero(n) == 1:
                if n[j] > 0:
                    hi[j] = min(hi[j], off / n[j])
                else:
                    lo[j] = max(lo[j], off / n[j])
        return (lo, hi) if np.isfinite(lo).any() or np.isfinite(hi).any() else None

    def sampling_sets(self, man: Manifold, box: tuple[Array, Array] | None) -> list[SamplingSet]:
        """Per plane, the bounding box of ``box cap {n.q <= d}`` (exactly that set when ``n`` is
        a coordinate axis): ``n_j q_j <= d - min over the box of sum_{k != j} n_k q_k``."""
        if box is None:
            return []
        blo, bhi = np.asarray(box[0], dtype=float), np.asarray(box[1], dtype=float)
        out = []
        for n, d in zip(self.normal, self.offset, strict=True):
            lo, hi = blo.copy(), bhi.copy()
            low = np.minimum(n * blo, n * bhi)  # min over the box of n_k q_k, per k
            for j in range(3):
                if n[j] == 0.0:
                    continue
                rest = float(low.sum() - low[j])
                bound = (float(d) - rest) / float(n[j])
                if n[j] > 0:
                    hi[j] = min(hi[j], bound)
                else:
                    lo[j] = max(lo[j], bound)
            got = box_set(man, f"the box {_box_note(lo, hi)}", (lo, hi), box)
            if got is not None:
                out.append(got)
        return out

    def kernel_params(self) -> tuple[Array, Array] | None:
        if type(self) is not HalfSpace:  # a subclass may change what the kernel computes
            return None
        from ..fast import kernels as K

        rows = np.concatenate([self.normal, self.offset[:, None]], axis=1)
        return np.full(self.size, K.SH_HALFSPACE), rows

    def describe(self, index: int) -> str:
        return (
            f"halfspace keep n.q <= {float(self.offset[index]):.4g} m, "
            f"unit normal n = {vec(self.normal[index])}"
        )

    def rotated(self, action: Any, Qw: Array, Qb: Array) -> HalfSpace:
        """The planes moved by a world rotation (``n -> Qw n``; the offset is a distance)."""
        return HalfSpace(action.point(self.normal, Qw, Qb), self.offset)

    def natural_distance(
        self, man: Manifold, t: Any, q: Array, xi: Array | None = None
    ) -> tuple[Array, str]:
        """``g`` itself: the signed distance to the plane in metres."""
        return self.values(man, t, np.asarray(q, dtype=float)), "m"


class Ellipsoid(_R3Shape):
    """``k`` ellipsoids ``(q - c)^T A (q - c) <= 1`` with ``A = Q diag(1/a^2) Q^T``.

    Parameters
    ----------
    center
        ``(k, 3)`` centres ``c``.
    semi_axes
        ``(k, 3)`` positive semi-axes ``a`` (along the columns of ``Q``).
    orientation
        ``(k, 3, 3)`` rotations ``Q`` (columns: the axes' directions).
    sign
        ``(k,)`` ``+1`` keep inside, ``-1`` keep outside.
    """

    name: ClassVar[str] = "ellipsoid"

    def __init__(self, center: Any, semi_axes: Any, orientation: Any, sign: Any) -> None:
        c = parameter(self.name, "center", center, (3,), None)
        k = c.shape[0]
        a = positive(self.name, "semi_axes", parameter(self.name, "semi_axes", semi_axes, (3,), k))
        finite_square(self.name, "semi_axes", a)
        Q = parameter(self.name, "orientation", orientation, (3, 3), k)
        bad = rotation_residual(Q) > DEFAULT.rotation
        if bad.any():
            raise UsageError(
                f"{self.name}: orientation {int(np.argmax(bad))} must be a rotation matrix "
                f"(Q^T Q = I, det Q = 1 within {DEFAULT.rotation:g}); "
                f"got residual {float(rotation_residual(Q).max()):.3g}"
            )
        self.center, self.semi_axes, self.orientation = c, a, Q
        self.sign = signs(self.name, sign, k)
        self.A = (Q / a[:, None, :] ** 2) @ Q.swapaxes(-1, -2)
        read_only(self.center, self.semi_axes, self.orientation, self.sign, self.A)

    @property
    def size(self) -> int:
        return int(self.center.shape[0])

    def ambient(self, t: Any, q: Array) -> tuple[Array, Array, Array, Array, Array]:
        d = q[..., None, :] - self.center  # (*S, k, 3)
        Ad = matvec(self.A, d)
        g = 0.5 * self.sign * (1.0 - dot(d, Ad))
        G = -self.sign[:, None] * Ad
        z = self._zeros(q)
        return g, z, z, G, np.zeros_like(G)

    def hessian(self, t: Any, q: Array, qd: Array) -> Array:
        v = qd[..., None, :]
        return -self.sign * dot(v, matvec(self.A, v))

    def singular_components(self, man: Manifold) -> list[SingularComponent]:
        out = []
        for i in range(self.size):
            c = self.center[i]

            def sample(U: Array, t: Any, c: Array = c) -> Array:
                return np.broadcast_to(c, (U.shape[0], 3)).copy()

            # g(c) = s/2: the centre is in C iff keep inside
            out.append(SingularComponent(i, "centre", 3, bool(self.sign[i] > 0), 0, sample))
        return out

    def singular_distance(self, man: Manifold, t: Any, q: Array) -> Array:
        return np.linalg.norm(q[..., None, :] - self.center, axis=-1)

    def _surface(self, i: int, u: Array) -> Array:
        """Points ``c + Q (a * u)`` of the surface for unit vectors ``u (..., 3)``."""
        return self.center[i] + matvec(self.orientation[i], self.semi_axes[i] * u)

    def boundary_points(self, man: Manifold, t: Any, index: int, U: Array) -> Array:
        return self._surface(index, _sphere_dirs(U))

    def picture(self, man: Manifold, t: float, names: tuple[str, ...]) -> list[Picture]:
        th = np.linspace(0.0, np.pi, MESH)[:, None]
        ph = np.linspace(0.0, 2.0 * np.pi, MESH)[None, :]
        u = np.stack(
            np.broadcast_arrays(np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)),
            axis=-1,
        )
        out = []
        for i in range(self.size):
            P = self._surface(i, u)
            data = {"X": P[..., 0], "Y": P[..., 1], "Z": P[..., 2], "center": self.center[i].copy()}
            out.append(Picture("surface", names[i], keep_word(self.sign[i]), float(t), data))
        return out

    def sampling_box(self, man: Manifold) -> tuple[Array, Array] | None:
        # a keep-inside ellipsoid lies in centre +- sqrt(diag(A^-1)) = sqrt(sum_k Q_jk^2 a_k^2)
        lo, hi = np.full(3, -np.inf), np.full(3, np.inf)
        for i in range(self.size):
            if self.sign[i] > 0:
                w = np.sqrt(((self.orientation[i] * self.semi_axes[i]) ** 2).sum(axis=1))
                lo = np.maximum(lo, self.center[i] - w)
                hi = np.minimum(hi, self.center[i] + w)
        return (lo, hi) if np.isfinite(lo).any() else None

    def sampling_sets(self, man: Manifold, box: tuple[Array, Array] | None) -> list[SamplingSet]:
        """Per keep-inside ellipsoid: the ellipsoid itself when it lies inside ``box`` (``c + Q
        (a * x)`` with ``x`` uniform in the unit ball: a linear map, so uniform), else its
        bounding box cut to ``box``. A keep-outside one gives none (its complement is most of
        K)."""
        if box is None:
            return []
        blo, bhi = np.asarray(box[0], dtype=float), np.asarray(box[1], dtype=float)
        vol = float(np.prod(bhi - blo))
        out = []
        for i in range(self.size):
            if self.sign[i] < 0:
                continue
            c, a, Q, A = self.center[i], self.semi_axes[i], self.orientation[i], self.A[i]
            w = np.sqrt(((Q * a) ** 2).sum(axis=1))
            if (c - w >= blo).all() and (c + w <= bhi).all():

                def sample(U: Array, c: Array = c, a: Array = a, Q: Array = Q) -> Array:
                    return c + matvec(Q, a * _ball_from_cube(U))

                def contains(q: Array, c: Array = c, A: Array = A) -> Array:
                    d = q - c
                    return np.asarray(dot(d, matvec(A, d)) <= 1.0 + SAMPLING_SET_PAD)

                frac = 4.0 / 3.0 * np.pi * float(np.prod(a)) / vol
                label = f"the ellipsoid centre {vec(c)}, semi-axes {vec(a)} m"
                out.append(SamplingSet(label, frac, int(man.cube_dim), sample, contains))
            else:
                got = box_set(man, f"the box {_box_note(c - w, c + w)}", (c - w, c + w), box)
                if got is not None:
                    out.append(got)
        return out

    def kernel_params(self) -> tuple[Array, Array] | None:
        if type(self) is not Ellipsoid:
            return None
        from ..fast import kernels as K

        rows = np.concatenate(
            [self.sign[:, None], self.center, self.A.reshape(self.size, 9)], axis=1
        )
        return np.full(self.size, K.SH_ELLIPSOID), rows

    def describe(self, index: int) -> str:
        i = index
        return (
            f"ellipsoid keep {keep_word(self.sign[i])}, centre {vec(self.center[i])}, "
            f"semi-axes {vec(self.semi_axes[i])} m"
        )

    def rotated(self, action: Any, Qw: Array, Qb: Array) -> Ellipsoid:
        """The ellipsoids moved by a world rotation (centre ``Qw c``, axes ``Qw Q``)."""
        return Ellipsoid(
            action.point(self.center, Qw, Qb), self.semi_axes, Qw @ self.orientation, self.sign
        )

    def natural_distance(
        self, man: Manifold, t: Any, q: Array, xi: Array | None = None
    ) -> tuple[Array, str]:
        """The radial clearance in metres: ``s |q - c| (1/rho - 1)`` with ``rho^2 =
        (q - c)^T A (q - c)``, the distance from ``q`` to the surface along the ray from the
        centre (exact for a sphere; 0 exactly on the surface, > 0 on the safe side; at the
        centre the smallest semi-axis, its distance to the surface)."""
        d = np.asarray(q, dtype=float)[..., None, :] - self.center
        rho = np.sqrt(dot(d, matvec(self.A, d)))
        n = np.linalg.norm(d, axis=-1)
        with np.errstate(divide="ignore", invalid="ignore"):  # at the centre: the nearest
            val = np.where(rho > 0.0, n / np.where(rho > 0.0, rho, 1.0) - n, self.semi_axes.min(-1))
        return self.sign * val, "m"


class Cylinder(_R3Shape):
    """``k`` infinite cylinders: axis ``n`` (unit-normalised) through ``point``, ``radius``."""

    name: ClassVar[str] = "cylinder"

    def __init__(self, point: Any, axis: Any, radius: Any, sign: Any) -> None:
        p = parameter(self.name, "point", point, (3,), None)
        k = p.shape[0]
        self.point = p
        self.axis = unit_rows(self.name, "axis", parameter(self.name, "axis", axis, (3,), k))
        self.radius = positive(self.name, "radius", parameter(self.name, "radius", radius, (), k))
        finite_square(self.name, "radius", self.radius)
        self.sign = signs(self.name, sign, k)
        self.P = np.eye(3) - self.axis[:, :, None] * self.axis[:, None, :]  # (k, 3, 3)
        read_only(self.point, self.axis, self.radius, self.sign, self.P)

    @property
    def size(self) -> int:
        return int(self.point.shape[0])

    def _radial(self, q: Array) -> Array:
        return matvec(self.P, q[..., None, :] - self.point)  # P_n (q - p), (*S, k, 3)

    def ambient(self, t: Any, q: Array) -> tuple[Array, Array, Array, Array, Array]:
        d = self._radial(q)
        g = 0.5 * self.sign * (self.radius**2 - dot(d, d))
        G = -self.sign[:, None] * d
        z = self._zeros(q)
        return g, z, z, G, np.zeros_like(G)

    def hessian(self, t: Any, q: Array, qd: Array) -> Array:
        w = matvec(self.P, qd[..., None, :])
        return -self.sign * dot(w, w)

    def singular_components(self, man: Manifold) -> list[SingularComponent]:
        out = []
        for i in range(self.size):
            p, n = self.point[i], self.axis[i]

            def sample(U: Array, t: Any, p: Array = p, n: Array = n) -> Array:
                return p + SCENE_HALF_WIDTH * (2.0 * U[:, 0:1] - 1.0) * n

            # g on the axis is s r^2 / 2: the axis is in C iff keep inside
            out.append(SingularComponent(i, "axis", 2, bool(self.sign[i] > 0), 1, sample))
        return out

    def singular_distance(self, man: Manifold, t: Any, q: Array) -> Array:
        return np.linalg.norm(self._radial(q), axis=-1)

    def _surface(self, i: int, ang: Array, s: Array) -> Array:
        e1, e2 = _perp_frame(self.axis[i])
        r = self.radius[i]
        rad = np.cos(ang)[..., None] * e1 + np.sin(ang)[..., None] * e2
        return self.point[i] + r * rad + s[..., None] * self.axis[i]

    def boundary_points(self, man: Manifold, t: Any, index: int, U: Array) -> Array:
        return self._surface(index, 2.0 * np.pi * U[:, 0], SCENE_HALF_WIDTH * (2.0 * U[:, 1] - 1.0))

    def picture(self, man: Manifold, t: float, names: tuple[str, ...]) -> list[Picture]:
        ang = np.linspace(0.0, 2.0 * np.pi, MESH)[None, :]
        s = SCENE_HALF_WIDTH * np.linspace(-1.0, 1.0, 2)[:, None]
        ang, s = np.broadcast_arrays(ang, s)
        out = []
        for i in range(self.size):
            P = self._surface(i, ang, s)
            data = {
                "X": P[..., 0],
                "Y": P[..., 1],
                "Z": P[..., 2],
                "point": self.point[i].copy(),
                "axis": self.axis[i].copy(),
            }
            out.append(Picture("surface", names[i], keep_word(self.sign[i]), float(t), data))
        return out

    def sampling_sets(self, man: Manifold, box: tuple[Array, Array] | None) -> list[SamplingSet]:
        """Per keep-inside cylinder: when its axis is a coordinate axis ``e_j`` and its disc lies
        inside ``box``, the cylinder cut to the box (a uniform disc times a uniform ``q_j``);
        otherwise the bounding box of ``cylinder cap box``: along the axis ``s = n.(q - p)``
        ranges over its values on the box, and ``q_j`` lies within ``r sqrt(1 - n_j^2)`` of
        ``p_j + s n_j``. A keep-outside one gives none."""
        if box is None:
            return []
        blo, bhi = np.asarray(box[0], dtype=float), np.asarray(box[1], dtype=float)
        out = []
        for i in range(self.size):
            if self.sign[i] < 0:
                continue
            p, n, r = self.point[i], self.axis[i], float(self.radius[i])
            j = int(np.argmax(np.abs(n)))
            k1, k2 = (k for k in range(3) if k != j)
            axial = np.count_nonzero(n) == 1
            if axial and all(p[k] - r >= blo[k] and p[k] + r <= bhi[k] for k in (k1, k2)):

                def sample(
                    U: Array, p: Array = p, r: float = r, j: int = j, k1: int = k1, k2: int = k2
                ) -> Array:
                    q = np.empty((U.shape[0], 3))
                    rad, ang = r * np.sqrt(U[:, 0]), 2.0 * np.pi * U[:, 1]
                    q[:, k1] = p[k1] + rad * np.cos(ang)
                    q[:, k2] = p[k2] + rad * np.sin(ang)
                    q[:, j] = blo[j] + (bhi[j] - blo[j]) * U[:, 2]
                    return q

                def contains(q: Array, i: int = i, r: float = r) -> Array:
                    d = matvec(self.P[i], q - self.point[i])
                    return np.asarray(dot(d, d) <= r * r * (1.0 + SAMPLING_SET_PAD))

                frac = np.pi * r * r * float(bhi[j] - blo[j]) / float(np.prod(bhi - blo))
                label = f"the cylinder axis {vec(n)} through {vec(p)}, radius {r:.4g} m, in K"
                out.append(SamplingSet(label, frac, int(man.cube_dim), sample, contains))
                continue
            s = n * (blo - p), n * (bhi - p)
            s_lo, s_hi = float(np.minimum(*s).sum()), float(np.maximum(*s).sum())
            half = r * np.sqrt(np.maximum(0.0, 1.0 - n * n))
            lo = p + np.minimum(s_lo * n, s_hi * n) - half
            hi = p + np.maximum(s_lo * n, s_hi * n) + half
            got = box_set(man, f"the box {_box_note(lo, hi)}", (lo, hi), box)
            if got is not None:
                out.append(got)
        return out

    def kernel_params(self) -> tuple[Array, Array] | None:
        if type(self) is not Cylinder:
            return None
        from ..fast import kernels as K

        rows = np.concatenate(
            [self.sign[:, None], self.radius[:, None], self.point, self.P.reshape(self.size, 9)],
            axis=1,
        )
        return np.full(self.size, K.SH_CYLINDER), rows

    def describe(self, index: int) -> str:
        i = index
        return (
            f"cylinder keep {keep_word(self.sign[i])}, axis {vec(self.axis[i])} through "
            f"{vec(self.point[i])}, radius {float(self.radius[i]):.4g} m"
        )

    def rotated(self, action: Any, Qw: Array, Qb: Array) -> Cylinder:
        """The cylinders moved by a world rotation (point and axis by ``Qw``)."""
        return Cylinder(
            action.point(self.point, Qw, Qb), action.point(self.axis, Qw, Qb), self.radius,
            self.sign,
        )  # fmt: skip

    def natural_distance(
        self, man: Manifold, t: Any, q: Array, xi: Array | None = None
    ) -> tuple[Array, str]:
        """The clearance ``s (r - |P_n (q - p)|)`` to the cylinder's surface, in metres."""
        d = np.linalg.norm(self._radial(np.asarray(q, dtype=float)), axis=-1)
        return self.sign * (self.radius - d), "m"


# ---------------------------------------------------------------------------------- registration
def _build_halfspace(man: Manifold, models: list[Any], make_reference: Any) -> HalfSpace:
    return HalfSpace([m.normal for m in models], [m.offset for m in models])


def _build_ellipsoid(man: Manifold, models: list[Any], make_reference: Any) -> Ellipsoid:
    def Q(m: Any) -> Any:
        o = getattr(m, "orientation_matrix", None)
        return np.eye(3) if o is None else o

    return Ellipsoid(
        [m.center for m in models],
        [m.semi_axes for m in models],
        [Q(m) for m in models],
        [keep_sign(m.keep) for m in models],
    )


def _build_cylinder(man: Manifold, models: list[Any], make_reference: Any) -> Cylinder:
    return Cylinder(
        [m.point for m in models],
        [m.axis for m in models],
        [m.radius for m in models],
        [keep_sign(m.keep) for m in models],
    )


HALFSPACE = register(ShapeEntry("halfspace", HalfSpace, _R3, _build_halfspace))
ELLIPSOID = register(ShapeEntry("ellipsoid", Ellipsoid, _R3, _build_ellipsoid))
CYLINDER = register(ShapeEntry("cylinder", Cylinder, _R3, _build_cylinder))
