"""Feasibility over K (P2-iii), computed in fixed index chunks that merge deterministically.

A chunk is the index range ``[n0, n1)`` of the sampling sequence; its summary (counts, the lowest
margins with their indices, the smallest ``|phi0_i|`` and ``|psi0|``, the nearest-sample distance
of every covering probe) depends only on the range. Chunks have a fixed size, so a run with any
number of workers computes exactly the same chunks and merges them in index order: identical
reports whatever the parallelism.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .context import VerifyContext
from .sampling import state_distance_matrix

Array = NDArray[Any]
"""Any numpy array (float, bool or integer)."""

__all__ = [
    "BINDING_LAMBDA",
    "CLUSTER_EDGES",
    "COMPILED",
    "ChunkPlan",
    "ChunkSummary",
    "chunk_plan",
    "chunk_support",
    "merge_summaries",
    "numpy_chunk",
    "run_chunk",
]

CLUSTER_EDGES = (0.0, 1e-3, 1e-2, 1e-1, 3e-1, 1.0, np.inf)
"""Bins of the configuration distance to D_CBF of infeasible samples."""

BINDING_LAMBDA = 1e-9
"""A row binds at an infeasible state when its optimal multiplier exceeds this."""

COMPILED = [True]
"""Run a chunk in one compiled call (:mod:`geocbf_spec.fast.verify_chunk`) where it applies;
False: always the numpy pipeline (the oracle; the tests compare the two)."""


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
    """Summary of the sample indices ``[n0, n1)``: one compiled call where it applies
    (:meth:`ChunkPlan.run`), else the numpy pipeline (:func:`numpy_chunk`), the same summary
    (to the last bits of the rows; module :mod:`geocbf_spec.fast.verify_chunk`)."""
    if COMPILED[0]:
        plan = chunk_plan(ctx)
        if plan is not None:
            s = plan.run(n0, n1, probes, taus, keep, tail, tau_away, margin_tol)
            if s is not None:
                return s
    return numpy_chunk(ctx, n0, n1, probes, taus, keep, tail, tau_away, margin_tol)


def numpy_chunk(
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
    """Summary of the sample indices ``[n0, n1)``, vectorised over the chunk in numpy (the
    oracle of :func:`run_chunk`'s compiled path, and its fallback)."""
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
        s.binding = (an.margin.lam[inc][bad] > BINDING_LAMBDA).sum(axis=0).astype(np.int64)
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


# ---------------------------------------------------------------------- the compiled chunk
_PLANS: weakref.WeakKeyDictionary[VerifyContext, ChunkPlan | None] = weakref.WeakKeyDictionary()


def chunk_plan(ctx: VerifyContext) -> ChunkPlan | None:
    """The compiled chunk of ``ctx`` (built once per context), or None where it does not apply
    (see :func:`chunk_support`)."""
    try:
        return _PLANS[ctx]
    except KeyError:
        pass
    plan = ChunkPlan(ctx) if chunk_support(ctx) is None else None
    if plan is not None and not plan.usable:
        plan = None
    _PLANS[ctx] = plan
    return plan


def chunk_support(ctx: VerifyContext) -> str | None:
    """Why the compiled chunk does not apply to ``ctx`` (None: it does). It covers one body with
    compiled kernels (:func:`geocbf_spec.fast.manifold_params`), constraints (fixed or moving)
    whose shapes all have kernel rows, and any number ``l >= 1`` of rows with the input box of
    the body's input dimension (the exact margin of :mod:`.margin`, compiled: its closed form or
    its certified simplex); and it needs numba (under ``NUMBA_DISABLE_JIT=1`` the numpy chunk is
    far faster)."""
    from .. import fast
    from ..fast import kernels as K

    if not K.AVAILABLE:
        return "numba is not installed"
    import numba

    if getattr(numba.config, "DISABLE_JIT", False):
        return "NUMBA_DISABLE_JIT is set (the numpy chunk is faster than the interpreted loop)"
    if fast.manifold_params(ctx.manifold) is None:
        return f"the manifold {type(ctx.manifold).__name__} has no compiled kernels"
    from .margin import compiled_params

    l, n = ctx.constraints.size, ctx.lo.shape[0]
    if l < 1:
        return "no constraint rows (there is no margin to take)"
    if n != ctx.manifold.input_dim:
        return f"a {n}-D input box for the {ctx.manifold.input_dim}-D input of the body"
    if compiled_params(l, n) is None:
        return f"{l} constraint rows on the enumeration path (the compiled margin: 1-2 rows)"
    if isinstance(fast.shape_rows(ctx.constraints), list):
        return "a constraint shape has no kernel rows"
    return None


class ChunkPlan:
    """The flat arrays of :func:`geocbf_spec.fast.verify_chunk.chunk_kernel` for one context,
    and the conversion of its outputs into a :class:`ChunkSummary`."""

    def __init__(self, ctx: VerifyContext) -> None:
        from dataclasses import replace as _replace

        from .. import fast
        from ..fast import verify_chunk as V
        from ..tolerances import DEFAULT
        from .sampling import Proposal, r_sequence_alpha

        # a weak reference: the plan is the value of a WeakKeyDictionary keyed on ctx
        self._ctx = weakref.ref(ctx)
        man, dom = ctx.manifold, ctx.domain
        mp_ = fast.manifold_params(man)
        packed = fast.shape_rows(ctx.constraints)
        assert mp_ is not None and not isinstance(packed, list)  # chunk_support checked it
        mc, self.mp = mp_
        self.sc, self.spar = packed
        l = ctx.constraints.size
        self.l = l
        self.cpar = np.zeros((l, 2))
        self.cpar[:, 0], self.cpar[:, 1] = ctx.constraints.gamma, ctx.constraints.mu
        self.given = np.zeros(15)
        self.shift = np.asarray(dom.shift, dtype=float)
        self.alpha = r_sequence_alpha(dom.dim)
        prop = dom.proposal
        vb = float(dom.velocity_bound)
        plain = V.draw_params(mc, "plain", man, dom.box, None, 0.0, 0.0)
        if prop is None:
            (mode_a, self.dpa), (mode_k, self.dpk) = plain, (-1, np.zeros(V.DP_SIZE))
        else:
            if isinstance(prop, Proposal):
                annulus = V.draw_params(mc, "annulus", man, dom.box, prop.centre, prop.r_lo,
                                        prop.r_hi)  # fmt: skip
            else:
                annulus = (V.DRAW_GIVEN, np.zeros(V.DP_SIZE))
            (mode_a, self.dpa), (mode_k, self.dpk) = annulus, plain
        self.usable = mode_k != V.DRAW_GIVEN  # K's map is drawn in the loop (never passed in)
        self.domain = dom
        self.plain_domain = _replace(dom, proposal=None)
        ii = np.zeros(V.II_SIZE, dtype=np.int64)
        ii[V.II_MC], ii[V.II_L], ii[V.II_MODE_A], ii[V.II_MODE_K] = mc, l, mode_a, mode_k
        ii[V.II_CUBE], ii[V.II_DIM] = man.cube_dim, man.dim
        ii[V.II_TIMED] = dom.t_final is not None
        self.ii = ii
        ff = np.zeros(V.FF_SIZE)
        ff[V.FF_SMALL] = DEFAULT.small_angle
        ff[V.FF_DEGENERATE] = ctx.tol.degenerate_row
        ff[V.FF_EPS] = ctx.clf.eps
        ff[V.FF_RADIUS_A] = vb if prop is None else prop.velocity_radius(vb)
        ff[V.FF_RADIUS_K] = vb
        ff[V.FF_BINDING] = BINDING_LAMBDA
        p = np.asarray(ctx.ref0.p, dtype=float).reshape(-1)
        ff[V.FF_P : V.FF_P + p.size] = p
        ff[V.FF_XI_P : V.FF_XI_P + 3] = np.asarray(ctx.ref0.xi, dtype=float).reshape(-1)
        self.lo = np.ascontiguousarray(ctx.lo, dtype=float)
        self.hi = np.ascontiguousarray(ctx.hi, dtype=float)
        # the box as tuples: the kernel is compiled for the input dimension (its loops unroll)
        self.lo_t, self.hi_t = tuple(map(float, self.lo)), tuple(map(float, self.hi))
        ff[V.FF_T_FINAL] = 0.0 if dom.t_final is None else dom.t_final
        self.ff = ff
        self.kernel = V.chunk_kernel
        self.V = V
        self.npt = int(np.prod(man.point_shape))
        self._probes: tuple[Any, tuple[Array, Array, Array]] | None = None

    def _probe_arrays(self, probes: tuple[Array, ...] | None) -> tuple[Array, Array, Array]:
        """``(P, 9)`` / ``(P, 3)`` / ``(P,)`` probe arrays (cached for the last probes seen;
        the times are zero without a time coordinate)."""
        if probes is None:
            return np.zeros((0, 9)), np.zeros((0, 3)), np.zeros(0)
        if self._probes is not None and self._probes[0] is probes:
            return self._probes[1]
        P = probes[0].shape[0]
        pq = np.zeros((P, 9))
        pq[:, : self.npt] = np.asarray(probes[0], dtype=float).reshape(-1, self.npt)
        pv = np.ascontiguousarray(probes[1], dtype=float)
        pt = np.zeros(P)
        if len(probes) > 2:  # timed probes only when a constraint moves
            pt[:] = np.broadcast_to(np.asarray(probes[2], dtype=float), (P,))
        self._probes = (probes, (pq, pv, pt))
        return pq, pv, pt

    def run(
        self,
        n0: int,
        n1: int,
        probes: tuple[Array, ...] | None,
        taus: tuple[float, ...],
        keep: int,
        tail: int,
        tau_away: float,
        margin_tol: float,
    ) -> ChunkSummary | None:
        """The summary of ``[n0, n1)`` as :func:`numpy_chunk` computes it, or None when the
        compiled loop stopped (a degenerate or non-finite row, or a margin whose certificate
        failed: the numpy chunk decides, re-solving that state by HiGHS)."""
        from .margin import compiled_params

        V, l, S = self.V, self.l, n1 - n0
        ii, ff = self.ii.copy(), self.ff.copy()
        params = compiled_params(l, self.lo.shape[0])  # the limits as they are now
        if params is None:
            return None
        mi, mf = params
        # the closed form needs no workspace: None compiles the chunk without the simplex
        ws = None if mi[V.MI_ENUM] else V.workspace(l, self.lo.shape[0])
        ff[V.FF_TAU_AWAY], ff[V.FF_MARGIN_TOL] = tau_away, margin_tol
        taus_a = np.asarray(taus, dtype=float)
        ii[V.II_KEEP], ii[V.II_TAIL], ii[V.II_NTAU] = keep, tail, taus_a.size
        if ii[V.II_MODE_A] == V.DRAW_GIVEN:
            q, v, _ = self.domain.timed_states(np.arange(n0, n1, dtype=np.int64))
            qa = np.zeros((S, 9))
            qa[:, : self.npt] = q.reshape(S, self.npt)
            va = np.ascontiguousarray(v, dtype=float)
        else:
            qa, va = np.zeros((0, 9)), np.zeros((0, 3))
        pq, pv, pt = self._probe_arrays(probes)
        near = np.zeros((l + 1, taus_a.size), dtype=np.int64)
        tail_phi0 = np.zeros((l, tail))
        ntail = np.zeros(l, dtype=np.int64)
        tail_psi0 = np.zeros(tail)
        worst_m, worst_i = np.zeros(keep), np.zeros(keep, dtype=np.int64)
        binding = np.zeros(l, dtype=np.int64)
        best = np.zeros(pq.shape[0])
        bad_q, bad_t = np.zeros((S, 9)), np.zeros(S)
        res = np.zeros(V.RES_SIZE)
        self.kernel(
            n0, n1, ii, ff, mi, mf, ws, self.lo_t, self.hi_t, self.mp, self.shift, self.alpha,
            self.dpa, self.dpk, qa, va, self.sc, self.spar, self.cpar, self.given, pq, pv, pt,
            taus_a, near, tail_phi0, ntail, tail_psi0, worst_m, worst_i, binding, best, bad_q,
            bad_t, res,
        )  # fmt: skip
        if res[V.RES_STATUS] != V.ST_OK:
            return None
        s = ChunkSummary(drawn=S)
        s.accepted = int(res[V.RES_ACCEPTED])
        s.infeasible = int(res[V.RES_INFEASIBLE])
        s.marginal = int(res[V.RES_MARGINAL])
        s.near_d_counts = near
        nt = int(min(S, tail))
        s.tail_phi0 = tail_phi0[:, :nt].copy()
        s.tail_psi0 = tail_psi0[: int(res[V.RES_NTAIL])].copy()
        nw = int(res[V.RES_NWORST])
        s.worst_m, s.worst_idx = worst_m[:nw].copy(), worst_i[:nw].copy()
        s.min_margin_away = float(res[V.RES_MIN_AWAY])
        s.binding = binding
        nbad = int(res[V.RES_NBAD])
        if nbad:
            ctx = self._ctx()
            assert ctx is not None  # run_chunk passes the context of the plan
            qi = bad_q[:nbad, : self.npt].reshape(nbad, *ctx.manifold.point_shape)
            dd = ctx.distance_to_d(qi, bad_t[:nbad] if ctx.moving else 0.0)
            s.cluster = np.histogram(dd, bins=np.asarray(CLUSTER_EDGES))[0].astype(np.int64)
            s.dist_d_min, s.dist_d_max = float(dd.min()), float(dd.max())
        if probes is not None:
            s.probe_nn = np.sqrt(best) if s.accepted else np.full(pq.shape[0], np.inf)
        return s
