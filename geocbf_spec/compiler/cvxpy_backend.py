"""CVXPY + Clarabel backend: the reference implementation of the same canonical problem.

Both problems (the QP and the least-violation LP) are built ONCE, with a ``cp.Parameter`` for
every per-step quantity and H, lambda as constants, and checked to be DPP: re-solving only
re-substitutes parameter values into the cached canonicalisation (no rebuild).

Each has a twin over the same variables, parameters and constraints, solved with Clarabel's
equilibration off: the retry when Clarabel fails. A ``cp.Problem`` caches its Clarabel solver
and later solves update that solver's settings in place; equilibration is an immutable setting,
which cvxpy 1.7 refuses to change ("Attempt to modify immutable setting") and cvxpy 1.9 rebuilds
the solver for. Solving each problem always with the same options keeps every cvxpy version on
the plain data-update path.
"""

from __future__ import annotations

import warnings

import cvxpy as cp
import numpy as np

from geocbf_spec.errors import SolverError
from geocbf_spec.tolerances import DEFAULT, Tolerances

from .qp import (
    ERROR,
    INACCURATE,
    INFEASIBLE,
    OPTIMAL,
    QP_DEFAULT,
    QPBackendBase,
    QPStructure,
    QPTolerances,
)

__all__ = ["CvxpyBackend"]

_MAX_CAP_ROUNDS = 12
"""Right-hand-side cap rounds (x10 each) before a huge |v| is reported as inaccurate."""

_STATUS = {
    cp.OPTIMAL: OPTIMAL,
    cp.INFEASIBLE: INFEASIBLE,
    # "almost infeasible": we confirm (or refute) it with the verified LP anyway
    cp.INFEASIBLE_INACCURATE: INFEASIBLE,
    cp.OPTIMAL_INACCURATE: INACCURATE,
    cp.USER_LIMIT: INACCURATE,
}


class CvxpyBackend(QPBackendBase):
    """Reference backend: a DPP-compiled CVXPY problem solved by Clarabel each step.

    Parameters
    ----------
    structure
        The compiled problem structure.
    tol
        Acceptance tolerances (residual, KKT, degenerate rows).
    qp_tol
        QP-layer tolerances, including the Clarabel settings.

    Attributes
    ----------
    problem
        The QP (``cp.Problem``), built once; ``problem.is_dpp()`` holds.
    lp_problem
        The least-violation LP, built once; DPP too.
    retry_problem, lp_retry_problem
        The same problems (shared variables, parameters and constraints) for the retry without
        equilibration: each ``cp.Problem`` is always solved with the same solver options.

    Raises
    ------
    SolverError
        If a problem is not DPP (it would be re-canonicalised every step).
    """

    name = "cvxpy"

    def __init__(
        self,
        structure: QPStructure,
        *,
        tol: Tolerances = DEFAULT,
        qp_tol: QPTolerances = QP_DEFAULT,
    ) -> None:
        super().__init__(structure, tol=tol, qp_tol=qp_tol)
        s = structure
        ws = self.ws
        self._settings = dict(qp_tol.clarabel_settings)
        self._retry_settings = {**self._settings, "equilibrate_enable": False}
        l = s.n_cbf
        nu = ws.nu  # the input dimension: v in R^nu

        # ---- the QP: the canonical rows, in the canonical order and sign (one-sided "<="), so
        # that the duals are the canonical multipliers mu >= 0 as they are ----
        self.v = cp.Variable(nu, name="v")
        objective = 0.5 * cp.quad_form(self.v, np.asarray(s.H))
        self._qp_cons: list[cp.Constraint] = []
        if s.has_bounds:
            self.p_hi = cp.Parameter(nu, name="upper")
            self.p_nlo = cp.Parameter(nu, name="minus_lower")
            self._qp_cons += [self.v <= self.p_hi, -self.v <= self.p_nlo]
        if ws.has_clf:
            self.delta = cp.Variable(name="delta")
            objective = objective + 0.5 * s.lam * cp.square(self.delta)
            # scaled CLF row a.v + k delta <= b (a = psi0/n_c, k = -1/n_c, b = -c/n_c)
            self.p_a = cp.Parameter(nu, name="clf_a")
            self.p_k = cp.Parameter(nonpos=True, name="clf_k")
            self.p_b = cp.Parameter(name="clf_b")
            self._qp_cons.append(self.p_a @ self.v + self.p_k * self.delta <= self.p_b)
        else:
            self.p_f = cp.Parameter(nu, name="f")  # -H v_ref: the linear term of the filter
            objective = objective + self.p_f @ self.v
        if l:
            self.p_G = cp.Parameter((l, nu), name="cbf_rows")  # -phi0_i/|phi0_i|
            self.p_r = cp.Parameter(l, name="cbf_rhs")  # d_i/|phi0_i|
            self._qp_cons.append(self.p_G @ self.v <= self.p_r)
        self.problem = cp.Problem(cp.Minimize(objective), self._qp_cons)
        if not self.problem.is_dpp():  # an assert that survives python -O
            raise SolverError("CvxpyBackend: the QP is not DPP; this is a bug in geocbf")

        # ---- the least-violation LP: min t s.t. G v - t <= r, -t <= 0, box ----
        self.lv = cp.Variable(nu, name="v_lp")
        self.t = cp.Variable(name="t")
        self._lp_cons: list[cp.Constraint] = []
        if s.has_bounds:
            self.q_hi = cp.Parameter(nu, name="lp_upper")
            self.q_nlo = cp.Parameter(nu, name="lp_minus_lower")
            self._lp_cons += [self.lv <= self.q_hi, -self.lv <= self.q_nlo]
        self._lp_cons.append(-self.t <= 0)
        if l:
            self.q_G = cp.Parameter((l, nu), name="lp_cbf_rows")
            self.q_r = cp.Parameter(l, name="lp_cbf_rhs")
            self._lp_cons.append(self.q_G @ self.lv - self.t <= self.q_r)
        self.lp_problem = cp.Problem(cp.Minimize(self.t), self._lp_cons)
        if not self.lp_problem.is_dpp():
            raise SolverError("CvxpyBackend: the least-violation LP is not DPP; a bug in geocbf")
        # the retry twins: their canonicalisation (and Clarabel solver) is cached on first use
        self.retry_problem = cp.Problem(self.problem.objective, self._qp_cons)
        self.lp_retry_problem = cp.Problem(self.lp_problem.objective, self._lp_cons)
        self._mu = np.zeros(ws.M)
        self._lp_mu = np.zeros(ws.lp_A.shape[0])

    def _run(self, problem: cp.Problem, retry: cp.Problem) -> tuple[str, int, str]:
        # cvxpy warns "Solution may be inaccurate" on optimal_inaccurate; that status is ours
        # to report (an inaccurate_fallback with its message), not a stray stderr line per step
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            try:
                problem.solve(solver=cp.CLARABEL, **self._settings)
            except cp.error.SolverError:
                # Clarabel stops with "InsufficientProgress" on ~0.1% of well-posed random QPs;
                # without its equilibration all of those we found solve. Retry once that way, on
                # the twin problem (never by changing this problem's settings: module docstring).
                # Nothing is trusted: the caller recomputes residuals and KKT conditions.
                problem = retry
                try:
                    problem.solve(solver=cp.CLARABEL, **self._retry_settings)
                except cp.error.SolverError as exc:
                    return ERROR, 0, f"Clarabel failed with and without equilibration: {exc}"
        status = problem.status
        stats = problem.solver_stats
        iters = int(stats.num_iters) if stats is not None and stats.num_iters is not None else 0
        return _STATUS.get(status, ERROR), iters, f"cvxpy status {status!r}"

    @staticmethod
    def _duals(constraints: list[cp.Constraint], out: np.ndarray) -> np.ndarray:
        """Stack the constraints' duals (>= 0 for "<=" rows) into the canonical mu."""
        k = 0
        for c in constraints:
            y = np.atleast_1d(np.asarray(c.dual_value, dtype=float))
            out[k : k + y.size] = y
            k += y.size
        return out.copy()

    def _solve_qp(self) -> tuple[np.ndarray | None, np.ndarray | None, str, int, str]:
        ws = self.ws
        nu = ws.nu
        # Parameter values are copies: the workspace buffers are rewritten every step.
        if ws.mb:
            self.p_hi.value = ws.b[0:nu].copy()
            self.p_nlo.value = ws.b[nu : ws.mb].copy()
        if ws.has_clf:
            assert ws.A_clf is not None  # the CLF row view exists when has_clf
            self.p_a.value = ws.A_clf[:nu].copy()
            self.p_k.value = float(ws.A_clf[nu])
            self.p_b.value = float(ws.b[ws.i_clf])
        else:
            self.p_f.value = ws.f.copy()
        if not ws.l:
            return self._solve_qp_once(None)
        G = ws.A_cbf.copy()
        if ws.any_dropped:
            # A zero row (a dropped point-of-D row, 0 <= 1) stalls Clarabel's equilibration;
            # give it a unit direction: with the rhs capped below it stays inactive.
            G[ws.dropped] = 0.0
            G[ws.dropped, 0] = 1.0
        self.p_G.value = G
        # Rows are unit-norm in v, so a row whose right-hand side exceeds |v| is inactive.
        # Interior-point methods lose accuracy on such rows (rhs ~1e6 after scaling, MATH.md
        # section 4: Clarabel stalls with "InsufficientProgress"), so solve with the rhs capped
        # and accept only if |v| stays below every cap: capping shrinks the feasible set, so a
        # solution at which no capped row is active is the optimum of the original problem.
        r = np.where(ws.dropped, np.inf, ws.b_cbf) if ws.any_dropped else ws.b_cbf
        scale = max(
            float(np.max(np.abs(ws.b[: ws.i_cbf]), initial=0.0)),
            float(np.max(np.abs(ws.f), initial=0.0)) if not ws.has_clf else 0.0,
        )
        cap = 10.0 * (1.0 + scale)
        iters = 0
        for _ in range(_MAX_CAP_ROUNDS):
            capped = r > cap
            self.p_r.value = np.where(capped, cap, r)
            z, mu, outcome, it, msg = self._solve_qp_once(capped)
            iters += it
            if not capped.any() or (z is not None and np.linalg.norm(z[:nu]) < 0.5 * cap):
                break
            # the cap might bind (or made the rows infeasible): relax it and re-solve
            cap *= 10.0
        else:
            if z is not None:  # |v| beyond every cap tried: not verified optimal
                outcome, msg = INACCURATE, f"|v| = {np.linalg.norm(z[:nu]):.3g} beyond the rhs cap"
                z = mu = None
        return z, mu, outcome, iters, msg

    def _solve_qp_once(
        self, capped: np.ndarray | None
    ) -> tuple[np.ndarray | None, np.ndarray | None, str, int, str]:
        ws = self.ws
        outcome, iters, msg = self._run(self.problem, self.retry_problem)
        if outcome != OPTIMAL:
            return None, None, outcome, iters, msg
        if self.v.value is None or (ws.has_clf and self.delta.value is None):
            return None, None, ERROR, iters, msg + " without a primal value"
        z = np.empty(ws.n)
        z[: ws.nu] = self.v.value
        if ws.has_clf:
            z[ws.nu] = self.delta.value
        mu = self._duals(self._qp_cons, self._mu)
        if capped is not None and capped.any():
            mu[ws.i_cbf :][capped] = 0.0  # capped rows are inactive (checked by the caller)
        return z, mu, OPTIMAL, iters, ""

    def _solve_lp(self) -> tuple[np.ndarray | None, np.ndarray | None, str, int, str]:
        ws = self.ws
        nu = ws.nu  # x = [v, t]
        if ws.mb:
            self.q_hi.value = ws.lp_b[0:nu].copy()
            self.q_nlo.value = ws.lp_b[nu : ws.mb].copy()
        self.q_G.value = ws.lp_A[ws.lp_i_cbf :, :nu].copy()
        self.q_r.value = ws.lp_b[ws.lp_i_cbf :].copy()
        outcome, iters, msg = self._run(self.lp_problem, self.lp_retry_problem)
        if outcome != OPTIMAL:
            return None, None, outcome, iters, msg
        if self.lv.value is None or self.t.value is None:
            return None, None, ERROR, iters, msg + " without a primal value"
        x = np.empty(nu + 1)
        x[:nu] = self.lv.value
        x[nu] = self.t.value
        return x, self._duals(self._lp_cons, self._lp_mu), OPTIMAL, iters, ""
