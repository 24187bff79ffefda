"""Reference trajectories ``t -> (p, xi_p, a_p)`` (SPEC.md "Reference families"), batched over t.

The spec models are pure data; this module turns them into callables. Every family has analytic
first and second derivatives (no finite differences on the control path).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .lie import exp_so3
from .manifolds.base import Array, matvec, stack_last
from .rows import Reference

__all__ = [
    "ReferenceTrajectory",
    "SignalFn",
    "circle_frame",
    "constant_reference",
    "make_reference",
]


@dataclass(frozen=True)
class SignalFn:
    """``c + r t + sum_k A_k sin(w_k t + p_k)`` with analytic derivatives."""

    offset: float = 0.0
    rate: float = 0.0
    amplitudes: tuple[float, ...] = ()
    frequencies: tuple[float, ...] = ()
    phases: tuple[float, ...] = ()

    @classmethod
    def from_spec(cls, sig: Any) -> SignalFn:
        """From a bare number or a spec signal (``offset``, ``rate``, ``terms``)."""
        if isinstance(sig, int | float):
            return cls(offset=float(sig))
        terms = getattr(sig, "terms", ()) or ()
        return cls(
            offset=float(sig.offset),
            rate=float(sig.rate),
            amplitudes=tuple(float(t.amplitude) for t in terms),
            frequencies=tuple(float(t.frequency) for t in terms),
            phases=tuple(float(t.phase) for t in terms),
        )

    def __call__(self, t: ArrayLike) -> tuple[Array, Array, Array]:
        """Value, first and second time derivatives at ``t`` (any shape)."""
        t = np.asarray(t, dtype=float)
        if t.ndim == 0:
            t = t[()]  # a numpy scalar: the same arithmetic, ~2x cheaper than on 0-d arrays
        f = self.offset + self.rate * t
        df = self.rate + 0.0 * t
        ddf = 0.0 * t
        for A, w, p in zip(self.amplitudes, self.frequencies, self.phases, strict=True):
            arg = w * t + p
            s, c = np.sin(arg), np.cos(arg)
            f = f + A * s
            df = df + A * w * c
            ddf = ddf - A * w * w * s
        return f, df, ddf


@dataclass(frozen=True)
class ReferenceTrajectory:
    """A reference: ``ref(t)`` returns a :class:`~geocbf_spec.rows.Reference` (batched over t)."""

    kind: str
    fn: Callable[[Array], tuple[Array, Array, Array]]
    time_varying: bool
    family: tuple[str, tuple[Any, ...]] | None = None
    """The family and its parameters (``make_reference``), for the compiled step kernel; None
    for a user-made ``fn`` (the kernel then receives each sample from ``fn``)."""

    def __call__(self, t: ArrayLike) -> Reference:
        p, xi, a = self.fn(np.asarray(t, dtype=float))
        return Reference(p, xi, a)


def circle_frame(axis: ArrayLike) -> Array:
    """Rotation with columns ``(e1', e2', axis)`` of the S2 circle family (SPEC.md)."""
    n = np.asarray(axis, dtype=float)
    n = n / np.linalg.norm(n)
    base = np.array([0.0, 1.0, 0.0]) if abs(n[0]) > 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = base - (base @ n) * n
    e1 = e1 / np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return np.column_stack([e1, e2, n])


def _const(point: Array, n: int) -> Callable:
    def fn(t: Array) -> tuple[Array, Array, Array]:
        S = t.shape
        p = np.broadcast_to(point, (*S, *point.shape))
        z = np.zeros((*S, n))
        return p, z, z

    return fn


def constant_reference(point: ArrayLike, input_dim: int) -> ReferenceTrajectory:
    """The constant reference at ``point`` on any manifold: ``(point, 0, 0)``, the rates having
    ``input_dim`` velocity coordinates (the manifold's ``input_dim``)."""
    target = np.asarray(point, dtype=float)
    return ReferenceTrajectory(
        "constant", _const(target, int(input_dim)), False, ("constant", (target,))
    )


def _sines(sx: SignalFn, sy: SignalFn, sz: SignalFn) -> Callable:
    def fn(t: Array) -> tuple[Array, Array, Array]:
        # (value, rate, acceleration), each stacked over the x, y, z signals
        return tuple(stack_last(list(c)) for c in zip(sx(t), sy(t), sz(t), strict=True))  # type: ignore[return-value]

    return fn


def _spherical(th: SignalFn, ph: SignalFn, R0: Array) -> Callable:
    def fn(t: Array) -> tuple[Array, Array, Array]:
        a, da, dda = th(t)
        b, db, ddb = ph(t)
        sa, ca, sb, cb = np.sin(a), np.cos(a), np.sin(b), np.cos(b)
        z = np.zeros_like(a)
        u = stack_last([sa * cb, sa * sb, ca])
        u_a = stack_last([ca * cb, ca * sb, -sa])
        u_b = stack_last([-sa * sb, sa * cb, z])
        u_ab = stack_last([-ca * sb, ca * cb, z])
        u_bb = stack_last([-sa * cb, -sa * sb, z])
        da_, db_, dda_, ddb_ = (x[..., None] for x in (da, db, dda, ddb))
        v = da_ * u_a + db_ * u_b
        acc = dda_ * u_a + ddb_ * u_b - da_**2 * u + 2 * da_ * db_ * u_ab + db_**2 * u_bb
        return matvec(R0, u), matvec(R0, v), matvec(R0, acc)

    return fn


def _rot(axis: int, ang: Array) -> Array:
    c, s = np.cos(ang), np.sin(ang)
    o, z = np.ones_like(ang), np.zeros_like(ang)
    if axis == 0:
        rows = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == 1:
        rows = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        rows = [[c, -s, z], [s, c, z], [z, z, o]]
    m = np.array(rows)  # (3, 3, *S)
    return m if m.ndim == 2 else np.moveaxis(m, (0, 1), (-2, -1))


def _zyx(sy: SignalFn, sp: SignalFn, sr: SignalFn, R0: Array) -> Callable:
    def fn(t: Array) -> tuple[Array, Array, Array]:
        y, dy, ddy = sy(t)
        p, dp, ddp = sp(t)
        r, dr, ddr = sr(t)
        R = R0 @ _rot(2, y) @ _rot(1, p) @ _rot(0, r)
        sp_, cp, sr_, cr = np.sin(p), np.cos(p), np.sin(r), np.cos(r)
        # Body rate of Rz(y) Ry(p) Rx(r) and its derivative.
        W = stack_last([dr - dy * sp_, dp * cr + dy * sr_ * cp, -dp * sr_ + dy * cr * cp])
        dW = stack_last(
            [
                ddr - ddy * sp_ - dy * dp * cp,
                ddp * cr - dp * dr * sr_ + ddy * sr_ * cp + dy * (dr * cr * cp - dp * sr_ * sp_),
                -ddp * sr_ - dp * dr * cr + ddy * cr * cp - dy * (dr * sr_ * cp + dp * cr * sp_),
            ]
        )
        return R, W, dW

    return fn


def _spin(R0: Array, omega: Array) -> Callable:
    def fn(t: Array) -> tuple[Array, Array, Array]:
        R = R0 @ exp_so3(t[..., None] * omega)
        W = np.broadcast_to(omega, (*t.shape, *omega.shape))
        return R, W, np.zeros(W.shape)

    return fn


def _mat(x: Sequence | None) -> Array:
    return np.eye(3) if x is None else np.asarray(x, dtype=float)


def make_reference(ref: Any, *, input_dim: int | None = None) -> ReferenceTrajectory:
    """Build a :class:`ReferenceTrajectory` from a spec ``reference`` model.

    ``input_dim`` is the manifold's velocity dimension (the rates of a constant reference); None
    takes it from the point: a spec point is a 3-vector (R3, S2) or a rotation matrix (SO3),
    whose last axis has as many entries as the velocity has coordinates on every spec manifold.
    The other families are manifold specific (their dimensions are the family's own).
    """
    kind = ref.kind
    S = SignalFn.from_spec
    if kind == "constant":
        point = getattr(ref, "point", None)
        target = np.asarray(point if point is not None else ref.attitude, dtype=float)
        n = int(target.shape[-1]) if input_dim is None else input_dim
        return constant_reference(target, n)
    if kind == "sines":
        sig = (S(ref.x), S(ref.y), S(ref.z))
        return ReferenceTrajectory(kind, _sines(*sig), True, ("sines", sig))
    if kind == "spherical":
        sph = (S(ref.theta), S(ref.phi), _mat(ref.frame))
        return ReferenceTrajectory(kind, _spherical(*sph), True, ("spherical", sph))
    if kind == "circle":
        th = SignalFn(offset=float(ref.half_angle))
        ph = SignalFn(offset=float(ref.phase), rate=float(ref.rate))
        sph = (th, ph, circle_frame(ref.axis))
        return ReferenceTrajectory(kind, _spherical(*sph), True, ("spherical", sph))
    if kind == "zyx":
        zyx = (S(ref.yaw), S(ref.pitch), S(ref.roll), _mat(ref.frame))
        return ReferenceTrajectory(kind, _zyx(*zyx), True, ("zyx", zyx))
    if kind == "spin":
        spin = (_mat(ref.attitude), np.asarray(ref.omega, dtype=float))
        return ReferenceTrajectory(kind, _spin(*spin), True, ("spin", spin))
    raise ValueError(f"unknown reference kind {kind!r}")
