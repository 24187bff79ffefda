"""Sampling verification on products (``geocbf_spec.verify.product.sample_feasibility``)."""

from __future__ import annotations

import numpy as np
import pytest

from geocbf_spec.compiler.feasibility import hard_rows_feasibility
from geocbf_spec.controller import Controller
from geocbf_spec.errors import UsageError
from geocbf_spec.manifolds import R3, S2
from geocbf_spec.manifolds.product import ProductManifold
from geocbf_spec.product_examples import se3_docking
from geocbf_spec.products import constraint_set, product_reference
from geocbf_spec.reference import constant_reference
from geocbf_spec.rows import CLFParams, evaluate_rows
from geocbf_spec.shapes import Ball
from geocbf_spec.shapes.product import OnBody, Separation
from geocbf_spec.verify.product import sample_feasibility

BOX = (np.full(3, -2.0), np.full(3, 2.0))


def two_bodies(cons):
    man = ProductManifold([("m", R3(1.0)), ("bob", S2(1.0, 1.0))])
    ref = product_reference(
        man, {"m": constant_reference([1.0, 0, 0], 3), "bob": constant_reference([0, 0, -1.0], 3)}
    )
    return Controller(man, constraint_set(cons(man)), CLFParams(4.0, 1.0, 1.0), ref)


def test_separation_alone_is_feasible_with_a_large_box():
    ctrl = two_bodies(lambda man: [(["apart"], Separation(man, "all", 0.3), 2.0, 10.0)])
    res = sample_feasibility(ctrl, 4000, velocity_bound=2.0, position_box=BOX, input_bound=1e3)
    assert res.drawn == 4000 and 0 < res.samples < 4000  # some states are inside the keep-out
    assert res.infeasible == 0 and res.min_margin > 0 and res.counterexamples == []


def test_keep_inside_centre_of_one_body_is_found_infeasible():
    """MATH.md 6: at the centre of a keep-inside ball the row is -|v|^2 + mu (gamma b)^3 >= 0
    for every input; verify on the product finds those states, and each counterexample is
    certified infeasible by the QP layer."""

    def cons(man):
        ball = Ball(R3(1.0), [[0.0, 0.0, 0.0]], [0.5 * 1.5**2], [1.0])
        return [(["room"], OnBody(man, "m", ball), 1.0, 0.05)]

    ctrl = two_bodies(cons)
    res = sample_feasibility(ctrl, 20000, velocity_bound=3.0, position_box=BOX, input_bound=5.0)
    assert res.infeasible > 0 and res.min_margin < 0
    man = ctrl.manifold
    for cex in res.counterexamples:
        q, v = man.stack(cex["q"], cex["v"])
        rows = evaluate_rows(man, ctrl.constraints, ctrl.clf, q, v, ctrl.reference(0.0))
        assert np.all(rows.g >= 0) and man.residual(q, v) < 1e-9
        lo, hi = np.full(man.input_dim, -5.0), np.full(man.input_dim, 5.0)
        ok, _ = hard_rows_feasibility(
            rows.phi0, rows.phi1 + ctrl.constraints.mu * rows.h**3, (lo, hi)
        )
        assert ok is False


def test_se3_docking_sampling_runs_on_twelve_dimensional_states():
    ctrl, *_ = se3_docking()
    res = sample_feasibility(
        ctrl, 3000, velocity_bound=0.5, position_box=(np.full(3, -6.0), np.full(3, 6.0))
    )
    assert res.samples > 0 and np.isfinite(res.min_margin)


def test_sample_feasibility_refuses_bad_input():
    ctrl = two_bodies(lambda man: [])
    with pytest.raises(UsageError, match="input_bound"):
        sample_feasibility(ctrl, 10, velocity_bound=1.0, position_box=BOX)
    with pytest.raises(UsageError, match="position_box"):
        sample_feasibility(ctrl, 10, velocity_bound=1.0, input_bound=1.0)
