"""``geocbf verify --certify``: a sound branch-and-bound certificate of QP feasibility on K.

Claim certified (MATH.md Prop. 2 (iii)): for every state ``x`` of ``K = C cap {|v| <= vb}``
(``vb`` = ``verification.velocity_bound``; on R3 also the position box of the sampling domain),
outside the neighbourhood ``N_eps(D) = {dist_Q(q, D_CBF) <= eps}``, some input ``u`` of the box
satisfies every hard row ``phi0_i(x) . u + d_i(x) >= 0`` with ``d_i = phi1_i + mu_i h_i^3``.

Cells are boxes in charts of TM that cover K:

* **vector points in R^3, not unit** (R3): one chart, ``(q, v)`` in the position box times
  ``[-vb, vb]^3``;
* **unit vectors in R^3 with tangent velocities** (S2): the six cube-face charts
  ``q = f / |f|``, ``f = s e_i + a e_j + b e_k`` (``a, b in [-1, 1]``: the faces cover the sphere,
  and the gnomonic map is smooth on each), velocity ``v = P(q) w`` with ``w = c_j e_j + c_k e_k``.
  On face ``i`` ``|q_i| >= 1/sqrt(3)`` so ``|v|^2 = |w|^2 - (q . w)^2 >= q_i^2 |w|^2 >= |w|^2/3``:
  ``c in [-sqrt(3) vb, sqrt(3) vb]^2`` covers the velocity ball;
* other point forms (SO3 attitudes) have no chart cover here: "not certifiable here".

Each cell is evaluated with interval arithmetic (:mod:`.interval`) through the *production* row
code (``manifold.drift``, ``manifold.input_matrix``, :func:`geocbf_spec.rows.cbf_rows` and each
shape's ``rows``: one source), giving rigorous enclosures of ``g, h, phi0, phi1``. A cell is

* **outside K** when ``|v|^2 > vb^2`` on the whole cell (lower end of the enclosure);
* **outside C** when some ``g_i < 0`` or ``h_i < 0`` on the whole cell (upper end);
* **certified** when one of a few candidate inputs ``u`` (the box corner that maximises each
  row at the cell's centre, the corner of the centre's optimal dual multiplier, the box centre)
  has ``phi0_i . u + d_i >= 0`` for every value in the enclosures (interval lower end);
* **refuted** when its centre, a state of K in C, has a negative exact margin
  (:func:`.margin.box_margin`): ``verify`` re-checks it and reports FAIL with it;
* **near D** when it lies in ``N_eps(D)`` (centre distance by the shapes' ``singular_distance``
  plus a bound of the cell's geodesic radius);
* **split** otherwise, at the midpoint of its widest coordinate (widths relative to the chart's
  extent), until the cell budget is spent.

Volumes are in chart coordinates (Lebesgue measure of the boxes; on S2 per face).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..manifolds import entry as manifold_entry
from ..rows import cbf_rows
from ..tolerances import CERTIFY_BATCH, CERTIFY_EPS_D, CERTIFY_LARGEST
from .interval import Dual, Interval, as_interval, mean_value, seed_dual, up

Array = NDArray[Any]
"""Any numpy array."""

__all__ = ["CertifyResult", "Chart", "certify", "charts_for"]

PASS, FAIL, INCONCLUSIVE, NOT_CERTIFIABLE = "PASS", "FAIL", "INCONCLUSIVE", "NOT_CERTIFIABLE"


@dataclass(frozen=True)
class Chart:
    """A chart of TM over a coordinate box.

    Attributes
    ----------
    name
        Short name for the report (``"box"``, ``"face +x"``, ...).
    lo, hi
        ``(D,)`` the chart's coordinate box.
    state
        ``X (N, D) -> (q, v)``, written once with numpy operations so that it runs on float
        arrays (points) and on :class:`~.interval.Interval` arrays (enclosures).
    geodesic_per_chord
        Geodesic distance <= this times the chordal (ambient) distance of the points.
    """

    name: str
    lo: Array
    hi: Array
    state: Callable[[Any], tuple[Any, Any]]
    geodesic_per_chord: float


def _col(X: Any, j: int) -> Any:
    return X[:, j]


def _into_ball(v0: Any, vb: float) -> Any:
    """``v0 min(1, vb / |v0|)``: the projection onto the ball ``|v| <= vb`` (the identity
    inside it), so a cell's states are in K's velocity ball and the cells still cover it."""
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.minimum(1.0, vb / np.sqrt(np.vecdot(v0, v0)))
    return v0 * np.stack([s, s, s], axis=-1)


def _box_state() -> Callable[[Any], tuple[Any, Any]]:
    def state(X: Any) -> tuple[Any, Any]:
        q = np.stack([_col(X, 0), _col(X, 1), _col(X, 2)], axis=-1)
        v0 = np.stack([_col(X, 3), _col(X, 4), _col(X, 5)], axis=-1)
        return q, v0

    return state


def _face_state(axis: int, sign: float) -> Callable[[Any], tuple[Any, Any]]:
    j, k = [m for m in range(3) if m != axis]

    def state(X: Any) -> tuple[Any, Any]:
        n = X.shape[0]
        f: list[Any] = [None, None, None]
        w: list[Any] = [None, None, None]
        f[axis], f[j], f[k] = np.full(n, sign), _col(X, 0), _col(X, 1)
        w[axis], w[j], w[k] = np.zeros(n), _col(X, 2), _col(X, 3)
        F = np.stack(f, axis=-1)
        W = np.stack(w, axis=-1)
        nf = np.sqrt(np.vecdot(F, F))
        q = F / np.stack([nf, nf, nf], axis=-1)
        qw = np.vecdot(q, W)
        v0 = W - np.stack([qw, qw, qw], axis=-1) * q
        return q, v0

    return state


def charts_for(ctx: Any) -> list[Chart] | str:
    """The chart cover of K for the verification context, or the reason there is none."""
    man = ctx.manifold
    ent = manifold_entry(man)
    vb = float(ctx.domain.velocity_bound)
    if ctx.moving:
        return "a constraint moves: feasibility depends on t and the cells have no time axis"
    if ent.point_form != "vector" or tuple(man.point_shape) != (3,) or man.input_dim != 3:
        return (
            f"no chart cover of TM for {ent.point_form} points (charts exist for vector points "
            "in R^3: a box, or the six cube faces of the unit sphere)"
        )
    if ent.unit_points and ent.tangent_velocity and man.dim == 2:
        c = float(up(math.sqrt(3.0) * vb, 4))
        lo, hi = np.array([-1.0, -1.0, -c, -c]), np.array([1.0, 1.0, c, c])
        names = "xyz"
        return [
            Chart(f"face {'+' if s > 0 else '-'}{names[i]}", lo, hi, _face_state(i, s), math.pi / 2)
            for i in range(3)
            for s in (1.0, -1.0)
        ]
    if not ent.unit_points and not ent.tangent_velocity and man.dim == 3:
        box = ctx.domain.box
        if box is None or not (np.isfinite(box[0]).all() and np.isfinite(box[1]).all()):
            return "the position box of the domain is not finite"
        lo = np.concatenate([np.asarray(box[0], float), np.full(3, -vb)])
        hi = np.concatenate([np.asarray(box[1], float), np.full(3, vb)])
        return [Chart("box", lo, hi, _box_state(), 1.0)]
    return "no chart cover of TM for this manifold's point and velocity form"


@dataclass
class CertifyResult:
    """What :func:`certify` found (``data`` is the report's ``branch_and_bound`` block)."""

    status: str
    data: dict[str, Any]
    refuted: list[tuple[Array, Array, float, Array]]
    """Refuted states ``(q, v, margin, lam)`` (at most a few), for the caller to re-check."""


def _directions(a: Array, lam: Array, lo: Array, hi: Array) -> Array:
    """``(S, m, n)`` end points ``w`` of candidate segments ``mid + alpha (w - mid)`` in the box,
    from the centre's unit rows ``a (S, l, n)`` and optimal multipliers ``lam (S, l)``: the box
    corner that maximises ``c . u`` (``c = lam^T a``, the dual's direction) and each row's
    corner, and the longest multiples of ``c`` and of each row inside the box."""
    mid = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    c = np.einsum("sl,sln->sn", lam, a)
    out = []
    for vec in [c, *(a[:, i, :] for i in range(a.shape[1]))]:
        out.append(np.where(vec > 0, hi, np.where(vec < 0, lo, mid)))
        reach = np.max(np.abs(vec) / np.where(half > 0, half, np.inf), axis=-1, keepdims=True)
        out.append(mid + vec / np.where(reach > 0, reach, 1.0))
    return np.stack(out, axis=1)


def _certified(
    lower: Callable[[Array], Array], W: Array, lo: Array, hi: Array
) -> tuple[Array, Array]:
    """``(S,)``: some candidate ``u`` on a segment ``mid + alpha (w - mid)`` (``W (S, m, n)``)
    has ``lower(u) >= 0`` for every row, ``lower(u) (S, l)`` being rigorous lower bounds of
    ``phi0_i . u + d_i`` over each cell; and ``(S, n)`` the candidate with the largest smallest
    bound (for the monotonicity refinement).

    ``alpha`` is chosen by interpolating the bounds at the two ends of the segment (a 1-D LP
    solved in floats); the chosen ``u`` is then checked by ``lower`` itself, which alone decides
    (the float choice needs no rounding argument)."""
    mid = 0.5 * (lo + hi)
    S = W.shape[0]
    u0 = np.broadcast_to(mid, (S, mid.shape[0])).copy()
    l0 = lower(u0)
    best_u, best = u0, l0.min(axis=-1)
    ok = best >= 0.0
    for j in range(W.shape[1]):
        if ok.all():
            break
        l1 = lower(W[:, j, :])
        p = l1 - l0  # the bounds along the segment, interpolated: l0 + alpha p
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            r = -l0 / p
        amin = np.max(np.where(p > 0, r, -np.inf), axis=-1, initial=0.0)
        amax = np.min(np.where(p < 0, r, np.inf), axis=-1, initial=1.0)
        alpha = np.clip(np.where(amax >= amin, 0.5 * (amin + amax), amin), 0.0, 1.0)
        alpha = np.where(np.isfinite(alpha), alpha, 0.0)
        u = np.clip(mid + alpha[:, None] * (W[:, j, :] - mid), lo, hi)
        for cand, val in ((u, lower(u).min(axis=-1)), (W[:, j, :], l1.min(axis=-1))):
            better = val > best
            best = np.where(better, val, best)
            best_u = np.where(better[:, None], cand, best_u)
        ok = best >= 0.0
    return np.asarray(ok), best_u


def _rows_at(ctx: Any, chart: Chart, X: Any, vb: float) -> tuple[Any, ...]:
    """``q, v0, g, h, phi0, d`` at chart points ``X`` (floats, intervals or duals), through the
    production rows; ``d = phi1 + mu max(h, 0)^3`` (states with ``h_i < 0`` are not in C and
    need no certificate: on the cell's states in C, ``h_i`` is its enclosure cut at 0 -- sound,
    and it lets a cell that straddles the boundary of C be certified)."""
    man, cs = ctx.manifold, ctx.constraints
    q, v0 = chart.state(X)
    v = _into_ball(v0, vb)
    g, h, phi0, phi1 = cbf_rows(man, cs, q, v, man.drift(q, v), man.input_matrix(q), 0.0)
    d = phi1 + cs.mu * np.maximum(h, 0.0) ** 3
    return q, v0, g, h, phi0, d


def _value(x: Any) -> Interval:
    return x.val if isinstance(x, Dual) else as_interval(x)


def _grad(x: Any, D: int, shape: tuple[int, ...]) -> Interval:
    return x.der if isinstance(x, Dual) else Interval(np.zeros((D, *shape)))


def _evaluate(ctx: Any, chart: Chart, lo: Array, hi: Array, vb: float) -> dict[str, Any]:
    """Enclosures over a batch of cells of one chart: the natural interval extension and the
    mean-value form (interval duals through the same production code), intersected."""
    D = lo.shape[1]
    qD, v0D, gD, hD, p0D, dD = _rows_at(ctx, chart, seed_dual(lo, hi), vb)
    xc = 0.5 * lo + 0.5 * hi
    _, _, gc, hc, p0c, dc = (as_interval(x) for x in _rows_at(ctx, chart, Interval(xc), vb))
    g_nat, h_nat, p0, d_nat = _value(gD), _value(hD), _value(p0D), _value(dD)

    def tight(nat: Interval, c: Interval, x: Any) -> Interval:
        mv = mean_value(c, _grad(x, D, nat.shape), lo, hi)
        return Interval(np.maximum(nat.lo, mv.lo), np.minimum(nat.hi, mv.hi))

    g, h = tight(g_nat, gc, gD), tight(h_nat, hc, hD)
    Jp0, Jd = _grad(p0D, D, p0.shape), _grad(dD, D, d_nat.shape)

    def lower(u: Array) -> Array:
        """Rigorous lower bounds of ``phi0_i . u + d_i`` over each cell, ``(N, l)``."""
        ub = u[:, None, :]
        nat = (p0 * ub).sum(axis=-1) + d_nat
        cen = (p0c * ub).sum(axis=-1) + dc
        J = (Jp0 * ub[None]).sum(axis=-1) + Jd
        return np.maximum(nat.lo, mean_value(cen, J, lo, hi).lo)

    width = hi - lo  # (N, D)
    mag_d = np.maximum(np.abs(Jd.lo), np.abs(Jd.hi)).sum(axis=-1)  # (D, N)
    ubig = np.maximum(np.abs(ctx.lo), np.abs(ctx.hi))
    mag_p = (np.maximum(np.abs(Jp0.lo), np.abs(Jp0.hi)) * ubig).sum(axis=(-1, -2))
    smear = (mag_d + mag_p).T * width

    def jac(u: Array) -> Interval:
        """Enclosure ``(D, N, l)`` of the gradient of ``phi0_i . u + d_i`` over each cell."""
        return (Jp0 * u[None, :, None, :]).sum(axis=-1) + Jd

    qc, vc0 = chart.state(xc)
    return {"smear": smear, "jac": jac,
            "q": _value(qD), "g": g, "h": h, "phi0": p0, "lower": lower, "d": d_nat,
            "speed2": _value(np.vecdot(v0D, v0D)), "qc": np.asarray(qc),
            "vc": np.asarray(_into_ball(vc0, vb))}  # fmt: skip


def certify(
    ctx: Any,
    cells: int,
    eps: float = CERTIFY_EPS_D,
    max_refuted: int = 3,
    record: list[tuple[Chart, Array, Array]] | None = None,
) -> CertifyResult:
    """Branch and bound over the chart cover of K with a budget of ``cells`` evaluated cells.

    Returns a :class:`CertifyResult` whose status is PASS (nothing undecided), FAIL (a refuted
    cell), INCONCLUSIVE (budget spent) or NOT_CERTIFIABLE (no chart cover, an operation the
    interval type does not support on this spec's rows, ...: the verdict is then sampling's).
    ``record``, when given, receives ``(chart, lo, hi)`` of every batch of certified cells (for
    the soundness tests).
    """
    t0 = time.perf_counter()
    charts = charts_for(ctx)
    base: dict[str, Any] = {"budget_cells": int(cells), "eps_D": float(eps)}
    if isinstance(charts, str):
        return _not_certifiable(base, charts, t0)
    if ctx.constraints.size == 0:
        return _not_certifiable(base, "no constraints: nothing to certify (exact)", t0)
    try:
        return _branch_and_bound(ctx, charts, int(cells), float(eps), max_refuted, base, t0, record)
    except (TypeError, ValueError, NotImplementedError, AttributeError, IndexError,
            ArithmeticError) as exc:  # fmt: skip
        # an operation of this spec's rows that the interval types do not carry: never a crash,
        # never a PASS -- the verdict stays the sampling's
        why = f"{type(exc).__name__}: {str(exc)[:160]}"
        return _not_certifiable(
            base, f"the rows of this spec use an operation the interval arithmetic does not "
            f"support ({why})", t0,
        )  # fmt: skip


def _not_certifiable(base: dict[str, Any], reason: str, t0: float) -> CertifyResult:
    data = {**base, "status": NOT_CERTIFIABLE, "summary": f"not certifiable here: {reason}",
            "elapsed_s": time.perf_counter() - t0}  # fmt: skip
    return CertifyResult(NOT_CERTIFIABLE, data, [])


def _branch_and_bound(
    ctx: Any,
    charts: list[Chart],
    budget: int,
    eps: float,
    max_refuted: int,
    base: dict[str, Any],
    t0: float,
    record: list[tuple[Chart, Array, Array]] | None = None,
) -> CertifyResult:
    vb = float(ctx.domain.velocity_bound)
    vb2 = float(up(vb * vb))
    D = charts[0].lo.shape[0]
    extent = np.stack([c.hi - c.lo for c in charts])  # (charts, D)
    total_vol = float(np.prod(extent, axis=1).sum())
    lo = np.stack([c.lo for c in charts])
    hi = np.stack([c.hi for c in charts])
    chart = np.arange(len(charts))
    vol = {"certified": 0.0, "outside_C": 0.0, "outside_K": 0.0, "near_D": 0.0}
    count = {"certified": 0, "outside_C": 0, "outside_K": 0, "near_D": 0, "refuted": 0}
    levels: list[dict[str, Any]] = []
    refuted: list[tuple[Array, Array, float, Array]] = []
    evaluated = 0
    depth = 0
    last_split_frac = None
    leftover = (np.zeros((0, D)), np.zeros((0, D)), np.zeros(0, np.intp))
    while lo.shape[0]:
        room = budget - evaluated
        if room <= 0:
            leftover = (lo, hi, chart)
            lo, hi, chart = lo[:0], hi[:0], chart[:0]
            break
        take = min(room, lo.shape[0])
        if take < lo.shape[0]:
            leftover = (lo[take:], hi[take:], chart[take:])
            lo, hi, chart = lo[:take], hi[:take], chart[:take]
        split = np.zeros(take, dtype=bool)
        smear = np.zeros((take, D))
        cell_vol = np.prod(hi - lo, axis=1)
        for s in range(0, take, CERTIFY_BATCH):
            sl = slice(s, min(take, s + CERTIFY_BATCH))
            for ci in np.unique(chart[sl]):
                idx = np.flatnonzero(chart[sl] == ci) + s
                kind, smear[idx] = _decide(ctx, charts[ci], lo[idx], hi[idx], vb, vb2, eps, refuted,
                               max_refuted)  # fmt: skip
                for name in vol:
                    m = kind == name
                    vol[name] += float(cell_vol[idx][m].sum())
                    count[name] += int(m.sum())
                count["refuted"] += int((kind == "refuted").sum())
                split[idx] = kind == "split"
                if record is not None and (kind == "certified").any():
                    m = kind == "certified"
                    record.append((charts[ci], lo[idx][m], hi[idx][m]))
        evaluated += take
        undecided_vol = float(cell_vol[split].sum())
        for L in (leftover[0],):
            undecided_vol += float(np.prod(leftover[1] - L, axis=1).sum()) if L.shape[0] else 0.0
        levels.append({
            "depth": depth, "cells": int(take), "undecided_after": int(split.sum()),
            "certified_fraction": vol["certified"] / total_vol,
            "undecided_fraction": undecided_vol / total_vol,
        })  # fmt: skip
        last_split_frac = float(split.sum()) / take
        if refuted:
            leftover = (np.zeros((0, D)), np.zeros((0, D)), np.zeros(0, np.intp))
            lo = lo[:0]
            break
        # split the undecided cells at the midpoint of the coordinate with the largest smear
        # |J_d| w_d of the rows (cells without finite derivative bounds: the widest coordinate
        # relative to the chart's extent)
        slo, shi, sch = lo[split], hi[split], chart[split]
        rel = (shi - slo) / extent[sch]
        sm = smear[split]
        top = sm.max(axis=1, keepdims=True) if sm.shape[0] else np.zeros((0, 1))
        good = np.isfinite(sm).all(axis=1, keepdims=True) & (top > 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            score = np.where(good, sm / np.where(good, top, 1.0), 0.0) + 1e-3 * rel
        j = np.argmax(score, axis=1)
        r = np.arange(slo.shape[0])
        midp = 0.5 * slo[r, j] + 0.5 * shi[r, j]
        lo1, hi1 = slo.copy(), shi.copy()
        hi1[r, j] = midp
        lo2, hi2 = slo.copy(), shi.copy()
        lo2[r, j] = midp
        # interleave the children so a truncated level keeps whole neighbourhoods together
        lo = np.stack([lo1, lo2], 1).reshape(-1, D)
        hi = np.stack([hi1, hi2], 1).reshape(-1, D)
        chart = np.repeat(sch, 2)
        if leftover[0].shape[0]:
            lo = np.concatenate([leftover[0], lo])
            hi = np.concatenate([leftover[1], hi])
            chart = np.concatenate([leftover[2], chart])
            leftover = (np.zeros((0, D)), np.zeros((0, D)), np.zeros(0, np.intp))
        depth += 1
    ulo = np.concatenate([leftover[0], lo]) if lo.shape[0] else leftover[0]
    uhi = np.concatenate([leftover[1], hi]) if lo.shape[0] else leftover[1]
    uch = np.concatenate([leftover[2], chart]) if lo.shape[0] else leftover[2]
    und_vol = float(np.prod(uhi - ulo, axis=1).sum()) if ulo.shape[0] else 0.0
    elapsed = time.perf_counter() - t0
    data: dict[str, Any] = {
        **base,
        "charts": [c.name for c in charts],
        "chart_volume": total_vol,
        "volume_note": "volumes in chart coordinates (Lebesgue measure of the cells' boxes)",
        "cells_evaluated": evaluated,
        "max_depth": depth,
        "counts": {**count, "undecided": int(ulo.shape[0])},
        "volumes": {**vol, "undecided": und_vol},
        "levels": levels,
        "elapsed_s": elapsed,
        "cells_per_s": evaluated / elapsed if elapsed > 0 else None,
    }
    if refuted:
        status = FAIL
        m = refuted[0][2]
        data["summary"] = (
            f"refuted: the centre of a cell (a state of K in C) has margin {m:.4g} < 0 "
            f"after {evaluated} cells"
        )
    elif ulo.shape[0] == 0:
        status = PASS
        data["summary"] = (
            f"certified: every cell of K decided in {evaluated} cells ({elapsed:.3g} s): "
            f"certified volume {vol['certified']:.4g}, N_eps(D) excluded {vol['near_D']:.4g} "
            f"(eps {eps:g}), outside C {vol['outside_C']:.4g}, outside K {vol['outside_K']:.4g}"
        )
    else:
        status = INCONCLUSIVE
        data["largest_undecided"] = _largest(charts, ulo, uhi, uch, vb)
        est = _extrapolate(evaluated, int(ulo.shape[0]), last_split_frac)
        data["budget_estimate"] = est
        data["summary"] = (
            f"undecided volume {und_vol:.4g} of {total_vol:.4g} ({und_vol / total_vol:.3g}) in "
            f"{ulo.shape[0]} cells after {evaluated} cells (budget spent); "
            + (
                f"about {est} cells would likely close it"
                if est is not None
                else "the refinement does not close at the current rate"
            )
        )
    data["status"] = status
    return CertifyResult(status, data, refuted)


def _decide(
    ctx: Any,
    chart: Chart,
    lo: Array,
    hi: Array,
    vb: float,
    vb2: float,
    eps: float,
    refuted: list[tuple[Array, Array, float, Array]],
    max_refuted: int,
) -> tuple[Array, Array]:
    """Kind of each cell of one chart (outside_K, outside_C, certified, refuted, near_D,
    split) and each coordinate's smear (how much the rows vary along it over the cell)."""
    ev = _evaluate(ctx, chart, lo, hi, vb)
    S = lo.shape[0]
    kind = np.full(S, "split", dtype=object)
    out_k = ev["speed2"].lo > vb2
    out_c = ((ev["g"].hi < 0.0) | (ev["h"].hi < 0.0)).any(axis=-1)
    qc, vc = ev["qc"], ev["vc"]
    an = ctx.analyse(qc, vc)
    a, _ = ctx.scaled(an.rows)
    W = _directions(a, an.margin.lam, ctx.lo, ctx.hi)  # (S, m, n)
    ok, best_u = _certified(ev["lower"], W, ctx.lo, ctx.hi)
    todo = np.flatnonzero(~ok & ~out_k & ~out_c)
    if todo.size:
        J = ev["jac"](best_u)[:, todo]
        ok[todo] = _monotone(ctx, chart, lo[todo], hi[todo], vb, J, best_u[todo])
    in_k = np.linalg.norm(vc, axis=-1) <= vb
    bad = an.in_c & in_k & (an.margin.margin < -ctx.tol.audit_margin)
    # the cell's geodesic radius in Q: geodesic <= factor * chord, chord from the enclosure
    qI = ev["q"]
    dev = np.maximum(np.abs(qI.lo - qc), np.abs(qI.hi - qc)).reshape(S, -1)
    radius = chart.geodesic_per_chord * float(up(1.0, 4)) * np.sqrt((dev * dev).sum(axis=1))
    near = ctx.distance_to_d(qc) + radius + 1e-12 <= eps
    kind[out_k] = "outside_K"
    rest = ~out_k
    kind[rest & out_c] = "outside_C"
    rest &= ~out_c
    kind[rest & ok] = "certified"
    rest &= ~ok
    kind[rest & bad] = "refuted"
    for i in np.flatnonzero(rest & bad):
        if len(refuted) < max_refuted:
            refuted.append((qc[i], vc[i], float(an.margin.margin[i]), an.margin.lam[i]))
    rest &= ~bad
    kind[rest & near] = "near_D"
    return kind, ev["smear"]


def _monotone(
    ctx: Any, chart: Chart, lo: Array, hi: Array, vb: float, J: Interval, u: Array
) -> Array:
    """The monotonicity test of interval branch and bound: where the gradient of row ``i``
    (at the fixed input ``u``) has one sign along coordinate ``d`` over the whole cell, its
    minimum over the cell lies on the face ``x_d = lo_d`` (or ``hi_d``); fixing every such
    coordinate gives a thinner cell with the same minimum, and row ``i`` is bounded there
    (sound: monotone along ``d`` on the cell implies monotone on any sub-box of it). ``(S,)``:
    every row's bound on its thinned cell is ``>= 0``."""
    S, l = lo.shape[0], J.shape[-1]
    ok = np.ones(S, dtype=bool)
    for i in range(l):
        up_ = J.lo[:, :, i].T >= 0.0  # (S, D): increasing along d -> minimum at lo_d
        dn_ = J.hi[:, :, i].T <= 0.0
        if not (up_ | dn_).any():
            return np.zeros(S, dtype=bool)
        lo_i = np.where(dn_, hi, lo)
        hi_i = np.where(up_, lo, hi)
        ev = _evaluate(ctx, chart, lo_i, hi_i, vb)
        ok &= ev["lower"](u)[:, i] >= 0.0
    return ok


def _largest(charts: list[Chart], lo: Array, hi: Array, ch: Array, vb: float) -> list[Any]:
    vol = np.prod(hi - lo, axis=1)
    order = np.argsort(-vol, kind="stable")[:CERTIFY_LARGEST]
    out = []
    for i in order:
        q, v0 = charts[ch[i]].state(0.5 * lo[i : i + 1] + 0.5 * hi[i : i + 1])
        v = _into_ball(v0, vb)
        out.append({
            "chart": charts[ch[i]].name, "volume": float(vol[i]),
            "q": np.asarray(q)[0].tolist(), "v": np.asarray(v)[0].tolist(),
            "widths": (hi[i] - lo[i]).tolist(),
        })  # fmt: skip
    return out


def _extrapolate(evaluated: int, undecided: int, split_frac: float | None) -> int | None:
    """Cells likely needed to close the undecided ones: each splits into 2 children, a fraction
    ``f`` of which stay undecided (measured at the last level), a branching process with mean
    ``2 f``: ``2 U / (1 - 2 f)`` more cells when ``2 f < 1``; None when it does not close."""
    if split_frac is None or 2.0 * split_frac >= 1.0:
        return None
    return int(evaluated + math.ceil(2.0 * undecided / (1.0 - 2.0 * split_frac)))


def save_levels_plot(data: dict[str, Any], path: Any) -> bool:
    """Draw the certified and undecided shares of the chart volume against the refinement depth
    (the ``levels`` of a ``branch_and_bound`` block) into the PNG ``path``; False when the block
    has no levels (not certifiable) and nothing was drawn."""
    levels = data.get("levels") or []
    if not levels:
        return False
    import matplotlib.pyplot as plt

    from ..plots import literal, save_figure  # sets up matplotlib as every plot does

    depth = [lv["depth"] for lv in levels]
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    ax.plot(depth, [lv["certified_fraction"] for lv in levels], "g.-", label="certified")
    ax.plot(depth, [lv["undecided_fraction"] for lv in levels], "r.-", label="undecided")
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel("refinement depth (splits)")
    ax.set_ylabel("share of the chart volume")
    ax.set_title(literal(f"verify --certify: {data.get('status', '')}"))
    ax.legend()
    ax.grid(True, alpha=0.3)
    save_figure(fig, path, dpi=110, bbox_inches="tight")  # closes the figure
    return True
