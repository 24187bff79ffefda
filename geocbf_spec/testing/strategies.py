"""Hypothesis strategies built from a spec: points, tangent vectors, states in / near C and near D.

Every random choice is a float drawn by hypothesis in ``[0, 1)`` and mapped through the
manifold's measure-preserving primitives (``point_from_cube``, ``tangent_from_cube``,
``critical_points``): there is no hidden RNG, so hypothesis replays and *shrinks* every case
(towards the first special point, the zero velocity, ``t = 0``, zero perturbations).

States in C are *constructed*, not filtered: a configuration is pulled into
``G = {every g_i > 0}`` by bisection along the geodesic from an anchor known to be in G (the
spec's initial state), and a velocity into ``{every h_i > 0}`` by shrinking it (``h_i`` is affine
in v and ``h_i(q, 0) = gamma_i g_i > 0``). Boundary states put ``q`` within ~1e-3 of a
constraint's level set (explicitly: the level set of ``Psi(., q_i) = b_i`` is the geodesic sphere
of radius ``theta_i`` about ``q_i``) and/or set ``h_i`` to a tiny positive value by moving ``v``
along ``dg_i``. States near D start from ``critical_points`` of a constraint centre (R3 the
centre, S2 the centre and antipode, SO3 the centre and the pi-sheet) or from the CLF singular
set ``{psi0 = 0}`` = ``{v = T v_d - eps M^-1 e_q}``, and move off by a distance in ``[0, 1e-3]``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import strategies as st

from ..controller import Controller
from ..manifolds import entry as manifold_entry
from ..manifolds.base import Array, Manifold, dot, matvec
from ..rows import cbf_rows
from .harness import Case

__all__ = ["SpecStrategies", "unit_floats"]

_BISECT = 48  # bisection steps: the boundary is found to 2^-48 of the path length
_G_MARGIN = 1e-12  # g kept by the bisection (robust to re-projection rounding)


def unit_floats(n: int) -> st.SearchStrategy[Array]:
    """``n`` floats in ``[0, 1)`` as an array (shrinks towards zeros)."""
    return st.lists(
        st.floats(0.0, 1.0, exclude_max=True, allow_nan=False), min_size=n, max_size=n
    ).map(lambda xs: np.asarray(xs, dtype=float))


def _geodesic(man: Manifold, q0: Array, q1: Array, s: float) -> Array:
    """The point at fraction ``s`` of a shortest path from ``q0`` to ``q1``."""
    return manifold_entry(man).geodesic(man, q0, q1, s)


def _level_radius(man: Manifold, b: float) -> float:
    """Geodesic radius ``theta`` of ``{Psi(., p) = b}`` (R3 ``sqrt(2b)``, S2/SO3 ``acos(1-b)``)."""
    return manifold_entry(man).level_radius(b)


class SpecStrategies:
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
        ver = getattr(spec, "verification", None)
        self.speed = float(getattr(ver, "velocity_bound", 3.0))
        self.t_final = float(getattr(getattr(spec, "simulation", None), "t_final", 10.0))
        if ctrl.bounds is not None:
            self.u_box = (np.asarray(ctrl.bounds[0]), np.asarray(ctrl.bounds[1]))
        else:
            ub = float(getattr(ver, "input_bound", 50.0))
            self.u_box = (np.full(3, -ub), np.full(3, ub))
        init = getattr(spec, "initial", None)
        if init is not None:
            q0 = np.asarray(init.q, dtype=float)
        else:
            q0 = np.asarray(ctrl.reference_at(0.0).p, dtype=float)
        self.box = self._position_box(spec)
        self.specials = self._special_points(q0)
        anchors = [q0, *self.specials] if self.in_G(q0) else list(self.specials)
        good = [p for p in anchors if self.in_G(p, _G_MARGIN)]
        self.anchor = good[0] if good else q0

    # ------------------------------------------------------------------ geometry helpers
    def _position_box(self, spec: Any) -> tuple[Array, Array] | None:
        if manifold_entry(self.man).compact:
            return None
        pb = getattr(getattr(spec, "verification", None), "position_bounds", None)
        if pb is not None:
            return np.asarray(pb.lower, dtype=float), np.asarray(pb.upper, dtype=float)
        cs = self.cs
        inside = [i for i in range(cs.size) if cs.sign[i] > 0]
        if inside:  # the smallest keep-inside ball bounds q
            i = min(inside, key=lambda k: cs.b[k])
            r = np.sqrt(2.0 * cs.b[i])
            return cs.centers[i] - r, cs.centers[i] + r
        ts = np.linspace(0.0, self.t_final, 64)
        pts = [np.asarray(self.ctrl.reference(ts).p).reshape(-1, 3)]
        if cs.size:
            pts.append(cs.centers.reshape(-1, 3) + np.sqrt(2 * cs.b)[:, None])
            pts.append(cs.centers.reshape(-1, 3) - np.sqrt(2 * cs.b)[:, None])
        allp = np.concatenate(pts)
        return allp.min(axis=0) - 1.0, allp.max(axis=0) + 1.0

    def _special_points(self, q0: Array) -> list[Array]:
        man, cs = self.man, self.cs
        pts: list[Array] = [np.asarray(q0, dtype=float)]
        p_ref = np.asarray(self.ctrl.reference_at(0.0).p, dtype=float)
        pts.append(p_ref)
        pts.extend(manifold_entry(man).special_points(cs.centers))
        if self.box is not None:
            pts.extend([self.box[0].copy(), self.box[1].copy()])
        return pts

    def g_of(self, q: Array) -> Array:
        """``g_i(q)`` for every constraint, ``(l,)``."""
        if not self.cs.size:
            return np.zeros(0)
        z = np.zeros(3)
        g, _h, _p0, _p1 = cbf_rows(self.man, self.cs, q, z, z, self.man.input_matrix(q))
        return g

    def gh_of(self, q: Array, v: Array) -> tuple[Array, Array, Array]:
        """``g``, ``h`` and ``dg`` (rows of the differentials, ``(l, 3)``) at ``(q, v)``."""
        man, cs = self.man, self.cs
        if not cs.size:
            return np.zeros(0), np.zeros(0), np.zeros((0, 3))
        nd = len(man.point_shape)
        e = man.error(np.expand_dims(q, axis=-1 - nd), cs.centers)
        dg = -cs.sign[:, None] * e
        g = self.g_of(q)
        return g, cs.gamma * g + dot(dg, v), dg

    def in_G(self, q: Array, margin: float = 0.0) -> bool:
        """Every ``g_i(q) > margin``."""
        return bool(np.all(self.g_of(q) > margin))

    def in_C(self, q: Array, v: Array) -> bool:
        """``(q, v)`` in C: every ``g_i >= 0`` and ``h_i > 0``."""
        g, h, _ = self.gh_of(q, v)
        return bool(np.all(g >= 0.0) and np.all(h > 0.0))

    def pull_into_G(self, q: Array) -> Array:
        """``q`` itself if in G, else the last point of G on the geodesic from the anchor.

        The bisection keeps ``g > 1e-12`` (not 0): re-projecting the point onto the manifold
        moves g by ~1e-16 and must not push a boundary point out of C.
        """
        if self.in_G(q, _G_MARGIN):
            return q
        lo, hi = 0.0, 1.0
        for _ in range(_BISECT):
            mid = 0.5 * (lo + hi)
            if self.in_G(_geodesic(self.man, self.anchor, q, mid), _G_MARGIN):
                lo = mid
            else:
                hi = mid
        return _geodesic(self.man, self.anchor, q, lo)

    def shrink_into_H(self, q: Array, v: Array) -> Array:
        """``v`` scaled by the largest ``s in [0, 1]`` (times 0.999) keeping every ``h_i > 0``."""
        g, h, dg = self.gh_of(q, v)
        if np.all(h > 0.0):
            return v
        a = self.cs.gamma * g
        slope = dot(dg, v)
        with np.errstate(divide="ignore", invalid="ignore"):
            lim = np.where(slope < 0.0, a / -slope, np.inf)
        s = float(np.clip(0.999 * np.min(lim), 0.0, 1.0))
        return s * v

    def _bundle(self, q: Array, v: Array) -> tuple[Array, Array]:
        """Exactly on the tangent bundle (tiny rounding of constructions removed)."""
        qq, vv = self.man.project(q, v)
        return np.asarray(qq, dtype=float), np.asarray(vv, dtype=float)

    def _settle(self, q: Array, v: Array) -> tuple[Array, Array]:
        """``(q, v)`` on the bundle and in C: at the very boundary, rounding of the projection
        can make ``h_i`` (~1e-15) non-positive; then ``v`` is halved, then zeroed (``h_i =
        gamma_i g_i > 0``), and only as a last resort the anchor at rest is returned."""
        for s in (1.0, 0.5, 0.0):
            qq, vv = self._bundle(q, s * v)
            if self.in_C(qq, vv):
                return qq, vv
        return self._bundle(self.anchor, np.zeros(3))

    # ------------------------------------------------------------------ basic strategies
    def times(self) -> st.SearchStrategy[float]:
        """Times along the reference in ``[0, t_final]`` (shrinks to 0; includes the end)."""
        return st.one_of(
            st.sampled_from([0.0, self.t_final]),
            st.floats(0.0, self.t_final, allow_nan=False),
        )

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
        return st.one_of(st.just(np.zeros(3)), ball)

    def inputs(self) -> st.SearchStrategy[Array]:
        """Inputs ``u`` in the spec's input box (bounds, or ``|u_j| <= input_bound``)."""
        lo, hi = self.u_box
        return st.tuples(*(st.floats(float(lo[j]), float(hi[j])) for j in range(3))).map(
            lambda x: np.asarray(x, dtype=float)
        )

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
        """States in C (every ``g_i >= 0``, ``h_i > 0``), constructed (no filtering)."""

        @st.composite
        def build(draw: Any) -> Case:
            q = self.pull_into_G(draw(self.points()))
            v = self.shrink_into_H(q, draw(self.tangents(q)))
            q, v = self._settle(q, v)
            return Case(draw(self.times()), q, v, label="in_C")

        return build()

    def boundary_states(self) -> st.SearchStrategy[Case]:
        """States in C within ~1e-3 of its boundary (``g_i ~ 0`` and/or ``h_i ~ 0``)."""
        man, cs = self.man, self.cs
        if not cs.size:
            return self.safe_states()

        @st.composite
        def build(draw: Any) -> Case:
            i = draw(st.integers(0, cs.size - 1))
            c = cs.centers[i]
            theta = _level_radius(man, float(cs.b[i]))
            off = draw(st.floats(-1e-3, 1e-3))  # signed radial offset from the level set
            U = draw(unit_floats(man.dim))
            dirn = man.tangent_from_cube(c, np.concatenate([[1.0 - 1e-12], U[1:]]), 1.0)
            dirn = dirn / max(float(np.linalg.norm(dirn)), 1e-300)
            q = np.asarray(man.retract(c, max(theta + off, 0.0) * dirn), dtype=float)
            q = self.pull_into_G(self._bundle(q, np.zeros(3))[0])
            v = draw(self.tangents(q))
            mode = draw(st.sampled_from(["g", "h"]))
            if mode == "h":  # also put h_i on its boundary: move v along dg_i
                _g, h, dg = self.gh_of(q, v)
                n = man.tangent_project(q, dg[i])
                nn = float(dot(n, n))
                if nn > 1e-12:
                    tau = draw(st.floats(0.0, 1e-3)) + 1e-9
                    v2 = v + ((tau - h[i]) / nn) * n
                    if self.in_C(q, v2):
                        v = v2
            q, v = self._settle(q, self.shrink_into_H(q, v))
            return Case(draw(self.times()), q, v, label=f"boundary_{mode}[{cs.names[i]}]")

        return build()

    def singular_states(self) -> st.SearchStrategy[Case]:
        """States on or within 1e-3 of D (constraint critical points, or ``psi0 = 0``).

        They are not necessarily in C (a keep-outside centre is not); use :meth:`in_C`.
        """
        man, cs = self.man, self.cs

        @st.composite
        def build(draw: Any) -> Case:
            t = draw(self.times())
            which = draw(st.integers(-1, cs.size - 1)) if cs.size else -1
            r = draw(st.one_of(st.just(0.0), st.floats(0.0, 1e-3)))
            if which >= 0:
                U = draw(unit_floats(3))
                p = np.asarray(man.critical_points(cs.centers[which], U[None, :])[0])
                q = p
                if r > 0.0:
                    dq = man.tangent_from_cube(p, draw(unit_floats(man.dim)), 1.0)
                    n = float(np.linalg.norm(dq))
                    if n > 0:
                        q = np.asarray(man.retract(p, r * dq / n))
                v = draw(self.tangents(q))
                label = f"near_D[{cs.names[which]}]"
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
