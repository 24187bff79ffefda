"""DAQP backend: the default, real-time path (an exact dual active-set solver, ~us per solve).

All arrays are allocated once by :class:`~geocbf_spec.compiler.qp.QPWorkspace`; a step writes the
scaled rows into them in place and hands them to ``daqp.solve`` unchanged. daqp's exit flags (from
its ``api.h``): 1 optimal, 2 soft optimal, -1 infeasible, -2 cycling, -3 unbounded, -4 iteration
limit, -5 non-convex, -6 overdetermined initial working set.
"""

from __future__ import annotations

import operator
from typing import Any

import daqp
import numpy as np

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

__all__ = ["DaqpBackend"]

_EXITFLAGS = {
    1: OPTIMAL,
    -1: INFEASIBLE,
    -2: INACCURATE,  # cycling: the active-set iteration did not converge
    -4: INACCURATE,  # iteration limit
}
_EXIT_NAMES = {
    2: "soft optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "non-convex",
    -6: "overdetermined initial working set",
}


class DaqpBackend(QPBackendBase):
    """Exact dense active-set backend built on ``daqp.solve``.

    Parameters
    ----------
    structure
        The compiled problem structure.
    tol
        Acceptance tolerances (residual, KKT, degenerate rows).
    qp_tol
        QP-layer tolerances, including daqp's ``primal_tol`` and iteration limit.

    Notes
    -----
    daqp solves ``min 1/2 x'Hx + f'x s.t. blower <= A x <= bupper``. The canonical one-sided
    rows are passed as they are (``bupper = b``, ``blower = -1e30``; the box as 6 general rows
    rather than daqp's simple bounds, which costs nothing measurable at this size), so no copy is
    made and daqp's multipliers (>= 0 for an active upper side) are the canonical ``mu``.
    """

    name = "daqp"

    def __init__(
        self,
        structure: QPStructure,
        *,
        tol: Tolerances = DEFAULT,
        qp_tol: QPTolerances = QP_DEFAULT,
    ) -> None:
        super().__init__(structure, tol=tol, qp_tol=qp_tol)
        self._primal_tol = float(qp_tol.daqp_primal_tol)
        self._iter_limit = int(qp_tol.daqp_iter_limit)

    def _call(
        self,
        P: np.ndarray,
        f: np.ndarray,
        A: np.ndarray,
        b: np.ndarray,
        blo: np.ndarray,
        sense: np.ndarray,
    ) -> tuple[np.ndarray | None, np.ndarray | None, str, int, str]:
        # Nothing returned is trusted: an exit flag that is not a plain int, or an info that is
        # not a mapping with integer iterations, raises here (the caller's fallback handles it);
        # the arrays are checked by the QP layer against data the solver never saw.
        x, _, exitflag, info = daqp.solve(
            P, f, A, b, blo, sense, primal_tol=self._primal_tol, iter_limit=self._iter_limit
        )
        flag = operator.index(exitflag)
        iterations = operator.index(info["iterations"])
        return self.answer(x, info["lam"] if flag == 1 else None, flag, iterations)

    @property
    def primal_tol(self) -> float:
        """daqp's ``primal_tol`` for every solve of this backend."""
        return self._primal_tol

    @property
    def iter_limit(self) -> int:
        """daqp's ``iter_limit`` for every solve of this backend."""
        return self._iter_limit

    def solves_through_daqp(self) -> bool:
        """Whether this backend's solves are the shipped ``daqp.solve`` calls.

        False when ``daqp.solve`` or a solver hook (``_call``, ``_solve_qp``, ``_solve_lp``,
        ``solve_loaded``) was replaced -- on the instance or the class, as fault-injection tests
        do. The compiled step's C call stands in for ``daqp.solve`` only while this is True.
        Asked before every compiled step: the common case (nothing on the instance, the shipped
        class attributes) is one expression of identity tests and dict lookups (~0.15 us, a
        third of a loop over the hooks); anything else is decided by :meth:`_unreplaced`.
        """
        d = self.__dict__
        cls = type(self)
        if (
            daqp.solve is _SHIPPED_SOLVE
            and "_call" not in d
            and "_solve_qp" not in d
            and "_solve_lp" not in d
            and "solve_loaded" not in d
            and cls._call is _SHIPPED_CALL
            and cls._solve_qp is _SHIPPED_SOLVE_QP
            and cls._solve_lp is _SHIPPED_SOLVE_LP
            and cls.solve_loaded is _SHIPPED_SOLVE_LOADED
        ):
            return True
        return self._unreplaced()

    def _unreplaced(self) -> bool:
        """:meth:`solves_through_daqp` in full: a hook in the instance dict counts as replaced
        unless it is the shipped method bound to this instance (what some monkeypatch versions
        leave behind when they undo)."""
        if daqp.solve is not _SHIPPED_SOLVE:
            return False
        d = self.__dict__
        for name, fn in _INSTANCE_HOOKS:
            x = d.get(name)
            if x is not None and (getattr(x, "__func__", None) is not fn or x.__self__ is not self):
                return False
        # plain class-attribute lookups (the MRO: a replacement on this class, a subclass or
        # the base class is what they find)
        cls = type(self)
        return (
            cls._call is _SHIPPED_CALL
            and cls._solve_qp is _SHIPPED_SOLVE_QP
            and cls._solve_lp is _SHIPPED_SOLVE_LP
            and cls.solve_loaded is _SHIPPED_SOLVE_LOADED
        )

    def answer(
        self, x: np.ndarray | None, lam: np.ndarray | None, exitflag: Any, iterations: Any
    ) -> tuple[np.ndarray | None, np.ndarray | None, str, int, str]:
        """daqp's raw answer as ``(z, mu, outcome, iterations, message)`` for :meth:`conclude`.

        One place for both callers of daqp: ``daqp.solve`` here, and the compiled step's C
        call (:mod:`geocbf_spec.fast.fused`), which hands over every solve it does not
        conclude itself. Raises TypeError for a flag or count that is not an integer.
        """
        flag = operator.index(exitflag)
        iters = operator.index(iterations)
        if flag == 1:
            return x, lam, OPTIMAL, iters, ""
        outcome = _EXITFLAGS.get(flag, ERROR)
        name = _EXIT_NAMES.get(flag, "unknown")
        return x, None, outcome, iters, f"daqp exitflag {flag} ({name})"

    def _solve_qp(self) -> tuple[np.ndarray | None, np.ndarray | None, str, int, str]:
        # fresh copies of the canonical arrays: a solver writing into its inputs cannot change
        # what its answer is checked against
        return self._call(*self.ws.solver_qp())

    def _solve_lp(self) -> tuple[np.ndarray | None, np.ndarray | None, str, int, str]:
        # A zero Hessian makes daqp run its proximal-point LP mode (eps_prox < 0 by default),
        # which terminates at an exact vertex; its duals are those of the LP.
        return self._call(*self.ws.solver_lp())


_SHIPPED_SOLVE = daqp.solve
_SHIPPED_CALL = vars(DaqpBackend)["_call"]
_SHIPPED_SOLVE_QP = vars(DaqpBackend)["_solve_qp"]
_SHIPPED_SOLVE_LP = vars(DaqpBackend)["_solve_lp"]
_SHIPPED_SOLVE_LOADED = QPBackendBase.solve_loaded
_INSTANCE_HOOKS = (
    ("_call", _SHIPPED_CALL),
    ("_solve_qp", _SHIPPED_SOLVE_QP),
    ("_solve_lp", _SHIPPED_SOLVE_LP),
    ("solve_loaded", _SHIPPED_SOLVE_LOADED),
)
