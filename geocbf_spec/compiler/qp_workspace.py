"""The canonical scaled form of the QP, filled in place every step (:class:`QPWorkspace`).

Every backend solves the same *canonical scaled problem*::

    minimise   1/2 z^T P z + f^T z      subject to   A z <= b        (multipliers mu >= 0)

with ``z = [v, delta]`` (``z = v`` for the safety filter), ``v`` in R^n. Every row is one-sided
-- the box ``lower <= v <= upper`` is written as 2n rows -- so a multiplier's sign is known a
priori and the KKT test is three dot products. The row scaling (why: :mod:`.qp`), the residual
and KKT checks, the least-violation LP's arrays and the results are here; what is accepted and
what is applied instead is decided in :mod:`.qp_backend_base`.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np

from geocbf_spec.tolerances import Tolerances

from .qp_problem import BIG, QPData, QPResult, QPStructure, QPTolerances, Status

__all__ = ["QPWorkspace"]

_max = np.maximum.reduce  # ~2x cheaper than ndarray.max() on tiny arrays; propagates NaN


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
