"""Hypothesis strategies built from a spec: points, tangent vectors, states in / near C and near D.

Every random choice is a float drawn by hypothesis in ``[0, 1)`` and mapped through the
manifold's measure-preserving primitives (``point_from_cube``, ``tangent_from_cube``) and the
constraint shapes' sampling hints (``Shape.boundary_points``, the ``sample`` of each
``Shape.singular_components``): there is no hidden RNG, so hypothesis replays and *shrinks*
every case (towards the first special point, the zero velocity, ``t = 0``, zero perturbations).

Everything here is generic over the constraint shapes of :mod:`geocbf_spec.shapes`: a state is
judged through the rows (at the drawn time, so moving shapes are seen where they are at ``t``;
the compiled rows of ``evaluate_batch`` where the controller has them, the rows
``ctrl.evaluate`` gives, else ``rows.cbf_rows``), never through a shape's parameters.

States in C are *constructed*, not filtered: a configuration is pulled into
``G = {every g_i > 0}`` (at the drawn t) by bisection along the geodesic from an anchor known to
be in G, and a velocity into ``H = {every h_i > 0}`` by bisection on the segment from a velocity
known to be in H (``v = 0`` where ``h_i(q, 0) = gamma_i g_i + g_t > 0``; otherwise one found by
cyclic projections onto the half-spaces of the rows that are affine in v). ``H`` at ``q`` is
convex (half-spaces of the relative-degree-2 shapes, the ball of ``speed``), so the segment leaves
it once. Boundary states start at ``Shape.boundary_points`` of one constraint, move off along
``dg`` (the gradient of ``g`` in the velocity coordinates, ``dh/dv`` of a relative-degree-2
shape) by a signed distance in ``[-1e-3, 1e-3]`` and/or set ``h_i`` to a tiny positive value by
moving ``v`` along ``dh_i/dv``. States near D start on a component of a constraint's singular set
(its ``sample``; ``velocity_zero`` components at ``v = 0``) or on the CLF singular set
``{psi0 = 0}`` = ``{v = T v_d - eps M^-1 e_q}``, and move off by a distance in ``[0, 1e-3]``.
Moving shapes make every strategy draw ``t`` first and build the state at that t.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st

from ..batch import evaluate_batch
from ..controller import Controller
from ..fast import rows_batch
from ..manifolds import entry as manifold_entry
from ..manifolds.base import Array, Manifold, dot, matvec
from ..rows import cbf_rows
from ..shapes.base import Shape, SingularComponent
from .harness import Case

__all__ = ["CaseStrategies", "SpecStrategies", "ray_crossing", "unit_floats"]

_BISECT = 48  # bisection steps: the boundary is found to 2^-48 of the path length
_G_MARGIN = 1e-12  # g kept by the bisection (robust to re-projection rounding)
_GRID = 64  # velocity segment search: two levels of 64 points (resolution 1/4096)
_POCS_ITER = 60  # cyclic projections onto the affine h rows (finding a velocity in H)
_BOX_SAMPLES = 64  # boundary samples per constraint that size the sampling box of R3
_NEWTON = 8  # Newton steps that put h_i on a tiny positive value (exact in one for affine h)


def unit_floats(n: int) -> st.SearchStrategy[Array]:
    """``n`` floats in ``[0, 1)`` as an array (shrinks towards zeros)."""
    return st.lists(
        st.floats(0.0, 1.0, exclude_max=True, allow_nan=False), min_size=n, max_size=n
    ).map(lambda xs: np.asarray(xs, dtype=float))


def ray_crossing(f: Callable[[float], float], hi: float, steps: int) -> float | None:
    """The last ``s`` found with ``f(s) > 0`` before ``f`` falls below 0 on the ray ``s >= 0``
    (``f(0) > 0`` is the caller's): doubling from ``hi`` until ``f(hi) < 0``, then ``steps``
    bisection steps; None when ``f`` stays ``>= 0`` over ``steps`` doublings."""
    lo = 0.0
    for _ in range(steps):
        if f(hi) < 0.0:
            break
        lo, hi = hi, 2.0 * hi
    else:
        return None
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if f(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    return lo


def _geodesic(man: Manifold, q0: Array, q1: Array, s: float) -> Array:
    """The point at fraction ``s`` of a shortest path from ``q0`` to ``q1``."""
    return manifold_entry(man).geodesic(man, q0, q1, s)


def _halton(m: int, d: int) -> Array:
    """``m`` points of the Halton sequence in ``[0, 1)^d`` (deterministic, well spread)."""
    primes = (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37)[:d]
    out = np.zeros((m, d))
    for j, b in enumerate(primes):
        for i in range(m):
            f, r, k = 1.0, 0.0, i + 1
            while k > 0:
                f /= b
                r += f * (k % b)
                k //= b
            out[i, j] = r
    return out


class CaseStrategies:
    """The strategies every system's strategies share (single bodies and products): times,
    inputs and drawn parameters. A subclass sets ``t_final`` and ``u_box`` (``(lower, upper)``
    of the drawn inputs)."""

    t_final: float
    u_box: tuple[Array, Array]

    def times(self) -> st.SearchStrategy[float]:
        """Times along the reference in ``[0, t_final]`` (shrinks to 0; 0 and the end first)."""
        return st.one_of(
            st.sampled_from([0.0, self.t_final]),
            st.floats(0.0, self.t_final, allow_nan=False),
        )

    def inputs(self) -> st.SearchStrategy[Array]:
        """Inputs ``u`` in the input box ``u_box`` (any input dimension)."""
        lo, hi = self.u_box
        return st.tuples(*(st.floats(float(a), float(b)) for a, b in zip(lo, hi, strict=True))).map(
            lambda x: np.asarray(x, dtype=float)
        )

    def with_params(
        self, states: st.SearchStrategy[Case], **params: st.SearchStrategy[Any]
    ) -> st.SearchStrategy[Case]:
        """Attach drawn parameters to every case of ``states``."""

        @st.composite
        def build(draw: Any) -> Case:
            c = draw(states)
            extra = {k: draw(s) for k, s in params.items()}
            return Case(c.t, c.q, c.v, {**c.params, **extra}, c.label)

        return build()


class SpecStrategies(CaseStrategies):
    """Strategies for one compiled controller (and its spec's sampling settings).

    Parameters
    ----------
    ctrl
        The compiled controller (its manifold, constraints and reference are used).
    spec
        The spec (``verification.velocity_bound``, ``position_bounds``, ``input_bound``,
        ``simulation.t_final``, ``initial``); defaults are used without one.
    """

    def __init__(self, ctrl: Controller, spec: Any = None) -> None:
        self.ctrl = ctrl
        self.man = ctrl.manifold
        self.cs = ctrl.constraints
        # the compiled rows of the controller (geocbf_spec.batch.evaluate_batch: the rows
        # ctrl.evaluate gives), or None: numpy (no compiled step, numba's JIT disabled)
        self._compiled = rows_batch.for_controller(ctrl) if rows_batch.JIT else None
        ver = getattr(spec, "verification", None)
        self.speed = float(getattr(ver, "velocity_bound", 3.0))
        self.t_final = float(getattr(getattr(spec, "simulation", None), "t_final", 10.0))
        init = getattr(spec, "initial", None)
        if init is not None:
            q0 = np.asarray(init.q, dtype=float)
        else:
            q0 = np.asarray(ctrl.reference_at(0.0).p, dtype=float)
        self.n_input = int(self.man.input_matrix(q0).shape[-1])
        self.v_zero = np.zeros(self.man.tangent_basis(q0).shape[-1])
        if ctrl.bounds is not None:
            self.u_box = (np.asarray(ctrl.bounds[0]), np.asarray(ctrl.bounds[1]))
        else:
            ub = float(getattr(ver, "input_bound", 50.0))
            self.u_box = (np.full(self.n_input, -ub), np.full(self.n_input, ub))
        # (block shape, index in the block, index in the user's order) of every constraint
        self.members: list[tuple[Shape, int, int]] = [
            (blk.shape, j, int(i)) for blk in self.cs.blocks for j, i in enumerate(blk.index)
        ]
        self.members.sort(key=lambda m: m[2])
        self.rel_degree = np.array([m[0].relative_degree for m in self.members], dtype=int)
        self.singular: list[tuple[SingularComponent, Shape, int]] = [
            (comp, blk.shape, int(blk.index[comp.index]))
            for blk in self.cs.blocks
            for comp in blk.shape.singular_components(self.man)
        ]
        self.box = self._position_box(spec, q0)
        self.specials = self._special_points(q0)
        self._anchors: dict[float, Array] = {}
        self.anchor = self.anchor_at(0.0, q0)

    # ------------------------------------------------------------------ geometry helpers
    def _boundary_sample(self, i: int, t: float, U: Array) -> Array:
        shape, j, _ = self.members[i]
        return np.asarray(shape.boundary_points(self.man, t, j, U), dtype=float)

    def _position_box(self, spec: Any, q0: Array) -> tuple[Array, Array] | None:
        """The sampling box of a non-compact manifold: the spec's ``position_bounds``; else the
        tightest bounded keep-inside constraint (its boundary samples' box, 10 % wider: the
        keep-inside ball of the paper's point mass); else every constraint's boundary samples,
        the reference and ``q0``, with 1 m around them."""
        if manifold_entry(self.man).compact:
            return None
        pb = getattr(getattr(spec, "verification", None), "position_bounds", None)
        if pb is not None:
            return np.asarray(pb.lower, dtype=float), np.asarray(pb.upper, dtype=float)
        U = _halton(_BOX_SAMPLES, self.man.cube_dim)
        times = np.linspace(0.0, self.t_final, 5) if self.cs.moving else np.zeros(1)
        pts = [np.asarray(self.ctrl.reference(np.linspace(0.0, self.t_final, 64)).p)]
        pts.append(q0[None])
        best: tuple[float, Array, Array] | None = None
        for i in range(self.cs.size):
            if self.rel_degree[i] != 2:  # speed: its "boundary" is in the velocity
                continue
            bp = np.concatenate([self._boundary_sample(i, float(t), U) for t in times])
            bp = bp[np.all(np.isfinite(bp), axis=-1)]
            if not len(bp):
                continue
            pts.append(bp)
            lo, hi = bp.min(axis=0), bp.max(axis=0)
            if self.cs.sign[i] > 0 and not self.cs.moving and np.all(hi > lo):
                mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
                corners = mid + 2.0 * half * np.array(
                    [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
                )
                if np.all(self.g_of_all(corners, 0.0)[:, i] < 0.0):  # bounded: outside beyond
                    vol = float(np.prod(hi - lo))
                    if best is None or vol < best[0]:
                        best = (vol, mid - 1.1 * half, mid + 1.1 * half)
        if best is not None:
            return best[1], best[2]
        allp = np.concatenate([p.reshape(-1, q0.shape[-1]) for p in pts])
        return allp.min(axis=0) - 1.0, allp.max(axis=0) + 1.0

    def _special_points(self, q0: Array) -> list[Array]:
        """The initial state, the reference at 0, the manifold's special points around every
        constraint's first singular point (a ball's centre), one boundary point of each
        constraint, and on a boxed manifold the box corners."""
        man = self.man
        pts: list[Array] = [np.asarray(q0, dtype=float)]
        pts.append(np.asarray(self.ctrl.reference_at(0.0).p, dtype=float))
        centres: list[Array] = []
        seen: set[int] = set()
        for comp, _shape, i in self.singular:
            if i in seen or comp.velocity_zero:
                continue
            seen.add(i)
            c = np.asarray(comp.sample(np.zeros((1, comp.cube_dim)), 0.0), dtype=float)[0]
            centres.append(c)
        ps = man.point_shape
        cs_arr = np.array(centres).reshape(-1, *ps)
        pts.extend(np.asarray(p, dtype=float) for p in manifold_entry(man).special_points(cs_arr))
        half = np.full((1, man.cube_dim), 0.5)
        for i in range(self.cs.size):
            if self.rel_degree[i] != 2:
                continue
            bp = self._boundary_sample(i, 0.0, half)
            if np.all(np.isfinite(bp)):
                pts.append(bp[0])
        if self.box is not None:
            pts.extend([self.box[0].copy(), self.box[1].copy()])
        return pts

    def _rows(self, q: Array, v: Array, t: Any) -> tuple[Array, Array, Array, Array]:
        """``g, h, phi0, phi1`` of every constraint (batched over the leading axes of q, v): one
        compiled call where the controller has its compiled rows, else numpy ``cbf_rows``."""
        man = self.man
        if self._compiled is None:
            return cbf_rows(man, self.cs, q, v, man.drift(q, v), man.input_matrix(q), t=t)
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        ps = man.point_shape
        lead = np.broadcast_shapes(q.shape[: q.ndim - len(ps)], v.shape[:-1])
        N = int(np.prod(lead, dtype=np.int64))
        Q = np.broadcast_to(q, (*lead, *ps)).reshape(N, *ps)
        V = np.broadcast_to(v, (*lead, v.shape[-1])).reshape(N, v.shape[-1])
        T = np.broadcast_to(np.asarray(t, dtype=float), lead).reshape(N)
        r = evaluate_batch(self.ctrl, T, Q, V)
        l = self.cs.size
        return (r.g.reshape(*lead, l), r.h.reshape(*lead, l),
                r.phi0.reshape(*lead, l, r.phi0.shape[-1]), r.phi1.reshape(*lead, l))  # fmt: skip

    def g_of_all(self, q: Array, t: Any = 0.0) -> Array:
        """``g_i`` for a batch of configurations ``(m, *point_shape) -> (m, l)``."""
        q = np.asarray(q, dtype=float)
        v = np.zeros((*q.shape[: q.ndim - len(self.man.point_shape)], self.v_zero.shape[0]))
        if not self.cs.size:
            return np.zeros((*v.shape[:-1], 0))
        return self._rows(q, v, t)[0]

    def g_of(self, q: Array, t: float = 0.0) -> Array:
        """``g_i(t, q)`` for every constraint, ``(l,)`` (at ``v = 0``: ``speed`` sees rest)."""
        if not self.cs.size:
            return np.zeros(0)
        return self._rows(q, self.v_zero, t)[0]

    def h_grad(self, q: Array, v: Array, t: float = 0.0) -> Array:
        """``dh_i/dv`` in the velocity coordinates, ``(l, 3)`` (tangent to the manifold).

        Central differences along the orthonormal tangent basis, with a step of 1e-3 (1 + |v|):
        exact up to rounding, because ``h_i`` is affine in v (relative degree 2) or quadratic
        (``speed``). For a relative-degree-2 shape this is the covector of ``dg_i``.
        """
        basis = np.asarray(self.man.tangent_basis(q), dtype=float)  # (dim, 3)
        eps = 1e-3 * (1.0 + float(np.linalg.norm(v)))
        vs = np.concatenate([v + eps * basis, v - eps * basis])  # (2 dim, 3)
        qs = np.broadcast_to(q, (len(vs), *q.shape))
        h = self._rows(qs, vs, t)[1]  # (2 dim, l)
        d = len(basis)
        slope = (h[:d] - h[d:]) / (2.0 * eps)  # (dim, l)
        return np.asarray(slope.T @ basis)

    def gh_of(self, q: Array, v: Array, t: float = 0.0) -> tuple[Array, Array, Array]:
        """``g``, ``h`` and ``dh/dv`` (rows ``(l, 3)``; ``dg`` for relative degree 2) at
        ``(t, q, v)``."""
        if not self.cs.size:
            return np.zeros(0), np.zeros(0), np.zeros((0, self.v_zero.shape[0]))
        g, h, _p0, _p1 = self._rows(q, v, t)
        return g, h, self.h_grad(q, v, t)

    def in_G(self, q: Array, margin: float = 0.0, t: float = 0.0) -> bool:
        """Every relative-degree-2 ``g_i(t, q) > margin`` (``speed`` has no configuration part)."""
        g = self.g_of(q, t)
        return bool(np.all(g[self.rel_degree == 2] > margin))

    def in_C(self, q: Array, v: Array, t: float = 0.0) -> bool:
        """``(t, q, v)`` in C: every ``g_i >= 0`` and ``h_i > 0``."""
        if not self.cs.size:
            return True
        g, h, _p0, _p1 = self._rows(q, v, t)
        return bool(np.all(g >= 0.0) and np.all(h > 0.0))

    def anchor_at(self, t: float, q0: Array | None = None) -> Array:
        """A configuration in G at time ``t`` (cached per t): the first of the initial state,
        the reference at t and the special points that is in G; the initial state if none is."""
        key = float(t)
        if key in self._anchors:
            return self._anchors[key]
        q0 = self.specials[0] if q0 is None else q0
        ref = np.asarray(self.ctrl.reference_at(key).p, dtype=float)
        anchor = next((p for p in (q0, ref, *self.specials) if self.in_G(p, _G_MARGIN, key)), q0)
        if len(self._anchors) < 4096:  # t is drawn: bound the cache
            self._anchors[key] = anchor
        return anchor

    def pull_into_G(self, q: Array, t: float = 0.0) -> Array:
        """``q`` itself if in G (at ``t``), else the last point of G on the geodesic from the
        anchor.

        The bisection keeps ``g > 1e-12`` (not 0): re-projecting the point onto the manifold
        moves g by ~1e-16 and must not push a boundary point out of C.
        """
        if self.in_G(q, _G_MARGIN, t):
            return q
        anchor = self.anchor_at(t)
        lo, hi = 0.0, 1.0
        for _ in range(_BISECT):
            mid = 0.5 * (lo + hi)
            if self.in_G(_geodesic(self.man, anchor, q, mid), _G_MARGIN, t):
                lo = mid
            else:
                hi = mid
        return _geodesic(self.man, anchor, q, lo)

    def _velocity_in_H(self, q: Array, t: float) -> Array | None:
        """A velocity with every ``h_i > 0`` at ``(t, q)``: 0 if it is one, else cyclic
        projections onto ``{h_i >= tau_i}`` of the rows affine in v; None if none is found."""
        v = self.v_zero.copy()
        _g, h, _p0, _p1 = self._rows(q, v, t)
        if np.all(h > 0.0):
            return v
        grad = self.h_grad(q, v, t)
        tau = 1e-6 * (1.0 + np.abs(h))
        for _ in range(_POCS_ITER):
            hv = h + grad @ v  # affine model; exact for relative degree 2
            bad = np.flatnonzero((hv < tau) & (self.rel_degree == 2))
            if not len(bad):
                break
            for i in bad:
                nn = float(dot(grad[i], grad[i]))
                if nn > 1e-24:
                    v = v + max(0.0, float(tau[i] - (h[i] + grad[i] @ v))) / nn * grad[i]
        v = np.asarray(self.man.tangent_project(q, v), dtype=float)
        if np.all(self._rows(q, v, t)[1] > 0.0):
            return v
        return None

    def shrink_into_H(self, q: Array, v: Array, t: float = 0.0) -> Array:
        """``v`` itself if every ``h_i > 0``, else the last point of H on the segment from a
        velocity in H to ``v`` (two grids of 64 points; ``v`` unchanged if H is empty at q)."""
        if not self.cs.size:
            return v
        h = self._rows(q, v, t)[1]
        if np.all(h > 0.0):
            return v
        base = self._velocity_in_H(q, t)
        if base is None:
            return v
        lo, hi = 0.0, 1.0
        for _ in range(2):
            s = np.linspace(lo, hi, _GRID + 1)
            vs = base + s[:, None] * (v - base)
            ok = np.all(self._rows(np.broadcast_to(q, (len(s), *q.shape)), vs, t)[1] > 0.0, -1)
            k = int(np.argmin(ok)) - 1 if not ok.all() else len(s) - 1  # last ok before a fail
            k = max(k, 0)
            lo, hi = float(s[k]), float(s[min(k + 1, len(s) - 1)])
        return np.asarray(base + 0.999 * lo * (v - base))

    def _bundle(self, q: Array, v: Array) -> tuple[Array, Array]:
        """Exactly on the tangent bundle (tiny rounding of constructions removed)."""
        qq, vv = self.man.project(q, v)
        return np.asarray(qq, dtype=float), np.asarray(vv, dtype=float)

    def _settle(self, q: Array, v: Array, t: float = 0.0) -> tuple[Array, Array]:
        """``(q, v)`` on the bundle and in C at ``t``: at the very boundary, rounding of the
        projection can make ``h_i`` (~1e-15) non-positive; then ``v`` is moved half-way, then all
        the way to a velocity of H, and only as a last resort the anchor is returned."""
        base = self._velocity_in_H(q, t)
        base = self.v_zero if base is None else base
        for s in (1.0, 0.5, 0.0):
            qq, vv = self._bundle(q, base + s * (v - base))
            if self.in_C(qq, vv, t):
                return qq, vv
        anchor = self.anchor_at(t)
        vb = self._velocity_in_H(anchor, t)
        return self._bundle(anchor, self.v_zero if vb is None else vb)

    # ------------------------------------------------------------------ basic strategies
    def points(self, special: bool = True) -> st.SearchStrategy[Array]:
        """Points of the manifold: the special points first, then cube-mapped ones."""
        man, box = self.man, self.box
        cube = unit_floats(man.cube_dim).map(lambda U: np.asarray(man.point_from_cube(U, box)))
        if not special:
            return cube
        return st.one_of(st.sampled_from(self.specials), cube)

    def tangents(self, q: Array, radius: float | None = None) -> st.SearchStrategy[Array]:
        """Velocities at ``q`` uniform in the tangent ball ``|v| <= radius`` (or zero)."""
        man = self.man
        r = self.speed if radius is None else float(radius)
        ball = unit_floats(man.dim).map(lambda U: np.asarray(man.tangent_from_cube(q, U, r)))
        return st.one_of(st.just(self.v_zero.copy()), ball)

    def rotations(self) -> st.SearchStrategy[Array]:
        """Rotation matrices (Haar from the cube) with the identity and pi-rotations first."""
        from ..manifolds.so3 import SO3, special_rotations

        so3 = SO3(np.eye(3))
        cube = unit_floats(3).map(lambda U: np.asarray(so3.point_from_cube(U)))
        return st.one_of(st.sampled_from(special_rotations()), cube)

    # ------------------------------------------------------------------ states
    def states(self) -> st.SearchStrategy[Case]:
        """Any state on the tangent bundle (not necessarily in C) at a time."""

        @st.composite
        def build(draw: Any) -> Case:
            q = draw(self.points())
            v = draw(self.tangents(q))
            q, v = self._bundle(q, v)
            return Case(draw(self.times()), q, v, label="any")

        return build()

    def safe_states(self) -> st.SearchStrategy[Case]:
        """States in C at their time (every ``g_i >= 0``, ``h_i > 0``), constructed."""

        @st.composite
        def build(draw: Any) -> Case:
            t = draw(self.times())
            q = self.pull_into_G(draw(self.points()), t)
            v = self.shrink_into_H(q, draw(self.tangents(q)), t)
            q, v = self._settle(q, v, t)
            return Case(t, q, v, label="in_C")

        return build()

    def _offset_along_dg(self, i: int, q: Array, t: float, off: float) -> Array:
        """``q`` moved by the signed geodesic distance ``off`` along ``dg_i`` (g grows for
        ``off > 0``); unchanged where ``dg_i = 0`` (on D) or for ``speed``."""
        if self.rel_degree[i] != 2 or off == 0.0:
            return q
        n = self.man.tangent_project(q, self.h_grad(q, self.v_zero, t)[i])
        nn = float(np.linalg.norm(n))
        if nn <= 1e-12:
            return q
        return np.asarray(self.man.retract(q, (off / nn) * n), dtype=float)

    def _h_to(self, i: int, q: Array, v: Array, t: float, tau: float) -> Array | None:
        """``v`` moved along ``dh_i/dv`` until ``h_i = tau`` (Newton; exact at once when h_i is
        affine in v); None if every try leaves C or finds no such ``v``.

        At a critical point of ``h_i`` in ``v`` (speed at rest: ``dh/dv = -2 v = 0``) Newton
        steps off it along a tangent direction; each of the directions ``+-`` the tangent
        basis is tried in turn until the result is in C (one of them may leave C through
        another constraint: a fast spin towards a keep-out cone)."""
        basis = np.asarray(self.man.tangent_basis(q))
        kicks = [basis[k] * sgn for k in range(basis.shape[0]) for sgn in (1.0, -1.0)]
        for kick in kicks:
            v2, nudged = v, False
            for _ in range(_NEWTON):
                h = self._rows(q, v2, t)[1][i]
                if abs(h - tau) <= 1e-3 * tau:
                    break
                n = np.asarray(self.man.tangent_project(q, self.h_grad(q, v2, t)[i]))
                nn = float(dot(n, n))
                if nn <= 1e-12:
                    if nudged:
                        break
                    # step off the critical point along the kick to h_i = tau by bisection
                    # (Newton from near a critical point overshoots far)
                    v2 = self._h_along(i, q, v2, kick, t, tau)
                    nudged = True
                    continue
                v2 = v2 + ((tau - h) / nn) * n
            if self.in_C(q, v2, t):
                return v2
            if not nudged:
                break  # no critical point: the other kicks would give the same v2
        return None

    def _h_along(self, i: int, q: Array, v: Array, d: Array, t: float, tau: float) -> Array:
        """``v + s d`` with ``h_i = tau`` (bisection on ``s >= 0``; ``v`` if ``h_i`` does not
        fall to ``tau`` along ``d`` within ``2^40`` times ``|d|``)."""
        h0 = self._rows(q, v, t)[1][i]
        if not h0 > tau:
            return v
        s = ray_crossing(lambda s: self._rows(q, v + s * d, t)[1][i] - tau, 1e-2, _BISECT)
        return v if s is None else v + s * d

    def boundary_states(self, index: int | None = None) -> st.SearchStrategy[Case]:
        """States in C within ~1e-3 of its boundary (``g_i ~ 0`` and/or ``h_i ~ 0``): from a
        constraint's ``boundary_points`` moved off along ``dg_i``; ``speed`` (relative degree
        1, its boundary is in the velocity) always by ``h_i``. ``index`` fixes the constraint
        (in the user's order); by default it is drawn."""
        man, cs = self.man, self.cs
        if not cs.size:
            return self.safe_states()

        @st.composite
        def build(draw: Any) -> Case:
            t = draw(self.times())
            i = draw(st.integers(0, cs.size - 1)) if index is None else int(index)
            U = draw(unit_floats(man.cube_dim))
            q = self._boundary_sample(i, t, U[None])[0]
            off = draw(st.floats(-1e-3, 1e-3))  # signed geodesic offset from the level set
            q = self._offset_along_dg(i, self._bundle(q, self.v_zero)[0], t, off)
            q = self.pull_into_G(self._bundle(q, self.v_zero)[0], t)
            v = draw(self.tangents(q))
            mode = "h" if self.rel_degree[i] != 2 else draw(st.sampled_from(["g", "h"]))
            v = self.shrink_into_H(q, v, t)
            if mode == "h":  # also put h_i on its boundary: move v along dh_i/dv
                tau = draw(st.floats(0.0, 1e-3)) + 1e-9
                v_h = self._h_to(i, q, v, t, tau)
                # None where h_i = tau is out of C along dh_i/dv (another row breaks first, e.g.
                # a keep-out's h at the speed limit): that is no boundary state, so draw
                # another rather than label an interior state "boundary_h"
                assume(v_h is not None)
                v = v_h
            q, v = self._settle(q, v, t)
            return Case(t, q, v, label=f"boundary_{mode}[{cs.names[i]}]")

        return build()

    def singular_states(self) -> st.SearchStrategy[Case]:
        """States on or within 1e-3 of D: a component of a constraint's ``D_CBF`` (its
        ``sample`` at the drawn t), or ``psi0 = 0`` (D_CLF).

        They are not necessarily in C (a keep-outside centre is not); use :meth:`in_C`.
        """
        man, cs = self.man, self.cs
        comps = self.singular

        @st.composite
        def build(draw: Any) -> Case:
            t = draw(self.times())
            which = draw(st.integers(-1, len(comps) - 1)) if comps else -1
            r = draw(st.one_of(st.just(0.0), st.floats(0.0, 1e-3)))
            if which >= 0:
                comp, _shape, i = comps[which]
                U = draw(unit_floats(comp.cube_dim)) if comp.cube_dim else np.zeros(0)
                if comp.velocity_zero:  # D in the velocity (speed: v = 0), any configuration
                    q = draw(self.points())
                    dv = man.tangent_from_cube(q, draw(unit_floats(man.dim)), 1.0)
                    n = float(np.linalg.norm(dv))
                    v = r * dv / n if n > 0 else self.v_zero.copy()
                else:
                    p = np.asarray(comp.sample(U[None, :], t), dtype=float)[0]
                    q = p
                    if r > 0.0:
                        dq = man.tangent_from_cube(p, draw(unit_floats(man.dim)), 1.0)
                        n = float(np.linalg.norm(dq))
                        if n > 0:
                            q = np.asarray(man.retract(p, r * dq / n))
                    v = draw(self.tangents(q))
                label = f"near_D[{cs.names[i]}:{comp.label}]"
            else:  # D_CLF: e_v = -eps M^-1 e_q, i.e. psi0 = 0
                q = draw(self.points())
                ref = self.ctrl.reference_at(float(t))
                e_q = man.error(q, ref.p)
                v = man.transport(q, ref.p, ref.xi) - self.ctrl.clf.eps * matvec(man.M_inv, e_q)
                v = man.tangent_project(q, v) + r * man.tangent_basis(q)[0]
                label = "near_D[clf]"
            q, v = self._bundle(q, np.asarray(v, dtype=float))
            return Case(t, q, v, label=label)

        return build()

    def mixed_states(self, *, in_C: bool = False) -> st.SearchStrategy[Case]:
        """A mixture of the state strategies (only C-states with ``in_C=True``)."""
        parts = [self.safe_states(), self.boundary_states()]
        if not in_C:
            parts += [self.singular_states(), self.states()]
        return st.one_of(*parts)

    def unreached(self, max_examples: int = 50) -> list[str]:
        """Names of the constraints :meth:`boundary_states` did not reach: no drawn state near
        that constraint (``boundary_states(i)``, hypothesis ``find`` with ``max_examples`` per
        constraint, derandomised) has its ``g`` or ``h`` within 2e-3 (1 + |v|) of 0."""
        from hypothesis import HealthCheck, Phase, find, settings
        from hypothesis.errors import NoSuchExample

        cfg = settings(
            max_examples=max_examples,
            deadline=None,
            derandomize=True,
            database=None,
            suppress_health_check=list(HealthCheck),
            # only whether a state is found matters: hypothesis' explain phase (about 85 % of
            # the time here) reports which parts of a failing case matter, for nobody
            phases=[p for p in Phase if p.name != "explain"],
        )
        out = []
        for i, name in enumerate(self.cs.names):

            def near(c: Case, i: int = i, name: str = name) -> bool:
                if not c.label.endswith(f"[{name}]"):
                    return False
                g, h, _dh = self.gh_of(c.q, c.v, c.t)
                return bool(min(abs(g[i]), h[i]) <= 2e-3 * (1.0 + np.linalg.norm(c.v)))

            try:
                find(self.boundary_states(i), near, settings=cfg)
            except NoSuchExample:
                out.append(name)
        return out
