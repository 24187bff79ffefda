"""The compiled rows of N states: every :class:`~geocbf_spec.rows.Rows` field, no QP solved.

:func:`rows_many` is one compiled call over N states (and N times, or one). Its state loop runs
the body of the step's kernel, :func:`.kernels.step_body` (what :func:`.kernels.step_kernel`
runs), in its rows-only mode (``fields=True``): the body writes every row field into its buffer
exactly as the control step does, then returns before ``c``, the PD target, the ``d`` column,
the law and the QP data. So this loop is built from the kernel, not from the pieces
(``rows_frame``, ``cbf_row``, ``clf_psi0``), because the pieces cover only the CBF rows and
``psi0``. The CLF rows (``V``, ``psi1``, ``u_ff``, ``e_q``, ``e_v``, ``psi``) are written once,
inside the kernel's body, and a loop over the pieces would have to write them a second time.
The rows of a batch therefore come from the same compiled source as the step's rows (and the
CBF rows from ``cbf_row``, the copy the verify chunk inlines too).

There is one loop per manifold (:data:`ROWS_MANY`), each with its manifold code a constant:
the body is inlined there, so every ``if mc == ...`` of the manifold primitives folds when it
is compiled, and only the manifold in use is compiled. Same operations on the same floats:
the rows are those of ``step_kernel`` bit for bit (``tests/test_rows_batch.py`` checks it).
Around the kernel, per state, only a copy into the field arrays (views of one buffer, one
allocation) and a running sum of what is copied (the finiteness test; each entry is looked at
only where the sum is not finite). A batch at one time computes its reference sample once, by
the same compiled ``reference_kernel``, and passes it in as a given sample.
:func:`rows_one` is the same for one state (``Controller.evaluate``), through ``step_kernel``.

What it concludes: a state whose row fields are all finite. Anything else (non-finite input,
an overflow) gets the code :data:`MISS`, and the caller evaluates those states with the numpy
:func:`~geocbf_spec.rows.evaluate_rows`, which then gives its own NaN and inf patterns. A
point of D is concluded: the rows there are finite values of the same formulas, and the
degeneracy of a row matters only to the QP's row scaling, which is not done here. The states
are not checked against the manifold (the callers validate first, as ``evaluate`` does).

Under ``NUMBA_DISABLE_JIT=1`` the same source runs as plain Python, state by state. Then
:data:`JIT` is False, and the bulk callers (verify's rows, the test strategies) keep numpy,
which is faster than an interpreted loop. ``evaluate_batch`` runs the interpreted loop, as
``step_batch`` does.
"""

from __future__ import annotations

import math
import weakref
from typing import Any

import numpy as np

from ..errors import UsageError
from ..rows import Reference, Rows
from ..tolerances import DEFAULT
from . import kernels as K
from . import manifold_params, motion_params, shape_rows
from .kernels import kernel

__all__ = ["JIT", "MISS", "RowsBatch", "for_controller", "rows_many", "rows_one"]

MISS = 1
"""Code of a state :func:`rows_many` does not conclude (some row field is not finite)."""


def _jit_enabled() -> bool:
    if not K.AVAILABLE:
        return False
    from numba import config

    return not getattr(config, "DISABLE_JIT", False)


JIT = _jit_enabled()
"""Whether :func:`rows_many` runs compiled here (numba present and its JIT not disabled)."""


@kernel
def rows_one(t, q, v, out, given, ip, mp, rp, sc, spar, cpar, gp, A, b, f):  # type: ignore[no-untyped-def]
    """The rows of one state into ``out`` (``kernels.OUT_*`` layout): ``step_kernel`` with the
    rows-only kind (``ip[IP_KIND] = KIND_ROWS``), then 0 where every ``Rows`` field is finite,
    else :data:`MISS`."""
    if K.step_kernel(t, q, v, out, ip, mp, rp, given, sc, spar, cpar, gp, A, b, f) != K.OK:
        return MISS
    return _finite_code(out, v.shape[0], ip[K.IP_L])


@kernel(inline="always")
def _rows_loop(  # type: ignore[no-untyped-def]
    mc, T, Q, V, G, codes, rV, rpsi0, rpsi1, ruff, rg, rh, rphi0, rphi1, req, rev, rpsi,
    ip, mp, rp, sc, spar, cpar, gp, A, b, f, out,
):  # fmt: skip
    """The state loop of :func:`rows_many` for the manifold code ``mc`` (a constant in each of
    :data:`ROWS_MANY`'s loops, so that the kernel inlined here folds its manifold branches)."""
    n = V.shape[1]
    one = G.shape[0] == 1
    l = ip[K.IP_L]
    og = K.OUT_G
    for i in range(Q.shape[0]):
        given = G[0] if one else G[i]
        code = K.step_body(mc, True, T[i], Q[i], V[i], out, ip, mp, rp, given, sc, spar,
                           cpar, gp, A, b, f)  # fmt: skip
        # the copy out, with a sum of what is copied: finite only where every entry is
        x0, x1, x2 = out[K.OUT_V], out[K.OUT_PSI1], out[K.OUT_PSI]
        rV[i] = x0
        rpsi1[i] = x1
        rpsi[i] = x2
        s0 = x0 + x1 + x2
        for k in range(n):
            y0, y1 = out[K.OUT_PSI0 + k], out[K.OUT_UFF + k]
            y2, y3 = out[K.OUT_EQ + k], out[K.OUT_EV + k]
            rpsi0[i, k] = y0
            ruff[i, k] = y1
            req[i, k] = y2
            rev[i, k] = y3
            s0 += (y0 + y1) + (y2 + y3)
        s1 = 0.0
        for j in range(l):
            z0, z1, z2 = out[og + j], out[og + l + j], out[og + 2 * l + j]
            rg[i, j] = z0
            rh[i, j] = z1
            rphi1[i, j] = z2
            s1 += z0 + z1 + z2
            for k in range(n):
                z = out[og + 3 * l + n * j + k]
                rphi0[i, j, k] = z
                s1 += z
        if code != K.OK:
            codes[i] = MISS
        elif math.isfinite(s0 + s1):
            codes[i] = 0
        else:  # some entry is not finite, or the sum overflowed: look at each
            codes[i] = _finite_code(out, n, l)


@kernel
def _finite_code(out, n, l):  # type: ignore[no-untyped-def]
    """0 where every ``Rows`` field in ``out`` is finite, else :data:`MISS`: V, psi, psi1,
    psi0, u_ff, e_q, e_v, then g, h, phi1 and phi0."""
    for k in range(K.OUT_VREF):
        if k != K.OUT_C and not math.isfinite(out[k]):
            return MISS
    for k in range(K.OUT_G, K.OUT_G + (3 + n) * l):
        if not math.isfinite(out[k]):
            return MISS
    return 0


@kernel
def rows_many_r3(  # type: ignore[no-untyped-def]
    T, Q, V, G, codes, rV, rpsi0, rpsi1, ruff, rg, rh, rphi0, rphi1, req, rev, rpsi,
    ip, mp, rp, sc, spar, cpar, gp, A, b, f, out,
):  # fmt: skip
    """:func:`rows_many` on R3."""
    _rows_loop(K.R3, T, Q, V, G, codes, rV, rpsi0, rpsi1, ruff, rg, rh, rphi0, rphi1, req, rev,
               rpsi, ip, mp, rp, sc, spar, cpar, gp, A, b, f, out)  # fmt: skip


@kernel
def rows_many_s2(  # type: ignore[no-untyped-def]
    T, Q, V, G, codes, rV, rpsi0, rpsi1, ruff, rg, rh, rphi0, rphi1, req, rev, rpsi,
    ip, mp, rp, sc, spar, cpar, gp, A, b, f, out,
):  # fmt: skip
    """:func:`rows_many` on S2."""
    _rows_loop(K.S2, T, Q, V, G, codes, rV, rpsi0, rpsi1, ruff, rg, rh, rphi0, rphi1, req, rev,
               rpsi, ip, mp, rp, sc, spar, cpar, gp, A, b, f, out)  # fmt: skip


@kernel
def rows_many_so3(  # type: ignore[no-untyped-def]
    T, Q, V, G, codes, rV, rpsi0, rpsi1, ruff, rg, rh, rphi0, rphi1, req, rev, rpsi,
    ip, mp, rp, sc, spar, cpar, gp, A, b, f, out,
):  # fmt: skip
    """:func:`rows_many` on SO3."""
    _rows_loop(K.SO3, T, Q, V, G, codes, rV, rpsi0, rpsi1, ruff, rg, rh, rphi0, rphi1, req,
               rev, rpsi, ip, mp, rp, sc, spar, cpar, gp, A, b, f, out)  # fmt: skip


ROWS_MANY = (rows_many_r3, rows_many_s2, rows_many_so3)
"""The compiled :func:`rows_many` of each manifold code (``kernels.R3, S2, SO3``)."""


def rows_many(  # type: ignore[no-untyped-def]
    T, Q, V, G, codes, rV, rpsi0, rpsi1, ruff, rg, rh, rphi0, rphi1, req, rev, rpsi,
    ip, mp, rp, sc, spar, cpar, gp, A, b, f, out,
):  # fmt: skip
    """The rows of state ``i`` at time ``T[i]`` into row ``i`` of the ``Rows`` field arrays
    ``rV (N,) .. rpsi (N,)`` (the kernel writes its buffer ``out``, ``kernels.OUT_*`` layout,
    which is copied out: the fields come out contiguous, with no (N, nout) buffer to copy).

    ``Q`` is ``(N, 3 or 9)`` and ``V`` ``(N, n)`` (C-contiguous), ``G`` the reference samples
    for a user-made reference (``REF_GIVEN``): one row for every state, or one per state.
    ``codes[i]`` is 0 where every row field is finite, else :data:`MISS`.

    One compiled call: that of :data:`ROWS_MANY` for ``ip[IP_MANIFOLD]``, whose state loop has
    the manifold code as a constant (only the manifold in use is compiled).
    """
    fn: Any = ROWS_MANY[int(ip[K.IP_MANIFOLD])]
    fn(T, Q, V, G, codes, rV, rpsi0, rpsi1, ruff, rg, rh, rphi0, rphi1, req, rev, rpsi,
       ip, mp, rp, sc, spar, cpar, gp, A, b, f, out)  # fmt: skip


class RowsBatch:
    """The packed arrays of :func:`rows_many` for one manifold, constraint set and CLF.

    Parameters
    ----------
    man, cs, clf
        A single-body manifold the kernels know (R3, S2, SO3) and a constraint set they
        compute (:func:`geocbf_spec.fast.fast_support`); see :meth:`build`.
    reference
        The reference trajectory of the CLF rows. A built-in family is evaluated in compiled
        code at each state's time; a user-made one is sampled in numpy (``reference(T)``) and
        passed in.
    fixed
        A reference sample used at every state instead (verify's CLF rows take the reference at
        ``t = 0`` while the CBF rows take each state's time).
    """

    def __init__(self, man: Any, cs: Any, clf: Any, reference: Any, fixed: Reference | None):
        mpar = manifold_params(man)
        packed = shape_rows(cs)
        if mpar is None or isinstance(packed, list):
            raise UsageError(
                "RowsBatch: expected a manifold and constraints the kernels compute (R3, S2, SO3; "
                "shapes with kernel parameters), got others; use RowsBatch.build, which returns "
                "None for them"
            )
        mc, mp = mpar
        self.mcode, self.mp = mc, mp
        self.reference = reference
        self.fixed = fixed
        self.l = l = cs.size
        self.input_dim = int(man.input_dim)
        fam = None if fixed is not None else motion_params(reference)
        if fam is None:  # a user-made reference (or a fixed sample): passed in per state
            rcode, rp = K.REF_GIVEN, np.zeros(12)
        else:
            rcode, rp = int(fam[0]), np.array(fam[1:], dtype=float)
        self.given = rcode == K.REF_GIVEN
        ip = np.zeros(K.IP_SIZE, dtype=np.int64)
        ip[K.IP_MANIFOLD] = mc
        ip[K.IP_REFERENCE] = rcode
        ip[K.IP_KIND] = K.KIND_ROWS
        ip[K.IP_L] = l
        gp = np.zeros(K.GP_SIZE)
        gp[K.GP_ALPHA], gp[K.GP_EPS], gp[K.GP_ETA] = clf.alpha, clf.eps, clf.eta
        gp[K.GP_SMALL_ANGLE] = DEFAULT.small_angle  # what lie.exp_so3 (the reference) uses
        cpar = np.zeros((l, 2))
        cpar[:, 0], cpar[:, 1] = cs.gamma, cs.mu
        sc, spar = packed
        self.args = (ip, mp, rp, sc, np.ascontiguousarray(spar), cpar, gp,
                     np.zeros((0, 4)), np.zeros(0), np.zeros(0))  # fmt: skip
        self.nout = K.out_size(l)
        ipg = ip.copy()
        ipg[K.IP_REFERENCE] = K.REF_GIVEN
        self._args_given = (ipg, *self.args[1:])
        self._given0 = self._sample(fixed) if fixed is not None else None

    @classmethod
    def build(
        cls, man: Any, cs: Any, clf: Any, reference: Any, fixed: Reference | None = None
    ) -> RowsBatch | None:
        """The batch for these objects, or None where the kernels do not apply (no numba, a
        manifold or shape they do not know: the caller keeps numpy)."""
        if not K.AVAILABLE or manifold_params(man) is None:
            return None
        if isinstance(shape_rows(cs), list):
            return None
        return cls(man, cs, clf, reference, fixed)

    @staticmethod
    def _sample(ref: Reference) -> np.ndarray:
        """One reference sample as a ``REF_GIVEN`` row (``p`` (3 or 9), ``xi``, ``a``)."""
        s = np.zeros((1, 15))
        p = np.asarray(ref.p, dtype=float).ravel()
        s[0, : p.size] = p
        s[0, 9:12] = ref.xi
        s[0, 12:15] = ref.a
        return s

    def _samples(self, T: np.ndarray, scalar: bool) -> np.ndarray:
        if self._given0 is not None:
            return self._given0
        if not self.given:
            return np.zeros((1, 15))
        if scalar:
            return self._sample(self.reference(float(T[0])))
        ref = self.reference(T)
        N = T.shape[0]
        s = np.zeros((N, 15))
        s[:, : int(np.prod(np.shape(ref.p)[1:]))] = np.asarray(ref.p, dtype=float).reshape(N, -1)
        s[:, 9:12] = ref.xi
        s[:, 12:15] = ref.a
        return s

    def fields(self, N: int) -> dict[str, np.ndarray]:
        """Empty ``Rows`` field arrays for ``N`` states: C-contiguous, disjoint views of one
        fresh buffer, one after the other.

        One allocation, because of first-touch page faults: with eleven arrays, glibc's malloc
        handed back fresh pages at each call (~55 ns a state at 1e5 states, Fig. 2), while one
        buffer of the same size is served from memory the previous call freed (under glibc's
        mmap threshold, at most 32 MB; a larger batch gets fresh pages either way)."""
        l, n = self.l, self.input_dim
        shapes = {"V": (), "psi0": (n,), "psi1": (), "u_ff": (n,), "g": (l,), "h": (l,),
                  "phi0": (l, n), "phi1": (l,), "e_q": (n,), "e_v": (n,), "psi": ()}  # fmt: skip
        sizes = [int(np.prod(s, dtype=np.int64)) for s in shapes.values()]
        buf = np.empty(N * sum(sizes))
        out, k = {}, 0
        for (name, shape), m in zip(shapes.items(), sizes, strict=True):
            out[name] = buf[k : k + N * m].reshape(N, *shape)
            k += N * m
        return out

    def _shared(self, t: float) -> np.ndarray:
        """The reference sample at ``t`` as a ``REF_GIVEN`` row, computed by the kernels' own
        ``reference_kernel`` (the numbers each state would compute, bit for bit)."""
        ip = self.args[0]
        ref: Any = K.reference_kernel
        p, xi, a = ref(int(ip[K.IP_REFERENCE]), self.args[2], np.zeros(15), t,
                       self.mcode, float(self.args[6][K.GP_SMALL_ANGLE]))  # fmt: skip
        s = np.zeros((1, 15))
        s[0, :9] = p
        s[0, 9:12] = xi
        s[0, 12:15] = a
        return s

    def run(self, t: Any, Q: np.ndarray, V: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """:func:`rows_many` at ``(t, Q[i], V[i])``: ``(fields, codes (N,))``, ``fields`` the
        batched :class:`Rows` fields (fresh arrays of ``evaluate_rows``'s shapes, views of one
        buffer: :meth:`fields`).

        ``t`` is one time or ``(N,)`` times; ``Q`` ``(N, *point_shape)`` and ``V`` ``(N, n)``
        real arrays (any layout; copied to the kernel's).
        """
        N = V.shape[0]
        scalar = np.ndim(t) == 0
        T = np.ascontiguousarray(np.broadcast_to(np.asarray(t, dtype=float), (N,)))
        Qf = np.ascontiguousarray(Q, dtype=float).reshape(N, -1)
        Vf = np.ascontiguousarray(V, dtype=float)
        args = self.args
        if scalar and self._given0 is None and not self.given:
            # one time for every state: the reference sample once, passed in as a given one
            G, args = self._shared(float(t)), self._args_given
        else:
            G = self._samples(T if not scalar else np.array([float(t)]), scalar)
        f = self.fields(N)
        codes = np.empty(N, dtype=np.uint8)
        many: Any = rows_many  # the fields and packed arrays in its order
        many(T, Qf, Vf, G, codes, *f.values(), *args, np.empty(self.nout))
        return f, codes

    def rows(self, t: Any, Q: np.ndarray, V: np.ndarray, fallback: Any) -> Rows:
        """The batched rows at ``(t, Q[i], V[i])``; the states :func:`rows_many` does not
        conclude are evaluated by ``fallback(idx) -> Rows`` (numpy, at those indices only)."""
        N = V.shape[0]
        if N == 0:
            return fallback(np.zeros(0, dtype=np.intp))
        fields, codes = self.run(t, Q, V)
        miss = np.flatnonzero(codes != 0)
        if miss.size:
            sub = fallback(miss)
            for name, a in fields.items():
                a[miss] = getattr(sub, name)
        return Rows(**fields)

    def rows_one(self, t: float, q: np.ndarray, v: np.ndarray) -> Rows | None:
        """The rows of one state (float64 arrays of the manifold's shapes; the shapes and types
        ``evaluate_rows`` gives, views of one fresh buffer), or None where :func:`rows_one`
        does not conclude it (the caller takes numpy)."""
        q = np.ascontiguousarray(q, dtype=float).reshape(-1)
        v = np.ascontiguousarray(v, dtype=float)
        given = self._samples(np.array([t]), True)[0]
        out = np.empty(self.nout)
        a = self.args
        kernel: Any = rows_one  # a numba dispatcher
        if kernel(t, q, v, out, given, *a) != 0:
            return None
        l, n, o = self.l, self.input_dim, K.OUT_G
        return Rows(
            V=out[K.OUT_V],
            psi0=out[K.OUT_PSI0 : K.OUT_PSI0 + n],
            psi1=out[K.OUT_PSI1],
            u_ff=out[K.OUT_UFF : K.OUT_UFF + n],
            g=out[o : o + l],
            h=out[o + l : o + 2 * l],
            phi0=out[o + 3 * l : o + (3 + n) * l].reshape(l, n),
            phi1=out[o + 2 * l : o + 3 * l],
            e_q=out[K.OUT_EQ : K.OUT_EQ + n],
            e_v=out[K.OUT_EV : K.OUT_EV + n],
            psi=out[K.OUT_PSI],
        )


_CACHE: weakref.WeakKeyDictionary[Any, RowsBatch | None] = weakref.WeakKeyDictionary()
"""One :class:`RowsBatch` (or None) per controller (controllers are immutable)."""


def for_controller(ctrl: Any) -> RowsBatch | None:
    """The compiled rows of a :class:`geocbf_spec.Controller` that has its compiled step
    (``fast_reason`` None) on a single body; None otherwise (products, ``compiled=False``, a
    manifold, shape or backend the compiled step does not take: numpy)."""
    try:
        return _CACHE[ctrl]
    except KeyError:
        pass
    rb = None
    if ctrl.fast_reason is None:
        rb = RowsBatch.build(ctrl.manifold, ctrl.constraints, ctrl.clf, ctrl.reference)
    _CACHE[ctrl] = rb
    return rb
