"""What every check reports with: statuses, JSON-safe numbers, states, the audit controller
and the counterexample with its independent re-check (linprog and the QP backend)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..controller import Controller
from ..errors import StateError
from .context import VerifyContext
from .margin import margin_linprog

Array = NDArray[Any]
"""Any numpy array (float, bool or integer)."""

__all__ = [
    "FAIL",
    "INCONCLUSIVE",
    "PASS",
    "Array",
    "audit_controller",
    "binding_names",
    "counterexample",
    "fit_slope",
    "json_num",
    "recheck_state",
    "state_json",
]

PASS, FAIL, INCONCLUSIVE = "PASS", "FAIL", "INCONCLUSIVE"


def json_num(x: Any) -> float | None:
    """JSON-safe float (None for None, inf, NaN)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def state_json(man: Any, q: Array, v: Array, t: float = 0.0) -> dict[str, Any]:
    """A state as report JSON: ``{"q": ..., "v": ..., "t": ...}`` (lists and a float)."""
    return {"q": np.asarray(q).tolist(), "v": np.asarray(v).tolist(), "t": float(t)}


def fit_slope(x: Array, y: Array) -> float | None:
    """Least-squares slope of ``y`` against ``x`` over the finite pairs (None with fewer than 2)."""
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2:
        return None
    return float(np.polyfit(x[ok], y[ok], 1)[0])


def binding_names(ctx: VerifyContext, lam: Array) -> list[str]:
    """The names of the constraints whose multiplier in ``lam`` is positive (binding rows)."""
    return [ctx.constraints.names[i] for i in np.flatnonzero(lam > 1e-9)]


def audit_controller(ctx: VerifyContext) -> Controller:
    """The paper's hard QP (clf_cbf_qp) with the verification box: the re-check of a state."""
    spec = ctx.spec
    return Controller(
        ctx.manifold,
        ctx.constraints,
        ctx.clf,
        ctx.reference,
        kind="clf_cbf_qp",
        H=np.asarray(spec.qp.H_matrix(), dtype=float),
        lam=spec.qp.lambda_,
        bounds=(ctx.lo, ctx.hi),
        fallback="zero",
        backend=spec.qp.backend,
    )


def recheck_state(
    ctx: VerifyContext, q: Array, v: Array, qp: Controller | None = None, t: float = 0.0
) -> dict:
    """Independent re-check of one state (at ``t`` when a constraint moves): linprog margin and
    the QP backend's verdict."""
    t = float(ctx.times(t))
    r = ctx.rows(q[None], v[None], t)
    a, b = ctx.scaled(r)
    note = None
    try:
        lp: float | None = margin_linprog(a[0], b[0], ctx.lo, ctx.hi)
    except ImportError:  # scipy is optional at run time: the QP backends still re-check
        lp = None
    except (RuntimeError, ValueError) as exc:  # HiGHS refuses rows beyond its range (|b| ~ 1e20)
        lp, note = None, f"linprog could not solve this state: {str(exc)[:200]}"
    out: dict[str, Any] = {"linprog_margin": json_num(lp)}
    if note is not None:
        out["linprog_note"] = note
    if qp is not None:
        try:
            res = qp.step(t, q, v)
            out["qp_status"] = res.status
            out["qp_feasible"] = bool(res.feasible)
        except StateError as exc:  # pragma: no cover - states come from the manifold maps
            out["qp_status"] = f"state_error: {exc}"
            out["qp_feasible"] = None
    return out


def counterexample(
    ctx: VerifyContext,
    q: Array,
    v: Array,
    margin: float,
    lam: Array,
    *,
    qp: Controller | None,
    where: str,
    dist_d: float | None = None,
    t: float = 0.0,
) -> dict[str, Any]:
    """The report entry of an infeasible state: the state, its margin and binding rows, ``where``
    it was found, its distance to D, its rows and the independent re-check
    (:func:`recheck_state`)."""
    t = float(ctx.times(t))
    r = ctx.rows(q[None], v[None], t)
    ce = state_json(ctx.manifold, q, v, t)
    ce["margin"] = float(margin)
    ce["binding_rows"] = binding_names(ctx, lam)
    ce["where"] = where
    if dist_d is None:
        dist_d = float(ctx.distance_to_d(q[None], t)[0])
    ce["distance_to_D"] = json_num(dist_d)
    ce["phi0_norm"] = np.linalg.norm(r.phi0[0], axis=-1).tolist()
    ce["g"] = r.g[0].tolist()
    ce["h"] = r.h[0].tolist()
    ce.update(recheck_state(ctx, q, v, qp, t))
    return ce
