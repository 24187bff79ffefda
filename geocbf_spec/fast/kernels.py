"""Compiled single-state kernels of the control step (numba): the real-time path of ``step``.

Why a second path: the reference implementation (``rows.py`` over the batched manifold
primitives, ``compiler/qp.py``) is a few hundred tiny numpy calls per step, ~0.3-1 us each,
which puts a Python step at ~25x a bare DAQP solve. Here the same mathematics runs as one
compiled call before the solver and one after it.

What is written where (the coordinate-free construction is still written once):

* per manifold, only the primitives of ``manifolds/base.py`` (``_psi``, ``_error``,
  ``_error_rate``, ``_transport``, ``_transport_rate``, ``_drift``, ``_input``, ``_residual``),
  each a branch on the manifold code -- the same formulas as the numpy classes;
* per reference family, its analytic ``(p, xi_p, a_p)`` (``_reference``), as in ``reference.py``;
* per constraint shape, only its ambient quantities ``g, g_t, g_tt, G, G_t, Hess`` (``_ambient``:
  halfspace, ellipsoid, cylinder, pointing), as in ``shapes/*.py``; each constraint carries an
  integer shape code and a float parameter row (``SH_*``), written by its shape's
  ``Shape.kernel_params`` -- a moving centre or direction carries its reference family's code and
  parameters in that row. The ball (the paper's form, fixed or moving) and speed (relative degree
  1) keep their own rows, as in their modules;
* once, generic over all of these: the general form of MATH.md section 8 (``h``, ``phi0 = B^T c``
  with ``c = covector(q, G)``, ``phi1``; ``step_kernel``), the CLF rows, the QP data
  and the scaled canonical rows of ``compiler/qp.py`` (written straight into the workspace
  arrays), and the acceptance test (``accept_kernel``: recomputed residual and KKT).

Values are plain float tuples (no allocation): a point is a 9-tuple (R3/S2 use the first three
entries, SO3 the row-major rotation), a velocity a 3-tuple, a 3x3 matrix a row-major 9-tuple.
The tests (``tests/test_fast_step.py``) check every primitive, reference family and step
against the numpy reference path.

Anything off the verified hot path (a state off the manifold, a degenerate CBF row, non-finite
data, a solver exit other than optimal, a failed check) is reported by a code, and the caller
re-runs the reference path, which owns every error message and fallback.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any

import numpy as np

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is a declared dependency
    # Without numba the kernels are plain Python (same results, no speed): make_fast_step then
    # keeps every controller on the numpy reference path, and the kernel tests still run.
    AVAILABLE = False

    def njit(*args: object, **kwargs: object):  # type: ignore[no-redef,no-untyped-def]
        return lambda f: f
else:
    AVAILABLE = True


def kernel(arg: Any = None, *, inline: str = "never") -> Any:
    """``numba.njit`` as the compiled code of this package uses it: cached on disk, and
    without numba's reference counting (``_nrt=False``).

    Why: numba counts references to every array a compiled function is passed, with an atomic
    increment and decrement (~5 ns each), unless LLVM inlines the call. The step kernel takes
    15 arrays and calls primitives that take more, so one state's rows paid more in counts
    than in arithmetic (``benchmarks/bench_rows.py``: a batch of rows ran 3x faster without).
    The counts do nothing here: none of these functions allocates (one that does fails to
    compile, loudly: it keeps ``njit(cache=True)``), and every array they read is kept alive by
    their caller for the whole call.

    A kernel calls kernels only: ``numba.carray`` and the functions that use it (the solver's
    buffers in ``fused.py`` and ``product.py``) need NRT, and so does a function that calls
    them. Use as ``@kernel``, ``@kernel(inline="always")`` or ``@kernel(signatures)``.
    """
    opts: dict[str, Any] = {"cache": True, "inline": inline, "_nrt": False}
    if callable(arg):
        return njit(**opts)(arg)
    return njit(**opts) if arg is None else njit(arg, **opts)


def unliteral(fn: Any = None, *, nrt: bool = False) -> Any:
    """:func:`kernel` for a small function that callers pass constant integers (an offset
    into a parameter array, an axis): one compiled copy per argument types, not one per value.

    numba types a constant argument as its literal value (``Literal[int](9)``), and a
    dispatcher compiles a copy for each (``_mat`` was compiled 7 times for one step, ``_vec``
    9 times). As an ``@overload`` (``register_jitable``, without reference counting) it is
    typed with plain ``int64`` first; the caller inlines it as before. Callable from compiled
    code; from Python it is the plain function. ``@unliteral(nrt=True)``: with reference
    counting, for a function that needs NRT (``numba.carray``).
    """
    if fn is None:
        return lambda f: unliteral(f, nrt=nrt)
    if not AVAILABLE:
        return fn
    from numba.extending import register_jitable

    return register_jitable(_nrt=nrt)(fn)


def purge_stale_cache(src: Path, cache: Path, salt: str = "") -> bool:
    """Delete numba's cached compilations of the modules in ``src`` when any of them changed.

    numba keys each cache entry on the stamp of the one file that defines the function, but a
    compiled function inlines the njit functions it calls from the other modules here (the
    step kernel in the simulation loop, the shape kernels in the step). So after an edit of
    ``kernels.py`` alone, ``simloop.run_chunk`` would load a stale machine-code copy of the old
    kernels. A SHA-256 of all of ``src/*.py``, kept beside the cache, detects that; on a
    mismatch the cache files of these modules go (they recompile once). Returns whether it
    purged. Best effort: an unwritable cache directory is left alone (numba then caches
    elsewhere, see ``NUMBA_CACHE_DIR``).

    ``salt`` enters the stamp too: the numba and llvmlite versions. numba's index does notice
    another version, but it rewrites the index *before* the data file, so a second process of
    the new version can read the old version's machine code in between ("LLVM bitcode parsing
    error"): seen with two pytest-xdist workers on a tree another numba version had cached.
    """
    digest = hashlib.sha256(salt.encode())
    for f in sorted(src.glob("*.py")):
        digest.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    stamp = cache / "geocbf_fast_sources.sha256"
    try:
        if stamp.read_text() == digest.hexdigest():
            return False
    except OSError:
        pass  # no stamp yet: purge whatever an older tree left
    modules = {f.stem for f in src.glob("*.py")}
    try:
        for f in cache.glob("*.nb[ic]"):
            if f.name.split(".", 1)[0] in modules:
                f.unlink(missing_ok=True)
        cache.mkdir(parents=True, exist_ok=True)  # NUMBA_CACHE_DIR may not exist yet
        stamp.write_text(digest.hexdigest())
    except OSError:
        return False
    return True


def numba_cache_dir(here: Path) -> Path:
    """Where numba caches the compiled functions of the modules in ``here``: its subfolder of
    ``NUMBA_CACHE_DIR`` when that is set (numba's own rule for the name), else ``__pycache__``
    beside the sources."""
    try:
        from numba.core import caching, config

        root = getattr(config, "CACHE_DIR", "")
        if root:
            loc: Any = getattr(caching, "UserProvidedCacheLocator", None)  # the current name
            if loc is None:  # an older numba's
                loc = getattr(caching, "_UserProvidedCacheLocator", None)
            if loc is not None:
                return Path(root) / loc.get_suitable_cache_subpath(str(here / "kernels.py"))
    except (ImportError, AttributeError):  # another numba layout: the default folder
        pass
    return here / "__pycache__"


if AVAILABLE:
    import llvmlite
    import numba

    _HERE = Path(__file__).resolve().parent
    purge_stale_cache(
        _HERE,
        numba_cache_dir(_HERE),
        f"numba {numba.__version__} llvmlite {llvmlite.__version__}",
    )

# Manifold codes
R3, S2, SO3 = 0, 1, 2
# Reference family codes ("given": the sample is passed in, for user-made references)
REF_CONSTANT, REF_SINES, REF_SPHERICAL, REF_ZYX, REF_SPIN, REF_GIVEN = 0, 1, 2, 3, 4, 5
# Controller kinds: three with a QP, then the closed-form laws
KIND_CLF_QP, KIND_CLF_CBF_QP, KIND_SAFETY_FILTER, KIND_PD, KIND_MIN_NORM = 0, 1, 2, 3, 4
KIND_ROWS = 5
"""Rows only (``rows_batch.rows_many``): :func:`step_kernel` returns after writing the rows."""
# Integer configuration vector ``ip``
IP_MANIFOLD, IP_REFERENCE, IP_KIND, IP_BOUNDS, IP_L, IP_CHECK, IP_SIZE = 0, 1, 2, 3, 4, 5, 6
# Float configuration vector ``gp``
GP_ALPHA, GP_EPS, GP_ETA, GP_KP, GP_KD, GP_STATE_TOL, GP_DEGENERATE = 0, 1, 2, 3, 4, 5, 6
GP_LOWER, GP_UPPER, GP_NEG_H, GP_SMALL_ANGLE, GP_H_INV, GP_CLF_DEGENERATE = 7, 10, 13, 22, 23, 32
GP_SIZE = 33
# Float parameters ``ap`` of accept_kernel
AP_SF, AP_LAM_MAX, AP_I_CBF, AP_L, AP_NEG_ACTIVE, AP_RES_TOL, AP_KKT_TOL, AP_SIZE = range(8)
# Constraint shape codes (``sc[i]``; each shape writes its own via ``Shape.kernel_params``) and
# the layout of its float parameter row ``spar[i]`` (zero padded to the widest row):
#   SH_BALL         sign, b, centre (9: a point, ``_point`` layout)
#   SH_BALL_MOVING  sign, b, centre (9, unused), reference code, reference parameters (``rp``)
#   SH_HALFSPACE    unit normal (3), offset (m)
#   SH_ELLIPSOID    sign, centre (3), A = Q diag(1/a^2) Q^T (9)
#   SH_CYLINDER     sign, radius, point (3), P = I - n n^T (9)
#   SH_POINTING     sign, cos(theta), body axis (3), direction (3), reference code (-1: fixed),
#                   reference parameters of an S2 family (the direction r(t))
#   SH_SPEED        vmax
SH_BALL, SH_BALL_MOVING, SH_HALFSPACE, SH_ELLIPSOID, SH_CYLINDER, SH_POINTING, SH_SPEED = range(7)
SHAPE_WIDTHS = (11, 12, 4, 13, 14, 9, 1)
"""The fixed part of each code's row (``fast_support`` refuses a shorter row or another code)."""
BALL_REF, POINTING_REF = 11, 8
"""Index of the reference code in a moving ball's / pointing's row (its parameters follow)."""
REF_NONE = -1
"""Reference code of a fixed pointing direction."""
# Return codes of step_kernel
OK, BAD_STATE, DEGENERATE_ROW, NOT_FINITE = 0, 1, 2, 3
# Layout of the rows buffer ``out`` (CBF blocks of length l follow OUT_G)
OUT_V, OUT_PSI, OUT_PSI1, OUT_C = 0, 1, 2, 3
OUT_PSI0, OUT_UFF, OUT_EQ, OUT_EV, OUT_VREF = 4, 7, 10, 13, 16
# the result: feedback v, feasible and saturated flags (1.0 / 0.0), delta, a status code and
# u = u_ff + v (closed-form laws here; QP steps concluded in compiled code, ``fused.py``)
OUT_FB, OUT_FEASIBLE, OUT_SATURATED, OUT_DELTA, OUT_STATUS, OUT_U = 19, 22, 23, 24, 25, 26
OUT_G = 29


def out_size(l: int) -> int:
    """Length of the rows buffer for ``l`` constraints (g, h, phi1, phi0 (3l), d)."""
    return OUT_G + 7 * l


# ---------------------------------------------------------------------- small linear algebra
@kernel
def _dot(a, b):  # type: ignore[no-untyped-def]
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel
def _cross(a, b):  # type: ignore[no-untyped-def]
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel
def _add(a, b):  # type: ignore[no-untyped-def]
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@kernel
def _sub(a, b):  # type: ignore[no-untyped-def]
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@kernel
def _scale(s, a):  # type: ignore[no-untyped-def]
    return (s * a[0], s * a[1], s * a[2])


@kernel
def _mv(M, x):  # type: ignore[no-untyped-def]
    """``M @ x`` for a row-major 9-tuple ``M``."""
    return (
        M[0] * x[0] + M[1] * x[1] + M[2] * x[2],
        M[3] * x[0] + M[4] * x[1] + M[5] * x[2],
        M[6] * x[0] + M[7] * x[1] + M[8] * x[2],
    )


@kernel
def _mtv(M, x):  # type: ignore[no-untyped-def]
    """``M^T @ x``."""
    return (
        M[0] * x[0] + M[3] * x[1] + M[6] * x[2],
        M[1] * x[0] + M[4] * x[1] + M[7] * x[2],
        M[2] * x[0] + M[5] * x[1] + M[8] * x[2],
    )


@kernel
def _mm(A, B):  # type: ignore[no-untyped-def]
    """``A @ B``."""
    return (
        A[0] * B[0] + A[1] * B[3] + A[2] * B[6],
        A[0] * B[1] + A[1] * B[4] + A[2] * B[7],
        A[0] * B[2] + A[1] * B[5] + A[2] * B[8],
        A[3] * B[0] + A[4] * B[3] + A[5] * B[6],
        A[3] * B[1] + A[4] * B[4] + A[5] * B[7],
        A[3] * B[2] + A[4] * B[5] + A[5] * B[8],
        A[6] * B[0] + A[7] * B[3] + A[8] * B[6],
        A[6] * B[1] + A[7] * B[4] + A[8] * B[7],
        A[6] * B[2] + A[7] * B[5] + A[8] * B[8],
    )


@kernel
def _tm(A, B):  # type: ignore[no-untyped-def]
    """``A^T @ B``."""
    return (
        A[0] * B[0] + A[3] * B[3] + A[6] * B[6],
        A[0] * B[1] + A[3] * B[4] + A[6] * B[7],
        A[0] * B[2] + A[3] * B[5] + A[6] * B[8],
        A[1] * B[0] + A[4] * B[3] + A[7] * B[6],
        A[1] * B[1] + A[4] * B[4] + A[7] * B[7],
        A[1] * B[2] + A[4] * B[5] + A[7] * B[8],
        A[2] * B[0] + A[5] * B[3] + A[8] * B[6],
        A[2] * B[1] + A[5] * B[4] + A[8] * B[7],
        A[2] * B[2] + A[5] * B[5] + A[8] * B[8],
    )


@unliteral
def _mat(a, k):  # type: ignore[no-untyped-def]
    """The row-major 9-tuple ``a[k:k+9]``."""
    return (a[k], a[k + 1], a[k + 2], a[k + 3], a[k + 4], a[k + 5], a[k + 6], a[k + 7], a[k + 8])


@unliteral
def _vec(a, k):  # type: ignore[no-untyped-def]
    return (a[k], a[k + 1], a[k + 2])


@unliteral
def _point(a, k, mc):  # type: ignore[no-untyped-def]
    """A point read from ``a[k:]``: 9 entries on SO3, 3 (zero padded) otherwise."""
    if mc == SO3:
        return _mat(a, k)
    return (a[k], a[k + 1], a[k + 2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


_Z3 = (0.0, 0.0, 0.0)


# ---------------------------------------------------------------------- manifold primitives
# mp: R3 (m, g_vec); S2 (m, l, g); SO3 (J (9), J^-1 (9), mgrho (3)). Formulas: manifolds/*.py.
@kernel
def _psi(mc, mp, q, p):  # type: ignore[no-untyped-def]
    if mc == R3:
        d = _sub(q, p)
        return 0.5 * _dot(d, d)
    if mc == S2:
        return 1.0 - _dot(q, p)
    E = _tm(p, q)
    return 0.5 * (3.0 - (E[0] + E[4] + E[8]))


@kernel
def _error(mc, mp, q, p):  # type: ignore[no-untyped-def]
    if mc == R3:
        return _sub(q, p)
    if mc == S2:
        return _sub(_scale(_dot(q, p), q), p)
    E = _tm(p, q)
    return (0.5 * (E[7] - E[5]), 0.5 * (E[2] - E[6]), 0.5 * (E[3] - E[1]))


@kernel
def _error_rate(mc, mp, q, xi, p, xi_p):  # type: ignore[no-untyped-def]
    if mc == R3:
        return _sub(xi, xi_p)
    if mc == S2:
        a = _scale(_dot(xi, p) + _dot(q, xi_p), q)
        return _sub(_add(a, _scale(_dot(q, p), xi)), xi_p)
    E = _tm(p, q)
    e_w = _sub(xi, _mtv(E, xi_p))
    tr = E[0] + E[4] + E[8]
    # C e_W with C = 1/2 (tr(E) I - E^T)
    Et = _mtv(E, e_w)
    return (
        0.5 * (tr * e_w[0] - Et[0]),
        0.5 * (tr * e_w[1] - Et[1]),
        0.5 * (tr * e_w[2] - Et[2]),
    )


@kernel
def _transport(mc, mp, q, p, xi_p):  # type: ignore[no-untyped-def]
    if mc == R3:
        return xi_p
    if mc == S2:
        return _cross(_cross(p, xi_p), q)
    return _mv(_tm(q, p), xi_p)


@kernel
def _transport_rate(mc, mp, q, xi, p, xi_p, a_p):  # type: ignore[no-untyped-def]
    if mc == R3:
        return a_p
    if mc == S2:
        return _add(_cross(_cross(p, a_p), q), _cross(_cross(p, xi_p), xi))
    Et = _tm(q, p)
    return _sub(_mv(Et, a_p), _cross(xi, _mv(Et, xi_p)))


@kernel
def _drift(mc, mp, q, xi):  # type: ignore[no-untyped-def]
    if mc == R3:
        return (mp[1], mp[2], mp[3])
    if mc == S2:
        gl = mp[2] / mp[1]
        a = _scale(-_dot(xi, xi), q)
        return _sub(a, _scale(gl, _sub((0.0, 0.0, 1.0), _scale(q[2], q))))
    J = _mat(mp, 0)
    tau = _cross((q[6], q[7], q[8]), _vec(mp, 18))
    return _mv(_mat(mp, 9), _add(_cross(_mv(J, xi), xi), tau))


@kernel
def _input(mc, mp, q):  # type: ignore[no-untyped-def]
    """``(B, B_pinv, M, M^-1)`` at ``q`` as 9-tuples."""
    if mc == R3:
        m = mp[0]
        r = 1.0 / m
        B = (r, 0.0, 0.0, 0.0, r, 0.0, 0.0, 0.0, r)
        Bp = (m, 0.0, 0.0, 0.0, m, 0.0, 0.0, 0.0, m)
        return B, Bp, Bp, B
    if mc == S2:
        ml = mp[0] * mp[1]
        P = (
            1.0 - q[0] * q[0], -q[0] * q[1], -q[0] * q[2],
            -q[1] * q[0], 1.0 - q[1] * q[1], -q[1] * q[2],
            -q[2] * q[0], -q[2] * q[1], 1.0 - q[2] * q[2],
        )  # fmt: skip
        B = (P[0] / ml, P[1] / ml, P[2] / ml, P[3] / ml, P[4] / ml,
             P[5] / ml, P[6] / ml, P[7] / ml, P[8] / ml)  # fmt: skip
        Bp = (P[0] * ml, P[1] * ml, P[2] * ml, P[3] * ml, P[4] * ml,
              P[5] * ml, P[6] * ml, P[7] * ml, P[8] * ml)  # fmt: skip
        eye = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        return B, Bp, eye, eye
    J = _mat(mp, 0)
    Ji = _mat(mp, 9)
    return Ji, J, J, Ji


@kernel
def _residual(mc, q, xi):  # type: ignore[no-untyped-def]
    """Distance from the tangent bundle (inf when not finite); ``Manifold.residual``."""
    s = 0.0
    for k in range(3):
        s += xi[k]
    for k in range(9):
        s += q[k]
    if not math.isfinite(s):  # inf - inf or NaN anywhere
        return math.inf
    if mc == R3:
        return 0.0
    if mc == S2:
        return max(abs(math.sqrt(_dot(q, q)) - 1.0), abs(_dot(q, xi)))
    G = _tm(q, q)
    f = 0.0
    for k in range(9):
        d = G[k] - (1.0 if k % 4 == 0 else 0.0)
        f += d * d
    det = (
        q[0] * (q[4] * q[8] - q[5] * q[7])
        - q[1] * (q[3] * q[8] - q[5] * q[6])
        + q[2] * (q[3] * q[7] - q[4] * q[6])
    )
    return max(math.sqrt(f), abs(det - 1.0))


# ---------------------------------------------------------------------- reference families
@unliteral
def _signal(rp, k, t):  # type: ignore[no-untyped-def]
    """``offset + rate t + sum A sin(w t + phase)`` and derivatives from ``rp[k:]``; next index.

    Layout: ``offset, rate, K, (A, w, phase) * K`` (``reference.SignalFn``).
    """
    rate = rp[k + 1]
    f = rp[k] + rate * t
    df = rate + 0.0
    ddf = 0.0
    n = int(rp[k + 2])
    k += 3
    for _ in range(n):
        A, w, ph = rp[k], rp[k + 1], rp[k + 2]
        k += 3
        arg = w * t + ph
        s, c = math.sin(arg), math.cos(arg)
        f = f + A * s
        df = df + A * w * c
        ddf = ddf - A * w * w * s
    return f, df, ddf, k


@unliteral
def _rot(axis, c, s):  # type: ignore[no-untyped-def]
    if axis == 0:
        return (1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
    if axis == 1:
        return (c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
    return (c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)


@kernel
def _exp_so3(w, small):  # type: ignore[no-untyped-def]
    """Rodrigues (``lie.exp_so3``), series below ``small``."""
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    th = math.sqrt(th2)
    if th < small:
        A = 1.0 - th2 / 6.0 + th2 * th2 / 120.0
        Bc = 0.5 - th2 / 24.0 + th2 * th2 / 720.0
    else:
        A = math.sin(th) / th
        Bc = (1.0 - math.cos(th)) / (th * th)
    K = (0.0, -w[2], w[1], w[2], 0.0, -w[0], -w[1], w[0], 0.0)
    KK = _mm(K, K)
    return (
        1.0 + A * K[0] + Bc * KK[0], 0.0 + A * K[1] + Bc * KK[1], 0.0 + A * K[2] + Bc * KK[2],
        0.0 + A * K[3] + Bc * KK[3], 1.0 + A * K[4] + Bc * KK[4], 0.0 + A * K[5] + Bc * KK[5],
        0.0 + A * K[6] + Bc * KK[6], 0.0 + A * K[7] + Bc * KK[7], 1.0 + A * K[8] + Bc * KK[8],
    )  # fmt: skip


@kernel
def _pad(a):  # type: ignore[no-untyped-def]
    return (a[0], a[1], a[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@kernel
def _reference(rc, rp, given, t, mc, small):  # type: ignore[no-untyped-def]
    """The reference sample ``(p, xi_p, a_p)`` at ``t`` (``reference.py``)."""
    if rc == REF_CONSTANT:
        return _point(rp, 0, mc), _Z3, _Z3
    if rc == REF_SINES:
        x, dx, ddx, k = _signal(rp, 0, t)
        y, dy, ddy, k = _signal(rp, k, t)
        z, dz, ddz, k = _signal(rp, k, t)
        return (x, y, z, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), (dx, dy, dz), (ddx, ddy, ddz)
    if rc == REF_SPHERICAL:
        a, da, dda, k = _signal(rp, 0, t)
        b, db, ddb, k = _signal(rp, k, t)
        R0 = _mat(rp, k)
        sa, ca, sb, cb = math.sin(a), math.cos(a), math.sin(b), math.cos(b)
        u = (sa * cb, sa * sb, ca)
        u_a = (ca * cb, ca * sb, -sa)
        u_b = (-sa * sb, sa * cb, 0.0)
        u_ab = (-ca * sb, ca * cb, 0.0)
        u_bb = (-sa * cb, -sa * sb, 0.0)
        v = _add(_scale(da, u_a), _scale(db, u_b))
        acc = _add(
            _add(
                _sub(_add(_scale(dda, u_a), _scale(ddb, u_b)), _scale(da**2, u)),
                _scale(2 * da * db, u_ab),
            ),
            _scale(db**2, u_bb),
        )
        return _pad(_mv(R0, u)), _mv(R0, v), _mv(R0, acc)
    if rc == REF_ZYX:
        y, dy, ddy, k = _signal(rp, 0, t)
        p, dp, ddp, k = _signal(rp, k, t)
        r, dr, ddr, k = _signal(rp, k, t)
        R0 = _mat(rp, k)
        R = _mm(
            _mm(_mm(R0, _rot(2, math.cos(y), math.sin(y))), _rot(1, math.cos(p), math.sin(p))),
            _rot(0, math.cos(r), math.sin(r)),
        )
        sp_, cp, sr_, cr = math.sin(p), math.cos(p), math.sin(r), math.cos(r)
        W = (dr - dy * sp_, dp * cr + dy * sr_ * cp, -dp * sr_ + dy * cr * cp)
        dW = (
            ddr - ddy * sp_ - dy * dp * cp,
            ddp * cr - dp * dr * sr_ + ddy * sr_ * cp + dy * (dr * cr * cp - dp * sr_ * sp_),
            -ddp * sr_ - dp * dr * cr + ddy * cr * cp - dy * (dr * sr_ * cp + dp * cr * sp_),
        )
        return R, W, dW
    if rc == REF_SPIN:
        R0 = _mat(rp, 0)
        om = _vec(rp, 9)
        return _mm(R0, _exp_so3(_scale(t, om), small)), om, _Z3
    return _point(given, 0, mc), _vec(given, 9), _vec(given, 12)


reference_kernel = _reference
"""Public name of the compiled reference sample ``(rc, rp, given, t, mc, small) -> (p, xi_p,
a_p)`` (what :meth:`geocbf_spec.fast.FastStep.reference_sample` calls)."""


# ---------------------------------------------------------------------- shapes (MATH.md 8)
@kernel
def _dot9(a, b):  # type: ignore[no-untyped-def]
    """The Frobenius product of two 9-tuples (R3/S2 points pad with zeros)."""
    s = 0.0
    for k in range(9):
        s += a[k] * b[k]
    return s


@kernel
def _hat(w):  # type: ignore[no-untyped-def]
    return (0.0, -w[2], w[1], w[2], 0.0, -w[0], -w[1], w[0], 0.0)


@kernel
def _ambient_velocity(mc, q, xi):  # type: ignore[no-untyped-def]
    """``qd`` (``Manifold.ambient_velocity``): ``xi`` on R3/S2, ``R hat(W)`` on SO3."""
    if mc == SO3:
        return _mm(q, _hat(xi))
    return _pad(xi)


@kernel
def _ambient_drift(mc, q, xi, a0):  # type: ignore[no-untyped-def]
    """The u-free ambient acceleration: ``a0`` on R3/S2, ``R (hat(W)^2 + hat(a0))`` on SO3."""
    if mc == SO3:
        K = _hat(xi)
        KK = _mm(K, K)
        H = _hat(a0)
        S = (KK[0] + H[0], KK[1] + H[1], KK[2] + H[2], KK[3] + H[3], KK[4] + H[4],
             KK[5] + H[5], KK[6] + H[6], KK[7] + H[7], KK[8] + H[8])  # fmt: skip
        return _mm(q, S)
    return _pad(a0)


@kernel
def _covector(mc, q, G):  # type: ignore[no-untyped-def]
    """``c`` with ``<G, qd> = c . xi`` (``Manifold.covector``): ``2 vee(R^T G)`` on SO3."""
    if mc == SO3:
        A = _tm(q, G)
        return (A[7] - A[5], A[2] - A[6], A[3] - A[1])
    return (G[0], G[1], G[2])


@kernel
def _outer(s, r, b):  # type: ignore[no-untyped-def]
    """``s r b^T`` as a row-major 9-tuple."""
    return (s * r[0] * b[0], s * r[0] * b[1], s * r[0] * b[2],
            s * r[1] * b[0], s * r[1] * b[1], s * r[1] * b[2],
            s * r[2] * b[0], s * r[2] * b[1], s * r[2] * b[2])  # fmt: skip


@kernel(inline="always")  # inlined into the row loop: ~25 ns less per row
def _ambient(code, par, given, t, q, qd, small):  # type: ignore[no-untyped-def]
    """``g, g_t, g_tt, G, G_t, Hess g[qd, qd]`` of one ambient shape (``AmbientShape.ambient``
    and ``hessian`` of ``shapes/euclid.py``, ``shapes/pointing.py``); ``G``, ``G_t`` 9-tuples."""
    Z9 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if code == SH_HALFSPACE:
        n = _vec(par, 0)
        g = par[3] - _dot(q, n)
        return g, 0.0, 0.0, _pad(_scale(-1.0, n)), Z9, 0.0
    if code == SH_ELLIPSOID:
        s = par[0]
        A = _mat(par, 4)
        d = _sub(q, _vec(par, 1))
        Ad = _mv(A, d)
        g = 0.5 * s * (1.0 - _dot(d, Ad))
        return g, 0.0, 0.0, _pad(_scale(-s, Ad)), Z9, -s * _dot(qd, _mv(A, qd))
    if code == SH_CYLINDER:
        s, r = par[0], par[1]
        P = _mat(par, 5)
        d = _mv(P, _sub(q, _vec(par, 2)))
        w = _mv(P, qd)
        g = 0.5 * s * (r * r - _dot(d, d))
        return g, 0.0, 0.0, _pad(_scale(-s, d)), Z9, -s * _dot(w, w)
    # SH_POINTING
    s, cth = par[0], par[1]
    b = _vec(par, 2)
    rc = int(par[POINTING_REF])
    if rc == REF_NONE:
        r, rd, rdd = _vec(par, 5), _Z3, _Z3
    else:
        # an int64 manifold code, as in the step's own call: one compiled _reference
        p, rd, rdd = _reference(rc, par[POINTING_REF + 1 :], given, t, np.int64(S2), small)
        r = (p[0], p[1], p[2])
    Rb = _mv(q, b)
    g = s * (_dot(r, Rb) - cth)
    return g, s * _dot(rd, Rb), s * _dot(rdd, Rb), _outer(s, r, b), _outer(s, rd, b), 0.0


# ---------------------------------------------------------------------- the step
@kernel
def step_kernel(t, q_in, v_in, out, ip, mp, rp, given, sc, spar, cpar, gp, A, b, f):  # type: ignore[no-untyped-def]
    """Rows, QP data and the scaled canonical QP of one state, written in place.

    Parameters
    ----------
    t, q_in, v_in
        Time, configuration (3 or 9 entries) and velocity.
    out
        Rows buffer (``OUT_*`` layout).
    ip, gp
        Integer / float configuration (``IP_*``, ``GP_*`` layouts).
    mp, rp, given
        Manifold parameters, reference parameters, a given reference sample (``REF_GIVEN``).
    sc, spar, cpar
        ``(l,)`` shape codes (``SH_*``), ``(l, w)`` shape parameter rows (layouts at ``SH_*``)
        and ``(l, 2)`` ``(gamma, mu)``, in the user's constraint order.
    A, b, f
        The workspace's canonical arrays (``compiler.qp.QPWorkspace``), overwritten.

    Returns
    -------
    int
        ``OK``, or why the caller must take the reference path.
    """
    mc = ip[IP_MANIFOLD]
    return step_body(mc, False, t, q_in, v_in, out, ip, mp, rp, given, sc, spar, cpar, gp, A, b, f)


@kernel(inline="always")
def step_body(mc, fields, t, q_in, v_in, out, ip, mp, rp, given, sc, spar, cpar, gp, A, b, f):  # type: ignore[no-untyped-def]
    """The body of :func:`step_kernel` (its one source), the manifold code ``mc`` an argument.

    ``step_kernel`` passes ``ip[IP_MANIFOLD]`` and ``fields=False``. The rows batch
    (``fast/rows_batch.py``) passes constants: ``mc`` in each of its three state loops, one per
    manifold, and ``fields=True``: write the ``Rows`` fields only (not ``c``, ``v_ref``, ``d``)
    and return ``OK`` after them, whatever ``ip[IP_KIND]``. Inlined there, every ``if mc ==`` of
    the primitives folds at compile time (the same operations on the same floats: the same
    bits), the arithmetic of the other slots is dead code, and a state of the batch runs only
    its manifold's rows.
    """
    l = ip[IP_L]
    q = _point(q_in, 0, mc)
    xi = (v_in[0], v_in[1], v_in[2])
    if ip[IP_CHECK] != 0 and not (_residual(mc, q, xi) <= gp[GP_STATE_TOL]):
        return BAD_STATE
    p, xi_p, a_p = _reference(ip[IP_REFERENCE], rp, given, t, mc, gp[GP_SMALL_ANGLE])
    a0 = _drift(mc, mp, q, xi)
    B, Bp, M, Mi = _input(mc, mp, q)

    # CLF rows (rows.clf_rows)
    alpha, eps, eta = gp[GP_ALPHA], gp[GP_EPS], gp[GP_ETA]
    psi = _psi(mc, mp, q, p)
    e_q = _error(mc, mp, q, p)
    e_v = _sub(xi, _transport(mc, mp, q, p, xi_p))
    Tdot = _transport_rate(mc, mp, q, xi, p, xi_p, a_p)
    edot = _error_rate(mc, mp, q, xi, p, xi_p)
    Mev = _mv(M, e_v)
    w = _add(Mev, _scale(eps, e_q))
    V = alpha * psi + 0.5 * _dot(e_v, Mev) + eps * _dot(e_q, e_v)
    psi0 = _mtv(B, w)
    psi1 = alpha * _dot(e_q, e_v) + _dot(w, _sub(a0, Tdot)) + eps * _dot(edot, e_v)
    u_ff = _mv(Bp, _sub(Tdot, a0))
    c = _dot(psi0, u_ff) + psi1 + eta * V
    # PD feedback (rows.pd_feedback): the safety filter's target
    kp, kd = gp[GP_KP], gp[GP_KD]
    acc = _sub(_scale(-1.0, _mv(Mi, _scale(kp, e_q))), _scale(kd, e_v))
    v_ref = _mv(Bp, acc)

    out[OUT_V] = V
    out[OUT_PSI] = psi
    out[OUT_PSI1] = psi1
    for k in range(3):
        out[OUT_PSI0 + k] = psi0[k]
        out[OUT_UFF + k] = u_ff[k]
        out[OUT_EQ + k] = e_q[k]
        out[OUT_EV + k] = e_v[k]
    if not fields:
        out[OUT_C] = c
        for k in range(3):
            out[OUT_VREF + k] = v_ref[k]

    # CBF rows (rows.cbf_rows: each shape's rows) and d_i = phi0_i.u_ff + phi1_i + mu_i h_i^3
    og, oh, op1, op0, od = OUT_G, OUT_G + l, OUT_G + 2 * l, OUT_G + 3 * l, OUT_G + 6 * l
    small = gp[GP_SMALL_ANGLE]
    qd = _ambient_velocity(mc, q, xi)  # the general form's ambient velocity and drift (u-free)
    qdd = _ambient_drift(mc, q, xi, a0)
    for i in range(l):  # each shape's rows: cbf_row (one copy, shared with the verify chunk)
        g, h, phi0, phi1 = cbf_row(
            sc[i], spar[i], cpar[i, 0], mc, mp, q, xi, a0, B, qd, qdd, t, given, small
        )
        out[og + i] = g
        out[oh + i] = h
        out[op1 + i] = phi1
        for k in range(3):
            out[op0 + 3 * i + k] = phi0[k]
        if not fields:
            out[od + i] = _dot(phi0, u_ff) + phi1 + cpar[i, 1] * h**3

    if fields:  # the Rows fields only (fast/rows_batch.py)
        return OK
    kind = ip[IP_KIND]
    if kind == KIND_ROWS:  # rows only (rows_batch.rows_one, product leaves): no law, no QP
        return OK
    if kind >= KIND_PD:
        return _closed_form(kind, psi0, c, v_ref, u_ff, ip, gp, out)

    # Canonical scaled QP (compiler.qp.QPWorkspace.load)
    mb = 6 if ip[IP_BOUNDS] != 0 else 0
    if mb:
        for k in range(3):
            b[k] = gp[GP_UPPER + k] - u_ff[k]
            b[3 + k] = -(gp[GP_LOWER + k] - u_ff[k])
    i_cbf = mb
    if kind == KIND_SAFETY_FILTER:
        for k in range(3):
            f[k] = (
                gp[GP_NEG_H + 3 * k] * v_ref[0]
                + gp[GP_NEG_H + 3 * k + 1] * v_ref[1]
                + gp[GP_NEG_H + 3 * k + 2] * v_ref[2]
            )
    else:
        inv = 1.0 / math.sqrt(1.0 + psi0[0] * psi0[0] + psi0[1] * psi0[1] + psi0[2] * psi0[2])
        A[mb, 0] = psi0[0] * inv
        A[mb, 1] = psi0[1] * inv
        A[mb, 2] = psi0[2] * inv
        A[mb, 3] = -inv
        b[mb] = -c * inv
        i_cbf = mb + 1
    if kind != KIND_CLF_QP:
        tol = gp[GP_DEGENERATE]
        for i in range(l):
            x0, x1, x2 = out[op0 + 3 * i], out[op0 + 3 * i + 1], out[op0 + 3 * i + 2]
            nrm = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
            if not nrm >= tol:
                return DEGENERATE_ROW
            b[i_cbf + i] = out[od + i] / nrm
            A[i_cbf + i, 0] = x0 / -nrm
            A[i_cbf + i, 1] = x1 / -nrm
            A[i_cbf + i, 2] = x2 / -nrm
    # finite data, rhs below daqp's "no bound" (QPWorkspace.data_finite)
    for r in range(A.shape[0]):
        if not abs(b[r]) < 1e30:
            return NOT_FINITE
        for k in range(A.shape[1]):
            if not math.isfinite(A[r, k]):
                return NOT_FINITE
    for k in range(f.shape[0]):
        if not math.isfinite(f[k]):
            return NOT_FINITE
    for k in range(OUT_FB):  # the slots a QP step wrote (OUT_FB.. are the closed forms')
        if not math.isfinite(out[k]):
            return NOT_FINITE
    return OK


@njit(cache=True)  # not @kernel: allocates
def accel_kernel(q_in, v_in, u, ip, mp):  # type: ignore[no-untyped-def]
    """``a0(q, v) + B(q) u``: the closed-loop acceleration the simulator integrates."""
    mc = ip[IP_MANIFOLD]
    q = _point(q_in, 0, mc)
    xi = (v_in[0], v_in[1], v_in[2])
    a = accel(mc, mp, q, xi, (u[0], u[1], u[2]))
    out = np.empty(3)
    out[0], out[1], out[2] = a
    return out


@kernel
def accel(mc, mp, q, xi, u):  # type: ignore[no-untyped-def]
    """``a0(q, xi) + B(q) u`` as a 3-tuple (``accel_kernel``, the simulator's stages)."""
    return _add(_drift(mc, mp, q, xi), _mv(_input(mc, mp, q)[0], u))


mat9, dot3, add3, scale3 = _mat, _dot, _add, _scale
"""Public names of the tuple helpers the compiled loops (``simloop``) use: a 9-tuple read from
an array, the dot product, sum and scaling of 3-tuples."""


# ---------------------------------------------------------------------- closed-loop flow
# The structure-preserving flow form ``(x, y)`` the simulator integrates (MATH.md section 5;
# ``Manifold.to_flow`` ... ``flow_dexpinv``, ``integrate.rk4_step``): ``x`` a point (9-tuple,
# ``_point`` layout), ``y`` a 3-tuple; an ``x`` increment is a 9-tuple (on SO3 with the
# Lie-group flow, its first three entries are the body-frame increment theta).
MP_LIE_FLOW = 21
"""Index in SO3's ``mp`` of its ``lie_group_flow`` flag (1.0: RKMK4, 0.0: nine-entry RK4)."""


@kernel
def lie_flow(mc, mp):  # type: ignore[no-untyped-def]
    return mc == SO3 and mp[MP_LIE_FLOW] != 0.0


@kernel
def from_flow(mc, x, y):  # type: ignore[no-untyped-def]
    """``(q, xi)`` of a flow state (``Manifold.from_flow``): S2 carries ``w = q x v``."""
    if mc == S2:
        return x, _cross(y, x)
    return x, y


@kernel
def flow(mc, lie, x, y, a):  # type: ignore[no-untyped-def]
    """``(dx, dy)`` of the flow form under the acceleration ``a`` (``Manifold.flow``)."""
    if mc == S2:
        return _pad(_cross(y, x)), _cross(x, a)
    if mc == SO3 and not lie:
        return _mm(x, _hat(y)), a
    return _pad(y), a


@kernel
def flow_update(lie, x, dx, small):  # type: ignore[no-untyped-def]
    """``x`` moved by ``dx`` (``Manifold.flow_update``): ``x exp(hat(theta))`` on the group."""
    if lie:
        return _mm(x, _exp_so3(dx, small))
    return (x[0] + dx[0], x[1] + dx[1], x[2] + dx[2], x[3] + dx[3], x[4] + dx[4],
            x[5] + dx[5], x[6] + dx[6], x[7] + dx[7], x[8] + dx[8])  # fmt: skip


@kernel
def flow_dexpinv(lie, th, k):  # type: ignore[no-untyped-def]
    """``Manifold.flow_dexpinv``: the RKMK correction on the group, else the identity."""
    if not lie:
        return k
    tk = _cross(th, k)
    c = _cross(th, tk)
    return _pad((k[0] + 0.5 * tk[0] + c[0] / 12.0, k[1] + 0.5 * tk[1] + c[1] / 12.0,
                 k[2] + 0.5 * tk[2] + c[2] / 12.0))  # fmt: skip


@kernel
def scale9(s, a):  # type: ignore[no-untyped-def]
    return (s * a[0], s * a[1], s * a[2], s * a[3], s * a[4], s * a[5], s * a[6], s * a[7],
            s * a[8])  # fmt: skip


@kernel
def flow_residual(mc, x, y):  # type: ignore[no-untyped-def]
    """``Manifold.flow_residual`` where the flow state is finite (inf where it is not): on S2
    ``max(||x| - 1|, |x.w|)`` is ``_residual`` with ``w`` for ``xi``; on SO3 ``y`` does not
    enter (the simulator stops on a non-finite state before it reads this)."""
    if mc == SO3:
        return _residual(mc, x, _Z3)
    return _residual(mc, x, y)


@kernel
def _closed_form(kind, psi0, c, v_ref, u_ff, ip, gp, out):  # type: ignore[no-untyped-def]
    """geometric_pd / clf_min_norm with the bounds clipping (``Controller.closed_form``)."""
    if kind == KIND_PD:
        fb = v_ref
        feasible = True
    else:  # controller.min_norm_feedback
        Hp = _mv(_mat(gp, GP_H_INV), psi0)
        qn = _dot(psi0, Hp)
        finite = math.isfinite(qn) and math.isfinite(c)
        regular = qn > gp[GP_CLF_DEGENERATE]
        if finite and regular and c > 0.0:
            fb = _scale(-c / qn, Hp)
        else:
            fb = _Z3
        feasible = finite and (regular or c <= 0.0)
    saturated = False
    if ip[IP_BOUNDS] != 0:
        u = _add(u_ff, fb)
        lo, hi = _vec(gp, GP_LOWER), _vec(gp, GP_UPPER)
        cl = (
            min(max(u[0], lo[0]), hi[0]),
            min(max(u[1], lo[1]), hi[1]),
            min(max(u[2], lo[2]), hi[2]),
        )
        saturated = cl[0] != u[0] or cl[1] != u[1] or cl[2] != u[2]
        if saturated:
            fb = _sub(cl, u_ff)
    for k in range(3):
        if not math.isfinite(fb[k]):
            return NOT_FINITE
        out[OUT_FB + k] = fb[k]
    out[OUT_FEASIBLE] = 1.0 if feasible else 0.0
    out[OUT_SATURATED] = 1.0 if saturated else 0.0
    out[OUT_DELTA] = 0.0
    out[OUT_STATUS] = 0.0
    for k in range(3):
        out[OUT_U + k] = u_ff[k] + fb[k]
    for k in range(OUT_G):
        if not math.isfinite(out[k]):
            return NOT_FINITE
    return OK


@njit(cache=True)  # not @kernel: allocates
def accept_kernel(z, mu, P, A, b, f, ap, active):  # type: ignore[no-untyped-def]
    """The acceptance test of ``QPWorkspace.check`` on a solver's ``(z, mu)``; fills ``active``.

    ``ap`` holds ``AP_*``: safety-filter flag, ``lam_max(P)``, first CBF row, number of CBF
    rows, ``-active`` tolerance, residual and KKT tolerances. Returns True iff the recomputed
    primal residual is ``<= res_tol`` and the relative KKT residual ``<= kkt_tol`` (NaN anywhere
    fails).
    """
    return accept_into(z, mu, P, A, b, f, ap, active, np.empty(z.shape[0]))


@kernel
def accept_into(z, mu, P, A, b, f, ap, active, g):  # type: ignore[no-untyped-def]
    """:func:`accept_kernel` with the gradient's scratch ``g`` (``z.shape[0]`` entries or
    more) given: the compiled step passes one of its own instead of allocating one."""
    sf = ap[AP_SF] != 0.0
    lam_max = ap[AP_LAM_MAX]
    i_cbf = int(ap[AP_I_CBF])
    l = int(ap[AP_L])
    neg_active = ap[AP_NEG_ACTIVE]
    res_tol = ap[AP_RES_TOL]
    kkt_tol = ap[AP_KKT_TOL]
    n = z.shape[0]
    m = A.shape[0]
    if mu.shape[0] != m or g.shape[0] < n:
        return False
    zPz = 0.0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += P[i, j] * z[j]
        g[i] = s
        zPz += z[i] * s
    residual = 0.0
    gap = 0.0
    dual = 0.0
    for r in range(m):
        w = 0.0
        for j in range(n):
            w += A[r, j] * z[j]
        viol = w - b[r]
        if not math.isfinite(viol):
            return False
        if viol > residual:
            residual = viol
        gap += mu[r] * viol
        if -mu[r] > dual:
            dual = -mu[r]
        if mu[r] != 0.0:  # an inactive row adds +-0 to g: skipped (g's sign of zero is squared)
            for j in range(n):
                g[j] += A[r, j] * mu[r]
        if r >= i_cbf and r < i_cbf + l:
            active[r - i_cbf] = viol >= neg_active
    if sf:
        for j in range(n):
            g[j] += f[j]
    gscale = 1.0 + math.sqrt(lam_max * abs(zPz))
    gg = 0.0
    for j in range(n):
        gg += g[j] * g[j]
    stat = math.sqrt(gg) / gscale
    gap = abs(gap) / (1.0 + abs(zPz))
    dual = dual / gscale
    kkt = max(stat, max(gap, dual))
    if not math.isfinite(kkt + residual):
        return False
    return residual <= res_tol and kkt <= kkt_tol


# ---------------------------------------------------------------------- for the product step
vec3, sub3, mtv3, point9, drift3, input_blocks = _vec, _sub, _mtv, _point, _drift, _input
"""Public names of the primitives the compiled product step (``fast/product.py``) reads per
body: a 3-tuple read from an array, difference and ``M^T x`` of 3-tuples, a point read in the
``_point`` layout, the drift ``a0`` and the input blocks ``(B, B^+, M, M^-1)``."""


# ---------------------------------------------------------------------- rows only (verify)
@kernel
def rows_frame(mc, mp, q, xi):  # type: ignore[no-untyped-def]
    """``(a0, B, M, qd, qdd)`` of a state ``q`` (``_point`` layout), ``xi`` (3-tuples): what
    :func:`cbf_row` and :func:`clf_psi0` read (as in :func:`step_kernel`)."""
    a0 = _drift(mc, mp, q, xi)
    B, _Bp, M, _Mi = _input(mc, mp, q)
    return a0, B, M, _ambient_velocity(mc, q, xi), _ambient_drift(mc, q, xi, a0)


@kernel(inline="always")
def cbf_row(code, par, gam, mc, mp, q, xi, a0, B, qd, qdd, t, given, small):  # type: ignore[no-untyped-def]
    """``(g, h, phi0, phi1)`` of one constraint row (shape code ``code``, parameter row ``par``,
    ``gamma``): each shape's rows (rows.cbf_rows), the one compiled copy, called by
    :func:`step_kernel`'s CBF loop and by the rows-only verify chunk (``fast/verify_chunk.py``);
    inlined into both (no call per row)."""
    if code == SH_BALL:
        ci = _point(par, 2, mc)
        s = par[0]
        e = _error(mc, mp, q, ci)
        ed = _error_rate(mc, mp, q, xi, ci, _Z3)
        g = s * (par[1] - _psi(mc, mp, q, ci))
        dg = _scale(-s, e)
        dgxi = _dot(dg, xi)
        h = gam * g + dgxi
        phi0 = _mtv(B, dg)
        phi1 = gam * dgxi - s * (_dot(ed, xi) + _dot(e, a0))
    elif code == SH_BALL_MOVING:
        s = par[0]
        pc, xc, ac = _reference(int(par[BALL_REF]), par[BALL_REF + 1 :], given, t, mc, small)
        e = _error(mc, mp, q, pc)
        w = _sub(xi, _transport(mc, mp, q, pc, xc))
        ed = _error_rate(mc, mp, q, xi, pc, xc)
        Td = _transport_rate(mc, mp, q, xi, pc, xc, ac)
        g = s * (par[1] - _psi(mc, mp, q, pc))
        gdot = -s * _dot(e, w)
        h = gam * g + gdot
        phi0 = _mtv(B, _scale(-s, e))
        phi1 = gam * gdot - s * (_dot(ed, w) + _dot(e, _sub(a0, Td)))
    elif code == SH_SPEED:
        g = par[0] * par[0] - _dot(xi, xi)
        h = g
        phi0 = _scale(-2.0, _mtv(B, xi))
        phi1 = -2.0 * _dot(xi, a0)
    else:
        g, g_t, g_tt, G, G_t, hs = _ambient(code, par, given, t, q, qd, small)
        gdot = g_t + _dot9(G, qd)
        h = gam * g + gdot
        phi0 = _mtv(B, _covector(mc, q, G))
        phi1 = gam * gdot + g_tt + 2.0 * _dot9(G_t, qd) + hs + _dot9(G, qdd)
    return g, h, phi0, phi1


@kernel
def clf_psi0(mc, mp, q, xi, B, M, p, xi_p, eps):  # type: ignore[no-untyped-def]
    """``psi0 = B^T (M e_v + eps e_q)`` at the reference sample ``(p, xi_p)`` (the CLF row's
    input coefficients, as in :func:`step_kernel`)."""
    e_q = _error(mc, mp, q, p)
    e_v = _sub(xi, _transport(mc, mp, q, p, xi_p))
    return _mtv(B, _add(_mv(M, e_v), _scale(eps, e_q)))
