"""The falsification search before the verdict (:mod:`.falsify`), as a report block with its
re-checked counterexamples."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..controller import Controller
from .closed_loops import state_entry
from .context import VerifyContext
from .draws import draw_in_c
from .evidence import Array, counterexample, json_num
from .falsify import StartSet, evaluation_budget, falsify, start_states
from .limits import FALSIFY_BOUNDARY_POINTS
from .sampling import state_distance
from .settings import VerifySettings

__all__ = [
    "FALSIFY_WHERE",
    "distinct_minima",
    "falsification_block",
    "run_search",
    "search_results",
]

FALSIFY_WHERE = "falsification: local minimum of the margin on K cap C"
"""``where`` of a counterexample found by the falsification search."""


def falsification_block(
    ctx: VerifyContext,
    st: VerifySettings,
    sampled: tuple[Array, Array, Any],
    qp: Controller,
) -> tuple[dict[str, Any] | None, list[dict[str, Any]], float]:
    """The falsification search of :mod:`.falsify` before the verdict: its report block, the
    counterexamples it found (re-checked, distinct states, worst first) and its wall time."""
    t0 = time.perf_counter()
    if st.falsify_evaluations == 0 or not ctx.constraints.size:
        return None, [], 0.0
    aux = draw_in_c(ctx, 11, 64)[:3]
    starts = start_states(ctx, sampled, aux, FALSIFY_BOUNDARY_POINTS)
    method = (
        "projected steepest descent of the exact margin in charts of TQ centred at each "
        "iterate (retract / tangent_project), central finite differences, every iterate in "
        "K cap C (g, h >= 0, |v| <= velocity_bound"
        + (", the position box" if ctx.domain.box is not None else "")
        + (", 0 <= t <= t_final" if ctx.moving else "")
        + ")"
    )
    res, block = run_search(ctx, ctx, starts, st.falsify_evaluations, method, "K cap C")
    if res is None:
        return block, [], time.perf_counter() - t0
    bad, kept, _ = distinct_minima(ctx, res, st.max_counterexamples)
    ces: list[dict[str, Any]] = []
    if kept:
        an = ctx.analyse(res.q[kept], res.v[kept], res.t[kept] if ctx.moving else 0.0)
        for k, j in enumerate(kept):
            ce = counterexample(
                ctx,
                res.q[j],
                res.v[j],
                an.margin.margin[k],
                an.margin.lam[k],
                qp=qp,
                where=f"{FALSIFY_WHERE} (from a start of kind: {res.start_kind[j]})",
                t=float(res.t[j]),
            )
            ces.append(ce)
    search_results(ctx, block, res, bad, ces, int(bad.size))
    return block, ces, time.perf_counter() - t0


def run_search(
    ctx: VerifyContext,
    search: VerifyContext,
    starts: StartSet,
    evaluations: int,
    method: str,
    where: str,
) -> tuple[Any, dict[str, Any]]:
    """Run :func:`.falsify.falsify` in ``search`` (``ctx`` or a copy with another domain) from
    ``starts`` within ``evaluations`` margin evaluations (capped by
    :func:`.falsify.evaluation_budget`): its result (None without a start in ``where``) and the
    report block's first keys (complete when there is no result)."""
    budget, capped = evaluation_budget(ctx, int(evaluations))
    res = falsify(search, starts, budget)
    block: dict[str, Any] = {
        "budget_evaluations": budget,
        "method": method,
        "start_kinds": {k: int((starts.kind == i).sum()) for i, k in enumerate(starts.kinds)},
    }
    if capped is not None:
        block["budget_note"] = capped
    if res is None:
        block.update(starts=0, iterations=0, evaluations=0, converged=0, found=0)
        block["counterexamples"] = []
        block["min_margin"] = None
        block["summary"] = f"no start in {where}: nothing to search"
    return res, block


def search_results(
    ctx: VerifyContext,
    block: dict[str, Any],
    res: Any,
    bad: Array,
    ces: list[dict[str, Any]],
    found: int,
    note: str = "",
) -> None:
    """The report block's figures of a search: its counterexamples ``ces``, the ends with a
    negative margin ``bad`` (:func:`distinct_minima`), ``found`` and the smallest margin with its
    state; ``note`` is added to the summary's parenthesis."""
    i_min = int(np.argmin(res.margin))
    block.update(
        counterexamples=ces,
        starts=res.starts,
        iterations=res.iterations,
        evaluations=res.evaluations,
        converged=res.converged,
        found=found,
        min_margin=json_num(res.margin[i_min]),
        min_margin_start=json_num(res.start_margin.min()),
        min_state=state_entry(ctx, res.q[i_min], res.v[i_min], float(res.t[i_min])),
    )
    block["summary"] = (
        f"{bad.size}/{res.starts} starts reached a negative margin (min "
        f"{res.margin[i_min]:.4g}{note})"
        if bad.size
        else f"no negative margin from {res.starts} starts (min {res.margin[i_min]:.4g})"
    ) + f" in {res.evaluations} evaluations"


def distinct_minima(
    ctx: VerifyContext,
    res: Any,
    keep: int,
    check: Callable[[int], Any] | None = None,
) -> tuple[Array, list[int], list[Any]]:
    """The falsification's ends with a negative margin, worst first, and the distinct ones kept.

    Several starts may reach the same minimum: an end is kept when it is at least
    ``FALSIFY_DISTINCT_STATES`` from every end kept before it (the state distance of
    :mod:`.sampling`, with the time difference when a constraint moves) and, given ``check``,
    when ``check(end)`` is not None (e.g. the re-checked counterexample); at most ``keep``.
    Returns every negative end (sorted), the kept ends and what ``check`` gave for them."""
    from .limits import FALSIFY_DISTINCT_STATES

    bad = np.flatnonzero(res.margin < -ctx.tol.audit_margin)
    bad = bad[np.lexsort((bad, res.margin[bad]))]
    kept: list[int] = []
    got: list[Any] = []
    for j in bad.tolist():
        if len(kept) >= keep:
            break
        if kept:
            qk, vk = res.q[kept], res.v[kept]
            dist = state_distance(
                ctx.manifold, qk, vk, res.q[[j] * len(kept)], res.v[[j] * len(kept)]
            )
            if ctx.moving:
                dist = np.hypot(dist, res.t[kept] - res.t[j])
            if dist.min() < FALSIFY_DISTINCT_STATES:
                continue
        item = True if check is None else check(j)
        if item is None:
            continue
        kept.append(j)
        got.append(item)
    return bad, kept, got
