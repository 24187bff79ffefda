"""The compiled step of a product system (MATH.md section 9; issue 14, latency and scale).

A product (:class:`~geocbf_spec.manifolds.product.ProductManifold`, :class:`SE3` included,
nested products too) is flattened into its *leaves*: the R3, S2 and SO3 factors, each with its
offsets in the stacked configuration and velocity. One compiled call
(:func:`product_step`) then does the whole step for any ``n`` (the sum of the bodies' input
dimensions) and ``l`` rows:

* per leaf, the single-body kernel :func:`~geocbf_spec.fast.kernels.step_kernel` itself on the
  leaf's slice of the state (reference, errors, CLF rows, PD feedback, the rows of the shapes
  lifted onto that leaf by :class:`~geocbf_spec.shapes.product.OnBody`) -- so every
  single-body formula keeps one compiled source. Its CLF pieces add up (``V``, ``Psi``,
  ``psi1`` and ``c`` are sums over the leaves); its vectors land in the leaf's columns. An SE3
  body with ``force_frame: body`` has the force block ``R / m`` of ``B`` (``m R^T`` of
  ``B^+``): the leaf kernel computes the world-frame block ``I / m`` and its ``psi0``,
  ``u_ff``, ``v_ref`` and ``phi0`` are rotated by ``R^T`` here (``d_i`` and ``c`` are
  invariant);
* :class:`~geocbf_spec.shapes.product.Separation` rows, written once here
  (:func:`_separation_rows`), from the two leaves' positions (a point mass, a pendulum bob ``l
  q``, an SE3 position), in the ambient general form of MATH.md 8;
* the closed-form laws or the scaled canonical QP of ``compiler/qp.py`` (written straight into
  the DAQP workspace), DAQP's C solve (:mod:`.cdaqp`) and the acceptance test
  (:func:`~geocbf_spec.fast.kernels.accept_kernel`).

With input bounds, the first C solve of the QP (and of the least-violation LP) takes the box
as DAQP's simple bounds (:func:`_bounded_solve`): the same problem and iterations, ~30 % less
solve; anything that form does not conclude is solved again in the canonical form.
:func:`product_entry` is the whole step from Python in one call (``ProductStep.lean``, the
controller's one-call step), its result read from one buffer (``ProductStep.spans``).

Anything the compiled code does not conclude -- an infeasible QP, another exit flag, a failed
check -- is handed to the backend's own ``conclude`` (statuses and fallbacks live there only);
anything unusual before the solve (a state off the manifold, a degenerate row, non-finite data)
declines (``None``): the controller takes the numpy path, which stays the oracle
(``tests/test_fast_product.py``).

:func:`make_product_step` declines (returns None, the numpy path runs) on: a body manifold that
is not exactly R3, S2, SO3, :class:`SE3` or :class:`ProductManifold` (a subclass may change a
primitive); a reference without a built-in family on some leaf (a user-made trajectory); a
shape without kernel parameters (:func:`fast_support` says which); a separation whose body
position is not an R3 / S2 leaf; a backend other than DAQP. :func:`product_reason` gives the
reason in one line.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np

from ..compiler.daqp_backend import DaqpBackend
from ..compiler.qp import OPTIMAL, QPData, QPResult
from ..compiler.qp_problem import BIG
from ..manifolds.base import Manifold
from ..manifolds.product import SE3, ProductManifold
from ..rows import Rows
from ..shapes.product import OnBody, Separation
from ..tolerances import DEFAULT
from . import C_PATH, KINDS, cdaqp, manifold_params, motion_params, shape_rows
from . import kernels as K
from .cdaqp import addr_of, f64_mat, f64_vec, i64_mat
from .kernels import kernel, njit

try:
    from numba import carray, types
except ImportError:  # pragma: no cover - numba is a declared dependency
    _NUMBA = False
else:
    _NUMBA = True
    from .cdaqp import i32_at, i64_at, u8_at
    from .fused import as_flat, buffers_at, copy_bytes

__all__ = [
    "ProductStep",
    "constraints_reason",
    "make_product_step",
    "manifold_reason",
    "product_reason",
]

HANDOFF = 4
"""Return code of :func:`product_step`: solved, not concluded here (``backend.conclude``)."""

# ---------------------------------------------------------------------- layouts
# ``ii`` (int64) header
(
    I_NLEAF, I_N, I_L, I_KIND, I_BOUNDS, I_NV, I_M, I_MB, I_ICBF, I_LQP, I_NSEP, I_SW, I_RW,
    I_MW, I_NROWS, I_CHECK, I_LEAF, I_IPL, I_SC, I_RMAP, I_SEP, I_QP_P, I_QP_F, I_QP_A, I_QP_B,
    F_MP, F_RP, F_SPAR, F_CPAR, F_GP, F_SEPF, F_LO, F_HI, F_NEGH, F_HINV, F_AP, F_LX, F_GIVEN,
    F_DUMMY, F_X, F_LAM, F_RES, F_CLFDEG, I_CADDR,
) = range(44)  # fmt: skip
# the QP's and the LP's C calls: ``CSolver.waddr`` each (cdaqp.ADDR_SIZE entries: with a kept
# DAQP workspace, as the single-body step; daqp_quadprog where there is none)
I_CADDR_LP = I_CADDR + cdaqp.ADDR_SIZE
I_LP_A, I_LP_B, I_LP_F, I_MLP, I_LPICBF, I_LV, F_XL, F_LAML, F_RESL, F_REC = range(
    I_CADDR_LP + cdaqp.ADDR_SIZE, I_CADDR_LP + cdaqp.ADDR_SIZE + 10
)
# the simple-bounds forms (:func:`_bounded_solve`) of the QP and of the least-violation LP: one
# block of B_W entries each -- on/off, the form's m, the offsets in ``ff`` of its arrays (H, f,
# the general rows' A, bupper, blower, sense as int32, x, multipliers, result struct) and its C
# call [daqp_quadprog, &result, &problem, &settings]
B_ON, B_M, B_H, B_F, B_A, B_BU, B_BL, B_SENSE, B_X, B_LAM, B_RES, B_ADDR = range(12)
B_W = B_ADDR + 4
SB_QP = F_REC + 1
SB_LP = SB_QP + B_W
I_SB, I_SM, F_SX, I_CADDR_SB = SB_QP + B_ON, SB_QP + B_M, SB_QP + B_X, SB_QP + B_ADDR
I_NOUT = SB_LP + B_W  # where product_entry writes the active set (the rows buffer's size)
I_LP_P = I_NOUT + 1  # the LP's Hessian (zero) in its workspace buffer
# :func:`product_entry_at` (the controller's one call): the addresses of ff and of the four
# workspace buffers, then their sizes (ff in float64 entries, the buffers in bytes); the length
# of ``q``; the address of a scratch active set (``l`` bytes); the size of ``ii``; the offset in
# ``ff`` of the acceptance test's gradient scratch (``nv + 1`` entries, and ``n`` more)
I_ADDR = I_NOUT + 2
I_QLEN, I_ACT, I_IISIZE, F_GS = I_ADDR + 10, I_ADDR + 11, I_ADDR + 12, I_ADDR + 13
I_COLS = I_ADDR + 14  # the CBF rows' nonzero input columns (:func:`_qp_rows`)
I_HEADER = I_ADDR + 15
# ``ff[ii[F_REC]:]``: the recovery's tolerances (compiler/qp.py QPTolerances)
REC_FEASIBLE, REC_LV_MARGIN, REC_ACTIVE = range(3)
# leaf table (one row of LT_W per leaf)
LT_MC, LT_PO, LT_IO, LT_FRAME, LT_R0, LT_NR, LT_OUT, LT_W = range(8)
LX_W = 15
"""Per leaf scratch: ``xi`` (3), ``a0`` (3), ``B`` (9, row-major) -- what separation rows read."""
COL_W = 7
"""A CBF row's entry in the columns table: how many input columns it reaches, then those
columns in increasing order (3 for a row on one leaf, 6 for a separation)."""
SEP_W = 5
"""Separation float row: ``scale_a, scale_b, distance, gamma, mu`` (its ints: ``row, leaf_a,
leaf_b``)."""
MP_W = 22
"""Width of a leaf's manifold parameter row (SO3's: J, J^-1, mgrho, flow flag)."""
# rows buffer ``out``: scalars, then the (n,) vectors, then the (l,) / (l, n) CBF blocks
P_V, P_PSI, P_PSI1, P_C, P_DELTA, P_FEAS, P_STATUS, P_SAT, P_FLAG, P_ITERS, P_VEC = range(11)
V_PSI0, V_UFF, V_EQ, V_EV, V_VREF, V_FB, V_U, V_COUNT = range(8)
ST_OPTIMAL, ST_INFEASIBLE = 0, 1
_QP_STATUS = ("optimal", "infeasible_fallback")  # out[P_STATUS] of a QP step
_STATUS = ("infeasible_fallback", "infeasible_fallback", "optimal", "saturated")  # closed form
_F64 = np.dtype(np.float64)
_new = object.__new__


def out_size(n: int, l: int) -> int:
    """Length of the product rows buffer for ``n`` inputs and ``l`` rows."""
    return P_VEC + V_COUNT * n + 4 * l + l * n


# ---------------------------------------------------------------------- compiled code
@njit(cache=True, inline="always")  # not @kernel: numba.carray needs NRT
def _fm(ff, off, rows, cols):  # type: ignore[no-untyped-def]
    """``ff[off : off + rows * cols]`` as a C-ordered matrix (``numba.carray`` on its address:
    a slice's ``.reshape`` costs ~40 ns in numba)."""
    return f64_mat(ff, 8 * off, rows, cols)


@njit(cache=True, inline="always")  # not @kernel: numba.carray needs NRT
def _im(ii, off, rows, cols):  # type: ignore[no-untyped-def]
    """:func:`_fm` for the int64 ``ii``."""
    return i64_mat(ii, 8 * off, rows, cols)


@kernel
def _separation_rows(q, out, ii, ff, lx, og, oh, op1, op0, od, n, l):  # type: ignore[no-untyped-def]
    """``g = (|p_a - p_b|^2 - d^2) / 2`` of each separation row (``shapes/product.py``), in the
    ambient general form: ``G = +-s (p_a - p_b)`` on the two positions (``p = s x``), ``qd =
    xi`` and ``qdd = a0`` on R3 / S2 leaves, ``Hess g[qd, qd] = |pd_a - pd_b|^2``, ``phi0 =
    B^T G`` per leaf."""
    ns = ii[I_NSEP]
    sep = ii[ii[I_SEP] : ii[I_SEP] + 3 * ns]
    sf = ff[ii[F_SEPF] : ii[F_SEPF] + SEP_W * ns]
    lt = ii[ii[I_LEAF] :]
    for s in range(ns):
        ui, la, lb = sep[3 * s], sep[3 * s + 1], sep[3 * s + 2]
        sa, sb, dist, gam, mu = (
            sf[SEP_W * s], sf[SEP_W * s + 1], sf[SEP_W * s + 2], sf[SEP_W * s + 3],
            sf[SEP_W * s + 4],
        )  # fmt: skip
        pa_o, pb_o = lt[la * LT_W + LT_PO], lt[lb * LT_W + LT_PO]
        ia, ib = lt[la * LT_W + LT_IO], lt[lb * LT_W + LT_IO]
        diff = (
            sa * q[pa_o] - sb * q[pb_o],
            sa * q[pa_o + 1] - sb * q[pb_o + 1],
            sa * q[pa_o + 2] - sb * q[pb_o + 2],
        )
        la_, lb_ = lx[la], lx[lb]
        xa, xb = K.vec3(la_, 0), K.vec3(lb_, 0)
        aa, ab = K.vec3(la_, 3), K.vec3(lb_, 3)
        Ga = K.scale3(sa, diff)
        Gb = K.scale3(-sb, diff)
        g = 0.5 * (K.dot3(diff, diff) - dist * dist)
        gdot = K.dot3(Ga, xa) + K.dot3(Gb, xb)
        h = gam * g + gdot
        dv = K.sub3(K.scale3(sa, xa), K.scale3(sb, xb))
        phi1 = gam * gdot + K.dot3(dv, dv) + (K.dot3(Ga, aa) + K.dot3(Gb, ab))
        pa = K.mtv3(K.mat9(la_, 6), Ga)
        pb = K.mtv3(K.mat9(lb_, 6), Gb)
        row = op0 + ui * n
        uff = P_VEC + V_UFF * n
        dd = 0.0
        for k in range(3):  # (the row's entries, summed as they are written)
            w = out[row + ia + k] + pa[k]
            out[row + ia + k] = w
            dd += w * out[uff + ia + k]
        for k in range(3):
            w = out[row + ib + k] + pb[k]
            out[row + ib + k] = w
            dd += w * out[uff + ib + k]
        out[og + ui] = g
        out[oh + ui] = h
        out[op1 + ui] = phi1
        out[od + ui] = dd + phi1 + mu * h**3


@njit(cache=True)  # not @kernel: numba.carray needs NRT
def product_rows(t, q, v, out, ii, ff, qb):  # type: ignore[no-untyped-def]
    """Rows, QP data and the scaled canonical QP (into the workspace buffer ``qb``) of one
    product state; returns ``kernels.OK`` or why the caller must take the numpy path (the
    closed-form laws are concluded here: ``out[P_VEC + V_FB * n:]``).

    Here only the views of the packed arrays are made (``numba.carray``, which needs NRT); the
    work is in kernels without reference counts (:func:`_leaf_rows`, :func:`_separation_rows`,
    :func:`_qp_rows`): a slice in a function with NRT costs two atomic counts, and the leaves'
    loop makes a dozen per leaf."""
    L, n, l = ii[I_NLEAF], ii[I_N], ii[I_L]
    mw, rw, sw, nrows = ii[I_MW], ii[I_RW], ii[I_SW], ii[I_NROWS]
    nr1 = max(nrows, 1)
    code = _leaf_rows(
        t, q, v, out, ii, ff, _fm(ff, ii[F_MP], L, mw), _fm(ff, ii[F_RP], L, rw),
        _fm(ff, ii[F_SPAR], nr1, sw), _fm(ff, ii[F_CPAR], nr1, 2), _fm(ff, ii[F_DUMMY], 1, 1),
        _fm(ff, ii[F_LX], L, LX_W), _im(ii, ii[I_IPL], L, K.IP_SIZE),
        _im(ii, ii[I_LEAF], L, LT_W),
    )  # fmt: skip
    if code != K.OK:
        return code
    og = P_VEC + V_COUNT * n
    oh, op1, op0 = og + l, og + 2 * l, og + 3 * l
    od = op0 + l * n
    _separation_rows(q, out, ii, ff, _fm(ff, ii[F_LX], L, LX_W), og, oh, op1, op0, od, n, l)
    kind = ii[I_KIND]
    if kind >= K.KIND_PD:
        return _closed_form(out, ii, ff, n, kind, out[P_C])
    # the scaled canonical QP (compiler.qp.QPWorkspace.load), n inputs
    nv, M = ii[I_NV], ii[I_M]
    return _qp_rows(
        out, ii, ff, f64_vec(qb, ii[I_QP_F], nv), f64_mat(qb, ii[I_QP_A], M, nv),
        f64_vec(qb, ii[I_QP_B], M), _fm(ff, ii[F_NEGH], n, n),
        _im(ii, ii[I_COLS], max(l, 1), COL_W),
    )  # fmt: skip


@kernel
def _leaf_rows(t, q, v, out, ii, ff, mp, rp, spar, cpar, dA, lx, ipl, lt):  # type: ignore[no-untyped-def]
    """Per leaf, the single-body kernel (rows only) on its slice of the state, its pieces moved
    into the product's rows buffer (``c`` and the vectors in the body frame of an SE3 body with
    ``force_frame: body``); the CLF sums in ``out[P_V:P_C + 1]``; ``lx`` what the separation
    rows read. ``kernels.OK`` or the leaf's decline code."""
    L, n, l, nrows = ii[I_NLEAF], ii[I_N], ii[I_L], ii[I_NROWS]
    gp = ff[ii[F_GP] : ii[F_GP] + K.GP_SIZE]
    given = ff[ii[F_GIVEN] : ii[F_GIVEN] + 15]
    db = ff[ii[F_DUMMY] : ii[F_DUMMY] + 1]
    sc = ii[ii[I_SC] : ii[I_SC] + nrows]
    rmap = ii[ii[I_RMAP] : ii[I_RMAP] + nrows]
    o_psi0, o_uff, o_eq, o_ev, o_vref = (
        P_VEC + V_PSI0 * n, P_VEC + V_UFF * n, P_VEC + V_EQ * n, P_VEC + V_EV * n,
        P_VEC + V_VREF * n,
    )  # fmt: skip
    og = P_VEC + V_COUNT * n
    oh, op1, op0 = og + l, og + 2 * l, og + 3 * l
    od = op0 + l * n
    out[op0 : op0 + l * n] = 0.0  # (a slice fill: ~4x faster than indexing out[op0 + k])
    V = psi = psi1 = c = 0.0
    for j in range(L):
        mc, po, io, fr = lt[j, LT_MC], lt[j, LT_PO], lt[j, LT_IO], lt[j, LT_FRAME]
        r0, nr, so = lt[j, LT_R0], lt[j, LT_NR], lt[j, LT_OUT]
        npt = 9 if mc == K.SO3 else 3
        oj = ff[so : so + K.OUT_G + 7 * nr]
        code = K.step_kernel(
            t, q[po : po + npt], v[io : io + 3], oj, ipl[j], mp[j], rp[j], given,
            sc[r0 : r0 + nr], spar[r0 : r0 + nr], cpar[r0 : r0 + nr], gp, dA, db, db,
        )  # fmt: skip
        if code != K.OK:
            return code
        # the leaf runs rows only (KIND_ROWS); the finiteness check its geometric_pd closed
        # form made (no bounds: fb = v_ref, u = u_ff + v_ref), so the statuses are unchanged
        for k in range(K.OUT_FB):
            if not math.isfinite(oj[k]):
                return K.NOT_FINITE
        for k in range(3):
            if not math.isfinite(oj[K.OUT_UFF + k] + oj[K.OUT_VREF + k]):
                return K.NOT_FINITE
        V += oj[K.OUT_V]
        psi += oj[K.OUT_PSI]
        psi1 += oj[K.OUT_PSI1]
        qj = K.point9(q, po, mc)
        xi = (v[io], v[io + 1], v[io + 2])
        a0 = K.drift3(mc, mp[j], qj, xi)
        B = K.input_blocks(mc, mp[j], qj)[0]
        p0 = K.vec3(oj, K.OUT_PSI0)
        uf = K.vec3(oj, K.OUT_UFF)
        vr = K.vec3(oj, K.OUT_VREF)
        Rm = B
        if fr >= 0:  # SE3 force in the body frame: B's block R / m, B^+'s m R^T
            Rm = K.mat9(q, lt[fr, LT_PO])
            B = K.scale9(1.0 / mp[j, 0], Rm)
            p0, uf, vr = K.mtv3(Rm, p0), K.mtv3(Rm, uf), K.mtv3(Rm, vr)
            # psi0.u_ff = w^T R R^T (.) is not the leaf's off SO3 (RK4 stage points): recompute
            c += K.dot3(p0, uf) + oj[K.OUT_PSI1] + gp[K.GP_ETA] * oj[K.OUT_V]
        else:
            c += oj[K.OUT_C]
        for k in range(3):
            out[o_psi0 + io + k] = p0[k]
            out[o_uff + io + k] = uf[k]
            out[o_eq + io + k] = oj[K.OUT_EQ + k]
            out[o_ev + io + k] = oj[K.OUT_EV + k]
            out[o_vref + io + k] = vr[k]
            lx[j, k] = xi[k]
            lx[j, 3 + k] = a0[k]
        for k in range(9):
            lx[j, 6 + k] = B[k]
        g0 = K.OUT_G
        for r in range(nr):
            ui = rmap[r0 + r]
            out[og + ui] = oj[g0 + r]
            out[oh + ui] = oj[g0 + nr + r]
            out[op1 + ui] = oj[g0 + 2 * nr + r]
            ph = K.vec3(oj, g0 + 3 * nr + 3 * r)
            for k in range(3):
                out[op0 + ui * n + io + k] = ph[k]
            if fr >= 0:  # as c: d_i = phi0.u_ff + phi1 + mu h^3 recomputed in the body frame
                ph = K.mtv3(Rm, ph)
                for k in range(3):
                    out[op0 + ui * n + io + k] = ph[k]
                h = oj[g0 + nr + r]
                mu = cpar[r0 + r, 1]
                out[od + ui] = K.dot3(ph, uf) + oj[g0 + 2 * nr + r] + mu * h**3
            else:
                out[od + ui] = oj[g0 + 6 * nr + r]
    out[P_V] = V
    out[P_PSI] = psi
    out[P_PSI1] = psi1
    out[P_C] = c
    return K.OK


@kernel
def _qp_rows(out, ii, ff, f, A, b, negH, cols):  # type: ignore[no-untyped-def]
    """The scaled canonical QP of a product state (``compiler.qp.QPWorkspace.load``) into the
    workspace's ``f``, ``A``, ``b``, and the finiteness checks; ``kernels.OK`` or the decline
    code. A CBF row's input coefficients are nonzero only in the columns of its leaf (or of
    its separation's two leaves), listed in ``cols`` (a count, then the columns in increasing
    order): its norm sums their squares in the order of the full row (the others add exact
    zeros: the same sum to the last bit), and each other entry of ``A``'s row is ``0 /
    -|phi0_i| = -0.0``, as the numpy path writes it."""
    n, l, kind = ii[I_N], ii[I_L], ii[I_KIND]
    nv, M, mb, i_cbf = ii[I_NV], ii[I_M], ii[I_MB], ii[I_ICBF]
    o_psi0, o_uff, o_vref = P_VEC + V_PSI0 * n, P_VEC + V_UFF * n, P_VEC + V_VREF * n
    op0 = P_VEC + V_COUNT * n + 3 * l
    od = op0 + l * n
    gp = ff[ii[F_GP] : ii[F_GP] + K.GP_SIZE]
    if mb:
        lo = ff[ii[F_LO] : ii[F_LO] + n]
        hi = ff[ii[F_HI] : ii[F_HI] + n]
        for k in range(n):
            b[k] = hi[k] - out[o_uff + k]
            b[n + k] = -(lo[k] - out[o_uff + k])
    if kind == K.KIND_SAFETY_FILTER:
        for k in range(n):
            s = 0.0
            for m in range(n):
                s += negH[k, m] * out[o_vref + m]
            f[k] = s
    else:
        s2 = 1.0
        for k in range(n):
            s2 += out[o_psi0 + k] * out[o_psi0 + k]
        inv = 1.0 / np.sqrt(s2)
        for k in range(n):
            A[mb, k] = out[o_psi0 + k] * inv
        A[mb, n] = -inv
        b[mb] = -out[P_C] * inv
    nonfinite = False  # a row of A with an entry that is not finite (decided after the loop)
    if kind != K.KIND_CLF_QP:
        tol = gp[K.GP_DEGENERATE]
        for i in range(l):
            row = out[op0 + i * n : op0 + (i + 1) * n]
            nc = cols[i, 0]
            s = 0.0
            for j in range(1, nc + 1):
                x = row[cols[i, j]]
                s += x * x
            nrm = np.sqrt(s)
            if not nrm >= tol:
                return K.DEGENERATE_ROW
            b[i_cbf + i] = out[od + i] / nrm
            Ai = A[i_cbf + i]
            Ai[:n] = -0.0
            for j in range(1, nc + 1):
                k = cols[i, j]
                Ai[k] = row[k] / -nrm
            if s == np.inf:  # an entry of inf, or a square that overflowed: look at the row
                for j in range(1, nc + 1):
                    nonfinite = nonfinite or not np.isfinite(Ai[cols[i, j]])
    # finite data, rhs below daqp's "no bound" (QPWorkspace.data_finite); the box rows of A
    # are the workspace's constant unit rows (written once, by QPWorkspace): their b only.
    # The CBF rows of A are finite where their squares' sum is (an inf entry makes it inf; a
    # NaN makes it NaN, a degenerate row above); the CLF row psi0 / sqrt(1 + |psi0|^2) where
    # psi0 is, which the last loop checks -- so A's rows need no entry by entry test
    # (each loop without an early exit, so that it vectorises; |x| < inf is finite x)
    ok = not nonfinite
    for r in range(M):
        ok &= abs(b[r]) < 1e30
    for k in range(nv):
        ok &= abs(f[k]) < np.inf
    for k in range(P_DELTA):  # the slots a QP step wrote (P_DELTA..P_VEC: not yet)
        ok &= abs(out[k]) < np.inf
    for k in range(P_VEC, P_VEC + V_FB * n):
        ok &= abs(out[k]) < np.inf
    return K.OK if ok else K.NOT_FINITE


@njit(cache=True)  # not @kernel: numba.carray needs NRT
def _closed_form(out, ii, ff, n, kind, c):  # type: ignore[no-untyped-def]
    """geometric_pd / clf_min_norm with the bounds clipping (``Controller.closed_form``), n-D."""
    o_psi0, o_uff, o_vref = P_VEC + V_PSI0 * n, P_VEC + V_UFF * n, P_VEC + V_VREF * n
    o_fb, o_u = P_VEC + V_FB * n, P_VEC + V_U * n
    feasible = True
    if kind == K.KIND_PD:
        for k in range(n):
            out[o_fb + k] = out[o_vref + k]
    else:  # controller.min_norm_feedback
        Hi = _fm(ff, ii[F_HINV], n, n)
        qn = 0.0
        for k in range(n):
            s = 0.0
            for m in range(n):
                s += Hi[k, m] * out[o_psi0 + m]
            out[o_fb + k] = s  # H^-1 psi0 for now
            qn += out[o_psi0 + k] * s
        finite = np.isfinite(qn) and np.isfinite(c)
        regular = qn > ff[ii[F_CLFDEG]]
        scale = -c / qn if (finite and regular and c > 0.0) else 0.0
        for k in range(n):
            out[o_fb + k] = out[o_fb + k] * scale if scale != 0.0 else 0.0
        feasible = finite and (regular or c <= 0.0)
    saturated = False
    if ii[I_BOUNDS] != 0:
        lo = ff[ii[F_LO] : ii[F_LO] + n]
        hi = ff[ii[F_HI] : ii[F_HI] + n]
        for k in range(n):
            u = out[o_uff + k] + out[o_fb + k]
            if min(max(u, lo[k]), hi[k]) != u:
                saturated = True
        if saturated:
            for k in range(n):
                u = out[o_uff + k] + out[o_fb + k]
                out[o_fb + k] = min(max(u, lo[k]), hi[k]) - out[o_uff + k]
    for k in range(n):
        if not np.isfinite(out[o_fb + k]):
            return K.NOT_FINITE
        out[o_u + k] = out[o_uff + k] + out[o_fb + k]
    out[P_FEAS] = 1.0 if feasible else 0.0
    out[P_SAT] = 1.0 if saturated else 0.0
    out[P_DELTA] = 0.0
    out[P_STATUS] = 0.0
    for k in range(P_VEC + V_COUNT * n):
        if not np.isfinite(out[k]):
            return K.NOT_FINITE
    return K.OK


@njit(cache=True)  # not @kernel: numba.carray needs NRT
def _c_solve(ii, ff, k, r, src, dst):  # type: ignore[no-untyped-def]
    """Copy ``src`` into the solver's ``dst`` and solve (``cdaqp.ws_solve`` on the addresses
    ``ii[k : k + ADDR_SIZE]``: on the solver's kept workspace, or a daqp_quadprog call; the
    result struct at ``ff[ii[r]:]``); its exit flag and iterations."""
    # the solver gets a copy: it cannot change what its answer is checked on (by 8-byte words:
    # numba's byte-slice assignment is ~10x slower on the 0.6 MB buffer of a 32-body team)
    copy_bytes(dst, src)
    res = carray(i32_at(addr_of(ff) + 8 * ii[r]), 80)
    res[cdaqp.RES_EXIT // 4] = -99  # a call that wrote nothing is not an answer
    cdaqp.ws_solve(ii[k : k + cdaqp.ADDR_SIZE])
    return res[cdaqp.RES_EXIT // 4], res[cdaqp.RES_ITER // 4]


@njit(cache=True)  # not @kernel: numba.carray needs NRT
def _infeasible(out, active, ii, ff, lb, lc, P, A, b, f, ap):  # type: ignore[no-untyped-def]
    """``QPBackendBase._recover(INFEASIBLE)`` on its main line for n inputs (as
    ``fused._infeasible`` for 3): the least-violation LP (its C solve, ``QPWorkspace.load_lp``),
    ``check_lp``, ``t*`` at the box-clipped LP point, then the ``zero`` fallback (the default);
    ``least_violation`` and anything off that line: HANDOFF.

    The sums over a CBF row (the LP's check, ``t*``, the active set) run over its nonzero
    input columns (``_qp_rows``' table: the other terms are exact zeros, so the same sums to the
    last bit), the LP's ``t`` column last as in the full row; an LP point with an entry that is
    not finite is handed over (as the full sums' NaN would)."""
    n, l, i_cbf, mb = ii[I_N], ii[I_LQP], ii[I_ICBF], ii[I_MB]
    if l == 0:
        return HANDOFF  # t* = 0: "feasible after all", the rare branch
    if ii[I_LV] != 0:
        # least_violation's answer is the QP on rows relaxed by t* + 1e-9 (1 + t*): a set that
        # thin moves v by ~1e-8 relative under a rounding-level change of t* (measured), and
        # t* here would be summed in another order than the backend's BLAS product: the
        # backend concludes it, so both paths give the same answer to rounding
        return HANDOFF
    res_tol, kkt_tol = ap[K.AP_RES_TOL], ap[K.AP_KKT_TOL]
    rec = ff[ii[F_REC] : ii[F_REC] + 3]
    mlp, j0, nl = ii[I_MLP], ii[I_LPICBF], n + 1
    cols = _im(ii, ii[I_COLS], max(l, 1), COL_W)
    lpA = f64_mat(lb, ii[I_LP_A], mlp, nl)
    lpb = f64_vec(lb, ii[I_LP_B], mlp)
    lpf = f64_vec(lb, ii[I_LP_F], nl)
    for i in range(l):
        for k in range(n):
            lpA[j0 + i, k] = A[i_cbf + i, k]
        lpb[j0 + i] = b[i_cbf + i]
    for r in range(mb):
        lpb[r] = b[r]
    flag = 0
    if ii[SB_LP + B_ON] != 0:  # the simple-bounds form first; any other answer than an optimum:
        lpP = f64_mat(lb, ii[I_LP_P], nl, nl)  # the canonical LP decides
        flag, _ = _bounded_solve(ii, ff, SB_LP, lpP, lpf, lpA, lpb, n, ii[F_XL], ii[F_LAML])
        if flag != 1:
            flag = 0
    if flag == 0:
        flag, _ = _c_solve(ii, ff, I_CADDR_LP, F_RESL, lb, lc)
    if flag != 1:
        return HANDOFF
    xl = ff[ii[F_XL] : ii[F_XL] + nl]
    ml = ff[ii[F_LAML] : ii[F_LAML] + mlp]
    finite = True
    for k in range(nl):
        finite &= abs(xl[k]) < np.inf
    if not finite:
        return HANDOFF
    # check_lp: residual and KKT relative to 1 + |t|
    scale = 1.0 + abs(xl[n])
    worst = -np.inf
    gap = 0.0
    dual = 0.0
    gs = ff[ii[F_GS] : ii[F_GS] + nl + n]  # scratch: nv + 1 >= nl entries, then n more
    g = gs[:nl]
    for k in range(nl):
        g[k] = lpf[k]
    for r in range(mlp):
        w = 0.0
        if r < j0:  # the box and -t <= 0: the full row
            for k in range(nl):
                w += lpA[r, k] * xl[k]
        else:
            i = r - j0
            for j in range(1, cols[i, 0] + 1):
                w += lpA[r, cols[i, j]] * xl[cols[i, j]]
            w += lpA[r, n] * xl[n]
        viol = w - lpb[r]
        if viol > worst or viol != viol:
            worst = viol
        gap += ml[r] * viol
        if -ml[r] > dual or ml[r] != ml[r]:
            dual = -ml[r]
        if ml[r] != 0.0:  # an inactive row adds +-0 to g (|g| is what is read): skipped
            if r < j0:
                for k in range(nl):
                    g[k] += lpA[r, k] * ml[r]
            else:  # (g's other entries: +-0 added, the same |g|; a NaN ml is in dual)
                i = r - j0
                for j in range(1, cols[i, 0] + 1):
                    g[cols[i, j]] += lpA[r, cols[i, j]] * ml[r]
                g[n] += lpA[r, n] * ml[r]
    stat = 0.0
    for k in range(nl):
        if abs(g[k]) > stat or g[k] != g[k]:
            stat = abs(g[k])
    residual = max(worst, 0.0) / scale
    gap = abs(gap) / scale
    if not np.isfinite(stat + gap + dual + residual):
        return HANDOFF
    if not (residual <= res_tol and max(stat, max(gap, dual)) <= kkt_tol):
        return HANDOFF
    # t* at the box-clipped LP point
    vv = gs[nl : nl + n]
    for k in range(n):
        vv[k] = min(max(xl[k], -b[n + k]), b[k]) if mb else xl[k]
    smin = np.inf
    for i in range(l):
        s = b[i_cbf + i]
        for j in range(1, cols[i, 0] + 1):
            s -= A[i_cbf + i, cols[i, j]] * vv[cols[i, j]]
        if s < smin or s != s:
            smin = s
    t_star = max(0.0, -smin)
    if not np.isfinite(t_star) or t_star > max(xl[n], 0.0) + 10 * res_tol * (1.0 + abs(xl[n])):
        return HANDOFF
    if t_star <= rec[REC_FEASIBLE]:
        return HANDOFF  # the LP contradicts the solver's infeasibility claim: the rare branch
    has_clf = ii[I_NV] > n
    o_psi0, o_fb = P_VEC + V_PSI0 * n, P_VEC + V_FB * n
    # zero: v = 0 clipped into the box, the best delta for it
    for k in range(n):
        vv[k] = min(max(0.0, -b[n + k]), b[k]) if mb else 0.0
    delta = 0.0
    if has_clf:
        s = 0.0
        for k in range(n):
            s += out[o_psi0 + k] * vv[k]
        delta = max(0.0, s + out[P_C])
        if not np.isfinite(delta):
            delta = 0.0
    # general_result: the active set on the unrelaxed rows. Where v = 0 (the box holds 0),
    # every product of A's finite rows with it is +-0: not computed, as only |s| is read
    nz = 0
    for k in range(n):
        if vv[k] != 0.0:
            nz += 1
    for i in range(l):
        s = b[i_cbf + i]
        if nz:
            for j in range(1, cols[i, 0] + 1):
                s -= A[i_cbf + i, cols[i, j]] * vv[cols[i, j]]
        active[i] = abs(s) <= rec[REC_ACTIVE]
    o_uff, o_u = P_VEC + V_UFF * n, P_VEC + V_U * n
    for k in range(n):
        out[o_fb + k] = vv[k]
        out[o_u + k] = out[o_uff + k] + vv[k]
    out[P_DELTA] = delta
    out[P_FEAS] = 0.0
    out[P_SAT] = 0.0
    out[P_STATUS] = ST_INFEASIBLE
    return K.OK


@njit(cache=True)  # not @kernel: numba.carray needs NRT
def _bounded_solve(ii, ff, blk, P, f, A, b, n, ox, olam):  # type: ignore[no-untyped-def]
    """DAQP's C solve of a canonical problem ``(P, f, A, b)`` (the QP, or the least-violation
    LP) in its simple-bounds form (the block ``ii[blk:]``): the box rows ``v_k <= b_k``,
    ``-v_k <= b_{n+k}`` (its first ``2 n`` rows) as DAQP's bounds ``-b_{n+k} <= v_k <= b_k``
    (one multiplier each), the other rows as they are. The same problem, the same iterations
    (the box rows are unit rows: DAQP picks the same constraints in the same order; measured:
    the same x to the last bit), without the ``2 n`` dense box rows in DAQP's setup and
    products (~30 % of the QP solve of an 8-body team). The solver gets its own copy, written
    here from the canonical arrays. Its exit flag and iterations; on an optimum, ``x`` and the
    canonical multipliers at ``ff[ox:]``, ``ff[olam:]`` (where the checks read them)."""
    M, nv = A.shape
    mb = 2 * n
    sm = ii[blk + B_M]
    g = M - mb
    sH = ff[ii[blk + B_H] : ii[blk + B_H] + nv * nv]
    for i in range(nv):
        for k in range(nv):
            sH[i * nv + k] = P[i, k]
    sf = ff[ii[blk + B_F] : ii[blk + B_F] + nv]
    for k in range(nv):
        sf[k] = f[k]
    sA = ff[ii[blk + B_A] : ii[blk + B_A] + g * nv]
    for r in range(g):
        for k in range(nv):
            sA[r * nv + k] = A[mb + r, k]
    bu = ff[ii[blk + B_BU] : ii[blk + B_BU] + sm]
    bl = ff[ii[blk + B_BL] : ii[blk + B_BL] + sm]
    for k in range(n):
        bu[k] = b[k]
        bl[k] = -b[n + k]
    for r in range(g):
        bu[n + r] = b[mb + r]
        bl[n + r] = -BIG
    sense = carray(i32_at(addr_of(ff) + 8 * ii[blk + B_SENSE]), sm)
    for k in range(sm):
        sense[k] = 0
    res = carray(i32_at(addr_of(ff) + 8 * ii[blk + B_RES]), 80)
    res[cdaqp.RES_EXIT // 4] = -99  # a call that wrote nothing is not an answer
    c = blk + B_ADDR
    cdaqp.ccall3(ii[c], ii[c + 1], ii[c + 2], ii[c + 3])
    flag, iters = res[cdaqp.RES_EXIT // 4], res[cdaqp.RES_ITER // 4]
    if flag == 1:
        sx = ff[ii[blk + B_X] : ii[blk + B_X] + nv]
        sl = ff[ii[blk + B_LAM] : ii[blk + B_LAM] + sm]
        x = ff[ox : ox + nv]
        lam = ff[olam : olam + M]
        for k in range(nv):
            x[k] = sx[k]
        for k in range(n):  # a bound's multiplier: > 0 its upper row, < 0 its lower row
            lam[k] = max(sl[k], 0.0)
            lam[n + k] = max(-sl[k], 0.0)
        for r in range(g):
            lam[mb + r] = sl[n + r]
    return flag, iters


@njit(cache=True)  # not @kernel: numba.carray needs NRT
def product_step(t, q, v, out, active, ii, ff, qb, qc, lb, lc):  # type: ignore[no-untyped-def]
    """One product QP step in one call: :func:`product_rows`, DAQP's C solve of a copy of the
    workspace buffer, the acceptance test. ``kernels.OK`` (a verified optimum in ``out``), a
    decline code of :func:`product_rows`, or :data:`HANDOFF` (``out[P_FLAG]``,
    ``out[P_ITERS]``: the solve's exit flag and iterations).

    With input bounds (``ii[I_SB]``), the first solve is :func:`_bounded_solve`: an optimum it
    finds is checked on the canonical arrays as any; an infeasible QP goes to the recovery as
    any; anything else (another exit flag, a failed check) is solved again in the canonical
    form, and what follows is the path without it (so a HANDOFF always hands over the canonical
    solve, the one the backend would have made)."""
    code = product_rows(t, q, v, out, ii, ff, qb)
    if code != K.OK:
        return code
    n, nv, M = ii[I_N], ii[I_NV], ii[I_M]
    P = f64_mat(qb, ii[I_QP_P], nv, nv)
    f = f64_vec(qb, ii[I_QP_F], nv)
    A = f64_mat(qb, ii[I_QP_A], M, nv)
    b = f64_vec(qb, ii[I_QP_B], M)
    ap = ff[ii[F_AP] : ii[F_AP] + K.AP_SIZE]
    gs = ff[ii[F_GS] : ii[F_GS] + nv]  # the acceptance test's gradient (no allocation)
    flag = 0
    if ii[I_SB] != 0:
        flag, iters = _bounded_solve(ii, ff, SB_QP, P, f, A, b, n, ii[F_X], ii[F_LAM])
        out[P_FLAG] = flag
        out[P_ITERS] = iters
        if flag == 1:
            x = ff[ii[F_X] : ii[F_X] + nv]
            lam = ff[ii[F_LAM] : ii[F_LAM] + M]
            if K.accept_into(x, lam, P, A, b, f, ap, active, gs):
                return _optimum(out, x, n, nv)
        if flag != -1:
            flag = 0  # not concluded in this form: the canonical solve below
    if flag == 0:
        flag, iters = _c_solve(ii, ff, I_CADDR, F_RES, qb, qc)
        out[P_FLAG] = flag  # what a HANDOFF hands over (later solves overwrite the result struct)
        out[P_ITERS] = iters
    if flag == -1:
        code = _infeasible(out, active, ii, ff, lb, lc, P, A, b, f, ap)
        if code == HANDOFF:  # the canonical solve's answer, for backend.conclude
            flag, iters = _c_solve(ii, ff, I_CADDR, F_RES, qb, qc)
            out[P_FLAG] = flag
            out[P_ITERS] = iters
        return code
    if flag != 1:
        return HANDOFF
    x = ff[ii[F_X] : ii[F_X] + nv]
    lam = ff[ii[F_LAM] : ii[F_LAM] + M]
    if not K.accept_into(x, lam, P, A, b, f, ap, active, gs):
        return HANDOFF
    return _optimum(out, x, n, nv)


@kernel
def _optimum(out, x, n, nv):  # type: ignore[no-untyped-def]
    """Write a verified optimum ``x`` of the QP into the rows buffer; ``kernels.OK``."""
    o_uff, o_fb, o_u = P_VEC + V_UFF * n, P_VEC + V_FB * n, P_VEC + V_U * n
    for k in range(n):
        out[o_fb + k] = x[k]
        out[o_u + k] = out[o_uff + k] + x[k]
    out[P_DELTA] = x[n] if nv > n else 0.0
    out[P_FEAS] = 1.0
    out[P_SAT] = 0.0  # (the closed forms' slot: a concluded step's buffer is all written)
    out[P_STATUS] = ST_OPTIMAL
    return K.OK


OK_INFEASIBLE = 6
"""Return code of :func:`product_entry`: concluded in compiled code with ``infeasible_fallback``
(``kernels.OK``: concluded ``optimal``; the codes of ``fast.fused``, which the controller's
one-call step reads)."""


@njit(cache=True)  # not @kernel: calls product_step (NRT)
def _entry_core(t, q, v, out, active, ii, ff, qb, qc, lb, lc):  # type: ignore[no-untyped-def]
    l_qp, l, o = ii[I_LQP], ii[I_L], ii[I_NOUT]
    code = product_step(t, q, v, out, active, ii, ff, qb, qc, lb, lc)
    if code == K.OK:
        for i in range(l):
            out[o + i] = 1.0 if i < l_qp and active[i] else 0.0
        if out[P_STATUS] != ST_OPTIMAL:
            return OK_INFEASIBLE
    return code


@njit(cache=True)  # not @kernel: allocates
def product_entry(t, q, v, out, ii, ff, qb, qc, lb, lc):  # type: ignore[no-untyped-def]
    """:func:`product_step` for the controller's one-call step (``ProductStep.lean``): the
    active set as 0.0 / 1.0 after the rows buffer (``out[nout : nout + l]``, ``nout =
    ii[I_NOUT]``), so that ``out`` is the step's only allocation. The codes of
    :func:`product_step`, :data:`OK_INFEASIBLE` for a concluded infeasible step.
    :func:`product_entry_at` is the same with ``ii`` by address (what the controller calls)."""
    active = np.zeros(ii[I_LQP], dtype=np.bool_)
    return _entry_core(t, q, v, out, active, ii, ff, qb, qc, lb, lc)


BAD_SHAPE = 5
"""Return code of :func:`product_entry_at`: ``q``, ``v`` or ``out`` is not of the step's
sizes (nothing was computed; the general path decides, the numpy path gives the error)."""


@njit(cache=True)  # not @kernel: as_flat may copy
def _entry_at(t, q, v, out, iia):  # type: ignore[no-untyped-def]
    head = carray(i64_at(iia), I_HEADER)
    ii = carray(i64_at(iia), head[I_IISIZE])
    if q.shape[0] != ii[I_QLEN] or v.shape[0] != ii[I_N] or out.shape[0] < ii[I_NOUT] + ii[I_L]:
        return BAD_SHAPE
    ff, qb, qc, lb, lc = buffers_at(ii, I_ADDR)
    active = carray(u8_at(ii[I_ACT]), max(ii[I_LQP], 1))  # every entry a concluded step reads
    return _entry_core(t, as_flat(q), as_flat(v), out, active, ii, ff, qb, qc, lb, lc)  # is written


if _NUMBA:
    # (t, q, v, out, address of ii): float64 C-contiguous writable vectors (the hot path) or
    # any float64 vectors (copied inside); anything else is a TypeError, never a compilation
    _V1 = types.float64[::1]
    _A1 = types.Array(types.float64, 1, "A", readonly=True, aligned=False)
    _ENTRY_SIGS = [
        types.int64(types.float64, qa, va, _V1, types.int64) for qa, va in ((_V1, _V1), (_A1, _A1))
    ]
else:  # pragma: no cover - numba is a declared dependency
    _ENTRY_SIGS = []


@njit(_ENTRY_SIGS, cache=True)  # not @kernel: as_flat may copy
def product_entry_at(t, q, v, out, iia):  # type: ignore[no-untyped-def]
    """:func:`product_entry` in one call of five arguments, ``ii`` by its address ``iia`` (it
    holds the addresses of ``ff``, of the workspace buffers and of a scratch active set, which
    the :class:`ProductStep` keeps alive): ~0.1 us of unboxing per array argument less. The
    codes of :func:`product_entry`, or :data:`BAD_SHAPE`."""
    return _entry_at(t, q, v, out, iia)


# ---------------------------------------------------------------------- packing
class _Leaf:
    __slots__ = ("io", "man", "mc", "mp", "po", "ref", "rows")

    def __init__(self, man: Manifold, mc: int, mp: np.ndarray, po: int, io: int, ref: Any):
        self.man, self.mc, self.mp, self.po, self.io, self.ref = man, mc, mp, po, io, ref
        self.rows: list[tuple[int, int, np.ndarray]] = []  # (user row, shape code, spar row)


class _Plan:
    """A product controller flattened into leaves, leaf rows and separation rows."""

    def __init__(self) -> None:
        self.leaves: list[_Leaf] = []
        self.frames: dict[int, int] = {}  # leaf -> leaf whose R multiplies its force (SE3 body)
        self.seps: list[tuple[int, int, int, float, float, float]] = []


def _flatten(man: Manifold, ref: Any, po: int, io: int, plan: _Plan) -> str | None:
    t = type(man)
    if t is ProductManifold or t is SE3:
        assert isinstance(man, ProductManifold)
        fam = getattr(ref, "family", None)
        if not (fam is not None and fam[0] == "product" and len(fam[1]) == man.size):
            return "a user-made reference on a product (no per-body reference families)"
        first = len(plan.leaves)
        for j, bm in enumerate(man.body_manifolds):
            why = _flatten(
                bm, fam[1][j], po + man.point_offsets[j], io + man.input_offsets[j], plan
            )
            if why is not None:
                return why
        if isinstance(man, SE3) and man.force_frame == "body":
            plan.frames[first] = first + 1  # position leaf, attitude leaf
        return None
    mpar = manifold_params(man)
    if mpar is None:
        return f"no compiled kernel for the body manifold {man!r}"
    if motion_params(ref) is None:
        return f"a user-made reference on a body {man.name} (no built-in reference family)"
    plan.leaves.append(_Leaf(man, mpar[0], mpar[1], po, io, ref))
    return None


def _leaf_at(plan: _Plan, po: int) -> int | None:
    for j, lf in enumerate(plan.leaves):
        if lf.po == po:
            return j
    return None


def _place(
    shape: Any, man: Manifold, po: int, rows: np.ndarray, cs: Any, plan: _Plan
) -> str | None:
    """Assign the rows ``rows`` (user indices) of ``shape`` on ``man`` (at offset ``po``)."""
    if type(shape) is OnBody:
        if not isinstance(man, ProductManifold):
            return "an on_body constraint on a body that is not a product"
        j = shape.body
        return _place(shape.inner, man.body_manifolds[j], po + man.point_offsets[j], rows, cs, plan)
    if type(shape) is Separation:
        if not isinstance(man, ProductManifold):
            return "a separation on a body that is not a product"
        for i, ui in enumerate(rows):
            la = _leaf_at(plan, po + int(shape.offsets[i, 0]))
            lb = _leaf_at(plan, po + int(shape.offsets[i, 1]))
            if la is None or lb is None or la == lb:
                return "a separation whose body position is not a point mass or a pendulum bob"
            if plan.leaves[la].mc == K.SO3 or plan.leaves[lb].mc == K.SO3:
                return "a separation on an SO3 body"
            sa, sb = (float(x) for x in shape.scales[i])
            plan.seps.append((int(ui), la, lb, sa, sb, float(shape.distance[i])))
        return None
    jl = _leaf_at(plan, po)
    if jl is None or plan.leaves[jl].man is not man:
        return f"a {shape.name} constraint on a whole product (not on one R3, S2 or SO3 part)"
    why = _shape_reason(shape)
    if why is not None:
        return why
    k = shape.size
    blk = SimpleNamespace(shape=shape, index=np.arange(k))
    packed = shape_rows(SimpleNamespace(size=k, blocks=(blk,)))
    assert not isinstance(packed, list)
    sc, spar = packed
    for i, ui in enumerate(rows):
        plan.leaves[jl].rows.append((int(ui), int(sc[i]), spar[i]))
    return None


def _leaf_kinds(man: Manifold) -> str | None:
    t = type(man)
    if t is ProductManifold or t is SE3:
        assert isinstance(man, ProductManifold)
        for bm in man.body_manifolds:
            why = _leaf_kinds(bm)
            if why is not None:
                return why
        return None
    if manifold_params(man) is None:
        return f"no compiled kernel for the body manifold {man!r}"
    return None


def manifold_reason(man: ProductManifold) -> str | None:
    """Why the compiled product step has no kernel for some body of ``man`` (None: it has one
    for every body)."""
    why = _leaf_kinds(man)
    if why is None:
        return None
    return f"the compiled product step declines: {why}; this controller runs on the numpy path"


def _shape_reason(shape: Any) -> str | None:
    if type(shape) is OnBody:
        return _shape_reason(shape.inner)
    if type(shape) is Separation:
        return None
    k = shape.size
    blk = SimpleNamespace(shape=shape, index=np.arange(k))
    packed = shape_rows(SimpleNamespace(size=k, blocks=(blk,)))
    if isinstance(packed, list):
        return f"{', '.join(packed)} constraints (no compiled kernel for the shape)"
    return None


def constraints_reason(cs: Any) -> str | None:
    """Why the compiled product step does not compute some block of ``cs`` (None: it
    computes every block's shape)."""
    for blk in cs.blocks:
        why = _shape_reason(blk.shape)
        if why is not None:
            return f"the compiled product step declines: {why}; this runs on the numpy path"
    return None


def _plan(ctrl: Any) -> _Plan | str:
    plan = _Plan()
    why = _flatten(ctrl.manifold, ctrl.reference, 0, 0, plan)
    if why is not None:
        return why
    for blk in ctrl.constraints.blocks:
        why = _place(blk.shape, ctrl.manifold, 0, np.asarray(blk.index), ctrl.constraints, plan)
        if why is not None:
            return why
    return plan


def product_reason(ctrl: Any) -> str | None:
    """Why the compiled product step does not take ``ctrl`` (None: it does, where the state
    allows): a body manifold, reference, shape or backend it has no kernel for."""
    if not K.AVAILABLE:
        return "numba is not available"
    if ctrl.kind not in KINDS:
        return f"controller kind {ctrl.kind!r}"
    backend = ctrl.qp_backend
    if backend is not None and type(backend) is not DaqpBackend:
        return f"the {ctrl.backend_name!r} backend (the compiled step solves with DAQP)"
    plan = _plan(ctrl)
    return plan if isinstance(plan, str) else None


def make_product_step(ctrl: Any) -> ProductStep | None:
    """The compiled step of a product controller, or None (the numpy path; see
    :func:`product_reason`)."""
    if product_reason(ctrl) is not None:
        return None
    plan = _plan(ctrl)
    assert not isinstance(plan, str)
    return ProductStep(ctrl, plan)


def _pack(blocks: dict[str, np.ndarray], dtype: Any) -> tuple[np.ndarray, dict[str, int]]:
    offs, o = {}, 0
    for name, a in blocks.items():
        offs[name] = o
        o += a.size
    buf = np.zeros(max(o, 1), dtype=dtype)
    for name, a in blocks.items():
        buf[offs[name] : offs[name] + a.size] = a.ravel()
    return buf, offs


class ProductStep:
    """Flat arrays of one product controller and its compiled step (the interface of
    :class:`geocbf_spec.fast.FastStep` that :class:`~geocbf_spec.Controller` uses).

    Build it with :func:`make_product_step`.
    """

    n_res: int
    """Size of the one-call step's buffer: the rows buffer, then the active set (0.0 / 1.0)."""
    spans: tuple[int, int, int, int, int]
    """Where the rows buffer holds ``u`` and ``v`` (offsets, length ``n``), ``delta`` and
    ``feasible`` (what a :class:`~geocbf_spec.controller.StepResult` of :attr:`lean` reads)."""

    def __init__(self, ctrl: Any, plan: _Plan) -> None:
        man, cs, clf, tol = ctrl.manifold, ctrl.constraints, ctrl.clf, ctrl.tol
        self.n = n = int(man.input_dim)
        self.l = l = int(cs.size)
        self.point_shape = tuple(man.point_shape)
        self._v_shape = (n,)
        self.bounds = ctrl.bounds
        self.kind = ctrl.kind
        kind = KINDS[ctrl.kind]
        leaves = plan.leaves
        L = len(leaves)
        # leaf rows in leaf order
        sc_l: list[int] = []
        spar_l: list[np.ndarray] = []
        cpar_l: list[tuple[float, float]] = []
        rmap_l: list[int] = []
        lt = np.zeros((L, LT_W), dtype=np.int64)
        sw = 1
        for lf in leaves:
            for _, _, row in lf.rows:
                sw = max(sw, row.size)
        gamma, mu = np.asarray(cs.gamma, dtype=float), np.asarray(cs.mu, dtype=float)
        scr_sizes = []
        for j, lf in enumerate(leaves):
            lt[j, LT_MC], lt[j, LT_PO], lt[j, LT_IO] = lf.mc, lf.po, lf.io
            lt[j, LT_FRAME] = plan.frames.get(j, -1)
            lt[j, LT_R0], lt[j, LT_NR] = len(sc_l), len(lf.rows)
            for ui, code, row in lf.rows:
                sc_l.append(code)
                r = np.zeros(sw)
                r[: row.size] = row
                spar_l.append(r)
                cpar_l.append((gamma[ui], mu[ui]))
                rmap_l.append(ui)
            scr_sizes.append(K.out_size(len(lf.rows)))
        nrows = len(sc_l)
        rps = [np.asarray(motion_params(lf.ref), dtype=float) for lf in leaves]
        rw = max(r.size - 1 for r in rps)
        rp = np.zeros((L, rw))
        mp = np.zeros((L, MP_W))
        ipl = np.zeros((L, K.IP_SIZE), dtype=np.int64)
        for j, lf in enumerate(leaves):
            rp[j, : rps[j].size - 1] = rps[j][1:]
            mp[j, : lf.mp.size] = lf.mp
            ipl[j, K.IP_MANIFOLD] = lf.mc
            ipl[j, K.IP_REFERENCE] = int(rps[j][0])
            ipl[j, K.IP_KIND] = K.KIND_ROWS  # the leaf kernel stops after the rows
            ipl[j, K.IP_L] = len(lf.rows)
        gp = np.zeros(K.GP_SIZE)
        gp[K.GP_ALPHA], gp[K.GP_EPS], gp[K.GP_ETA] = clf.alpha, clf.eps, clf.eta
        gp[K.GP_KP], gp[K.GP_KD] = ctrl.kp, ctrl.kd
        gp[K.GP_STATE_TOL] = tol.state_manifold
        gp[K.GP_DEGENERATE] = tol.degenerate_row
        gp[K.GP_SMALL_ANGLE] = DEFAULT.small_angle  # what lie.exp_so3 (the reference) uses
        gp[K.GP_CLF_DEGENERATE] = DEFAULT.clf_degenerate
        ns = len(plan.seps)
        sep_i = np.array([s[:3] for s in plan.seps], dtype=np.int64).reshape(ns, 3)
        sep_f = np.array(
            [(s[3], s[4], s[5], gamma[s[0]], mu[s[0]]) for s in plan.seps], dtype=float
        ).reshape(ns, SEP_W)
        lo = hi = np.zeros(n)
        if ctrl.bounds is not None:
            lo, hi = np.asarray(ctrl.bounds[0], float), np.asarray(ctrl.bounds[1], float)
        backend = ctrl.qp_backend
        self.closed_form = backend is None
        ws = backend.ws if backend is not None else None
        nv = ws.n if ws is not None else n
        M = ws.M if ws is not None else 0
        ap = np.zeros(K.AP_SIZE)
        mlp = int(ws.lp_A.shape[0]) if ws is not None else 1
        rec = np.zeros(3)
        mb = int(ws.mb) if ws is not None else 0
        sm = n + M - mb  # the simple-bounds forms' m: n bounds, then the general rows
        sml = n + mlp - mb
        if ws is not None:
            qt = ws.qtol
            rec[REC_FEASIBLE], rec[REC_LV_MARGIN], rec[REC_ACTIVE] = (
                qt.feasible,
                qt.lv_margin,
                qt.active,
            )
            ap[K.AP_SF] = float(ws.sf)
            ap[K.AP_LAM_MAX] = ws.lam_max
            ap[K.AP_I_CBF] = ws.i_cbf
            ap[K.AP_L] = ws.l
            ap[K.AP_NEG_ACTIVE] = -ws.qtol.active
            ap[K.AP_RES_TOL] = tol.qp_residual
            ap[K.AP_KKT_TOL] = tol.qp_optimality
        fblocks = {
            "mp": mp, "rp": rp, "spar": np.array(spar_l).reshape(nrows, sw) if nrows
            else np.zeros((1, sw)), "cpar": np.array(cpar_l).reshape(nrows, 2) if nrows
            else np.zeros((1, 2)), "gp": gp, "sep": sep_f, "lo": lo, "hi": hi,
            "negH": -np.asarray(ctrl.H, float), "Hinv": np.asarray(ctrl.H_inv, float), "ap": ap,
            "lx": np.zeros((L, LX_W)), "given": np.zeros(15), "dummy": np.zeros(1),
            "x": np.zeros(nv), "lam": np.zeros(max(M, 1)), "res": np.zeros(40),
            "clfdeg": np.array([DEFAULT.clf_degenerate]), "scr": np.zeros(sum(scr_sizes)),
            "xl": np.zeros(n + 1), "laml": np.zeros(mlp), "resl": np.zeros(40), "rec": rec,
            "gs": np.zeros(nv + 1 + n),
        }  # fmt: skip
        for pre, nvar, m in (("sbq_", nv, sm), ("sbl_", n + 1, sml)):  # the simple-bounds forms
            assert not any(k.startswith(pre) for k in fblocks)
            fblocks |= {
                pre + "H": np.zeros(nvar * nvar), pre + "f": np.zeros(nvar),
                pre + "A": np.zeros(m * nvar), pre + "bu": np.zeros(m), pre + "bl": np.zeros(m),
                pre + "sense": np.zeros((m + 1) // 2), pre + "x": np.zeros(nvar),
                pre + "lam": np.zeros(m), pre + "res": np.zeros(40),
            }  # fmt: skip
        ff, fo = _pack(fblocks, np.float64)
        o = fo["scr"]
        for j, size in enumerate(scr_sizes):
            lt[j, LT_OUT] = o
            o += size
        # each CBF row's input columns: its leaf's, or its separation's two leaves' (_qp_rows)
        cols = np.zeros((max(l, 1), COL_W), dtype=np.int64)
        for lf in leaves:
            for ui, _, _ in lf.rows:
                cols[ui, 0], cols[ui, 1:4] = 3, range(lf.io, lf.io + 3)
        for ui, la, lb, *_ in plan.seps:
            ia, ib = leaves[la].io, leaves[lb].io
            cols[ui, 0], cols[ui, 1:7] = 6, sorted({*range(ia, ia + 3), *range(ib, ib + 3)})
        iblocks = {
            "head": np.zeros(I_HEADER, dtype=np.int64), "leaf": lt, "ipl": ipl,
            "sc": np.array(sc_l, dtype=np.int64), "rmap": np.array(rmap_l, dtype=np.int64),
            "sep": sep_i, "cols": cols,
        }  # fmt: skip
        ii, io = _pack(iblocks, np.int64)
        ii[I_NLEAF], ii[I_N], ii[I_L], ii[I_KIND] = L, n, l, kind
        ii[I_BOUNDS] = ctrl.bounds is not None
        ii[I_NV], ii[I_M] = nv, M
        ii[I_NSEP], ii[I_SW], ii[I_RW], ii[I_MW], ii[I_NROWS] = ns, sw, rw, MP_W, nrows
        for i, name in ((I_LEAF, "leaf"), (I_IPL, "ipl"), (I_SC, "sc"), (I_RMAP, "rmap"),
                        (I_SEP, "sep"), (I_COLS, "cols")):  # fmt: skip
            ii[i] = io[name]
        for i, name in (
            (F_MP, "mp"), (F_RP, "rp"), (F_SPAR, "spar"), (F_CPAR, "cpar"), (F_GP, "gp"),
            (F_SEPF, "sep"), (F_LO, "lo"), (F_HI, "hi"), (F_NEGH, "negH"), (F_HINV, "Hinv"),
            (F_AP, "ap"), (F_LX, "lx"), (F_GIVEN, "given"), (F_DUMMY, "dummy"), (F_X, "x"),
            (F_LAM, "lam"), (F_RES, "res"), (F_CLFDEG, "clfdeg"), (F_XL, "xl"),
            (F_LAML, "laml"), (F_RESL, "resl"), (F_REC, "rec"), (F_GS, "gs"),
        ):  # fmt: skip
            ii[i] = fo[name]
        names = ((B_H, "H"), (B_F, "f"), (B_A, "A"), (B_BU, "bu"), (B_BL, "bl"),
                 (B_SENSE, "sense"), (B_X, "x"), (B_LAM, "lam"), (B_RES, "res"))  # fmt: skip
        for blk, pre in ((SB_QP, "sbq_"), (SB_LP, "sbl_")):
            for k, name in names:
                ii[blk + k] = fo[pre + name]
        self._ff = ff
        self._ap = ff[fo["ap"] : fo["ap"] + K.AP_SIZE]
        self._x = ff[fo["x"] : fo["x"] + nv]
        self._lam = ff[fo["lam"] : fo["lam"] + M]
        self.c_path = False
        self.nout = max(out_size(n, l), K.out_size(l))  # StepOutput reads its 3-vector slots
        self.n_res = self.nout + l
        ii[I_NOUT] = self.nout
        self.spans = (P_VEC + V_U * n, P_VEC + V_FB * n, n, P_DELTA, P_FEAS)
        self.no_active = np.zeros(l, dtype=bool)
        self._qb: np.ndarray = np.zeros(8, dtype=np.uint8)
        self._qc: np.ndarray = self._qb
        self._lb: np.ndarray = self._qb
        self._lc: np.ndarray = self._qb
        if ws is not None:
            self.backend = backend
            self.ws = ws
            self.l_qp = int(ws.l)
            self.has_clf = bool(ws.has_clf)
            ii[I_MB], ii[I_ICBF], ii[I_LQP] = ws.mb, ws.i_cbf, ws.l
            (qb, qc, q_args), (lb, lc, l_args) = ws.solver_buffers()
            for i, buf, a in (
                (I_QP_P, qb, ws.P), (I_QP_F, qb, ws.f), (I_QP_A, qb, ws.A), (I_QP_B, qb, ws.b),
                (I_LP_A, lb, ws.lp_A), (I_LP_B, lb, ws.lp_b), (I_LP_F, lb, ws.lp_f),
                (I_LP_P, lb, ws.lp_P),
            ):  # fmt: skip
                off = a.ctypes.data - buf.ctypes.data
                if not (0 <= off and off + a.nbytes <= buf.nbytes and a.flags.c_contiguous):
                    raise RuntimeError("the QP workspace layout is not the one packed here")
                ii[i] = off
            ii[I_MLP], ii[I_LPICBF] = mlp, ws.lp_i_cbf
            ii[I_LV] = ctrl.fallback == "least_violation"
            self._qb, self._qc, self._lb, self._lc = qb, qc, lb, lc
            fns = cdaqp.state()[0] if C_PATH[0] else None
            if fns is not None:
                settings = cdaqp.make_settings(fns, backend.primal_tol, backend.iter_limit)
                res = ff[fo["res"] : fo["res"] + 40].view(np.int64)
                self._cq = cdaqp.CSolver(
                    fns["daqp_quadprog"], settings, q_args, self._x, self._lam, res,
                    workspace=fns,
                )  # fmt: skip
                ii[I_CADDR : I_CADDR + cdaqp.ADDR_SIZE] = self._cq.waddr
                xl = ff[fo["xl"] : fo["xl"] + n + 1]
                laml = ff[fo["laml"] : fo["laml"] + mlp]
                resl = ff[fo["resl"] : fo["resl"] + 40].view(np.int64)
                self._cl = cdaqp.CSolver(
                    fns["daqp_quadprog"], settings, l_args, xl, laml, resl, workspace=fns
                )
                ii[I_CADDR_LP : I_CADDR_LP + cdaqp.ADDR_SIZE] = self._cl.waddr
                self.c_path = True
                ii[SB_QP + B_M], ii[SB_LP + B_M] = sm, sml
                if mb and cdaqp.bounded_note() == "":
                    at = {k: ff[o : o + fblocks[k].size] for k, o in fo.items()}
                    solvers = []
                    for blk, pre, nvar, m in ((SB_QP, "sbq_", nv, sm), (SB_LP, "sbl_", n + 1, sml)):
                        cs = cdaqp.bounded_solver(
                            fns["daqp_quadprog"], settings,
                            (at[pre + "H"].reshape(nvar, nvar), at[pre + "f"],
                             at[pre + "A"].reshape(m, nvar), at[pre + "bu"], at[pre + "bl"],
                             at[pre + "sense"].view(np.int32)[:m]),
                            n, at[pre + "x"], at[pre + "lam"], at[pre + "res"].view(np.int64),
                        )  # fmt: skip
                        ii[blk + B_ADDR : blk + B_ADDR + 4] = cs.addr
                        ii[blk + B_ON] = 1
                        solvers.append(cs)
                    self._cb, self._cbl = solvers
        # product_entry_at's addresses and sizes (this object keeps the arrays alive)
        self._act = np.zeros(max(self.l_qp if ws is not None else 0, 1), dtype=np.uint8)
        for k, a in enumerate((ff, self._qb, self._qc, self._lb, self._lc)):
            ii[I_ADDR + k] = a.ctypes.data
            ii[I_ADDR + 5 + k] = a.size
        ii[I_QLEN] = self.point_shape[0]
        ii[I_ACT] = self._act.ctypes.data
        ii[I_IISIZE] = ii.size
        self._ii_nocheck = ii
        ipl_view = ii[io["ipl"] : io["ipl"] + L * K.IP_SIZE].reshape(L, K.IP_SIZE)
        ipl_view[:, K.IP_CHECK] = 0
        self._ii_check = ii.copy()
        self._ii_check[io["ipl"] : io["ipl"] + L * K.IP_SIZE].reshape(L, K.IP_SIZE)[
            :, K.IP_CHECK
        ] = 1
        self._ii_check[I_CHECK] = 1
        self._iia_nocheck = int(self._ii_nocheck.ctypes.data)
        self._iia_check = int(self._ii_check.ctypes.data)
        self.step_entry = product_entry_at  # read by the controller at each step
        # views of the rows buffer
        v0 = P_VEC
        og = v0 + V_COUNT * n
        vecs = [slice(v0 + k * n, v0 + (k + 1) * n) for k in range(V_COUNT)]
        blocks = [(og, og + l), (og + l, og + 2 * l), (og + 2 * l, og + 3 * l)]
        blocks += [(og + 3 * l, og + 3 * l + l * n), (og + 3 * l + l * n, og + 4 * l + l * n)]
        self._sl = (*vecs, *(slice(a, b) for a, b in blocks))

    # ------------------------------------------------------------------ what the controller uses
    def sim_loop(self) -> Any:
        """None: :func:`geocbf_spec.simulate` runs its Python loop on this step."""
        return None

    def reference_sample(self, t: float) -> None:
        """None: the controller samples the product reference itself."""
        return None

    def acceleration(self, q: Any, v: Any, u: Any) -> None:
        """None: the controller computes ``a0 + B u`` on the numpy path."""
        return None

    def run_into(self, res: Any, t: float, q: Any, v: Any, check: bool, t0: float) -> bool:
        """False: ``step_into`` copies the result of ``step`` (a StepOutput holds 3-vectors)."""
        return False

    @property
    def lean(self) -> Any:
        """:meth:`c_step` where DAQP's C path is on for a QP controller (the controller's one-call
        step, as :attr:`geocbf_spec.fast.FastStep.lean`), else None."""
        return self.c_step if self.c_path else None

    @property
    def direct(self) -> tuple[ProductStep, int, int, Any] | None:
        """What :meth:`c_step` uses, bound once for the controller's ``step`` (as
        :attr:`geocbf_spec.fast.FastStep.direct`): ``(self, ii_nocheck, ii_check,
        solves_through_daqp)``, the ``ii`` arrays by address, the backend's bound method asked
        before every call; None where the C path is off. The controller calls
        :attr:`step_entry` (:func:`product_entry_at`, which checks the sizes itself) and
        :attr:`into_entry` (-1: ``step_into`` copies the result of ``step``)."""
        if not self.c_path:
            return None
        return (self, self._iia_nocheck, self._iia_check, self.backend.solves_through_daqp)

    @staticmethod
    def into_entry(t: float, q: Any, v: Any, out: np.ndarray, iia: int) -> int:
        """-1: a product's ``step_into`` is ``step``'s result copied in (see :meth:`run_into`)."""
        return -1

    def active_of(self, out: np.ndarray) -> np.ndarray:
        """The ``(l,)`` bool active set of a :meth:`c_step` buffer (stored as floats)."""
        return out[self.nout : self.nout + self.l] != 0.0

    def c_step(self, t: float, q: Any, v: Any, out: np.ndarray, check: bool) -> int:
        """:meth:`Controller.step <geocbf_spec.controller.Controller.step>` on the C path: one
        compiled call of five arguments (:func:`product_entry_at`) into ``out`` (:attr:`n_res`
        entries).

        Returns ``kernels.OK`` (concluded optimal), :data:`OK_INFEASIBLE` (the zero fallback
        concluded in compiled code), :data:`HANDOFF` (solved; :meth:`handed_over` concludes), or
        any other code: nothing was solved, the general path (:meth:`run`, then the numpy path)
        decides -- a replaced solver (-1), an input that is not a float64 vector (-1), one of
        another size (:data:`BAD_SHAPE`), a declined state."""
        if not self.backend.solves_through_daqp():  # a replaced solver: it solves instead
            return -1
        try:  # q, v of another layout are copied inside; other sizes: BAD_SHAPE
            return product_entry_at(  # type: ignore[no-any-return]
                t, q, v, out, self._iia_check if check else self._iia_nocheck
            )
        except TypeError:  # not float64 vectors: the general path decides
            return -1

    def handed_over(self, out: np.ndarray, t0: float) -> tuple[Any, ...]:
        """The backend's conclusion of a HANDOFF of :meth:`c_step` (``out`` its buffer):
        ``(rows, v_feedback, delta, status, feasible, active)``."""
        ws, backend = self.ws, self.backend
        if ws.any_dropped:  # flags of a degenerate step on the numpy path: none here
            ws.dropped.fill(False)
            ws.any_dropped = False
        rows = self._rows(out)
        ws.data = self.qp_data(out)  # what the recovery reads
        solved = backend.answer(
            self._x.copy(), self._lam.copy(), int(out[P_FLAG]), int(out[P_ITERS])
        )
        return self._concluded(rows, backend.conclude(solved, t0))

    def rows_of(self, out: np.ndarray) -> Rows:
        """The :class:`~geocbf_spec.rows.Rows` of a rows buffer (views of it)."""
        return self._rows(out)

    def _rows(self, out: np.ndarray) -> Rows:
        sl = self._sl
        rows = _new(Rows)  # Rows is frozen: fill its dict (as FastStep._rows)
        d = rows.__dict__
        d["V"] = out[P_V]
        d["psi0"] = out[sl[V_PSI0]]
        d["psi1"] = out[P_PSI1]
        d["u_ff"] = out[sl[V_UFF]]
        d["g"] = out[sl[V_COUNT]]
        d["h"] = out[sl[V_COUNT + 1]]
        d["phi0"] = out[sl[V_COUNT + 3]].reshape(self.l, self.n)
        d["phi1"] = out[sl[V_COUNT + 2]]
        d["e_q"] = out[sl[V_EQ]]
        d["e_v"] = out[sl[V_EV]]
        d["psi"] = out[P_PSI]
        return rows

    def qp_data(self, out: np.ndarray) -> QPData:
        """The :class:`QPData` of a rows buffer (what the numpy path hands the QP)."""
        sl = self._sl
        u_ff = out[sl[V_UFF]]
        lower = upper = None
        if self.bounds is not None:
            lower, upper = self.bounds[0] - u_ff, self.bounds[1] - u_ff
        v_ref = out[sl[V_VREF]] if self.kind == "safety_filter" else np.zeros(self.n)
        return QPData(
            psi0=out[sl[V_PSI0]],
            c=float(out[P_C]),
            phi0=out[sl[V_COUNT + 3]].reshape(self.l, self.n),
            d=out[sl[V_COUNT + 4]],
            lower=lower,
            upper=upper,
            v_ref=v_ref,
        )

    def _concluded(self, rows: Rows, res: QPResult) -> tuple[Any, ...]:
        active = res.active if self.l_qp else self.no_active
        return rows, res.v, float(res.delta), res.status, res.feasible, active

    def run(self, t: float, q: Any, v: Any, check: bool, t0: float) -> tuple[Any, ...] | None:
        """One step: ``(rows, v_feedback, delta, status, feasible, active)``, or None (the
        numpy path decides: a misshapen input, a state off the manifold, a degenerate row,
        non-finite data). A solve not concluded here goes to the backend's ``conclude``."""
        if q.shape != self.point_shape or v.shape != (self.n,):
            return None
        if not q.flags.carray:
            q = q.copy()
        if not v.flags.carray:
            v = v.copy()
        ii = self._ii_check if check else self._ii_nocheck
        out = np.empty(self.nout)
        if self.closed_form:
            if product_rows(t, q, v, out, ii, self._ff, self._qb) != K.OK:
                return None
            feasible = out[P_FEAS] != 0.0
            status = _STATUS[2 * feasible + (out[P_SAT] != 0.0)]
            return self._rows(out), out[self._sl[V_FB]], 0.0, status, bool(feasible), self.no_active
        ws, backend = self.ws, self.backend
        if ws.any_dropped:  # flags of a degenerate step on the numpy path: none here
            ws.dropped.fill(False)
            ws.any_dropped = False
        active = np.empty(self.l_qp, dtype=bool)
        if self.c_path and backend.solves_through_daqp():
            code = product_step(
                t, q, v, out, active, ii, self._ff, self._qb, self._qc, self._lb, self._lc
            )
            if code == K.OK:
                return (
                    self._rows(out), out[self._sl[V_FB]], float(out[P_DELTA]),
                    _QP_STATUS[int(out[P_STATUS])], bool(out[P_FEAS] != 0.0),
                    active if self.l_qp else self.no_active,
                )  # fmt: skip
            if code != HANDOFF:
                return None
            rows = self._rows(out)
            ws.data = self.qp_data(out)  # what the recovery reads
            solved = backend.answer(
                self._x.copy(), self._lam.copy(), int(out[P_FLAG]), int(out[P_ITERS])
            )
            return self._concluded(rows, backend.conclude(solved, t0))
        if product_rows(t, q, v, out, ii, self._ff, self._qb) != K.OK:
            return None
        rows = self._rows(out)
        try:
            solved = backend.solve_loaded()  # through the backend: one place talks to the solver
        except Exception as exc:
            ws.data = self.qp_data(out)
            return self._concluded(rows, backend.conclude_exception(exc, t0))
        x = mu = outcome = None
        if type(solved) is tuple and len(solved) == 5:
            x, mu, outcome = solved[0], solved[1], solved[2]
        if outcome != OPTIMAL or not self._accept(x, mu, active):
            ws.data = self.qp_data(out)
            return self._concluded(rows, backend.conclude(solved, t0))
        fb = x[: self.n]  # type: ignore[index]
        delta = float(x[self.n]) if self.has_clf else 0.0  # type: ignore[index]
        return rows, fb, delta, "optimal", True, active if self.l_qp else self.no_active

    def _accept(self, x: Any, mu: Any, active: np.ndarray) -> bool:
        ws = self.ws
        if type(x) is not np.ndarray or x.shape != (ws.n,) or x.dtype != _F64:
            return False
        if type(mu) is not np.ndarray or mu.shape != (ws.M,) or mu.dtype != _F64:
            return False
        try:
            return bool(K.accept_kernel(x, mu, ws.P, ws.A, ws.b, ws.f, self._ap, active))
        except Exception:  # not float arrays of the right shape: the backend's checks decide
            return False
