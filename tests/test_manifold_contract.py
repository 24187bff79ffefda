"""Contract tests of the manifold protocol, written once and run over R3, S2 and SO3."""

from __future__ import annotations

import numpy as np
import pytest
from cases import MANIFOLDS, make_manifold, random_reference, random_states, rk4_flow
from hypothesis import given, settings
from hypothesis import strategies as st

from geocbf_spec.lie import exp_so3, hat, log_so3, rotation_angle, vee
from geocbf_spec.manifolds import Manifold, dot, matvec

finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)


def point_from(name: str, w: np.ndarray) -> np.ndarray:
    """Map a 3-vector onto the manifold without hidden randomness (shrinks to simple points)."""
    if name == "R3":
        return w
    if name == "S2":
        n = np.linalg.norm(w)
        return np.array([0.0, 0.0, 1.0]) if n < 1e-6 else w / n
    return exp_so3(w)


@pytest.mark.parametrize("name", MANIFOLDS)
@settings(max_examples=60, deadline=None)
@given(w=vec3, w2=vec3, x=vec3)
def test_error_function_basics(name, w, w2, x):
    man = make_manifold(name)
    q, p = point_from(name, w), point_from(name, w2)
    assert man.psi(q, p) >= -1e-12
    assert abs(man.psi(q, q)) < 1e-12
    assert np.allclose(man.error(q, q), 0.0, atol=1e-12)
    # |e_q|^2 <= 2 Psi (used by the CLF positivity bound, MATH.md 2)
    e = man.error(q, p)
    assert dot(e, e) <= 2 * man.psi(q, p) + 1e-12
    xi = man.tangent_project(q, x)
    assert man.residual(q, xi) < 1e-9
    qp, xp = man.project(q, xi)
    assert np.allclose(qp, q, atol=1e-9) and np.allclose(xp, xi, atol=1e-9)
    # B B^+ is the identity on the tangent space
    B, Bp = man.input_matrix(q), man.input_pinv(q)
    assert np.allclose(B @ (Bp @ xi), xi, atol=1e-10)


@pytest.mark.parametrize("name", MANIFOLDS)
@settings(max_examples=60, deadline=None)
@given(w=vec3, x=vec3, t=st.floats(0.0, 1.0))
def test_retraction_is_geodesic(name, w, x, t):
    man = make_manifold(name)
    q = point_from(name, w)
    dq = man.tangent_project(q, x) * 0.5  # |dq| < pi: the geodesic is minimising
    assert np.allclose(man.retract(q, 0 * dq), q, atol=1e-12)
    q1 = man.retract(q, t * dq)
    assert man.residual(q1, man.tangent_project(q1, x)) < 1e-9
    n = np.linalg.norm(dq)
    if t * n < np.pi - 1e-3:
        assert abs(man.distance(q, q1) - t * n) < 1e-8


@pytest.mark.parametrize("name", MANIFOLDS)
def test_primitive_derivatives_by_finite_differences(name):
    """d/dt psi = e.(xi - T xi_p); d/dt e = error_rate; d/dt T xi_p = transport_rate."""
    rng = np.random.default_rng(7)
    man = make_manifold(name)
    n = 200
    q0, xi0 = random_states(man, rng, n)
    ref = random_reference(name, rng)
    A = rng.uniform(-3, 3, (n, 3))  # a smooth acceleration field for the state trajectory
    t0, h = 0.37, 1e-5

    def accel(t, q, xi):
        return man.tangent_project(q, A * np.cos(t)) + man.drift(q, xi)

    qp_, xip = rk4_flow(man, q0, xi0, accel, t0, h, 4)
    qm_, xim = rk4_flow(man, q0, xi0, accel, t0, -h, 4)
    rp, r0, rm = ref(t0 + h), ref(t0), ref(t0 - h)

    def fd(f):
        return (f(qp_, xip, rp) - f(qm_, xim, rm)) / (2 * h)

    a_state = accel(t0, q0, xi0)
    # compatibility of Psi with the transport
    lhs = fd(lambda q, x, r: man.psi(q, r.p))
    rhs = dot(man.error(q0, r0.p), xi0 - man.transport(q0, r0.p, r0.xi))
    assert np.allclose(lhs, rhs, rtol=1e-6, atol=1e-6)
    lhs = fd(lambda q, x, r: man.error(q, r.p))
    assert np.allclose(lhs, man.error_rate(q0, xi0, r0.p, r0.xi), rtol=1e-6, atol=1e-6)
    lhs = fd(lambda q, x, r: man.transport(q, r.p, r.xi))
    rhs = man.transport_rate(q0, xi0, r0.p, r0.xi, r0.a)
    assert np.allclose(lhs, rhs, rtol=1e-6, atol=1e-6)
    # the velocity actually follows accel
    assert np.allclose((xip - xim) / (2 * h), a_state, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("name", MANIFOLDS)
def test_reference_is_consistent(name):
    """The reference's velocity and acceleration are the derivatives of its configuration."""
    rng = np.random.default_rng(3)
    man = make_manifold(name)
    for _ in range(5):
        ref = random_reference(name, rng)
        t = rng.uniform(0, 5, 50)
        h = 1e-5
        rp, r0, rm = ref(t + h), ref(t), ref(t - h)
        dp = (rp.p - rm.p) / (2 * h)
        dxi = (rp.xi - rm.xi) / (2 * h)
        if name == "SO3":
            dp = np.swapaxes(r0.p, -1, -2) @ dp  # body rate: R^T Rdot = hat(W)
            assert np.allclose(dp, hat(r0.xi), atol=1e-6)
        else:
            assert np.allclose(dp, r0.xi, atol=1e-6)
        assert np.allclose(dxi, r0.a, atol=1e-5)
        assert man.residual(r0.p, man.tangent_project(r0.p, r0.xi)).max() < 1e-9
        if name == "S2":
            assert np.abs(dot(r0.p, r0.xi)).max() < 1e-12


@pytest.mark.parametrize("name", MANIFOLDS)
def test_sampling_is_uniform_and_on_manifold(name):
    rng = np.random.default_rng(11)
    man = make_manifold(name)
    n = 40000
    q, xi = random_states(man, rng, n, speed=2.0)
    assert man.residual(q, xi).max() < 1e-9
    speed = np.linalg.norm(xi, axis=-1)
    assert speed.max() <= 2.0 + 1e-12
    # uniform in the tangent ball of dimension d: P(|xi| <= r) = (r/R)^d
    d = man.dim
    assert abs(np.mean(speed <= 1.0) - 0.5**d) < 0.01
    if name == "S2":
        assert np.abs(q.mean(axis=0)).max() < 0.02  # uniform on the sphere
        assert abs(np.mean(q[:, 2] > 0.5) - 0.25) < 0.01  # area of a cap: (1 - cos)/2
    if name == "SO3":
        assert np.abs(q.mean(axis=0)).max() < 0.02  # Haar: E[R] = 0
        ang = rotation_angle(q)
        # Haar density of the angle: (1 - cos th)/pi -> P(th <= pi/2) = (pi/2 - 1)/pi
        assert abs(np.mean(ang <= np.pi / 2) - (np.pi / 2 - 1) / np.pi) < 0.01


@pytest.mark.parametrize("name", MANIFOLDS)
def test_flow_form_round_trip(name):
    rng = np.random.default_rng(5)
    man = make_manifold(name)
    q, xi = random_states(man, rng, 100)
    x, y = man.to_flow(q, xi)
    q2, xi2 = man.from_flow(x, y)
    assert np.allclose(q2, q, atol=1e-12) and np.allclose(xi2, xi, atol=1e-12)
    assert man.flow_residual(x, y).max() < 1e-9


@settings(max_examples=200, deadline=None)
@given(w=vec3, s=st.sampled_from([1e-12, 1e-7, 1e-3, 0.5, 1.0, np.pi - 1e-3, np.pi - 1e-7]))
def test_so3_exp_log_branches(w, s):
    n = np.linalg.norm(w)
    axis = np.array([1.0, 0.0, 0.0]) if n < 1e-9 else w / n
    v = s * axis
    R = exp_so3(v)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    back = log_so3(R)
    assert np.allclose(back, v, atol=1e-7) or (s > 3 and np.allclose(back, -v, atol=1e-6))
    assert np.allclose(vee(hat(w)), w)
    assert np.allclose(hat(w) @ axis, np.cross(w, axis))


def test_metric_helpers():
    for name in MANIFOLDS:
        man = make_manifold(name)
        x = np.array([0.3, -1.0, 2.0])
        assert np.isclose(man.metric_norm2(x), x @ man.M @ x)
        assert man.lambda_min > 0
        assert np.allclose(matvec(man.M_inv, matvec(man.M, x)), x)


@pytest.mark.parametrize("name", MANIFOLDS)
def test_critical_points_are_singular(name):
    """critical_points(p) lies in {error(q, p) = 0}, the singular set D of a constraint at p."""
    rng = np.random.default_rng(1)
    man = make_manifold(name)
    box = (np.full(3, -1.0), np.full(3, 1.0))
    p = man.random_point(rng, 1, box=box)[0]
    qs = man.critical_points(p, rng.random((200, 3)))
    assert qs.shape == (200, *man.point_shape)
    assert np.abs(man.error(qs, p)).max() < 1e-12
    assert man.residual(qs, np.zeros((200, 3))).max() < 1e-9
    if name == "SO3":  # both components: the centre and the pi-sheet
        ang = rotation_angle(np.swapaxes(p, -1, -2) @ qs)
        assert np.any(ang < 1e-9) and np.any(np.abs(ang - np.pi) < 1e-9)


@pytest.mark.parametrize("name", MANIFOLDS)
def test_tangent_basis_is_orthonormal(name):
    rng = np.random.default_rng(2)
    man = make_manifold(name)
    q, _ = random_states(man, rng, 100)
    E = man.tangent_basis(q)
    assert E.shape == (100, man.dim, 3)
    assert np.allclose(E @ np.swapaxes(E, -1, -2), np.eye(man.dim), atol=1e-12)
    assert np.allclose(man.tangent_project(q[:, None], E), E, atol=1e-12)


@pytest.mark.parametrize("name", MANIFOLDS)
def test_pairwise_sq_distance_matches_distance(name):
    """The matrix-product pairwise form agrees with the geodesic distance, incl. q1 == q2."""
    rng = np.random.default_rng(7)
    man = make_manifold(name)
    q1, _ = random_states(man, rng, 40)
    q2, _ = random_states(man, rng, 30)
    q2[0] = q1[0]
    D2 = man.pairwise_sq_distance(q1, q2)
    ref = man.distance(q1[:, None], q2[None, :]) ** 2
    assert D2.shape == (40, 30)
    assert np.allclose(D2, ref, atol=1e-6) and D2[0, 0] < 1e-12 and np.all(D2 >= 0)


# ------------------------------------------------------------- ambient primitives (MATH.md 8)
@pytest.mark.parametrize("name", MANIFOLDS)
def test_input_dim_is_declared(name):
    """``input_dim`` is a ClassVar of every manifold, with no default on the protocol."""
    man = make_manifold(name)
    assert "input_dim" not in vars(Manifold) and "input_dim" in Manifold.__annotations__
    assert "input_dim" in vars(type(man)) and type(man).input_dim == 3
    q, xi = random_states(man, np.random.default_rng(0), 4)
    assert man.input_matrix(q).shape == (4, man.input_dim, man.input_dim)
    assert man.covector(q, man.ambient_velocity(q, xi)).shape == (4, man.input_dim)


@pytest.mark.parametrize("name", MANIFOLDS)
def test_covector_pairs_with_the_ambient_velocity(name):
    """``<G, ambient_velocity(q, xi)> = covector(q, G) . xi`` for random ambient ``G``."""
    rng = np.random.default_rng(11)
    man = make_manifold(name)
    q, xi = random_states(man, rng, 300)
    G = rng.normal(size=q.shape)
    axes = tuple(range(1, q.ndim))
    lhs = (G * man.ambient_velocity(q, xi)).sum(axis=axes)
    rhs = dot(man.covector(q, G), xi)
    assert np.allclose(lhs, rhs, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", MANIFOLDS)
def test_ambient_velocity_is_dq_dt_and_its_rate_is_the_drift_plus_the_input_part(name):
    """Along ``xi' = a0 + B u`` (constant u): ``d/dt q = ambient_velocity`` and
    ``d/dt ambient_velocity = ambient_drift(q, xi, a0) + ambient_velocity(q, B u)``."""
    rng = np.random.default_rng(12)
    man = make_manifold(name)
    n = 300
    q0, xi0 = random_states(man, rng, n)
    u = rng.uniform(-4, 4, (n, man.input_dim))
    h = 1e-5

    def accel(t, q, xi):
        return man.drift(q, xi) + matvec(man.input_matrix(q), u)

    qp_, xip = rk4_flow(man, q0, xi0, accel, 0.0, h, 4)
    qm_, xim = rk4_flow(man, q0, xi0, accel, 0.0, -h, 4)
    qd0 = man.ambient_velocity(q0, xi0)
    assert np.allclose((qp_ - qm_) / (2 * h), qd0, rtol=1e-7, atol=1e-7)
    fd = (man.ambient_velocity(qp_, xip) - man.ambient_velocity(qm_, xim)) / (2 * h)
    a0, B = man.drift(q0, xi0), man.input_matrix(q0)
    rhs = man.ambient_drift(q0, xi0, a0) + man.ambient_velocity(q0, matvec(B, u))
    assert np.allclose(fd, rhs, rtol=1e-6, atol=1e-6)
