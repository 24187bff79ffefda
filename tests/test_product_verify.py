"""Verification of product systems (``geocbf_spec.verify.product``): sampled feasibility, the
singular set D per constraint, the Lipschitz audit with closed loops and the verdict."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from geocbf_spec.compiler.feasibility import hard_rows_feasibility
from geocbf_spec.controller import Controller
from geocbf_spec.errors import UsageError
from geocbf_spec.manifolds import R3, S2, SO3
from geocbf_spec.manifolds.product import SE3, ProductManifold
from geocbf_spec.product_examples import se3_docking
from geocbf_spec.products import build_product, constraint_set, product_reference
from geocbf_spec.reference import constant_reference
from geocbf_spec.rows import CLFParams, evaluate_rows
from geocbf_spec.shapes import Ball
from geocbf_spec.shapes.product import OnBody, Separation
from geocbf_spec.spec.product import load_product_spec, loads_product_spec
from geocbf_spec.tolerances import DEFAULT
from geocbf_spec.verify.draws import perturb
from geocbf_spec.verify.product import (
    ProductVerifyContext,
    on_d_states,
    owned_slices,
    sample_feasibility,
    verify_product_spec,
)
from geocbf_spec.verify.sampling import state_distance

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


# ------------------------------------------------------------------ verify_product_spec (item 3)
SPECS = Path(__file__).resolve().parents[1] / "specs" / "products"
FAST = dict(lipschitz_pairs=12, on_d_samples=200, closed_loops=1, falsify_evaluations=0)

ROOM = """
name: room-and-partner
system:
  manifold: product
  bodies:
    - {name: a, manifold: R3, mass: 1.0}
    - {name: b, manifold: R3, mass: 1.0}
reference:
  a: {kind: constant, point: [0.5, 0.0, 0.0]}
  b: {kind: constant, point: [-0.5, 0.0, 0.0]}
initial:
  a: {q: [0.4, 0.0, 0.0]}
  b: {q: [-0.4, 0.0, 0.0]}
constraints:
  - {name: room, body: a, shape: ball, center: [0.0, 0.0, 0.0], radius: 1.5, keep: inside,
     gamma: 1.0, mu: MU}
  - {name: apart, shape: separation, bodies: all, distance: 0.3, gamma: 2.0, mu: 10.0}
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp: {input_bounds: {max_abs: 5.0}}
controller: {kind: safety_filter, kp: 4.0, kd: 3.0}
simulation: {t_final: 2.0, dt: 0.01}
"""

FREE = """
name: free-pair
system:
  manifold: product
  bodies:
    - {name: a, manifold: R3, mass: 1.0}
    - {name: b, manifold: S2, mass: 1.0, length: 1.0, gravity: 9.81}
reference:
  a: {kind: constant, point: [1.0, 0.0, 0.0]}
  b: {kind: constant, point: [0.0, 0.0, -1.0]}
initial:
  a: {q: [0.0, 0.0, 0.0]}
  b: {q: [0.0, 0.6, -0.8]}
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
simulation: {t_final: 2.0, dt: 0.01}
"""


def test_team_swap_lipschitz_flags_the_chatter_with_its_states():
    """The team's CLF-CBF-QP chatters between its +-5 N bounds (plots_product's 90 jumps):
    the closed loop from the initial state has reversals, the check is flagged with the states
    where u jumps (per body, with the active rows either side) and the verdict is no PASS."""
    rep = verify_product_spec(load_product_spec(SPECS / "team_swap_8.yaml"), samples=500, **FAST)
    lip = rep["lipschitz"]
    assert lip["status"] == "INCONCLUSIVE" and lip["flagged"] == ["chatter"]
    assert "closed-loop chatter" in lip["summary"] and "initial state" in lip["summary"]
    (loop,) = lip["closed_loops"]["loops"]
    assert loop["chatter"] and loop["reversals"] >= 5 and loop["jumps"] >= loop["reversals"]
    thr = lip["closed_loops"]["jump_threshold"]
    assert thr == pytest.approx(1.0)  # 10 % of the 10 N wide box
    assert loop["switch_kinds"]["bound"] > 0  # the bounds switch on and off
    states = loop["switch_states"]
    assert states and all(w["du"] > thr for w in states)
    assert sorted(states[0]["x"]["q"]) == [f"agent{k}" for k in range(8)]
    assert any("<= upper" in r or ">= lower" in r for w in states for r in w["active_before"])
    assert rep["verdict"] == "INCONCLUSIVE" and rep["checks"]["feasibility"] == "INCONCLUSIVE"


def test_team_swap_separations_have_their_singular_set_outside_c():
    """D of a separation is {p_a = p_b}, where g = -d^2/2 exactly: no state of D is in C."""
    rep = verify_product_spec(load_product_spec(SPECS / "team_swap_8.yaml"), samples=200, **FAST)
    sing = rep["singular_set"]
    assert sing["status"] == "PASS" and len(sing["per_constraint"]) == 28
    for p in sing["per_constraint"]:
        (c,) = p["components"]
        assert c["component"] == "coincident" and c["expected_in_C"] is False
        assert c["in_C"] == 0 and not p["D_meets_C"] and not p["D_meets_boundary_of_C"]
        assert c["min_g_on_D"] == pytest.approx(-0.125) and c["max_g_on_D"] == pytest.approx(-0.125)


def test_one_body_singular_set_is_lifted_with_the_other_bodies_free():
    """D of a keep-inside room on body a is {p_a = centre} x (b anywhere). With b free, some of
    those states are in C (b away from a) and some are not (b within 0.3 of a): D meets C and
    its boundary. Fixing b where the shape's own sample puts it (the scene centre, on a) would
    leave every state outside C and miss both."""
    spec = loads_product_spec(ROOM.replace("MU", "1.0"))
    ctx = ProductVerifyContext(spec, 0, velocity_bound=1.0, input_bound=5.0)
    blk = ctx.constraints.blocks[0]
    (comp,) = blk.shape.singular_components(ctx.manifold)
    q, _, _ = on_d_states(ctx, blk.shape, comp, 400, 1)
    assert np.abs(q[:, :3]).max() == 0.0  # a on the centre
    assert np.ptp(q[:, 3:], axis=0).min() > 1.0  # b spread over the box
    assert np.abs(comp.sample(np.zeros((4, 0)), 0.0)[:, 3:]).max() == 0.0  # the shape's own: b on a
    rep = verify_product_spec(spec, samples=200, **FAST)
    (room,) = [p for p in rep["singular_set"]["per_constraint"] if p["constraint"] == "room"]
    c = room["components"][0]
    assert 0 < c["in_C"] < c["samples"] and room["D_meets_C"] and room["D_meets_boundary_of_C"]
    assert rep["singular_set"]["status"] in ("INCONCLUSIVE", "FAIL")


def test_keep_inside_centre_is_a_re_checked_counterexample_on_d():
    """MATH.md 6: at the room's centre the row is -|v_a|^2 + mu (gamma b)^3 >= 0 for every input;
    with mu = 0.05 and |v_a| up to 3 it fails: the D check FAILs with states on D in C, each one
    re-checked from its JSON state (rows recomputed, HiGHS margin negative)."""
    spec = loads_product_spec(ROOM.replace("MU", "0.05"))
    rep = verify_product_spec(spec, samples=300, **FAST)
    sing = rep["singular_set"]
    assert sing["status"] == "FAIL" and rep["verdict"] == "FAIL"
    ctrl, _, _ = build_product(spec)
    man, cs = ctrl.manifold, ctrl.constraints
    assert sing["counterexamples"]
    for c in sing["counterexamples"]:
        assert c["where"].startswith("on D_CBF,room") and c["linprog_margin"] < 0
        q, v = man.stack(c["q"], c["v"])
        assert np.abs(np.asarray(c["q"]["a"])).max() == 0.0
        rows = evaluate_rows(man, cs, ctrl.clf, q, v, ctrl.reference(c["t"]), c["t"])
        assert np.all(rows.g >= 0) and np.all(rows.h >= 0)
        ok, _ = hard_rows_feasibility(rows.phi0, rows.phi1 + cs.mu * rows.h**3, ctrl.bounds)
        assert ok is False


def test_a_product_without_constraints_can_pass_and_certify_says_why_not():
    """No hard rows: feasibility is exact, D is empty, the relaxed CLF-QP is Lipschitz: PASS,
    the only way to a PASS. --certify does not change it and says it cannot certify here."""
    spec = loads_product_spec(FREE)
    rep = verify_product_spec(spec, samples=200, certify=100, **FAST)
    assert rep["checks"] == {
        "feasibility": "PASS",
        "singular_set": "PASS",
        "lipschitz": "PASS",
        "initial_state": "PASS",
    }
    assert rep["verdict"] == "PASS" and rep["reason"] == "every check passed"
    bb = rep["certificate"]["branch_and_bound"]
    assert bb["status"] == "NOT_CERTIFIABLE" and bb["summary"].startswith("not certifiable here")


def test_pendulum_mass_is_lipschitz_and_inconclusive_on_sampling_alone():
    rep = verify_product_spec(load_product_spec(SPECS / "pendulum_mass.yaml"), samples=300, **FAST)
    assert rep["lipschitz"]["status"] == "PASS" and "flagged" not in rep["lipschitz"]
    assert rep["singular_set"]["status"] == "PASS"
    assert rep["checks"]["feasibility"] == "INCONCLUSIVE" and rep["verdict"] == "INCONCLUSIVE"


def test_owned_slices_of_an_se3_part_and_perturbation_distance():
    man = ProductManifold([("m", R3(1.0)), ("sat", SE3(2.0, [1.0, 2.0, 3.0], "body"))])
    inner = OnBody(man.body_manifolds[1], "attitude", Ball(SO3([1.0, 2.0, 3.0]), [np.eye(3)],
                                                              [0.5], [-1.0]))  # fmt: skip
    own = owned_slices(man, OnBody(man, "sat", inner))
    assert own == (slice(6, 15), slice(6, 9))  # sat's attitude: after m (3) and its position (3)
    assert owned_slices(man, Separation(man, "all", 0.1)) is None
    rng = np.random.default_rng(1)
    q = man.point_from_cube(rng.random((50, man.cube_dim)), BOX)
    v = man.tangent_from_cube(q, rng.random((50, man.dim)), 1.0)
    for rho in (1e-2, 1e-4):
        ctx = SimpleNamespace(manifold=man, tol=DEFAULT)  # perturb reads these two only
        q2, v2 = perturb(ctx, q, v, rho, rng.random((50, 2 * man.dim + 1)))
        d = state_distance(man, q, v, q2, v2)
        assert np.allclose(d, rho, rtol=0.05) and man.residual(q2, v2).max() < 1e-9


def test_falsification_on_the_product_finds_re_checked_states_of_c():
    """se3_docking: the descent from states of C reaches states where the Sun row cannot be
    kept with the torque bound; each is in C (rows recomputed) and HiGHS confirms it."""
    spec = load_product_spec(SPECS / "se3_docking.yaml")
    opts = {**FAST, "falsify_evaluations": 20000}
    rep = verify_product_spec(spec, samples=300, **opts)
    fb = rep["feasibility"]["falsification"]
    assert fb["found"] > 0 and fb["evaluations"] <= 20000 and "falsification" not in rep["not_run"]
    ctrl, _, _ = build_product(spec)
    man, cs = ctrl.manifold, ctrl.constraints
    for c in fb["counterexamples"]:
        assert c["linprog_margin"] < 0 and c["where"].startswith("falsification")
        q, v = man.stack(c["q"], c["v"])
        rows = evaluate_rows(man, cs, ctrl.clf, q, v, ctrl.reference(c["t"]), c["t"])
        assert np.all(rows.g >= 0) and np.all(rows.h >= 0) and man.residual(q, v) < 1e-9
    assert rep["checks"]["feasibility"] == "FAIL"
    # the single-body search and its block (verify/falsification.py): the same keys
    assert set(fb) == set(GOLDEN["feasibility"]["falsification"])
    assert set(fb["min_state"]) == {"t", "q", "v"} and set(fb["min_state"]["q"]) == {
        "position",
        "attitude",
    }


GOLDEN_DIR = Path(__file__).resolve().parent / "data" / "verify_golden"
GOLDEN = json.loads((GOLDEN_DIR / "paper_fig3_spherical_pendulum.json").read_text("utf-8"))
"""A single-body verify report (Fig. 3): the product blocks come from the same code."""


def test_product_lipschitz_block_is_the_single_body_audit():
    """verify/product.py runs the single-body audit (lipschitz.lipschitz_audit, closed_loops,
    loop_stats): the block, its closed loops, loops, pairs and probes have the single-body keys,
    with the states per body."""
    rep = verify_product_spec(load_product_spec(SPECS / "pendulum_mass.yaml"), samples=300, **FAST)
    lip, one = rep["lipschitz"], GOLDEN["lipschitz"]
    assert set(lip) == set(one)
    assert set(lip["closed_loops"]) == set(one["closed_loops"])
    assert set(lip["closed_loops"]["loops"][0]) == set(one["closed_loops"]["loops"][0])
    assert lip["worst_pairs"] and lip["jump_probes"]
    assert set(lip["worst_pairs"][0]) == set(one["worst_pairs"][0])
    assert set(lip["jump_probes"][0]) == set(one["jump_probes"][0])
    for x in (lip["worst_pairs"][0]["x"], lip["jump_probes"][0]["x_prime"]):
        assert set(x) == {"t", "q", "v"} and set(x["q"]) == {"bob", "mass"}
    assert lip["pairs"] > 0 and lip["base_states"] == FAST["lipschitz_pairs"]


@pytest.mark.parametrize("man", [R3(1.0), S2(1.0, 1.0), SO3([1.0, 2.0, 3.0])], ids=lambda m: m.name)
def test_perturb_keeps_a_body_s_own_unit_directions_bit_for_bit(man):
    """draws.perturb is shared with products (which rescale their direction onto the unit
    sphere); on one body it is the single-body formula to the bit: tangent_from_cube with the
    first coordinate 1 is already a unit vector and is not re-rounded."""
    rng = np.random.default_rng(3)
    q = man.point_from_cube(rng.random((200, man.cube_dim)), BOX)
    v = man.tangent_from_cube(q, rng.random((200, man.dim)), 2.0)
    U = rng.random((200, 2 * man.dim + 1))
    d = man.dim
    Uq, Uv = U[:, :d].copy(), U[:, d : 2 * d].copy()
    Uq[:, 0] = Uv[:, 0] = 1.0
    dq, dv = man.tangent_from_cube(q, Uq, 1.0), man.tangent_from_cube(q, Uv, 1.0)
    ang = 0.5 * np.pi * U[:, 2 * d]
    q_old = man.retract(q, 1e-3 * np.cos(ang)[:, None] * dq)
    v_old = man.tangent_project(q_old, v + 1e-3 * np.sin(ang)[:, None] * dv)
    q2, v2 = perturb(SimpleNamespace(manifold=man, tol=DEFAULT), q, v, 1e-3, U)
    assert np.array_equal(q2, q_old) and np.array_equal(v2, v_old)
    assert (np.linalg.norm(dq, axis=-1) != 1.0).any()  # normalising would have changed bits


def test_falsify_start_states_and_search_take_the_product_s_shapes():
    """verify/falsify.py on a product context (pendulum_mass: S2 x R3, 6 inputs, a position box
    for the mass): the starts carry 6-vector velocities (the boundary and box starts were 3-vector
    zeros) and the search runs with the box (it bounded the flattened point by a 3-vector box);
    a product has no single free position, so the box adds no rows there."""
    from geocbf_spec.verify.draws import draw_in_c
    from geocbf_spec.verify.falsify import _box_entries, falsify, start_states

    ctx = ProductVerifyContext(
        load_product_spec(SPECS / "pendulum_mass.yaml"), 0, velocity_bound=1.0, input_bound=5.0
    )
    man = ctx.manifold
    assert ctx.domain.box is not None and _box_entries(man, ctx.domain.box) is None
    none = (np.zeros((0, *man.point_shape)), np.zeros((0, man.input_dim)), np.zeros(0))
    starts = start_states(ctx, none, draw_in_c(ctx, 11, 16)[:3], 8)
    assert starts.v.shape == (starts.q.shape[0], man.input_dim) == (starts.q.shape[0], 6)
    assert {"states of C", "boundary g = 0", "velocity corners +-bound e_k"} <= set(starts.kinds)
    res = falsify(ctx, starts, 4000)
    assert res is not None and res.starts > 0 and res.evaluations <= 4000
    assert man.residual(res.q, res.v).max() < 1e-9
    r = ctx.rows(res.q, res.v, 0.0)
    assert (r.g >= 0).all() and (r.h >= 0).all()  # every end is in C


def test_falsify_box_rows_bound_the_position_of_a_single_body():
    from geocbf_spec.verify.falsify import _box_entries

    box = (np.full(3, -1.0), np.full(3, 1.0))
    assert _box_entries(R3(1.0), box) == (slice(0, 3), 1.0)
    assert _box_entries(S2(1.0, 2.0), box) is None  # the bob's position is not free
    assert _box_entries(SO3([1.0, 2.0, 3.0]), box) is None and _box_entries(R3(1.0), None) is None
