"""Spec-driven property tests of a product system (issue 14 item 3, MATH.md section 9).

:class:`ProductHarness` is the :class:`~geocbf_spec.testing.harness.SpecHarness` of a
:class:`~geocbf_spec.spec.product.ProductSpec` (``SpecHarness.from_path`` returns one for a
product file), with :class:`ProductStrategies` for its states and :data:`PRODUCT_PROPERTIES`
for its properties. The pytest plugin and ``geocbf testgen`` use them for product specs.

States are drawn per body and stacked (:meth:`ProductManifold.point_from_cube
<geocbf_spec.manifolds.product.ProductManifold.point_from_cube>`: Haar on SO3 parts, area on
S2, the free positions in the box of :func:`geocbf_spec.verify.product.position_box`;
velocities uniform in each body's tangent ball), so ``Case.q`` is the stacked ``(P,)``
configuration and ``Case.v`` the stacked ``(n,)`` velocity: ``replay(...)`` takes them as
printed. Nothing here branches on a manifold's or a shape's name.

The properties are the generic ones of :mod:`geocbf_spec.testing.properties` that hold on any
manifold (finite differences of V, g and h along the product flow; the closed loop on the
manifold; KKT optimality; CBF rows at optimal steps; forward invariance along closed loops) and
:func:`qp_feasibility` (the hard rows are feasible in the input box at sampled states of C,
Prop. 2 (iii)). The single-body metamorphic properties (rotations, level scaling, redundant
constraints) need the manifold registry's symmetry data, which products do not have.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import strategies as st

from ..manifolds.base import Array
from . import properties as P
from .harness import Case, SpecHarness
from .strategies import CaseStrategies, ray_crossing, unit_floats

__all__ = ["PRODUCT_PROPERTIES", "ProductHarness", "ProductStrategies", "qp_feasibility"]

PRODUCT_SPEED = 3.0
"""Radius of each body's tangent ball of the drawn velocities (verify's default
``verification.velocity_bound``)."""

PRODUCT_INPUT_BOUND = 50.0
"""``|u_j|`` of the drawn inputs when the controller has no input bounds (verify's default)."""

IN_C_TRIES = 12
"""Halvings that shrink a drawn velocity until the state is in C."""

BISECT_STEPS = 60
"""Doublings and bisection steps that put a velocity on a relative-degree-1 boundary."""


class ProductStrategies(CaseStrategies):
    """Hypothesis strategies of the states of a product (per body, stacked); times, inputs and
    drawn parameters are the single body's (:class:`~.strategies.CaseStrategies`).

    Parameters
    ----------
    harness
        The :class:`ProductHarness` (its controller, initial state and spec).
    """

    def __init__(self, harness: ProductHarness) -> None:
        from ..tolerances import PRODUCT_VERIFY_PAD
        from ..verify.product import position_box

        ctrl = harness.ctrl
        self.ctrl = ctrl
        self.man = ctrl.manifold
        self.cs = ctrl.constraints
        self.q0, self.v0 = harness.q0, harness.v0
        self.t_final = float(harness.spec.simulation.t_final)
        self.speed = PRODUCT_SPEED
        self.box = position_box(ctrl, self.q0, PRODUCT_VERIFY_PAD)
        n = self.man.input_dim
        if ctrl.bounds is not None:
            self.u_box = (np.asarray(ctrl.bounds[0]), np.asarray(ctrl.bounds[1]))
        else:
            self.u_box = (np.full(n, -PRODUCT_INPUT_BOUND), np.full(n, PRODUCT_INPUT_BOUND))
        # (block shape, index in the block) of every constraint, in the user's order
        members = [
            (blk.shape, j, int(i)) for blk in self.cs.blocks for j, i in enumerate(blk.index)
        ]
        self.members = [(s, j) for s, j, _ in sorted(members, key=lambda m: m[2])]

    # ------------------------------------------------------------------ helpers
    def in_C(self, q: Array, v: Array, t: float) -> bool:
        """Every ``g_i >= 0`` and ``h_i >= 0`` at ``(t, q, v)``."""
        if not self.cs.size:
            return True
        r = self.ctrl.evaluate(t, q, v)
        return bool(np.all(r.g >= 0) and np.all(r.h >= 0))

    def _into_C(self, q: Array, v: Array, t: float) -> Array | None:
        """``v`` scaled by the largest ``s = 2^-k`` that puts ``(q, s v)`` in C (``v = 0`` is in
        C where every ``g_i >= 0``: then ``h_i = gamma_i g_i``), or None (q is not in G)."""
        s = 1.0
        for _ in range(IN_C_TRIES):
            if self.in_C(q, s * v, t):
                return s * v
            s *= 0.5
        zero = np.zeros_like(v)
        return zero if self.in_C(q, zero, t) else None

    # ------------------------------------------------------------------ strategies
    def states(self) -> st.SearchStrategy[Case]:
        """Any state of the product (per body on its manifold, stacked) at a time."""
        man = self.man

        @st.composite
        def build(draw: Any) -> Case:
            U = draw(unit_floats(man.cube_dim + man.dim))
            q = np.asarray(man.point_from_cube(U[: man.cube_dim], self.box), dtype=float)
            v = np.asarray(man.tangent_from_cube(q, U[man.cube_dim :], self.speed), dtype=float)
            return Case(draw(self.times()), q, v, label="any")

        return build()

    def safe_states(self) -> st.SearchStrategy[Case]:
        """States in C: a drawn configuration in G (every ``g_i >= 0``) with its drawn velocity
        shrunk into C (:meth:`_into_C`), or the spec's initial state nudged along a drawn
        tangent direction. Draws that stay out of C are rejected."""
        man = self.man

        @st.composite
        def build(draw: Any) -> Case:
            t = draw(self.times())
            U = draw(unit_floats(man.cube_dim + man.dim))
            if draw(st.booleans()):
                q = np.asarray(man.point_from_cube(U[: man.cube_dim], self.box), dtype=float)
                label = "in_C"
            else:
                step = draw(st.floats(0.0, 0.05))
                d = man.tangent_from_cube(self.q0, U[man.cube_dim :], 1.0)
                q = np.asarray(man.retract(self.q0, step * d), dtype=float)
                label = "in_C_near_initial"
            v = np.asarray(man.tangent_from_cube(q, U[man.cube_dim :], self.speed), dtype=float)
            v2 = self._into_C(q, v, t)
            if v2 is None:
                from hypothesis import reject

                reject()
            return Case(t, q, np.asarray(v2), label=label)

        return build()

    def _to_velocity_boundary(self, i: int, q: Array, d: Array, t: float) -> Array | None:
        """``s d`` with ``h_i(q, s d) = 0`` (to bisection accuracy, from the C side): the
        boundary of a relative-degree-1 constraint (``speed``) lies in the velocities. None
        when ``h_i`` does not change sign along ``d``."""

        def h(s: float) -> float:
            return float(self.ctrl.evaluate(t, q, s * d).h[i])

        if not h(0.0) > 0.0:
            return None
        s = ray_crossing(h, 1.0, BISECT_STEPS)
        return None if s is None else s * d

    def boundary_state(self, i: int, t: float, U: Array) -> tuple[Array, Array] | None:
        """A state on the boundary of constraint ``i`` at ``t`` from cube coordinates ``U``
        (``cube_dim + dim``), or None when it is not in C: the shape's ``boundary_points`` on
        the product at rest (``g_i = 0``, ``h_i = 0``); for a relative-degree-1 shape
        (``speed``) the velocity along the drawn direction where ``h_i = 0``
        (:meth:`_to_velocity_boundary`)."""
        man = self.man
        shape, j = self.members[i]
        q = np.asarray(shape.boundary_points(man, t, j, U[None, : man.cube_dim])[0], float)
        v: Array | None = np.zeros(man.input_dim)
        if shape.relative_degree == 1:
            d = np.asarray(man.tangent_from_cube(q, U[man.cube_dim :], 1.0), dtype=float)
            v = self._to_velocity_boundary(i, q, d, t)
        if v is None or not self.in_C(q, v, t):
            return None
        return q, v

    def boundary_states(self, index: int | None = None) -> st.SearchStrategy[Case]:
        """States on the boundary of one constraint (``index``, or a drawn one; see
        :meth:`boundary_state`); draws that are not in C are rejected."""
        man = self.man

        @st.composite
        def build(draw: Any) -> Case:
            from hypothesis import reject

            if not self.members:
                reject()
            i = draw(st.integers(0, len(self.members) - 1)) if index is None else int(index)
            t = draw(self.times())
            got = self.boundary_state(i, t, draw(unit_floats(man.cube_dim + man.dim)))
            if got is None:
                reject()
            assert got is not None
            return Case(t, got[0], got[1], label=f"boundary[{self.cs.names[i]}]")

        return build()

    def mixed_states(self, *, in_C: bool = False) -> st.SearchStrategy[Case]:
        """States in C, on a constraint's boundary and (without ``in_C``) anywhere."""
        parts = [self.safe_states()]
        if self.members:
            parts.append(self.boundary_states())
        if not in_C:
            parts.append(self.states())
        return st.one_of(*parts)

    def unreached(self, max_examples: int = 50) -> list[str]:
        """Names of the constraints whose boundary :meth:`boundary_state` does not reach: none
        of ``max_examples`` deterministic draws (Roberts' R-sequence, any dimension; ``t = 0``)
        gives a state in C with ``h_i`` and ``|g_i|`` within ``1e-6`` of 0."""
        from ..verify.sampling import r_sequence_alpha

        man = self.man
        d = man.cube_dim + man.dim
        U = np.mod(0.5 + np.outer(np.arange(max_examples, dtype=float), r_sequence_alpha(d)), 1.0)
        out = []
        for i, name in enumerate(self.cs.names):
            for u in U:
                got = self.boundary_state(i, 0.0, u)
                if got is not None:
                    r = self.ctrl.evaluate(0.0, *got)
                    if abs(float(r.g[i])) <= 1e-6 and abs(float(r.h[i])) <= 1e-6:
                        break
            else:
                out.append(name)
        return out


class ProductHarness(SpecHarness):
    """The :class:`SpecHarness` of a product spec: the controller of
    :func:`geocbf_spec.products.build_product`, the initial state, :class:`ProductStrategies`
    and :data:`PRODUCT_PROPERTIES`.

    Parameters
    ----------
    spec
        A validated :class:`~geocbf_spec.spec.product.ProductSpec`.
    ctrl
        The controller under test (built from ``spec`` when omitted; a test double here).
    source
        Where the spec came from (a file path), for replay messages.
    """

    def __init__(self, spec: Any = None, ctrl: Any = None, source: Any = None) -> None:
        from ..products import build_product

        if spec is None:
            raise ValueError("ProductHarness: give a product spec")
        built, q0, v0 = build_product(spec)
        self.spec = spec
        self.ctrl = built if ctrl is None else ctrl
        self.q0, self.v0 = q0, v0
        self.source = None if source is None else str(source)
        self._variants = {}
        self._strategies = None

    @property
    def properties(self) -> dict[str, P.Property]:
        """The properties of a product (:data:`PRODUCT_PROPERTIES`)."""
        return PRODUCT_PROPERTIES

    @property
    def strategies(self) -> Any:
        """The :class:`ProductStrategies` of this spec (cached)."""
        if self._strategies is None:
            self._strategies = ProductStrategies(self)
        return self._strategies


def qp_feasibility(H: SpecHarness, case: Case, tol: P.Tol = P.TOL) -> str | None:
    """At a state of C the hard CBF rows are feasible in the input box (Prop. 2 (iii)).

    Some input ``u`` with ``lower <= u <= upper`` satisfies every row ``phi0_i.u + phi1_i +
    mu_i h_i^3 >= 0``: decided by the QP layer's exact LP test
    (:func:`geocbf_spec.compiler.feasibility.hard_rows_feasibility`) on the rows of
    ``ctrl.evaluate``. What ``geocbf verify`` samples, as a property: a failure is a state of C
    where the QP has no solution. States outside C are not applicable.
    """
    from ..compiler.feasibility import hard_rows_feasibility

    ctrl = H.ctrl
    cs = ctrl.constraints
    if not cs.size:
        return "no constraints: no hard rows"
    r = ctrl.evaluate(case.t, case.q, case.v)
    if not (np.all(r.g >= 0) and np.all(r.h >= 0)):
        return "state not in C"
    ok, detail = hard_rows_feasibility(
        r.phi0, r.phi1 + cs.mu * r.h**3, ctrl.bounds, input_dim=ctrl.manifold.input_dim
    )
    if ok is False:
        raise H.fail(
            "qp_feasibility",
            case,
            f"no input in the box satisfies every hard CBF row at this state of C ({detail})",
        )
    return None if ok else f"undecided ({detail})"


PRODUCT_PROPERTIES: dict[str, P.Property] = {
    p.name: p
    for p in (
        P.Property("row_consistency", P.row_consistency, P.PROPERTIES["row_consistency"].strategy),
        P.Property(
            "manifold_invariants",
            P.manifold_invariants,
            P.PROPERTIES["manifold_invariants"].strategy,
            cost=4.0,
        ),
        P.Property("qp_optimality", P.qp_optimality, P.PROPERTIES["qp_optimality"].strategy),
        P.Property(
            "cbf_rows_satisfied", P.cbf_rows_satisfied, P.PROPERTIES["cbf_rows_satisfied"].strategy
        ),
        P.Property("qp_feasibility", qp_feasibility, P.PROPERTIES["forward_invariance"].strategy),
        P.Property(
            "forward_invariance",
            P.forward_invariance,
            P.PROPERTIES["forward_invariance"].strategy,
            cost=4.0,
        ),
    )
}
"""The properties of a product spec, by name: the generic ones of
:data:`~geocbf_spec.testing.properties.PROPERTIES` (with their strategies, which draw from the
harness' :class:`ProductStrategies`) and :func:`qp_feasibility`."""
