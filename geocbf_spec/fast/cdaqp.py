"""DAQP's C solver called from compiled code: the symbols of the installed ``daqp`` extension.

The ``daqp`` Python package is a Cython extension whose shared library exports DAQP's C API
(``daqp_quadprog``, ``daqp_default_settings``, ...). :func:`ccall3` calls such a function from
numba's nopython mode by its address, so the compiled step (:mod:`geocbf_spec.fast.fused`) can
build the rows, solve and check in one call, without daqp's Python wrapper.

The C structs (``DAQPProblem``, ``DAQPSettings``, ``DAQPResult``) are laid out here by hand, so
the layout is pinned (:data:`SUPPORTED_DAQP`) and checked before the first use (:func:`check`,
run once by :func:`state`): the default settings must be the Python wrapper's defaults at the
expected offsets, and a few known QPs (optimal with active rows, infeasible, the zero-Hessian
LP) must give bit for bit the wrapper's ``x``, multipliers, exit flag and iteration count. On
any mismatch, a missing symbol or another daqp version, :func:`state` says why in one line
(``geocbf --version`` and the benchmark print it) and the compiled step keeps today's path
(``daqp.solve``).

A compiled step keeps one DAQP workspace per solver (:class:`CSolver` with ``workspace``): set
up once with daqp's ``setup_daqp_main``, reset before every solve to what a fresh workspace
holds, and solved with ``daqp_update_ldp`` and ``daqp_solve`` (:func:`ws_solve`) -- the answers
of ``daqp_quadprog``, bit for bit, without its allocations and frees. :func:`check` verifies
that on the known QPs, each solved again on a kept workspace after other QPs of its size;
without those symbols, or on a mismatch, each solve is a ``daqp_quadprog`` call
(:data:`WS_NOTE` says why, and so does :func:`status_line`).
"""

from __future__ import annotations

import ctypes
import inspect
import weakref
from importlib import metadata
from typing import Any

import numpy as np

__all__ = [
    "SUPPORTED_DAQP",
    "CSolver",
    "addr_of",
    "ccall3",
    "check",
    "f64_at",
    "f64_mat",
    "f64_vec",
    "i32_at",
    "i64_at",
    "i64_mat",
    "state",
    "status_line",
    "u8_at",
    "ws_solve",
]

SUPPORTED_DAQP: tuple[str, ...] = ("0.11.0",)
"""daqp versions whose struct layouts (below) were read off and verified (x86-64, LP64)."""

# DAQPProblem: int n, m, ms; double *H, *f, *A, *bupper, *blower; int *sense, *break_points;
# int nh, problem_type (80 bytes). Byte offsets:
PROB_N, PROB_M, PROB_MS = 0, 4, 8
PROB_PTRS = (16, 24, 32, 40, 48, 56)  # H, f, A, bupper, blower, sense
PROB_BREAK, PROB_NH, PROB_TYPE, PROB_BYTES = 64, 72, 76, 80
# DAQPResult: double *x, *lam, fval, soft_slack; int exitflag, iter, nodes; double solve_time,
# setup_time (64 bytes)
RES_X, RES_LAM, RES_FVAL, RES_EXIT, RES_ITER, RES_BYTES = 0, 8, 16, 32, 36, 64
# DAQPSettings (136 bytes in 0.11.0): name, byte offset, C type -- in the wrapper's order
SETTINGS: tuple[tuple[str, int, str], ...] = (
    ("primal_tol", 0, "d"),
    ("dual_tol", 8, "d"),
    ("zero_tol", 16, "d"),
    ("pivot_tol", 24, "d"),
    ("progress_tol", 32, "d"),
    ("cycle_tol", 40, "i"),
    ("iter_limit", 44, "i"),
    ("fval_bound", 48, "d"),
    ("eps_prox", 56, "d"),
    ("eta_prox", 64, "d"),
    ("rho_soft", 72, "d"),
    ("rel_subopt", 80, "d"),
    ("abs_subopt", 88, "d"),
    ("sing_tol", 96, "d"),
    ("refactor_tol", 104, "d"),
    ("time_limit", 112, "d"),
    ("w_soft", 120, "d"),
    ("eq_reduction", 128, "i"),
    ("presolve", 132, "i"),
)
SETTINGS_BYTES = 136
_SLACK = 256  # bytes beyond a struct: a longer struct than pinned cannot write past our buffer
SYMBOLS = ("daqp_quadprog", "daqp_default_settings")
# A workspace kept across solves (:class:`CSolver` with ``workspace``): DAQPWorkspace of 0.11.0
# (328 bytes; byte offsets of the fields a fresh workspace initialises, read off its types.h)
WS_SYMBOLS = ("setup_daqp_main", "daqp_update_ldp", "daqp_solve", "free_daqp_workspace",
              "free_daqp_ldp")  # fmt: skip
WS_BYTES = 328 + _SLACK
WS_U, WS_REUSE, WS_N_ACTIVE, WS_SING, WS_PROX_MASK, WS_N_PROX = 120, 168, 184, 192, 200, 208
WS_SOFT_SLACK, WS_SETTINGS, WS_BNB, WS_OUTER, WS_HIER, WS_AVI, WS_EQ = (
    216, 224, 232, 240, 248, 256, 264,
)  # fmt: skip
WS_STATE = 320
WS_RESET = ((WS_REUSE, 0), (WS_N_ACTIVE, 0), (WS_SING, -1), (WS_N_PROX, 0), (WS_OUTER, 1),
            (WS_STATE, 0))  # fmt: skip
"""int fields of a fresh workspace (allocate_daqp_workspace, reset_daqp_workspace): reuse_ind,
n_active, sing_ind (DAQP_EMPTY_IND), n_prox, outer_iter, state."""
WS_MASK = 1 | 2 | 4 | 8 | 16 | 64 | 128
"""daqp_quadprog's update mask for a QP with H and f: Rinv, M, v, d, sense, unconstrained,
eliminate (DAQP_UPDATE_*)."""
A_WORK, A_UPDATE, A_SOLVE, A_N = 4, 5, 6, 7
ADDR_SIZE = 8
"""``CSolver.waddr``: [daqp_quadprog, &result, &problem, &settings, &workspace (0: none),
daqp_update_ldp, daqp_solve, n]."""

try:
    from llvmlite import ir
    from numba import carray, njit, types
    from numba.extending import intrinsic

    from .kernels import kernel
except ImportError:  # pragma: no cover - numba is a declared dependency
    _NUMBA = False
else:
    _NUMBA = True

if _NUMBA:

    @intrinsic
    def ccall3(typingctx, fn, a, b, c):  # type: ignore[no-untyped-def]
        """``((void (*)(void *, void *, void *)) fn)(a, b, c)``: addresses as int64."""
        sig = types.void(fn, a, b, c)

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            vp = ir.IntType(8).as_pointer()
            fnty = ir.FunctionType(ir.VoidType(), [vp, vp, vp])
            f = builder.inttoptr(args[0], fnty.as_pointer())
            builder.call(f, [builder.inttoptr(x, vp) for x in args[1:]])
            return context.get_dummy_value()

        return sig, codegen

    @kernel
    def _solve(addr):  # type: ignore[no-untyped-def]
        ccall3(addr[0], addr[1], addr[2], addr[3])

    @intrinsic
    def ccall2(typingctx, fn, a, b):  # type: ignore[no-untyped-def]
        """``((void (*)(void *, void *)) fn)(a, b)``: addresses as int64."""
        sig = types.void(fn, a, b)

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            vp = ir.IntType(8).as_pointer()
            fnty = ir.FunctionType(ir.VoidType(), [vp, vp])
            f = builder.inttoptr(args[0], fnty.as_pointer())
            builder.call(f, [builder.inttoptr(x, vp) for x in args[1:]])
            return context.get_dummy_value()

        return sig, codegen

    @intrinsic
    def ccall_ipp(typingctx, fn, i, a, b):  # type: ignore[no-untyped-def]
        """``((int (*)(int, void *, void *)) fn)(i, a, b)`` as int64: ``i`` an int, ``a`` and
        ``b`` addresses as int64."""
        sig = types.int64(fn, i, a, b)

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            vp, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
            fnty = ir.FunctionType(i32, [i32, vp, vp])
            f = builder.inttoptr(args[0], fnty.as_pointer())
            r = builder.call(
                f, [builder.trunc(args[1], i32), *(builder.inttoptr(x, vp) for x in args[2:])]
            )
            return builder.sext(r, ir.IntType(64))

        return sig, codegen

    # the pointer casts of the compiled code (here, fused.py, product.py): one factory. An
    # intrinsic made in a closure caches as one at module level does (tests/test_fast_cdaqp.py:
    # a second process loads the functions that use them from numba's cache, compiling nothing)
    def _pointer_cast(dtype: Any, ctype: str) -> Any:
        """An intrinsic ``addr -> (ctype *) addr``: an int64 address as a pointer for
        ``numba.carray``."""

        def cast(typingctx, addr):  # type: ignore[no-untyped-def]
            sig = types.CPointer(dtype)(addr)

            def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
                return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

            return sig, codegen

        cast.__doc__ = f"``({ctype} *) addr``: an int64 address as a pointer for ``numba.carray``."
        return intrinsic(cast)

    f64_at = _pointer_cast(types.float64, "double")
    i32_at = _pointer_cast(types.int32, "int32_t")
    i64_at = _pointer_cast(types.int64, "int64_t")
    u8_at = _pointer_cast(types.uint8, "uint8_t")

    @njit(cache=True)  # not @kernel: numba.carray needs NRT
    def ws_solve(addr):  # type: ignore[no-untyped-def]
        """One solve on a kept workspace (``addr``: :attr:`CSolver.waddr`, :data:`ADDR_SIZE`
        entries), exactly as ``daqp_quadprog`` solves on a fresh one: every field a fresh
        workspace starts from is reset (:data:`WS_RESET`), the LDP is formed with
        daqp_quadprog's mask (:data:`WS_MASK`), then ``daqp_solve``. A workspace that is not
        in its plain state (an equality elimination, branch and bound, an AVI or a hierarchy
        was set up: daqp never does for the step's problems) is left alone and the call is
        ``daqp_quadprog``'s. The exit flag goes to the result struct (``RES_EXIT``); its
        ``fval``, ``soft_slack``, ``iter`` and ``nodes`` start at 0, as in daqp's wrapper (a
        setup that fails writes none of them)."""
        res = carray(i32_at(addr[1]), RES_BYTES // 4)
        for j in range(RES_FVAL // 4, RES_EXIT // 4):
            res[j] = 0
        res[RES_ITER // 4] = 0
        res[RES_ITER // 4 + 1] = 0  # nodes
        w = addr[A_WORK]
        if w == 0:
            ccall3(addr[0], addr[1], addr[2], addr[3])
            return
        wp = carray(i64_at(w), WS_BYTES // 8)
        if wp[WS_EQ // 8] | wp[WS_BNB // 8] | wp[WS_AVI // 8] | wp[WS_HIER // 8]:
            ccall3(addr[0], addr[1], addr[2], addr[3])
            return
        wi = carray(i32_at(w), WS_BYTES // 4)
        n = addr[A_N]
        u = carray(f64_at(wp[WS_U // 8]), n)
        pm = carray(i32_at(wp[WS_PROX_MASK // 8]), n)
        for j in range(n):
            u[j] = 0.0  # the iterate (calloc'ed in a fresh workspace)
            pm[j] = 0
        wp[WS_SOFT_SLACK // 8] = 0  # 0.0 as a double
        for off, val in WS_RESET:
            wi[off // 4] = val
        flag = ccall_ipp(addr[A_UPDATE], WS_MASK, w, addr[2])
        if flag < 0:  # what daqp_quadprog reports when its setup fails
            res[RES_EXIT // 4] = flag
            return
        ccall2(addr[A_SOLVE], addr[1], w)

else:  # pragma: no cover

    def ccall3(*args: Any) -> None:  # type: ignore[misc]
        raise RuntimeError("numba is not installed")

    def _solve(addr: Any) -> None:  # type: ignore[misc]
        raise RuntimeError("numba is not installed")

    def ws_solve(addr: Any) -> None:  # type: ignore[misc]
        raise RuntimeError("numba is not installed")


# ------------------------------------------------------------------ arrays at addresses
# Views of the compiled step's fixed arrays by address (``numba.carray``): a slice's
# ``.view(np.float64)`` costs ~60 ns in numba (its layout checks) and a ``.reshape`` ~40 ns,
# these ~1 ns. Under NUMBA_DISABLE_JIT (the pure-Python run of the same source) they are the
# plain slices.
_JIT_OFF = not _NUMBA
if _NUMBA:
    from numba import config as _config

    _JIT_OFF = bool(getattr(_config, "DISABLE_JIT", False))

if not _JIT_OFF:

    @njit(cache=True, inline="always")  # not @kernel: numba.carray needs NRT
    def addr_of(a):  # type: ignore[no-untyped-def]
        """The address of array ``a``'s data as an int64 (``ctypes.data`` is unsigned: mixed
        with signed offsets numba would make a float of it)."""
        return np.int64(a.ctypes.data)

    @njit(cache=True, inline="always")  # not @kernel: numba.carray needs NRT
    def f64_vec(buf, off, size):  # type: ignore[no-untyped-def]
        """The ``size`` float64 at byte ``off`` of array ``buf`` (C-contiguous, kept alive by
        the caller; offsets checked where they were packed)."""
        return carray(f64_at(addr_of(buf) + off), size)

    @njit(cache=True, inline="always")  # not @kernel: numba.carray needs NRT
    def f64_mat(buf, off, rows, cols):  # type: ignore[no-untyped-def]
        """:func:`f64_vec` as a C-ordered ``(rows, cols)`` matrix."""
        return carray(f64_at(addr_of(buf) + off), (rows, cols))

    @njit(cache=True, inline="always")  # not @kernel: numba.carray needs NRT
    def i64_mat(buf, off, rows, cols):  # type: ignore[no-untyped-def]
        """:func:`f64_mat` for int64 entries."""
        return carray(i64_at(addr_of(buf) + off), (rows, cols))

else:

    def addr_of(a: np.ndarray) -> int:  # type: ignore[misc]
        return int(a.ctypes.data)

    def f64_vec(buf: np.ndarray, off: int, size: int) -> np.ndarray:  # type: ignore[misc]
        return buf.reshape(-1).view(np.uint8)[off : off + 8 * size].view(np.float64)

    def f64_mat(buf: np.ndarray, off: int, rows: int, cols: int) -> np.ndarray:  # type: ignore[misc]
        return f64_vec(buf, off, rows * cols).reshape(rows, cols)

    def i64_mat(buf: np.ndarray, off: int, rows: int, cols: int) -> np.ndarray:  # type: ignore[misc]
        raw = buf.reshape(-1).view(np.uint8)[off : off + 8 * rows * cols]
        return raw.view(np.int64).reshape(rows, cols)


def _symbols() -> dict[str, int]:
    """Addresses of :data:`SYMBOLS` in the installed daqp extension (KeyError if one is
    missing), and of those of :data:`WS_SYMBOLS` it exports (a workspace is kept across solves
    only if all of them are there)."""
    import daqp

    lib = ctypes.CDLL(daqp.__file__)
    out = {}
    for name in (*SYMBOLS, *WS_SYMBOLS):
        try:
            fn = getattr(lib, name)
        except AttributeError:
            if name in SYMBOLS:
                raise KeyError(name) from None
            continue
        addr = ctypes.cast(fn, ctypes.c_void_p).value
        if not addr:
            if name in SYMBOLS:
                raise KeyError(name)
            continue
        out[name] = int(addr)
    return out


def _free_workspace(fns: dict[str, int], work: np.ndarray) -> None:
    """Free what ``setup_daqp_main`` allocated in ``work`` (not the settings: ours)."""
    work[WS_SETTINGS // 8] = 0
    for name in ("free_daqp_workspace", "free_daqp_ldp"):  # daqp_quadprog's order
        ctypes.CFUNCTYPE(None, ctypes.c_void_p)(fns[name])(work.ctypes.data)


LIVE_WORKSPACES = [0]
"""How many kept DAQP workspaces are allocated now (set up, not yet freed): for the tests."""


def _release(fns: dict[str, int], work: np.ndarray) -> None:
    _free_workspace(fns, work)
    LIVE_WORKSPACES[0] -= 1


class CSolver:
    """The C structs of one problem size, pointing at fixed arrays; :meth:`solve` is one call.

    The arrays handed to the solver (``H, f, A, bupper, blower, sense``: C-contiguous float64,
    int32 ``sense``) and the outputs ``x`` (n) and ``lam`` (m) must outlive this object (it keeps
    references; ``result``, an int64 buffer for the result struct, may be given).
    ``addr`` is ``[daqp_quadprog, &result, &problem, &settings]`` for :func:`ccall3`,
    ``waddr`` the same with the kept workspace's (:data:`ADDR_SIZE` entries) for
    :func:`ws_solve`; ``result`` is an int32 view of the result struct (``RES_EXIT // 4`` is
    the exit flag, ``RES_ITER // 4`` the iterations).

    With ``workspace`` (the addresses of :func:`check`, holding :data:`WS_SYMBOLS`), a DAQP
    workspace is set up here once and kept: :func:`ws_solve` resets it to what a fresh one
    holds and solves on it, with the answers of ``daqp_quadprog`` bit for bit (checked by
    :func:`check`) and without its ~20 allocations per call. It is freed when this object is
    collected (:meth:`close` frees it now). Without the symbols, or if daqp's setup refuses the
    arrays, ``addr[A_WORK]`` is 0 and every solve is a ``daqp_quadprog`` call.

    Thread safety: the workspace, like the arrays, belongs to this one solver; the compiled
    calls that use it hold the GIL from start to end (no ``nogil``), so two threads' solves on
    one controller run one after the other, never interleaved.
    """

    def __init__(
        self,
        fn: int,
        settings: np.ndarray,
        arrays: tuple[np.ndarray, ...],
        x: np.ndarray,
        lam: np.ndarray,
        result: np.ndarray | None = None,
        workspace: dict[str, int] | None = None,
    ) -> None:
        H, f, A, bu, bl, sense = arrays
        for a in (*arrays, x, lam):
            if not (a.flags.c_contiguous and a.flags.aligned and a.flags.writeable):
                raise ValueError("CSolver: arrays must be C-contiguous, aligned and writable")
        n, m = f.shape[0], bu.shape[0]
        if A.shape != (m, n) or H.shape != (n, n) or x.shape != (n,) or lam.shape != (m,):
            raise ValueError("CSolver: inconsistent shapes")
        if bl.shape != (m,) or sense.shape != (m,) or sense.dtype != np.int32:
            raise ValueError("CSolver: blower and sense: expected (m,) float64 and int32")
        if any(a.dtype != np.float64 for a in (H, f, A, bu, bl, x, lam)):
            raise ValueError("CSolver: expected float64 arrays")
        self.keep = (settings, arrays, x, lam)
        self.n, self.m = n, m
        self.x, self.lam = x, lam
        self.problem = np.zeros((PROB_BYTES + _SLACK) // 8, dtype=np.int64)
        pi = self.problem.view(np.int32)
        pi[PROB_N // 4], pi[PROB_M // 4], pi[PROB_MS // 4] = n, m, 0
        for off, a in zip(PROB_PTRS, arrays, strict=True):
            self.problem[off // 8] = a.ctypes.data if a.size else 0
        # break_points NULL, nh 0, problem_type 0 (a QP): the zeros above
        if result is None:
            result = np.zeros((RES_BYTES + _SLACK) // 8, dtype=np.int64)
        if result.dtype != np.int64 or result.size * 8 < RES_BYTES + _SLACK:
            raise ValueError("CSolver: result: expected an int64 buffer of 40 entries or more")
        self.result_buf = result
        self.result_buf[RES_X // 8] = x.ctypes.data
        self.result_buf[RES_LAM // 8] = lam.ctypes.data if m else 0
        self.result = self.result_buf.view(np.int32)
        self.addr = np.array(
            [fn, self.result_buf.ctypes.data, self.problem.ctypes.data, settings.ctypes.data],
            dtype=np.int64,
        )
        self.waddr = np.zeros(ADDR_SIZE, dtype=np.int64)
        self.waddr[:4] = self.addr
        self.waddr[A_N] = n
        self.work: np.ndarray | None = None
        self._finalizer: Any = None
        if workspace is not None and all(k in workspace for k in WS_SYMBOLS) and n > 0:
            self._set_up(workspace, settings, arrays)

    def _set_up(
        self, fns: dict[str, int], settings: np.ndarray, arrays: tuple[np.ndarray, ...]
    ) -> None:
        work = np.zeros(WS_BYTES // 8, dtype=np.int64)
        work[WS_SETTINGS // 8] = settings.ctypes.data
        saved = [a.copy() for a in arrays]  # daqp reads them only; restored all the same
        setup = ctypes.CFUNCTYPE(
            ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int
        )(fns["setup_daqp_main"])
        flag = setup(self.problem.ctypes.data, work.ctypes.data, None, WS_MASK & (64 | 128))
        for a, b in zip(arrays, saved, strict=True):
            a[...] = b
        if flag < 0:  # daqp freed what it had allocated: no workspace, a quadprog per solve
            return
        LIVE_WORKSPACES[0] += 1
        self.work = work
        self.waddr[A_WORK] = work.ctypes.data
        self.waddr[A_UPDATE] = fns["daqp_update_ldp"]
        self.waddr[A_SOLVE] = fns["daqp_solve"]
        self._finalizer = weakref.finalize(self, _release, fns, work)

    def close(self) -> None:
        """Free the kept workspace now; later solves through :meth:`solve` are
        ``daqp_quadprog`` calls. Only for a solver whose ``waddr`` was not copied elsewhere (a
        compiled step's ``ib`` holds a copy: its solvers are freed with it, when collected)."""
        self.waddr[A_WORK] = 0
        if self._finalizer is not None:
            self._finalizer()

    def solve(self) -> tuple[int, int]:
        """Solve (from Python; the compiled step calls :func:`ws_solve` itself): exit flag,
        iterations."""
        self.result[RES_EXIT // 4] = -99
        ws_solve(self.waddr)
        return int(self.result[RES_EXIT // 4]), int(self.result[RES_ITER // 4])


def make_settings(fns: dict[str, int], primal_tol: float, iter_limit: int) -> np.ndarray:
    """A ``DAQPSettings`` buffer: daqp's defaults with ``primal_tol`` and ``iter_limit`` set."""
    buf = np.zeros((SETTINGS_BYTES + _SLACK) // 8)
    proto = ctypes.CFUNCTYPE(None, ctypes.c_void_p)(fns["daqp_default_settings"])
    proto(buf.ctypes.data)
    buf[0] = primal_tol
    buf.view(np.int32)[44 // 4] = iter_limit
    return buf


def _read(buf: np.ndarray, off: int, kind: str) -> float:
    raw = buf.view(np.uint8)[off : off + (8 if kind == "d" else 4)]
    return float(raw.view(np.float64 if kind == "d" else np.int32)[0])


def _check_settings(fns: dict[str, int]) -> str:
    import daqp

    buf = make_settings(fns, 1e-6, 10000)  # the wrapper's defaults for these two as well
    try:
        defaults = {
            k: p.default
            for k, p in inspect.signature(daqp.solve).parameters.items()
            if p.default is not inspect.Parameter.empty
        }
    except (TypeError, ValueError):
        return "daqp.solve has no readable signature (its settings defaults)"
    for name, off, kind in SETTINGS:
        if name not in defaults:
            return f"daqp.solve has no setting {name}"
        got, want = _read(buf, off, kind), float(defaults[name])
        if got != want:
            return f"DAQPSettings.{name} at byte {off} is {got!r}, the wrapper's default {want!r}"
    return ""


def _known_problems() -> list[tuple[np.ndarray, ...]]:
    """Small QPs exercising what the step uses: active rows, infeasibility, the zero-Hessian LP."""
    rng = np.random.default_rng(17)
    out: list[tuple[np.ndarray, ...]] = []
    for M, seed, shift in ((7, 3, 0.0), (11, 2, -0.5)):  # 4 rows active; infeasible
        r = np.random.default_rng(seed)
        A = r.normal(size=(M, 4))
        b = r.normal(size=M) + shift
        H = np.diag([2.0, 1.0, 3.0, 1000.0])
        out.append((H, r.normal(size=4), A, b))
    A = np.vstack([np.eye(4)[:3], -np.eye(4)[:3], rng.normal(size=(3, 4))])
    A[6:, 3] = -1.0
    A = np.vstack([A, [0.0, 0.0, 0.0, -1.0]])
    b = np.concatenate([np.full(6, 2.0), rng.normal(size=3) - 3.0, [0.0]])
    out.append((np.zeros((4, 4)), np.array([0.0, 0.0, 0.0, 1.0]), A, b))  # an LP
    return out


def check(symbols: Any = None) -> tuple[dict[str, int] | None, str]:
    """Whether the C path can be used: ``(addresses, "")`` or ``(None, why)``.

    ``symbols`` (for tests) replaces the symbol lookup: a callable returning the addresses.
    """
    if not _NUMBA:
        return None, "numba is not installed"
    from numba import config

    if getattr(
        config, "DISABLE_JIT", False
    ):  # the C call is an intrinsic: it has no plain-Python form
        return None, "numba's JIT is disabled (NUMBA_DISABLE_JIT)"
    try:
        import daqp  # noqa: F401  (importable: what the C path stands in for)

        version = metadata.version("daqp")
    except Exception as exc:
        return None, f"daqp is not importable ({type(exc).__name__})"
    if version not in SUPPORTED_DAQP:
        return None, f"daqp {version} is not a pinned version ({', '.join(SUPPORTED_DAQP)})"
    try:
        fns = (symbols or _symbols)()
    except (KeyError, OSError, AttributeError) as exc:
        return None, f"daqp's shared library does not export {exc}"
    why = _check_settings(fns)
    if why:
        return None, why
    settings = make_settings(fns, 1e-9, 1000)
    known = _known_problems()
    for k, qp in enumerate(known):
        why = _agrees(fns, settings, qp, None)
        if why:
            return None, f"known QP {k}: {why}"
    WS_NOTE[0] = _check_workspace(fns, settings, known)
    if WS_NOTE[0]:
        fns = {k: a for k, a in fns.items() if k not in WS_SYMBOLS}
    return fns, ""


def _agrees(
    fns: dict[str, int], settings: np.ndarray, qp: tuple[np.ndarray, ...], cs: CSolver | None
) -> str:
    """ "" if the C call (on ``cs``, whose arrays are then overwritten with ``qp``, or on a new
    :class:`CSolver` without a kept workspace) gives the wrapper's answer bit for bit, else
    what differs."""
    import daqp

    H, f, A, b = qp
    M, n = A.shape
    if cs is None:
        bl, sense = np.full(M, -1e30), np.zeros(M, dtype=np.int32)
        x, lam = np.full(n, np.nan), np.full(M, np.nan)
        cs = CSolver(fns["daqp_quadprog"], settings, (H, f, A, b, bl, sense), x, lam)
    else:
        for dst, src in zip(
            cs.keep[1], (*qp, np.full(M, -1e30), np.zeros(M, np.int32)), strict=True
        ):
            dst[...] = src
        cs.x[:] = np.nan
        cs.lam[:] = np.nan
    flag, iters = cs.solve()
    wx, _, wflag, info = daqp.solve(
        H, f, A, b, np.full(M, -1e30), np.zeros(M, dtype=np.int32), primal_tol=1e-9,
        iter_limit=1000,
    )  # fmt: skip
    same = flag == wflag and iters == info["iterations"]
    if same and flag == 1:
        same = np.array_equal(cs.x, wx) and np.array_equal(cs.lam, info["lam"])
    if same:
        return ""
    return (
        f"the C call gave exit flag {flag}, {iters} iterations, the wrapper {wflag}, "
        f"{info['iterations']} (or other x / multipliers)"
    )


WS_NOTE = [""]
"""Why a workspace is not kept across solves ("" if it is): set by :func:`check`."""


def _check_workspace(
    fns: dict[str, int], settings: np.ndarray, known: list[tuple[np.ndarray, ...]]
) -> str:
    """ "" if a kept workspace answers as the wrapper does, bit for bit, on each known QP and on
    each again after another QP of its size was solved on it (no state kept between solves:
    optimal after infeasible, and the reverse)."""
    missing = [k for k in WS_SYMBOLS if k not in fns]
    if missing:
        return f"daqp's shared library does not export {missing[0]}"
    for k, qp in enumerate(known):
        H, f, A, b = (a.copy() for a in qp)
        M, n = A.shape
        arrays = (H, f, A, b, np.full(M, -1e30), np.zeros(M, dtype=np.int32))
        cs = CSolver(
            fns["daqp_quadprog"], settings, arrays, np.zeros(n), np.zeros(M), workspace=fns
        )
        if cs.work is None:
            return f"known QP {k}: daqp's setup refused it"
        other = (qp[0], qp[1], qp[2][::-1].copy(), qp[3][::-1] - 1.0)  # another, infeasible
        try:
            for j, case in enumerate((qp, other, qp, other, qp)):
                why = _agrees(fns, settings, case, cs)
                if why:
                    return f"known QP {k}, solve {j} on a kept workspace: {why}"
        finally:
            cs.close()
    return ""


_STATE: list[tuple[dict[str, int] | None, str]] = []


def state() -> tuple[dict[str, int] | None, str]:
    """:func:`check`, run once, on first use (the first compiled QP step built, or
    :func:`status_line`): ``(addresses, "")`` or ``(None, note)``. Checking at first use rather
    than at import spares commands that never step (``geocbf schema``, ...) numba's start-up."""
    if not _STATE:
        _STATE.append(check())
    return _STATE[0]


def status_line() -> str:
    """One line for ``geocbf --version`` and the benchmarks: which solve the compiled step uses."""
    try:
        version = metadata.version("daqp")
    except Exception:
        version = "?"
    fns, note = state()
    if fns is not None:
        if WS_NOTE[0]:
            return (
                f"compiled step: DAQP's C solver, daqp {version}; a daqp_quadprog per solve, "
                f"no kept workspace: {WS_NOTE[0]}"
            )
        return f"compiled step: DAQP's C solver, daqp {version}"
    return f"compiled step: daqp.solve through Python, daqp {version}; the C path is off: {note}"


# ------------------------------------------------------------------ simple bounds (fast/product.py)
def bounded_solver(
    fn: int,
    settings: np.ndarray,
    arrays: tuple[np.ndarray, ...],
    ms: int,
    x: np.ndarray,
    lam: np.ndarray,
    result: np.ndarray | None = None,
) -> CSolver:
    """A :class:`CSolver` whose first ``ms`` entries of ``bupper`` / ``blower`` are DAQP's
    *simple bounds* on ``x[:ms]`` (``DAQPProblem.ms``): ``lower_k <= x_k <= upper_k``, with one
    multiplier each (positive: the upper bound is active, negative: the lower one).

    ``arrays`` are those of :class:`CSolver`, with ``A`` an ``(m, n)`` storage of which DAQP
    reads the first ``m - ms`` rows: the general rows, ``blower <= A x <= bupper`` on entries
    ``ms..m-1``. The layout of ``ms`` is checked once by :func:`bounded_note`.
    """
    cs = CSolver(fn, settings, arrays, x, lam, result)
    if not 0 <= ms <= min(cs.m, cs.n):
        raise ValueError(f"bounded_solver: ms: expected 0..{min(cs.m, cs.n)}, got {ms}")
    cs.problem.view(np.int32)[PROB_MS // 4] = ms
    return cs


def _check_bounded(fns: dict[str, int]) -> str:
    """A known QP with simple bounds (some active at either end) through :func:`bounded_solver`
    against the wrapper given more bounds than rows: the same x, multipliers, flag, iterations."""
    import daqp

    r = np.random.default_rng(11)
    ms, mg, n = 4, 6, 5
    H = np.diag([1.0, 2.0, 1.0, 3.0, 1000.0])
    f = r.normal(size=n) * 3.0
    Ag = r.normal(size=(mg, n))
    bu = np.concatenate([np.full(ms, 0.4), r.normal(size=mg) + 0.5])
    bl = np.concatenate([np.full(ms, -0.3), np.full(mg, -1e30)])
    A = np.zeros((ms + mg, n))
    A[:mg] = Ag
    x, lam = np.full(n, np.nan), np.full(ms + mg, np.nan)
    sense = np.zeros(ms + mg, dtype=np.int32)
    settings = make_settings(fns, 1e-9, 1000)
    cs = bounded_solver(fns["daqp_quadprog"], settings, (H, f, A, bu, bl, sense), ms, x, lam)
    flag, iters = cs.solve()
    wx, _, wflag, info = daqp.solve(
        H, f, Ag, bu, bl, np.zeros(ms + mg, dtype=np.int32), primal_tol=1e-9, iter_limit=1000
    )
    wl = info["lam"]
    same = flag == wflag == 1 and iters == info["iterations"]
    same = same and np.array_equal(x, wx) and np.array_equal(lam, wl)
    if same and not ((wl[:ms] > 0).any() and (wl[:ms] < 0).any()):
        return "the simple-bounds check QP has no bound active at each end (a test defect)"
    if not same:
        return (
            f"the simple-bounds QP: the C call gave exit flag {flag}, {iters} iterations, the "
            f"wrapper {wflag}, {info['iterations']} (or other x / multipliers)"
        )
    return ""


_BOUNDED: list[str] = []


def bounded_note() -> str:
    """``""`` if :func:`bounded_solver` may be used (the C path is on and DAQP's simple bounds
    give the wrapper's answers bit for bit), else why not; checked once, on first use."""
    if not _BOUNDED:
        fns, note = state()
        _BOUNDED.append(note if fns is None else _check_bounded(fns))
    return _BOUNDED[0]
