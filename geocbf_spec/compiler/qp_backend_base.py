"""What decides what a caller sees, for every backend: acceptance checks, statuses, fallbacks.

The backends only provide ``_solve_qp`` / ``_solve_lp`` on the canonical arrays of
:class:`~.qp_workspace.QPWorkspace`; everything else -- acceptance checks, statuses, the
least-violation LP and the relaxed second stage, the zero fallback -- lives in
:class:`QPBackendBase`, once, so the two backends cannot drift.
"""

from __future__ import annotations

import math
import operator
import time
from dataclasses import dataclass

import numpy as np

from geocbf_spec.tolerances import DEFAULT, Tolerances

from .qp_problem import (
    ERROR,
    INACCURATE,
    INFEASIBLE,
    OPTIMAL,
    QP_DEFAULT,
    QPData,
    QPResult,
    QPStructure,
    QPTolerances,
    Status,
)
from .qp_workspace import QPWorkspace

__all__ = ["QPBackendBase"]

_BASE_STATUS: dict[str, Status] = {
    INFEASIBLE: "infeasible_fallback",
    INACCURATE: "inaccurate_fallback",
    ERROR: "solver_error_fallback",
}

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


@dataclass(slots=True)
class _Solution:
    """A verified solve of one of the subproblems (internal)."""

    z: np.ndarray
    kkt: float
    iterations: int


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
