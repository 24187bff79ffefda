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
"""

from __future__ import annotations

import ctypes
import inspect
from importlib import metadata
from typing import Any

import numpy as np

__all__ = ["SUPPORTED_DAQP", "CSolver", "ccall3", "check", "state", "status_line"]

SUPPORTED_DAQP: tuple[str, ...] = ("0.11.0",)
"""daqp versions whose struct layouts (below) were read off and verified (x86-64, LP64)."""

# DAQPProblem: int n, m, ms; double *H, *f, *A, *bupper, *blower; int *sense, *break_points;
# int nh, problem_type (80 bytes). Byte offsets:
PROB_N, PROB_M, PROB_MS = 0, 4, 8
PROB_PTRS = (16, 24, 32, 40, 48, 56)  # H, f, A, bupper, blower, sense
PROB_BREAK, PROB_NH, PROB_TYPE, PROB_BYTES = 64, 72, 76, 80
# DAQPResult: double *x, *lam, fval, soft_slack; int exitflag, iter, nodes; double solve_time,
# setup_time (64 bytes)
RES_X, RES_LAM, RES_EXIT, RES_ITER, RES_BYTES = 0, 8, 32, 36, 64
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

try:
    from llvmlite import ir
    from numba import njit, types
    from numba.extending import intrinsic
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

    @njit(cache=True)
    def _solve(addr):  # type: ignore[no-untyped-def]
        ccall3(addr[0], addr[1], addr[2], addr[3])

else:  # pragma: no cover

    def ccall3(*args: Any) -> None:  # type: ignore[misc]
        raise RuntimeError("numba is not installed")

    def _solve(addr: Any) -> None:  # type: ignore[misc]
        raise RuntimeError("numba is not installed")


def _symbols() -> dict[str, int]:
    """Addresses of :data:`SYMBOLS` in the installed daqp extension (KeyError if one is missing)."""
    import daqp

    lib = ctypes.CDLL(daqp.__file__)
    out = {}
    for name in SYMBOLS:
        try:
            fn = getattr(lib, name)
        except AttributeError:
            raise KeyError(name) from None
        addr = ctypes.cast(fn, ctypes.c_void_p).value
        if not addr:
            raise KeyError(name)
        out[name] = int(addr)
    return out


class CSolver:
    """The C structs of one problem size, pointing at fixed arrays; :meth:`solve` is one call.

    The arrays handed to the solver (``H, f, A, bupper, blower, sense``: C-contiguous float64,
    int32 ``sense``) and the outputs ``x`` (n) and ``lam`` (m) must outlive this object (it keeps
    references; ``result``, an int64 buffer for the result struct, may be given).
    ``addr`` is ``[daqp_quadprog, &result, &problem, &settings]`` for
    :func:`ccall3`; ``result`` is an int32 view of the result struct (``RES_EXIT // 4`` is the
    exit flag, ``RES_ITER // 4`` the iterations).
    """

    def __init__(
        self,
        fn: int,
        settings: np.ndarray,
        arrays: tuple[np.ndarray, ...],
        x: np.ndarray,
        lam: np.ndarray,
        result: np.ndarray | None = None,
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

    def solve(self) -> tuple[int, int]:
        """Solve (from Python; the compiled step calls :func:`ccall3` itself): exit flag, iters."""
        self.result[RES_EXIT // 4] = -99
        _solve(self.addr)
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
        import daqp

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
    for k, (H, f, A, b) in enumerate(_known_problems()):
        M, n = A.shape
        bl = np.full(M, -1e30)
        sense = np.zeros(M, dtype=np.int32)
        x, lam = np.full(n, np.nan), np.full(M, np.nan)
        cs = CSolver(fns["daqp_quadprog"], settings, (H, f, A, b, bl, sense), x, lam)
        flag, iters = cs.solve()
        wx, _, wflag, info = daqp.solve(
            H, f, A, b, bl, np.zeros(M, dtype=np.int32), primal_tol=1e-9, iter_limit=1000
        )
        same = flag == wflag and iters == info["iterations"]
        if same and flag == 1:
            same = np.array_equal(x, wx) and np.array_equal(lam, info["lam"])
        if not same:
            return None, (
                f"known QP {k}: the C call gave exit flag {flag}, {iters} iterations, the "
                f"wrapper {wflag}, {info['iterations']} (or other x / multipliers)"
            )
    return fns, ""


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
