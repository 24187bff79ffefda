"""The numerical objects a verification run needs, rebuilt identically in every worker process."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..build import build_clf, build_constraints, build_manifold, input_bounds
from ..fast import rows_batch
from ..manifolds import entry as manifold_entry
from ..manifolds.base import Manifold
from ..reference import make_reference
from ..rows import CLFParams, ConstraintSet, Reference, Rows, cbf_rows, evaluate_rows
from ..tolerances import DEFAULT, Tolerances
from .margin import MarginResult, box_margin, check_margin_size, scaled_rows
from .sampling import Domain

Array = NDArray[Any]
"""Any numpy array (float, bool or integer)."""

__all__ = ["Analysis", "VerifyContext", "distance_to_dcbf"]


@dataclass(frozen=True)
class Analysis:
    """Everything the checks need at a batch of states (leading axis ``S``).

    Attributes
    ----------
    rows
        The CLF/CBF rows: the CLF at the reference at ``t = 0``, the CBF rows at the states'
        times (``t = 0`` when no constraint moves: the CBF rows and the box then do not depend
        on t).
    in_c : (S,) bool
        ``g_i >= 0`` and ``h_i >= 0`` for every i.
    phi0_norm : (S, l)
        ``|phi0_i|`` (0 on D_CBF,i).
    psi0_norm : (S,)
        ``|psi0|`` (0 on D_CLF).
    margin : MarginResult
        The exact margins (module :mod:`.margin`).
    """

    rows: Rows
    in_c: Array
    phi0_norm: Array
    psi0_norm: Array
    margin: MarginResult


class VerifyContext:
    """Manifold, constraints, CLF gains, reference at t = 0, input box and sampled domain.

    Parameters
    ----------
    spec
        A validated spec.
    seed
        The verification seed (it sets the Cranley-Patterson shift of the sampling).
    tolerances
        Named tolerances (``degenerate_row`` decides which rows are points of D).
    """

    def __init__(self, spec: Any, seed: int, tolerances: Tolerances = DEFAULT) -> None:
        self.spec = spec
        self.seed = int(seed)
        self.tol = tolerances
        self.manifold: Manifold = build_manifold(spec.system)
        self.constraints: ConstraintSet = build_constraints(spec)
        self.moving = bool(self.constraints.moving)
        """Some constraint moves: feasibility depends on t (states carry a time)."""
        self.t_final = float(spec.simulation.t_final)
        self.clf: CLFParams = build_clf(spec)
        self.reference = make_reference(spec.reference)
        self.ref0: Reference = self.reference(0.0)
        bounds = input_bounds(spec)
        if bounds is None:
            ib = float(spec.verification.input_bound)
            n = self.manifold.input_dim
            self.lo, self.hi = np.full(n, -ib), np.full(n, ib)
            self.box_source = f"verification.input_bound = {ib:g} (qp.input_bounds is null)"
        else:
            self.lo, self.hi = bounds
            self.box_source = "qp.input_bounds"
        # refuse before any work
        self.candidates = check_margin_size(self.constraints.size, self.lo.shape[0])
        self.domain = Domain.from_spec(
            spec,
            self.manifold,
            self.seed,
            self.t_final if self.moving else None,
            constraints=self.constraints,
        )

    def aux_domain(self, stream: int) -> Domain:
        """A domain with another seed-derived shift (independent auxiliary point sets)."""
        d = self.domain
        shift = np.random.default_rng([self.seed, 0x6765, int(stream)]).random(d.dim)
        return Domain(d.manifold, d.box, d.velocity_bound, shift, d.t_final, d.proposal)

    def times(self, t: Any) -> Any:
        """The time argument of the constraint rows: ``t`` when a constraint moves, else 0.0."""
        return t if self.moving else 0.0

    @cached_property
    def compiled_rows(self) -> rows_batch.RowsBatch | None:
        """The compiled rows of this context's objects (:mod:`geocbf_spec.fast.rows_batch`, the
        CLF at :attr:`ref0`), or None: the numpy rows (a product, a manifold or shape the
        kernels do not take, numba's JIT disabled: the interpreted loop is slower than numpy)."""
        if not rows_batch.JIT:
            return None
        return rows_batch.RowsBatch.build(
            self.manifold, self.constraints, self.clf, self.reference, fixed=self.ref0
        )

    def rows(self, q: Array, v: Array, t: Any = 0.0, *, compiled: bool = False) -> Rows:
        """Batched rows; the constraints at ``t`` (float or ``(S,)``) when one moves.

        With ``compiled``, one compiled call where :attr:`compiled_rows` applies (the states it
        does not conclude by the numpy :func:`~geocbf_spec.rows.evaluate_rows`); the rows then
        agree with numpy's to rounding (1e-12 relative), not bit for bit. The default is numpy:
        the falsification search differentiates the margin by finite differences and follows
        the result, so a last-bit change of the rows moves its path and its report (evaluation
        counts); a caller opts in where its figures do not depend on the last bits."""
        tt = self.times(t)
        rb = self.compiled_rows if compiled else None
        if rb is None:
            return evaluate_rows(self.manifold, self.constraints, self.clf, q, v, self.ref0, t=tt)
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        lead = v.shape[:-1]
        N = int(np.prod(lead, dtype=np.int64))
        Q = q.reshape(N, *self.manifold.point_shape)
        V = v.reshape(N, v.shape[-1])
        T = np.broadcast_to(np.asarray(tt, dtype=float), lead).reshape(N)

        def numpy_rows(idx: Array) -> Rows:
            with np.errstate(all="ignore"):
                return evaluate_rows(
                    self.manifold, self.constraints, self.clf, Q[idx], V[idx], self.ref0, T[idx]
                )

        r = rb.rows(T, Q, V, numpy_rows)
        if lead == (N,):
            return r
        if not lead:  # one state: numpy's scalars and arrays
            return Rows(**{k: a[0] for k, a in r.__dict__.items()})
        return Rows(**{k: a.reshape(*lead, *a.shape[1:]) for k, a in r.__dict__.items()})

    def cbf_rows(self, q: Array, v: Array, t: Any = 0.0, *, compiled: bool = False) -> Rows:
        """Batched rows with the CBF rows only (as :meth:`rows`; the CLF fields are NaN)."""
        man = self.manifold
        if compiled and self.compiled_rows is not None:  # one compiled call computes them all
            r = self.rows(q, v, t, compiled=True)
            g, h, phi0, phi1 = r.g, r.h, r.phi0, r.phi1
            n = phi0.shape[-1]
        else:
            q = np.asarray(q, dtype=float)
            v = np.asarray(v, dtype=float)
            B = man.input_matrix(q)
            g, h, phi0, phi1 = cbf_rows(
                man, self.constraints, q, v, man.drift(q, v), B, self.times(t)
            )
            n = B.shape[-1]
        one, vec = np.full(g.shape[:-1], np.nan), np.full((*g.shape[:-1], n), np.nan)
        return Rows(one, vec, one, vec, g, h, phi0, phi1, vec, vec, one)

    def analyse(
        self,
        q: Array,
        v: Array,
        t: Any = 0.0,
        *,
        only_in_c: bool = False,
        clf: bool = True,
        compiled: bool = False,
    ) -> Analysis:
        """Rows, membership of C, distances to D and margins at a batch of states (at ``t``).

        With ``only_in_c`` the margins are computed for the states in C only (NaN elsewhere,
        multipliers 0): the sampling pipeline rejects the others anyway. With ``clf=False`` the
        CLF rows are not evaluated (NaN in ``rows`` and ``psi0_norm``; :meth:`cbf_rows`).
        ``compiled``: the compiled rows (see :meth:`rows`).
        """
        if clf or not self.constraints.size:
            r = self.rows(q, v, t, compiled=compiled)
        else:
            r = self.cbf_rows(q, v, t, compiled=compiled)
        S = r.g.shape[0]
        if self.constraints.size:
            in_c = (r.g >= 0.0).all(axis=-1) & (r.h >= 0.0).all(axis=-1)
        else:
            in_c = np.ones(S, dtype=bool)
        mu, deg = self.constraints.mu, self.tol.degenerate_row
        if only_in_c and not in_c.all():  # the scaled rows of the states in C only
            a, b, _ = scaled_rows(r.phi0[in_c], r.phi1[in_c], r.h[in_c], mu, deg)
            norm = np.linalg.norm(r.phi0, axis=-1)  # the norm scaled_rows takes (same values)
            sub = box_margin(a, b, self.lo, self.hi)
            margin = np.full(S, np.nan)
            margin[in_c] = sub.margin
            lam = np.zeros((S, b.shape[-1]))
            lam[in_c] = sub.lam
            m = MarginResult(margin, lam)
        else:
            a, b, norm = scaled_rows(r.phi0, r.phi1, r.h, mu, deg)
            m = box_margin(a, b, self.lo, self.hi)
        return Analysis(r, np.asarray(in_c), norm, np.linalg.norm(r.psi0, axis=-1), m)

    def scaled(self, r: Rows) -> tuple[Array, Array]:
        """Unit-scaled rows ``(a, b)`` of a batch of rows."""
        a, b, _ = scaled_rows(r.phi0, r.phi1, r.h, self.constraints.mu, self.tol.degenerate_row)
        return a, b

    def moving_constraints(self) -> Array:
        """``(l,)`` bool: constraint ``i`` depends on t. A block is moving as a whole, so this is
        decided per constraint from its values at a few fixed points and times (a constraint
        that moves is caught unless its g agrees at all of them)."""
        cs = self.constraints
        out = np.zeros(cs.size, dtype=bool)
        if not self.moving:
            return out
        U = np.random.default_rng([self.seed, 0x6765, 99]).random((8, self.manifold.cube_dim))
        q = self.manifold.point_from_cube(U, self.domain.box)
        times = self.t_final * np.array([0.0, 0.2113, 0.5, 0.7887, 1.0])
        for blk in cs.blocks:
            if not blk.shape.moving:
                continue
            g = np.stack([blk.shape.values(self.manifold, float(t), q) for t in times])
            out[blk.index] = (np.abs(g - g[0]) > 0.0).any(axis=(0, 1))
        return out

    def distance_to_d(self, q: Array, t: Any = 0.0) -> Array:
        """``(S,)`` configuration distance of ``q`` (at ``t``) to D_CBF: the smallest
        ``shape.singular_distance`` over every block (``inf`` where no block has a
        configuration part of D)."""
        S = q.shape[0]
        out = np.full(S, np.inf)
        tt = self.times(t)
        for blk in self.constraints.blocks:
            d = np.asarray(blk.shape.singular_distance(self.manifold, tt, q), dtype=float)
            if d.size:
                out = np.minimum(out, d.reshape(S, -1).min(axis=-1))
        return out


def distance_to_dcbf(man: Manifold, q: Array, centers: Array) -> Array:
    """Geodesic distance of each ``q`` to the configuration part of D_CBF of fixed balls centred
    at ``centers`` (min over constraints). ``verify`` itself uses
    :meth:`VerifyContext.distance_to_d` (every shape, through ``shape.singular_distance``).

    R3: ``|q - q_i|``; S2: ``min(theta, pi - theta)`` (the centre and its antipode); SO3:
    ``min(theta, pi - theta)`` with theta the angle of ``R_i^T R`` (the centre and the pi-sheet).
    """
    if centers.shape[0] == 0:
        return np.full(q.shape[0], np.inf)
    nd = len(man.point_shape)
    th = man.distance(np.expand_dims(q, -1 - nd), centers)  # (S, l)
    th = manifold_entry(man).singular_distance(th)
    return th.min(axis=-1)
