"""The QP layer, backend independent: structure, data, result, row scaling, checks, fallbacks.

MATH.md section 4 is the contract. Every backend solves the same *canonical scaled problem*
(see :class:`QPWorkspace`)::

    minimise   1/2 z^T P z + f^T z      subject to   A z <= b        (multipliers mu >= 0)

with ``z = [v, delta]`` (``z = v`` for the safety filter), ``v`` in R^n (``n`` the input
dimension, :attr:`QPStructure.input_dim`: the manifold's ``input_dim``). Every row is one-sided
-- the box ``lower <= v <= upper`` is written as 2n rows -- so a multiplier's sign is known a
priori and the KKT test is three dot products (``P z + f + A^T mu = 0``, ``mu >= 0``,
``mu . (b - A z) = 0``).

Scaling (why): the cubic term ``mu h^3`` makes right-hand sides of inactive rows ~1e4, and rows
whose coefficients are tiny are close to the singular set D. Dividing each CBF row by the norm of
its v-coefficients makes every row's slack a distance in v-space, so one absolute tolerance means
the same thing for every row and every state. The CLF row is divided by the norm of its *whole*
coefficient vector ``sqrt(|psi0|^2 + 1)``: it is >= 1, so the row never degenerates, even on
D_CLF where ``psi0 = 0`` (the delta coefficient keeps it well defined), and it is an equivalent
problem (dividing only the v-part would change it).

The backends only provide ``_solve_qp`` / ``_solve_lp`` on the canonical arrays; everything that
decides what the caller sees -- acceptance checks, statuses, the least-violation LP and the
relaxed second stage, the zero fallback -- lives here, once, so the two backends cannot drift.
"""

from __future__ import annotations

import math
import operator
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, Protocol, cast

import numpy as np
from numpy.typing import ArrayLike

from geocbf_spec.tolerances import DEFAULT, Tolerances

__all__ = [
    "FALLBACKS",
    "KINDS",
    "QP_DEFAULT",
    "STATUSES",
    "Backend",
    "QPData",
    "QPResult",
    "QPStructure",
    "QPTolerances",
    "clf_min_norm",
]

Kind = Literal["clf_qp", "clf_cbf_qp", "safety_filter"]
Fallback = Literal["zero", "least_violation"]
Status = Literal["optimal", "infeasible_fallback", "solver_error_fallback", "inaccurate_fallback"]

KINDS: tuple[str, ...] = ("clf_qp", "clf_cbf_qp", "safety_filter")
FALLBACKS: tuple[str, ...] = ("zero", "least_violation")
STATUSES: tuple[str, ...] = (
    "optimal",
    "infeasible_fallback",
    "solver_error_fallback",
    "inaccurate_fallback",
)

BIG = 1e30
"""daqp's "no bound" (it treats ``|b| >= 1e30`` as absent): the constant lower side of every row."""

# Raw solver outcome, as a backend reports it (before any of our checks).
OPTIMAL = "optimal"
INFEASIBLE = "infeasible"  # the solver claims infeasibility (we confirm it with the LP)
INACCURATE = "inaccurate"  # iteration limit, "optimal_inaccurate", or our checks failed
ERROR = "error"  # the solver raised, or returned an unusable status

_BASE_STATUS: dict[str, Status] = {
    INFEASIBLE: "infeasible_fallback",
    INACCURATE: "inaccurate_fallback",
    ERROR: "solver_error_fallback",
}

_max = np.maximum.reduce  # ~2x cheaper than ndarray.max() on tiny arrays; propagates NaN


@dataclass(frozen=True)
class QPTolerances:
    """Tolerances of the QP layer beyond :class:`geocbf_spec.tolerances.Tolerances`.

    All are absolute and in units of the *scaled* rows (a slack of a unit-norm row is a distance
    in v-space, in input units).
    """

    active: float = 1e-6
    """A CBF row is reported active when its scaled slack satisfies ``|s| <= active``."""
    feasible: float = 5e-8
    """The hard rows count as satisfiable when the least-violation LP gives ``t* <= feasible``.

    Half of ``qp_residual``: a solution of the rows relaxed by ``t* + lv_margin`` then still passes
    the ``qp_residual`` acceptance test against the unrelaxed rows."""
    lv_margin: float = 1e-9
    """Second stage of least_violation: rows are relaxed by ``t* + lv_margin * (1 + t*)``.

    Without a margin the relaxed feasible set can be a single point (the LP's vertex), and any
    rounding in t* makes the second QP infeasible."""
    daqp_primal_tol: float = 1e-9
    """daqp's ``primal_tol``. Its default (1e-6) lets returned points violate rows by up to 1e-6,
    ten times our ``qp_residual``; with unit rows 1e-9 is far above rounding (~1e-12 for
    right-hand sides of 1e4) and far below the acceptance test."""
    daqp_iter_limit: int = 1000
    """daqp iteration cap (an (n + 1)-variable QP needs a handful; hitting it means cycling)."""
    clarabel_settings: tuple[tuple[str, float | int], ...] = (
        ("tol_gap_abs", 1e-10),
        ("tol_gap_rel", 1e-10),
        ("tol_feas", 1e-10),
        ("tol_ktratio", 1e-8),
        ("tol_infeas_abs", 1e-14),
        ("tol_infeas_rel", 1e-14),
        ("max_iter", 200),
    )
    """Clarabel settings of the reference backend. Clarabel's feasibility test is relative to
    ``|b|``; with right-hand sides ~1e4 its default 1e-8 allows absolute violations ~1e-4, which
    our 1e-7 residual test would (rightly) reject. With its default infeasibility tolerances
    (1e-8) it declared ~7% of feasible random QPs whose solution has |v| > 1e3 infeasible;
    1e-14 removed every such case in 1293 (a true infeasibility certificate is still found)."""


QP_DEFAULT = QPTolerances()


@dataclass(frozen=True, eq=False)
class QPStructure:
    """What is fixed when a controller is compiled: the shape and weights of the QP.

    Parameters
    ----------
    kind
        ``"clf_qp"`` (relaxed CLF row only), ``"clf_cbf_qp"`` (the paper: relaxed CLF row and hard
        CBF rows) or ``"safety_filter"`` (track ``v_ref`` subject to the CBF rows; no delta).
    H
        (n, n) symmetric positive definite weight on ``v``.
    lam
        Weight ``lambda > 0`` of ``delta^2`` (used when the CLF row exists; ignored otherwise).
    n_cbf
        Number ``l >= 0`` of CBF rows (must be 0 for ``clf_qp``).
    has_bounds
        Whether per-step box bounds ``lower <= v <= upper`` are given.
    fallback
        What to apply when the hard rows cannot be satisfied: ``"zero"`` (``v = 0``, clipped into
        the bounds) or ``"least_violation"``.
    input_dim
        The input dimension ``n`` (the manifold's ``input_dim``); ``H`` must be ``(n, n)``. None
        (the default) takes it from ``H``'s shape.

    Raises
    ------
    ValueError
        On any invalid field, naming it and the fix.
    """

    kind: Kind
    H: np.ndarray
    lam: float = 1.0
    n_cbf: int = 0
    has_bounds: bool = False
    fallback: Fallback = "zero"
    input_dim: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"QPStructure.kind: expected one of {KINDS}, got {self.kind!r}")
        if self.fallback not in FALLBACKS:
            raise ValueError(
                f"QPStructure.fallback: expected one of {FALLBACKS}, got {self.fallback!r}"
            )
        nu = self.input_dim
        if nu is not None:
            try:
                ok = not isinstance(nu, bool) and operator.index(nu) >= 1
            except TypeError:
                ok = False
            if not ok:
                raise ValueError(
                    f"QPStructure.input_dim: expected an integer >= 1 (the number of inputs), "
                    f"got {nu!r:.60}"
                )
        H = np.array(self.H, dtype=float)
        want = f"{nu}x{nu}" if nu is not None else "square n x n (n >= 1 inputs)"
        if nu is None and H.ndim == 2 and H.shape[0] >= 1:
            nu = H.shape[0]  # the input dimension is H's
        if nu is None or H.shape != (nu, nu) or not np.all(np.isfinite(H)):
            raise ValueError(f"QPStructure.H: expected a finite {want} matrix, got shape {H.shape}")
        object.__setattr__(self, "input_dim", int(nu))
        if not np.allclose(H, H.T, rtol=1e-12, atol=1e-12 * max(1.0, float(np.abs(H).max()))):
            raise ValueError("QPStructure.H: expected a symmetric matrix; symmetrise it")
        H = 0.5 * (H + H.T)
        try:
            np.linalg.cholesky(H)
        except np.linalg.LinAlgError:
            raise ValueError(
                "QPStructure.H: expected a positive definite matrix (Cholesky failed); "
                f"eigenvalues {np.linalg.eigvalsh(H)}"
            ) from None
        H.setflags(write=False)
        object.__setattr__(self, "H", H)
        lam = float(self.lam)
        if self.kind != "safety_filter" and not (math.isfinite(lam) and lam > 0.0):
            raise ValueError(f"QPStructure.lam: expected a finite lambda > 0, got {self.lam!r}")
        object.__setattr__(self, "lam", lam)
        n = self.n_cbf
        if isinstance(n, bool) or int(n) != n or n < 0:
            raise ValueError(f"QPStructure.n_cbf: expected an integer >= 0, got {n!r}")
        object.__setattr__(self, "n_cbf", int(n))
        if self.kind == "clf_qp" and self.n_cbf:
            raise ValueError(
                f"QPStructure.n_cbf: clf_qp has no CBF rows, got n_cbf={self.n_cbf}; "
                "use kind='clf_cbf_qp' or pass n_cbf=0"
            )
        object.__setattr__(self, "has_bounds", bool(self.has_bounds))

    @property
    def has_clf(self) -> bool:
        """Whether the problem has the relaxed CLF row and the variable ``delta``."""
        return self.kind != "safety_filter"

    @property
    def n_input(self) -> int:
        """The input dimension ``n`` (:attr:`input_dim`, resolved: always an int)."""
        return cast(int, self.input_dim)


@dataclass(slots=True)
class QPData:
    """Per-step data of the QP (plain arrays; never validated on the hot path).

    Parameters
    ----------
    psi0
        (n,) u-coefficients of dV/dt (CLF row ``psi0.v - delta <= -c``); ignored by
        ``safety_filter``.
    c
        ``psi0.u_ff + psi1 + eta V``; ignored by ``safety_filter``.
    phi0
        (l, n) u-coefficients of the CBF rows ``-phi0_i.v <= d_i``.
    d
        (l,) ``phi0_i.u_ff + phi1_i + mu_i h_i^3``.
    lower, upper
        (n,) bounds on ``v`` (``u_min - u_ff``, ``u_max - u_ff``), or None without bounds.
    v_ref
        (n,) target of ``safety_filter``; None means zeros; ignored by the CLF kinds.

    ``n`` is :attr:`QPStructure.input_dim`.
    """

    psi0: np.ndarray
    c: float
    phi0: np.ndarray
    d: np.ndarray
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    v_ref: np.ndarray | None = None

    def validate(self, structure: QPStructure) -> None:
        """Check shapes and bounds against ``structure`` (compile time / debugging, not per step).

        Raises
        ------
        ValueError
            Naming the offending field, the expected and the given shape.
        """

        def shape(name: str, x: ArrayLike | None, expected: tuple[int, ...]) -> None:
            got = np.shape(x) if x is not None else None
            if got != expected:
                raise ValueError(f"QPData.{name}: expected shape {expected}, got {got}")

        l = structure.n_cbf
        n = structure.n_input
        if structure.has_clf:
            shape("psi0", self.psi0, (n,))
            shape("c", self.c, ())
        shape("phi0", self.phi0, (l, n))
        shape("d", self.d, (l,))
        if structure.has_bounds:
            shape("lower", self.lower, (n,))
            shape("upper", self.upper, (n,))
            if np.any(np.asarray(self.lower) > np.asarray(self.upper)):
                raise ValueError(
                    f"QPData.lower/upper: expected lower <= upper, got {self.lower} > {self.upper}"
                )
        if structure.kind == "safety_filter" and self.v_ref is not None:
            shape("v_ref", self.v_ref, (n,))


@dataclass(slots=True)
class QPResult:
    """Outcome of one QP step. Never contains NaN in ``v``, ``delta`` or ``residual``.

    Attributes
    ----------
    v
        (n,) feedback (``u = u_ff + v``).
    delta
        CLF relaxation (0 for ``safety_filter``).
    status
        ``"optimal"`` (verified: residual and KKT within tolerance), ``"infeasible_fallback"``
        (hard rows unsatisfiable; ``fallback`` applied), ``"solver_error_fallback"`` (a solver
        raised / returned an unusable status), ``"inaccurate_fallback"`` (iteration limit,
        "optimal_inaccurate", or a claimed optimum that failed our checks).
    feasible
        Whether the hard rows (CBF rows and bounds) are satisfiable, as established by a verified
        solve. False when it could not be established.
    active
        (l,) bool, CBF rows with ``|scaled slack| <= QPTolerances.active`` at ``v``.
    residual
        Max violation of the scaled rows (bounds, CLF, CBF) recomputed from ``(v, delta)``; inf
        if the data were not finite.
    kkt
        Relative KKT residual (stationarity and complementarity) of the last QP solve that
        produced ``v``; NaN when none did (zero fallback).
    iterations
        Solver iterations, summed over every solve of this step.
    solve_time
        Wall time of the whole step in the QP layer (s).
    message
        Empty when optimal; otherwise what happened and what was applied.
    fallback
        The fallback applied (``"zero"`` / ``"least_violation"``), None when optimal.
    least_violation
        ``t*``, the verified value of the least-violation LP (the smallest uniform relaxation of
        the scaled CBF rows that makes them satisfiable), when the recovery solved it; None
        otherwise (optimal steps, a zero fallback of certified infeasibility, a failed LP).
    """

    v: np.ndarray
    delta: float
    status: Status
    feasible: bool
    active: np.ndarray
    residual: float
    kkt: float
    iterations: int
    solve_time: float
    message: str = ""
    fallback: str | None = None
    least_violation: float | None = None


class Backend(Protocol):
    """A QP backend: compiled once from a :class:`QPStructure`, solves one step per call."""

    structure: QPStructure
    name: str

    def __init__(self, structure: QPStructure) -> None: ...

    def solve(self, data: QPData) -> QPResult:
        """Solve one step; never raises for numerical reasons, never returns NaN."""
        ...


def clf_min_norm(psi0: np.ndarray, c: float, H_inv: np.ndarray) -> tuple[np.ndarray, bool]:
    """Closed-form hard-CLF controller (MATH.md section 4).

    ``v = -max(0, c) H^-1 psi0 / (psi0^T H^-1 psi0)``, the H-minimum-norm v with
    ``psi0.v <= -c``.

    Parameters
    ----------
    psi0
        (n,) u-coefficients of dV/dt.
    c
        ``psi0.u_ff + psi1 + eta V``.
    H_inv
        (n, n) inverse of the (SPD) weight H.

    Returns
    -------
    v, feasible
        Where ``psi0^T H^-1 psi0 <= clf_degenerate`` (on D_CLF) ``v = 0`` and ``feasible`` is
        ``c <= 0``. Non-finite inputs give ``v = 0``, ``feasible = False``.
    """
    psi0 = np.asarray(psi0, dtype=float)
    Hp = np.asarray(H_inv, dtype=float) @ psi0
    q = float(psi0 @ Hp)
    c = float(c)
    if not (math.isfinite(q) and math.isfinite(c) and np.all(np.isfinite(Hp))):
        return np.zeros(Hp.shape), False
    if q <= DEFAULT.clf_degenerate:
        return np.zeros(Hp.shape), c <= 0.0
    if c <= 0.0:
        return np.zeros(Hp.shape), True
    return Hp * (-c / q), True


_OUTCOMES = (OPTIMAL, INFEASIBLE, INACCURATE, ERROR)


def _unpack(solved: object) -> tuple[object, object, str, int, str]:
    """A backend's ``(z, mu, outcome, iterations, message)``, whatever it returned.

    Anything but a 5-tuple with a known outcome is an ``"error"`` outcome; iterations that are
    not a non-negative integer count as 0 (the arrays are checked by :func:`_answer`).
    """
    if type(solved) is not tuple or len(solved) != 5:
        return None, None, ERROR, 0, f"unusable solver output {type(solved).__name__}"
    z, lam, outcome, iters, msg = solved
    if not (type(outcome) is str and outcome in _OUTCOMES):
        return z, lam, ERROR, 0, f"unknown solver outcome {outcome!r:.60}"
    if type(iters) is not int:
        try:
            iters = operator.index(iters)  # type: ignore[call-overload]
        except TypeError:
            iters = 0
    return z, lam, outcome, max(iters, 0), msg if type(msg) is str else repr(msg)[:200]


def _answer(
    z: object, lam: object, n: int, m: int
) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """The solver's ``(z, mu)`` as fresh float64 arrays of shapes ``(n,)`` and ``(m,)``.

    ``(None, None, why)`` for anything else (None, wrong shapes, complex, strings, objects):
    an answer that cannot be checked is never accepted, and never raises.
    """
    out = []
    for name, x, size in (("z", z, n), ("mu", lam, m)):
        try:
            a = np.asarray(x)
        except Exception as exc:  # an arbitrary object from the solver
            return None, None, f"{name}: {type(exc).__name__}"
        if a.dtype.kind not in "fiu" or a.shape != (size,):
            return None, None, f"{name} of dtype {a.dtype} and shape {a.shape}, expected ({size},)"
        out.append(np.array(a, dtype=np.float64))  # a copy: later solver writes cannot reach it
    return out[0], out[1], ""


def _buffer(*shapes: tuple[int, ...]) -> tuple[np.ndarray, list[np.ndarray]]:
    """One zeroed byte buffer and C-contiguous views of it: float64 arrays of the given shapes,
    in order, then an int32 array of ``shapes[-1]`` (daqp's ``sense``).

    One buffer, so that a fresh copy of every array a solver is handed is one slice assignment
    (~0.3 us; each separate ``np.copyto`` costs ~0.45 us).
    """
    nbytes = [8 * math.prod(s) for s in shapes] + [4 * math.prod(shapes[-1])]
    buf = np.zeros(sum(nbytes), dtype=np.uint8)
    views, o = [], 0
    for k, (shape, size) in enumerate(zip((*shapes, shapes[-1]), nbytes, strict=True)):
        dtype = np.float64 if k < len(shapes) else np.int32
        views.append(buf[o : o + size].view(dtype).reshape(shape))
        o += size
    return buf, views


@dataclass(slots=True)
class _Solution:
    """A verified solve of one of the subproblems (internal)."""

    z: np.ndarray
    kkt: float
    iterations: int


class QPWorkspace:
    """Canonical scaled arrays of one compiled problem, filled in place every step.

    Everything is allocated here, once; ``load`` and ``check`` only write into existing buffers
    (views too are made at construction: even a slice costs ~0.2 us on the hot path, and every
    numpy call ~0.5 us, so the hot path is written call by call).

    Canonical problem (all rows one-sided, multipliers ``mu >= 0``)::

        minimise 1/2 z^T P z + f^T z   s.t.   A z <= b
        KKT:  P z + f + A^T mu = 0,  mu >= 0,  mu . (b - A z) = 0

    Rows, in order: the box ``v <= upper`` (n) and ``-v <= -lower`` (n) when bounded; the CLF row
    ``(psi0.v - delta)/n_c <= -c/n_c`` with ``n_c = sqrt(1 + |psi0|^2)``; the CBF rows
    ``-(phi0_i/|phi0_i|).v <= d_i/|phi0_i|``. A dropped (degenerate, ``d_i >= 0``) row is
    ``0 <= 1``.
    """

    def __init__(self, structure: QPStructure, tol: Tolerances, qtol: QPTolerances) -> None:
        s = structure
        self.structure = s
        self.tol = tol
        self.qtol = qtol
        self.has_clf = s.has_clf
        self.sf = not s.has_clf
        self.nu = nu = s.n_input  # the input dimension: v in R^nu
        self.n = n = nu + 1 if self.has_clf else nu  # variables: z = [v, delta] or v
        self.mb = mb = 2 * nu if s.has_bounds else 0
        self.mc = mc = 1 if self.has_clf else 0
        self.l = l = s.n_cbf
        self.M = M = mb + mc + l
        self.i_clf = mb  # row of the CLF (when present)
        self.i_cbf = mb + mc  # first CBF row

        # The problem's arrays (P, f, A, b, daqp's blower) are views of one buffer, what every
        # check reads; a solver is only ever handed a fresh copy of it (see ``solver_qp``), so
        # a solver that writes into its inputs cannot change the data its answer is checked on.
        qp_shapes = ((n, n), (n,), (M, n), (M,), (M,))
        self._qp_buf, (self.P, self.f, self.A, self.b, self.b_lower, self.sense) = _buffer(
            *qp_shapes
        )
        self._qp_copy, solver = _buffer(*qp_shapes)
        self._qp_args = tuple(solver)
        self.P[:nu, :nu] = s.H
        if self.has_clf:
            self.P[nu, nu] = s.lam
        self.lam_max = float(np.linalg.eigvalsh(self.P).max())
        self.negH = -np.asarray(s.H)
        if mb:
            self.A[0:nu, 0:nu] = np.eye(nu)
            self.A[nu:mb, 0:nu] = -np.eye(nu)
        self.AT = self.A.T
        self.b_lower.fill(-BIG)  # daqp's blower: constant, never rewritten
        # views
        self.b_hi = self.b[0:nu] if mb else None
        self.b_lo = self.b[nu:mb] if mb else None  # holds -lower
        self.A_clf = self.A[mb] if self.has_clf else None
        self.A_cbf = self.A[self.i_cbf :, :nu]  # holds -phi0_i / |phi0_i|
        self.b_cbf = self.b[self.i_cbf :]  # holds d_i / |phi0_i|
        # scratch
        self._ones = np.ones(nu)
        self._sq = np.empty((l, nu))
        self.nrm = np.empty(l)
        self._nneg = np.empty(l)
        self._nneg_col = self._nneg[:, None]
        self._w = np.empty(M)
        self._viol = np.empty(M)  # A z - b
        self._viol_cbf = self._viol[self.i_cbf :]
        self._Pz = np.empty(n)
        self._g = np.empty(n)
        self._neg_active = -qtol.active
        # degenerate-row bookkeeping (only touched off the hot path)
        self.any_dropped = False
        self.dropped = np.zeros(l, dtype=bool)
        self.data: QPData | None = None

        # Least-violation LP over x = [v, t]: min t s.t. -a_i.v - t <= r_i, -t <= 0, the box.
        mlp = mb + 1 + l
        nlp = nu + 1  # x = [v, t]; t is x[nu]
        self.lp_i_cbf = mb + 1
        lp_shapes = ((nlp, nlp), (nlp,), (mlp, nlp), (mlp,), (mlp,))
        self._lp_buf, lp = _buffer(*lp_shapes)
        self.lp_P, self.lp_f, self.lp_A, self.lp_b, self.lp_b_lower, self.lp_sense = lp
        self._lp_copy, solver = _buffer(*lp_shapes)
        self._lp_args = tuple(solver)
        self.lp_f[nu] = 1.0
        if mb:
            self.lp_A[0:nu, 0:nu] = np.eye(nu)
            self.lp_A[nu:mb, 0:nu] = -np.eye(nu)
        self.lp_A[mb, nu] = -1.0
        self.lp_A[mb + 1 :, nu] = -1.0
        self.lp_b_lower.fill(-BIG)

    # ------------------------------------------------------------------ solver inputs
    def solver_qp(self) -> tuple[np.ndarray, ...]:
        """Fresh copies of ``(P, f, A, b, b_lower, sense)`` to hand to a solver.

        Nothing a solver does to them reaches the arrays its answer is checked on (~0.3 us).
        """
        self._qp_copy[:] = self._qp_buf
        return self._qp_args

    def solver_lp(self) -> tuple[np.ndarray, ...]:
        """Fresh copies of the least-violation LP's arrays (as :meth:`solver_qp`)."""
        self._lp_copy[:] = self._lp_buf
        return self._lp_args

    def solver_buffers(self) -> tuple[tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]], ...]:
        """``((buffer, solver_copy, solver_arrays), ...)`` of the QP and the LP, in that order.

        What :meth:`solver_qp` / :meth:`solver_lp` copy and return, for the compiled step
        (:mod:`geocbf_spec.fast`), which does that copy itself before its own solver call.
        """
        return (
            (self._qp_buf, self._qp_copy, self._qp_args),
            (self._lp_buf, self._lp_copy, self._lp_args),
        )

    # ------------------------------------------------------------------ loading
    def load(self, data: QPData) -> int:
        """Scale ``data`` into the canonical arrays.

        Returns
        -------
        int
            -1, or the index of the first degenerate CBF row (``|phi0_i| < degenerate_row``)
            with ``d_i < 0`` -- a point of D where the hard problem is infeasible.
        """
        self.data = data
        if self.mb:
            assert self.b_hi is not None and self.b_lo is not None  # views exist when mb
            if TYPE_CHECKING:  # static claim only: a None bound must still raise TypeError below
                assert data.upper is not None and data.lower is not None  # (-> data.validate)
            np.copyto(self.b_hi, data.upper)
            np.negative(data.lower, out=self.b_lo)
        if self.has_clf:
            assert self.A_clf is not None  # the CLF row view exists when has_clf
            ps = data.psi0.tolist()  # scalar work is cheaper in Python than in numpy
            s2 = 1.0
            for p in ps:  # 1 + p0^2 + p1^2 + ..., summed in that order
                s2 += p * p
            inv = 1.0 / math.sqrt(s2)
            row = [p * inv for p in ps]
            row.append(-inv)
            self.A_clf[:] = row
            self.b[self.i_clf] = -float(data.c) * inv
        elif data.v_ref is None:
            self.f.fill(0.0)
        else:
            # 1/2 (v - v_ref)^T H (v - v_ref) = 1/2 v^T H v - (H v_ref)^T v + const
            np.dot(self.negH, data.v_ref, out=self.f)
        if self.l:
            phi0 = data.phi0
            nrm = self.nrm
            np.multiply(phi0, phi0, out=self._sq)
            np.dot(self._sq, self._ones, out=nrm)
            np.sqrt(nrm, out=nrm)
            if self.any_dropped:  # rows dropped last step are rewritten below; reset the flags
                self.dropped.fill(False)
                self.any_dropped = False
            # A NaN norm may slip past the builtin min: it then propagates into A and the checks
            # reject the solution (and the recovery path re-checks finiteness).
            if not min(nrm.tolist()) >= self.tol.degenerate_row:
                return self._load_degenerate(phi0, data.d)
            np.divide(data.d, nrm, out=self.b_cbf)
            np.negative(nrm, out=self._nneg)
            np.divide(phi0, self._nneg_col, out=self.A_cbf)
        return -1

    def _load_degenerate(self, phi0: np.ndarray, d: np.ndarray) -> int:
        """Row-by-row scaling when some row is (numerically) a point of D."""
        first_bad = -1
        eps = self.tol.degenerate_row
        phi0 = np.asarray(phi0, dtype=float)
        d = np.asarray(d, dtype=float)
        for i in range(self.l):
            n_i = self.nrm[i]
            if n_i < eps:
                # phi0_i ~ 0: the row reads 0 <= d_i whatever v is. Drop it (the inert row
                # 0 <= 1 keeps every array's shape) and remember whether it holds.
                self.dropped[i] = True
                self.A_cbf[i] = 0.0
                self.b_cbf[i] = 1.0
                if not d[i] >= 0.0 and first_bad < 0:
                    first_bad = i
            else:
                # NaN rows are scaled as usual: NaN propagates and the checks reject it
                self.A_cbf[i] = phi0[i] / -n_i
                self.b_cbf[i] = d[i] / n_i
        self.any_dropped = bool(self.dropped.any())
        return first_bad

    def data_finite(self) -> bool:
        """Whether the canonical arrays are finite and below BIG (checked off the hot path)."""
        return bool(
            np.all(np.isfinite(self.A))
            and np.all(np.isfinite(self.f))
            and np.all(np.abs(self.b) < BIG)  # False for NaN and inf too
        )

    # ------------------------------------------------------------------ checks
    def check(self, z: np.ndarray, mu: np.ndarray) -> tuple[float, float]:
        """Primal residual and relative KKT residual of ``(z, mu)`` on the canonical arrays.

        Returns
        -------
        residual, kkt
            ``residual`` = ``max(0, max_i (A z - b)_i)``, the largest violation of a scaled row.
            ``kkt`` = the largest of: stationarity ``|P z + f + A^T mu|_2``, and dual
            infeasibility ``max(0, -min mu)``, both relative to ``1 + sqrt(lam_max(P) z^T P z)``
            (the size of the gradient), and the complementarity gap ``|mu . (b - A z)|``
            relative to ``1 + z^T P z``. With primal feasibility, these bound the
            sub-optimality. NaN anywhere gives NaN (callers compare with ``<=``, rejecting it).
        """
        Pz = np.dot(self.P, z, out=self._Pz)
        zPz = float(np.dot(z, Pz))
        if self.M:
            w = np.dot(self.A, z, out=self._w)
            viol = np.subtract(w, self.b, out=self._viol)
            residual = max(viol.tolist())  # NaN in viol is caught by the gap below
            if residual < 0.0:
                residual = 0.0
            g = np.dot(self.AT, mu, out=self._g)
            np.add(g, Pz, out=g)
            gap = -float(np.dot(mu, viol)) / (1.0 + abs(zPz))
            dual = -min(mu.tolist())
        else:
            residual = 0.0
            g = self._g
            np.copyto(g, Pz)
            gap = 0.0
            dual = 0.0
        if self.sf:
            np.add(g, self.f, out=g)
        gscale = 1.0 + math.sqrt(self.lam_max * abs(zPz))
        stat = math.sqrt(float(np.dot(g, g))) / gscale
        if gap < 0.0:
            gap = -gap
        dual = dual / gscale if dual > 0.0 else 0.0
        total = stat + gap + dual + zPz  # NaN-propagating: the builtin max below is not
        if total != total:
            return residual, math.nan
        return residual, max(stat, gap, dual)

    def residual(self, z: np.ndarray) -> float:
        """Max violation of the (unrelaxed) scaled rows at ``z``; inf if not finite."""
        if not np.all(np.isfinite(z)):
            return math.inf
        if not self.M:
            return 0.0
        r = float(max(_max(self.A @ z - self.b), 0.0))
        return r if math.isfinite(r) else math.inf

    def cbf_slack(self, v: np.ndarray) -> np.ndarray:
        """Scaled slacks ``b_i - A_i v`` of the CBF rows (dropped rows: their raw ``d_i``)."""
        s = self.b_cbf - self.A_cbf @ v
        if self.any_dropped:
            d = np.asarray(self.data.d, dtype=float)  # type: ignore[union-attr]
            s[self.dropped] = d[self.dropped]
        return s

    def check_lp(self, x: np.ndarray, mu: np.ndarray) -> tuple[float, float]:
        """Primal residual and KKT residual of the least-violation LP, both relative to 1 + t.

        Relative (unlike ``check``): the LP's value t* is itself a violation of the order of the
        right-hand sides (up to ~1e4), and only its relative accuracy matters -- the value used
        downstream is re-evaluated at the LP's point anyway. The cost e_t has unit norm, so
        stationarity needs no scale.
        """
        viol = self.lp_A @ x - self.lp_b
        scale = 1.0 + abs(float(x[self.nu]))
        residual = max(float(_max(viol)), 0.0) / scale
        stat = float(_max(np.abs(self.lp_f + self.lp_A.T @ mu)))
        gap = abs(float(mu @ viol)) / scale
        dual = max(-float(np.min(mu)), 0.0)
        if not math.isfinite(stat + gap + dual + residual):
            return math.nan, math.nan
        return residual, max(stat, gap, dual)

    def load_lp(self) -> None:
        """Copy the scaled CBF rows and the box into the least-violation LP arrays."""
        self.lp_A[self.lp_i_cbf :, : self.nu] = self.A_cbf
        self.lp_b[self.lp_i_cbf :] = self.b_cbf
        if self.mb:
            self.lp_b[: self.mb] = self.b[: self.mb]

    # ------------------------------------------------------------------ results
    def optimal_result(
        self, z: np.ndarray, residual: float, kkt: float, iterations: int, t0: float
    ) -> QPResult:
        """Hot-path result; ``check`` must have run on ``z`` just before (reuses its buffers)."""
        # slack s = -viol; at a verified point viol <= qp_residual < active, so
        # |s| <= active  <=>  viol >= -active: one numpy call
        active = np.greater_equal(self._viol_cbf, self._neg_active)
        if self.any_dropped:
            d = np.asarray(self.data.d, dtype=float)  # type: ignore[union-attr]
            active[self.dropped] = np.abs(d[self.dropped]) <= self.qtol.active
        nu = self.nu
        return QPResult(
            z[:nu],
            float(z[nu]) if self.has_clf else 0.0,
            "optimal",
            True,
            active,
            residual,
            kkt,
            iterations,
            time.perf_counter() - t0,
        )

    def general_result(
        self,
        v: np.ndarray,
        delta: float | None,
        status: Status,
        feasible: bool,
        kkt: float,
        iterations: int,
        t0: float,
        message: str,
        fallback: str | None,
        least_violation: float | None = None,
    ) -> QPResult:
        """Result off the hot path: recomputes residual and active set on the unrelaxed rows.

        ``delta=None`` means "the best delta for this v": ``max(0, psi0.v + c)``.
        """
        v = np.array(v, dtype=float).reshape(self.nu)
        if not np.all(np.isfinite(v)):  # last line of defence: no NaN leaves this layer
            v = np.zeros(self.nu)
            message += "; non-finite v replaced by 0"
        if self.has_clf:
            if delta is None:
                data = self.data
                delta = max(0.0, float(np.dot(data.psi0, v)) + float(data.c))  # type: ignore[union-attr]
            if not math.isfinite(delta):
                delta = 0.0
        else:
            delta = 0.0
        z = np.append(v, delta) if self.has_clf else v
        residual = self.residual(z)
        with np.errstate(invalid="ignore"):
            active = np.abs(self.cbf_slack(v)) <= self.qtol.active
        return QPResult(
            v,
            float(delta),
            status,
            bool(feasible),
            active,
            residual,
            float(kkt),
            int(iterations),
            time.perf_counter() - t0,
            message,
            fallback,
            least_violation,
        )

    def zero_v(self) -> np.ndarray:
        """The zero fallback: ``v = 0``, clipped into the bounds so that ``u`` respects them."""
        v = np.zeros(self.nu)
        if self.mb:
            assert self.b_lo is not None and self.b_hi is not None  # views exist when mb
            lo, hi = -self.b_lo, self.b_hi
            if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)):
                v = np.minimum(np.maximum(v, lo), hi)
        return v

    def clip_to_box(self, v: np.ndarray) -> np.ndarray:
        """``v`` clipped into the bounds (identity without bounds)."""
        if self.mb:
            assert self.b_lo is not None and self.b_hi is not None  # views exist when mb
            return np.minimum(np.maximum(v, -self.b_lo), self.b_hi)
        return v


class QPBackendBase:
    """Shared step logic of every backend: acceptance checks, statuses and fallbacks.

    Subclasses implement ``_solve_qp`` and ``_solve_lp``, which read the canonical arrays of
    ``self.ws`` and return ``(z, mu, outcome, iterations, message)`` with ``mu >= 0`` the
    multipliers of the one-sided rows and ``outcome`` one of ``"optimal"``, ``"infeasible"``,
    ``"inaccurate"``,
    ``"error"``. They may raise; nothing they return is trusted.
    """

    name: str = "base"

    def __init__(
        self,
        structure: QPStructure,
        *,
        tol: Tolerances = DEFAULT,
        qp_tol: QPTolerances = QP_DEFAULT,
    ) -> None:
        if not isinstance(structure, QPStructure):
            raise TypeError(
                f"{type(self).__name__}: expected a QPStructure, got {type(structure).__name__}"
            )
        self.structure = structure
        self.tol = tol
        self.qp_tol = qp_tol
        self.ws = QPWorkspace(structure, tol, qp_tol)
        self._res_tol = tol.qp_residual
        self._kkt_tol = tol.qp_optimality

    # backend hooks ---------------------------------------------------------
    def _solve_qp(self) -> tuple[np.ndarray | None, np.ndarray | None, str, int, str]:
        raise NotImplementedError

    def _solve_lp(self) -> tuple[np.ndarray | None, np.ndarray | None, str, int, str]:
        raise NotImplementedError

    # public ----------------------------------------------------------------
    def solve_loaded(self) -> tuple[np.ndarray | None, np.ndarray | None, str, int, str]:
        """Solve the arrays loaded in ``self.ws``: ``(z, mu, outcome, iterations, message)``.

        The solver's raw answer, not trusted: :meth:`conclude` verifies it (or recovers). For
        the compiled step (:mod:`geocbf_spec.fast`), which loads ``ws`` itself; it may raise
        (then :meth:`conclude_exception`).
        """
        return self._solve_qp()

    def solve(self, data: QPData) -> QPResult:
        """Solve one step of the QP.

        Parameters
        ----------
        data
            The per-step arrays (see :class:`QPData`).

        Returns
        -------
        QPResult
            ``status == "optimal"`` only when our own recomputed residual and KKT checks pass;
            otherwise a flagged fallback. Never NaN in ``v``.

        Raises
        ------
        ValueError
            If ``data`` does not match the structure (shapes, missing bounds).
        """
        t0 = time.perf_counter()
        ws = self.ws
        try:
            bad = ws.load(data)
        except (TypeError, ValueError, AttributeError, IndexError) as exc:
            if isinstance(data, QPData):
                data.validate(self.structure)  # raises the precise message when it can
            raise ValueError(f"{type(self).__name__}.solve: invalid QPData: {exc}") from exc
        if bad >= 0:
            return self._recover(
                INFEASIBLE,
                f"degenerate row {bad}: |phi0_{bad}| < {self.tol.degenerate_row:g} "
                f"(a point of D) with d_{bad} = {float(data.d[bad]):.6g} < 0",
                t0,
                0,
                certified=True,
            )
        try:
            solved = self._solve_qp()
        except Exception as exc:  # any solver exception becomes a flagged fallback
            return self.conclude_exception(exc, t0)
        return self.conclude(solved, t0)

    def conclude_exception(self, exc: Exception, t0: float) -> QPResult:
        """The result when the solver raised on the loaded arrays (a flagged fallback)."""
        return self._recover(ERROR, f"{self.name} raised {type(exc).__name__}: {exc}", t0, 0)

    def conclude(
        self, solved: tuple[np.ndarray | None, np.ndarray | None, str, int, str], t0: float
    ) -> QPResult:
        """The result of a solve of the loaded arrays: verified optimum, or recovery.

        ``solved`` is what ``_solve_qp`` returned. Public for the compiled step
        (:mod:`geocbf_spec.fast`), which loads the arrays itself and hands over every solve it
        cannot accept, so statuses and fallbacks are decided here only.
        """
        ws = self.ws
        z, lam, outcome, iters, msg = _unpack(solved)
        if outcome == OPTIMAL:
            # "optimal" without usable arrays is a broken solver answer, never trusted
            z, lam, why = _answer(z, lam, ws.n, ws.M)
            if z is None or lam is None:
                return self._recover(
                    ERROR, f"{self.name} reported optimal with unusable output: {why}", t0, iters
                )
            residual, kkt = ws.check(z, lam)
            if residual <= self._res_tol and kkt <= self._kkt_tol:
                return ws.optimal_result(z, residual, kkt, iters, t0)
            outcome = INACCURATE
            msg = (
                f"{self.name} reported optimal but the recomputed residual {residual:.3g} "
                f"(tol {self._res_tol:g}) / KKT {kkt:.3g} (tol {self._kkt_tol:g}) failed"
            )
        return self._recover(outcome, msg, t0, iters)

    # fallbacks ---------------------------------------------------------------
    def _verified_qp(self, tau: float) -> tuple[_Solution | None, int, str]:
        """Solve the QP with the CBF rows relaxed by ``tau`` and verify it (on relaxed rows)."""
        ws = self.ws
        saved = ws.b_cbf.copy()
        ws.b_cbf += tau
        try:
            try:
                z, lam, outcome, iters, msg = _unpack(self._solve_qp())
            except Exception as exc:
                return None, 0, f"raised {type(exc).__name__}: {exc}"
            if outcome != OPTIMAL:
                return None, iters, f"{outcome} ({msg})"
            z, lam, why = _answer(z, lam, ws.n, ws.M)
            if z is None or lam is None:
                return None, iters, f"unusable output: {why}"
            residual, kkt = ws.check(z, lam)
            if not (residual <= self._res_tol and kkt <= self._kkt_tol):
                return None, iters, f"residual {residual:.3g} / KKT {kkt:.3g} failed"
            return _Solution(z, kkt, iters), iters, ""
        finally:
            ws.b_cbf[:] = saved

    def _least_violation_lp(self) -> tuple[float | None, int, str]:
        """t* = min over the box of the largest scaled CBF violation (>= 0), verified.

        Returns ``(t_star, iterations, message)``; ``t_star`` None when the LP failed. t* is
        re-evaluated at the LP's (box-clipped) v: that makes it an upper bound attained by an
        actual point, so the rows relaxed by ``t* + margin`` are guaranteed non-empty.
        """
        ws = self.ws
        live = ~ws.dropped if ws.any_dropped else None
        if ws.l == 0 or (live is not None and not live.any()):
            return 0.0, 0, ""
        ws.load_lp()
        try:
            x, lam, outcome, iters, msg = _unpack(self._solve_lp())
        except Exception as exc:
            return None, 0, f"LP raised {type(exc).__name__}: {exc}"
        if outcome != OPTIMAL:
            return None, iters, f"LP {outcome} ({msg})"
        nu = ws.nu  # x = [v, t]
        x, lam, why = _answer(x, lam, nu + 1, ws.lp_A.shape[0])
        if x is None or lam is None:
            return None, iters, f"LP unusable output: {why}"
        residual, kkt = ws.check_lp(x, lam)
        if not (residual <= self._res_tol and kkt <= self._kkt_tol):
            return None, iters, f"LP residual {residual:.3g} / KKT {kkt:.3g} failed"
        v = ws.clip_to_box(x[:nu])
        s = ws.b_cbf - ws.A_cbf @ v
        if live is not None:
            s = s[live]
        t_star = max(0.0, -float(np.min(s)))
        t_lp = x[nu]
        if not math.isfinite(t_star) or t_star > max(t_lp, 0.0) + 10 * self._res_tol * (
            1.0 + abs(t_lp)
        ):
            return None, iters, f"LP value {t_lp:.6g} inconsistent with its point ({t_star:.6g})"
        return t_star, iters, ""

    def _recover(
        self, outcome: str, reason: str, t0: float, iters: int, *, certified: bool = False
    ) -> QPResult:
        """Everything that is not a verified optimum ends here (off the hot path)."""
        ws = self.ws
        nu = ws.nu  # z = [v, delta]: v is z[:nu]
        fb = self.structure.fallback
        status: Status = _BASE_STATUS[outcome]
        if not ws.data_finite():
            return ws.general_result(
                ws.zero_v(), None, "solver_error_fallback", False, math.nan, iters, t0,
                f"non-finite QP data ({reason}); applied fallback 'zero'", "zero",
            )  # fmt: skip
        if certified and fb == "zero":
            return ws.general_result(
                ws.zero_v(), None, status, False, math.nan, iters, t0,
                f"QP infeasible: {reason}; applied fallback 'zero'", "zero",
            )  # fmt: skip

        t_star, it, lp_msg = self._least_violation_lp()
        iters += it
        if t_star is None:
            if status == "infeasible_fallback":
                status = "solver_error_fallback"  # the infeasibility could not be confirmed
            return ws.general_result(
                ws.zero_v(), None, status, False, math.nan, iters, t0,
                f"{reason}; least-violation {lp_msg}; applied fallback 'zero'", "zero",
            )  # fmt: skip

        feasible = (not certified) and t_star <= self.qp_tol.feasible
        tau = t_star + self.qp_tol.lv_margin * (1.0 + t_star)
        if outcome == INFEASIBLE and feasible:
            # The solver's infeasibility claim contradicts the verified LP: the hard rows are
            # satisfiable to within tolerance. The relaxed QP is the answer if it verifies.
            sol, it, msg = self._verified_qp(tau)
            iters += it
            if sol is not None and ws.residual(sol.z) <= self._res_tol:
                return ws.general_result(
                    sol.z[:nu], float(sol.z[nu]) if ws.has_clf else 0.0, "optimal", True, sol.kkt,
                    iters, t0, f"{reason}, but the least-violation LP gives t* = {t_star:.3g}: "
                    f"solved with the rows relaxed by {tau:.3g}", None, t_star,
                )  # fmt: skip
            status = "solver_error_fallback"
            reason = f"{reason}; LP t* = {t_star:.3g} says feasible, relaxed QP failed: {msg}"
        elif outcome == INFEASIBLE or certified:
            reason = f"QP infeasible: {reason}; least violation t* = {t_star:.3g}"
        else:
            reason = f"{reason}; least violation t* = {t_star:.3g}"

        if fb == "least_violation":
            sol, it, msg = self._verified_qp(tau)
            iters += it
            if sol is not None:
                return ws.general_result(
                    sol.z[:nu], float(sol.z[nu]) if ws.has_clf else 0.0, status, feasible, sol.kkt,
                    iters, t0, f"{reason}; applied fallback 'least_violation' (rows relaxed by "
                    f"{tau:.3g})", "least_violation", t_star,
                )  # fmt: skip
            if status == "infeasible_fallback":
                status = "solver_error_fallback"
            reason = f"{reason}; least_violation second stage failed ({msg})"
        return ws.general_result(
            ws.zero_v(), None, status, feasible, math.nan, iters, t0,
            f"{reason}; applied fallback 'zero'", "zero", t_star,
        )  # fmt: skip
