"""A small vectorised interval type that the production row code runs on unchanged.

:class:`Interval` holds two float64 arrays ``lo <= hi`` of one shape. It implements numpy's
``__array_ufunc__`` and ``__array_function__`` protocols for the operations the rows of
:mod:`geocbf_spec.rows` use (arithmetic, ``square``, ``sqrt``, ``sin``, ``cos``, integer
``power``, ``matmul``, ``vecdot``, ``matvec``, sums, stacking and reshaping), so
``rows.cbf_rows``, the shapes' ``rows`` and the manifold primitives evaluate *enclosures* when
given intervals: there is one copy of every formula.

Soundness (the rounding argument)
---------------------------------
Every operation returns an interval that contains the exact real result for every choice of reals
in the operands' intervals:

* ``+``, ``-``, ``*``, ``/`` are computed on the endpoints (the extreme values of a bilinear or
  monotone map are at the endpoints) in IEEE-754 binary64 with round-to-nearest. A correctly
  rounded result ``fl(x)`` is the float nearest to ``x``, so no float lies strictly between
  ``x`` and ``fl(x)``: ``x`` lies in ``[prev(fl(x)), next(fl(x))]``. One ``np.nextafter`` step
  outward on each endpoint (``lo`` towards ``-inf``, ``hi`` towards ``+inf``) therefore encloses
  the exact endpoint value -- whatever the binade, subnormals included.
* ``sqrt`` is correctly rounded by IEEE 754 (section 5.4.1; numpy calls the C ``sqrt`` or the
  SIMD ``sqrtpd``, both correctly rounded): one step would do; we take
  :data:`SQRT_ULPS` = 2 steps as a margin against a non-conforming platform.
* ``sin`` and ``cos`` are *not* correctly rounded in numpy: glibc documents at most 1-2 ulp and
  numpy's SIMD (SVML) float64 kernels at most 4 ulp for moderate arguments. Their endpoint values
  are widened by :data:`TRIG_ULPS` = 8 steps *and* by the absolute amount
  :data:`TRIG_ABS` = 8 * 2**-53, which is at least 8 ulp of any value in ``[-1, 1]`` (so the
  bound also holds where an implementation measures its error in ulps of the exact result, near
  zeros of sin and cos). Arguments beyond :data:`TRIG_MAX_ARG` (where argument reduction
  accuracy is not documented) give ``[-1, 1]``. Extrema are handled exactly: when an interval
  may contain a maximiser ``pi/2 + 2 k pi`` of sin (or ``2 k pi`` of cos) the upper end is 1,
  and likewise -1 for minimisers; the test "may contain" is made on the endpoints widened by
  ``TRIG_ABS (1 + |x|)`` (a critical point near an endpoint counts as inside: sound, not tight).
* Integer powers ``x**n`` use the monotone pieces (``|x|`` for even ``n``): the endpoint value is
  a product of ``n - 1`` roundings, each within one float step of its exact operand, hence within
  ``n`` steps; it is widened by ``n`` steps.
* ``0 * inf`` (an unbounded interval times an exact zero) is 0; a NaN endpoint becomes
  ``-inf``/``+inf``. A divisor interval that contains 0 gives ``[-inf, inf]``.
* Sums are evaluated one addition at a time (each rounded outward), never by numpy's pairwise
  reduction, whose error is not bounded by one step.

What is not supported raises ``TypeError`` (``__array__``, ``float()``, ``bool()`` and every
unlisted ufunc or array function refuse): a production path that would silently turn an
interval into floats fails loudly, and :mod:`.certify` then reports "not certifiable here".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.lib.mixins import NDArrayOperatorsMixin
from numpy.typing import NDArray

Array = NDArray[np.float64]

__all__ = [
    "SQRT_ULPS",
    "TRIG_ABS",
    "TRIG_MAX_ARG",
    "TRIG_ULPS",
    "Affine",
    "Dual",
    "Interval",
    "as_affine",
    "as_dual",
    "as_interval",
    "down",
    "mean_value",
    "seed_affine",
    "seed_dual",
    "up",
]

SQRT_ULPS = 2
"""Outward steps after ``sqrt`` (correctly rounded: 1 is enough; 2 as a margin)."""
TRIG_ULPS = 8
"""Outward steps after ``sin``/``cos`` (numpy documents at most 4 ulp)."""
TRIG_ABS = 8.0 * 2.0**-53
"""Absolute widening of ``sin``/``cos`` values (at least 8 ulp of any value in [-1, 1])."""
TRIG_MAX_ARG = 2.0**20
"""Beyond this ``|x|``, ``sin``/``cos`` enclose by ``[-1, 1]``."""


def down(x: Any, k: int = 1) -> Array:
    """``x`` moved ``k`` floats towards ``-inf`` (NaN becomes ``-inf``)."""
    x = np.asarray(x, dtype=float)
    for _ in range(k):
        x = np.nextafter(x, -np.inf)
    return np.where(np.isnan(x), -np.inf, x)


def up(x: Any, k: int = 1) -> Array:
    """``x`` moved ``k`` floats towards ``+inf`` (NaN becomes ``+inf``)."""
    x = np.asarray(x, dtype=float)
    for _ in range(k):
        x = np.nextafter(x, np.inf)
    return np.where(np.isnan(x), np.inf, x)


class Interval(NDArrayOperatorsMixin):
    """An array of closed intervals ``[lo, hi]`` (float64, any shape).

    Parameters
    ----------
    lo, hi
        Lower and upper ends (broadcast to one shape; ``hi`` defaults to ``lo``: exact points).
        ``lo <= hi`` is the caller's promise (checked only by :meth:`valid`).
    """

    __slots__ = ("hi", "lo")
    __array_priority__ = 1000.0

    lo: Array
    hi: Array

    def __init__(self, lo: Any, hi: Any = None) -> None:
        lo_a = np.asarray(lo, dtype=float)
        hi_a = lo_a if hi is None else np.asarray(hi, dtype=float)
        if lo_a.shape != hi_a.shape:
            lo_a, hi_a = np.broadcast_arrays(lo_a, hi_a)
        self.lo = lo_a
        self.hi = hi_a

    # ------------------------------------------------------------------ array-like surface
    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of the interval array."""
        return self.lo.shape

    @property
    def ndim(self) -> int:
        """Number of axes."""
        return self.lo.ndim

    @property
    def size(self) -> int:
        """Number of intervals."""
        return self.lo.size

    def __len__(self) -> int:
        return len(self.lo)

    def __repr__(self) -> str:
        return f"Interval(lo={self.lo!r}, hi={self.hi!r})"

    def __getitem__(self, key: Any) -> Interval:
        return Interval(self.lo[key], self.hi[key])

    def __array__(self, *args: Any, **kw: Any) -> Any:
        raise TypeError("an Interval cannot be converted to a float array (not certifiable)")

    def __float__(self) -> float:
        raise TypeError("an Interval has no float value (not certifiable)")

    def __bool__(self) -> bool:
        raise TypeError("an Interval has no truth value (a branch on it is not certifiable)")

    def __iter__(self) -> Any:
        return (self[i] for i in range(len(self)))

    def tolist(self) -> Any:
        raise TypeError("an Interval has no list of floats (not certifiable)")

    def reshape(self, *shape: Any) -> Interval:
        """Reshape both ends."""
        return Interval(self.lo.reshape(*shape), self.hi.reshape(*shape))

    def swapaxes(self, a: int, b: int) -> Interval:
        """Swap two axes of both ends."""
        return Interval(self.lo.swapaxes(a, b), self.hi.swapaxes(a, b))

    def transpose(self, *axes: Any) -> Interval:
        """Transpose both ends."""
        return Interval(self.lo.transpose(*axes), self.hi.transpose(*axes))

    @property
    def T(self) -> Interval:
        """Transpose."""
        return self.transpose()

    def copy(self) -> Interval:
        """Independent copy."""
        return Interval(self.lo.copy(), self.hi.copy())

    def sum(self, axis: Any = None, keepdims: bool = False) -> Interval:
        """Sum over ``axis`` (an int, a tuple or None), one outward-rounded addition at a time."""
        return _sum(self, axis, keepdims)

    @property
    def mid(self) -> Array:
        """Midpoints (floats; not an enclosure of anything)."""
        return 0.5 * self.lo + 0.5 * self.hi

    @property
    def width(self) -> Array:
        """``hi - lo`` (rounded up)."""
        return up(self.hi - self.lo)

    def contains(self, x: Any) -> NDArray[np.bool_]:
        """``lo <= x <= hi`` elementwise."""
        x = np.asarray(x, dtype=float)
        return (self.lo <= x) & (x <= self.hi)

    def valid(self) -> bool:
        """``lo <= hi`` everywhere (no NaN)."""
        return bool(np.all(self.lo <= self.hi))

    # ------------------------------------------------------------------ numpy protocols
    def __array_ufunc__(self, ufunc: Any, method: str, *inputs: Any, **kwargs: Any) -> Any:
        if method != "__call__" or kwargs.get("out") is not None:
            return NotImplemented
        if any(isinstance(x, Dual | Affine) for x in inputs):  # the Dual's rules apply
            return NotImplemented
        fn = _UFUNCS.get(ufunc)
        if fn is None:
            return NotImplemented
        extra = {k: v for k, v in kwargs.items() if k not in ("out",)}
        if extra:
            return NotImplemented
        return fn(*inputs)

    def __array_function__(self, func: Any, types: Any, args: Any, kwargs: Any) -> Any:
        if any(issubclass(t, Dual | Affine) for t in types):
            return NotImplemented
        fn = _FUNCTIONS.get(func)
        if fn is None:
            return NotImplemented
        return fn(*args, **kwargs)


def as_interval(x: Any) -> Interval:
    """``x`` as an :class:`Interval` (a float array becomes exact points)."""
    if isinstance(x, Interval):
        return x
    return Interval(np.asarray(x, dtype=float))


def _out(lo: Any, hi: Any, k: int = 1) -> Interval:
    return Interval(down(lo, k), up(hi, k))


# ------------------------------------------------------------------ arithmetic
def _add(a: Any, b: Any) -> Interval:
    x, y = as_interval(a), as_interval(b)
    return _out(x.lo + y.lo, x.hi + y.hi)


def _sub(a: Any, b: Any) -> Interval:
    x, y = as_interval(a), as_interval(b)
    return _out(x.lo - y.hi, x.hi - y.lo)


def _neg(a: Any) -> Interval:
    x = as_interval(a)
    return Interval(-x.hi, -x.lo)  # exact


def _pos(a: Any) -> Interval:
    return as_interval(a)


def _products(x: Interval, y: Interval) -> tuple[Array, Array]:
    with np.errstate(invalid="ignore", over="ignore"):
        p = [x.lo * y.lo, x.lo * y.hi, x.hi * y.lo, x.hi * y.hi]
    p = [np.where(np.isnan(v), 0.0, v) for v in p]  # 0 * inf = 0 (reals times 0)
    return np.minimum(np.minimum(p[0], p[1]), np.minimum(p[2], p[3])), np.maximum(
        np.maximum(p[0], p[1]), np.maximum(p[2], p[3])
    )


def _mul(a: Any, b: Any) -> Interval:
    x, y = as_interval(a), as_interval(b)
    lo, hi = _products(x, y)
    return _out(lo, hi)


def _div(a: Any, b: Any) -> Interval:
    x, y = as_interval(a), as_interval(b)
    zero = (y.lo <= 0.0) & (y.hi >= 0.0)
    ylo = np.where(zero, 1.0, y.lo)
    yhi = np.where(zero, 1.0, y.hi)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        q = [x.lo / ylo, x.lo / yhi, x.hi / ylo, x.hi / yhi]
    q = [np.where(np.isnan(v), 0.0, v) for v in q]  # inf / inf never occurs: y finite nonzero
    lo = np.minimum(np.minimum(q[0], q[1]), np.minimum(q[2], q[3]))
    hi = np.maximum(np.maximum(q[0], q[1]), np.maximum(q[2], q[3]))
    lo, hi = down(lo), up(hi)
    # a non-negative numerator over [0, y_hi]: the quotient is at least x_lo / y_hi (or 0)
    half = zero & (y.lo >= 0.0) & (x.lo >= 0.0)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        hlo = np.where(y.hi > 0.0, x.lo / np.where(y.hi > 0.0, y.hi, 1.0), 0.0)
    lo = np.where(half, np.maximum(down(hlo), 0.0), np.where(zero, -np.inf, lo))
    return Interval(lo, np.where(zero, np.inf, hi))


def _pow_points(x: Array, n: int) -> Array:
    out = np.ones_like(x)
    with np.errstate(over="ignore"):  # an overflow is +-inf: still an outward bound
        for _ in range(n):
            out = out * x
    return out


def _square(a: Any) -> Interval:
    return _ipow(as_interval(a), 2)


def _ipow(x: Interval, n: int) -> Interval:
    if n == 0:
        return Interval(np.ones(x.shape))
    if n == 1:
        return x
    if n % 2:  # odd: monotone increasing
        return _out(_pow_points(x.lo, n), _pow_points(x.hi, n), n)
    alo, ahi = np.abs(x.lo), np.abs(x.hi)
    has0 = (x.lo <= 0.0) & (x.hi >= 0.0)
    mn = np.where(has0, 0.0, np.minimum(alo, ahi))
    mx = np.maximum(alo, ahi)
    return Interval(np.maximum(down(_pow_points(mn, n), n), 0.0), up(_pow_points(mx, n), n))


def _power(a: Any, b: Any) -> Interval:
    if isinstance(b, Interval):
        raise TypeError("Interval ** Interval is not supported (not certifiable)")
    e = np.asarray(b)
    if e.ndim or not float(e).is_integer() or not 0 <= float(e) <= 64:
        raise TypeError(f"Interval ** {b!r}: only integer exponents 0..64 are supported")
    return _ipow(as_interval(a), int(e))


def _sqrt(a: Any) -> Interval:
    x = as_interval(a)
    empty = x.hi < 0.0
    lo = np.sqrt(np.maximum(x.lo, 0.0))
    hi = np.sqrt(np.maximum(x.hi, 0.0))
    lo = np.maximum(down(lo, SQRT_ULPS), 0.0)
    hi = up(hi, SQRT_ULPS)
    # the argument is never negative at a real point of the formulas that take a root; an
    # interval wholly below 0 has no real point: enclose by everything (never certifies)
    return Interval(np.where(empty, -np.inf, lo), np.where(empty, np.inf, hi))


def _may_contain(lo: Array, hi: Array, phase: float) -> NDArray[np.bool_]:
    """Some ``phase + 2 k pi`` may lie in ``[lo, hi]`` (conservative: widened endpoints)."""
    pad = TRIG_ABS * (1.0 + np.maximum(np.abs(lo), np.abs(hi))) * 64.0
    two_pi = 2.0 * math.pi
    k = np.ceil((lo - pad - phase) / two_pi)
    return phase + k * two_pi <= hi + pad


def _trig(a: Any, fn: Callable[[Array], Array], max_at: float, min_at: float) -> Interval:
    x = as_interval(a)
    lo, hi = x.lo, x.hi
    big = ~(np.isfinite(lo) & np.isfinite(hi)) | (np.maximum(np.abs(lo), np.abs(hi)) > TRIG_MAX_ARG)
    wide = big | (up(hi - lo) >= 2.0 * math.pi)
    los = np.where(wide, 0.0, lo)
    his = np.where(wide, 0.0, hi)
    f1, f2 = fn(los), fn(his)
    vlo = down(np.minimum(f1, f2) - TRIG_ABS, TRIG_ULPS)
    vhi = up(np.maximum(f1, f2) + TRIG_ABS, TRIG_ULPS)
    vhi = np.where(_may_contain(los, his, max_at), 1.0, vhi)
    vlo = np.where(_may_contain(los, his, min_at), -1.0, vlo)
    vlo = np.where(wide, -1.0, np.maximum(vlo, -1.0))
    vhi = np.where(wide, 1.0, np.minimum(vhi, 1.0))
    return Interval(vlo, vhi)


def _sin(a: Any) -> Interval:
    return _trig(a, np.sin, 0.5 * math.pi, -0.5 * math.pi)


def _cos(a: Any) -> Interval:
    return _trig(a, np.cos, 0.0, math.pi)


def _abs(a: Any) -> Interval:
    x = as_interval(a)
    has0 = (x.lo <= 0.0) & (x.hi >= 0.0)
    lo = np.where(has0, 0.0, np.minimum(np.abs(x.lo), np.abs(x.hi)))
    return Interval(lo, np.maximum(np.abs(x.lo), np.abs(x.hi)))  # exact


def _maximum(a: Any, b: Any) -> Interval:
    x, y = as_interval(a), as_interval(b)
    return Interval(np.maximum(x.lo, y.lo), np.maximum(x.hi, y.hi))  # exact


def _minimum(a: Any, b: Any) -> Interval:
    x, y = as_interval(a), as_interval(b)
    return Interval(np.minimum(x.lo, y.lo), np.minimum(x.hi, y.hi))  # exact


# ------------------------------------------------------------------ reductions and products
def _sum(a: Any, axis: Any = None, keepdims: bool = False) -> Interval:
    x = as_interval(a)
    if axis is None:
        axes = tuple(range(x.ndim))
    elif isinstance(axis, int | np.integer):
        axes = (int(axis),)
    else:
        axes = tuple(int(ax) for ax in axis)
    axes = tuple(sorted({ax % x.ndim for ax in axes} if x.ndim else set(), reverse=True))
    lo, hi = x.lo, x.hi
    for ax in axes:
        n = lo.shape[ax]
        if n == 0:
            lo = np.zeros(lo.shape[:ax] + lo.shape[ax + 1 :])
            hi = lo.copy()
            continue
        slo = np.take(lo, 0, axis=ax)
        shi = np.take(hi, 0, axis=ax)
        for i in range(1, n):
            slo = down(slo + np.take(lo, i, axis=ax))
            shi = up(shi + np.take(hi, i, axis=ax))
        lo, hi = slo, shi
    if keepdims:
        for ax in sorted(axes):
            lo, hi = np.expand_dims(lo, ax), np.expand_dims(hi, ax)
    return Interval(lo, hi)


def _vecdot(a: Any, b: Any) -> Interval:
    if a is b:  # <x, x>: a sum of squares (tight where a product would not be)
        return _sum(_square(a), -1)
    return _sum(_mul(a, b), -1)


def _matmul(a: Any, b: Any) -> Interval:
    x, y = as_interval(a), as_interval(b)
    if x.ndim < 2 or y.ndim < 2:
        vec_x, vec_y = x.ndim == 1, y.ndim == 1
        xx = x.reshape(1, -1) if vec_x else x
        yy = y.reshape(-1, 1) if vec_y else y
        r = _matmul(xx, yy)
        if vec_x:
            r = Interval(r.lo[..., 0, :], r.hi[..., 0, :])
        if vec_y:
            r = Interval(r.lo[..., 0], r.hi[..., 0])
        return r
    # (..., m, k, 1) * (..., 1, k, n) summed over k
    prod = _mul(x[..., :, :, None], y[..., None, :, :])
    return _sum(prod, -2)


def _matvec(A: Any, v: Any) -> Interval:
    x, y = as_interval(A), as_interval(v)
    return _sum(_mul(x, y[..., None, :]), -1)


_UFUNCS: dict[Any, Callable[..., Interval]] = {
    np.add: _add,
    np.subtract: _sub,
    np.multiply: _mul,
    np.true_divide: _div,
    np.negative: _neg,
    np.positive: _pos,
    np.square: _square,
    np.power: _power,
    np.sqrt: _sqrt,
    np.sin: _sin,
    np.cos: _cos,
    np.absolute: _abs,
    np.maximum: _maximum,
    np.minimum: _minimum,
    np.matmul: _matmul,
}
if hasattr(np, "vecdot") and isinstance(np.vecdot, np.ufunc):
    _UFUNCS[np.vecdot] = _vecdot
if hasattr(np, "matvec") and isinstance(np.matvec, np.ufunc):
    _UFUNCS[np.matvec] = _matvec


# ------------------------------------------------------------------ array functions
def _ends(xs: Sequence[Any]) -> tuple[list[Array], list[Array]]:
    ivs = [as_interval(x) for x in xs]
    return [v.lo for v in ivs], [v.hi for v in ivs]


def _stack(arrays: Sequence[Any], axis: int = 0) -> Interval:
    lo, hi = _ends(arrays)
    return Interval(np.stack(lo, axis=axis), np.stack(hi, axis=axis))


def _concatenate(arrays: Sequence[Any], axis: int = 0) -> Interval:
    lo, hi = _ends(arrays)
    return Interval(np.concatenate(lo, axis=axis), np.concatenate(hi, axis=axis))


def _shape(a: Any) -> tuple[int, ...]:
    return tuple(as_interval(a).shape)


def _ndim(a: Any) -> int:
    return as_interval(a).ndim


def _broadcast_to(a: Any, shape: Any, subok: bool = False) -> Interval:
    x = as_interval(a)
    return Interval(np.broadcast_to(x.lo, shape), np.broadcast_to(x.hi, shape))


def _moveaxis(a: Any, source: Any, destination: Any) -> Interval:
    x = as_interval(a)
    return Interval(np.moveaxis(x.lo, source, destination), np.moveaxis(x.hi, source, destination))


def _swapaxes(a: Any, a1: int, a2: int) -> Interval:
    return as_interval(a).swapaxes(a1, a2)


def _expand_dims(a: Any, axis: Any) -> Interval:
    x = as_interval(a)
    return Interval(np.expand_dims(x.lo, axis), np.expand_dims(x.hi, axis))


def _reshape(a: Any, *args: Any, **kw: Any) -> Interval:
    x = as_interval(a)
    return Interval(np.reshape(x.lo, *args, **kw), np.reshape(x.hi, *args, **kw))


def _squeeze(a: Any, axis: Any = None) -> Interval:
    x = as_interval(a)
    return Interval(np.squeeze(x.lo, axis), np.squeeze(x.hi, axis))


def _transpose(a: Any, axes: Any = None) -> Interval:
    x = as_interval(a)
    return Interval(np.transpose(x.lo, axes), np.transpose(x.hi, axes))


def _np_sum(a: Any, axis: Any = None, dtype: Any = None, out: Any = None, keepdims: bool = False,
            **kw: Any) -> Interval:  # fmt: skip
    if dtype is not None or out is not None or kw:
        raise TypeError("np.sum of an Interval: dtype, out, initial and where are not supported")
    return _sum(a, axis, keepdims)


def _take(a: Any, indices: Any, axis: Any = None) -> Interval:
    x = as_interval(a)
    return Interval(np.take(x.lo, indices, axis=axis), np.take(x.hi, indices, axis=axis))


def _zeros_like(a: Any, dtype: Any = None, order: Any = "K", subok: bool = True,
                shape: Any = None) -> Array:  # fmt: skip
    """Exact zeros of the interval's shape (a float array: a constant needs no enclosure)."""
    return np.zeros(as_interval(a).shape if shape is None else shape)


def _ones_like(a: Any, dtype: Any = None, order: Any = "K", subok: bool = True,
               shape: Any = None) -> Array:  # fmt: skip
    return np.ones(as_interval(a).shape if shape is None else shape)


_FUNCTIONS: dict[Any, Callable[..., Any]] = {
    np.zeros_like: _zeros_like,
    np.ones_like: _ones_like,
    np.stack: _stack,
    np.concatenate: _concatenate,
    np.shape: _shape,
    np.ndim: _ndim,
    np.broadcast_to: _broadcast_to,
    np.moveaxis: _moveaxis,
    np.swapaxes: _swapaxes,
    np.expand_dims: _expand_dims,
    np.reshape: _reshape,
    np.squeeze: _squeeze,
    np.transpose: _transpose,
    np.sum: _np_sum,
    np.take: _take,
    np.matmul: _matmul,
}


# ====================================================================== interval duals
class _TableDispatch(NDArrayOperatorsMixin):
    """numpy's ufunc and function protocols through a class's tables (``ufunc_table``,
    ``function_table``: filled in once the operations below are defined); anything not in them is
    NotImplemented, so numpy raises instead of silently dropping the enclosure."""

    ufunc_table: ClassVar[Mapping[Any, Callable[..., Any]]] = {}
    function_table: ClassVar[Mapping[Any, Callable[..., Any]]] = {}

    def __array_ufunc__(self, ufunc: Any, method: str, *inputs: Any, **kwargs: Any) -> Any:
        if method != "__call__" or kwargs:
            return NotImplemented
        fn = self.ufunc_table.get(ufunc)
        if fn is None:
            return NotImplemented
        return fn(*inputs)

    def __array_function__(self, func: Any, types: Any, args: Any, kwargs: Any) -> Any:
        fn = self.function_table.get(func)
        if fn is None:
            return NotImplemented
        return fn(*args, **kwargs)


class Dual(_TableDispatch):
    """Forward-mode derivatives over intervals: a value enclosure and a gradient enclosure.

    ``val`` is an :class:`Interval` of shape ``S``; ``der`` an :class:`Interval` of shape
    ``(D, *S)`` (the derivative axis first, so that indexing and broadcasting of the value carry
    over to it unchanged). Run through the same production code as :class:`Interval`, a cell
    ``X`` seeded with ``der = I`` gives enclosures of the functions *and* of their Jacobians
    over the whole cell -- the ingredients of the mean-value form
    ``f(X) in f(c) + J(X) (X - c)`` (:func:`mean_value`).

    Non-smooth ``minimum``/``maximum``/``absolute`` take the hull of the one-sided derivatives
    where the branch is undecided over the cell (the Clarke generalised gradient lies in it, and
    the mean-value inclusion holds with it for Lipschitz functions).
    """

    __slots__ = ("der", "val")
    __array_priority__ = 1001.0

    val: Interval
    der: Interval

    def __init__(self, val: Interval, der: Interval) -> None:
        self.val = val
        self.der = der

    @property
    def nvar(self) -> int:
        """Number ``D`` of variables."""
        return self.der.shape[0]

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of the value."""
        return self.val.shape

    @property
    def ndim(self) -> int:
        """Number of axes of the value."""
        return self.val.ndim

    def __len__(self) -> int:
        return len(self.val)

    def __repr__(self) -> str:
        return f"Dual(val={self.val!r}, der=...)"

    def __getitem__(self, key: Any) -> Dual:
        k = key if isinstance(key, tuple) else (key,)
        return Dual(self.val[key], self.der[(slice(None), *k)])

    def __array__(self, *args: Any, **kw: Any) -> Any:
        raise TypeError("a Dual cannot be converted to a float array (not certifiable)")

    def __float__(self) -> float:
        raise TypeError("a Dual has no float value (not certifiable)")

    def __bool__(self) -> bool:
        raise TypeError("a Dual has no truth value (a branch on it is not certifiable)")

    def tolist(self) -> Any:
        raise TypeError("a Dual has no list of floats (not certifiable)")

    def reshape(self, *shape: Any) -> Dual:
        """Reshape the value (and the derivative's value axes)."""
        shp = shape[0] if len(shape) == 1 and isinstance(shape[0], tuple | list) else shape
        val = self.val.reshape(*shp)
        return Dual(val, self.der.reshape((self.nvar, *val.shape)))

    def copy(self) -> Dual:
        """Independent copy."""
        return Dual(self.val.copy(), self.der.copy())

    def swapaxes(self, a: int, b: int) -> Dual:
        """Swap two value axes."""
        n = self.ndim
        return Dual(self.val.swapaxes(a, b), self.der.swapaxes(a % n + 1, b % n + 1))

    def sum(self, axis: Any = None, keepdims: bool = False) -> Dual:
        """Sum over value axes."""
        return _dsum(self, axis, keepdims)


def _nvar(*xs: Any) -> int:
    for x in xs:
        if isinstance(x, Dual):
            return x.nvar
    raise TypeError("no Dual operand")  # pragma: no cover - dispatch guarantees one


def as_dual(x: Any, nvar: int) -> Dual:
    """``x`` as a :class:`Dual` (a constant or an :class:`Interval`: zero derivative)."""
    if isinstance(x, Dual):
        return x
    v = as_interval(x)
    z = np.zeros((nvar, *v.shape))
    return Dual(v, Interval(z))


def _lift(d: Dual, nd: int) -> Interval:
    """The derivative with value axes padded on the left to ``nd`` (for broadcasting)."""
    extra = nd - d.ndim
    if extra <= 0:
        return d.der
    return d.der.reshape((d.nvar, *((1,) * extra), *d.val.shape))


def _pair(a: Any, b: Any) -> tuple[Dual, Dual, int]:
    n = _nvar(a, b)
    x, y = as_dual(a, n), as_dual(b, n)
    return x, y, max(x.ndim, y.ndim)


def _dadd(a: Any, b: Any) -> Dual:
    x, y, nd = _pair(a, b)
    return Dual(_add(x.val, y.val), _add(_lift(x, nd), _lift(y, nd)))


def _dsub(a: Any, b: Any) -> Dual:
    x, y, nd = _pair(a, b)
    return Dual(_sub(x.val, y.val), _sub(_lift(x, nd), _lift(y, nd)))


def _dneg(a: Any) -> Dual:
    return Dual(_neg(a.val), _neg(a.der))


def _dpos(a: Any) -> Dual:
    return a


def _dmul(a: Any, b: Any) -> Dual:
    if not isinstance(b, Dual):  # constant or interval factor: cheaper
        v = as_interval(b)
        nd = max(a.ndim, v.ndim)
        return Dual(_mul(a.val, v), _mul(_lift(a, nd), v))
    if not isinstance(a, Dual):
        return _dmul(b, a)
    x, y, nd = _pair(a, b)
    return Dual(_mul(x.val, y.val), _add(_mul(_lift(x, nd), y.val), _mul(x.val, _lift(y, nd))))


def _dchain(a: Dual, val: Interval, slope: Interval) -> Dual:
    """``f(a)`` with ``f(a) in val`` and ``f'(a) in slope`` (shape of ``a``)."""
    return Dual(val, _mul(a.der, slope))


def _ddiv(a: Any, b: Any) -> Dual:
    if not isinstance(b, Dual):
        return _dmul(a, _div(1.0, as_interval(b)))
    n = _nvar(a, b)
    x = as_dual(a, n)
    inv = _div(1.0, b.val)
    inv_d = _dchain(b, inv, _neg(_square(inv)))  # d(1/b) = -db / b^2
    if not isinstance(a, Dual):
        return _dmul(inv_d, as_interval(a))
    return _dmul(x, inv_d)


def _dsquare(a: Any) -> Dual:
    return _dchain(a, _square(a.val), _mul(2.0, a.val))


def _dpower(a: Any, b: Any) -> Dual:
    if isinstance(b, Dual | Interval):
        raise TypeError("Dual ** (array of intervals) is not supported (not certifiable)")
    e = np.asarray(b)
    if e.ndim or not float(e).is_integer() or not 0 <= float(e) <= 64:
        raise TypeError(f"Dual ** {b!r}: only integer exponents 0..64 are supported")
    n = int(e)
    if n == 0:
        return as_dual(np.ones(a.shape), a.nvar)
    return _dchain(a, _ipow(a.val, n), _mul(float(n), _ipow(a.val, n - 1)))


def _dsqrt(a: Any) -> Dual:
    r = _sqrt(a.val)
    return _dchain(a, r, _div(0.5, r))


def _dsin(a: Any) -> Dual:
    return _dchain(a, _sin(a.val), _cos(a.val))


def _dcos(a: Any) -> Dual:
    return _dchain(a, _cos(a.val), _neg(_sin(a.val)))


def _hull(x: Interval, y: Interval) -> Interval:
    return Interval(np.minimum(x.lo, y.lo), np.maximum(x.hi, y.hi))


def _dselect(x: Dual, y: Dual, nd: int, first: NDArray[np.bool_], second: NDArray[np.bool_],
             val: Interval) -> Dual:  # fmt: skip
    dx, dy = _lift(x, nd), _lift(y, nd)
    h = _hull(dx, dy)
    lo = np.where(first, dx.lo, np.where(second, dy.lo, h.lo))
    hi = np.where(first, dx.hi, np.where(second, dy.hi, h.hi))
    return Dual(val, Interval(lo, hi))


def _dminimum(a: Any, b: Any) -> Dual:
    x, y, nd = _pair(a, b)
    return _dselect(x, y, nd, x.val.hi < y.val.lo, y.val.hi < x.val.lo, _minimum(x.val, y.val))


def _dmaximum(a: Any, b: Any) -> Dual:
    x, y, nd = _pair(a, b)
    return _dselect(x, y, nd, x.val.lo > y.val.hi, y.val.lo > x.val.hi, _maximum(x.val, y.val))


def _dabs(a: Any) -> Dual:
    return _dmaximum(a, _dneg(a))


def _dsum(a: Any, axis: Any = None, keepdims: bool = False) -> Dual:
    x = a if isinstance(a, Dual) else None
    if x is None:  # pragma: no cover - dispatch guarantees a Dual
        raise TypeError("not a Dual")
    nd = x.ndim
    if axis is None:
        axes: tuple[int, ...] = tuple(range(nd))
    elif isinstance(axis, int | np.integer):
        axes = (int(axis) % nd,)
    else:
        axes = tuple(int(ax) % nd for ax in axis)
    return Dual(_sum(x.val, axes, keepdims), _sum(x.der, tuple(ax + 1 for ax in axes), keepdims))


def _dvecdot(a: Any, b: Any) -> Dual:
    if a is b:
        return _dsum(_dsquare(a), -1)
    return _dsum(_dmul(a, b), -1)


def _dmatmul(a: Any, b: Any) -> Dual:
    n = _nvar(a, b)
    x, y = as_dual(a, n), as_dual(b, n)
    if x.ndim < 2 or y.ndim < 2:
        raise TypeError("matmul of a Dual with a 1-D operand is not supported (not certifiable)")
    return _dsum(_dmul(x[..., :, :, None], y[..., None, :, :]), -2)


def _dmatvec(A: Any, v: Any) -> Dual:
    n = _nvar(A, v)
    x, y = as_dual(A, n), as_dual(v, n)
    return _dsum(_dmul(x, y[..., None, :]), -1)


_DUFUNCS: dict[Any, Callable[..., Dual]] = {
    np.add: _dadd,
    np.subtract: _dsub,
    np.multiply: _dmul,
    np.true_divide: _ddiv,
    np.negative: _dneg,
    np.positive: _dpos,
    np.square: _dsquare,
    np.power: _dpower,
    np.sqrt: _dsqrt,
    np.sin: _dsin,
    np.cos: _dcos,
    np.absolute: _dabs,
    np.maximum: _dmaximum,
    np.minimum: _dminimum,
    np.matmul: _dmatmul,
}
if hasattr(np, "vecdot") and isinstance(np.vecdot, np.ufunc):
    _DUFUNCS[np.vecdot] = _dvecdot
if hasattr(np, "matvec") and isinstance(np.matvec, np.ufunc):
    _DUFUNCS[np.matvec] = _dmatvec


def _dstack(arrays: Sequence[Any], axis: int = 0) -> Dual:
    n = _nvar(*arrays)
    ds = [as_dual(x, n) for x in arrays]
    shape = np.broadcast_shapes(*(d.shape for d in ds))
    ds = [_dbroadcast_to(d, shape) for d in ds]
    ax = axis % (len(shape) + 1)
    return Dual(_stack([d.val for d in ds], ax), _stack([d.der for d in ds], ax + 1))


def _dconcatenate(arrays: Sequence[Any], axis: int = 0) -> Dual:
    n = _nvar(*arrays)
    ds = [as_dual(x, n) for x in arrays]
    ax = axis % ds[0].ndim
    return Dual(_concatenate([d.val for d in ds], ax), _concatenate([d.der for d in ds], ax + 1))


def _dbroadcast_to(a: Any, shape: Any, subok: bool = False) -> Dual:
    shape = tuple(shape)
    d = a
    der = _lift(d, len(shape))
    return Dual(_broadcast_to(d.val, shape), _broadcast_to(der, (d.nvar, *shape)))


def _dshape(a: Any) -> tuple[int, ...]:
    return tuple(a.shape)


def _dmoveaxis(a: Any, source: int, destination: int) -> Dual:
    n = a.ndim
    return Dual(
        _moveaxis(a.val, source, destination), _moveaxis(a.der, source % n + 1, destination % n + 1)
    )


def _dswapaxes(a: Any, a1: int, a2: int) -> Dual:
    return a.swapaxes(a1, a2)


def _dexpand_dims(a: Any, axis: int) -> Dual:
    ax = axis % (a.ndim + 1)
    return Dual(_expand_dims(a.val, ax), _expand_dims(a.der, ax + 1))


def _dzeros_like(a: Any, dtype: Any = None, order: Any = "K", subok: bool = True,
                 shape: Any = None) -> Array:  # fmt: skip
    return np.zeros(a.shape if shape is None else shape)


def _dones_like(a: Any, dtype: Any = None, order: Any = "K", subok: bool = True,
                shape: Any = None) -> Array:  # fmt: skip
    return np.ones(a.shape if shape is None else shape)


def _dnp_sum(a: Any, axis: Any = None, dtype: Any = None, out: Any = None,
             keepdims: bool = False, **kw: Any) -> Dual:  # fmt: skip
    if dtype is not None or out is not None or kw:
        raise TypeError("np.sum of a Dual: dtype, out, initial and where are not supported")
    return _dsum(a, axis, keepdims)


def _dreshape(a: Any, shape: Any) -> Dual:
    return a.reshape(shape)


_DFUNCTIONS: dict[Any, Callable[..., Any]] = {
    np.stack: _dstack,
    np.concatenate: _dconcatenate,
    np.shape: _dshape,
    np.ndim: lambda a: a.ndim,
    np.broadcast_to: _dbroadcast_to,
    np.moveaxis: _dmoveaxis,
    np.swapaxes: _dswapaxes,
    np.expand_dims: _dexpand_dims,
    np.reshape: _dreshape,
    np.sum: _dnp_sum,
    np.zeros_like: _dzeros_like,
    np.ones_like: _dones_like,
}
Dual.ufunc_table = _DUFUNCS
Dual.function_table = _DFUNCTIONS


def seed_dual(lo: Array, hi: Array) -> Dual:
    """The cells ``[lo, hi]`` (``(N, D)``) as variables: ``der[d, :, d] = 1``."""
    N, D = lo.shape
    der = np.zeros((D, N, D))
    der[np.arange(D), :, np.arange(D)] = 1.0
    return Dual(Interval(lo, hi), Interval(der))


def mean_value(centre: Interval, grad: Interval, lo: Array, hi: Array) -> Interval:
    """The mean-value enclosure ``f(c) + sum_d J_d (X_d - c_d)`` over cells ``X = [lo, hi]``.

    ``centre`` encloses ``f(c)`` (shape ``(N, *T)``), ``grad`` encloses the Jacobian over the
    cell (shape ``(D, N, *T)``), ``c = (lo + hi) / 2`` rounded (any point of the cell works:
    the offsets ``X - c`` are enclosed outward)."""
    c = 0.5 * lo + 0.5 * hi
    off = Interval(down(lo - c), up(hi - c))  # (N, D)
    tail = centre.ndim - 1
    out = centre
    for d in range(lo.shape[1]):
        od = off[:, d].reshape((lo.shape[0], *((1,) * tail)))
        out = _add(out, _mul(grad[d], od))
    return out


# ====================================================================== affine forms
def _mag(x: Interval) -> Array:
    """``max |x|`` over each interval (exact)."""
    return np.maximum(np.abs(x.lo), np.abs(x.hi))


def _up_sum(x: Array, axis: int) -> Array:
    """Sum over ``axis`` rounded up (one outward-rounded addition at a time)."""
    return _sum(Interval(x), axis).hi


class Affine(_TableDispatch):
    """First-order affine forms over a cell: ``f(x) = c + sum_d l_d eps_d + r``.

    ``eps_d = (x_d - m_d) / w_d in [-1, 1]`` are the cell's normalised coordinates (the seed of
    :func:`seed_affine`). ``c`` is an :class:`Interval` of shape ``S``, ``lin`` an
    :class:`Interval` of shape ``(D, *S)`` and ``rad`` a float array (shape ``S``, ``>= 0``).
    Meaning: for every point ``x`` of the cell there are reals ``c* in c``, ``l*_d in lin_d``
    and ``|r*| <= rad`` with ``f(x) = c* + sum_d l*_d eps_d(x) + r*``.

    This is affine arithmetic (Comba and Stolfi; de Figueiredo and Stolfi 2004) with interval
    coefficients: the *linear* dependence of every intermediate on the cell's coordinates is
    carried exactly, so the products of the rows (``P(q) = I - q q^T``, ``e = (q . c) q - c``,
    ...) cancel what the natural interval extension cannot (the dependency problem), and only
    second-order terms go into ``rad``. Rounding: ``c`` and ``lin`` are computed with the
    outward-rounded :class:`Interval` operations; ``rad`` with upward-rounded sums and products of
    non-negative floats (each ``up`` step encloses the exact non-negative result, as argued in
    the module doc). The rules (``X`` the hull of an operand, ``S_x = sum_d |lin_d|``):

    * ``x +- y``: coefficients add, radii add;
    * ``x * y``: ``c_x c_y + (c_x lin_y + c_y lin_x) eps`` with
      ``rad = S_x S_y + r_x (|c_y| + S_y) + r_y (|c_x| + S_x) + r_x r_y`` (exact expansion);
    * smooth ``f`` (``sqrt``, ``sin``, ``cos``, ``1/x``): linearised at the float ``m = mid(c)``
      with slope ``a``: ``f(x) = f(m) + a (x - m) + (f'(xi) - a)(x - m)``, ``xi in X``, so the
      remainder adds ``|a| r + max|f'(X) - a| max|X - m|`` (``f'`` enclosed by intervals);
    * ``max(x, 0)`` with ``X = [lo, hi]``, ``lo < 0 < hi``: the chord ``a = hi / (hi - lo)``:
      ``max(x, 0) - a x in [0, -a lo]``; ``max(x, y) = y + max(x - y, 0)``,
      ``min(x, y) = x - max(x - y, 0)``, ``|x| = 2 max(x, 0) - x``; decided signs are exact.
    """

    __slots__ = ("c", "lin", "rad")
    __array_priority__ = 1002.0

    c: Interval
    lin: Interval
    rad: Array

    def __init__(self, c: Interval, lin: Interval, rad: Any) -> None:
        self.c = c
        self.lin = lin
        self.rad = np.broadcast_to(np.asarray(rad, dtype=float), c.shape)

    @property
    def nvar(self) -> int:
        """Number ``D`` of noise symbols (cell coordinates)."""
        return self.lin.shape[0]

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of the value."""
        return self.c.shape

    @property
    def ndim(self) -> int:
        """Number of value axes."""
        return self.c.ndim

    def __len__(self) -> int:
        return len(self.c)

    def __repr__(self) -> str:
        return f"Affine(c={self.c!r}, lin=..., rad=...)"

    def __getitem__(self, key: Any) -> Affine:
        k = key if isinstance(key, tuple) else (key,)
        return Affine(self.c[key], self.lin[(slice(None), *k)], self.rad[key])

    def __array__(self, *args: Any, **kw: Any) -> Any:
        raise TypeError("an Affine form cannot be converted to a float array (not certifiable)")

    def __float__(self) -> float:
        raise TypeError("an Affine form has no float value (not certifiable)")

    def __bool__(self) -> bool:
        raise TypeError("an Affine form has no truth value (a branch on it is not certifiable)")

    def tolist(self) -> Any:
        raise TypeError("an Affine form has no list of floats (not certifiable)")

    def reshape(self, *shape: Any) -> Affine:
        """Reshape the value (and the coefficients' value axes)."""
        shp = shape[0] if len(shape) == 1 and isinstance(shape[0], tuple | list) else shape
        c = self.c.reshape(*shp)
        return Affine(c, self.lin.reshape((self.nvar, *c.shape)), self.rad.reshape(c.shape))

    def copy(self) -> Affine:
        """Independent copy."""
        return Affine(self.c.copy(), self.lin.copy(), self.rad.copy())

    def swapaxes(self, a: int, b: int) -> Affine:
        """Swap two value axes."""
        n = self.ndim
        return Affine(self.c.swapaxes(a, b), self.lin.swapaxes(a % n + 1, b % n + 1),
                      self.rad.swapaxes(a, b))  # fmt: skip

    def sum(self, axis: Any = None, keepdims: bool = False) -> Affine:
        """Sum over value axes."""
        return _asum(self, axis, keepdims)

    def spread(self) -> Array:
        """``sum_d max |lin_d|`` (rounded up)."""
        return _up_sum(_mag(self.lin), 0)

    def hull(self) -> Interval:
        """An interval enclosure of the form's values over the cell."""
        t = up(self.spread() + self.rad)
        return Interval(down(self.c.lo - t), up(self.c.hi + t))


def _anvar(*xs: Any) -> int:
    for x in xs:
        if isinstance(x, Affine):
            return x.nvar
    raise TypeError("no Affine operand")  # pragma: no cover - dispatch guarantees one


def as_affine(x: Any, nvar: int) -> Affine:
    """``x`` as an :class:`Affine` form (a constant or an :class:`Interval`: no linear part)."""
    if isinstance(x, Affine):
        return x
    if isinstance(x, Dual):
        raise TypeError("a Dual and an Affine form do not mix")
    v = as_interval(x)
    return Affine(v, Interval(np.zeros((nvar, *v.shape))), np.zeros(v.shape))


def _alift(a: Affine, nd: int) -> Interval:
    extra = nd - a.ndim
    if extra <= 0:
        return a.lin
    return a.lin.reshape((a.nvar, *((1,) * extra), *a.c.shape))


def _apair(a: Any, b: Any) -> tuple[Affine, Affine, int]:
    n = _anvar(a, b)
    x, y = as_affine(a, n), as_affine(b, n)
    return x, y, max(x.ndim, y.ndim)


def _radd(*rs: Any) -> Array:
    out = np.asarray(rs[0], dtype=float)
    for r in rs[1:]:
        out = up(out + r)
    return out


def _rmul(a: Any, b: Any) -> Array:
    """Product of non-negative upper bounds, rounded up (``0 * inf = inf``: never optimistic)."""
    with np.errstate(invalid="ignore", over="ignore"):
        p = np.asarray(a, dtype=float) * np.asarray(b, dtype=float)
    return up(np.where(np.isnan(p), np.inf, p))


def _aadd(a: Any, b: Any) -> Affine:
    x, y, nd = _apair(a, b)
    return Affine(_add(x.c, y.c), _add(_alift(x, nd), _alift(y, nd)), _radd(x.rad, y.rad))


def _asub(a: Any, b: Any) -> Affine:
    x, y, nd = _apair(a, b)
    return Affine(_sub(x.c, y.c), _sub(_alift(x, nd), _alift(y, nd)), _radd(x.rad, y.rad))


def _aneg(a: Any) -> Affine:
    return Affine(_neg(a.c), _neg(a.lin), a.rad)


def _apos(a: Any) -> Affine:
    return a


def _amul(a: Any, b: Any) -> Affine:
    if not isinstance(b, Affine):
        k = as_interval(b)
        nd = max(a.ndim, k.ndim)
        return Affine(_mul(a.c, k), _mul(_alift(a, nd), k), _rmul(a.rad, _mag(k)))
    if not isinstance(a, Affine):
        return _amul(b, a)
    if a is b:
        return _asquare(a)
    x, y, nd = _apair(a, b)
    sx, sy = x.spread(), y.spread()
    lin = _add(_mul(_alift(x, nd), y.c), _mul(x.c, _alift(y, nd)))
    rad = _radd(_rmul(sx, sy), _rmul(x.rad, _radd(_mag(y.c), sy)),
                _rmul(y.rad, _radd(_mag(x.c), sx)), _rmul(x.rad, y.rad))  # fmt: skip
    return Affine(_mul(x.c, y.c), lin, rad)


def _alinearise(
    a: Affine,
    f: Callable[[Interval], Interval],
    df: Callable[[Interval], Interval],
    d2f: Callable[[Interval], Interval],
) -> Affine:
    """``f(a)`` by Taylor's formula at the float ``m = mid(c)`` with the Lagrange remainder:
    ``f(x) = f(m) + f'(m) (x - m) + f''(xi) (x - m)^2 / 2``, ``xi`` in the hull ``X``, and
    ``(x - m)^2 in [0, T^2]`` (``T = |c - m| + S + rad``). The second-order term is the
    interval ``f''(X) [0, T^2] / 2`` (one-sided where ``f''`` has one sign on ``X``), put into
    ``c``; the first-order term multiplies the form by the enclosure of ``f'(m)``."""
    X = a.hull()
    with np.errstate(invalid="ignore", over="ignore"):
        m = np.where(np.isfinite(a.c.mid), a.c.mid, 0.0)
    M = Interval(m)
    F1 = df(M)
    T = _radd(_mag(_sub(a.c, M)), a.spread(), a.rad)
    T2 = _rmul(T, T)
    Q = _mul(_mul(d2f(X), Interval(np.zeros(T2.shape), T2)), 0.5)
    c = _add(_add(f(M), _mul(F1, _sub(a.c, M))), Q)
    lin = _mul(_alift(a, a.ndim), F1)
    rad = _rmul(_mag(F1), a.rad)
    bad = ~(np.isfinite(c.lo) & np.isfinite(c.hi))
    return Affine(c, lin, np.where(bad, np.inf, rad))


def _recip(x: Interval) -> Interval:
    return _div(1.0, x)


def _arecip(a: Any) -> Affine:
    return _alinearise(a, _recip, lambda x: _neg(_square(_recip(x))),
                       lambda x: _mul(2.0, _ipow(_recip(x), 3)))  # fmt: skip


def _adiv(a: Any, b: Any) -> Affine:
    if not isinstance(b, Affine):
        return _amul(a, _div(1.0, as_interval(b)))
    n = _anvar(a, b)
    return _amul(as_affine(a, n), _arecip(b))


def _asquare(a: Any) -> Affine:
    """``x^2 = c^2 + 2 c l . eps + (l . eps)^2 + 2 r (c + l . eps) + r^2`` with
    ``(l . eps)^2 in [0, S^2]`` (one-sided, into ``c``)."""
    S = a.spread()
    c = _add(_square(a.c), Interval(np.zeros(S.shape), _rmul(S, S)))
    lin = _mul(_alift(a, a.ndim), _mul(2.0, a.c))
    rad = _radd(_rmul(_rmul(2.0, a.rad), _radd(_mag(a.c), S)), _rmul(a.rad, a.rad))
    return Affine(c, lin, rad)


def _apower(a: Any, b: Any) -> Affine:
    if isinstance(b, Affine | Dual | Interval):
        raise TypeError("Affine ** (array) is not supported (not certifiable)")
    e = np.asarray(b)
    if e.ndim or not float(e).is_integer() or not 0 <= float(e) <= 64:
        raise TypeError(f"Affine ** {b!r}: only integer exponents 0..64 are supported")
    n = int(e)
    if n == 0:
        return as_affine(np.ones(a.shape), a.nvar)
    if n == 1:
        return a
    if n == 2:
        return _asquare(a)
    return _alinearise(a, lambda x: _ipow(x, n), lambda x: _mul(float(n), _ipow(x, n - 1)),
                       lambda x: _mul(float(n * (n - 1)), _ipow(x, n - 2)))  # fmt: skip


def _asqrt(a: Any) -> Affine:
    return _alinearise(a, _sqrt, lambda x: _div(0.5, _sqrt(x)),
                       lambda x: _div(-0.25, _mul(x, _sqrt(x))))  # fmt: skip


def _asin(a: Any) -> Affine:
    return _alinearise(a, _sin, _cos, lambda x: _neg(_sin(x)))


def _acos(a: Any) -> Affine:
    return _alinearise(a, _cos, lambda x: _neg(_sin(x)), lambda x: _neg(_cos(x)))


def _arelu(a: Affine) -> Affine:
    """``max(a, 0)`` (class doc: exact where the sign is decided, else the chord)."""
    X = a.hull()
    pos, neg = X.lo >= 0.0, X.hi <= 0.0
    lo = np.where(pos | neg, -1.0, X.lo)
    hi = np.where(pos | neg, 1.0, X.hi)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        alpha = hi / (hi - lo)  # a float slope in [0, 1]: any slope is sound with its bound
    alpha = np.where(np.isfinite(alpha), np.clip(alpha, 0.0, 1.0), 0.5)
    alpha = np.where(pos, 1.0, np.where(neg, 0.0, alpha))
    t = np.where(pos | neg, 0.0, up(-alpha * np.where(np.isfinite(lo), lo, -np.inf)))
    t = np.where(np.isnan(t), np.inf, t)
    half = up(0.5 * t)
    nd = a.ndim
    c = _add(_mul(a.c, alpha), Interval(half))
    return Affine(c, _mul(_alift(a, nd), alpha), _radd(_rmul(alpha, a.rad), half))


def _amaximum(a: Any, b: Any) -> Affine:
    x, y, _ = _apair(a, b)
    return _aadd(y, _arelu(_asub(x, y)))


def _aminimum(a: Any, b: Any) -> Affine:
    x, y, _ = _apair(a, b)
    return _asub(x, _arelu(_asub(x, y)))


def _aabs(a: Any) -> Affine:
    return _asub(_amul(_arelu(a), 2.0), a)


def _asum(a: Any, axis: Any = None, keepdims: bool = False) -> Affine:
    nd = a.ndim
    if axis is None:
        axes: tuple[int, ...] = tuple(range(nd))
    elif isinstance(axis, int | np.integer):
        axes = (int(axis) % nd,)
    else:
        axes = tuple(int(ax) % nd for ax in axis)
    rad = _sum(Interval(a.rad), axes, keepdims).hi
    return Affine(_sum(a.c, axes, keepdims), _sum(a.lin, tuple(ax + 1 for ax in axes), keepdims),
                  rad)  # fmt: skip


def _avecdot(a: Any, b: Any) -> Affine:
    if a is b:  # a sum of squares: one-sided second-order terms
        return _asum(_asquare(a), -1)
    return _asum(_amul(a, b), -1)


def _amatmul(a: Any, b: Any) -> Affine:
    n = _anvar(a, b)
    x, y = as_affine(a, n), as_affine(b, n)
    if x.ndim < 2 or y.ndim < 2:
        raise TypeError("matmul of an Affine form with a 1-D operand is not supported")
    return _asum(_amul(x[..., :, :, None], y[..., None, :, :]), -2)


def _amatvec(A: Any, v: Any) -> Affine:
    n = _anvar(A, v)
    x, y = as_affine(A, n), as_affine(v, n)
    return _asum(_amul(x, y[..., None, :]), -1)


_AUFUNCS: dict[Any, Callable[..., Affine]] = {
    np.add: _aadd,
    np.subtract: _asub,
    np.multiply: _amul,
    np.true_divide: _adiv,
    np.negative: _aneg,
    np.positive: _apos,
    np.square: _asquare,
    np.power: _apower,
    np.sqrt: _asqrt,
    np.sin: _asin,
    np.cos: _acos,
    np.absolute: _aabs,
    np.maximum: _amaximum,
    np.minimum: _aminimum,
    np.matmul: _amatmul,
}
if hasattr(np, "vecdot") and isinstance(np.vecdot, np.ufunc):
    _AUFUNCS[np.vecdot] = _avecdot
if hasattr(np, "matvec") and isinstance(np.matvec, np.ufunc):
    _AUFUNCS[np.matvec] = _amatvec


def _abroadcast_to(a: Any, shape: Any, subok: bool = False) -> Affine:
    shape = tuple(shape)
    lin = _alift(a, len(shape))
    return Affine(_broadcast_to(a.c, shape), _broadcast_to(lin, (a.nvar, *shape)),
                  np.broadcast_to(a.rad, shape))  # fmt: skip


def _astack(arrays: Sequence[Any], axis: int = 0) -> Affine:
    n = _anvar(*arrays)
    xs = [as_affine(x, n) for x in arrays]
    shape = np.broadcast_shapes(*(x.shape for x in xs))
    xs = [_abroadcast_to(x, shape) for x in xs]
    ax = axis % (len(shape) + 1)
    return Affine(_stack([x.c for x in xs], ax), _stack([x.lin for x in xs], ax + 1),
                  np.stack([x.rad for x in xs], ax))  # fmt: skip


def _aconcatenate(arrays: Sequence[Any], axis: int = 0) -> Affine:
    n = _anvar(*arrays)
    xs = [as_affine(x, n) for x in arrays]
    ax = axis % xs[0].ndim
    return Affine(_concatenate([x.c for x in xs], ax), _concatenate([x.lin for x in xs], ax + 1),
                  np.concatenate([x.rad for x in xs], ax))  # fmt: skip


def _amoveaxis(a: Any, source: int, destination: int) -> Affine:
    n = a.ndim
    return Affine(_moveaxis(a.c, source, destination),
                  _moveaxis(a.lin, source % n + 1, destination % n + 1),
                  np.moveaxis(a.rad, source, destination))  # fmt: skip


def _aexpand_dims(a: Any, axis: int) -> Affine:
    ax = axis % (a.ndim + 1)
    return Affine(_expand_dims(a.c, ax), _expand_dims(a.lin, ax + 1), np.expand_dims(a.rad, ax))


def _anp_sum(a: Any, axis: Any = None, dtype: Any = None, out: Any = None,
             keepdims: bool = False, **kw: Any) -> Affine:  # fmt: skip
    if dtype is not None or out is not None or kw:
        raise TypeError("np.sum of an Affine form: dtype, out, initial and where are not supported")
    return _asum(a, axis, keepdims)


_AFUNCTIONS: dict[Any, Callable[..., Any]] = {
    np.stack: _astack,
    np.concatenate: _aconcatenate,
    np.shape: lambda a: tuple(a.shape),
    np.ndim: lambda a: a.ndim,
    np.broadcast_to: _abroadcast_to,
    np.moveaxis: _amoveaxis,
    np.swapaxes: lambda a, a1, a2: a.swapaxes(a1, a2),
    np.expand_dims: _aexpand_dims,
    np.reshape: lambda a, shape: a.reshape(shape),
    np.sum: _anp_sum,
    np.zeros_like: _dzeros_like,
    np.ones_like: _dones_like,
}
Affine.ufunc_table = _AUFUNCS
Affine.function_table = _AFUNCTIONS


def seed_affine(lo: Array, hi: Array) -> tuple[Affine, Array, Array]:
    """The cells ``[lo, hi]`` (``(N, D)``) as affine forms ``x_d = m_d + w_d eps_d``.

    Returns the forms, the float centres ``m`` and half-widths ``w`` (``w`` rounded up so that
    ``[m - w, m + w]`` contains the cell)."""
    N, D = lo.shape
    m = 0.5 * lo + 0.5 * hi
    w = np.maximum(up(hi - m), up(m - lo))
    lin = np.zeros((D, N, D))
    lin[np.arange(D), :, np.arange(D)] = w.T
    return Affine(Interval(m), Interval(lin), np.zeros((N, D))), m, w
