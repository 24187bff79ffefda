"""Reusable properties of a compiled spec, each a function ``check(harness, case)``.

Every check either returns ``None`` (the property held), returns a short string (the property
does not apply to this case, e.g. a trajectory that met an infeasible QP: reported as a
hypothesis ``event``), or raises :class:`~geocbf_spec.testing.harness.PropertyFailure`, an
``AssertionError`` whose message names the spec and gives ``t``, ``q``, ``v`` (and the drawn
parameters) as lists with a one-line ``replay(...)`` call.

The properties go through the controller's public surface (``evaluate``, ``step``) and the
manifold's dynamics, and recompute what they check from MATH.md (rows, KKT conditions, PD
feedback) rather than trusting what the controller reports. :data:`PROPERTIES` lists them with
the strategy each draws its cases from.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from hypothesis import strategies as st

from ..controller import Controller, StepResult
from ..integrate import rk4_step
from ..lie import exp_so3
from ..manifolds import Manifold
from ..manifolds import entry as manifold_entry
from ..manifolds.base import Array, dot, matvec
from ..reference import ReferenceTrajectory
from ..rows import CLFParams, ConstraintSet, Rows, ShapeBlock, pd_feedback
from ..shapes.ball import Ball
from ..shapes.base import Picture, Shape, SingularComponent
from .harness import Case, SpecHarness, rebuild

__all__ = [
    "PROPERTIES",
    "TOL",
    "Property",
    "Tol",
    "backend_agreement",
    "cbf_rows_satisfied",
    "closed_loop",
    "forward_invariance",
    "h_scaling_safety",
    "level_scaling_invariance",
    "manifold_invariants",
    "qp_optimality",
    "redundant_constraint",
    "rotation_equivariance",
    "row_consistency",
    "safety_filter_passthrough",
]

_OK_STATUS = ("optimal", "saturated")


@dataclass(frozen=True)
class Tol:
    """Tolerances of the properties (all documented where used)."""

    fd_step: float = 1e-5
    """Central-difference half step (s) of :func:`row_consistency`."""
    fd_substeps: int = 2
    """RK4 substeps per half step (the open-loop flow is integrated, not extrapolated)."""
    fd_rtol: float = 1e-6
    """Relative tolerance of the finite-difference rates (relative to the terms' magnitudes)."""
    manifold: float = 1e-9
    """Manifold error allowed after a short closed-loop horizon (MATH.md section 5)."""
    horizon: float = 0.3
    """Forward-invariance horizon T (s): about one CBF time constant 1/gamma."""
    dt: float = 4e-3
    """Coarse RK4 step of the closed-loop checks (the loop is run at dt/2 and at dt)."""
    invariance: float = 1e-9
    """Allowed ``min g`` / ``min h`` below 0 beyond twice the step-doubling error estimate.

    Why an estimate and not a fixed tolerance: at states on the boundary the cubic term
    ``mu h^3`` gives no restoring force, so RK4 errors of h accumulate (measured on the point
    mass from rest on the inner sphere: ``min g = -6.9e-4`` at dt = 2.5e-3, ``-8.8e-7`` at
    dt = 3.1e-4). A genuinely unsafe loop violates C by far more than its discretisation
    error."""
    manifold_dt: float = 5e-4
    """RK4 step of :func:`manifold_invariants` (the S2 invariants drift as dt^5)."""
    manifold_horizon: float = 0.1
    """Closed-loop horizon (s) of :func:`manifold_invariants`."""
    row: float = 1e-6
    """Allowed violation of a unit-normalised CBF / bound row (a distance in input space)."""
    kkt: float = 1e-5
    """Allowed relative stationarity residual of the recomputed KKT system."""
    active: float = 1e-6
    """Rows with a unit-normalised slack below ``active * (1 + |z|)`` count as active."""
    agree: float = 1e-6
    """Relative agreement of two solutions that must be equal (``1 + |u|`` scale)."""


TOL = Tol()


# ---------------------------------------------------------------------------------------- helpers
def _unit_rows(A: Array, b: Array) -> tuple[Array, Array]:
    n = np.linalg.norm(A, axis=1)
    n = np.where(n > 0, n, 1.0)
    return A / n[:, None], b / n


NNLS_ENUMERATION_ROWS = 8
"""Up to this many active rows :func:`_nnls_small` enumerates the supports; beyond (a product's
QP, n = 24 inputs with a dozen bounds active) it solves the NNLS by Lawson-Hanson (scipy)."""


NNLS_MAX_ITER = 50
"""Iterations per row allowed to scipy's NNLS (its default is 3 per column)."""


def _nnls_small(G: Array, r: Array) -> tuple[Array, float]:
    """``min |G^T mu + r|`` over ``mu >= 0`` (exact: by enumeration of the supports for a
    handful of rows, by scipy's active-set NNLS for more)."""
    k = G.shape[0]
    best_mu, best = np.zeros(k), float(np.linalg.norm(r))
    if k == 0:
        return best_mu, best
    if k > NNLS_ENUMERATION_ROWS:  # enumerating the supports of size <= 8 would miss larger ones
        from scipy.optimize import lsq_linear, nnls

        A, y = np.asarray(G, dtype=float).T, -np.asarray(r, dtype=float)
        try:
            mu, res = nnls(A, y, maxiter=NNLS_MAX_ITER * k)
        except RuntimeError:
            # scipy 1.12-1.13's rewritten nnls can stop at its iteration limit on degenerate
            # problems; bounded-variable least squares (also an exact active-set method) does not
            mu = lsq_linear(A, y, bounds=(0.0, np.inf), method="bvls").x
            res = np.linalg.norm(A @ mu - y)
        return np.asarray(mu), float(res)
    for size in range(1, min(k, NNLS_ENUMERATION_ROWS) + 1):
        for S in itertools.combinations(range(k), size):
            GS = G[list(S)]
            mu_s, *_ = np.linalg.lstsq(GS.T, -r, rcond=None)
            if np.all(mu_s >= -1e-12):
                res = float(np.linalg.norm(GS.T @ mu_s + r))
                if res < best:
                    best_mu = np.zeros(k)
                    best_mu[list(S)] = np.maximum(mu_s, 0.0)
                    best = res
    return best_mu, best


def _rhs(ctrl: Controller, rows: Rows) -> tuple[float, Array]:
    """``c = psi0.u_ff + psi1 + eta V`` and ``d_i = phi0_i.u_ff + phi1_i + mu_i h_i^3``."""
    c = float(dot(rows.psi0, rows.u_ff) + rows.psi1 + ctrl.clf.eta * rows.V)
    d = rows.phi0 @ rows.u_ff + rows.phi1 + ctrl.constraints.mu * rows.h**3
    return c, d


def _cbf_slacks(ctrl: Controller, rows: Rows, u: Array) -> tuple[Array, Array]:
    """Unit-normalised CBF slacks ``(phi0_i.u + phi1_i + mu_i h_i^3)/|phi0_i|`` and the norms."""
    raw = rows.phi0 @ u + rows.phi1 + ctrl.constraints.mu * rows.h**3
    n = np.linalg.norm(rows.phi0, axis=-1)
    return np.where(n > 1e-10, raw / np.where(n > 1e-10, n, 1.0), raw), n


def _step(ctrl: Controller, case: Case) -> StepResult:
    return ctrl.step(case.t, case.q, case.v)


def _close(a: Array, b: Array, rtol: float) -> float:
    """Relative distance ``|a - b| / (1 + max(|a|, |b|))``."""
    scale = 1.0 + max(float(np.linalg.norm(a)), float(np.linalg.norm(b)))
    return float(np.linalg.norm(a - b)) / scale


def _relative_degree(cs: ConstraintSet) -> Array:
    """``(l,)`` relative degree of every constraint (its block shape's), in the user's order."""
    out = np.full(cs.size, 2, dtype=int)
    for blk in cs.blocks:
        out[blk.index] = blk.shape.relative_degree
    return out


def _shape_of(cs: ConstraintSet, i: int) -> str:
    """The shape name of constraint ``i`` (for messages)."""
    for blk in cs.blocks:
        if np.any(blk.index == i):
            return blk.shape.name
    return "?"


def _with_blocks(cs: ConstraintSet, blocks: tuple[ShapeBlock, ...], **params: Any) -> ConstraintSet:
    """``cs`` with other blocks (same order and gains unless ``params`` replaces them: ``names``,
    ``sign``, ``gamma``, ``mu``)."""
    kw = {"names": cs.names, "sign": cs.sign, "gamma": cs.gamma, "mu": cs.mu, **params}
    return ConstraintSet(kw.pop("names"), blocks=blocks, **kw)


class _ScaledShape(Shape):
    """A block whose ``g`` (so ``h``, ``phi0``, ``phi1``) is ``c`` times another block's,
    evaluated on the manifold the block was built for (:func:`level_scaling_invariance`)."""

    name = "scaled"

    def __init__(self, inner: Shape, man: Manifold, c: float) -> None:
        self.inner, self.man0, self.c = inner, man, float(c)
        # the registered name of the wrapped shape (the controller checks where it is defined)
        object.__setattr__(self, "name", inner.name)
        self.sign = inner.sign
        self.relative_degree = inner.relative_degree  # type: ignore[misc]

    @property
    def size(self) -> int:
        return self.inner.size

    @property
    def moving(self) -> bool:
        return self.inner.moving

    def values(self, man: Manifold, t: Any, q: Array) -> Array:
        return self.c * self.inner.values(self.man0, t, q)

    def rows(
        self, man: Manifold, t: Any, q: Array, xi: Array, a0: Array, B: Array, gamma: Array
    ) -> tuple[Array, Array, Array, Array]:
        g, h, p0, p1 = self.inner.rows(self.man0, t, q, xi, a0, B, gamma)
        return self.c * g, self.c * h, self.c * p0, self.c * p1

    def singular_components(self, man: Manifold) -> list[SingularComponent]:
        return self.inner.singular_components(self.man0)

    def singular_distance(self, man: Manifold, t: Any, q: Array) -> Array:
        return self.inner.singular_distance(self.man0, t, q)

    def boundary_points(self, man: Manifold, t: Any, index: int, U: Array) -> Array:
        return self.inner.boundary_points(self.man0, t, index, U)

    def picture(self, man: Manifold, t: float, names: tuple[str, ...]) -> list[Picture]:
        return self.inner.picture(self.man0, t, names)


def closed_loop(
    ctrl: Controller, t0: float, q: Array, v: Array, T: float, dt: float
) -> dict[str, Any]:
    """Integrate the continuous closed loop from ``(t0, q, v)`` for ``T`` s (RK4 / RKMK4).

    Returns the per-step ``g`` and ``h`` (``(N+1, l)``), statuses (``"diverged"`` ends a loop
    that left the manifold by 1e-3 or became non-finite), manifold errors (of the integrated
    form and of the state), the largest ``|u_j|`` and the final state.
    """
    man = ctrl.manifold
    with np.errstate(over="ignore", invalid="ignore"):  # loops near D may blow up: reported
        return _closed_loop(ctrl, man, t0, q, v, T, dt)


def _closed_loop(
    ctrl: Controller, man: Manifold, t0: float, q: Array, v: Array, T: float, dt: float
) -> dict[str, Any]:
    umax = [0.0]  # over every stage evaluation: a blow-up can happen inside one RK4 step

    def field(t: float, x: Array, y: Array) -> tuple[Array, Array]:
        qq, vv = man.from_flow(x, y)
        r = ctrl.step(t, qq, vv, check=False)
        umax[0] = max(umax[0], float(np.abs(r.u).max()))
        return man.flow(x, y, man.drift(qq, vv) + matvec(man.input_matrix(qq), r.u))

    n = max(1, round(T / dt))
    x, y = man.to_flow(np.asarray(q, float), np.asarray(v, float))
    gs, hs, sts, merr = [], [], [], []
    t = float(t0)
    for k in range(n + 1):
        qq, vv = man.from_flow(x, y)
        merr.append(max(float(man.flow_residual(x, y)), float(man.residual(qq, vv))))
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))) or merr[-1] > 1e-3:
            sts.append("diverged")
            break
        r = ctrl.step(t, qq, vv, check=False)
        gs.append(r.rows.g)
        hs.append(r.rows.h)
        sts.append(r.status)
        umax[0] = max(umax[0], float(np.abs(r.u).max()))
        if k == n:
            break
        a = man.drift(qq, vv) + matvec(man.input_matrix(qq), r.u)
        x, y = rk4_step(man, field, t, x, y, dt, man.flow(x, y, a))
        t = t0 + (k + 1) * dt
    l = ctrl.constraints.size
    return {
        "g": np.asarray(gs).reshape(-1, l),
        "h": np.asarray(hs).reshape(-1, l),
        "status": sts,
        "manifold_error": np.asarray(merr),
        "u_max": umax[0],
        "t_end": t,
        "final": man.from_flow(x, y),
    }


# ------------------------------------------------------------------------------------ properties
def row_consistency(H: SpecHarness, case: Case, tol: Tol = TOL) -> str | None:
    """``dg_i/dt = h_i - gamma_i g_i``, ``dh_i/dt = phi0_i.u + phi1_i``, ``dV/dt = psi0.u + psi1``.

    All three along the true dynamics; ``g`` only for relative-degree-2 shapes (for ``speed``
    ``h = g``), with every shape's time dependence (a moving centre or direction) included.

    The open-loop flow with the constant input ``case.params["u"]`` is integrated (RK4, on the
    manifold) ``+-fd_step`` around ``(t, q, v)`` and the rows are re-evaluated there (through
    ``ctrl.evaluate``, at the shifted times: ``psi1`` includes the reference's time dependence).
    """
    ctrl = H.ctrl
    man = ctrl.manifold
    u = np.asarray(case.params["u"], dtype=float)
    h = tol.fd_step

    def accel(q: Array, xi: Array) -> Array:
        return man.drift(q, xi) + matvec(man.input_matrix(q), u)

    def flow(sign: float) -> tuple[Array, Array]:
        x, y = man.to_flow(case.q, case.v)
        dt = sign * h / tol.fd_substeps

        def f(t: float, x: Array, y: Array) -> tuple[Array, Array]:
            qq, vv = man.from_flow(x, y)
            return man.flow(x, y, accel(qq, vv))

        for k in range(tol.fd_substeps):
            x, y = rk4_step(man, f, case.t + k * dt, x, y, dt)
        return man.from_flow(x, y)

    R0 = ctrl.evaluate(case.t, case.q, case.v)
    Rp = ctrl.evaluate(case.t + h, *flow(1.0))
    Rm = ctrl.evaluate(case.t - h, *flow(-1.0))
    dV = (float(Rp.V) - float(Rm.V)) / (2 * h)
    pV = float(dot(R0.psi0, u) + R0.psi1)
    sV = 1.0 + abs(float(dot(R0.psi0, u))) + abs(float(R0.psi1)) + abs(float(R0.V)) * 1e-3
    if not abs(dV - pV) <= tol.fd_rtol * sV:
        raise H.fail(
            "row_consistency",
            case,
            f"dV/dt by central differences {dV:.10g} != psi0.u + psi1 = {pV:.10g} "
            f"(relative error {abs(dV - pV) / sV:.3g} > {tol.fd_rtol:g})",
        )
    if ctrl.constraints.size:
        cs = ctrl.constraints
        # g: dg/dt = gdot = h - gamma g for relative-degree-2 shapes (the time dependence of
        # a moving shape included: the rows are evaluated at the shifted times)
        rd2 = _relative_degree(cs) == 2
        dg = (Rp.g - Rm.g) / (2 * h)
        pg = R0.h - cs.gamma * R0.g
        sg = 1.0 + np.abs(R0.h) + np.abs(cs.gamma * R0.g)
        errg = np.where(rd2, np.abs(dg - pg) / sg, 0.0)
        i = int(np.argmax(errg))
        if not errg[i] <= tol.fd_rtol:
            raise H.fail(
                "row_consistency",
                case,
                f"dg/dt of constraint {cs.names[i]!r} ({_shape_of(cs, i)}) by central "
                f"differences {dg[i]:.10g} != h - gamma g = {pg[i]:.10g} (relative error "
                f"{errg[i]:.3g} > {tol.fd_rtol:g})",
            )
        dh = (Rp.h - Rm.h) / (2 * h)
        ph = R0.phi0 @ u + R0.phi1
        sh = 1.0 + np.abs(R0.phi0 @ u) + np.abs(R0.phi1) + np.abs(R0.h) * 1e-3
        err = np.abs(dh - ph) / sh
        i = int(np.argmax(err))
        if not err[i] <= tol.fd_rtol:
            raise H.fail(
                "row_consistency",
                case,
                f"dh/dt of constraint {cs.names[i]!r} ({_shape_of(cs, i)}) by central differences "
                f"{dh[i]:.10g} != phi0.u + phi1 = {ph[i]:.10g} (relative error {err[i]:.3g} > "
                f"{tol.fd_rtol:g})",
            )
    return None


def manifold_invariants(H: SpecHarness, case: Case, tol: Tol = TOL) -> str | None:
    """The closed loop stays on the manifold (the integrated form preserves its invariants).

    Over ``tol.manifold_horizon`` (0.1 s) at ``tol.manifold_dt`` the manifold error
    (``||q| - 1|``, ``|q.w|`` on S2; ``||R^T R - I||``, ``|det R - 1|`` on SO3) must stay
    below ``tol.manifold``, or else shrink at least 2-fold when dt is halved: RK4 keeps the
    S2 invariants only to O((|w| dt)^5) per step, and fast states (measured: ``|u| ~ 340``
    from rest outside C on the spherical pendulum) drift by 1e-6 in 0.1 s at dt = 5e-4,
    converging 2.6-fold per halving before the asymptotic regime; an integrated form that
    leaks off the manifold has an error independent of dt.
    Statuses must be known ones. Loops that need unbounded input (``|u| > 1e6``: near D,
    MATH.md section 6) are not applicable.
    """
    from ..compiler import STATUSES

    ctrl = H.ctrl
    T = tol.manifold_horizon
    res = closed_loop(ctrl, case.t, case.q, case.v, T, tol.manifold_dt)
    if res["u_max"] > 1e6:
        return f"unbounded input near D (|u| = {res['u_max']:.3g})"
    bad = [s for s in res["status"] if s not in (*STATUSES, "saturated")]
    if bad:
        raise H.fail("manifold_invariants", case, f"unknown or diverged status {bad[0]!r}")
    m = float(res["manifold_error"].max())
    if m <= tol.manifold:
        return None
    fine = closed_loop(ctrl, case.t, case.q, case.v, T, tol.manifold_dt / 2)
    mf = float(fine["manifold_error"].max())
    if not mf <= m / 2.0:
        k = int(np.argmax(res["manifold_error"]))
        raise H.fail(
            "manifold_invariants",
            case,
            f"manifold error {m:.3g} > {tol.manifold:g} (step {k}, t = "
            f"{case.t + k * tol.manifold_dt:.6g}) and it does not converge with dt "
            f"({mf:.3g} at dt/2)",
        )
    return None


def _qp_kind(H: SpecHarness) -> str:
    return H.ctrl.kind if H.ctrl.kind in ("clf_qp", "clf_cbf_qp", "safety_filter") else "clf_cbf_qp"


def qp_optimality(H: SpecHarness, case: Case, tol: Tol = TOL) -> str | None:
    """An ``optimal`` step solves the QP of MATH.md section 4: KKT recomputed from the rows.

    The QP is rebuilt from ``step().rows`` (not from the solver's arrays): variables
    ``z = [v, delta]`` (``v`` for safety_filter), cost ``1/2 v^T H v + 1/2 lambda delta^2``
    (``1/2 (v - v_pd)^T H (v - v_pd)``), rows ``psi0.v - delta <= -c``, ``-phi0_i.v <= d_i``,
    the input box. The multipliers of the active rows are found by non-negative least squares;
    the step is optimal iff the point is feasible and ``P z + f + A^T mu = 0`` with ``mu >= 0``.
    """
    ctrl = H.variant(kind=_qp_kind(H))
    r = _step(ctrl, case)
    if r.status != "optimal":
        return f"status {r.status}"
    rows = r.rows
    c, d = _rhs(ctrl, rows)
    has_clf = ctrl.kind != "safety_filter"
    n = int(ctrl.H.shape[0])  # the input dimension
    nz = n + 1 if has_clf else n
    A_l, b_l = [], []
    if has_clf:
        A_l.append(np.append(rows.psi0, -1.0))
        b_l.append(-c)
    if ctrl.kind != "clf_qp":
        for i in range(ctrl.constraints.size):
            if np.linalg.norm(rows.phi0[i]) < 1e-10:  # a point of D: the row is 0 <= d_i
                if not d[i] >= -tol.row:
                    raise H.fail(
                        "qp_optimality", case,
                        f"status optimal at a point of D with d_{i} = {d[i]:.6g} < 0 "
                        "(the hard QP is infeasible there)",
                    )  # fmt: skip
                continue
            A_l.append(np.append(-rows.phi0[i], 0.0)[:nz])
            b_l.append(d[i])
    if ctrl.bounds is not None:
        for j in range(n):
            e = np.zeros(nz)
            e[j] = 1.0
            A_l.append(e)
            b_l.append(ctrl.bounds[1][j] - rows.u_ff[j])
            A_l.append(-e)
            b_l.append(-(ctrl.bounds[0][j] - rows.u_ff[j]))
    A = np.array(A_l).reshape(-1, nz)
    b = np.array(b_l)
    A, b = _unit_rows(A, b)
    z = np.append(r.v, r.delta) if has_clf else np.asarray(r.v, float)
    P = np.zeros((nz, nz))
    P[:n, :n] = ctrl.H
    f = np.zeros(nz)
    if has_clf:
        P[n, n] = ctrl.lam
    else:
        v_pd = pd_feedback(ctrl.manifold, case.q, rows.e_q, rows.e_v, ctrl.kp, ctrl.kd)
        f = -ctrl.H @ v_pd
    grad = P @ z + f
    viol = A @ z - b if len(b) else np.zeros(0)
    if len(b) and not float(viol.max()) <= tol.row * (1.0 + float(np.linalg.norm(z))):
        k = int(np.argmax(viol))
        raise H.fail(
            "qp_optimality", case, f"optimal step violates QP row {k} by {viol[k]:.3g} (z = "
            f"{z.tolist()})",
        )  # fmt: skip
    act = -viol <= tol.active * (1.0 + float(np.linalg.norm(z))) if len(b) else np.zeros(0, bool)
    _mu, res = _nnls_small(A[act], grad)
    stat = res / (1.0 + float(np.linalg.norm(grad)))
    if not stat <= tol.kkt:
        raise H.fail(
            "qp_optimality",
            case,
            f"KKT stationarity residual {stat:.3g} > {tol.kkt:g} at z = {z.tolist()} "
            f"({int(act.sum())} active rows): u is not the QP minimiser",
        )
    return None


def backend_agreement(H: SpecHarness, case: Case, tol: Tol = TOL) -> str | None:
    """daqp and cvxpy (Clarabel) give the same u (``tol.agree``) where both are optimal and the
    active rows are linearly independent (LICQ: a well-conditioned, unique solution); where
    one backend is optimal the other must not claim a robust infeasibility."""
    kind = _qp_kind(H)
    cd = H.variant(kind=kind, backend="daqp")
    cc = H.variant(kind=kind, backend="cvxpy")
    rd, rc = _step(cd, case), _step(cc, case)
    if rd.status == "optimal" and rc.status == "optimal":
        n = np.linalg.norm(rd.rows.phi0, axis=-1)
        act = rd.active & rc.active & (n > 1e-10)
        if act.any():
            G = rd.rows.phi0[act] / n[act][:, None]
            if np.linalg.svd(G, compute_uv=False).min() < 1e-3:
                return "active rows nearly dependent (no LICQ)"
        err = _close(rd.u, rc.u, tol.agree)
        if not err <= tol.agree:
            raise H.fail(
                "backend_agreement",
                case,
                f"daqp u = {rd.u.tolist()} and cvxpy u = {rc.u.tolist()} differ (relative "
                f"{err:.3g} > {tol.agree:g})",
            )
        return None
    if "optimal" in (rd.status, rc.status):
        ok, other = (rd, rc) if rd.status == "optimal" else (rc, rd)
        if other.status == "infeasible_fallback":
            s, _n = _cbf_slacks(cd, ok.rows, ok.u)
            if np.all(s >= tol.row * 100):  # the optimal point satisfies every row with margin
                raise H.fail(
                    "backend_agreement",
                    case,
                    f"one backend is optimal with every CBF row satisfied by >= {s.min():.3g} "
                    f"but the other reports {other.status}",
                )
    return f"statuses {rd.status}/{rc.status}"


def cbf_rows_satisfied(H: SpecHarness, case: Case, tol: Tol = TOL) -> str | None:
    """Whenever the status is ``optimal``, u satisfies every CBF row
    ``phi0_i.u + phi1_i + mu_i h_i^3 >= 0`` (unit-normalised, within ``tol.row``) and the box."""
    ctrl = H.variant(kind=H.cbf_kind())
    r = _step(ctrl, case)
    if r.status != "optimal":
        return f"status {r.status}"
    rows = ctrl.evaluate(case.t, case.q, case.v)
    s, _n = _cbf_slacks(ctrl, rows, r.u)
    if s.size and not float(s.min()) >= -tol.row * (1.0 + float(np.linalg.norm(r.u))):
        i = int(np.argmin(s))
        raise H.fail(
            "cbf_rows_satisfied",
            case,
            f"status optimal but CBF row {ctrl.constraints.names[i]!r} is violated: "
            f"(phi0.u + phi1 + mu h^3)/|phi0| = {s[i]:.6g} < 0 with u = {r.u.tolist()}",
        )
    if ctrl.bounds is not None:
        lo, hi = ctrl.bounds
        over = max(float(np.max(lo - r.u)), float(np.max(r.u - hi)))
        if over > tol.row:
            raise H.fail(
                "cbf_rows_satisfied", case, f"status optimal but u = {r.u.tolist()} leaves the "
                f"input box by {over:.3g}",
            )  # fmt: skip
    return None


def _invariance(H: SpecHarness, ctrl: Controller, case: Case, name: str, tol: Tol) -> str | None:
    fine = closed_loop(ctrl, case.t, case.q, case.v, tol.horizon, tol.dt / 2)
    bad = [s for s in fine["status"] if s not in _OK_STATUS]
    if bad:
        return f"closed loop met status {bad[0]} (forward invariance needs a feasible QP)"
    if not ctrl.constraints.size:
        return None
    gh = np.concatenate([fine["g"], fine["h"]], axis=1)
    viol = max(0.0, -float(gh.min()))
    if viol == 0.0:
        return None
    # Integration tolerance by step doubling: the same loop at 2 dt estimates the error.
    coarse = closed_loop(ctrl, case.t, case.q, case.v, tol.horizon, tol.dt)
    ghc = np.concatenate([coarse["g"], coarse["h"]], axis=1)
    n = min(len(ghc), (len(gh) + 1) // 2)
    est = float(np.abs(ghc[:n] - gh[: 2 * n : 2]).max()) if n else math.inf
    allowed = 2.0 * est + tol.invariance * (1.0 + float(np.linalg.norm(case.v)))
    if viol > allowed:
        k, i = np.unravel_index(int(np.argmin(gh)), gh.shape)
        l = ctrl.constraints.size
        which = ("g" if i < l else "h") + f"[{ctrl.constraints.names[i % l]!r}]"
        raise H.fail(
            name,
            case,
            f"closed loop ({ctrl.kind}) left C: {which} = {gh[k, i]:.6g} < 0 at t = "
            f"{case.t + k * tol.dt / 2:.6g} (T = {tol.horizon:g} s, dt = {tol.dt / 2:g}); "
            f"the integration error estimate (step doubling) is only {est:.3g}",
        )
    return None


def forward_invariance(H: SpecHarness, case: Case, tol: Tol = TOL) -> str | None:
    """From a state in C, the spec's closed loop stays in C for ``tol.horizon`` s (every
    ``g_i``, ``h_i >= 0`` up to the integration error), whenever every QP along the way was
    feasible: then ``h(t) >= h0/sqrt(1 + 2 mu h0^2 t) > 0`` and ``g(t) >= e^(-gamma t) g0``."""
    return _invariance(H, H.ctrl, case, "forward_invariance", tol)


def h_scaling_safety(H: SpecHarness, case: Case, tol: Tol = TOL) -> str | None:
    """Scaling every ``h_i`` by ``c > 0`` does not change safety.

    ``c h_i`` has the same zero set, so C is unchanged, and its CBF row with the same ``mu_i``,
    ``c dh_i/dt + mu_i c^3 h_i^3 >= 0``, is the row of ``h_i`` with ``mu_i -> c^2 mu_i``: u
    changes, but the guarantee does not. Checked as forward invariance of that controller
    (``c = case.params["c"]``).
    """
    c = float(case.params["c"])
    cs = H.ctrl.constraints
    cs2 = _with_blocks(cs, cs.blocks, mu=cs.mu * c * c)
    return _invariance(H, rebuild(H.ctrl, constraints=cs2), case, "h_scaling_safety", tol)


# ------------------------------------------------------------------------------------ metamorphic
def _rotated_reference(ref: ReferenceTrajectory, tp: Callable, tx: Callable) -> Any:
    def fn(t: Array) -> tuple[Array, Array, Array]:
        p, xi, a = ref.fn(t)
        return tp(p), tx(xi), tx(a)

    return ReferenceTrajectory(ref.kind, fn, ref.time_varying)


def _box_ok(Q: Array, bounds: Any) -> bool:
    if bounds is None:
        return True
    lo, hi = bounds
    a, b = Q @ lo, Q @ hi
    return bool(np.allclose(np.minimum(a, b), lo) and np.allclose(np.maximum(a, b), hi))


def rotation_symmetries(H: SpecHarness) -> st.SearchStrategy[dict[str, Any]]:
    """Rotations that are symmetries of the spec's problem (``Qw`` world, ``Qb`` body frame).

    R3: any ``Qw`` (gravity rotated with it); S2: rotations about e3 (gravity is along -e3) or
    any when ``g = 0``; SO3: ``Qw`` about e3 when there is a gravity torque (any otherwise) and
    any ``Qb``. With input bounds only the signed permutations that map the box onto itself.
    """
    man, bounds = H.ctrl.manifold, H.ctrl.bounds
    ss = H.strategies
    perms = []
    for p in itertools.permutations(range(3)):
        for sg in itertools.product((1.0, -1.0), repeat=3):
            Q = np.zeros((3, 3))
            Q[range(3), p] = sg
            if np.linalg.det(Q) > 0:
                perms.append(Q)
    perms = [P for P in perms if _box_ok(P, bounds)]

    def about_e3(x: float) -> Array:
        return exp_so3(np.array([0.0, 0.0, 2.0 * np.pi * x]))

    e3 = np.array([0.0, 0.0, 1.0])
    act = manifold_entry(man).rotation_action
    fix_e3 = act.fixes_e3(man, bounds is not None)
    unit = st.floats(0.0, 1.0, exclude_max=True)
    if fix_e3:
        world = unit.map(about_e3) if bounds is None else st.sampled_from(
            [P for P in perms if np.allclose(P @ e3, e3)] or [np.eye(3)]
        )  # fmt: skip
    else:
        world = ss.rotations() if bounds is None else st.sampled_from(perms or [np.eye(3)])
    if act.body_frame:
        body = ss.rotations() if bounds is None else st.sampled_from(perms or [np.eye(3)])
        return st.fixed_dictionaries({"Qw": world, "Qb": body})
    return st.fixed_dictionaries({"Qw": world})


def rotated_constraints(
    cs: ConstraintSet, act: Any, Qw: Array, Qb: Array
) -> tuple[ConstraintSet | None, tuple[str, ...]]:
    """Every block rotated by its shape's :meth:`~geocbf_spec.shapes.Shape.rotated`, or None and
    the names of the shapes that have no such symmetry (``rotated`` returned None)."""
    blocks, missing = [], []
    for blk in cs.blocks:
        s2 = blk.shape.rotated(act, Qw, Qb)
        if s2 is None:
            missing.append(blk.shape.name)
        else:
            blocks.append(ShapeBlock(s2, blk.index))
    if missing:
        return None, tuple(dict.fromkeys(missing))
    return _with_blocks(cs, tuple(blocks)), ()


def rotated_controller(ctrl: Controller, Qw: Array, Qb: Array | None = None) -> Controller | None:
    """The whole problem rotated: manifold parameters, constraint shapes (each block's
    ``rotated``), reference, H (see :func:`rotation_equivariance`); None when some shape has no
    rotation symmetry."""
    man, cs = ctrl.manifold, ctrl.constraints
    act = manifold_entry(man).rotation_action
    Qb = np.eye(3) if Qb is None else Qb
    man2 = act.manifold(man, Qw, Qb)
    cs2, _missing = rotated_constraints(cs, act, Qw, Qb)
    if cs2 is None:
        return None
    ref = _rotated_reference(
        ctrl.reference, lambda p: act.point(p, Qw, Qb), lambda x: act.velocity(x, Qw, Qb)
    )
    Hm = act.weight(ctrl.H, Qw, Qb)
    return rebuild(ctrl, manifold=man2, constraints=cs2, reference=ref, H=Hm)


def rotation_equivariance(H: SpecHarness, case: Case, tol: Tol = TOL) -> str | None:
    """Rotating the whole problem rotates the solution.

    Every constraint shape moves with the rotation (:meth:`Shape.rotated
    <geocbf_spec.shapes.Shape.rotated>`: a ball's centre and moving centre, a plane's normal, an
    ellipsoid's axes, a pointing cone's body axis and direction); a spec with a shape whose
    ``rotated`` is None (no symmetry) is not applicable, with the shape named.

    R3/S2: with ``Q`` a symmetry (:func:`rotation_symmetries`), the problem with centres
    ``Q q_i``, reference ``Q q_d(t)``, gravity ``Q g``, weight ``Q H Q^T`` at ``(Q q, Q v)`` has
    the input ``Q u``. SO3: ``R -> Qw R Qb`` (world and body frame), ``W -> Qb^T W``,
    ``J -> Qb^T J Qb``, ``mgrho -> Qb^T mgrho``: the torque is ``Qb^T u``. Every row and the
    QP are invariant (Psi, the metric and the constraint sets are), so the unique QP solution,
    the PD law and the feed-forward transform alike.
    """
    ctrl = H.ctrl
    Qw = np.asarray(case.params["Qw"], dtype=float)
    Qb = np.asarray(case.params.get("Qb", np.eye(3)), dtype=float)
    act = manifold_entry(ctrl.manifold).rotation_action
    _cs2, missing = rotated_constraints(ctrl.constraints, act, Qw, Qb)
    if missing:
        return f"no rotation symmetry for the shape(s) {', '.join(missing)}"
    c2 = rotated_controller(ctrl, Qw, Qb)
    assert c2 is not None
    r1 = _step(ctrl, case)
    q2 = act.point(case.q, Qw, Qb)
    v2, u_exp = act.velocity(case.v, Qw, Qb), act.velocity(r1.u, Qw, Qb)
    r2 = c2.step(case.t, q2, v2)
    if r1.status != r2.status:
        if "inaccurate_fallback" in (r1.status, r2.status):
            # A flagged "the solver's answer failed our checks" (near D the scaled rows reach
            # |d|/|phi0| ~ 1e8) is frame-dependent roundoff, honestly reported: nothing to compare.
            return f"one side flagged inaccurate ({r1.status}/{r2.status})"
        if r1.feasible == r2.feasible and "optimal" not in (r1.status, r2.status):
            return f"fallback statuses {r1.status}/{r2.status}"
        raise H.fail(
            "rotation_equivariance", case,
            f"status {r1.status!r} but {r2.status!r} for the rotated problem",
        )  # fmt: skip
    if r1.status not in _OK_STATUS and ctrl.fallback != "zero":
        return f"fallback {ctrl.fallback} (not unique)"
    err = _close(r2.u, u_exp, tol.agree)
    if not err <= tol.agree:
        raise H.fail(
            "rotation_equivariance",
            case,
            f"rotated problem gives u = {r2.u.tolist()}, expected the rotated input "
            f"{u_exp.tolist()} (relative error {err:.3g} > {tol.agree:g}; status {r1.status})",
        )
    return None


def _scaled_manifold(man: Manifold, c: float) -> Manifold:
    """``man`` with the error function ``c Psi`` (and so ``c e_q``, ``c edot_q``)."""
    base = type(man)

    class ScaledPsi(base):  # type: ignore[valid-type, misc]
        def psi(self, q: Array, p: Array) -> Array:
            return c * base.psi(self, q, p)

        def error(self, q: Array, p: Array) -> Array:
            return c * base.error(self, q, p)

        def error_rate(self, q: Array, xi: Array, p: Array, xi_p: Array) -> Array:
            return c * base.error_rate(self, q, xi, p, xi_p)

    ScaledPsi.__name__ = f"ScaledPsi{base.__name__}"
    m = object.__new__(ScaledPsi)
    m.__dict__.update(man.__dict__)
    return m


def level_scaling_invariance(H: SpecHarness, case: Case, tol: Tol = TOL) -> str | None:
    """Changing the level representation by a factor ``c > 0`` changes nothing.

    Replace the error function by ``c Psi`` (so ``e_q -> c e_q``), every constraint's ``g`` by
    ``c g`` (whatever its shape: a ball's ``b - Psi`` becomes ``c b - c Psi``), and compensate
    ``alpha -> alpha/c``, ``eps -> eps/c``, ``kp -> kp/c``, ``mu -> mu/c^2``. Then ``g -> c g``,
    ``h -> c h``, every CBF row is multiplied by ``c`` (``phi0, phi1 -> c phi0, c phi1`` and
    ``mu h^3 -> c mu h^3``): the same half-space in u, while V, the CLF row, ``u_ff`` and
    ``v_pd`` are unchanged. So C, the QP, its status and u must be unchanged. This is "scaling
    h does not change safety" in the form that is exact for the cubic class-K term.
    """
    ctrl = H.ctrl
    c = float(case.params["c"])
    cs, clf = ctrl.constraints, ctrl.clf
    r1 = _step(ctrl, case)
    n0 = np.linalg.norm(r1.rows.phi0, axis=-1)
    # a row exactly on D (phi0 = 0: speed at rest) stays exactly there when scaled; one merely
    # near D may cross the absolute degenerate-row threshold
    if cs.size and np.any((n0 > 0.0) & (n0 < 1e-6 * max(1.0, 1.0 / c))):
        return "within 1e-6 of D (the degenerate-row threshold is absolute)"
    man = ctrl.manifold
    scaled = tuple(ShapeBlock(_ScaledShape(b.shape, man, c), b.index) for b in cs.blocks)
    cs2 = _with_blocks(cs, scaled, mu=cs.mu / (c * c))
    c2 = rebuild(
        ctrl,
        manifold=_scaled_manifold(ctrl.manifold, c),
        constraints=cs2,
        clf=CLFParams(clf.alpha / c, clf.eps / c, clf.eta),
        kp=ctrl.kp / c,
    )
    r2 = _step(c2, case)
    g2 = c2.evaluate(case.t, case.q, case.v).g
    if cs.size and not np.allclose(g2, c * r1.rows.g, rtol=1e-9, atol=1e-12):
        raise H.fail("level_scaling_invariance", case, f"g is not scaled by c: {g2} vs {r1.rows.g}")
    if r1.status != r2.status:
        raise H.fail(
            "level_scaling_invariance", case,
            f"status {r1.status!r} but {r2.status!r} with the level representation scaled by "
            f"c = {c:g}",
        )  # fmt: skip
    if r1.status not in _OK_STATUS and ctrl.fallback != "zero":
        return "least-violation fallback (not unique)"
    err = _close(r1.u, r2.u, tol.agree)
    if not err <= tol.agree:
        raise H.fail(
            "level_scaling_invariance",
            case,
            f"u = {r1.u.tolist()} but {r2.u.tolist()} with the level representation scaled by "
            f"c = {c:g} (relative {err:.3g} > {tol.agree:g})",
        )
    return None


def redundant_constraint(H: SpecHarness, case: Case, tol: Tol = TOL) -> str | None:
    """Adding a constraint that is inactive at the solution does not change u.

    The added constraint keeps the state out of a small region far from q (R3: a ball of
    radius 1 at distance 3; S2/SO3: a 0.5 rad cone 2 rad away, direction drawn), with
    ``gamma = 5``, ``mu = 100``. If the original u satisfies its row with margin, u is still
    feasible and optimal for the larger QP (KKT with a zero multiplier), and the QP solution
    is unique, so u must not change.
    """
    ctrl = H.ctrl
    man, cs = ctrl.manifold, ctrl.constraints
    U = np.asarray(case.params["dir"], dtype=float)
    d = man.tangent_from_cube(case.q, np.concatenate([[1.0 - 1e-12], U[1:]]), 1.0)
    d = d / max(float(np.linalg.norm(d)), 1e-300)
    if manifold_entry(man).compact:
        p, b = np.asarray(man.retract(case.q, 2.0 * d)), 1.0 - math.cos(0.5)
    else:
        p, b = case.q + 3.0 * d, 0.5
    extra = ShapeBlock(Ball(man, p[None], [b], [-1.0]), np.array([cs.size]))
    cs2 = _with_blocks(
        cs,
        (*cs.blocks, extra),
        names=(*cs.names, "redundant"),
        sign=np.append(cs.sign, -1.0),
        gamma=np.append(cs.gamma, 5.0),
        mu=np.append(cs.mu, 100.0),
    )
    c2 = rebuild(ctrl, constraints=cs2)
    r1 = _step(ctrl, case)
    rows2 = c2.evaluate(case.t, case.q, case.v)
    s, _n = _cbf_slacks(c2, rows2, r1.u)
    if not s[-1] > 1e-3:
        return "the added row is not inactive at u"
    r2 = _step(c2, case)
    if r1.status != r2.status:
        raise H.fail(
            "redundant_constraint", case,
            f"status {r1.status!r} but {r2.status!r} after adding an inactive constraint "
            f"(centre {p.tolist()})",
        )  # fmt: skip
    if r1.status not in _OK_STATUS and ctrl.fallback != "zero":
        return "least-violation fallback"
    err = _close(r1.u, r2.u, tol.agree)
    if not err <= tol.agree:
        raise H.fail(
            "redundant_constraint",
            case,
            f"u = {r1.u.tolist()} but {r2.u.tolist()} after adding a constraint inactive at u "
            f"(centre {p.tolist()}, slack {s[-1]:.3g}; relative {err:.3g})",
        )
    return None


def safety_filter_passthrough(H: SpecHarness, case: Case, tol: Tol = TOL) -> str | None:
    """Where ``u_pd = u_ff + v_pd`` satisfies every CBF row and the box strictly, the safety
    filter returns exactly ``u_pd`` (``v_pd`` recomputed from MATH.md section 4)."""
    ctrl = H.variant(kind="safety_filter")
    r = _step(ctrl, case)
    rows = r.rows
    v_pd = pd_feedback(ctrl.manifold, case.q, rows.e_q, rows.e_v, ctrl.kp, ctrl.kd)
    u_pd = rows.u_ff + v_pd
    s, _n = _cbf_slacks(ctrl, rows, u_pd)
    if s.size and not float(s.min()) > 1e-6 * (1.0 + float(np.linalg.norm(u_pd))):
        return "a CBF row is active at u_pd"
    if ctrl.bounds is not None:
        lo, hi = ctrl.bounds
        if not (np.all(u_pd > lo + 1e-9) and np.all(u_pd < hi - 1e-9)):
            return "u_pd outside the input box"
    if r.status != "optimal":
        raise H.fail(
            "safety_filter_passthrough", case,
            f"no constraint is active at u_pd but the safety filter reports {r.status!r}",
        )  # fmt: skip
    err = _close(r.u, u_pd, 1e-8)
    if not err <= 1e-8:
        raise H.fail(
            "safety_filter_passthrough",
            case,
            f"no constraint is active at u_pd = {u_pd.tolist()}, but the safety filter returns "
            f"u = {r.u.tolist()} (relative {err:.3g} > 1e-8)",
        )
    return None


# ------------------------------------------------------------------------------------ registry
@dataclass(frozen=True)
class Property:
    """A property with the strategy of its cases.

    Attributes
    ----------
    name
        Identifier (test item and generated test name).
    check
        ``check(harness, case, tol=TOL) -> None | str``; raises PropertyFailure.
    strategy
        ``strategy(harness) -> SearchStrategy[Case]``.
    cost
        Relative cost of one example; the number of examples is scaled by ``1/cost``-ish
        (simulating properties draw fewer cases).
    """

    name: str
    check: Callable[..., str | None]
    strategy: Callable[[SpecHarness], st.SearchStrategy[Case]]
    cost: float = 1.0

    @property
    def doc(self) -> str:
        """The first paragraph of the check's docstring, as one line (never cut mid-sentence)."""
        text = (self.check.__doc__ or "").strip()
        first = text.split("\n\n", 1)[0]
        return " ".join(line.strip() for line in first.splitlines())


def _u_cases(H: SpecHarness) -> st.SearchStrategy[Case]:
    ss = H.strategies
    return ss.with_params(ss.mixed_states(), u=ss.inputs())


def _all(H: SpecHarness) -> st.SearchStrategy[Case]:
    return H.strategies.mixed_states()


def _in_C(H: SpecHarness) -> st.SearchStrategy[Case]:
    return H.strategies.mixed_states(in_C=True)


def _rot(H: SpecHarness) -> st.SearchStrategy[Case]:
    ss = H.strategies

    @st.composite
    def build(draw: Any) -> Case:
        c = draw(ss.mixed_states())
        return Case(c.t, c.q, c.v, dict(draw(rotation_symmetries(H))), c.label)

    return build()


def _scale(H: SpecHarness) -> st.SearchStrategy[Case]:
    ss = H.strategies
    c = st.one_of(st.sampled_from([1.0, 0.1, 10.0]), st.floats(0.1, 10.0))
    return ss.with_params(ss.mixed_states(), c=c)


def _mu_scale(H: SpecHarness) -> st.SearchStrategy[Case]:
    ss = H.strategies
    c = st.one_of(st.sampled_from([1.0, 0.5, 2.0]), st.floats(0.5, 2.0))
    return ss.with_params(ss.mixed_states(in_C=True), c=c)


def _dir(H: SpecHarness) -> st.SearchStrategy[Case]:
    from .strategies import unit_floats

    ss = H.strategies
    return ss.with_params(ss.mixed_states(), dir=unit_floats(H.ctrl.manifold.dim))


PROPERTIES: dict[str, Property] = {
    p.name: p
    for p in (
        Property("row_consistency", row_consistency, _u_cases),
        Property("manifold_invariants", manifold_invariants, _all, cost=4.0),
        Property("qp_optimality", qp_optimality, _all),
        Property("backend_agreement", backend_agreement, _all, cost=2.0),
        Property("cbf_rows_satisfied", cbf_rows_satisfied, _all),
        Property("forward_invariance", forward_invariance, _in_C, cost=4.0),
        Property("h_scaling_safety", h_scaling_safety, _mu_scale, cost=4.0),
        Property("rotation_equivariance", rotation_equivariance, _rot),
        Property("level_scaling_invariance", level_scaling_invariance, _scale),
        Property("redundant_constraint", redundant_constraint, _dir),
        Property("safety_filter_passthrough", safety_filter_passthrough, _all),
    )
}
"""Every property, by name, in a stable order."""
