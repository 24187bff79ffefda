"""The compiled product step (geocbf_spec.fast.product) against the numpy path (issue 14).

The numpy path (``rows.py`` over ``ProductManifold`` / ``OnBody`` / ``Separation``,
``compiler/qp.py``) is the oracle: on the three product examples (from their YAML), on a
one-body product of every manifold (SE3 with both force frames included), on closed-loop and
random states, infeasible ones included, for every controller kind and both fallbacks, the
compiled step gives the same input, status, active set and rows to 1e-12 (relative to the size
of each quantity); closed loops agree to 1e-9. The step really runs compiled (the hit counts),
and it declines (numpy path) where it has no kernel.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest

import geocbf_spec.fast as fast_mod
from geocbf_spec.api import load_any_spec
from geocbf_spec.controller import CONTROLLER_KINDS, Controller
from geocbf_spec.errors import StateError
from geocbf_spec.fast import product as FP
from geocbf_spec.lie import exp_so3
from geocbf_spec.manifolds import R3, S2, SO3
from geocbf_spec.manifolds.product import SE3, ProductManifold
from geocbf_spec.product_examples import team_swap
from geocbf_spec.products import build_product, constraint_set, product_reference
from geocbf_spec.reference import ReferenceTrajectory, constant_reference, make_reference
from geocbf_spec.rows import CLFParams
from geocbf_spec.shapes.ball import Ball
from geocbf_spec.shapes.euclid import Cylinder, HalfSpace
from geocbf_spec.shapes.pointing import Pointing
from geocbf_spec.shapes.product import OnBody, Separation
from geocbf_spec.shapes.speed import Speed
from geocbf_spec.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ("team_swap_8", "se3_docking", "pendulum_mass")
ROW_FIELDS = ("V", "psi0", "psi1", "u_ff", "g", "h", "phi0", "phi1", "e_q", "e_v", "psi")
RTOL = 1e-12
QP_KINDS = ("clf_qp", "clf_cbf_qp", "safety_filter")


def _close(a, b, rtol=RTOL, what=""):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    scale = 1.0 + np.abs(b).max(initial=0.0)
    err = np.abs(a - b).max(initial=0.0)
    assert err <= rtol * scale, (what, err, scale)


def _same_step(a, b):
    assert a.status == b.status, (a.status, b.status)
    # a fallback's v comes through the least-violation LP (t*) and a relaxed QP whose
    # right-hand sides are ~1e3 (mu h^3): rounding of the rows moves it by ~1e-12 absolute
    rtol = RTOL if a.status == "optimal" else 10 * RTOL
    _close(a.u, b.u, rtol=rtol, what="u")
    _close(a.v, b.v, rtol=rtol, what="v")
    _close(a.delta, b.delta, rtol=1e-9, what="delta")  # lam delta^2: delta ~ 1e-3 |rows|
    assert a.feasible == b.feasible
    assert np.array_equal(a.active, b.active)
    for f in ROW_FIELDS:
        _close(getattr(a.rows, f), getattr(b.rows, f), what=f)


def _example(name):
    spec = load_any_spec(ROOT / "specs" / "products" / f"{name}.yaml")
    ctrl, q0, v0 = build_product(spec)
    return ctrl, q0, v0, spec


def _pair(ctrl, **changes):
    fast = ctrl.replace(**changes)
    slow = ctrl.replace(compiled=False, **changes)
    assert isinstance(fast._fast, FP.ProductStep), fast.fast_reason
    assert slow._fast is None
    return fast, slow


def _states(ctrl, q0, v0, n, seed, t_final=1.0, dt=0.01, spread=0.3):
    """States of a short closed loop plus random states near them (larger velocities)."""
    run = simulate(ctrl, t_final=t_final, dt=dt, q0=q0, v0=v0)
    man = ctrl.manifold
    idx = np.linspace(0, len(run.t) - 1, n // 2).astype(int)
    q, v = man.project(run.q[idx], run.v[idx])  # (an unprojected run drifts off by ~1e-5)
    out = [(float(run.t[i]), q[k], v[k]) for k, i in enumerate(idx)]
    rng = np.random.default_rng(seed)
    Q = man.retract(q, man.tangent_project(q, spread * rng.standard_normal(v.shape)))
    Q, V = man.project(Q, 3.0 * v + rng.standard_normal(v.shape))
    out += [(float(run.t[i]) + 0.37, Q[k], V[k]) for k, i in enumerate(idx)]
    return out


@pytest.fixture(scope="module", params=EXAMPLES)
def example(request):
    return _example(request.param)


@pytest.fixture(scope="module")
def example_states(example):
    ctrl, q0, v0, _ = example
    return _states(ctrl.replace(compiled=False), q0, v0, 40, seed=3)


@pytest.mark.parametrize("kind", CONTROLLER_KINDS)
def test_compiled_product_step_equals_the_numpy_path(example, example_states, kind):
    ctrl = example[0]
    fast, slow = _pair(ctrl, kind=kind)
    hits = 0
    for t, q, v in example_states:
        _same_step(fast.step(t, q, v), slow.step(t, q, v))
        hits += fast._fast.run(t, q, v, True, 0.0) is not None
        # RK4 stage points: unchecked, off the manifold
        qs = q + 1e-4
        _same_step(fast.step(t, qs, v, check=False), slow.step(t, qs, v, check=False))
    # every state is concluded compiled but one at rest (the speed row's phi0 = -2 B^T xi = 0:
    # a point of D, declined to the numpy path as the single-body step does)
    assert hits >= len(example_states) - 1, (hits, len(example_states))


@pytest.mark.parametrize("fallback", ["zero", "least_violation"])
def test_infeasible_states_and_fallbacks_agree(example, example_states, fallback):
    """Tight bounds and large velocities make the hard rows infeasible: the compiled step hands
    the solve over and the backend concludes, as on the numpy path."""
    ctrl = example[0]
    n = ctrl.manifold.input_dim
    statuses: set[str] = set()
    compiled: set[str] = set()
    for kind in ("clf_cbf_qp", "safety_filter"):
        fast, slow = _pair(
            ctrl, kind=kind, fallback=fallback, bounds=(np.full(n, -0.3), np.full(n, 0.3))
        )
        fs = fast._fast
        for t, q, v in example_states:
            a, b = fast.step(t, q, 4.0 * v), slow.step(t, q, 4.0 * v)
            _same_step(a, b)
            statuses.add(a.status)
            # where the compiled code concluded the step itself (the zero fallback's main line)
            out, act = np.empty(fs.nout), np.empty(fs.l_qp, dtype=bool)
            args = (fs._ii_check, fs._ff, fs._qb, fs._qc, fs._lb, fs._lc)
            if FP.product_step(t, q, 4.0 * v, out, act, *args) == 0:
                compiled.add(FP._QP_STATUS[int(out[FP.P_STATUS])])
    assert "infeasible_fallback" in statuses, statuses
    assert "optimal" in statuses, statuses
    # the zero fallback is concluded compiled; least_violation is handed to the backend
    assert ("infeasible_fallback" in compiled) == (fallback == "zero"), compiled


def test_no_bounds_and_weights_agree(example, example_states):
    ctrl = example[0]
    n = ctrl.manifold.input_dim
    rng = np.random.default_rng(5)
    W = rng.standard_normal((n, n))
    H = W @ W.T + n * np.eye(n)  # couples the bodies' inputs
    for kind in CONTROLLER_KINDS:
        fast, slow = _pair(ctrl, kind=kind, bounds=None, H=H, kp=2.5, kd=1.5)
        for t, q, v in example_states[::3]:
            _same_step(fast.step(t, q, v), slow.step(t, q, v))


@pytest.mark.parametrize("bounded", [True, False])
def test_the_scaled_cbf_rows_are_the_full_rows_bit_for_bit(example, example_states, bounded):
    """The compiled step sums a CBF row's squares over its nonzero input columns only
    (``_qp_rows``' column table) and writes the other entries of A's row as -0.0: the canonical
    A and b it writes are bit for bit those of the full row, ``sum_k phi0_ik^2`` in column
    order and ``phi0_i / -|phi0_i|`` entry by entry (signs of zero included), and every entry
    outside the table is an exact zero of phi0."""
    ctrl = example[0]
    n = ctrl.manifold.input_dim
    bounds = (np.full(n, -2.0), np.full(n, 2.0)) if bounded else None
    fast, _ = _pair(ctrl, kind="clf_cbf_qp", bounds=bounds)
    fs, ws = fast._fast, fast.qp_backend.ws
    cols = fs._ii_nocheck[fs._ii_nocheck[FP.I_COLS] :][: ws.l * FP.COL_W].reshape(ws.l, -1)
    out = np.empty(fs.n_res)
    checked = zeros = 0
    for t, q, v in example_states:
        if fs.c_step(t, q, v, out, True) not in (0, FP.OK_INFEASIBLE, FP.HANDOFF):
            continue  # declined before the QP data (a point of D): nothing written
        data = fs.qp_data(out)
        for i in range(ws.l):
            row = data.phi0[i]
            s = 0.0
            for x in row.tolist():
                s += x * x
            nrm = math.sqrt(s)
            a = ws.A[ws.i_cbf + i, :n]
            assert a.tobytes() == (row / -nrm).tobytes(), (i, a, row)
            assert ws.b[ws.i_cbf + i] == data.d[i] / nrm
            off = np.ones(n, dtype=bool)
            off[cols[i, 1 : 1 + cols[i, 0]]] = False
            assert np.all(row[off] == 0.0) and np.all(np.signbit(a[off]))
            zeros += int(off.sum())
        checked += 1
    assert checked >= len(example_states) - 2, checked
    assert zeros > 0 or np.all(cols[:, 0] == n), zeros  # (a two-body team: every row is full)


def test_the_python_solve_path_agrees(example, example_states):
    """With DAQP's C path off, the same compiled rows are solved through the backend."""
    fast_mod.C_PATH[0] = False
    try:
        fast, slow = _pair(example[0])
    finally:
        fast_mod.C_PATH[0] = True
    assert not fast._fast.c_path
    for t, q, v in example_states[::2]:
        _same_step(fast.step(t, q, v), slow.step(t, q, v))
        _same_step(fast.step(t, q, 4.0 * v), slow.step(t, q, 4.0 * v))


def test_closed_loops_agree(example):
    """Closed loops agree to 1e-9 over the horizon where the numpy path itself is well
    conditioned. The symmetric swap of team_swap_8 is not, past ~0.17 s: its CLF-CBF-QP then
    switches bang-bang between the input bounds, and a 1e-13 change of q0 moves the numpy path's
    own input by the full 10 N (asserted below), so it is compared up to 0.15 s; the asymmetric
    swap (asymmetry 0.1) is compared over 3 s."""
    ctrl, q0, v0, spec = example
    dt = float(spec.simulation.dt)
    t_final = 0.15 if spec.name == "team-swap-8" else min(2.0, float(spec.simulation.t_final))
    a = simulate(ctrl, t_final=t_final, dt=dt, q0=q0, v0=v0)
    b = simulate(ctrl.replace(compiled=False), t_final=t_final, dt=dt, q0=q0, v0=v0)
    for f in ("q", "v", "u"):
        _close(getattr(a, f), getattr(b, f), rtol=1e-9, what=f)
    assert list(a.status) == list(b.status)
    if spec.name == "team-swap-8":  # the numpy path's own sensitivity just after
        slow = ctrl.replace(compiled=False)
        q1 = q0.copy()
        q1[0] += 1e-13
        b1 = simulate(slow, t_final=0.25, dt=dt, q0=q0, v0=v0)
        b2 = simulate(slow, t_final=0.25, dt=dt, q0=q1, v0=v0)
        assert np.abs(b1.u - b2.u).max() > 1.0


def test_closed_loops_agree_on_the_asymmetric_swap():
    """q and v to 1e-9 over 3 s; u to 1e-9 over the first 0.6 s (near t = 1 s an input switch
    makes the numpy path itself move u by 1e-6 under a 1e-13 change of q0, measured)."""
    ctrl, q0, v0, *_ = team_swap(8, asymmetry=0.1)
    a = simulate(ctrl, t_final=3.0, dt=0.01, q0=q0, v0=v0)
    b = simulate(ctrl.replace(compiled=False), t_final=3.0, dt=0.01, q0=q0, v0=v0)
    for f in ("q", "v"):
        _close(getattr(a, f), getattr(b, f), rtol=1e-9, what=f)
    _close(a.u[:61], b.u[:61], rtol=1e-9, what="u")
    assert list(a.status) == list(b.status)


def test_team_swap_programmatic_and_sizes():
    """team_swap(k) for several k (n = 3k, l = k(k-1)/2), with an asymmetry."""
    for k in (2, 5):
        ctrl, q0, v0, *_ = team_swap(k, radius=0.5 * k, asymmetry=0.03)
        fast, slow = _pair(ctrl)
        for t, q, v in _states(slow, q0, v0, 12, seed=k, t_final=1.5):
            _same_step(fast.step(t, q, v), slow.step(t, q, v))


# ---------------------------------------------------------------------- one-body products
def _sines(offset, amplitude, frequency, phase):
    """A sines reference (``make_reference``: a built-in family the kernel evaluates)."""
    sig = [
        NS(offset=o, rate=0.0, terms=[NS(amplitude=a, frequency=w, phase=p)])
        for o, a, w, p in zip(offset, amplitude, frequency, phase, strict=True)
    ]
    return make_reference(NS(kind="sines", x=sig[0], y=sig[1], z=sig[2]))


def _one_body_cases():
    J = np.diag([1.2, 0.8, 1.5])
    sines = _sines([0.5, 0.0, 0.2], [0.3, 0.2, 0.1], [1.0, 0.5, 2.0], [0.0, 1.0, 0.5])
    yield (
        "R3",
        R3(2.0, (0.0, 0.0, -9.81)),
        [Ball(R3(2.0), [np.array([2.0, 0.0, 0.0])], [0.5], [-1.0]), Speed([2.0])],
        sines,
        (np.array([0.0, 0.2, 0.1]), np.array([0.3, 0.0, 0.0])),
    )
    circle = make_reference(
        NS(kind="circle", axis=[0, 0, -1.0], half_angle=0.5, rate=1.0, phase=0.0)
    )
    yield (
        "S2",
        S2(1.0, 1.0, 9.81),
        [Ball(S2(1.0, 1.0, 9.81), [np.array([0.0, -1.0, 0.0])], [0.2], [-1.0]), Speed([3.0])],
        circle,
        (np.array([0.0, np.sin(0.3), -np.cos(0.3)]), np.array([0.5, 0.0, 0.0])),
    )
    yield (
        "SO3",
        SO3(J, (0.0, 0.0, 0.3)),
        [Pointing([[0, 0, 1.0]], [[1.0, 0, 0]], [0.5], [-1.0])],
        constant_reference(exp_so3(np.array([0.0, 0.0, 1.0])), 3),
        (exp_so3(np.array([0.0, -0.4, 0.0])), np.array([0.2, 0.1, 0.0])),
    )


@pytest.mark.parametrize("case", list(_one_body_cases()), ids=lambda c: c[0])
def test_a_one_body_product_of_each_manifold(case):
    _, body, shapes, ref, (q0, v0) = case
    prod = ProductManifold([("x", body)])
    items = [
        ([f"c{i}_{k}" for k in range(s.size)], OnBody(prod, "x", s), 1.5, 4.0)
        for i, s in enumerate(shapes)
    ]
    cs = constraint_set(items)
    ctrl = Controller(
        prod, cs, CLFParams(4.0, 0.6, 1.0), product_reference(prod, {"x": ref}),
        bounds=(np.full(3, -30.0), np.full(3, 30.0)),
    )  # fmt: skip
    q = prod.stack({"x": q0})
    for kind in CONTROLLER_KINDS:
        fast, slow = _pair(ctrl, kind=kind)
        body_ctrl = Controller(
            body,
            constraint_set([(n, s, g, m) for (n, _, g, m), s in zip(items, shapes, strict=True)]),
            ctrl.clf, ref, kind=kind, bounds=ctrl.bounds,
        )  # fmt: skip
        for t, dv in ((0.0, 0.0), (0.4, 0.5), (1.1, -2.0)):
            v = v0 + dv * np.array([0.1, -0.3, 0.2])
            qq, vv = prod.project(q, v)
            a = fast.step(t, qq, vv)
            _same_step(a, slow.step(t, qq, vv))
            # and the body's own (single-body compiled) step
            c = body_ctrl.step(t, prod.point_part(qq, 0), vv)
            assert a.status == c.status
            _close(a.u, c.u)


@pytest.mark.parametrize("frame", ["world", "body"])
def test_a_one_body_se3_product_and_se3_alone(frame):
    """SE3 (force frame world / body), alone and as the body of a product, with a shape on each
    part (position ball, cylinder, speed; attitude pointing) and a sines position reference."""
    se3 = SE3(5.0, np.diag([1.0, 2.0, 1.5]), frame, (0.0, 0.0, -1.0))
    sines = _sines([3.0, 0.0, 0.0], [0.5, 0.3, 0.0], [0.7, 1.1, 0.0], [0.0, 0.4, 0.0])
    att = constant_reference(exp_so3(np.array([0.0, 0.0, 0.5])), 3)
    shapes = [
        ("position", Ball(R3(5.0), [np.zeros(3)], [0.5], [-1.0]), 1.0),
        ("position", Cylinder([np.zeros(3)], [[1.0, 0, 0]], [3.0], [1.0]), 1.0),
        ("position", Speed([4.0]), 0.0),
        ("attitude", Pointing([[0, 0, 1.0]], [[0, 1.0, 0]], [0.4], [-1.0]), 1.0),
    ]
    q1, v1 = se3.stack(
        (np.array([-2.0, 0.5, 0.2]), exp_so3(np.array([0.3, -0.2, 1.0]))),
        (np.array([0.4, 0.1, 0.0]), np.array([0.1, 0.0, -0.2])),
    )
    prod = ProductManifold([("sat", se3)])
    for man, lift in ((se3, lambda s, p: OnBody(se3, p, s)),
                      (prod, lambda s, p: OnBody(prod, "sat", OnBody(se3, p, s)))):  # fmt: skip
        cs = constraint_set(
            [([f"c{i}"], lift(s, part), g, 2.0) for i, (part, s, g) in enumerate(shapes)]
        )
        ref = product_reference(se3, (sines, att))
        if man is prod:
            ref = product_reference(prod, {"sat": ref})
        lo = np.array([-10.0, -10.0, -10.0, -1.0, -1.0, -1.0])
        ctrl = Controller(man, cs, CLFParams(4.0, 0.5, 1.0), ref, bounds=(lo, -lo))
        rng = np.random.default_rng(1)
        for kind in CONTROLLER_KINDS:
            fast, slow = _pair(ctrl, kind=kind)
            for k in range(12):
                qq = se3.retract(q1, 0.3 * k * rng.standard_normal(6))
                vv = v1 + 0.2 * k * rng.standard_normal(6)
                _same_step(fast.step(0.1 * k, qq, vv), slow.step(0.1 * k, qq, vv))
                # an RK4 stage point: R off SO3, so R R^T != I (c and d_i are not the leaf's)
                qs = qq + 1e-3 * rng.standard_normal(qq.shape)
                _same_step(
                    fast.step(0.1 * k, qs, vv, check=False),
                    slow.step(0.1 * k, qs, vv, check=False),
                )
        # 0.6 s: past ~0.8 s this loop amplifies a 1e-13 change of q0 to 1e-3 on the numpy
        # path alone (measured)
        fast, slow = _pair(ctrl)
        a = simulate(fast, t_final=0.6, dt=0.01, q0=q1, v0=v1)
        b = simulate(slow, t_final=0.6, dt=0.01, q0=q1, v0=v1)
        for f in ("q", "v", "u"):
            _close(getattr(a, f), getattr(b, f), rtol=1e-9, what=f)


def test_nested_products_and_a_pendulum_bob_separation():
    """A product holding a product (two R3 bodies) and a pendulum: separations between the
    bob (l q) and each mass, a halfspace on one mass."""
    inner = ProductManifold([("m1", R3(1.0)), ("m2", R3(2.0))])
    pend = S2(1.0, 0.8, 9.81)
    man = ProductManifold([("pair", inner), ("bob", pend)])
    ref = product_reference(
        man,
        {"pair": {"m1": constant_reference([1.0, 0, 0], 3),
                  "m2": constant_reference([-1.0, 0, 0], 3)},
         "bob": constant_reference([0.0, 0.0, -1.0], 3)},
    )  # fmt: skip
    items = [
        (["s_in"], OnBody(man, "pair", Separation(inner, "all", 0.4)), 2.0, 5.0),
        (["half"], OnBody(man, "pair", OnBody(inner, "m1", HalfSpace([[0, 0, 1.0]], [1.0]))),
         1.0, 2.0),
    ]  # fmt: skip
    cs = constraint_set(items)
    ctrl = Controller(man, cs, CLFParams(4.0, 0.5, 1.0), ref)
    q, v = man.stack(
        {"pair": ([0.0, 0.5, 0.0], [0.0, -0.5, 0.1]), "bob": [0.0, np.sin(0.4), -np.cos(0.4)]},
        {"pair": ([0.2, 0.0, 0.0], [0.0, 0.3, 0.0]), "bob": [0.3, 0.0, 0.0]},
    )
    for kind in CONTROLLER_KINDS:
        fast, slow = _pair(ctrl, kind=kind)
        for t, q_, v_ in _states(slow, q, v, 10, seed=2, t_final=0.5):
            _same_step(fast.step(t, q_, v_), slow.step(t, q_, v_))


# ---------------------------------------------------------------------- edges and declines
def test_errors_and_points_of_d_take_the_numpy_path():
    ctrl, q0, v0, _ = _example("pendulum_mass")
    fast, slow = _pair(ctrl)
    off = q0.copy()
    off[:3] *= 1.01  # the bob off its sphere
    with pytest.raises(StateError) as e1:
        fast.step(0.0, off, v0)
    with pytest.raises(StateError) as e2:
        slow.step(0.0, off, v0)
    assert str(e1.value) == str(e2.value)
    assert fast._fast.run(0.0, off, v0, True, 0.0) is None
    # the mass on the bob (a point of D of the separation: phi0 = 0): declined, then equal
    at = q0.copy()
    at[3:6] = ctrl.manifold.body_manifolds[0].length * at[:3]
    assert fast._fast.run(0.0, at, v0, True, 0.0) is None
    for fb in ("zero", "least_violation"):
        f2, s2 = _pair(ctrl, fallback=fb)
        _same_step(f2.step(0.0, at, v0), s2.step(0.0, at, v0))
    # lists and misshapen input
    _same_step(fast.step(0.1, q0.tolist(), v0.tolist()), slow.step(0.1, q0, v0))
    assert fast._fast.run(0.0, q0[:-1], v0, True, 0.0) is None


def test_the_product_step_declines_what_it_has_no_kernel_for():
    ctrl = _example("team_swap_8")[0]
    man = ctrl.manifold
    assert ctrl.fast_reason is None

    class MyR3(R3):
        pass

    odd = ProductManifold([("a", MyR3(1.0)), ("b", R3(1.0))])
    refs = {"a": constant_reference([1.0, 0, 0], 3), "b": constant_reference([-1.0, 0, 0], 3)}
    c1 = Controller(odd, constraint_set([]), ctrl.clf, product_reference(odd, refs))
    assert c1._fast is None and "MyR3" in c1.fast_reason and "declines" in c1.fast_reason
    # a user-made reference (no family)
    user = ReferenceTrajectory("user", ctrl.reference.fn, False, None)
    c2 = ctrl.replace(reference=user)
    assert c2._fast is None and c2.fast_reason is not None
    assert "user-made reference" in FP.product_reason(c2)
    # a shape without kernel parameters (a subclass)

    class MyBall(Ball):
        pass

    ob = OnBody(man, "agent0", MyBall(R3(1.0), [np.zeros(3)], [0.1], [-1.0]))
    c3 = ctrl.replace(constraints=constraint_set([(["b"], ob, 1.0, 1.0)]))
    assert c3._fast is None and "ball" in c3.fast_reason and "declines" in c3.fast_reason
    # another backend
    c4 = ctrl.replace(backend="cvxpy")
    assert c4._fast is None
    # each still steps (on the numpy path)
    for c in (c1, c2, c3):
        q = c.manifold.stack({n: [0.5 * i, 0.3, 0.0] for i, n in enumerate(c.manifold.body_names)})
        assert c.step(0.0, q, np.zeros(c.manifold.input_dim)).status in ("optimal", "saturated")


def test_step_into_copies_the_step():
    ctrl3 = team_swap(1)[0]  # one R3 body: a StepOutput holds its 3 inputs
    out = ctrl3.step_output()
    q = np.array([0.3, 0.0, 0.0])
    status = ctrl3.step_into(out, 0.0, q, np.zeros(3))
    r = ctrl3.replace(compiled=False).step(0.0, q, np.zeros(3))
    assert status == r.status
    _close(out.u, r.u)


NO_JIT = r"""
import json, sys
import numpy as np
from geocbf_spec.product_examples import pendulum_and_mass
from geocbf_spec.fast.product import ProductStep
ctrl, q0, v0, *_ = pendulum_and_mass()
slow = ctrl.replace(compiled=False)
assert isinstance(ctrl._fast, ProductStep) and not ctrl._fast.c_path
err = 0.0
statuses = []
for k in range(6):
    v = v0 + 0.5 * k
    q, v = ctrl.manifold.project(q0, v)
    a, b = ctrl.step(0.1 * k, q, v), slow.step(0.1 * k, q, v)
    assert a.status == b.status
    err = max(err, float(np.abs(a.u - b.u).max()))
    statuses.append(a.status)
print(json.dumps({"err": err, "statuses": statuses}))
"""


def test_numba_disable_jit_runs_the_same_source():
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    p = subprocess.run(
        [sys.executable, "-c", NO_JIT], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    got = json.loads(p.stdout.strip().splitlines()[-1])
    assert got["err"] <= 1e-12 * 10
    assert len(got["statuses"]) == 6


# ---------------------------------------------------------------------- the one-call step
def _team_pair(**changes):
    ctrl = _example("team_swap_8")[0]
    return _pair(ctrl, **changes)


@pytest.fixture(scope="module")
def team_states():
    ctrl, q0, v0, _ = _example("team_swap_8")
    return _states(ctrl.replace(compiled=False), q0, v0, 16, seed=9)


def test_the_one_call_step_concludes_and_reads_lazily(team_states):
    """ctrl.step of a product QP controller is the one compiled call (ProductStep.lean): its
    result is built from one buffer, field by field on first read, with n-input u and v."""
    fast, slow = _team_pair()
    fs = fast._fast
    assert fs.c_path and fast._lean is not None and fast._n_res == fs.n_res
    n = fast.manifold.input_dim
    for t, q, v in team_states:
        r = fast.step(t, q, v)
        assert r._out is not None and r._rows is None  # concluded in the one call, not read yet
        assert r.u.shape == r.v.shape == (n,)
        _same_step(r, slow.step(t, q, v))
        # the same as the general path (ProductStep.run) of the same compiled code
        rows, fb, delta, status, feasible, active = fs.run(t, q, v, True, 0.0)
        assert status == r.status and feasible == r.feasible and delta == r.delta
        assert np.array_equal(fb, r.v) and np.array_equal(active, r.active)
        assert np.array_equal(rows.u_ff + fb, r.u)
    # the dataclass protocol and value semantics hold on a lazily built result
    import dataclasses
    import pickle

    t, q, v = team_states[0]
    r = fast.step(t, q, v)
    assert [f.name for f in dataclasses.fields(r)][:3] == ["u", "v", "delta"]
    back = pickle.loads(pickle.dumps(r))
    assert back.status == r.status and np.array_equal(back.u, r.u)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.u = np.zeros(n)  # type: ignore[misc]


def test_the_one_call_step_takes_other_layouts_and_declines_misshapen_input(team_states):
    fast, slow = _team_pair()
    t, q, v = team_states[1]
    ro_q, ro_v = q.copy(), v.copy()
    ro_q.flags.writeable = False
    ro_v.flags.writeable = False
    _same_step(fast.step(t, ro_q, ro_v), slow.step(t, q, v))
    wide = np.zeros((2, q.size))
    wide[0] = q
    _same_step(fast.step(t, wide[:, :][0], v[::1]), slow.step(t, q, v))
    strided = np.repeat(q, 2)[::2]  # not contiguous
    _same_step(fast.step(t, strided, v), slow.step(t, q, v))
    out = np.empty(fast._fast.n_res)
    # nothing solved, the general path decides: another size is BAD_SHAPE, another ndim -1
    assert fast._fast.c_step(t, q[:-1], v, out, True) == FP.BAD_SHAPE
    assert fast._fast.c_step(t, q[None, :], v, out, True) == -1
    assert fast._fast.c_step(t, q, v[:-1], out, True) == FP.BAD_SHAPE
    assert fast._fast.c_step(t, q, v, out[:-1], True) == FP.BAD_SHAPE
    with pytest.raises(StateError) as e1:
        fast.step(t, q[:-1], v)
    with pytest.raises(StateError) as e2:
        slow.step(t, q[:-1], v)
    assert str(e1.value) == str(e2.value)


def test_the_simple_bounds_form_takes_the_canonical_path(team_states):
    """With input bounds the first C solve is DAQP's simple-bounds form of the same QP: the same
    iterations and the same answer as the canonical form, to rounding."""
    fast, _ = _team_pair()
    fs = fast._fast
    assert fs._ii_check[FP.I_SB] == 1 and fs._ii_check[FP.SB_LP + FP.B_ON] == 1
    canon = fs._ii_check.copy()
    canon[FP.I_SB] = canon[FP.SB_LP + FP.B_ON] = 0
    n_infeasible = 0
    nb = 0
    for t, q, v in team_states:
        a, b = np.empty(fs.n_res), np.empty(fs.n_res)
        ca = FP.product_entry(t, q, v, a, fs._ii_check, fs._ff, fs._qb, fs._qc, fs._lb, fs._lc)
        cb = FP.product_entry(t, q, v, b, canon, fs._ff, fs._qb, fs._qc, fs._lb, fs._lc)
        assert ca == cb
        if ca in (0, FP.OK_INFEASIBLE):
            _close(a[: fs.nout], b[: fs.nout], what="rows buffer")
            assert a[FP.P_ITERS] == b[FP.P_ITERS] or ca == FP.OK_INFEASIBLE
            assert np.array_equal(a[fs.nout :], b[fs.nout :])
            nb += 1
            n_infeasible += ca == FP.OK_INFEASIBLE  # through the LP's simple-bounds form
    assert nb >= len(team_states) // 2 and n_infeasible >= 3, (nb, n_infeasible)
    # without bounds there is no simple-bounds form
    assert _team_pair(bounds=None)[0]._fast._ii_check[FP.I_SB] == 0


def test_a_bounded_solve_that_fails_or_lies_goes_to_the_canonical_solve(team_states):
    """Whatever the simple-bounds solve says -- an iteration limit, or a wrong answer (its
    bounds dropped: ms = 0) -- the acceptance test on the canonical arrays catches it and the
    canonical solve concludes, as without it."""
    from geocbf_spec.fast import cdaqp

    fast, slow = _team_pair()
    fs = fast._fast
    cb = fs._cb
    ms_field = cb.problem.view(np.int32)[cdaqp.PROB_MS // 4 : cdaqp.PROB_MS // 4 + 1]
    ms_lp = fs._cbl.problem.view(np.int32)[cdaqp.PROB_MS // 4 : cdaqp.PROB_MS // 4 + 1]
    fns = cdaqp.state()[0]
    bad = cdaqp.make_settings(fns, fast.qp_backend.primal_tol, 1)  # one iteration allowed
    one_iter = cdaqp.bounded_solver(
        fns["daqp_quadprog"], bad, cb.keep[1], fast.manifold.input_dim, cb.x, cb.lam,
        cb.result_buf,
    )  # fmt: skip
    addr = fs._ii_check[FP.I_CADDR_SB : FP.I_CADDR_SB + 4].copy()
    try:
        for sabotage in ("iterations", "no bounds"):
            if sabotage == "iterations":
                for ii in (fs._ii_check, fs._ii_nocheck):
                    ii[FP.I_CADDR_SB : FP.I_CADDR_SB + 4] = one_iter.addr
            else:
                for ii in (fs._ii_check, fs._ii_nocheck):
                    ii[FP.I_CADDR_SB : FP.I_CADDR_SB + 4] = addr
                ms_field[0] = ms_lp[0] = 0
            caught = infeasible = 0
            for t, q, v in team_states:
                r, s = fast.step(t, q, v), slow.step(t, q, v)
                _same_step(r, s)
                # the sabotaged solve's own answer (its x in ff) is not what the step returned
                sx = fs._ff[fs._ii_check[FP.F_SX] : fs._ii_check[FP.F_SX] + r.v.size]
                caught += r.status == "optimal" and not np.allclose(sx, r.v, atol=1e-9)
                infeasible += r.status == "infeasible_fallback"
            assert caught >= 3 and infeasible >= 3, (sabotage, caught, infeasible)
    finally:
        for ii in (fs._ii_check, fs._ii_nocheck):
            ii[FP.I_CADDR_SB : FP.I_CADDR_SB + 4] = addr
        ms_field[0] = ms_lp[0] = fast.manifold.input_dim


def test_without_the_simple_bounds_check_the_canonical_form_runs(team_states, monkeypatch):
    from geocbf_spec.fast import cdaqp

    monkeypatch.setattr(cdaqp, "_BOUNDED", ["a faked layout mismatch"])
    assert cdaqp.bounded_note() == "a faked layout mismatch"
    fast, slow = _team_pair()
    assert fast._fast.c_path and fast._fast._ii_check[FP.I_SB] == 0
    for t, q, v in team_states[::2]:
        _same_step(fast.step(t, q, v), slow.step(t, q, v))


def test_bounded_solver_layout_and_arguments():
    from geocbf_spec.fast import cdaqp

    fns = cdaqp.state()[0]
    assert fns is not None and cdaqp._check_bounded(fns) == ""
    assert cdaqp.bounded_note() == ""
    n, m = 3, 5
    arrays = (np.eye(n), np.zeros(n), np.zeros((m, n)), np.ones(m), -np.ones(m),
              np.zeros(m, dtype=np.int32))  # fmt: skip
    settings = cdaqp.make_settings(fns, 1e-9, 100)
    for ms in (-1, 4):
        with pytest.raises(ValueError, match=r"ms: expected 0\.\.3"):
            cdaqp.bounded_solver(fns["daqp_quadprog"], settings, arrays, ms, np.zeros(n),
                                 np.zeros(m))  # fmt: skip
    # three bounds and two (zero) general rows: min |x - 2|^2 in [-1, 1]^3 is x = 1
    H, f = np.eye(n), -2.0 * np.ones(n)
    arrays = (H, f, *arrays[2:])
    x, lam = np.zeros(n), np.zeros(m)
    cs = cdaqp.bounded_solver(fns["daqp_quadprog"], settings, arrays, n, x, lam)
    flag, _ = cs.solve()
    assert flag == 1 and np.allclose(x, 1.0) and (lam[:n] > 0).all()


def test_a_degenerate_box_agrees(team_states):
    """A box with lower == upper on one input and a 1e-13-thin one on another: DAQP takes such
    simple bounds as equalities; the answers still equal the numpy path (and the canonical
    form concludes whatever the bounded form does not)."""
    ctrl = _example("team_swap_8")[0]
    lo, hi = (np.array(b, dtype=float) for b in ctrl.bounds)
    lo[0] = hi[0] = 0.3
    hi[1] = lo[1] + 1e-13
    fast, slow = _pair(ctrl, bounds=(lo, hi))
    assert fast._fast._ii_check[FP.I_SB] == 1
    for t, q, v in team_states:
        _same_step(fast.step(t, q, v), slow.step(t, q, v))


def test_a_step_depends_on_its_state_alone(team_states):
    """No solver state carries over between steps (no warm start): the same states in another
    order, interleaved with a second controller, give bit-identical results."""
    a, _ = _team_pair()
    b, _ = _team_pair(bounds=None)
    first = [a.step(t, q, v) for t, q, v in team_states]
    again = []
    for t, q, v in reversed(team_states):
        b.step(t, q, v)
        again.append(a.step(t, q, v))
    for r, s in zip(first, reversed(again), strict=True):
        assert r.status == s.status
        assert np.array_equal(r.u, s.u) and r.delta == s.delta
        assert np.array_equal(r.active, s.active)


def test_a_replaced_solver_turns_the_one_call_product_step_aside(team_states, monkeypatch):
    """With daqp.solve replaced (as fault-injection tests do), the one-call step stands aside
    (-1, nothing solved) and the replacement solves, on the compiled rows."""
    from geocbf_spec.compiler import daqp_backend as db

    fast, slow = _team_pair()
    t, q, v = team_states[2]
    calls: list[int] = []
    real = db.daqp.solve

    def spy(*a, **k):
        calls.append(1)
        return real(*a, **k)

    with monkeypatch.context() as m:
        m.setattr(db.daqp, "solve", spy)
        assert not fast.qp_backend.solves_through_daqp()
        assert fast._lean(t, q, v, np.empty(fast._n_res), True) == -1
        r = fast.step(t, q, v)
        assert calls and r._out is None  # the general path, through the replacement
        _same_step(r, slow.step(t, q, v))
    assert fast.step(t, q, v)._out is not None  # restored: the one call again


def test_a_leaf_with_overflowing_rows_is_declined_and_agrees(team_states):
    """The leaves run rows only (KIND_ROWS); the finiteness check of their closed form is made
    in the product's loop: finite but huge velocities (the rows overflow) are declined by the
    one call as not finite (nothing solved), and the general path gives the reference's step."""
    from geocbf_spec.fast import kernels as K

    fast, slow = _team_pair()
    t, q, v = team_states[3]
    for j, x in ((7, 1e308), (0, -1e300), (3, 1e200)):
        vb = v.copy()
        vb[3 * j] = x
        with np.errstate(over="ignore", invalid="ignore"):
            assert fast._lean(t, q, vb, np.empty(fast._n_res), True) == K.NOT_FINITE, (j, x)
            a, b = fast.step(t, q, vb), slow.step(t, q, vb)
        assert a._out is None and a.status == b.status == "solver_error_fallback"
        assert np.array_equal(a.u, b.u) and a.feasible == b.feasible
        for f in ROW_FIELDS:  # inf where the reference has inf (_close would take inf - inf)
            np.testing.assert_allclose(getattr(a.rows, f), getattr(b.rows, f), rtol=RTOL)
