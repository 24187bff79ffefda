"""Short closed loops of the spec's controller for the Lipschitz audit: jumps, reversals
(chatter) and active-set switches between consecutive steps."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..batch import step_batch
from ..controller import Controller
from ..errors import StateError, UsageError
from .context import VerifyContext
from .draws import draw_in_c
from .evidence import Array, json_num, state_json
from .sampling import state_distance
from .settings import VerifySettings

__all__ = ["bound_active", "closed_loops", "loop_stats", "state_entry", "switch_kind"]


def state_entry(ctx: VerifyContext, q: Array, v: Array, t: float = 0.0) -> dict[str, Any]:
    """A state as report JSON in the context's own form where it has one (a product's, per
    body: :meth:`.product.ProductVerifyContext.state_json`), else :func:`.evidence.state_json`
    (flat lists)."""
    own = getattr(ctx, "state_json", None)
    if callable(own):
        return dict(own(q, v, t))
    return state_json(ctx.manifold, q, v, t)


def bound_active(ctx: VerifyContext, ctrl: Controller, u: Array) -> Array:
    """``(..., 2 n)`` bool: the lower and upper input bounds active at ``u`` (all False without
    bounds)."""
    u = np.asarray(u, dtype=float)
    if ctrl.bounds is None:
        return np.zeros((*u.shape[:-1], 2 * u.shape[-1]), dtype=bool)
    lo, hi = ctrl.bounds
    tol = ctx.tol.audit_active_bound
    return np.concatenate([np.abs(u - lo) <= tol, np.abs(u - hi) <= tol], axis=-1)


def switch_kind(b0: Array, b1: Array, c0: Any, c1: Any) -> str | None:
    """How the active set changes between two solutions: ``"cbf"`` (only CBF rows), ``"bound"``
    (only input-bound rows), ``"bound_cbf"`` (both: a bound row traded for a CBF row), None."""
    cb = not np.array_equal(np.asarray(c0, bool), np.asarray(c1, bool))
    bb = not np.array_equal(b0, b1)
    if cb and bb:
        return "bound_cbf"
    if cb:
        return "cbf"
    return "bound" if bb else None


def closed_loops(
    ctx: VerifyContext,
    st: VerifySettings,
    ctrl: Controller,
    x0: tuple[Array, Array] | None = None,
) -> dict[str, Any]:
    """Short closed loops of the spec's controller (:func:`geocbf_spec.simulate.simulate`):
    from the initial state ``x0`` (default: the spec's, :func:`geocbf_spec.build.initial_state`)
    over ``min(t_final, LOOP_SECONDS_INITIAL)`` and from ``closed_loops - 1`` states of C
    (stream 14) over ``LOOP_SECONDS_SAMPLED``. Generic in the manifold and the input dimension
    (single bodies and products alike).

    Along each: ``|du| / |dx|`` between consecutive steps (the product metric of
    :mod:`.sampling`), the jumps ``|du| > LOOP_JUMP_FRACTION * max_j (hi_j - lo_j)`` of the
    verification box, the reversals (a jump followed by a jump the other way: ``du_k . du_{k-1}
    < 0``, the signature of chatter) and the active-set switches (CBF rows and input-bound rows,
    recomputed by :func:`geocbf_spec.batch.step_batch` at the recorded states). A loop chatters
    when it has at least ``LOOP_CHATTER_REVERSALS`` reversals."""
    from ..build import initial_state
    from ..simulate import simulate
    from .limits import (
        LOOP_CHATTER_REVERSALS,
        LOOP_JUMP_FRACTION,
        LOOP_SECONDS_INITIAL,
        LOOP_SECONDS_SAMPLED,
        LOOP_STATES_LISTED,
    )

    thr = LOOP_JUMP_FRACTION * float(np.max(ctx.hi - ctx.lo))
    starts: list[tuple[str, Array, Array, float]] = []
    if st.closed_loops:
        q0, v0 = initial_state(ctx.spec) if x0 is None else x0
        starts.append(("spec's initial state", q0, v0, LOOP_SECONDS_INITIAL))
    if st.closed_loops > 1:
        qs, vs, _, _ = draw_in_c(ctx, 14, st.closed_loops - 1)
        for k in range(qs.shape[0]):
            starts.append((f"state {k} of C", qs[k], vs[k], LOOP_SECONDS_SAMPLED))
    dt = float(ctx.spec.simulation.dt)
    loops: list[dict[str, Any]] = []
    for label, q0, v0, secs in starts:
        T = min(float(ctx.spec.simulation.t_final), secs)
        try:
            run = simulate(ctrl, t_final=T, dt=dt, q0=q0, v0=v0)
        except (StateError, UsageError) as exc:  # a start the controller refuses: say so
            loops.append(_empty_loop(label, f"not simulated: {str(exc)[:200]}"))
            continue
        loops.append(loop_stats(ctx, ctrl, run, label, thr, LOOP_STATES_LISTED))
        loops[-1]["chatter"] = loops[-1]["reversals"] >= LOOP_CHATTER_REVERSALS
    ratios = [lp["max_ratio"] for lp in loops if lp["max_ratio"] is not None]
    return {
        "what": (
            "closed loops of the controller (RK4, the spec's dt): |u_{k+1} - u_k| / d(x_k, "
            "x_{k+1}) between consecutive steps, jumps |du| > jump_threshold, reversals (a jump "
            "followed by one the other way) and active-set switches of the CBF and input-bound "
            f"rows; a loop chatters at >= {LOOP_CHATTER_REVERSALS} reversals"
        ),
        "jump_threshold": thr,
        "dt": dt,
        "max_ratio": json_num(max(ratios)) if ratios else None,
        "loops": loops,
    }


def _empty_loop(label: str, note: str) -> dict[str, Any]:
    return {
        "start": label,
        "seconds": 0.0,
        "steps": 0,
        "max_ratio": None,
        "max_jump": 0.0,
        "jumps": 0,
        "reversals": 0,
        "switches": 0,
        "switch_kinds": {"cbf": 0, "bound": 0, "bound_cbf": 0},
        "statuses": {},
        "switch_states": [],
        "chatter": False,
        "note": note,
    }


def loop_stats(
    ctx: VerifyContext, ctrl: Controller, run: Any, label: str, thr: float, listed: int
) -> dict[str, Any]:
    """The figures of one closed loop (:func:`closed_loops`)."""
    man = ctx.manifold
    n = len(run.t)
    out = _empty_loop(label, "")
    out.pop("note")
    out["seconds"] = float(run.t[-1]) if n else 0.0
    out["steps"] = n
    st_counts: dict[str, int] = {}
    for s in run.status:
        st_counts[str(s)] = st_counts.get(str(s), 0) + 1
    out["statuses"] = st_counts
    if n < 2:
        return out
    u = np.asarray(run.u, dtype=float)
    du_vec = np.diff(u, axis=0)
    du = np.linalg.norm(du_vec, axis=-1)
    Q, V, T = np.asarray(run.q), np.asarray(run.v), np.asarray(run.t, dtype=float)
    dx = state_distance(man, Q[:-1], V[:-1], Q[1:], V[1:])
    ratio = np.where(dx > 0, du / np.where(dx > 0, dx, 1.0), np.where(du > 0, np.inf, 0.0))
    big = du > thr
    rev = np.zeros_like(big)
    rev[1:] = big[1:] & big[:-1] & ((du_vec[1:] * du_vec[:-1]).sum(-1) < 0)
    # active sets at the recorded states (the same law as the steps: geocbf_spec.batch)
    b = step_batch(ctrl, T, Q, V)
    bnd = bound_active(ctx, ctrl, b.u)
    kinds = {"cbf": 0, "bound": 0, "bound_cbf": 0}
    sw_at: list[tuple[int, str]] = []
    for k in range(n - 1):
        kind = switch_kind(bnd[k], bnd[k + 1], b.active[k], b.active[k + 1])
        if kind is not None:
            kinds[kind] += 1
            sw_at.append((k, kind))
    fin = ratio[np.isfinite(ratio)]
    out.update(
        max_ratio=json_num(fin.max()) if fin.size else None,
        max_jump=float(du.max()),
        jumps=int(big.sum()),
        reversals=int(rev.sum()),
        switches=len(sw_at),
        switch_kinds=kinds,
    )
    # the states where it switches: the largest jumps first (with the active sets either side)
    names = list(ctx.constraints.names)
    nb = bnd.shape[-1] // 2

    def rows_of(k: int) -> list[str]:
        act = [names[i] for i in np.flatnonzero(np.asarray(b.active[k], bool))]
        act += [f"u[{j}] >= lower" for j in np.flatnonzero(bnd[k, :nb])]
        act += [f"u[{j}] <= upper" for j in np.flatnonzero(bnd[k, nb:])]
        return act

    order = np.argsort(-du, kind="stable")[:listed]
    kind_at = dict(sw_at)
    out["switch_states"] = [
        {
            "x": state_entry(ctx, Q[k], V[k], float(T[k])),
            "du": float(du[k]),
            "ratio": json_num(ratio[k]),
            "active_before": rows_of(int(k)),
            "active_after": rows_of(int(k) + 1),
            "switch": kind_at.get(int(k), "none"),
        }
        for k in order.tolist()
        if du[k] > 0
    ]
    return out
