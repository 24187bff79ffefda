"""The feasibility certificate: the statistical statement (Clopper-Pearson), the
``min m - L r > 0`` bound with its assumptions, and the branch-and-bound certificate of
:mod:`.certify` folded into the feasibility check."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ..controller import Controller
from .context import VerifyContext
from .evidence import FAIL, PASS, counterexample, json_num
from .feasibility import ChunkSummary
from .settings import VerifySettings

__all__ = ["apply_certificate", "certificate_block", "clopper_pearson_upper"]


def clopper_pearson_upper(k: int, n: int, beta: float) -> float:
    """One-sided Clopper-Pearson upper bound: the p with ``P(X <= k | n, p) = beta``.

    ``1 - beta^(1/n)`` when ``k = 0``; otherwise bisection on the binomial CDF (log space, no
    scipy needed; equals ``scipy.stats.beta.ppf(1 - beta, k + 1, n - k)``).
    """
    if k >= n:
        return 1.0
    if k == 0:
        return 1.0 - beta ** (1.0 / n)
    i = np.arange(k + 1, dtype=float)
    lg = np.frompyfunc(math.lgamma, 1, 1)
    logc = float(math.lgamma(n + 1)) - lg(i + 1).astype(float) - lg(n - i + 1).astype(float)

    def cdf(p: float) -> float:
        t = logc + i * math.log(p) + (n - i) * math.log1p(-p)
        mx = t.max()
        return float(math.exp(mx) * np.exp(t - mx).sum())

    lo, hi = k / n, 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if cdf(mid) > beta:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-15:
            break
    return hi


def certificate_block(
    ctx: VerifyContext,
    st: VerifySettings,
    merged: ChunkSummary,
    r_cov: float | None,
    L_est: dict[str, Any],
) -> dict[str, Any]:
    """The report's ``certificate`` block: the statistical statement and the ``min m - L r``
    bound with its assumptions (module doc)."""
    N = merged.accepted
    k = merged.infeasible
    b = 1.0 - st.confidence
    if N == 0:
        p_up = 1.0
    elif k == 0:
        p_up = 1.0 - b ** (1.0 / N)
    else:
        p_up = clopper_pearson_upper(k, N, b)
    stat = (
        f"{N} states of C checked, {k} infeasible: the infeasible fraction of C (within K) is "
        f"below {p_up:.3g} at confidence {st.confidence:g} "
        f"({'1 - beta^(1/N)' if k == 0 else 'Clopper-Pearson'}; treats the randomly shifted "
        "low-discrepancy states as independent uniform draws -- each is uniform, they are not "
        "independent)"
    )
    L = None if L_est.get("estimate") is None else st.lipschitz_safety * L_est["estimate"]
    m_away = merged.min_margin_away
    out: dict[str, Any] = {
        "statistical": stat,
        "fraction_upper_bound": p_up,
        "confidence": st.confidence,
        "L": json_num(L) if L is not None else None,
        "L_source": (
            f"largest finite-difference slope of min(m, {L_est.get('cap')}) over "
            f"{L_est.get('pairs', 0)} pairs at rho in {list(st.rhos)} away from D"
            + (" (in (q, v) and in t)" if ctx.moving else "")
            + f", times {st.lipschitz_safety:g} -- an estimate, not a bound"
        ),
        "covering_radius": json_num(r_cov) if r_cov is not None else None,
        "min_margin_away_from_D": json_num(m_away),
        "tau": st.taus[0],
    }
    bound = None
    if k == 0 and L is not None and r_cov is not None and math.isfinite(m_away):
        bound = m_away - L * r_cov
    out["bound"] = json_num(bound) if bound is not None else None
    assumptions = [
        "the model is exact (MATH.md rows; dynamics, gains and centres as in the spec)",
        f"the input box is {ctx.box_source}: {ctx.lo.tolist()} .. {ctx.hi.tolist()}",
        f"K = {ctx.domain.volume_note()}",
        f"L = {out['L']} is the margin's Lipschitz constant on K cap C minus the tau-neighbourhood "
        f"(source: {out['L_source']})",
        f"r = {out['covering_radius']} is the covering radius of the samples in C in the metric "
        "d^2 = dist_Q^2 + |dv|^2"
        + (" + dt^2" if ctx.moving else "")
        + " (estimated from probe states: a lower estimate of the true one)",
        f"the tau-neighbourhood of D is {{min_i |phi0_i| < {st.taus[0]:g}}} and is excluded",
        "numerical error of the margins is below 1e-9 (exact vertex enumeration in float64, "
        "cross-checked against HiGHS in the tests)",
    ]
    out["assumptions"] = assumptions
    if bound is not None and bound > 0:
        out["kind"] = "certified"
        out["statement"] = (
            f"certified on K minus a tau-neighbourhood of D (tau = {st.taus[0]:g}): "
            f"min margin {m_away:.4g} - L r = {m_away:.4g} - {L:.4g} * {r_cov:.4g} = "
            f"{bound:.4g} > 0, under the assumptions listed"
        )
    else:
        out["kind"] = "statistical"
        out["statement"] = stat + (
            f"; no certificate: min margin - L r = {bound:.4g} <= 0" if bound is not None else ""
        )
    return out


def apply_certificate(
    ctx: VerifyContext,
    st: VerifySettings,
    cells: int,
    feas: dict[str, Any],
    cert: dict[str, Any],
    ces: list[dict[str, Any]],
    qp: Controller,
    on_level: Callable[[dict[str, Any]], None] | None = None,
) -> None:
    """Run the branch-and-bound certificate (:mod:`.certify`) and fold it into the feasibility
    check: PASS (certified) when every cell is decided and sampling found nothing; FAIL with the
    re-checked centre of a refuted cell; otherwise the sampling's status stands. ``on_level``
    receives each refinement level's record as it ends (progress)."""
    from .certify import certify as run_certify

    res = run_certify(ctx, int(cells), workers=max(1, int(st.workers)), progress=on_level)
    cert["branch_and_bound"] = res.data
    if res.status == FAIL:
        for q, v, m, lam in res.refuted:
            if len(ces) >= max(1, st.max_counterexamples):
                break
            ces.append(
                counterexample(ctx, q, v, m, lam, qp=qp, where="centre of a refuted certify cell")
            )
        feas["status"] = FAIL
        feas["summary"] = f"{res.data['summary']} (re-checked by linprog)"
    elif res.status == PASS and feas["status"] != FAIL:
        feas["status"] = PASS
        feas["summary"] = f"{feas['summary'].split(';')[0]}; {res.data['summary']}"
        cert["kind"] = "certified"
        cert["statement"] = (
            "certified by interval branch and bound on K minus N_eps(D) (eps "
            f"{res.data['eps_D']:g}): {res.data['summary']}"
        )
        # the proof rests on these alone: the covering bound's L and r (estimates) and the
        # tau-neighbourhood are not used, so they are not listed as its assumptions
        cert["assumptions"] = [
            *cert["assumptions"][:3],
            f"N_eps(D) = {{dist_Q(q, D_CBF) <= {res.data['eps_D']:g}}} is excluded (volume "
            f"{res.data['volumes']['near_D']:.4g} of {res.data['chart_volume']:.4g}, chart "
            "coordinates)",
            "the enclosures are rigorous: outward-rounded interval and affine arithmetic "
            f"through the production rows, over the charts {', '.join(res.data['charts'])}",
        ]
    else:
        feas["summary"] = f"{feas['summary']}; certify {res.status}: {res.data['summary']}"
