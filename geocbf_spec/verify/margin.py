"""Exact feasibility margin of the hard CBF rows over an input box, batched over states.

For one state with unit-scaled rows ``a_i . u + b_i >= 0`` (``a_i = phi0_i / |phi0_i|``,
``b_i = (phi1_i + mu_i h_i^3) / |phi0_i|``) and the box ``lo <= u <= hi``, the margin is

    m = max_{u in box} min_i (a_i . u + b_i).

``m >= 0`` iff the hard QP is feasible; ``m`` is then the largest common slack (a distance in
u-space, in input units). By LP duality (min-max over two compact convex sets, bilinear),

    m = min_{lambda in simplex} F(lambda),
    F(lambda) = sum_i lambda_i b_i + sum_j max(lo_j c_j, hi_j c_j),   c = sum_i lambda_i a_i.

``F`` is convex and piecewise linear; its pieces are the sign patterns of ``c``. Its minimum over
the simplex is attained at a vertex of that arrangement: a support ``S`` (``|S| = k``) and ``k - 1``
coordinates ``j`` with ``c_j = 0`` (with ``sum lambda = 1``, ``k`` equations in ``k`` unknowns).
There are 3 coordinates, so ``k <= 4``. Every such ``lambda`` with ``lambda >= 0`` gives an upper
bound ``F(lambda) >= m`` (weak duality) and the smallest one is ``m``. The candidates are solved
in closed form (``k = 1``: a unit vector; ``k = 2``: a ratio; ``k = 3``: a cross product;
``k = 4``: the 4-D generalised cross product), all vectorised over states: no per-state Python.

A row whose coefficients are below ``degenerate`` in norm is a point of the singular set D: it is
kept unscaled (``a_i = 0``, ``b_i = phi1_i + mu_i h_i^3``) so only its sign matters.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from itertools import combinations

import numpy as np

from ..manifolds.base import Array

__all__ = ["MarginResult", "box_margin", "margin_linprog", "scaled_rows"]

_LAMBDA_TOL = 1e-12
"""A candidate multiplier counts as non-negative when ``lambda_i >= -_LAMBDA_TOL``."""


def scaled_rows(
    phi0: Array, phi1: Array, h: Array, mu: Array, degenerate: float
) -> tuple[Array, Array, Array]:
    """Unit-scaled rows ``(a, b, norm)`` of ``phi0 . u + phi1 + mu h^3 >= 0``.

    Parameters
    ----------
    phi0 : (S, l, 3)
    phi1, h : (S, l)
    mu : (l,)
    degenerate
        Rows with ``|phi0_i| < degenerate`` are points of D: ``a_i = 0`` and ``b_i`` unscaled.

    Returns
    -------
    a : (S, l, 3), b : (S, l), norm : (S, l)
        ``norm`` is ``|phi0_i|`` (the distance-like measure of D_CBF,i).
    """
    norm = np.linalg.norm(phi0, axis=-1)
    rhs = phi1 + mu * h**3
    deg = norm < degenerate
    scale = np.where(deg, 1.0, norm)
    a = np.where(deg[..., None], 0.0, phi0 / scale[..., None])
    return a, rhs / scale, norm


@lru_cache(maxsize=64)
def _candidates(l: int) -> tuple[tuple[tuple[int, ...], tuple[int, ...]], ...]:
    """Vertex candidates ``(support, zero coordinates)`` of the dual for ``l`` rows."""
    out = []
    for k in range(1, min(l, 4) + 1):
        for S in combinations(range(l), k):
            for J in combinations(range(3), k - 1):
                out.append((S, J))
    return tuple(out)


def _solve_weights(cols: list[Array], k: int) -> tuple[Array, Array]:
    """``w`` with ``w . col = 0`` for every col (``k - 1`` vectors of length ``k``, batched),
    and ``s = sum(w)``; then ``lambda = w / s`` (singular when ``s`` ~ 0)."""
    if k == 2:
        (c,) = cols  # (N, 2): lambda . c = 0
        w = np.stack([c[:, 1], -c[:, 0]], axis=-1)
    elif k == 3:
        w = np.cross(cols[0], cols[1])
    else:  # k == 4: generalised cross product of three 4-vectors
        M = np.stack(cols, axis=-2)  # (N, 3, 4)
        ws = []
        for i in range(4):
            idx = [j for j in range(4) if j != i]
            ws.append((-1) ** i * np.linalg.det(M[:, :, idx]))
        w = np.stack(ws, axis=-1)
    return w, w.sum(axis=-1)


@dataclass(frozen=True)
class MarginResult:
    """Margins of a batch of states.

    Attributes
    ----------
    margin : (S,)
        ``m(x)``; negative means the hard rows are infeasible in the box.
    lam : (S, l)
        An optimal dual multiplier: the rows with ``lam_i > 0`` are the binding ones.
    """

    margin: Array
    lam: Array


def box_margin(a: Array, b: Array, lo: Array, hi: Array) -> MarginResult:
    """Exact ``m = max_{lo <= u <= hi} min_i (a_i . u + b_i)`` for every state (module doc).

    Parameters
    ----------
    a : (S, l, 3), b : (S, l)
        Rows (any positive scaling; use :func:`scaled_rows`).
    lo, hi : (3,)
        The input box.

    Returns
    -------
    MarginResult
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    S, l = b.shape
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    if l == 0:
        return MarginResult(np.full(S, np.inf), np.zeros((S, 0)))
    best = np.full(S, np.inf)
    best_lam = np.zeros((S, l))
    for supp, J in _candidates(l):
        k = len(supp)
        sidx = list(supp)
        if k == 1:
            lam_s = np.ones((S, 1))
            ok = np.ones(S, dtype=bool)
        else:
            cols = [a[:, sidx, j] for j in J]
            w, s = _solve_weights(cols, k)
            scale = np.abs(w).sum(axis=-1)
            ok = np.abs(s) > 1e-13 * np.maximum(scale, 1e-300)
            lam_s = w / np.where(ok, s, 1.0)[:, None]
            ok &= (lam_s >= -_LAMBDA_TOL).all(axis=-1)
            lam_s = np.maximum(lam_s, 0.0)
            lam_s /= np.maximum(lam_s.sum(axis=-1, keepdims=True), 1e-300)
        c = np.einsum("sk,skj->sj", lam_s, a[:, sidx, :])
        F = np.einsum("sk,sk->s", lam_s, b[:, sidx]) + np.maximum(lo * c, hi * c).sum(axis=-1)
        better = ok & (F < best)
        if better.any():
            best = np.where(better, F, best)
            full = np.zeros((S, l))
            full[:, sidx] = lam_s
            best_lam = np.where(better[:, None], full, best_lam)
    return MarginResult(best, best_lam)


def margin_linprog(a: Array, b: Array, lo: Array, hi: Array) -> float:
    """The same margin for ONE state by an independent LP (scipy HiGHS): ``max t`` subject to
    ``t <= a_i . u + b_i`` and the box. For tests and the replay command, not the hot path."""
    from scipy.optimize import linprog

    a = np.asarray(a, dtype=float).reshape(-1, 3)
    b = np.asarray(b, dtype=float).reshape(-1)
    l = b.shape[0]
    if l == 0:
        return float("inf")
    # variables (u0, u1, u2, t); minimise -t; rows: t - a_i.u <= b_i
    A = np.hstack([-a, np.ones((l, 1))])
    bounds = [(float(lo[j]), float(hi[j])) for j in range(3)] + [(None, None)]
    res = linprog(
        c=[0.0, 0.0, 0.0, -1.0],
        A_ub=A,
        b_ub=b,
        bounds=bounds,
        method="highs",
        options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
    )
    if res.status != 0:  # pragma: no cover - the LP is always feasible and bounded
        raise RuntimeError(f"linprog failed: {res.message}")
    return float(-res.fun)
