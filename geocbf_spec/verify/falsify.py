"""Falsification: minimise the exact margin by local optimisation on ``K cap C`` (issue 15 item 3).

Sampling misses small infeasible pockets (a thin region of C near the boundary of K, where the
approach speed is at the velocity bound and ``h`` is about 0). Before any verdict, ``verify``
therefore runs a bounded, deterministic local search for a state of negative margin:

* **the objective** is the exact margin ``m(x)`` of :func:`.margin.box_margin` (the one source of
  it, through :meth:`.context.VerifyContext.analyse`); a state with ``m < -audit_margin`` is a
  counterexample like any sampled one (re-checked by HiGHS and the QP backend, replayable with
  ``--replay``, carrying its ``t`` when a constraint moves);
* **the feasible set** is ``K cap C``: ``g_i >= 0``, ``h_i >= 0``, ``|v| <= velocity_bound``, the
  position box of a non-compact manifold (``Domain.box``) and ``0 <= t <= t_final`` on a timed
  domain. Every iterate stays in it (a step that leaves it is corrected along the gradients of
  the violated constraints and refused if still outside);
* **the chart** is centred at the current iterate, built from the manifold's primitives only:
  ``q' = retract(q, z_q . E(q))``, ``v' = tangent_project(q', v + z_v . E(q))`` with ``E`` the
  rows of ``tangent_basis(q)`` (and ``t' = t + z_t``). ``z = 0`` is the iterate, so the chart is
  re-centred after every accepted step (no global chart, no branch on the manifold);
* **the step** is projected steepest descent in ``z``: central finite differences give the
  gradient of ``m`` and of every constraint; the descent direction is projected off the
  gradients of the nearly active constraints (sliding along ``h = 0``, ``|v| = velocity_bound``,
  the box faces); a backtracking line search over ``FALSIFY_LINE_STEPS`` halvings keeps the
  best feasible decrease; a start whose step shrinks below ``FALSIFY_MIN_STEP`` has converged.
  All starts move in lock-step, vectorised (one :meth:`analyse` call per stage).
* **the starts** are, by kind (each kind keeps its lowest-margin candidates): the lowest-margin
  samples of the feasibility run; auxiliary low-discrepancy states of C; the velocity faces and
  corners of K (``v = +-velocity_bound e_k`` along the tangent basis and ``v`` scaled to the
  bound); the position-box corners (a non-compact manifold); the constraint boundaries
  ``g_i = 0`` (each shape's ``boundary_points``) with ``v = 0`` and at the velocity corners; and
  ``h_i = 0`` (bisection on the speed along each velocity corner direction).

Budget: ``evaluations`` margin evaluations in all (``limits.FALSIFY_EVALUATIONS`` by default,
``VerifySettings.falsify_evaluations`` / ``--falsify-evaluations``; 0 switches it off). The
number of evaluations, not the time, is the budget, so the same seed gives the same report; the
time it took is in the report's ``run`` block.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .context import VerifyContext
from .limits import (
    FALSIFY_ACTIVE,
    FALSIFY_FD_STEP,
    FALSIFY_LINE_STEPS,
    FALSIFY_MAX_ITERATIONS,
    FALSIFY_MAX_STARTS,
    FALSIFY_MIN_STEP,
    FALSIFY_START_STEP,
)

Array = NDArray[Any]
"""Any numpy array (float, bool or integer)."""

__all__ = ["FalsifyResult", "StartSet", "evaluation_budget", "falsify", "start_states"]


def evaluation_budget(ctx: VerifyContext, requested: int) -> tuple[int, str | None]:
    """The evaluations the search may use: ``requested``, capped so that the estimated time of
    the margins (the verify plan's cost model, plus ``FALSIFY_SECONDS_PER_STATE`` for the rows)
    stays below ``FALSIFY_MAX_SECONDS``; a deterministic cap (the same spec always gets the
    same budget). Returns the budget and a note when it was capped."""
    from .limits import (
        FALSIFY_MAX_SECONDS,
        FALSIFY_SECONDS_PER_STATE,
        MARGIN_SECONDS_PER_CANDIDATE,
        MARGIN_SECONDS_PER_ENTRY_PIVOT,
    )
    from .margin import margin_cost, uses_enumeration

    l, n = ctx.constraints.size, int(ctx.lo.shape[0])
    unit = (
        MARGIN_SECONDS_PER_CANDIDATE if uses_enumeration(l, n) else MARGIN_SECONDS_PER_ENTRY_PIVOT
    )
    per_state = FALSIFY_SECONDS_PER_STATE + margin_cost(l, n) * unit
    cap = int(FALSIFY_MAX_SECONDS / per_state)
    if requested <= cap:
        return requested, None
    return cap, (
        f"capped from {requested} to {cap} evaluations: about {per_state:.3g} s per state "
        f"({l} constraints), FALSIFY_MAX_SECONDS = {FALSIFY_MAX_SECONDS:g}"
    )


@dataclass
class StartSet:
    """Candidate starts ``(q, v, t)`` with the kind each came from (``kind[i]`` indexes
    ``kinds``)."""

    q: Array
    v: Array
    t: Array
    kind: Array
    kinds: list[str] = field(default_factory=list)


@dataclass
class FalsifyResult:
    """What the search found.

    Attributes
    ----------
    q, v, t
        The final iterate of every start (``t`` is zeros on an untimed domain).
    margin
        Its exact margin.
    start_kind
        The kind of start of every iterate (a string).
    starts, iterations, evaluations
        Work done: starts kept, lock-step iterations, margin evaluations.
    converged
        Starts whose step shrank below ``FALSIFY_MIN_STEP``.
    start_margin
        The margin of every start (before the search).
    """

    q: Array
    v: Array
    t: Array
    margin: Array
    start_kind: list[str]
    starts: int
    iterations: int
    evaluations: int
    converged: int
    start_margin: Array


class _Problem:
    """Margin and constraints of ``K cap C`` at batches of states, and the chart moves."""

    def __init__(self, ctx: VerifyContext) -> None:
        self.ctx = ctx
        self.man = ctx.manifold
        self.d = self.man.dim
        self.timed = ctx.domain.timed
        self.D = 2 * self.d + int(self.timed)
        self.vb = float(ctx.domain.velocity_bound)
        self.box = ctx.domain.box
        self.box_entries = _box_entries(self.man, self.box)
        self.evaluations = 0

    def evaluate(self, q: Array, v: Array, t: Array) -> tuple[Array, Array]:
        """``(margin (S,), constraints (S, c))``: every constraint ``>= 0`` on ``K cap C``."""
        ctx = self.ctx
        S = q.shape[0]
        self.evaluations += S
        # the margin needs the CBF rows only: the CLF rows (40 % of the rows' cost) are skipped;
        # the CBF rows and so the margins are the same numbers either way
        an = ctx.analyse(q, v, t if self.timed else 0.0, clf=False)
        m = np.where(np.isfinite(an.margin.margin), an.margin.margin, np.inf)
        cols = [an.rows.g, an.rows.h, (self.vb - np.linalg.norm(v, axis=-1))[:, None]]
        if self.box is not None and self.box_entries is not None:
            lo, hi = self.box
            sl, scale = self.box_entries
            pos = scale * q.reshape(S, -1)[:, sl]  # the position the box bounds
            cols += [pos - lo, hi - pos]
        if self.timed:
            cols += [t[:, None], (ctx.t_final - t)[:, None]]
        c = np.concatenate(cols, axis=1)
        return m, np.where(np.isfinite(c), c, -np.inf)

    def move(self, q: Array, v: Array, t: Array, z: Array) -> tuple[Array, Array, Array]:
        """The chart centred at ``(q, v, t)``: the states at chart coordinates ``z (S, D)``."""
        d = self.d
        E = self.man.tangent_basis(q)  # (S, d, ambient)
        dq = np.einsum("sk,skj->sj", z[:, :d], E)
        dv = np.einsum("sk,skj->sj", z[:, d : 2 * d], E)
        q2 = self.man.retract(q, dq)
        v2 = self.man.tangent_project(q2, v + dv)
        t2 = t + z[:, 2 * d] if self.timed else t
        return q2, v2, t2


def _rep(x: Array, k: int) -> Array:
    return np.repeat(x, k, axis=0)


def _gradients(
    P: _Problem, q: Array, v: Array, t: Array, m: Array, c: Array
) -> tuple[Array, Array]:
    """Central finite differences of ``m`` and ``c`` in the chart at every state: ``(S, D)`` and
    ``(S, ncons, D)`` (one batched evaluation of ``2 D S`` states)."""
    S, D = q.shape[0], P.D
    h = FALSIFY_FD_STEP
    Z = np.concatenate([np.eye(D) * h, -np.eye(D) * h])  # (2D, D)
    qz, vz, tz = P.move(_rep(q, 2 * D), _rep(v, 2 * D), _rep(t, 2 * D), np.tile(Z, (S, 1)))
    mz, cz = P.evaluate(qz, vz, tz)
    mz = mz.reshape(S, 2 * D)
    cz = cz.reshape(S, 2 * D, -1)
    gm = (mz[:, :D] - mz[:, D:]) / (2.0 * h)
    gc = np.swapaxes((cz[:, :D] - cz[:, D:]) / (2.0 * h), 1, 2)  # (S, ncons, D)
    # a one-sided difference where the other side is not finite (a margin of +inf off C's rows)
    bad = ~np.isfinite(gm)
    if bad.any():
        fwd = (mz[:, :D] - m[:, None]) / h
        bwd = (m[:, None] - mz[:, D:]) / h
        gm = np.where(bad, np.where(np.isfinite(fwd), fwd, bwd), gm)
        gm = np.where(np.isfinite(gm), gm, 0.0)
    gc = np.where(np.isfinite(gc), gc, 0.0)
    return gm, gc


def _project(dirn: Array, gc: Array, active: Array) -> Array:
    """Remove from ``dirn (S, D)`` the components that decrease an active constraint (a few
    sequential passes of the most violated one: an approximate projection on the tangent cone)."""
    d = dirn.copy()
    nrm2 = (gc * gc).sum(-1)  # (S, ncons)
    ok = active & (nrm2 > 0)
    for _ in range(2 * gc.shape[1] if gc.shape[1] < 8 else 16):
        rate = np.einsum("scd,sd->sc", gc, d)
        viol = np.where(ok, rate, 0.0) / np.sqrt(np.where(ok, nrm2, 1.0))
        j = np.argmin(viol, axis=1)
        s = np.arange(d.shape[0])
        need = viol[s, j] < -1e-12
        if not need.any():
            break
        coef = np.where(need, rate[s, j] / np.where(ok[s, j], nrm2[s, j], 1.0), 0.0)
        d -= coef[:, None] * gc[s, j]
    return d


def _restore(gc: Array, c: Array, z: Array) -> Array:
    """``z`` moved so the linearised violated constraints (``c < 0``) reach a small positive
    value, one Gauss-Seidel pass along their gradients at the base point."""
    z = z.copy()
    nrm2 = (gc * gc).sum(-1)
    for j in range(c.shape[1]):
        bad = (c[:, j] < 0) & (nrm2[:, j] > 0) & np.isfinite(c[:, j])
        if bad.any():
            push = (-c[bad, j] * (1.0 + 1e-6) + 1e-12) / nrm2[bad, j]
            z[bad] += push[:, None] * gc[bad, j]
    return z


def falsify(ctx: VerifyContext, starts: StartSet, evaluations: int) -> FalsifyResult | None:
    """Projected-descent minimisation of the margin from every start (module doc), within
    ``evaluations`` margin evaluations. None when there is nothing to search (no constraints, no
    start in ``K cap C`` or a zero budget)."""
    if evaluations <= 0 or not ctx.constraints.size or starts.q.shape[0] == 0:
        return None
    P = _Problem(ctx)
    q, v, t = starts.q, starts.v, starts.t
    m, c = P.evaluate(q, v, t)
    feas = (c >= 0).all(axis=1) & np.isfinite(m)
    kinds = [starts.kinds[k] for k in starts.kind]
    if not feas.any():
        return None
    # keep the lowest-margin feasible starts of every kind (quota), then the rest by margin
    keep = _choose(m, feas, starts.kind, len(starts.kinds), FALSIFY_MAX_STARTS)
    q, v, t, m, c = q[keep], v[keep], t[keep], m[keep], c[keep]
    kinds = [kinds[i] for i in keep]
    m_start = m.copy()
    S = q.shape[0]
    step = np.full(S, FALSIFY_START_STEP)
    alive = np.ones(S, dtype=bool)
    it = 0
    per_iter = 2 * P.D + 2 * FALSIFY_LINE_STEPS
    while alive.any() and it < FALSIFY_MAX_ITERATIONS:
        idx = np.flatnonzero(alive)
        if P.evaluations + idx.size * per_iter > evaluations:
            idx = idx[: max(0, (evaluations - P.evaluations) // per_iter)]
            if idx.size == 0:
                break
        it += 1
        qa, va, ta, ma, ca = q[idx], v[idx], t[idx], m[idx], c[idx]
        gm, gc = _gradients(P, qa, va, ta, ma, ca)
        gnorm = np.sqrt((gc * gc).sum(-1))
        active = ca <= FALSIFY_ACTIVE * step[idx, None] * gnorm
        dirn = _project(-gm, gc, active)
        dn = np.linalg.norm(dirn, axis=1)
        flat = dn <= 1e-14
        dirn = dirn / np.where(flat, 1.0, dn)[:, None]
        best_m = ma.copy()
        best = (qa.copy(), va.copy(), ta.copy(), ca.copy())
        improved = np.zeros(idx.size, dtype=bool)
        # the FALSIFY_LINE_STEPS trials of every start, evaluated in one batch (and their
        # corrections in a second): the trials do not depend on each other, every state's
        # margin and constraints are computed independently of the rest of its batch, so this
        # is the step-by-step search with one call per stage instead of one per halving
        K, n = FALSIFY_LINE_STEPS, idx.size
        s = np.concatenate([step[idx] * 0.5**k for k in range(K)])  # (K n,), k-major
        z = s[:, None] * np.concatenate([dirn] * K)
        qK, vK, tK = (np.concatenate([x] * K) for x in (qa, va, ta))
        q2, v2, t2 = P.move(qK, vK, tK, z)
        m2, c2 = P.evaluate(q2, v2, t2)
        out = ~(c2 >= 0).all(axis=1)
        if out.any():  # correct along the violated constraints' gradients, re-evaluate
            # the constraint values at the trial, mapped back by the base point's gradients
            z2 = _restore(np.concatenate([gc] * K)[out], c2[out], z[out])
            q3, v3, t3 = P.move(qK[out], vK[out], tK[out], z2)
            m3, c3 = P.evaluate(q3, v3, t3)
            q2[out], v2[out], m2[out], c2[out] = q3, v3, m3, c3
            if P.timed:
                t2[out] = t3
        for k in range(K):  # the halvings in order: the best feasible decrease so far wins
            r = slice(k * n, (k + 1) * n)
            qk, vk, tk, mk, ck = q2[r], v2[r], t2[r], m2[r], c2[r]
            ok = (ck >= 0).all(axis=1) & (mk < best_m) & ~flat
            if ok.any():
                best_m = np.where(ok, mk, best_m)
                best[0][ok], best[1][ok], best[3][ok] = qk[ok], vk[ok], ck[ok]
                if P.timed:
                    best[2][ok] = tk[ok]
                improved |= ok
        q[idx], v[idx], t[idx], c[idx], m[idx] = best[0], best[1], best[2], best[3], best_m
        # a success keeps (and slowly grows) its step; a failure shrinks it
        step[idx] = np.where(improved, np.minimum(step[idx] * 1.5, FALSIFY_START_STEP), step[idx])
        step[idx] = np.where(improved, step[idx], step[idx] * 0.5**FALSIFY_LINE_STEPS)
        alive[idx] &= step[idx] >= FALSIFY_MIN_STEP
    return FalsifyResult(
        q=q,
        v=v,
        t=t,
        margin=m,
        start_kind=kinds,
        starts=S,
        iterations=it,
        evaluations=P.evaluations,
        converged=int((~alive).sum()),
        start_margin=m_start,
    )


def _choose(m: Array, feas: Array, kind: Array, nkinds: int, cap: int) -> Array:
    """Indices of the starts kept: the lowest margins of every kind up to an equal quota, then
    the lowest of the rest, at most ``cap``; in a fixed order (kind, then margin, then index)."""
    quota = max(1, cap // max(nkinds, 1))
    chosen: list[int] = []
    rest: list[int] = []
    for k in range(nkinds):
        sel = np.flatnonzero(feas & (kind == k))
        order = sel[np.lexsort((sel, m[sel]))]
        chosen += order[:quota].tolist()
        rest += order[quota:].tolist()
    if len(chosen) < cap and rest:
        r = np.asarray(rest)
        r = r[np.lexsort((r, m[r]))]
        chosen += r[: cap - len(chosen)].tolist()
    return np.asarray(chosen[:cap], dtype=np.intp)


# ------------------------------------------------------------------------------------ starts
def start_states(
    ctx: VerifyContext,
    sampled: tuple[Array, Array, Any],
    aux: tuple[Array, Array, Any],
    n_boundary: int,
) -> StartSet:
    """The candidate starts of the search (module doc), before the choice by margin.

    ``sampled``: the lowest-margin samples ``(q, v, t)``; ``aux``: further states of C;
    ``n_boundary``: boundary points drawn per constraint (stream-12 low-discrepancy cube points).
    """
    man = ctx.manifold
    dom = ctx.domain
    vb = float(dom.velocity_bound)
    d = man.dim
    parts: list[tuple[str, Array, Array, Array]] = []

    def times(x: Any, n: int) -> Array:
        return (
            np.broadcast_to(np.asarray(x, dtype=float), (n,)).copy() if dom.timed else np.zeros(n)
        )

    def zero_v(n: int) -> Array:
        return np.zeros((n, man.input_dim))

    def add(kind: str, q: Array, v: Array, t: Array) -> None:
        if q.shape[0]:
            parts.append((kind, q, v, t))

    def corners(q: Array, t: Array) -> tuple[Array, Array, Array]:
        """``v = +-vb e_k`` along the tangent basis at every ``q``."""
        E = man.tangent_basis(q)  # (n, d, ambient)
        vs = np.concatenate([s * vb * E[:, k] for k in range(d) for s in (1.0, -1.0)])
        return np.tile(q, (2 * d,) + (1,) * (q.ndim - 1)), vs, np.tile(t, 2 * d)

    qs, vs, ts = sampled
    ts = times(ts, qs.shape[0])
    add("lowest-margin samples", qs, vs, ts)
    qa, va, ta = aux
    ta = times(ta, qa.shape[0])
    add("states of C", qa, va, ta)
    base_q = np.concatenate([qs, qa])
    base_v = np.concatenate([vs, va])
    base_t = np.concatenate([ts, ta])
    if base_q.shape[0]:
        sp = np.linalg.norm(base_v, axis=-1, keepdims=True)
        add(
            "velocity face |v| = bound",
            base_q,
            np.where(sp > 0, base_v * (vb / np.where(sp > 0, sp, 1.0)), base_v),
            base_t,
        )
        add("velocity corners +-bound e_k", *corners(base_q, base_t))
    entries = _box_entries(man, dom.box)
    if dom.box is not None and entries is not None:  # the corners of the position box
        lo, hi = dom.box
        sl, scale = entries
        n = lo.shape[0]
        bits = (np.arange(2**n)[:, None] >> np.arange(n)) & 1
        # the reference configuration at t = 0 with its position on each corner
        cq = np.tile(np.asarray(ctx.ref0.p, dtype=float).reshape(1, -1), (2**n, 1))
        cq[:, sl] = np.where(bits == 1, hi, lo) / scale
        cq = cq.reshape(-1, *man.point_shape)
        ct = times(0.0, cq.shape[0])
        add("position-box corners", cq, zero_v(cq.shape[0]), ct)
        add("position-box corners", *corners(cq, ct))
    U = _cube(ctx.seed, 12, n_boundary, man.cube_dim + 1)
    tb = times(ctx.t_final * U[:, -1] if dom.timed else 0.0, n_boundary)
    for blk in ctx.constraints.blocks:
        for j in range(blk.shape.size):
            qb = np.asarray(
                blk.shape.boundary_points(man, tb if dom.timed else 0.0, j, U[:, : man.cube_dim]),
                dtype=float,
            )
            if qb.shape[0] == 0:
                continue
            add("boundary g = 0", qb, zero_v(qb.shape[0]), tb)
            add("boundary g = 0", *corners(qb, tb))
    # h_i = 0: bisection on the speed along every velocity corner direction from the states
    if base_q.shape[0]:
        cq, cv, ct = corners(base_q, base_t)
        add("boundary h = 0", *_h_zero(ctx, cq, cv, ct))
    kinds: list[str] = []
    for k, *_ in parts:
        if k not in kinds:
            kinds.append(k)
    if not parts:
        z = np.zeros((0, *man.point_shape))
        return StartSet(z, zero_v(0), np.zeros(0), np.zeros(0, np.intp), [])
    q = np.concatenate([p[1] for p in parts])
    v = np.concatenate([p[2] for p in parts])
    t = np.concatenate([p[3] for p in parts])
    kind = np.concatenate([np.full(p[1].shape[0], kinds.index(p[0])) for p in parts])
    return StartSet(q, v, t, kind, kinds)


def _box_entries(man: Any, box: Any) -> tuple[slice, float] | None:
    """Where the position the box ``(lower, upper)`` bounds is in a flattened point:
    ``(entries, scale)`` with position ``= scale * x[entries]`` (:meth:`Manifold.position_part`,
    as many entries as the box has sides); None without a box or a free position (a product's
    bodies: its search runs without the box, :func:`.product.falsification`)."""
    part = man.position_part() if box is not None else None
    if part is None or not part[2]:
        return None
    off, scale, _ = part
    return slice(off, off + np.asarray(box[0]).shape[0]), float(scale)


def _h_zero(
    ctx: VerifyContext, q: Array, v: Array, t: Array, iters: int = 40
) -> tuple[Array, Array, Array]:
    """States ``(q, s v)`` with ``s in (0, 1]`` where some ``h_i`` crosses 0 (bisection on ``s``,
    the safe side kept): the starts on ``h_i = 0`` along the velocity directions ``v``."""
    tt = t if ctx.domain.timed else 0.0
    h1 = ctx.cbf_rows(q, v, tt).h  # h only: the CBF rows (the same numbers as ctx.rows')
    h0 = ctx.cbf_rows(q, np.zeros_like(v), tt).h
    cross = (h0 >= 0).all(-1) & (h1 < 0).any(-1)
    if not cross.any():
        return q[:0], v[:0], t[:0]
    q, v, t = q[cross], v[cross], t[cross]
    tt = t if ctx.domain.timed else 0.0
    lo = np.zeros(q.shape[0])
    hi = np.ones(q.shape[0])
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        ok = (ctx.cbf_rows(q, mid[:, None] * v, tt).h >= 0).all(-1)
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    return q, lo[:, None] * v, t


def _cube(seed: int, stream: int, n: int, dim: int) -> Array:
    """``n`` shifted R-sequence points in ``[0, 1)^dim`` of an auxiliary stream."""
    from .sampling import r_sequence_alpha

    shift = np.random.default_rng([int(seed), 0x6765, int(stream)]).random(dim)
    x = shift + np.outer(np.arange(n, dtype=float), r_sequence_alpha(dim))
    return x - np.floor(x)
