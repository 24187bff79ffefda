"""Rows, steps and closed loops on product systems (issue 14, MATH.md section 9).

* finite differences of V, g and h along the product flow match the rows (``dV/dt = psi0.u +
  psi1``, ``dg/dt = h - gamma g``, ``dh/dt = phi0.u + phi1``) to 1e-6 relative, for a body of
  every manifold (R3, S2, SO3, SE3 with a body-frame force), shapes lifted onto one body (and
  onto one part of an SE3 body) and the cross-body ``separation``;
* rows of a one-body constraint have zeros in the other bodies' input columns;
* a product of one body equals that body's system to 1e-12: rows, steps, closed loops.
"""

from __future__ import annotations

import numpy as np
import pytest
from cases import make_manifold, rk4_flow
from test_product_manifold import J, make_product, product_reference, states

from geocbf_spec.controller import CONTROLLER_KINDS, Controller
from geocbf_spec.errors import UsageError
from geocbf_spec.lie import exp_so3
from geocbf_spec.manifolds import R3, SO3, dot, matvec
from geocbf_spec.manifolds.product import SE3, ProductManifold
from geocbf_spec.products import constraint_set
from geocbf_spec.products import product_reference as stack_reference
from geocbf_spec.reference import constant_reference, make_reference
from geocbf_spec.rows import CLFParams, ConstraintSet, ShapeBlock, evaluate_rows
from geocbf_spec.shapes import Ball
from geocbf_spec.shapes.euclid import Cylinder, HalfSpace
from geocbf_spec.shapes.pointing import Pointing
from geocbf_spec.shapes.product import OnBody, Separation, separation_pairs
from geocbf_spec.shapes.speed import Speed
from geocbf_spec.simulate import simulate


def team():
    """R3 mass, S2 pendulum, SO3 body (RKMK) and SE3 body (body force): every body manifold."""
    return make_product("R3xS2xSO3xSE3")


def team_constraints(man):
    se3 = man.body_manifolds[3]
    a = make_manifold("R3")
    return constraint_set(
        [
            (["a_ball"], OnBody(man, "a", Ball(a, [[0.5, 0.0, 0.2]], [0.3], [-1.0])), 2.0, 5.0),
            (["a_wall"], OnBody(man, "a", HalfSpace([[1.0, 0.5, 0.0]], [4.0])), 1.5, 3.0),
            (
                ["p_cone"],
                OnBody(man, "p", Ball(man.body_manifolds[1], [[0, 0, -1.0]], [0.6], [1.0])),
                1.0,
                2.0,
            ),
            (
                ["r_sun"],
                OnBody(man, "r", Pointing([[0, 0, 1.0]], [[1.0, 0, 0]], [0.5], [-1.0])),
                1.0,
                4.0,
            ),
            (
                ["s_pillar"],
                OnBody(
                    man,
                    "s",
                    OnBody(
                        se3, "position", Cylinder([[0.3, 0.1, 0]], [[0, 0.2, 1.0]], [0.4], [-1.0])
                    ),
                ),
                2.0,
                6.0,
            ),
            (
                ["s_sensor"],
                OnBody(
                    man,
                    "s",
                    OnBody(se3, "attitude", Pointing([[0, 1.0, 0]], [[0, 0, 1.0]], [0.7], [-1.0])),
                ),
                1.2,
                3.0,
            ),
            (["a_speed"], OnBody(man, "a", Speed([2.5])), 0.0, 2.0),
            (["s_speed"], OnBody(man, "s", Speed([4.0])), 0.0, 2.0),
            (["ap", "as", "ps"], Separation(man, "all", [0.4, 0.5, 0.3]), 2.0, 5.0),
        ]
    )


def fd_check(man, cs, clf, ref, n=60, seed=0):
    rng = np.random.default_rng(seed)
    q0, xi0 = states(man, rng, n, 2.0)
    u = rng.uniform(-3, 3, (n, man.input_dim))
    t0, h = 0.3, 1e-5

    def accel(t, q, xi):
        return man.drift(q, xi) + matvec(man.input_matrix(q), u)

    qp_, xip = rk4_flow(man, q0, xi0, accel, t0, h, 4)
    qm_, xim = rk4_flow(man, q0, xi0, accel, t0, -h, 4)
    r0 = evaluate_rows(man, cs, clf, q0, xi0, ref(t0), t0)
    rp = evaluate_rows(man, cs, clf, qp_, xip, ref(t0 + h), t0 + h)
    rm = evaluate_rows(man, cs, clf, qm_, xim, ref(t0 - h), t0 - h)

    def close(fd, exact):
        scale = np.maximum(1.0, np.abs(exact))
        assert np.all(np.abs(fd - exact) <= 1e-6 * scale), np.abs(fd - exact).max()

    close((rp.V - rm.V) / (2 * h), dot(r0.psi0, u) + r0.psi1)
    dh = (rp.h - rm.h) / (2 * h)
    close(dh, np.einsum("slk,sk->sl", r0.phi0, u) + r0.phi1)
    dg = (rp.g - rm.g) / (2 * h)
    deg2 = cs.gamma > 0
    close(dg[:, deg2], (r0.h - cs.gamma * r0.g)[:, deg2])
    return r0


def test_rows_match_finite_differences_on_every_body_manifold_and_shape():
    man = team()
    cs = team_constraints(man)
    ref = product_reference(man, np.random.default_rng(1))
    r0 = fd_check(man, cs, CLFParams(4.0, 0.7, 1.0), ref)
    # one-body rows have zeros in the other bodies' input columns; separation rows only in the
    # two bodies' columns
    cols = {name: man.input_slice(j) for j, name in enumerate(man.body_names)}
    owner = {
        "a_ball": "a",
        "a_wall": "a",
        "p_cone": "p",
        "r_sun": "r",
        "s_pillar": "s",
        "s_sensor": "s",
        "a_speed": "a",
        "s_speed": "s",
    }
    for i, name in enumerate(cs.names):
        if name in owner:
            mask = np.ones(man.input_dim, bool)
            mask[cols[owner[name]]] = False
            assert np.all(r0.phi0[:, i, mask] == 0.0)
            assert np.abs(r0.phi0[:, i, ~mask]).max() > 0
    i_ap = cs.names.index("ap")
    assert np.all(r0.phi0[:, i_ap, cols["r"]] == 0.0) and np.all(r0.phi0[:, i_ap, cols["s"]] == 0)


@pytest.mark.parametrize("name", ["SE3-world", "SE3-body"])
def test_se3_rows_match_finite_differences(name):
    """SE3 alone: position shapes on the R3 part, attitude shapes on the SO3 part; V of the
    body-frame force coupling."""
    man = make_product(name)
    cs = constraint_set(
        [
            (
                ["keep_out"],
                OnBody(man, "position", Ball(R3(1.0), [[0.2, 0, 0]], [0.5], [-1.0])),
                2.0,
                10.0,
            ),
            (["floor"], OnBody(man, "position", HalfSpace([[0, 0, -1.0]], [3.0])), 1.0, 2.0),
            (
                ["sun"],
                OnBody(man, "attitude", Pointing([[0, 0, 1.0]], [[1.0, 0, 0]], [0.6], [-1.0])),
                1.0,
                5.0,
            ),
            (["tilt"], OnBody(man, "attitude", Ball(SO3(J), [np.eye(3)], [1.2], [1.0])), 1, 2),
        ]
    )
    ref = product_reference(man, np.random.default_rng(4))
    fd_check(man, cs, CLFParams(3.0, 0.5, 1.0), ref)


def test_separation_with_a_pendulum_bob():
    """The bob of an S2 pendulum is at l q: separation from an R3 mass uses that position."""
    man = make_product("R3xS2")
    sep = Separation(man, [("mass", "bob")], 0.3)
    assert sep.scales.tolist() == [[1.0, 0.8]]
    cs = constraint_set([(["apart"], sep, 2.0, 5.0)])
    ref = product_reference(man, np.random.default_rng(2))
    fd_check(man, cs, CLFParams(4.0, 0.5, 1.0), ref)
    q = man.stack({"mass": [0.0, 0.0, -0.8], "bob": [0.0, 0.0, -1.0]})
    assert np.isclose(sep.values(man, 0.0, q)[0], -0.5 * 0.3**2)  # bob at (0, 0, -0.8)


def test_separation_validation_names_the_body():
    man = ProductManifold([("a", R3(1.0)), ("b", R3(1.0)), ("rot", SO3(J))])
    assert separation_pairs(man, "all") == [(0, 1)]  # the SO3 body has no position
    with pytest.raises(UsageError, match="unknown body 'zz'"):
        Separation(man, [("a", "zz")], 1.0)
    with pytest.raises(UsageError, match="'rot' \\(SO3\\) has no position"):
        Separation(man, [("a", "rot")], 1.0)
    with pytest.raises(UsageError, match="listed twice"):
        Separation(man, [("a", "b"), ("b", "a")], 1.0)
    with pytest.raises(UsageError, match="paired with itself"):
        Separation(man, [("a", "a")], 1.0)
    with pytest.raises(UsageError, match="positive"):
        Separation(man, "all", -1.0)
    with pytest.raises(UsageError, match="product manifold"):
        OnBody(R3(1.0), 0, HalfSpace([[1.0, 0, 0]], [1.0]))


# ----------------------------------------------------------- a product of one body == the body
def _one_body_cases():
    r3, s2, so3 = make_manifold("R3"), make_manifold("S2"), make_manifold("SO3")
    yield (
        "R3",
        r3,
        lambda: Ball(r3, [[0.6, 0.2, 0.0], [0.0, 0.0, 0.0]], [0.1, 4.0], [-1.0, 1.0]),
        constant_reference([1.0, 0.5, -0.2], 3),
        (np.array([-1.0, 0.0, 0.1]), np.array([0.5, 0.2, 0.0])),
    )
    yield (
        "S2",
        s2,
        lambda: Ball(s2, [[0.0, 0.0, -1.0]], [0.8], [1.0]),
        make_reference(
            type(
                "C",
                (),
                {
                    "kind": "circle",
                    "axis": [0, 0, -1.0],
                    "half_angle": 0.6,
                    "rate": 1.0,
                    "phase": 0.0,
                },
            )()
        ),
        (np.array([0.0, np.sin(0.3), -np.cos(0.3)]), np.array([0.5, 0.0, 0.0])),
    )
    yield (
        "SO3",
        so3,
        lambda: Pointing([[0, 0, 1.0]], [[1.0, 0, 0]], [0.5], [-1.0]),
        constant_reference(exp_so3(np.array([0.0, 0.0, 1.0])), 3),
        (exp_so3(np.array([0.0, -0.4, 0.0])), np.array([0.2, 0.1, 0.0])),
    )


@pytest.mark.parametrize("case", list(_one_body_cases()), ids=lambda c: c[0])
def test_a_product_of_one_body_equals_the_body(case):
    _, body, make_shape, ref, (q0, v0) = case
    prod = ProductManifold([("x", body)])
    shape = make_shape()
    k = shape.size
    names = tuple(f"c{i}" for i in range(k))
    gam, mu = np.full(k, 2.0), np.full(k, 8.0)
    cs_b = ConstraintSet(
        names, sign=shape.sign, gamma=gam, mu=mu, blocks=(ShapeBlock(shape, np.arange(k)),)
    )
    lifted = OnBody(prod, "x", shape)
    cs_p = ConstraintSet(
        names, sign=lifted.sign, gamma=gam, mu=mu, blocks=(ShapeBlock(lifted, np.arange(k)),)
    )
    ref_p = stack_reference(prod, {"x": ref})
    clf = CLFParams(4.0, 0.6, 1.0)
    qp0 = prod.stack({"x": q0})
    bounds = (np.full(3, -30.0), np.full(3, 30.0))
    for kind in CONTROLLER_KINDS:
        cb = Controller(body, cs_b, clf, ref, kind=kind, bounds=bounds, compiled=False)
        # the numpy paths of both (tests/test_fast_product.py pins the compiled product step)
        cp = Controller(prod, cs_p, clf, ref_p, kind=kind, bounds=bounds, compiled=False)
        rb, rp = cb.evaluate(0.2, q0, v0), cp.evaluate(0.2, qp0, v0)
        for f in ("V", "psi0", "psi1", "u_ff", "g", "h", "phi0", "phi1", "e_q", "e_v"):
            assert np.allclose(getattr(rp, f), getattr(rb, f), rtol=1e-12, atol=1e-12), f
        sb, sp = cb.step(0.2, q0, v0), cp.step(0.2, qp0, v0)
        assert sb.status == sp.status
        assert np.allclose(sp.u, sb.u, rtol=1e-12, atol=1e-12)
        tb = simulate(cb, t_final=0.3, dt=1e-3, q0=q0, v0=v0)
        tp = simulate(cp, t_final=0.3, dt=1e-3, q0=qp0, v0=v0)
        assert np.allclose(tp.q.reshape(tb.q.shape), tb.q, rtol=1e-12, atol=1e-12)
        assert np.allclose(tp.v, tb.v, rtol=1e-12, atol=1e-12)
        assert np.allclose(tp.u, tb.u, rtol=1e-12, atol=1e-12)


def test_simulate_keeps_every_so3_and_s2_part_on_its_manifold():
    """A QP closed loop of the four-body team: every S2 and SO3 (SE3 attitude) part stays on
    its manifold to 1e-9 (structure-preserving per body: S2 as (q, w), SO3 by RK4 on R's
    entries or RKMK4)."""
    man = team()
    cs = team_constraints(man)
    ref = stack_reference(
        man,
        {
            "a": constant_reference([1.0, 0.0, 0.0], 3),
            "p": constant_reference([0.0, 0.6, -0.8], 3),
            "r": constant_reference(exp_so3(np.array([0.0, 0.0, 2.0])), 3),
            "s": (
                constant_reference([0.0, 0.0, 1.5], 3),
                constant_reference(exp_so3(np.array([0.5, 0.0, 0.0])), 3),
            ),
        },
    )
    q0, v0 = man.stack(
        {
            "a": [-1.0, 0.0, 0.0],
            "p": [0.0, 0.0, -1.0],
            "r": np.eye(3),
            "s": ([1.5, 1.5, 0.0], np.eye(3)),
        },
        {"a": [0, 0, 0], "p": [0.3, 0, 0], "r": [0, 0.2, 0], "s": ([0, 0, 0], [0.1, 0, 0])},
    )
    ctrl = Controller(man, cs, CLFParams(4.0, 0.5, 1.0), ref, kind="clf_cbf_qp", lam=100.0)
    assert ctrl.evaluate(0.0, q0, v0).phi0.shape == (cs.size, man.input_dim)
    res = simulate(ctrl, t_final=1.0, dt=1e-3, q0=q0, v0=v0)
    assert res.stop_reason == "completed"
    assert res.manifold_error.max() < 1e-9
    assert res.g.min() >= -1e-9  # safe on every constraint
    parts = [man.point_part(res.q, j) for j in range(man.size)]
    bob = parts[1]
    assert np.abs(np.linalg.norm(bob, axis=-1) - 1).max() < 1e-9
    for R in (parts[2], man.body_manifolds[3].point_part(parts[3], 1)):
        assert np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max() < 1e-9
    assert np.allclose(res.u.shape, (len(res.t), man.input_dim))


def test_se3_body_frame_feed_forward_tracks_a_moving_reference():
    """With u = u_ff only (PD gains tiny), an SE3 body started on its reference with a body
    force stays on it: u_ff's force part is m R^T (a_d - g_vec)."""
    man = SE3(3.0, J, "body", (0.0, 0.0, -9.81))

    def sig(a, w):
        return type(
            "S",
            (),
            {
                "offset": 0.0,
                "rate": 0.0,
                "terms": [type("T", (), {"amplitude": a, "frequency": w, "phase": 0.0})()],
            },
        )()

    pos = make_reference(
        type(
            "R", (), {"kind": "sines", "x": sig(1.0, 0.5), "y": sig(0.5, 0.8), "z": sig(0.2, 1.1)}
        )()
    )
    att = make_reference(
        type("R", (), {"kind": "spin", "attitude": None, "omega": [0.1, 0.3, -0.2]})()
    )
    ref = stack_reference(man, (pos, att))
    r0 = ref(0.0)
    ctrl = Controller(
        man,
        ConstraintSet((), sign=[], gamma=[], mu=[], blocks=()),
        CLFParams(4.0, 0.5, 1.0),
        ref,
        kind="geometric_pd",
        kp=1e-9,
        kd=1e-9,
    )
    res = simulate(ctrl, t_final=2.0, dt=1e-3, q0=r0.p, v0=r0.xi)
    assert res.tracking_error.max() < 1e-6


def test_batch_step_equals_single_steps_and_per_body_weights_and_bounds():
    """``batch.step_batch`` on a product equals ``step`` state by state; ``block_weight`` and
    ``stack_bounds`` assemble per-body ``H`` and input bounds of the stacked input."""
    from geocbf_spec.batch import step_batch
    from geocbf_spec.products import block_weight, stack_bounds

    man = team()
    cs = team_constraints(man)
    ref = product_reference(man, np.random.default_rng(5))
    H = block_weight(man, {"a": 2.0, "p": [1.0, 2.0, 3.0], "r": np.diag([1.0, 1.5, 2.0]), "s": 0.5})
    assert H.shape == (15, 15) and np.allclose(np.diag(H)[3:6], [1, 2, 3])
    lo, hi = stack_bounds(
        man, {"a": 5.0, "p": [1.0, 2.0, 3.0], "r": ([-1, -1, -1], [2, 2, 2]), "s": 8.0}
    )
    assert lo.shape == (15,) and hi[3:6].tolist() == [1, 2, 3] and lo[6:9].tolist() == [-1] * 3
    with pytest.raises(UsageError, match="missing \\['s'\\]"):
        stack_bounds(man, {"a": 1, "p": 1, "r": 1})
    ctrl = Controller(
        man,
        cs,
        CLFParams(4.0, 0.5, 1.0),
        ref,
        kind="clf_cbf_qp",
        H=H,
        bounds=(lo, hi),
        fallback="least_violation",
    )
    Q, V = states(man, np.random.default_rng(6), 12, 1.0)
    batch = step_batch(ctrl, 0.4, Q, V)
    for i in range(len(Q)):
        one = ctrl.step(0.4, Q[i], V[i])
        assert one.status == batch.status[i]
        assert np.allclose(batch.u[i], one.u, rtol=1e-9, atol=1e-9)
