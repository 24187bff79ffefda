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
from math import comb
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[Any]
"""Any numpy array (float, bool or integer)."""

__all__ = [
    "MarginResult",
    "box_margin",
    "check_margin_size",
    "margin_candidates",
    "margin_linprog",
    "scaled_rows",
]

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


def _sum_last(x: Array) -> Array:
    """Sum over a short last axis (explicit adds: numpy's reduce is slow on tiny inner axes)."""
    out = x[..., 0].copy()
    for i in range(1, x.shape[-1]):
        out += x[..., i]
    return out


def _group_eval(
    lam: Array, A: Array, B: Array, ok: Array, lo: Array, hi: Array
) -> tuple[Array, Array]:
    """``F`` of candidate multipliers ``lam (S, m, k)`` on rows ``A (S, m, k, 3)``, ``B (S, m, k)``
    (``+inf`` where ``ok`` is False), and the clipped, renormalised multipliers."""
    lam = np.maximum(lam, 0.0)
    lam /= np.maximum(_sum_last(lam), 1e-300)[..., None]
    k = lam.shape[-1]
    c = lam[..., 0, None] * A[..., 0, :]
    F = lam[..., 0] * B[..., 0]
    for i in range(1, k):
        c += lam[..., i, None] * A[..., i, :]
        F += lam[..., i] * B[..., i]
    F += _sum_last(np.maximum(lo * c, hi * c))
    return np.where(ok, F, np.inf), lam


def _normalise(w: Array, s: Array) -> tuple[Array, Array]:
    """``lambda = w / s`` and the mask of usable candidates (``s`` not ~0, ``lambda >= 0``)."""
    scale = _sum_last(np.abs(w))
    ok = np.abs(s) > 1e-13 * np.maximum(scale, 1e-300)
    lam = w / np.where(ok, s, 1.0)[..., None]
    for i in range(w.shape[-1]):
        ok &= lam[..., i] >= -_LAMBDA_TOL
    return lam, ok


def margin_candidates(l: int) -> int:
    """Candidate multipliers per state of the vertex enumeration for ``l`` rows (module doc):
    ``l`` unit vectors, ``3 C(l,2)`` ratios, ``3 C(l,3)`` cross products, ``C(l,4)`` 4-D ones."""
    return l + 3 * comb(l, 2) + 3 * comb(l, 3) + comb(l, 4)


def check_margin_size(l: int, *, what: str = "verify") -> int:
    """Refuse (:class:`~geocbf_spec.errors.UsageError`) a margin whose enumeration cannot be
    done in bounded memory and time: more than ``MAX_MARGIN_CANDIDATES`` candidates per state.

    Returns the candidate count otherwise.
    """
    from ..errors import UsageError
    from .limits import (
        MARGIN_BYTES_PER_CANDIDATE,
        MARGIN_SECONDS_PER_CANDIDATE,
        MAX_MARGIN_CANDIDATES,
    )

    n = margin_candidates(int(l))
    if n > MAX_MARGIN_CANDIDATES:
        most = max(k for k in range(1, 64) if margin_candidates(k) <= MAX_MARGIN_CANDIDATES)
        need = n * MARGIN_BYTES_PER_CANDIDATE
        secs = n * MARGIN_SECONDS_PER_CANDIDATE
        mem = f"{need / 2**30:.3g} GiB" if need >= 2**30 else f"{need / 2**20:.3g} MiB"
        raise UsageError(
            f"{what}: {l} constraints need {n:.3g} candidate multipliers per state in the exact "
            f"margin (l + 3 C(l,2) + 3 C(l,3) + C(l,4); about {mem} and {secs:.3g} s per sampled "
            f"state), above the limit MAX_MARGIN_CANDIDATES = {MAX_MARGIN_CANDIDATES} (at most "
            f"{most} constraints); verify a spec with at most {most} constraints (check and "
            "simulate have no such limit)"
        )
    return n


def _block_size(l: int) -> int:
    """States per block of :func:`box_margin` (working memory below ``MARGIN_BLOCK_BYTES``)."""
    from .limits import MARGIN_BLOCK_BYTES, MARGIN_BYTES_PER_CANDIDATE

    return max(1, MARGIN_BLOCK_BYTES // (MARGIN_BYTES_PER_CANDIDATE * margin_candidates(l)))


@lru_cache(maxsize=64)
def _subsets(l: int, k: int) -> Array:
    return np.array(list(combinations(range(l), k)), dtype=np.intp).reshape(-1, k)


def box_margin(a: Array, b: Array, lo: Array, hi: Array) -> MarginResult:
    """Exact ``m = max_{lo <= u <= hi} min_i (a_i . u + b_i)`` for every state (module doc).

    All candidates of one support size are evaluated in one vectorised pass (``k = 1``: unit
    multipliers; ``k = 2``: ratios; ``k = 3``: cross products; ``k = 4``: the 4-D generalised
    cross product from 3x3 triple products).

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
    check_margin_size(l, what="box_margin")
    block = _block_size(l)
    if S > block:  # exact: every state is independent; bounded memory, cache-sized blocks
        parts = [box_margin(a[i : i + block], b[i : i + block], lo, hi) for i in range(0, S, block)]
        return MarginResult(
            np.concatenate([p.margin for p in parts]), np.concatenate([p.lam for p in parts])
        )
    return _box_margin(a, b, lo, hi)


def _box_margin(a: Array, b: Array, lo: Array, hi: Array) -> MarginResult:
    """:func:`box_margin` of one block of states."""
    S, l = b.shape
    groups: list[tuple[Array, Array, Array]] = []  # (F (S, m), lam (S, m, k), supports (m, k))
    # k = 1: lambda = e_i
    F1 = b + _sum_last(np.maximum(lo * a, hi * a))
    groups.append((F1, np.ones((S, l, 1)), _subsets(l, 1)))
    if l >= 2:  # k = 2, one zero coordinate j: lambda_1 a_1j + lambda_2 a_2j = 0
        P = _subsets(l, 2)
        A = a[:, P, :]  # (S, np, 2, 3)
        a1, a2 = A[:, :, 0, :], A[:, :, 1, :]  # (S, np, 3) over j
        w = np.stack([a2, -a1], axis=-1)  # (S, np, 3j, 2)
        lam, ok = _normalise(w, a2 - a1)
        m = P.shape[0] * 3
        Ab = np.broadcast_to(A[:, :, None], (S, P.shape[0], 3, 2, 3)).reshape(S, m, 2, 3)
        Bb = np.broadcast_to(b[:, P][:, :, None], (S, P.shape[0], 3, 2)).reshape(S, m, 2)
        F, lam = _group_eval(lam.reshape(S, m, 2), Ab, Bb, ok.reshape(S, m), lo, hi)
        groups.append((F, lam, np.repeat(P, 3, axis=0)))
    if l >= 3:  # k = 3, two zero coordinates: lambda orthogonal to two columns
        T = _subsets(l, 3)
        A = a[:, T, :]  # (S, nt, 3 supp, 3 coord)
        ws = [np.cross(A[..., j1], A[..., j2]) for j1, j2 in ((0, 1), (0, 2), (1, 2))]
        w = np.stack(ws, axis=2)  # (S, nt, 3J, 3)
        lam, ok = _normalise(w, _sum_last(w))
        m = T.shape[0] * 3
        Ab = np.broadcast_to(A[:, :, None], (S, T.shape[0], 3, 3, 3)).reshape(S, m, 3, 3)
        Bb = np.broadcast_to(b[:, T][:, :, None], (S, T.shape[0], 3, 3)).reshape(S, m, 3)
        F, lam = _group_eval(lam.reshape(S, m, 3), Ab, Bb, ok.reshape(S, m), lo, hi)
        groups.append((F, lam, np.repeat(T, 3, axis=0)))
    if l >= 4:  # k = 4, all three coordinates zero: the generalised cross product
        Q = _subsets(l, 4)
        A = a[:, Q, :]  # (S, nq, 4 supp, 3 coord)
        cols = np.swapaxes(A, -1, -2)  # (S, nq, 3 coord, 4 supp)
        ws = []
        for i in range(4):
            idx = [k for k in range(4) if k != i]
            r = cols[..., idx]  # (S, nq, 3, 3): rows are the coordinates
            det = _sum_last(r[..., 0, :] * np.cross(r[..., 1, :], r[..., 2, :]))
            ws.append((-1) ** i * det)
        w = np.stack(ws, axis=-1)  # (S, nq, 4)
        lam, ok = _normalise(w, _sum_last(w))
        F, lam = _group_eval(lam, A, b[:, Q], ok, lo, hi)
        groups.append((F, lam, Q))
    best = np.full(S, np.inf)
    best_lam = np.zeros((S, l))
    rows = np.arange(S)
    for F, lam, supp in groups:
        j = np.argmin(F, axis=1)
        Fj = F[rows, j]
        better = Fj < best
        if better.any():
            best = np.where(better, Fj, best)
            r = rows[better]
            best_lam[r] = 0.0
            best_lam[r[:, None], supp[j[better]]] = lam[r, j[better]]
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
