"""``geocbf check`` of a product spec (SPEC.md "Product systems", MATH.md section 9).

:func:`geocbf_spec.cli.cmd_check` hands a :class:`~geocbf_spec.spec.product.ProductSpec` (told
apart by the spec layer, :func:`geocbf_spec.load_any_spec`) to :func:`check_product`; simulate
runs products through the same command code as single bodies
(:func:`geocbf_spec.api.simulate_product_spec`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .textsafe import for_terminal

__all__ = ["check_product"]


def _fmt(x: Any) -> str:
    return np.array2string(
        np.asarray(x, dtype=float), precision=4, suppress_small=True, max_line_width=200
    )


def check_product(spec_path: Any, spec: Any) -> int:
    """Build ``spec`` (a validated ProductSpec), print its summary and initial rows; 0."""
    from .products import build_product
    from .rows import evaluate_rows
    from .verify.cli import FALLBACK_MEANING

    ctrl, q0, v0 = build_product(spec)
    man = ctrl.manifold
    ref0 = ctrl.reference(0.0)
    rows = evaluate_rows(man, ctrl.constraints, ctrl.clf, q0, v0, ref0, 0.0)
    c1 = ctrl.clf.c1(float(np.linalg.eigvalsh(man.M)[0]))
    print(f"spec      {for_terminal(spec_path)}: {for_terminal(repr(spec.name))} -- OK")
    print(f"system    {for_terminal(man.name)} (n = {man.input_dim} inputs)")
    bounds = ctrl.bounds
    print(
        f"control   {ctrl.kind} (kp={ctrl.kp:g}, kd={ctrl.kd:g}), backend {ctrl.backend_name}, "
        f"fallback {ctrl.fallback}, bounds "
        f"{'none' if bounds is None else _fmt(bounds[0]) + '..' + _fmt(bounds[1])}"
    )
    print(
        f"fallback  {ctrl.fallback}: where the QP is infeasible, {FALLBACK_MEANING[ctrl.fallback]}"
    )
    print(
        f"CLF       alpha={ctrl.clf.alpha:g} eps={ctrl.clf.eps:g} eta={ctrl.clf.eta:g}  "
        f"c1={c1:.4g} (> 0: V is positive definite; one CLF, the sum of the bodies')"
    )
    print(f"initial   V={float(rows.V):.6g}  tracking error {float(man.distance(q0, ref0.p)):.4g}")
    cs = ctrl.constraints
    if cs.size == 0:
        print("constraints: none")
    else:
        print(f"{'constraint':<24}{'gamma':>8}{'mu':>8}{'g(x0)':>12}{'h(x0)':>12}  shape")
        degree = [2] * cs.size
        for blk in cs.blocks:
            for i in blk.index:
                degree[int(i)] = blk.shape.relative_degree
        for i in range(cs.size):
            gamma = f"{cs.gamma[i]:>8.3g}" if degree[i] == 2 else f"{'-':>8}"  # speed: h = g
            print(
                f"{for_terminal(cs.names[i]):<24}{gamma}{cs.mu[i]:>8.3g}"
                f"{float(rows.g[i]):>12.5g}{float(rows.h[i]):>12.5g}  "
                f"{for_terminal(cs.describe(i))}"
            )
    print("initial state is in the interior of the safe set (Prop. 2 (i)): every g >= 0, h > 0")
    if cs.size:
        from .compiler.feasibility import hard_rows_feasibility
        from .errors import SpecError

        ok, detail = hard_rows_feasibility(
            rows.phi0, rows.phi1 + cs.mu * rows.h**3, bounds, input_dim=man.input_dim
        )
        if ok is False:  # as load_spec refuses a single-body spec (geocbf_spec.api)
            raise SpecError(
                "constraints: the constraints are incompatible at the initial state: no input "
                f"satisfies every CBF row phi0_i.u + phi1_i + mu_i h_i^3 >= 0 ({detail}), so "
                "the QP is infeasible at t = 0; widen the input bounds, move the initial state "
                "or change gamma / mu",
                path="constraints",
            )
        state = "feasible" if ok else f"undecided ({detail})"
        print(f"QP        the hard rows at the initial state: {state}")
    return 0
