"""Exact feasibility margin of the hard CBF rows over an input box, batched over states.

For one state with unit-scaled rows ``a_i . u + b_i >= 0`` (``a_i = phi0_i / |phi0_i|``,
``b_i = (phi1_i + mu_i h_i^3) / |phi0_i|``) and the box ``lo <= u <= hi`` in ``R^n``, the margin is

    m = max_{u in box} min_i (a_i . u + b_i).

``m >= 0`` iff the hard QP is feasible; ``m`` is then the largest common slack (a distance in
u-space, in input units). By LP duality (min-max over two compact convex sets, bilinear),

    m = min_{lambda in simplex} F(lambda),
    F(lambda) = sum_i lambda_i b_i + sum_j max(lo_j c_j, hi_j c_j),   c = sum_i lambda_i a_i.

Every ``lambda`` of the simplex gives an upper bound ``F(lambda) >= m`` (weak duality) and every
``u`` of the box a lower bound ``min_i (a_i . u + b_i) <= m``.

Two exact solvers, both vectorised over states (no per-state Python) in memory-bounded blocks:

* **the batched simplex** (any ``n``, any ``l``): the LP ``max s`` s.t. ``s <= a_i . u + b_i`` in
  ``n + 1`` variables, one dense compact tableau of ``(l + n + 1) x (n + 2)`` per state, all
  states pivoting in lock-step (Dantzig's rule, then Bland's rule so it terminates). A pivot
  costs ``O((l + n) n)`` per state. Every answer is certified: the returned margin is ``F`` of
  the optimal multipliers and must agree with the primal value of the optimal ``u`` to
  ``MARGIN_CERTIFICATE_GAP``; a state that fails (never seen on the tests) is re-solved by HiGHS.
* **the closed-form vertex enumeration** (``n = 3``, ``l <= MARGIN_ENUMERATION_MAX_ROWS``, where it
  is cheap, and the reference of the earlier releases): ``F`` is convex and piecewise linear, its
  minimum is attained at a support ``S`` (``|S| = k <= 4``) with ``k - 1`` coordinates of ``c``
  zero; the ``l + 3 C(l,2) + 3 C(l,3) + C(l,4)`` candidates are solved in closed form (a unit
  vector, a ratio, a cross product, the 4-D generalised cross product) and the smallest ``F``
  of the non-negative ones is ``m``.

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
    "LAMBDA_TOL",
    "SUPPORT_RATIO",
    "MarginResult",
    "box_margin",
    "check_margin_size",
    "compiled_box_margin",
    "compiled_params",
    "dual_value",
    "margin_candidates",
    "margin_cost",
    "margin_linprog",
    "scaled_rows",
]

LAMBDA_TOL = 1e-12
"""A candidate multiplier counts as non-negative when ``lambda_i >= -LAMBDA_TOL``."""

SUPPORT_RATIO = 1e-13
"""A candidate support is singular (unusable) when ``|s| <= SUPPORT_RATIO * sum |w|``."""


def scaled_rows(
    phi0: Array, phi1: Array, h: Array, mu: Array, degenerate: float
) -> tuple[Array, Array, Array]:
    """Unit-scaled rows ``(a, b, norm)`` of ``phi0 . u + phi1 + mu h^3 >= 0``.

    Parameters
    ----------
    phi0 : (S, l, n)
    phi1, h : (S, l)
    mu : (l,)
    degenerate
        Rows with ``|phi0_i| < degenerate`` are points of D: ``a_i = 0`` and ``b_i`` unscaled.

    Returns
    -------
    a : (S, l, n), b : (S, l), norm : (S, l)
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
    ok = np.abs(s) > SUPPORT_RATIO * np.maximum(scale, 1e-300)
    lam = w / np.where(ok, s, 1.0)[..., None]
    for i in range(w.shape[-1]):
        ok &= lam[..., i] >= -LAMBDA_TOL
    return lam, ok


def margin_candidates(l: int) -> int:
    """Candidate multipliers per state of the 3-D vertex enumeration (the fast path) for ``l``
    rows: ``l`` unit vectors, ``3 C(l,2)`` ratios, ``3 C(l,3)`` cross products, ``C(l,4)`` 4-D
    ones."""
    return l + 3 * comb(l, 2) + 3 * comb(l, 3) + comb(l, 4)


def uses_enumeration(l: int, n: int) -> bool:
    """The closed-form enumeration is used for ``n = 3`` and ``l <= MARGIN_ENUMERATION_MAX_ROWS``
    (where it is cheap); the batched simplex everywhere else."""
    from .limits import MARGIN_ENUMERATION_MAX_ROWS

    return n == 3 and 1 <= l <= MARGIN_ENUMERATION_MAX_ROWS


def _tableau_entries(l: int, n: int) -> int:
    """Entries of one state's simplex tableau: ``l + n`` rows and the objective, ``n + 2``
    columns (the margin, the ``n`` box coordinates and the right-hand side)."""
    return (l + n + 1) * (n + 2)


def _max_pivots(l: int, n: int) -> int:
    """Pivot budget of one state (a state still iterating after it goes to HiGHS)."""
    from .limits import MARGIN_PIVOTS_PER_ROW

    return MARGIN_PIVOTS_PER_ROW * (l + 2 * n) + 50


def margin_cost(l: int, n: int = 3) -> int:
    """Work units per state of the exact margin (the ``candidates_per_state`` of the verify
    plan): the candidate count on the enumeration path, else the tableau entries times a typical
    pivot count ``l + 2 n``. Polynomial: ``O((l + n)^2 n)``."""
    l, n = int(l), int(n)
    if uses_enumeration(l, n):
        return margin_candidates(l)
    return _tableau_entries(l, n) * (l + 2 * n + 1)


def check_margin_size(l: int, n: int = 3, *, what: str = "verify") -> int:
    """Refuse (:class:`~geocbf_spec.errors.UsageError`) a margin whose one state would not fit
    the block memory (``MARGIN_BLOCK_BYTES``) or take more than ``MAX_MARGIN_SECONDS_PER_STATE``
    by the estimate (only absurd sizes: up to about 6000 constraints with a 3-D input pass).

    Returns :func:`margin_cost` otherwise.
    """
    from ..errors import UsageError
    from .limits import (
        MARGIN_BLOCK_BYTES,
        MARGIN_BYTES_PER_ENTRY,
        MARGIN_SECONDS_PER_ENTRY_PIVOT,
        MAX_MARGIN_SECONDS_PER_STATE,
    )

    l, n = int(l), int(n)
    cost = margin_cost(l, n)
    if uses_enumeration(l, n):
        return cost
    need = _tableau_entries(l, n) * MARGIN_BYTES_PER_ENTRY
    secs = cost * MARGIN_SECONDS_PER_ENTRY_PIVOT
    if need > MARGIN_BLOCK_BYTES or secs > MAX_MARGIN_SECONDS_PER_STATE:
        mem = f"{need / 2**30:.3g} GiB" if need >= 2**30 else f"{need / 2**20:.3g} MiB"
        raise UsageError(
            f"{what}: {l} constraints with a {n}-dimensional input need a {l + n + 1} x {n + 2} "
            f"simplex tableau per state in the exact margin (about {mem} and {secs:.3g} s per "
            f"sampled state), above the limits MARGIN_BLOCK_BYTES = {MARGIN_BLOCK_BYTES} bytes "
            f"and MAX_MARGIN_SECONDS_PER_STATE = {MAX_MARGIN_SECONDS_PER_STATE:g} s; verify a "
            "spec with fewer constraints (check and simulate have no such limit)"
        )
    return cost


def _simplex_block_size(l: int, n: int) -> int:
    """States per block of the simplex (working memory below ``MARGIN_SIMPLEX_BLOCK_BYTES``)."""
    from .limits import MARGIN_BYTES_PER_ENTRY, MARGIN_SIMPLEX_BLOCK_BYTES

    per_state = MARGIN_BYTES_PER_ENTRY * (_tableau_entries(l, n) + 2 * l * n)
    return max(1, MARGIN_SIMPLEX_BLOCK_BYTES // per_state)


def box_margin(a: Array, b: Array, lo: Array, hi: Array) -> MarginResult:
    """Exact ``m = max_{lo <= u <= hi} min_i (a_i . u + b_i)`` for every state (module doc).

    For ``n = 3`` and few rows the closed-form vertex enumeration of the dual; otherwise a
    batched simplex (:func:`_simplex_margin`) whose every answer is certified by a primal point
    and a dual multiplier (a state whose certificate fails is re-solved by HiGHS). Both are
    exact to rounding and vectorised over states in memory-bounded blocks.

    Parameters
    ----------
    a : (S, l, n), b : (S, l)
        Rows (any positive scaling; use :func:`scaled_rows`).
    lo, hi : (n,)
        The input box (finite, ``lo <= hi``).

    Returns
    -------
    MarginResult
    """
    a, b, lo, hi = _box_inputs(a, b, lo, hi, "box_margin")
    S, l = b.shape
    n = lo.shape[0]
    if l == 0:
        return MarginResult(np.full(S, np.inf), np.zeros((S, 0)))
    if uses_enumeration(l, n):
        block, solve = _block_size(l), _enum_margin
    else:
        block, solve = _simplex_block_size(l, n), _simplex_margin
    if S > block:  # exact: every state is independent; bounded memory, cache-sized blocks
        parts = [solve(a[i : i + block], b[i : i + block], lo, hi) for i in range(0, S, block)]
        return MarginResult(
            np.concatenate([p.margin for p in parts]), np.concatenate([p.lam for p in parts])
        )
    return solve(a, b, lo, hi)


def _box_inputs(a: Array, b: Array, lo: Array, hi: Array, what: str) -> tuple[Array, ...]:
    """``(a, b, lo, hi)`` as float arrays of shapes ``(S, l, n)``, ``(S, l)``, ``(n,)``, ``(n,)``
    with a finite box ``lo <= hi`` and a size :func:`check_margin_size` accepts (else
    :class:`~geocbf_spec.errors.UsageError`)."""
    from ..errors import UsageError

    b = np.asarray(b, dtype=float)
    if b.ndim != 2:
        raise UsageError(f"{what}: expected b of shape (S, l), got shape {b.shape}")
    S, l = b.shape
    lo = np.asarray(lo, dtype=float).reshape(-1)
    hi = np.asarray(hi, dtype=float).reshape(-1)
    n = lo.shape[0]
    a = np.asarray(a, dtype=float)
    if a.shape != (S, l, n) or hi.shape != (n,):
        raise UsageError(
            f"{what}: expected a of shape (S, l, n) = ({S}, {l}, {n}) and lo, hi of shape "
            f"({n},), got a {a.shape}, lo {lo.shape}, hi {hi.shape}"
        )
    if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (lo <= hi).all()):
        raise UsageError(
            f"{what}: expected a finite input box with lo <= hi, got "
            f"lo {np.array2string(lo, precision=4)}, hi {np.array2string(hi, precision=4)}"
        )
    if l:
        check_margin_size(l, n, what=what)
    return a, b, lo, hi


def compiled_params(l: int, n: int) -> tuple[Array, Array] | None:
    """The configuration ``(mi, mf)`` of the compiled margin
    (:func:`geocbf_spec.fast.verify_chunk.margin_state`) for ``l`` rows and an ``n``-D input:
    the path :func:`box_margin` takes (enumeration or simplex), the pivot budget, the switch to
    Bland's rule and the tolerances, read from :mod:`.limits` now. None where the compiled
    margin does not take that path (the enumeration beyond two rows, if
    ``MARGIN_ENUMERATION_MAX_ROWS`` is raised)."""
    from ..fast import verify_chunk as V
    from . import limits as L

    l, n = int(l), int(n)
    enum = uses_enumeration(l, n)
    if enum and l > 2:
        return None
    mi = np.zeros(V.MI_SIZE, dtype=np.int64)
    mi[V.MI_ENUM] = enum
    mi[V.MI_MAXIT] = _max_pivots(l, n)
    mi[V.MI_BLAND_AT] = L.MARGIN_BLAND_AFTER * (l + 2 * n) + 20
    mf = np.zeros(V.MF_SIZE)
    mf[V.MF_LAMBDA_TOL], mf[V.MF_SUPPORT_RATIO] = LAMBDA_TOL, SUPPORT_RATIO
    mf[V.MF_PIVOT_TOL], mf[V.MF_RATIO_TIE] = L.MARGIN_PIVOT_TOL, L.MARGIN_RATIO_TIE
    mf[V.MF_RC_TOL], mf[V.MF_GAP] = L.MARGIN_REDUCED_COST_TOL, L.MARGIN_CERTIFICATE_GAP
    return mi, mf


def compiled_box_margin(a: Array, b: Array, lo: Array, hi: Array) -> MarginResult:
    """:func:`box_margin` by the compiled margin of the verify chunk, one state at a time
    (:func:`geocbf_spec.fast.verify_chunk.margins`): the same candidates or the same simplex
    (tableau, start corner, Dantzig then Bland, certificate), so the same margins and
    multipliers to rounding; a state whose certificate fails is re-solved here by HiGHS, as on
    the numpy path. Memory: the outputs and one state's tableau.

    Parameters and result as :func:`box_margin`.
    """
    a, b, lo, hi = _box_inputs(a, b, lo, hi, "compiled_box_margin")
    S, l = b.shape
    n = lo.shape[0]
    if l == 0:
        return MarginResult(np.full(S, np.inf), np.zeros((S, 0)))
    params = compiled_params(l, n)
    if params is None:
        return box_margin(a, b, lo, hi)
    from ..fast import verify_chunk as V

    margin, lam = np.zeros(S), np.zeros((S, l))
    certified = np.zeros(S, dtype=np.bool_)
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    V.margins(a, b, np.ascontiguousarray(lo), np.ascontiguousarray(hi), *params, margin, lam,
              certified)  # fmt: skip
    for s in np.flatnonzero(~certified):
        STATS["fallbacks"] += 1
        margin[s], lam[s] = _linprog_state(a[s], b[s], lo, hi)
    return MarginResult(margin, lam)


STATS: dict[str, float] = {"blocks": 0, "states": 0, "pivots": 0, "fallbacks": 0, "gap": 0.0}
"""Counters of the simplex path (blocks, states solved, lock-step pivots, HiGHS fallbacks, the
largest certificate gap ``(F - P) / scale`` seen); for the benchmark and the tests, not part of
any result."""


def dual_value(lam: Array, a: Array, b: Array, lo: Array, hi: Array) -> Array:
    """``F(lambda) = lambda . b + sum_j max(lo_j c_j, hi_j c_j)``, ``c = lambda^T a`` (module
    doc), batched: an upper bound of the margin for every ``lambda`` in the simplex."""
    c = np.einsum("sl,slj->sj", lam, a)
    return np.einsum("sl,sl->s", lam, b) + np.maximum(lo * c, hi * c).sum(axis=-1)


def _simplex_margin(a: Array, b: Array, lo: Array, hi: Array) -> MarginResult:
    """:func:`box_margin` of one block by the batched simplex, certified state by state.

    The LP ``max s`` s.t. ``s <= a_i . u + b_i`` in a compact (Tucker) tableau: ``u = c + sgn w``
    from a box corner ``c`` (the corner maximising the row of the smallest single-row bound),
    ``0 <= w <= hi - lo`` with slack rows ``z_j = (hi_j - lo_j) - w_j``, slacks ``y_i`` of the
    rows. The free ``s`` enters first on the row of the smallest value at the corner (which
    makes the basis feasible) and never leaves. Then Dantzig's rule, switched to Bland's rule
    (smallest label enters and leaves) after ``MARGIN_BLAND_AFTER`` pivots per row so no cycle
    can last; every state pivots in lock-step and leaves the batch when optimal.

    Certificate of every state: the primal point ``u`` (clipped to the box) gives the lower bound
    ``P = min_i (a_i . u + b_i)``, the multipliers of the row slacks (normalised) the upper bound
    ``F(lambda)``; the margin is ``F`` when ``F - P <= MARGIN_CERTIFICATE_GAP * scale``, else the
    state is re-solved by HiGHS (:func:`_linprog_state`).
    """
    from .limits import (
        MARGIN_BLAND_AFTER,
        MARGIN_CERTIFICATE_GAP,
        MARGIN_PIVOT_TOL,
        MARGIN_RATIO_TIE,
        MARGIN_REDUCED_COST_TOL,
    )

    S, l = b.shape
    n = lo.shape[0]
    margin = np.full(S, np.nan)
    lam_out = np.zeros((S, l))
    finite = np.isfinite(a).all(axis=(1, 2)) & np.isfinite(b).all(axis=1)
    if not finite.all():  # NaN/inf rows have no margin (NaN, no binding rows)
        sub = _simplex_margin(a[finite], b[finite], lo, hi) if finite.any() else None
        if sub is not None:
            margin[finite], lam_out[finite] = sub.margin, sub.lam
        return MarginResult(margin, lam_out)
    if S == 0:
        return MarginResult(margin, lam_out)
    R = l + n
    rhs = n + 1
    ar_n = np.arange(n)
    # the start corner: maximise the row whose single-row bound F(e_i) is smallest
    F1 = b + np.maximum(lo * a, hi * a).sum(axis=-1)
    i1 = np.argmin(F1, axis=1)
    up = a[np.arange(S), i1] > 0.0
    corner = np.where(up, hi, lo)
    sgn = np.where(up, -1.0, 1.0)
    r0 = np.einsum("slj,sj->sl", a, corner) + b
    T = np.zeros((S, R + 1, n + 2))
    T[:, :l, 0] = 1.0
    T[:, :l, 1 : n + 1] = -(a * sgn[:, None, :])
    T[:, :l, rhs] = r0
    T[:, l + ar_n, 1 + ar_n] = 1.0
    T[:, l:R, rhs] = hi - lo
    T[:, R, 0] = -1.0
    # labels: s = 0, w_j = 1 + j, y_i = 1 + n + i, z_j = 1 + n + l + j
    basic = np.broadcast_to(1 + n + np.arange(R), (S, R)).copy()
    nonb = np.broadcast_to(np.arange(n + 1), (S, n + 1)).copy()
    srow = np.argmin(r0, axis=1)  # s enters here (its row never leaves)
    _pivot(T, basic, nonb, srow, np.zeros(S, dtype=np.intp))
    idx = np.arange(S)
    big = np.iinfo(np.intp).max
    u = np.zeros((S, n))
    solved = np.zeros(S, dtype=bool)
    it, maxit, bland_at = 0, _max_pivots(l, n), MARGIN_BLAND_AFTER * (l + 2 * n) + 20
    while idx.size and it < maxit:
        d = T[:, R, : n + 1]
        if it < bland_at:
            k = np.argmin(d, axis=1)
            rows = np.arange(idx.size)
            enter = d[rows, k] < -MARGIN_REDUCED_COST_TOL
        else:
            neg = d < -MARGIN_REDUCED_COST_TOL
            k = np.argmin(np.where(neg, nonb, big), axis=1)
            enter = neg.any(axis=1)
            rows = np.arange(idx.size)
        col = T[rows, :R, k]
        elig = col > MARGIN_PIVOT_TOL
        elig[rows, srow] = False
        stuck = enter & ~elig.any(axis=1)  # no blocking row: rounding (the LP is bounded)
        done = ~enter | stuck
        if done.any():
            lam_d, w_d = _extract(T[done], basic[done], nonb[done], l, n)
            j = idx[done]
            lam_out[j] = lam_d
            u[j] = corner[j] + sgn[j] * w_d
            solved[j] = ~stuck[done]
            keep = ~done
            if not keep.any():
                idx = idx[keep]
                break
            T, basic, nonb, srow, idx = T[keep], basic[keep], nonb[keep], srow[keep], idx[keep]
            k, col, elig = k[keep], col[keep], elig[keep]
            rows = np.arange(idx.size)
        ratio = np.where(elig, np.maximum(T[:, :R, rhs], 0.0) / np.where(elig, col, 1.0), np.inf)
        rmin = ratio.min(axis=1, keepdims=True)
        tie = ratio <= rmin * (1.0 + MARGIN_RATIO_TIE) + 1e-300
        r = np.argmin(np.where(tie, basic, big), axis=1)
        _pivot(T, basic, nonb, r, k)
        it += 1
    STATS["blocks"] += 1
    STATS["states"] += S
    STATS["pivots"] += it + 1
    # certify: primal point and dual multipliers in the original data
    u = np.clip(u, lo, hi)
    P = (np.einsum("slj,sj->sl", a, u) + b).min(axis=1)
    lam_out = np.maximum(lam_out, 0.0)
    tot = lam_out.sum(axis=1)
    good = solved & (tot > 0.5)
    lam_out /= np.where(good, tot, 1.0)[:, None]
    F = dual_value(lam_out, a, b, lo, hi)
    # the size of the terms of F (its rounding scale); at the optimum P's row is among them
    size = np.abs(b) + np.abs(a) @ np.maximum(np.abs(lo), np.abs(hi))
    scale = 1.0 + (lam_out * size).sum(axis=1)
    rel = np.where(good, np.abs(F - P) / scale, np.inf)
    good &= rel <= MARGIN_CERTIFICATE_GAP
    if good.any():
        STATS["gap"] = max(STATS["gap"], float(rel[good].max()))
    margin[good] = F[good]
    for s in np.flatnonzero(~good):  # not certified (or out of pivots): HiGHS, per state
        STATS["fallbacks"] += 1
        margin[s], lam_out[s] = _linprog_state(a[s], b[s], lo, hi)
    return MarginResult(margin, lam_out)


def _pivot(T: Array, basic: Array, nonb: Array, r: Array, k: Array) -> None:
    """Exchange step of every compact tableau ``T[s]`` on ``(r_s, k_s)``, in place (``basic_r =
    rhs_r - sum_k T[r, k] x_k``; the last row is the objective in the same form)."""
    rows = np.arange(T.shape[0])
    p = T[rows, r, k]
    prow = T[rows, r, :] / p[:, None]
    prow[rows, k] = 1.0 / p
    pcol = T[rows, :, k].copy()
    T -= pcol[:, :, None] * prow[:, None, :]
    T[rows, :, k] = -pcol / p[:, None]
    T[rows, r, :] = prow
    lab = basic[rows, r].copy()
    basic[rows, r] = nonb[rows, k]
    nonb[rows, k] = lab


def _extract(T: Array, basic: Array, nonb: Array, l: int, n: int) -> tuple[Array, Array]:
    """Row multipliers (reduced costs of the nonbasic row slacks) and ``w`` of optimal tableaux."""
    S = T.shape[0]
    R = l + n
    lam = np.zeros((S, l))
    isy = (nonb > n) & (nonb <= n + l)
    s, k = np.nonzero(isy)
    lam[s, nonb[s, k] - 1 - n] = T[s, R, k]
    w = np.zeros((S, n))
    isw = (basic >= 1) & (basic <= n)
    s, r = np.nonzero(isw)
    w[s, basic[s, r] - 1] = T[s, r, n + 1]
    return lam, w


def _block_size(l: int) -> int:
    """States per block of :func:`box_margin` (working memory below ``MARGIN_BLOCK_BYTES``)."""
    from .limits import MARGIN_BLOCK_BYTES, MARGIN_BYTES_PER_CANDIDATE

    return max(1, MARGIN_BLOCK_BYTES // (MARGIN_BYTES_PER_CANDIDATE * margin_candidates(l)))


@lru_cache(maxsize=64)
def _subsets(l: int, k: int) -> Array:
    return np.array(list(combinations(range(l), k)), dtype=np.intp).reshape(-1, k)


def _enum_margin(a: Array, b: Array, lo: Array, hi: Array) -> MarginResult:
    """:func:`_box_margin`, with NaN (and no binding rows) for a state whose rows are not finite,
    as on the simplex path."""
    res = _box_margin(a, b, lo, hi)
    bad = ~(np.isfinite(a).all(axis=(1, 2)) & np.isfinite(b).all(axis=1))
    if bad.any():
        res.margin[bad] = np.nan
        res.lam[bad] = 0.0
    return res


def _box_margin(a: Array, b: Array, lo: Array, hi: Array) -> MarginResult:
    """:func:`box_margin` of one block of states (the enumeration)."""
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


def _linprog_state(a: Array, b: Array, lo: Array, hi: Array) -> tuple[float, Array]:
    """Margin and row multipliers of ONE state by HiGHS (``a (l, n)``, ``b (l,)``)."""
    from scipy.optimize import linprog

    l, n = a.shape
    # variables (u_0 .. u_{n-1}, t); minimise -t; rows: t - a_i.u <= b_i
    A = np.hstack([-a, np.ones((l, 1))])
    bounds = [(float(lo[j]), float(hi[j])) for j in range(n)] + [(None, None)]
    c = np.zeros(n + 1)
    c[-1] = -1.0
    res = linprog(
        c=c,
        A_ub=A,
        b_ub=b,
        bounds=bounds,
        method="highs",
        options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
    )
    if res.status != 0:  # pragma: no cover - the LP is always feasible and bounded
        raise RuntimeError(f"linprog failed: {res.message}")
    lam = np.maximum(-np.asarray(res.ineqlin.marginals, dtype=float), 0.0)
    return float(-res.fun), lam / max(lam.sum(), 1e-300)


def margin_linprog(a: Array, b: Array, lo: Array, hi: Array) -> float:
    """The same margin for ONE state by an independent LP (scipy HiGHS): ``max t`` subject to
    ``t <= a_i . u + b_i`` and the box (any input dimension ``n = len(lo)``). For tests and the
    replay command, not the hot path."""
    lo = np.asarray(lo, dtype=float).reshape(-1)
    a = np.asarray(a, dtype=float).reshape(-1, lo.shape[0])
    b = np.asarray(b, dtype=float).reshape(-1)
    if b.shape[0] == 0:
        return float("inf")
    return _linprog_state(a, b, lo, np.asarray(hi, dtype=float).reshape(-1))[0]
