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
* **certified** when an input policy satisfies every row at every state of the cell in C: a
  fixed candidate ``u`` (the box corner that maximises each row at the cell's centre, the corner
  of the centre's optimal dual multiplier, the box centre) bounded by the natural extension, or
  the *affine input policy* ``u(x) = u0 + K (x - c)`` whose margins are bounded by affine forms
  (:class:`~.interval.Affine`; :func:`_affine_policy`), or on large cells the candidates on the
  interval duals' mean-value form;
* **refuted** when its centre, a state of K in C, has a negative exact margin
  (:func:`.margin.box_margin`): ``verify`` re-checks it and reports FAIL with it;
* **near D** when it lies in ``N_eps(D)`` (centre distance by the shapes' ``singular_distance``
  plus a bound of the cell's geodesic radius);
* **split** otherwise, at the midpoint of the coordinate with the largest split score (how
  much the failing rows vary along it over the cell), or of its widest coordinate (widths
  relative to the chart's extents) when the scored one is more than ``CERTIFY_ASPECT`` times
  thinner (:func:`_split_coordinate`), until the cell budget is spent.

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

from ..errors import UsageError
from ..manifolds import entry as manifold_entry
from ..rows import cbf_rows
from ..tolerances import (
    CERTIFY_ASPECT,
    CERTIFY_BATCH,
    CERTIFY_DUAL,
    CERTIFY_EPS_D,
    CERTIFY_LARGEST,
    CERTIFY_PLOT_FLOOR,
)
from .interval import (
    Affine,
    Dual,
    Interval,
    as_interval,
    mean_value,
    seed_affine,
    seed_dual,
    up,
)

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


def _rows_at(ctx: Any, chart: Chart, X: Any, vb: float, project: bool = True) -> tuple[Any, ...]:
    """``q, v0, g, h, phi0, d`` at chart points ``X`` (floats, intervals or duals), through the
    production rows; ``d = phi1 + mu max(h, 0)^3`` (states with ``h_i < 0`` are not in C and
    need no certificate: on the cell's states in C, ``h_i`` is its enclosure cut at 0 -- sound,
    and it lets a cell that straddles the boundary of C be certified). ``project=False``: the
    rows at ``v0`` itself, not projected onto the velocity ball (a cell's states of K are then
    among the states evaluated, with the others outside K: certifying them all is sound)."""
    q, v0, g, h, phi0, phi1 = _parts_at(ctx, chart, X, vb, project)
    d = phi1 + ctx.constraints.mu * np.maximum(h, 0.0) ** 3
    return q, v0, g, h, phi0, d


def _parts_at(ctx: Any, chart: Chart, X: Any, vb: float, project: bool = True) -> tuple[Any, ...]:
    """``q, v0, g, h, phi0, phi1`` at chart points ``X`` (:func:`_rows_at` without ``d``)."""
    man, cs = ctx.manifold, ctx.constraints
    q, v0 = chart.state(X)
    v = _into_ball(v0, vb) if project else v0
    g, h, phi0, phi1 = cbf_rows(man, cs, q, v, man.drift(q, v), man.input_matrix(q), 0.0)
    return q, v0, g, h, phi0, phi1


def _d_minorant(mu: Array, h: Affine, phi1: Affine) -> Affine:
    """An affine form below ``d = phi1 + mu max(h, 0)^3`` at every state of the cell: the
    tangent of the convex ``t -> max(t, 0)^3`` at ``t0 = max(lo(h), 0)``,
    ``max(t, 0)^3 >= t0^3 + 3 t0^2 (t - t0)`` for every real ``t`` (``t0 >= 0``), evaluated with
    outward rounding. It is exact at the cell's lowest ``h`` and has no remainder, so a row
    whose slack sits in ``mu h^3`` gets a lower bound that does not swing with ``h`` across the
    cell (the Taylor form at the centre's ``h`` carries ``3 mu h_c^2`` times the spread of
    ``h``, and over a large cell one input cannot follow that). Lower bounds only: the
    certificate uses nothing else of ``d``."""
    t0 = Interval(np.maximum(h.hull().lo, 0.0))
    t0 = Interval(np.where(np.isfinite(t0.lo), t0.lo, 0.0))
    return phi1 + mu * (t0**3 + 3.0 * t0**2 * (h - t0))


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
    return {"smear": smear, "jac": jac, "p0c": p0c, "dc": dc, "Jp0": Jp0, "Jd": Jd,
            "q": _value(qD), "g": g, "h": h, "phi0": p0, "lower": lower, "d": d_nat,
            "speed2": _value(np.vecdot(v0D, v0D)), "qc": np.asarray(qc),
            "vc": np.asarray(_into_ball(vc0, vb))}  # fmt: skip


def certify(
    ctx: Any,
    cells: int,
    eps: float = CERTIFY_EPS_D,
    max_refuted: int = 3,
    record: list[tuple[Chart, Array, Array]] | None = None,
    workers: int = 1,
    progress: Callable[[dict[str, Any]], None] | None = None,
    start: list[tuple[int, Array, Array]] | None = None,
    aspect: float | None = CERTIFY_ASPECT,
) -> CertifyResult:
    """Branch and bound over the chart cover of K with a budget of ``cells`` evaluated cells.

    ``start``, when given, replaces the whole charts by these boxes ``(chart index, lo, hi)``
    (a local certificate of their union; volumes are then relative to it). ``aspect`` is the
    split rule's aspect cap (:func:`_split_coordinate`; ``None``: no cap, the score alone).

    ``workers > 1`` evaluates each level's batches in a process pool (fork where available);
    the batches and their merge order are fixed, so the result does not depend on ``workers``.
    ``progress``, when given, is called with each level's record as it ends.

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
    if start is not None and not all(
        0 <= int(ci) < len(charts) and np.shape(b0) == np.shape(b1) == charts[0].lo.shape
        and bool(np.all(np.asarray(b0) <= np.asarray(b1)))
        for ci, b0, b1 in start
    ):  # fmt: skip
        raise UsageError(
            f"certify start: expected boxes (chart index in 0..{len(charts) - 1}, lo <= hi of "
            f"{charts[0].lo.shape[0]} coordinates), given another; fix the start boxes"
        )
    pool = _pool(ctx, int(workers)) if int(workers) > 1 else None
    try:
        return _branch_and_bound(ctx, charts, int(cells), float(eps), max_refuted, base, t0,
                                 record, pool, progress, start, aspect)  # fmt: skip
    except (TypeError, ValueError, NotImplementedError, AttributeError, IndexError,
            ArithmeticError) as exc:  # fmt: skip
        # an operation of this spec's rows that the interval types do not carry: never a crash,
        # never a PASS -- the verdict stays the sampling's
        why = f"{type(exc).__name__}: {str(exc)[:160]}"
        return _not_certifiable(
            base, f"the rows of this spec use an operation the interval arithmetic does not "
            f"support ({why})", t0,
        )  # fmt: skip
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)


def _pool(ctx: Any, workers: int) -> Any:
    import multiprocessing as mp
    import os
    from concurrent.futures import ProcessPoolExecutor

    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context(method),
                               initializer=_init_worker,
                               initargs=(os.getpid(), ctx.spec, ctx.seed))  # fmt: skip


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
    pool: Any = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
    start: list[tuple[int, Array, Array]] | None = None,
    aspect: float | None = CERTIFY_ASPECT,
) -> CertifyResult:
    vb = float(ctx.domain.velocity_bound)
    vb2 = float(up(vb * vb))
    D = charts[0].lo.shape[0]
    extent = np.stack([c.hi - c.lo for c in charts])  # (charts, D)
    if start is None:
        lo = np.stack([c.lo for c in charts])
        hi = np.stack([c.hi for c in charts])
        chart = np.arange(len(charts))
    else:
        chart = np.array([int(ci) for ci, _, _ in start], dtype=np.intp)
        lo = np.stack([np.asarray(b, float) for _, b, _ in start])
        hi = np.stack([np.asarray(b, float) for _, _, b in start])
    total_vol = float(np.prod(hi - lo, axis=1).sum())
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
        tasks = []
        for s in range(0, take, CERTIFY_BATCH):
            sl = slice(s, min(take, s + CERTIFY_BATCH))
            for ci in np.unique(chart[sl]):
                tasks.append((int(ci), np.flatnonzero(chart[sl] == ci) + s))
        args = [(ci, lo[idx], hi[idx], vb, vb2, eps, max_refuted) for ci, idx in tasks]
        results = pool.map(_decide_task, args) if pool is not None and len(tasks) > 1 else map(
            lambda a: _decide_task(a, ctx, charts), args)  # fmt: skip
        for (ci, idx), (kind, sm, found) in zip(tasks, results, strict=True):
            smear[idx] = sm
            refuted.extend(found[: max(0, max_refuted - len(refuted))])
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
        if progress is not None:
            progress({**levels[-1], "evaluated": evaluated, "elapsed_s": time.perf_counter() - t0})
        last_split_frac = float(split.sum()) / take
        if refuted:
            leftover = (np.zeros((0, D)), np.zeros((0, D)), np.zeros(0, np.intp))
            lo = lo[:0]
            break
        # split the undecided cells at the midpoint of the coordinate with the largest smear
        # |J_d| w_d of the rows (cells without finite derivative bounds: the widest coordinate
        # relative to the chart's extent)
        slo, shi, sch = lo[split], hi[split], chart[split]
        j = _split_coordinate(smear[split], (shi - slo) / extent[sch], aspect)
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


_WORKER: dict[str, Any] = {}
"""The context and charts of a certify worker process (:func:`_init_worker`)."""


def _init_worker(parent: int, spec: Any, seed: int) -> None:
    """Process-pool initializer: die with the driver, build the context and charts once."""
    from .context import VerifyContext
    from .shards import die_with_parent

    die_with_parent(parent)
    ctx = VerifyContext(spec, seed)
    _WORKER.update(ctx=ctx, charts=charts_for(ctx))


def _decide_task(
    args: tuple[Any, ...], ctx: Any = None, charts: list[Chart] | None = None
) -> tuple[Array, Array, list[tuple[Array, Array, float, Array]]]:
    """One batch of cells of one chart: ``(kind, score, refuted)`` (in a worker process the
    context is the one :func:`_init_worker` built). A batch's result depends on its cells only,
    so the merged report is the same for any number of workers."""
    ci, lo, hi, vb, vb2, eps, max_refuted = args
    ctx = _WORKER["ctx"] if ctx is None else ctx
    charts = _WORKER["charts"] if charts is None else charts
    found: list[tuple[Array, Array, float, Array]] = []
    # an enclosure may overflow or reach inf - inf (a cell across the velocity sphere's centre,
    # 1/x across 0): its bounds are then inf or NaN, and every decision above compares them so
    # that NaN is False (never outside C or K, never certified, never near D): such a cell is
    # split, which is sound, so the floating-point warnings carry no information for the user
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        kind, smear = _decide(ctx, charts[ci], lo, hi, vb, vb2, eps, found, max_refuted)
    return kind, smear, found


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
    dual: bool = CERTIFY_DUAL,
) -> tuple[Array, Array]:
    """Kind of each cell of one chart (outside_K, outside_C, certified, refuted, near_D,
    split) and each coordinate's split score (how much the rows vary along it over the cell).

    The natural interval extension decides outside K and outside C (cheap, and the tighter of
    the two on large cells); the affine input policy on affine forms (:func:`_affine_policy`)
    certifies; with ``dual``, the cells where the affine forms' second-order radius exceeds
    their centre value (large cells) also try the fixed candidate inputs on the mean-value
    form of the interval duals (the previous round's test)."""
    S = lo.shape[0]
    kind = np.full(S, "split", dtype=object)
    qI, v0I, gI, hI, p0I, dI = _rows_at(ctx, chart, Interval(lo, hi), vb)
    out_k = np.vecdot(v0I, v0I).lo > vb2
    out_c = ((gI.hi < 0.0) | (hI.hi < 0.0)).any(axis=-1)
    xc = 0.5 * lo + 0.5 * hi
    qc0, vc0 = chart.state(xc)
    qc, vc = np.asarray(qc0), np.asarray(_into_ball(vc0, vb))
    an = ctx.analyse(qc, vc)
    a, b = ctx.scaled(an.rows)
    ok = np.zeros(S, dtype=bool)
    smear = np.zeros(lo.shape)
    todo = np.flatnonzero(~out_k & ~out_c)
    if todo.size:  # the fixed candidate inputs on the natural enclosures (cheap)
        p0t, dt = p0I[todo], dI[todo]

        def lower(u: Array) -> Array:
            return ((p0t * u[:, None, :]).sum(axis=-1) + dt).lo

        W = _directions(a[todo], an.margin.lam[todo], ctx.lo, ctx.hi)  # (S, m, n)
        ok[todo], _ = _certified(lower, W, ctx.lo, ctx.hi)
        todo = todo[~ok[todo]]
    if todo.size:
        u0 = _centre_input(a[todo], b[todo], an.margin.margin[todo], an.margin.lam[todo],
                           ctx.lo, ctx.hi)  # fmt: skip
        # inside the velocity ball the projection is the identity: evaluated without it (no
        # kink of v0 min(1, vb / |v0|), whose affine form is useless near v0 = 0)
        inside = np.vecdot(v0I, v0I).hi[todo] <= vb2
        nt = todo.size
        pok, pout, pout_k, weak = (np.zeros(nt, dtype=bool) for _ in range(4))
        psm = np.zeros((nt, lo.shape[1]))
        for sel, proj in ((np.flatnonzero(inside), False), (np.flatnonzero(~inside), True)):
            if sel.size:
                t = todo[sel]
                r = _affine_policy(ctx, chart, lo[t], hi[t], vb, vb2, u0[:, sel],
                                   natural=(p0I[t], dI[t]), project=proj)  # fmt: skip
                pok[sel], psm[sel], (pout[sel], pout_k[sel]), weak[sel] = r
        out_c[todo] |= pout
        out_k[todo] |= pout_k
        ok[todo] = pok
        smear[todo] = psm
        # cells across the velocity sphere: the rows at the unprojected velocities (no kink)
        edge = np.flatnonzero(~pok & ~pout & ~pout_k & (np.vecdot(v0I, v0I).hi[todo] > vb2))
        if edge.size:
            e = todo[edge]
            pok2 = _affine_policy(ctx, chart, lo[e], hi[e], vb, vb2, u0[:, edge], project=False)[0]
            ok[e] |= pok2
            pok = pok.copy()
            pok[edge] |= pok2
        # large cells: the intervals' candidates may do better
        todo = todo[~pok & ~pout & ~pout_k & weak]
    if dual and todo.size:
        ev = _evaluate(ctx, chart, lo[todo], hi[todo], vb)
        W = _directions(a[todo], an.margin.lam[todo], ctx.lo, ctx.hi)  # (S, m, n)
        ok[todo], _ = _certified(ev["lower"], W, ctx.lo, ctx.hi)
        smear[todo] = np.where(np.isfinite(smear[todo]).all(axis=-1, keepdims=True) &
                               (smear[todo].max(axis=-1, keepdims=True) > 0), smear[todo],
                               ev["smear"])  # fmt: skip
    in_k = np.linalg.norm(vc, axis=-1) <= vb
    bad = an.in_c & in_k & (an.margin.margin < -ctx.tol.audit_margin)
    # the cell's geodesic radius in Q: geodesic <= factor * chord, chord from the enclosure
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
    return kind, smear


def _centre_input(a: Array, b: Array, m: Array, lam: Array, lo: Array, hi: Array) -> Array:
    """``(S, n)``: a candidate input at each cell's centre, from the centre's unit rows
    ``a . u + b`` and exact margin ``m`` with multipliers ``lam``: ``u*`` attains ``m`` on the
    active rows (least-norm solution there, clipped to the box); the candidate is the point
    ``mid + theta (u* - mid)`` nearest the box centre that keeps half the margin on every row
    (rows are affine along the segment). Floats: a candidate only, decided by
    :func:`_affine_policy`, so that the affine input keeps room inside the box."""
    mid = 0.5 * (lo + hi)
    act = (lam > 0.0) & np.isfinite(m)[:, None]
    t = np.where(act, np.nan_to_num(m)[:, None] - b, 0.0)
    A = np.where(act[..., None], a, 0.0)
    us = np.einsum("snl,sl->sn", np.linalg.pinv(A), t)
    us = np.clip(np.where(np.isfinite(us), us, mid), lo, hi)
    r1 = np.einsum("sln,sn->sl", a, us) + b
    r0 = np.einsum("sln,n->sl", a, mid) + b
    want = 0.5 * np.nan_to_num(m)[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        th = np.where(r0 < want, (want - r0) / (r1 - r0), 0.0)
    th = np.clip(np.where(np.isfinite(th), th, 1.0), 0.0, 1.0).max(axis=-1)
    return np.stack([us, np.clip(mid + th[:, None] * (us - mid), lo, hi)])


def _affine_policy(
    ctx: Any,
    chart: Chart,
    lo: Array,
    hi: Array,
    vb: float,
    vb2: float,
    u0: Array,
    keep: bool = False,
    natural: tuple[Interval, Interval] | None = None,
    project: bool = True,
) -> Any:
    """The affine input ``u(x) = u0 + sum_d U_d eps_d(x)`` over each cell, decided with affine
    forms (:class:`~.interval.Affine`) of the production rows: ``(S,)`` certified, ``(S, D)``
    the split score of each coordinate, ``(S,)`` outside C (a tighter test than the intervals').

    (The third item is ``(outside C, outside K)`` when the affine forms decide it.)

    ``U`` cancels the linear part (in the cell's coordinates ``eps``) of the near-active rows'
    margins ``m_i(x) = phi0_i(x) . u(x) + d_i(x)`` (weighted least squares in floats, then
    scaled so that ``u`` stays in the input box: a candidate, it only has to be good). What
    decides is rigorous: ``m_i`` for that ``u`` is itself an affine form, and the cell is
    certified when its lower bound ``c - sum_d |l_d| - rad`` is ``>= 0`` for every row and the
    form of ``u`` lies in the box. The split score of coordinate ``d`` is the largest linear
    coefficient ``|dm_i/d eps_d|`` of a failing row before the cancellation (the gradient term
    that drives the second-order remainders)."""
    A, _, _ = seed_affine(lo, hi)
    _, v0, g, h, p0, phi1 = _parts_at(ctx, chart, A, vb, project)
    mu = ctx.constraints.mu
    d = phi1 + mu * np.maximum(h, 0.0) ** 3
    out_c = ((g.hull().hi < 0.0) | (h.hull().hi < 0.0)).any(axis=-1)
    out_k = np.vecdot(v0, v0).hull().lo > vb2
    out_c &= ~out_k
    ok = np.zeros(lo.shape[0], dtype=bool)
    score = np.zeros(lo.shape)
    kept = []
    weak = np.zeros(lo.shape[0], dtype=bool)
    for j, u in enumerate(u0):  # candidate centre inputs: certified by any of them
        okj, sc, Ub, wk = _policy_for(ctx, A, p0, d, lo, u, natural)
        if j == 0:
            score, weak = sc, wk
        kept.append(Ub)
        ok |= okj
    # the same candidates on the tangent minorant of mu h^3 at the cell's lowest h (a second
    # sound lower bound of d, better where the slack of a row is in mu h^3: two rows with
    # h_1 + h_2 constant, e.g. concentric spheres or coaxial cones)
    rest = np.flatnonzero(~ok & ~out_c & ~out_k)
    if rest.size and not keep:
        dm = _d_minorant(mu, h[rest], phi1[rest])
        nat = None if natural is None else (natural[0][rest], natural[1][rest])
        for u in u0:
            okj = _policy_for(ctx, A[rest], p0[rest], dm, lo[rest], u[rest], nat)[0]
            ok[rest] |= okj
    if keep:  # the policies' coefficients too (for the tests)
        return ok & ~out_c & ~out_k, score, (out_c, out_k), kept
    return ok & ~out_c & ~out_k, score, (out_c, out_k), weak


def _policy_for(
    ctx: Any,
    A: Any,
    p0: Any,
    d: Any,
    lo: Array,
    u0: Array,
    natural: tuple[Interval, Interval] | None = None,
) -> tuple[Array, ...]:
    """One candidate centre input of :func:`_affine_policy`: certified, score, ``U``, weak.
    ``natural``: the natural interval enclosures ``(phi0, d)`` of the cells; the bound of
    ``m_i`` is then the larger of the affine one and ``phi0(X) . u(X) + d(X)`` (both sound;
    the natural one is the tighter where a row is strongly convex over a large cell)."""
    ulo, uhi = ctx.lo, ctx.hi
    S = lo.shape[0]
    n = u0.shape[1]
    m0 = (p0 * u0[:, None, :]).sum(axis=-1) + d
    G = np.moveaxis(m0.lin.mid, 0, -1)  # (S, l, D)
    P0 = p0.c.mid
    mc = m0.c.mid
    slack = mc - mc.min(axis=-1, keepdims=True)
    var = np.abs(G).sum(axis=-1) + 1e-300
    with np.errstate(over="ignore", invalid="ignore"):
        wt = np.sqrt(1.0 / (1.0 + (slack / var) ** 2))
    wt = np.where(np.isfinite(wt), wt, 0.0)
    Gf = np.where(np.isfinite(G), G, 0.0)
    P0f = np.where(np.isfinite(P0), P0, 0.0)
    Ub = -np.einsum("snl,sld->snd", np.linalg.pinv(wt[..., None] * P0f), wt[..., None] * Gf)
    Ub = np.where(np.isfinite(Ub), Ub, 0.0)
    room = np.minimum(uhi - u0, u0 - ulo)
    need = np.abs(Ub).sum(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.where(need > 0, np.minimum(1.0, 0.999 * room / need), 1.0)
    Ub = Ub * theta[..., None]
    lin = Interval(np.moveaxis(Ub, -1, 0)[:, :, None, :])  # (D, S, 1, n)
    u = Affine(Interval(u0[:, None, :]), lin, np.zeros((S, 1, n)))
    U = u.hull()
    in_box = ((U.lo >= ulo) & (U.hi <= uhi)).reshape(S, n).all(axis=-1)
    m = (p0 * u).sum(axis=-1) + d
    low = m.hull().lo
    if natural is not None:
        p0n, dn = natural
        low = np.maximum(low, ((p0n * U).sum(axis=-1) + dn).lo)
    ok = in_box & (low >= 0.0).all(axis=-1)
    # split score: the row's remaining linear coefficient along d, plus its second-order
    # remainder (radius and the one-sided part in c) shared in proportion to |G_d|
    share = np.abs(Gf) / (np.abs(Gf).sum(axis=-1, keepdims=True) + 1e-300)
    second = (m.rad + 0.5 * (m.c.hi - m.c.lo))[..., None] * share
    lin_left = np.moveaxis(np.maximum(np.abs(m.lin.lo), np.abs(m.lin.hi)), 0, -1)
    sc = np.where(np.isfinite(lin_left + second), lin_left + second, np.inf)
    score = np.where((low < 0.0)[..., None], sc, 0.0).max(axis=1)
    weak = ((low < 0.0) & ~(m.rad < np.abs(m.c.mid))).any(axis=-1)
    return ok, score, Ub, weak


def _split_coordinate(sm: Array, rel: Array, aspect: float | None) -> Array:
    """``(S,)`` the coordinate to split each undecided cell along: the largest split score
    ``sm`` (normalised per cell; ``rel``, the widths relative to the chart's extents, breaks
    ties and decides where the scores are not finite), unless that coordinate is more than
    ``aspect`` times thinner than the cell's widest (relative widths): then the widest.

    The cap stops slivers: the score shares a row's second-order remainder in proportion to its
    linear coefficients, so a coordinate the rows are steep along keeps the largest score while
    the remainder really comes from the wide ones, and the same two coordinates are cut forever.
    Any choice is sound (both children cover the cell); this one depends on the cell alone."""
    top = sm.max(axis=1, keepdims=True) if sm.shape[0] else np.zeros((0, 1))
    good = np.isfinite(sm).all(axis=1, keepdims=True) & (top > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        score = np.where(good, sm / np.where(good, top, 1.0), 0.0) + 1e-3 * rel
    j = np.argmax(score, axis=1)
    if aspect is not None and rel.shape[0]:
        r = np.arange(rel.shape[0])
        wide = np.argmax(rel, axis=1)
        j = np.where(rel[r, j] * aspect < rel[r, wide], wide, j)
    return j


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
    # a log axis: the last levels of a proof leave shares of 1e-6 and less, which a linear axis
    # draws as 0; an exact 0 (every cell decided) is drawn at the floor and said in the legend
    floor = CERTIFY_PLOT_FLOOR
    und = [max(float(lv["undecided_fraction"]), floor) for lv in levels]
    cer = [max(float(lv["certified_fraction"]), floor) for lv in levels]
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    ax.semilogy(depth, cer, "g.-", label="certified")
    ax.semilogy(depth, und, "r.-", label=f"undecided (0 drawn at {floor:g})")
    ax.set_ylim(floor / 2.0, 1.5)
    ax.set_xlabel("refinement depth (splits)")
    ax.set_ylabel("share of the chart volume")
    ax.set_title(literal(f"verify --certify: {data.get('status', '')}"))
    ax.legend()
    ax.grid(True, alpha=0.3)
    save_figure(fig, path, dpi=110, bbox_inches="tight")  # closes the figure
    return True
