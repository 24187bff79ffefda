"""The ``singular_set`` check (Prop. 2 (ii)): near-D fractions and their scaling exponent,
and targeted states on every component of D_CBF and on D_CLF."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..controller import Controller
from ..manifolds import entry as manifold_entry
from ..manifolds.base import matvec
from ..tolerances import Tolerances
from .context import Analysis, VerifyContext
from .draws import at_times, rseq
from .evidence import FAIL, INCONCLUSIVE, PASS, Array, counterexample, fit_slope, json_num
from .feasibility import ChunkSummary
from .settings import VerifySettings

__all__ = ["on_d_figures", "singular_set_check", "states_on_component"]


def _hill(tail: Array) -> float | None:
    """Hill estimate of ``a`` in ``P(X < t) ~ c t^a`` from the smallest order statistics."""
    x = np.sort(np.asarray(tail, dtype=float))
    if x.size < 8:
        return None
    thr = x[-1]
    xs = np.maximum(x[:-1], 1e-300)
    if thr <= 0:
        return None
    s = np.log(thr / xs).sum()
    return float((x.size - 1) / s) if s > 0 else None


def _d_components(ctx: VerifyContext) -> list[tuple[int, Any, list[Any]]]:
    """``(i, shape, components)`` for every constraint ``i`` (user order): the components of
    D_CBF,i from its block's ``shape.singular_components`` (possibly none)."""
    by_i: dict[int, tuple[Any, list[Any]]] = {}
    for blk in ctx.constraints.blocks:
        for i in blk.index.tolist():
            by_i[int(i)] = (blk.shape, [])
        for comp in blk.shape.singular_components(ctx.manifold):
            by_i[int(blk.index[comp.index])][1].append(comp)
    return [(i, *by_i[i]) for i in sorted(by_i)]


def _expected_codims(ctx: VerifyContext) -> list[int | None]:
    """Per constraint: the smallest codimension of its D components (None: D is empty)."""
    out: list[int | None] = []
    for _, _, clist in _d_components(ctx):
        out.append(min((c.codim for c in clist), default=None))
    return out


def _component_shares(man: Any, clist: list[Any]) -> Array:
    """Cumulative shares of the on-D samples of one constraint's components: proportional to
    ``1 + dim`` of each component (``dim = dim Q - codim``; the velocity component of a
    relative-degree-1 shape counts as a point), so a point gets one part and a surface three."""
    w = np.array([1.0 + max(0, man.dim - c.codim) for c in clist])
    return np.cumsum(w / w.sum())


def states_on_component(
    ctx: VerifyContext,
    comp: Any,
    Uc: Array,
    Uq: Array,
    Uv: Array,
    t: Any,
    own: tuple[slice, slice] | None = None,
) -> tuple[Array, Array]:
    """States ``(q, v)`` on one component of D_CBF (generic in the manifold: single bodies and
    products alike), from cube coordinates: ``Uc`` for ``comp.sample`` (at ``t``), ``Uq`` for a
    configuration of K and ``Uv`` for a velocity uniform in K's tangent ball.

    ``own`` is ``(configuration entries, velocity entries)`` of the part of the state the
    component constrains (a product body's, :func:`.product.owned_slices`); None: the whole
    state. Only those entries are put on the component (``comp.sample``'s; a ``velocity_zero``
    component: the velocity entries set to 0), the rest is the free state of K.
    """
    man = ctx.manifold
    if comp.velocity_zero:
        q = man.point_from_cube(Uq, ctx.domain.box)
    else:
        qc = np.asarray(comp.sample(Uc, t), dtype=float)
        q = qc.reshape((qc.shape[0], *man.point_shape))
        if own is not None:  # the owned entries on D, the rest a configuration of K
            free = np.array(man.point_from_cube(Uq, ctx.domain.box), dtype=float)
            free[:, own[0]] = q[:, own[0]]
            q = free
    v = man.tangent_from_cube(q, Uv, ctx.domain.velocity_bound)
    if comp.velocity_zero:
        v = v.copy()
        v[:, slice(None) if own is None else own[1]] = 0.0
    return q, v


def on_d_figures(an: Analysis, sel: Array, tol: Tolerances) -> tuple[Array, int, bool, Array]:
    """Of the states ``sel`` on one component of D (single bodies and products alike): those in
    C (mask), their number, whether the component meets the boundary of C (states both in and
    out of C, or one in C with ``min(g, h)`` within ``audit_margin`` of 0: a component is
    connected) and those in C where the hard QP is infeasible (margin below ``-audit_margin``).
    """
    n = int(sel.sum())
    inc = an.in_c & sel
    nin = int(inc.sum())
    gh = np.minimum(an.rows.g.min(-1), an.rows.h.min(-1))
    meets = bool(0 < nin < n) or bool(nin and np.abs(gh[inc]).min() <= tol.audit_margin)
    return inc, nin, meets, inc & (an.margin.margin < -tol.audit_margin)


def _on_d_states(
    ctx: VerifyContext,
    st: VerifySettings,
    i: int,
    shape: Any,
    clist: list[Any],
    qp: Controller,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The report entries of the components of D_CBF,i and their counterexamples.

    ``on_d_samples`` states per constraint from the stream-7 sequence: the first coordinate
    picks the component (:func:`_component_shares`), the next ones place the point on it
    (``component.sample``; a ``velocity_zero`` component: any point of K's configurations, with
    ``v = 0``), then a velocity uniform in the ball of radius ``velocity_bound`` and, when a
    constraint moves, the time ``t_final U_last`` (the component is sampled at that time).
    """
    man = ctx.manifold
    cs = ctx.constraints
    tol = ctx.tol
    d = man.dim
    name = cs.names[i]
    if not clist:
        return [], []
    C = max([2, *(c.cube_dim for c in clist), *(man.cube_dim for c in clist if c.velocity_zero)])
    U = rseq(ctx.seed, 7, st.on_d_samples, 1 + C + d + int(ctx.moving))
    t: Any = ctx.t_final * U[:, -1] if ctx.moving else 0.0
    edges = _component_shares(man, clist)
    which = np.searchsorted(edges[:-1], U[:, 0], side="right")  # component of each sample
    qd = np.empty((U.shape[0], *man.point_shape))
    vd = np.empty((U.shape[0], man.input_dim))
    for k, comp in enumerate(clist):
        sel = which == k
        if not sel.any():
            continue
        qd[sel], vd[sel] = states_on_component(
            ctx,
            comp,
            U[sel, 1 : 1 + comp.cube_dim],
            U[sel, 1 : 1 + man.cube_dim],
            U[sel, 1 + C : 1 + C + d],
            at_times(t, sel),
        )
    an = ctx.analyse(qd, vd, t, compiled=True)  # figures of states, not difference quotients
    m = an.margin.margin
    out: list[dict[str, Any]] = []
    ces: list[dict[str, Any]] = []
    for k, comp in enumerate(clist):
        sel = which == k
        n = int(sel.sum())
        if n == 0:
            continue
        label = comp.label
        inc, nin, meets_boundary, bad = on_d_figures(an, sel, tol)
        entry: dict[str, Any] = {
            "set": f"D_CBF,{name}",
            "component": label,
            "samples": n,
            "in_C": nin,
            "meets_C": nin > 0,
            "meets_boundary_of_C": meets_boundary,
            "infeasible": int(bad.sum()),
            "min_margin": json_num(m[inc].min()) if nin else None,
        }
        limit = shape.singular_speed_limit(man, comp, float(cs.gamma[i]), float(cs.mu[i]))
        if limit is not None:
            lim, why = limit
            entry["speed_limit"] = lim
            entry["speed_limit_note"] = (
                f"{why}: infeasible once |v| > {lim:.4g}; "
                f"velocity_bound = {ctx.domain.velocity_bound:g}"
            )
        if not cs.fixed_balls:
            entry["shape"] = shape.name
            entry["codimension"] = int(comp.codim)
            entry["expected_in_C"] = comp.in_c
            if ctx.moving and nin:
                entry["worst_t"] = float(np.asarray(t)[inc][np.argmin(m[inc])])
        out.append(entry)
        for j in np.flatnonzero(bad)[np.argsort(m[bad])][: st.max_counterexamples]:
            ces.append(
                counterexample(
                    ctx,
                    qd[j],
                    vd[j],
                    m[j],
                    an.margin.lam[j],
                    qp=qp,
                    where=f"on D_CBF,{name} ({label})",
                    dist_d=0.0,
                    t=at_times(t, j),
                )
            )
    return out, ces


def _per_constraint(
    ctx: VerifyContext,
    i: int,
    shape: Any,
    clist: list[Any],
    got: list[dict[str, Any]],
    moving: bool,
) -> dict[str, Any]:
    """The D summary of constraint ``i``: its shape, D's components with their codimension,
    whether D meets C or its boundary and whether the hard QP is feasible there."""
    return {
        "constraint": ctx.constraints.names[i],
        "shape": shape.name,
        "moving": moving,
        "components": [{"component": c.label, "codimension": int(c.codim)} for c in clist],
        "D_empty": not clist,
        "D_meets_C": any(c["meets_C"] for c in got),
        "D_meets_boundary_of_C": any(c["meets_boundary_of_C"] for c in got),
        "qp_feasible_on_D": all(c["infeasible"] == 0 for c in got),
        "samples": int(sum(c["samples"] for c in got)),
    }


def singular_set_check(
    ctx: VerifyContext, st: VerifySettings, merged: ChunkSummary, qp: Controller
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The ``singular_set`` check (module doc): its report block and the counterexamples on D."""
    man = ctx.manifold
    mentry = manifold_entry(man)
    cs = ctx.constraints
    tol = ctx.tol
    out: dict[str, Any] = {}
    # near-D fractions over K and the scaling exponent
    codims = _expected_codims(ctx)
    taus = list(st.taus)
    counts = merged.near_d_counts
    drawn = max(merged.drawn, 1)
    near = []
    for i in range(cs.size + 1):
        name = cs.names[i] if i < cs.size else "CLF"
        frac = counts[i] / drawn
        tail = merged.tail_phi0[i] if i < cs.size else merged.tail_psi0
        ok = counts[i] >= 10
        slope = fit_slope(np.log(np.asarray(taus)[ok]), np.log(frac[ok])) if ok.sum() >= 2 else None
        near.append(
            {
                "row": name,
                "set": f"D_CBF,{name}" if i < cs.size else "D_CLF",
                "tau": taus,
                "count": counts[i].tolist(),
                "fraction": frac.tolist(),
                "exponent_fit": slope,
                "exponent_hill": _hill(tail),
                "expected_codimension": (codims[i] if i < cs.size else mentry.clf_codim),
                "min_norm": json_num(tail[0]) if len(tail) else None,
            }
        )
    out["near_D"] = near
    out["near_D_note"] = (
        "fraction of the drawn states of K (uniform on K also when verify samples inside C: "
        "the same indices mapped without the proposal) with |phi0_i| < tau (|psi0| < tau for "
        "D_CLF); "
        "exponent_hill is the Hill estimate of a in P(|phi0_i| < t) ~ c t^a from the "
        f"{st.tail} smallest values (a > 0: D has measure zero; expected = codimension)"
    )
    # targeted states on D: every component of D_CBF,i of every shape (shape.singular_components)
    ce: list[dict[str, Any]] = []
    comps: list[dict[str, Any]] = []
    per: list[dict[str, Any]] = []
    moving = ctx.moving_constraints()
    for i, shape, clist in _d_components(ctx):
        got, bad_ce = _on_d_states(ctx, st, i, shape, clist, qp)
        comps.extend(got)
        ce.extend(bad_ce)
        if not cs.fixed_balls:
            per.append(_per_constraint(ctx, i, shape, clist, got, bool(moving[i])))
    # D_CLF: the section e_v = -eps M^-1 e_q at t = 0
    Uc = rseq(ctx.seed, 8, st.on_d_samples, man.cube_dim)
    qc = man.point_from_cube(Uc, ctx.domain.box)
    ref = ctx.ref0
    e_q = man.error(qc, ref.p)
    vc = man.transport(qc, ref.p, ref.xi) - ctx.clf.eps * matvec(man.M_inv, e_q)
    vc = man.tangent_project(qc, vc)
    within = np.linalg.norm(vc, axis=-1) <= ctx.domain.velocity_bound
    an = ctx.analyse(qc, vc, compiled=True)
    inc = an.in_c & within
    nin = int(inc.sum())
    m = an.margin.margin
    bad = inc & (m < -tol.audit_margin)
    comps.append(
        {
            "set": "D_CLF",
            "component": "psi0 = 0 at t = 0",
            "samples": int(within.sum()),
            "in_C": nin,
            "meets_C": nin > 0,
            # the section over the (connected) Q is connected: it meets the boundary of C iff it
            # has states both in and out of C (the velocity ball is not applied to this claim)
            "meets_boundary_of_C": bool(0 < int(an.in_c.sum()) < len(qc)),
            "infeasible": int(bad.sum()),
            "min_margin": json_num(m[inc].min()) if nin else None,
            "max_psi0_norm": json_num(an.psi0_norm[within].max()) if within.any() else None,
        }
    )
    for j in np.flatnonzero(bad)[np.argsort(m[bad])][: st.max_counterexamples]:
        ce.append(
            counterexample(ctx, qc[j], vc[j], m[j], an.margin.lam[j], qp=qp, where="on D_CLF")
        )
    out["components"] = comps
    if not cs.fixed_balls:  # shapes beyond the paper's fixed balls: D per constraint and shape
        out["per_constraint"] = per
    cbf = [c for c in comps if c["set"] != "D_CLF"]
    out["D_meets_C"] = any(c["meets_C"] for c in cbf)
    out["D_meets_boundary_of_C"] = any(c["meets_boundary_of_C"] for c in cbf)
    out["D_CLF_meets_boundary_of_C"] = comps[-1]["meets_boundary_of_C"]
    out["infeasible_on_D"] = int(sum(c["infeasible"] for c in comps))
    out["qp_feasible_on_D"] = out["infeasible_on_D"] == 0
    out["counterexamples"] = ce[: st.max_counterexamples]
    # constraints whose D is empty (a halfspace) have no near-D scaling to check
    exps = [e["exponent_hill"] for e, c in zip(near[: cs.size], codims, strict=True) if c]
    shrinking = all(e is None or e > 0.5 for e in exps)
    if out["infeasible_on_D"]:
        status = FAIL
        why = f"the hard QP is infeasible at {out['infeasible_on_D']} sampled states on D in C"
    elif out["D_meets_boundary_of_C"]:
        status = INCONCLUSIVE
        why = "D_CBF meets the boundary of C (Prop. 2 (ii) fails; no counterexample found on D)"
    elif not shrinking:
        status = INCONCLUSIVE
        why = "the near-D fraction does not shrink with tau (exponent <= 0.5)"
    else:
        status = PASS
        why = (
            "QP feasible at every sampled state of D in C; D_CBF does not meet the boundary of C"
            if out["D_meets_C"]
            else "D_CBF does not meet C"
        )
    out["status"] = status
    out["summary"] = why
    return out, ce
