"""Execution of the sampled feasibility check: deterministic shards (:mod:`.shards`) merged
in index order, and the planned work with an ETA from a calibration chunk."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

from ..progress import format_duration
from .context import VerifyContext
from .evidence import Array
from .feasibility import ChunkSummary, merge_summaries
from .settings import VerifySettings
from .shards import ShardHook, ShardStore, execute_shards, iter_shards, run_key, shard_total

__all__ = ["plan_text", "run_feasibility"]


def run_feasibility(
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
    run_chunk(ctx, 0, 1, probes, **kw)  # load (or compile) the compiled chunk outside the timing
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
