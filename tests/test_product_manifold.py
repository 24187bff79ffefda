"""Contract tests of the product manifolds (MATH.md section 9): :class:`SE3` (world and body
force frames) and a product of R3, S2, SO3 and SE3 bodies.

The properties of ``tests/test_manifold_contract.py`` (written there for the 3-dimensional
manifolds, with their literal sizes), restated in the product's own sizes: the derivative
identities of the primitives by finite differences, ``B B^+ = I`` on the tangent space, the
ambient primitives, the flow form, sampling, the critical set, and the per-body bookkeeping.
"""

from __future__ import annotations

import numpy as np
import pytest
from cases import make_manifold, random_reference, rk4_flow

from geocbf_spec.errors import UsageError
from geocbf_spec.lie import exp_so3
from geocbf_spec.manifolds import R3, S2, SO3, dot, matvec
from geocbf_spec.manifolds.product import SE3, ProductManifold
from geocbf_spec.reference import ReferenceTrajectory
from geocbf_spec.rows import Reference

J = np.array([[1.0, 0.1, -0.05], [0.1, 1.2, 0.08], [-0.05, 0.08, 1.5]])
BOX = (np.full(3, -2.0), np.full(3, 2.0))


def make_product(name: str):
    if name == "SE3-world":
        return SE3(1.7, J, "world", (0.3, -0.2, -9.81))
    if name == "SE3-body":
        return SE3(1.7, J, "body", (0.3, -0.2, -9.81))
    if name == "SE3-body-rkmk":
        return SE3(1.7, J, "body", (0.0, 0.0, -9.81), lie_group_flow=True)
    if name == "R3xS2":
        return ProductManifold([("mass", make_manifold("R3")), ("bob", make_manifold("S2"))])
    return ProductManifold(
        [
            ("a", make_manifold("R3")),
            ("p", make_manifold("S2")),
            ("r", SO3(J, (0.3, -0.5, 2.0), lie_group_flow=True)),
            ("s", SE3(2.0, np.diag([1.0, 1.5, 2.0]), "body", (0.0, 0.0, -9.81))),
        ]
    )


PRODUCTS = ["SE3-world", "SE3-body", "SE3-body-rkmk", "R3xS2", "R3xS2xSO3xSE3"]


def body_kind(m) -> str:
    return {R3: "R3", S2: "S2", SO3: "SO3"}[type(m)]


def product_reference(man: ProductManifold, rng) -> ReferenceTrajectory:
    """A smooth time-varying reference of every body (nested products included)."""

    def refs(m):
        if isinstance(m, ProductManifold):
            parts = [refs(b) for b in m.body_manifolds]

            def fn(t, m=m, parts=parts):
                rs = [p(t) for p in parts]
                return (
                    m.join_points([r.p for r in rs]),
                    m.join_vels([r.xi for r in rs]),
                    m.join_vels([r.a for r in rs]),
                )

            return lambda t, fn=fn: Reference(*fn(np.asarray(t, dtype=float)))
        return random_reference(body_kind(m), rng)

    r = refs(man)
    return ReferenceTrajectory("product", lambda t: tuple(vars(r(t)).values()), True)


def states(man, rng, n, speed=2.0):
    q = man.random_point(rng, n, box=BOX)
    return q, man.random_tangent(rng, q, speed)


@pytest.mark.parametrize("name", PRODUCTS)
def test_sizes_and_on_manifold(name):
    man = make_product(name)
    q, xi = states(man, np.random.default_rng(0), 50)
    assert q.shape == (50, *man.point_shape) and xi.shape == (50, man.input_dim)
    assert man.input_dim == sum(m.input_dim for m in man.body_manifolds)
    assert man.residual(q, xi).max() < 1e-9
    assert np.allclose(matvec(man.M_inv, matvec(man.M, xi)), xi)
    # B B^+ is the identity on the tangent space
    B, Bp = man.input_matrix(q), man.input_pinv(q)
    assert np.allclose(matvec(B, matvec(Bp, xi)), xi, atol=1e-10)
    x, y = man.to_flow(q, xi)
    q2, xi2 = man.from_flow(x, y)
    assert np.allclose(q2, q, atol=1e-12) and np.allclose(xi2, xi, atol=1e-12)
    assert man.flow_residual(x, y).max() < 1e-9
    qp, xp = man.project(q, xi)
    assert np.allclose(qp, q, atol=1e-9) and np.allclose(xp, xi, atol=1e-9)


@pytest.mark.parametrize("name", PRODUCTS)
def test_primitive_derivatives_by_finite_differences(name):
    """d/dt psi = e.(xi - T xi_p); d/dt e = error_rate; d/dt T xi_p = transport_rate; the
    velocity follows the acceleration (RK4 in the flow form, per body)."""
    rng = np.random.default_rng(7)
    man = make_product(name)
    n = 100
    q0, xi0 = states(man, rng, n, 3.0)
    ref = product_reference(man, rng)
    A = rng.uniform(-3, 3, (n, man.input_dim))
    t0, h = 0.37, 1e-5

    def accel(t, q, xi):
        return man.tangent_project(q, A * np.cos(t)) + man.drift(q, xi)

    qp_, xip = rk4_flow(man, q0, xi0, accel, t0, h, 4)
    qm_, xim = rk4_flow(man, q0, xi0, accel, t0, -h, 4)
    rp, r0, rm = ref(t0 + h), ref(t0), ref(t0 - h)

    def fd(f):
        return (f(qp_, xip, rp) - f(qm_, xim, rm)) / (2 * h)

    lhs = fd(lambda q, x, r: man.psi(q, r.p))
    rhs = dot(man.error(q0, r0.p), xi0 - man.transport(q0, r0.p, r0.xi))
    assert np.allclose(lhs, rhs, rtol=1e-6, atol=1e-6)
    lhs = fd(lambda q, x, r: man.error(q, r.p))
    assert np.allclose(lhs, man.error_rate(q0, xi0, r0.p, r0.xi), rtol=1e-6, atol=1e-6)
    lhs = fd(lambda q, x, r: man.transport(q, r.p, r.xi))
    assert np.allclose(lhs, man.transport_rate(q0, xi0, r0.p, r0.xi, r0.a), rtol=1e-6, atol=1e-6)
    assert np.allclose((xip - xim) / (2 * h), accel(t0, q0, xi0), rtol=1e-6, atol=1e-6)
    # the ambient velocity is dq/dt (flat ambient vector)
    assert np.allclose((qp_ - qm_) / (2 * h), man.ambient_velocity(q0, xi0), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("name", PRODUCTS)
def test_ambient_primitives(name):
    """``<G, qd> = covector(q, G) . xi`` and ``d/dt qd = ambient_drift + ambient_velocity(B u)``
    along ``xi' = a0 + B u`` (constant u); for SE3 with a body-frame force the position block
    of B is R/m (the coupling MATH.md 9)."""
    rng = np.random.default_rng(12)
    man = make_product(name)
    n = 100
    q0, xi0 = states(man, rng, n, 3.0)
    G = rng.normal(size=q0.shape)
    assert np.allclose((G * man.ambient_velocity(q0, xi0)).sum(-1), dot(man.covector(q0, G), xi0))
    u = rng.uniform(-4, 4, (n, man.input_dim))
    h = 1e-5

    def accel(t, q, xi):
        return man.drift(q, xi) + matvec(man.input_matrix(q), u)

    qp_, xip = rk4_flow(man, q0, xi0, accel, 0.0, h, 4)
    qm_, xim = rk4_flow(man, q0, xi0, accel, 0.0, -h, 4)
    fd = (man.ambient_velocity(qp_, xip) - man.ambient_velocity(qm_, xim)) / (2 * h)
    a0, B = man.drift(q0, xi0), man.input_matrix(q0)
    rhs = man.ambient_drift(q0, xi0, a0) + man.ambient_velocity(q0, matvec(B, u))
    assert np.allclose(fd, rhs, rtol=1e-6, atol=1e-6)


def test_se3_body_force_is_rotated_by_the_attitude():
    m = 2.5
    world, body = SE3(m, J, "world"), SE3(m, J, "body")
    R = exp_so3(np.array([0.3, -1.1, 0.7]))
    q = body.stack([np.array([1.0, 2.0, 3.0]), R])
    f = np.array([1.0, -2.0, 0.5])
    u = np.concatenate([f, np.zeros(3)])
    assert np.allclose(matvec(body.input_matrix(q), u)[:3], R @ f / m, atol=1e-14)
    assert np.allclose(matvec(world.input_matrix(q), u)[:3], f / m, atol=1e-14)
    # the pseudo-inverse's force block is m R^T (u_ff's force part is m R^T (a_d - g_vec))
    assert np.allclose(body.input_pinv(q)[:3, :3], m * R.T, atol=1e-14)


def test_sampling_critical_points_and_distances():
    rng = np.random.default_rng(3)
    man = make_product("R3xS2xSO3xSE3")
    q1, _ = states(man, rng, 30)
    q2, _ = states(man, rng, 20)
    q2[0] = q1[0]
    D2 = man.pairwise_sq_distance(q1, q2)
    assert np.allclose(D2, man.distance(q1[:, None], q2[None, :]) ** 2, atol=1e-6)
    assert D2[0, 0] < 1e-12
    p = q1[0]
    crit = man.critical_points(p, rng.random((50, 3)))
    assert np.abs(man.error(crit, p)).max() < 1e-12
    E = man.tangent_basis(q1)
    assert E.shape == (30, man.dim, man.input_dim)
    assert np.allclose(E @ np.swapaxes(E, -1, -2), np.eye(man.dim), atol=1e-12)
    # retraction along the tangent space stays on the manifold
    xi = man.random_tangent(rng, q1, 1.0)
    assert man.residual(man.retract(q1, xi), np.zeros_like(xi)).max() < 1e-9


def test_states_by_name_and_stacked():
    man = make_product("R3xS2xSO3xSE3")
    R = exp_so3(np.array([0.1, 0.2, 0.3]))
    qmap = {
        "a": [1.0, 2.0, 3.0],
        "p": [0.0, 0.0, -1.0],
        "r": R,
        "s": ([4.0, 5.0, 6.0], R.T),
    }
    vmap = {"a": [0.1, 0, 0], "p": [1.0, 0, 0], "r": [0, 0, 1.0], "s": ([1, 2, 3], [0.5, 0, 0])}
    q, v = man.stack(qmap, vmap)
    assert q.shape == man.point_shape and v.shape == (man.input_dim,)
    qs, vs = man.split(q, v)
    assert np.allclose(qs["r"], R) and np.allclose(qs["s"][:3], [4, 5, 6])
    assert np.allclose(vs["s"], [1, 2, 3, 0.5, 0, 0])
    assert np.allclose(man.stack([qmap[k] for k in man.body_names]), q)
    with pytest.raises(UsageError, match="unknown \\['x'\\], missing \\['s'\\]"):
        man.stack({"a": 0, "p": 0, "r": 0, "x": 0})
    with pytest.raises(UsageError, match="given twice"):
        ProductManifold([("a", R3(1.0)), ("a", R3(1.0))])
    with pytest.raises(UsageError, match="unknown body 'zz'"):
        man.index("zz")
    with pytest.raises(UsageError, match="force_frame"):
        SE3(1.0, J, "inertial")
