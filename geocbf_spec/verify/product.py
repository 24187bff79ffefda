"""Sampling verification of the hard CBF rows on a product system (issue 14, MATH.md 6 and 9).

``geocbf verify`` is driven by a spec and the manifold registry, which products are not in yet;
:func:`sample_feasibility` is the same check from Python for any controller whose manifold is
a :class:`~geocbf_spec.manifolds.product.ProductManifold` (or SE3): states are sampled on the
product (each body uniformly: Haar on SO3, area on S2, a box on R3; velocities uniform in each
body's tangent ball of ``velocity_bound``), those in the extended safe set (every ``g_i >= 0``
and ``h_i >= 0``) are kept, and the exact margin of the hard rows over the input box
(:func:`geocbf_spec.verify.margin.box_margin`, any input dimension) is computed for each. A
negative margin is a counterexample: no input in the box satisfies every hard row there.
Feasibility is a property of the state alone for fixed constraints (MATH.md 6), so ``t = 0``;
moving constraints are sampled over ``[0, t_final]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import UsageError
from ..manifolds.product import ProductManifold
from ..rows import evaluate_rows
from ..tolerances import DEFAULT
from .margin import box_margin, scaled_rows

__all__ = ["ProductFeasibility", "sample_feasibility"]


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
    return ProductFeasibility(n, int(idx.size), int(bad.size), float(m.min()), cex)


# ---------------------------------------------------------------------------------- command line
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


UNSUPPORTED = ("replay", "sweep", "certify", "scheduler", "out")
"""``geocbf verify`` options that product specs do not support yet (refused in one line)."""


def verify_product_spec(
    spec: Any, *, samples: int | None = None, seed: int | None = None
) -> dict[str, Any]:
    """``geocbf verify`` of a :class:`~geocbf_spec.spec.product.ProductSpec`: the sampled QP
    feasibility check (:func:`sample_feasibility`) only, with an honest verdict.

    States are drawn as :func:`sample_feasibility` draws them, the free positions in
    :func:`position_box` (:data:`~geocbf_spec.tolerances.PRODUCT_VERIFY_PAD`), velocities of
    ``verification.velocity_bound``'s default, ``u`` in the controller's input box (else
    ``|u_j| <=`` the default ``verification.input_bound``). The verdict is ``FAIL`` when a
    sampled state has no feasible input (counterexamples listed), else ``INCONCLUSIVE``:
    sampling alone proves nothing, and the other checks of ``geocbf verify`` (singular set D,
    Lipschitz audit, certification) do not run on products yet.
    """
    from ..products import build_product
    from ..spec.models import Verification
    from ..tolerances import PRODUCT_VERIFY_PAD

    ctrl, q0, _ = build_product(spec)
    d = Verification()
    n = d.samples if samples is None else int(samples)
    s = d.seed if seed is None else int(seed)
    box = position_box(ctrl, q0, PRODUCT_VERIFY_PAD)
    res = sample_feasibility(
        ctrl,
        n,
        velocity_bound=d.velocity_bound,
        position_box=box,
        input_bound=d.input_bound,
        t_final=spec.simulation.t_final,
        seed=s,
    )
    verdict = "FAIL" if res.infeasible else "INCONCLUSIVE"
    why = (
        f"{res.infeasible} of {res.samples} sampled states of the safe set have no input in the "
        "box satisfying every hard CBF row"
        if res.infeasible
        else f"no counterexample in {res.samples} sampled states of the safe set ({res.drawn} "
        "drawn); sampling does not prove feasibility, and the singular set, Lipschitz, "
        "falsification and --certify checks do not run on products yet"
    )
    return {
        "verdict": verdict,
        "reason": why,
        "spec_name": spec.name,
        "checks": {"feasibility": verdict},
        "feasibility": {
            "method": "sampling (geocbf_spec.verify.product.sample_feasibility)",
            "drawn": res.drawn,
            "samples": res.samples,
            "infeasible": res.infeasible,
            "min_margin": res.min_margin,
            "seed": s,
            "velocity_bound": d.velocity_bound,
            "position_box": None if box is None else [box[0].tolist(), box[1].tolist()],
            "input_bounds": "controller" if ctrl.bounds is not None else d.input_bound,
            "counterexamples": res.counterexamples,
        },
        "not_run": ["singular_set", "lipschitz", "falsification", "certify"],
    }


def product_verify_command(args: Any, spec: Any, json_path: Any) -> int:
    """``geocbf verify SPEC`` on a product spec: refuses the options products do not support
    yet (one line each), runs :func:`verify_product_spec`, prints the verdict and exits 1
    (FAIL) or 3 (INCONCLUSIVE)."""
    import sys

    from ..textsafe import for_terminal

    for opt in UNSUPPORTED:
        if getattr(args, opt, None):
            raise UsageError(
                f"--{opt}: not supported on product specs yet (verify runs the sampled "
                f"feasibility check only); drop --{opt}"
            )
    if getattr(args, "workers", 1) != 1:
        raise UsageError("--workers: product specs are verified in one process; drop --workers")
    if getattr(args, "falsify_evaluations", None):
        raise UsageError(
            "--falsify-evaluations: falsification does not run on product specs yet; drop it"
        )
    if not getattr(args, "quiet", False):
        print("verify: sampled feasibility on the product (the only check yet)", file=sys.stderr)
    rep = verify_product_spec(spec, samples=args.samples, seed=args.seed)
    f = rep["feasibility"]
    print(f"verify {for_terminal(args.target)}: {for_terminal(repr(spec.name))}")
    box = f["position_box"]
    print(
        f"feasibility  {rep['verdict']}: {f['samples']} of "
        f"{f['drawn']} drawn states in the safe set, {f['infeasible']} infeasible, min margin "
        f"{f['min_margin']:.4g} (seed {f['seed']}, |v| <= {f['velocity_bound']:g} per body"
        + ("" if box is None else f", free positions in {box[0]}..{box[1]}")
        + ")"
    )
    for c in f["counterexamples"]:
        print(f"counterexample margin {c['margin']:.4g}: q {c['q']} v {c['v']} t {c['t']:g}")
    print(f"not run      {', '.join(rep['not_run'])} (not supported on products yet)")
    print(f"verdict      {rep['verdict']}: {rep['reason']}")
    if json_path is not None:
        from ..io import write_json

        write_json(json_path, rep)
    return 1 if rep["verdict"] == "FAIL" else 3
