"""One compiled call per chunk of ``geocbf verify``'s sampled feasibility check (issue 12).

The numpy pipeline (``verify/feasibility.py: run_chunk``) draws a chunk of states, evaluates the
rows once per map, scales them, takes the exact margins and reduces everything to a
:class:`~geocbf_spec.verify.feasibility.ChunkSummary`, with a few dozen temporaries of the chunk's
size per stage. Here the same stages run state by state inside one compiled loop:

1. the cube point of index ``n`` (the shifted R-sequence, the same arithmetic as
   ``Domain.cube``: the RNG stream is unchanged);
2. the states of both maps (the proposal's and K's) from that point: the manifold's
   measure-preserving maps written in the same order of operations as ``manifolds/*.py``
   (``DRAW_*``), or, where no compiled map exists, the numpy draws passed in (``DRAW_GIVEN``);
3. the CBF rows (``kernels.cbf_row``, the compiled row kernels) and ``psi0`` (``clf_psi0``);
4. membership of C, the unit-scaled rows and the exact margin of ``l <= 2`` rows with a 3-D
   input box: the closed-form dual candidates of ``verify/margin.py`` in its order;
5. the per-chunk statistics (near-D counts, the smallest ``|phi0_i|`` and ``|psi0|``, the
   lowest margins with their indices, the binding rows, the nearest sample of every covering
   probe) in bounded sorted buffers, with no array of the chunk's size.

Anything this loop does not do (a degenerate or non-finite row of a state of C) stops it with a
status, and the caller runs the numpy chunk instead; what it cannot do at all (moving
constraints, products, shapes without kernels, more rows or inputs) never reaches it.

Only the arithmetic order of a few reductions differs from numpy's: the covering-probe dot
products (numpy uses BLAS) and, through the rows kernels, the last bits of the rows. The tests
(``tests/test_verify_chunk.py``) hold the two paths' summaries and reports to 1e-12 relative and
their counts, verdicts and indices equal.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import kernels as K
from .kernels import kernel, njit

__all__ = [
    "DP_SIZE",
    "DRAW_BOX",
    "DRAW_CAP",
    "DRAW_GIVEN",
    "DRAW_HAAR",
    "DRAW_SHELL",
    "DRAW_SPHERE",
    "FF_SIZE",
    "II_SIZE",
    "RES_SIZE",
    "chunk_kernel",
    "draw_chunk",
    "draw_params",
    "margins",
]

# Draw modes of a map (the parameters ``dp`` each one reads)
DRAW_GIVEN = 0  # the numpy draws are passed in
DRAW_SPHERE = 1  # S2 point_from_cube: no parameters
DRAW_CAP = 2  # S2 annulus: cos(r_hi), cos(r_lo) - cos(r_hi), centre (3), e1 (3), e2 (3)
DRAW_BOX = 3  # R3 point_from_cube: lower (3), upper - lower (3)
DRAW_SHELL = 4  # R3 annulus: r_lo^3, r_hi^3 - r_lo^3, centre (3)
DRAW_HAAR = 5  # SO3 point_from_cube (Shoemake): no parameters
DP_SIZE = 11

# Integer configuration ``ii``
II_MC, II_L, II_MODE_A, II_MODE_K, II_KEEP, II_TAIL, II_NTAU, II_NPROBE, II_CUBE, II_DIM = range(10)
II_TIMED = 10  # the states carry a time t = t_final U_last (moving constraints)
II_SIZE = 11
# Float configuration ``ff``
FF_SMALL, FF_DEGENERATE, FF_EPS, FF_RADIUS_A, FF_RADIUS_K, FF_TAU_AWAY, FF_MARGIN_TOL = range(7)
FF_BINDING, FF_P, FF_XI_P, FF_T_FINAL = 7, 8, 17, 20
FF_SIZE = 21
# Results ``res``
RES_ACCEPTED, RES_INFEASIBLE, RES_MARGINAL, RES_MIN_AWAY, RES_NBAD, RES_STATUS = range(6)
RES_NTAIL, RES_NWORST = 6, 7
RES_SIZE = 8
# Status: the chunk is complete, or why the caller must run the numpy chunk
ST_OK, ST_DEGENERATE, ST_NOT_FINITE, ST_UNCERTIFIED, ST_INPUT = 0, 1, 2, 3, 4

_TWO_PI = 2.0 * np.pi  # numpy's ``2.0 * np.pi * U`` multiplies left to right
_PROBE_SLACK = 1e-12
"""Relative and absolute slack of the covering-probe pruning bound (a candidate is skipped only
when its lower bound exceeds the best squared distance by more than rounding)."""


def draw_params(mcode: int, kind: str, man: Any, box: Any, centre: Any, r_lo: float,
                r_hi: float) -> tuple[int, np.ndarray]:  # fmt: skip
    """The draw mode and its parameters for one map: ``kind`` ``"plain"`` (the manifold's
    ``point_from_cube``) or ``"annulus"`` (``annulus_from_cube`` about ``centre``); modes the
    loop lacks are ``DRAW_GIVEN`` (the caller passes the numpy draws). Constants are computed
    here with numpy exactly as the numpy maps compute them."""
    dp = np.zeros(DP_SIZE)
    if kind == "plain":
        if mcode == K.S2:
            return DRAW_SPHERE, dp
        if mcode == K.SO3:
            return DRAW_HAAR, dp
        if mcode == K.R3 and box is not None:
            lo, hi = (np.asarray(b, dtype=float) for b in box)
            dp[0:3], dp[3:6] = lo, hi - lo
            return DRAW_BOX, dp
        return DRAW_GIVEN, dp
    c = np.asarray(centre, dtype=float).reshape(-1)
    if mcode == K.S2:
        dp[0] = np.cos(r_hi)
        dp[1] = np.cos(r_lo) - np.cos(r_hi)
        e1, e2 = man.tangent_basis(c)
        dp[2:5], dp[5:8], dp[8:11] = c, e1, e2
        return DRAW_CAP, dp
    if mcode == K.R3:
        dp[0] = r_lo**3
        dp[1] = r_hi**3 - r_lo**3
        dp[2:5] = c
        return DRAW_SHELL, dp
    return DRAW_GIVEN, dp


# ---------------------------------------------------------------------- draws
@kernel
def _unit3(u0, u1):  # type: ignore[no-untyped-def]
    """Archimedes' uniform direction (``z = 2 u0 - 1``, longitude ``2 pi u1``)."""
    z = 2.0 * u0 - 1.0
    ang = _TWO_PI * u1
    s = math.sqrt(max(0.0, 1.0 - z * z))
    return (s * math.cos(ang), s * math.sin(ang), z)


@kernel
def _draw_point(mode, dp, U):  # type: ignore[no-untyped-def]
    """The configuration (``_point`` layout) of cube point ``U`` (module doc, ``DRAW_*``)."""
    if mode == DRAW_SPHERE:
        x = _unit3(U[0], U[1])
        return (x[0], x[1], x[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if mode == DRAW_CAP:
        z = dp[0] + dp[1] * U[0]
        ang = _TWO_PI * U[1]
        s = math.sqrt(max(0.0, 1.0 - z * z))
        sc, ss = s * math.cos(ang), s * math.sin(ang)
        return (
            z * dp[2] + sc * dp[5] + ss * dp[8],
            z * dp[3] + sc * dp[6] + ss * dp[9],
            z * dp[4] + sc * dp[7] + ss * dp[10],
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        )  # fmt: skip
    if mode == DRAW_BOX:
        return (
            dp[0] + dp[3] * U[0], dp[1] + dp[4] * U[1], dp[2] + dp[5] * U[2],
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        )  # fmt: skip
    if mode == DRAW_SHELL:
        r = np.cbrt(dp[0] + dp[1] * U[0])
        x = _unit3(U[1], U[2])
        return (
            dp[2] + r * x[0], dp[3] + r * x[1], dp[4] + r * x[2],
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        )  # fmt: skip
    # DRAW_HAAR: Shoemake's quaternion, then lie.quaternion_to_matrix (normalised)
    a, b = math.sqrt(1.0 - U[0]), math.sqrt(U[0])
    t2, t3 = _TWO_PI * U[1], _TWO_PI * U[2]
    w, x, y, z = b * math.cos(t3), a * math.sin(t2), a * math.cos(t2), b * math.sin(t3)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip


@kernel
def _draw_velocity(mc, q, U, k, dim, radius):  # type: ignore[no-untyped-def]
    """``Manifold.tangent_from_cube`` of ``U[k:k+dim]`` at ``q`` (``manifolds/base.py``)."""
    if dim == 2:  # S2: the tangent frame of ``S2.tangent_basis``; numpy's ``x ** 0.5`` is sqrt
        r = radius * math.sqrt(U[k])
        ang = _TWO_PI * U[k + 1]
        c0, c1 = math.cos(ang), math.sin(ang)
        if abs(q[0]) > 0.9:
            ref = (0.0, 1.0, 0.0)
        else:
            ref = (1.0, 0.0, 0.0)
        d = ref[0] * q[0] + ref[1] * q[1] + ref[2] * q[2]
        e = (ref[0] - d * q[0], ref[1] - d * q[1], ref[2] - d * q[2])
        nrm = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        e = (e[0] / nrm, e[1] / nrm, e[2] / nrm)
        f = (q[1] * e[2] - q[2] * e[1], q[2] * e[0] - q[0] * e[2], q[0] * e[1] - q[1] * e[0])
        return (
            r * (c0 * e[0] + c1 * f[0]),
            r * (c0 * e[1] + c1 * f[1]),
            r * (c0 * e[2] + c1 * f[2]),
        )
    # R3 / SO3: the identity frame (the einsum's products with 1 and 0, in its order)
    r = radius * U[k] ** (1.0 / 3.0)
    x = _unit3(U[k + 1], U[k + 2])
    return (
        r * (x[0] * 1.0 + x[1] * 0.0 + x[2] * 0.0),
        r * (x[0] * 0.0 + x[1] * 1.0 + x[2] * 0.0),
        r * (x[0] * 0.0 + x[1] * 0.0 + x[2] * 1.0),
    )


# ---------------------------------------------------------------------- bounded sorted buffers
@kernel
def _insert(vals, idxs, cnt, x, ix):  # type: ignore[no-untyped-def]
    """Keep the ``len(vals)`` smallest ``x`` sorted ascending, with their indices ``ix`` in
    ``idxs`` (``idxs`` None: values alone, ``np.sort(x)[:k]``; numba compiles that case without
    the index branches). Indices arrive increasing, so a tie goes after the earlier index:
    numpy's ``lexsort((idx, values))``. Returns the new count."""
    k = vals.shape[0]
    if k == 0:
        return cnt
    if cnt == k:
        if not x < vals[k - 1]:
            return cnt
        pos = k - 1
    else:
        pos = cnt
        cnt += 1
    while pos > 0 and x < vals[pos - 1]:
        vals[pos] = vals[pos - 1]
        if idxs is not None:
            idxs[pos] = idxs[pos - 1]
        pos -= 1
    vals[pos] = x
    if idxs is not None:
        idxs[pos] = ix
    return cnt


# ---------------------------------------------------------------------- the exact margin
@kernel
def _norm(x):  # type: ignore[no-untyped-def]
    """``|x|`` of a float tuple of any length (the rows' ``phi0``, ``psi0``), summed left to
    right."""
    s = x[0] * x[0]
    for k in range(1, len(x)):
        s += x[k] * x[k]
    return math.sqrt(s)


# Configuration of the margin (``margin.compiled_params`` fills both from verify/limits.py)
MI_ENUM, MI_MAXIT, MI_BLAND_AT = range(3)
MI_SIZE = 3
MF_LAMBDA_TOL, MF_SUPPORT_RATIO, MF_PIVOT_TOL, MF_RATIO_TIE, MF_RC_TOL, MF_GAP = range(6)
MF_SIZE = 6
# Rows of the workspace ``vec``: the start corner, its signs, w, u, the pivot column and row
V_CORNER, V_SGN, V_W, V_U, V_PCOL, V_PROW = range(6)

# No array views are taken per state below (a view costs two atomic reference counts): rows are
# read as ``a[i, j]`` and the workspace as ``vec[V_*, j]``.


@kernel
def _sum_row(a, i, lo, hi):  # type: ignore[no-untyped-def]
    """``sum_j max(lo_j a_ij, hi_j a_ij)`` in numpy's order (``margin._sum_last``: left to
    right), for any input dimension ``n = len(lo)``."""
    s = max(lo[0] * a[i, 0], hi[0] * a[i, 0])
    for j in range(1, len(lo)):
        s += max(lo[j] * a[i, j], hi[j] * a[i, j])
    return s


@kernel
def _first_row(a, b, lo, hi):  # type: ignore[no-untyped-def]
    """``(F, i)``: the smallest single-row bound ``F(e_i) = b_i + sum_j max(lo_j a_ij, hi_j
    a_ij)`` and its row (the first of equals, numpy's ``argmin``)."""
    i1 = 0
    f1 = math.inf
    for i in range(a.shape[0]):
        F = b[i] + _sum_row(a, i, lo, hi)
        if i == 0 or F < f1:
            f1, i1 = F, i
    return f1, i1


@kernel
def _row_value(a, b, i, vec, row):  # type: ignore[no-untyped-def]
    """``a_i . x + b_i`` of the workspace vector ``x = vec[row]`` (numpy's einsum, then ``+ b``)."""
    v = 0.0
    for j in range(a.shape[1]):
        v += a[i, j] * vec[row, j]
    return v + b[i]


@kernel
def _closed_form(a, b, lo, hi, lam_tol, ratio, lam):  # type: ignore[no-untyped-def]
    """``margin._box_margin`` (the enumeration) of one state with ``l <= 2`` rows ``a (l, n)``,
    ``b (l,)``: the same candidates in the same order and arithmetic (a support of one row, then
    for the pair ``(0, 1)`` one candidate per coordinate ``j`` of ``c`` set to zero); writes the
    multipliers into ``lam``."""
    l, n = a.shape[0], len(lo)
    best = math.inf
    f1, j1 = _first_row(a, b, lo, hi)  # k = 1: lambda = e_i
    if f1 < best:
        best = f1
        for i in range(l):
            lam[i] = 0.0
        lam[j1] = 1.0
    if l < 2:
        return best
    # k = 2, the pair (0, 1), coordinate j of c zero: w = (a_1j, -a_0j), s = a_1j - a_0j
    f2 = math.inf
    l0 = l1 = 0.0
    for j in range(n):
        w0, w1 = a[1, j], -a[0, j]
        s = a[1, j] - a[0, j]
        ok = abs(s) > ratio * max(abs(w0) + abs(w1), 1e-300)
        d = s if ok else 1.0
        x0, x1 = w0 / d, w1 / d
        ok = ok and x0 >= -lam_tol and x1 >= -lam_tol
        x0, x1 = max(x0, 0.0), max(x1, 0.0)
        tot = max(x0 + x1, 1e-300)
        x0, x1 = x0 / tot, x1 / tot
        ck = x0 * a[0, 0] + x1 * a[1, 0]  # c = x0 a_0 + x1 a_1, summed as _sum_row does
        sb = max(lo[0] * ck, hi[0] * ck)
        for k in range(1, n):
            ck = x0 * a[0, k] + x1 * a[1, k]
            sb += max(lo[k] * ck, hi[k] * ck)
        F = (x0 * b[0] + x1 * b[1]) + sb
        if not ok:
            F = math.inf
        if j == 0 or F < f2:
            f2, l0, l1 = F, x0, x1
    if f2 < best:
        best = f2
        lam[0], lam[1] = l0, l1
    return best


@njit(cache=True)  # not @kernel: allocates
def workspace(l, n):  # type: ignore[no-untyped-def]
    """``(T, labels, vec)``: the workspace of :func:`margin_state` for ``l >= 1`` rows and an
    ``n``-D input (allocated once per chunk, reused for every state: ``O((l + n) n)``): the
    compact tableau ``(l + n + 1, n + 2)``, the basic labels ``labels[0, :l + n]`` and the
    nonbasic ones ``labels[1, :n + 1]``, and the vectors ``vec[V_*]``."""
    R = l + n
    T = np.zeros((R + 1, n + 2))
    labels = np.zeros((2, R), dtype=np.int64)
    vec = np.zeros((6, R + 1))
    return T, labels, vec


@kernel
def _pivot(T, labels, r, k, vec):  # type: ignore[no-untyped-def]
    """``margin._pivot`` of one compact tableau on ``(r, k)``, in place, in its arithmetic."""
    nr, nc = T.shape
    p = T[r, k]
    for j in range(nc):
        vec[V_PROW, j] = T[r, j] / p
    vec[V_PROW, k] = 1.0 / p
    for i in range(nr):
        vec[V_PCOL, i] = T[i, k]
    for i in range(nr):
        x = vec[V_PCOL, i]
        for j in range(nc):
            T[i, j] -= x * vec[V_PROW, j]
    for i in range(nr):
        T[i, k] = -vec[V_PCOL, i] / p
    for j in range(nc):
        T[r, j] = vec[V_PROW, j]
    lab = labels[0, r]
    labels[0, r] = labels[1, k]
    labels[1, k] = lab


@kernel
def _simplex(a, b, lo, hi, mi, mf, lam, T, labels, vec):  # type: ignore[no-untyped-def]
    """``margin._simplex_margin`` of ONE state (its tableau, start corner, pivot rules and
    certificate, module doc of ``verify/margin.py``): returns ``(margin, certified)``. A state
    that is not certified (no blocking row, out of pivots, or a dual-primal gap above
    ``MF_GAP``) returns ``certified = False``: the caller solves it by HiGHS."""
    l, n = a.shape[0], len(lo)
    R = l + n
    rhs = n + 1
    pivot_tol, tie, rc_tol = mf[MF_PIVOT_TOL], mf[MF_RATIO_TIE], mf[MF_RC_TOL]
    # the start corner: maximise the row whose single-row bound F(e_i) is smallest
    _f1, i1 = _first_row(a, b, lo, hi)
    for j in range(n):
        up = a[i1, j] > 0.0
        vec[V_CORNER, j] = hi[j] if up else lo[j]
        vec[V_SGN, j] = -1.0 if up else 1.0
    T[:, :] = 0.0
    srow = np.int64(0)  # int64 from the start (see _pivot's calls)
    r0min = math.inf
    for i in range(l):
        r0 = _row_value(a, b, i, vec, np.int64(V_CORNER))
        T[i, 0] = 1.0
        for j in range(n):
            T[i, 1 + j] = -(a[i, j] * vec[V_SGN, j])
        T[i, rhs] = r0
        if r0 < r0min:
            r0min, srow = r0, i
    for j in range(n):
        T[l + j, 1 + j] = 1.0
        T[l + j, rhs] = hi[j] - lo[j]
    T[R, 0] = -1.0
    # labels: s = 0, w_j = 1 + j, y_i = 1 + n + i, z_j = 1 + n + l + j
    for r in range(R):
        labels[0, r] = 1 + n + r
    for k in range(n + 1):
        labels[1, k] = k
    # s enters on the lowest row (and never leaves). No literal reaches _pivot: numba compiles
    # a callee once per literal value, and once per type a variable passes through while the
    # caller is typed (``k = -1`` first types ``k`` as the literal -1)
    _pivot(T, labels, srow, np.int64(0), vec)
    maxit, bland_at = mi[MI_MAXIT], mi[MI_BLAND_AT]
    it = 0
    solved = False
    extract = False
    while it < maxit:
        k = np.int64(-1)
        if it < bland_at:  # Dantzig: the most negative reduced cost (the first of equals)
            dmin = math.inf
            for j in range(n + 1):
                if T[R, j] < dmin:
                    dmin, k = T[R, j], j
            if not dmin < -rc_tol:
                k = np.int64(-1)
        else:  # Bland: the smallest label among the improving columns
            lab = -1
            for j in range(n + 1):
                if T[R, j] < -rc_tol and (lab < 0 or labels[1, j] < lab):
                    lab, k = labels[1, j], j
        if k < 0:  # optimal
            solved = extract = True
            break
        # the ratio test: the smallest ratio, a near-tie to the smallest label
        rmin = math.inf
        found = False
        for r in range(R):  # the ratios go into the pivot-column row (the pivot rewrites it)
            x = math.inf
            if r != srow and T[r, k] > pivot_tol:
                found = True
                x = max(T[r, rhs], 0.0) / T[r, k]
                if x < rmin:
                    rmin = x
            vec[V_PCOL, r] = x
        if not found:  # no blocking row: rounding (the LP is bounded): not certified
            extract = True
            break
        lim = rmin * (1.0 + tie) + 1e-300
        rr = np.int64(-1)
        for r in range(R):
            if vec[V_PCOL, r] <= lim and (rr < 0 or labels[0, r] < labels[0, rr]):
                rr = r
        _pivot(T, labels, rr, k, vec)
        it += 1
    for i in range(l):
        lam[i] = 0.0
    if not extract:  # out of pivots
        return math.nan, False
    # the multipliers (reduced costs of the nonbasic row slacks) and w of the basic box slots
    for j in range(n):
        vec[V_W, j] = 0.0
    for k in range(n + 1):
        lab = labels[1, k]
        if lab > n and lab <= n + l:
            lam[lab - 1 - n] = T[R, k]
    for r in range(R):
        lab = labels[0, r]
        if lab >= 1 and lab <= n:
            vec[V_W, lab - 1] = T[r, n + 1]
    # certify: the primal point u (clipped to the box) and the dual multipliers
    for j in range(n):
        x = vec[V_CORNER, j] + vec[V_SGN, j] * vec[V_W, j]
        vec[V_U, j] = min(max(x, lo[j]), hi[j])
    P = math.inf
    for i in range(l):
        P = min(P, _row_value(a, b, i, vec, np.int64(V_U)))
    tot = 0.0
    for i in range(l):
        lam[i] = max(lam[i], 0.0)
        tot += lam[i]
    if not (solved and tot > 0.5):
        return math.nan, False
    F = 0.0
    for i in range(l):
        lam[i] /= tot
        F += lam[i] * b[i]
    sb = 0.0  # sum_j max(lo_j c_j, hi_j c_j), c = lambda^T a
    for j in range(n):
        cj = 0.0
        for i in range(l):
            cj += lam[i] * a[i, j]
        sj = max(lo[j] * cj, hi[j] * cj)
        sb = sj if j == 0 else sb + sj
    F += sb
    scale = 1.0
    for i in range(l):
        size = abs(b[i])
        for j in range(n):
            size += abs(a[i, j]) * max(abs(lo[j]), abs(hi[j]))
        scale += lam[i] * size
    if not abs(F - P) / scale <= mf[MF_GAP]:
        return math.nan, False
    return F, True


@kernel
def margin_state(a, b, lo, hi, mi, mf, lam, T, labels, vec):  # type: ignore[no-untyped-def]
    """The exact margin of one state, rows ``a (l, n)``, ``b (l,)`` (any ``l``, any ``n``: read
    from the box ``lo``, ``hi``, arrays or tuples), the path ``verify.margin.box_margin`` takes:
    the closed form where it enumerates (``mi[MI_ENUM]``, ``l <= 2``), else the certified
    simplex. Returns ``(margin, certified)``; the multipliers are written into ``lam``. The
    workspace is :func:`workspace`'s for these ``l`` and ``n``."""
    l, n = a.shape[0], len(lo)
    if l == 0:
        return math.inf, True
    for i in range(l):  # rows that are not finite have no margin (NaN, no binding rows)
        ok = math.isfinite(b[i])
        for j in range(n):
            ok = ok and math.isfinite(a[i, j])
        if not ok:
            for k in range(l):
                lam[k] = 0.0
            return math.nan, True
    return _margin_finite(a, b, lo, hi, mi, mf, lam, T, labels, vec)


@kernel
def _margin_finite(a, b, lo, hi, mi, mf, lam, T, labels, vec):  # type: ignore[no-untyped-def]
    """:func:`margin_state` of finite rows, ``l >= 1`` (the chunk checks both itself)."""
    if mi[MI_ENUM] != 0:
        return _closed_form(a, b, lo, hi, mf[MF_LAMBDA_TOL], mf[MF_SUPPORT_RATIO], lam), True
    return _simplex(a, b, lo, hi, mi, mf, lam, T, labels, vec)


# ---------------------------------------------------------------------- covering probes
@kernel
def _probe_cos(mc, p, q):  # type: ignore[no-untyped-def]
    """The cosine of the geodesic angle (S2, SO3) or ``|p - q|^2`` (R3), as
    ``pairwise_sq_distance`` forms them (sequential sums here, BLAS there)."""
    if mc == K.SO3:
        s = 0.0
        for k in range(9):
            s += p[k] * q[k]
        return (s - 1.0) / 2.0
    s = p[0] * q[0] + p[1] * q[1] + p[2] * q[2]
    if mc == K.S2:
        return s
    d2 = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]) + (q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
    return max(d2 - 2.0 * s, 0.0)


@kernel
def _probes(mc, q, v, t, timed, pq, pv, pt, pv2, best):  # type: ignore[no-untyped-def]
    """Lower ``best[p]`` (squared product-metric distances, ``+ (t_p - t)^2`` on a timed
    domain) by the state ``(q, v, t)``. On S2/SO3 the arccos is skipped when the bound
    ``2 (1 - cos) <= angle^2`` already exceeds ``best``."""
    vv = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    for p in range(pq.shape[0]):
        dv2 = (pv2[p] + vv) - 2.0 * (pv[p, 0] * v[0] + pv[p, 1] * v[1] + pv[p, 2] * v[2])
        dv2 = max(dv2, 0.0)
        dt2 = 0.0
        if timed:
            dt = pt[p] - t
            dt2 = dt * dt
        bp = best[p]
        bound = bp * (1.0 + _PROBE_SLACK) + _PROBE_SLACK
        if dv2 + dt2 > bound:
            continue
        c = _probe_cos(mc, pq[p], q)
        if mc == K.R3:
            d2 = c + dv2
        else:
            if (2.0 - 2.0 * c) + dv2 + dt2 > bound:
                continue
            th = math.acos(min(max(c, -1.0), 1.0))
            d2 = th * th + dv2
        if timed:
            d2 = d2 + dt2
        if d2 < bp:
            best[p] = d2


# ---------------------------------------------------------------------- the chunk
@njit(cache=True)  # not @kernel: allocates
def chunk_kernel(  # type: ignore[no-untyped-def]
    n0, n1, ii, ff, mi, mf, ws, lo, hi, mp, shift, alpha, dpa, dpk, qa, va, sc, spar, cpar, given,
    pq, pv, pt, taus, near, tail_phi0, ntail, tail_psi0, worst_m, worst_i, binding, best, bad_q,
    bad_t, res,
):  # fmt: skip
    """The summary arrays of the sample indices ``[n0, n1)`` (module doc), written in place.

    Parameters
    ----------
    ii, ff
        Integer / float configuration (``II_*``, ``FF_*``).
    mi, mf, ws, lo, hi
        The exact margin's configuration (``MI_*``, ``MF_*``), the simplex workspace
        (:func:`workspace`'s ``(T, labels, vec)``; None: the closed form, ``mi[MI_ENUM]`` set)
        and the input box ``(n,)``: ``n`` must be the length of the rows' ``phi0`` (else the
        status ``ST_INPUT``).
    mp, sc, spar, cpar, given
        Manifold parameters and the rows' shape codes, parameter rows, ``(gamma, mu)`` and
        reference sample (``kernels.py`` layouts).
    shift, alpha
        The Cranley-Patterson shift and the R-sequence increments of the domain.
    dpa, dpk
        Draw parameters of the analysed map (the proposal's) and of K's (``II_MODE_K < 0``:
        one map, K's); ``qa (S, 9)``, ``va (S, 3)``: the numpy draws of a ``DRAW_GIVEN`` map A.
    pq, pv, pt
        ``(P, 9)``, ``(P, 3)``, ``(P,)`` covering probes (their times: read on a timed domain).
    taus
        Near-D thresholds.
    near, tail_phi0, ntail, tail_psi0, worst_m, worst_i, binding, best, bad_q, bad_t, res
        Outputs: ``(l + 1, ntau)`` counts, ``(l, tail)`` smallest ``|phi0_i|`` (``ntail`` filled),
        ``(tail,)`` smallest ``|psi0|``, ``(keep,)`` lowest margins and indices, ``(l,)`` binding
        counts, ``(P,)`` squared probe distances, ``(S, 9)`` configurations and ``(S,)`` times
        of infeasible states, and the scalars ``RES_*``.
    """
    mc, l = ii[II_MC], ii[II_L]
    mode_a, mode_k = ii[II_MODE_A], ii[II_MODE_K]
    cube, dim = ii[II_CUBE], ii[II_DIM]
    timed = ii[II_TIMED] != 0
    t_final = ff[FF_T_FINAL]
    two = mode_k >= 0
    small, deg, eps = ff[FF_SMALL], ff[FF_DEGENERATE], ff[FF_EPS]
    rad_a, rad_k = ff[FF_RADIUS_A], ff[FF_RADIUS_K]
    tau_away, mtol = ff[FF_TAU_AWAY], ff[FF_MARGIN_TOL]
    bind = ff[FF_BINDING]
    p = K.point9(ff, np.int64(FF_P), mc)  # int64 offsets: no literal specialisations here
    xi_p = (ff[FF_XI_P], ff[FF_XI_P + 1], ff[FF_XI_P + 2])
    nu = len(lo)
    ntau = taus.shape[0]
    nprobe = pq.shape[0]
    pv2 = np.empty(nprobe)
    for k in range(nprobe):
        pv2[k] = pv[k, 0] * pv[k, 0] + pv[k, 1] * pv[k, 1] + pv[k, 2] * pv[k, 2]
        best[k] = math.inf
    d = alpha.shape[0]
    U = np.empty(d)
    a = np.empty((l, nu))
    b = np.empty(l)
    nrm_a = np.empty(l)
    nrm_k = np.empty(l)
    lam = np.zeros(l)
    lam_tol, ratio = mf[MF_LAMBDA_TOL], mf[MF_SUPPORT_RATIO]
    accepted = infeasible = marginal = nbad = 0
    # int64 counts from the start: a literal 0 would type the first _insert call on its own
    n_tail_psi = np.int64(0)
    nworst = np.int64(0)
    min_away = math.inf
    for i in range(l):
        ntail[i] = 0
        binding[i] = 0
        for it in range(ntau):
            near[i, it] = 0
    for it in range(ntau):
        near[l, it] = 0
    for n in range(n0, n1):
        for j in range(d):
            x = shift[j] + float(n) * alpha[j]
            U[j] = x - math.floor(x)
        t = t_final * U[d - 1] if timed else 0.0  # Domain.times
        # map A: the analysed states (the proposal's when there is one)
        if mode_a == DRAW_GIVEN:
            qr = qa[n - n0]
            q = K.point9(qr, np.int64(0), mc)
            xi = (va[n - n0, 0], va[n - n0, 1], va[n - n0, 2])
        else:
            q = _draw_point(mode_a, dpa, U)
            xi = _draw_velocity(mc, q, U, cube, dim, rad_a)
        a0, B, M, qd, qdd = K.rows_frame(mc, mp, q, xi)
        in_c = True
        finite = True
        for i in range(l):
            g, h, phi0, phi1 = K.cbf_row(
                sc[i], spar[i], cpar[i, 0], mc, mp, q, xi, a0, B, qd, qdd, t, given, small
            )
            if not (g >= 0.0 and h >= 0.0):
                in_c = False
            if len(phi0) != nu:
                res[RES_STATUS] = ST_INPUT
                return
            nr = _norm(phi0)
            nrm_a[i] = nr
            rhs = phi1 + cpar[i, 1] * h**3.0
            for k in range(nu):
                a[i, k] = phi0[k] / nr
            b[i] = rhs / nr
            if not (math.isfinite(nr) and math.isfinite(rhs)):
                finite = False
        # the near-D figures: over K's states (map K, or map A when it is K's)
        if two:
            qk = _draw_point(mode_k, dpk, U)
            xk = _draw_velocity(mc, qk, U, cube, dim, rad_k)
            a0k, Bk, Mk, qdk, qddk = K.rows_frame(mc, mp, qk, xk)
            for i in range(l):
                g, h, phi0, phi1 = K.cbf_row(
                    sc[i], spar[i], cpar[i, 0], mc, mp, qk, xk, a0k, Bk, qdk, qddk, t, given,
                    small,
                )  # fmt: skip
                nrm_k[i] = _norm(phi0)
            ps = K.clf_psi0(mc, mp, qk, xk, Bk, Mk, p, xi_p, eps)
        else:
            for i in range(l):
                nrm_k[i] = nrm_a[i]
            ps = K.clf_psi0(mc, mp, q, xi, B, M, p, xi_p, eps)
        psn = _norm(ps)
        if not math.isfinite(psn):
            res[RES_STATUS] = ST_NOT_FINITE
            return
        for i in range(l):
            x = nrm_k[i]
            if not math.isfinite(x):
                res[RES_STATUS] = ST_NOT_FINITE
                return
            for it in range(ntau):
                if x < taus[it]:
                    near[i, it] += 1
            ntail[i] = _insert(tail_phi0[i], None, ntail[i], x, n)
        for it in range(ntau):
            if psn < taus[it]:
                near[l, it] += 1
        n_tail_psi = _insert(tail_psi0, None, n_tail_psi, psn, n)
        if not in_c:
            continue
        if not finite:
            res[RES_STATUS] = ST_NOT_FINITE
            return
        for i in range(l):
            if not nrm_a[i] >= deg:
                res[RES_STATUS] = ST_DEGENERATE
                return
        accepted += 1
        # the closed form (l <= 2: no workspace), else the simplex; numba prunes the branch
        # on None before typing, so a chunk compiles only the margin its spec takes
        if ws is None:
            m, certified = _closed_form(a, b, lo, hi, lam_tol, ratio, lam), True
        else:
            m, certified = _simplex(a, b, lo, hi, mi, mf, lam, ws[0], ws[1], ws[2])
        if not certified:  # the numpy chunk re-solves it (by HiGHS)
            res[RES_STATUS] = ST_UNCERTIFIED
            return
        if not math.isfinite(m):
            res[RES_STATUS] = ST_NOT_FINITE
            return
        if m < -mtol:
            infeasible += 1
            for i in range(l):
                if lam[i] > bind:
                    binding[i] += 1
            for k in range(9):
                bad_q[nbad, k] = q[k]
            bad_t[nbad] = t
            nbad += 1
        if abs(m) <= mtol:
            marginal += 1
        nworst = _insert(worst_m, worst_i, nworst, m, n)
        away = True
        for i in range(l):
            if not nrm_a[i] >= tau_away:
                away = False
        if away and m < min_away:
            min_away = m
        if nprobe:
            _probes(mc, q, xi, t, timed, pq, pv, pt, pv2, best)
    res[RES_ACCEPTED] = accepted
    res[RES_INFEASIBLE] = infeasible
    res[RES_MARGINAL] = marginal
    res[RES_MIN_AWAY] = min_away
    res[RES_NBAD] = nbad
    res[RES_NTAIL] = n_tail_psi
    res[RES_NWORST] = nworst
    res[RES_STATUS] = ST_OK


# ---------------------------------------------------------------------- the stages, batched
@kernel
def draw_chunk(n0, n1, mc, mode, dp, shift, alpha, cube, dim, radius, uo, qo, vo):  # type: ignore[no-untyped-def]
    """The cube points ``uo (S, d)`` and states ``qo (S, 9)``, ``vo (S, 3)`` of indices
    ``[n0, n1)`` by one compiled map, as :func:`chunk_kernel` draws them (for the tests: the
    same numbers as ``Domain.cube`` and ``Domain.timed_states``)."""
    d = alpha.shape[0]
    for n in range(n0, n1):
        U = uo[n - n0]
        for j in range(d):
            x = shift[j] + float(n) * alpha[j]
            U[j] = x - math.floor(x)
        q = _draw_point(mode, dp, U)
        xi = _draw_velocity(mc, q, U, cube, dim, radius)
        for k in range(9):
            qo[n - n0, k] = q[k]
        for k in range(3):
            vo[n - n0, k] = xi[k]


@njit(cache=True)  # not @kernel: allocates
def margins(a, b, lo, hi, mi, mf, m_out, lam_out, certified):  # type: ignore[no-untyped-def]
    """The chunk's exact margin (:func:`margin_state`) of every state of ``a (S, l, n)``,
    ``b (S, l)``, into ``m_out (S,)``, ``lam_out (S, l)`` and ``certified (S,)`` (bool; False:
    the caller re-solves the state, ``verify.margin.compiled_box_margin``). One workspace for
    all states: memory ``O(S l + (l + n) n)``."""
    S, l = b.shape
    n = lo.shape[0]
    T, labels, vec = workspace(l, n)
    for s in range(S):
        m_out[s], certified[s] = margin_state(a[s], b[s], lo, hi, mi, mf, lam_out[s], T, labels,
                                              vec)  # fmt: skip
