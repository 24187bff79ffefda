"""The compiled controller: ``evaluate`` (rows, for inspection) and ``step`` (the control law).

``u = u_ff + v`` (MATH.md section 4). A :class:`Controller` is immutable and built once by
:func:`compile_spec`; ``step`` does only per-step numerical work (rows, one QP, residual checks).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import time
from dataclasses import FrozenInstanceError
from typing import Any, cast

import numpy as np
from pydantic import ValidationError

from .compiler import QPData, QPStructure, make_backend
from .compiler.qp import Fallback, Kind
from .errors import StateError, UsageError
from .fast import StepOutput, fast_support, make_fast_step, manifold_support
from .fast.kernels import OUT_DELTA as _OUT_DELTA
from .fast.kernels import out_size
from .fast.rows_batch import for_controller as compiled_rows_of
from .manifolds import Manifold, dot, matvec
from .manifolds.registry import entry as manifold_entry
from .reference import ReferenceTrajectory
from .rows import CLFParams, ConstraintSet, Reference, Rows, evaluate_rows, pd_feedback
from .shapes import shape_entry, shape_names
from .spec import models as _models
from .spec.loader import validation_problems
from .spec.models import show
from .tolerances import DEFAULT, Tolerances

__all__ = [
    "CONFIG_FIELDS",
    "CONTROLLER_KINDS",
    "Controller",
    "StepResult",
    "as_real_array",
    "as_time",
    "closed_form_status",
    "min_norm_feedback",
    "validate_states",
]

CONTROLLER_KINDS = ("geometric_pd", "clf_min_norm", "clf_qp", "clf_cbf_qp", "safety_filter")
CONFIG_FIELDS: tuple[str, ...] = (
    "manifold", "constraints", "clf", "reference", "kind", "kp", "kd", "H", "lam", "bounds",
    "fallback", "backend", "tolerances", "spec", "compiled",
)  # fmt: skip
"""The configuration of a :class:`Controller`: its constructor arguments, in order, and the one
list of them. :meth:`Controller.config` returns them, :meth:`Controller.replace` and
:func:`geocbf_spec.testing.rebuild` carry every one of them over."""
_CONFIG_ATTRS = {"backend": "backend_name", "tolerances": "tol"}  # argument -> attribute
_new = object.__new__
_QP_KINDS: tuple[Kind, ...] = ("clf_qp", "clf_cbf_qp", "safety_filter")  # narrows kind to Kind
_ndarray = np.ndarray
_F64 = np.dtype(np.float64)
_BOOL = np.bool_
_clock = time.perf_counter
_empty = np.empty
_OK_INFEASIBLE = 6  # fast.fused.OK_INFEASIBLE / HANDOFF: codes of FastStep.c_step
_HANDOFF = 4


def _holds_bool(x: list | tuple) -> bool:
    # np.asarray([True, 0.0, 0.0]) silently gives [1.0, 0.0, 0.0]: bools mixed into numbers
    # are found element by element (~0.1 us for a 3-vector); strings or complex numbers mixed
    # in give a str / complex dtype, refused below
    for e in x:
        te = type(e)
        if te is float or te is int:
            continue
        if te is bool or te is _BOOL:
            return True
        if isinstance(e, list | tuple) and _holds_bool(e):
            return True
    return False


def _floats3(a: Any, b: Any, c: Any) -> bool:
    return type(a) is float and type(b) is float and type(c) is float


def as_real_array(x: Any, name: str, what: str = "state") -> np.ndarray:
    """``x`` as a float64 array, refusing anything that is not real numbers.

    Lists, tuples and arrays of any real dtype (float32, ints, ...) are converted; bools,
    complex numbers, strings, None and other objects raise :class:`StateError` naming ``name``
    (``q``, ``v``, ``t``, ...). The result is ``x`` itself when it already is a float64 array.
    """
    tx = type(x)
    if tx is _ndarray:
        if x.dtype == _F64:
            return x
        a = x
    elif (tx is list or tx is tuple) and len(x) == 3 and _floats3(*x):
        return np.array(x)  # three Python floats (a velocity, a point): nothing to refuse
    else:
        if isinstance(x, list | tuple) and _holds_bool(x):
            raise StateError(
                f"{what}: {name}: expected real numbers, got {show(x)} (true/false is not a number)"
            )
        try:
            a = np.asarray(x)
        except Exception as exc:  # ragged lists, objects whose __array__ raises
            raise StateError(
                f"{what}: {name}: expected an array of real numbers, got {_show(x)} "
                f"({' '.join(str(exc).split())[:200]})"
            ) from None
    kind = a.dtype.kind
    if kind == "f" or kind == "i" or kind == "u":
        if a.dtype == _F64:
            return a
        if a.dtype.itemsize <= 8:
            return a.astype(np.float64)
        with np.errstate(over="ignore"):  # float128 beyond the double range: inf, refused later
            return a.astype(np.float64)
    if kind == "O" and a.size and all(_is_real(e) for e in a.flat):
        try:  # e.g. Fractions or ints beyond int64: real numbers numpy keeps as objects
            return a.astype(np.float64)
        except (OverflowError, TypeError, ValueError):
            pass
    raise StateError(
        f"{what}: {name}: expected real numbers (a float array), got dtype {a.dtype}: "
        f"{_show(x)}; convert it with np.asarray({name}, dtype=float)"
    )


def show_input(x: Any) -> str:
    """A one-line rendering of a user value for messages (arrays by first entries, dtype, shape)."""
    if isinstance(x, np.ndarray):
        head = show(x.ravel()[:6].tolist(), 40)
        return f"{head} (an array of dtype {x.dtype} and shape {x.shape})"
    return " ".join(show(x).split())  # one line whatever the object's repr


_show = show_input


def _is_real(e: Any) -> bool:
    return isinstance(e, numbers.Real) and not isinstance(e, bool | np.bool_)


def as_time(t: Any, who: str = "step") -> float:
    """``t`` as a finite float; bools, strings, None, NaN and inf raise :class:`StateError`."""
    real = (
        type(t) is float
        or type(t) is int
        or (isinstance(t, numbers.Real) and not isinstance(t, bool))  # numpy scalars, Fraction
        or (isinstance(t, np.ndarray) and t.shape == () and t.dtype.kind in "fiu")
    )
    try:
        tf = float(t) if real else math.nan
    except (OverflowError, TypeError, ValueError):
        real = False
    if not real:
        raise StateError(f"{who}: t: expected a real number (a time), got {_show(t)}")
    if not math.isfinite(tf):
        raise StateError(f"{who}: t: expected a finite time, got {show(tf)}")
    return tf


_FIELDS = ("u", "v", "delta", "status", "active", "solve_time", "feasible", "rows")


def _frozen(self: StepResult, value: Any = None) -> None:
    raise FrozenInstanceError("cannot assign to a field of a StepResult (it is immutable)")


class StepResult:
    """One control step.

    Attributes
    ----------
    u : (n,)
        Total input ``u_ff + v`` (``n`` the manifold's ``input_dim``).
    v : (n,)
        Feedback part.
    delta : float
        CLF relaxation (0 where there is none).
    status : str
        ``"optimal"`` or a flagged fallback (``"infeasible_fallback"``, ``"inaccurate_fallback"``,
        ``"solver_error_fallback"``), or ``"saturated"`` when a closed-form law was clipped to
        the input bounds.
    active : (l,) bool
        CBF rows active at the solution.
    solve_time : float
        Wall time of the whole step (rows + QP + checks), seconds.
    feasible : bool
        Whether the hard rows (CBF, and the hard CLF of clf_min_norm) were satisfiable.
    rows : Rows
        The rows the step used.

    Notes
    -----
    Immutable: assigning or deleting a field raises ``dataclasses.FrozenInstanceError`` (an
    AttributeError), and there is no room for other attributes (``__slots__``). Equality,
    hashing and ``repr`` are a frozen dataclass's (``repr`` leaves out ``rows``); pickling and
    copying give an equal result. A step concluded in the compiled code holds one fresh buffer:
    ``u``, ``v`` and the arrays of ``rows`` are views of it, built on first read (so a step
    costs less than a bare solver call), and each result has its own.
    """

    __slots__ = ("_active", "_delta", "_fast", "_feasible", "_out", "_rows", "_solve_time",
                 "_status", "_u", "_v")  # fmt: skip
    __match_args__ = ("u", "v", "delta", "status", "active", "solve_time", "feasible", "rows")
    _u: np.ndarray | None
    _v: np.ndarray | None
    _delta: float | None
    _status: str
    _active: np.ndarray | None
    _solve_time: float
    _feasible: bool | None
    _rows: Rows | None
    _out: Any
    _fast: Any

    def __init__(
        self,
        u: np.ndarray,
        v: np.ndarray,
        delta: float,
        status: str,
        active: np.ndarray,
        solve_time: float,
        feasible: bool,
        rows: Rows,
    ) -> None:
        self._u, self._v, self._delta, self._status = u, v, delta, status
        self._active, self._solve_time, self._feasible, self._rows = (
            active,
            solve_time,
            feasible,
            rows,
        )
        self._out = self._fast = None

    # fields: read-only properties (assigning one raises FrozenInstanceError); a compiled
    # step's fields are built from its buffer on first read (None until then)
    def _get_u(self) -> np.ndarray:
        u = self._u
        if u is None:
            s = self._fast.spans
            u = self._u = self._out[s[0] : s[0] + s[2]]
        return u

    def _get_v(self) -> np.ndarray:
        v = self._v
        if v is None:
            s = self._fast.spans
            v = self._v = self._out[s[1] : s[1] + s[2]]
        return v

    def _get_delta(self) -> float:
        d = self._delta
        if d is None:
            d = self._delta = float(self._out[self._fast.spans[3]])
        return d

    def _get_status(self) -> str:
        return self._status

    def _get_active(self) -> np.ndarray:
        a = self._active
        if a is None:
            a = self._active = self._fast.active_of(self._out)
        return a

    def _get_solve_time(self) -> float:
        return self._solve_time

    def _get_feasible(self) -> bool:
        f = self._feasible
        if f is None:
            f = self._feasible = bool(self._out[self._fast.spans[4]] != 0.0)
        return f

    def _get_rows(self) -> Rows:
        r = self._rows
        if r is None:
            r = self._rows = self._fast.rows_of(self._out)
        return r

    u = property(_get_u, _frozen, _frozen, "(n,) total input ``u_ff + v``.")
    v = property(_get_v, _frozen, _frozen, "(n,) feedback part.")
    delta = property(_get_delta, _frozen, _frozen, "CLF relaxation (0 where there is none).")
    status = property(_get_status, _frozen, _frozen, "``optimal`` or a flagged fallback.")
    active = property(_get_active, _frozen, _frozen, "(l,) bool, CBF rows active.")
    solve_time = property(_get_solve_time, _frozen, _frozen, "Wall time of the step, s.")
    feasible = property(_get_feasible, _frozen, _frozen, "Whether the hard rows were feasible.")
    rows = property(_get_rows, _frozen, _frozen, "The rows the step used.")

    @classmethod
    def from_buffer(cls, out: np.ndarray, fast: Any, status: str, solve_time: float) -> StepResult:
        """The result of a step concluded in compiled code: ``out`` is its fresh buffer (the
        rows buffer of :mod:`geocbf_spec.fast.kernels`, then the active set as bools),
        ``fast`` the :class:`~geocbf_spec.fast.FastStep` that wrote it (its layout). The fields
        are built from ``out`` when first read."""
        self = _new(cls)
        self._out = out
        self._fast = fast
        self._status = status
        self._solve_time = solve_time
        self._u = self._v = self._delta = self._active = self._feasible = self._rows = None
        return self

    def _fields(self) -> tuple[Any, ...]:
        return tuple(getattr(self, f) for f in _FIELDS)

    def __repr__(self) -> str:
        return (
            f"StepResult(u={self.u!r}, v={self.v!r}, delta={self.delta!r}, "
            f"status={self.status!r}, active={self.active!r}, solve_time={self.solve_time!r}, "
            f"feasible={self.feasible!r})"
        )

    def __eq__(self, other: object) -> bool:
        if other.__class__ is not self.__class__:
            return NotImplemented
        return self._fields() == _field_values(other)

    def __hash__(self) -> int:
        return hash(self._fields())

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return (StepResult, self._fields())


@dataclasses.dataclass(frozen=True)
class _StepResultFields:
    # the field table StepResult had as a frozen dataclass; lent to it below so that
    # ``dataclasses.fields``, ``asdict``, ``astuple`` and ``replace`` keep working on results
    u: np.ndarray
    v: np.ndarray
    delta: float
    status: str
    active: np.ndarray
    solve_time: float
    feasible: bool
    rows: Rows = dataclasses.field(repr=False)


assert tuple(f.name for f in dataclasses.fields(_StepResultFields)) == _FIELDS
StepResult.__dataclass_fields__ = _StepResultFields.__dataclass_fields__  # type: ignore[attr-defined]
StepResult.__dataclass_params__ = _StepResultFields.__dataclass_params__  # type: ignore[attr-defined]
_from_buffer = StepResult.from_buffer


def _field_values(r: object) -> tuple[Any, ...]:
    return tuple(getattr(r, f) for f in _FIELDS)


def validate_states(
    man: Manifold, q: Any, v: Any, tol: float, *, batch: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Check states are numeric, finite and on the tangent bundle (residual <= ``tol``).

    One state (``q`` of ``man.point_shape``, ``v`` of shape ``(man.input_dim,)``) or, with
    ``batch``, N of them on a leading axis; messages name the first offending index. Raises
    :class:`StateError`.
    """
    what = "states" if batch else "state"
    q = as_real_array(q, "Q" if batch else "q", what)  # strings, bools, complex, None ...
    v = as_real_array(v, "V" if batch else "v", what)
    ps = man.point_shape
    n = man.input_dim
    lead = q.shape[:1] if batch else ()
    if q.shape != (*lead, *ps) or v.shape != (*lead, n) or (batch and q.ndim != 1 + len(ps)):
        shape = f"(N, {', '.join(map(str, ps))}) and (N, {n})" if batch else f"{ps} and ({n},)"
        raise StateError(
            f"{what}: expected q and v of shapes {shape} on {man.name}, got {q.shape} and {v.shape}"
        )
    fin = np.isfinite(q).reshape(*lead, -1).all(-1) & np.isfinite(v).all(-1)
    if fin.all():
        res = np.asarray(man.residual(q, v))
    else:
        with np.errstate(all="ignore"):  # non-finite states are reported below, not warned
            res = np.asarray(man.residual(q, v))
    bad = ~fin | ~(res <= tol)  # NaN residuals count as bad
    if bad.any() if batch else bool(bad):
        i = int(np.flatnonzero(bad)[0]) if batch else 0
        at = f"{what}[{i}]" if batch else what
        qi, vi, ri = (q[i], v[i], float(res[i])) if batch else (q, v, float(res))
        if not (fin[i] if batch else fin):
            raise StateError(f"{at}: expected finite q and v, got q={qi.tolist()}, v={vi.tolist()}")
        raise StateError(
            f"{at}: (q, v) is not on T{man.name} (residual {ri:.3g} > {tol:g}); project it "
            "first (manifold.project)"
        )
    return q, v


class Controller:
    """A compiled CLF/CBF controller for one spec (see :func:`geocbf_spec.compile_spec`).

    Parameters
    ----------
    manifold, constraints, clf, reference
        The numerical objects built from the spec.
    kind
        One of :data:`CONTROLLER_KINDS`.
    kp, kd
        Geometric PD gains (geometric_pd, and the target of safety_filter).
    H, lam
        QP weights (``1/2 v^T H v + 1/2 lam delta^2``).
    bounds
        ``(u_min, u_max)`` on the total input, or None.
    fallback, backend
        Infeasibility fallback (``"zero"`` or ``"least_violation"``) and QP backend name.
    tolerances
        Numerical tolerances (:mod:`geocbf_spec.tolerances`).
    spec
        The spec this controller was compiled from (kept for reports), or None.
    compiled
        Use the compiled single-state step (:mod:`geocbf_spec.fast`) where it applies (the
        built-in manifolds; closed-form laws, and QP kinds on the daqp backend); ``False`` keeps
        the reference numpy path for every step.

    Raises
    ------
    UsageError
        On an invalid argument, naming it. The settings are checked exactly as the spec's
        ``controller`` and ``qp`` keys are (positive finite gains, an SPD ``H`` in any form
        ``qp.H`` accepts, the known kinds, fallbacks and backends).

    Notes
    -----
    A Controller is immutable: setting or deleting an attribute raises :class:`UsageError`
    (the compiled step packs the settings into its own arrays at construction, so a changed
    attribute would make the two paths disagree), and its arrays (``H``, ``bounds``, the
    constraints' arrays -- private copies) are read-only. :meth:`replace` builds a new one.
    """

    def __init__(
        self,
        manifold: Manifold,
        constraints: ConstraintSet,
        clf: CLFParams,
        reference: ReferenceTrajectory,
        *,
        kind: str = "clf_cbf_qp",
        kp: float = 4.0,
        kd: float = 3.0,
        H: np.ndarray | None = None,
        lam: float = 1000.0,
        bounds: tuple[np.ndarray, np.ndarray] | None = None,
        fallback: Fallback = "zero",
        backend: str = "daqp",
        tolerances: Tolerances = DEFAULT,
        spec: Any = None,
        compiled: bool = True,
    ) -> None:
        _check_objects(manifold, constraints, clf, reference, tolerances, compiled, spec)
        kind, kp, kd, H, lam, fallback, backend = _check_settings(
            kind, kp, kd, H, lam, fallback, backend, manifold.input_dim
        )
        self.manifold = manifold
        # a private copy with read-only arrays: nothing can change the rows behind the
        # compiled step's back (it packs its own copy of them at construction)
        self.constraints = constraints = _frozen_constraints(constraints, manifold)
        self.clf = clf
        self.reference = reference
        self.kind = kind
        self.kp, self.kd = kp, kd
        self.H = _read_only(H)
        self.H_inv = _read_only(np.linalg.inv(self.H))
        self.lam = lam
        self.bounds = None
        if bounds is not None:
            self.bounds = _check_bounds(bounds, manifold.input_dim)
        self.fallback = fallback
        self.backend_name = backend
        self.tol = tolerances
        self.spec = spec
        self._qp = None
        if kind in _QP_KINDS:
            structure = QPStructure(
                kind=kind,
                H=self.H,
                lam=self.lam,
                n_cbf=constraints.size if kind != "clf_qp" else 0,
                has_bounds=self.bounds is not None,
                fallback=fallback,
                input_dim=manifold.input_dim,
            )
            self._qp = make_backend(backend, structure)
        self.compiled = bool(compiled)
        self._fast = fast = make_fast_step(self) if self.compiled else None
        # the one-call step of the C path (FastStep.c_step) and its buffer size, None elsewhere
        self._lean = fast.lean if fast is not None else None
        # ... and what it calls, bound once (None where it samples a user-made reference)
        self._direct = fast.direct if fast is not None and self._lean is not None else None
        self._n_res = fast.n_res if fast is not None and self._lean is not None else 0
        self._no_active = np.zeros(constraints.size, dtype=bool)
        self._u_shape = (manifold.input_dim,)
        # Memo of the last reference samples: RK4 evaluates stages 2 and 3 at the same time, and
        # stage 4 of one step at the time of stage 1 of the next. Pure function: safe to cache.
        self._ref_cache: dict[float, Reference] = {}
        object.__setattr__(self, "_frozen", True)

    # A Controller is immutable: the compiled step packs the gains, weights, bounds and rows
    # into its own arrays at construction, so a changed attribute would make the compiled and
    # the reference path disagree. ``replace`` builds a new one.
    def __setattr__(self, name: str, value: Any) -> None:
        if "_frozen" in self.__dict__:
            raise UsageError(_immutable(name))
        object.__setattr__(self, name, value)

    def __delattr__(self, name: str) -> None:
        raise UsageError(_immutable(name))

    def __reduce__(self) -> tuple[Any, tuple[type, dict[str, Any]]]:
        # copy.deepcopy and pickle rebuild from the configuration: the compiled step holds the
        # addresses of its own buffers (and views into one workspace), which a copy would share
        return (_rebuild, (type(self), self.config()))

    @property
    def qp_backend(self) -> Any:
        """The compiled QP backend (:mod:`geocbf_spec.compiler`), None for the closed-form kinds.

        Read-only; the compiled step (:mod:`geocbf_spec.fast`) and
        :func:`geocbf_spec.batch.step_batch` solve through it.
        """
        return self._qp

    def config(self) -> dict[str, Any]:
        """The constructor arguments of this controller, by :data:`CONFIG_FIELDS` name.

        ``Controller(**ctrl.config())`` builds an equal controller; :meth:`replace` changes some.
        """
        return {k: getattr(self, _CONFIG_ATTRS.get(k, k)) for k in CONFIG_FIELDS}

    def reference_at(self, t: float) -> Reference:
        """The reference sample at time ``t`` (memoised for the last few times)."""
        if type(t) is not float:
            t = as_time(t, "reference_at")
        ref = self._ref_cache.get(t)
        if ref is None:
            if len(self._ref_cache) >= 4:
                self._ref_cache.clear()
            # the compiled sample when there is one (~10x cheaper; equal to rounding)
            fast = self._fast.reference_sample(t) if self._fast is not None else None
            ref = self._ref_cache[t] = fast if fast is not None else self.reference(t)
        return ref

    def acceleration(self, q: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``d xi/dt = a0(q, v) + B(q) u`` under the input ``u`` (what the simulator integrates)."""
        if self._fast is not None:
            a = self._fast.acceleration(q, v, u)
            if a is not None:
                return a
        man = self.manifold
        return man.drift(q, v) + matvec(man.input_matrix(q), u)

    # ------------------------------------------------------------------ inspection
    def check_state(self, q: Any, v: Any) -> tuple[np.ndarray, np.ndarray]:
        """Validate one state: finite and on the tangent bundle (else :class:`StateError`)."""
        return validate_states(self.manifold, q, v, self.tol.state_manifold)

    def evaluate(self, t: float, q: Any, v: Any) -> Rows:
        """The CLF/CBF rows at ``(t, q, v)`` (MATH.md section 2).

        The state is validated as :meth:`step` validates it. With the compiled step, the rows
        are those of the compiled rows loop (:mod:`geocbf_spec.fast.rows_batch`, the kernel of
        ``step``); a state it does not conclude (non-finite rows), a controller without the
        compiled step, or one whose ``reference_at`` or rows function is replaced (a subclass or
        a patch of this module's ``evaluate_rows``) gets the numpy
        :func:`~geocbf_spec.rows.evaluate_rows`. Many states at once:
        :func:`geocbf_spec.batch.evaluate_batch`.
        """
        t = as_time(t, "evaluate")
        q, v = self.check_state(q, v)
        if type(self).reference_at is _SHIPPED[0] and evaluate_rows is _SHIPPED[1]:
            rb = compiled_rows_of(self)
            if rb is not None:
                rows = rb.rows_one(t, q, v)
                if rows is not None:
                    return rows
        return evaluate_rows(
            self.manifold, self.constraints, self.clf, q, v, self.reference_at(t), t
        )

    @property
    def fast_reason(self) -> str | None:
        """Why :meth:`step` runs on the numpy path rather than the compiled step (None: it runs
        compiled where the state allows)."""
        if self._fast is not None:
            return None
        if not self.compiled:
            return "compiled=False"
        why = manifold_support(self.manifold) or fast_support(self.constraints)
        if why is not None:
            return why
        return (
            f"the compiled step does not apply to kind {self.kind!r} on backend "
            f"{self.backend_name!r} on {type(self.manifold).__name__} (or the kernels are not "
            "available)"
        )

    def compiled_loop(self) -> Any:
        """The compiled closed loop :func:`geocbf_spec.simulate` runs on
        (:class:`geocbf_spec.fast.simloop.SimLoop`), or None: it runs its Python loop (no
        compiled step, a user-made reference, a QP kind off DAQP's C path)."""
        return self._fast.sim_loop() if self._fast is not None else None

    def feedback_pd(self, rows: Rows, q: np.ndarray) -> np.ndarray:
        """Geometric PD feedback ``v_pd`` at the rows' tracking errors."""
        return pd_feedback(self.manifold, q, rows.e_q, rows.e_v, self.kp, self.kd)

    # ------------------------------------------------------------------ shared law pieces
    # Batched over any leading shape (a single state is the empty shape): ``step`` and
    # :func:`geocbf_spec.batch.step_batch` both use these, so the law is written once.
    def qp_inputs(
        self, rows: Rows, q: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray]:
        """QP data of MATH.md section 4 at (batched) rows: ``c, d, lower, upper, v_ref``.

        ``c = psi0.u_ff + psi1 + eta V``, ``d_i = phi0_i.u_ff + phi1_i + mu_i h_i^3``, the box on
        ``v`` is ``u_min - u_ff .. u_max - u_ff`` (None without bounds) and ``v_ref`` is the PD
        feedback for the safety filter (zeros otherwise).
        """
        u_ff = rows.u_ff
        c = dot(rows.psi0, u_ff) + rows.psi1 + self.clf.eta * rows.V
        d = dot(rows.phi0, u_ff[..., None, :]) + rows.phi1 + self.constraints.mu * rows.h**3
        lower: np.ndarray | None
        upper: np.ndarray | None
        if self.bounds is not None:
            lower, upper = self.bounds[0] - u_ff, self.bounds[1] - u_ff
        else:
            lower = upper = None
        if self.kind == "safety_filter":
            v_ref = self.feedback_pd(rows, q)
        else:
            v_ref = np.zeros(u_ff.shape)
        return c, d, lower, upper, v_ref

    def closed_form(self, rows: Rows, q: np.ndarray) -> tuple[np.ndarray, Any, Any]:
        """The closed-form laws (geometric_pd, clf_min_norm) with the bounds clipping, batched.

        Returns
        -------
        fb, feasible, saturated
            Feedback ``v`` (after clipping ``u_ff + v`` into the input bounds), whether the hard
            CLF row was satisfiable (always True for geometric_pd), and whether it was clipped.
        """
        u_ff = rows.u_ff
        if self.kind == "geometric_pd":
            fb = self.feedback_pd(rows, q)
            feasible = np.ones(fb.shape[:-1], dtype=bool) if fb.ndim > 1 else np.True_
        else:
            c = dot(rows.psi0, u_ff) + rows.psi1 + self.clf.eta * rows.V
            fb, feasible = min_norm_feedback(rows.psi0, c, self.H_inv)
        if self.bounds is None:
            return fb, feasible, np.zeros(fb.shape[:-1], dtype=bool) if fb.ndim > 1 else np.False_
        u = u_ff + fb
        clipped = np.clip(u, self.bounds[0], self.bounds[1])
        saturated = (clipped != u).any(axis=-1)
        if saturated.any():
            fb = np.where(saturated[..., None], clipped - u_ff, fb)
        return fb, feasible, saturated

    # ------------------------------------------------------------------ control law
    def step(self, t: float, q: Any, v: Any, *, check: bool = True) -> StepResult:
        """One control step: ``u = u_ff + v`` for the configured controller kind.

        ``q`` and ``v`` may be arrays of any real dtype, lists or tuples (converted once, and
        served by the compiled step all the same); ``t`` a real finite number. Anything else
        (strings, bools, complex numbers, None) raises :class:`StateError` naming it.
        ``check=False`` skips the manifold test only; the simulator uses it for Runge-Kutta
        stage points, which are off the manifold by O(dt^2) by construction (the integrated
        state itself is validated every step). The batch of many states is
        :func:`geocbf_spec.batch.step_batch` (same law pieces, same statuses).
        """
        t0 = _clock()
        # Inputs a user naturally passes (lists, tuples, float32 or int arrays) are converted
        # here, once, and stay on the compiled path; anything that is not real numbers is a
        # StateError naming t, q or v (whatever ``check`` says: it only skips the manifold test)
        if type(t) is not float or t - t != 0.0:
            t = as_time(t)
        if type(q) is not _ndarray or (q.dtype is not _F64 and q.dtype != _F64):
            q = as_real_array(q, "q")
        if type(v) is not _ndarray or (v.dtype is not _F64 and v.dtype != _F64):
            v = as_real_array(v, "v")
        lean = self._lean
        if lean is not None:
            # the C path in one compiled call (FastStep.c_step) into one fresh buffer, which
            # the result's fields are views of, built on first read
            out = _empty(self._n_res)
            direct = self._direct
            if direct is None:
                code = lean(t, q, v, out, check)
            elif direct[3]():  # FastStep.c_step inlined: no replaced solver
                try:
                    code = direct[0].step_entry(t, q, v, out, direct[2] if check else direct[1])
                except TypeError:  # not a float64 array of 1 or 2 dimensions
                    code = -1
            else:
                code = -1  # a replaced solver: the general path, which calls it
            if code == 0:
                return _from_buffer(out, self._fast, "optimal", _clock() - t0)
            if code == _OK_INFEASIBLE:
                return _from_buffer(out, self._fast, "infeasible_fallback", _clock() - t0)
            if code == _HANDOFF:  # solved, concluded by the backend
                fs = cast("Any", self._fast)  # the FastStep of ``lean``
                rows, fb, delta, status, feasible, active = fs.handed_over(out, t0)
                return StepResult(
                    rows.u_ff + fb, fb, delta, status, active, _clock() - t0, feasible, rows
                )
            # declined before solving, or the C path is not available: the general path
        fast = self._fast
        if fast is not None:
            # compiled rows + QP; None: it declined before solving (input of the wrong shape,
            # off the manifold, a point of D, non-finite) -- the path below decides
            r = fast.run(t, q, v, check, t0)
            if r is not None:
                rows, fb, delta, status, feasible, active = r
                return StepResult(
                    rows.u_ff + fb, fb, delta, status, active, time.perf_counter() - t0,
                    feasible, rows,
                )  # fmt: skip
        if check:
            q, v = self.check_state(q, v)
        rows = evaluate_rows(
            self.manifold, self.constraints, self.clf, q, v, self.reference_at(t), t
        )
        u_ff = rows.u_ff
        delta = 0.0
        active = self._no_active
        if self._qp is None:
            fb, feas, sat = self.closed_form(rows, q)
            feasible = bool(feas)
            status = closed_form_status(feasible, bool(sat))
        else:
            c, d, lower, upper, v_ref = self.qp_inputs(rows, q)
            res = self._qp.solve(
                QPData(
                    psi0=rows.psi0,
                    c=float(c),
                    phi0=rows.phi0,
                    d=d,
                    lower=lower,
                    upper=upper,
                    v_ref=v_ref,
                )
            )
            fb, delta, status, feasible = res.v, float(res.delta), res.status, res.feasible
            if self.kind != "clf_qp":
                active = res.active
        u = u_ff + fb
        if not np.isfinite(u).all():  # defensive: never hand out a NaN control
            raise StateError(f"non-finite control {u.tolist()} at t={t}; rows V={rows.V}")
        return StepResult(
            u=u,
            v=fb,
            delta=delta,
            status=status,
            active=active,
            solve_time=time.perf_counter() - t0,
            feasible=feasible,
            rows=rows,
        )

    def step_output(self) -> StepOutput:
        """A preallocated :class:`~geocbf_spec.fast.StepOutput` for :meth:`step_into`."""
        fast = self._fast
        l = self.constraints.size
        return StepOutput(fast, l, fast.nout if fast is not None else out_size(l))

    def step_into(self, out: StepOutput, t: float, q: Any, v: Any, *, check: bool = True) -> str:
        """:meth:`step` writing into ``out`` (from :meth:`step_output`); returns the status.

        When to use which: ``step`` returns a new :class:`StepResult` (with its rows) you can
        keep -- for scripts, logging, tests. ``step_into`` allocates no arrays on the compiled
        path: it overwrites ``out.u``, ``out.v``, ``out.active`` in place and sets
        ``out.delta``, ``out.status``, ``out.feasible``, ``out.solve_time`` -- for control loops
        that read the input and move on (no rows; copy what you keep). Same law, statuses,
        fallbacks and errors as ``step``; where the compiled step does not conclude (a declined
        input, a rare recovery, the reference path), the result of ``step`` is copied in.
        """
        t0 = _clock()
        fast = self._fast
        if type(out) is StepOutput and fast is not None and out.owner is fast:
            pass  # this controller's output (ctrl.step_output()): its shapes are right
        elif not isinstance(out, StepOutput) or out.active.shape != (self.constraints.size,):
            raise UsageError(
                f"step_into: out: expected the StepOutput of this controller (ctrl.step_output()), "
                f"got {_show(out)}"
            )
        elif out.u.shape != self._u_shape:  # StepOutput (geocbf_spec.fast) has a fixed input size
            raise UsageError(
                f"step_into: not available on {self.manifold.name} with {self._u_shape[0]} "
                f"inputs (a StepOutput holds {out.u.size}); use ctrl.step"
            )
        if type(t) is not float or t - t != 0.0:
            t = as_time(t, "step_into")
        if type(q) is not _ndarray or (q.dtype is not _F64 and q.dtype != _F64):
            q = as_real_array(q, "q")
        if type(v) is not _ndarray or (v.dtype is not _F64 and v.dtype != _F64):
            v = as_real_array(v, "v")
        direct = self._direct
        if direct is not None and out.owner is fast and direct[3]():
            # FastStep.run_into's C path inlined (as in step): no replaced solver
            try:
                code = direct[0].into_entry(t, q, v, out.buffer, direct[2] if check else direct[1])
            except TypeError:  # not a float64 array of 1 or 2 dimensions
                code = -1
            if code == 0 or code == _OK_INFEASIBLE:
                out.status = "optimal" if code == 0 else "infeasible_fallback"
                out.feasible = code == 0
                out.delta = float(out.buffer[_OUT_DELTA])
                out.solve_time = _clock() - t0
                return out.status
            # declined, or a HANDOFF: step() concludes, its result is copied in below
        elif fast is not None and fast.run_into(out, t, q, v, check, t0):
            return out.status
        r = self.step(t, q, v, check=check)
        out.u[:] = r.u
        out.v[:] = r.v
        out.active[:] = r.active
        out.delta, out.status, out.feasible = r.delta, r.status, r.feasible
        out.solve_time = r.solve_time
        return r.status

    def with_kind(self, kind: str) -> Controller:
        """The same system and gains with another controller kind (for comparisons)."""
        return self.replace(kind=kind)

    def replace(self, **changes: Any) -> Controller:
        """A new controller with some constructor arguments changed (``dataclasses.replace``).

        Example: ``ctrl.replace(kind="safety_filter", compiled=False)``.
        """
        args = self.config()
        unknown = set(changes) - set(args)
        if unknown:
            raise UsageError(
                f"Controller.replace: unknown argument(s) {sorted(map(str, unknown))}; expected "
                f"some of {sorted(args)}"
            )
        args.update(changes)
        return Controller(**args)  # validates the changes as compile_spec does the spec


_SPEC_KEYS = {"lambda": "lam", "input_bounds": "bounds"}  # spec key -> Controller argument


_SHIPPED = (Controller.reference_at, evaluate_rows)
"""The reference sample and the numpy rows as shipped: ``evaluate`` takes numpy where a subclass
or a patch replaced either (the compiled rows sample the reference themselves)."""


def _rebuild(cls: type[Controller], config: dict[str, Any]) -> Controller:
    return cls(**config)


def _immutable(name: str) -> str:
    how = f"ctrl.replace({name}=...)" if name in CONFIG_FIELDS else "ctrl.replace(...)"
    return (
        f"Controller is immutable: cannot set or delete attribute {show(name)}; use {how} for a "
        "new controller with other settings"
    )


_SPEC_INPUT_DIM = len(_models.IDENTITY)
"""The input dimension of the spec's ``qp.H`` (the size of its identity). A manifold of another
``input_dim`` has its ``H`` checked by :func:`_input_weight` (in the same forms)."""


def _check_settings(
    kind: Any, kp: Any, kd: Any, H: Any, lam: Any, fallback: Any, backend: Any, n: int
) -> tuple[Any, float, float, np.ndarray, float, Any, str]:
    """Validate the settings exactly as the spec's ``controller`` and ``qp`` keys are.

    The same pydantic fields (so the same messages: positive finite gains within the spec's
    magnitude limits, an SPD ``H`` -- any form ``qp.H`` accepts --, the known kinds, fallbacks and
    backends). ``n`` is the input dimension (the manifold's ``input_dim``): ``H`` is ``n x n``.
    Raises :class:`UsageError` naming the argument.
    """
    problems: list[str] = []
    Hn: np.ndarray | None = None
    if n != _SPEC_INPUT_DIM:  # not the spec's qp.H: the same forms, checked for n inputs
        Hn, why = _input_weight(H, n)
        if why:
            problems.append(f"H: {why}")
        H = None  # the pydantic model checks the other fields
    if isinstance(H, np.ndarray):
        H = H.tolist()
    given = (
        (_models.Controller, {"kind": kind, "kp": kp, "kd": kd}),
        (_models.QP, {"H": "identity" if H is None else H, "lambda": lam, "fallback": fallback,
                      "backend": backend}),
    )  # fmt: skip
    done: list[Any] = []
    for model, data in given:
        try:
            done.append(model.model_validate(data))
        except ValidationError as err:
            for p in validation_problems(err, data):
                head, _, rest = p["path"].partition(".")
                arg = _SPEC_KEYS.get(head, head) + (f".{rest}" if rest else "")
                problems.append(f"{arg}: {p['message']}")
    if problems:
        raise UsageError(f"Controller: {'; '.join(problems)}")
    c, qp = done
    Hm = np.array(qp.H_matrix() if Hn is None else Hn, dtype=float)
    return c.kind, c.kp, c.kd, 0.5 * (Hm + Hm.T), qp.lambda_, qp.fallback, qp.backend


def _input_weight(H: Any, n: int) -> tuple[np.ndarray | None, str]:
    """``H`` as an ``n x n`` SPD matrix from the forms ``qp.H`` takes (None or ``"identity"``, a
    positive number, ``n`` positive diagonal entries, a symmetric positive definite ``n x n``
    matrix); ``(None, why)`` for anything else."""
    if isinstance(H, np.ndarray) and H.ndim == 0:
        H = H.item()  # a 0-d array is its number (as qp.H reads H.tolist())
    if H is None or (isinstance(H, str) and H == "identity"):
        return np.eye(n), ""
    if isinstance(H, str):
        pass  # not a number, not a matrix: the message below
    elif _is_real(H):
        try:
            s = float(H)
        except (OverflowError, TypeError, ValueError):
            s = math.nan
        if math.isfinite(s) and s > 0.0:
            return s * np.eye(n), ""
    else:
        try:
            a: np.ndarray | None = as_real_array(H, "H", "Controller")
        except StateError:
            a = None
        if a is not None and np.isfinite(a).all():
            if a.shape == (n,) and np.all(a > 0.0):
                return np.diag(a), ""
            if a.shape == (n, n):
                scale = float(np.max(np.abs(a)))
                if float(np.max(np.abs(a - a.T))) <= _models.SYMMETRY_RTOL * scale:
                    if np.linalg.eigvalsh(0.5 * (a + a.T))[0] > 0.0:
                        return a, ""
    return None, (
        f"expected 'identity', a positive number, a list of {n} positive diagonal entries or a "
        f"symmetric positive definite {n}x{n} matrix (the manifold has {n} inputs), got "
        f"{_show(H)}"
    )


def _check_objects(
    manifold: Any,
    constraints: Any,
    clf: Any,
    reference: Any,
    tolerances: Any,
    compiled: Any,
    spec: Any,
) -> None:
    """The numerical objects must be the built ones (else :class:`UsageError` naming them)."""
    for name, x, cls in (
        ("manifold", manifold, Manifold),
        ("constraints", constraints, ConstraintSet),
        ("clf", clf, CLFParams),
        ("reference", reference, ReferenceTrajectory),
        ("tolerances", tolerances, Tolerances),
    ):
        if not isinstance(x, cls):
            raise UsageError(
                f"Controller: {name}: expected a {cls.__name__}, got {type(x).__name__}; build "
                f"controllers with compile_spec, or pass the {name} of one"
            )
    if spec is not None and not isinstance(spec, _models.Spec):
        raise UsageError(
            f"Controller: spec: expected None or a Spec (load_spec / loads_spec), got "
            f"{type(spec).__name__}"
        )
    if not isinstance(compiled, bool | np.bool_):
        raise UsageError(f"Controller: compiled: expected True or False, got {_show(compiled)}")
    try:
        constraints.with_manifold(manifold)  # the balls' centres have the manifold's shape
        for blk in constraints.blocks:
            if blk.shape.name not in shape_names():
                continue  # a user's own Shape: its methods take the manifold
            on = shape_entry(blk.shape.name).manifolds
            if on is not None and manifold_entry(manifold).name not in on:
                raise UsageError(
                    f"shape {blk.shape.name!r} is defined on {', '.join(sorted(on))} only, not "
                    f"on {manifold.name}"
                )
    except UsageError as err:
        raise UsageError(f"Controller: constraints: {err}") from None


def _check_bounds(bounds: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        pair = tuple(as_real_array(b, "bounds", "Controller") for b in bounds)
    except (StateError, TypeError):
        pair = ()
    if (
        len(pair) != 2
        or any(b.shape != (n,) for b in pair)
        or not (np.all(np.isfinite(pair[0])) and np.all(np.isfinite(pair[1])))
        or np.any(pair[0] > pair[1])
    ):
        raise UsageError(
            f"Controller: bounds: expected (u_min, u_max), two finite {n}-vectors with "
            f"u_min <= u_max, got {_show(bounds) if not pair else show([b.tolist() for b in pair])}"
        )
    return cast("tuple[np.ndarray, np.ndarray]", (_read_only(pair[0]), _read_only(pair[1])))


def _read_only(a: Any) -> np.ndarray:
    out = np.array(a, dtype=float)  # a copy: the caller's array is left alone
    out.setflags(write=False)
    return out


def _frozen_constraints(cs: ConstraintSet, man: Manifold) -> ConstraintSet:
    # a ConstraintSet is immutable with read-only private arrays: sharing it is safe; its
    # legacy balls are bound to the manifold (for describe)
    return cs.with_manifold(man)


def min_norm_feedback(
    psi0: np.ndarray, c: np.ndarray, H_inv: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form hard CLF (clf_min_norm, MATH.md section 4), batched over leading axes.

    ``v = -max(0, c) H^-1 psi0 / (psi0^T H^-1 psi0)``; where ``psi0^T H^-1 psi0 <=
    clf_degenerate`` (on D_CLF) ``v = 0`` and the row is feasible iff ``c <= 0``; non-finite
    inputs give ``v = 0`` and infeasible (the semantics of
    :func:`geocbf_spec.compiler.clf_min_norm`, vectorised).
    """
    Hp = matvec(H_inv, psi0)
    qn = dot(psi0, Hp)
    c = np.asarray(c, dtype=float)
    # a finite psi0^T H^-1 psi0 implies a finite H^-1 psi0 (an inf or NaN entry makes it NaN/inf)
    finite = np.isfinite(qn) & np.isfinite(c)
    if not finite.all():
        Hp = np.where(finite[..., None], Hp, 0.0)
    regular = qn > DEFAULT.clf_degenerate
    push = finite & regular & (c > 0.0)
    scale = np.where(push, -c / np.where(push, qn, 1.0), 0.0)
    return Hp * scale[..., None], finite & (regular | (c <= 0.0))


def closed_form_status(feasible: Any, saturated: Any) -> Any:
    """Status of a closed-form law: ``infeasible_fallback`` / ``saturated`` / ``optimal``.

    Works on scalars (returns a str) and on arrays (returns an array of str).
    """
    if isinstance(feasible, bool | np.bool_) and isinstance(saturated, bool | np.bool_):
        if not feasible:
            return "infeasible_fallback"
        return "saturated" if saturated else "optimal"
    out = np.where(
        np.logical_not(feasible),
        "infeasible_fallback",
        np.where(saturated, "saturated", "optimal"),
    )
    return out.astype(object)
