"""Verification of a product system (issue 14, MATH.md sections 6 and 9).

``geocbf verify`` hands a :class:`~geocbf_spec.spec.product.ProductSpec` to
:func:`product_verify_command`, which runs :func:`verify_product_spec`:

* **feasibility** (Prop. 2 (iii)): :func:`sample_feasibility` -- states sampled on the product
  (each body uniformly: Haar on SO3, area on S2, a box on R3; velocities uniform in each body's
  tangent ball of ``velocity_bound``), those in the extended safe set (every ``g_i >= 0`` and
  ``h_i >= 0``) kept, and the exact margin of the hard rows over the input box
  (:func:`geocbf_spec.verify.margin.box_margin`, any input dimension) computed for each. A
  negative margin is a counterexample (no input in the box satisfies every hard row there),
  re-checked by HiGHS and the QP. Feasibility is a property of the state alone for fixed
  constraints (MATH.md 6), so ``t = 0``; moving constraints are sampled over ``[0, t_final]``.
* **singular set D** (Prop. 2 (ii)): :func:`singular_set_check`, per constraint.
* **Lipschitz** (Remark 5): :func:`lipschitz_check`, sampled pairs and closed loops.
* **initial state** (Prop. 2 (i)).

The numerical context is :class:`ProductVerifyContext`, the single-body
:class:`~geocbf_spec.verify.context.VerifyContext` built from the product controller: rows,
margins and the re-check (:func:`geocbf_spec.verify.evidence.recheck_state`) are the
single-body code, and so are the Lipschitz audit with its closed loops
(:func:`.lipschitz.lipschitz_audit`), the states on a component of D
(:func:`.singular_set.states_on_component`, given the entries a one-body block owns:
:func:`owned_slices`) and the falsification search with its distinct minima
(:mod:`.falsification`). What is here is what a product adds: the per-body sampling box, the
per-body state JSON, one-body lifts of D and the report's per-constraint form.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import UsageError
from ..manifolds.product import ProductManifold
from ..rows import evaluate_rows
from ..shapes.product import OnBody
from ..textsafe import for_terminal
from ..tolerances import DEFAULT, Tolerances
from .context import VerifyContext
from .draws import draw_in_c, rseq
from .evidence import FAIL, INCONCLUSIVE, PASS, binding_names, json_num, recheck_state
from .falsification import distinct_minima, run_search, search_results
from .limits import LISTED_CONSTRAINTS, PRODUCT_D_STREAMS, PRODUCT_FALSIFY_STARTS
from .lipschitz import lipschitz_audit
from .margin import box_margin, check_margin_size, scaled_rows
from .sampling import Domain
from .singular_set import on_d_figures, states_on_component

Array = NDArray[Any]
"""Any numpy array (float, bool or integer)."""

__all__ = [
    "ProductDomain",
    "ProductFeasibility",
    "ProductVerifyContext",
    "lipschitz_check",
    "on_d_states",
    "owned_slices",
    "position_box",
    "product_verify_command",
    "sample_feasibility",
    "singular_set_check",
    "verify_product_spec",
]


@dataclass(frozen=True)
class ProductFeasibility:
    """The result of :func:`sample_feasibility`.

    Attributes
    ----------
    drawn
        States sampled.
    samples
        States in the extended safe set that were checked.
    infeasible
        Checked states with a negative margin.
    min_margin
        The smallest margin (input units; ``inf`` when nothing was checked).
    counterexamples
        Up to ``keep`` of the worst states: ``{"t", "q", "v", "margin"}`` with ``q``, ``v``
        mappings body -> its part (stacked per body as :meth:`ProductManifold.split`).
    """

    drawn: int
    samples: int
    infeasible: int
    min_margin: float
    counterexamples: list[dict[str, Any]] = field(default_factory=list)
    checked: tuple[Array, Array, Array, Array] | None = None
    """With ``keep_checked``: ``(q, v, t, margin)`` of every checked state (for the plots)."""


def sample_feasibility(
    ctrl: Any,
    samples: int,
    *,
    velocity_bound: float,
    position_box: tuple[Any, Any] | None = None,
    input_bound: float | None = None,
    t_final: float = 0.0,
    seed: int = 0,
    keep: int = 5,
    degenerate: float = DEFAULT.degenerate_row,
    keep_checked: bool = False,
) -> ProductFeasibility:
    """Sample ``samples`` states of ``ctrl``'s product and check the hard rows' feasibility.

    Parameters
    ----------
    ctrl
        A :class:`~geocbf_spec.controller.Controller` on a product manifold.
    samples
        Number of states drawn (those outside the extended safe set are dropped).
    velocity_bound
        Radius of each body's tangent ball.
    position_box
        ``(lower, upper)`` 3-vectors for the unbounded bodies (R3, SE3 positions); required
        when the product has one.
    input_bound
        ``|u_j| <= input_bound`` when the controller has no input bounds.
    t_final
        Moving constraints: ``t`` is sampled in ``[0, t_final]``.
    seed, keep, degenerate
        Random seed, counterexamples kept, and the row norm below which a row is a point of D.
    keep_checked
        Also return every checked state with its margin (:attr:`ProductFeasibility.checked`).
    """
    man = ctrl.manifold
    if not isinstance(man, ProductManifold):
        raise UsageError(
            f"sample_feasibility: expected a controller on a product manifold, got "
            f"{type(man).__name__} (use geocbf verify for R3, S2 and SO3 specs)"
        )
    if ctrl.bounds is not None:
        lo, hi = (np.asarray(b, dtype=float) for b in ctrl.bounds)
    elif input_bound is not None and input_bound > 0:
        lo, hi = np.full(man.input_dim, -float(input_bound)), np.full(man.input_dim, input_bound)
    else:
        raise UsageError(
            "sample_feasibility: input_bound: expected a positive number (the controller has no "
            "input bounds)"
        )
    rng = np.random.default_rng(seed)
    n = int(samples)
    try:
        q = man.point_from_cube(rng.random((n, man.cube_dim)), position_box)
    except (TypeError, ValueError) as exc:
        raise UsageError(
            f"sample_feasibility: position_box: expected (lower, upper) 3-vectors for the "
            f"unbounded bodies ({exc})"
        ) from None
    v = man.tangent_from_cube(q, rng.random((n, man.dim)), float(velocity_bound))
    cs = ctrl.constraints
    t = rng.uniform(0.0, t_final, n) if (cs.moving and t_final > 0) else np.zeros(n)
    ref = ctrl.reference(t)
    rows = evaluate_rows(man, cs, ctrl.clf, q, v, ref, t)
    inside = np.all(rows.g >= 0.0, axis=-1) & np.all(rows.h >= 0.0, axis=-1)
    idx = np.flatnonzero(inside)
    if idx.size == 0:
        return ProductFeasibility(n, 0, 0, float("inf"))
    a, b, _ = scaled_rows(rows.phi0[idx], rows.phi1[idx], rows.h[idx], cs.mu, degenerate)
    m = box_margin(a, b, lo, hi).margin
    bad = np.flatnonzero(m < 0.0)
    worst = idx[np.argsort(m)[: min(keep, bad.size)]]
    cex = []
    for i in worst:
        qs, vs = man.split(q[i], v[i])
        j = int(np.flatnonzero(idx == i)[0])
        cex.append(
            {
                "t": float(t[i]),
                "q": {k: x.tolist() for k, x in qs.items()},
                "v": {k: x.tolist() for k, x in vs.items()},
                "margin": float(m[j]),
            }
        )
    kept = (q[idx], v[idx], t[idx], m) if keep_checked else None
    return ProductFeasibility(n, int(idx.size), int(bad.size), float(m.min()), cex, kept)


# ---------------------------------------------------------------------------------- the context
def _free_positions(man: ProductManifold, q: Any) -> list[np.ndarray]:
    """The R3 positions of the unbounded bodies (R3 bodies, SE3 positions) at the point ``q``."""
    own = man.position_part()
    parts = [own] if own is not None else [man.body_position(j) for j in range(man.size)]
    x = np.asarray(q, dtype=float).reshape(-1)
    return [scale * x[off : off + 3] for off, scale, free in filter(None, parts) if free]


def position_box(ctrl: Any, q0: Any, pad: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The box around the free bodies' initial and reference (t = 0) positions, ``pad`` on every
    side; None when no body is unbounded."""
    pts = _free_positions(ctrl.manifold, q0) + _free_positions(ctrl.manifold, ctrl.reference(0.0).p)
    if not pts:
        return None
    p = np.stack(pts)
    return p.min(axis=0) - pad, p.max(axis=0) + pad


class ProductDomain(Domain):
    """The sampled domain K of a product: each body's configurations (the free positions in the
    box of :func:`position_box`) times each body's tangent ball of ``velocity_bound``."""

    def volume_note(self) -> str:
        """A one-line description of K (no registry entry is needed for a product)."""
        where = "every body on its manifold"
        if self.box is not None:
            lo, hi = self.box
            where += (
                f", the free positions in the box {np.round(lo, 6).tolist()}.."
                f"{np.round(hi, 6).tolist()}"
            )
        return f"q: {where}; |v_j| <= {self.velocity_bound:g} per body{self.time_note()}"


class ProductVerifyContext(VerifyContext):
    """The :class:`~geocbf_spec.verify.context.VerifyContext` of a product spec.

    The methods (rows, margins, membership of C, distance to D, auxiliary point sets) are the
    single-body ones, unchanged: they only use the manifold and the constraint set. What differs
    is how the pieces are built: from :func:`geocbf_spec.products.build_product` instead of the
    single-body builders, the sampling box from :func:`position_box` (a product spec has no
    ``verification`` block) and the input box from the controller (else ``|u_j| <=``
    ``input_bound``).

    Parameters
    ----------
    spec
        A validated :class:`~geocbf_spec.spec.product.ProductSpec`.
    seed
        The verification seed.
    velocity_bound, input_bound
        Radius of each body's tangent ball; the box half-width when the controller has no
        input bounds.
    tolerances
        Named tolerances.
    """

    def __init__(  # the parent's builders are single-body: every attribute is set here
        self,
        spec: Any,
        seed: int,
        *,
        velocity_bound: float,
        input_bound: float,
        tolerances: Tolerances = DEFAULT,
    ) -> None:
        from ..products import build_product
        from ..tolerances import PRODUCT_VERIFY_PAD

        ctrl, q0, v0 = build_product(spec)
        self.spec = spec
        self.ctrl = ctrl
        self.q0, self.v0 = q0, v0
        self.seed = int(seed)
        self.tol = tolerances
        man = ctrl.manifold
        if not isinstance(man, ProductManifold):  # build_product builds products only
            raise UsageError(f"verify: expected a product system, got {man.name}")
        self.manifold = man
        self.product: ProductManifold = man
        """The manifold, typed as the product it is."""
        self.constraints = ctrl.constraints
        self.moving = bool(self.constraints.moving)
        self.t_final = float(spec.simulation.t_final)
        self.clf = ctrl.clf
        self.reference = ctrl.reference
        self.ref0 = ctrl.reference(0.0)
        if ctrl.bounds is None:
            ib = float(input_bound)
            self.lo, self.hi = np.full(man.input_dim, -ib), np.full(man.input_dim, ib)
            self.box_source = (
                f"|u_j| <= {ib:g} (the default verification.input_bound; no qp bounds)"
            )
        else:
            self.lo, self.hi = (np.asarray(b, dtype=float) for b in ctrl.bounds)
            self.box_source = "qp.input_bounds"
        self.candidates = check_margin_size(self.constraints.size, man.input_dim)
        box = position_box(ctrl, q0, PRODUCT_VERIFY_PAD)
        tf = self.t_final if self.moving else None
        d = man.cube_dim + man.dim + (tf is not None)
        shift = np.random.default_rng([self.seed, 0x6765]).random(d)
        self.domain = ProductDomain(man, box, float(velocity_bound), shift, tf, None)

    def aux_domain(self, stream: int) -> Domain:
        """A domain with another seed-derived shift (independent auxiliary point sets)."""
        d = self.domain
        shift = np.random.default_rng([self.seed, 0x6765, int(stream)]).random(d.dim)
        return ProductDomain(d.manifold, d.box, d.velocity_bound, shift, d.t_final, None)

    def state_json(self, q: Array, v: Array, t: float = 0.0) -> dict[str, Any]:
        """A state as JSON: ``q``, ``v`` per body (:meth:`ProductManifold.split`) and ``t``."""
        qs, vs = self.product.split(np.asarray(q), np.asarray(v))
        return {
            "t": float(t),
            "q": {k: np.asarray(x).tolist() for k, x in qs.items()},
            "v": {k: np.asarray(x).tolist() for k, x in vs.items()},
        }

    def audit_qp(self) -> Any:
        """The paper's hard QP (``clf_cbf_qp``, ``fallback: zero``) in the verification box: the
        independent re-check of a counterexample (as :func:`.core.audit_controller`)."""
        return self.ctrl.replace(kind="clf_cbf_qp", bounds=(self.lo, self.hi), fallback="zero")

    def counterexample(
        self, q: Array, v: Array, t: float, margin: float, qp: Any, where: str
    ) -> dict[str, Any]:
        """One counterexample with its exact rows (g, h, |phi0|) and the independent re-check
        (:func:`.core.recheck_state`: HiGHS margin and the QP's verdict)."""
        an = self.analyse(q[None], v[None], t)
        r = an.rows
        ce = self.state_json(q, v, t)
        ce.update(
            margin=float(margin),
            binding_rows=binding_names(self, an.margin.lam[0]),
            where=where,
            g=r.g[0].tolist(),
            h=r.h[0].tolist(),
            phi0_norm=np.linalg.norm(r.phi0[0], axis=-1).tolist(),
        )
        ce.update(recheck_state(self, q, v, qp, t))
        return ce


def confirmed(ce: dict[str, Any]) -> bool:
    """A counterexample the re-check confirms: HiGHS' margin is negative (or, without scipy, the
    QP is infeasible)."""
    lp = ce.get("linprog_margin")
    if lp is not None:
        return bool(lp < 0)
    return ce.get("qp_feasible") is False


# ---------------------------------------------------------------------------- singular set D
def owned_slices(man: Any, shape: Any) -> tuple[slice, slice] | None:
    """The configuration and velocity entries of the body a one-body block lives on (the
    innermost body of nested :class:`~geocbf_spec.shapes.product.OnBody` lifts, e.g. an SE3
    body's position part), or None for a block over the whole product (a separation)."""
    if not isinstance(shape, OnBody) or not isinstance(man, ProductManifold):
        return None
    j = shape.body
    ps, vs = man.point_slice(j), man.input_slice(j)
    inner = owned_slices(man.body_manifolds[j], shape.inner)
    if inner is None:
        return ps, vs
    ip, iv = inner
    return (
        slice(ps.start + ip.start, ps.start + ip.stop),
        slice(vs.start + iv.start, vs.start + iv.stop),
    )


def on_d_states(
    ctx: ProductVerifyContext, shape: Any, comp: Any, n: int, stream: int
) -> tuple[Array, Array, Any]:
    """``n`` states on one component of ``D_CBF,i`` lifted to the product, ``(q, v, t)``.

    A one-body block's component is its body's (``comp.sample``), lifted with the *other bodies
    free*: their configurations and velocities are drawn on K like any state, and only the
    owning body's entries (:func:`owned_slices`) are put on D (a ``velocity_zero`` component:
    that body's velocity is 0, its configuration and everything else free). A block over the
    whole product (a separation) samples its component as the shape does."""
    man = ctx.manifold
    Cd = max(2, comp.cube_dim)
    U = rseq(ctx.seed, PRODUCT_D_STREAMS + stream, n, Cd + man.cube_dim + man.dim + 1)
    t: Any = ctx.t_final * U[:, -1] if ctx.moving else 0.0
    Uc, Uq = U[:, : comp.cube_dim], U[:, Cd : Cd + man.cube_dim]
    Uv = U[:, Cd + man.cube_dim : Cd + man.cube_dim + man.dim]
    q, v = states_on_component(ctx, comp, Uc, Uq, Uv, t, owned_slices(man, shape))
    return q, v, t


def singular_set_check(
    ctx: ProductVerifyContext, on_d_samples: int, qp: Any, keep: int
) -> dict[str, Any]:
    """Proposition 2 (ii) per constraint on the product (MATH.md 6 and 9).

    Each constraint's ``D_CBF,i = {phi0_i = 0}`` is the union of its shape's
    ``singular_components`` on the product: a one-body constraint's are its body's, lifted with
    the other bodies free (:func:`on_d_states`); a separation's is ``{p_a = p_b}``, where
    ``g = -d^2 / 2 < 0``, outside C. ``on_d_samples`` states are drawn on every component; per
    component the report gives the states in C, whether D meets C and its boundary (states both
    in and out of C, or in C with ``min(g, h)`` within ``audit_margin`` of 0: the component is
    connected) and the states in C where no input satisfies the hard rows, each re-checked by
    HiGHS and the QP (:func:`.core.recheck_state`). Status as the single-body check: FAIL on a
    confirmed counterexample on D in C; INCONCLUSIVE when D meets the boundary of C, or a
    component the shape says is outside C has sampled states in C; else PASS.
    """
    cs = ctx.constraints
    tol = ctx.tol
    per: list[dict[str, Any]] = []
    ces: list[dict[str, Any]] = []
    stream = 0
    for blk in cs.blocks:
        comps = blk.shape.singular_components(ctx.manifold)
        for k, i in enumerate(blk.index.tolist()):
            name = cs.names[i]
            got: list[dict[str, Any]] = []
            for comp in (c for c in comps if c.index == k):
                stream += 1
                q, v, t = on_d_states(ctx, blk.shape, comp, on_d_samples, stream)
                an = ctx.analyse(q, v, t, only_in_c=True)
                inc, nin, on_edge, infeasible = on_d_figures(an, np.ones(len(an.in_c), bool), tol)
                m = an.margin.margin
                bad = np.flatnonzero(infeasible)
                entry: dict[str, Any] = {
                    "component": comp.label,
                    "codimension": int(comp.codim),
                    "lifted": (
                        "the whole product"
                        if owned_slices(ctx.manifold, blk.shape) is None
                        else "its body on D, the other bodies free"
                    ),
                    "expected_in_C": comp.in_c,
                    "samples": on_d_samples,
                    "in_C": nin,
                    "meets_C": nin > 0,
                    "meets_boundary_of_C": on_edge,
                    "min_g_on_D": json_num(an.rows.g[:, i].min()),
                    "max_g_on_D": json_num(an.rows.g[:, i].max()),
                    "min_margin": json_num(m[inc].min()) if nin else None,
                }
                found = []
                for j in bad[np.argsort(m[bad])][:keep]:
                    ce = ctx.counterexample(
                        q[j],
                        v[j],
                        float(np.asarray(t)[j]) if np.ndim(t) else 0.0,
                        m[j],
                        qp,
                        f"on D_CBF,{name} ({comp.label})",
                    )
                    if confirmed(ce):
                        found.append(ce)
                entry["infeasible"] = len(found)
                entry["infeasible_sampled"] = int(bad.size)
                got.append(entry)
                ces.extend(found)
            per.append(
                {
                    "constraint": name,
                    "shape": blk.shape.name,
                    "describe": cs.describe(i),
                    "D_empty": not got,
                    "components": got,
                    "D_meets_C": any(c["meets_C"] for c in got),
                    "D_meets_boundary_of_C": any(c["meets_boundary_of_C"] for c in got),
                    "qp_feasible_on_D": all(c["infeasible"] == 0 for c in got),
                    "contradicts_shape": any(
                        c["expected_in_C"] is False and c["meets_C"] for c in got
                    ),
                }
            )
    out: dict[str, Any] = {
        "per_constraint": per,
        "method": (
            f"{on_d_samples} states on each component of each constraint's D_CBF,i (the shape's "
            "singular_components; a one-body constraint's lifted with the other bodies free), "
            "velocities in K's tangent balls; margins exact, counterexamples re-checked by HiGHS "
            "and the QP"
        ),
        "D_CLF": "not sampled: the CLF row is relaxed, so D_CLF cannot make the QP infeasible",
        "counterexamples": ces[:keep],
    }
    n_bad = sum(c["infeasible"] for p in per for c in p["components"])
    meets = [p["constraint"] for p in per if p["D_meets_boundary_of_C"]]
    contra = [p["constraint"] for p in per if p["contradicts_shape"]]
    if n_bad:
        status = FAIL
        binding = sorted({r for c in ces for r in c["binding_rows"]})
        on = sorted({p["constraint"] for p in per if not p["qp_feasible_on_D"]})
        why = (
            f"the hard QP is infeasible at {n_bad} sampled states on D in C (re-checked; on "
            f"D_CBF of {', '.join(on)}; binding rows {', '.join(binding) or 'none'})"
        )
    elif meets:
        status = INCONCLUSIVE
        why = (
            f"D_CBF meets the boundary of C for {', '.join(meets)} (Prop. 2 (ii) fails; no "
            "counterexample found on D)"
        )
    elif contra:
        status = INCONCLUSIVE
        why = f"sampled states of D in C where the shape says D lies outside C: {', '.join(contra)}"
    elif not per:
        status = PASS
        why = "no constraints: D_CBF is empty"
    else:
        inside = [p["constraint"] for p in per if p["D_meets_C"]]
        status = PASS
        why = (
            f"QP feasible at every sampled state of D in C ({', '.join(inside)}); D_CBF does not "
            "meet the boundary of C"
            if inside
            else "D_CBF does not meet C (every constraint: no sampled state of D in C, as its "
            "shape says)"
        )
    out["status"] = status
    out["summary"] = why
    return out


# ------------------------------------------------------------------------------- Lipschitz
def lipschitz_check(ctx: ProductVerifyContext, st: Any) -> dict[str, Any]:
    """Remark 5 on the product: :func:`.lipschitz.lipschitz_audit` (the single-body audit, generic
    in the manifold) at ``lipschitz_pairs`` states of C (stream 4), with the closed loops from the
    spec's initial state."""
    q, v, t, _ = draw_in_c(ctx, 4, st.lipschitz_pairs)
    return lipschitz_audit(ctx, st, ctx.ctrl, q, v, t, (ctx.q0, ctx.v0))


# ---------------------------------------------------------------------------- falsification


def falsification(
    ctx: ProductVerifyContext, evaluations: int, qp: Any, keep: int, extra: list[dict[str, Any]]
) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """The falsification search of :mod:`.falsify` on the product: projected descent of the
    exact margin in charts of the product's tangent bundle, from ``PRODUCT_FALSIFY_STARTS``
    states of C and the sampled counterexamples ``extra``, within ``evaluations`` margin
    evaluations (capped by :func:`.falsify.evaluation_budget`).

    The search keeps every iterate in C with ``|v| <= velocity_bound sqrt(k)`` (the ball that
    holds each body's tangent ball: :mod:`.falsify` bounds the whole velocity) and no position
    box (the box bounds a manifold's own free position; a product's positions are its bodies'):
    a state it returns is a state of C, not necessarily of K's per-body balls. Every one is
    re-checked (HiGHS and the QP); returns the report block and the confirmed counterexamples
    (distinct states, worst first).

    The single body's start set (:func:`.falsify.start_states`) works on a product too, but its
    velocity corners (``2 dim`` per state) and boundary points of every constraint make it
    grow with the product: ``team_swap_8`` (dim 24, 28 constraints) got 109k candidates, whose
    scoring took the whole evaluation budget (verify 59 s instead of 16 s)."""
    import copy
    import dataclasses

    from .falsify import StartSet

    if evaluations == 0 or not ctx.constraints.size:
        return None, []
    man = ctx.product
    q, v, t, _ = draw_in_c(ctx, 11, PRODUCT_FALSIFY_STARTS)
    t = np.broadcast_to(np.asarray(t, dtype=float), (q.shape[0],))
    kind = [0] * q.shape[0]
    for c in extra:
        qe, ve = man.stack(c["q"], c["v"])
        q, v = np.concatenate([q, qe[None]]), np.concatenate([v, ve[None]])
        t = np.append(t, c["t"])
        kind.append(1)
    if not ctx.moving:
        t = np.zeros_like(t)
    starts = StartSet(q, v, t, np.asarray(kind, dtype=np.intp), ["state of C", "sampled"])
    search = copy.copy(ctx)
    search.domain = dataclasses.replace(
        ctx.domain, box=None, velocity_bound=ctx.domain.velocity_bound * float(np.sqrt(man.size))
    )
    method = (
        "projected steepest descent of the exact margin in charts of the product's tangent "
        "bundle (geocbf_spec.verify.falsify), every iterate in C with |v| <= "
        f"{search.domain.velocity_bound:.4g} (velocity_bound sqrt(k)), no position box"
    )
    res, block = run_search(ctx, search, starts, evaluations, method, "C")
    if res is None:
        return block, []

    def recheck(j: int) -> dict[str, Any] | None:
        ce = ctx.counterexample(
            res.q[j], res.v[j], float(res.t[j]), float(res.margin[j]), qp,
            f"falsification: local minimum of the margin on C (from a start of kind: "
            f"{res.start_kind[j]})",
        )  # fmt: skip
        return ce if confirmed(ce) else None

    bad, _, ces = distinct_minima(ctx, res, keep, recheck)
    search_results(ctx, block, res, bad, ces, len(ces), f", {len(ces)} distinct re-checked")
    return block, ces


# --------------------------------------------------------------------------------------- driver
UNSUPPORTED = ("replay", "sweep", "scheduler")
"""``geocbf verify`` options that product specs do not support yet (refused in one line)."""

NOT_CERTIFIABLE_REASON = (
    "the interval branch and bound (verify/certify.py) covers one body's chart cover (R3 boxes, "
    "the S2 cube-face charts); a product's cover, the product of its bodies' charts, is not "
    "built, and SO3 attitudes have none"
)
"""Why ``--certify`` cannot certify a product spec here."""


def _initial_state_check(ctx: ProductVerifyContext) -> dict[str, Any]:
    """Prop. 2 (i): the initial state is on the product and in the interior of C (every
    ``g_i >= 0``, ``h_i > 0``)."""
    man = ctx.manifold
    res = float(man.residual(ctx.q0, ctx.v0))
    out: dict[str, Any] = {**ctx.state_json(ctx.q0, ctx.v0), "manifold_residual": res}
    inside = True
    if ctx.constraints.size:
        r = ctx.rows(ctx.q0[None], ctx.v0[None], 0.0)
        out.update(min_g=float(r.g.min()), min_h=float(r.h.min()))
        inside = bool(r.h.min() > 0 and r.g.min() >= 0)
    on = res <= ctx.tol.state_manifold
    out["on_manifold"], out["in_interior"] = on, inside
    out["status"] = PASS if on and inside else FAIL
    out["summary"] = (
        "on the product, min h > 0, min g >= 0"
        if on and inside
        else (f"manifold residual {res:.3g}" if not on else "x0 is not in the interior of C")
    )
    return out


def verify_product_spec(
    spec: Any,
    *,
    samples: int | None = None,
    seed: int | None = None,
    certify: int | None = None,
    sample_out: dict[str, Any] | None = None,
    **options: Any,
) -> dict[str, Any]:
    """``geocbf verify`` of a :class:`~geocbf_spec.spec.product.ProductSpec` (MATH.md 6 and 9).

    Checks, each PASS / FAIL / INCONCLUSIVE with its evidence:

    * ``feasibility`` (P2-iii): the sampled check of :func:`sample_feasibility` (the free
      positions in :func:`position_box`, velocities of ``verification.velocity_bound``'s
      default per body, the controller's input box or ``|u_j| <=`` the default
      ``verification.input_bound``); every counterexample re-checked by HiGHS and the QP.
      FAIL on a confirmed counterexample; PASS only without constraints (exact: the CLF row is
      relaxed); otherwise INCONCLUSIVE (sampling proves nothing, falsification does not run on
      products, ``certify`` says "not certifiable here").
    * ``singular_set`` (P2-ii): :func:`singular_set_check`, per constraint.
    * ``lipschitz`` (Remark 5): :func:`lipschitz_check` (sampled pairs and closed loops).
    * ``initial_state`` (P2-i).

    Verdict: FAIL if a check FAILs, PASS if every check PASSes, else INCONCLUSIVE.
    ``options`` are :class:`~geocbf_spec.verify.settings.VerifySettings` fields
    (``lipschitz_pairs``, ``on_d_samples``, ``closed_loops``, ``rhos``,
    ``max_counterexamples``). ``sample_out``, when given, receives the checked states of the
    feasibility sample as ``"checked"`` (:attr:`ProductFeasibility.checked`: for the plots).
    """
    from ..spec.models import Verification
    from .settings import VerifySettings

    d = Verification()
    st = VerifySettings(
        samples=d.samples if samples is None else int(samples),
        seed=d.seed if seed is None else int(seed),
    )
    allowed = {
        "lipschitz_pairs",
        "on_d_samples",
        "closed_loops",
        "rhos",
        "max_counterexamples",
        "falsify_evaluations",
    }
    unknown = set(options) - allowed
    if unknown:
        raise UsageError(
            f"verify_product_spec: unknown options {sorted(unknown)}; expected some of "
            f"{sorted(allowed)}"
        )
    st = replace(st, **options).validate()
    ctx = ProductVerifyContext(
        spec, st.seed, velocity_bound=d.velocity_bound, input_bound=d.input_bound
    )
    ctrl = ctx.ctrl
    qp = ctx.audit_qp()
    box = ctx.domain.box
    res = sample_feasibility(
        ctrl,
        st.samples,
        velocity_bound=d.velocity_bound,
        position_box=box,
        input_bound=d.input_bound,
        t_final=ctx.t_final,
        seed=st.seed,
        keep=st.max_counterexamples,
        keep_checked=sample_out is not None,
    )
    if sample_out is not None:
        sample_out["checked"] = res.checked
    man = ctx.product
    ces = []
    for c in res.counterexamples:
        q, v = man.stack(c["q"], c["v"])
        lam = ctx.analyse(q[None], v[None], c["t"]).margin.lam[0]
        ce = {**c, "binding_rows": binding_names(ctx, lam), **recheck_state(ctx, q, v, qp, c["t"])}
        ce["confirmed"] = confirmed(ce)
        ces.append(ce)
    n_conf = sum(c["confirmed"] for c in ces)
    fals, fals_ces = falsification(
        ctx, st.falsify_evaluations, qp, st.max_counterexamples, [c for c in ces if c["confirmed"]]
    )
    if n_conf:
        f_status = FAIL
        f_why = (
            f"{res.infeasible} of {res.samples} sampled states of the safe set have no input in "
            f"the box satisfying every hard CBF row (min margin {res.min_margin:.4g}; "
            f"{n_conf} re-checked by HiGHS and the QP)"
        )
    elif fals_ces:
        f_status = FAIL
        f_why = (
            f"0/{res.samples} sampled states infeasible, but falsification reached "
            f"{len(fals_ces)} distinct states of C with a negative margin, min "
            f"{fals_ces[0]['margin']:.4g} (re-checked by HiGHS and the QP)"
        )
    elif res.infeasible:
        f_status = INCONCLUSIVE
        f_why = (
            f"{res.infeasible} sampled states with a negative margin, none confirmed by the "
            "re-check (HiGHS / the QP)"
        )
    elif ctx.constraints.size == 0:
        f_status = PASS
        f_why = "no constraints: the QP has no hard rows (the CLF row is relaxed), exact"
    else:
        f_status = INCONCLUSIVE
        f_why = (
            f"no counterexample in {res.samples} sampled states of the safe set ({res.drawn} "
            "drawn)"
            + ("" if fals is None else " nor by falsification")
            + "; sampling does not prove feasibility (and a product is not certifiable here)"
        )
    feas: dict[str, Any] = {
        "status": f_status,
        "summary": f_why,
        "method": "sampling (geocbf_spec.verify.product.sample_feasibility)",
        "drawn": res.drawn,
        "samples": res.samples,
        "infeasible": res.infeasible,
        "min_margin": json_num(res.min_margin),  # None: nothing checked, or no rows (inf)
        "seed": st.seed,
        "velocity_bound": d.velocity_bound,
        "position_box": None if box is None else [box[0].tolist(), box[1].tolist()],
        "input_bounds": "controller" if ctrl.bounds is not None else d.input_bound,
        "counterexamples": ces,
    }
    if fals is not None:
        feas["falsification"] = fals
    sing = singular_set_check(ctx, st.on_d_samples, qp, st.max_counterexamples)
    lip = lipschitz_check(ctx, st)
    init = _initial_state_check(ctx)
    cert: dict[str, Any] = {"kind": "statistical" if ctx.constraints.size else "exact"}
    if certify is not None:
        cert["branch_and_bound"] = {
            "status": "NOT_CERTIFIABLE",
            "budget_cells": int(certify),
            "summary": f"not certifiable here: {NOT_CERTIFIABLE_REASON}",
        }
    checks = {
        "feasibility": f_status,
        "singular_set": sing["status"],
        "lipschitz": lip["status"],
        "initial_state": init["status"],
    }
    if FAIL in checks.values():
        verdict = FAIL
    elif all(s == PASS for s in checks.values()):
        verdict = PASS
    else:
        verdict = INCONCLUSIVE
    blocks = {"feasibility": feas, "singular_set": sing, "lipschitz": lip, "initial_state": init}
    reasons = [f"{k}: {b['summary']}" for k, b in blocks.items() if b["status"] != PASS]
    return {
        "verdict": verdict,
        "reason": "; ".join(reasons) if reasons else "every check passed",
        "verdict_rule": (
            "FAIL if any check FAILs (a re-checked counterexample); PASS if every check PASSes; "
            "INCONCLUSIVE otherwise"
        ),
        "spec_name": spec.name,
        "manifold": man.name,
        "constraints": list(ctx.constraints.names),
        "domain": {
            "description": ctx.domain.volume_note(),
            "input_box": {"lower": ctx.lo.tolist(), "upper": ctx.hi.tolist()},
            "input_box_source": ctx.box_source,
        },
        "checks": checks,
        **blocks,
        "certificate": cert,
        "not_run": (["falsification"] if fals is None else []) + ["certify"],
    }


def _short(x: Any) -> str:
    """A per-body state entry, rounded for the terminal."""
    flat = np.asarray(x, dtype=float).reshape(-1)  # an attitude on one line
    return np.array2string(flat, precision=4, suppress_small=True, max_line_width=400)


def _state_text(x: dict[str, Any]) -> str:
    q = ", ".join(f"{for_terminal(k)} {_short(val)}" for k, val in x["q"].items())
    v = ", ".join(f"{for_terminal(k)} {_short(val)}" for k, val in x["v"].items())
    return f"t {x['t']:.4g}: q {q}; v {v}"


def _write_run(run: Any, target: str, spec: Any, rep: dict[str, Any], checked: Any = None) -> None:
    """``verify --out DIR`` of a product: ``report.json``, the figures
    (:func:`.plots.save_product_verify_plots`) and ``index.html``, then the commit."""
    from ..io import write_json
    from ..report_html import INDEX, input_texts, product_verify_page, write_page
    from .plots import save_product_verify_plots

    write_json(run.staging / "report.json", rep)
    images = save_product_verify_plots(spec, rep, run.staging, checked)
    body = product_verify_page(rep, input_texts(target), images)
    write_page(run.staging / INDEX, f"geocbf verify: {spec.name}", body)
    run.commit({"kind": "report", "spec_name": spec.name})


def product_verify_command(args: Any, spec: Any, json_path: Any) -> int:
    """``geocbf verify SPEC`` on a product spec: refuses the options products do not support
    yet (one line each), runs :func:`verify_product_spec`, prints each check with its evidence
    and the verdict, and exits 0 (PASS), 1 (FAIL) or 3 (INCONCLUSIVE)."""
    import sys

    for opt in UNSUPPORTED:
        if getattr(args, opt, None):
            raise UsageError(
                f"--{opt.replace('_', '-')}: not supported on product specs yet; drop it"
            )
    if getattr(args, "workers", 1) != 1:
        raise UsageError("--workers: product specs are verified in one process; drop --workers")
    certify = None
    if getattr(args, "certify", False):
        from ..tolerances import CERTIFY_CELLS

        certify = getattr(args, "cells", None) or CERTIFY_CELLS
    if not getattr(args, "quiet", False):
        print(
            "verify: product system: sampled feasibility and falsification, singular set D per "
            "constraint, Lipschitz audit with closed loops",
            file=sys.stderr,
        )
    opts: dict[str, Any] = {}
    if getattr(args, "falsify_evaluations", None) is not None:
        opts["falsify_evaluations"] = int(args.falsify_evaluations)
    run = None
    if getattr(args, "out", None) is not None:  # checked by the verify command; swapped in whole
        from ..io import RunFolder

        run = RunFolder(args.out, command="verify", spec_path=args.target, force=args.force,
                        argv=getattr(args, "argv", None), resumable=True)  # fmt: skip
    with run if run is not None else contextlib.nullcontext():
        sample: dict[str, Any] | None = None if run is None else {}
        rep = verify_product_spec(
            spec, samples=args.samples, seed=args.seed, certify=certify, sample_out=sample, **opts
        )
        if run is not None and sample is not None:
            _write_run(run, args.target, spec, rep, sample.get("checked"))
    f = rep["feasibility"]
    print(f"verify {for_terminal(args.target)}: {for_terminal(repr(spec.name))}")
    box = f["position_box"]
    low = "n/a" if f["min_margin"] is None else format(f["min_margin"], ".4g")
    print(
        f"feasibility  {f['status']}: {f['samples']} of "
        f"{f['drawn']} drawn states in the safe set, {f['infeasible']} infeasible, min margin "
        f"{low} (seed {f['seed']}, |v| <= {f['velocity_bound']:g} per body"
        + ("" if box is None else f", free positions in {box[0]}..{box[1]}")
        + ")"
    )
    for c in f["counterexamples"]:
        lp = c.get("linprog_margin")
        print(
            f"counterexample margin {c['margin']:.4g}, binding "
            f"{', '.join(map(for_terminal, c['binding_rows'])) or 'none'} (HiGHS "
            f"{'n/a' if lp is None else format(lp, '.4g')}, QP {c.get('qp_status')}): "
            f"{_state_text(c)}"
        )
    fb = f.get("falsification")
    if fb is not None:
        print(f"falsify      {fb['summary']}")
        for c in fb["counterexamples"][:3]:
            print(
                f"counterexample margin {c['margin']:.4g}, binding "
                f"{', '.join(map(for_terminal, c['binding_rows'])) or 'none'}: {_state_text(c)}"
            )
    s = rep["singular_set"]
    print(f"singular set {s['status']}: {for_terminal(s['summary'])}")
    for p in s["per_constraint"][:LISTED_CONSTRAINTS]:
        comps = "; ".join(
            f"{for_terminal(c['component'])}: {c['in_C']}/{c['samples']} in C, "
            f"{'meets' if c['meets_boundary_of_C'] else 'misses'} the boundary, "
            f"{c['infeasible']} infeasible"
            for c in p["components"]
        )
        print(f"  D_CBF,{for_terminal(p['constraint'])}: {comps or 'empty'}")
    if len(s["per_constraint"]) > LISTED_CONSTRAINTS:
        print(f"  ... {len(s['per_constraint']) - LISTED_CONSTRAINTS} more constraints in --json")
    for c in s["counterexamples"]:
        print(
            f"counterexample on D, margin {c['margin']:.4g}, binding "
            f"{', '.join(map(for_terminal, c['binding_rows'])) or 'none'}: {_state_text(c)}"
        )
    lip = rep["lipschitz"]
    print(f"lipschitz    {lip['status']}: {for_terminal(lip['summary'])}")
    for lp in lip["closed_loops"]["loops"]:
        if not lp.get("chatter"):
            continue
        for w in lp["switch_states"][:3]:
            print(
                f"  jump |du| {w['du']:.3g} ({w['switch']}) at {_state_text(w['x'])}; active "
                f"{', '.join(map(for_terminal, w['active_before'])) or 'none'} -> "
                f"{', '.join(map(for_terminal, w['active_after'])) or 'none'}"
            )
    init = rep["initial_state"]
    print(f"initial      {init['status']}: {init['summary']}")
    bb = rep["certificate"].get("branch_and_bound")
    if bb is not None:
        print(f"certify      {bb['summary']}")
    if fb is None:
        print("not run      falsification (--falsify-evaluations 0, or no constraints)")
    print(f"verdict      {rep['verdict']}: {for_terminal(rep['reason'])}")
    if json_path is not None:
        from ..io import write_json

        write_json(json_path, rep)
    return {PASS: 0, FAIL: 1}.get(rep["verdict"], 3)
