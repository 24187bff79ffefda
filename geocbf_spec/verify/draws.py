"""Auxiliary states of the checks: seeded low-discrepancy streams, states drawn in C,
perturbations at a given distance and the times that go with them."""

from __future__ import annotations

from typing import Any

import numpy as np

from .context import VerifyContext
from .evidence import Array
from .sampling import r_sequence_alpha

__all__ = ["at_times", "cat_times", "draw_in_c", "perturb", "rseq"]


def draw_in_c(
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
        # membership of C only (signs of g and h): the compiled rows, equal to numpy's to
        # rounding; a state within an ulp of the boundary is the only one that could differ
        r = ctx.rows(q, v, t, compiled=True)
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


def at_times(t: Any, sel: Any) -> Any:
    """``t[sel]`` for an array of times, ``t`` itself for the float of a static set."""
    return t[sel] if np.ndim(t) else t


def perturb(ctx: VerifyContext, q: Array, v: Array, rho: float, U: Array) -> tuple[Array, Array]:
    """States at (about) distance ``rho`` from ``(q, v)`` along directions given by ``U``.

    ``U (S, 2 dim + 1)``: a unit tangent direction for q and one for v (``tangent_from_cube``
    with radius 1 and the first coordinate set to 1), and the angle splitting ``rho`` between
    them. On one body that is a direction uniform on its unit tangent sphere; on a product the
    other bodies' radii stay drawn, and the direction is rescaled onto the unit sphere
    (:func:`_unit`). Generic in the manifold: single bodies and products alike.
    """
    man = ctx.manifold
    d = man.dim
    Uq = U[:, :d].copy()
    Uq[:, 0] = 1.0
    Uv = U[:, d : 2 * d].copy()
    Uv[:, 0] = 1.0
    dq = _unit(man.tangent_from_cube(q, Uq, 1.0), ctx.tol.unit_vector)
    dv = _unit(man.tangent_from_cube(q, Uv, 1.0), ctx.tol.unit_vector)
    ang = 0.5 * np.pi * U[:, 2 * d]
    q2 = man.retract(q, rho * np.cos(ang)[:, None] * dq)
    v2 = man.tangent_project(q2, v + rho * np.sin(ang)[:, None] * dv)
    return q2, v2


def _unit(x: Array, tol: float) -> Array:
    """The rows of ``x`` rescaled to unit length; rows already of unit length within ``tol``
    are kept bit for bit (a body's own unit sphere is not re-rounded)."""
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.where(np.abs(n - 1.0) <= tol, x, x / np.maximum(n, 1e-300))


def rseq(seed: int, stream: int, n: int, d: int) -> Array:
    """``n`` points of the ``d``-dimensional R-sequence with the shift of ``(seed, stream)``."""
    shift = np.random.default_rng([seed, 0x6765, stream]).random(d)
    x = shift + np.outer(np.arange(n, dtype=float), r_sequence_alpha(d))
    return x - np.floor(x)


def cat_times(ctx: VerifyContext, a: Any, b: Any) -> Any:
    """Concatenated times of two state sets (0.0 when no constraint moves)."""
    return np.concatenate([np.atleast_1d(a), np.atleast_1d(b)]) if ctx.moving else 0.0
