"""The generic CLF/CBF construction (MATH.md section 2), written once over the manifold protocol.

Everything is batched: ``q`` has shape ``(..., *point_shape)`` and ``xi`` ``(..., n)`` (``n`` the
manifold's ``input_dim``); the ``l`` constraint rows are obtained by broadcasting the state against
the ``l`` centres. A single state is a batch with no leading axes -- there is no second copy of the
mathematics.

Per-manifold formulas in MATH.md section 3 are *consequences* of these generic ones; the tests
check them against each other and against finite differences.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from .errors import UsageError
from .manifolds.base import Array, Manifold, dot, matvec
from .shapes.ball import Ball
from .shapes.base import Shape

__all__ = [
    "CLFParams",
    "ConstraintSet",
    "Reference",
    "Rows",
    "ShapeBlock",
    "cbf_rows",
    "clf_rows",
    "evaluate_rows",
    "pd_feedback",
]


@dataclass(frozen=True, eq=False)
class ShapeBlock:
    """``k`` constraints of one shape and their positions ``index`` in the user's order.

    Attributes
    ----------
    shape
        The :class:`~geocbf_spec.shapes.Shape` (stacked parameters of the ``k`` constraints).
    index
        ``(k,)`` integer positions of the block's constraints in :attr:`ConstraintSet.names`
        (read-only).
    """

    shape: Shape
    index: NDArray[np.intp]

    def __post_init__(self) -> None:
        if not isinstance(self.shape, Shape):
            raise UsageError(
                f"ShapeBlock: shape: expected a Shape (geocbf_spec.shapes), got "
                f"{type(self.shape).__name__}"
            )
        idx = np.asarray(self.index)
        if idx.size and idx.dtype.kind not in "iu":
            raise UsageError(f"ShapeBlock: index: expected integers, got dtype {idx.dtype}")
        idx = np.array(idx, dtype=np.intp)
        if idx.shape != (self.shape.size,):
            raise UsageError(
                f"ShapeBlock: index: expected shape ({self.shape.size},) for a {self.shape.name} "
                f"block of {self.shape.size} constraints, got {np.shape(self.index)}"
            )
        idx.setflags(write=False)
        object.__setattr__(self, "index", idx)


def _params(x: Any, name: str, l: int) -> Array:
    try:
        a = np.array(x, dtype=float)
    except (TypeError, ValueError):
        raise UsageError(
            f"ConstraintSet: {name}: expected {l} real numbers, got {type(x).__name__}"
        ) from None
    if a.shape != (l,):
        raise UsageError(
            f"ConstraintSet: {name}: expected shape ({l},) for {l} constraints, got {a.shape}"
        )
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False, init=False)
class ConstraintSet:
    """The ``l`` constraints: names, CBF gains and the shape blocks that define ``g_i``.

    Two constructors:

    * ``ConstraintSet(names, centers, b, sign, gamma, mu)`` (the paper's form): one block of
      fixed :class:`~geocbf_spec.shapes.ball.Ball` constraints ``g_i = s_i (b_i - Psi(q, q_i))``;
    * ``ConstraintSet(names, sign, gamma, mu, blocks=(ShapeBlock(...), ...))`` (``sign``,
      ``gamma``, ``mu`` positional or by keyword): any shapes; the blocks' indices together are a
      permutation of ``0 .. l-1``.

    Attributes
    ----------
    names
        Constraint names, in the user's order.
    sign, gamma, mu
        ``(l,)`` signs ``s_i`` (``+1`` keep inside), gains ``gamma_i`` (0 for relative-degree-1
        shapes) and ``mu_i``; read-only.
    blocks
        The :class:`ShapeBlock` s.
    centers, b
        ``(l, *point_shape)`` and ``(l,)``: only for sets of fixed balls (the paper's
        constraints); other sets raise :class:`UsageError` (use :attr:`blocks`).
    """

    names: tuple[str, ...]
    sign: Array
    gamma: Array
    mu: Array
    blocks: tuple[ShapeBlock, ...]
    in_order: bool = field(init=False, repr=False)
    """One block covering every constraint in order (its rows need no scatter)."""

    def __init__(
        self,
        names: Any,
        centers: Any = None,
        b: Any = None,
        sign: Any = None,
        gamma: Any = None,
        mu: Any = None,
        *,
        blocks: Any = None,
    ) -> None:
        if isinstance(names, str) or not isinstance(names, Sequence):
            raise UsageError(
                f"ConstraintSet: names: expected a sequence of strings, got {type(names).__name__}"
            )
        nm = tuple(names)
        if not all(isinstance(n, str) for n in nm):
            raise UsageError("ConstraintSet: names: expected strings only")
        l = len(nm)
        if blocks is not None and gamma is None and mu is None and sign is not None:
            # the block form written positionally: ConstraintSet(names, sign, gamma, mu, blocks=)
            centers, b, sign, gamma, mu = None, None, centers, b, sign
        missing = [k for k, v in (("sign", sign), ("gamma", gamma), ("mu", mu)) if v is None]
        if blocks is None:
            missing += [k for k, v in (("centers", centers), ("b", b)) if v is None]
        if missing:
            raise UsageError(
                f"ConstraintSet: missing {', '.join(missing)}: give (names, centers, b, sign, "
                "gamma, mu) or (names, sign=, gamma=, mu=, blocks=)"
            )
        s = _params(sign, "sign", l)
        g = _params(gamma, "gamma", l)
        m = _params(mu, "mu", l)
        if blocks is None:
            try:
                shp: tuple[int, ...] | None = np.shape(centers)
            except ValueError:  # ragged: Ball names it
                shp = None
            if shp is not None and (not shp or shp[0] != l):
                raise UsageError(
                    f"ConstraintSet: centers: expected {l} centres (shape ({l}, *point_shape)) "
                    f"for {l} names, got shape {np.shape(centers)}"
                )
            ball = Ball(None, centers, b, s)
            bl: tuple[ShapeBlock, ...] = (ShapeBlock(ball, np.arange(l)),)
        else:
            if centers is not None or b is not None:
                raise UsageError(
                    "ConstraintSet: give either centers and b (one block of fixed balls) or "
                    "blocks, not both"
                )
            bl = tuple(blocks)
            for j, blk in enumerate(bl):
                if not isinstance(blk, ShapeBlock):
                    raise UsageError(
                        f"ConstraintSet: blocks[{j}]: expected a ShapeBlock, got "
                        f"{type(blk).__name__}"
                    )
            allidx = np.concatenate([blk.index for blk in bl]) if bl else np.zeros(0, np.intp)
            if not np.array_equal(np.sort(allidx), np.arange(l)):
                raise UsageError(
                    f"ConstraintSet: blocks: the blocks' indices must be a permutation of "
                    f"0..{l - 1} (each constraint in exactly one block), got {allidx.tolist()}"
                )
            for j, blk in enumerate(bl):
                if not np.array_equal(np.asarray(blk.shape.sign), s[blk.index]):
                    raise UsageError(
                        f"ConstraintSet: blocks[{j}] ({blk.shape.name}): its signs "
                        f"{np.asarray(blk.shape.sign).tolist()} differ from sign at its indices "
                        f"{s[blk.index].tolist()}"
                    )
        for k, v in (("names", nm), ("sign", s), ("gamma", g), ("mu", m), ("blocks", bl)):
            object.__setattr__(self, k, v)
        whole = len(bl) == 1 and np.array_equal(bl[0].index, np.arange(l))
        object.__setattr__(self, "in_order", whole)

    @property
    def size(self) -> int:
        """Number of constraints ``l``."""
        return len(self.names)

    @property
    def moving(self) -> bool:
        """Some constraint depends on ``t`` (a moving centre or direction)."""
        return any(blk.shape.moving for blk in self.blocks)

    @property
    def fixed_balls(self) -> bool:
        """Every constraint is a :class:`~geocbf_spec.shapes.ball.Ball` with a fixed centre."""
        return all(type(blk.shape) is Ball and not blk.shape.moving for blk in self.blocks)

    def _balls(self, what: str) -> tuple[tuple[Ball, NDArray[np.intp]], ...]:
        if not self.fixed_balls:
            kinds = sorted({blk.shape.name + (" (moving)" if blk.shape.moving else "")
                            for blk in self.blocks})  # fmt: skip
            raise UsageError(
                f"ConstraintSet.{what}: only a set of fixed balls has {what}; this one has "
                f"{', '.join(kinds)} constraints: use cs.blocks (each ShapeBlock's shape and "
                "index)"
            )
        return tuple((cast(Ball, blk.shape), blk.index) for blk in self.blocks)

    @property
    def centers(self) -> Array:
        """``(l, *point_shape)`` centres of a set of fixed balls (read-only)."""
        balls = self._balls("centers")
        if len(balls) == 1 and self.in_order:
            return balls[0][0].centers
        ps = balls[0][0].centers.shape[1:] if balls else ()
        out = np.empty((self.size, *ps))
        for ball, idx in balls:
            out[idx] = ball.centers
        out.setflags(write=False)
        return out

    @property
    def b(self) -> Array:
        """``(l,)`` levels of a set of fixed balls (read-only)."""
        balls = self._balls("b")
        if len(balls) == 1 and self.in_order:
            return balls[0][0].b
        out = np.empty(self.size)
        for ball, idx in balls:
            out[idx] = ball.b
        out.setflags(write=False)
        return out

    def describe(self, i: int) -> str:
        """One line for constraint ``i``: its shape's ``describe``."""
        for blk in self.blocks:
            hit = np.flatnonzero(blk.index == i)
            if hit.size:
                return blk.shape.describe(int(hit[0]))
        raise UsageError(f"ConstraintSet.describe: index {i} out of range 0..{self.size - 1}")

    def with_manifold(self, man: Manifold) -> ConstraintSet:
        """The same set with its legacy balls bound to ``man`` (checks their centres' shape)."""
        blocks = tuple(
            ShapeBlock(blk.shape.with_manifold(man), blk.index)
            if isinstance(blk.shape, Ball)
            else blk
            for blk in self.blocks
        )
        if all(a.shape is b.shape for a, b in zip(blocks, self.blocks, strict=True)):
            return self
        return ConstraintSet(
            self.names, sign=self.sign, gamma=self.gamma, mu=self.mu, blocks=blocks
        )


@dataclass(frozen=True)
class CLFParams:
    """Gains of ``V = alpha Psi + 1/2 <<e_v, e_v>> + eps <e_q, e_v>`` and its decay rate ``eta``."""

    alpha: float
    eps: float
    eta: float

    def c1(self, lambda_min: float) -> float:
        """Positivity constant: ``V >= c1 (Psi + 1/2 ||e_v||_M^2)`` (MATH.md section 2)."""
        a = self.alpha
        return (a + 1.0) / 2.0 - float(np.sqrt(((a - 1.0) / 2.0) ** 2 + self.eps**2 / lambda_min))


@dataclass(frozen=True)
class Reference:
    """A reference sample ``(p, xi_p, a_p)`` in the manifold's own representation.

    R3/S2: ``(q_d, v_d, a_d)``; SO3: ``(R_d, W_d, Wdot_d)``. Arrays may carry batch axes.
    """

    p: Array
    xi: Array
    a: Array


@dataclass(frozen=True)
class Rows:
    """The CLF/CBF rows at a state (MATH.md section 2), with leading batch shape ``S``.

    Attributes
    ----------
    V : (S)
        CLF value.
    psi0 : (S, n), psi1 : (S)
        ``dV/dt = psi0 . u + psi1`` (psi1 excludes ``eta V``).
    u_ff : (S, n)
        Feed-forward input.
    g, h : (S, l)
        Constraints and extended constraints.
    phi0 : (S, l, n), phi1 : (S, l)
        ``dh_i/dt = phi0_i . u + phi1_i`` (phi1 excludes ``mu h^3``).
    e_q, e_v : (S, n)
        Configuration and velocity tracking errors (``n`` the manifold's ``input_dim``).
    psi : (S)
        ``Psi(q, q_d)``.
    """

    V: Array
    psi0: Array
    psi1: Array
    u_ff: Array
    g: Array
    h: Array
    phi0: Array
    phi1: Array
    e_q: Array
    e_v: Array
    psi: Array


def _bshape(man: Manifold, q: Array) -> tuple[int, ...]:
    return q.shape[: q.ndim - len(man.point_shape)]


def cbf_rows(
    man: Manifold,
    cs: ConstraintSet,
    q: Array,
    xi: Array,
    a0: Array,
    B: Array,
    t: Any = 0.0,
) -> tuple[Array, Array, Array, Array]:
    """``g, h, phi0, phi1`` of every constraint, shapes ``(S, l)`` / ``(S, l, n)``, in the user's
    order (each block's :meth:`~geocbf_spec.shapes.Shape.rows`, scattered by its index).

    ``t`` is a float or an array broadcastable to the batch shape ``S`` (moving shapes). For the
    paper's ball: ``dg_i = -s_i e(q, q_i)``; ``h_i = gamma_i g_i + dg_i . xi``; differentiating
    along ``xi' = a0 + B u`` gives ``phi0_i = B^T dg_i`` and
    ``phi1_i = gamma_i dg_i . xi - s_i (edot_i . xi + e_i . a0)``.
    """
    blocks = cs.blocks
    if cs.in_order:  # one block in order: its rows are the rows (no scatter)
        return blocks[0].shape.rows(man, t, q, xi, a0, B, cs.gamma)
    parts = [
        (blk.index, blk.shape.rows(man, t, q, xi, a0, B, cs.gamma[blk.index])) for blk in blocks
    ]
    if not all(isinstance(x, np.ndarray | np.generic) for _, r in parts for x in r):
        # array-like rows (the interval enclosures of verify --certify): no in-place scatter;
        # the blocks' rows side by side, then put in the user's order (floats take the path below)
        inv = np.argsort(np.concatenate([idx for idx, _ in parts]))
        g, h, phi0, phi1 = (np.concatenate([r[j] for _, r in parts], axis=-1 - (j == 2))
                            for j in range(4))  # fmt: skip
        return g[..., inv], h[..., inv], phi0[..., inv, :], phi1[..., inv]
    S = np.broadcast_shapes(*(r[0].shape[:-1] for _, r in parts))
    n = B.shape[-1]
    l = cs.size
    g, h, phi1 = np.empty((*S, l)), np.empty((*S, l)), np.empty((*S, l))
    phi0 = np.empty((*S, l, n))
    for idx, (gb, hb, p0b, p1b) in parts:
        g[..., idx] = gb
        h[..., idx] = hb
        phi0[..., idx, :] = p0b
        phi1[..., idx] = p1b
    return g, h, phi0, phi1


def clf_rows(
    man: Manifold,
    clf: CLFParams,
    q: Array,
    xi: Array,
    ref: Reference,
    a0: Array,
    B: Array,
) -> tuple[Array, Array, Array, Array, Array, Array, Array]:
    """``V, psi0, psi1, u_ff, e_q, e_v, Psi`` for tracking ``ref``.

    With ``e_v = xi - T xi_d`` and ``w = M e_v + eps e_q``: ``psi0 = B^T w`` and
    ``psi1 = alpha e_q . e_v + w . (a0 - d/dt(T xi_d)) + eps edot_q . e_v`` (the compatibility
    ``d/dt Psi = e_q . e_v`` is a manifold contract). ``u_ff = B^+ (d/dt(T xi_d) - a0)`` makes
    ``e_v' = 0`` along the tangent space, so the reference is a solution and ``||e_v||_M`` is
    conserved.
    """
    psi = man.psi(q, ref.p)
    e_q = man.error(q, ref.p)
    e_v = xi - man.transport(q, ref.p, ref.xi)
    Tdot = man.transport_rate(q, xi, ref.p, ref.xi, ref.a)
    edot = man.error_rate(q, xi, ref.p, ref.xi)
    Mev = matvec(man.M, e_v)
    w = Mev + clf.eps * e_q
    V = clf.alpha * psi + 0.5 * dot(e_v, Mev) + clf.eps * dot(e_q, e_v)
    psi0 = matvec(B.swapaxes(-1, -2), w)
    psi1 = clf.alpha * dot(e_q, e_v) + dot(w, a0 - Tdot) + clf.eps * dot(edot, e_v)
    u_ff = matvec(man.input_pinv(q), Tdot - a0)
    return V, psi0, psi1, u_ff, e_q, e_v, psi


def evaluate_rows(
    man: Manifold,
    cs: ConstraintSet,
    clf: CLFParams,
    q: Array,
    xi: Array,
    ref: Reference,
    t: Any = 0.0,
) -> Rows:
    """All rows at ``(t, q, xi)`` (batched) against the reference sample ``ref`` (taken at ``t``
    by the caller); ``t`` (a float or an array broadcastable to the batch shape) is the time of
    moving constraints."""
    q = np.asarray(q, dtype=float)
    xi = np.asarray(xi, dtype=float)
    a0 = man.drift(q, xi)
    B = man.input_matrix(q)
    V, psi0, psi1, u_ff, e_q, e_v, psi = clf_rows(man, clf, q, xi, ref, a0, B)
    if cs.size:
        g, h, phi0, phi1 = cbf_rows(man, cs, q, xi, a0, B, t)
    else:
        S = _bshape(man, q)
        g = h = phi1 = np.zeros((*S, 0))
        phi0 = np.zeros((*S, 0, B.shape[-1]))
    return Rows(V, psi0, psi1, u_ff, g, h, phi0, phi1, e_q, e_v, psi)


def pd_feedback(man: Manifold, q: Array, e_q: Array, e_v: Array, kp: float, kd: float) -> Array:
    """Geometric PD feedback ``v = -B^+ M^-1 (kp e_q + kd M e_v)`` (MATH.md section 4).

    It is the input that adds the acceleration ``-M^-1 (kp e_q + kd M e_v)``: on R3 this is
    ``-kp e_q - kd m e_v``, on S2 ``-m l (kp e_q + kd e_v)``, on SO3 ``-kp e_R - kd J e_W``.
    """
    acc = -matvec(man.M_inv, kp * e_q) - kd * e_v
    return matvec(man.input_pinv(q), acc)
