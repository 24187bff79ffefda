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

Modules (this one runs the checks and assembles the report; it re-exports the names it held
before the split): :mod:`.settings` (:class:`VerifySettings`), :mod:`.evidence` (statuses,
counterexamples and their re-check), :mod:`.draws` (auxiliary states), :mod:`.shard_run` (the
sampled feasibility check's shards and plan), :mod:`.falsification`, :mod:`.singular_set`,
:mod:`.lipschitz` and :mod:`.closed_loops`, :mod:`.initial_state`, :mod:`.certificate`.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from ..errors import UsageError
from ..textsafe import shown_value as _shown
from ..tolerances import DEFAULT
from .certificate import apply_certificate, certificate_block, clopper_pearson_upper
from .closed_loops import bound_active, closed_loops, loop_stats, switch_kind
from .context import VerifyContext
from .draws import at_times, cat_times, draw_in_c, perturb, rseq
from .evidence import (
    FAIL,
    INCONCLUSIVE,
    PASS,
    Array,
    audit_controller,
    binding_names,
    counterexample,
    fit_slope,
    json_num,
    recheck_state,
    state_json,
)
from .falsification import FALSIFY_WHERE, falsification_block
from .feasibility import CLUSTER_EDGES
from .initial_state import initial_state_check
from .limits import MAX_SCHEDULER_TIMEOUT, MAX_SEED
from .lipschitz import lipschitz_check, margin_lipschitz
from .report import VerifyReport
from .settings import VerifySettings, is_finite_real, is_int
from .shard_run import plan_text, run_feasibility
from .shards import ShardHook, check_scheduler_address
from .singular_set import singular_set_check

__all__ = [
    "FAIL",
    "FALSIFY_WHERE",
    "INCONCLUSIVE",
    "PASS",
    "Array",
    "VerifySettings",
    "apply_certificate",
    "at_times",
    "audit_controller",
    "binding_names",
    "bound_active",
    "cat_times",
    "certificate_block",
    "clopper_pearson_upper",
    "closed_loops",
    "counterexample",
    "draw_in_c",
    "falsification_block",
    "fit_slope",
    "initial_state_check",
    "is_finite_real",
    "is_int",
    "json_num",
    "lipschitz_check",
    "loop_stats",
    "margin_lipschitz",
    "perturb",
    "plan_text",
    "recheck_state",
    "rseq",
    "run_feasibility",
    "singular_set_check",
    "state_json",
    "switch_kind",
    "verify_spec",
]

# The names these had in this module before it was split (kept importable from here).
_apply_certificate = apply_certificate
_at = at_times
_audit_controller = audit_controller
_binding_names = binding_names
_bound_active = bound_active
_cat_times = cat_times
_certificate = certificate_block
_closed_loops = closed_loops
_counterexample = counterexample
_draw_in_c = draw_in_c
_falsification = falsification_block
_fit_slope = fit_slope
_initial_state = initial_state_check
_is_int = is_int
_lipschitz = lipschitz_check
_loop_stats = loop_stats
_margin_lipschitz = margin_lipschitz
_num = json_num
_perturb = perturb
_rseq = rseq
_run_feasibility = run_feasibility
_singular_set = singular_set_check
_state_json = state_json
_switch_kind = switch_kind
_is_real = is_finite_real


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
    on_certify_level: Callable[[dict[str, Any]], None] | None = None,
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
    on_certify_level
        Called with each refinement level's record of the certificate as it ends (depth,
        cells, evaluated, undecided and certified shares, elapsed seconds).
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
        if x is not None and not is_int(x):
            raise UsageError(
                f"verify_spec: {name} must be an integer, got {_shown(x)}; pass e.g. "
                f"{name}={int(x) if _is_real(x) and float(x).is_integer() else 1}"
            )
    hooks = (("progress", progress), ("on_shard", on_shard), ("on_plan", on_plan),
             ("on_certify_level", on_certify_level))  # fmt: skip
    for name, fn in hooks:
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

        if not is_int(certify) or not 1 <= certify <= MAX_CERTIFY_CELLS:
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
    qp = audit_controller(ctx)
    probes_q, probes_v, probes_t, _ = draw_in_c(ctx, 1, st.probes)
    # the probes carry their times only when a constraint moves (the run key of a static set
    # is unchanged)
    probes = (probes_q, probes_v, probes_t) if ctx.moving else (probes_q, probes_v)
    t_feas = time.perf_counter()
    merged, shard_info = run_feasibility(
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
        an = ctx.analyse(wq, wv, wt, compiled=True)  # the worst states' margins, as reported
        for j in range(worst_idx.size):
            if merged.worst_m[j] < -ctx.tol.audit_margin and len(ces) < st.max_counterexamples:
                ce = counterexample(
                    ctx,
                    wq[j],
                    wv[j],
                    an.margin.margin[j],
                    an.margin.lam[j],
                    qp=qp,
                    where="sampled state of K in C",
                    t=at_times(wt, j),
                )
                ce["index"] = int(worst_idx[j])
                ces.append(ce)
        feas_mask = merged.worst_m >= -ctx.tol.audit_margin
        worst_feasible = (wq[feas_mask], wv[feas_mask], at_times(wt, feas_mask))
    else:
        worst_feasible = (
            np.zeros((0, *man.point_shape)),
            np.zeros((0, man.input_dim)),
            np.zeros(0) if ctx.moving else 0.0,
        )
    fals, fals_ces, t_fals = falsification_block(ctx, st, (wq, wv, wt), qp)
    if fals_ces and not ces:  # counterexamples like any other (when sampling found none)
        ces = fals_ces
    m_away = float(merged.min_margin_away)
    cap = 2.0 * m_away if np.isfinite(m_away) and m_away > 0 else np.inf
    if ctx.constraints.size:
        L_est = margin_lipschitz(ctx, st, worst_feasible, cap)
        cert = certificate_block(ctx, st, merged, r_cov, L_est)
    else:  # no hard rows: the QP (CLF row relaxed) is feasible everywhere, exactly
        L_est = {"estimate": None, "cap": None, "per_rho": [], "pairs": 0}
        cert = certificate_block(ctx, st, merged, r_cov, L_est)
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
        "min_margin": json_num(merged.worst_m[0]) if merged.worst_m.size else None,
        "min_margin_away_from_D": json_num(merged.min_margin_away),
        "margin_note": (
            "m = max over the box of min_i (phi0_i.u + phi1_i + mu_i h_i^3)/|phi0_i| (input units; "
            "rows with |phi0_i| < degenerate_row unscaled); negative = infeasible"
        ),
        "binding_rows": {
            n: int(c) for n, c in zip(ctx.constraints.names, merged.binding, strict=True)
        },
        "clusters": {
            "what": "configuration distance to D_CBF of the infeasible states",
            "edges": [json_num(e) for e in CLUSTER_EDGES],
            "counts": merged.cluster.tolist(),
            "min_distance_to_D": json_num(merged.dist_d_min),
            "max_distance_to_D": json_num(merged.dist_d_max),
        },
        "counterexamples": ces,
        "margin_lipschitz": L_est,
    }
    if ctx.moving and worst_idx.size:  # feasibility depends on t: the time of the worst state
        feas["worst_t"] = float(at_times(wt, 0))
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
        apply_certificate(ctx, st, certify, feas, cert, ces, qp, on_certify_level)
    sing, _ = singular_set_check(ctx, st, merged, qp)
    lip = lipschitz_check(ctx, st, worst_feasible)
    init = initial_state_check(ctx)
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
            "covering_radius": json_num(r_cov) if r_cov is not None else None,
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
