"""``verify_spec``: check Proposition 2's assumptions and Remark 5 on the safe set, with evidence.

Checks (each PASS / FAIL / INCONCLUSIVE, with figures):

* ``feasibility`` (P2-iii): exact margins (:mod:`.margin`) at ``samples`` low-discrepancy states
  of K kept in C (:mod:`.sampling`); FAIL on any state with ``margin < -audit_margin``, PASS only
  when the certificate below holds, INCONCLUSIVE when the evidence is only statistical. When a
  constraint moves (MATH.md 8) feasibility depends on t: every state carries a time drawn in
  ``[0, t_final]``, the worst state's t is reported and counterexamples replay at their t.
* ``singular_set`` (P2-ii): near-D fractions for a decade of tau and their scaling exponent, and
  targeted states ON D (every component of each constraint's D_CBF, from its shape's
  ``singular_components``, x the velocity ball -- at drawn times when a constraint moves -- and
  the section ``psi0 = 0`` of D_CLF): FAIL when the hard rows are infeasible at a state of D in
  C (a real counterexample, distance to D = 0); INCONCLUSIVE when D_CBF meets the boundary of C (the
  assumption fails, but no counterexample) or the near-D fraction does not shrink; else PASS.
  D_CLF is reported but cannot make the QP infeasible (the CLF row is relaxed).
* ``lipschitz`` (Remark 5): ``|u(x) - u(x')| / d(x, x')`` at three shrinking distances with the
  spec's controller; slope of ``log max ratio`` against ``log rho``: PASS when >= -0.25 and every
  solve was optimal, INCONCLUSIVE otherwise (finite differences cannot prove a jump).
* ``initial_state`` (P2-i): on the manifold, ``min h > 0``, ``min g >= 0``: PASS or FAIL.

Verdict rule: ``fail`` if any check FAILs (every FAIL carries a counterexample that is re-checked
by an independent LP), ``pass`` if every check PASSes, ``inconclusive`` otherwise.

Execution: the feasibility sampling runs in deterministic shards of fixed index chunks
(:mod:`.shards`) -- here, in a process pool (``workers``) or on a Dask cluster (``scheduler``),
optionally stored in and resumed from a shard folder (``shard_dir``) -- and every chunk summary
is merged in index order, so the report (minus its ``run`` block) never depends on how it ran.

Certificate: with ``r`` the estimated covering radius of the accepted samples (probe points,
product metric of :mod:`.sampling`) and ``L`` an *estimate* of the Lipschitz constant of the
margin (largest finite-difference slope over sample pairs, times a safety factor), the margin is
certified positive on ``(K cap C)`` minus the tau-neighbourhood ``{min_i |phi0_i| < tau}`` of D
when ``min m - L r > 0`` there. Every assumption is listed in the report: it is not a proof
unless ``L`` and ``r`` are bounds. Otherwise a statistical statement is made (Clopper-Pearson).
"""

from __future__ import annotations

import math
import numbers
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..batch import step_batch
from ..controller import Controller
from ..errors import StateError, UsageError
from ..manifolds import entry as manifold_entry
from ..manifolds.base import matvec
from ..progress import format_duration
from ..textsafe import shown_value as _shown
from ..tolerances import DEFAULT
from .context import VerifyContext
from .falsify import evaluation_budget, falsify, start_states
from .feasibility import CLUSTER_EDGES, ChunkSummary, merge_summaries
from .limits import FALSIFY_BOUNDARY_POINTS, FALSIFY_EVALUATIONS, MAX_SCHEDULER_TIMEOUT, MAX_SEED
from .margin import margin_linprog
from .report import VerifyReport
from .sampling import r_sequence_alpha, state_distance
from .shards import (
    ShardHook,
    ShardStore,
    check_scheduler_address,
    execute_shards,
    iter_shards,
    run_key,
    shard_total,
)

Array = NDArray[Any]
"""Any numpy array (float, bool or integer)."""

__all__ = ["VerifySettings", "plan_text", "verify_spec"]

PASS, FAIL, INCONCLUSIVE = "PASS", "FAIL", "INCONCLUSIVE"


@dataclass(frozen=True)
class VerifySettings:
    """Settings of a verification run (defaults from ``spec.verification`` where it has them).

    Attributes
    ----------
    samples
        Number of states drawn from K (those in C are checked: ``feasibility.samples``).
    seed
        Seed of the Cranley-Patterson shifts.
    workers
        Processes over deterministic index chunks (identical reports for any value).
    probes
        Probe states (in C) for the covering-radius estimate.
    lipschitz_pairs
        Base states of the controller Lipschitz audit (each perturbed at every rho).
    margin_pairs
        Base states of the margin Lipschitz estimate (vectorised).
    on_d_samples
        States drawn on each component of D.
    rhos
        Perturbation distances of the Lipschitz audits.
    taus
        Thresholds of the near-D fractions; ``taus[0]`` is the certificate's neighbourhood.
    confidence
        Confidence ``1 - beta`` of the statistical statement.
    max_counterexamples
        Counterexamples listed (the worst first).
    chunk
        Fixed chunk size of the sampling (part of the definition of a run: keep it fixed).
    shard_chunks
        Chunks per shard (the unit of parallel work, progress and resume; any value gives the
        same report).
    tail
        Smallest ``|phi0|``/``|psi0|`` values kept for the scaling-exponent estimate.
    lipschitz_safety
        Factor applied to the largest observed margin slope to obtain ``L``.
    falsify_evaluations
        Budget (margin evaluations) of the falsification search before the verdict
        (:mod:`.falsify`); 0 switches it off.
    closed_loops
        Closed loops simulated by the Lipschitz audit (the first from the spec's initial state,
        the others from states of C); 0 switches them off.
    """

    samples: int
    seed: int
    workers: int = 1
    probes: int = 256
    lipschitz_pairs: int = 60
    margin_pairs: int = 2000
    on_d_samples: int = 1000
    rhos: tuple[float, ...] = (1e-2, 1e-3, 1e-4)
    taus: tuple[float, ...] = (1e-1, 1e-2, 1e-3)
    confidence: float = 0.95
    max_counterexamples: int = 10
    chunk: int = 8192
    shard_chunks: int = 4
    tail: int = 64
    lipschitz_safety: float = 2.0
    falsify_evaluations: int = FALSIFY_EVALUATIONS
    closed_loops: int = 3

    def validate(self) -> VerifySettings:
        """Raise :class:`UsageError` on impossible settings (wrong types too); return self."""
        from .limits import (
            MAX_AUX_STATES,
            MAX_CHUNK,
            MAX_FALSIFY_EVALUATIONS,
            MAX_PROBES,
            MAX_SAMPLES,
            MAX_SEED,
            MAX_WORKERS,
        )

        ints = [
            ("samples", 1, MAX_SAMPLES),
            ("seed", 0, MAX_SEED),
            ("workers", 1, MAX_WORKERS),
            ("probes", 1, MAX_PROBES),
            ("lipschitz_pairs", 0, MAX_AUX_STATES),
            ("margin_pairs", 0, MAX_AUX_STATES),
            ("on_d_samples", 1, MAX_AUX_STATES),
            ("max_counterexamples", 0, 10**4),
            ("chunk", 16, MAX_CHUNK),
            ("shard_chunks", 1, 10**6),
            ("tail", 1, 10**5),
            ("falsify_evaluations", 0, MAX_FALSIFY_EVALUATIONS),
            ("closed_loops", 0, 64),
        ]
        for name, lo, hi in ints:
            x = getattr(self, name)
            if not _is_int(x) or not lo <= x <= hi:
                raise UsageError(
                    f"verify settings: {name} must be an integer in [{lo}, {_big(hi)}], got "
                    f"{_shown(x)}"
                )
        reals = [
            ("confidence", _is_real(self.confidence) and 0.0 < self.confidence < 1.0, "in (0, 1)"),
            (
                "lipschitz_safety",
                _is_real(self.lipschitz_safety) and 1.0 <= self.lipschitz_safety < 1e6,
                "in [1, 1e6)",
            ),
        ]
        for name, seq, least in (("rhos", self.rhos, 2), ("taus", self.taus, 1)):
            ok = isinstance(seq, tuple | list) and len(seq) >= least and len(seq) <= 100
            ok = ok and all(_is_real(r) and 0.0 < r < 1e12 for r in seq)
            reals.append((name, ok, f"{least}+ (at most 100) positive finite numbers"))
        for name, ok, what in reals:
            if not ok:
                raise UsageError(
                    f"verify settings: {name} must be {what}, got {_shown(getattr(self, name))}"
                )
        return self


def _is_int(x: Any) -> bool:
    """An integer, not a bool (numpy integers count)."""
    return isinstance(x, numbers.Integral) and not isinstance(x, bool | np.bool_)


def is_finite_real(x: Any) -> bool:
    """A finite real number, not a bool (what a replayed state entry must be)."""
    if not isinstance(x, numbers.Real) or isinstance(x, bool | np.bool_):
        return False
    try:
        return math.isfinite(x)
    except OverflowError:  # an int beyond the float range
        return False


_is_real = is_finite_real


def _big(n: int) -> str:
    return f"2**{n.bit_length()} - 1" if n > 10**12 and (n + 1) & n == 0 else f"{n:g}"


def _num(x: Any) -> float | None:
    """JSON-safe float (None for None, inf, NaN)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _state_json(man: Any, q: Array, v: Array, t: float = 0.0) -> dict[str, Any]:
    return {"q": np.asarray(q).tolist(), "v": np.asarray(v).tolist(), "t": float(t)}


# ------------------------------------------------------------------------------------ helpers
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


def _draw_in_c(
    ctx: VerifyContext, stream: int, n: int, cap_factor: int = 200
) -> tuple[Array, Array, Any, int]:
    """``n`` states ``(q, v, t)`` of an auxiliary sequence that are in C (fewer if C is tiny);
    ``t`` is ``(n,)`` when a constraint moves, else 0.0."""
    dom = ctx.aux_domain(stream)
    qs, vs, ts = [], [], []
    got = drawn = 0
    batch = max(256, 4 * n)
    while got < n and drawn < cap_factor * max(n, 64):
        idx = np.arange(drawn, drawn + batch)
        q, v, t = dom.timed_states(idx)
        r = ctx.rows(q, v, t)
        inc = (
            (r.g >= 0).all(-1) & (r.h >= 0).all(-1)
            if ctx.constraints.size
            else np.ones(len(idx), bool)
        )
        qs.append(q[inc])
        vs.append(v[inc])
        if np.ndim(t):
            ts.append(t[inc])
        got += int(inc.sum())
        drawn += batch
    if not qs:  # n = 0 (e.g. lipschitz_pairs = 0): nothing drawn
        qs = [np.zeros((0, *ctx.manifold.point_shape))]
        vs = [np.zeros((0, ctx.manifold.input_dim))]
        ts = [np.zeros(0)] if ctx.moving else []
    q = np.concatenate(qs)[:n]
    v = np.concatenate(vs)[:n]
    t_out: Any = np.concatenate(ts)[:n] if ts else 0.0
    return q, v, t_out, drawn


def _at(t: Any, sel: Any) -> Any:
    """``t[sel]`` for an array of times, ``t`` itself for the float of a static set."""
    return t[sel] if np.ndim(t) else t


def _perturb(ctx: VerifyContext, q: Array, v: Array, rho: float, U: Array) -> tuple[Array, Array]:
    """States at (about) distance ``rho`` from ``(q, v)`` along directions given by ``U``.

    The direction is uniform on the unit sphere of ``T_q Q x T_q Q`` (via ``tangent_from_cube``
    with radius 1 on the first coordinate set to 1), split between q and v.
    """
    man = ctx.manifold
    d = man.dim
    Uq = U[:, :d].copy()
    Uq[:, 0] = 1.0
    Uv = U[:, d : 2 * d].copy()
    Uv[:, 0] = 1.0
    dq = man.tangent_from_cube(q, Uq, 1.0)
    dv = man.tangent_from_cube(q, Uv, 1.0)
    ang = 0.5 * np.pi * U[:, 2 * d]
    q2 = man.retract(q, rho * np.cos(ang)[:, None] * dq)
    v2 = man.tangent_project(q2, v + rho * np.sin(ang)[:, None] * dv)
    return q2, v2


def _rseq(seed: int, stream: int, n: int, d: int) -> Array:
    shift = np.random.default_rng([seed, 0x6765, stream]).random(d)
    x = shift + np.outer(np.arange(n, dtype=float), r_sequence_alpha(d))
    return x - np.floor(x)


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


def _fit_slope(x: Array, y: Array) -> float | None:
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2:
        return None
    return float(np.polyfit(x[ok], y[ok], 1)[0])


def binding_names(ctx: VerifyContext, lam: Array) -> list[str]:
    """The names of the constraints whose multiplier in ``lam`` is positive (binding rows)."""
    return [ctx.constraints.names[i] for i in np.flatnonzero(lam > 1e-9)]


_binding_names = binding_names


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


_audit_controller = audit_controller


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
    out: dict[str, Any] = {"linprog_margin": _num(lp)}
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


def _counterexample(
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
    t = float(ctx.times(t))
    r = ctx.rows(q[None], v[None], t)
    ce = _state_json(ctx.manifold, q, v, t)
    ce["margin"] = float(margin)
    ce["binding_rows"] = _binding_names(ctx, lam)
    ce["where"] = where
    if dist_d is None:
        dist_d = float(ctx.distance_to_d(q[None], t)[0])
    ce["distance_to_D"] = _num(dist_d)
    ce["phi0_norm"] = np.linalg.norm(r.phi0[0], axis=-1).tolist()
    ce["g"] = r.g[0].tolist()
    ce["h"] = r.h[0].tolist()
    ce.update(recheck_state(ctx, q, v, qp, t))
    return ce


# ---------------------------------------------------------------------------- falsification
FALSIFY_WHERE = "falsification: local minimum of the margin on K cap C"
"""``where`` of a counterexample found by the falsification search."""


def _falsification(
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
    aux = _draw_in_c(ctx, 11, 64)[:3]
    starts = start_states(ctx, sampled, aux, FALSIFY_BOUNDARY_POINTS)
    budget, capped = evaluation_budget(ctx, st.falsify_evaluations)
    res = falsify(ctx, starts, budget)
    block: dict[str, Any] = {
        "budget_evaluations": budget,
        "method": (
            "projected steepest descent of the exact margin in charts of TQ centred at each "
            "iterate (retract / tangent_project), central finite differences, every iterate in "
            "K cap C (g, h >= 0, |v| <= velocity_bound"
            + (", the position box" if ctx.domain.box is not None else "")
            + (", 0 <= t <= t_final" if ctx.moving else "")
            + ")"
        ),
        "start_kinds": {k: int((starts.kind == i).sum()) for i, k in enumerate(starts.kinds)},
    }
    if capped is not None:
        block["budget_note"] = capped
    if res is None:
        block.update(starts=0, iterations=0, evaluations=0, converged=0, found=0)
        block["counterexamples"] = []
        block["min_margin"] = None
        block["summary"] = "no start in K cap C: nothing to search"
        return block, [], time.perf_counter() - t0
    bad = np.flatnonzero(res.margin < -ctx.tol.audit_margin)
    bad = bad[np.lexsort((bad, res.margin[bad]))]
    kept: list[int] = []
    for j in bad.tolist():  # distinct states: several starts may reach the same minimum
        if len(kept) >= st.max_counterexamples:
            break
        if kept:
            qk, vk = res.q[kept], res.v[kept]
            dist = state_distance(
                ctx.manifold, qk, vk, res.q[[j] * len(kept)], res.v[[j] * len(kept)]
            )
            if ctx.moving:
                dist = np.hypot(dist, res.t[kept] - res.t[j])
            if dist.min() < 1e-3:
                continue
        kept.append(j)
    ces: list[dict[str, Any]] = []
    if kept:
        an = ctx.analyse(res.q[kept], res.v[kept], res.t[kept] if ctx.moving else 0.0)
        for k, j in enumerate(kept):
            ce = _counterexample(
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
    i_min = int(np.argmin(res.margin))
    block.update(
        counterexamples=ces,
        starts=res.starts,
        iterations=res.iterations,
        evaluations=res.evaluations,
        converged=res.converged,
        found=int(bad.size),
        min_margin=_num(res.margin[i_min]),
        min_margin_start=_num(res.start_margin.min()),
        min_state=_state_json(ctx.manifold, res.q[i_min], res.v[i_min], float(res.t[i_min])),
    )
    block["summary"] = (
        f"{bad.size}/{res.starts} starts reached a negative margin (min {res.margin[i_min]:.4g})"
        if bad.size
        else f"no negative margin from {res.starts} starts (min {res.margin[i_min]:.4g})"
    ) + f" in {res.evaluations} evaluations"
    return block, ces, time.perf_counter() - t0


def _proposal_json(ctx: VerifyContext, accepted: int) -> dict[str, Any]:
    """The domain block's sampling-inside-C keys (:mod:`.sampling`): the proposal, its share of
    K's configurations and the effective sample size of the statistical statement."""
    prop = ctx.domain.proposal
    out: dict[str, Any] = {
        "effective_sample_size": float(accepted),
        "weights": (
            "equal: the accepted states are uniform on C cap K (rejection from a uniform "
            "proposal that contains C), so the Kish effective sample size is the number of "
            "accepted states"
        ),
    }
    if prop is not None:
        out["proposal"] = prop.note()
        out["proposal_fraction"] = prop.fraction
    return out


# ----------------------------------------------------------------------------- feasibility
def _run_feasibility(
    ctx: VerifyContext,
    st: VerifySettings,
    probes: tuple[Array, ...],
    progress: Callable[[float], None] | None,
    *,
    scheduler: Any = None,
    shard_dir: Any = None,
    on_shard: ShardHook | None = None,
    scheduler_timeout: float | None = None,
    on_plan: Callable[[dict[str, Any]], None] | None = None,
) -> tuple[ChunkSummary, dict[str, Any]]:
    """Feasibility summaries over deterministic shards (module :mod:`.shards`), merged in order.

    At most one process per shard runs (``workers`` is capped by the shard count)."""
    keep = max(st.max_counterexamples, st.lipschitz_pairs, 16)
    kw: dict[str, Any] = dict(
        taus=tuple(st.taus),
        keep=keep,
        tail=st.tail,
        tau_away=st.taus[0],
        margin_tol=ctx.tol.audit_margin,
    )
    total = shard_total(st.samples, st.chunk, st.shard_chunks)
    workers = min(st.workers, total)
    if on_plan is not None:
        on_plan(_plan(ctx, st, probes, kw, total, workers, scheduler))
    key = run_key(ctx.spec, ctx.seed, st.chunk, kw, probes)
    store = None if shard_dir is None else ShardStore(shard_dir, key, ctx.spec.name, ctx.seed)
    # Shards finish in any order; they are merged into ``acc`` strictly in index order as soon
    # as they are contiguous (merging is exact: sums of counts, minima, sorted top-k), so
    # memory stays bounded and the result does not depend on the completion order.
    state: dict[str, Any] = {"acc": None, "next": 0, "done": 0, "resumed": 0}
    waiting: dict[int, list[ChunkSummary]] = {}

    def done(i: int, shard: list[tuple[int, int]], parts: list[ChunkSummary], old: bool) -> None:
        if old:
            state["resumed"] += 1
        elif store is not None:
            store.save(shard, parts)
        waiting[i] = parts
        while state["next"] in waiting:
            ps = waiting.pop(state["next"])
            acc = state["acc"]
            state["acc"] = merge_summaries(ps if acc is None else [acc, *ps], keep, st.tail)
            state["next"] += 1
        state["done"] += 1
        if progress:
            progress(state["done"] / total)
        if on_shard is not None and not old:
            on_shard(state["done"], total, (shard[0][0], shard[-1][1]))

    execute_shards(
        iter_shards(st.samples, st.chunk, st.shard_chunks),
        ctx=ctx,
        probes=probes,
        kw=kw,
        workers=workers,
        scheduler=scheduler,
        key=key,
        done_cb=done,
        store=store,
        scheduler_timeout=scheduler_timeout,
    )
    resumed = state["resumed"]
    info = {
        "shards": total,
        "shards_resumed": resumed,
        "shard_samples": st.chunk * st.shard_chunks,
        "run_key": key,
        "executor": (
            "dask" if scheduler is not None else ("processes" if workers > 1 else "serial")
        ),
        "processes": 1 if scheduler is not None else workers,
    }
    if store is not None:
        from ..io import display_path

        info["shard_dir"] = display_path(store.folder)  # a staged run: the folder it becomes
    return state["acc"], info


def _plan(
    ctx: VerifyContext,
    st: VerifySettings,
    probes: tuple[Array, ...],
    kw: dict[str, Any],
    total: int,
    workers: int,
    scheduler: Any,
) -> dict[str, Any]:
    """The planned work of a run and an ETA measured on a short calibration chunk."""
    from .feasibility import run_chunk

    l = ctx.constraints.size
    n_cal = int(min(st.samples, st.chunk, max(64, min(2048, 200_000 // max(ctx.candidates, 1)))))
    t0 = time.perf_counter()
    run_chunk(ctx, 0, n_cal, probes, **kw)
    rate = n_cal / max(time.perf_counter() - t0, 1e-9)  # states per second and process
    par = 1 if scheduler is not None else max(1, min(workers, os.cpu_count() or 1))
    aux = (st.margin_pairs + st.lipschitz_pairs) * (1 + len(st.rhos)) + st.on_d_samples * (l + 1)
    feas_s = st.samples / rate / par
    other_s = aux / rate
    return {
        "samples": st.samples,
        "shards": total,
        "shard_samples": st.chunk * st.shard_chunks,
        "constraints": l,
        "candidates_per_state": ctx.candidates,
        "executor": (
            "dask" if scheduler is not None else ("processes" if workers > 1 else "serial")
        ),
        "processes": None if scheduler is not None else workers,
        "calibration_states": n_cal,
        "states_per_s": rate,
        "feasibility_eta_s": feas_s,
        "other_checks_eta_s": other_s,
        "eta_s": feas_s + other_s,
    }


def plan_text(plan: dict[str, Any]) -> str:
    """One line of the planned work (:func:`verify_spec` ``on_plan``)."""
    ex = plan["executor"]
    who = "on the Dask cluster" if ex == "dask" else f"in {plan['processes']} process(es)"
    eta = format_duration(plan["eta_s"])
    note = " (serial rate; the cluster's is higher)" if ex == "dask" else ""
    return (
        f"verify plan: {plan['samples']} samples in {plan['shards']} shard(s) of up "
        f"to {plan['shard_samples']} {who}, {plan['constraints']} constraint(s) "
        f"({plan['candidates_per_state']} margin candidates per state); "
        f"{plan['states_per_s']:.3g} states/s per process -> ETA {eta}{note}"
    )


# ---------------------------------------------------------------------------- singular set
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
    U = _rseq(ctx.seed, 7, st.on_d_samples, 1 + C + d + int(ctx.moving))
    t: Any = ctx.t_final * U[:, -1] if ctx.moving else 0.0
    edges = _component_shares(man, clist)
    which = np.searchsorted(edges[:-1], U[:, 0], side="right")  # component of each sample
    qd = np.empty((U.shape[0], *man.point_shape))
    for k, comp in enumerate(clist):
        sel = which == k
        if not sel.any():
            continue
        if comp.velocity_zero:
            qd[sel] = man.point_from_cube(U[sel, 1 : 1 + man.cube_dim], ctx.domain.box)
        else:
            qd[sel] = comp.sample(U[sel, 1 : 1 + comp.cube_dim], _at(t, sel))
    vd = man.tangent_from_cube(qd, U[:, 1 + C : 1 + C + d], ctx.domain.velocity_bound)
    for k, comp in enumerate(clist):
        if comp.velocity_zero:
            vd[which == k] = 0.0
    an = ctx.analyse(qd, vd, t)
    m = an.margin.margin
    gh = np.minimum(an.rows.g.min(-1), an.rows.h.min(-1))
    out: list[dict[str, Any]] = []
    ces: list[dict[str, Any]] = []
    for k, comp in enumerate(clist):
        sel = which == k
        n = int(sel.sum())
        if n == 0:
            continue
        label = comp.label
        inc = an.in_c & sel
        nin = int(inc.sum())
        bad = inc & (m < -tol.audit_margin)
        meets_boundary = bool(0 < nin < n) or bool(
            nin and np.abs(gh[inc]).min() <= tol.audit_margin
        )
        entry: dict[str, Any] = {
            "set": f"D_CBF,{name}",
            "component": label,
            "samples": n,
            "in_C": nin,
            "meets_C": nin > 0,
            "meets_boundary_of_C": meets_boundary,
            "infeasible": int(bad.sum()),
            "min_margin": _num(m[inc].min()) if nin else None,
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
                _counterexample(
                    ctx,
                    qd[j],
                    vd[j],
                    m[j],
                    an.margin.lam[j],
                    qp=qp,
                    where=f"on D_CBF,{name} ({label})",
                    dist_d=0.0,
                    t=_at(t, j),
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


def _singular_set(
    ctx: VerifyContext, st: VerifySettings, merged: ChunkSummary, qp: Controller
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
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
        slope = (
            _fit_slope(np.log(np.asarray(taus)[ok]), np.log(frac[ok])) if ok.sum() >= 2 else None
        )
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
                "min_norm": _num(tail[0]) if len(tail) else None,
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
    Uc = _rseq(ctx.seed, 8, st.on_d_samples, man.cube_dim)
    qc = man.point_from_cube(Uc, ctx.domain.box)
    ref = ctx.ref0
    e_q = man.error(qc, ref.p)
    vc = man.transport(qc, ref.p, ref.xi) - ctx.clf.eps * matvec(man.M_inv, e_q)
    vc = man.tangent_project(qc, vc)
    within = np.linalg.norm(vc, axis=-1) <= ctx.domain.velocity_bound
    an = ctx.analyse(qc, vc)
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
            "min_margin": _num(m[inc].min()) if nin else None,
            "max_psi0_norm": _num(an.psi0_norm[within].max()) if within.any() else None,
        }
    )
    for j in np.flatnonzero(bad)[np.argsort(m[bad])][: st.max_counterexamples]:
        ce.append(
            _counterexample(ctx, qc[j], vc[j], m[j], an.margin.lam[j], qp=qp, where="on D_CLF")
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


# ------------------------------------------------------------------------------- lipschitz
def _cat_times(ctx: VerifyContext, a: Any, b: Any) -> Any:
    """Concatenated times of two state sets (0.0 when no constraint moves)."""
    return np.concatenate([np.atleast_1d(a), np.atleast_1d(b)]) if ctx.moving else 0.0


def _margin_lipschitz(
    ctx: VerifyContext, st: VerifySettings, worst: tuple[Array, Array, Any], cap: float
) -> dict[str, Any]:
    """Largest finite-difference slope of the capped margin ``min(m, cap)`` away from D.

    Only the sign of m matters, so the certificate uses ``min(m, cap)`` (same sign, same minimum
    over the samples when ``cap`` exceeds it, and a Lipschitz constant no larger than m's): the
    huge slopes of m where no row is threatened (``mu h^3`` terms) do not count.
    """
    q, v, t, _ = _draw_in_c(ctx, 3, st.margin_pairs)
    if worst[0].shape[0]:
        q = np.concatenate([q, worst[0]])
        v = np.concatenate([v, worst[1]])
        t = _cat_times(ctx, t, worst[2])
    best = 0.0
    per_rho = []
    if q.shape[0] == 0:
        return {"estimate": None, "per_rho": [], "pairs": 0}
    a0 = ctx.analyse(q, v, t)
    d = ctx.manifold.dim
    U = _rseq(ctx.seed, 9, q.shape[0], 2 * d + 1)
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
        q2, v2 = _perturb(ctx, q, v, rho, U)  # at the same time t
        ratio = slopes(ctx.analyse(q2, v2, t), state_distance(ctx.manifold, q, v, q2, v2))
        if ctx.moving:  # the time direction of the metric too: (q, v, t) against (q, v, t +- rho)
            t2 = np.where(t + rho <= ctx.t_final, t + rho, t - rho)
            ratio = np.concatenate([ratio, slopes(ctx.analyse(q, v, t2), np.abs(t2 - t))])
        mx = float(ratio.max()) if ratio.size else 0.0
        per_rho.append({"rho": rho, "pairs": int(ratio.size), "max_slope": mx})
        pairs += int(ratio.size)
        best = max(best, mx)
    return {"estimate": best, "cap": _num(cap), "per_rho": per_rho, "pairs": pairs}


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
            rows.append(np.eye(3)[at])
    return np.concatenate(rows) if rows else np.zeros((0, 3))


def _sigma_min(A: Array) -> float | None:
    k = A.shape[0]
    if k == 0:
        return None
    if k > 3:
        return 0.0
    return float(np.linalg.svd(A, compute_uv=False)[-1])


def _lipschitz(
    ctx: VerifyContext, st: VerifySettings, worst: tuple[Array, Array, Any]
) -> dict[str, Any]:
    from ..api import compile_spec

    ctrl = compile_spec(ctx.spec)
    n_uniform = st.lipschitz_pairs - st.lipschitz_pairs // 2
    qu, vu, tu, _ = _draw_in_c(ctx, 4, n_uniform)
    nw = st.lipschitz_pairs - qu.shape[0]
    q = np.concatenate([worst[0][:nw], qu]) if nw > 0 else qu
    v = np.concatenate([worst[1][:nw], vu]) if nw > 0 else vu
    tc = _cat_times(ctx, _at(worst[2], slice(0, max(nw, 0))), tu) if nw > 0 else tu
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
    if q.shape[0] == 0 or (ctrl.kind == "geometric_pd" and False):
        out.update(status=INCONCLUSIVE, summary="no states in C to audit", pairs=0)
        return out
    d = ctx.manifold.dim
    U = _rseq(ctx.seed, 10, q.shape[0], 2 * d + 2)
    # the control law depends on t through the reference: audit at times spread over the run
    # (a moving constraint: at the times the states were drawn in C at)
    T = float(ctx.spec.simulation.t_final) * U[:, -1]
    if ctx.moving:
        T = np.asarray(tc, dtype=float)
    # one batched step per rho (geocbf_spec.batch: same law and statuses as Controller.step)
    base = step_batch(ctrl, T, q, v)
    statuses: dict[str, int] = {}
    for stt in base.status:
        statuses[stt] = statuses.get(stt, 0) + 1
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
        q2, v2 = _perturb(ctx, q, v, rho, U)
        an2 = ctx.analyse(q2, v2, T)
        dist = state_distance(ctx.manifold, q, v, q2, v2)
        sel = np.flatnonzero(an2.in_c & (dist > 0))
        r2 = step_batch(ctrl, T[sel], q2[sel], v2[sel])
        ratios = []
        for k, j in enumerate(sel.tolist()):
            statuses[r2.status[k]] = statuses.get(r2.status[k], 0) + 1
            ratio = float(np.linalg.norm(r2.u[k] - base.u[j]) / dist[j])
            ratios.append(ratio)
            total += 1
            kind = _switch_kind(
                _bound_active(ctx, ctrl, base.u[j]),
                _bound_active(ctx, ctrl, r2.u[k]),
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
                    "x": _state_json(ctx.manifold, q[j], v[j], T[j]),
                    "x_prime": _state_json(ctx.manifold, q2[j], v2[j], T[j]),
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
                "max_ratio": _num(ra.max()) if ra.size else None,
                "median_ratio": _num(np.median(ra)) if ra.size else None,
            }
        )
    mx = np.array([p["max_ratio"] if p["max_ratio"] is not None else np.nan for p in per_rho])
    rh = np.asarray(st.rhos, dtype=float)
    pos = mx > 0
    slope = _fit_slope(np.log(rh[pos]), np.log(mx[pos])) if pos.sum() >= 2 else 0.0
    worst_pairs.sort(key=lambda p: -p["ratio"])
    probes = [
        _bisect_jump(ctx, ctrl, q[p["_j"]], v[p["_j"]], U[p["_j"]], p["rho"], T[p["_j"]])
        for p in worst_pairs[:3]
        if p["ratio"] > 0
    ]
    for p in worst_pairs:
        p.pop("_j")
    jumps = [p for p in probes if p["jump"]]
    finite = mx[np.isfinite(mx) & (mx > 0)]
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
        licq_margin=_num(min(sig)) if sig else None,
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
    loops = _closed_loops(ctx, st, ctrl)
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


def _bound_active(ctx: VerifyContext, ctrl: Controller, u: Array) -> Array:
    """``(..., 2 n)`` bool: the lower and upper input bounds active at ``u`` (all False without
    bounds)."""
    u = np.asarray(u, dtype=float)
    if ctrl.bounds is None:
        return np.zeros((*u.shape[:-1], 2 * u.shape[-1]), dtype=bool)
    lo, hi = ctrl.bounds
    tol = ctx.tol.audit_active_bound
    return np.concatenate([np.abs(u - lo) <= tol, np.abs(u - hi) <= tol], axis=-1)


def _switch_kind(b0: Array, b1: Array, c0: Any, c1: Any) -> str | None:
    """How the active set changes between two solutions: ``"cbf"`` (only CBF rows), ``"bound"``
    (only input-bound rows), ``"bound_cbf"`` (both: a bound row traded for a CBF row), None."""
    cb = not np.array_equal(np.asarray(c0, bool), np.asarray(c1, bool))
    bb = not np.array_equal(b0, b1)
    if cb and bb:
        return "bound_cbf"
    if cb:
        return "cbf"
    return "bound" if bb else None


def _closed_loops(ctx: VerifyContext, st: VerifySettings, ctrl: Controller) -> dict[str, Any]:
    """Short closed loops of the spec's controller (:func:`geocbf_spec.simulate.simulate`):
    from the spec's initial state over ``min(t_final, LOOP_SECONDS_INITIAL)`` and from
    ``closed_loops - 1`` states of C (stream 14) over ``LOOP_SECONDS_SAMPLED``.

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
        q0, v0 = initial_state(ctx.spec)
        starts.append(("spec's initial state", q0, v0, LOOP_SECONDS_INITIAL))
    if st.closed_loops > 1:
        qs, vs, _, _ = _draw_in_c(ctx, 14, st.closed_loops - 1)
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
        loops.append(_loop_stats(ctx, ctrl, run, label, thr, LOOP_STATES_LISTED))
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
        "max_ratio": _num(max(ratios)) if ratios else None,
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


def _loop_stats(
    ctx: VerifyContext, ctrl: Controller, run: Any, label: str, thr: float, listed: int
) -> dict[str, Any]:
    """The figures of one closed loop (:func:`_closed_loops`)."""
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
    dx = state_distance(man, run.q[:-1], run.v[:-1], run.q[1:], run.v[1:])
    ratio = np.where(dx > 0, du / np.where(dx > 0, dx, 1.0), np.where(du > 0, np.inf, 0.0))
    big = du > thr
    rev = np.zeros_like(big)
    rev[1:] = big[1:] & big[:-1] & ((du_vec[1:] * du_vec[:-1]).sum(-1) < 0)
    # active sets at the recorded states (the same law as the steps: geocbf_spec.batch)
    b = step_batch(ctrl, np.asarray(run.t, float), np.asarray(run.q), np.asarray(run.v))
    bnd = _bound_active(ctx, ctrl, b.u)
    kinds = {"cbf": 0, "bound": 0, "bound_cbf": 0}
    sw_at: list[tuple[int, str]] = []
    for k in range(n - 1):
        kind = _switch_kind(bnd[k], bnd[k + 1], b.active[k], b.active[k + 1])
        if kind is not None:
            kinds[kind] += 1
            sw_at.append((k, kind))
    fin = ratio[np.isfinite(ratio)]
    out.update(
        max_ratio=_num(fin.max()) if fin.size else None,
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
            "x": _state_json(man, run.q[k], run.v[k], float(run.t[k])),
            "du": float(du[k]),
            "ratio": _num(ratio[k]),
            "active_before": rows_of(int(k)),
            "active_after": rows_of(int(k) + 1),
            "switch": kind_at.get(int(k), "none"),
        }
        for k in order.tolist()
        if du[k] > 0
    ]
    return out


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
        q2, v2 = _perturb(ctx, q[None], v[None], s * rho, U[None])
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
        "statuses": [sa, sb],
        "x": _state_json(ctx.manifold, qa, va, t),
        "x_prime": _state_json(ctx.manifold, qb, vb, t),
        "jump": bool(du0 > 0 and du >= 0.25 * du0 and du > 1e-6),
    }


# ---------------------------------------------------------------------------- initial state
def _initial_state(ctx: VerifyContext) -> dict[str, Any]:
    from ..build import initial_state

    q0, v0 = initial_state(ctx.spec)
    man = ctx.manifold
    res = float(man.residual(q0, v0))
    out: dict[str, Any] = {"q": q0.tolist(), "v": v0.tolist(), "manifold_residual": res}
    on = res <= ctx.tol.state_manifold
    if ctx.constraints.size:
        r = ctx.rows(q0, v0)
        out["g"] = r.g.tolist()
        out["h"] = r.h.tolist()
        out["min_g"] = float(r.g.min())
        out["min_h"] = float(r.h.min())
        inside = bool(r.h.min() > 0 and r.g.min() >= 0)
    else:
        out["min_g"] = out["min_h"] = None
        inside = True
    out["on_manifold"] = bool(on)
    out["in_interior"] = inside
    if on and inside:
        out["status"] = PASS
        out["summary"] = "on the manifold, min h > 0, min g >= 0"
    else:
        out["status"] = FAIL
        out["summary"] = (
            f"manifold residual {res:.3g}" if not on else "x0 is not in the interior of C"
        )
    return out


# ---------------------------------------------------------------------------- certificate
def _certificate(
    ctx: VerifyContext,
    st: VerifySettings,
    merged: ChunkSummary,
    r_cov: float | None,
    L_est: dict[str, Any],
) -> dict[str, Any]:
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
        "L": _num(L) if L is not None else None,
        "L_source": (
            f"largest finite-difference slope of min(m, {L_est.get('cap')}) over "
            f"{L_est.get('pairs', 0)} pairs at rho in {list(st.rhos)} away from D"
            + (" (in (q, v) and in t)" if ctx.moving else "")
            + f", times {st.lipschitz_safety:g} -- an estimate, not a bound"
        ),
        "covering_radius": _num(r_cov) if r_cov is not None else None,
        "min_margin_away_from_D": _num(m_away),
        "tau": st.taus[0],
    }
    bound = None
    if k == 0 and L is not None and r_cov is not None and math.isfinite(m_away):
        bound = m_away - L * r_cov
    out["bound"] = _num(bound) if bound is not None else None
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


def _apply_certificate(
    ctx: VerifyContext,
    st: VerifySettings,
    cells: int,
    feas: dict[str, Any],
    cert: dict[str, Any],
    ces: list[dict[str, Any]],
    qp: Controller,
) -> None:
    """Run the branch-and-bound certificate (:mod:`.certify`) and fold it into the feasibility
    check: PASS (certified) when every cell is decided and sampling found nothing; FAIL with the
    re-checked centre of a refuted cell; otherwise the sampling's status stands."""
    from .certify import certify as run_certify

    res = run_certify(ctx, int(cells))
    cert["branch_and_bound"] = res.data
    if res.status == FAIL:
        for q, v, m, lam in res.refuted:
            if len(ces) >= max(1, st.max_counterexamples):
                break
            ces.append(
                _counterexample(ctx, q, v, m, lam, qp=qp, where="centre of a refuted certify cell")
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
    else:
        feas["summary"] = f"{feas['summary']}; certify {res.status}: {res.data['summary']}"


# --------------------------------------------------------------------------------- driver
def verify_spec(
    spec: Any,
    samples: int | None = None,
    seed: int | None = None,
    workers: int = 1,
    *,
    progress: Callable[[float], None] | None = None,
    source: str | None = None,
    scheduler: Any = None,
    shard_dir: Any = None,
    on_shard: ShardHook | None = None,
    scheduler_timeout: float | None = None,
    on_plan: Callable[[dict[str, Any]], None] | None = None,
    certify: int | None = None,
    **options: Any,
) -> VerifyReport:
    """Verify Proposition 2's assumptions and Remark 5 for ``spec`` (module doc).

    Parameters
    ----------
    spec
        A validated spec (:func:`geocbf_spec.load_spec`).
    samples, seed
        Override ``spec.verification.samples`` / ``.seed``.
    workers
        Processes over fixed index chunks; the report does not depend on it.
    progress
        Called with the completed fraction of the feasibility shards.
    source
        The spec file (recorded in the report).
    scheduler
        A Dask scheduler address (``tcp://host:8786``) or a ``dask.distributed.Client``: run
        the feasibility shards on that cluster (needs ``geocbf[dask]``).
    shard_dir
        Folder of finished shards: stored as they finish, reused by a rerun (resume). Only
        shards of the same validated spec, seed and settings are reused (module
        :mod:`.shards`).
    on_shard
        ``on_shard(done, total, (n0, n1))`` after each shard is finished and stored.
    scheduler_timeout
        Seconds allowed to connect to ``scheduler`` (default ``limits.SCHEDULER_TIMEOUT``).
    on_plan
        Called once before the sampling starts with the planned work (:func:`plan_text`):
        samples, shards, constraints, margin candidates per state, processes and an ETA measured
        on a short calibration run (only done when ``on_plan`` is given).
    certify
        A cell budget: also run the interval branch-and-bound certificate of
        :mod:`.certify` (``certificate.branch_and_bound`` in the report); None: do not.
    **options
        Further :class:`VerifySettings` fields (``probes``, ``lipschitz_pairs``, ...).

    Returns
    -------
    VerifyReport
    """
    t_start = time.perf_counter()
    vs = spec.verification
    given = {"samples": samples, "seed": seed, "workers": workers}
    for name, x in given.items():
        if x is not None and not _is_int(x):
            raise UsageError(
                f"verify_spec: {name} must be an integer, got {_shown(x)}; pass e.g. "
                f"{name}={int(x) if _is_real(x) and float(x).is_integer() else 1}"
            )
    for name, fn in (("progress", progress), ("on_shard", on_shard), ("on_plan", on_plan)):
        if fn is not None and not callable(fn):
            raise UsageError(f"verify_spec: {name} must be a callable or None, got {_shown(fn)}")
    if shard_dir is not None and not isinstance(shard_dir, str | os.PathLike):
        raise UsageError(f"verify_spec: shard_dir must be a folder path, got {_shown(shard_dir)}")
    st = VerifySettings(
        samples=int(samples if samples is not None else vs.samples),
        seed=int(seed if seed is not None else vs.seed),
        workers=int(workers),
    )
    if seed is None and vs.seed > MAX_SEED:
        raise UsageError(
            f"verification.seed: expected an integer in [0, 2**63), got {_shown(vs.seed)}; pass "
            "a smaller seed (seed=... or --seed)"
        )
    if options:
        unknown = set(options) - set(VerifySettings.__dataclass_fields__)
        if unknown:
            raise UsageError(f"verify_spec: unknown options {sorted(unknown)}")
        st = replace(st, **options)
    st.validate()
    if certify is not None:
        from ..tolerances import MAX_CERTIFY_CELLS

        if not _is_int(certify) or not 1 <= certify <= MAX_CERTIFY_CELLS:
            raise UsageError(
                f"verify_spec: certify must be an integer cell budget in [1, "
                f"{MAX_CERTIFY_CELLS:g}] (MAX_CERTIFY_CELLS), got {_shown(certify)}"
            )
    if scheduler is not None and isinstance(scheduler, str):
        check_scheduler_address(scheduler, "verify_spec: scheduler")
    if scheduler_timeout is not None and not (
        _is_real(scheduler_timeout) and 0 < scheduler_timeout <= MAX_SCHEDULER_TIMEOUT
    ):
        raise UsageError(
            f"verify_spec: scheduler_timeout must be a number of seconds in (0, "
            f"{MAX_SCHEDULER_TIMEOUT:g}], got {_shown(scheduler_timeout)}"
        )
    ctx = VerifyContext(spec, st.seed, DEFAULT)  # refuses a margin that cannot be enumerated
    man = ctx.manifold
    qp = _audit_controller(ctx)
    probes_q, probes_v, probes_t, _ = _draw_in_c(ctx, 1, st.probes)
    # the probes carry their times only when a constraint moves (the run key of a static set
    # is unchanged)
    probes = (probes_q, probes_v, probes_t) if ctx.moving else (probes_q, probes_v)
    t_feas = time.perf_counter()
    merged, shard_info = _run_feasibility(
        ctx,
        st,
        probes,
        progress,
        scheduler=scheduler,
        shard_dir=shard_dir,
        on_shard=on_shard,
        scheduler_timeout=scheduler_timeout,
        on_plan=on_plan,
    )
    t_feas = time.perf_counter() - t_feas
    # covering radius
    r_cov = None
    if merged.probe_nn is not None and merged.probe_nn.size:
        r_cov = float(merged.probe_nn.max()) if np.isfinite(merged.probe_nn).all() else None
    # counterexamples (worst first) and feasibility figures
    worst_idx = merged.worst_idx
    wq, wv, wt = ctx.domain.timed_states(worst_idx)
    ces: list[dict[str, Any]] = []
    worst_feasible: tuple[Array, Array, Any]
    if worst_idx.size:
        an = ctx.analyse(wq, wv, wt)
        for j in range(worst_idx.size):
            if merged.worst_m[j] < -ctx.tol.audit_margin and len(ces) < st.max_counterexamples:
                ce = _counterexample(
                    ctx,
                    wq[j],
                    wv[j],
                    an.margin.margin[j],
                    an.margin.lam[j],
                    qp=qp,
                    where="sampled state of K in C",
                    t=_at(wt, j),
                )
                ce["index"] = int(worst_idx[j])
                ces.append(ce)
        feas_mask = merged.worst_m >= -ctx.tol.audit_margin
        worst_feasible = (wq[feas_mask], wv[feas_mask], _at(wt, feas_mask))
    else:
        worst_feasible = (
            np.zeros((0, *man.point_shape)),
            np.zeros((0, 3)),
            np.zeros(0) if ctx.moving else 0.0,
        )
    fals, fals_ces, t_fals = _falsification(ctx, st, (wq, wv, wt), qp)
    if fals_ces and not ces:  # counterexamples like any other (when sampling found none)
        ces = fals_ces
    m_away = float(merged.min_margin_away)
    cap = 2.0 * m_away if np.isfinite(m_away) and m_away > 0 else np.inf
    if ctx.constraints.size:
        L_est = _margin_lipschitz(ctx, st, worst_feasible, cap)
        cert = _certificate(ctx, st, merged, r_cov, L_est)
    else:  # no hard rows: the QP (CLF row relaxed) is feasible everywhere, exactly
        L_est = {"estimate": None, "cap": None, "per_rho": [], "pairs": 0}
        cert = _certificate(ctx, st, merged, r_cov, L_est)
        cert["kind"] = "certified"
        cert["statement"] = (
            "no constraints: the QP has no hard rows (the CLF row is relaxed), so it is "
            "feasible at every state -- exact, no sampling argument needed"
        )
        cert["assumptions"] = ["the model is exact (MATH.md section 4: only CBF rows are hard)"]
    N = merged.accepted
    feas: dict[str, Any] = {
        "samples": N,
        "drawn": merged.drawn,
        "infeasible": merged.infeasible,
        "infeasible_fraction": merged.infeasible / N if N else 0.0,
        "marginal": merged.marginal,
        "min_margin": _num(merged.worst_m[0]) if merged.worst_m.size else None,
        "min_margin_away_from_D": _num(merged.min_margin_away),
        "margin_note": (
            "m = max over the box of min_i (phi0_i.u + phi1_i + mu_i h_i^3)/|phi0_i| (input units; "
            "rows with |phi0_i| < degenerate_row unscaled); negative = infeasible"
        ),
        "binding_rows": {
            n: int(c) for n, c in zip(ctx.constraints.names, merged.binding, strict=True)
        },
        "clusters": {
            "what": "configuration distance to D_CBF of the infeasible states",
            "edges": [_num(e) for e in CLUSTER_EDGES],
            "counts": merged.cluster.tolist(),
            "min_distance_to_D": _num(merged.dist_d_min),
            "max_distance_to_D": _num(merged.dist_d_max),
        },
        "counterexamples": ces,
        "margin_lipschitz": L_est,
    }
    if ctx.moving and worst_idx.size:  # feasibility depends on t: the time of the worst state
        feas["worst_t"] = float(_at(wt, 0))
    if fals is not None:
        feas["falsification"] = fals
    if fals_ces and cert["kind"] == "certified":  # refuted: no certificate can stand
        cert["kind"] = "statistical"
        cert["statement"] = (
            f"refuted by falsification: a state of K cap C with margin {fals_ces[0]['margin']:.4g}"
        )
    if fals is not None and fals_ces and not merged.infeasible:
        feas["status"] = FAIL
        feas["summary"] = (
            f"0/{N} sampled states infeasible, but falsification found {fals['found']} "
            f"start(s) reaching a negative margin, min {fals_ces[0]['margin']:.4g} (re-checked "
            "counterexample in C)"
        )
    elif merged.infeasible:
        feas["status"] = FAIL
        feas["summary"] = (
            f"{merged.infeasible}/{N} states of C infeasible (fraction "
            f"{merged.infeasible / N:.3g}), min margin {feas['min_margin']:.4g}"
        )
    elif cert["kind"] == "certified":
        feas["status"] = PASS
        feas["summary"] = f"0/{N} infeasible, {cert['statement']}"
    else:
        feas["status"] = INCONCLUSIVE
        mm = feas["min_margin"]
        feas["summary"] = (
            f"0/{N} infeasible, min margin {mm if mm is None else format(mm, '.4g')}; "
            f"only statistical: fraction < {cert['fraction_upper_bound']:.3g} at "
            f"{st.confidence:g}"
        )
    if certify is not None:
        _apply_certificate(ctx, st, certify, feas, cert, ces, qp)
    sing, _ = _singular_set(ctx, st, merged, qp)
    lip = _lipschitz(ctx, st, worst_feasible)
    init = _initial_state(ctx)
    checks = {
        "feasibility": feas["status"],
        "singular_set": sing["status"],
        "lipschitz": lip["status"],
        "initial_state": init["status"],
    }
    if FAIL in checks.values():
        verdict = "fail"
    elif all(s == PASS for s in checks.values()):
        verdict = "pass"
    else:
        verdict = "inconclusive"
    elapsed = time.perf_counter() - t_start
    data: dict[str, Any] = {
        "schema_version": 1,
        "verdict": verdict,
        "verdict_rule": (
            "fail if any check FAILs (a re-checked counterexample); pass if every check PASSes "
            "(feasibility PASS needs the certificate); inconclusive otherwise"
        ),
        "spec": {
            "name": spec.name,
            "source": source,
            "manifold": man.name,
            "constraints": list(ctx.constraints.names),
            "controller": spec.controller.kind,
        },
        "settings": {
            "samples": st.samples,
            "seed": st.seed,
            "probes": st.probes,
            "lipschitz_pairs": st.lipschitz_pairs,
            "margin_pairs": st.margin_pairs,
            "on_d_samples": st.on_d_samples,
            "rhos": list(st.rhos),
            "taus": list(st.taus),
            "confidence": st.confidence,
            "chunk": st.chunk,
            "velocity_bound": ctx.domain.velocity_bound,
            "falsify_evaluations": st.falsify_evaluations,
            "closed_loops": st.closed_loops,
        },
        "domain": {
            "description": ctx.domain.volume_note(),
            "sampling": (
                "Roberts R-sequence (generalised golden ratio) in dimension "
                f"{ctx.domain.dim} with a seed-derived Cranley-Patterson shift, mapped by "
                "point_from_cube / tangent_from_cube; "
                + (
                    "t = t_final U (a constraint moves: feasibility depends on t)"
                    if ctx.moving
                    else "t = 0 (feasibility does not depend on t)"
                )
            ),
            "drawn": merged.drawn,
            "accepted": N,
            "acceptance_ratio": N / merged.drawn if merged.drawn else 0.0,
            **_proposal_json(ctx, N),
            "input_box": {
                "lower": ctx.lo.tolist(),
                "upper": ctx.hi.tolist(),
                "source": ctx.box_source,
            },
            "metric": "d((q,v),(q',v'))^2 = dist_Q(q,q')^2 + |v - v'|^2"
            + (" + (t - t')^2 (states carry their time)" if ctx.moving else ""),
            "covering_radius": _num(r_cov) if r_cov is not None else None,
            "covering_probes": int(probes_q.shape[0]),
        },
        "checks": {
            "feasibility": {"status": feas["status"], "summary": feas["summary"]},
            "singular_set": {"status": sing["status"], "summary": sing["summary"]},
            "lipschitz": {"status": lip["status"], "summary": lip["summary"]},
            "initial_state": {"status": init["status"], "summary": init["summary"]},
        },
        "feasibility": feas,
        "singular_set": sing,
        "lipschitz": lip,
        "initial_state": init,
        "certificate": cert,
        "run": {
            "workers": st.workers,
            "elapsed_s": elapsed,
            "feasibility_s": t_feas,
            "feasibility_samples_per_s": merged.drawn / t_feas if t_feas > 0 else None,
            "falsification_s": t_fals,
            **shard_info,
        },
    }
    return VerifyReport(data).check()  # the typed model of the schema (.report_model)
