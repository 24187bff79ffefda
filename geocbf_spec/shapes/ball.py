"""The paper's shape: ``ball`` (``g = s (b - Psi(q, p))``), with fixed or moving centres.

A fixed centre gives the rows of MATH.md section 2 through ``error``/``error_rate`` (the code
path the controller has always used, kept bit for bit). A moving centre ``p(t)`` follows a
reference family of the manifold with ``(p, xi_p, a_p)`` and the CLF's machinery (MATH.md
section 8): with ``w = xi - T(q, p) xi_p``,

* ``g = s (b - Psi(q, p))``, ``gdot = -s e(q, p) . w``, ``h = gamma g + gdot``,
* ``phi0 = -s B^T e``, ``phi1 = gamma gdot - s (edot . w + e . (a0 - Tdot))``,

``edot = error_rate(q, xi, p, xi_p)``, ``Tdot = transport_rate(q, xi, p, xi_p, a_p)``. A fixed
centre is the special case ``xi_p = a_p = 0``.

Everything manifold-specific (the singular set, its fold, the level form) comes from the
manifold's registry entry; nothing here compares manifold names.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import UsageError
from ..manifolds.base import Array, Manifold, dot
from ..manifolds.registry import entry as manifold_entry
from .base import Picture, Shape, ShapeEntry, SingularComponent, read_only, register

__all__ = ["Ball"]

_MESH = 24
"""Points per angle of a picture's mesh or circle."""
_SHOW_ZERO = 1e-12
"""``describe`` shows centre coordinates below this (rounding noise) as 0."""


def _array(x: Any, name: str, shape: tuple[int, ...] | None = None) -> Array:
    try:
        if x is None or isinstance(x, str | bytes):
            raise TypeError
        a = np.array(x, dtype=float)
    except (TypeError, ValueError):
        raise UsageError(
            f"Ball: {name}: expected an array of real numbers, got {type(x).__name__}"
        ) from None
    if shape is not None and a.shape != shape:
        raise UsageError(f"Ball: {name}: expected shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise UsageError(f"Ball: {name}: expected finite numbers, got {a.ravel()[:6].tolist()}")
    return a


class Ball(Shape):
    """``k`` balls ``g_i = s_i (b_i - Psi(q, p_i(t)))`` (the paper's constraints).

    Parameters
    ----------
    man
        The manifold (for :meth:`describe` and the shape checks), or None when only the arrays
        are known (the legacy :class:`~geocbf_spec.rows.ConstraintSet` constructor); the methods
        take the manifold as an argument either way.
    centers
        ``(k, *point_shape)`` fixed centres (for a moving centre: its position at ``t = 0``).
    b, sign
        ``(k,)`` levels ``b_i > 0`` and signs ``s_i`` (``+1`` keep inside, ``-1`` keep outside).
    motion
        None (every centre fixed) or a tuple of ``k`` entries, each None (fixed) or a
        :class:`~geocbf_spec.reference.ReferenceTrajectory` of the manifold (a callable
        ``t -> Reference(p, xi_p, a_p)``, batched over ``t``).
    """

    name = "ball"
    relative_degree = 2

    def __init__(
        self,
        man: Manifold | None,
        centers: Any,
        b: Any,
        sign: Any,
        motion: Sequence[Any] | None = None,
    ) -> None:
        c = _array(centers, "centers")
        if c.ndim < 1:
            raise UsageError(f"Ball: centers: expected shape (k, *point_shape), got {c.shape}")
        k = c.shape[0]
        if man is not None and c.shape[1:] != man.point_shape:
            raise UsageError(
                f"Ball: centers: expected shape {(k, *man.point_shape)} on {man.name}, got "
                f"{c.shape}"
            )
        bb = _array(b, "b", (k,))
        s = _array(sign, "sign", (k,))
        if not np.all(np.abs(s) == 1.0):
            raise UsageError(
                f"Ball: sign: expected +1 (keep inside) or -1 (keep outside), got {s.tolist()}"
            )
        mot: tuple[Any, ...] | None = None
        if motion is not None:
            if isinstance(motion, str) or not isinstance(motion, Sequence):
                raise UsageError(
                    f"Ball: motion: expected None or a tuple of {k} trajectories-or-None, got "
                    f"{type(motion).__name__}"
                )
            mot = tuple(motion)
            if len(mot) != k:
                raise UsageError(
                    f"Ball: motion: expected {k} entries (a trajectory or None per centre), "
                    f"got {len(mot)}"
                )
            bad = [i for i, m in enumerate(mot) if m is not None and not callable(m)]
            if bad:
                raise UsageError(
                    f"Ball: motion[{bad[0]}]: expected None or a ReferenceTrajectory, got "
                    f"{type(mot[bad[0]]).__name__}"
                )
            if all(m is None for m in mot):
                mot = None
            elif man is not None:
                _check_motion(man, mot)
        read_only(c, bb, s)
        self.man = man
        self.centers = c
        self.b = bb
        self.sign = s
        self.motion = mot
        self._frozen = True

    def __setattr__(self, name: str, value: Any) -> None:
        if "_frozen" in self.__dict__:
            raise UsageError(f"Ball is immutable: cannot set {name!r}; build a new Ball")
        object.__setattr__(self, name, value)

    def __repr__(self) -> str:
        where = self.man.name if self.man is not None else "?"
        return f"Ball(k={self.size}, on {where}, moving={self.moving})"

    def with_manifold(self, man: Manifold) -> Ball:
        """The same balls bound to ``man`` (checks the centres' shape)."""
        if self.man is man:
            return self
        return Ball(man, self.centers, self.b, self.sign, self.motion)

    # ------------------------------------------------------------------ protocol
    @property
    def size(self) -> int:
        return int(self.centers.shape[0])

    @property
    def moving(self) -> bool:
        return self.motion is not None

    def centre_at(self, t: Any, n: int) -> tuple[Array, Array, Array]:
        """``(p, xi_p, a_p)`` of every centre at ``t``: ``(*T, k, *point_shape)``, ``(*T, k, n)``
        twice (``T`` the shape of ``t``; ``n`` the velocity dimension). Fixed centres have zero
        rates."""
        tt = np.asarray(t, dtype=float)
        T = tt.shape
        ps = self.centers.shape[1:]
        P, XI, A = [], [], []
        zero = np.zeros((*T, n))
        motion = self.motion or (None,) * self.size
        for i, m in enumerate(motion):
            if m is None:
                P.append(np.broadcast_to(self.centers[i], (*T, *ps)))
                XI.append(zero)
                A.append(zero)
            else:
                r = m(tt)
                P.append(np.broadcast_to(r.p, (*T, *ps)))
                XI.append(np.broadcast_to(r.xi, (*T, n)))
                A.append(np.broadcast_to(r.a, (*T, n)))
        ax = len(T)
        if not P:
            return np.zeros((*T, 0, *ps)), np.zeros((*T, 0, n)), np.zeros((*T, 0, n))
        return np.stack(P, axis=ax), np.stack(XI, axis=ax), np.stack(A, axis=ax)

    def positions(self, t: Any) -> Array:
        """The centres at ``t``: ``(*T, k, *point_shape)`` (``(k, *point_shape)`` when fixed)."""
        if self.motion is None:
            return self.centers
        tt = np.asarray(t, dtype=float)
        ps = self.centers.shape[1:]
        P = [
            np.broadcast_to(self.centers[i] if m is None else m(tt).p, (*tt.shape, *ps))
            for i, m in enumerate(self.motion)
        ]
        return np.stack(P, axis=tt.ndim)

    def center_of(self, man: Manifold, t: Any, index: int) -> Array:
        """The centre of constraint ``index`` at ``t`` (``(*T, *point_shape)``)."""
        C = self.positions(t)
        return np.take(C, index, axis=C.ndim - len(man.point_shape) - 1)

    @staticmethod
    def _expand(man: Manifold, q: Array) -> Array:
        nd = len(man.point_shape)
        # (S, 1, *ps) against centres (k, *ps); reshape is ~20x cheaper than np.expand_dims
        return q.reshape((*q.shape[: q.ndim - nd], 1, *q.shape[q.ndim - nd :]))

    def values(self, man: Manifold, t: Any, q: Array) -> Array:
        q = np.asarray(q, dtype=float)
        return self.sign * (self.b - man.psi(self._expand(man, q), self.positions(t)))

    def rows(
        self, man: Manifold, t: Any, q: Array, xi: Array, a0: Array, B: Array, gamma: Array
    ) -> tuple[Array, Array, Array, Array]:
        qb = self._expand(man, q)
        xib = xi[..., None, :]
        s = self.sign
        if self.motion is None:
            # the fixed-centre rows, exactly as rows.cbf_rows has always computed them
            C = self.centers
            e = man.error(qb, C)
            edot = man.error_rate(qb, xib, C, np.zeros(xi.shape[-1]))
            g = s * (self.b - man.psi(qb, C))
            dg = -s[:, None] * e
            dgxi = dot(dg, xib)
            h = gamma * g + dgxi
            phi0 = np.matmul(dg, B)  # rows dg^T B  <=>  B^T dg
            phi1 = gamma * dgxi - s * (dot(edot, xib) + dot(e, a0[..., None, :]))
            return g, h, phi0, phi1
        P, XIp, Ap = self.centre_at(t, xi.shape[-1])
        e = man.error(qb, P)
        T = man.transport(qb, P, XIp)
        edot = man.error_rate(qb, xib, P, XIp)
        Tdot = man.transport_rate(qb, xib, P, XIp, Ap)
        w = xib - T
        g = s * (self.b - man.psi(qb, P))
        gdot = -s * dot(e, w)
        h = gamma * g + gdot
        phi0 = np.matmul(-s[:, None] * e, B)  # rows dg^T B  <=>  B^T dg
        phi1 = gamma * gdot - s * (dot(edot, w) + dot(e, a0[..., None, :] - Tdot))
        return g, h, phi0, phi1

    def singular_components(self, man: Manifold) -> list[SingularComponent]:
        ent = manifold_entry(man)
        out = []
        for which, (label, codim) in enumerate(ent.singular_components):
            cube = man.dim - codim  # the component's own dimension
            # critical_points reads U[:, 0] to pick the component: 0 the centre, else the rest
            u0 = 0.0 if which == 0 else 1.0 - 1e-9
            for i in range(self.size):
                sample = _component_sampler(self, man, i, u0, cube)
                in_c: bool | None = None  # a moving centre: D moves, verify samples t
                if self.motion is None or self.motion[i] is None:
                    g = self.values(man, 0.0, sample(np.zeros((1, cube)), 0.0))[0, i]
                    in_c = bool(g >= 0.0)
                out.append(SingularComponent(i, label, codim, in_c, cube, sample))
        return out

    def singular_distance(self, man: Manifold, t: Any, q: Array) -> Array:
        q = np.asarray(q, dtype=float)
        th = man.distance(self._expand(man, q), self.positions(t))
        return np.asarray(manifold_entry(man).singular_distance(th))

    def singular_speed_limit(
        self, man: Manifold, component: SingularComponent, gamma: float, mu: float
    ) -> tuple[float, str] | None:
        """The centre of a fixed keep-inside ball (MATH.md 6): ``phi0 = 0``, ``h = gamma b`` and
        the row is ``-|v|^2 + mu (gamma b)^3 >= 0``: infeasible once ``|v| > sqrt(mu (gamma
        b)^3)``. (A moving centre's limit is on the velocity relative to it: not given.)"""
        i = component.index
        if component.label != "centre" or self.sign[i] <= 0 or self.moving:
            return None
        lim = float(np.sqrt(mu * (gamma * self.b[i]) ** 3))
        why = "MATH.md 6: at the centre of a keep-inside the row is -|v|^2 + mu (gamma b)^3 >= 0"
        return lim, why

    def boundary_points(self, man: Manifold, t: Any, index: int, U: Array) -> Array:
        U = np.asarray(U, dtype=float)
        p = self.center_of(man, t, index)
        theta = manifold_entry(man).level_radius(float(self.b[index]))
        d = _unit_tangent(man, p, U)
        return np.asarray(man.retract(p, theta * d))

    def picture(self, man: Manifold, t: float, names: tuple[str, ...]) -> list[Picture]:
        """Per ball at ``t``: on a 2-D manifold of points (S2) a ``"curve"`` (``X, Y, Z``: the
        level circle); on a 3-D manifold of points (R3) a ``"surface"`` (``X, Y, Z`` mesh of the
        level sphere); on a manifold of attitudes (SO3) an ``"attitude"`` (``R``: the centre
        attitude (3, 3), ``half_angle``: the level's rotation angle, radians). Every picture also
        has ``center`` and ``radius`` (the geodesic radius of the level set)."""
        ent = manifold_entry(man)
        C = self.positions(t)
        keep = ["inside" if s > 0 else "outside" for s in self.sign]
        out = []
        for i in range(self.size):
            c = np.array(C[i], dtype=float)
            r = ent.level_radius(float(self.b[i]))
            data: dict[str, Array] = {"center": c, "radius": np.array(r)}
            if ent.point_form == "rotation":
                kind = "attitude"
                data["R"] = c
                data["half_angle"] = np.array(r)
            elif man.dim == 2:
                kind = "curve"
                phi = np.linspace(0.0, 1.0, 4 * _MESH + 1)[:, None]
                pts = man.retract(np.broadcast_to(c, (len(phi), 3)), r * _unit_tangent(man, c, phi))
                data.update(X=pts[:, 0], Y=pts[:, 1], Z=pts[:, 2])
            else:
                kind = "surface"
                u, v = np.meshgrid(np.linspace(0, 1, _MESH + 1), np.linspace(0, 1, _MESH + 1))
                U = np.stack([v.ravel(), u.ravel()], axis=-1)
                pts = man.retract(np.broadcast_to(c, (len(U), 3)), r * _unit_tangent(man, c, U))
                X, Y, Z = (pts[:, j].reshape(u.shape) for j in range(3))
                data.update(X=X, Y=Y, Z=Z)
            out.append(Picture(kind, names[i], keep[i], float(t), data))
        return out

    def sampling_box(self, man: Manifold) -> tuple[Array, Array] | None:
        # a fixed keep-inside ball of a vector point form: its centre +- its radius
        if self.centers.ndim != 2:
            return None
        lo = np.full(self.centers.shape[1], -np.inf)
        hi = np.full(self.centers.shape[1], np.inf)
        radius = manifold_entry(man).level_radius
        for i in range(self.size):
            fixed = self.motion is None or self.motion[i] is None
            if fixed and self.sign[i] > 0:
                r = radius(float(self.b[i]))
                lo = np.maximum(lo, self.centers[i] - r)
                hi = np.minimum(hi, self.centers[i] + r)
        return (lo, hi) if np.isfinite(lo).any() else None

    def sampling_regions(self, man: Manifold) -> list[tuple[Array, float, float]]:
        # a fixed ball {Psi(q, c) <= b} is the geodesic ball of radius level_radius(b) about c;
        # keep outside: the rest, up to the largest distance (level_radius(level_max))
        ent = manifold_entry(man)
        far = ent.level_radius(ent.level_max) if math.isfinite(ent.level_max) else math.inf
        out = []
        for i in range(self.size):
            if self.motion is not None and self.motion[i] is not None:
                continue
            r = ent.level_radius(float(self.b[i]))
            out.append((self.centers[i], 0.0, r) if self.sign[i] > 0 else (self.centers[i], r, far))
        return out

    def kernel_params(self) -> tuple[Array, Array] | None:
        """Fixed centres: ``SH_BALL`` rows; any moving centre: ``SH_BALL_MOVING`` rows for the
        whole block (its fixed centres as constant references), as :meth:`rows` does."""
        if type(self) is not Ball:  # a subclass may change what the kernel computes
            return None
        from ..fast import kernels as K
        from ..fast import motion_params

        k = self.size
        # the point size from the trailing axes: reshape(k, -1) has no answer for k = 0
        flat = self.centers.reshape(k, int(np.prod(self.centers.shape[1:], dtype=np.int64)))
        if flat.shape[1] not in (3, 9):
            return None
        cen = np.zeros((k, 9))
        cen[:, : flat.shape[1]] = flat
        head = np.concatenate([self.sign[:, None], self.b[:, None], cen], axis=1)
        if self.motion is None:
            return np.full(k, K.SH_BALL), head
        rows = []
        for i, m in enumerate(self.motion):
            ref = (
                [float(K.REF_CONSTANT), *flat[i].tolist(), *([0.0] * 12)]
                if m is None
                else motion_params(m)
            )
            if ref is None:  # a user-made trajectory: the kernel cannot evaluate it
                return None
            rows.append(head[i].tolist() + ref)
        w = max(len(r) for r in rows)
        out = np.zeros((k, w))
        for i, r in enumerate(rows):
            out[i, : len(r)] = r
        return np.full(k, K.SH_BALL_MOVING), out

    def describe(self, index: int) -> str:
        keep = "inside" if self.sign[index] > 0 else "outside"
        moving = self.motion is not None and self.motion[index] is not None
        if moving:
            kind = getattr(self.motion[index], "kind", "trajectory")  # type: ignore[index]
            centre = f"moving ({kind})"
        else:
            centre = _fmt(self.centers[index])
        b = float(self.b[index])
        text = f"ball keep {keep} centre {centre} b {b:.4g}"
        if self.man is not None:
            ent = manifold_entry(self.man)
            r = ent.level_radius(b)
            if ent.level_form == "radius":
                text += f" (radius {r:.4g})"
            else:
                text += f" (half-angle {np.degrees(r):.4g} deg)"
        return text

    def rotated(self, action: Any, Qw: Array, Qb: Array) -> Ball:
        """The balls moved by a rotation of the whole problem: every centre (and a moving
        centre's whole trajectory) by the manifold's rotation ``action``; ``Psi`` is invariant
        under it, so ``g`` at the rotated configuration is unchanged."""
        motion = None
        if self.motion is not None:
            motion = tuple(
                None if m is None else _rotated_trajectory(m, action, Qw, Qb) for m in self.motion
            )
        return Ball(self.man, action.point(self.centers, Qw, Qb), self.b, self.sign, motion)

    def natural_distance(
        self, man: Manifold, t: Any, q: Array, xi: Array | None = None
    ) -> tuple[Array, str]:
        """The geodesic clearance ``s_i (theta_i - d(q, p_i(t)))`` to the level set of radius
        ``theta_i``: metres where the level form is a radius (R3), degrees where it is a
        half-angle (S2, SO3)."""
        q = np.asarray(q, dtype=float)
        ent = manifold_entry(man)
        theta = np.array([ent.level_radius(float(b)) for b in self.b])
        d = man.distance(self._expand(man, q), self.positions(t))
        val = self.sign * (theta - d)
        if ent.level_form == "radius":
            return np.asarray(val), "m"
        return np.degrees(val), "deg"


def _rotated_trajectory(m: Any, action: Any, Qw: Array, Qb: Array) -> Any:
    """A centre trajectory moved by a rotation: ``p -> action.point``, rates by ``velocity``."""
    from ..reference import ReferenceTrajectory

    def fn(t: Array) -> tuple[Array, Array, Array]:
        r = m(t)
        return (
            action.point(np.asarray(r.p), Qw, Qb),
            action.velocity(np.asarray(r.xi), Qw, Qb),
            action.velocity(np.asarray(r.a), Qw, Qb),
        )

    return ReferenceTrajectory(getattr(m, "kind", "rotated"), fn, True)


def _fmt(x: Array) -> str:
    """``[1, 0, 0]`` (rows ``[[..], ..]`` for a matrix), 4 significant digits, rounding noise
    below 1e-12 shown as 0."""
    if x.ndim > 1:
        return "[" + ", ".join(_fmt(r) for r in x) + "]"
    return "[" + ", ".join(f"{(v if abs(v) > _SHOW_ZERO else 0.0):.4g}" for v in x.tolist()) + "]"


def _check_motion(man: Manifold, motion: tuple[Any, ...]) -> None:
    """Each trajectory's sample at ``t = 0`` has the manifold's point and velocity shapes."""
    n = man.M.shape[-1]  # velocity coordinates
    for i, m in enumerate(motion):
        if m is None:
            continue
        r = m(np.asarray(0.0))
        got = tuple(np.shape(x) for x in (r.p, r.xi, r.a))
        want = (man.point_shape, (n,), (n,))
        if got != want:
            raise UsageError(
                f"Ball: motion[{i}]: expected a trajectory on {man.name} (p, xi_p, a_p of shapes "
                f"{want}), got shapes {got}; use a reference family of {man.name}"
            )


def _unit_tangent(man: Manifold, p: Array, U: Array) -> Array:
    """Unit tangent vectors at ``p`` from ``U`` (``(m, >= dim - 1)`` in ``[0, 1)``): the
    direction part of :meth:`Manifold.tangent_from_cube` (its radius coordinate set to 1)."""
    U = np.asarray(U, dtype=float)[..., : man.dim - 1]
    return man.tangent_from_cube(p, np.concatenate([np.ones((*U.shape[:-1], 1)), U], -1), 1.0)


def _component_sampler(ball: Ball, man: Manifold, i: int, u0: float, cube: int) -> Any:
    def sample(U: Array, t: Any) -> Array:
        U = np.asarray(U, dtype=float)
        m = U.shape[0]
        full = np.zeros((m, 3))
        full[:, 0] = u0
        full[:, 1 : 1 + cube] = U[:, :cube]
        p = ball.center_of(man, t, i)
        return np.asarray(man.critical_points(p, full))

    return sample


# ------------------------------------------------------------------------------------ registry
def _is_family(x: Any) -> bool:
    return hasattr(x, "kind")


def _build(man: Manifold, models: list[Any], make_reference: Any) -> Ball:
    """The block of the spec's ``ball`` constraints (validated models: ``center``, ``b``,
    ``keep``; a ``center`` with a ``kind`` is a moving centre, a reference family)."""
    centers, motion = [], []
    for c in models:
        if _is_family(c.center):
            traj = make_reference(c.center)
            motion.append(traj)
            centers.append(np.asarray(traj(0.0).p, dtype=float))
        else:
            motion.append(None)
            centers.append(np.asarray(c.center, dtype=float).reshape(man.point_shape))
    k = len(models)
    return Ball(
        man,
        np.array(centers, dtype=float).reshape(k, *man.point_shape),
        np.array([c.b for c in models], dtype=float),
        np.array([1.0 if c.keep == "inside" else -1.0 for c in models]),
        tuple(motion),
    )


register(ShapeEntry(name="ball", cls=Ball, manifolds=None, build=_build))
