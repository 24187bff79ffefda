"""The QP problem's data types: statuses, tolerances, structure, per-step data, result, protocol.

What a backend is compiled from (:class:`QPStructure`), what it is given every step
(:class:`QPData`) and what it returns (:class:`QPResult`); MATH.md section 4 is the contract.
Plain data: nothing here solves or scales (:mod:`.qp_workspace`, :mod:`.qp_backend_base`).
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Literal, Protocol, cast

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "BIG",
    "ERROR",
    "FALLBACKS",
    "INACCURATE",
    "INFEASIBLE",
    "KINDS",
    "OPTIMAL",
    "QP_DEFAULT",
    "STATUSES",
    "Backend",
    "Fallback",
    "Kind",
    "QPData",
    "QPResult",
    "QPStructure",
    "QPTolerances",
    "Status",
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
