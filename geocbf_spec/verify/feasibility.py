"""Feasibility over K (P2-iii), computed in fixed index chunks that merge deterministically.

A chunk is the index range ``[n0, n1)`` of the sampling sequence; its summary (counts, the lowest
margins with their indices, the smallest ``|phi0_i|`` and ``|psi0|``, the nearest-sample distance
of every covering probe) depends only on the range. Chunks have a fixed size, so a run with any
number of workers computes exactly the same chunks and merges them in index order: identical
reports whatever the parallelism.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .context import VerifyContext
from .sampling import state_distance_matrix

Array = NDArray[Any]
"""Any numpy array (float, bool or integer)."""

__all__ = ["CLUSTER_EDGES", "ChunkSummary", "merge_summaries", "run_chunk"]

CLUSTER_EDGES = (0.0, 1e-3, 1e-2, 1e-1, 3e-1, 1.0, np.inf)
"""Bins of the configuration distance to D_CBF of infeasible samples."""


@dataclass
class ChunkSummary:
    """Mergeable summary of the samples of a chunk (see module doc)."""

    drawn: int = 0
    accepted: int = 0
    infeasible: int = 0
    marginal: int = 0
    worst_idx: Array = field(default_factory=lambda: np.zeros(0, np.int64))
    worst_m: Array = field(default_factory=lambda: np.zeros(0))
    min_margin_away: float = np.inf
    near_d_counts: Array = field(default_factory=lambda: np.zeros((0, 0), np.int64))
    """(l + 1, ntau): states of K with |phi0_i| < tau (rows i < l) and |psi0| < tau (row l)."""
    tail_phi0: Array = field(default_factory=lambda: np.zeros((0, 0)))
    """(l, tail): smallest |phi0_i| over K."""
    tail_psi0: Array = field(default_factory=lambda: np.zeros(0))
    binding: Array = field(default_factory=lambda: np.zeros(0, np.int64))
    """(l,): infeasible samples in which row i binds."""
    cluster: Array = field(default_factory=lambda: np.zeros(len(CLUSTER_EDGES) - 1, np.int64))
    dist_d_min: float = np.inf
    dist_d_max: float = 0.0
    probe_nn: Array | None = None  # (P,) nearest accepted sample of each probe


def _smallest(values: Array, idx: Array, k: int) -> tuple[Array, Array]:
    """The ``k`` smallest values with their indices, sorted by (value, index)."""
    order = np.lexsort((idx, values))[:k]
    return values[order], idx[order]


def run_chunk(
    ctx: VerifyContext,
    n0: int,
    n1: int,
    probes: tuple[Array, ...] | None,
    taus: tuple[float, ...],
    keep: int,
    tail: int,
    tau_away: float,
    margin_tol: float,
) -> ChunkSummary:
    """Summary of the sample indices ``[n0, n1)`` (vectorised over the chunk)."""
    idx = np.arange(n0, n1, dtype=np.int64)
    q, v, t = ctx.domain.timed_states(idx)  # t: (S,) when a constraint moves, else 0.0
    an = ctx.analyse(q, v, t, only_in_c=True, clf=ctx.domain.proposal is None)  # CLF: over K
    l = ctx.constraints.size
    s = ChunkSummary(drawn=int(idx.size))
    taus_a = np.asarray(taus)
    phi0_n, psi0_n = an.phi0_norm, an.psi0_norm
    if ctx.domain.proposal is not None:  # sampling inside C: the near-D figures stay over K
        qk, vk, tk = replace(ctx.domain, proposal=None).timed_states(idx)
        rk = ctx.rows(qk, vk, tk)
        phi0_n = np.linalg.norm(rk.phi0, axis=-1)
        psi0_n = np.linalg.norm(rk.psi0, axis=-1)
    norms = np.concatenate([phi0_n, psi0_n[:, None]], axis=1)  # (S, l+1)
    s.near_d_counts = (norms[:, :, None] < taus_a).sum(axis=0).astype(np.int64)
    s.tail_phi0 = np.sort(phi0_n, axis=0)[:tail].T.copy()
    s.tail_psi0 = np.sort(psi0_n)[:tail]
    inc = an.in_c
    s.accepted = int(inc.sum())
    m = an.margin.margin[inc]
    ids = idx[inc]
    s.infeasible = int((m < -margin_tol).sum())
    s.marginal = int((np.abs(m) <= margin_tol).sum())
    s.worst_m, s.worst_idx = _smallest(m, ids, keep)
    if l:
        away = (an.phi0_norm[inc] >= tau_away).all(axis=-1)
        s.min_margin_away = float(m[away].min()) if away.any() else np.inf
        bad = m < -margin_tol
        s.binding = (an.margin.lam[inc][bad] > 1e-9).sum(axis=0).astype(np.int64)
        if bad.any():
            qi = q[inc][bad]
            ti = t[inc][bad] if np.ndim(t) else t
            dd = ctx.distance_to_d(qi, ti)
            s.cluster = np.histogram(dd, bins=np.asarray(CLUSTER_EDGES))[0].astype(np.int64)
            s.dist_d_min, s.dist_d_max = float(dd.min()), float(dd.max())
    else:
        s.binding = np.zeros(0, np.int64)
    if probes is not None:
        pq, pv = probes[0], probes[1]
        pt = probes[2] if len(probes) > 2 else 0.0  # timed probes only when a constraint moves
        if s.accepted:
            tin = t[inc] if np.ndim(t) else t
            D = state_distance_matrix(ctx.manifold, pq, pv, q[inc], v[inc], pt, tin)
            s.probe_nn = D.min(axis=1)
        else:
            s.probe_nn = np.full(pq.shape[0], np.inf)
    return s


def merge_summaries(parts: list[ChunkSummary], keep: int, tail: int) -> ChunkSummary:
    """Merge chunk summaries (in index order; the result does not depend on the grouping)."""
    out = ChunkSummary()
    out.drawn = sum(p.drawn for p in parts)
    out.accepted = sum(p.accepted for p in parts)
    out.infeasible = sum(p.infeasible for p in parts)
    out.marginal = sum(p.marginal for p in parts)
    wm = np.concatenate([p.worst_m for p in parts])
    wi = np.concatenate([p.worst_idx for p in parts])
    out.worst_m, out.worst_idx = _smallest(wm, wi, keep)
    out.min_margin_away = min((p.min_margin_away for p in parts), default=np.inf)
    out.near_d_counts = np.sum([p.near_d_counts for p in parts], axis=0)
    out.tail_phi0 = np.sort(np.concatenate([p.tail_phi0 for p in parts], axis=1), axis=1)[:, :tail]
    out.tail_psi0 = np.sort(np.concatenate([p.tail_psi0 for p in parts]))[:tail]
    out.binding = np.sum([p.binding for p in parts], axis=0)
    out.cluster = np.sum([p.cluster for p in parts], axis=0)
    out.dist_d_min = min(p.dist_d_min for p in parts)
    out.dist_d_max = max(p.dist_d_max for p in parts)
    nn = [p.probe_nn for p in parts if p.probe_nn is not None]
    if nn:
        out.probe_nn = np.minimum.reduce(nn)
    return out


def run_chunks(args: tuple[Any, ...]) -> list[ChunkSummary]:
    """Self-contained task: ``(spec, seed, ranges, probes, kwargs)`` -> summaries (in order).

    Everything a remote worker needs travels with the task (picklable), for executors that do not
    run an initializer (e.g. a Dask cluster).
    """
    spec, seed, ranges, probes, kw = args
    ctx = VerifyContext(spec, seed)
    return [run_chunk(ctx, n0, n1, probes, **kw) for n0, n1 in ranges]


_WORKER: dict[str, Any] = {}


def init_worker(spec: Any, seed: int, probes: Any, kw: dict[str, Any]) -> None:
    """Process-pool initializer: build the context once per worker process."""
    _WORKER.update(ctx=VerifyContext(spec, seed), probes=probes, kw=kw)


def run_ranges(ranges: list[tuple[int, int]]) -> list[ChunkSummary]:
    """Task of an initialised worker process: the summaries of ``ranges`` (in order)."""
    ctx = _WORKER["ctx"]
    return [run_chunk(ctx, n0, n1, _WORKER["probes"], **_WORKER["kw"]) for n0, n1 in ranges]
