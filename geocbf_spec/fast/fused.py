"""The whole QP step in one compiled call: rows, QP data, DAQP's C solve, checks, conclusion.

:func:`qp_step` runs :func:`~geocbf_spec.fast.kernels.step_kernel` (state check, reference,
rows, the scaled canonical QP written into the workspace arrays), copies those arrays into the
solver's own buffer (so a solver writing into its inputs cannot change what its answer is
checked on), solves it with DAQP's C functions on the solver's kept workspace
(:func:`.cdaqp.ws_solve`: ``daqp_quadprog``'s answer without its allocations) and runs the
acceptance test (:func:`~geocbf_spec.fast.kernels.accept_into`). A verified optimum is
written to the rows buffer (``OUT_FB``, ``OUT_DELTA``, ``OUT_FEASIBLE``, ``OUT_STATUS``).

An infeasible QP (daqp exit flag -1) is concluded here too, on the main line of
``QPBackendBase._recover``: the least-violation LP (its own C solve, the same arrays as
``QPWorkspace.load_lp``), its check (``check_lp``), ``t*`` at the box-clipped LP point, then
the ``zero`` fallback, or ``least_violation``'s relaxed QP (a third C solve, verified on the
relaxed rows). Anything else -- another exit flag, a failed check, an LP that fails or says the
rows are satisfiable after all -- returns :data:`HANDOFF`: the caller hands the first solve's
answer to the backend's ``conclude``, the one place that concludes everything.

All fixed data are views of two flat arrays (``ib``: int64 configuration and offsets, ``fb``:
float64 parameters, solver outputs and the C result structs), so a call unboxes 11 arguments.
From Python, :func:`step_entry` (``ctrl.step``) and :func:`into_entry` (``ctrl.step_into``) take
five and six, ``ib`` as its address: ``ib`` also holds the addresses of ``fb``, of the workspace
buffers and of a scratch active set (the compiled step keeps them alive), which are rebuilt
inside with ``numba.carray``. Numba unboxes
~0.1 us per array argument, and the whole Python side of a step must cost less than daqp's own
wrapper.

What compiles when (the cold first step; ``benchmarks/bench_compile.py``). numba links every
njit function a compiled function calls into it and optimises and compiles the whole again,
so each argument layout of an entry point used to cost as much as the step itself. Here:

* the step's body (:func:`_body`: the state check, rows, solve and verdict) is one C function
  (a numba ``cfunc``, cached on disk), which the entry points call by its address;
* :func:`step_entry` (shape checks, a copy of a non-contiguous point, the call) is compiled
  for C-contiguous float64 points of 1 and 2 dimensions on the first step (:func:`prepare`,
  not when this module is imported), for any other float64 layout on the first such input
  (:func:`any_layouts`), and never for anything else (a TypeError);
* the infeasible conclusion (:func:`_infeasible`) is a second C function, compiled on the first
  infeasible QP (:func:`infeasible_address`; ``FastStep.handed_over`` concludes that step with
  it, and gives its address to ``ib`` for every later one). The compiled loops (``simloop``)
  call :func:`qp_step`, which calls it directly.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import kernels as K
from .cdaqp import ADDR_SIZE, RES_EXIT, RES_ITER, ws_solve
from .kernels import njit

try:
    from llvmlite import ir
    from numba import carray, cfunc, types
    from numba.extending import intrinsic, overload
except ImportError:  # pragma: no cover - numba is a declared dependency
    _NUMBA = False
else:
    _NUMBA = True
    from numba import config as _config

    from .cdaqp import addr_of as _addr
    from .cdaqp import f64_at, f64_mat, f64_vec, i32_at, i64_at, u8_at

HANDOFF = 4
"""Return code: solved, but not concluded here (``backend.conclude`` decides)."""
PENDING = 7
"""Internal code of :func:`_first_solve`: daqp says infeasible, the recovery concludes."""
ST_OPTIMAL, ST_INFEASIBLE = 0, 1
"""Status codes in ``out[OUT_STATUS]``: ``optimal``, ``infeasible_fallback``."""

# ``ib`` layout (int64): ip (IP_SIZE entries), then offsets into fb / byte offsets into the
# workspace buffers, sizes and the two C calls' addresses
(
    I_MP, I_RP, I_GIVEN, I_SPAR, I_CPAR, I_GP, I_AP, I_XQ, I_LAMQ, I_XL, I_LAML, I_RESQ,
    I_RESL, I_P, I_F, I_A, I_B, I_LPA, I_LPB, I_LPF, I_N, I_M, I_MLP, I_L, I_ICBF, I_MB,
    I_CLF, I_LV, I_LPICBF, I_NMP, I_NRP, I_FIRST, I_CQ,
) = range(K.IP_SIZE, K.IP_SIZE + 33)  # fmt: skip
I_CL = I_CQ + ADDR_SIZE  # each C call: CSolver.waddr (daqp_quadprog, &result, &problem,
I_SW = I_CL + ADDR_SIZE  # &settings, the kept workspace); then the width of a ``spar`` row
# the entry points (:func:`step_entry`, :func:`into_entry`): the addresses and sizes of fb and
# of the four workspace buffers, the point shape (ndim, rows, columns) and the rows buffer size
I_ADDR = I_SW + 1  # [fb, qb, qc, lb, lc] addresses, then their sizes (fb in float64 entries)
I_QNDIM, I_Q0, I_Q1, I_NOUT = I_ADDR + 10, I_ADDR + 11, I_ADDR + 12, I_ADDR + 13
I_ACT = I_NOUT + 1  # address of a scratch bool array of l entries (step_entry's active set)
I_GS = I_ACT + 1  # offset in fb of the acceptance test's gradient scratch (4 entries)
I_BODY = I_GS + 1  # address of the compiled step's body (:func:`body_address`)
I_QS = I_BODY + 1  # offset in fb of a copy of q and v (12 entries) for the any-layout entry
I_INF = I_QS + 1  # address of the compiled infeasible conclusion (0: not compiled yet)
I_SIZE = I_INF + 1
"""``ib`` holds ``I_SIZE`` entries, then the ``l`` shape codes (``kernels.SH_*``)."""
# ``ap`` extension (after kernels.AP_*): tolerances of the recovery (compiler/qp.py)
AP_FEASIBLE, AP_LV_MARGIN, AP_ACTIVE, AP_FULL = (
    K.AP_SIZE,
    K.AP_SIZE + 1,
    K.AP_SIZE + 2,
    K.AP_SIZE + 3,
)
RES_SLOTS = 40
"""float64 slots reserved in ``fb`` for one C result struct (64 bytes and slack)."""
OK_INFEASIBLE = 6
"""Return code of the entry points: concluded in compiled code with ``infeasible_fallback``
(``kernels.OK``: concluded ``optimal``)."""
NOT_READY = 8
"""Return code of the entry points: the body is not compiled (``ib[I_BODY]`` is 0; the
caller's first call, ``FastStep``, compiles it with :func:`prepare`)."""
BAD_SHAPE = 5
"""Return code of the entry points: ``q`` or ``v`` is not of the manifold's shapes (nothing
was computed; the reference path gives the error)."""


@njit(cache=True)  # not @kernel: numba.carray needs NRT
def copy_bytes(dst, src):  # type: ignore[no-untyped-def]
    """``dst[:] = src`` for two uint8 buffers of one size (distinct, both kept alive), by 8-byte
    words, then the tail (numba's slice assignment checks for overlap and may copy through a
    temporary; a byte loop costs ~1 ns a byte)."""
    n = src.shape[0]
    w = n // 8
    if w:
        d = carray(i64_at(_addr(dst)), w)
        s = carray(i64_at(_addr(src)), w)
        for k in range(w):
            d[k] = s[k]
    for k in range(8 * w, n):
        dst[k] = src[k]


@K.unliteral(nrt=True)  # not @kernel: numba.carray needs NRT; one copy for every offset
def _c_solve(ib, fb, k, r, src, dst):  # type: ignore[no-untyped-def]
    """Copy the problem buffer ``src`` into the solver's ``dst``, solve with the addresses at
    ``ib[k:k+ADDR_SIZE]`` (``cdaqp.ws_solve``: on the solver's kept workspace, or a
    daqp_quadprog call); its exit flag and iterations (result struct at ``fb[ib[r]:]``)."""
    copy_bytes(dst, src)
    res = carray(i32_at(_addr(fb) + 8 * ib[r]), 2 * RES_SLOTS)
    res[RES_EXIT // 4] = -99  # a call that wrote nothing is not an answer
    ws_solve(ib[k : k + ADDR_SIZE])
    return res[RES_EXIT // 4], res[RES_ITER // 4]


@njit(cache=True, inline="always")  # not @kernel: numba.carray needs NRT
def _first_solve(t, q, v, out, active, ib, fb, qb, qc):  # type: ignore[no-untyped-def]
    """:func:`qp_step` up to the first solve's verdict: its codes, or :data:`PENDING` (daqp
    says infeasible: the recovery below concludes)."""
    ip = ib[0 : K.IP_SIZE]
    l_all = ip[K.IP_L]
    n, M = ib[I_N], ib[I_M]
    mp = fb[ib[I_MP] : ib[I_MP] + ib[I_NMP]]
    rp = fb[ib[I_RP] : ib[I_RP] + ib[I_NRP]]
    given = fb[ib[I_GIVEN] : ib[I_GIVEN] + 15]
    sw = ib[I_SW]
    sc = ib[I_SIZE : I_SIZE + l_all]
    fa = _addr(fb)
    spar = carray(f64_at(fa + 8 * ib[I_SPAR]), (l_all, sw))
    cpar = carray(f64_at(fa + 8 * ib[I_CPAR]), (l_all, 2))
    gp = fb[ib[I_GP] : ib[I_GP] + K.GP_SIZE]
    ap = fb[ib[I_AP] : ib[I_AP] + AP_FULL]
    P = f64_mat(qb, ib[I_P], n, n)
    f = f64_vec(qb, ib[I_F], n)
    A = f64_mat(qb, ib[I_A], M, n)
    b = f64_vec(qb, ib[I_B], M)
    code = K.step_kernel(t, q, v, out, ip, mp, rp, given, sc, spar, cpar, gp, A, b, f)
    if code != K.OK:
        return code
    x = fb[ib[I_XQ] : ib[I_XQ] + n]
    lam = fb[ib[I_LAMQ] : ib[I_LAMQ] + M]
    flag, iters = _c_solve(ib, fb, I_CQ, I_RESQ, qb, qc)
    fb[ib[I_FIRST]] = flag  # what a HANDOFF hands over (later solves overwrite the struct)
    fb[ib[I_FIRST] + 1] = iters
    has_clf = ib[I_CLF] != 0
    if flag == 1:
        if K.accept_into(x, lam, P, A, b, f, ap, active, fb[ib[I_GS] : ib[I_GS] + 4]):
            for k in range(3):
                out[K.OUT_FB + k] = x[k]
                out[K.OUT_U + k] = out[K.OUT_UFF + k] + x[k]
            out[K.OUT_DELTA] = x[3] if has_clf else 0.0
            out[K.OUT_FEASIBLE] = 1.0
            out[K.OUT_STATUS] = ST_OPTIMAL
            return K.OK
        return HANDOFF
    if flag != -1:
        return HANDOFF
    return PENDING


@njit(cache=True)  # not @kernel: numba.carray needs NRT
def qp_step(t, q, v, out, active, ib, fb, qb, qc, lb, lc):  # type: ignore[no-untyped-def]
    """One QP step (see the module docstring). Returns ``kernels.OK`` (concluded), a decline
    code of ``step_kernel`` (nothing solved: the reference path decides) or :data:`HANDOFF`.
    The compiled loops call it (``simloop``); the entry points take :func:`_body`, the same
    step with the infeasible conclusion called by its address."""
    code = _first_solve(t, q, v, out, active, ib, fb, qb, qc)
    if code != PENDING:
        return code
    return _infeasible_at(out, active, ib, fb, qb, qc, lb, lc)


@njit(cache=True, inline="always")  # not @kernel: numba.carray needs NRT
def _infeasible_at(out, active, ib, fb, qb, qc, lb, lc):  # type: ignore[no-untyped-def]
    """:func:`_infeasible` with the QP arrays rebuilt from ``ib``."""
    n, M = ib[I_N], ib[I_M]
    ap = fb[ib[I_AP] : ib[I_AP] + AP_FULL]
    P = f64_mat(qb, ib[I_P], n, n)
    f = f64_vec(qb, ib[I_F], n)
    A = f64_mat(qb, ib[I_A], M, n)
    b = f64_vec(qb, ib[I_B], M)
    return _infeasible(out, active, ib, fb, qb, qc, lb, lc, ap, P, A, b, f, ib[I_CLF] != 0)


@njit(cache=True)  # not @kernel: numba.carray needs NRT
def _infeasible(out, active, ib, fb, qb, qc, lb, lc, ap, P, A, b, f, has_clf):  # type: ignore[no-untyped-def]
    """``_recover(INFEASIBLE)`` on its main line (``compiler/qp.py``); HANDOFF off it."""
    l, i_cbf, mb = ib[I_L], ib[I_ICBF], ib[I_MB]
    if l == 0:
        return HANDOFF  # t* = 0: "feasible after all", the rare branch
    res_tol, kkt_tol = ap[K.AP_RES_TOL], ap[K.AP_KKT_TOL]
    # least-violation LP over [v, t] (QPWorkspace.load_lp)
    mlp, j0 = ib[I_MLP], ib[I_LPICBF]
    lpA = f64_mat(lb, ib[I_LPA], mlp, 4)
    lpb = f64_vec(lb, ib[I_LPB], mlp)
    lpf = f64_vec(lb, ib[I_LPF], 4)
    for i in range(l):
        for k in range(3):
            lpA[j0 + i, k] = A[i_cbf + i, k]
        lpb[j0 + i] = b[i_cbf + i]
    for r in range(mb):
        lpb[r] = b[r]
    flag, _ = _c_solve(ib, fb, I_CL, I_RESL, lb, lc)
    if flag != 1:
        return HANDOFF
    xl = fb[ib[I_XL] : ib[I_XL] + 4]
    ml = fb[ib[I_LAML] : ib[I_LAML] + mlp]
    # check_lp: residual and KKT relative to 1 + |t|
    scale = 1.0 + abs(xl[3])
    worst = -math.inf
    gap = 0.0
    dual = 0.0
    g = fb[ib[I_GS] : ib[I_GS] + 4]  # the acceptance test's scratch (not in use here)
    for k in range(4):
        g[k] = lpf[k]
    for r in range(mlp):
        w = lpA[r, 0] * xl[0] + lpA[r, 1] * xl[1] + lpA[r, 2] * xl[2] + lpA[r, 3] * xl[3]
        viol = w - lpb[r]
        if viol > worst or viol != viol:
            worst = viol
        gap += ml[r] * viol
        if -ml[r] > dual or ml[r] != ml[r]:
            dual = -ml[r]
        for k in range(4):
            g[k] += lpA[r, k] * ml[r]
    stat = 0.0
    for k in range(4):
        if abs(g[k]) > stat or g[k] != g[k]:
            stat = abs(g[k])
    residual = max(worst, 0.0) / scale
    gap = abs(gap) / scale
    if not math.isfinite(stat + gap + dual + residual):
        return HANDOFF
    if not (residual <= res_tol and max(stat, max(gap, dual)) <= kkt_tol):
        return HANDOFF
    # t* at the box-clipped LP point
    vv = (xl[0], xl[1], xl[2])
    if mb:
        vv = (
            min(max(vv[0], -b[3]), b[0]),
            min(max(vv[1], -b[4]), b[1]),
            min(max(vv[2], -b[5]), b[2]),
        )
    smin = math.inf
    for i in range(l):
        s = b[i_cbf + i] - (
            A[i_cbf + i, 0] * vv[0] + A[i_cbf + i, 1] * vv[1] + A[i_cbf + i, 2] * vv[2]
        )
        if s < smin or s != s:
            smin = s
    t_star = max(0.0, -smin)
    if not math.isfinite(t_star) or t_star > max(xl[3], 0.0) + 10 * res_tol * (1.0 + abs(xl[3])):
        return HANDOFF
    if t_star <= ap[AP_FEASIBLE]:
        return HANDOFF  # the LP contradicts the solver's infeasibility claim: the rare branch
    tau = t_star + ap[AP_LV_MARGIN] * (1.0 + t_star)
    if ib[I_LV] != 0:  # least_violation: the QP with the CBF rows relaxed by tau, verified
        for i in range(l):  # lpb[j0 + i] keeps b[i_cbf + i] (the LP solved a copy of it)
            b[i_cbf + i] += tau
        flag, _ = _c_solve(ib, fb, I_CQ, I_RESQ, qb, qc)
        x = fb[ib[I_XQ] : ib[I_XQ] + ib[I_N]]
        lam = fb[ib[I_LAMQ] : ib[I_LAMQ] + ib[I_M]]
        ok = flag == 1 and K.accept_into(
            x, lam, P, A, b, f, ap, active, fb[ib[I_GS] : ib[I_GS] + 4]
        )
        for i in range(l):
            b[i_cbf + i] = lpb[j0 + i]
        if not ok:
            return HANDOFF
        v0, v1, v2 = x[0], x[1], x[2]
        delta = x[3] if has_clf else 0.0
        if not (math.isfinite(v0) and math.isfinite(v1) and math.isfinite(v2)):
            return HANDOFF
        if not math.isfinite(delta):
            delta = 0.0
    else:  # zero: v = 0 clipped into the box, the best delta for it
        v0 = v1 = v2 = 0.0
        if mb:
            v0 = min(max(0.0, -b[3]), b[0])
            v1 = min(max(0.0, -b[4]), b[1])
            v2 = min(max(0.0, -b[5]), b[2])
        delta = 0.0
        if has_clf:
            p0 = out[K.OUT_PSI0 : K.OUT_PSI0 + 3]
            delta = max(0.0, p0[0] * v0 + p0[1] * v1 + p0[2] * v2 + out[K.OUT_C])
            if not math.isfinite(delta):
                delta = 0.0
    # general_result: active set on the unrelaxed rows
    act = ap[AP_ACTIVE]
    for i in range(l):
        s = b[i_cbf + i] - (A[i_cbf + i, 0] * v0 + A[i_cbf + i, 1] * v1 + A[i_cbf + i, 2] * v2)
        active[i] = abs(s) <= act
    out[K.OUT_FB] = v0
    out[K.OUT_FB + 1] = v1
    out[K.OUT_FB + 2] = v2
    for k in range(3):
        out[K.OUT_U + k] = out[K.OUT_UFF + k] + out[K.OUT_FB + k]
    out[K.OUT_DELTA] = delta
    out[K.OUT_FEASIBLE] = 0.0
    out[K.OUT_STATUS] = ST_INFEASIBLE
    return K.OK


# ------------------------------------------------------------------ entry points from Python
def as_flat(a: np.ndarray) -> np.ndarray:  # compiled: the overload below
    """``a`` as a flat C-contiguous writable float64 array: itself (or a reshaped view) when it
    is one, else a copy in C order."""
    return np.array(a, dtype=np.float64).reshape(-1)


@njit(cache=True, inline="always")
def _copy_c_order(a, dst):  # type: ignore[no-untyped-def]
    """``a``'s entries into ``dst`` in C (row-major) order, as the reshape of a C array
    reads them; ``dst``: the copy of a read-only, strided, Fortran or unaligned point."""
    i = 0
    for x in a.flat:
        dst[i] = x
        i += 1
    return dst


if _NUMBA:

    @overload(as_flat)
    def _flat_impl(a):  # type: ignore[no-untyped-def]
        if a.layout == "C" and a.mutable and a.aligned:
            if a.ndim == 1:
                return lambda a: a
            # the C-ordered entries as a vector (``a.reshape(a.size)`` costs ~40 ns in numba)
            return lambda a: carray(f64_at(_addr(a)), a.size)

        def copy(a):  # type: ignore[no-untyped-def]  # read-only, strided, Fortran, unaligned
            return _copy_c_order(a, np.empty(a.size))

        return copy

    # The entries' signatures: a point of either layout (a 3-vector, a 3x3 matrix) as
    # float64 C-contiguous writable arrays (the hot path, no copy; compiled when this module
    # is imported), and as any float64 array (read-only, strided, Fortran-ordered, unaligned:
    # copied inside; numba converts to it in its C dispatcher, cheaply after the first call;
    # compiled on the first such input, :func:`any_layouts`). Anything else (another dtype or
    # ndim) is a TypeError at the call, never a new compilation.
    _ARR1, _ARR2 = types.float64[::1], types.float64[:, ::1]
    _ANY1, _ANY2 = (
        types.Array(types.float64, nd, "A", readonly=True, aligned=False) for nd in (1, 2)
    )
    # ``ib`` goes in as its address (an int64: ~0.1 us less to unbox than an array)
    _I64 = types.int64
    _STEP_SIGS = [
        types.int64(types.float64, qa, va, _ARR1, _I64)
        for qa, va in ((_ARR1, _ARR1), (_ARR2, _ARR1))
    ]
    _ANY_SIGS = [
        types.int64(types.float64, qa, va, _ARR1, _I64)
        for qa, va in ((_ANY1, _ANY1), (_ANY2, _ANY1))
    ]

    def flat_at(a, scratch):  # type: ignore[no-untyped-def]  # compiled: the overload below
        """The address of ``a``'s entries in C order: ``a``'s own when it is C-contiguous,
        writable and aligned, else of ``scratch`` holding a copy (``a.size`` entries)."""

    @overload(flat_at)
    def _flat_at_impl(a, scratch):  # type: ignore[no-untyped-def]
        if a.layout == "C" and a.mutable and a.aligned:
            return lambda a, scratch: _addr(a)

        def copy(a, scratch):  # type: ignore[no-untyped-def]  # read-only, strided, Fortran
            return _addr(_copy_c_order(a, scratch))

        return copy

    @intrinsic
    def _call_body(typingctx, fn, t, qa, va, oa, iba):  # type: ignore[no-untyped-def]
        """``((int64_t (*)(double, int64_t, int64_t, int64_t, int64_t)) fn)(t, qa, va, oa,
        iba)``: the compiled body (:func:`_body`) called by its address."""
        sig = types.int64(fn, t, qa, va, oa, iba)

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            i64 = ir.IntType(64)
            fnty = ir.FunctionType(i64, [ir.DoubleType(), i64, i64, i64, i64])
            f = builder.inttoptr(args[0], fnty.as_pointer())
            return builder.call(f, list(args[1:]))

        return sig, codegen

else:  # pragma: no cover - numba is a declared dependency
    _STEP_SIGS = _ANY_SIGS = []


_PREPARED: list[Any] = []
"""The compiled body (a numba ``cfunc``), once :func:`prepare` made it."""


def body_address() -> int:
    """The address of the compiled step's body (``ib[I_BODY]``): 0 until :func:`prepare`."""
    return int(_PREPARED[0].address) if _PREPARED else 0


def prepare() -> int:
    """Compile (or load from numba's cache) the one-call step on its first use, not when this
    module is imported (a controller that ``simulate``, ``verify`` or a product builds never
    calls it): the body (:func:`_body`) and :func:`step_entry` for C-contiguous float64
    points of 1 and 2 dimensions. Returns the body's address (0 without the compiled body:
    ``NUMBA_DISABLE_JIT``, where the C path is off)."""
    if not _BODY:
        return 0
    if not _PREPARED:
        body = cfunc(types.int64(types.float64, _I64, _I64, _I64, _I64), cache=True)(_body)
        _compile_entry(_STEP_SIGS)
        _PREPARED.append(body)
    return body_address()


_INFEASIBLE: list[Any] = []
"""The compiled infeasible conclusion, once :func:`infeasible_address` made it."""


def infeasible_address(make: bool = True) -> int:
    """The address of the compiled infeasible conclusion (``ib[I_INF]``), compiled (or loaded
    from numba's cache) on the first call with ``make``; 0 without the compiled body, or when
    it is not compiled yet and not ``make``."""
    if not _BODY or not (make or _INFEASIBLE):
        return 0
    if not _INFEASIBLE:
        _INFEASIBLE.append(cfunc(types.int64(_I64, _I64, _I64), cache=True)(_conclude_infeasible))
    return int(_INFEASIBLE[0].address)


def conclude_infeasible(oa: int, aa: int, iba: int) -> int:
    """:func:`_conclude_infeasible` called from Python (the step whose compiled body found
    ``ib[I_INF]`` still 0): ``kernels.OK`` (concluded) or :data:`HANDOFF`. Called holding the
    GIL, as the compiled step runs (``ctypes.PYFUNCTYPE``: a plain ctypes call releases it)."""
    import ctypes

    i64 = ctypes.c_int64
    fn = ctypes.PYFUNCTYPE(i64, i64, i64, i64)(infeasible_address())
    return int(fn(oa, aa, iba))


@njit(cache=True, inline="always")  # not @kernel: numba.carray needs NRT
def buffers_at(ib, a):  # type: ignore[no-untyped-def]
    """``(fb, qb, qc, lb, lc)`` from ``ib[a : a + 10]``: the addresses of the float64 parameter
    array and of the four uint8 workspace buffers, then their sizes (the single-body and the
    product entry points; the compiled step keeps the arrays alive)."""
    return (
        carray(f64_at(ib[a]), ib[a + 5]),
        carray(u8_at(ib[a + 1]), ib[a + 6]),
        carray(u8_at(ib[a + 2]), ib[a + 7]),
        carray(u8_at(ib[a + 3]), ib[a + 8]),
        carray(u8_at(ib[a + 4]), ib[a + 9]),
    )


@njit(cache=True, inline="always")  # not @kernel: numba.carray needs NRT
def _ib_at(iba):  # type: ignore[no-untyped-def]
    """The ``ib`` array at address ``iba`` (``I_SIZE`` entries, then ``l`` shape codes)."""
    head = carray(i64_at(iba), I_SIZE)
    return carray(i64_at(iba), I_SIZE + head[K.IP_L])


_BODY = _NUMBA and not getattr(_config, "DISABLE_JIT", False)
"""Whether the body is compiled (under ``NUMBA_DISABLE_JIT`` the C path is off: cdaqp.check)."""
if _BODY:

    def _conclude_infeasible(oa, aa, iba):  # type: ignore[no-untyped-def]
        """The infeasible conclusion of the step whose buffer is at ``oa`` (the rows), ``aa``
        (its active set as bytes) and ``ib`` at ``iba``: :func:`_infeasible` on the arrays it
        reads (the workspace still holds the step's QP). Compiled as a C function on the
        first infeasible step (:func:`infeasible_address`): rare, and ~2 s of a cold first
        step that does not need it."""
        ib = _ib_at(iba)
        out = carray(f64_at(oa), ib[I_NOUT])
        active = carray(u8_at(aa), ib[I_L])
        fb, qb, qc, lb, lc = buffers_at(ib, I_ADDR)
        return _infeasible_at(out, active, ib, fb, qb, qc, lb, lc)

    @intrinsic
    def _call3(typingctx, fn, a, b, c):  # type: ignore[no-untyped-def]
        """``((int64_t (*)(int64_t, int64_t, int64_t)) fn)(a, b, c)``."""
        sig = types.int64(fn, a, b, c)

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            i64 = ir.IntType(64)
            f = builder.inttoptr(args[0], ir.FunctionType(i64, [i64, i64, i64]).as_pointer())
            return builder.call(f, list(args[1:]))

        return sig, codegen

    def _body(t, qa, va, oa, iba):  # type: ignore[no-untyped-def]
        """:func:`qp_step` on the arrays at these addresses: ``q`` (flat) and ``v``, the
        buffer ``out`` (the rows, then the active set as bytes at ``out[nout:]``) and ``ib``
        (every fixed array's address). A C function compiled once (:func:`prepare`), which
        the entry points call by its address (``ib[I_BODY]``): numba links a called njit
        function into its caller and optimises and compiles the whole again, ~1 s for each
        of the entry's argument layouts."""
        ib = _ib_at(iba)
        nq = ib[I_Q0] * (ib[I_Q1] if ib[I_QNDIM] == 2 else 1)
        q = carray(f64_at(qa), nq)
        v = carray(f64_at(va), 3)
        o = ib[I_NOUT]
        out = carray(f64_at(oa), o)
        active = carray(u8_at(oa + 8 * o), ib[K.IP_L])
        fb, qb, qc, _, _ = buffers_at(ib, I_ADDR)
        code = _first_solve(t, q, v, out, active, ib, fb, qb, qc)
        if code != PENDING:
            return code
        if ib[I_INF] == 0:  # the recovery is not compiled yet: FastStep.handed_over does it
            return HANDOFF
        return _call3(ib[I_INF], oa, oa + 8 * o, iba)


@njit(cache=True, inline="always")  # not @kernel: numba.carray needs NRT
def _entry_at(t, q, v, out, iba):  # type: ignore[no-untyped-def]
    """The shape checks of ``q``, ``v`` and ``out``, then the compiled body (:func:`_body`, by
    its address) on ``ib`` at address ``iba``, with the active set as bools in ``out[nout:]``
    (``(l + 7) // 8`` float64 slots viewed as bytes; all ``l`` written on a concluded step)."""
    ib = _ib_at(iba)
    o, n_all = ib[I_NOUT], ib[K.IP_L]
    if out.shape[0] < o + (n_all + 7) // 8 or n_all < ib[I_L]:
        return BAD_SHAPE
    if v.shape[0] != 3 or q.ndim != ib[I_QNDIM] or q.shape[0] != ib[I_Q0]:
        return BAD_SHAPE
    if q.ndim == 2 and q.shape[q.ndim - 1] != ib[I_Q1]:
        return BAD_SHAPE
    # q and v by address: their own entries, or a copy in fb (the compiled step keeps it alive)
    qs = carray(f64_at(ib[I_ADDR] + 8 * ib[I_QS]), 12)
    qa = flat_at(q, qs[:9])
    va = flat_at(v, qs[9:])
    if ib[I_BODY] == 0:  # not prepared (FastStep's first call does): the general path
        return NOT_READY
    code = _call_body(ib[I_BODY], t, qa, va, _addr(out), iba)
    if code == K.OK:
        active = carray(u8_at(_addr(out) + 8 * o), n_all)
        for i in range(ib[I_L], n_all):  # rows the QP has none of (clf_qp): not active
            active[i] = False
        if out[K.OUT_STATUS] != ST_OPTIMAL:
            return OK_INFEASIBLE
    return code


# Compiled by prepare() (which then locks it: another type is a TypeError, never a new
# compilation) and any_layouts(); call it only after prepare() (FastStep does).
@njit(cache=True)  # not @kernel: flat_at may copy
def step_entry(t, q, v, out, iba):  # type: ignore[no-untyped-def]
    """One QP step from Python in one call of five arguments (``ctrl.step``): :func:`qp_step`
    with ``ib`` the controller's configuration (``iba`` its address: the compiled step keeps
    it alive), writing the active set as bools into ``out[nout:]`` (``out`` is then the
    step's only allocation; ``FastStep.n_res`` entries). Returns the codes of :func:`qp_step`
    (:data:`OK_INFEASIBLE` for a concluded infeasible step), :data:`BAD_SHAPE` or
    :data:`NOT_READY`."""
    return _entry_at(t, q, v, out, iba)


into_entry = step_entry
""":func:`step_entry` for ``ctrl.step_into``: ``out`` is a ``StepOutput``'s buffer, whose
``active`` array is the bytes at ``out[nout:]``, written in place. The same compiled function
(a second one with the same body cost 2.5 s of a cold first step)."""


def any_layouts(q: object, v: object) -> bool:
    """Compile :func:`step_entry` for inputs of any float64 layout (read-only, strided,
    Fortran-ordered, unaligned), once, when ``q`` and ``v`` are such arrays of the entry's
    dimensions (what numba refused with a TypeError). True when it added them (the caller
    calls the entry again: it now takes them, copied inside); False when they were there
    already or ``q``, ``v`` are not float64 arrays of 1 or 2 and 1 dimensions (another dtype
    or ndim stays a TypeError, never a compilation)."""
    if not (type(q) is np.ndarray and type(v) is np.ndarray):
        return False
    if q.dtype != np.float64 or v.dtype != np.float64 or q.ndim not in (1, 2) or v.ndim != 1:
        return False
    if q.flags.carray and v.flags.carray:
        return False  # what the eager signatures take: not a layout that was missing
    if not prepare():  # the C-contiguous layouts first (plain Python: NUMBA_DISABLE_JIT)
        return False
    if len(step_entry.signatures) >= len(_STEP_SIGS) + len(_ANY_SIGS):
        return False
    _compile_entry(_ANY_SIGS)
    return True


def _compile_entry(sigs: list[Any]) -> None:
    """Compile (or load from numba's cache) :func:`step_entry` for ``sigs``; it compiles
    nothing else on its own (a call of another type is a TypeError, never a compilation)."""
    step_entry.disable_compile(False)
    try:
        for sig in sigs:
            step_entry.compile(sig)
    finally:
        step_entry.disable_compile(True)
