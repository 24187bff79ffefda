"""The ``lipschitz`` check (Remark 5) and the margin's Lipschitz estimate of the certificate:
finite differences at shrinking distances, bisection of suspected jumps, closed loops."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..batch import step_batch
from ..controller import Controller
from .closed_loops import bound_active, closed_loops, state_entry, switch_kind
from .context import VerifyContext
from .draws import at_times, cat_times, draw_in_c, perturb, rseq
from .evidence import INCONCLUSIVE, PASS, Array, fit_slope, json_num
from .sampling import state_distance
from .settings import VerifySettings

__all__ = ["lipschitz_audit", "lipschitz_check", "margin_lipschitz"]


def margin_lipschitz(
    ctx: VerifyContext, st: VerifySettings, worst: tuple[Array, Array, Any], cap: float
) -> dict[str, Any]:
    """Largest finite-difference slope of the capped margin ``min(m, cap)`` away from D.

    Only the sign of m matters, so the certificate uses ``min(m, cap)`` (same sign, same minimum
    over the samples when ``cap`` exceeds it, and a Lipschitz constant no larger than m's): the
    huge slopes of m where no row is threatened (``mu h^3`` terms) do not count.
    """
    q, v, t, _ = draw_in_c(ctx, 3, st.margin_pairs)
    if worst[0].shape[0]:
        q = np.concatenate([q, worst[0]])
        v = np.concatenate([v, worst[1]])
        t = cat_times(ctx, t, worst[2])
    best = 0.0
    per_rho = []
    if q.shape[0] == 0:
        return {"estimate": None, "per_rho": [], "pairs": 0}
    # the numpy rows (ctx.analyse's default): a slope at rho = 1e-4 divides the rows' last bits
    # by rho, so the compiled rows (equal to rounding) would move the estimate by ~1e-12
    a0 = ctx.analyse(q, v, t)
    d = ctx.manifold.dim
    U = rseq(ctx.seed, 9, q.shape[0], 2 * d + 1)
    pairs = 0
    m0 = np.minimum(a0.margin.margin, cap)

    def slopes(a1: Any, dist: Array) -> Array:
        ok = a0.in_c & a1.in_c & (dist > 0)
        if ctx.constraints.size:
            ok &= (a0.phi0_norm >= st.taus[0]).all(-1) & (a1.phi0_norm >= st.taus[0]).all(-1)
        ok &= np.isfinite(a0.margin.margin) & np.isfinite(a1.margin.margin)
        m1 = np.minimum(a1.margin.margin, cap)
        return np.asarray(np.abs(m1 - m0)[ok] / dist[ok])

    for rho in st.rhos:
        q2, v2 = perturb(ctx, q, v, rho, U)  # at the same time t
        ratio = slopes(ctx.analyse(q2, v2, t), state_distance(ctx.manifold, q, v, q2, v2))
        if ctx.moving:  # the time direction of the metric too: (q, v, t) against (q, v, t +- rho)
            t2 = np.where(t + rho <= ctx.t_final, t + rho, t - rho)
            ratio = np.concatenate([ratio, slopes(ctx.analyse(q, v, t2), np.abs(t2 - t))])
        mx = float(ratio.max()) if ratio.size else 0.0
        per_rho.append({"rho": rho, "pairs": int(ratio.size), "max_slope": mx})
        pairs += int(ratio.size)
        best = max(best, mx)
    return {"estimate": best, "cap": json_num(cap), "per_rho": per_rho, "pairs": pairs}


def _active_rows(ctx: VerifyContext, ctrl: Controller, phi0: Array, active: Any, u: Array) -> Array:
    """Unit rows of the active CBF constraints and of the active input bounds at one state."""
    rows = []
    if ctrl.constraints.size and active is not None and np.any(active):
        ph = phi0[np.asarray(active, bool)]
        nrm = np.linalg.norm(ph, axis=-1, keepdims=True)
        rows.append(ph / np.maximum(nrm, 1e-300))
    if ctrl.bounds is not None:
        lo, hi = ctrl.bounds
        at = (np.abs(u - lo) <= ctx.tol.audit_active_bound) | (
            np.abs(u - hi) <= ctx.tol.audit_active_bound
        )
        if at.any():
            rows.append(np.eye(u.shape[-1])[at])
    return np.concatenate(rows) if rows else np.zeros((0, u.shape[-1]))


def _sigma_min(A: Array) -> float | None:
    k = A.shape[0]
    if k == 0:
        return None
    if k > A.shape[-1]:  # more active rows than inputs: linearly dependent
        return 0.0
    return float(np.linalg.svd(A, compute_uv=False)[-1])


def lipschitz_check(
    ctx: VerifyContext, st: VerifySettings, worst: tuple[Array, Array, Any]
) -> dict[str, Any]:
    """The ``lipschitz`` check (module doc) of the spec's controller, with its closed loops: half
    of ``lipschitz_pairs`` base states uniform in C (stream 4), the rest from ``worst`` (the
    sampled states of smallest margin), audited by :func:`lipschitz_audit`."""
    from ..api import compile_spec

    ctrl = compile_spec(ctx.spec)
    n_uniform = st.lipschitz_pairs - st.lipschitz_pairs // 2
    qu, vu, tu, _ = draw_in_c(ctx, 4, n_uniform)
    nw = st.lipschitz_pairs - qu.shape[0]
    q = np.concatenate([worst[0][:nw], qu]) if nw > 0 else qu
    v = np.concatenate([worst[1][:nw], vu]) if nw > 0 else vu
    tc = cat_times(ctx, at_times(worst[2], slice(0, max(nw, 0))), tu) if nw > 0 else tu
    return lipschitz_audit(ctx, st, ctrl, q, v, tc)


def lipschitz_audit(
    ctx: VerifyContext,
    st: VerifySettings,
    ctrl: Controller,
    q: Array,
    v: Array,
    tc: Any,
    x0: tuple[Array, Array] | None = None,
) -> dict[str, Any]:
    """Remark 5 for ``ctrl`` at the base states ``(q, v)`` of C (drawn at the times ``tc`` when
    a constraint moves), generic in the manifold and the input dimension (single bodies and
    products alike).

    Each base state is perturbed at every ``rho`` of ``st.rhos`` (:func:`.draws.perturb`);
    ``|u(x) - u(x')| / d(x, x')`` per pair, the slope of ``log max ratio`` against ``log rho``,
    bisection of the three worst pairs (:func:`_bisect_jump`), the active-set switches and the
    LICQ margin (:func:`_active_rows`, :func:`_sigma_min`); then the closed loops of
    :func:`.closed_loops.closed_loops` from ``x0`` (default: the spec's initial state).
    INCONCLUSIVE on chatter (with its states), a confirmed jump, a slope below -0.25,
    non-optimal solves or a ratio spread over 10x; else PASS (finite differences cannot prove a
    jump, nor its absence)."""
    out: dict[str, Any] = {
        "controller": ctrl.kind,
        "backend": ctrl.backend_name,
        "times": (
            "t of each pair: the time its base state was drawn in C at, in [0, "
            "simulation.t_final] (a constraint moves: C depends on t)"
            if ctx.moving
            else "t of each pair: low-discrepancy in [0, simulation.t_final] (u depends on t)"
        ),
    }
    if q.shape[0] == 0:
        out.update(status=INCONCLUSIVE, summary="no states in C to audit", pairs=0)
        return out
    d = ctx.manifold.dim
    U = rseq(ctx.seed, 10, q.shape[0], 2 * d + 2)
    # the control law depends on t through the reference: audit at times spread over the run
    # (a moving constraint: at the times the states were drawn in C at)
    T = float(ctx.spec.simulation.t_final) * U[:, -1]
    if ctx.moving:
        T = np.asarray(tc, dtype=float)
    # one batched step per rho (geocbf_spec.batch: same law and statuses as Controller.step)
    base = step_batch(ctrl, T, q, v)
    statuses: dict[str, int] = {}
    for stt in base.status:
        statuses[str(stt)] = statuses.get(str(stt), 0) + 1
    sig = []
    for j in range(q.shape[0]):
        s = _sigma_min(_active_rows(ctx, ctrl, base.rows.phi0[j], base.active[j], base.u[j]))
        if s is not None:
            sig.append(s)
    per_rho = []
    worst_pairs: list[dict[str, Any]] = []
    switches = 0
    switch_kinds = {"cbf": 0, "bound": 0, "bound_cbf": 0}
    total = 0
    for rho in st.rhos:
        q2, v2 = perturb(ctx, q, v, rho, U)
        # membership of C only: the compiled rows (a sign of g and h, not a difference quotient)
        an2 = ctx.analyse(q2, v2, T, only_in_c=True, compiled=True)
        dist = state_distance(ctx.manifold, q, v, q2, v2)
        sel = np.flatnonzero(an2.in_c & (dist > 0))
        r2 = step_batch(ctrl, T[sel], q2[sel], v2[sel])
        ratios = []
        for k, j in enumerate(sel.tolist()):
            statuses[str(r2.status[k])] = statuses.get(str(r2.status[k]), 0) + 1
            ratio = float(np.linalg.norm(r2.u[k] - base.u[j]) / dist[j])
            ratios.append(ratio)
            total += 1
            kind = switch_kind(
                bound_active(ctx, ctrl, base.u[j]),
                bound_active(ctx, ctrl, r2.u[k]),
                base.active[j],
                r2.active[k],
            )
            if kind is not None:
                switches += 1
                switch_kinds[kind] += 1
            worst_pairs.append(
                {
                    "rho": rho,
                    "ratio": ratio,
                    "x": state_entry(ctx, q[j], v[j], float(T[j])),
                    "x_prime": state_entry(ctx, q2[j], v2[j], float(T[j])),
                    "distance": float(dist[j]),
                    "status": [str(base.status[j]), str(r2.status[k])],
                    "_j": j,
                }
            )
        ra = np.asarray(ratios)
        per_rho.append(
            {
                "rho": rho,
                "pairs": int(ra.size),
                "max_ratio": json_num(ra.max()) if ra.size else None,
                "median_ratio": json_num(np.median(ra)) if ra.size else None,
            }
        )
    mx = np.array([p["max_ratio"] if p["max_ratio"] is not None else np.nan for p in per_rho])
    rh = np.asarray(st.rhos, dtype=float)
    pos = np.isfinite(mx) & (mx > 0)
    slope = fit_slope(np.log(rh[pos]), np.log(mx[pos])) if pos.sum() >= 2 else 0.0
    worst_pairs.sort(key=lambda p: -p["ratio"])
    probes = [
        _bisect_jump(ctx, ctrl, q[p["_j"]], v[p["_j"]], U[p["_j"]], p["rho"], T[p["_j"]])
        for p in worst_pairs[:3]
        if p["ratio"] > 0
    ]
    for p in worst_pairs:
        p.pop("_j")
    jumps = [p for p in probes if p["jump"]]
    finite = mx[pos]
    spread = float(finite.max() / finite.min()) if finite.size >= 2 else 1.0
    licq_fail = int(sum(1 for s in sig if s < ctx.tol.audit_licq))
    nonopt = sum(n for k, n in statuses.items() if k not in ("optimal", "saturated"))
    out.update(
        pairs=total,
        base_states=int(q.shape[0]),
        per_rho=per_rho,
        slope=slope,
        slope_note=(
            "slope of log(max ratio) vs log(rho): ~0 Lipschitz, ~-1/2 LICQ failure, ~-1 jump"
        ),
        licq_margin=json_num(min(sig)) if sig else None,
        licq_states_with_active_rows=len(sig),
        licq_failures=licq_fail,
        active_set_switches=switches,
        switch_kinds=switch_kinds,
        statuses=statuses,
        worst_pairs=worst_pairs[:5],
        ratio_spread=spread,
        jump_probes=probes,
        jumps_confirmed=len(jumps),
    )
    loops = closed_loops(ctx, st, ctrl, x0)
    out["closed_loops"] = loops
    chatter = [lp for lp in loops["loops"] if lp["chatter"]]
    if chatter:
        wl = max(chatter, key=lambda lp: lp["reversals"])
        out["flagged"] = ["chatter"]
        out["status"] = INCONCLUSIVE
        out["summary"] = (
            f"closed-loop chatter: {wl['jumps']} jumps |du| > {loops['jump_threshold']:.3g} "
            f"({wl['reversals']} reversals) in {wl['seconds']:g} s from the "
            f"{wl['start']}; largest |du|/|dx| between steps {_fmt_num(wl['max_ratio'])} "
            f"(sampled pairs: {_fmt_num(max((p['max_ratio'] or 0.0) for p in per_rho))}); "
            f"active set switches bound<->CBF {wl['switch_kinds']['bound_cbf']}, bound "
            f"{wl['switch_kinds']['bound']}, CBF {wl['switch_kinds']['cbf']}"
        )
    elif jumps:
        jp = max(jumps, key=lambda p: p["final_change"])
        out["status"] = INCONCLUSIVE
        out["summary"] = (
            f"discontinuity: bisection keeps |du| = {jp['final_change']:.3g} across "
            f"d = {jp['final_distance']:.2g} (statuses {jp['statuses']}); slope {slope:.2f}"
        )
    elif slope is not None and slope < -0.25:
        kind = "jump" if slope < -0.75 else "LICQ failure"
        out["status"] = INCONCLUSIVE
        out["summary"] = f"slope {slope:.2f}: suspected {kind} (finite differences, not a proof)"
    elif nonopt:
        out["status"] = INCONCLUSIVE
        out["summary"] = (
            f"{nonopt} solves were not optimal (fallbacks): the law is not the QP's there"
        )
    elif spread > 10.0:
        out["status"] = INCONCLUSIVE
        out["summary"] = (
            f"max ratio varies {spread:.3g}x over rho (slope {slope:.2f}): a jump or kink "
            "caught at the larger rho only"
        )
    else:
        out["status"] = PASS
        out["summary"] = f"slope {slope:.2f} (Lipschitz-consistent) over {total} pairs"
    return out


def _fmt_num(x: Any) -> str:
    return "n/a" if x is None else format(float(x), ".3g")


def _bisect_jump(
    ctx: VerifyContext,
    ctrl: Controller,
    q: Array,
    v: Array,
    U: Array,
    rho: float,
    t: float = 0.0,
    iters: int = 30,
) -> dict[str, Any]:
    """Bisect the perturbation path of a pair, keeping the half where u changes more.

    The kept half carries at least half of the change (triangle inequality). After ``iters``
    halvings a Lipschitz law leaves ``|du| <= L rho 2^-iters`` (~0), while a jump of size J stays
    in the kept half (its change is >= J minus the continuous part): a jump is *confirmed* when
    the final change is at least a quarter of the initial one across ``d ~ rho 2^-iters``.
    """

    def point(s: float) -> tuple[Array, Array]:
        if s == 0.0:
            return q, v
        q2, v2 = perturb(ctx, q[None], v[None], s * rho, U[None])
        return q2[0], v2[0]

    def u_at(s: float) -> tuple[Array, str]:
        qs, vs = point(s)
        r = ctrl.step(t, qs, vs, check=False)
        return r.u, r.status

    a, b = 0.0, 1.0
    (ua, sa), (ub, sb) = u_at(a), u_at(b)
    du0 = float(np.linalg.norm(ub - ua))
    for _ in range(iters):
        m = 0.5 * (a + b)
        um, sm = u_at(m)
        if np.linalg.norm(um - ua) >= np.linalg.norm(ub - um):
            b, ub, sb = m, um, sm
        else:
            a, ua, sa = m, um, sm
    qa, va = point(a)
    qb, vb = point(b)
    d = float(state_distance(ctx.manifold, qa[None], va[None], qb[None], vb[None])[0])
    du = float(np.linalg.norm(ub - ua))
    return {
        "rho": rho,
        "initial_change": du0,
        "final_change": du,
        "final_distance": d,
        "statuses": [str(sa), str(sb)],
        "x": state_entry(ctx, qa, va, t),
        "x_prime": state_entry(ctx, qb, vb, t),
        "jump": bool(du0 > 0 and du >= 0.25 * du0 and du > 1e-6),
    }
