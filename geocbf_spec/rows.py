"""The generic CLF/CBF construction (MATH.md section 2), written once over the manifold protocol.

Everything is batched: ``q`` has shape ``(..., *point_shape)`` and ``xi`` ``(..., 3)``; the ``l``
constraint rows are obtained by broadcasting the state against the ``l`` centres. A single state is
a batch with no leading axes -- there is no second copy of the mathematics.

Per-manifold formulas in MATH.md section 3 are *consequences* of these generic ones; the tests
check them against each other and against finite differences.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .manifolds.base import Array, Manifold, dot, matvec

__all__ = [
    "CLFParams",
    "ConstraintSet",
    "Reference",
    "Rows",
    "cbf_rows",
    "clf_rows",
    "evaluate_rows",
    "pd_feedback",
]


@dataclass(frozen=True)
class ConstraintSet:
    """The ``l`` constraints ``g_i = s_i (b_i - Psi(q, q_i))`` with their CBF gains.

    Attributes
    ----------
    names
        Constraint names, in order.
    centers
        ``(l, *point_shape)`` centres ``q_i``.
    b, sign, gamma, mu
        ``(l,)`` levels ``b_i``, signs ``s_i = (-1)^delta_i``, gains ``gamma_i`` and ``mu_i``.
    """

    names: tuple[str, ...]
    centers: Array
    b: Array
    sign: Array
    gamma: Array
    mu: Array

    @property
    def size(self) -> int:
        """Number of constraints ``l``."""
        return len(self.names)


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
    psi0 : (S, 3), psi1 : (S)
        ``dV/dt = psi0 . u + psi1`` (psi1 excludes ``eta V``).
    u_ff : (S, 3)
        Feed-forward input.
    g, h : (S, l)
        Constraints and extended constraints.
    phi0 : (S, l, 3), phi1 : (S, l)
        ``dh_i/dt = phi0_i . u + phi1_i`` (phi1 excludes ``mu h^3``).
    e_q, e_v : (S, 3)
        Configuration and velocity tracking errors.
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
    man: Manifold, cs: ConstraintSet, q: Array, xi: Array, a0: Array, B: Array
) -> tuple[Array, Array, Array, Array]:
    """``g, h, phi0, phi1`` for every constraint, shapes ``(S, l)`` / ``(S, l, 3)``.

    ``dg_i = -s_i e(q, q_i)``; ``h_i = gamma_i g_i + dg_i . xi``; differentiating along
    ``xi' = a0 + B u`` gives ``phi0_i = B^T dg_i`` and
    ``phi1_i = gamma_i dg_i . xi - s_i (edot_i . xi + e_i . a0)``.
    """
    nd = len(man.point_shape)
    # (S, 1, *ps) against centres (l, *ps); reshape is ~20x cheaper than np.expand_dims here
    qb = q.reshape((*q.shape[: q.ndim - nd], 1, *q.shape[q.ndim - nd :]))
    xib = xi[..., None, :]
    s = cs.sign
    e = man.error(qb, cs.centers)
    edot = man.error_rate(qb, xib, cs.centers, np.zeros(3))
    g = s * (cs.b - man.psi(qb, cs.centers))
    dg = -s[:, None] * e
    dgxi = dot(dg, xib)
    h = cs.gamma * g + dgxi
    phi0 = np.matmul(dg, B)  # rows dg^T B  <=>  B^T dg
    phi1 = cs.gamma * dgxi - s * (dot(edot, xib) + dot(e, a0[..., None, :]))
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
    man: Manifold, cs: ConstraintSet, clf: CLFParams, q: Array, xi: Array, ref: Reference
) -> Rows:
    """All rows at ``(q, xi)`` (batched) against the reference sample ``ref``."""
    q = np.asarray(q, dtype=float)
    xi = np.asarray(xi, dtype=float)
    a0 = man.drift(q, xi)
    B = man.input_matrix(q)
    V, psi0, psi1, u_ff, e_q, e_v, psi = clf_rows(man, clf, q, xi, ref, a0, B)
    if cs.size:
        g, h, phi0, phi1 = cbf_rows(man, cs, q, xi, a0, B)
    else:
        S = _bshape(man, q)
        g = h = phi1 = np.zeros((*S, 0))
        phi0 = np.zeros((*S, 0, 3))
    return Rows(V, psi0, psi1, u_ff, g, h, phi0, phi1, e_q, e_v, psi)


def pd_feedback(man: Manifold, q: Array, e_q: Array, e_v: Array, kp: float, kd: float) -> Array:
    """Geometric PD feedback ``v = -B^+ M^-1 (kp e_q + kd M e_v)`` (MATH.md section 4).

    It is the input that adds the acceleration ``-M^-1 (kp e_q + kd M e_v)``: on R3 this is
    ``-kp e_q - kd m e_v``, on S2 ``-m l (kp e_q + kd e_v)``, on SO3 ``-kp e_R - kd J e_W``.
    """
    acc = -matvec(man.M_inv, kp * e_q) - kd * e_v
    return matvec(man.input_pinv(q), acc)
