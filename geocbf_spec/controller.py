"""The compiled controller: ``evaluate`` (rows, for inspection) and ``step`` (the control law).

``u = u_ff + v`` (MATH.md section 4). A :class:`Controller` is immutable and built once by
:func:`compile_spec`; ``step`` does only per-step numerical work (rows, one QP, residual checks).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .compiler import QPData, QPStructure, clf_min_norm, make_backend
from .errors import StateError
from .manifolds import Manifold, dot
from .reference import ReferenceTrajectory
from .rows import CLFParams, ConstraintSet, Reference, Rows, evaluate_rows, pd_feedback
from .tolerances import DEFAULT, Tolerances

__all__ = ["CONTROLLER_KINDS", "Controller", "StepResult"]

CONTROLLER_KINDS = ("geometric_pd", "clf_min_norm", "clf_qp", "clf_cbf_qp", "safety_filter")
_QP_KINDS = ("clf_qp", "clf_cbf_qp", "safety_filter")


@dataclass(frozen=True)
class StepResult:
    """One control step.

    Attributes
    ----------
    u : (3,)
        Total input ``u_ff + v``.
    v : (3,)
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
    """

    u: np.ndarray
    v: np.ndarray
    delta: float
    status: str
    active: np.ndarray
    solve_time: float
    feasible: bool
    rows: Rows = field(repr=False)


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
        fallback: str = "zero",
        backend: str = "daqp",
        tolerances: Tolerances = DEFAULT,
        spec: Any = None,
    ) -> None:
        if kind not in CONTROLLER_KINDS:
            raise ValueError(f"controller kind must be one of {CONTROLLER_KINDS}, got {kind!r}")
        self.manifold = manifold
        self.constraints = constraints
        self.clf = clf
        self.reference = reference
        self.kind = kind
        self.kp, self.kd = float(kp), float(kd)
        self.H = np.eye(3) if H is None else np.asarray(H, dtype=float)
        self.H_inv = np.linalg.inv(self.H)
        self.lam = float(lam)
        self.bounds = None if bounds is None else tuple(np.asarray(b, float) for b in bounds)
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
            )
            self._qp = make_backend(backend, structure)
        self._no_active = np.zeros(constraints.size, dtype=bool)
        # Memo of the last reference samples: RK4 evaluates stages 2 and 3 at the same time, and
        # stage 4 of one step at the time of stage 1 of the next. Pure function: safe to cache.
        self._ref_cache: dict[float, Reference] = {}

    def reference_at(self, t: float) -> Reference:
        """The reference sample at time ``t`` (memoised for the last few times)."""
        ref = self._ref_cache.get(t)
        if ref is None:
            if len(self._ref_cache) >= 4:
                self._ref_cache.clear()
            ref = self._ref_cache[t] = self.reference(t)
        return ref

    # ------------------------------------------------------------------ inspection
    def check_state(self, q: Any, v: Any) -> tuple[np.ndarray, np.ndarray]:
        """Validate one state: finite and on the tangent bundle (else :class:`StateError`)."""
        try:
            q = np.asarray(q, dtype=float)
            v = np.asarray(v, dtype=float)
        except (TypeError, ValueError) as exc:  # strings, ragged lists, None ...
            raise StateError(f"state: expected numeric arrays q and v, got {exc}") from None
        man = self.manifold
        if q.shape != man.point_shape or v.shape != (3,):
            raise StateError(
                f"state: expected q of shape {man.point_shape} and v of shape (3,) on "
                f"{man.name}, got {q.shape} and {v.shape}"
            )
        if not (np.isfinite(q).all() and np.isfinite(v).all()):
            raise StateError(f"state: expected finite q and v, got q={q.tolist()}, v={v.tolist()}")
        res = float(man.residual(q, v))
        if res > self.tol.state_manifold:
            raise StateError(
                f"state: (q, v) is not on T{man.name} (residual {res:.3g} > "
                f"{self.tol.state_manifold:g}); project it first (manifold.project)"
            )
        return q, v

    def evaluate(self, t: float, q: Any, v: Any) -> Rows:
        """The CLF/CBF rows at ``(t, q, v)`` (MATH.md section 2)."""
        q, v = self.check_state(q, v)
        return evaluate_rows(
            self.manifold, self.constraints, self.clf, q, v, self.reference_at(float(t))
        )

    def feedback_pd(self, rows: Rows, q: np.ndarray) -> np.ndarray:
        """Geometric PD feedback ``v_pd`` at the rows' tracking errors."""
        return pd_feedback(self.manifold, q, rows.e_q, rows.e_v, self.kp, self.kd)

    # ------------------------------------------------------------------ control law
    def step(self, t: float, q: Any, v: Any, *, check: bool = True) -> StepResult:
        """One control step: ``u = u_ff + v`` for the configured controller kind.

        ``check=False`` skips the state validation; the simulator uses it for Runge-Kutta stage
        points, which are off the manifold by O(dt^2) by construction (the integrated state
        itself is validated every step).
        """
        t0 = time.perf_counter()
        if check:
            q, v = self.check_state(q, v)
        rows = evaluate_rows(
            self.manifold, self.constraints, self.clf, q, v, self.reference_at(float(t))
        )
        u_ff = rows.u_ff
        kind = self.kind
        delta = 0.0
        active = self._no_active
        feasible = True
        status = "optimal"
        if kind == "geometric_pd":
            fb = self.feedback_pd(rows, q)
        elif kind == "clf_min_norm":
            c = float(dot(rows.psi0, u_ff) + rows.psi1 + self.clf.eta * rows.V)
            fb, feasible = clf_min_norm(rows.psi0, c, self.H_inv)
            if not feasible:
                status = "infeasible_fallback"
        else:
            c = float(dot(rows.psi0, u_ff) + rows.psi1 + self.clf.eta * rows.V)
            d = rows.phi0 @ u_ff + rows.phi1 + self.constraints.mu * rows.h**3
            if self.bounds is not None:
                lower, upper = self.bounds[0] - u_ff, self.bounds[1] - u_ff
            else:
                lower = upper = None
            v_ref = self.feedback_pd(rows, q) if kind == "safety_filter" else np.zeros(3)
            res = self._qp.solve(  # type: ignore[union-attr]
                QPData(
                    psi0=rows.psi0, c=c, phi0=rows.phi0, d=d, lower=lower, upper=upper, v_ref=v_ref
                )
            )
            fb, delta, status, feasible = res.v, float(res.delta), res.status, res.feasible
            if kind != "clf_qp":
                active = res.active
        if kind in ("geometric_pd", "clf_min_norm") and self.bounds is not None:
            clipped = np.clip(u_ff + fb, self.bounds[0], self.bounds[1])
            if not np.array_equal(clipped, u_ff + fb):
                fb = clipped - u_ff
                if status == "optimal":
                    status = "saturated"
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

    def with_kind(self, kind: str) -> Controller:
        """The same system and gains with another controller kind (for comparisons)."""
        return Controller(
            self.manifold,
            self.constraints,
            self.clf,
            self.reference,
            kind=kind,
            kp=self.kp,
            kd=self.kd,
            H=self.H,
            lam=self.lam,
            bounds=self.bounds,
            fallback=self.fallback,
            backend=self.backend_name,
            tolerances=self.tol,
            spec=self.spec,
        )
