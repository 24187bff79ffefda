"""The generic CLF/CBF rows (MATH.md sections 2-3) on every manifold."""

from __future__ import annotations

import math_reference as mr
import numpy as np
import pytest
from cases import (
    MANIFOLDS,
    make_manifold,
    random_clf,
    random_constraints,
    random_reference,
    random_states,
    rk4_flow,
)

from geocbf_spec.manifolds import dot, matvec
from geocbf_spec.rows import evaluate_rows, pd_feedback


def _fd_rows(name, seed, n=300, l=4):
    rng = np.random.default_rng(seed)
    man = make_manifold(name)
    cs = random_constraints(man, rng, l)
    clf = random_clf(rng)
    ref = random_reference(name, rng)
    q0, xi0 = random_states(man, rng, n)
    u = rng.uniform(-20, 20, (n, 3))
    t0, h = 0.81, 1e-5

    def accel(t, q, xi):
        return man.drift(q, xi) + matvec(man.input_matrix(q), u)

    qp, xp = rk4_flow(man, q0, xi0, accel, t0, h, 2)
    qm, xm = rk4_flow(man, q0, xi0, accel, t0, -h, 2)
    Rp = evaluate_rows(man, cs, clf, qp, xp, ref(np.full(n, t0 + h)))
    Rm = evaluate_rows(man, cs, clf, qm, xm, ref(np.full(n, t0 - h)))
    R0 = evaluate_rows(man, cs, clf, q0, xi0, ref(np.full(n, t0)))
    return man, u, R0, (Rp.h - Rm.h) / (2 * h), (Rp.V - Rm.V) / (2 * h)


@pytest.mark.parametrize("name", MANIFOLDS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_row_derivatives_match_finite_differences(name, seed):
    """dh_i/dt = phi0_i.u + phi1_i and dV/dt = psi0.u + psi1 along the true dynamics."""
    _man, u, R0, dh, dV = _fd_rows(name, seed)
    pred_h = np.einsum("nlk,nk->nl", R0.phi0, u) + R0.phi1
    pred_V = dot(R0.psi0, u) + R0.psi1
    scale_h = 1 + np.abs(pred_h)
    scale_V = 1 + np.abs(pred_V)
    assert np.max(np.abs(dh - pred_h) / scale_h) < 1e-6
    assert np.max(np.abs(dV - pred_V) / scale_V) < 1e-6


@pytest.mark.parametrize("name", MANIFOLDS)
def test_rows_match_math_md_formulas(name):
    """The generic construction reproduces MATH.md section 3 term by term."""
    rng = np.random.default_rng(42)
    man = make_manifold(name)
    cs = random_constraints(man, rng, 3)
    clf = random_clf(rng)
    ref = random_reference(name, rng)
    q, xi = random_states(man, rng, 50)
    t = rng.uniform(0, 10, 50)
    r = ref(t)
    R = evaluate_rows(man, cs, clf, q, xi, r)
    for k in range(50):
        for i in range(cs.size):
            args = (clf.alpha, clf.eps, q[k], xi[k], r.p[k], r.xi[k], r.a[k])
            cargs = (cs.centers[i], cs.b[i], cs.sign[i], cs.gamma[i])
            if name == "R3":
                ex = mr.r3(man.mass, man.gravity, *args, *cargs)
            elif name == "S2":
                ex = mr.s2(man.mass, man.length, man.gravity, *args, *cargs)
            else:
                ex = mr.so3(man.J, man.mgrho, *args, *cargs)
            for key in ("V", "psi0", "psi1", "u_ff"):
                assert np.allclose(getattr(R, key)[k], ex[key], rtol=1e-10, atol=1e-10), key
            for key in ("g", "h", "phi1"):
                assert np.isclose(getattr(R, key)[k, i], ex[key], rtol=1e-10, atol=1e-10), key
            assert np.allclose(R.phi0[k, i], ex["phi0"], rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("name", MANIFOLDS)
def test_clf_is_positive_away_from_reference(name):
    rng = np.random.default_rng(9)
    man = make_manifold(name)
    cs = random_constraints(man, rng, 1)
    for _ in range(10):
        clf = random_clf(rng)
        c1 = clf.c1(man.lambda_min)
        assert c1 > 0
        ref = random_reference(name, rng)
        q, xi = random_states(man, rng, 500)
        R = evaluate_rows(man, cs, clf, q, xi, ref(rng.uniform(0, 5, 500)))
        lower = c1 * (R.psi + 0.5 * man.metric_norm2(R.e_v))
        assert np.all(R.V >= lower - 1e-12)
        away = (R.psi + man.metric_norm2(R.e_v)) > 1e-6
        assert np.all(R.V[away] > 0)


@pytest.mark.parametrize("name", MANIFOLDS)
def test_feedforward_tracks_reference_exactly(name):
    """From the reference state with u = u_ff, the state follows the reference."""
    rng = np.random.default_rng(4)
    man = make_manifold(name)
    cs = random_constraints(man, rng, 1)
    clf = random_clf(rng)
    ref = random_reference(name, rng)
    r0 = ref(np.zeros(4))
    q0 = r0.p
    xi0 = man.transport(q0, r0.p, r0.xi)

    def accel(t, q, xi):
        R = evaluate_rows(man, cs, clf, q, xi, ref(np.full(len(q), t)))
        return man.drift(q, xi) + matvec(man.input_matrix(q), R.u_ff)

    q1, xi1 = rk4_flow(man, q0, xi0, accel, 0.0, 1.0, 400)
    r1 = ref(np.ones(4))
    assert np.max(man.distance(q1, r1.p)) < 1e-8
    R1 = evaluate_rows(man, cs, clf, q1, xi1, r1)
    assert np.max(np.abs(R1.e_v)) < 1e-7


@pytest.mark.parametrize("name", MANIFOLDS)
def test_feedforward_conserves_velocity_error_norm(name):
    """Under u = u_ff the velocity error is transported: its M-norm is constant."""
    rng = np.random.default_rng(8)
    man = make_manifold(name)
    cs = random_constraints(man, rng, 1)
    clf = random_clf(rng)
    ref = random_reference(name, rng)
    q0, xi0 = random_states(man, rng, 50, speed=2.0)

    def accel(t, q, xi):
        R = evaluate_rows(man, cs, clf, q, xi, ref(np.full(len(q), t)))
        return man.drift(q, xi) + matvec(man.input_matrix(q), R.u_ff)

    n0 = man.metric_norm2(evaluate_rows(man, cs, clf, q0, xi0, ref(np.zeros(50))).e_v)
    q1, xi1 = rk4_flow(man, q0, xi0, accel, 0.0, 1.0, 500)
    n1 = man.metric_norm2(evaluate_rows(man, cs, clf, q1, xi1, ref(np.ones(50))).e_v)
    assert np.allclose(n1, n0, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("name", MANIFOLDS)
def test_pd_feedback_matches_math_md(name):
    rng = np.random.default_rng(2)
    man = make_manifold(name)
    q, _xi = random_states(man, rng, 20)
    e_q = man.tangent_project(q, rng.normal(size=(20, 3)))
    e_v = man.tangent_project(q, rng.normal(size=(20, 3)))
    kp, kd = 4.0, 3.0
    v = pd_feedback(man, q, e_q, e_v, kp, kd)
    if name == "R3":
        ex = -kp * e_q - kd * man.mass * e_v
    elif name == "S2":
        ex = -man.mass * man.length * (kp * e_q + kd * e_v)
    else:
        ex = -kp * e_q - kd * matvec(man.J, e_v)
    assert np.allclose(v, ex, atol=1e-12)


def test_single_state_is_batch_of_one():
    """One code path: an unbatched state gives the same rows as a batch of size one."""
    rng = np.random.default_rng(0)
    for name in MANIFOLDS:
        man = make_manifold(name)
        cs = random_constraints(man, rng, 3)
        clf = random_clf(rng)
        ref = random_reference(name, rng)
        q, xi = random_states(man, rng, 1)
        Rb = evaluate_rows(man, cs, clf, q, xi, ref(np.array([0.5])))
        Rs = evaluate_rows(man, cs, clf, q[0], xi[0], ref(np.array(0.5)))
        for key in ("V", "psi0", "psi1", "u_ff", "g", "h", "phi0", "phi1"):
            assert np.allclose(getattr(Rb, key)[0], getattr(Rs, key), atol=1e-14)
